"""Which stepper (regionform.engine.steppers' interface) advances an engine's swarm.

The numpy RK4 stepper runs every swarm of eq. 1 robots; a compiled one takes over when it can
run the swarm (the point-mass kernel, or the frame kernel: moving regions, 3-D point masses,
several groups; the vessel's kernel for Fossen's vessel, :data:`MODEL_COMPILED_STEPPERS`). A
kinematic robot model (no eq. 1) has its own steppers, listed in :data:`KINEMATIC_STEPPERS`.
``REGIONFORM_KERNEL=numpy|numba`` forces a path; numba then fails loudly if it cannot run.
Choosing a compiled stepper also readies numba's start-up without its scipy.linalg import
(:func:`load_numpy_lowerings_without_blas_probe`).
"""

from __future__ import annotations

import importlib.util
import sys
import threading

from ..control.unicycle_control import UnicycleStepper
from ..errors import ParameterError, did_you_mean
from .frame_stepper import FrameCompiledStepper, GroupsCompiledStepper
from .steppers import CompiledStepper, RK4Stepper
from .unicycle_stepper import UnicycleCompiledStepper
from .vessel_stepper import VesselCompiledStepper

# kinematic model name -> (its numpy stepper, its compiled stepper or None)
KINEMATIC_STEPPERS = {"unicycle": (UnicycleStepper, UnicycleCompiledStepper)}
# compiled steppers of eq. 1 swarms, in order of preference
COMPILED_STEPPERS = (CompiledStepper, FrameCompiledStepper, GroupsCompiledStepper)
# eq. 1 models with compiled steppers of their own (in order of preference) in place of COMPILED_STEPPERS
MODEL_COMPILED_STEPPERS = {"vessel": (VesselCompiledStepper,)}
_BLAS_PROBE_LOCK = threading.Lock()


def select_stepper(engine):
    """The stepper of an engine: the model's own, else the compiled path when it can run the
    swarm, else numpy RK4."""
    from . import kernels  # imports numba when installed

    wanted = kernels.requested_kernel()
    if wanted not in kernels.KERNEL_CHOICES:
        hint = did_you_mean(wanted, kernels.KERNEL_CHOICES)
        raise ParameterError(kernels.KERNEL_ENV, f"must be one of {', '.join(kernels.KERNEL_CHOICES)}, got {wanted!r}{hint}")
    own = KINEMATIC_STEPPERS[engine.model.name] if engine.model.kinematic else None
    if wanted == "numpy":
        return own[0]() if own is not None else RK4Stepper()
    if own is not None:
        numpy_stepper, compiled = own
        reason = "the model has no compiled path" if compiled is None else compiled.unsupported_reason(engine)
    else:
        candidates = MODEL_COMPILED_STEPPERS.get(engine.model.name, COMPILED_STEPPERS)
        numpy_stepper, compiled = RK4Stepper, candidates[0]
        reason = compiled.unsupported_reason(engine)
        for other in candidates[1:]:
            if reason is not None and other.unsupported_reason(engine) is None:
                reason, compiled = None, other
    if reason is not None and wanted == "numba":
        raise ParameterError(kernels.KERNEL_ENV, f"numba was asked for, but {reason}")
    if reason is not None:
        return numpy_stepper()
    load_numpy_lowerings_without_blas_probe()  # before any kernel compiles or loads from its cache
    return compiled(engine)


def load_numpy_lowerings_without_blas_probe() -> None:
    """Import numba's numpy lowerings (numba.np.arraymath) without its probe for a BLAS.

    At its first compile or cache load numba imports numba.np.arraymath, which imports
    scipy.linalg (0.12-0.17 s, a quarter of a ring run's start-up) only to learn whether np.dot
    could use a BLAS; every function that does use one calls numba.np.linalg.ensure_blas again
    when it compiles, and that imports scipy.linalg then. So the probe is answered "yes" here
    when scipy is installed (it is a dependency of regionform), and arraymath keeps the real
    ensure_blas afterwards. Without scipy the probe runs as numba wrote it.
    """
    if "numba.np.arraymath" in sys.modules:
        return
    with _BLAS_PROBE_LOCK:  # two engines built at once in two threads: one swap, the real probe kept
        if "numba.np.arraymath" in sys.modules or importlib.util.find_spec("scipy") is None:
            return
        try:
            from numba.np import linalg
        except ImportError:  # numba's layout changed: let it probe
            return
        probe = getattr(linalg, "ensure_blas", None)
        if probe is None:
            return
        linalg.ensure_blas = lambda: None
        try:
            from numba.np import arraymath
        finally:
            linalg.ensure_blas = probe
        if getattr(arraymath, "ensure_blas", None) is not None:
            arraymath.ensure_blas = probe
