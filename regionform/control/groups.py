"""Several groups in one swarm (docs/groups.md).

A scenario's ``[[groups]]`` split the robots into groups, each following its own region along
its own path with its own gains. Pairs inside group a use r_a and k_a; pairs of different
groups keep ``controller.inter_group_r`` with ``controller.inter_group_kij``. Both constants
are symmetric per pair (r_ij = r_ji, k_ij = k_ji), so the spacing potential of eq. 22 keeps
its form; what changes in dV/dt is worked out in docs/groups.md.

Regions of different groups may have different numbers of objectives: every robot's arrays
are padded to the largest M with inactive objectives (f = -1, gradient and k_l zero), which
contribute nothing to eq. 8 and count as satisfied.

Everything here is vectorised over robots; the only loops run over groups. The [[groups]]
tables of scenario files are read by regionform.scenario.groups.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import RegionformError
from ..motion.frames import RegionFrames
from .controller import Gains, region_terms, spacing_terms
from .swarm import Forcing, OneGroup

PADDED_OBJECTIVE = -1.0  # f of a padding objective: inactive (max(0, f) = 0) and satisfied (f <= 0)


@dataclass(frozen=True, eq=False)
class SwarmGroups:
    """The groups of a scenario. Per-group arrays have one row per group, in file order."""

    names: tuple[str, ...]
    group_of: np.ndarray        # (N,) group index (0-based) of every robot
    regions: tuple              # regions.Region per group
    paths: tuple                # paths.Path per group
    Ks: np.ndarray              # (G, dof)
    kp: np.ndarray              # (G,)
    kij: np.ndarray             # (G,) k_ij of pairs inside the group
    alpha: np.ndarray           # (G,)
    gamma: np.ndarray           # (G,)
    r: np.ndarray               # (G,) minimum distance inside the group
    kl: np.ndarray              # (G, M_max), zero beyond the group region's objectives
    adaptation_gain: np.ndarray  # (G, p)
    inter_r: float              # minimum distance between robots of different groups
    inter_kij: float

    @property
    def count(self) -> int:
        return len(self.names)

    @property
    def max_objectives(self) -> int:
        return self.kl.shape[1]

    def members(self, g: int) -> np.ndarray:
        """0-based robots of group ``g``."""
        return np.flatnonzero(self.group_of == g)

    def robot_gains(self, gid: np.ndarray, adapt: bool) -> Gains:
        """Gains with one row per robot (``gid``: group of each row), shaped to broadcast in
        controller.region_terms / reference_velocity / control. kij and r there are unused
        (pairs carry their own, :meth:`pair_constants`)."""
        return Gains(Ks=self.Ks[gid], kp=self.kp[gid, None], kij=float("nan"), kl=self.kl[gid],
                     alpha=self.alpha[gid, None], gamma=self.gamma[gid, None], r=float("nan"),
                     adaptation_gain=self.adaptation_gain[gid], adapt=adapt)

    def group_gains(self, g: int, adapt: bool) -> Gains:
        """The gains of group ``g`` alone (its own kl, without the padding)."""
        k = self.regions[g].n_objectives
        return Gains(Ks=self.Ks[g], kp=float(self.kp[g]), kij=float(self.kij[g]), kl=self.kl[g, :k],
                     alpha=float(self.alpha[g]), gamma=float(self.gamma[g]), r=float(self.r[g]),
                     adaptation_gain=self.adaptation_gain[g], adapt=adapt)

    def pair_constants(self, gid: np.ndarray, pi: np.ndarray, pj: np.ndarray):
        """r_ij and k_ij per pair: the group's own inside a group, the inter-group ones across."""
        a, b = gid[pi], gid[pj]
        same = a == b
        return np.where(same, self.r[a], self.inter_r), np.where(same, self.kij[a], self.inter_kij)

    def structure(self, dim: int, adapt: bool, path) -> SeveralGroups:
        """The swarm structure (regionform.control.swarm) of these groups, for one engine."""
        return SeveralGroups(self, dim, adapt, path)


# ----------------------------------------------------------------------------- the swarm structure

def pair_spacing_terms(pos, vel, pi, pj, r_pair, k_pair, n):
    """drho (eqs. 9, 13) and drho' (eqs. 33-34) with per-pair r_ij and k_ij.

    g_ij = r_ij^2 - |x_i - x_j|^2; robot i gets k_ij max(0, g_ij) (-2 dx_ij), robot j the
    opposite (eq. 11): symmetric constants keep the forces of a pair opposite and equal.
    """
    return spacing_terms(pos, vel, pi, pj, r_pair, k_pair, n)


class SeveralGroups:
    """Several groups as one swarm structure (regionform.control.swarm): a composition of one-group
    structures (each group's region, path and gains), with per-pair r_ij, k_ij across them.

    Each group evaluates its own region on its own robots; the region force and everything
    after it run once over all robots with one row of gains per robot, the arrays padded to
    the largest number of objectives (docs/groups.md).
    """

    uniform = False
    motion = None
    moving = False
    host_moves_region = False

    def __init__(self, groups: SwarmGroups, dim: int, adapt: bool, path):
        self.groups = groups
        self.dim = dim
        self.adapt = adapt
        self.path = path  # the scenario's [path] (the first group's by default): Engine.reference
        self.members = tuple(
            OneGroup(region, RegionFrames(group_path, None, dim), groups.group_gains(g, adapt))
            for g, (region, group_path) in enumerate(zip(groups.regions, groups.paths)))
        self._view = None
        self._lines = _line_constants(groups.paths, dim)

    def view(self, members, all_active) -> _GroupsView:
        """The structure for these active robots, kept while they stay the same (numpy here is
        bound by its call count, not by N)."""
        if self._view is None or self._view.members is not members:
            self._view = _GroupsView(self, members, all_active)
        return self._view

    def reference(self, t: float):
        return self.path(t)

    def references(self, t: float):
        """x_o, x_o', x_o'' of every group at time t, each (G, dim): each group's path(t)."""
        if self._lines is not None:  # x_o = start + t v, the lines' own formula, for all groups at once
            start, velocity = self._lines
            return start + t * velocity, velocity.copy(), np.zeros(velocity.shape)
        rows = [group.reference(t) for group in self.members]
        return tuple(np.array([row[k] for row in rows]) for k in range(3))

    def reference_samples(self, times):
        """x_o, x_o', x_o'' of every group at an array of times, each times.shape + (G, dim):
        each group's RegionFrames.reference_samples, stacked on the next-to-last axis."""
        times = np.asarray(times, dtype=float)
        if self._lines is not None:
            start, velocity = self._lines
            xo = start + times[..., None, None] * velocity
            vo = np.empty(xo.shape)
            vo[...] = velocity  # filled, not np.broadcast_to: a tenth of its cost at a few steps
            return xo, vo, np.zeros(xo.shape)
        samples = [group.frames.reference_samples(times) for group in self.members]
        xo, vo, ao = (np.empty(times.shape + (len(samples), self.dim)) for _ in range(3))
        for g, sample in enumerate(samples):  # over groups, not times
            xo[..., g, :], vo[..., g, :], ao[..., g, :] = sample
        return xo, vo, ao

    def rise_bound(self, t, pos, pairs, measure) -> float:
        """max(0, E): groups moving apart or together (docs/groups.md)."""
        return max(0.0, measure()["inter_group_rate"])

    def set_external_reference(self, time, enabled, position=None, velocity=None, acceleration=None) -> None:
        if enabled:
            raise RegionformError("an external region reference cannot steer [[groups]]: each group follows its path")

    def set_external_motion(self, time, enabled, **inputs) -> None:
        if enabled:
            raise RegionformError("an external region motion cannot turn [[groups]]: each group has its own region")

    def check_step(self, t, interval) -> None:
        pass

    def frame_state(self) -> tuple:
        return None, None

    def set_frame_state(self, external, external_motion) -> None:
        pass


def _line_constants(paths, dim: int):
    """(starts (G, dim), velocities (G, dim)) when every group's path is a ``line`` or ``static``
    one (x_o = start + t v, x_o'' = 0), else None."""
    if not all(path.kind in ("line", "static") for path in paths):
        return None
    params = [path.params for path in paths]
    starts = [p["start"] if path.kind == "line" else p["position"] for path, p in zip(paths, params)]
    velocities = [p["velocity"] if path.kind == "line" else [0.0] * dim for path, p in zip(paths, params)]
    return np.array(starts, dtype=float).reshape(-1, dim), np.array(velocities, dtype=float).reshape(-1, dim)


class _GroupsView:
    """SeveralGroups for one set of active robots: what derives from who is active and from the
    pair list, kept between calls. Keys are the arrays themselves, held so that ``is`` cannot
    match a recycled id; the values depend on nothing else."""

    def __init__(self, structure: SeveralGroups, members, all_active):
        groups = structure.groups
        self.structure = structure
        self.dim = structure.dim
        self.members = members
        self.gid = groups.group_of if all_active else groups.group_of[members]
        self.rows = [np.flatnonzero(self.gid == g) for g in range(groups.count)]
        self.gains = groups.robot_gains(self.gid, structure.adapt)
        n, m, dim = len(self.gid), groups.max_objectives, structure.dim
        self.hess = np.zeros((n, m, dim, dim))
        for g, region in enumerate(groups.regions):  # constant Hessians (every objective is quadratic)
            self.hess[self.rows[g], : region.n_objectives] = region.evaluate(np.zeros((1, dim)), np.zeros(dim))[2][0]
        self.hess.setflags(write=False)
        self.pair_i = None
        self.pair_j = None
        self.pair_r = self.pair_k = None
        self._weight_of = (None, None, None)  # (pairs i, k_ij, weights) of the last pair_weight

    def forcing(self, t, pos, vel) -> Forcing:
        """Each robot's own group's x_o and region (eqs. 3, 8, 31-32), padded with inactive objectives."""
        xo, vo, ao = self.structure.references(t)
        n, dim = pos.shape
        f = np.full((n, self.structure.groups.max_objectives), PADDED_OBJECTIVE)
        grad = np.zeros(f.shape + (dim,))
        for g, group in enumerate(self.structure.members):  # over groups, not robots
            rows = self.rows[g]
            if len(rows):
                k = group.region.n_objectives
                f[rows, :k], grad[rows, :k], _ = group.region.evaluate(pos[rows], xo[g])
        vo_i, ao_i = vo[self.gid], ao[self.gid]
        dxi, dxi_dot = region_terms(f, grad, self.hess, self.gains.kl, vel - vo_i)
        return Forcing(f, dxi, dxi_dot, vo_i, ao_i, xo, vo, None, ())

    def pair_constants(self, pi, pj):
        """r_ij and k_ij per pair: the group's own inside a group, the inter-group ones across."""
        if pi is not self.pair_i or pj is not self.pair_j:
            self.pair_i, self.pair_j = pi, pj
            self.pair_r, self.pair_k = self.structure.groups.pair_constants(self.gid, pi, pj)
        return self.pair_r, self.pair_k

    def pair_weight(self, pi, k_pair):
        """gamma kp k_ij per pair (kp gamma is the same in every group, docs/groups.md); kept
        while the pairs and their k_ij are the same arrays (V and inter_group_rate both ask)."""
        if pi is not self._weight_of[0] or k_pair is not self._weight_of[1]:
            self._weight_of = (pi, k_pair, (self.gains.gamma * self.gains.kp)[pi, 0] * k_pair)
        return self._weight_of[2]

    def max_violation(self, pos, details) -> float:
        """Each robot's distance to its own group's region (0 inside)."""
        out = np.zeros(len(pos))
        for g, region in enumerate(self.structure.groups.regions):
            rows = self.rows[g]
            if len(rows):
                out[rows] = region.distance(pos[rows], details["xo"][g])
        return float(out.max())

    def extra_metrics(self, pos, pairs, details) -> dict:
        return {"inter_group_rate": self.inter_group_rate(pos, pairs, details)}

    def inter_group_rate(self, pos, pairs, details) -> float:
        """The term unequal group velocities add to dV/dt (docs/groups.md):

        E = -2 gamma kp sum_{pairs of different groups} k_ij max(0, g_ij) (x_i - x_j).(x_o,a' - x_o,b').
        """
        gid, vo = self.gid, details["vo"]
        pi, pj = pairs.i, pairs.j
        if "pair_g" in details:  # swarm_metrics' own dx and g of these pairs
            dx, g = details["pair_dx"], details["pair_g"]
        else:
            dx = pos[pi] - pos[pj]
            g = details["r_pair"] ** 2 - np.einsum("pk,pk->p", dx, dx)
        across = (gid[pi] != gid[pj]) & (g > 0.0)
        weight = self.pair_weight(pi, details["k_pair"])
        relative = vo[gid[pi]] - vo[gid[pj]]
        return float(-2.0 * ((weight * g)[across] * np.einsum("pk,pk->p", dx[across], relative[across])).sum())


def separation(positions: np.ndarray, group_of: np.ndarray) -> tuple[float, float]:
    """(smallest distance inside any group, smallest distance across groups) of (N, dim)
    positions, inf where there is no such pair. All pairs: for tests and reports."""
    if len(positions) < 2:
        return math.inf, math.inf
    from scipy.spatial.distance import pdist  # here: for tests and reports, not at start-up

    d = pdist(positions)
    i, j = np.triu_indices(len(positions), 1)  # pdist's pair order
    same = group_of[i] == group_of[j]
    return (float(d[same].min()) if same.any() else math.inf, float(d[~same].min()) if (~same).any() else math.inf)
