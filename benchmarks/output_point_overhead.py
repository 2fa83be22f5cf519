"""The Python around the compiled kernels: microseconds per output point, per scenario.

    python benchmarks/output_point_overhead.py                 # the ring, 20 s, both backends, best of 3
    python benchmarks/output_point_overhead.py --stop-time 5 --repeat 5 --backends engine
    python benchmarks/output_point_overhead.py --backends engine --stop-time 4 \
        --scenarios ring rotating_ellipse breathing_ring two_groups_crossing unicycle_ring

Each backend runs each scenario (the ring: 100 robots, output every 0.01 s, RK4 steps of 1e-3 s)
once to build and warm up, then ``--repeat`` times over ``--stop-time`` simulated seconds, in
process (regionform.simulate; the fmu backend drives the Python FMU through fmpy). Every call
into a compiled function is timed on the way (the engine's kernel modules, or the stable copies
the FMU loads): the RK4 step kernels (each module's ``_advance``) and all compiled calls
(steps, metrics, stage tables, distances, the pair list's check). What the run spends outside
them, per output point, is the Python of the communication steps and output points (the
stepper's glue, the pair-list rebuilds, the FMU's calls, the master's loop); the numba calls'
own argument handling (~0.07 us per array argument) counts as compiled, the clock's wrapper
(~0.3 us per call) as Python. Prints JSON: per
scenario and backend the best run's seconds per simulated second, the step kernels' and all
compiled calls' shares of it, and the microseconds per output point around each.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import regionform  # noqa: E402
from regionform.engine import kernels  # noqa: E402
from regionform.scenario.core import load_scenario  # noqa: E402


def _kernel_modules() -> list:
    """The compiled kernel modules loaded: the package's own (kernels.py and its companions) and
    any stable copies an FMU loaded (installed as <package>.engine.<stem>), each once."""
    stems = ("kernels", *kernels.COMPANIONS)
    found = {id(module): module for name, module in list(sys.modules.items())
             if module is not None and any(name == f"regionform.engine.{stem}" or name.endswith(f".engine.{stem}")
                                           for stem in stems)}
    return list(found.values())


def _compiled_functions(module) -> list:
    """(name, function) of the numba dispatchers a module defines."""
    return [(name, value) for name, value in vars(module).items()
            if hasattr(value, "py_func") and hasattr(value, "overloads")]


class KernelClock:
    """Adds up the time spent in every loaded kernel module's compiled functions: ``steps`` in
    the RK4 step kernels (``_advance``), ``compiled`` in all of them."""

    def __init__(self):
        self.steps = 0.0
        self.compiled = 0.0
        self._originals = []

    def __enter__(self):
        for module in _kernel_modules():
            for name, original in _compiled_functions(module):
                def timed(*args, _original=original, _step=name == "_advance"):
                    started = time.perf_counter()
                    try:
                        return _original(*args)
                    finally:
                        spent = time.perf_counter() - started
                        self.compiled += spent
                        if _step:
                            self.steps += spent

                self._originals.append((module, name, original))
                setattr(module, name, timed)
        return self

    def __exit__(self, *exc):
        for module, name, original in self._originals:
            setattr(module, name, original)


def measure(name: str, backend: str, stop_time: float, repeat: int) -> dict:
    regionform.simulate(load_scenario(name, overrides={"simulation.stop_time": 1.0}), backend)  # build + warm
    scenario = load_scenario(name, overrides={"simulation.stop_time": stop_time})
    outputs = round(stop_time / scenario.output_interval)
    best = None
    for _ in range(repeat):
        with KernelClock() as clock:
            started = time.perf_counter()
            regionform.simulate(scenario, backend)
            wall = time.perf_counter() - started
        if best is None or wall < best[0]:
            best = (wall, clock.steps, clock.compiled)
    wall, steps, compiled = best
    return {
        "seconds_per_simulated_second": wall / stop_time,
        "kernel_seconds_per_simulated_second": steps / stop_time,
        "kernel_share": steps / wall,
        "us_per_output_point_around_the_kernel": (wall - steps) / outputs * 1e6,
        "compiled_share": compiled / wall,
        "us_per_output_point_around_all_compiled_calls": (wall - compiled) / outputs * 1e6,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per backend; the fastest counts (default 3)")
    parser.add_argument("--backends", nargs="*", default=["engine", "fmu"], choices=["engine", "fmu"])
    parser.add_argument("--scenarios", nargs="*", default=["ring"], help="shipped scenarios (default: ring)")
    args = parser.parse_args(argv)
    if not kernels.AVAILABLE:
        raise SystemExit("numba is not installed: the scenarios run on numpy, there is no compiled kernel to time")
    if args.stop_time <= 0 or args.repeat < 1:
        raise SystemExit("--stop-time must be > 0 and --repeat >= 1")
    table = {}
    for name in args.scenarios:
        scenario = load_scenario(name)
        table[name] = {"robots": scenario.n_robots, "output_interval": scenario.output_interval,
                       "backends": {backend: measure(name, backend, args.stop_time, args.repeat)
                                    for backend in args.backends}}
    print(json.dumps({"stop_time": args.stop_time, "scenarios": table}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
