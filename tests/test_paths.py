"""Tests of regionform.motion.paths: closed-form derivatives, sampling, the paper's path, waypoints, errors."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from regionform.errors import ParameterError
from regionform.motion.paths import Path
from regionform.motion.path_registry import PATHS, make_path

coordinate = st.floats(-10.0, 10.0, allow_nan=False)
point = st.tuples(coordinate, coordinate).map(list)


@st.composite
def waypoint_params(draw):
    count = draw(st.integers(2, 6))
    points = draw(st.lists(point, min_size=count, max_size=count))
    if draw(st.booleans()):
        start = draw(st.floats(-5.0, 5.0))
        steps = draw(st.lists(st.floats(0.2, 5.0), min_size=count - 1, max_size=count - 1))
        return {"points": points, "times": list(start + np.concatenate(([0.0], np.cumsum(steps))))}
    chords = np.linalg.norm(np.diff(np.array(points), axis=0), axis=1)
    assume(np.all(chords > 0.1))
    return {"points": points, "speed": draw(st.floats(0.2, 5.0))}


path_specs = st.one_of(
    st.builds(lambda s: ("paper", {"start": s}), point),
    st.just(("paper", {})),
    st.builds(lambda p: ("static", {"position": p}), point),
    st.builds(lambda s, v: ("line", {"start": s, "velocity": v}), point, point),
    st.builds(
        lambda c, r, T, ph, cw: ("circle", {"center": c, "radius": r, "period": T, "phase": ph, "clockwise": cw}),
        point, st.floats(0.1, 10.0), st.floats(1.0, 100.0), st.floats(-360.0, 360.0), st.booleans(),
    ),
    st.builds(lambda c, r, T: ("circle", {"center": c, "radius": r, "period": T}),
              point, st.floats(0.1, 10.0), st.floats(1.0, 100.0)),
    waypoint_params().map(lambda p: ("waypoints", p)),
)


def _knots(path: Path) -> np.ndarray:
    return np.array(path.knot_times) if path.kind == "waypoints" else np.array([])


# ----------------------------------------------------------------------------- derivatives


@settings(max_examples=150, deadline=None)
@given(spec=path_specs, t=st.floats(-20.0, 40.0))
def test_velocity_and_acceleration_match_finite_differences_of_position(spec, t):
    kind, params = spec
    path = make_path(kind, **params)
    h1, h2 = 1e-5, 1e-3
    # central differences are only valid where the position is smooth: not across a knot
    # of the spline, where the third derivative jumps, nor at the held ends
    assume(np.all(np.abs(_knots(path) - t) > 3 * h2))
    position, velocity, acceleration = path(t)
    p_plus, p_minus = path(t + h1)[0], path(t - h1)[0]
    fd_velocity = (p_plus - p_minus) / (2 * h1)
    fd_acceleration = (path(t + h2)[0] - 2 * position + path(t - h2)[0]) / h2**2
    v_scale = 1.0 + np.abs(velocity).max()
    a_scale = 1.0 + np.abs(acceleration).max()
    np.testing.assert_allclose(fd_velocity, velocity, rtol=0, atol=1e-5 * v_scale)
    np.testing.assert_allclose(fd_acceleration, acceleration, rtol=0, atol=1e-4 * a_scale)


@settings(max_examples=100, deadline=None)
@given(spec=path_specs, times=st.lists(st.floats(-20.0, 40.0), min_size=1, max_size=20))
def test_sample_equals_repeated_call(spec, times):
    kind, params = spec
    path = make_path(kind, **params)
    # knots and ends exactly, where the branches of both evaluations switch
    t = np.concatenate((times, _knots(path)))
    position, velocity, acceleration = path.sample(t)
    assert position.shape == velocity.shape == acceleration.shape == (t.size, 2)
    for k, tk in enumerate(t):
        p, v, a = path(tk)
        assert p.shape == v.shape == a.shape == (2,)
        np.testing.assert_allclose(position[k], p, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(velocity[k], v, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(acceleration[k], a, rtol=1e-12, atol=1e-10)


def test_sample_keeps_the_shape_of_the_times():
    path = make_path("paper")
    p, v, a = path.sample(np.zeros((3, 4)))
    assert p.shape == v.shape == a.shape == (3, 4, 2)
    p, v, a = path.sample(1.0)
    assert p.shape == (2,)
    p, _, _ = path.sample(np.array([]))
    assert p.shape == (0, 2)


# ----------------------------------------------------------------------------- the paper's path


@pytest.mark.parametrize("t", [0.0, 0.3, 1.0, math.pi, 7.0, 15.0, -2.5])
def test_paper_path_is_t_over_2_and_2_sin_t_over_2(t):
    p, v, a = make_path("paper")(t)
    np.testing.assert_allclose(p, [t / 2, 2 * math.sin(t / 2)], rtol=0, atol=1e-15)
    np.testing.assert_allclose(v, [0.5, math.cos(t / 2)], rtol=0, atol=1e-15)
    np.testing.assert_allclose(a, [0.0, -0.5 * math.sin(t / 2)], rtol=0, atol=1e-15)
    shifted, v2, a2 = make_path("paper", start=[1.5, -2.0])(t)
    np.testing.assert_allclose(shifted, [1.5 + t / 2, -2.0 + 2 * math.sin(t / 2)], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(a2, a)


def test_paper_path_defaults():
    path = make_path("paper")
    assert path.kind == "paper" and path.dim == 2
    assert path.params == {"start": [0.0, 0.0]}
    np.testing.assert_array_equal(path(0.0)[0], [0.0, 0.0])


# ----------------------------------------------------------------------------- static, line, circle


def test_static_and_line():
    p, v, a = make_path("static", position=[2, -1])(123.0)
    np.testing.assert_array_equal(p, [2.0, -1.0])
    np.testing.assert_array_equal(v, [0.0, 0.0])
    np.testing.assert_array_equal(a, [0.0, 0.0])
    np.testing.assert_array_equal(make_path("static")(5.0)[0], [0.0, 0.0])
    p, v, a = make_path("line", start=[1, 2], velocity=[0.5, -3])(4.0)
    np.testing.assert_allclose(p, [3.0, -10.0])
    np.testing.assert_array_equal(v, [0.5, -3.0])
    np.testing.assert_array_equal(a, [0.0, 0.0])


@settings(max_examples=100, deadline=None)
@given(center=point, radius=st.floats(0.1, 10.0), period=st.floats(0.5, 100.0),
       phase=st.floats(-720.0, 720.0), clockwise=st.booleans(), t=st.floats(-50.0, 50.0))
def test_circle_geometry(center, radius, period, phase, clockwise, t):
    path = make_path("circle", center=center, radius=radius, period=period, phase=phase, clockwise=clockwise)
    p, v, a = path(t)
    offset = p - np.array(center)
    assert math.isclose(np.linalg.norm(offset), radius, rel_tol=1e-12)
    assert math.isclose(np.linalg.norm(v), 2 * math.pi * radius / period, rel_tol=1e-12)
    # counter-clockwise means a positive z component of offset x velocity
    turning = offset[0] * v[1] - offset[1] * v[0]
    assert (turning < 0) == clockwise
    # centripetal: a = -omega^2 (x - c)
    np.testing.assert_allclose(a, -(2 * math.pi / period) ** 2 * offset, rtol=1e-10, atol=1e-12)
    start = path(0.0)[0]
    expected = np.array(center) + radius * np.array([math.cos(math.radians(phase)), math.sin(math.radians(phase))])
    np.testing.assert_allclose(start, expected, rtol=1e-12, atol=1e-12)
    # one period later the path is back where it was
    np.testing.assert_allclose(path(t + period)[0], p, rtol=0, atol=1e-9 * (1 + abs(t) / period) * radius)


# ----------------------------------------------------------------------------- waypoints


@settings(max_examples=100, deadline=None)
@given(params=waypoint_params())
def test_waypoints_pass_through_the_points_at_their_times(params):
    path = make_path("waypoints", **params)
    points = np.array(params["points"], dtype=float)
    if "times" in params:
        times = np.array(params["times"])
    else:  # times from chord length / speed, computed here independently
        chords = np.sqrt(((points[1:] - points[:-1]) ** 2).sum(axis=1))
        times = np.concatenate(([0.0], np.cumsum(chords / params["speed"])))
    np.testing.assert_allclose(path.knot_times, times, rtol=1e-12, atol=1e-12)
    for tk, pk in zip(times, points):
        np.testing.assert_allclose(path(tk)[0], pk, rtol=0, atol=1e-10)
    # held before the first and after the last time, at rest
    for t, pk in ((times[0] - 1.0, points[0]), (times[-1] + 1.0, points[-1]), (times[-1] + 1e6, points[-1])):
        p, v, a = path(t)
        np.testing.assert_array_equal(p, pk)
        np.testing.assert_array_equal(v, [0.0, 0.0])
        np.testing.assert_array_equal(a, [0.0, 0.0])
    # clamped: the velocity tends to zero at both ends
    span = times[-1] - times[0]
    for t in (times[0] + 1e-9 * span, times[-1] - 1e-9 * span):
        assert np.abs(path(t)[1]).max() < 1e-5 * (1 + np.abs(path.sample(np.linspace(*times[[0, -1]], 50))[1]).max())


@settings(max_examples=100, deadline=None)
@given(params=waypoint_params())
def test_waypoint_velocity_and_acceleration_are_continuous_across_knots(params):
    path = make_path("waypoints", **params)
    knots = np.array(path.knot_times)
    _, v_all, a_all = path.sample(np.linspace(knots[0], knots[-1], 400))
    v_scale = 1.0 + np.abs(v_all).max()
    a_scale = 1.0 + np.abs(a_all).max()
    eps = 1e-7
    for tk in knots[1:-1]:
        p_left, v_left, a_left = path(tk - eps)
        p_right, v_right, a_right = path(tk + eps)
        # each side is evaluated from a different cubic; they must meet
        np.testing.assert_allclose(p_left, p_right, rtol=0, atol=1e-5 * v_scale)
        np.testing.assert_allclose(v_left, v_right, rtol=0, atol=1e-4 * a_scale)
        np.testing.assert_allclose(a_left, a_right, rtol=0, atol=1e-3 * a_scale)


def test_waypoints_concrete():
    path = make_path("waypoints", points=[[0, 0], [3, 4], [3, 0]], speed=2.5)
    assert path.knot_times == (0.0, 2.0, 3.6)
    np.testing.assert_allclose(path(2.0)[0], [3.0, 4.0], atol=1e-12)
    assert path.params == {"points": [[0.0, 0.0], [3.0, 4.0], [3.0, 0.0]], "speed": 2.5}
    # two points: the clamped cubic is the smoothstep 3 s^2 - 2 s^3 along the chord
    two = make_path("waypoints", points=[[1, 1], [3, 5]], times=[1, 3])
    for t in np.linspace(1, 3, 9):
        s = (t - 1) / 2
        np.testing.assert_allclose(two(t)[0], [1, 1] + (3 * s**2 - 2 * s**3) * np.array([2.0, 4.0]), atol=1e-12)


# ----------------------------------------------------------------------------- immutability, pickling


def test_path_is_immutable_and_returns_fresh_arrays():
    path = make_path("circle", center=[0, 0], radius=1, period=2)
    with pytest.raises(AttributeError):
        path.kind = "line"
    with pytest.raises(AttributeError):
        path._radius = 5.0
    params = path.params
    params["radius"] = 99.0
    params["center"][0] = 99.0
    assert path.params["radius"] == 1.0 and path.params["center"] == [0.0, 0.0]
    p, v, a = path(0.25)
    p[:] = 1e9
    assert np.abs(path(0.25)[0]).max() <= 1.0 + 1e-12


@pytest.mark.parametrize("kind, params", [
    ("paper", {"start": [1, 2]}),
    ("static", {}),
    ("line", {"start": [1, 2], "velocity": [3, 4]}),
    ("circle", {"center": [1, 2], "radius": 3, "period": 4, "phase": 30, "clockwise": True}),
    ("waypoints", {"points": [[0, 0], [1, 1], [2, 0]], "times": [0, 1, 3]}),
    ("waypoints", {"points": [[0, 0], [1, 1], [2, 0]], "speed": 0.5}),
])
def test_pickle_and_equality(kind, params):
    path = make_path(kind, **params)
    copy = pickle.loads(pickle.dumps(path))
    assert copy == path and hash(copy) == hash(path) and copy is not path
    assert make_path(kind, **path.params) == path
    t = np.linspace(-1, 5, 13)
    for a, b in zip(path.sample(t), copy.sample(t)):
        np.testing.assert_array_equal(a, b)
    assert "make_path(" in repr(path)


def test_paths_constant():
    assert PATHS == ("paper", "static", "line", "circle", "waypoints")


# ----------------------------------------------------------------------------- errors


nan, inf = float("nan"), float("inf")
BAD = [
    ("spiral", {}, "kind"),
    (3, {}, "kind"),
    ("paper", {"strat": [0, 0]}, "strat"),
    ("paper", {"start": [0]}, "start"),
    ("paper", {"start": [0, 0, 0]}, "start"),
    ("paper", {"start": "ab"}, "start"),
    ("paper", {"start": 1.0}, "start"),
    ("paper", {"start": None}, "start"),
    ("paper", {"start": [nan, 0]}, "start"),
    ("paper", {"start": [True, False]}, "start"),
    ("paper", {"start": [[0, 0]]}, "start"),
    ("paper", {"start": ["a", "b"]}, "start"),
    ("static", {"position": [1, 2, 3]}, "position"),
    ("static", {"position": [inf, 2]}, "position"),
    ("static", {"velocity": [1, 1]}, "velocity"),
    ("line", {}, "start"),
    ("line", {"start": [0, 0]}, "velocity"),
    ("line", {"start": [0, 0], "velocity": [inf, 0]}, "velocity"),
    ("line", {"start": [0, 0], "velocity": [1, 0], "speed": 2}, "speed"),
    ("circle", {"radius": 1, "period": 1}, "center"),
    ("circle", {"center": [0, 0], "period": 1}, "radius"),
    ("circle", {"center": [0, 0], "radius": 1}, "period"),
    ("circle", {"center": [0, 0], "radius": 0, "period": 1}, "radius"),
    ("circle", {"center": [0, 0], "radius": -1, "period": 1}, "radius"),
    ("circle", {"center": [0, 0], "radius": nan, "period": 1}, "radius"),
    ("circle", {"center": [0, 0], "radius": "1", "period": 1}, "radius"),
    ("circle", {"center": [0, 0], "radius": True, "period": 1}, "radius"),
    ("circle", {"center": [0, 0], "radius": [1], "period": 1}, "radius"),
    ("circle", {"center": [0, 0], "radius": 1, "period": 0}, "period"),
    ("circle", {"center": [0, 0], "radius": 1, "period": -2}, "period"),
    ("circle", {"center": [0, 0], "radius": 1, "period": inf}, "period"),
    ("circle", {"center": [0, 0], "radius": 1, "period": 1, "phase": "x"}, "phase"),
    ("circle", {"center": [0, 0], "radius": 1, "period": 1, "phase": inf}, "phase"),
    ("circle", {"center": [0, 0], "radius": 1, "period": 1, "clockwise": "yes"}, "clockwise"),
    ("circle", {"center": [0, 0], "radius": 1, "period": 1, "clockwise": 1}, "clockwise"),
    ("circle", {"center": [0, 0], "radious": 1, "period": 1}, "radious"),
    ("circle", {"center": [0], "radius": 1, "period": 1}, "center"),
    ("waypoints", {"times": [0, 1]}, "points"),
    ("waypoints", {"points": [[0, 0]], "times": [0]}, "points"),
    ("waypoints", {"points": [], "times": []}, "points"),
    ("waypoints", {"points": [[0, 0, 0], [1, 1, 1]], "times": [0, 1]}, "points"),
    ("waypoints", {"points": [[0, 0], [1]], "times": [0, 1]}, "points"),
    ("waypoints", {"points": [[0, 0], [nan, 1]], "times": [0, 1]}, "points"),
    ("waypoints", {"points": [0, 1], "times": [0, 1]}, "points"),
    ("waypoints", {"points": "abc", "speed": 1}, "points"),
    ("waypoints", {"points": [[0, 0], [1, 1]]}, "times"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "times": [0, 1], "speed": 1}, "speed"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "times": [0, 1, 2]}, "times"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "times": [0, 0]}, "times"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "times": [1, 0]}, "times"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "times": [0, nan]}, "times"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "times": 1.0}, "times"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "speed": 0}, "speed"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "speed": -1}, "speed"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "speed": inf}, "speed"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "speed": "fast"}, "speed"),
    ("waypoints", {"points": [[0, 0], [1, 1], [1, 1]], "speed": 1}, "points"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "time": [0, 1]}, "time"),
]


@pytest.mark.parametrize("kind, params, key", BAD)
def test_bad_parameters_raise_parameter_error_naming_the_key(kind, params, key):
    with pytest.raises(ParameterError) as caught:
        make_path(kind, **params)
    assert caught.value.key == key
    assert isinstance(caught.value, ValueError)


@pytest.mark.parametrize("kind, params, suggestion", [
    ("paper", {"strat": [0, 0]}, "start"),
    ("circle", {"center": [0, 0], "radious": 1, "period": 1}, "radius"),
    ("waypoints", {"points": [[0, 0], [1, 1]], "time": [0, 1]}, "times"),
    ("circel", {}, "circle"),
])
def test_unknown_keys_suggest_the_close_one(kind, params, suggestion):
    with pytest.raises(ParameterError, match=f"did you mean '{suggestion}'"):
        make_path(kind, **params)


def test_waypoints_with_repeated_points_are_fine_with_times():
    # a pause: the same point at two times is a valid path (only `speed` cannot time it)
    path = make_path("waypoints", points=[[0, 0], [1, 1], [1, 1], [2, 0]], times=[0, 1, 2, 3])
    np.testing.assert_allclose(path(1.5)[0][0], 1.0, atol=0.2)
    np.testing.assert_allclose(path(2.0)[0], [1.0, 1.0], atol=1e-12)


@pytest.mark.parametrize("far", [2e9, -5.6e307])
def test_waypoints_beyond_any_arena_are_refused_by_name(far):
    """A spline through points near the float range overflows (scipy's error, not ours): refused
    up front, with the bound robot starts have too."""
    with pytest.raises(ParameterError, match=r"points: must lie within 1e\+09 m of the origin"):
        make_path("waypoints", points=[[far, 0.0], [0.0, 1.0]], times=[0.0, 5.0])
    make_path("waypoints", points=[[1e9, 0.0], [0.0, 1.0]], times=[0.0, 5.0])  # the bound itself is fine
