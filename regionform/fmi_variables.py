"""The FMU's variables and their mapping to and from scenario documents.

FMI 2.0 has scalars only, so a scenario's lists become numbered variables
(``controller.Ks[1]``, ``robot[3].x0``, ``region.vertex[2].x``) and enumerated choices become
Integers (``region.shape``, ``path.kind``). This module knows FMI naming but not pythonfmu:
the slave declares what :func:`fmu_variables` lists (regionform.fmi_table), the master sets start values from
:func:`parameters_from_scenario`, and the slave turns parameter values back into a
scenario document with :func:`document_from_parameters`, which the ordinary scenario
validation then checks - so a bad FMU parameter gets the same message as a bad scenario key.
"""


from __future__ import annotations

import math

import numpy as np

from .errors import RegionformError
from .fmi_groups import add_groups, group_values
from .fmi_table import (  # noqa: F401 - the table's names are used through this module too
    SHAPE_CODES,
    SHAPE_KEYS,
    PATH_CODES,
    MAX_WAYPOINTS,
    SHAPE_CODES_3D,
    REGION_SCALARS_3D,
    PATH_CODES_3D,
    AXES,
    PATH_KEYS,
    ROTATION_CODES,
    SCALE_CODES,
    MOTION_KEYS,
    MAX_VERTICES,
    REFERENCE_DERIVATIVE_CODES,
    MAX_OBJECTIVES,
    VECTOR_KEYS,
    UNITS,
    Variable,
    _enum_doc,
    tunable_names,
    fmu_variables,
    NO_PAIR_SPACING,
)


def decode(code, codes, name: str, *, also: str = "") -> str:
    """The name whose code (``codes``: name -> code) is ``int(code)``; a RegionformError naming
    the variable ``name`` and listing ``also`` then every code when there is none."""
    code = int(code)
    names = {v: k for k, v in codes.items()}
    if code not in names:
        raise RegionformError(f"{name}: {code} is not one of {also}{_enum_doc(codes)}")
    return names[code]


def _waypoint_values(path: dict, knot_times) -> dict:
    """FMU values of a waypoint path table (``path`` without its kind; ``knot_times`` from the
    built path, so that ``speed`` is already turned into times)."""
    points = path["points"]
    if len(points) > MAX_WAYPOINTS:
        raise RegionformError(f"path.points: the FMU holds at most {MAX_WAYPOINTS} waypoints, this path has "
                              f"{len(points)}; use --backend engine")
    values: dict = {"path.n_waypoints": len(points)}
    for k, ((x, y), t) in enumerate(zip(points, knot_times), start=1):
        values[f"path.waypoint[{k}].t"] = float(t)
        values[f"path.waypoint[{k}].x"], values[f"path.waypoint[{k}].y"] = float(x), float(y)
    return values


def _waypoint_table(values, prefix: str) -> dict:
    """The waypoint path table that ``values`` describe (keys ``path.n_waypoints`` ...)."""
    n = int(values["path.n_waypoints"])
    if not 2 <= n <= MAX_WAYPOINTS:
        raise RegionformError(f"{prefix}path.n_waypoints: {n} is not in 2..{MAX_WAYPOINTS}")
    rows = range(1, n + 1)
    return {"points": [[float(values[f"path.waypoint[{k}].x"]), float(values[f"path.waypoint[{k}].y"])] for k in rows],
            "times": [float(values[f"path.waypoint[{k}].t"]) for k in rows]}


def _motion_values(region: dict) -> dict:
    """FMU values of the region's rotation / scale tables (popped from ``region``)."""
    values = {}
    for which, codes in (("rotation", ROTATION_CODES), ("scale", SCALE_CODES)):
        table = region.pop(which, None)
        values[f"region.{which}.kind"] = 0
        if table is None:
            continue
        kind = table["kind"]
        if kind not in codes:
            raise RegionformError(f"region.{which}.kind: '{kind}' cannot be expressed as FMU parameters (only "
                                  f"{', '.join(codes)}); use --backend engine")
        values[f"region.{which}.kind"] = codes[kind]
        for key in MOTION_KEYS[kind]:
            values[f"region.{which}.{key}"] = float(table[key])
    return values


def _motion_tables(values) -> dict:
    """The region's rotation / scale tables that FMU parameter ``values`` describe."""
    tables = {}
    for which, codes in (("rotation", ROTATION_CODES), ("scale", SCALE_CODES)):
        code = int(values[f"region.{which}.kind"])
        if code == 0:
            continue
        kind = decode(code, codes, f"region.{which}.kind", also="0 = none, ")
        tables[which] = {"kind": kind, **{key: float(values[f"region.{which}.{key}"]) for key in MOTION_KEYS[kind]}}
    return tables


def _xy(prefix, key, values, dim=2):
    return [float(values[f"{prefix}.{key}_{axis}"]) for axis in AXES[:dim]]


def parameters_from_scenario(scenario) -> dict:
    """Start values (name -> value) that make the FMU run ``scenario``.

    Raises :class:`RegionformError` naming the key when the scenario uses something the
    FMU's scalar interface cannot express (a waypoint path, raw primitives, a 3-D model).
    """
    raw = scenario.raw
    model = scenario.model
    values: dict[str, object] = {
        "simulation.step": scenario.step,
        "simulation.max_speed": scenario.max_speed,
        "controller.kp": scenario.kp,
        "controller.kij": scenario.kij,
        "controller.alpha": scenario.alpha,
        "controller.gamma": scenario.gamma,
        "controller.r": scenario.r,
        "controller.rN": scenario.rN,
        "controller.adapt": bool(scenario.adapt),
    }
    for k, x in enumerate(np.broadcast_to(scenario.Ks, (model.dof,)), start=1):
        values[f"controller.Ks[{k}]"] = float(x)
    kl = np.asarray(scenario.kl, dtype=float)
    if len(kl) > MAX_OBJECTIVES:
        raise RegionformError(f"region: the FMU holds at most {MAX_OBJECTIVES} objectives, this region has {len(kl)}")
    for k in range(1, MAX_OBJECTIVES + 1):
        values[f"controller.kl[{k}]"] = float(kl[k - 1]) if k <= len(kl) else 1.0
    for k, x in enumerate(np.broadcast_to(scenario.adaptation_gain, (len(model.param_names),)), start=1):
        values[f"controller.adaptation_gain[{k}]"] = float(x)

    region = dict(raw["region"])
    shape = region.pop("shape")
    values.update(_motion_values(region))
    dim = model.dim
    axes = AXES[:dim]
    shape_codes = SHAPE_CODES if dim == 2 else SHAPE_CODES_3D
    if shape not in shape_codes:
        raise RegionformError(f"region.shape: '{shape}' cannot be expressed as FMU parameters; use --backend engine")
    values["region.shape"] = shape_codes[shape]
    for key, x in region.items():
        if key == "vertices":
            if len(x) > MAX_VERTICES:
                raise RegionformError(f"region.vertices: the FMU holds at most {MAX_VERTICES} vertices")
            values["region.n_vertices"] = len(x)
            for k, (vx, vy) in enumerate(x, start=1):
                values[f"region.vertex[{k}].x"], values[f"region.vertex[{k}].y"] = float(vx), float(vy)
        elif key in VECTOR_KEYS:
            values.update({f"region.{key}_{axis}": float(c) for axis, c in zip(axes, x)})
        else:
            values[f"region.{key}"] = float(x)

    path = dict(raw["path"])
    kind = path.pop("kind")
    path_codes = PATH_CODES if dim == 2 else PATH_CODES_3D
    if kind not in path_codes:
        raise RegionformError(f"path.kind: '{kind}' cannot be expressed as FMU parameters; use --backend engine")
    values["path.kind"] = path_codes[kind]
    if kind == "waypoints":
        values.update(_waypoint_values(path, scenario.path.knot_times))
        path = {}
    for key, x in path.items():
        if key in VECTOR_KEYS:
            values.update({f"path.{key}_{axis}": float(c) for axis, c in zip(axes, x)})
        elif key == "clockwise":
            values["path.clockwise"] = bool(x)
        else:
            values[f"path.{key}"] = float(x)

    if model.dof != model.dim and not model.kinematic:
        raise RegionformError(f"robots.model: '{model.name}' is not available in the FMU yet; use --backend engine")
    pos = scenario.initial_positions
    for i in range(scenario.n_robots):
        n = i + 1
        values.update({f"robot[{n}].{axis}0": float(pos[i, k]) for k, axis in enumerate(axes)})
        values.update({f"robot[{n}].{axis}_entry": math.nan for axis in axes})  # no entry: rejoin where it left
        values[f"robot[{n}].active"] = bool(scenario.initially_active[i])
        if model.kinematic:
            values[f"robot[{n}].heading0"] = float(np.degrees(pos[i, model.dim]))
        for k, pname in enumerate(model.param_names):
            values[f"robot[{n}].{pname}"] = float(scenario.theta[i, k])
            values[f"robot[{n}].{pname}_hat0"] = float(scenario.theta_hat0[i, k])
    values.update(group_values(scenario))
    return values


def document_from_parameters(values, n_robots: int, model, *, start_time: float, stop_time: float) -> dict:
    """The scenario document that FMU parameter ``values`` (name -> value) describe."""
    dim = model.dim
    region, path = region_and_path(values, dim, motion=True)

    params = model.param_names
    theta = {pn: [float(values[f"robot[{i}].{pn}"]) for i in range(1, n_robots + 1)] for pn in params}
    hat0 = [[float(values[f"robot[{i}].{pn}_hat0"]) for pn in params] for i in range(1, n_robots + 1)]
    step = float(values["simulation.step"])
    if model.kinematic:  # unicycles: start headings (deg), one per robot
        theta["heading"] = [float(values[f"robot[{i}].heading0"]) for i in range(1, n_robots + 1)]
    return add_groups({
        "name": "fmu",
        "simulation": {
            "start_time": start_time,
            "stop_time": stop_time,
            "step": step,
            "output_interval": step,
            "max_speed": float(values["simulation.max_speed"]),
        },
        "robots": {
            "count": n_robots,
            "model": model.name,
            **theta,
            "initial": {
                "kind": "list",
                "positions": [[float(values[f"robot[{i}].{axis}0"]) for axis in AXES[:dim]] for i in range(1, n_robots + 1)],
            },
        },
        "controller": {
            "Ks": [float(values[f"controller.Ks[{k}]"]) for k in range(1, model.dof + 1)],
            "kp": float(values["controller.kp"]),
            "kij": float(values["controller.kij"]),
            "kl": _kl_for(region, values),
            "alpha": float(values["controller.alpha"]),
            "gamma": float(values["controller.gamma"]),
            "r": float(values["controller.r"]),
            "rN": float(values["controller.rN"]),
            "adapt": bool(values["controller.adapt"]),
            "adaptation_gain": [float(values[f"controller.adaptation_gain[{k}]"]) for k in range(1, len(params) + 1)],
            "theta_hat0": hat0,
        },
        "region": region,
        "path": path,
    }, values, n_robots, model)


def region_and_path(values, dim: int = 2, prefix: str = "", *, motion: bool = False,
                    path_codes: dict | None = None) -> tuple[dict, dict]:
    """The region and path tables that ``values`` (keyed region.* / path.*) describe; ``prefix``
    is put back in front of the names in messages; ``motion`` adds the region's rotation /
    scale tables (after its shape keys, decoded before the path); ``path_codes`` replaces
    the path kinds these values may hold."""
    shape_codes, own_path_codes = (SHAPE_CODES, PATH_CODES) if dim == 2 else (SHAPE_CODES_3D, PATH_CODES_3D)
    path_codes = own_path_codes if path_codes is None else path_codes
    shape = decode(values["region.shape"], shape_codes, f"{prefix}region.shape")
    region: dict = {"shape": shape}
    for key in SHAPE_KEYS[shape]:
        if key == "vertices":
            nv = int(values["region.n_vertices"])
            if not 3 <= nv <= MAX_VERTICES:
                raise RegionformError(f"{prefix}region.n_vertices: {nv} is not in 3..{MAX_VERTICES}")
            region["vertices"] = [
                [float(values[f"region.vertex[{k}].x"]), float(values[f"region.vertex[{k}].y"])] for k in range(1, nv + 1)
            ]
        elif key in VECTOR_KEYS:
            region[key] = _xy("region", key, values, dim)
        else:
            region[key] = float(values[f"region.{key}"])
    if motion:
        region.update(_motion_tables(values))

    kind = decode(values["path.kind"], path_codes, f"{prefix}path.kind")
    path: dict = {"kind": kind}
    if kind == "waypoints":
        path.update(_waypoint_table(values, prefix))
        return region, path
    for key in PATH_KEYS[kind]:
        if key in VECTOR_KEYS:
            path[key] = _xy("path", key, values, dim)
        elif key == "clockwise":
            path[key] = bool(values["path.clockwise"])
        else:
            path[key] = float(values[f"path.{key}"])
    return region, path


def _kl_for(region: dict, values) -> list[float]:
    """k_l for as many objectives as the region has (an invalid region keeps one value, so
    that the scenario validation reports the region's own error)."""
    from .errors import ParameterError
    from .shape_registry import make_region

    params = {k: v for k, v in region.items() if k not in ("shape", "rotation", "scale")}
    try:
        n_objectives = make_region(region["shape"], **params).n_objectives
    except ParameterError:
        n_objectives = 1
    return [float(values[f"controller.kl[{k}]"]) for k in range(1, min(n_objectives, MAX_OBJECTIVES) + 1)]
