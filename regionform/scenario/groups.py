"""[[groups]] in scenario files: membership, per-group region, path, gains and starts (docs/groups.md).

Validated into a :class:`~regionform.control.groups.SwarmGroups`, the swarm structure's data. Errors
are keyed under the group: ``groups[2].region.r1``, ``groups[1].controller.kl``.
"""

from __future__ import annotations

import re
from typing import Mapping

import numpy as np

from ..control.groups import SwarmGroups
from ..errors import ScenarioError
from ..geometry.shape_registry import SHAPES, make_region
from ..motion.path_registry import PATHS, make_path
from .checks import demand_warnings, factory_section
from .starts import MIN_SEPARATION, _initial_positions, first_close_pair

GROUP_KEYS = ("name", "robots", "count", "region", "path", "controller", "initial")
GROUP_GAIN_KEYS = ("Ks", "kp", "kij", "kl", "alpha", "gamma", "r", "adaptation_gain")
INTER_GROUP_KEYS = ("inter_group_r", "inter_group_kij")
# kp gamma must agree between groups to this relative tolerance (the pair weight of V, docs/groups.md)
WEIGHT_TOLERANCE = 1e-12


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
        region, raw_region = factory_section(chk, {f"{prefix}.region": region_doc}, f"{prefix}.region", "shape",
                                              SHAPES, None, make_region)
        path, raw_path = factory_section(chk, {f"{prefix}.path": table.get("path")}, f"{prefix}.path", "kind",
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
        warnings += demand_warnings(region, values["kl"], values["alpha"], positions[rows, :dim], x_start, rows,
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
    close = first_close_pair(np.ascontiguousarray(positions[:, :dim]), MIN_SEPARATION)
    if close is not None:
        i, j = close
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
