"""The FMU's variables and their mapping to and from scenario documents.

FMI 2.0 has scalars only, so a scenario's lists become numbered variables
(``controller.Ks[1]``, ``robot[3].x0``, ``region.vertex[2].x``) and enumerated choices become
Integers (``region.shape``, ``path.kind``). This module knows FMI naming but not pythonfmu:
the slave declares what :func:`fmu_variables` lists, the master sets start values from
:func:`parameters_from_scenario`, and the slave turns parameter values back into a
scenario document with :func:`document_from_parameters`, which the ordinary scenario
validation then checks - so a bad FMU parameter gets the same message as a bad scenario key.
"""

from __future__ import annotations

import math

from dataclasses import dataclass

import numpy as np

from .errors import RegionformError
from .fmi_groups import add_groups, group_parameters, group_values

SHAPE_CODES = {"ring": 1, "crescent": 2, "circle": 3, "ellipse": 4, "rectangle": 5, "square": 6, "triangle": 7, "polygon": 8}
SHAPE_KEYS = {
    "ring": ("r1", "r2", "center"),
    "crescent": ("r1", "r2", "offset"),
    "circle": ("radius", "center"),
    "ellipse": ("a", "b", "angle", "center"),
    "rectangle": ("width", "height", "angle", "center"),
    "square": ("side", "angle"),
    "triangle": ("vertices",),
    "polygon": ("vertices",),
}
PATH_CODES = {"paper": 1, "static": 2, "line": 3, "circle": 4, "waypoints": 6}
# path.waypoint[k].t/.x/.y, k = 1..MAX_WAYPOINTS: a waypoint path's knots (times, not speed)
MAX_WAYPOINTS = 16
# FMUs built for 3-D robots (--dim 3) use these codes and keys instead
SHAPE_CODES_3D = {"sphere": 11, "spherical_shell": 12, "ellipsoid": 13, "box": 14, "cylinder": 15}
SHAPE_KEYS.update({
    "sphere": ("radius", "center"),
    "spherical_shell": ("r1", "r2", "center"),
    "ellipsoid": ("a", "b", "c", "yaw", "pitch", "roll", "center"),
    "box": ("width", "depth", "height", "yaw", "pitch", "roll", "center"),
    "cylinder": ("radius", "height", "center"),
})
REGION_SCALARS_3D = ("r1", "r2", "radius", "a", "b", "c", "width", "depth", "height", "yaw", "pitch", "roll")
PATH_CODES_3D = {"static": 2, "line": 3, "helix": 5}
AXES = ("x", "y", "z")
PATH_KEYS = {
    "paper": ("start",),
    "static": ("position",),
    "line": ("start", "velocity"),
    "circle": ("center", "radius", "period", "phase", "clockwise"),
    "waypoints": ("points", "times"),
    "helix": ("center", "radius", "period", "climb", "phase", "clockwise"),
}
# A rotating / scaling region (regionform.motion): kind codes, 0 = no such motion. Waypoint
# motions (tables of times and values) have no scalar form.
ROTATION_CODES = {"rate": 1, "sinusoid": 2}
SCALE_CODES = {"exponential": 1, "sinusoid": 2}
MOTION_KEYS = {"rate": ("rate", "start"), "exponential": ("rate",),
               "sinusoid": ("amplitude", "period", "phase", "mean")}
MAX_VERTICES = 8
MAX_OBJECTIVES = 8
VECTOR_KEYS = {"center", "offset", "start", "position", "velocity"}
UNITS = {"r1": "m", "r2": "m", "radius": "m", "a": "m", "b": "m", "angle": "deg", "width": "m", "height": "m",
         "side": "m", "period": "s", "phase": "deg", "c": "m", "depth": "m", "yaw": "deg", "pitch": "deg",
         "roll": "deg", "climb": "m/s"}


@dataclass(frozen=True)
class Variable:
    name: str
    type: str  # "Real", "Integer", "Boolean"
    causality: str  # "parameter", "input", "output"
    variability: str  # "fixed", "tunable", "discrete", "continuous"
    start: object
    unit: str
    description: str


def _enum_doc(codes):
    return ", ".join(f"{v} = {k}" for k, v in codes.items())


def decode(code, codes, name: str, *, also: str = "") -> str:
    """The name whose code (``codes``: name -> code) is ``int(code)``; a RegionformError naming
    the variable ``name`` and listing ``also`` then every code when there is none."""
    code = int(code)
    names = {v: k for k, v in codes.items()}
    if code not in names:
        raise RegionformError(f"{name}: {code} is not one of {also}{_enum_doc(codes)}")
    return names[code]


def fmu_variables(n_robots: int, model, *, groups: bool = False) -> list[Variable]:
    """Every variable of an FMU for ``n_robots`` robots of ``model``, in value-reference order;
    ``groups`` adds the [[groups]] parameters (regionform.fmi_groups).

    Start values are placeholders here (zeros); the build fills them from the paper's ring.
    """
    V = []

    def par(name, unit, desc, type_="Real", start=0.0):
        V.append(Variable(name, type_, "parameter", "fixed", start, unit, desc))

    par("simulation.step", "s", "internal RK4 step; each communication step is split into ceil(h/step) equal steps")
    par("simulation.max_speed", "m/s", "divergence guard: a robot faster than this stops the run with fmi2Error")
    dof = model.dof
    for k in range(1, dof + 1):
        par(f"controller.Ks[{k}]", "N.s/m", f"K_s diagonal entry {k} (eq. 19)")
    par("controller.kp", "1/s", "k_p, gain of the region and spacing errors in u (eq. 19)")
    par("controller.kij", "1/m^3", "k_ij, weight of the spacing potential (eqs. 12-13)")
    for k in range(1, MAX_OBJECTIVES + 1):
        par(f"controller.kl[{k}]", "1", f"k_l of objective {k} (eq. 6); unused beyond the region's objectives")
    par("controller.alpha", "1/s", "alpha, weight of the region force in x_r' (eq. 14)")
    par("controller.gamma", "1/s", "gamma, weight of the spacing force in x_r' (eq. 14)")
    par("controller.r", "m", "r, minimum distance between robots (eq. 9)")
    par("controller.rN", "m", "r_N > r, neighbour (communication) radius")
    par("controller.adapt", "", "adapt the parameter estimates (eq. 20); false: fixed estimates", "Boolean", True)
    for k, pname in enumerate(model.param_names, start=1):
        par(f"controller.adaptation_gain[{k}]", "", f"L diagonal entry for {pname} (eq. 20)")
    dim = model.dim
    axes = AXES[:dim]
    if dim == 3:
        _region_parameters_3d(par)
    else:
        _region_parameters_2d(par)
    _motion_parameters(par)
    par("path.kind", "", "built-in path of the region reference x_o(t): "
        + _enum_doc(PATH_CODES if dim == 2 else PATH_CODES_3D), "Integer", 1 if dim == 2 else 5)
    for key in ("start", "position", "velocity", "center"):
        for axis in axes:
            unit = "m/s" if key == "velocity" else "m"
            par(f"path.{key}_{axis}", unit, f"path {key}, {axis}")
    par("path.radius", "m", "circle path radius" if dim == 2 else "helix path radius")
    par("path.period", "s", "circle path period" if dim == 2 else "helix path period")
    par("path.phase", "deg", "circle path phase" if dim == 2 else "helix path phase")
    par("path.clockwise", "", "circle path direction" if dim == 2 else "helix path direction", "Boolean", False)
    if dim == 3:
        par("path.climb", "m/s", "helix path climb rate along z")
    else:
        _waypoint_parameters(par)
    for i in range(1, n_robots + 1):
        for axis in axes:
            par(f"robot[{i}].{axis}0", "m", f"initial {axis} of robot {i}")
        if getattr(model, "kinematic", False):  # unicycles (regionform.unicycle): x0, y0 are the point p
            par(f"robot[{i}].heading0", "deg", f"initial heading of unicycle {i}")
        for pname in model.param_names:
            par(f"robot[{i}].{pname}", "", f"true {pname} of robot {i} (eq. 2)")
        for pname in model.param_names:
            par(f"robot[{i}].{pname}_hat0", "", f"initial estimate of {pname} for robot {i} (eq. 20)")

    if groups:
        group_parameters(par, n_robots, model)  # [[groups]] (regionform.fmi_groups)

    def inp(name, unit, desc, type_="Real", start=0.0):
        V.append(Variable(name, type_, "input", "discrete" if type_ == "Boolean" else "continuous", start, unit, desc))

    inp("reference.use_external", "", "true: the region follows the reference.* inputs instead of path.*", "Boolean", False)
    for prefix, unit in (("", "m"), ("v", "m/s"), ("a", "m/s2")):
        for axis in axes:
            inp(f"reference.{prefix}{axis}", unit, f"external region reference {prefix}{axis}, extrapolated over the step")
    if dim == 2:  # rotating / scaling regions are planar (regionform.motion, Engine.set_external_motion)
        _motion_inputs(inp)
    for i in range(1, n_robots + 1):
        inp(f"robot[{i}].active", "", f"robot {i} takes part (false: left / not joined yet)", "Boolean", True)
        for axis in axes:
            inp(f"robot[{i}].{axis}_entry", "m", f"{axis} where robot {i} appears when it joins; NaN (the start "
                "value): where it left", start=math.nan)

    def out(name, unit, desc, type_="Real"):
        V.append(Variable(name, type_, "output", "continuous" if type_ == "Real" else "discrete", None, unit, desc))

    for i in range(1, n_robots + 1):
        for axis in axes:
            out(f"robot[{i}].{axis}", "m", f"{axis} position of robot {i}")
        for axis in axes:
            out(f"robot[{i}].v{axis}", "m/s", f"{axis} velocity of robot {i}")
    out("V", "", "Lyapunov-like function of eq. 22 over the active robots")
    out("max_violation", "m", "largest distance of an active robot outside the region")
    out("min_spacing", "m", "smallest distance between two active robots (1e300 with fewer than two)")
    out("n_inside", "", "active robots inside the region", "Integer")
    out("n_active", "", "active robots", "Integer")
    if getattr(model, "kinematic", False):  # robot[i].x, .y, .vx, .vy are the unicycle's point p and p'
        for i in range(1, n_robots + 1):
            out(f"robot[{i}].heading", "rad", f"heading th of unicycle {i} (unwrapped)")
    return V


def _region_parameters_2d(par) -> None:
    par("region.shape", "", "region shape: " + _enum_doc(SHAPE_CODES), "Integer", 1)
    for key in ("r1", "r2", "radius", "a", "b", "angle", "width", "height", "side"):
        par(f"region.{key}", UNITS[key], f"region parameter {key} (used by the shapes that have it)")
    for key in ("center", "offset"):
        for axis in ("x", "y"):
            par(f"region.{key}_{axis}", "m", f"region {key}, {axis} (relative to the reference point)")
    par("region.n_vertices", "", f"number of vertices of a triangle/polygon (3..{MAX_VERTICES})", "Integer", 3)
    for k in range(1, MAX_VERTICES + 1):
        for axis in ("x", "y"):
            par(f"region.vertex[{k}].{axis}", "m", f"polygon vertex {k}, {axis}, relative to the reference point")


def _waypoint_parameters(par) -> None:
    """path.n_waypoints and path.waypoint[k].t/.x/.y (path.kind = 6): the knots of the
    clamped cubic spline of regionform.paths, held at both ends; a scenario's ``speed``
    becomes knot times when its parameters are written."""
    par("path.n_waypoints", "", f"number of waypoints of a waypoint path (2..{MAX_WAYPOINTS})", "Integer", 2)
    for k in range(1, MAX_WAYPOINTS + 1):
        par(f"path.waypoint[{k}].t", "s", f"time at which a waypoint path passes waypoint {k} (strictly increasing)",
            start=float(k - 1))
        for axis in ("x", "y"):
            par(f"path.waypoint[{k}].{axis}", "m", f"waypoint {k}, {axis} (absolute position of x_o)")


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


def _region_parameters_3d(par) -> None:
    par("region.shape", "", "region shape (3-D): " + _enum_doc(SHAPE_CODES_3D), "Integer", 12)
    for key in REGION_SCALARS_3D:
        par(f"region.{key}", UNITS[key], f"region parameter {key} (used by the shapes that have it)")
    for axis in AXES:
        par(f"region.center_{axis}", "m", f"region center, {axis} (relative to the reference point)")


def _motion_parameters(par) -> None:
    """region.rotation.* and region.scale.* (regionform.motion), kind 0 = none."""
    par("region.rotation.kind", "", "rotation of the region about x_o: 0 = none, " + _enum_doc(ROTATION_CODES), "Integer", 0)
    par("region.rotation.rate", "deg/s", "rotation rate (kind rate): theta = start + rate t")
    par("region.rotation.start", "deg", "rotation angle at t = 0 (kind rate)")
    par("region.rotation.amplitude", "deg", "theta = mean + amplitude sin(2 pi t / period + phase) (kind sinusoid)")
    par("region.rotation.period", "s", "rotation sinusoid period (kind sinusoid)", start=1.0)
    par("region.rotation.phase", "deg", "rotation sinusoid phase (kind sinusoid)")
    par("region.rotation.mean", "deg", "rotation sinusoid mean angle (kind sinusoid)")
    par("region.scale.kind", "", "scaling of the region about x_o: 0 = none, " + _enum_doc(SCALE_CODES), "Integer", 0)
    par("region.scale.rate", "1/s", "s = exp(rate t) (kind exponential)")
    par("region.scale.amplitude", "1", "s = mean + amplitude sin(2 pi t / period + phase) (kind sinusoid)")
    par("region.scale.period", "s", "scale sinusoid period (kind sinusoid)", start=1.0)
    par("region.scale.phase", "deg", "scale sinusoid phase (kind sinusoid)")
    par("region.scale.mean", "1", "scale sinusoid mean, > |amplitude| (kind sinusoid)", start=1.0)


def _motion_inputs(inp) -> None:
    """reference.use_external_motion and the angle / scale a host sets at each communication point."""
    inp("reference.use_external_motion", "", "true: the region turns and scales by the reference.angle ... "
        "reference.scale_accel inputs instead of region.rotation.* / region.scale.* (also for a static region)",
        "Boolean", False)
    over = "at the communication point; theta = angle + omega dt + omega_dot dt^2/2 over the step"
    inp("reference.angle", "rad", f"external region angle theta about x_o {over}")
    inp("reference.omega", "rad/s", f"external region turn rate theta' {over}")
    inp("reference.omega_dot", "rad/s2", f"external region angular acceleration theta'' {over}")
    over = "at the communication point; s = scale + scale_rate dt + scale_accel dt^2/2 over the step, which must stay > 0"
    inp("reference.scale", "1", f"external region scale s > 0 about x_o {over}", start=1.0)
    inp("reference.scale_rate", "1/s", f"external region scale rate s' {over}")
    inp("reference.scale_accel", "1/s2", f"external region scale acceleration s'' {over}")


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


# Finite stand-in for "no pair" in FMU outputs (FMI reals should stay finite).
NO_PAIR_SPACING = 1e300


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

    if model.dof != model.dim and not getattr(model, "kinematic", False):
        raise RegionformError(f"robots.model: '{model.name}' is not available in the FMU yet; use --backend engine")
    pos = scenario.initial_positions
    for i in range(scenario.n_robots):
        n = i + 1
        values.update({f"robot[{n}].{axis}0": float(pos[i, k]) for k, axis in enumerate(axes)})
        values.update({f"robot[{n}].{axis}_entry": math.nan for axis in axes})  # no entry: rejoin where it left
        values[f"robot[{n}].active"] = bool(scenario.initially_active[i])
        if getattr(model, "kinematic", False):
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
    if getattr(model, "kinematic", False):  # unicycles: start headings (deg), one per robot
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
    from .regions import make_region

    params = {k: v for k, v in region.items() if k not in ("shape", "rotation", "scale")}
    try:
        n_objectives = make_region(region["shape"], **params).n_objectives
    except ParameterError:
        n_objectives = 1
    return [float(values[f"controller.kl[{k}]"]) for k in range(1, min(n_objectives, MAX_OBJECTIVES) + 1)]
