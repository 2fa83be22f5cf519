"""The compiled fast path (regionform.engine.kernels) against the numpy engine, its fallbacks, and
the FMU's stable kernel cache.

The numpy path is the reference: it matches the independent naive implementation
(benchmarks/naive.py, see test_naive_baseline.py). Every comparison runs the same scenario
twice, with REGIONFORM_KERNEL=numpy and =numba, and asks for agreement within 1e-9.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import regionform
from regionform.engine import kernels
from regionform.engine.core import Engine
from regionform.engine.steppers import CompiledStepper
from regionform.errors import DivergenceError, ParameterError
from regionform.control.neighbours import VerletPairs, nearest_spacing
from regionform.scenario.core import load_scenario
from kernel_parity import advance_both_from, crossing_calls
from kernel_parity import numpy_and_numba_engines as _engines

REPO = Path(__file__).resolve().parent.parent
TOLERANCE = 1e-9

needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")


def _run(scenario, kernel, monkeypatch, backend="engine", fmu_path=None):
    monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
    return regionform.simulate(scenario, backend, fmu_path=fmu_path)


def _assert_same(a, b):
    assert a.status == b.status
    np.testing.assert_array_equal(a.time, b.time)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(a.velocities, b.velocities, rtol=0, atol=TOLERANCE)
    for name in ("V", "max_violation", "min_spacing"):
        x, y = np.asarray(a.metrics[name], float), np.asarray(b.metrics[name], float)
        np.testing.assert_allclose(x, y, rtol=TOLERANCE, atol=TOLERANCE, err_msg=name)
    for name in ("n_inside", "n_active"):
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)


# ----------------------------------------------------------------------------- same numbers

SCENARIOS = {
    "ring": ("ring", {"simulation.stop_time": 0.3}),
    "crescent": ("crescent", {"simulation.stop_time": 0.3}),
    "square": ("square", {"simulation.stop_time": 0.3}),
    # events moved into the short run: 2 robots join at 0.1 s, 3 leave at 0.2 s
    "join_leave": ("join_leave", {"simulation.stop_time": 0.3, "events": [
        {"time": 0.1, "join": [91, 92], "at": [[-1.0, 2.2], [1.0, 2.2]]},
        {"time": 0.2, "leave": [1, 2, 3]}]}),
    # per-robot masses and damping (theta differs per robot), no adaptation
    "heterogeneous": ("ring", {"simulation.stop_time": 0.3, "robots.mass": list(np.linspace(0.5, 2.0, 100)),
                               "robots.damping": list(np.linspace(0.0, 1.0, 100)), "controller.adapt": False}),
}


@needs_numba
@pytest.mark.parametrize("case", sorted(SCENARIOS))
def test_numba_path_equals_numpy_path(case, monkeypatch):
    name, overrides = SCENARIOS[case]
    scenario = load_scenario(name, overrides=overrides)
    slow = _run(scenario, "numpy", monkeypatch)
    fast = _run(scenario, "numba", monkeypatch)
    assert slow.status == "complete"
    _assert_same(slow, fast)
    # the run did something: robots moved and (for the events case) the count changed
    assert np.max(np.abs(fast.positions[-1] - fast.positions[0])) > 1e-3
    if case == "join_leave":
        assert set(np.unique(fast.metrics["n_active"])) == {90, 92, 89}




REGIONS = [
    {"shape": "ring", "r1": 0.8, "r2": 1.7},
    {"shape": "crescent", "r1": 1.8, "r2": 1.1, "offset": [-0.8, -0.8]},
    {"shape": "ellipse", "a": 2.0, "b": 1.2, "angle": 30.0},
    {"shape": "triangle", "vertices": [[-2.0, -1.2], [2.0, -1.2], [0.0, 2.4]]},
    {"shape": "circle", "radius": 1.0},
]


@needs_numba
@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 25),
    region=st.sampled_from(REGIONS),
    seed=st.integers(0, 2**31 - 1),
    spread=st.floats(0.2, 2.5),
    adapt=st.booleans(),
)
def test_random_swarms_agree_over_one_communication_step(n, region, seed, spread, adapt):
    """Random positions, velocities, estimates and masses, any region kind: 20 RK4 steps."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        scenario = load_scenario("ring", overrides={"robots.count": n, "region": region, "controller.adapt": adapt})
        slow, fast = _engines(scenario, monkeypatch)
    rng = np.random.default_rng(seed)
    q, v = rng.uniform(-spread, spread, (n, 2)), rng.normal(0.0, 0.5, (n, 2))
    th = np.column_stack([rng.uniform(0.5, 1.5, n), rng.uniform(0.0, 0.5, n)])
    theta = np.column_stack([rng.uniform(0.5, 2.0, n), rng.uniform(0.0, 1.0, n)])
    failures = advance_both_from((slow, fast), q, v, th, theta)  # a violent random start: both fail alike
    assert failures[0] == failures[1]
    for name in ("q", "v", "theta_hat"):
        np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=TOLERANCE, atol=TOLERANCE)
    assert fast.pairs.builds == slow.pairs.builds  # same rebuild schedule
    if failures[0] is not None:
        return
    ms, mf = slow.measure(), fast.measure()
    for key in ms:
        assert mf[key] == pytest.approx(ms[key], rel=TOLERANCE, abs=TOLERANCE), key


@needs_numba
def test_pairs_crossing_r_give_the_numpy_paths_floats(monkeypatch):
    """The kernel sums the spacing forces over the near pairs only (within 1.25 r, retaken when a
    robot moved 0.45 of the margin): a crowd whose pairs come within r and leave again in every
    call, one call per 0.1 s, must still give the numpy path's positions to the last bit."""
    scenario = load_scenario("ring", overrides={"robots.count": 60})
    slow, fast = _engines(scenario, monkeypatch)
    rng = np.random.default_rng(7)
    angle = rng.uniform(0.0, 2.0 * np.pi, 60)
    q = np.column_stack([1.25 * np.cos(angle), 1.25 * np.sin(angle)]) + rng.normal(0.0, 0.05, (60, 2))
    v = rng.normal(0.0, 1.0, (60, 2))
    th = np.column_stack([rng.uniform(0.5, 1.5, 60), rng.uniform(0.0, 0.5, 60)])
    theta = np.column_stack([rng.uniform(0.5, 2.0, 60), rng.uniform(0.0, 1.0, 60)])

    def same_state(slow, fast):
        for name in ("q", "v", "theta_hat"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)

    seen = crossing_calls((slow, fast), q, v, th, theta, same_state)
    assert all(a != b for a, b in zip(seen, seen[1:]))  # pairs came within r and left in every call


@needs_numba
def test_external_reference_agrees(monkeypatch):
    scenario = load_scenario("ring")
    slow, fast = _engines(scenario, monkeypatch)
    for engine in (slow, fast):
        engine.advance(0.0, 0.01)
        engine.set_external_reference(True, [0.1, 0.0], [0.6, -0.2], [0.3, 1.0])
        engine.advance(0.01, 0.05)
    np.testing.assert_allclose(fast.q, slow.q, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(fast.v, slow.v, rtol=0, atol=TOLERANCE)
    assert fast.measure()["V"] == pytest.approx(slow.measure()["V"], rel=TOLERANCE)


@needs_numba
def test_divergence_is_reported_alike(monkeypatch):
    """A start 5 m from the ring blows up: same time, robot and last good state."""
    scenario = load_scenario("ring", overrides={"robots.count": 16, "simulation.max_speed": 50.0,
                                                "robots.initial": {"kind": "grid", "spacing": 0.35, "center": [6.0, 0.0]}})
    slow, fast = _engines(scenario, monkeypatch)
    errors = []
    for engine in (slow, fast):
        with pytest.raises(DivergenceError) as info:
            for k in range(100):
                engine.advance(0.01 * k, 0.01)
        errors.append(info.value)
    assert str(errors[0]) == str(errors[1])
    assert errors[0].robot is not None
    np.testing.assert_allclose(fast.q, slow.q, rtol=0, atol=TOLERANCE)
    assert np.all(np.isfinite(fast.q)) and np.max(np.hypot(fast.v[:, 0], fast.v[:, 1])) <= 50.0


# ----------------------------------------------------------------------------- measure() shortcuts

@settings(max_examples=100, deadline=None)
@given(n=st.integers(2, 60), seed=st.integers(0, 2**31 - 1), extent=st.floats(0.2, 20.0))
def test_nearest_spacing_from_pairs_equals_tree(n, seed, extent):
    positions = np.random.default_rng(seed).uniform(0.0, extent, (n, 2))
    pairs = VerletPairs(0.5, 0.25)
    pairs.update(positions, np.arange(n))
    brute = np.sqrt(min(np.sum((positions[i] - positions[j]) ** 2) for i in range(n) for j in range(i)))
    assert nearest_spacing(positions, pairs) == pytest.approx(brute, rel=1e-12)
    assert nearest_spacing(positions) == pytest.approx(brute, rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 80), dim=st.integers(2, 3), seed=st.integers(0, 2**31 - 1), extent=st.floats(0.2, 8.0),
       members_kind=st.sampled_from(["all", "active", "shuffled"]))
def test_pair_list_is_every_pair_within_cutoff_plus_skin_sorted(n, dim, seed, extent, members_kind):
    """VerletPairs' list is every pair of members closer than cutoff + skin, as robot numbers
    i < j sorted lexicographically, whatever order the members come in (all-pairs distances)."""
    rng = np.random.default_rng(seed)
    positions = rng.uniform(0.0, extent, (n, dim))
    members = {"all": np.arange(n), "active": np.flatnonzero(rng.random(n) < 0.7),
               "shuffled": rng.permutation(n)[: n // 2]}[members_kind]
    pairs = VerletPairs(0.5, 0.25)
    pairs.update(positions, None if members_kind == "all" else members)
    expected = sorted((min(a, b), max(a, b)) for x, a in enumerate(members) for b in members[x + 1:]
                      if np.sum((positions[a] - positions[b]) ** 2) <= 0.75**2)
    assert pairs.i.dtype == np.intp and pairs.j.dtype == np.intp
    assert list(zip(pairs.i.tolist(), pairs.j.tolist())) == expected


def test_max_violation_screen_matches_full_distance(monkeypatch):
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    engine = Engine(load_scenario("crescent"))
    for k in range(5):
        engine.advance(0.01 * k, 0.01)
        xo = engine.reference(engine.time)[0]
        assert engine.measure()["max_violation"] == np.max(engine.region.distance(engine.q, xo))


@needs_numba
@pytest.mark.parametrize("name, overrides", [
    ("ring", {}), ("ring", {"region": {"shape": "circle", "radius": 1.2}}), ("crescent", {}),
    ("crescent", {"region": {"shape": "crescent", "r1": 2.0, "r2": 0.6, "offset": [0.5, 0.4]}}), ("ellipse", {})])
def test_compiled_max_violation_is_region_distance_to_the_bit(name, overrides, monkeypatch):
    """The compiled path's max_violation (the exact distance in a kernel for discs, rings and
    crescents, the second one a hole inside the disc: no crossings) is Region.distance's largest
    value over every robot, bit for bit, at every output point."""
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    engine = Engine(load_scenario(name, overrides=overrides))
    assert isinstance(engine.stepper, CompiledStepper)
    assert (engine.stepper._distance is not None) == (name != "ellipse")
    outside = 0
    for k in range(60):
        engine.advance(0.01 * k, 0.01)
        full = np.max(engine.region.distance(engine.q, engine.reference(engine.time)[0]))
        assert engine.measure()["max_violation"] == full
        outside += full > 0
    assert outside > 30  # the grid start lies partly outside: there is a distance to compare


@needs_numba
@settings(max_examples=40, deadline=None)
@given(r1=st.floats(0.5, 3.0), hole=st.floats(0.1, 1.2), offset=st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5)),
       seed=st.integers(0, 2**31 - 1))
def test_compiled_crescent_distance_is_region_distance_to_the_bit(r1, hole, offset, seed):
    """measure_kernels' crescent (two circles crossing, or an off-centre hole inside the disc) gives
    Region.distance's floats for every point, outside, inside and on either arc (a static frame)."""
    from regionform.engine.steppers import compiled_distance
    from regionform.geometry.shape_registry import make_region
    from regionform.engine import frame_kernels, measure_kernels

    r2 = hole * r1
    if math.hypot(*offset) == 0.0 or math.hypot(*offset) - r2 >= r1:
        return  # concentric (an annulus) or a hole outside the disc: not a crescent
    try:
        region = make_region(shape="crescent", r1=r1, r2=r2, offset=list(offset))
    except regionform.RegionformError:  # a hole covering the disc
        return
    kind, geometry = compiled_distance(region, 2)
    assert kind == measure_kernels.DISTANCE_CRESCENT
    xo = np.array([0.3, -0.7])
    rng = np.random.default_rng(seed)
    points = xo + rng.uniform(-1.5 * r1 - 1, 1.5 * r1 + 1, (200, 2))
    f = region.evaluate(points, xo)[0]
    expected = region.distance(points, xo)
    still, one = frame_kernels.frame_row(None), np.zeros(1, np.intp)
    for k in range(len(points)):
        got = measure_kernels.max_violation(np.ascontiguousarray(points[k:k + 1]), xo[None, :], one, still, False,
                                            np.ascontiguousarray(f[k:k + 1]), np.ones(1, np.bool_), np.array([kind]),
                                            geometry[None, :])
        assert got == expected[k], (points[k], got, expected[k])


@needs_numba
def test_compiled_pair_list_check_is_numpys(monkeypatch):
    """measure_kernels.largest_planar_move gives VerletPairs.update's numpy distance bit for bit
    (NaN for a NaN row), and a ring run with it rebuilds its list at the same steps as with
    numpy's check, with the same numbers."""
    from regionform.engine import measure_kernels

    rng = np.random.default_rng(5)
    for scale in (1e-9, 1e-3, 1.0, 1e3):
        positions, reference = rng.normal(0, scale, (200, 2)), rng.normal(0, scale, (200, 2))
        moved = positions - reference
        assert measure_kernels.largest_planar_move(positions, reference) == np.sqrt(
            np.einsum("ij,ij->i", moved, moved).max())
    positions[7, 1] = np.nan
    assert np.isnan(measure_kernels.largest_planar_move(positions, reference))
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    runs = []
    for compiled_check in (True, False):
        engine = Engine(load_scenario("ring", overrides={"simulation.stop_time": 1.0}))
        assert engine.pairs.largest_move is not None  # the compiled ring path installs it
        if not compiled_check:
            engine.pairs.largest_move = None
        builds = []
        for k in range(150):
            engine.advance(0.01 * k, 0.01)
            metrics = engine.measure()
            builds.append(engine.pairs.builds)
        runs.append((builds, engine.q.copy(), metrics))
    assert runs[0][0] == runs[1][0] and runs[0][0][-1] > 5
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]


# ----------------------------------------------------------------------------- choosing a path

def test_kernel_variable_forces_numpy_and_rejects_typos(monkeypatch):
    scenario = load_scenario("ring", overrides={"robots.count": 4})
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    assert Engine(scenario).kernel_name == "numpy"
    monkeypatch.setenv(kernels.KERNEL_ENV, "numbaa")
    with pytest.raises(ParameterError) as info:
        Engine(scenario)
    assert info.value.key == "REGIONFORM_KERNEL" and "did you mean 'numba'" in str(info.value)
    monkeypatch.delenv(kernels.KERNEL_ENV)
    assert Engine(scenario).kernel_name == ("numba" if kernels.AVAILABLE else "numpy")


def test_falls_back_when_numba_is_missing_or_model_unsupported(monkeypatch):
    monkeypatch.delenv(kernels.KERNEL_ENV, raising=False)
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    scenario = load_scenario("ring", overrides={"robots.count": 4})
    assert Engine(scenario).kernel_name == "numpy"
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    with pytest.raises(ParameterError, match="numba is not installed"):
        Engine(scenario)
    monkeypatch.undo()
    if kernels.AVAILABLE:
        from regionform.robots.robot_registry import make_model

        region = load_scenario("ring", overrides={"robots.count": 4}).region
        assert kernels.unsupported_reason(make_model("point_mass"), region) is None
        assert "point_mass" in kernels.unsupported_reason(make_model("vessel"), region)
        assert "quadratic" in kernels.unsupported_reason(make_model("point_mass"), object())


_BLAS_AFTER_THE_KERNELS = """
import sys
import numpy as np
import regionform
from regionform.engine.core import Engine
import numba

@numba.njit
def product(a, b):
    return np.dot(a, b)

engine = Engine(regionform.load_scenario("ring", overrides={"robots.count": 4}))
engine.advance(engine.time, 0.01)
engine.measure()
from numba.np import arraymath, linalg  # loaded by the engine's first kernel call, probe answered
a = np.arange(6.0).reshape(2, 3)
before = "scipy.linalg" in sys.modules
ok = np.array_equal(product(a, a.T), a @ a.T)
numbas_own = all(f.__module__ == "numba.np.linalg" and f.__name__ == "ensure_blas"
                 for f in (arraymath.ensure_blas, linalg.ensure_blas))
print(before, arraymath._HAVE_BLAS, numbas_own, ok, "scipy.linalg" in sys.modules)
"""


@needs_numba
def test_numba_finds_its_blas_when_a_function_needs_it(tmp_path):
    """The engine answers numba's start-up probe for a BLAS without importing scipy.linalg
    (stepper_registry.load_numpy_lowerings_without_blas_probe); numba's own ensure_blas stays in
    place and imports it when np.dot compiles (a fresh process: the probe runs once per interpreter)."""
    done = subprocess.run([sys.executable, "-c", _BLAS_AFTER_THE_KERNELS], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True", "True", "True", "True"], done.stdout + done.stderr


# ----------------------------------------------------------------------------- the FMU

@pytest.fixture(scope="module")
def small_fmu(tmp_path_factory):
    from regionform.fmi.fmu_build import build_fmu

    return build_fmu(9, tmp_path_factory.mktemp("fmu") / "small.fmu")


@needs_numba
def test_fmu_numpy_fallback_equals_numba_engine(small_fmu, monkeypatch):
    scenario = load_scenario("ring", overrides={"robots.count": 9, "simulation.stop_time": 0.2})
    reference = _run(scenario, "numba", monkeypatch)
    through_fmu = _run(scenario, "numpy", monkeypatch, backend="fmu", fmu_path=small_fmu)
    _assert_same(reference, through_fmu)


_WITHOUT_NUMBA = """
import sys
sys.modules["numba"] = None  # any "import numba" now raises ImportError, as on a host without it
sys.path.insert(0, {repo!r})
import numpy as np, regionform
sc = regionform.load_scenario("ring", overrides={{"robots.count": 9, "simulation.stop_time": 0.2}})
r = regionform.simulate(sc, "fmu", fmu_path={fmu!r})
np.save({out!r}, r.positions)
print(r.status)
"""


@needs_numba
def test_fmu_runs_where_numba_is_absent(small_fmu, tmp_path, monkeypatch):
    out = tmp_path / "positions.npy"
    env = {k: v for k, v in os.environ.items() if k != kernels.KERNEL_ENV}
    done = subprocess.run([sys.executable, "-c", _WITHOUT_NUMBA.format(repo=str(REPO), fmu=str(small_fmu), out=str(out))],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "complete"
    scenario = load_scenario("ring", overrides={"robots.count": 9, "simulation.stop_time": 0.2})
    reference = _run(scenario, "numba", monkeypatch)
    np.testing.assert_allclose(np.load(out), reference.positions, rtol=0, atol=TOLERANCE)


@needs_numba
def test_stable_copy_is_written_once_and_installed(tmp_path):
    before = sys.modules.get("regionform.engine.kernels")
    loaded = {m: sys.modules.pop(m) for m in list(sys.modules) if m.startswith("regionform_kernels_")}  # by an FMU
    try:
        module = kernels.use_stable_copy("regionform.engine", root=tmp_path)
        target = kernels.stable_source_path(tmp_path)
        assert Path(module.__file__) == target and target.read_bytes() == Path(kernels.__file__).read_bytes()
        assert module.__name__.startswith("regionform_kernels_")
        assert sys.modules["regionform.engine.kernels"] is module and regionform.engine.kernels is module
        stamp = target.stat().st_mtime_ns
        assert kernels.use_stable_copy("regionform.engine", root=tmp_path) is module  # reused, not rewritten
        assert target.stat().st_mtime_ns == stamp
    finally:
        sys.modules["regionform.engine.kernels"] = before
        regionform.engine.kernels = before
        for name in [m for m in sys.modules if m.startswith("regionform_kernels_")]:
            del sys.modules[name]
        sys.modules.update(loaded)


def test_stable_copy_falls_back_when_cache_is_unwritable(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    loaded = {m: sys.modules.pop(m) for m in list(sys.modules) if m.startswith("regionform_kernels_")}  # by an FMU
    try:
        assert kernels.use_stable_copy("regionform.engine", root=blocker / "sub") is kernels
    finally:
        sys.modules.update(loaded)


_CACHE_PROBE = """
import sys
sys.path.insert(0, {repo!r})
import regionform
from regionform.engine import kernels
module = kernels.use_stable_copy("regionform.engine")
from regionform.engine.core import Engine
e = Engine(regionform.load_scenario("ring", overrides={{"robots.count": 9}}))
e.advance(0.0, 0.01); e.measure()
stats = module._advance.stats
print(module.__file__, sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


@needs_numba
def test_fmu_kernel_cache_hits_in_a_fresh_process(tmp_path):
    """What an FMU start does: load the stable copy, run; the second process must hit the cache.

    Uses the real cache folder (REGIONFORM_CACHE_DIR or ~/.cache/regionform): the first run
    after a change of kernels.py compiles once (~10 s), later ones load.
    """
    env = {k: v for k, v in os.environ.items() if k != kernels.KERNEL_ENV}
    lines = []
    for _ in range(2):
        done = subprocess.run([sys.executable, "-c", _CACHE_PROBE.format(repo=str(REPO))], capture_output=True,
                              text=True, env=env, cwd=tmp_path, timeout=300)
        assert done.returncode == 0, done.stderr
        lines.append(done.stdout.split())
    path, hits, misses = lines[1]
    assert Path(path) == kernels.stable_source_path()
    assert int(hits) >= 1 and int(misses) == 0
