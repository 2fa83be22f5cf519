"""Compare result CSVs with a reference: FMI cross-check tolerance bands, or per-sample tolerances.

Two modes, both evaluated at the reference's own samples (nothing is resampled):

``band`` (the default)
    The FMI cross-check's band, as fmpy's ``validate_signal`` defines it: around the
    reference, the moving minimum and maximum over a window of ``dx`` samples of a
    1,000-point grid spanning the run (so ``dx = 20`` is 2 % of the run's duration), widened
    by ``w = dy`` times the signal's range (``dy`` times its value for a constant signal,
    0.5 for a constant zero). fmpy builds that band on the reference *resampled* onto 1,000
    points, so a genuine sample-to-sample jump of the reference (a velocity at a contact)
    falls outside a band made from the smoothed curve and a result compared with itself
    fails. Here the window minimum and maximum are taken over the reference's own samples,
    so every reference sample lies inside its band by construction.
``tolerance`` (``atol`` / ``rtol`` given)
    Each reference sample against the result's sample at the same time:
    ``|y - y_ref| <= atol + rtol |y_ref|``. A single changed sample fails. The result must
    have a sample at every reference time.

Infinite samples (``min_spacing`` with fewer than two robots) must be equal in both files;
NaN is never data: a NaN sample of the result is always an outlier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import RegionformError

BAND_GRID_POINTS = 1000  # fmpy's validate_signal default: dx counts samples of this grid
TIME_MATCH = 1e-9  # relative: two sample times within this are the same time


@dataclass
class SignalReport:
    """One signal's verdict. ``deviation`` is the largest distance of the result from the
    reference (tolerance mode) or from the window's envelope of the reference (band mode),
    at ``worst_time``; ``bound`` is the allowed distance there."""

    name: str
    outliers: int
    samples: int
    first_time: float | None = None  # time of the first outlier
    worst_time: float | None = None
    deviation: float = 0.0
    bound: float = 0.0
    note: str | None = None  # why the signal could not be compared sample by sample

    @property
    def passed(self) -> bool:
        return self.outliers == 0

    @property
    def severity(self) -> float:
        """deviation / bound: how many times over its bound the worst sample is (sort key)."""
        if self.passed:
            return 0.0
        if self.note is not None or not math.isfinite(self.deviation):
            return math.inf
        return self.deviation / self.bound if self.bound > 0 else math.inf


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


def _same_time(a, b, scale: float) -> np.ndarray:
    return np.abs(np.asarray(a) - np.asarray(b)) <= TIME_MATCH * max(1.0, scale)


def window_envelope(t_ref: np.ndarray, y_ref: np.ndarray, half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Minimum and maximum of ``y_ref`` over ``[t_k - half_width, t_k + half_width]`` for every
    reference sample k, ignoring NaN (a window of only NaN gives NaN)."""
    n = len(t_ref)
    left = np.searchsorted(t_ref, t_ref - half_width, side="left")
    right = np.maximum(np.searchsorted(t_ref, t_ref + half_width, side="right"), left + 1)
    padded = np.append(y_ref, np.nan)  # reduceat needs an index past the last window's end
    bounds = np.ravel(np.column_stack([left, right]))
    with np.errstate(invalid="ignore"):
        low = np.fmin.reduceat(padded, bounds)[::2][:n]
        high = np.fmax.reduceat(padded, bounds)[::2][:n]
    return low, high


def band_half_height(y_ref: np.ndarray, dy: float) -> float:
    """The cross-check band's vertical offset ``w`` (fmpy's rule) over the finite samples."""
    finite = y_ref[np.isfinite(y_ref)]
    if not finite.size:
        return 0.0
    lo, hi = float(finite.min()), float(finite.max())
    if lo == hi:
        return 0.5 if lo == 0 else abs(lo) * dy
    return (hi - lo) * dy


def _band_at(t: np.ndarray, t_ref: np.ndarray, low: np.ndarray, high: np.ndarray):
    """The band at the result's times: at a reference time its own envelope, between two
    reference samples the wider of theirs (a band evaluated at samples only, never interpolated)."""
    k = np.clip(np.searchsorted(t_ref, t, side="left"), 0, len(t_ref) - 1)
    exact = _same_time(t, t_ref[k], abs(t_ref[-1]))
    before = np.maximum(k - 1, 0)
    lo = np.where(exact, low[k], np.fmin(low[k], low[before]))
    hi = np.where(exact, high[k], np.fmax(high[k], high[before]))
    return lo, hi


def _verdict(name, t, deviation, bound, out) -> SignalReport:
    n_out = int(np.count_nonzero(out))
    if not n_out:
        return SignalReport(name, 0, len(t))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(out, np.where(bound > 0, deviation / bound, np.inf), -1.0)
    ratio = np.where(np.isnan(ratio), np.inf, ratio)
    worst = int(np.argmax(ratio))
    return SignalReport(name, n_out, len(t), float(t[np.argmax(out)]), float(t[worst]),
                        float(deviation[worst]), float(bound[worst]))


def _compare_band(name, t, y, t_ref, y_ref, dx, dy) -> SignalReport:
    ref_inf = np.isinf(y_ref)
    envelope_input = np.where(ref_inf, np.nan, y_ref)
    half_width = 0.5 * dx * (t_ref[-1] - t_ref[0]) / (BAND_GRID_POINTS - 1)
    low, high = window_envelope(t_ref, envelope_input, half_width)
    lo, hi = _band_at(t, t_ref, low, high)
    w = band_half_height(y_ref, dy)
    inside_span = (t >= t_ref[0]) & (t <= t_ref[-1] * (1 + TIME_MATCH) + TIME_MATCH)
    with np.errstate(invalid="ignore"):
        deviation = np.maximum(np.maximum(lo - y, y - hi), 0.0)
    # An infinite sample passes only where the reference has the same infinity.
    k = np.clip(np.searchsorted(t_ref, t), 0, len(t_ref) - 1)
    at_ref = _same_time(t, t_ref[k], abs(t_ref[-1]))
    same_inf = np.isinf(y) & at_ref & (y == y_ref[k])
    deviation = np.where(same_inf, 0.0, deviation)
    deviation = np.where(np.isnan(y) | (np.isinf(y) & ~same_inf) | (np.isnan(lo) & ~same_inf), np.inf, deviation)
    # A finite result where the reference is infinite: no finite value is near it.
    deviation = np.where(at_ref & ref_inf[k] & np.isfinite(y), np.inf, deviation)
    out = inside_span & (deviation > w)
    return _verdict(name, t, deviation, np.full(len(t), w), out)


def _compare_tolerance(name, y_at_ref, t_ref, y_ref, atol, rtol) -> SignalReport:
    bound = atol + rtol * np.abs(np.where(np.isfinite(y_ref), y_ref, 0.0))
    with np.errstate(invalid="ignore"):
        deviation = np.abs(y_at_ref - y_ref)
    both_same_inf = np.isinf(y_ref) & (y_at_ref == y_ref)
    deviation = np.where(both_same_inf, 0.0, deviation)
    deviation = np.where(np.isnan(deviation), np.inf, deviation)
    return _verdict(name, t_ref, deviation, bound, deviation > bound)


def compare_results(result, reference, *, dx: int = 20, dy: float = 0.1, atol: float | None = None,
                    rtol: float | None = None, signals=None) -> list[SignalReport]:
    """Check every signal of ``reference`` (or just ``signals``) against ``result``.

    Band mode unless ``atol`` or ``rtol`` is given (the other then defaults to 0). The
    reports come worst first (``SignalReport.severity``), passing signals last.
    """
    tolerance_mode = atol is not None or rtol is not None
    atol, rtol = float(atol or 0.0), float(rtol or 0.0)
    for label, value in (("dx", dx), ("dy", dy), ("atol", atol), ("rtol", rtol)):
        if not math.isfinite(value) or value < 0 or (label == "dx" and value < 1):
            raise RegionformError(f"--{label} must be a finite number >= {1 if label == 'dx' else 0}, got {value}")
    names = list(signals) if signals else list(reference.dtype.names[1:])
    for name in names:
        if name not in reference.dtype.names:
            raise RegionformError(f"signal '{name}' is not in the reference")
    t_res = np.asarray(result["time"], dtype=float)
    t_ref = np.asarray(reference["time"], dtype=float)
    reports = []
    scale = max(abs(t_ref[0]), abs(t_ref[-1]))
    if not _same_time(t_res[0], t_ref[0], scale) or t_res[-1] < t_ref[-1] - TIME_MATCH * max(1.0, scale):
        reports.append(SignalReport("time", 1, len(t_res), float(t_res[-1]), note=(
            f"the result covers t = {t_res[0]:g} .. {t_res[-1]:g} s, the reference {t_ref[0]:g} .. {t_ref[-1]:g} s")))
    match = None
    if tolerance_mode:
        k = np.clip(np.searchsorted(t_res, t_ref), 0, len(t_res) - 1)
        nearer = np.maximum(k - 1, 0)
        k = np.where(np.abs(t_res[nearer] - t_ref) < np.abs(t_res[k] - t_ref), nearer, k)
        found = _same_time(t_res[k], t_ref, scale)
        if not found.all() and not reports:
            first = float(t_ref[np.argmin(found)])
            reports.append(SignalReport("time", int((~found).sum()), len(t_ref), first, note=(
                f"the result has no sample at t = {first:g} s ({int((~found).sum())} reference times missing; "
                "per-sample tolerances compare at the reference's own times)")))
        match = (k, found)
    for name in names:
        if name not in result.dtype.names:
            reports.append(SignalReport(name, len(t_ref), len(t_ref), float(t_ref[0]), note="missing from the result"))
            continue
        y = np.asarray(result[name], dtype=float)
        y_ref = np.asarray(reference[name], dtype=float)
        if tolerance_mode:
            k, found = match
            reports.append(_compare_tolerance(name, np.where(found, y[k], np.nan), t_ref, y_ref, atol, rtol))
        else:
            reports.append(_compare_band(name, t_res, y, t_ref, y_ref, dx, dy))
    return sorted(reports, key=lambda r: -r.severity)


def compare_files(result_path, reference_path, **kwargs) -> list[SignalReport]:
    return compare_results(read_result_csv(result_path), read_result_csv(reference_path), **kwargs)


def format_report(reports: list[SignalReport], mode: str = "band") -> str:
    """Every failing signal on one line, worst first; one summary line when all pass."""
    what = "tolerance band" if mode == "band" else "per-sample tolerance"
    failed = [r for r in reports if not r.passed]
    if not failed:
        return f"all {len(reports)} signals within the {what}"
    lines = [f"{len(failed)} of {len(reports)} signals outside the {what} (worst first):"]
    for r in failed:
        if r.note is not None:
            lines.append(f"  {r.name}: {r.note}")
            continue
        lines.append(f"  {r.name}: {r.outliers} of {r.samples} samples, largest deviation {r.deviation:.6g} at "
                     f"t = {r.worst_time:.6g} s (bound {r.bound:.3g}), first at t = {r.first_time:.6g} s")
    return "\n".join(lines)
