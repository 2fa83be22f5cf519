"""The compiled path of turning / scaling regions and 3-D point masses (regionform.engine.frame_kernels)
against the numpy engine: the same scenario run twice, REGIONFORM_KERNEL=numpy and =numba.

Positions must agree to 1e-12 (bit for bit where no sum's order is left to BLAS: the
breathing ring), the metrics to 1e-12 relative.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

import regionform
from regionform.engine import frame_kernels, kernels, measure_kernels
from regionform.engine.core import Engine
from regionform.engine.frame_stepper import FrameCompiledStepper
from regionform.scenario.core import load_scenario
from kernel_parity import divergence_messages, host_turns_the_region
from kernel_parity import numpy_and_numba_engines as _engines

TOLERANCE = 1e-12

needs_numba = pytest.mark.skipif(not frame_kernels.AVAILABLE, reason="numba is not installed")


def _pair(scenario, monkeypatch):
    runs = {}
    for kernel in ("numpy", "numba"):
        monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
        runs[kernel] = regionform.simulate(scenario, "engine")
    return runs["numpy"], runs["numba"]


def _assert_close(slow, fast, exact=False):
    assert slow.status == fast.status == "complete"
    np.testing.assert_array_equal(slow.time, fast.time)
    if exact:
        np.testing.assert_array_equal(fast.positions, slow.positions)
        np.testing.assert_array_equal(fast.velocities, slow.velocities)
    np.testing.assert_allclose(fast.positions, slow.positions, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(fast.velocities, slow.velocities, rtol=0, atol=10 * TOLERANCE)
    for name in ("V", "max_violation", "min_spacing"):
        x, y = np.asarray(slow.metrics[name], float), np.asarray(fast.metrics[name], float)
        np.testing.assert_allclose(y, x, rtol=TOLERANCE, atol=TOLERANCE, err_msg=name)
    for name in ("n_inside", "n_active"):
        np.testing.assert_array_equal(fast.metrics[name], slow.metrics[name], err_msg=name)


CASES = {
    # shipped scenarios, shortened
    "rotating_ellipse": ("rotating_ellipse", {"simulation.stop_time": 0.4}, False),
    "breathing_ring": ("breathing_ring", {"simulation.stop_time": 0.4}, True),
    "sphere_shell_3d": ("sphere_shell_3d", {"simulation.stop_time": 0.4}, False),
    # turning and scaling at once, with a sinusoid and per-robot masses, no adaptation
    "turning_and_scaling": ("rotating_ellipse", {
        "simulation.stop_time": 0.4, "controller.adapt": False, "robots.mass": list(np.linspace(0.5, 2.0, 30)),
        "region.scale": {"kind": "sinusoid", "mean": 1.0, "amplitude": 0.3, "period": 1.0, "phase": 0.0},
        "region.rotation": {"kind": "sinusoid", "mean": 10.0, "amplitude": 90.0, "period": 1.5, "phase": 0.0}}, False),
    # an ellipsoid tilted on every axis (full 3x3 Hessians) on the helix
    "tilted_ellipsoid": ("sphere_shell_3d", {"simulation.stop_time": 0.3, "region": {
        "shape": "ellipsoid", "a": 2.0, "b": 1.4, "c": 1.0, "yaw": 30.0, "pitch": 20.0, "roll": 10.0}}, False),
}

_GROUP = {"count": 12, "initial": {"kind": "grid", "spacing": 0.35}}
GROUP_CASES = {
    "two_groups_crossing": ("two_groups_crossing", {"simulation.stop_time": 0.4}),
    # a ring (2 objectives) and a triangle (3) with their own gains, adaptation off for one run
    "unlike_groups": ("two_groups_crossing", {"simulation.stop_time": 0.4, "controller.adapt": False, "groups": [
        dict(_GROUP, name="a", region={"shape": "ring", "r1": 0.3, "r2": 1.2},
             path={"kind": "line", "start": [-1.0, 0.0], "velocity": [0.5, 0.0]},
             controller={"Ks": 6.0, "alpha": 2.0, "r": 0.35, "kij": 40.0}),
        dict(_GROUP, name="b", region={"shape": "triangle", "vertices": [[-1.5, -1.0], [1.5, -1.0], [0.0, 1.6]]},
             path={"kind": "line", "start": [1.0, 0.0], "velocity": [-0.5, 0.0]},
             controller={"kl": [1.0, 2.0, 3.0], "r": 0.28})]}),
}


@needs_numba
@pytest.mark.parametrize("case", sorted(GROUP_CASES))
def test_compiled_groups_equal_the_numpy_path(case, monkeypatch):
    """Groups: each robot's own region, x_o and gains, per-pair r_ij and k_ij: bit for bit."""
    from regionform.engine.frame_stepper import GroupsCompiledStepper

    name, overrides = GROUP_CASES[case]
    scenario = load_scenario(name, overrides=overrides)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    assert isinstance(Engine(scenario).stepper, GroupsCompiledStepper)
    slow, fast = _pair(scenario, monkeypatch)
    _assert_close(slow, fast, exact=True)
    slow_engine, fast_engine = _engines(scenario, monkeypatch)
    for engine in (slow_engine, fast_engine):
        for k in range(10):
            engine.advance(0.01 * k, 0.01)
    assert fast_engine.measure() == slow_engine.measure()  # inter_group_rate included
    assert np.max(np.abs(fast.positions[-1] - fast.positions[0])) > 1e-3


@needs_numba
@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_frame_path_equals_numpy_path(case, monkeypatch):
    name, overrides, exact = CASES[case]
    scenario = load_scenario(name, overrides=overrides)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    assert isinstance(Engine(scenario).stepper, FrameCompiledStepper)
    slow, fast = _pair(scenario, monkeypatch)
    _assert_close(slow, fast, exact)
    assert np.max(np.abs(fast.positions[-1] - fast.positions[0])) > 1e-3  # the robots moved




@needs_numba
def test_host_turned_region_agrees(monkeypatch):
    """A host turns and shrinks the region from t = 0.02 s on (the FMU's reference.angle ... inputs)."""
    slow, fast = _engines(load_scenario("rotating_ellipse"), monkeypatch)
    host_turns_the_region((slow, fast), 5)
    np.testing.assert_allclose(fast.q, slow.q, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(fast.v, slow.v, rtol=0, atol=10 * TOLERANCE)
    ms, mf = slow.measure(), fast.measure()
    for key in ms:
        assert mf[key] == pytest.approx(ms[key], rel=TOLERANCE, abs=TOLERANCE), key


@needs_numba
def test_divergence_in_space_is_reported_alike(monkeypatch):
    """A 3-D start far from the shell blows up: same message, robot and last good state."""
    scenario = load_scenario("sphere_shell_3d", overrides={
        "robots.count": 27, "simulation.max_speed": 40.0,
        "robots.initial": {"kind": "grid", "spacing": 0.35, "center": [7.0, 0.0, 0.0]}})
    slow, fast = _engines(scenario, monkeypatch)
    errors = divergence_messages((slow, fast), 200)
    assert errors[0] == errors[1]
    np.testing.assert_allclose(fast.q, slow.q, rtol=0, atol=1e-9)
    assert np.all(np.isfinite(fast.q))


def test_frame_rows_are_the_motion_frames():
    """The kernel's frame values are motion.RegionMotion.frame's, float for float."""
    from regionform.engine.steppers import frame_rows
    from regionform.motion.region_motion import make_motion

    motion = make_motion(rotation={"kind": "sinusoid", "amplitude": 40.0, "period": 3.0},
                         scale={"kind": "exponential", "rate": -0.2})
    times = np.array([[0.0, 0.4, 1.7]])
    rows = frame_rows(motion, times)
    assert rows.shape == (1, 3, frame_kernels.FRAME_WIDTH)
    for t, row in zip(times[0], rows[0]):
        frame = motion.frame(t)
        expected = np.concatenate([frame.rotation.ravel(), [frame.scale], frame.spin.ravel(),
                                   frame.spin_rate.ravel(), [frame.growth, frame.growth_rate]])
        np.testing.assert_array_equal(row, expected)
    assert kernels.STATUS_REBUILD == frame_kernels.STATUS_REBUILD
    assert kernels.STATUS_TOO_FAST == frame_kernels.STATUS_TOO_FAST


_LAWS = {
    "rate": {"rotation": {"kind": "rate", "rate": 20.0, "start": 5.0}},
    "sinusoids": {"rotation": {"kind": "sinusoid", "amplitude": 40.0, "period": 3.0, "phase": 3.0, "mean": 7.0},
                  "scale": {"kind": "sinusoid", "mean": 1.0, "amplitude": 0.2, "period": 6.0, "phase": 10.0}},
    "exponential": {"scale": {"kind": "exponential", "rate": 0.3}},
    "waypoints": {"rotation": {"kind": "waypoints", "times": [0.0, 5.0, 20.0], "values": [0.0, 30.0, -10.0]}},
}


@pytest.mark.parametrize("law", sorted(_LAWS) + ["host"])
def test_frame_rows_of_every_law_are_the_motion_frames_bit_for_bit(law):
    """Closed-form laws go through the compiled frame table, splines row by row: both give
    motion.RegionMotion.frame's floats, the sign of every zero included."""
    from regionform.engine.steppers import frame_rows
    from regionform.motion.region_motion import ExtrapolatedMotion, make_motion

    motion = (ExtrapolatedMotion(0.3, 0.3, 1.5, -0.5, 1.1, -0.2, 0.1) if law == "host"
              else make_motion(**_LAWS[law]))
    assert (motion.law_codes is None) == (law == "waypoints")
    times = np.random.default_rng(7).uniform(0.0, 20.0, (40, 3))
    rows = frame_rows(motion, times)
    for t, row in zip(times.ravel(), rows.reshape(-1, frame_kernels.FRAME_WIDTH)):
        frame = motion.frame(t)
        expected = np.concatenate([frame.rotation.ravel(), [frame.scale], frame.spin.ravel(),
                                   frame.spin_rate.ravel(), [frame.growth, frame.growth_rate]])
        np.testing.assert_array_equal(row.view(np.int64), expected.view(np.int64))


_DISTANCE_REGIONS = {
    "ring": {"shape": "ring", "r1": 0.8, "r2": 1.7, "center": [0.3, -0.2]},
    "circle": {"shape": "circle", "radius": 1.0},
    "ellipse": {"shape": "ellipse", "a": 2.0, "b": 1.2, "angle": 30.0, "center": [0.4, 0.1]},
    "crescent": {"shape": "crescent", "r1": 1.5, "r2": 1.1, "offset": [0.7, 0.3]},
    "shell": {"shape": "spherical_shell", "r1": 0.8, "r2": 1.6},
}


@needs_numba
@pytest.mark.parametrize("moving", [False, True])
@pytest.mark.parametrize("shape", sorted(_DISTANCE_REGIONS))
def test_compiled_max_violation_is_region_distance(shape, moving):
    """measure_kernels' exact distance (the compiled measure()) against Region.distance on points
    in, on and around the region, static and turned / scaled: equal to round-off (libm's pow and
    hypot where numpy may use its own), 0 exactly where the region contains the point."""
    from regionform.engine.steppers import frame_rows
    from regionform.engine.steppers import compiled_distance
    from regionform.motion.region_motion import make_motion
    from regionform.geometry.shape_registry import make_region

    dim = 3 if shape == "shell" else 2
    region = make_region(**_DISTANCE_REGIONS[shape])
    kind, geometry = compiled_distance(region, dim)
    xo = np.array([0.5, -0.3, 0.2][:dim])
    frame, placement = np.empty(0), ()
    if moving and dim == 2:
        motion = make_motion(rotation={"kind": "rate", "rate": 37.0}, scale={"kind": "exponential", "rate": -0.4})
        frame, placement = frame_rows(motion, 0.8), (motion.frame(0.8).rotation, motion.frame(0.8).scale)
    rng = np.random.default_rng(3)
    points = xo + rng.uniform(-2.5, 2.5, (400, dim))
    f = region.evaluate(points, xo, *placement)[0]
    expected = region.distance(points, xo, *placement)
    assert 0 < np.count_nonzero(expected) < len(points)
    frame_row = frame if len(frame) else frame_kernels.frame_row(None)
    kinds, geometries, one = np.array([kind]), geometry[None, :], np.zeros(1, np.intp)
    for k in range(len(points)):
        q = np.ascontiguousarray(points[k:k + 1])
        got = measure_kernels.max_violation(q, xo[None, :], one, frame_row, len(frame) > 0,
                                            np.ascontiguousarray(f[k:k + 1]), np.ones(1, np.bool_), kinds, geometries)
        assert (got == 0.0) == (expected[k] == 0.0)
        assert got == pytest.approx(expected[k], rel=1e-12, abs=1e-15)
    everyone = np.ones(len(points), np.bool_)
    all_points = measure_kernels.max_violation(np.ascontiguousarray(points), xo[None, :],
                                               np.zeros(len(points), np.intp), frame_row, len(frame) > 0, f, everyone,
                                               kinds, geometries)
    assert all_points == pytest.approx(expected.max(), rel=1e-12)
    # two groups of the same region, each with its own x_o: the largest of each group's distances
    other = xo + 0.7
    f_other = region.evaluate(points, other, *placement)[0]
    halves = np.arange(len(points)) % 2
    both = measure_kernels.max_violation(np.ascontiguousarray(points), np.stack([xo, other]), halves.astype(np.intp),
                                         frame_row, len(frame) > 0, np.where(halves[:, None] == 1, f_other, f),
                                         everyone, np.array([kind, kind]), np.stack([geometry, geometry]))
    split = max(expected[halves == 0].max(), region.distance(points[halves == 1], other, *placement).max())
    assert both == pytest.approx(split, rel=1e-12)


def test_shapes_without_a_compiled_distance_say_so():
    from regionform.engine.steppers import compiled_distance
    from regionform.geometry.shape_registry import make_region

    assert compiled_distance(make_region("square", side=2.0), 2) is None
    assert compiled_distance(make_region("triangle", vertices=[[0, 0], [2, 0], [0, 2]]), 2) is None


_CACHE_PROBE = """
import sys
sys.path.insert(0, {repo!r})
import regionform
from regionform.engine import kernels
kernels.use_stable_copy("regionform.engine")
module = sys.modules["regionform.engine.frame_kernels"]
from regionform.engine.core import Engine
e = Engine(regionform.load_scenario("breathing_ring", overrides={{"robots.count": 9}}))
e.advance(0.0, 0.01); e.measure()
stats = module._advance.stats
print(type(e.stepper).__name__, module.__file__, sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


@needs_numba
def test_fmu_start_loads_the_frame_kernel_from_its_stable_copy(tmp_path):
    """What an FMU start does (the slave calls kernels.use_stable_copy): the companion file is
    loaded from its stable copy too, and a second fresh process hits numba's cache."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k != kernels.KERNEL_ENV}
    env[kernels.CACHE_ENV] = str(tmp_path / "cache")
    lines = []
    for _ in range(2):
        done = subprocess.run([sys.executable, "-c", _CACHE_PROBE.format(repo=str(Path(__file__).parent.parent))],
                              capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
        assert done.returncode == 0, done.stderr
        lines.append(done.stdout.split())
    stepper, path, hits, misses = lines[1]
    assert stepper == "FrameCompiledStepper"
    assert Path(path) == kernels.stable_source_path(tmp_path / "cache", Path(frame_kernels.__file__))
    assert Path(path).read_bytes() == Path(frame_kernels.__file__).read_bytes()
    assert int(hits) >= 1 and int(misses) == 0


def test_kept_views_follow_the_arrays_and_keep_only_contiguous_floats():
    from regionform.engine.frame_stepper import kept_views

    kept, made = [], []
    make = lambda a: made.append(a) or a.reshape(1, -1)  # noqa: E731
    buffer = np.zeros(3)
    first = kept_views(kept, (buffer,), make)
    buffer[:] = 1.0, 2.0, 3.0  # written in place, as the stage table does
    again = kept_views(kept, (buffer,), make)
    assert again is first and len(made) == 1
    np.testing.assert_array_equal(again, [[1.0, 2.0, 3.0]])
    strided = np.zeros(6)[::2]  # np.ascontiguousarray would copy it: never kept
    kept_views(kept, (strided,), make)
    kept_views(kept, (strided,), make)
    assert len(made) == 3


@needs_numba
def test_metrics_on_kept_table_buffers_equal_metrics_on_fresh_copies():
    from regionform.control.swarm import VIOLATION_SCREEN

    engine = Engine(regionform.load_scenario("rotating_ellipse", overrides={"robots.count": 9}))
    stepper, kernel = engine.stepper, engine.stepper._kernel
    assert isinstance(stepper, FrameCompiledStepper)
    fresh_kernel = copy.copy(kernel)  # the same buffers, its own kept views
    fresh_kernel._instant = []
    for k in range(4):  # the table's buffers are rewritten at every time: the kept views must follow them
        engine.advance(0.05 * k, 0.05)
        state = [np.ascontiguousarray(a, dtype=float) for a in engine.active_state()]
        pairs = engine.pairs
        inputs = stepper._instant_kernel_inputs(engine)
        kept = kernel.metrics(*state, *inputs, pairs.i, pairs.j, VIOLATION_SCREEN)
        assert len(kernel._instant) == 5 and kernel._instant[0] is inputs[0]  # the same buffers at every k
        kept = kept[:3] + (kept[3].copy(),)
        fresh = fresh_kernel.metrics(*state, *(a.copy() for a in inputs), pairs.i, pairs.j, VIOLATION_SCREEN)
        assert kept[:3] == fresh[:3]
        np.testing.assert_array_equal(kept[3], fresh[3])
