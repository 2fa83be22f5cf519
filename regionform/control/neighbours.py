"""Neighbour sets N_i (paper eq. 12): every pair of active robots closer than r_N.

The pair list is a Verlet list: pairs within ``cutoff + skin`` found with scipy's cKDTree
(O(N log N)), kept until some robot has moved more than half the skin since the last
build, so that no pair can cross into ``cutoff`` unseen. Pairs are stored sorted
(i < j, lexicographic): the forces summed over them then come out in the same order
whenever the list was rebuilt, which makes results independent of the rebuild schedule
and FMU state replays bit-identical.
"""

from __future__ import annotations

import math

import numpy as np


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
        from scipy.spatial import cKDTree  # here: a run that builds no pair list (a native FMU's) needs no scipy

        tree = cKDTree(self._reference)
        local = tree.query_pairs(self.cutoff + self.skin, output_type="ndarray").astype(np.intp, copy=False)
        lo, hi = members[local[:, 0]], members[local[:, 1]]  # query_pairs gives i < j: kept by increasing members
        if len(members) > 1 and not (members[1:] > members[:-1]).all():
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
    the list; only otherwise is a tree built. ``pair_distance2``: the pairs' squared distances,
    when the caller has them already.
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
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(positions).query(positions, k=2)
    return float(dist[:, 1].min())
