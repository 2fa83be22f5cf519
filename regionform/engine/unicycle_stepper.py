"""The compiled stepper of the kinematic unicycles (regionform.engine.unicycle_kernels).

:class:`UnicycleCompiledStepper` replaces :class:`~regionform.robots.unicycle.UnicycleStepper`'s
numpy RK4 of the poses by one numba call per communication step (between pair-list
rebuilds), with the same formulas in the same order. The commands at the end of a step (the
point velocities p' = lambda p'_cmd of eq. 14 with s = 0, the objectives f of eq. 3) come
from one more call, and measure() sums V (eq. 22) from compiled terms in numpy's order:
the numpy stepper's numbers.
"""

from __future__ import annotations

import math

import numpy as np

from ..control.neighbours import nearest_pair_distance
from ..control.swarm import VIOLATION_SCREEN
from ..control.unicycle_control import UnicycleStepper, _record, refresh_point_velocity, state_commands
from ..robots.unicycle import pose_from_point
from .steppers import StageTable, compile_pair_list, exact_compiled_distance, frame_rows, run_compiled_steps


class UnicycleCompiledStepper(UnicycleStepper):
    """RK4 of the unicycles' poses in numba."""

    name = "numba"

    @staticmethod
    def unsupported_reason(engine) -> str | None:
        from . import kernels  # its AVAILABLE is the one switch of the compiled paths

        if not kernels.AVAILABLE:
            return "numba is not installed (pip install 'regionform[fast]')"
        if not engine.swarm.uniform:
            return "the compiled unicycle path has one region for all robots, not [[groups]]"
        if kernels.quadratic_forms(engine.region, 2) is None:
            return "the region does not expose quadratic objectives"
        return None

    def __init__(self, engine):
        from . import kernels, measure_kernels, unicycle_kernels

        self._kernel = unicycle_kernels.UnicycleKernel(kernels.quadratic_forms(engine.region, 2), engine.gains,
                                                       engine.max_speed)
        self._metric_terms = unicycle_kernels.metric_terms
        self._speed_limit = unicycle_kernels.speed_limit
        self._distance = exact_compiled_distance(engine.region, 2)  # used while the region translates
        self._max_violation = measure_kernels.max_violation
        self._one_group = np.zeros(0, dtype=np.intp)
        compile_pair_list(engine.pairs, 2)  # the points are planar
        self._compute = self._commands  # one bound method: state_commands keeps its result per compute function
        self._table = StageTable()

    def start(self, engine) -> None:
        engine.theta_hat = engine.theta.copy()
        refresh_point_velocity(engine, engine.time, self._compute)

    def _commands(self, engine, t: float, q, theta) -> dict:
        """unicycle_control.commands' f, x_o, [v, w] and p' at the stored states q, in one kernel call."""
        frames = engine.swarm.frames
        xo, vo, _ = frames.reference(t)
        motion = frames.motion
        frame = frame_rows(motion, t) if motion is not None else None
        pairs = engine.pairs
        f, speeds, point = self._kernel.commands(np.ascontiguousarray(q, dtype=float),
                                                 np.ascontiguousarray(theta, dtype=float),
                                                 np.ascontiguousarray(xo, dtype=float),
                                                 np.ascontiguousarray(vo, dtype=float), frame, pairs.i, pairs.j)
        return {"f": f, "xo": xo, "speeds": speeds, "point_velocity": point[:, :2], "lam": point[:, 2]}

    def advance(self, engine, t: float, h: float, n: int) -> None:
        """The n RK4 steps of unicycle.advance_unicycle, in kernel calls between list rebuilds."""
        q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in engine.active_state())
        if not len(q):
            return
        pose = pose_from_point(q, theta[:, 0])
        margin = 1.5 * self._speed_limit(theta) * h  # unicycle_control.speed_limit's float, compiled
        xo, vo, _, frames = self._table.of_step(engine.swarm.frames, t, h, n, rows=True)
        applied, stage_max = self._kernel.buffers(len(q))
        stage_max[:] = 0.0
        pairs = engine.pairs

        def call(done, check):
            return self._kernel.advance(q, v, pose, theta, xo[done:], vo[done:], frames[done:], pairs.i, pairs.j,
                                        pairs.reference_positions, 0.5 * pairs.skin, margin, h, check)

        try:
            run_compiled_steps(engine, q, t, h, n, lambda: margin, call)
        finally:
            engine.store_active(q, v, th)  # the last good step
        _record(engine, "wheel_speeds", applied)  # copies: the kernel's buffers are reused
        _record(engine, "stage_wheel_speeds", stage_max)
        refresh_point_velocity(engine, t + n * h, self._compute)

    def measure(self, engine, q, v, th, theta) -> dict:
        """swarm.swarm_metrics' V, counts, nearest pair and violation from the f of the commands
        (kept from the step's end) and compiled terms, each sum ndarray.sum's: the same floats."""
        t = engine.time
        c = state_commands(engine, t, q, theta, self._compute)
        q, th, theta = (np.ascontiguousarray(a, dtype=float) for a in (q, th, theta))
        gains, pairs, f = engine.gains, engine.pairs, c["f"]
        n_robots, n_pairs = len(q), len(pairs.i)
        region, spacing = np.empty(f.size), np.empty(n_pairs)
        estimate, near = np.empty(theta.size), np.empty(n_robots, dtype=np.bool_)
        inv_l = 1.0 / gains.adaptation_gain if gains.adapt else np.ones_like(gains.adaptation_gain)
        n_inside, nearest2 = self._metric_terms(q, f, theta, th, np.ascontiguousarray(inv_l, dtype=float),
                                                self._kernel.kl, pairs.i, pairs.j, float(gains.r ** 2),
                                                VIOLATION_SCREEN, region, estimate, spacing, near)
        # controller.lyapunov's four terms in its order; a unicycle has no kinetic term (V is V_p)
        kinetic = float(engine.model.kinetic(q, np.zeros(q.shape), theta).sum())
        value = (kinetic + 0.5 * float(estimate.sum()) + 0.5 * gains.alpha * gains.kp * float(region.sum())
                 + 0.5 * gains.gamma * gains.kp * gains.kij * float(spacing.sum()))
        pos = q[:, :2]
        nearest = math.sqrt(nearest2)
        return {
            "V": value,
            "max_violation": self._violation(engine, t, pos, c, near),
            "min_spacing": nearest if n_pairs and nearest < pairs.cutoff else nearest_pair_distance(pos, pairs.cutoff),
            "n_inside": int(n_inside),
            "n_active": n_robots,
        }

    def _violation(self, engine, t: float, pos, c, near) -> float:
        """OneGroup.max_violation: the largest Region.distance of the robots ``near`` the boundary."""
        moving = engine.swarm.frames.motion is not None
        if self._distance is not None and not moving:
            if len(self._one_group) != len(pos):
                self._one_group = np.zeros(len(pos), dtype=np.intp)  # every robot follows the one region
            kinds, geometries = self._distance
            return float(self._max_violation(np.ascontiguousarray(pos), np.ascontiguousarray(c["xo"], dtype=float)
                                             .reshape(1, -1), self._one_group, self._kernel.still_frame, False,
                                             c["f"], near, kinds, geometries))
        if not near.any():
            return 0.0
        frame = engine.swarm.frames.frame(t)
        placement = () if frame is None else (frame.rotation, frame.scale)
        return float(engine.region.distance(pos[near], c["xo"], *placement).max())
