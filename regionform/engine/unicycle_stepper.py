"""The compiled stepper of the kinematic unicycles (regionform.engine.unicycle_kernels).

:class:`UnicycleCompiledStepper` replaces :class:`~regionform.robots.unicycle.UnicycleStepper`'s
numpy RK4 of the poses by one numba call per communication step (between pair-list
rebuilds), with the same formulas in the same order; measuring, the point velocities after
a step and the recorded wheel speeds stay the numpy stepper's.
"""

from __future__ import annotations

import numpy as np

from ..control.unicycle_control import UnicycleStepper, _record, refresh_point_velocity, speed_limit
from ..robots.unicycle import pose_from_point
from .frame_stepper import frame_rows
from .steppers import run_compiled_steps, stage_times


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
        from . import kernels, unicycle_kernels

        self._kernel = unicycle_kernels.UnicycleKernel(kernels.quadratic_forms(engine.region, 2), engine.gains,
                                                       engine.max_speed)

    def advance(self, engine, t: float, h: float, n: int) -> None:
        """The n RK4 steps of unicycle.advance_unicycle, in kernel calls between list rebuilds."""
        q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in engine.active_state())
        if not len(q):
            return
        pose = pose_from_point(q, theta[:, 0])
        margin = 1.5 * speed_limit(theta) * h
        times = stage_times(t, h, n)
        xo, vo, _ = engine.swarm.frames.reference_samples(times)
        motion = engine.swarm.motion
        frames = frame_rows(motion, times) if motion is not None else np.empty(times.shape + (0,))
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
        _record(engine, "wheel_speeds", applied.copy())
        _record(engine, "stage_wheel_speeds", stage_max.copy())
        refresh_point_velocity(engine, t + n * h)
