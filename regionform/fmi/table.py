"""The FMU's variable table: every variable's name, type, causality, variability, start,
unit, range and description, and the codes of its Integer choices.

FMI 2.0 has scalars only, so a scenario's lists become numbered variables
(``controller.Ks[1]``, ``robot[3].x0``, ``region.vertex[2].x``) and enumerated choices become
Integers (``region.shape``, ``path.kind``) whose codes the description lists. Both FMU runtimes
declare what :func:`fmu_variables` lists, and regionform.fmi.model_description writes it; the
codes and keys come from regionform.fmi.codes.
regionform.fmi.variables maps scenarios to and from these variables.
"""

from __future__ import annotations

import gc
import math
from contextlib import contextmanager
from dataclasses import dataclass

from .codes import (AXES, MAX_VERTICES, MAX_WAYPOINTS, PATH_CODES, PATH_CODES_3D, REFERENCE_DERIVATIVE_CODES,
                        REGION_SCALARS_3D, ROTATION_CODES, SCALE_CODES, SHAPE_CODES, SHAPE_CODES_3D, UNITS, _code_range,
                        _enum_doc, _gain_parameters, _region_limits)
from .groups import group_parameters
from .units import PARAMETER_UNITS


@dataclass(frozen=True, slots=True)
class Variable:
    """One FMU variable. ``min``/``max``: the closed range a host may check before setting it
    (the slave still validates, with the scenario's messages, also strict bounds such as > 0);
    ``depends_on``: for an output, the names of the knowns (parameters, inputs) its value in
    Initialization Mode depends on, None for "all of them" (FMI 2.0 ModelStructure)."""

    name: str
    type: str  # "Real", "Integer", "Boolean"
    causality: str  # "parameter", "input", "output"
    variability: str  # "fixed", "tunable", "discrete", "continuous"
    start: object
    unit: str
    description: str
    min: object = None
    max: object = None
    depends_on: tuple[str, ...] | None = None


def tunable_names(variables) -> list[str]:
    """The parameters a host may change between steps (applied from the next step on)."""
    return [v.name for v in variables if v.variability == "tunable"]


@contextmanager
def paused_gc():
    """No cyclic garbage collection inside: building a table of 130,000 variables (10,000
    robots) triggers collections that walk every object made so far, a third of the time."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def fmu_variables(n_robots: int, model, *, groups: bool = False) -> list[Variable]:
    with paused_gc():
        return _fmu_variables(n_robots, model, groups=groups)


def _fmu_variables(n_robots: int, model, *, groups: bool = False) -> list[Variable]:
    """Every variable of an FMU for ``n_robots`` robots of ``model``, in value-reference order;
    ``groups`` adds the [[groups]] parameters (regionform.fmi.groups).

    Start values are placeholders here (zeros); the build fills them from the paper's ring.
    Units are those of regionform.fmi.units; descriptions never repeat them.
    """
    V = []

    def par(name, unit, desc, type_="Real", start=0.0, *, tunable=False, **limits):
        V.append(Variable(name, type_, "parameter", "tunable" if tunable else "fixed", start, unit, desc, **limits))

    dim = model.dim
    axes = AXES[:dim]
    par("simulation.step", "s", "internal RK4 step (> 0); each communication step is split into "
        "ceil(h/step) equal steps", min=0.0)
    par("simulation.max_speed", "m/s", "divergence guard (> 0): when a robot is faster, fmi2DoStep returns "
        "fmi2Discard with a message naming time and robot; the outputs then hold the state at the time "
        "fmi2GetRealStatus(fmi2LastSuccessfulTime) reports", min=0.0, tunable=True)
    _gain_parameters(par, model, "controller.", "")
    par("controller.r", "m", "r, minimum distance between robots (eq. 9, > 0)", min=0.0)
    par("controller.rN", "m", "r_N > r, neighbour (communication) radius", min=0.0)
    if dim == 3:
        _region_parameters_3d(par)
    else:
        _region_parameters_2d(par)
    _motion_parameters(par)
    path_codes = PATH_CODES if dim == 2 else PATH_CODES_3D
    par("path.kind", "", "built-in path of the region reference x_o(t): " + _enum_doc(path_codes), "Integer",
        1 if dim == 2 else 5, **_code_range(path_codes))
    for key in ("start", "position", "velocity", "center"):
        for axis in axes:
            unit = "m/s" if key == "velocity" else "m"
            par(f"path.{key}_{axis}", unit, f"path {key}, {axis}")
    curve = "circle" if dim == 2 else "helix"
    par("path.radius", "m", f"{curve} path radius", min=0.0)
    par("path.period", "s", f"{curve} path period (> 0)", min=0.0)
    par("path.phase", "deg", f"{curve} path phase")
    par("path.clockwise", "", f"{curve} path direction", "Boolean", False)
    if dim == 3:
        par("path.climb", "m/s", "helix path climb rate along z")
    else:
        _waypoint_parameters(par)
    par("reference.derivatives", "", "what the region follows while reference.use_external is true: "
        + _enum_doc(REFERENCE_DERIVATIVE_CODES) + " (see reference.x)", "Integer", 0,
        **_code_range(REFERENCE_DERIVATIVE_CODES))
    kinematic = model.kinematic
    for i in range(1, n_robots + 1):
        for axis in axes:
            par(f"robot[{i}].{axis}0", "m", f"initial {axis} of robot {i}")
        if kinematic:  # unicycles (regionform.robots.unicycle): x0, y0 are the point p
            par(f"robot[{i}].heading0", "deg", f"initial heading of unicycle {i}")
        for pname in model.param_names:
            par(f"robot[{i}].{pname}", PARAMETER_UNITS[pname], f"true {pname} of robot {i} (eq. 2, > 0)", min=0.0)
        for pname in model.param_names:
            par(f"robot[{i}].{pname}_hat0", PARAMETER_UNITS[pname], f"initial estimate of {pname} for robot {i} "
                "(eq. 20)")

    if groups:
        group_parameters(par, n_robots, model)  # [[groups]] (regionform.fmi.groups)

    def inp(name, unit, desc, type_="Real", start=0.0, **limits):
        V.append(Variable(name, type_, "input", "discrete" if type_ == "Boolean" else "continuous", start, unit, desc,
                          **limits))

    inp("reference.use_external", "", "true: the region follows the reference.* inputs instead of path.*", "Boolean", False)
    hold = ("at the communication point t_c; over the step x_o(t) = x + vx (t - t_c) + ax (t - t_c)^2/2 (a "
            "second-order hold, exact for motion of constant acceleration)")
    for prefix, unit, what in (("", "m", "position"), ("v", "m/s", "velocity"), ("a", "m/s2", "acceleration")):
        for axis in axes:
            extra = "" if prefix else (" (with reference.derivatives = 1 the FMU takes the velocity and acceleration "
                                       "from these positions at the last three communication points instead)")
            inp(f"reference.{prefix}{axis}", unit, f"external region reference {what}, {axis}, {hold}{extra}")
    if dim == 2:  # rotating / scaling regions are planar (regionform.motion.region_motion, Engine.set_external_motion)
        _motion_inputs(inp)
    for i in range(1, n_robots + 1):
        inp(f"robot[{i}].active", "", f"robot {i} takes part (false: left / not joined yet)", "Boolean", True)
        for axis in axes:
            inp(f"robot[{i}].{axis}_entry", "m", f"{axis} where robot {i} appears when it joins; NaN (the start "
                "value): where it left", start=math.nan)

    def out(name, unit, desc, type_="Real", depends_on=None, **limits):
        V.append(Variable(name, type_, "output", "continuous" if type_ == "Real" else "discrete", None, unit, desc,
                          depends_on=None if depends_on is None else tuple(depends_on), **limits))

    # In Initialization Mode the outputs come from the start state: a position from its start
    # value, a point mass's velocity is 0, the metrics from everything (no dependencies list).
    starts = [f"robot[{i}].{axis}0" for i in range(1, n_robots + 1) for axis in axes]
    flags = [f"robot[{i}].active" for i in range(1, n_robots + 1)]
    for i in range(1, n_robots + 1):
        for axis in axes:
            out(f"robot[{i}].{axis}", "m", f"{axis} position of robot {i}", depends_on=[f"robot[{i}].{axis}0"])
        for axis in axes:  # a unicycle's p' comes from the controller at the start state
            out(f"robot[{i}].v{axis}", "m/s", f"{axis} velocity of robot {i}", depends_on=None if kinematic else ())
    out("V", "J", "Lyapunov-like function of eq. 22 over the active robots", min=0.0)
    out("max_violation", "m", "largest distance of an active robot outside the region", min=0.0)
    out("min_spacing", "m", f"smallest distance between two active robots ({NO_PAIR_SPACING:g} with fewer than two)",
        depends_on=starts + flags, min=0.0)
    out("n_inside", "", "active robots inside the region", "Integer", min=0, max=n_robots)
    out("n_active", "", "active robots", "Integer", depends_on=flags, min=0, max=n_robots)
    if kinematic:  # robot[i].x, .y, .vx, .vy are the unicycle's point p and p'
        for i in range(1, n_robots + 1):
            out(f"robot[{i}].heading", "rad", f"heading th of unicycle {i} (unwrapped)",
                depends_on=[f"robot[{i}].heading0"])
    return V


def _region_parameters_2d(par) -> None:
    par("region.shape", "", "region shape: " + _enum_doc(SHAPE_CODES), "Integer", 1, **_code_range(SHAPE_CODES))
    for key in ("r1", "r2", "radius", "a", "b", "angle", "width", "height", "side"):
        par(f"region.{key}", UNITS[key], f"region parameter {key} (used by the shapes that have it)",
            **_region_limits(key))
    for key in ("center", "offset"):
        for axis in ("x", "y"):
            par(f"region.{key}_{axis}", "m", f"region {key}, {axis} (relative to the reference point)")
    par("region.n_vertices", "", f"number of vertices of a triangle/polygon (3..{MAX_VERTICES})", "Integer", 3,
        min=3, max=MAX_VERTICES)
    for k in range(1, MAX_VERTICES + 1):
        for axis in ("x", "y"):
            par(f"region.vertex[{k}].{axis}", "m", f"polygon vertex {k}, {axis}, relative to the reference point")


def _waypoint_parameters(par) -> None:
    """path.n_waypoints and path.waypoint[k].t/.x/.y (path.kind = 6): the knots of the
    clamped cubic spline of regionform.motion.paths, held at both ends; a scenario's ``speed``
    becomes knot times when its parameters are written."""
    par("path.n_waypoints", "", f"number of waypoints of a waypoint path (2..{MAX_WAYPOINTS})", "Integer", 2,
        min=2, max=MAX_WAYPOINTS)
    for k in range(1, MAX_WAYPOINTS + 1):
        par(f"path.waypoint[{k}].t", "s", f"time at which a waypoint path passes waypoint {k} (strictly increasing)",
            start=float(k - 1))
        for axis in ("x", "y"):
            par(f"path.waypoint[{k}].{axis}", "m", f"waypoint {k}, {axis} (absolute position of x_o)")


def _region_parameters_3d(par) -> None:
    par("region.shape", "", "region shape (3-D): " + _enum_doc(SHAPE_CODES_3D), "Integer", 12,
        **_code_range(SHAPE_CODES_3D))
    for key in REGION_SCALARS_3D:
        par(f"region.{key}", UNITS[key], f"region parameter {key} (used by the shapes that have it)",
            **_region_limits(key))
    for axis in AXES:
        par(f"region.center_{axis}", "m", f"region center, {axis} (relative to the reference point)")


def _motion_parameters(par) -> None:
    """region.rotation.* and region.scale.* (regionform.motion.region_motion), kind 0 = none."""
    par("region.rotation.kind", "", "rotation of the region about x_o: 0 = none, " + _enum_doc(ROTATION_CODES), "Integer", 0,
        **_code_range(ROTATION_CODES, 0))
    par("region.rotation.rate", "deg/s", "rotation rate (kind rate): theta = start + rate t")
    par("region.rotation.start", "deg", "rotation angle at t = 0 (kind rate)")
    par("region.rotation.amplitude", "deg", "theta = mean + amplitude sin(2 pi t / period + phase) (kind sinusoid)")
    par("region.rotation.period", "s", "rotation sinusoid period (kind sinusoid, > 0)", start=1.0, min=0.0)
    par("region.rotation.phase", "deg", "rotation sinusoid phase (kind sinusoid)")
    par("region.rotation.mean", "deg", "rotation sinusoid mean angle (kind sinusoid)")
    par("region.scale.kind", "", "scaling of the region about x_o: 0 = none, " + _enum_doc(SCALE_CODES), "Integer", 0,
        **_code_range(SCALE_CODES, 0))
    par("region.scale.rate", "1/s", "s = exp(rate t) (kind exponential)")
    par("region.scale.amplitude", "1", "s = mean + amplitude sin(2 pi t / period + phase) (kind sinusoid)")
    par("region.scale.period", "s", "scale sinusoid period (kind sinusoid, > 0)", start=1.0, min=0.0)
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
    inp("reference.scale", "1", f"external region scale s > 0 about x_o {over}", start=1.0, min=0.0)
    inp("reference.scale_rate", "1/s", f"external region scale rate s' {over}")
    inp("reference.scale_accel", "1/s2", f"external region scale acceleration s'' {over}")


# Finite stand-in for "no pair" in FMU outputs (FMI reals should stay finite).
NO_PAIR_SPACING = 1e300

