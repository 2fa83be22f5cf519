"""regionform: region following formation control (Cheah, Hou and Slotine) for swarms.

    >>> import regionform
    >>> scenario = regionform.load_scenario("ring")
    >>> result = regionform.simulate(scenario, backend="engine")
    >>> result.summary()["converged"]

The math (regions, paths, dynamics, controller, engine) is plain numpy/scipy; the FMU and
the fmpy master are layers around it.
"""

__version__ = "0.1.0"

from .errors import DivergenceError, FMUError, ParameterError, RegionformError, ScenarioError  # noqa: F401


def load_scenario(source, overrides=None):
    """Load a scenario by file path or by name (see :mod:`regionform.scenario`)."""
    from .scenario import load_scenario as _load

    return _load(source, overrides=overrides)


def simulate(scenario, backend="engine", *, fmu_path=None, progress=False):
    """Run a scenario on the in-process ``engine`` or on the ``fmu``; returns a Result."""
    from .master import simulate as _simulate

    return _simulate(scenario, backend, fmu_path=fmu_path, progress=progress)
