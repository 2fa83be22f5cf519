"""What a campaign writes besides the run folders: summary rows, ``summary.csv`` and the figures
(each summary metric against each varied parameter)."""

from __future__ import annotations

import json
import math
import numbers
import re
from pathlib import Path

import numpy as np

from ..analysis.plots import _pyplot
from ..fmi.variables import fmu_variables
from ..robots.robot_registry import make_model
from ..sim.results import atomic_write_text

# The summary metrics copied from each run's summary.json into summary.csv (paper eqs. 21-22:
# V is the Lyapunov-like function; its relative rise should stay at round-off).
METRICS = ("converged", "convergence_time", "first_convergence_time", "final_max_violation",
           "final_min_spacing", "final_n_inside", "final_n_active", "V_initial", "V_final",
           "lyapunov_max_relative_increase", "n_robots", "wall_time")


def summary_row(summary: dict) -> dict:
    """The summary.csv columns of one run (besides run_id and the varied values) from its summary.json."""
    row = {"status": summary.get("status", "complete")}
    row.update({m: summary.get(m) for m in METRICS})
    row["error"] = summary.get("message") or ""
    return row


NOT_RUN = {"status": "not run", **{m: None for m in METRICS}, "error": ""}  # no result yet: the next campaign runs it
RESULT_STATUSES = ("complete", "incomplete")  # rows with metrics


def failed_row(error: str) -> dict:
    return {"status": "failed", **{m: None for m in METRICS}, "error": " ".join(str(error).split())}


def summary_frame(sweep, run_ids: dict, rows: dict, backend: str, runtime: str):
    """summary.csv: one row per run of the sweep, with the campaign's backend and FMU runtime
    (empty for the engine backend, which runs no FMU)."""
    import pandas as pd

    settings = {"backend": backend, "runtime": runtime if backend == "fmu" else ""}
    records = []
    for spec in sweep.runs:  # sweep order, whatever order the runs finished in
        rid = run_ids[spec.index]
        varied = {k: v if v is None or isinstance(v, (str, bool, numbers.Real)) else json.dumps(v, sort_keys=True)
                  for k, v in spec.varied.items()}
        records.append({"run_id": rid, **settings, **varied, **rows.get(rid, NOT_RUN)})
    columns = ["run_id", *settings, *sweep.varied_keys, "status", *METRICS, "error"]
    return pd.DataFrame.from_records(records, columns=columns)


def write_summary(out: Path, frame) -> None:
    atomic_write_text(out / "summary.csv", frame.to_csv(index=False))


def finished_on_disk(out: Path, run_ids) -> dict:
    rows = {}
    for rid in run_ids:
        path = out / "runs" / rid / "summary.json"
        if path.is_file():
            try:
                rows[rid] = summary_row(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, ValueError):
                pass  # unreadable: run it again (the rename makes this a manual edit, not a crash)
    return rows


# What a user asks of a sweep: when it converges, how well it keeps region and spacing, V (eq. 22).
# Wall time is the machine's, not the swarm's: it stays in summary.csv and is not plotted.
PLOTTED_METRICS = ("convergence_time", "first_convergence_time", "final_max_violation", "final_min_spacing",
                   "V_final", "lyapunov_max_relative_increase")
METRIC_LABELS = {"convergence_time": "convergence time [s]", "first_convergence_time": "first convergence [s]",
                 "final_max_violation": "final max violation [m]", "final_min_spacing": "final min spacing [m]",
                 "V_final": "final V (eq. 22)", "lyapunov_max_relative_increase": "max relative rise of V [-]"}
INCOMPLETE_EDGE = "black"
_EXTRA_UNITS = {"simulation.stop_time": "s", "simulation.start_time": "s", "simulation.output_interval": "s",
                "robots.count": "robots", "robots.seed": "", "metrics.region_tolerance": "m",
                "metrics.spacing_tolerance": "m"}


def parameter_label(key: str) -> str:
    """``controller.kp [1/s]``: the dotted key with the unit the FMU declares for it."""
    unit = _EXTRA_UNITS.get(key)
    if unit is None:
        unit = _fmu_units().get(key, _fmu_units().get(key.replace("robots.", "robot[1].")))
    return f"{key} [{unit}]" if unit else key


def _fmu_units() -> dict:
    global _UNITS
    if _UNITS is None:
        _UNITS = {v.name: v.unit for v in fmu_variables(1, make_model("point_mass")) if v.unit and v.unit != "1"}
    return _UNITS


_UNITS = None


def _file_name(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", key).strip("_") or "parameter"


def _positions(values):
    """x positions and tick labels: numbers as they are, anything else as categories in first-seen order."""
    numeric = [v for v in values if v is not None and not isinstance(v, (str, bool))]
    as_float = np.array([float(v) if v is not None and not isinstance(v, (str, bool)) else math.nan
                         for v in values], dtype=float)
    if len(numeric) == len(values) and np.isfinite(as_float).all():
        return as_float, None
    labels = list(dict.fromkeys(str(v) for v in values))
    return np.array([labels.index(str(v)) for v in values], dtype=float), labels


def colour_key(key: str, varied_keys, frame) -> str | None:
    """The other swept parameter the points of ``key``'s figure are coloured by: the one with the
    most distinct values (None for a one-parameter sweep)."""
    others = [k for k in varied_keys if k != key]
    return max(others, key=lambda k: frame[k].astype(str).nunique(), default=None)


def plot_campaign(frame, varied_keys, folder) -> list[Path]:
    """One PNG per varied parameter in ``folder``, one panel per metric, points coloured by
    another swept parameter; runs without a result are left out."""
    plt = _pyplot()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ok = frame[frame["status"].isin(RESULT_STATUSES)]
    incomplete = (ok["status"] != "complete").to_numpy()
    written = []
    for key in varied_keys:
        x, labels = _positions(list(ok[key]))
        other = colour_key(key, varied_keys, ok)
        n_cols = 3
        n_rows = math.ceil(len(PLOTTED_METRICS) / n_cols)
        fig, axes = plt.subplots(n_rows, n_cols, figsize=(4.2 * n_cols, 3.2 * n_rows), constrained_layout=True,
                                 squeeze=False)
        if other is None:
            colours, legend = np.full(len(ok), "tab:blue"), []
        else:
            colours, legend = _colours(plt, ok[other].tolist())
        for ax, metric in zip(axes.flat, PLOTTED_METRICS):
            y = ok[metric].astype(float).to_numpy()
            ax.scatter(x, y, c=list(colours), s=22, edgecolors=np.where(incomplete, INCOMPLETE_EDGE, "none"),
                       linewidths=1.5)
            ax.set_xlabel(parameter_label(key))
            ax.set_ylabel(METRIC_LABELS[metric])
            ax.grid(alpha=0.3)
            if labels is not None:
                ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=7)
            if not np.isfinite(y).any():
                ax.text(0.5, 0.5, "no values" + (" (never converged)" if "convergence" in metric else ""),
                        transform=ax.transAxes, ha="center", va="center", color="0.4")
        for ax in list(axes.flat)[len(PLOTTED_METRICS):]:
            ax.axis("off")
        if legend:
            fig.legend(handles=legend, title=parameter_label(other), loc="outside right upper", fontsize=8)
        fig.suptitle(f"summary metrics against {key} ({len(ok)} runs"
                     + (f"; colour: {other}" if other else "") + "; black ring: incomplete)")
        path = folder / f"{_file_name(key)}.png"
        staged = path.with_name(f".{path.name}.tmp.png")
        fig.savefig(staged, dpi=90)
        plt.close(fig)
        staged.replace(path)  # a reader never sees half a figure
        written.append(path)
    return written


def _colours(plt, values):
    """A colour per point and the legend handles: one entry per distinct value, in sorted order."""
    from matplotlib.lines import Line2D

    distinct = sorted(set(map(str, values)), key=lambda v: (_as_number(v) is None, _as_number(v) or 0.0, v))
    cmap = plt.get_cmap("viridis" if len(distinct) > 10 else "tab10")
    palette = {v: cmap(i / max(len(distinct) - 1, 1) if len(distinct) > 10 else i) for i, v in enumerate(distinct)}
    handles = [Line2D([], [], ls="", marker="o", color=palette[v], label=v) for v in distinct]
    return np.array([palette[str(v)] for v in values], dtype=object), handles


def _as_number(text: str):
    try:
        return float(text)
    except ValueError:
        return None
