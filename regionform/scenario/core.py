"""Scenario files: one TOML document per simulation, validated into a :class:`Scenario`.

``load_scenario("ring")`` finds ``ring.toml`` in the current directory's ``scenarios/``
first, then among the scenarios shipped in the package (:mod:`regionform.package_data`);
``load_scenario(path)`` reads any file. Every mistake is a :class:`~regionform.errors.ScenarioError` naming the
file and the dotted key (``FILE: controller.kp: expected a positive number, got 'abc'``).
List positions in keys and messages are 1-based, like robot numbers (``events[2].leave``).
Unknown sections and keys are errors, with a did-you-mean.

Keys (default in brackets; "required" has none)::

    name          [file stem]           description  [""]
    [simulation]  stop_time (required, > start_time)   start_time [0.0]
                  output_interval [0.01] (> 0, >= step)  step [1e-3] (RK4 step, > 0)
                  max_speed [1e3] (m/s, the divergence guard)
    [robots]      count (required, whole number >= 1)   model ["point_mass"] (or "vessel", or
                  "point_mass_3d": robots in space, with 3-D regions, paths and starts; docs/three_d.md)
                  mass [1.0], damping [0.0]: point_mass(_3d) only; a number or one per robot
                  vessel [{}]: vessel only, table of the model's parameters (m11, ...)
                  heading [0.0]: vessel only, degrees, the same for every robot
                      (unicycle: also one per robot)
                  lookahead [0.1], v_max [1.0], w_max [5.0]: unicycle only (regionform.robots.unicycle),
                      m, m/s, rad/s, > 0; a number or one per robot. Positions are the point p
                      a distance lookahead ahead of the axle, the point the controller steers
                  seed [0] (random starts)   inactive [[]] (robots, 1-based, starting inactive)
                  initial (required), one of
                    { kind = "grid", spacing = 0.35, center = x_o(start_time) }
                        ceil(sqrt(N)) columns filled row by row, centred on `center`
                    { kind = "random", radius = R (required), center = x_o(start_time),
                      min_distance = 0.1 }  uniform in a disc, seeded by robots.seed
                    { kind = "file", path = "init.csv" }  header x,y, one row per robot,
                        relative to the scenario file's folder
                    { kind = "list", positions = [[x, y], ...] }
    [controller]  Ks [10] (number or one per degree of freedom; diagonal of K_s, eq. 19)
                  kp [10]  kij [25]  alpha [1]  gamma [1]  (all > 0)
                  kl [1] (number or one per objective of the region, eq. 6)
                  r [0.3] (> 0)  rN [0.5] (> r, eq. 11)   adapt [true]
                  adaptation_gain [1] (number or one per parameter; diagonal of L, eq. 20)
                  theta_hat0 [0.5 x the true parameters]: one value per parameter (every
                      robot), a list of such lists (one per robot), or "true"
    [region]      shape (required) plus that shape's keys, handed to make_region;
                  rotation [none], scale [none]: tables of a rotating / scaling region,
                  handed to motion.make_motion (Scenario.motion; None when neither is given)
    [path]        kind ["static"] plus that path's keys, handed to make_path
    [[events]]    time (>= start_time; an event after stop_time is not reached, with a
                  warning), leave [[]], join [[]] (1-based robots, at least one non-empty),
                  at [none]: one position per joining robot (else it rejoins where it left;
                  a robot that starts inactive joins at its start position)
    [metrics]     region_tolerance [0.02], spacing_tolerance [0.02] (>= 0, metres)
    [leader]      a vehicle FMU whose position, velocity and acceleration are the region's
                  reference x_o (keys in regionform.scenario.leader); such a scenario has no [path]

``Scenario.raw`` is the validated document with every default filled in (region and path
keys as the region and path report them), in plain JSON types; parsing it again gives the
same scenario. ``Scenario.warnings`` flags starts whose region demand alpha |dxi| (eq. 8)
exceeds 50 m/s: such runs diverge (measured: the paper's ring with one robot
5 m from the region already blows up at the 1e-3 s step).
"""

from __future__ import annotations

import functools
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .. import package_data
from ..errors import ScenarioError
from ..geometry.shape_registry import SHAPES, SHAPES_3D, make_region
from ..motion.path_registry import PATHS, PATHS_3D, make_path
from ..motion.region_motion import make_motion
from ..robots.robot_registry import KINEMATIC_MODELS, MODELS, MODELS_3D, make_model
from . import overrides as overrides_grammar
from .checks import _REQUIRED, _Checker, _describe, _is_list, check_top_level, demand_warnings, factory_section
from .groups import default_initial, default_sections, parse_groups
from .leader import LEADER_KEYS, check_leader_fits, parse_leader
from .starts import _INITIAL_KEYS, MAX_COORDINATE, MIN_SEPARATION, _initial_positions  # noqa: F401

__all__ = ["Event", "Scenario", "load_scenario", "parse_scenario", "scenario_path", "list_scenarios",
           "apply_overrides"]

MAX_ROBOTS = 10_000_000  # no policy (the master checks FMU capacity): beyond it the arrays exhaust memory

_SECTIONS = {
    "simulation": ("start_time", "stop_time", "output_interval", "step", "max_speed"),
    "robots": ("count", "model", "mass", "damping", "vessel", "heading", "seed", "inactive", "initial",
               "lookahead", "v_max", "w_max"),
    "controller": ("Ks", "kp", "kij", "kl", "alpha", "gamma", "r", "rN", "adapt", "adaptation_gain",
                   "theta_hat0", "inter_group_r", "inter_group_kij"),
    "metrics": ("region_tolerance", "spacing_tolerance"),
    "events": ("time", "leave", "join", "at"),
    "region": None, "path": None,  # their keys belong to the shape / the path kind
    "leader": LEADER_KEYS,  # regionform.scenario.leader
}
_TOP_KEYS = ("name", "description", *_SECTIONS, "groups")  # [[groups]]: regionform.control.groups
_ALL_INITIAL_KEYS = tuple(sorted({k for keys in _INITIAL_KEYS.values() for k in keys}))
_GAINS = {"kp": 10.0, "kij": 25.0, "alpha": 1.0, "gamma": 1.0}


@dataclass(frozen=True)
class Event:
    """Robots leaving and/or joining at ``time`` (indices 0-based here, 1-based in files)."""
    time: float
    leave: tuple[int, ...]
    join: tuple[int, ...]
    join_positions: np.ndarray | None  # (len(join), dim), or None: rejoin where it left

    def __eq__(self, other):  # the generated one would compare arrays ambiguously
        if not isinstance(other, Event):
            return NotImplemented
        a, b = self.join_positions, other.join_positions
        same = (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))
        return same and (self.time, self.leave, self.join) == (other.time, other.leave, other.join)

    def __hash__(self):
        return hash((self.time, self.leave, self.join))


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario. Arrays are read-only: one scenario may feed many runs."""
    name: str
    description: str
    source: str                     # the file, or the label given to parse_scenario
    raw: dict                       # the validated document, defaults filled in, JSON types
    start_time: float
    stop_time: float
    output_interval: float
    step: float
    max_speed: float
    n_robots: int
    model: Any                      # dynamics.DynamicsModel
    theta: np.ndarray               # (N, p) true parameters, columns as model.param_names
    initial_positions: np.ndarray   # (N, dof): position, then e.g. the vessel's heading (radians)
    initial_velocities: np.ndarray  # (N, dof)
    initially_active: np.ndarray    # (N,) bool
    Ks: np.ndarray                  # (dof,) diagonal of K_s (eq. 19)
    kp: float
    kij: float
    alpha: float
    gamma: float
    r: float
    rN: float
    kl: np.ndarray                  # (M,) one per objective of the region (eq. 6)
    adapt: bool
    adaptation_gain: np.ndarray     # (p,) diagonal of L (eq. 20)
    theta_hat0: np.ndarray          # (N, p)
    region: Any                     # regions.Region
    path: Any                       # paths.Path
    events: tuple[Event, ...]       # sorted by time, file order within a time
    region_tolerance: float
    spacing_tolerance: float
    warnings: tuple[str, ...]
    motion: Any = None              # motion.RegionMotion of a rotating/scaling region; None: static
    groups: Any = None              # groups.SwarmGroups of a scenario with [[groups]]; None: one group
    leader: Any = None              # leader.Leader of a scenario with a [leader] FMU; None: x_o is the path


# ----------------------------------------------------------------------------- finding and reading files

def list_scenarios() -> list[str]:
    """Names reachable by :func:`load_scenario` (the current directory's and the shipped ones)."""
    return package_data.names(package_data.SCENARIOS)


def scenario_path(name: str) -> Path:
    """The file behind a scenario name; the current directory's ``scenarios/`` wins."""
    return package_data.named_file(package_data.SCENARIOS, name)


def read_toml_file(path: Path, what: str = "scenario") -> dict:
    """A TOML document from ``path``; every way the file can be wrong is a one-line ScenarioError."""
    where = str(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError("no such file", source=where) from None
    except IsADirectoryError:
        raise ScenarioError(f"is a directory, not a {what} file", source=where) from None
    except OSError as exc:
        raise ScenarioError(f"cannot read the file ({exc.strerror or exc})", source=where) from None
    if b"\x00" in data:
        raise ScenarioError("binary file, expected TOML text", source=where)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})",
                            source=where) from None
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:  # its message ends "(at line L, column C)"
        raise ScenarioError(f"TOML syntax error: {exc}", source=where) from None
    if not document:
        raise ScenarioError(f"empty {what} file", source=where)
    return document


def load_scenario(source: str | os.PathLike, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read, override (dotted keys, before validation) and validate a scenario file or name.

    A bare word without suffix or slash (``"ring"``) is a name, anything else a path.
    """
    path = scenario_path(source) if package_data.is_name(source) else Path(source)
    document = read_toml_file(path)
    if overrides:
        try:
            document = apply_overrides(document, overrides)
        except ScenarioError as exc:
            raise ScenarioError(exc.message, source=str(path), key=exc.key) from None
    return parse_scenario(document, source=str(path), base_dir=path.parent)


def apply_overrides(document: dict, overrides: Mapping[str, Any]) -> dict:
    """A copy of ``document`` with dotted keys set (``{"controller.kp": 20.0}``, ``events[2].time``),
    checked against the schema (grammar: :mod:`regionform.scenario.overrides`); values are checked by
    :func:`parse_scenario`."""
    allowed = {(): _TOP_KEYS, **{(s,): keys for s, keys in _SECTIONS.items() if s != "events"},
               ("robots", "initial"): _ALL_INITIAL_KEYS, ("robots", "vessel"): None,
               ("region", "rotation"): None, ("region", "scale"): None}
    return overrides_grammar.apply_overrides(document, overrides, allowed, _SECTIONS["events"])


# ----------------------------------------------------------------------------- sections

def _simulation(chk, doc, warnings):
    sim = chk.table(doc.get("simulation"), "simulation", _SECTIONS["simulation"], required=True)
    start = chk.number(sim, "start_time", "simulation", 0.0)
    stop = chk.number(sim, "stop_time", "simulation")
    if stop <= start:
        chk.fail("simulation.stop_time", f"must be later than start_time ({start:g}), got {stop:g}")
    step = chk.number(sim, "step", "simulation", 1e-3, positive=True)
    interval = chk.number(sim, "output_interval", "simulation", 0.01, positive=True)
    if interval < step * (1 - 1e-9):  # fmpy-style rounding (0.010000000000000009) is not an error
        chk.fail("simulation.output_interval", f"must be at least the integrator step ({step:g}), got {interval:g}")
    max_speed = chk.number(sim, "max_speed", "simulation", 1e3, positive=True)
    if abs(interval / step - round(interval / step)) > 1e-6 * interval / step:
        warnings.append(f"simulation.output_interval ({interval:g} s) is not a whole number of steps ({step:g} s)")
    if step > 8e-3:
        warnings.append(f"simulation.step = {step:g} s: the paper's ring diverged at 1e-2 s; use <= 5e-3 s")
    return dict(start_time=start, stop_time=stop, output_interval=interval, step=step, max_speed=max_speed)


def _robots(chk, rob):
    """count, model, theta and what the start needs; the raw section without `initial`."""
    if "count" not in rob:
        chk.fail("robots.count", "missing required key")
    n = chk.integer(rob["count"], "robots.count", 1, MAX_ROBOTS)
    name = chk.choice(rob.get("model", "point_mass"), "robots.model", MODELS + MODELS_3D + KINEMATIC_MODELS)
    model = make_model(name)
    point_like = name in ("point_mass", "point_mass_3d")  # theta = (mass, damping) in the plane or in space
    foreign = ("vessel", "heading") if point_like else ("mass", "damping")
    foreign += ("vessel",) if name == "unicycle" else _UNICYCLE_KEYS
    for key in (k for k in foreign if k in rob):
        chk.fail(f"robots.{key}", f"not a parameter of the {name} model")
    raw = {"count": n, "model": name}
    if point_like:
        params = {key: chk.per_item(rob.get(key, default), f"robots.{key}", n, "robot", strict=key == "mass")
                  for key, default in (("mass", 1.0), ("damping", 0.0))}
        raw.update({k: v.tolist() if _is_list(rob.get(k)) else float(v[0]) for k, v in params.items()})
        theta = chk.build(model.parameters, "robots", n, **params)
    elif name == "unicycle":
        theta = _unicycle_robots(chk, rob, n, model, raw)
    else:
        params = chk.plain(chk.table(rob.get("vessel"), "robots.vessel", model.param_names), "robots.vessel")
        theta = chk.build(model.parameters, "robots.vessel", n, **params)
        # defaults filled in: a parameter not given is the model's default, the same for every robot
        raw["vessel"] = {k: params.get(k, float(theta[0, c])) for c, k in enumerate(model.param_names)}
        raw["heading"] = chk.number(rob, "heading", "robots", 0.0)
    raw["seed"] = chk.integer(rob.get("seed", 0), "robots.seed", 0)
    raw["inactive"] = [i + 1 for i in chk.robots(rob.get("inactive", []), "robots.inactive", n)]
    return n, model, np.asarray(theta, dtype=float), raw


_UNICYCLE_KEYS = ("lookahead", "v_max", "w_max")


def _unicycle_robots(chk, rob, n, model, raw):
    """theta = (lookahead, v_max, w_max) per robot and the start headings (regionform.robots.unicycle)."""
    params = {key: chk.per_item(rob.get(key, model._defaults[key]), f"robots.{key}", n, "robot")
              for key in _UNICYCLE_KEYS}
    raw.update({k: v.tolist() if _is_list(rob.get(k)) else float(v[0]) for k, v in params.items()})
    heading = rob.get("heading", 0.0)
    if _is_list(heading):
        if len(heading) != n:
            chk.fail("robots.heading", f"expected a number or a list of {n} (one per robot), got {_describe(heading)}")
        raw["heading"] = [chk.finite(h, f"robots.heading[{i + 1}]") for i, h in enumerate(heading)]
    else:
        raw["heading"] = chk.number(rob, "heading", "robots", 0.0)
    return chk.build(model.parameters, "robots", n, **params)


def _controller(chk, ctl, dof, n_objectives, theta, param_names):
    values = {"Ks": chk.per_item(ctl.get("Ks", 10.0), "controller.Ks", dof, "degree of freedom")}
    values.update({k: chk.number(ctl, k, "controller", d, positive=True) for k, d in _GAINS.items()})
    values["kl"] = chk.per_item(ctl.get("kl", 1.0), "controller.kl", n_objectives, "objective of the region")
    values["r"] = r = chk.number(ctl, "r", "controller", 0.3, positive=True)
    values["rN"] = rN = chk.number(ctl, "rN", "controller", 0.5, positive=True)
    if rN <= r:
        chk.fail("controller.rN", f"must exceed r = {r:g}, got {rN:g}: the paper requires r_N > r so that every "
                                  "robot closer than r is a neighbour (eq. 11)")
    adapt = ctl.get("adapt", True)
    if not isinstance(adapt, (bool, np.bool_)):
        chk.fail("controller.adapt", f"expected true or false, got {_describe(adapt)}")
    values["adapt"] = adapt = bool(adapt)
    n, p = theta.shape
    names = ", ".join(map(str, param_names))
    values["adaptation_gain"] = chk.per_item(ctl.get("adaptation_gain", 1.0), "controller.adaptation_gain", p,
                                             f"parameter ({names})", strict=adapt)  # unused without adaptation
    hat = ctl.get("theta_hat0", _REQUIRED)
    if hat is _REQUIRED:
        theta_hat0 = 0.5 * theta
    elif isinstance(hat, str) and hat == "true":
        theta_hat0 = theta.copy()
    elif _is_list(hat) and len(hat) and all(_is_list(v) for v in hat):
        theta_hat0 = chk.points(hat, "controller.theta_hat0", n, p)
    elif _is_list(hat) and len(hat) == p:
        theta_hat0 = np.tile(chk.points([hat], "controller.theta_hat0", 1, p), (n, 1))
    else:
        chk.fail("controller.theta_hat0", f"expected \"true\", a list of {p} numbers ({names}) or one such list "
                                          f"per robot, got {_describe(hat)}")
    values["theta_hat0"] = theta_hat0
    raw = {k: (v.tolist() if _is_list(ctl.get(k)) else float(v[0])) if isinstance(v, np.ndarray) else v
           for k, v in values.items() if k != "theta_hat0"}
    raw["theta_hat0"] = ("true" if isinstance(hat, str) else theta_hat0[0].tolist()
                         if np.all(theta_hat0 == theta_hat0[:1]) else theta_hat0.tolist())
    return values, raw


def _events(chk, doc, n, start, stop, dim, active, region, kl, alpha, path, warnings):
    listed = doc.get("events", [])
    if not isinstance(listed, list):
        chk.fail("events", f"expected [[events]] tables, got {_describe(listed)}")
    events = []
    for i, ev in enumerate(listed):  # a loop over events, not robots
        key = f"events[{i + 1}]"
        ev = chk.table(ev, key, _SECTIONS["events"], required=True)
        t = chk.number(ev, "time", key)
        if t < start:
            chk.fail(f"{key}.time", f"must not lie before the run's start_time = {start:g}, got {t:g}")
        leave = chk.robots(ev.get("leave", []), f"{key}.leave", n)
        join = chk.robots(ev.get("join", []), f"{key}.join", n)
        if not leave and not join:
            chk.fail(f"{key}.leave", "an event needs at least one robot in leave or join")
        if set(leave) & set(join):
            chk.fail(f"{key}.join", f"robot {min(set(leave) & set(join)) + 1} both leaves and joins in one event")
        at = chk.points(ev["at"], f"{key}.at", len(join), dim) if "at" in ev else None
        if at is not None:
            at.setflags(write=False)
        events.append((t, i, Event(t, leave, join, at)))
    events.sort(key=lambda e: e[0])  # stable: file order within one time
    late = [(t, i) for t, i, _ in events if t > stop]
    if late:  # a shortened run (--set simulation.stop_time=...) never reaches them: not an error
        listed = ", ".join(f"events[{i + 1}] (t = {t:g} s)" for t, i in late)
        what = "1 event" if len(late) == 1 else f"{len(late)} events"
        warnings.append(f"{what} after stop_time = {stop:g} s not reached: {listed}")
        events = [e for e in events if e[0] <= stop]
    state = active.copy()
    for t, i, ev in events:
        key, gone, there = f"events[{i + 1}]", ~state[list(ev.leave)], state[list(ev.join)]
        if gone.any():
            chk.fail(f"{key}.leave", f"robot {ev.leave[int(np.argmax(gone))] + 1} is not active at t = {t:g}")
        if there.any():
            chk.fail(f"{key}.join", f"robot {ev.join[int(np.argmax(there))] + 1} is already active at t = {t:g}")
        state[list(ev.leave)], state[list(ev.join)] = False, True
        if ev.join_positions is not None:
            x_o = chk.position(path, t, dim)
            warnings += demand_warnings(region, kl, alpha, ev.join_positions, x_o, ev.join, f"{key} (t = {t:g})")
    raw = [{"time": ev.time, "leave": [j + 1 for j in ev.leave], "join": [j + 1 for j in ev.join],
            **({"at": ev.join_positions.tolist()} if ev.join_positions is not None else {})} for _, _, ev in events]
    return tuple(ev for _, _, ev in events), raw


_MOTION_KEYS = ("rotation", "scale")


def _region_section(chk, doc):
    """The region, its motion (None without rotation/scale tables) and the raw section.

    ``rotation`` and ``scale`` (regionform.motion.region_motion) are the region's own keys in files but not
    the shape's: they are split off before the shape sees the table.
    """
    table = doc.get("region")
    tables = {}
    if isinstance(table, Mapping):
        tables = {k: chk.plain(table[k], f"region.{k}") for k in _MOTION_KEYS if k in table}
        doc = {**doc, "region": {k: v for k, v in table.items() if k not in _MOTION_KEYS}}
    region, raw = factory_section(chk, doc, "region", "shape", SHAPES + SHAPES_3D, None, make_region)
    if not tables:
        return region, None, raw
    motion = chk.build(make_motion, "region", **tables)
    raw.update({k: v for k, v in motion.params.items() if v is not None})
    return region, motion, raw


def _check_dimensions(chk, dim, model_name, path, region, motion) -> None:
    """Robots, path and region must live in the same space (3-D swarms)."""
    if region.dim != dim:
        chk.fail("region.shape", f"'{region.shape}' is a {region.dim}-D region but the {model_name} robots move in "
                                 f"{dim}-D" + ("" if dim == 3 else f" (3-D shapes: {', '.join(SHAPES_3D)})"))
    if getattr(path, "dim", 2) != dim:
        chk.fail("path", f"the '{path.kind}' path is {path.dim}-D but the {model_name} robots move in {dim}-D"
                         + (": give 3-vectors ([x, y, z]) or a helix" if dim == 3 else ""))
    if motion is not None and dim != 2:
        chk.fail("region.rotation", "rotating and scaling regions are planar only (not yet for 3-D regions)")


def parse_scenario(document: Mapping, *, source: str = "<dict>", base_dir: Path | None = None) -> Scenario:
    """Validate a parsed TOML document (keys: see the module docstring); files resolve from ``base_dir``."""
    chk = _Checker(source)
    if not isinstance(document, Mapping):
        chk.fail("document", f"expected a table of sections, got {_describe(document)}")
    if isinstance(document, Mapping):
        check_top_level(document, _TOP_KEYS, [k for k in _TOP_KEYS if k in _SECTIONS or k == "groups"],
                        ("events", "groups"), source)
    doc, warnings = chk.table(document, "document", _TOP_KEYS), []
    doc = default_sections(doc)  # [[groups]] without top-level [region] / [path]
    leader, doc = parse_leader(chk, doc)  # a [leader] replaces [path]
    raw: dict[str, Any] = {}
    for key, default in (("name", Path(source).stem if not source.startswith("<") else "unnamed"),
                         ("description", "")):
        raw[key] = doc.get(key, default)
        if not isinstance(raw[key], str):
            chk.fail(key, f"expected a string, got {_describe(raw[key])}")
    raw["simulation"] = sim = _simulation(chk, doc, warnings)
    rob = chk.table(doc.get("robots"), "robots", _SECTIONS["robots"], required=True)
    n, model, theta, raw["robots"] = _robots(chk, rob)
    dim, dof = int(model.dim), int(model.dof)
    path, raw["path"] = factory_section(chk, doc, "path", "kind", PATHS + PATHS_3D, "static",
                                         functools.partial(make_path, dim=dim))  # 3-vectors for 3-D robots
    region, motion, raw["region"] = _region_section(chk, doc)
    _check_dimensions(chk, dim, model.name, path, region, motion)
    x_start = chk.position(path, sim["start_time"], dim)
    xy, raw["robots"]["initial"] = _initial_positions(chk, rob.get("initial", default_initial(doc)), n, dim, x_start,
                                                      raw["robots"]["seed"], base_dir)
    positions = np.zeros((n, dof))
    positions[:, :dim] = xy
    # the vessel's / unicycle's heading column (one number, or one per robot for unicycles)
    positions[:, dim:] = np.radians(np.asarray(raw["robots"].get("heading", 0.0), dtype=float)).reshape(-1, 1)
    active = np.ones(n, bool)
    active[[i - 1 for i in raw["robots"]["inactive"]]] = False
    ctl = chk.table(doc.get("controller"), "controller", _SECTIONS["controller"])
    gains, raw["controller"] = _controller(chk, ctl, dof, int(region.n_objectives), theta, model.param_names)
    events, raw["events"] = _events(chk, doc, n, sim["start_time"], sim["stop_time"], dim, active, region,
                                    gains["kl"], gains["alpha"], path, warnings)
    groups, raw_groups, group_warnings = parse_groups(
        chk, doc, n=n, model=model, theta=theta, gains=gains, raw_controller=raw["controller"],
        start_time=sim["start_time"], seed=raw["robots"]["seed"], base_dir=base_dir, positions=positions)
    if groups is not None:
        raw["groups"] = raw_groups
    check_leader_fits(chk, leader, dim, groups)
    if leader is not None:
        raw["leader"] = leader.raw
    met = chk.table(doc.get("metrics"), "metrics", _SECTIONS["metrics"])
    raw["metrics"] = tol = {k: chk.number(met, k, "metrics", 0.02, nonnegative=True) for k in _SECTIONS["metrics"]}
    warnings += group_warnings if groups is not None else demand_warnings(
        region, gains["kl"], gains["alpha"], xy[active], x_start, np.flatnonzero(active),
        "start", None if motion is None else motion.frame(sim["start_time"]))
    arrays = dict(theta=theta, initial_positions=positions, initial_velocities=np.zeros((n, dof)),
                  initially_active=active, **{k: v for k, v in gains.items() if isinstance(v, np.ndarray)})
    for value in arrays.values():
        value.setflags(write=False)
    scalars = {k: v for k, v in gains.items() if not isinstance(v, np.ndarray)}
    return Scenario(name=raw["name"], description=raw["description"], source=source, raw=raw, **sim,
                    n_robots=n, model=model, **arrays, **scalars, region=region, path=path, events=events,
                    warnings=tuple(warnings), **tol, motion=motion, groups=groups, leader=leader)
