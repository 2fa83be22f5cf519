"""Engine cost of every shipped scenario per robot per simulated second, against the ring's.

    python benchmarks/scenario_costs.py              # 1 s of each scenario beyond a 0.2 s start
    python benchmarks/scenario_costs.py --span 3 --json costs.json
    python benchmarks/scenario_costs.py --numpy      # also the numpy path of each, same run

Beside the shipped scenarios, ``vessel_ring`` (:data:`VARIANTS`): the paper's ring run by 100 of
Fossen's vessels (robots.model = "vessel", CyberShip II parameters), which no shipped file holds
because the FMU has no vessel model.

Each scenario runs in-process (``regionform.simulate(..., "engine")``, every output point
measured) twice: to ``--start`` and to ``--start + --span`` seconds; the difference of the two
wall times over ``--span`` removes start-up (scenario loading, numba's cache load, the
first pair list). Divided by the robot count it is the cost per robot per simulated second.
All scenarios run in one invocation, alternating, best of ``--repeat``: the ratios to the
ring hold on a loaded machine even when the absolute figures do not.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from run import machine_info  # noqa: E402  (benchmarks/run.py)

import regionform  # noqa: E402
from regionform.engine import kernels  # noqa: E402
from regionform.engine.core import Engine  # noqa: E402
from regionform.scenario.core import load_scenario, parse_scenario  # noqa: E402

TARGET = 2.0  # at most 2x the ring's cost per robot per simulated second
# benchmark-only scenarios: (the shipped scenario they start from, the keys they change)
VARIANTS = {
    "vessel_ring": ("ring", {
        "robots": {"model": "vessel", "heading": 30.0, "mass": None, "damping": None},
        # K_s of the heading, and estimates about half of CyberShip II's parameters (the ring's theta_hat0 is
        # a point mass's)
        "controller": {"Ks": [10.0, 10.0, 5.0], "theta_hat0": [13.0, 17.0, 1.4, 0.4, 0.4, 1.0, 0.7, 18.0, 0.4]}}),
}


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in (REPO / "scenarios").glob("*.toml"))


def scenario_named(name: str, stop: float):
    """A shipped scenario or one of :data:`VARIANTS`, run to ``stop`` simulated seconds."""
    if name not in VARIANTS:
        return load_scenario(name, overrides={"simulation.stop_time": stop})
    base, changes = VARIANTS[name]
    doc = load_scenario(base).raw
    for section, table in changes.items():
        doc[section] = {k: v for k, v in {**doc[section], **table}.items() if v is not None}
    doc["simulation"]["stop_time"] = stop
    return parse_scenario(doc, source=f"{name} (benchmarks/scenario_costs.py)")


def wall(name: str, stop: float, kernel: str = "auto") -> float:
    os.environ[kernels.KERNEL_ENV] = kernel  # read when simulate() builds its engine
    scenario = scenario_named(name, stop)
    started = time.perf_counter()
    result = regionform.simulate(scenario, "engine")
    elapsed = time.perf_counter() - started
    if result.status != "complete":
        raise RuntimeError(f"{name} ended with status {result.status!r}")
    return elapsed


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--start", type=float, default=0.2, help="simulated seconds of the short run")
    parser.add_argument("--span", type=float, default=1.0, help="simulated seconds the long run adds")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--only", nargs="*", help="scenario names (default: every shipped one and vessel_ring)")
    parser.add_argument("--numpy", action="store_true", help="also time REGIONFORM_KERNEL=numpy, alternating")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    names = args.only or shipped_scenarios() + list(VARIANTS)
    if "ring" not in names:
        names = ["ring", *names]
    rows = {}
    for name in names:
        scenario = scenario_named(name, args.start)
        rows[name] = {"robots": scenario.n_robots, "path": Engine(scenario).kernel_name, "cost": float("inf"),
                      "numpy_cost": float("inf")}
        wall(name, args.start)  # warm numba's cache and the imports
    paths = [("auto", "cost")] + ([("numpy", "numpy_cost")] if args.numpy else [])
    for _ in range(args.repeat):
        for name in names:
            for kernel, key in paths:
                short, long = wall(name, args.start, kernel), wall(name, args.start + args.span, kernel)
                cost = max(long - short, 0.0) / args.span / rows[name]["robots"]
                rows[name][key] = min(rows[name][key], cost)
    os.environ.pop(kernels.KERNEL_ENV, None)
    ring = rows["ring"]["cost"]
    extra = f" {'numpy ms':>9} {'speed-up':>8}" if args.numpy else ""
    print(f"{'scenario':22} {'robots':>6} {'path':>6} {'ms / robot / sim s':>19} {'vs ring':>8}{extra}")
    for name, row in rows.items():
        row["ratio"] = row["cost"] / ring
        flag = "" if row["ratio"] <= TARGET else "  > 2x"
        extra = f" {1e3 * row['numpy_cost']:9.3f} {row['numpy_cost'] / row['cost']:7.1f}x" if args.numpy else ""
        print(f"{name:22} {row['robots']:6d} {row['path']:>6} {1e3 * row['cost']:19.3f} {row['ratio']:7.2f}x{extra}{flag}")
    if not args.numpy:
        for row in rows.values():
            del row["numpy_cost"]  # not measured
    worst = max(row["ratio"] for row in rows.values())
    print(f"worst ratio {worst:.2f}x (target <= {TARGET:g}x)")
    if args.json:
        args.json.write_text(json.dumps({"machine": machine_info(), "start": args.start, "span": args.span,
                                         "scenarios": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
