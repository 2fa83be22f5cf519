"""regionform FMU slave: FMI 2.0 co-simulation of a swarm under region following control.

This file is a template: the build replaces the upper-case placeholders with this build's
unique names (FMI 2.0 has no arrays, so the robot count is fixed per build, and two FMUs
in one process must not share a Python module). The slave only declares variables and
delegates: the numbers come from the same ``Engine`` the in-process backend uses, built
from a scenario document that the ordinary scenario validation checks.
"""

import importlib
import math
import os
import sys

import numpy as np
from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Status

N_ROBOTS = __N_ROBOTS__
MODEL_NAME = "__MODEL_NAME__"
GROUPS = __GROUPS__  # built with the [[groups]] parameters
# This build's GUID, the content hash of its modelDescription.xml (regionform.fmi.model_description):
# serialized states carry it.
GUID = "__GUID__"
rf = importlib.import_module("__PACKAGE__")
# numba keys its compilation cache by source path, and this package copy sits in a fresh
# temporary folder per extraction: the engine's kernels load from a stable copy instead
# (REGIONFORM_CACHE_DIR, default ~/.cache/regionform), so a warm start skips compilation.
_KERNELS = importlib.import_module("__PACKAGE__.engine.kernels").use_stable_copy("__PACKAGE__.engine")
from __PACKAGE__.fmi import variables as fv  # noqa: E402
from __PACKAGE__.engine.core import Engine  # noqa: E402
from __PACKAGE__.metrics import COUNT_METRICS, METRIC_NAMES, REAL_METRICS  # noqa: E402
from __PACKAGE__.errors import RegionformError  # noqa: E402
from __PACKAGE__.motion.region_motion import EXTERNAL_MOTION_INPUTS, differenced_hold  # noqa: E402
from __PACKAGE__.scenario.core import parse_scenario  # noqa: E402
from __PACKAGE__.robots.robot_registry import make_model  # noqa: E402
from __PACKAGE__.fmi import fmu_state  # noqa: E402
from __PACKAGE__.fmi.value_store import ValueStore, VariableLayout  # noqa: E402
from __PACKAGE__.fmi.table import paused_gc  # noqa: E402

_MODEL = make_model(MODEL_NAME)


def _load_layout():
    """This build's value layout, written beside this script at build time with the build's start
    values: rebuilding the variable table here would cost a second at 10,000 robots."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "layout.npz")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise RegionformError(f"this FMU lacks its value layout ({exc}): rebuild it") from None
    with paused_gc():  # 130,000 names at 10,000 robots (regionform.fmi.table.paused_gc)
        return VariableLayout.from_bytes(data, GUID, source=path)


_LAYOUT = _load_layout()
_REAL_OUTPUT_SLOTS = _LAYOUT.slot[_LAYOUT.real_outputs()]  # real_output_bytes' order
_DIM = _MODEL.dim  # 2, or 3 for FMUs built with --dim 3 (robot[i].z, robot[i].vz, ...)
_AXES = ("x", "y", "z")[:_DIM]
_ROBOT_OUT = _LAYOUT.slots([f"robot[{i}].{a}" for i in range(1, N_ROBOTS + 1)
                     for a in (*_AXES, *(f"v{a}" for a in _AXES))]).reshape(N_ROBOTS, 2 * _DIM)
# contiguous (N, dim) slot arrays: numpy assigns through them ~8x faster than through strided views
_POSITION_OUT = np.ascontiguousarray(_ROBOT_OUT[:, 0:_DIM])
_VELOCITY_OUT = np.ascontiguousarray(_ROBOT_OUT[:, _DIM:])
_ACTIVE = _LAYOUT.slots([f"robot[{i}].active" for i in range(1, N_ROBOTS + 1)])
_ENTRY = _LAYOUT.slots([f"robot[{i}].{a}_entry" for i in range(1, N_ROBOTS + 1) for a in _AXES]).reshape(N_ROBOTS, _DIM)
_REF = _LAYOUT.slots([f"reference.{p}{a}" for p in ("", "v", "a") for a in _AXES])
_USE_EXTERNAL = _LAYOUT.slot_of("reference.use_external")
_DIFFERENCED = _LAYOUT.slot_of("reference.derivatives")  # 1: velocity and acceleration from the positions
_SAMPLES_KEPT = 3  # the quadratic of motion.differenced_hold
# planar FMUs: the host may turn and scale the region (reference.use_external_motion, angle, ...)
_MOTION_KEYS = EXTERNAL_MOTION_INPUTS
_MOTION_IN = _LAYOUT.slots([f"reference.{k}" for k in _MOTION_KEYS]) if "reference.angle" in _LAYOUT.reference else None
# unicycles (regionform.robots.unicycle) also publish their headings, the stored coordinate after p
_HEADING_OUT = _LAYOUT.slots([f"robot[{i}].heading" for i in range(1, N_ROBOTS + 1)]) if "robot[1].heading" in _LAYOUT.reference else None
_METRIC_SLOT = {name: _LAYOUT.slot_of(name) for name in METRIC_NAMES}
_USE_EXTERNAL_MOTION = _LAYOUT.slot_of("reference.use_external_motion") if _MOTION_IN is not None else None
_STATE_LAYOUT = fmu_state.StateLayout(
    guid=GUID, model_identifier="__CLASS_NAME__", n_robots=N_ROBOTS, dim=_DIM, dof=_MODEL.dof,
    n_params=len(_MODEL.param_names), value_counts=_LAYOUT.value_counts,
)


def _kernel_notice():
    """(message, status) on the compiled kernel, logged by every new instance: a missing numba
    is a warning (the same numbers, several times slower), its presence debug information."""
    if not _KERNELS.AVAILABLE:
        return ("numba is not importable in this Python: every step runs on numpy (the same numbers, "
                "several times slower); install numba>=0.60 into the Python the FMU uses", Fmi2Status.warning)
    if _KERNELS.requested_kernel() == "numpy":
        return (f"{_KERNELS.KERNEL_ENV}=numpy: every step runs on numpy", Fmi2Status.warning)
    return (f"kernel: numba {_KERNELS.numba.__version__} ({_KERNELS.__file__}) steps planar point-mass swarms "
            "in one static region; other swarms step on numpy", Fmi2Status.ok)


_KERNEL_NOTICE = _kernel_notice()


def _follow_this_extraction(resources):
    """Let this build's package find its not-yet-imported modules in this FMU's resources.

    The package is imported once per process, from the first extraction of the FMU. Hosts
    such as fmpy's simulate_fmu delete that folder when its run ends, so a later instance of
    the same build (extracted elsewhere) must not look for lazily imported modules there.
    """
    if not resources:
        return
    root = os.path.join(resources, "__PACKAGE__")
    for name, module in list(sys.modules.items()):
        if name != "__PACKAGE__" and not name.startswith("__PACKAGE__."):
            continue
        search = getattr(module, "__path__", None)
        folder = os.path.join(root, *name.split(".")[1:])
        if search is not None and folder not in search and os.path.isdir(folder):
            search.insert(0, folder)


class __CLASS_NAME__(Fmi2Slave):

    author = "regionform"
    description = f"Region following formation control (Cheah, Hou, Slotine) of {N_ROBOTS} robots"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _follow_this_extraction(kwargs.get("resources"))
        self.guid = GUID
        self.log(*_KERNEL_NOTICE)
        # No pythonfmu variable objects: every value lives in the store (one array per type),
        # and the get_*/set_* overrides below serve them vectorised.
        self._store = ValueStore(_LAYOUT, {})  # the layout's starts are this build's start values
        self._engine = None
        self._phase = "instantiated"
        self._start_time = 0.0
        self._failed = None
        self._stale = False  # the metric outputs lag the engine's state (see _measure)
        self._initial_dirty = True  # Initialization Mode: the outputs lag the values set since
        self._retune = False  # a tunable parameter was set: applied at the next step
        self._applied_tunables = None  # the tunable values the engine uses
        self._reference_samples = []  # (t, reference position) at the last communication points

    # ---- FMI value access, vectorised ---------------------------------------------
    def _get(self, vrs, kind):
        if self._phase == "initialization" and self._initial_dirty:
            self._initial_outputs()
        slots, metrics = self._store.lookup(vrs, kind)
        # The metric outputs need a full Engine.measure(): computed on the first read after a
        # step (positions and velocities are copied at every step, which is cheap).
        if metrics and self._stale:
            self._measure()
        return self._store.values[kind][slots].tolist()

    def _set(self, vrs, values, kind):
        if self._store.set(vrs, values, kind, self._phase):
            self._retune = True  # a tunable parameter: applied at the next step
        if self._phase == "initialization":
            self._initial_dirty = True

    def real_output_references(self):
        """The Real outputs' value references: the C wrapper buffers these between changes."""
        return _LAYOUT.real_outputs()

    def real_output_bytes(self):
        """Every Real output, in real_output_references() order, as native doubles: the C
        wrapper copies them into its buffer at once (no Python float per value)."""
        if self._phase == "initialization" and self._initial_dirty:
            self._initial_outputs()
        if self._stale:  # the metrics are among them
            self._measure()
        return self._store.values[0][_REAL_OUTPUT_SLOTS].tobytes()

    def get_real(self, vrs):
        return self._get(vrs, 0)

    def get_integer(self, vrs):
        return self._get(vrs, 1)

    def get_boolean(self, vrs):
        return self._get(vrs, 2)

    def set_real(self, vrs, values):
        self._set(vrs, values, 0)

    def set_integer(self, vrs, values):
        self._set(vrs, values, 1)

    def set_boolean(self, vrs, values):
        self._set(vrs, values, 2)

    # ---- life cycle ----------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._phase != "instantiated":
            raise RegionformError(f"fmi2SetupExperiment called in state '{self._phase}'")
        if not np.isfinite(start_time):
            raise RegionformError(f"fmi2SetupExperiment: start time must be finite, got {start_time!r}")
        self._start_time = float(start_time)

    def enter_initialization_mode(self):
        if self._phase != "instantiated":
            raise RegionformError(f"fmi2EnterInitializationMode called in state '{self._phase}'")
        self._phase = "initialization"
        self._initial_dirty = True

    def exit_initialization_mode(self):
        if self._phase != "initialization":
            raise RegionformError(f"fmi2ExitInitializationMode called in state '{self._phase}'")
        if self._initial_dirty or self._engine is None:
            self._initial_outputs()
        self.log(f"the swarm steps on the {self._engine.kernel_name} path", Fmi2Status.ok)
        self._phase = "stepping"
        self._retune = False

    def _initial_outputs(self):
        """The engine and outputs of the values set so far (Initialization Mode): positions from
        their start values, metrics with the host's reference inputs when use_external is set."""
        try:
            engine = Engine(self._scenario(with_inactive=True))
        except RegionformError as exc:
            self.log(f"invalid parameters: {exc}", Fmi2Status.error)
            raise
        self._engine = engine
        self._applied_tunables = self._store.tunable_values()
        self._reference_samples = []
        self._apply_reference_inputs(self._start_time)
        self._initial_dirty = False
        self._publish()

    def _scenario(self, with_inactive=False):
        """The scenario the parameter values describe (the scenario validation checks them)."""
        with paused_gc():  # every parameter by name: 90,000 of them at 10,000 robots
            doc = fv.document_from_parameters(
                self._store.parameter_values(), N_ROBOTS, _MODEL, start_time=self._start_time,
                stop_time=self._start_time + 1e9)
        if with_inactive:
            doc["robots"]["inactive"] = [int(i) + 1 for i in np.flatnonzero(~self._store.values[2][_ACTIVE])]
        return parse_scenario(doc, source="FMU parameters")

    def _apply_reference_inputs(self, time):
        """The host's region reference and motion inputs at communication point ``time``."""
        engine = self._engine
        reals, ints, bools = self._store.values
        if not bools[_USE_EXTERNAL]:  # the scenario's path (this runs at every step: no values read)
            self._reference_samples = []
            engine.set_external_reference(False)
        else:
            ref = reals[_REF]
            position, velocity, acceleration = ref[0:_DIM], ref[_DIM:2 * _DIM], ref[2 * _DIM:3 * _DIM]
            if ints[_DIFFERENCED] == 1:  # from the positions at this and the last two points
                kept = [(t, x) for t, x in self._reference_samples if t < time][1 - _SAMPLES_KEPT:]
                self._reference_samples = kept + [(float(time), tuple(position.tolist()))]
                velocity, acceleration = differenced_hold(self._reference_samples)
            engine.set_external_reference(True, position, velocity, acceleration)
        if _MOTION_IN is not None:
            moving = bool(bools[_USE_EXTERNAL_MOTION])
            inputs = dict(zip(_MOTION_KEYS, reals[_MOTION_IN].tolist())) if moving else {}
            try:
                engine.set_external_motion(moving, **inputs)
            except rf.errors.ParameterError as exc:  # an input out of range: name it as the host sees it
                message = f"reference.{exc.key}: {exc.message}"
                self.log(message, Fmi2Status.error)
                raise RegionformError(message) from None

    def _apply_tunables(self):
        """Gains set since the last step act from this step on (Engine.retune); values equal to
        those the engine has leave it as it is."""
        now = self._store.tunable_values()
        if self._applied_tunables is not None and all(np.array_equal(a, b) for a, b in zip(now, self._applied_tunables)):
            self._retune = False
            return
        try:
            self._engine.retune(self._scenario())
            self._applied_tunables = now
        except RegionformError as exc:
            self.log(f"invalid parameters: {exc}", Fmi2Status.error)
            raise
        self._retune = False

    def do_step(self, current_time, step_size):
        if self._phase != "stepping":
            raise RegionformError(f"fmi2DoStep called in state '{self._phase}' (initialise the FMU first)")
        if self._failed:
            raise RegionformError(f"the simulation already failed: {self._failed}")
        if not step_size > 0:
            raise RegionformError(f"communication step size must be positive, got {step_size!r}")
        engine = self._engine
        if self._retune:
            self._apply_tunables()
        reals, bools = self._store.values[0], self._store.values[2]
        engine.apply_inputs(bools[_ACTIVE], reals[_ENTRY])
        self._apply_reference_inputs(current_time)
        start = (engine.q.copy(), engine.v.copy(), engine.theta_hat.copy())
        try:
            engine.advance(current_time, step_size)
        except rf.errors.DivergenceError as exc:
            # fmi2Discard: the outputs hold the state at fmi2LastSuccessfulTime, this step's start
            engine.q, engine.v, engine.theta_hat = start
            engine.time = current_time
            self._failed = str(exc)  # the engine's words, as the native runtime and the in-process run give them
            self._publish()
            self.log(f"the outputs hold the state at t = {current_time:.6g} s (fmi2LastSuccessfulTime)")
            self.log(self._failed, Fmi2Status.discard)
            return False
        except RegionformError as exc:  # e.g. the host's reference.scale would reach 0 within this step
            self.log(str(exc), Fmi2Status.error)
            raise
        self._publish(metrics=False)
        return True

    def terminate(self):
        if self._phase != "stepping":
            raise RegionformError(f"fmi2Terminate called in state '{self._phase}' (only after initialisation)")
        self._phase = "terminated"

    def _publish(self, metrics=True):
        """Copy the engine's state into the output variables, and its metrics (``metrics``) or
        mark them stale, for the first read of one of them to compute (:meth:`_measure`)."""
        e = self._engine
        reals = self._store.values[0]
        reals[_POSITION_OUT] = e.q[:, 0:_DIM]
        reals[_VELOCITY_OUT] = e.v[:, 0:_DIM]
        if _HEADING_OUT is not None:
            reals[_HEADING_OUT] = e.q[:, 2]
        if metrics:
            self._measure()
        else:
            self._stale = True

    def _measure(self):
        """Copy the engine's metrics into V, max_violation, min_spacing, n_inside, n_active.
        The engine only changes in do_step, so a late read sees the same numbers as at the step."""
        reals, ints = self._store.values[0], self._store.values[1]
        m = self._engine.measure()
        spacing = m["min_spacing"] if math.isfinite(m["min_spacing"]) else fv.NO_PAIR_SPACING
        for name in REAL_METRICS:
            reals[_METRIC_SLOT[name]] = spacing if name == "min_spacing" else m[name]
        for name in COUNT_METRICS:
            ints[_METRIC_SLOT[name]] = m[name]
        self._stale = False

    # ---- FMU state: the engine's arrays and every variable value --------------------
    def _get_fmu_state(self):
        return {
            "values": self._store.copy_values(),
            "phase": self._phase,
            "start_time": self._start_time,
            "failed": self._failed,
            "stale": self._stale,
            "engine": None if self._engine is None else self._engine.get_state(),
            "reference_samples": list(self._reference_samples),
        }

    def _set_fmu_state(self, state):
        # All or nothing: an engine the state needs is built before anything is replaced.
        engine = None
        reused = False
        if state["engine"] is not None:
            engine = self._engine
            reused = (engine is not None and state["start_time"] == self._start_time
                      and self._store.same_parameters(state["values"]))
            if not reused:
                # A state saved after initialisation, set into a fresh instance or one that was
                # initialised with other parameters: the engine of the state's parameters.
                parameters = self._store.parameter_values(state["values"])
                doc = fv.document_from_parameters(
                    parameters, N_ROBOTS, _MODEL, start_time=state["start_time"], stop_time=state["start_time"] + 1e9
                )
                engine = Engine(parse_scenario(doc, source="FMU parameters"))
            engine.set_state(state["engine"])
        self._store.restore(state["values"])
        self._phase = state["phase"]
        self._start_time = state["start_time"]
        self._failed = state["failed"]
        self._stale = state["stale"]
        self._engine = engine
        if engine is not None and not reused:  # built from the state's own values
            self._applied_tunables = self._store.tunable_values()
        self._reference_samples = list(state.get("reference_samples", ()))
        self._initial_dirty = self._phase == "initialization" or engine is None
        self._retune = False
        if reused:  # its gains may lag the values set since it last stepped: the state's own
            self._apply_tunables()

    @staticmethod
    def _fmu_state_to_bytes(state):
        return fmu_state.state_to_bytes(state, _STATE_LAYOUT)

    @staticmethod
    def _fmu_state_from_bytes(data):
        # Data only: a versioned binary layout checked field by field (regionform.fmi.fmu_state).
        return fmu_state.state_from_bytes(data, _STATE_LAYOUT)

