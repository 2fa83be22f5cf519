"""The native FMU against the Python FMU and the in-process engine, ratios in one run.

    python benchmarks/native_fmu.py              # N = 100 (2 s simulated) and N = 10,000 (0.2 s)
    python benchmarks/native_fmu.py --json out.json

Each runtime runs the same scenario through the master's loop (regionform.sim.master's drivers:
fmpy for the FMUs, output every 0.01 s): the paper's ring at N = 100; at N = 10,000 a 0.1 m grid in
a ring as good as a circle (inner radius 0.1 m, outer radius holding everyone), as
benchmarks/run.py does for its larger sizes. The FMUs are built and every path warmed (numba
compiled, libraries loaded) before timing; each figure is the best of ``--repeat`` runs.
A run's wall time is start-up (the driver: reading the modelDescription, instantiating,
setting every start value - at N = 10,000 over 130,000 variables) plus stepping (the
master's loop: a doStep per 0.01 s and every output read), timed apart.
Printed: start-up seconds, stepping wall seconds per simulated second and per robot-step (one
RK4 step of one robot), and the ratios Python FMU / native FMU and engine / native FMU of the
stepping and of the whole runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from regionform.fmi.fmu_build import build_fmu  # noqa: E402
from regionform.sim.master import communication_points, make_driver  # noqa: E402
from regionform.scenario.core import load_scenario  # noqa: E402

SIZES = {100: 2.0, 10_000: 0.2}  # robots: simulated seconds
WARM_UP = 0.02


def scenario_for(n: int, stop: float):
    overrides = {"simulation.stop_time": stop, "robots.count": n}
    if n != 100:
        overrides.update({"region.r1": 0.1, "region.r2": round(0.3 * math.sqrt(n) + 1.0, 3),
                          "robots.initial": {"kind": "grid", "spacing": 0.1}})
    return load_scenario("ring", overrides=overrides)


def timed(scenario, backend: str, fmu) -> tuple[float, float]:
    """(start-up, stepping) wall seconds of the master's loop (regionform.sim.master.simulate's)."""
    began = time.perf_counter()
    driver = make_driver(scenario, backend, fmu)
    ready = time.perf_counter()
    points, is_output = communication_points(scenario)
    try:
        for k, t in enumerate(points):
            if is_output[k]:
                driver.read()
            if k + 1 < len(points):
                driver.do_step(float(t), float(points[k + 1] - t))
    finally:
        driver.close()
    return ready - began, time.perf_counter() - ready


def measure(n: int, stop: float, dist: Path, repeat: int) -> dict:
    fmus = {"native FMU": build_fmu(n, dist / f"native_{n}.fmu", runtime="native"),
            "Python FMU": build_fmu(n, dist / f"python_{n}.fmu"), "engine": None}
    scenario, warm = scenario_for(n, stop), scenario_for(n, WARM_UP)
    rows = {}
    for name, fmu in fmus.items():
        backend = "engine" if fmu is None else "fmu"
        timed(warm, backend, fmu)
        runs = [timed(scenario, backend, fmu) for _ in range(repeat)]
        start_up, stepping = min(r[0] for r in runs), min(r[1] for r in runs)
        rows[name] = {"start_up_s": start_up, "stepping_s": stepping, "wall_s": start_up + stepping,
                      "per_simulated_s": stepping / stop, "per_robot_step_s": stepping * scenario.step / (stop * n)}
    native = rows["native FMU"]
    return {"n": n, "simulated_s": stop, "runs": rows,
            "python_fmu_over_native": rows["Python FMU"]["per_simulated_s"] / native["per_simulated_s"],
            "engine_over_native": rows["engine"]["per_simulated_s"] / native["per_simulated_s"],
            "python_fmu_over_native_whole": rows["Python FMU"]["wall_s"] / native["wall_s"],
            "engine_over_native_whole": rows["engine"]["wall_s"] / native["wall_s"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="regionform_bench_native_") as tmp:
        figures = [measure(n, stop, Path(tmp), args.repeat) for n, stop in SIZES.items()]
    print(f"{'N':>7} {'runtime':>11} {'start-up s':>11} {'s / simulated s':>16} {'s / robot-step':>15}")
    for f in figures:
        for name, row in f["runs"].items():
            print(f"{f['n']:>7} {name:>11} {row['start_up_s']:>11.4g} {row['per_simulated_s']:>16.4g} "
                  f"{row['per_robot_step_s']:>15.3g}")
        print(f"{f['n']:>7} ratios, stepping: Python FMU / native FMU = {f['python_fmu_over_native']:.2f}, "
              f"engine / native FMU = {f['engine_over_native']:.2f}; whole runs: "
              f"{f['python_fmu_over_native_whole']:.2f}, {f['engine_over_native_whole']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
