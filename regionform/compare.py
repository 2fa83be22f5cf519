"""Compare result CSVs with tolerance bands, the way the FMI cross-check does.

The band around each reference signal is fmpy's own ``validate_signal`` (the code behind
the FMI cross-check): the reference is resampled, widened by a moving min/max over ``dx``
samples and offset by ``dy`` times its range; a sample of the result outside the band is
an outlier.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import RegionformError


@dataclass
class SignalReport:
    name: str
    outliers: int
    samples: int
    first_time: float | None  # time of the first outlier

    @property
    def passed(self) -> bool:
        return self.outliers == 0


def read_result_csv(path) -> np.ndarray:
    """A result CSV as fmpy reads it (a structured array, first field ``time``)."""
    from fmpy.util import read_csv

    path = Path(path)
    if not path.is_file():
        raise RegionformError(f"{path}: no such file")
    try:
        data = read_csv(str(path))
    except Exception as exc:  # numpy/fmpy raise a variety of plain errors on malformed CSV
        raise RegionformError(f"{path}: not a readable result CSV ({exc})") from None
    if data.dtype.names is None or data.dtype.names[0] != "time" or data.size < 2:
        raise RegionformError(f"{path}: expected a CSV with a 'time' column and at least two rows")
    return data


def compare_results(result, reference, *, dx: int = 20, dy: float = 0.1, signals=None) -> list[SignalReport]:
    """Check every signal of ``reference`` (or just ``signals``) against ``result``."""
    from fmpy.util import validate_signal

    names = list(signals) if signals else list(reference.dtype.names[1:])
    t_res = np.asarray(result["time"], dtype=float)
    t_ref = np.asarray(reference["time"], dtype=float)
    reports = []
    if abs(t_res[0] - t_ref[0]) > 1e-9 * max(1.0, abs(t_ref[0])) or t_res[-1] < t_ref[-1] - 1e-9 * max(1.0, abs(t_ref[-1])):
        reports.append(SignalReport("time", 1, len(t_res), float(t_res[-1])))
    for name in names:
        if name not in reference.dtype.names:
            raise RegionformError(f"signal '{name}' is not in the reference")
        if name not in result.dtype.names:
            reports.append(SignalReport(name, len(t_ref), len(t_ref), float(t_ref[0])))
            continue
        y = np.asarray(result[name], dtype=float)
        y_ref = np.asarray(reference[name], dtype=float)
        # An infinite min_spacing (fewer than two robots) compares equal to itself only.
        if np.isnan(y).any():  # NaN is never data: every NaN sample is an outlier
            bad = np.isnan(y)
            reports.append(SignalReport(name, int(bad.sum()), len(y), float(t_res[np.argmax(bad)])))
            continue
        finite_ref = np.isfinite(y_ref)
        if not finite_ref.all() or not np.isfinite(y).all():
            same = np.array_equal(np.isinf(y_ref), np.isinf(np.interp(t_ref, t_res, y))) if len(y) else False
            if not same:
                reports.append(SignalReport(name, 1, len(y), float(t_ref[np.argmin(finite_ref)])))
                continue
            y = np.where(np.isfinite(y), y, 0.0)
            y_ref = np.where(finite_ref, y_ref, 0.0)
        _, _, _, out = validate_signal(t=t_res, y=y, t_ref=t_ref.copy(), y_ref=y_ref, dx=dx, dy=dy)
        n_out = int(np.count_nonzero(out))
        reports.append(SignalReport(name, n_out, len(y), float(t_res[np.argmax(out)]) if n_out else None))
    return reports


def compare_files(result_path, reference_path, **kwargs) -> list[SignalReport]:
    return compare_results(read_result_csv(result_path), read_result_csv(reference_path), **kwargs)


def format_report(reports: list[SignalReport], limit: int = 20) -> str:
    failed = [r for r in reports if not r.passed]
    if not failed:
        return f"all {len(reports)} signals within the tolerance band"
    lines = [f"{len(failed)} of {len(reports)} signals outside the tolerance band:"]
    for r in failed[:limit]:
        lines.append(f"  {r.name}: {r.outliers} of {r.samples} samples, first at t = {r.first_time:.6g} s")
    if len(failed) > limit:
        lines.append(f"  ... and {len(failed) - limit} more")
    return "\n".join(lines)
