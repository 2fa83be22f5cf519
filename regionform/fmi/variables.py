"""The FMU's variables and their mapping to and from scenario documents.

FMI 2.0 has scalars only, so a scenario's lists become numbered variables
(``controller.Ks[1]``, ``robot[3].x0``, ``region.vertex[2].x``) and enumerated choices become
Integers (``region.shape``, ``path.kind``). This module knows FMI naming but not pythonfmu:
the slave declares what :func:`fmu_variables` lists (regionform.fmi.table), the master sets start values from
:func:`parameters_from_scenario`, and the slave turns parameter values back into a
scenario document with :func:`document_from_parameters`, which the ordinary scenario
validation then checks - so a bad FMU parameter gets the same message as a bad scenario key.
"""


from __future__ import annotations

import math

import numpy as np

from ..errors import RegionformError
from .codes import (  # noqa: F401 - the codes and keys are used through this module too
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
    _enum_doc,
    _kl_for,
    decode,
    region_and_path,
)
from .groups import add_groups, group_values
from .table import Variable, fmu_variables, tunable_names, NO_PAIR_SPACING  # noqa: F401 - used through this module too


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


def require_fmu_model(model, key: str = "robots.model") -> None:
    """A RegionformError naming ``key`` unless the FMU has variables for ``model``: point masses
    (2-D, 3-D) and kinematic models; not yet models with more degrees of freedom (the vessel)."""
    if model.dof != model.dim and not model.kinematic:
        raise RegionformError(f"{key}: '{model.name}' is not available in the FMU yet; use --backend engine")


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

    require_fmu_model(model)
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


