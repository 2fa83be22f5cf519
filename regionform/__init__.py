"""regionform: region following formation control (Cheah, Hou and Slotine) for swarms.

    >>> import regionform
    >>> scenario = regionform.load_scenario("ring")
    >>> result = regionform.simulate(scenario, backend="engine")
    >>> result.summary()["converged"]

The math (regions, paths, dynamics, controller, engine) is plain numpy/scipy; the FMU and
the fmpy master are layers around it.
"""

from .errors import DivergenceError, FMUError, ParameterError, RegionformError, ScenarioError  # noqa: F401
from .scenario.core import load_scenario  # noqa: F401  a scenario by file path or by name
from .sim.master import simulate  # noqa: F401  run a scenario on the in-process engine or the FMU
from .version import __version__  # noqa: F401
