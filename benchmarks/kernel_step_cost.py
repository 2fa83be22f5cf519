"""The compiled kernels alone: nanoseconds per robot per RK4 step, against the point-mass ring's.

    python benchmarks/kernel_step_cost.py                      # ring and vessel_ring
    python benchmarks/kernel_step_cost.py --only ring breathing_ring --steps 200

Each scenario's engine runs 0.5 s (the swarm spread out, a pair list built), then its compiled
stepper's kernel advances ``--steps`` RK4 steps of 1e-3 s in one call on that fixed pair list
(no rebuild, no output point): what remains of a communication step once the per-output work
(pair-list rebuilds, path sampling, the metrics) is gone. Best of ``--repeat``, all scenarios in
one invocation, so the ratios to the ring hold on a loaded machine. Names are the shipped
scenarios and scenario_costs.VARIANTS (vessel_ring).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenario_costs import scenario_named  # noqa: E402  (benchmarks/scenario_costs.py)

from regionform.engine.core import Engine  # noqa: E402


def kernel_cost(name: str, steps: int, repeat: int) -> tuple[int, float]:
    """(robots, best seconds per robot per RK4 step) of ``name``'s compiled kernel."""
    engine = Engine(scenario_named(name, 10.0))
    if engine.kernel_name != "numba":
        raise SystemExit(f"{name}: runs on {engine.kernel_name}, not a compiled kernel (is numba installed?)")
    for k in range(50):
        engine.advance(0.01 * k, 0.01)
    stepper, pairs = engine.stepper, engine.pairs
    if not hasattr(stepper, "_stage_inputs"):  # the unicycles' kernel integrates poses, with other inputs
        raise SystemExit(f"{name}: {type(stepper).__name__} is not a kernel of eq. 1 robots")
    q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in engine.active_state())
    h = engine.step
    tk = engine.time + np.arange(steps) * h
    stages = stepper._stage_inputs(engine, np.stack([tk, tk + 0.5 * h, tk + h], axis=1))
    best = float("inf")
    for _ in range(repeat):
        qq, vv, tt = q.copy(), v.copy(), th.copy()
        started = time.perf_counter()
        status, done, _, _ = stepper._kernel.advance(qq, vv, tt, theta, *stages, pairs.i, pairs.j,
                                                     pairs.reference_positions, 1e300, h, False)
        best = min(best, time.perf_counter() - started)
        if (status, done) != (0, steps):
            raise SystemExit(f"{name}: the kernel stopped after {done} of {steps} steps (status {status})")
    return len(q), best / steps / len(q)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=["ring", "vessel_ring"], help="scenario names")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    names = args.only if "ring" in args.only else ["ring", *args.only]
    rows = {name: kernel_cost(name, args.steps, args.repeat) for name in names}
    ring = rows["ring"][1]
    print(f"{'scenario':22} {'robots':>6} {'ns / robot / step':>18} {'vs ring':>8}")
    for name, (robots, cost) in rows.items():
        print(f"{name:22} {robots:6d} {1e9 * cost:18.0f} {cost / ring:7.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
