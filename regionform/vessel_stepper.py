"""The compiled stepper of Fossen's surface vessel (regionform.vessel_kernels).

It plugs the vessel kernel into the engine's stepper interface (regionform.steppers) with the
pair-list schedule, divergence guard and stage inputs of
:class:`~regionform.steppers.CompiledStepper`: one numba call advances whole RK4 steps of
q = (x, y, psi), q' and theta_hat between pair-list rebuilds; one more computes V (eq. 22), the
robots inside and the nearest pair, as CompiledStepper.measure.
"""

from __future__ import annotations

from .steppers import CompiledStepper


class VesselCompiledStepper(CompiledStepper):
    """Whole RK4 steps of a vessel swarm in a translating region in one numba call."""

    name = "numba"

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
        if engine.swarm.moving:
            return "the compiled vessel path has no rotating or scaling regions (region.rotation / region.scale)"
        if kernels.quadratic_forms(engine.region) is None:
            return "the region does not expose quadratic objectives"
        return None

    def __init__(self, engine):
        from . import kernels, vessel_kernels

        self._kernel = vessel_kernels.VesselKernel(kernels.quadratic_forms(engine.region), engine.gains,
                                                   engine.max_speed)
