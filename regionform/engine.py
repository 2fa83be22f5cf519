"""The swarm engine: state, right-hand side and fixed-step RK4 over a communication step.

One engine, two drivers: the in-process backend and the FMU slave both create an
:class:`Engine` from a :class:`~regionform.scenario.Scenario` and call :meth:`Engine.advance`
with the master's communication points, so both produce the same numbers by construction.

Robots are never renumbered. An inactive robot (it left, or has not joined yet) is frozen
where it is and takes no part in anyone's neighbour set, region metric or V; when it joins
it starts at rest at its entry position (by default where it left).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .controller import Gains, control, lyapunov, reference_velocity, region_terms, scaling_rate, spacing_terms
from .errors import DivergenceError, ParameterError, RegionformError, did_you_mean
from .motion import EXTERNAL_MOTION_INPUTS, ExtrapolatedMotion
from .neighbours import VerletPairs, nearest_spacing

# Relative tolerance when counting internal steps in a communication step: fmpy passes
# step sizes such as 0.010000000000000009, which must still mean 10 steps of 1e-3.
SUBSTEP_TOLERANCE = 1e-9
# measure(): robots with every objective f_l below -VIOLATION_SCREEN (m^2) are inside for sure.
VIOLATION_SCREEN = 1e-6


def substep_count(interval: float, step: float) -> int:
    """Number of RK4 steps of at most ``step`` covering ``interval`` (with a tolerance)."""
    return max(1, math.ceil(interval / step * (1.0 - SUBSTEP_TOLERANCE)))


class Engine:
    """Integrates the closed loop of eqs. 1, 8-20 for one swarm."""

    def __init__(self, scenario, *, skin: float | None = None):
        self.scenario = scenario
        self.model = scenario.model
        self.region = scenario.region
        self.path = scenario.path
        self.dim = self.model.dim
        self.dof = self.model.dof
        self.n_robots = scenario.n_robots
        self.step = float(scenario.step)
        self.max_speed = float(scenario.max_speed)
        self.theta = np.array(scenario.theta, dtype=float)
        self.gains = Gains(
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
        self.rN = float(scenario.rN)
        self.pairs = VerletPairs(self.rN, 0.5 * self.rN if skin is None else skin)
        self.time = float(scenario.start_time)
        self.q = np.array(scenario.initial_positions, dtype=float)
        self.v = np.array(scenario.initial_velocities, dtype=float)
        self.theta_hat = np.array(scenario.theta_hat0, dtype=float)
        self.active = np.array(scenario.initially_active, dtype=bool)
        self._external = None  # (time, position, velocity, acceleration) when a host steers x_o
        # a rotating / scaling region (regionform.motion): numpy path only, see _rhs_moving
        self._builtin_motion = getattr(scenario, "motion", None)
        # the motion in use: the built-in one, or the host's while set_external_motion is on
        self.motion = self._builtin_motion
        self._external_motion = None  # ExtrapolatedMotion while a host turns / scales the region
        # several groups (regionform.groups): numpy path only, see groups.group_rhs
        self.groups = getattr(scenario, "groups", None)
        # A kinematic model (regionform.unicycle) has its own branch in advance(); its
        # parameters are known, so the estimates are the true values (nothing adapts).
        self.kinematic = bool(getattr(self.model, "kinematic", False))
        self._refresh_members()
        self._kernel = self._select_kernel()
        if self.kinematic:
            from .unicycle import refresh_point_velocity

            self.theta_hat = self.theta.copy()
            refresh_point_velocity(self, self.time)  # v holds p' of the state, from the start

    def _select_kernel(self):
        """The compiled point-mass path (regionform.kernels) when it can run this swarm, else None.

        ``REGIONFORM_KERNEL=numpy|numba`` forces a path; numba then fails loudly if it cannot run.
        """
        from . import kernels

        wanted = kernels.requested_kernel()
        if wanted not in kernels.KERNEL_CHOICES:
            hint = did_you_mean(wanted, kernels.KERNEL_CHOICES)
            raise ParameterError(kernels.KERNEL_ENV, f"must be one of {', '.join(kernels.KERNEL_CHOICES)}, got {wanted!r}{hint}")
        if wanted == "numpy":
            return None
        reason = kernels.unsupported_reason(self.model, self.region)
        if reason is None and self.motion is not None:
            reason = "the compiled path has no rotating or scaling regions (region.rotation / region.scale)"
        if reason is None and self.dim != 2:
            reason = "the compiled path is planar; 3-D swarms (docs/three_d.md) run on numpy"
        if reason is None and self.groups is not None:
            reason = "the compiled path has one region and one r for all robots, not [[groups]]"
        if reason is None:
            return kernels.PointMassKernel(self.region, self.gains, self.max_speed)
        if wanted == "numba":
            raise ParameterError(kernels.KERNEL_ENV, f"numba was asked for, but {reason}")
        return None

    @property
    def kernel_name(self) -> str:
        """Which path advances the swarm: "numba" or "numpy" (also while a host moves the region)."""
        return "numpy" if self._kernel is None or self._external_motion is not None else "numba"

    # ------------------------------------------------------------------ inputs
    def _refresh_members(self) -> None:
        self._members = np.flatnonzero(self.active)
        self._all_active = len(self._members) == self.n_robots
        self.pairs.invalidate()

    def apply_inputs(self, active: np.ndarray, entry_positions: np.ndarray | None = None) -> None:
        """Switch robots on and off (joining and leaving) at the current time.

        A robot switched on starts at rest at ``entry_positions[i]`` (when given) and keeps
        its parameter estimate; a robot switched off is frozen and ignored by everyone.
        """
        active = np.asarray(active, dtype=bool)
        if active.shape != (self.n_robots,):
            raise RegionformError(f"active must hold {self.n_robots} flags, got shape {active.shape}")
        if np.array_equal(active, self.active):
            return
        joining = active & ~self.active
        if entry_positions is not None and joining.any():
            entry = np.asarray(entry_positions, dtype=float)
            if not np.all(np.isfinite(entry[joining])):
                bad = int(np.flatnonzero(joining & ~np.all(np.isfinite(entry), axis=1))[0]) + 1
                raise RegionformError(f"entry position of joining robot {bad} is not finite")
            self.q[joining, : self.dim] = entry[joining]
        self.v[joining] = 0.0
        self.active = active.copy()
        self._refresh_members()

    def set_external_reference(self, enabled: bool, position=None, velocity=None, acceleration=None) -> None:
        """Let a host steer the region: x_o(t) = p + v (t - t_c) + a (t - t_c)^2 / 2 from now on.

        The reference is extrapolated consistently with its own velocity and acceleration
        over a communication step, so eqs. 14-15 see a smooth x_o.
        """
        if not enabled:
            self._external = None
            return
        if self.groups is not None:
            raise RegionformError("an external region reference cannot steer [[groups]]: each group follows its path")
        values = [np.asarray(x, dtype=float).reshape(self.dim) for x in (position, velocity, acceleration)]
        if not all(np.all(np.isfinite(x)) for x in values):
            raise RegionformError("external region reference is not finite")
        self._external = (self.time, *values)

    def set_external_motion(self, enabled: bool, *, angle=0.0, omega=0.0, omega_dot=0.0, scale=1.0,
                            scale_rate=0.0, scale_accel=0.0, **unknown) -> None:
        """Let a host turn and scale the region from now on (t_c = the current time, dt = t - t_c):

            theta(t) = angle + omega dt + omega_dot dt^2/2          [rad, rad/s, rad/s^2]
            s(t)     = scale + scale_rate dt + scale_accel dt^2/2   [1, 1/s, 1/s^2], s > 0

        in place of the scenario's region.rotation / region.scale (or its static frame: the
        swarm then runs on the numpy path while this is on, as for a built-in motion).
        ``enabled`` false returns to the scenario's own frame. The extrapolation has consistent
        derivatives, so eqs. 14-15 (with w, docs/dynamic_regions.md) see a C2 frame; advance()
        refuses a step over which s would reach 0.
        """
        if unknown:
            key = next(iter(unknown))
            raise ParameterError(key, "not an external motion input (known: " + ", ".join(EXTERNAL_MOTION_INPUTS)
                                 + ")" + did_you_mean(key, EXTERNAL_MOTION_INPUTS))
        if not enabled:
            self._external_motion = None
            self.motion = self._builtin_motion
            return
        if self.groups is not None:
            raise RegionformError("an external region motion cannot turn [[groups]]: each group has its own region")
        if self.dim != 2:
            raise RegionformError("an external region motion is planar only (rotating and scaling regions are 2-D)")
        values = dict(zip(EXTERNAL_MOTION_INPUTS, (angle, omega, omega_dot, scale, scale_rate, scale_accel)))
        for key, value in values.items():
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ParameterError(key, f"must be a finite number, got {value!r}")
        if not values["scale"] > 0.0:
            raise ParameterError("scale", f"must be > 0 (the region's size factor), got {values['scale']!r}")
        self._use_external_motion((self.time, *(float(x) for x in values.values())))

    def _use_external_motion(self, inputs) -> None:
        self._external_motion = None if inputs is None else ExtrapolatedMotion(*inputs)
        self.motion = self._builtin_motion if inputs is None else self._external_motion

    def _check_external_scale(self, t: float, interval: float) -> None:
        """The host's s(t) must stay > 0 over [t, t + interval]: a region of size 0 has no inside."""
        lowest, where = self._external_motion.lowest_scale(t, t + interval)
        if not lowest > 0.0:
            _, _, _, _, scale, rate, accel = self._external_motion.inputs
            raise RegionformError(
                f"external region scale s = scale + scale_rate dt + scale_accel dt^2/2 (scale = {scale:g}, "
                f"scale_rate = {rate:g}, scale_accel = {accel:g}) reaches {lowest:.6g} <= 0 at t = {where:.6g} s, "
                f"within the step [{t:.6g}, {t + interval:.6g}] s; it must stay > 0")

    def reference(self, t: float):
        """Region reference x_o(t), its velocity and acceleration."""
        if self._external is None:
            return self.path(t)
        tc, p, v, a = self._external
        dt = t - tc
        return p + v * dt + 0.5 * a * dt * dt, v + a * dt, a

    # -------------------------------------------------------------- dynamics
    def _rhs(self, t, q, v, theta_hat, theta, details=False):
        """Time derivatives of (q, v, theta_hat) for the active robots (eqs. 1, 8-20)."""
        if self.kinematic:  # only measure() gets here: advance() integrates unicycles itself
            from .unicycle import point_details

            return point_details(self, t, q, theta)
        if self.groups is not None:
            from .groups import group_rhs

            return group_rhs(self, t, q, v, theta_hat, theta, details)
        if self.motion is not None:
            return self._rhs_moving(t, q, v, theta_hat, theta, details)
        dim = self.dim
        xo, vo, ao = self.reference(t)
        pos = q[:, :dim]
        vel = v[:, :dim]
        f, grad, hess = self.region.evaluate(pos, xo)
        dxi, dxi_dot = region_terms(f, grad, hess, self.gains.kl, vel - vo)
        drho, drho_dot = spacing_terms(pos, vel, self.pairs.i, self.pairs.j, self.gains.r, self.gains.kij, len(q))
        xr_dot, xr_ddot = reference_velocity(
            vo, ao, dxi, dxi_dot, drho, drho_dot, self.gains.alpha, self.gains.gamma, self.dof
        )
        s, u, theta_hat_dot = control(self.model, q, v, theta_hat, xr_dot, xr_ddot, dxi, drho, self.gains)
        if details:
            return {"f": f, "s": s, "u": u, "xo": xo}
        return v, self.model.accel(q, v, u, theta), theta_hat_dot

    def _rhs_moving(self, t, q, v, theta_hat, theta, details=False):
        """_rhs for a rotating and scaling region (docs/dynamic_regions.md).

        The region's velocity field w(x, t) replaces v_o in x_r' (eq. 14) and dw/dt along the
        robot's path replaces a_o in x_r'' (eq. 15); dxi' gains (Omega - (s'/s) I) dxi.
        """
        dim = self.dim
        xo, vo, ao = self.reference(t)
        frame = self.motion.frame(t)
        pos = q[:, :dim]
        vel = v[:, :dim]
        rel = pos - xo
        w = frame.velocity(rel, vo)
        w_dot = frame.acceleration(rel, vel - vo, ao)
        f, grad, hess = self.region.evaluate(pos, xo, frame.rotation, frame.scale)
        dxi, dxi_dot = region_terms(f, grad, hess, self.gains.kl, vel - w, frame.frame_rate)
        drho, drho_dot = spacing_terms(pos, vel, self.pairs.i, self.pairs.j, self.gains.r, self.gains.kij, len(q))
        xr_dot, xr_ddot = reference_velocity(
            w, w_dot, dxi, dxi_dot, drho, drho_dot, self.gains.alpha, self.gains.gamma, self.dof
        )
        s, u, theta_hat_dot = control(self.model, q, v, theta_hat, xr_dot, xr_ddot, dxi, drho, self.gains)
        if details:
            return {"f": f, "s": s, "u": u, "xo": xo, "frame": frame, "dxi": dxi, "drho": drho,
                    "dxi_dot": dxi_dot, "xr_dot": xr_dot, "xr_ddot": xr_ddot}
        return v, self.model.accel(q, v, u, theta), theta_hat_dot

    def _rk4_step(self, t, h, q, v, th, theta):
        k1 = self._rhs(t, q, v, th, theta)
        half = 0.5 * h
        k2 = self._rhs(t + half, q + half * k1[0], v + half * k1[1], th + half * k1[2], theta)
        k3 = self._rhs(t + half, q + half * k2[0], v + half * k2[1], th + half * k2[2], theta)
        k4 = self._rhs(t + h, q + h * k3[0], v + h * k3[1], th + h * k3[2], theta)
        sixth = h / 6.0
        q = q + sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        v = v + sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        th = th + sixth * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
        return q, v, th

    def _active_arrays(self):
        if self._all_active:
            return self.q, self.v, self.theta_hat, self.theta
        m = self._members
        return self.q[m], self.v[m], self.theta_hat[m], self.theta[m]

    def _store(self, q, v, th) -> None:
        if self._all_active:
            self.q, self.v, self.theta_hat = q, v, th
        else:
            m = self._members
            self.q[m], self.v[m], self.theta_hat[m] = q, v, th

    def advance(self, t: float, interval: float) -> None:
        """Integrate from communication point ``t`` over ``interval`` with RK4 substeps.

        Raises :class:`DivergenceError` (naming time and robot) as soon as a state is
        non-finite or a robot is faster than ``max_speed``; the state is then left at the
        last good substep.
        """
        if not (interval > 0 and math.isfinite(interval)):
            raise RegionformError(f"communication step must be a positive number, got {interval!r}")
        if abs(t - self.time) > 1e-9 * max(1.0, abs(t)):
            raise RegionformError(f"communication point t = {t!r} does not continue from t = {self.time!r}")
        if self._external_motion is not None:
            self._check_external_scale(t, interval)
        n = substep_count(interval, self.step)
        h = interval / n
        if self.kinematic:
            from .unicycle import advance_unicycle

            advance_unicycle(self, t, h, n)
            self.time = t + interval
            return
        if self._kernel is not None and self._external_motion is None:  # the kernel knows no motion
            self._advance_compiled(t, h, n)
            self.time = t + interval
            return
        q, v, th, theta = self._active_arrays()
        for k in range(n):
            tk = t + k * h
            if len(q):
                self.pairs.update(q[:, : self.dim], np.arange(len(q)), margin=self._speed_bound(v) * h)
                q_new, v_new, th_new = self._rk4_step(tk, h, q, v, th, theta)
                self._guard(t + (k + 1) * h, q_new, v_new, th_new)
                q, v, th = q_new, v_new, th_new
                self._store(q, v, th)
        self.time = t + interval

    def _reference_samples(self, times):
        """x_o, x_o', x_o'' at an array of times (shape times.shape + (dim,)), as :meth:`reference`."""
        if self._external is None:
            xo, vo, ao = self.path.sample(times)
        else:
            tc, p, vel, a = self._external
            dt = (np.asarray(times, dtype=float) - tc)[..., None]
            xo, vo, ao = p + vel * dt + 0.5 * a * dt * dt, vel + a * dt, np.broadcast_to(a, dt.shape[:-1] + a.shape)
        return tuple(np.ascontiguousarray(x, dtype=float) for x in (xo, vo, ao))

    def _advance_compiled(self, t: float, h: float, n: int) -> None:
        """The same n RK4 steps as :meth:`advance`'s loop, in kernel calls between list rebuilds."""
        from .kernels import STATUS_NOT_FINITE, STATUS_REBUILD, STATUS_TOO_FAST

        q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in self._active_arrays())
        if not len(q):
            return
        tk = t + np.arange(n) * h  # t + k h, as the numpy loop's stage times
        xo, vo, ao = self._reference_samples(np.stack([tk, tk + 0.5 * h, tk + h], axis=1))
        members = np.arange(len(q))
        done = 0
        # The kernel applies VerletPairs.update's rule itself; when it finds the list stale
        # (or there is none) update() rebuilds it, and the kernel resumes on the fresh list.
        check = self.pairs.reference_positions is not None
        try:
            while done < n:
                if not check:
                    self.pairs.update(q[:, : self.dim], members, margin=self._speed_bound(v) * h)
                status, steps, robot, speed = self._kernel.advance(
                    q, v, th, theta, xo[done:], vo[done:], ao[done:], self.pairs.i, self.pairs.j,
                    self.pairs.reference_positions, 0.5 * self.pairs.skin, h, check,
                )
                done += steps
                check = status != STATUS_REBUILD
                if status == STATUS_NOT_FINITE:
                    raise DivergenceError(t + (done + 1) * h, self._global_index(robot) + 1, "state is not finite")
                if status == STATUS_TOO_FAST:
                    raise DivergenceError(
                        t + (done + 1) * h, self._global_index(robot) + 1,
                        f"speed {speed:.3g} m/s exceeds max_speed {self.max_speed:g} m/s",
                    )
        finally:
            self._store(q, v, th)  # the last good step (the kernel never writes a failed one)

    def _speed_bound(self, v) -> float:
        speed2 = np.einsum("ij,ij->i", v[:, : self.dim], v[:, : self.dim])
        return 1.5 * math.sqrt(float(speed2.max())) if len(speed2) else 0.0

    def _guard(self, t, q, v, th) -> None:
        finite = np.isfinite(q).all(axis=1) & np.isfinite(v).all(axis=1) & np.isfinite(th).all(axis=1)
        if not finite.all():
            robot = int(self._global_index(np.flatnonzero(~finite)[0])) + 1
            raise DivergenceError(t, robot, "state is not finite")
        speed = np.sqrt(np.einsum("ij,ij->i", v[:, : self.dim], v[:, : self.dim]))
        worst = int(np.argmax(speed))
        if speed[worst] > self.max_speed:
            robot = int(self._global_index(worst)) + 1
            raise DivergenceError(t, robot, f"speed {speed[worst]:.3g} m/s exceeds max_speed {self.max_speed:g} m/s")

    def _global_index(self, local: int) -> int:
        return int(self._members[local])

    # ---------------------------------------------------------------- metrics
    def measure(self) -> dict:
        """Metrics of the current state: V (eq. 22), region violation, spacing, counts."""
        q, v, th, theta = self._active_arrays()
        n_active = len(q)
        if n_active == 0:
            return {"V": 0.0, "max_violation": 0.0, "min_spacing": float("inf"), "n_inside": 0, "n_active": 0}
        pos = q[:, : self.dim]
        self.pairs.update(pos, np.arange(n_active))
        if self._kernel is not None and self._external_motion is None:
            return self._measure_compiled(q, v, th, theta)
        if self.groups is not None:
            from .groups import group_measure

            return group_measure(self, q, v, th, theta)
        d = self._rhs(self.time, q, v, th, theta, details=True)
        dx = pos[self.pairs.i] - pos[self.pairs.j]
        pair_g = self.gains.r**2 - np.einsum("pk,pk->p", dx, dx)
        # The exact distance is costly (nearest points on the boundary): only robots not deep
        # inside need it; the margin covers round-off between f and Region.contains.
        near = np.max(d["f"], axis=1) > -VIOLATION_SCREEN
        frame = d.get("frame")
        moved = () if frame is None else (frame.rotation, frame.scale)
        distance = self.region.distance(pos[near], d["xo"], *moved) if near.any() else np.zeros(1)
        return {
            "V": lyapunov(self.model, q, d["s"], theta, th, d["f"], pair_g, self.gains),
            "max_violation": float(distance.max()),
            "min_spacing": nearest_spacing(pos, self.pairs),
            "n_inside": int(np.count_nonzero(np.all(d["f"] <= 0.0, axis=1))),
            "n_active": n_active,
        }

    def lyapunov_rise_bound(self) -> float:
        """The bound on dV/dt of a scaling region at the current state (docs/dynamic_regions.md):

        dV/dt <= 2 gamma k_p max(0, -s'/s) sum_pairs k_ij max(0, g_ij) |x_i - x_j|^2,

        0 for a static or only rotating region (then V is non-increasing, eq. 30).
        """
        if self.groups is not None:  # groups moving apart or together (docs/groups.md)
            return max(0.0, self.measure()["inter_group_rate"]) if len(self._members) >= 2 else 0.0
        if self.motion is None or len(self._members) < 2:
            return 0.0
        pos = self._active_arrays()[0][:, : self.dim]
        self.pairs.update(pos, np.arange(len(pos)))
        dx = pos[self.pairs.i] - pos[self.pairs.j]
        dx2 = np.einsum("pk,pk->p", dx, dx)
        return max(0.0, scaling_rate(self.motion.frame(self.time).growth, self.gains.r**2 - dx2, dx2, self.gains))

    def _measure_compiled(self, q, v, th, theta) -> dict:
        """measure() through the kernel: V, counts and the screen in one call (same numbers)."""
        xo, vo, ao = self.reference(self.time)
        q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in (q, v, th, theta))
        value, n_inside, nearest2, near = self._kernel.metrics(
            q, v, th, theta, xo, vo, ao, self.pairs.i, self.pairs.j, VIOLATION_SCREEN)
        pos = q[:, : self.dim]
        nearest = math.sqrt(nearest2)
        distance = self.region.distance(pos[near], xo) if near.any() else np.zeros(1)
        return {
            "V": value,
            "max_violation": float(distance.max()),
            "min_spacing": nearest if nearest < self.pairs.cutoff else nearest_spacing(pos),
            "n_inside": n_inside,
            "n_active": len(q),
        }

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """A deep copy of everything that determines the future (FMU state, replays)."""
        return {
            "time": self.time,
            "q": self.q.copy(),
            "v": self.v.copy(),
            "theta_hat": self.theta_hat.copy(),
            "active": self.active.copy(),
            "external": None if self._external is None else tuple(np.copy(x) for x in self._external),
            "pairs": self.pairs.get_state(),
            "external_motion": None if self._external_motion is None else self._external_motion.inputs,
        }

    def set_state(self, state: dict) -> None:
        self.time = float(state["time"])
        self.q = state["q"].copy()
        self.v = state["v"].copy()
        self.theta_hat = state["theta_hat"].copy()
        self.active = state["active"].copy()
        ext = state["external"]
        self._external = None if ext is None else (float(ext[0]), *(np.copy(x) for x in ext[1:]))
        self._members = np.flatnonzero(self.active)
        self._all_active = len(self._members) == self.n_robots
        self.pairs.set_state(state["pairs"])
        self._use_external_motion(state.get("external_motion"))  # states saved before it existed: none
