"""The Python around the compiled kernel: microseconds per output point of the paper's ring.

    python benchmarks/output_point_overhead.py                 # 20 s, both backends, best of 3
    python benchmarks/output_point_overhead.py --stop-time 5 --repeat 5 --backends engine

Each backend runs the ring (100 robots, output every 0.01 s, RK4 steps of 1e-3 s) once to build
and warm up, then ``--repeat`` times over ``--stop-time`` simulated seconds, in process
(regionform.simulate; the fmu backend drives the Python FMU through fmpy). The point-mass
kernel's RK4 calls are timed on the way (the engine's kernel module, or the stable copy the
FMU loads): what the run spends outside them, per output point, is the Python of the
communication steps and output points (path sampling, metrics, pair-list checks and rebuilds,
the FMU's calls, the master's loop). Prints JSON: per backend the best run's seconds per
simulated second, the kernel's share of it and the microseconds per output point around it.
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
    """The point-mass kernel modules loaded: the package's own and any stable copy an FMU loaded."""
    return [module for name, module in list(sys.modules.items())
            if (name == kernels.__name__ or name.endswith(".engine.kernels")) and hasattr(module, "_advance")]


class KernelClock:
    """Adds up the time spent in every loaded point-mass kernel's RK4 call (its ``_advance``)."""

    def __init__(self):
        self.seconds = 0.0
        self._originals = []

    def __enter__(self):
        for module in _kernel_modules():
            original = module._advance

            def timed(*args, _original=original):
                started = time.perf_counter()
                try:
                    return _original(*args)
                finally:
                    self.seconds += time.perf_counter() - started

            self._originals.append((module, original))
            module._advance = timed
        return self

    def __exit__(self, *exc):
        for module, original in self._originals:
            module._advance = original


def measure(backend: str, stop_time: float, repeat: int) -> dict:
    regionform.simulate(load_scenario("ring", overrides={"simulation.stop_time": 1.0}), backend)  # build + warm
    scenario = load_scenario("ring", overrides={"simulation.stop_time": stop_time})
    outputs = round(stop_time / scenario.output_interval)
    best = None
    for _ in range(repeat):
        with KernelClock() as clock:
            started = time.perf_counter()
            regionform.simulate(scenario, backend)
            wall = time.perf_counter() - started
        if best is None or wall < best[0]:
            best = (wall, clock.seconds)
    wall, kernel = best
    return {
        "seconds_per_simulated_second": wall / stop_time,
        "kernel_seconds_per_simulated_second": kernel / stop_time,
        "kernel_share": kernel / wall,
        "us_per_output_point_around_the_kernel": (wall - kernel) / outputs * 1e6,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per backend; the fastest counts (default 3)")
    parser.add_argument("--backends", nargs="*", default=["engine", "fmu"], choices=["engine", "fmu"])
    args = parser.parse_args(argv)
    if not kernels.AVAILABLE:
        raise SystemExit("numba is not installed: the ring runs on numpy, there is no compiled kernel to time")
    if args.stop_time <= 0 or args.repeat < 1:
        raise SystemExit("--stop-time must be > 0 and --repeat >= 1")
    table = {backend: measure(backend, args.stop_time, args.repeat) for backend in args.backends}
    print(json.dumps({"scenario": "ring", "robots": 100, "output_interval": 0.01, "stop_time": args.stop_time,
                      "backends": table}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
