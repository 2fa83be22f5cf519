"""Several groups in one swarm (docs/groups.md).

A scenario's ``[[groups]]`` split the robots into groups, each following its own region along
its own path with its own gains. Pairs inside group a use r_a and k_a; pairs of different
groups keep ``controller.inter_group_r`` with ``controller.inter_group_kij``. Both constants
are symmetric per pair (r_ij = r_ji, k_ij = k_ji), so the spacing potential of eq. 22 keeps
its form; what changes in dV/dt is worked out in docs/groups.md.

Regions of different groups may have different numbers of objectives: every robot's arrays
are padded to the largest M with inactive objectives (f = -1, gradient and k_l zero), which
contribute nothing to eq. 8 and count as satisfied.

Everything here is vectorised over robots; the only loops run over groups.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .controller import Gains, region_terms, spacing_terms
from .errors import RegionformError, ScenarioError
from .frames import RegionFrames
from .paths import PATHS, make_path
from .regions import SHAPES, make_region
from .swarm import Forcing, OneGroup

GROUP_KEYS = ("name", "robots", "count", "region", "path", "controller", "initial")
GROUP_GAIN_KEYS = ("Ks", "kp", "kij", "kl", "alpha", "gamma", "r", "adaptation_gain")
INTER_GROUP_KEYS = ("inter_group_r", "inter_group_kij")
PADDED_OBJECTIVE = -1.0  # f of a padding objective: inactive (max(0, f) = 0) and satisfied (f <= 0)
# kp gamma must agree between groups to this relative tolerance (the pair weight of V, docs/groups.md)
WEIGHT_TOLERANCE = 1e-12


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
        """The swarm structure (regionform.swarm) of these groups, for one engine."""
        return SeveralGroups(self, dim, adapt, path)


# ----------------------------------------------------------------------------- the swarm structure

def pair_spacing_terms(pos, vel, pi, pj, r_pair, k_pair, n):
    """drho (eqs. 9, 13) and drho' (eqs. 33-34) with per-pair r_ij and k_ij.

    g_ij = r_ij^2 - |x_i - x_j|^2; robot i gets k_ij max(0, g_ij) (-2 dx_ij), robot j the
    opposite (eq. 11): symmetric constants keep the forces of a pair opposite and equal.
    """
    return spacing_terms(pos, vel, pi, pj, r_pair, k_pair, n)


class SeveralGroups:
    """Several groups as one swarm structure (regionform.swarm): a composition of one-group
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

    def view(self, members, all_active) -> _GroupsView:
        """The structure for these active robots, kept while they stay the same (numpy here is
        bound by its call count, not by N)."""
        if self._view is None or self._view.members is not members:
            self._view = _GroupsView(self, members, all_active)
        return self._view

    def reference(self, t: float):
        return self.path(t)

    def references(self, t: float):
        """x_o, x_o', x_o'' of every group at time t, each (G, dim)."""
        rows = [group.reference(t) for group in self.members]
        return tuple(np.array([row[k] for row in rows]) for k in range(3))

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
        """gamma kp k_ij per pair (kp gamma is the same in every group, docs/groups.md)."""
        return (self.gains.gamma * self.gains.kp)[pi, 0] * k_pair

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
        dx = pos[pi] - pos[pj]
        g = details["r_pair"] ** 2 - np.einsum("pk,pk->p", dx, dx)
        across = (gid[pi] != gid[pj]) & (g > 0.0)
        weight = self.pair_weight(pi, details["k_pair"])
        relative = vo[gid[pi]] - vo[gid[pj]]
        return float(-2.0 * np.sum((weight * g)[across] * np.einsum("pk,pk->p", dx[across], relative[across])))


# ----------------------------------------------------------------------------- scenario files

def default_sections(doc: Mapping) -> Mapping:
    """With [[groups]] and no top-level [region] / [path], those default to the first group's,
    so that everything reading Scenario.region / Scenario.path (plots, warnings) still works."""
    groups = doc.get("groups")
    if not isinstance(groups, list) or not groups or not isinstance(groups[0], Mapping):
        return doc
    first = groups[0]
    extra = {key: first[key] for key in ("region", "path") if key not in doc and isinstance(first.get(key), Mapping)}
    return {**doc, **extra} if extra else doc


def default_initial(doc: Mapping):
    """robots.initial may be left out when every group gives its own ``initial``: the whole
    swarm's start is then only a placeholder (a grid), overwritten group by group."""
    groups = doc.get("groups")
    if isinstance(groups, list) and groups and all(isinstance(t, Mapping) and "initial" in t for t in groups):
        return {"kind": "grid"}
    return None


def _robot_range(chk, value, key, n):
    """1-based robots as a list [1, 2, 5] or a range "1-12" (also "1..12"), returned 0-based."""
    if isinstance(value, str):
        match = re.fullmatch(r"\s*(\d+)\s*(?:-|\.\.)\s*(\d+)\s*", value)
        if not match:
            chk.fail(key, f"expected a list of robot numbers or a range such as \"1-12\", got {value!r}")
        first, last = int(match.group(1)), int(match.group(2))
        if not 1 <= first <= last <= n:
            chk.fail(key, f"range {value!r} must satisfy 1 <= first <= last <= {n} (robots.count)")
        return tuple(range(first - 1, last))
    return chk.robots(value, key, n)


def _compact(robots) -> str | list[int]:
    """A group's robots for Scenario.raw: "a-b" when consecutive, else the 1-based list."""
    ones = [i + 1 for i in robots]
    return f"{ones[0]}-{ones[-1]}" if ones == list(range(ones[0], ones[-1] + 1)) else ones


def _membership(chk, tables, n):
    """(N,) group index per robot from robots = ... or count = ... (never mixed)."""
    by_count = ["count" in t for t in tables]
    by_list = ["robots" in t for t in tables]
    for k, t in enumerate(tables):
        if "count" in t and "robots" in t:
            chk.fail(f"groups[{k + 1}].count", "give either robots or count, not both")
        if "count" not in t and "robots" not in t:
            chk.fail(f"groups[{k + 1}].robots", "missing required key (robots = \"1-12\" or [..], or count = ..)")
    if any(by_count) and any(by_list):
        k = by_count.index(not by_count[0]) if by_count[0] else by_count.index(True)
        chk.fail(f"groups[{k + 1}]", "every group uses robots = .. or every group uses count = ..; not a mix")
    group_of = np.full(n, -1)
    if all(by_count):
        counts = [chk.integer(t["count"], f"groups[{k + 1}].count", 1, n) for k, t in enumerate(tables)]
        if sum(counts) != n:
            chk.fail(f"groups[{len(tables)}].count", f"the counts add up to {sum(counts)}, not robots.count = {n}")
        group_of = np.repeat(np.arange(len(tables)), counts)
    else:
        for k, t in enumerate(tables):  # over groups
            key = f"groups[{k + 1}].robots"
            rows = np.array(_robot_range(chk, t["robots"], key, n), dtype=int)
            taken = rows[group_of[rows] >= 0]
            if taken.size:
                chk.fail(key, f"robot {taken[0] + 1} is already in group {group_of[taken[0]] + 1}")
            group_of[rows] = k
        missing = np.flatnonzero(group_of < 0)
        if missing.size:
            chk.fail("groups", f"robot {missing[0] + 1} is in no group (the groups must partition robots.count)")
    return group_of


def _group_gains(chk, table, prefix, top, top_raw, n_objectives, dof, p, adapt):
    """The group's gains: top-level values overridden by its [groups.controller] table."""
    ctl = chk.table(table.get("controller"), f"{prefix}.controller", GROUP_GAIN_KEYS)
    key = f"{prefix}.controller"
    out = {k: chk.number(ctl, k, key, top[k], positive=True) for k in ("kp", "kij", "alpha", "gamma", "r")}
    out["Ks"] = chk.per_item(ctl.get("Ks", top["Ks"]), f"{key}.Ks", dof, "degree of freedom")
    out["adaptation_gain"] = chk.per_item(ctl.get("adaptation_gain", top["adaptation_gain"]),
                                          f"{key}.adaptation_gain", p, "parameter", strict=adapt)
    if "kl" in ctl:
        out["kl"] = chk.per_item(ctl["kl"], f"{key}.kl", n_objectives, "objective of the group's region")
    elif not isinstance(top_raw["kl"], list):
        out["kl"] = np.full(n_objectives, float(top_raw["kl"]))
    elif len(top_raw["kl"]) == n_objectives:
        out["kl"] = np.asarray(top_raw["kl"], dtype=float)
    else:
        chk.fail(f"{key}.kl", f"missing: controller.kl lists {len(top_raw['kl'])} values, this group's region "
                              f"has {n_objectives} objectives")
    raw = {k: (v.tolist() if _listed(ctl.get(k)) else float(v[0])) if isinstance(v, np.ndarray) else v
           for k, v in out.items() if k in ctl}
    return out, raw


def _listed(value) -> bool:
    return isinstance(value, (list, tuple))


def parse_groups(chk, doc, *, n, model, theta, gains, raw_controller, start_time, seed, base_dir, positions):
    """Validate [[groups]] (and controller.inter_group_*): SwarmGroups, the raw tables, and the
    start positions with each group's own ``initial`` (if any) written into ``positions``.

    Returns (None, None, []) for a scenario without groups (and refuses inter_group_* keys there).
    """
    from .scenario import _demand_warnings, _factory_section
    from .starts import MIN_SEPARATION, _initial_positions

    ctl = doc.get("controller") if isinstance(doc.get("controller"), Mapping) else {}
    listed = doc.get("groups")
    if listed is None:
        for key in INTER_GROUP_KEYS:
            if key in ctl:
                chk.fail(f"controller.{key}", "only meaningful with [[groups]]")
        return None, None, []
    if not isinstance(listed, list) or not listed:
        chk.fail("groups", "expected one or more [[groups]] tables")
    tables = [chk.table(t, f"groups[{k + 1}]", GROUP_KEYS, required=True) for k, t in enumerate(listed)]
    dim, dof, p = int(model.dim), int(model.dof), theta.shape[1]
    if dof != dim:
        chk.fail("robots.model", f"groups need a model whose coordinates are its position, not {model.name!r}")
    group_of = _membership(chk, tables, n)
    names, regions, paths, per_group, raw_groups, warnings = [], [], [], [], [], []
    for k, table in enumerate(tables):  # over groups
        prefix = f"groups[{k + 1}]"
        name = table.get("name", f"group{k + 1}")
        if not isinstance(name, str) or not name:
            chk.fail(f"{prefix}.name", f"expected a non-empty string, got {name!r}")
        if name in names:
            chk.fail(f"{prefix}.name", f"{name!r} is used by group {names.index(name) + 1} already")
        if "region" not in table:
            chk.fail(f"{prefix}.region", "missing required table (shape = .. plus the shape's keys)")
        region_doc = table["region"]
        if isinstance(region_doc, Mapping) and {"rotation", "scale"} & set(region_doc):
            bad = sorted({"rotation", "scale"} & set(region_doc))[0]
            chk.fail(f"{prefix}.region.{bad}", "rotating / scaling regions are not available for groups yet")
        # keyed under the group, so that errors read groups[2].region.r1
        region, raw_region = _factory_section(chk, {f"{prefix}.region": region_doc}, f"{prefix}.region", "shape",
                                              SHAPES, None, make_region)
        path, raw_path = _factory_section(chk, {f"{prefix}.path": table.get("path")}, f"{prefix}.path", "kind",
                                          PATHS, "static", make_path)
        values, raw_ctl = _group_gains(chk, table, prefix, gains, raw_controller, region.n_objectives, dof, p,
                                       gains["adapt"])
        rows = np.flatnonzero(group_of == k)
        x_start = chk.position(path, start_time, dim)
        raw = {"name": name, "robots": _compact(rows.tolist()), "region": raw_region, "path": raw_path}
        if raw_ctl:
            raw["controller"] = raw_ctl
        if "initial" in table:
            try:
                xy, raw["initial"] = _initial_positions(chk, table["initial"], len(rows), dim, x_start, seed, base_dir)
            except ScenarioError as exc:  # starts.py keys its errors robots.initial...: re-key under the group
                if not str(exc.key or "").startswith("robots.initial"):
                    raise
                chk.fail(prefix + str(exc.key)[len("robots"):], exc.message)
            positions[rows, :dim] = xy
        names.append(name), regions.append(region), paths.append(path), per_group.append(values)
        raw_groups.append(raw)
        warnings += _demand_warnings(region, values["kl"], values["alpha"], positions[rows, :dim], x_start, rows,
                                     f"start ({prefix})")
    weights = np.array([v["kp"] * v["gamma"] for v in per_group])
    off = np.flatnonzero(np.abs(weights - weights[0]) > WEIGHT_TOLERANCE * weights[0])
    if off.size:
        chk.fail(f"groups[{off[0] + 1}].controller.gamma",
                 f"gamma kp must be the same in every group (the pair weight of V, docs/groups.md): group 1 has "
                 f"{weights[0]:g}, this group {weights[off[0]]:g}")
    inter_r = chk.number(ctl, "inter_group_r", "controller", gains["r"], positive=True)
    inter_kij = chk.number(ctl, "inter_group_kij", "controller", gains["kij"], positive=True)
    largest = max(inter_r, max(v["r"] for v in per_group))
    if gains["rN"] <= largest:
        chk.fail("controller.rN", f"must exceed the largest minimum distance of the groups ({largest:g}), got "
                                  f"{gains['rN']:g}: every pair closer than its r_ij must be neighbours (eq. 11)")
    from scipy.spatial import cKDTree

    close = cKDTree(positions[:, :dim]).query_pairs(MIN_SEPARATION, output_type="ndarray")
    if len(close):
        i, j = sorted(close[0])
        chk.fail("groups", f"robots {i + 1} and {j + 1} start on top of each other (groups' starts overlap)")
    m_max = max(r.n_objectives for r in regions)
    kl = np.zeros((len(regions), m_max))
    for k, v in enumerate(per_group):
        kl[k, : len(v["kl"])] = v["kl"]
    stack = {key: np.array([v[key] for v in per_group], dtype=float)
             for key in ("Ks", "kp", "kij", "alpha", "gamma", "r", "adaptation_gain")}
    for array in (*stack.values(), kl, group_of):
        array.setflags(write=False)
    groups = SwarmGroups(names=tuple(names), group_of=group_of, regions=tuple(regions), paths=tuple(paths),
                         kl=kl, inter_r=inter_r, inter_kij=inter_kij, **stack)
    raw_controller.update(inter_group_r=inter_r, inter_group_kij=inter_kij)
    return groups, raw_groups, warnings


def separation(positions: np.ndarray, group_of: np.ndarray) -> tuple[float, float]:
    """(smallest distance inside any group, smallest distance across groups) of (N, dim)
    positions, inf where there is no such pair. All pairs: for tests and reports."""
    from scipy.spatial.distance import pdist

    if len(positions) < 2:
        return math.inf, math.inf
    d = pdist(positions)
    i, j = np.triu_indices(len(positions), 1)  # pdist's pair order
    same = group_of[i] == group_of[j]
    return (float(d[same].min()) if same.any() else math.inf, float(d[~same].min()) if (~same).any() else math.inf)
