"""The swarm engine: the state, its guard, and the communication step.

The engine holds what determines the future (q, v, theta_hat, who is active, the pair list)
and delegates everything else through interfaces, so that its loop names no feature:

- the robot model (regionform.robots.dynamics: dim, dof, parameters, kinematic, its own stepper);
- the swarm structure (regionform.control.swarm: one group, or several as a composition), which
  owns the frame source (regionform.motion.frames: static, rotating / scaling, host-driven);
- the stepper (regionform.engine.steppers: numpy RK4, the compiled point-mass kernel, or the
  model's own), which advances and measures;
- the one closed-loop right-hand side (swarm.closed_loop, eqs. 1, 8-20).

One engine, two drivers: the in-process backend and the FMU slave both create an
:class:`Engine` from a :class:`~regionform.scenario.core.Scenario` and call :meth:`Engine.advance`
with the master's communication points, so both produce the same numbers by construction.

Robots are never renumbered. An inactive robot (it left, or has not joined yet) is frozen
where it is, at rest (its velocity reads zero), and takes no part in anyone's neighbour set,
region metric or V; when it joins it starts at rest where it left (or, for a robot that
starts inactive, at its start position), unless an entry position is given.
"""

from __future__ import annotations

import math

import numpy as np

from ..control.controller import Gains
from ..control.neighbours import VerletPairs
from ..control.swarm import closed_loop, swarm_structure
from ..errors import DivergenceError, RegionformError
from ..metrics import empty_metrics
from .stepper_registry import select_stepper
from .steppers import RK4Stepper, compiles_first

# Relative tolerance when counting internal steps in a communication step: fmpy passes
# step sizes such as 0.010000000000000009, which must still mean 10 steps of 1e-3.
SUBSTEP_TOLERANCE = 1e-9
# advance(): a communication step needing more RK4 steps is refused (a host's 1e300 s step would
# otherwise never return).
MAX_SUBSTEPS = 10**7


def substep_count(interval: float, step: float) -> int:
    """Number of RK4 steps of at most ``step`` covering ``interval`` (with a tolerance)."""
    return max(1, math.ceil(interval / step * (1.0 - SUBSTEP_TOLERANCE)))


COMPILE_NOTICE = "compiling the numba kernels (first run after installing, ~15 s; cached afterwards) ..."


def kernels_compile_first(scenario, backend: str, runtime: str = "python") -> bool:
    """True when running ``scenario`` on ``backend`` will first compile the numba kernels
    (never for the native FMU runtime, which is C)."""
    if backend == "fmu" and runtime == "native":
        return False
    return compiles_first(Engine(scenario).stepper, stable_copy=backend == "fmu")  # the same choice the run makes


def gains_of(scenario) -> Gains:
    """The controller constants of ``scenario`` (paper eqs. 8, 13, 14, 19, 20)."""
    return Gains(
        Ks=np.asarray(scenario.Ks, dtype=float),
        kp=float(scenario.kp),
        kij=float(scenario.kij),
        kl=np.asarray(scenario.kl, dtype=float),
        alpha=float(scenario.alpha),
        gamma=float(scenario.gamma),
        r=float(scenario.r),
        adaptation_gain=np.asarray(scenario.adaptation_gain, dtype=float),
        adapt=bool(scenario.adapt),
    )


class Engine:
    """Integrates the closed loop of eqs. 1, 8-20 for one swarm."""

    def __init__(self, scenario, *, skin: float | None = None):
        self.scenario = scenario
        self.model = scenario.model
        self.region = scenario.region
        self.path = scenario.path
        self.groups = scenario.groups
        self.dim = self.model.dim
        self.dof = self.model.dof
        self.kinematic = self.model.kinematic
        self.n_robots = scenario.n_robots
        self.step = float(scenario.step)
        self.max_speed = float(scenario.max_speed)
        self.theta = np.array(scenario.theta, dtype=float)
        self.gains = gains_of(scenario)
        self.swarm = swarm_structure(scenario, self.gains)
        self.rN = float(scenario.rN)
        self.pairs = VerletPairs(self.rN, 0.5 * self.rN if skin is None else skin)
        self.time = float(scenario.start_time)
        self.q = np.array(scenario.initial_positions, dtype=float)
        self.v = np.array(scenario.initial_velocities, dtype=float)
        self.theta_hat = np.array(scenario.theta_hat0, dtype=float)
        self.active = np.array(scenario.initially_active, dtype=bool)
        self._refresh_members()
        self._stepper = select_stepper(self)
        self._rk4 = RK4Stepper()  # while the chosen stepper cannot run the swarm (a host turns the region)
        self._stepper.start(self)

    def retune(self, scenario) -> None:
        """Use the gains of ``scenario`` (eqs. 8-20: K_s, k_p, k_ij, k_l, alpha, gamma, L, adapt),
        its max_speed and its groups' gains from the next step on; the state, the region, the
        path, r and the host's reference are this engine's (a host's tunable FMU parameters)."""
        if float(scenario.r) != self.gains.r:
            raise RegionformError("retune changes gains only, not r")
        frames = self.swarm.frame_state()
        self.gains = gains_of(scenario)
        self.max_speed = float(scenario.max_speed)
        self.groups = scenario.groups
        self.swarm = swarm_structure(scenario, self.gains)
        self.swarm.set_frame_state(*frames)
        self._stepper = select_stepper(self)  # the compiled path holds the gains it was made with

    @property
    def stepper(self):
        """The stepper that advances the swarm as it is now."""
        return self._stepper if self._stepper.runs_now(self.swarm) else self._rk4

    @property
    def kernel_name(self) -> str:
        """Which path advances the swarm: "numba" or "numpy" (also while a host moves the region)."""
        return self.stepper.name

    @property
    def motion(self):
        """The region's motion in use (motion.RegionMotion, a host's, or None: translating)."""
        return self.swarm.motion

    def reference(self, t: float):
        """Region reference x_o(t), its velocity and acceleration."""
        return self.swarm.reference(t)

    # ------------------------------------------------------------------ inputs
    def _refresh_members(self) -> None:
        self._members = np.flatnonzero(self.active)
        self._all_active = len(self._members) == self.n_robots
        self.pairs.invalidate()

    def apply_inputs(self, active: np.ndarray, entry_positions: np.ndarray | None = None) -> None:
        """Switch robots on and off (joining and leaving) at the current time.

        A robot switched on starts at rest at ``entry_positions[i]``, or where it left when
        no entry is given (``entry_positions`` None, or a row of NaN: the FMU's default), and
        keeps its parameter estimate; a robot switched off is frozen at rest and ignored by
        everyone.
        """
        active = np.asarray(active, dtype=bool)
        if active.shape != (self.n_robots,):
            raise RegionformError(f"active must hold {self.n_robots} flags, got shape {active.shape}")
        # the bytes first: an FMU hands its flags over at every step, nearly always unchanged
        if active.tobytes() == self.active.tobytes() or np.array_equal(active, self.active):
            return
        joining = active & ~self.active
        if entry_positions is not None and joining.any():
            entry = np.asarray(entry_positions, dtype=float).reshape(self.n_robots, self.dim)
            given = joining & ~np.all(np.isnan(entry), axis=1)
            if not np.all(np.isfinite(entry[given])):
                bad = int(np.flatnonzero(given & ~np.all(np.isfinite(entry), axis=1))[0]) + 1
                raise RegionformError(f"entry position of joining robot {bad} is not finite (NaN in every "
                                      "coordinate: where it left)")
            self.q[given, : self.dim] = entry[given]
        self.v[joining | ~active] = 0.0  # joiners start at rest; robots that left read zero velocity
        self.active = active.copy()
        self._refresh_members()

    def set_external_reference(self, enabled: bool, position=None, velocity=None, acceleration=None) -> None:
        """Let a host steer the region: x_o(t) = p + v (t - t_c) + a (t - t_c)^2 / 2 from now on.

        The reference is extrapolated consistently with its own velocity and acceleration
        over a communication step, so eqs. 14-15 see a smooth x_o.
        """
        self.swarm.set_external_reference(self.time, enabled, position, velocity, acceleration)

    def set_external_motion(self, enabled: bool, **inputs) -> None:
        """Let a host turn and scale the region from now on (t_c = the current time, dt = t - t_c):

            theta(t) = angle + omega dt + omega_dot dt^2/2          [rad, rad/s, rad/s^2]
            s(t)     = scale + scale_rate dt + scale_accel dt^2/2   [1, 1/s, 1/s^2], s > 0

        (inputs angle, omega, omega_dot [0], scale [1], scale_rate, scale_accel [0]) in place
        of the scenario's region.rotation / region.scale (or its static frame: the swarm then
        runs on the numpy path while this is on, as for a built-in motion). ``enabled`` false
        returns to the scenario's own frame. The extrapolation has consistent derivatives, so
        eqs. 14-15 (with w, docs/dynamic_regions.md) see a C2 frame; advance() refuses a step
        over which s would reach 0.
        """
        self.swarm.set_external_motion(self.time, enabled, **inputs)

    # ------------------------------------------------------------------ the stepper's access
    def active_state(self):
        """(q, v, theta_hat, theta) of the active robots, in robot order (views when all are active)."""
        if self._all_active:
            return self.q, self.v, self.theta_hat, self.theta
        m = self._members
        # ndarray.take: the rows of fancy indexing, a quarter of its time (called twice per output point)
        return self.q.take(m, axis=0), self.v.take(m, axis=0), self.theta_hat.take(m, axis=0), self.theta.take(m, axis=0)

    def store_active(self, q, v, th) -> None:
        """Write the active robots' new state (the rows of :meth:`active_state`)."""
        if self._all_active:
            self.q, self.v, self.theta_hat = q, v, th
        else:
            m = self._members
            self.q[m], self.v[m], self.theta_hat[m] = q, v, th

    @property
    def members(self) -> np.ndarray:
        """0-based indices of the active robots: row k of :meth:`active_state` is robot members[k]."""
        return self._members

    def global_robot(self, local: int) -> int:
        """0-based robot number of row ``local`` of :meth:`active_state`."""
        return int(self._members[local])

    def swarm_view(self):
        """The swarm structure for the robots active now."""
        return self.swarm.view(self._members, self._all_active)

    def rhs(self, t, q, v, theta_hat, theta):
        """Time derivatives of (q, v, theta_hat) of the active robots (eqs. 1, 8-20)."""
        return closed_loop(self.model, self.swarm_view(), self.pairs, t, q, v, theta_hat, theta)

    def details(self, t, q, v, theta_hat, theta) -> dict:
        """Every term of :meth:`rhs` (f, s, u, x_o, dxi, drho, x_r', x_r'', gains, r_ij, k_ij, ...)."""
        return closed_loop(self.model, self.swarm_view(), self.pairs, t, q, v, theta_hat, theta, details=True)

    def check_state(self, t, q, v, th) -> None:
        """The divergence guard: raise DivergenceError naming time and robot for a non-finite
        state or a robot faster than ``max_speed``."""
        finite = np.isfinite(q).all(axis=1) & np.isfinite(v).all(axis=1) & np.isfinite(th).all(axis=1)
        if not finite.all():
            robot = self.global_robot(np.flatnonzero(~finite)[0]) + 1
            raise DivergenceError(t, robot, "state is not finite")
        speed = np.sqrt(np.einsum("ij,ij->i", v[:, : self.dim], v[:, : self.dim]))
        worst = int(np.argmax(speed))
        if speed[worst] > self.max_speed:
            robot = self.global_robot(worst) + 1
            raise DivergenceError(t, robot, f"speed {speed[worst]:.3g} m/s exceeds max_speed {self.max_speed:g} m/s")

    # ------------------------------------------------------------------ the step
    def advance(self, t: float, interval: float) -> None:
        """Integrate from communication point ``t`` over ``interval`` with RK4 substeps.

        Raises :class:`DivergenceError` (naming time and robot) as soon as a state is
        non-finite or a robot is faster than ``max_speed``; the state is then left at the
        last good substep.
        """
        if not (interval > 0 and math.isfinite(interval)):
            raise RegionformError(f"communication step must be a positive number, got {interval!r}")
        if not math.isfinite(t) or abs(t - self.time) > 1e-9 * max(1.0, abs(t)):
            raise RegionformError(f"communication point t = {t!r} does not continue from t = {self.time!r}")
        self.swarm.check_step(t, interval)
        n = substep_count(interval, self.step)
        if n > MAX_SUBSTEPS:
            raise RegionformError(
                f"communication step {interval!r} s needs {n} RK4 steps of simulation.step = {self.step!r} s; "
                f"at most {MAX_SUBSTEPS} per step")
        self.stepper.advance(self, t, interval / n, n)
        self.time = t + interval

    # ---------------------------------------------------------------- metrics
    def measure(self) -> dict:
        """Metrics of the current state (metrics.METRIC_NAMES): V (eq. 22), region violation,
        spacing, counts; a grouped swarm adds inter_group_rate (docs/groups.md)."""
        q, v, th, theta = self.active_state()
        if len(q) == 0:
            return empty_metrics()
        self.pairs.update(q if q.shape[1] == self.dim else q[:, : self.dim])
        return self.stepper.measure(self, q, v, th, theta)

    def lyapunov_rise_bound(self) -> float:
        """A bound on dV/dt at the current state where V may rise by design: a scaling region
        (docs/dynamic_regions.md) or groups moving apart (docs/groups.md); 0 otherwise (eq. 30)."""
        if len(self._members) < 2:
            return 0.0
        pos = self.active_state()[0][:, : self.dim]
        return self.swarm.rise_bound(self.time, pos, self.pairs, self.measure)

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """A deep copy of everything that determines the future (FMU state, replays)."""
        external, external_motion = self.swarm.frame_state()
        return {
            "time": self.time,
            "q": self.q.copy(),
            "v": self.v.copy(),
            "theta_hat": self.theta_hat.copy(),
            "active": self.active.copy(),
            "external": external,
            "pairs": self.pairs.get_state(),
            "external_motion": external_motion,
        }

    def set_state(self, state: dict) -> None:
        self.time = float(state["time"])
        self.q = state["q"].copy()
        self.v = state["v"].copy()
        self.theta_hat = state["theta_hat"].copy()
        self.active = state["active"].copy()
        self._members = np.flatnonzero(self.active)
        self._all_active = len(self._members) == self.n_robots
        self.pairs.set_state(state["pairs"])
        # states saved before the external motion existed have none
        self.swarm.set_frame_state(state["external"], state.get("external_motion"))
