"""The compiled stepper of Fossen's surface vessel (regionform.engine.vessel_kernels).

It plugs the vessel kernel into the engine's stepper interface (regionform.engine.steppers) with the
pair-list schedule and divergence guard of :class:`~regionform.engine.steppers.CompiledStepper` and the
stage inputs (x_o and the region's frame) of
:class:`~regionform.engine.frame_stepper.FrameCompiledStepper`: one numba call advances whole RK4 steps
of q = (x, y, psi), q' and theta_hat between pair-list rebuilds. Measuring is
FrameCompiledStepper's (V of eq. 22, the robots inside and the nearest pair in one kernel call,
the exact distance of the robots near the boundary in another), with the vessel's kinetic term
and nine estimates in V.
"""

from __future__ import annotations

from .frame_stepper import FrameCompiledStepper
from .steppers import compiled_distances


class VesselCompiledStepper(FrameCompiledStepper):
    """Whole RK4 steps of a vessel swarm in one numba call, the region translating, rotating or
    scaling (built in, or turned by a host): the stage inputs are FrameCompiledStepper's."""

    name = "numba"
    _table_rows = True  # the vessel kernel takes x_o etc. as (K, 3, 2)

    @staticmethod
    def unsupported_reason(engine) -> str | None:
        from . import kernels  # its AVAILABLE is the one switch of the compiled paths

        if not kernels.AVAILABLE:
            return "numba is not installed (pip install 'regionform[fast]')"
        name = getattr(engine.model, "name", engine.model)
        if name != "vessel":
            return f"the compiled vessel path covers the vessel model only, not {name!r}"
        if not engine.swarm.uniform:
            return "the compiled vessel path has one region and one r for all robots, not [[groups]]"
        if kernels.quadratic_forms(engine.region) is None:
            return "the region does not expose quadratic objectives"
        return None

    def __init__(self, engine):
        from . import kernels, vessel_kernels

        self._kernel = vessel_kernels.VesselKernel(kernels.quadratic_forms(engine.region), engine.gains,
                                                   engine.max_speed)
        self._distance = compiled_distances([engine.region], engine.dim)
        self._start_table(engine)
