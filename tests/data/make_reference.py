"""Regenerate ``tests/data/ring_reference.csv``: ``python tests/data/make_reference.py``.

The paper's ring (``scenarios/ring.toml``, 100 robots, the full 20 s) run on the in-process
engine, reduced to the FMI cross-check column subset (:func:`regionform.crosscheck.reference_columns`:
robots 1, 25, 50, 75, 100 and the swarm metrics). ``tests/test_compare.py`` runs the same
scenario and compares it against this file with ``regionform compare``'s tolerance bands.
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from regionform.crosscheck import reference_columns
from regionform.master import simulate
from regionform.results import write_csv
from regionform.scenario import load_scenario

SCENARIO = "ring"
BACKEND = "engine"
OUTPUT = HERE / "ring_reference.csv"


def make_reference(output=OUTPUT):
    result = simulate(load_scenario(SCENARIO), BACKEND)
    if result.status != "complete":
        raise SystemExit(f"the reference run did not complete: {result.message}")
    columns = reference_columns(result)
    table = result.table()[:, [result.columns().index(c) for c in columns]]
    return write_csv(output, columns, table)


if __name__ == "__main__":
    print(make_reference(Path(sys.argv[1]) if len(sys.argv) > 1 else OUTPUT))
