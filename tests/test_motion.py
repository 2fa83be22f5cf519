"""Rotating and scaling regions (issue 8, item 1; regionform.motion.region_motion, docs/dynamic_regions.md).

Every formula is checked against a second computation: motion derivatives and the moving
objectives against finite differences in x and t, the controller's dxi' and x_r'' against
numerical derivatives along an engine trajectory, V against the derived rate of change, and
the FMU against the in-process engine.
"""

import copy
import math

import numpy as np
import pytest
from conftest import assert_fmu_equals_engine_and_replays
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from regionform.fmi import variables as fv
from regionform.control.controller import scaling_rate
from regionform.engine.core import Engine
from regionform.errors import ParameterError, RegionformError, ScenarioError
from regionform.motion.region_motion import RegionMotion, make_motion
from regionform.geometry.shape_registry import make_region
from regionform.scenario.core import load_scenario, parse_scenario

SKEW = np.array([[0.0, -1.0], [1.0, 0.0]])


def rot(theta):
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


# ----------------------------------------------------------------------------- the laws of motion

ROTATIONS = [
    {"kind": "rate", "rate": 20.0, "start": 10.0},
    {"kind": "sinusoid", "amplitude": 30.0, "period": 3.0, "phase": 40.0, "mean": 5.0},
    {"kind": "waypoints", "times": [0.0, 1.0, 2.5, 4.0], "values": [0.0, 45.0, -30.0, 90.0]},
]
SCALES = [
    {"kind": "exponential", "rate": -0.15},
    {"kind": "sinusoid", "amplitude": 0.2, "period": 6.0, "phase": 30.0, "mean": 1.0},
    {"kind": "waypoints", "times": [0.0, 1.5, 3.0, 4.0], "values": [1.0, 1.3, 0.8, 1.0]},
]


def central(fun, t, h=1e-5):
    return (np.asarray(fun(t + h)) - np.asarray(fun(t - h))) / (2 * h)


@settings(max_examples=100, deadline=None)
@given(k=st.integers(0, 2), t=st.floats(0.05, 3.9))
def test_motion_derivatives_match_finite_differences(k, t):
    # at a spline knot the third derivative jumps, and a central difference is only O(h) there
    assume(k != 2 or min(abs(t - knot) for knot in ROTATIONS[2]["times"] + SCALES[2]["times"]) > 1e-3)
    motion = make_motion(rotation=ROTATIONS[k], scale=SCALES[k])
    for law in (motion.angle, motion.scale):
        value, rate, accel = law(t)
        np.testing.assert_allclose(rate, central(lambda u: law(u)[0], t), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(accel, central(lambda u: law(u)[1], t), rtol=1e-6, atol=1e-6)
    frame = motion.frame(t)
    np.testing.assert_allclose(frame.growth_rate, central(lambda u: motion.frame(u).growth, t), rtol=1e-6, atol=1e-7)


def test_laws_are_the_documented_closed_forms():
    m = make_motion(rotation=ROTATIONS[0], scale=SCALES[0])
    assert m.angle(2.0)[0] == pytest.approx(math.radians(10.0 + 40.0))
    assert m.scale(2.0)[0] == pytest.approx(math.exp(-0.3))
    m = make_motion(rotation=ROTATIONS[1], scale=SCALES[1])
    assert m.angle(1.0)[0] == pytest.approx(math.radians(5 + 30 * math.sin(2 * math.pi / 3 + math.radians(40))))
    assert m.scale(1.0)[0] == pytest.approx(1 + 0.2 * math.sin(2 * math.pi / 6 + math.radians(30)))
    m = make_motion(rotation=ROTATIONS[2], scale=SCALES[2])
    for t, deg in zip(ROTATIONS[2]["times"], ROTATIONS[2]["values"]):
        assert m.angle(t)[0] == pytest.approx(math.radians(deg))
    for t, s in zip(SCALES[2]["times"], SCALES[2]["values"]):
        assert m.scale(t)[0] == pytest.approx(s)
    assert m.angle(10.0)[1:] == (0.0, 0.0)  # held after the last time, like a waypoint path
    assert make_motion().frame(3.0).scale == 1.0 and np.array_equal(make_motion().frame(3.0).rotation, np.eye(2))


@pytest.mark.parametrize("rotation, scale, key", [
    ({"kind": "spin"}, None, "rotation.kind"),
    ({"kind": "rate"}, None, "rotation.rate"),
    ({"kind": "rate", "rte": 1.0}, None, "rotation.rte"),
    ({"kind": "sinusoid", "amplitude": 1.0, "period": 0.0}, None, "rotation.period"),
    ({"kind": "rate", "rate": "fast"}, None, "rotation.rate"),
    ({"kind": "waypoints", "times": [0, 1], "values": [0]}, None, "rotation.values"),
    ({"kind": "waypoints", "times": [1, 0], "values": [0, 1]}, None, "rotation.times"),
    ("fast", None, "rotation"),
    (None, {"kind": "rate", "rate": 1.0}, "scale.kind"),
    (None, {"kind": "sinusoid", "amplitude": 0.5, "period": 2.0, "mean": 0.5}, "scale.mean"),
    (None, {"kind": "waypoints", "times": [0, 1], "values": [1, 0]}, "scale.values"),
    (None, {"kind": "waypoints", "times": [0, 1, 2], "values": [0.05, 0.05, 5.0]}, "scale.values"),
    (None, {"kind": "exponential", "rate": float("nan")}, "scale.rate"),
])
def test_bad_motion_tables_name_the_key(rotation, scale, key):
    with pytest.raises(ParameterError) as info:
        make_motion(rotation=rotation, scale=scale)
    assert info.value.key == key


def test_did_you_mean_and_immutability():
    with pytest.raises(ParameterError, match="did you mean 'sinusoid'"):
        make_motion(rotation={"kind": "sinusiod"})
    with pytest.raises(ParameterError, match="did you mean 'period'"):
        make_motion(scale={"kind": "sinusoid", "amplitude": 0.1, "perod": 1.0})
    m = make_motion(rotation=ROTATIONS[2], scale=SCALES[1])
    with pytest.raises(AttributeError):
        m.scale = None
    import pickle

    again = pickle.loads(pickle.dumps(m))
    assert isinstance(again, RegionMotion) and again == m and again.angle(1.3) == m.angle(1.3)


# ----------------------------------------------------------------------------- moving objectives

REGIONS = [make_region("ellipse", a=2.0, b=0.7, angle=20.0, center=[0.3, -0.1]),
           make_region("ring", r1=0.8, r2=1.7),
           make_region("crescent", r1=1.5, r2=1.0, offset=[0.6, 0.2]),
           make_region("triangle", vertices=[[-1, -0.5], [1.2, -0.4], [0.1, 1.3]])]
MOTION = make_motion(rotation=ROTATIONS[1], scale=SCALES[1])
xs = st.lists(st.floats(-3, 3), min_size=2, max_size=2)


def moving_f(region, x, t, x_o=np.array([0.4, -0.2]), v_o=np.array([0.3, 0.1])):
    """f, grad, hess at x and time t for the region carried by MOTION along x_o + v_o t."""
    frame = MOTION.frame(t)
    return region.evaluate(np.atleast_2d(x), x_o + v_o * t, frame.rotation, frame.scale)


@settings(max_examples=100, deadline=None)
@given(k=st.integers(0, 3), x=xs, t=st.floats(0.0, 5.0))
def test_moving_gradient_and_hessian_match_finite_differences_in_x(k, x, t):
    region, x, h = REGIONS[k], np.array(x), 1e-6
    f, grad, hess = moving_f(region, x, t)
    for a in range(2):
        e = np.eye(2)[a] * h
        fp, gp, _ = moving_f(region, x + e, t)
        fm, gm, _ = moving_f(region, x - e, t)
        np.testing.assert_allclose(grad[0, :, a], (fp - fm)[0] / (2 * h), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(hess[0, :, :, a], (gp - gm)[0] / (2 * h), rtol=1e-6, atol=1e-6)
    # the frame is exactly what the definition says: f(x) = f0(R^T (x - x_o) / s)
    frame = MOTION.frame(t)
    local = (x - (np.array([0.4, -0.2]) + np.array([0.3, 0.1]) * t)) @ frame.rotation / frame.scale
    np.testing.assert_allclose(f, region.evaluate(local[None], np.zeros(2))[0], rtol=1e-12, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(k=st.integers(0, 3), x=xs, v=xs, t=st.floats(0.01, 5.0))
def test_f_dot_and_gradient_rate_along_a_trajectory_match_finite_differences_in_t(k, x, v, t):
    """f' = grad f . (x' - w) and d/dt grad f = hess f (x' - w) + (Omega - (s'/s) I) grad f."""
    region, x0, vel, h = REGIONS[k], np.array(x), np.array(v), 1e-5
    x_o, v_o = np.array([0.4, -0.2]), np.array([0.3, 0.1])
    along = lambda u: moving_f(region, x0 + vel * (u - t), u)  # noqa: E731  x(t) = x0, x'(t) = vel
    f, grad, hess = along(t)
    frame = MOTION.frame(t)
    w = frame.velocity((x0 - x_o - v_o * t)[None], v_o)
    # independent: w from its definition with omega, s, s' of the motion
    theta, omega, _ = MOTION.angle(t)
    s, s_dot, _ = MOTION.scale(t)
    rel = x0 - x_o - v_o * t
    np.testing.assert_allclose(w[0], v_o + omega * (SKEW @ rel) + s_dot / s * rel, rtol=1e-12, atol=1e-12)
    f_dot = np.einsum("mk,k->m", grad[0], vel - w[0])
    (fp, gp, _), (fm, gm, _) = along(t + h), along(t - h)
    scale_f = 1.0 + np.max(np.abs(f))
    np.testing.assert_allclose(f_dot, (fp - fm)[0] / (2 * h), rtol=1e-6, atol=1e-6 * scale_f)
    grad_dot = np.einsum("mkl,l->mk", hess[0], vel - w[0]) + grad[0] @ frame.frame_rate.T
    np.testing.assert_allclose(grad_dot, (gp - gm)[0] / (2 * h), rtol=1e-6, atol=1e-6 * scale_f)


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 3), y=st.lists(st.floats(-3, 3), min_size=2, max_size=2),
       theta=st.floats(-math.pi, math.pi), s=st.floats(0.5, 2.0))
def test_distance_contains_and_outline_transform_with_the_frame(k, y, theta, s):
    """x = x_o + s R y: contained iff y is; distance s times y's; outline points mapped the same way."""
    region, y, x_o, r = REGIONS[k], np.array([y]), np.array([1.0, -2.0]), rot(theta)
    x = x_o + s * y @ r.T
    assert region.contains(x, x_o, r, s)[0] == region.contains(y, np.zeros(2))[0]
    np.testing.assert_allclose(region.distance(x, x_o, r, s), s * region.distance(y, np.zeros(2)), rtol=1e-9, atol=1e-12)
    for moved, plain in zip(region.outline(x_o, 64, r, s), region.outline(np.zeros(2), 64)):
        np.testing.assert_allclose(moved, x_o + s * plain @ r.T, atol=1e-12)
        boundary = region.evaluate(moved, x_o, r, s)[0]
        assert np.min(np.abs(boundary), axis=1).max() < 1e-6 * (1 + np.abs(boundary).max())  # on some f_l = 0


def test_plain_frame_is_bit_identical_and_bad_frames_name_the_key():
    region, x = REGIONS[0], np.random.default_rng(1).normal(size=(7, 2))
    for got, want in zip(region.evaluate(x, [0.2, 0.1], np.eye(2), 1.0), region.evaluate(x, [0.2, 0.1])):
        assert np.array_equal(got, want)
    with pytest.raises(ParameterError) as info:
        region.evaluate(x, [0, 0], np.ones((2, 2)), 1.0)
    assert info.value.key == "rotation"
    with pytest.raises(ParameterError) as info:
        region.distance(x, [0, 0], None, -1.0)
    assert info.value.key == "scale"


# ----------------------------------------------------------------------------- scenarios and the engine

def test_scenarios_load_and_static_ones_have_no_motion():
    assert load_scenario("ring").motion is None and "rotation" not in load_scenario("ring").raw["region"]
    ellipse = load_scenario("rotating_ellipse")
    assert ellipse.motion.angle(1.0)[1] == pytest.approx(math.radians(20.0))
    breathing = load_scenario("breathing_ring")
    assert [breathing.motion.scale(t)[0] for t in (1.5, 4.5)] == pytest.approx([1.2, 0.8])
    again = parse_scenario(copy.deepcopy(breathing.raw))  # raw round-trips
    assert again.motion == breathing.motion and again.raw == breathing.raw
    with pytest.raises(ScenarioError) as info:
        load_scenario("rotating_ellipse", overrides={"region.rotation.rate": "fast"})
    assert info.value.key == "region.rotation.rate"


def test_moving_regions_run_on_the_compiled_path_when_numba_is_there(monkeypatch):
    # the numbers of both paths are compared in test_frame_kernels.py
    from regionform.engine import kernels

    monkeypatch.delenv("REGIONFORM_KERNEL", raising=False)
    expected = "numba" if kernels.AVAILABLE else "numpy"
    assert Engine(load_scenario("rotating_ellipse")).kernel_name == expected
    assert Engine(load_scenario("breathing_ring")).kernel_name == expected
    monkeypatch.setenv("REGIONFORM_KERNEL", "numpy")
    assert Engine(load_scenario("rotating_ellipse")).kernel_name == "numpy"


def test_a_motion_at_rest_gives_the_static_numbers_bit_for_bit(monkeypatch):
    monkeypatch.setenv("REGIONFORM_KERNEL", "numpy")  # the static reference on the same path
    base = {"simulation.stop_time": 0.3, "robots.count": 20}
    resting = load_scenario("rotating_ellipse", overrides={**base, "region.rotation.rate": 0.0,
                                                           "region.scale": {"kind": "exponential", "rate": 0.0}})
    doc = copy.deepcopy(resting.raw)
    del doc["region"]["rotation"], doc["region"]["scale"]
    static = parse_scenario(doc)
    assert resting.motion is not None and static.motion is None
    a, b = Engine(resting), Engine(static)
    for k in range(30):
        a.advance(k * 0.01, 0.01)
        b.advance(k * 0.01, 0.01)
    for key in ("q", "v", "theta_hat"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.measure() == b.measure()
    assert not np.array_equal(a.q, resting.initial_positions)


def _probe(engine):
    """x_r', x_r'', dxi, dxi' and the region frame at the engine's current state."""
    q, v, th, theta = engine.active_state()
    engine.pairs.update(q[:, :2], np.arange(len(q)))
    return engine.details(engine.time, q, v, th, theta)


def _central_errors(scenario, h, centre=0.052):
    """|central difference - formula| of dxi and x_r' at ``centre``, for steady robots outside."""
    engine = Engine(scenario)
    engine.advance(0.0, 0.05)
    engine.advance(0.05, centre - h - 0.05)
    samples = []
    for k in range(3):
        samples.append(_probe(engine))
        engine.advance(engine.time, h)
    before, now, after = samples
    # robots outside whose constraints do not switch on or off between the samples (dxi' jumps there)
    steady = np.all((before["f"] > 0) == (after["f"] > 0), axis=1) & np.all(np.abs(now["f"]) > 1e-3, axis=1)
    active = steady & (np.max(now["f"], axis=1) > 0)
    assert active.sum() >= 3
    errors = {rate: np.abs((after[name] - before[name]) / (2 * h) - now[rate])[active].max()
              for name, rate in (("dxi", "dxi_dot"), ("xr_dot", "xr_ddot"))}
    return errors, np.abs(now["xr_ddot"][active]).max(), now, engine


def test_dxi_dot_and_xr_ddot_match_derivatives_along_an_engine_trajectory():
    """Both rotation and scaling, accelerating (sinusoids) on a circle path: every term of dw/dt.

    The swarm is in its fast initial transient (x_r'' ~ 90 m/s^2), so the central difference's
    own O(h^2) error is visible: halving h must divide the difference by ~4. A missing or wrong
    term would leave an O(1) difference that does not shrink.
    """
    scenario = load_scenario("rotating_ellipse", overrides={
        "robots.count": 12, "region.rotation": ROTATIONS[1], "region.scale": SCALES[1],
        "robots.initial": {"kind": "grid", "spacing": 0.9},
        "path": {"kind": "circle", "center": [-1.0, 0.0], "radius": 1.0, "period": 8.0}})
    coarse, _, _, _ = _central_errors(scenario, 1e-3)
    fine, size, now, engine = _central_errors(scenario, 5e-4)
    for rate in ("dxi_dot", "xr_ddot"):
        assert fine[rate] < 1e-3 * size, (rate, fine[rate], size)
        assert 3.0 < coarse[rate] / fine[rate] < 5.0, (rate, coarse[rate], fine[rate])
    # the field's own part (w - v_o) is far above the tolerance: the check sees rotation and scaling
    assert np.abs(now["frame"].velocity(engine.q - engine.reference(engine.time)[0], 0.0)).max() > 0.1


def test_v_is_non_increasing_for_the_rotating_ellipse():
    engine = Engine(load_scenario("rotating_ellipse"))
    values = [engine.measure()["V"]]
    for k in range(150):  # 1.5 s, 30 degrees of rotation, through the transient
        engine.advance(k * 0.01, 0.01)
        values.append(engine.measure()["V"])
    values = np.array(values)
    rises = np.diff(values) / np.maximum(values[:-1], 1e-12)
    assert rises.max() < 1e-3, rises.max()
    assert values[-1] < 0.5 * values[0]  # it converged, so "never rose" is not trivially true
    assert engine.lyapunov_rise_bound() == 0.0  # rotation adds nothing to dV/dt
    assert engine.measure()["max_violation"] < 0.05


def _lattice(spacing, r1, r2):
    k = np.arange(-10, 11)
    i, j = np.meshgrid(k, k)
    p = np.stack([spacing * (i + 0.5 * (j % 2)), spacing * math.sqrt(3) / 2 * j], -1).reshape(-1, 2)
    radius = np.linalg.norm(p, axis=1)
    return p[(radius > r1) & (radius < r2)]


def _exact_rate(engine):
    """dV/dt from the derivation: -sum s^T(Ks + D)s - kp sum |alpha dxi + gamma drho|^2 + scaling term."""
    d, g = _probe(engine), engine.gains
    q, v, th, theta = engine.active_state()
    s = d["s"]
    dissipation = np.sum(g.Ks * s * s) + np.sum(engine.model.dissipation(q, v, s, theta))
    forces = g.kp * np.sum((g.alpha * d["dxi"] + g.gamma * d["drho"]) ** 2)
    dx = q[engine.pairs.i, :2] - q[engine.pairs.j, :2]
    dx2 = np.einsum("pk,pk->p", dx, dx)
    scaling = scaling_rate(d["frame"].growth, g.r**2 - dx2, dx2, g)
    return -dissipation - forces + scaling, scaling


def test_v_rise_under_scaling_never_exceeds_the_integrated_bound():
    """A compressed swarm (lattice 0.27 m < r) in a shrinking ring: V really rises.

    Margin: between output points (h = 10 ms, 10 RK4 steps) the trapezoid rule on the bound and
    RK4's error in V are O(h^2) and O(step^4) (first order across constraint switches); the
    identity check below measures them: |dV - trapz(exact rate)| stays under 1e-3 V. The same
    1e-3 V is the margin of "V non-increasing" elsewhere, and the rises are ~50x larger.
    """
    positions = _lattice(0.27, 0.65, 1.25)
    scenario = load_scenario("breathing_ring", overrides={
        "region.r1": 0.6, "region.r2": 1.3, "robots.count": len(positions), "controller.theta_hat0": "true",
        "robots.initial": {"kind": "list", "positions": positions.tolist()},
        "region.scale": {"kind": "sinusoid", "mean": 1.0, "amplitude": 0.2, "period": 2.0, "phase": 90.0}})
    engine, h = Engine(scenario), 0.01
    V, rate, scaling, bound = [], [], [], []
    for k in range(101):  # 1 s: the shrinking half period
        V.append(engine.measure()["V"])
        r, s = _exact_rate(engine)
        rate.append(r), scaling.append(s), bound.append(engine.lyapunov_rise_bound())
        if k < 100:
            engine.advance(k * h, h)
    V, rate, scaling, bound = map(np.array, (V, rate, scaling, bound))
    trapz = lambda y: 0.5 * h * (y[1:] + y[:-1])  # noqa: E731
    rise, margin = np.diff(V), 1e-3 * V[:-1]
    assert np.all(rise <= trapz(bound) + margin), np.max(rise - trapz(bound))
    assert np.count_nonzero(rise > 20 * margin) > 20  # V does rise: the bound is what holds it
    np.testing.assert_allclose(bound, np.maximum(scaling, 0.0))
    # the derivation itself: dV/dt is exactly the three terms (scaling term far above the error)
    err = np.abs(rise - trapz(rate))[5:]  # after the start's fast transient
    assert err.max() < 1e-3 * V[5:-1].max()
    assert np.abs(trapz(scaling)).max() > 50 * err.max()


# ----------------------------------------------------------------------------- the FMU

def test_fmu_parameters_round_trip_and_waypoints_are_refused():
    from regionform.robots.robot_registry import make_model

    for name, overrides in (("rotating_ellipse", {}), ("breathing_ring", {}),
                            ("rotating_ellipse", {"region.rotation": ROTATIONS[1], "region.scale": SCALES[0]})):
        scenario = load_scenario(name, overrides=overrides)
        values = fv.parameters_from_scenario(scenario)
        declared = {v.name for v in fv.fmu_variables(scenario.n_robots, scenario.model)}
        assert set(values) <= declared
        defaults = {v.name: v.start for v in fv.fmu_variables(scenario.n_robots, scenario.model) if v.start is not None}
        doc = fv.document_from_parameters({**defaults, **values}, scenario.n_robots, make_model("point_mass"),
                                          start_time=0.0, stop_time=1.0)
        assert parse_scenario(doc).motion == scenario.motion
    assert fv.parameters_from_scenario(load_scenario("ring"))["region.rotation.kind"] == 0
    with pytest.raises(RegionformError, match="region.rotation.kind: 'waypoints'"):
        fv.parameters_from_scenario(load_scenario("rotating_ellipse", overrides={"region.rotation": ROTATIONS[2]}))
    with pytest.raises(RegionformError, match="region.scale.kind: 'waypoints'"):
        fv.parameters_from_scenario(load_scenario("breathing_ring", overrides={"region.scale": SCALES[2]}))


def test_fmu_equals_the_engine_and_replays_bit_identically(fmu9, open_slave):
    scenario = load_scenario("rotating_ellipse", overrides={"robots.count": 9})
    assert_fmu_equals_engine_and_replays(open_slave(fmu9), scenario)
