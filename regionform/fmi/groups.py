"""FMU variables of [[groups]] (regionform.control.groups, docs/groups.md) and their scenario mapping.

An FMU holds up to :data:`MAX_GROUPS` groups: ``groups.count`` (0 = the plain, ungrouped
swarm), ``robot[i].group`` (1-based), ``controller.inter_group_r|kij`` and, per group g,
``group[g].region.*`` and ``group[g].path.*`` (the same keys and codes as ``region.*`` and
``path.*``, without rotation and scale) and the group's full gains ``group[g].controller.*``.
regionform.fmi.table declares the group parameters with :func:`group_parameters`,
regionform.fmi.variables maps them with :func:`group_values` and :func:`add_groups`; the codes and
keys they share come from regionform.fmi.codes.
"""

from __future__ import annotations

import numpy as np

from ..errors import RegionformError
from . import codes
from .units import GAIN_UNITS

MAX_GROUPS = 4
_REGION_SCALARS = ("r1", "r2", "radius", "a", "b", "angle", "width", "height", "side")
_GROUP_GAINS = ("kp", "kij", "alpha", "gamma", "r")


def _path_codes() -> dict:
    """Group paths: every planar kind but waypoints (which have no group[g] parameters)."""
    return {k: v for k, v in codes.PATH_CODES.items() if k != "waypoints"}


def supports(model) -> bool:
    """Groups exist in FMUs of planar, fully actuated robots (x, y keys only)."""
    return model.dim == 2 and model.dof == 2 and not model.kinematic


def group_parameters(par, n_robots: int, model) -> None:
    """Declare the group parameters through fmi.table's ``par(name, unit, desc, type, start)``
    (only in FMUs built with groups: ``build_fmu(groups=True)``, ``regionform build --groups``)."""
    if not supports(model):
        raise RegionformError(f"--groups: FMUs carry groups for planar point masses only, not {model.name!r}")

    par("groups.count", "", f"number of [[groups]] (0..{MAX_GROUPS}); 0 = one swarm in region.* along path.*",
        "Integer", 0, min=0, max=MAX_GROUPS)
    par("controller.inter_group_r", "m", "minimum distance between robots of different groups (groups.count > 0)",
        min=0.0)
    par("controller.inter_group_kij", GAIN_UNITS["kij"], "k_ij of pairs of robots of different groups",
        min=0.0, tunable=True)
    path_codes = _path_codes()
    for g in range(1, MAX_GROUPS + 1):
        pre = f"group[{g}]"
        par(f"{pre}.region.shape", "", f"group {g} region shape: " + codes._enum_doc(codes.SHAPE_CODES), "Integer", 1,
            **codes._code_range(codes.SHAPE_CODES))
        for key in _REGION_SCALARS:
            par(f"{pre}.region.{key}", codes.UNITS[key], f"group {g} region parameter {key}", **codes._region_limits(key))
        for key in ("center", "offset"):
            for axis in ("x", "y"):
                par(f"{pre}.region.{key}_{axis}", "m", f"group {g} region {key}, {axis}")
        par(f"{pre}.region.n_vertices", "", f"group {g}: vertices of a triangle/polygon (3..{codes.MAX_VERTICES})",
            "Integer", 3, min=3, max=codes.MAX_VERTICES)
        for k in range(1, codes.MAX_VERTICES + 1):
            for axis in ("x", "y"):
                par(f"{pre}.region.vertex[{k}].{axis}", "m", f"group {g} polygon vertex {k}, {axis}")
        par(f"{pre}.path.kind", "", f"group {g} path: " + codes._enum_doc(path_codes), "Integer", 2,
            **codes._code_range(path_codes))
        for key in ("start", "position", "velocity", "center"):
            for axis in ("x", "y"):
                par(f"{pre}.path.{key}_{axis}", "m/s" if key == "velocity" else "m", f"group {g} path {key}, {axis}")
        par(f"{pre}.path.radius", "m", f"group {g} circle path radius", min=0.0)
        par(f"{pre}.path.period", "s", f"group {g} circle path period (> 0)", start=1.0, min=0.0)
        par(f"{pre}.path.phase", "deg", f"group {g} circle path phase")
        par(f"{pre}.path.clockwise", "", f"group {g} circle path direction", "Boolean", False)
        codes._gain_parameters(par, model, f"{pre}.controller.", f"group {g} ")
        par(f"{pre}.controller.r", "m", f"group {g} r, minimum distance between its robots (eq. 9, > 0)", min=0.0)
    for i in range(1, n_robots + 1):
        par(f"robot[{i}].group", "", f"group (1..groups.count) of robot {i}; unused when groups.count = 0",
            "Integer", 1, min=1, max=MAX_GROUPS)


def mirror_top_level(defaults: dict, n_groups: int = MAX_GROUPS) -> dict:
    """Start values of group[g].controller.* equal to the top-level gains in ``defaults`` (so a
    host that only sets groups.count gets the swarm's own gains in every group)."""
    mirrored = {}
    for name, value in defaults.items():
        if (name.startswith("controller.") and not name.startswith("controller.inter_group")
                and name not in ("controller.adapt", "controller.rN")):
            for g in range(1, n_groups + 1):
                mirrored[f"group[{g}].{name}"] = value
    return mirrored


def group_values(scenario) -> dict:
    """FMU start values of the scenario's groups ({"groups.count": 0} without groups)."""
    groups = getattr(scenario, "groups", None)
    if groups is None:
        return {}
    if not supports(scenario.model):
        raise RegionformError(f"groups: FMUs carry groups for planar point masses only, not "
                              f"{scenario.model.name!r}; use --backend engine")
    if groups.count > MAX_GROUPS:
        raise RegionformError(f"groups: the FMU holds at most {MAX_GROUPS} groups, this scenario has {groups.count}; "
                              "use --backend engine")
    values = {"groups.count": groups.count, "controller.inter_group_r": groups.inter_r,
              "controller.inter_group_kij": groups.inter_kij}
    for g, raw in enumerate(scenario.raw["groups"]):
        pre = f"group[{g + 1}]"
        region = dict(raw["region"])
        shape = region.pop("shape")
        if shape not in codes.SHAPE_CODES:
            raise RegionformError(f"groups[{g + 1}].region.shape: '{shape}' has no FMU parameters; "
                                  "use --backend engine")
        values[f"{pre}.region.shape"] = codes.SHAPE_CODES[shape]
        for key, x in region.items():
            if key == "vertices":
                if len(x) > codes.MAX_VERTICES:
                    raise RegionformError(f"groups[{g + 1}].region.vertices: the FMU holds at most {codes.MAX_VERTICES}")
                values[f"{pre}.region.n_vertices"] = len(x)
                for k, (vx, vy) in enumerate(x, start=1):
                    values[f"{pre}.region.vertex[{k}].x"], values[f"{pre}.region.vertex[{k}].y"] = float(vx), float(vy)
            elif key in codes.VECTOR_KEYS:
                values[f"{pre}.region.{key}_x"], values[f"{pre}.region.{key}_y"] = float(x[0]), float(x[1])
            else:
                values[f"{pre}.region.{key}"] = float(x)
        path = dict(raw["path"])
        kind = path.pop("kind")
        if kind not in _path_codes():
            raise RegionformError(f"groups[{g + 1}].path.kind: '{kind}' has no FMU parameters; use --backend engine")
        values[f"{pre}.path.kind"] = codes.PATH_CODES[kind]
        for key, x in path.items():
            if key in codes.VECTOR_KEYS:
                values[f"{pre}.path.{key}_x"], values[f"{pre}.path.{key}_y"] = float(x[0]), float(x[1])
            elif key == "clockwise":
                values[f"{pre}.path.clockwise"] = bool(x)
            else:
                values[f"{pre}.path.{key}"] = float(x)
        for key in _GROUP_GAINS:
            values[f"{pre}.controller.{key}"] = float(getattr(groups, key)[g])
        for k, x in enumerate(groups.Ks[g], start=1):
            values[f"{pre}.controller.Ks[{k}]"] = float(x)
        for k, x in enumerate(groups.kl[g, : groups.regions[g].n_objectives], start=1):
            values[f"{pre}.controller.kl[{k}]"] = float(x)
        for k, x in enumerate(groups.adaptation_gain[g], start=1):
            values[f"{pre}.controller.adaptation_gain[{k}]"] = float(x)
    for i, g in enumerate(groups.group_of, start=1):
        values[f"robot[{i}].group"] = int(g) + 1
    return values


def add_groups(doc: dict, values, n_robots: int, model) -> dict:
    """``doc`` (a scenario document from FMU parameters) with the [[groups]] the values describe."""
    count = int(values.get("groups.count", 0))
    if count == 0:
        return doc
    if not 1 <= count <= MAX_GROUPS:
        raise RegionformError(f"groups.count: {count} is not in 0..{MAX_GROUPS}")
    member = np.array([int(values[f"robot[{i}].group"]) for i in range(1, n_robots + 1)])
    wrong = np.flatnonzero((member < 1) | (member > count))
    if wrong.size:
        raise RegionformError(f"robot[{wrong[0] + 1}].group: {member[wrong[0]]} is not in 1..groups.count = {count}")
    tables = []
    for g in range(1, count + 1):  # over groups
        pre = f"group[{g}]"
        sub = {k[len(pre) + 1:]: v for k, v in values.items() if k.startswith(pre + ".")}
        region, path = codes.region_and_path(sub, 2, f"{pre}.", path_codes=_path_codes())  # names in messages get the prefix back
        kl_all = [float(sub[f"controller.kl[{k}]"]) for k in range(1, codes.MAX_OBJECTIVES + 1)]
        controller = {key: float(sub[f"controller.{key}"]) for key in _GROUP_GAINS}
        controller["Ks"] = [float(sub[f"controller.Ks[{k}]"]) for k in range(1, model.dof + 1)]
        controller["kl"] = kl_all[: len(codes._kl_for(region, {f"controller.kl[{k}]": x
                                                                    for k, x in enumerate(kl_all, start=1)}))]
        controller["adaptation_gain"] = [float(sub[f"controller.adaptation_gain[{k}]"])
                                         for k in range(1, len(model.param_names) + 1)]
        tables.append({"name": f"group{g}", "robots": [int(i) + 1 for i in np.flatnonzero(member == g)],
                       "region": region, "path": path, "controller": controller})
    doc["groups"] = tables
    doc["controller"]["inter_group_r"] = float(values["controller.inter_group_r"])
    doc["controller"]["inter_group_kij"] = float(values["controller.inter_group_kij"])
    return doc

