"""Metrics: the names measured at every output point, convergence time and the monotonicity of V (eq. 22)."""

from __future__ import annotations

import numpy as np


def converged_mask(max_violation, min_spacing, r, region_tolerance, spacing_tolerance):
    """Output points where every active robot is within ``region_tolerance`` of the region
    and every pair at least ``r - spacing_tolerance`` apart."""
    return (np.asarray(max_violation) <= region_tolerance) & (np.asarray(min_spacing) >= r - spacing_tolerance)


def convergence_times(time, mask):
    """(first, settled): the first time the test holds, and the first time after which it
    holds to the end of the run; None where it never does.

    The settled time is the project's convergence time: with the paper's moving region a
    swarm can pass the test early, lose it where the path bends, and settle later.
    """
    time = np.asarray(time)
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return None, None
    first = float(time[np.argmax(mask)])
    if not mask[-1]:
        return first, None
    failing = np.flatnonzero(~mask)
    settled = float(time[0]) if len(failing) == 0 else float(time[failing[-1] + 1])
    return first, settled


def lyapunov_increase(time, V, breaks=()):
    """Largest rise of V between consecutive output points, absolute and relative to V there.

    Intervals containing a break (a robot joining or leaving, which adds or removes terms
    of V by design) are excluded. Returns (max_increase, max_relative_increase), >= 0.
    """
    time = np.asarray(time, dtype=float)
    V = np.asarray(V, dtype=float)
    if len(V) < 2:
        return 0.0, 0.0
    rise = np.diff(V)
    keep = np.ones(len(rise), dtype=bool)
    for tb in breaks:
        keep &= ~((time[:-1] < tb + 1e-12) & (time[1:] >= tb - 1e-12))
    if not keep.any():
        return 0.0, 0.0
    rise = rise[keep]
    scale = np.maximum(np.abs(V[:-1][keep]), 1e-12 * max(float(np.abs(V).max()), 1e-300))
    return max(0.0, float(rise.max())), max(0.0, float((rise / scale).max()))


# What Engine.measure() returns at every output point, in the order of CSV columns and FMU outputs.
METRIC_NAMES = ("V", "max_violation", "min_spacing", "n_inside", "n_active")
COUNT_METRICS = ("n_inside", "n_active")  # whole numbers (FMU Integer outputs); the others are Real
REAL_METRICS = tuple(name for name in METRIC_NAMES if name not in COUNT_METRICS)


def empty_metrics() -> dict:
    """The metrics of a swarm with no active robot."""
    return {"V": 0.0, "max_violation": 0.0, "min_spacing": float("inf"), "n_inside": 0, "n_active": 0}


def lyapunov_event_changes(time, V, breaks=()) -> list[dict]:
    """The change of V across each event (robots joining add their terms to V, eq. 22; leaving
    removes them): one ``{"time", "change", "relative"}`` per distinct event time in the run."""
    time = np.asarray(time, dtype=float)
    V = np.asarray(V, dtype=float)
    changes = []
    for tb in sorted(set(float(t) for t in breaks)):
        # The row at an event time shows the state before it: its effect lies in the interval
        # that row opens (or, for an event between rows, in the interval around it).
        k = int(np.searchsorted(time, tb + 1e-12, side="right")) - 1
        if k < 0 or k + 1 >= len(time):
            continue
        change = float(V[k + 1] - V[k])
        changes.append({"time": tb, "change": change, "relative": change / max(abs(float(V[k])), 1e-300)})
    return changes
