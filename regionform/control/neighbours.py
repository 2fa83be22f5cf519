"""Neighbour sets N_i (paper eq. 12): every pair of active robots closer than r_N.

The pair list is a Verlet list: pairs within ``cutoff + skin`` (:func:`close_pairs`: a sweep
along a projection in numpy, or scipy's cKDTree when the swarm is so large and dense that the
sweep would compare many more pairs than it keeps), kept until some robot has moved more than
half the skin since the last build, so that no pair can cross into ``cutoff`` unseen. Pairs are stored sorted
(i < j, lexicographic): the forces summed over them then come out in the same order
whenever the list was rebuilt, which makes results independent of the rebuild schedule
and FMU state replays bit-identical.
"""

from __future__ import annotations

import math

import numpy as np

# The sweep's projection p = x + 0.618 y + 0.414 z: |p_i - p_j| <= 2.03 |x_i - x_j|, and
# irrational weights keep a grid's rows and columns apart in p (few candidates per robot)
_PROJECTION = np.array([1.0, 0.6180339887498949, 0.41421356237309515])
_CANDIDATES_PER_BLOCK = 1 << 22  # pairs compared at once: bounded memory even for piled-up robots
# Beyond this many candidates per row the sweep compares far more pairs than a tree visits
# (a strip of the swarm instead of a disc): close_pairs then asks cKDTree. Measured break-even
# points: ~30 for the numpy sweep (~50 ns a candidate), ~150 for the compiled one (~4 ns).
_SWEEP_CANDIDATES_PER_ROW = 32
_COMPILED_SWEEP_CANDIDATES_PER_ROW = 128


def close_pair_blocks(points: np.ndarray, limit: float):
    """The pairs (i, j), i < j, of rows of ``points`` (N, dim) at most ``limit`` apart, in blocks:
    yields (i, j) arrays, each from a bounded number of comparisons. numpy only: the rows sorted
    by a projection, each compared with those within 2.03 ``limit`` of it there."""
    order, after = _sweep(points, limit)
    yield from _blocks(points, limit, order, after)


def close_pairs(points: np.ndarray, limit: float, compiled_sweep=None) -> tuple[np.ndarray, np.ndarray]:
    """(i, j), i < j, of every pair of rows of ``points`` at most ``limit`` apart (in no
    particular order): the sweep of :func:`close_pair_blocks`, or scipy's cKDTree when the sweep
    would compare more pairs per row than it is worth (_SWEEP_CANDIDATES_PER_ROW, or
    _COMPILED_SWEEP_CANDIDATES_PER_ROW for the compiled sweep). ``compiled_sweep``: the same
    sweep compiled (engine.measure_kernels.close_pairs), which a compiled stepper installs."""
    n = len(points)
    if n < 2:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    if compiled_sweep is not None:
        first, second, swept = compiled_sweep(points, limit, _COMPILED_SWEEP_CANDIDATES_PER_ROW)
        return (first, second) if swept else _tree_pairs(points, limit)
    order, after = _sweep(points, limit)
    if _tree_is_cheaper(after):
        return _tree_pairs(points, limit)
    blocks = list(_blocks(points, limit, order, after))
    if not blocks:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    return np.concatenate([i for i, _ in blocks]), np.concatenate([j for _, j in blocks])


def _tree_pairs(points, limit):
    from scipy.spatial import cKDTree  # a large, dense swarm: a tree, whose import is then a small part

    found = cKDTree(points).query_pairs(limit, output_type="ndarray").astype(np.intp, copy=False)
    return found[:, 0], found[:, 1]


def _sweep(points, limit):
    """The rows' order along the projection, and how many rows after each (in that order) lie
    within reach of it there."""
    n, dim = points.shape
    weights = _PROJECTION[:dim]
    key = points @ weights
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    # the window also covers the projection's rounding (coordinates up to MAX_COORDINATE)
    reach = limit * float(weights.sum()) + 1e-12 * max(1.0, float(np.abs(ordered).max())) if n else 0.0
    after = np.searchsorted(ordered, ordered + reach, side="right") - np.arange(n) - 1
    return order, after


def _tree_is_cheaper(after) -> bool:
    """The numpy sweep's rule for asking cKDTree: more than _SWEEP_CANDIDATES_PER_ROW
    comparisons per row (``after``: _sweep's candidates of each row)."""
    return int(after.sum()) > _SWEEP_CANDIDATES_PER_ROW * len(after)


def _blocks(points, limit, order, after):
    n = len(order)
    upto = np.cumsum(after)  # candidates of the sorted rows before each one's end
    start = 0
    while start < n:  # blocks of sorted rows, each comparing a bounded number of pairs (one row at least)
        before = int(upto[start - 1]) if start else 0
        stop = max(start + 1, int(np.searchsorted(upto, before + _CANDIDATES_PER_BLOCK, side="right")))
        counts = after[start:stop]
        total = int(counts.sum())
        if total:
            first = np.repeat(np.arange(start, stop), counts)
            second = first + 1 + np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
            a, b = order[first], order[second]
            close = _squared_lengths(points[a] - points[b]) <= limit * limit
            if close.any():
                yield np.minimum(a, b)[close], np.maximum(a, b)[close]
        start = stop


class VerletPairs:
    """Candidate neighbour pairs of the active robots, rebuilt only when needed."""

    def __init__(self, cutoff: float, skin: float):
        if not (cutoff > 0 and skin >= 0):
            raise ValueError("cutoff must be > 0 and skin >= 0")
        self.cutoff = float(cutoff)
        self.skin = float(skin)
        self.i = np.empty(0, dtype=np.intp)
        self.j = np.empty(0, dtype=np.intp)
        self._reference: np.ndarray | None = None  # positions at the last build
        self._members: np.ndarray | None = None  # robot indices the list was built for
        self.builds = 0
        # largest_move(positions, reference) -> the largest distance between their rows, the
        # floats of update's own numpy check: a compiled one a stepper may install (planar)
        self.largest_move = None
        # close_pairs' sweep compiled (engine.measure_kernels.close_pairs): a stepper may install it
        self.compiled_sweep = None

    @property
    def reference_positions(self) -> np.ndarray | None:
        """Positions of the members at the last build (read-only; None before a build)."""
        return self._reference

    def invalidate(self) -> None:
        """Force a rebuild at the next :meth:`update` (robots joined, left or jumped)."""
        self._reference = None

    def update(self, positions: np.ndarray, members: np.ndarray | None = None, margin: float = 0.0) -> None:
        """Make sure the list holds every pair of ``members`` (indices into ``positions``; None:
        every row, in order) within ``cutoff``.

        ``margin`` is how far any robot may still move before the list is used next
        (for example max speed x step, covering the RK4 stages of the coming step).
        """
        if self._reference is not None:
            if self.largest_move is not None and members is None and positions.shape == self._reference.shape:
                worst = self.largest_move(positions, self._reference)
            else:
                moved = (positions if members is None else positions[members]) - self._reference
                # ndarray methods and math.sqrt: np.max's and np.sqrt's results without their dispatch
                worst = math.sqrt(float(np.einsum("ij,ij->i", moved, moved).max())) if len(moved) else 0.0
            if worst + margin <= 0.5 * self.skin:
                return
        self._build(positions, np.arange(len(positions)) if members is None else members)

    def _build(self, positions: np.ndarray, members: np.ndarray) -> None:
        self.builds += 1
        self._members = members.copy()
        self._reference = _read_only(positions[members].copy())
        if len(members) < 2:
            self.i = np.empty(0, dtype=np.intp)
            self.j = np.empty(0, dtype=np.intp)
            return
        first, second = close_pairs(self._reference, self.cutoff + self.skin, self.compiled_sweep)
        lo, hi = members[first], members[second]  # i < j: kept by increasing members
        if not (members[1:] > members[:-1]).all():  # members given out of order: each pair as (smaller, larger)
            lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        # (i, j) sorted lexicographically as one key i * span + j: a plain sort of unique integers,
        # a third of np.lexsort's time on two columns
        span = int(members.max()) + 1
        key = lo * span
        key += hi
        key.sort()
        self.i = key // span
        self.j = key - self.i * span

    # FMU state: the list is part of the state so a replay sums in the same order.
    def get_state(self) -> dict:
        return {
            "i": self.i.copy(),
            "j": self.j.copy(),
            "reference": None if self._reference is None else self._reference.copy(),
            "members": None if self._members is None else self._members.copy(),
            "builds": self.builds,
        }

    def set_state(self, state: dict) -> None:
        self.i = state["i"].copy()
        self.j = state["j"].copy()
        self._reference = None if state["reference"] is None else _read_only(state["reference"].copy())
        self._members = None if state["members"] is None else state["members"].copy()
        self.builds = state["builds"]


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)  # handed out as reference_positions: made read-only once, not per access
    return array


def nearest_spacing(positions: np.ndarray, pairs: VerletPairs | None = None, pair_distance2=None) -> float:
    """Smallest distance between any two of ``positions`` (inf for fewer than two).

    With ``pairs`` (a list up to date for these positions, indices into them) the minimum
    over its pairs is exact whenever it is below the cutoff, since every closer pair is in
    the list; only otherwise is the nearest pair searched for (:func:`nearest_pair_distance`).
    ``pair_distance2``: the pairs' squared distances, when the caller has them already.
    """
    if len(positions) < 2:
        return float("inf")
    if pairs is not None and len(pairs.i):
        if pair_distance2 is None:
            dx = positions[pairs.i] - positions[pairs.j]
            pair_distance2 = np.einsum("pk,pk->p", dx, dx)
        nearest = math.sqrt(float(pair_distance2.min()))
        if nearest < pairs.cutoff:
            return nearest
    return nearest_pair_distance(positions, pairs.cutoff if pairs is not None else None)


def nearest_pair_distance(positions: np.ndarray, start: float | None = None) -> float:
    """The smallest distance between two of ``positions`` (inf for fewer than two): the closest
    pair of :func:`close_pair_blocks` within a radius doubled from ``start`` (default: the
    bounding box's size over N^(1/dim)) until a pair is within it - exact, since every pair
    closer than the radius is found. A radius under twice the nearest distance holds few robots
    unless they are clustered (groups far apart): when the sweep would compare more than
    _SWEEP_CANDIDATES_PER_ROW pairs per robot, cKDTree's nearest neighbours answer instead."""
    n, dim = positions.shape
    if n < 2:
        return math.inf
    span = float(np.max(np.ptp(positions, axis=0)))
    if not math.isfinite(span):
        raise ValueError("positions must be finite")
    if span == 0.0:
        return 0.0
    radius = start if start is not None and start > 0 else span / n ** (1.0 / dim)
    while True:
        order, after = _sweep(positions, radius)
        if _tree_is_cheaper(after):
            from scipy.spatial import cKDTree  # clustered robots: the tree, whose import is then a small part

            return float(cKDTree(positions).query(positions, k=2)[0][:, 1].min())
        nearest2 = [float(_squared_lengths(positions[i] - positions[j]).min())
                    for i, j in _blocks(positions, radius, order, after)]
        if nearest2:
            return math.sqrt(min(nearest2))
        radius *= 2.0


def _squared_lengths(rows: np.ndarray) -> np.ndarray:
    """Each row's squared length, its squares added first to last: cKDTree's own sums (einsum's
    order differs in the last bit for some rows), so the distances are the tree's to the bit."""
    total = rows[:, 0] * rows[:, 0]
    for k in range(1, rows.shape[1]):
        total += rows[:, k] * rows[:, k]
    return total
