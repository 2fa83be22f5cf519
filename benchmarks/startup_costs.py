"""What a fresh process pays before the paper's ring takes its first step, part by part.

    python benchmarks/startup_costs.py              # best of 5 fresh interpreters per path
    python benchmarks/startup_costs.py --repeat 9 --json startup.json

Each run is a new interpreter (with bytecode, as after an install) that times, in order: numpy
and the package with the scenario loaded; numba's import; the engine built (the stepper chosen);
the first communication step and output point (numba loads its compiled code from the cache
then, and its registries with it); the second (what every later one costs). The same is run
with ``REGIONFORM_KERNEL=numpy`` (numba is imported there too: the engine imports it to choose
a path), so numba's share of the start-up is its import plus the difference of the first steps.
The kernels are compiled (and cached) first, outside the timings. Medians and minima over
``--repeat`` processes, all in one invocation (the machines are shared).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

from run import machine_info  # noqa: E402  (benchmarks/run.py)

PARTS = ("package and scenario", "numba import", "engine built", "first step and output", "second step and output")

_PROBE = """
import time
t0 = time.perf_counter()
import numpy as np
import regionform
from regionform.engine.core import Engine
scenario = regionform.load_scenario("ring")
t1 = time.perf_counter()
try:
    import numba  # noqa: F401
except ImportError:
    pass
t2 = time.perf_counter()
engine = Engine(scenario)
t3 = time.perf_counter()
engine.measure()
engine.advance(engine.time, 0.01)
engine.measure()
t4 = time.perf_counter()
engine.advance(engine.time, 0.01)
engine.measure()
t5 = time.perf_counter()
print(engine.kernel_name, t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
"""


def probe(kernel: str) -> tuple[str, list[float]]:
    """(the path that ran, seconds of each of PARTS) in one fresh interpreter."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["REGIONFORM_KERNEL"] = kernel
    done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env, cwd=REPO,
                          timeout=600)
    if done.returncode != 0:
        raise SystemExit(f"the probe failed ({kernel}):\n{done.stderr.strip()}")
    name, *seconds = done.stdout.split()
    return name, [float(s) for s in seconds]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="fresh interpreters per path (default 5)")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat must be at least 1, got {args.repeat}")
    paths = ("auto", "numpy")
    probe("auto")  # compiles and caches the kernels on a fresh machine; not timed
    runs = {path: [] for path in paths}
    for _ in range(args.repeat):  # alternated, so a slow spell of the machine hits both
        for path in paths:
            runs[path].append(probe(path))
    report = {"machine": machine_info(), "repeat": args.repeat, "paths": {}}
    print(f"{'part':26s}" + "".join(f"{name + ' path':>26s}" for name in (runs[p][0][0] for p in paths)))
    for k, part in enumerate(PARTS):
        cells = []
        for path in paths:
            values = [seconds[k] for _, seconds in runs[path]]
            cells.append(f"{statistics.median(values):.4f} (min {min(values):.4f})")
            report["paths"].setdefault(runs[path][0][0], {})[part] = {
                "median_s": statistics.median(values), "min_s": min(values)}
        print(f"{part:26s}" + "".join(f"{c:>26s}" for c in cells))
    totals = {runs[p][0][0]: statistics.median(sum(s[:4]) for _, s in runs[p]) for p in paths}
    print("until the first output point: " + ", ".join(f"{name} {t:.3f} s" for name, t in totals.items()))
    compiled, plain = (report["paths"][runs[p][0][0]] for p in paths)
    share = compiled["numba import"]["median_s"] + (compiled["first step and output"]["median_s"]
                                                    - plain["first step and output"]["median_s"])
    print(f"numba's share (its import and the first step's extra): {share:.3f} s")
    if args.json:
        report["until_first_output_s"] = totals
        report["numba_share_s"] = share
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
