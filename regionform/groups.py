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

from .controller import Gains, control, reference_velocity, region_terms, spacing_terms
from .errors import ScenarioError
from .paths import PATHS, make_path
from .regions import SHAPES, make_region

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

    def references(self, t: float):
        """x_o, x_o', x_o'' of every group at time t, each (G, dim)."""
        rows = [path(t) for path in self.paths]
        return tuple(np.array([row[k] for row in rows]) for k in range(3))

    def robot_gains(self, gid: np.ndarray, adapt: bool) -> Gains:
        """Gains with one row per robot (``gid``: group of each row), shaped to broadcast in
        controller.region_terms / reference_velocity / control. kij and r there are unused
        (pairs carry their own, :meth:`pair_constants`)."""
        return Gains(Ks=self.Ks[gid], kp=self.kp[gid, None], kij=float("nan"), kl=self.kl[gid],
                     alpha=self.alpha[gid, None], gamma=self.gamma[gid, None], r=float("nan"),
                     adaptation_gain=self.adaptation_gain[gid], adapt=adapt)

    def pair_constants(self, gid: np.ndarray, pi: np.ndarray, pj: np.ndarray):
        """r_ij and k_ij per pair: the group's own inside a group, the inter-group ones across."""
        a, b = gid[pi], gid[pj]
        same = a == b
        return np.where(same, self.r[a], self.inter_r), np.where(same, self.kij[a], self.inter_kij)

    def evaluate(self, pos: np.ndarray, gid: np.ndarray, xo: np.ndarray, layout=None):
        """f (n, M_max), grad (n, M_max, dim), hess (n, M_max, dim, dim) of every robot's own
        group region (eqs. 3, 8), padded with inactive objectives. ``layout`` (group_rhs's
        cache) supplies the rows of each group and the constant Hessians."""
        n, dim = pos.shape
        m = self.max_objectives
        f = np.full((n, m), PADDED_OBJECTIVE)
        grad = np.zeros((n, m, dim))
        hess = None if layout is None else layout.hess
        if hess is None:
            hess = np.zeros((n, m, dim, dim))
        for g, region in enumerate(self.regions):  # over groups, not robots
            rows = np.flatnonzero(gid == g) if layout is None else layout.rows[g]
            if not len(rows):
                continue
            k = region.n_objectives
            if layout is None:
                f[rows, :k], grad[rows, :k], hess[rows, :k] = region.evaluate(pos[rows], xo[g])
            else:
                f[rows, :k], grad[rows, :k], _ = region.evaluate(pos[rows], xo[g])
        return f, grad, hess

    def distance(self, pos: np.ndarray, gid: np.ndarray, xo: np.ndarray) -> np.ndarray:
        """(n,) distance of every robot to its own group's region (0 inside)."""
        out = np.zeros(len(pos))
        for g, region in enumerate(self.regions):
            rows = np.flatnonzero(gid == g)
            if len(rows):
                out[rows] = region.distance(pos[rows], xo[g])
        return out


# ----------------------------------------------------------------------------- the controller

def pair_spacing_terms(pos, vel, pi, pj, r_pair, k_pair, n):
    """drho (eqs. 9, 13) and drho' (eqs. 33-34) with per-pair r_ij and k_ij.

    g_ij = r_ij^2 - |x_i - x_j|^2; robot i gets k_ij max(0, g_ij) (-2 dx_ij), robot j the
    opposite (eq. 11): symmetric constants keep the forces of a pair opposite and equal.
    """
    return spacing_terms(pos, vel, pi, pj, r_pair, k_pair, n)


class _Layout:
    """What group_rhs derives from who is active and from the pair list, kept between calls
    (numpy here is bound by its call count, not by N). Keys are the arrays themselves, held
    so that ``is`` cannot match a recycled id; the values depend on nothing else."""

    def __init__(self, groups, members, all_active, adapt):
        self.members = members
        self.gid = groups.group_of if all_active else groups.group_of[members]
        self.rows = [np.flatnonzero(self.gid == g) for g in range(groups.count)]
        self.gains = groups.robot_gains(self.gid, adapt)
        n, m, dim = len(self.gid), groups.max_objectives, groups.regions[0].dim
        self.hess = np.zeros((n, m, dim, dim))
        for g, region in enumerate(groups.regions):  # constant Hessians (every objective is quadratic)
            self.hess[self.rows[g], : region.n_objectives] = region.evaluate(np.zeros((1, dim)), np.zeros(dim))[2][0]
        self.hess.setflags(write=False)
        self.pair_i = None
        self.pair_j = None
        self.pair_r = self.pair_k = None

    def pair_constants(self, groups, pi, pj):
        if pi is not self.pair_i or pj is not self.pair_j:
            self.pair_i, self.pair_j = pi, pj
            self.pair_r, self.pair_k = groups.pair_constants(self.gid, pi, pj)
        return self.pair_r, self.pair_k


def _layout(engine) -> _Layout:
    layout = getattr(engine, "_group_layout", None)
    if layout is None or layout.members is not engine._members:
        layout = _Layout(engine.groups, engine._members, engine._all_active, engine.gains.adapt)
        engine._group_layout = layout
    return layout


def local_groups(engine) -> np.ndarray:
    """Group of each active robot, in the order of the engine's active arrays."""
    return _layout(engine).gid


def group_rhs(engine, t, q, v, theta_hat, theta, details=False):
    """Engine._rhs for a grouped swarm: eqs. 8-20 with each robot's own group's x_o, region and
    gains, and per-pair r_ij, k_ij (docs/groups.md)."""
    groups, dim = engine.groups, engine.dim
    layout = _layout(engine)
    gid, gains = layout.gid, layout.gains
    xo, vo, ao = groups.references(t)
    pos, vel = q[:, :dim], v[:, :dim]
    f, grad, hess = groups.evaluate(pos, gid, xo, layout)
    vo_i, ao_i = vo[gid], ao[gid]
    dxi, dxi_dot = region_terms(f, grad, hess, gains.kl, vel - vo_i)
    r_pair, k_pair = layout.pair_constants(groups, engine.pairs.i, engine.pairs.j)
    drho, drho_dot = pair_spacing_terms(pos, vel, engine.pairs.i, engine.pairs.j, r_pair, k_pair, len(q))
    xr_dot, xr_ddot = reference_velocity(vo_i, ao_i, dxi, dxi_dot, drho, drho_dot, gains.alpha, gains.gamma,
                                         engine.dof)
    s, u, theta_hat_dot = control(engine.model, q, v, theta_hat, xr_dot, xr_ddot, dxi, drho, gains)
    if details:
        return {"f": f, "s": s, "u": u, "xo": xo, "vo": vo, "gid": gid, "dxi": dxi, "drho": drho,
                "dxi_dot": dxi_dot, "drho_dot": drho_dot, "xr_dot": xr_dot, "xr_ddot": xr_ddot, "gains": gains,
                "r_pair": r_pair, "k_pair": k_pair}
    return v, engine.model.accel(q, v, u, theta), theta_hat_dot


def group_lyapunov(engine, q, theta, theta_hat, d) -> float:
    """V of eq. 22 with per-robot gains and per-pair constants (``d``: group_rhs details):

    V = sum_i 1/2 s_i^T M s_i + sum_i 1/2 dtheta_i^T L_i^-1 dtheta_i
      + sum_i 1/2 alpha_i kp_i sum_l k_il max(0, f_il)^2
      + sum_pairs 1/2 gamma kp k_ij max(0, r_ij^2 - |x_i - x_j|^2)^2.
    """
    gains = d["gains"]
    dim = engine.dim
    dtheta = theta - theta_hat
    inv_l = 1.0 / gains.adaptation_gain if gains.adapt else np.ones_like(gains.adaptation_gain)
    kinetic = float(np.sum(engine.model.kinetic(q, d["s"], theta)))
    estimate = 0.5 * float(np.sum(dtheta * dtheta * inv_l))
    region = 0.5 * float(np.sum(gains.alpha * gains.kp * gains.kl * np.maximum(d["f"], 0.0) ** 2))
    pos = q[:, :dim]
    pi, pj = engine.pairs.i, engine.pairs.j
    dx = pos[pi] - pos[pj]
    g = d["r_pair"] ** 2 - np.einsum("pk,pk->p", dx, dx)
    weight = (gains.gamma * gains.kp)[pi, 0] * d["k_pair"]
    spacing = 0.5 * float(np.sum(weight * np.maximum(g, 0.0) ** 2))
    return kinetic + estimate + region + spacing


def inter_group_rate(engine, q, d) -> float:
    """The term unequal group velocities add to dV/dt (docs/groups.md):

    E = -2 gamma kp sum_{pairs of different groups} k_ij max(0, g_ij) (x_i - x_j).(x_o,a' - x_o,b').
    """
    gains, gid, vo = d["gains"], d["gid"], d["vo"]
    pos = q[:, : engine.dim]
    pi, pj = engine.pairs.i, engine.pairs.j
    dx = pos[pi] - pos[pj]
    g = d["r_pair"] ** 2 - np.einsum("pk,pk->p", dx, dx)
    across = (gid[pi] != gid[pj]) & (g > 0.0)
    weight = (gains.gamma * gains.kp)[pi, 0] * d["k_pair"]
    relative = vo[gid[pi]] - vo[gid[pj]]
    return float(-2.0 * np.sum((weight * g)[across] * np.einsum("pk,pk->p", dx[across], relative[across])))


def group_measure(engine, q, v, th, theta) -> dict:
    """Engine.measure() of a grouped swarm; max_violation and n_inside use each robot's own region."""
    from .neighbours import nearest_spacing

    d = group_rhs(engine, engine.time, q, v, th, theta, details=True)
    pos = q[:, : engine.dim]
    distance = engine.groups.distance(pos, d["gid"], d["xo"])
    return {
        "V": group_lyapunov(engine, q, theta, th, d),
        "max_violation": float(distance.max()),
        "min_spacing": nearest_spacing(pos, engine.pairs),
        "n_inside": int(np.count_nonzero(np.all(d["f"] <= 0.0, axis=1))),
        "n_active": len(q),
        "inter_group_rate": inter_group_rate(engine, q, d),
    }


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
