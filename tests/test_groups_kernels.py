"""The compiled measure() of several groups (measure_kernels.groups_metrics) against the numpy
path's swarm.swarm_metrics, and the groups' stacked x_o against each group's own path.

The compiled sums add their terms in numpy's order (its pairwise summation), so V (eq. 22) and
inter_group_rate must come out as the same floats, at states where the groups overlap (pairs
across groups inside r_ij, robots outside their regions) and with more terms than numpy's
blocks of 8 and 128.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kernel_parity import numpy_and_numba_engines
from regionform.engine import measure_kernels
from regionform.scenario.core import load_scenario, parse_scenario

needs_numba = pytest.mark.skipif(not measure_kernels.AVAILABLE, reason="numba is not installed")

CROSSING = "two_groups_crossing"


def _crossing(**group_changes):
    """The crossing scenario with its groups' tables updated (both alike)."""
    doc = copy.deepcopy(load_scenario(CROSSING).raw)
    for group in doc["groups"]:
        group.pop("robots", None)  # the validated document names each group's robots; count replaces that
        group.update(group_changes)
    doc["robots"]["count"] = sum(group["count"] for group in doc["groups"])
    return parse_scenario(doc)


_UNLIKE = {"stop_time": 0.4, "adapt": False, "groups": [
    {"name": "a", "count": 12, "initial": {"kind": "grid", "spacing": 0.35},
     "region": {"shape": "ring", "r1": 0.3, "r2": 1.2},
     "path": {"kind": "line", "start": [-1.0, 0.0], "velocity": [0.5, 0.0]},
     "controller": {"Ks": 6.0, "alpha": 2.0, "r": 0.35, "kij": 40.0}},
    {"name": "b", "count": 12, "initial": {"kind": "grid", "spacing": 0.35},
     "region": {"shape": "triangle", "vertices": [[-1.5, -1.0], [1.5, -1.0], [0.0, 1.6]]},
     "path": {"kind": "static", "position": [1.0, 0.0]},
     "controller": {"kl": [1.0, 2.0, 3.0], "r": 0.28}}]}


def _unlike():
    """A ring (2 objectives) on a line and a triangle (3) standing still, their own gains, no adaptation."""
    return load_scenario(CROSSING, overrides={"simulation.stop_time": _UNLIKE["stop_time"],
                                              "controller.adapt": _UNLIKE["adapt"], "groups": _UNLIKE["groups"]})


SCENARIOS = {
    "crossing": lambda: load_scenario(CROSSING),
    # 160 robots in a small box: over a thousand pairs, many hundred terms per sum
    "crowded": lambda: _crossing(count=80),
    "unlike_groups": _unlike,
}


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 17, 127, 128, 129, 130, 255, 256, 257, 1000, 4097, 70001])
def test_numpy_order_sum_is_ndarray_sum(n):
    rng = np.random.default_rng(n)
    terms = rng.standard_normal(n + 5) * 10.0 ** rng.integers(-8, 8, n + 5)
    for start in (0, 5):
        part = terms[start:start + n]
        assert measure_kernels.numpy_order_sum(terms, start, len(part)) == part.sum()


@needs_numba
@pytest.mark.parametrize("case", sorted(SCENARIOS))
def test_compiled_groups_metrics_are_numpys(case, monkeypatch):
    """Random overlapping states (robots of both groups mixed in a box of side ~ sqrt(N) / 3 m
    around the first group's x_o, random velocities and estimates), measured at several times:
    every metric equal, inter_group_rate not 0."""
    from regionform.engine.frame_stepper import GroupsCompiledStepper

    scenario = SCENARIOS[case]()
    slow, fast = numpy_and_numba_engines(scenario, monkeypatch, compiled=GroupsCompiledStepper)
    rng = np.random.default_rng(7)
    n = scenario.n_robots
    side = np.sqrt(n) / 3.0
    rates = []
    for trial in range(4):
        q = np.array([-2.5, 0.5]) + rng.uniform(-side / 2, side / 2, (n, 2))
        v = rng.normal(0.0, 0.5, (n, 2))
        theta_hat = slow.theta_hat * rng.uniform(0.5, 1.5, slow.theta_hat.shape)
        for engine in (slow, fast):
            engine.q, engine.v, engine.theta_hat = q.copy(), v.copy(), theta_hat.copy()
            engine.time = 0.37 * trial
            engine.pairs.invalidate()
        expected, got = slow.measure(), fast.measure()
        assert got == expected
        assert expected["max_violation"] > 0 and expected["n_inside"] < n
        rates.append(expected["inter_group_rate"])
    assert all(rate != 0.0 for rate in rates)


@needs_numba
def test_groups_metrics_load_from_numbas_cache(tmp_path):
    """A second fresh process runs groups_metrics from numba's on-disk cache (a cached function
    must not call itself: numba's cache cannot restore that)."""
    probe = (
        "import numpy as np\n"
        "from regionform.engine import measure_kernels as mk\n"
        "rng = np.random.default_rng(1)\n"
        "n = 300\n"
        "s, theta, th, q = (rng.normal(size=(n, 2)) for _ in range(4))\n"
        "f = rng.normal(size=(n, 2))\n"
        "gid = (np.arange(n) % 2).astype(np.intp)\n"
        "i, j = np.triu_indices(n, 1)\n"
        "i, j = i.astype(np.intp), j.astype(np.intp)\n"
        "ones = np.ones(len(i))\n"
        "out = mk.groups_metrics(s, theta, th, f, q, gid, np.ones((n, 2)), np.ones(n), np.ones((n, 2)), i, j,\n"
        "                        3.0 * ones, ones, rng.normal(size=(2, 2)))\n"
        "stats = mk.groups_metrics.stats\n"
        "print(all(np.isfinite(out)), sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    runs = [subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=600,
                           cwd=Path(__file__).parent.parent) for _ in range(2)]
    for done in runs:
        assert done.returncode == 0, done.stderr
    assert runs[0].stdout.split() == ["True", "0", "1"]
    assert runs[1].stdout.split() == ["True", "1", "0"]


def test_stacked_references_are_each_groups_path():
    """SeveralGroups.references / reference_samples (lines and static: one product for all
    groups) against each group's own path, bit for bit; a circle path among them as well."""
    times = 0.013 * np.arange(15).reshape(5, 3) + 1.7
    circle = {"kind": "circle", "center": [0.0, 1.0], "radius": 2.0, "period": 7.0}
    doc = copy.deepcopy(load_scenario(CROSSING).raw)
    doc["groups"][1]["path"] = circle
    for scenario in (load_scenario(CROSSING), _unlike(), parse_scenario(doc)):
        swarm = scenario.groups.structure(2, True, scenario.path)
        stacked = swarm.reference_samples(times)
        for g, group in enumerate(swarm.members):
            for k, sample in enumerate(group.frames.reference_samples(times)):
                np.testing.assert_array_equal(stacked[k][..., g, :], sample)
                assert stacked[k].shape == times.shape + (2, 2)
            for t in (0.0, 2.345):
                for k, row in enumerate(group.reference(t)):
                    np.testing.assert_array_equal(swarm.references(t)[k][g], row)
