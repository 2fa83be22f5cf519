"""Regenerate ``tests/data/ring_reference.csv``: ``python tests/data/make_reference.py``.

The paper's ring (``scenarios/ring.toml``, 100 robots, the full 20 s) run on the in-process
engine, reduced to :data:`COLUMNS`: positions and velocities of robots 1, 50 and 100 and the
swarm metrics. ``tests/test_compare.py`` runs the same scenario and compares it against this
file with ``regionform compare`` (per-sample tolerances and the cross-check band).
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from regionform.sim.master import simulate
from regionform.sim.results import METRIC_NAMES, write_csv
from regionform.scenario.core import load_scenario

SCENARIO = "ring"
BACKEND = "engine"
OUTPUT = HERE / "ring_reference.csv"
ROBOTS = (1, 50, 100)  # a corner, the middle and the opposite corner of the start grid
COLUMNS = ["time"] + [f"robot[{i}].{a}" for i in ROBOTS for a in ("x", "y", "vx", "vy")] + list(METRIC_NAMES)


def make_reference(output=OUTPUT):
    result = simulate(load_scenario(SCENARIO), BACKEND)
    if result.status != "complete":
        raise SystemExit(f"the reference run did not complete: {result.message}")
    table = result.table()[:, [result.columns().index(c) for c in COLUMNS]]
    return write_csv(output, COLUMNS, table)


if __name__ == "__main__":
    print(make_reference(Path(sys.argv[1]) if len(sys.argv) > 1 else OUTPUT))
