"""The pair search of the neighbour sets N_i (paper eq. 12; regionform.control.neighbours) against
scipy's cKDTree: the same pairs within a limit, the same nearest distance, and a run of the
paper's ring that needs no scipy for them."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import scattered_points
from hypothesis import given, settings, strategies as st
from scipy.spatial import cKDTree

from regionform.control import neighbours
from regionform.engine import measure_kernels
from regionform.control.neighbours import VerletPairs, close_pairs, nearest_pair_distance, nearest_spacing


def _points(n, dim, spread, piled, grid, seed):
    return scattered_points(n, dim, spread, piled, grid, seed, pile_within=1e-3)


def _as_set(i, j):
    assert (np.asarray(i) < np.asarray(j)).all()
    return set(zip(np.asarray(i).tolist(), np.asarray(j).tolist()))


POINTS = dict(n=st.integers(0, 300), dim=st.sampled_from([2, 3]), spread=st.sampled_from([0.05, 0.3, 1.0, 5.0, 1e6]),
              piled=st.integers(0, 6), grid=st.booleans(), seed=st.integers(0, 2**32 - 1))


@settings(max_examples=150, deadline=None)
@given(limit=st.sampled_from([1e-3, 0.3, 0.45, 1.0, 3.0]), tree=st.booleans(), block=st.sampled_from([1, 7, 1 << 22]),
       **POINTS)
def test_close_pairs_are_the_trees(n, dim, spread, piled, grid, seed, limit, tree, block):
    """Both ways close_pairs answers - the sweep (its comparisons in blocks of any size), and
    the tree it asks when the sweep would compare too many pairs - give cKDTree.query_pairs' set."""
    points = _points(n, dim, spread, piled, grid, seed)
    expected = set(map(tuple, cKDTree(points).query_pairs(limit, output_type="ndarray").tolist())) if n else set()
    sweeps = [None] + ([measure_kernels.close_pairs] if measure_kernels.AVAILABLE else [])  # numpy, compiled
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(neighbours, "_SWEEP_CANDIDATES_PER_ROW", -1 if tree else 10**9)
        patch.setattr(neighbours, "_COMPILED_SWEEP_CANDIDATES_PER_ROW", -1 if tree else 10**9)
        patch.setattr(neighbours, "_CANDIDATES_PER_BLOCK", block)
        for sweep in sweeps:
            assert _as_set(*close_pairs(points.reshape(n, dim), limit, sweep)) == expected


def test_the_compiled_steppers_search_and_check_the_pair_list_in_compiled_code():
    import regionform
    from regionform.engine.core import Engine

    if not measure_kernels.AVAILABLE:
        pytest.skip("numba is not installed: the numpy path keeps close_pairs")
    for name in ("ring", "rotating_ellipse", "unicycle_ring", "sphere_shell_3d"):
        engine = Engine(regionform.load_scenario(name))
        engine.advance(0.0, 0.01)
        # by name: another test may have loaded the kernel files' stable copies meanwhile
        assert _compiled_name(engine.pairs.compiled_sweep) == "measure_kernels.close_pairs", name
        assert _compiled_name(engine.pairs.largest_move) == (
            "measure_kernels.largest_planar_move" if engine.dim == 2 else None), name


def _compiled_name(function):
    if function is None:
        return None
    assert hasattr(function, "py_func")  # a numba dispatcher, not the Python function
    module = function.py_func.__module__.rpartition(".")[2]  # a stable copy: regionform_measure_kernels_<hash>
    return f"{'measure_kernels' if 'measure_kernels' in module else module}.{function.__name__}"


@settings(max_examples=150, deadline=None)
@given(**POINTS)
def test_the_nearest_distance_is_the_trees(n, dim, spread, piled, grid, seed):
    points = _points(max(n, 2), dim, spread, piled, grid, seed)
    dist, _ = cKDTree(points).query(points, k=2)
    assert nearest_pair_distance(points) == float(dist[:, 1].min())
    assert nearest_pair_distance(points, start=1e-9) == float(dist[:, 1].min())  # many doublings
    assert nearest_spacing(points) == float(dist[:, 1].min())


def test_the_nearest_distance_of_robots_on_one_point_is_zero():
    assert nearest_pair_distance(np.zeros((5, 2))) == 0.0
    assert nearest_pair_distance(np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]])) == 0.0


def test_a_pair_list_of_some_members_is_the_trees():
    rng = np.random.default_rng(7)
    positions = rng.uniform(0, 4, (200, 2))
    members = np.sort(rng.choice(200, 120, replace=False))
    pairs = VerletPairs(0.3, 0.15)
    pairs.update(positions, members)
    local = cKDTree(positions[members]).query_pairs(0.45, output_type="ndarray")
    expected = sorted(zip(members[local.min(axis=1)].tolist(), members[local.max(axis=1)].tolist()))
    assert list(zip(pairs.i.tolist(), pairs.j.tolist())) == expected  # sorted lexicographically


@pytest.mark.parametrize("kernel", ["numpy", "numba"])
def test_the_papers_ring_needs_no_scipy(tmp_path, kernel):
    """The pair list and the spacing metric of a 100-robot ring come from the sweep: scipy.spatial's
    import (0.3 s) is left to the runs that use it (random starts, a 3-D outline, a swarm so dense
    that close_pairs asks the tree). numba itself imports scipy's top, which is cheap, and not
    scipy.linalg, which regionform.engine.kernels leaves to numba's first BLAS function."""
    code = ("import sys, regionform\n"
            "s = regionform.load_scenario('ring', overrides={'simulation.stop_time': 0.5})\n"
            "r = regionform.simulate(s, 'engine')\n"
            "print(r.status, 'scipy.spatial' in sys.modules, 'scipy.linalg' in sys.modules)\n")
    env = dict(os.environ, REGIONFORM_KERNEL=kernel)
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-3:] == ["complete", "False", "False"], out.stdout + out.stderr


def test_the_nearest_distance_of_far_apart_clusters_and_of_nan():
    """Two compact groups 10 km apart: the first radius (the box over sqrt(N)) holds each whole
    group, so the search asks the tree instead of comparing every pair of a group; NaN rows are
    refused (the tree refused them too) instead of doubling the radius for ever."""
    rng = np.random.default_rng(3)
    points = np.concatenate([rng.uniform(0, 3, (1000, 2)), rng.uniform(0, 3, (1000, 2)) + 1e4])
    dist, _ = cKDTree(points).query(points, k=2)
    assert nearest_pair_distance(points) == float(dist[:, 1].min())
    points[5, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        nearest_pair_distance(points)
    assert nearest_pair_distance(points[:1]) == np.inf
