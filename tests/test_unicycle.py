"""Unicycle robots (issue 8, item 4; docs/unicycle.md): geometry, limits, V_p, convergence, FMU.

The scenarios are scenarios/unicycle_ring.toml (loose limits) and unicycle_tight.toml.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from regionform.engine.core import Engine
from regionform.errors import ParameterError, ScenarioError
from regionform.sim.master import simulate
from regionform.scenario.core import load_scenario
from regionform.robots.unicycle import UnicycleModel, point_from_pose, pose_from_point, saturation_factor, wheel_speeds
from regionform.control.unicycle_control import potential_rate

STATIC = {"path": {"kind": "static", "position": [0.0, 0.0]}}
finite = st.floats(-5.0, 5.0, allow_nan=False)


def _jacobian(th, lookahead):
    """J(th) of p' = J [v, w]^T, built as a matrix (the code never builds it)."""
    c, s = np.cos(th), np.sin(th)
    return np.stack([np.stack([c, -lookahead * s], -1), np.stack([s, lookahead * c], -1)], -2)


# --------------------------------------------------------------------------- geometry


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(finite, finite, st.floats(-10, 10), st.floats(0.01, 1.0), finite, finite),
                min_size=1, max_size=6))
def test_wheel_speeds_invert_the_point_jacobian_and_match_finite_differences(rows):
    x, y, th, lookahead, pvx, pvy = (np.array(c, dtype=float) for c in zip(*rows))
    wanted = np.column_stack((pvx, pvy))
    speeds = wheel_speeds(wanted, th, lookahead)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", _jacobian(th, lookahead), speeds), wanted, atol=1e-9)
    # p' along the unicycle's own motion, by a central difference of p(pose)
    pose = np.column_stack((x, y, th))
    rates = np.column_stack((speeds[:, 0] * np.cos(th), speeds[:, 0] * np.sin(th), speeds[:, 1]))
    eps = 1e-6
    numeric = (point_from_pose(pose + eps * rates, lookahead) - point_from_pose(pose - eps * rates, lookahead)) / (2 * eps)
    np.testing.assert_allclose(numeric, wanted, atol=1e-6 * (1 + np.abs(speeds).max()))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(finite, finite, st.floats(-10, 10), st.floats(0.01, 1.0)), min_size=1, max_size=6))
def test_point_and_pose_round_trip(rows):
    x, y, th, lookahead = (np.array(c, dtype=float) for c in zip(*rows))
    pose = np.column_stack((x, y, th))
    state = np.column_stack((point_from_pose(pose, lookahead), th))
    np.testing.assert_allclose(pose_from_point(state, lookahead), pose, atol=1e-12)
    # the point lies l ahead of the axle, along the heading
    np.testing.assert_allclose(np.hypot(*(state[:, :2] - pose[:, :2]).T), lookahead, rtol=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(0.01, 3), st.floats(0.01, 10)),
                min_size=1, max_size=8))
def test_saturation_factor_is_the_largest_common_factor_within_the_limits(rows):
    v, w, v_max, w_max = (np.array(c, dtype=float) for c in zip(*rows))
    lam = saturation_factor(np.column_stack((v, w)), v_max, w_max)
    with np.errstate(divide="ignore", over="ignore"):
        direct = np.minimum(1.0, np.minimum(v_max / np.abs(v), w_max / np.abs(w)))
    np.testing.assert_allclose(lam, direct, rtol=1e-12)
    assert np.all(lam * np.abs(v) <= v_max * (1 + 1e-12)) and np.all(lam * np.abs(w) <= w_max * (1 + 1e-12))
    binding = np.isclose(lam * np.abs(v), v_max, rtol=1e-12) | np.isclose(lam * np.abs(w), w_max, rtol=1e-12)
    assert np.all((lam == 1.0) | binding)  # scaled down only as far as the binding limit


# --------------------------------------------------------------------------- parameters


def test_model_parameters_are_checked_by_key():
    model = UnicycleModel()
    theta = model.parameters(3, lookahead=[0.1, 0.2, 0.3], v_max=0.5)
    np.testing.assert_array_equal(theta[:, 0], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(theta[:, 1:], [[0.5, 5.0]] * 3)
    with pytest.raises(ParameterError) as bad:
        model.parameters(3, lookahead=0.0)
    assert bad.value.key == "lookahead"
    with pytest.raises(ParameterError, match="did you mean 'w_max'") as typo:
        model.parameters(3, w_mx=1.0)
    assert typo.value.key == "w_mx"


@pytest.mark.parametrize("override, key", [
    ({"robots.lookahead": 0.0}, "robots.lookahead"),
    ({"robots.v_max": -1.0}, "robots.v_max"),
    ({"robots.w_max": [1.0, 2.0]}, "robots.w_max"),
    ({"robots.mass": 1.0}, "robots.mass"),
    ({"robots.heading": [0.0, 1.0]}, "robots.heading"),
    ({"robots.model": "vessel"}, "robots.lookahead"),  # unicycle keys are foreign to others
])
def test_bad_unicycle_keys_name_the_key(override, key):
    with pytest.raises(ScenarioError) as bad:
        load_scenario("unicycle_ring", overrides=override)
    assert bad.value.key == key


def test_headings_per_robot_and_point_positions():
    n = 30
    sc = load_scenario("unicycle_ring", overrides={"robots.heading": list(np.linspace(0.0, 290.0, n))})
    np.testing.assert_allclose(sc.initial_positions[:, 2], np.radians(np.linspace(0.0, 290.0, n)), rtol=1e-15)
    assert sc.raw["robots"]["heading"][-1] == 290.0
    from regionform.engine import kernels

    # the compiled unicycle path when numba is there (its numbers: test_unicycle_kernels.py)
    assert Engine(sc).kernel_name == ("numba" if kernels.AVAILABLE else "numpy")


# --------------------------------------------------------------------------- limits and V_p


def test_limits_are_respected_at_every_step_and_do_bind():
    sc = load_scenario("unicycle_tight", overrides={"simulation.stop_time": 3.0})
    engine = Engine(sc)
    v_max, w_max, lookahead = sc.theta[:, 1], sc.theta[:, 2], sc.theta[:, 0]
    h = sc.step
    worst = np.zeros(2)
    for k in range(int(round(3.0 / h))):
        before = pose_from_point(engine.q, lookahead)
        engine.advance(engine.time, h)
        after = pose_from_point(engine.q, lookahead)
        stages = engine.stage_wheel_speeds  # every RK4 stage of the step
        assert np.all(stages[:, 0] <= v_max * (1 + 1e-12)) and np.all(stages[:, 1] <= w_max * (1 + 1e-12)), k
        assert np.all(np.abs(engine.wheel_speeds[:, 0]) <= v_max * (1 + 1e-12))
        # independent of the recorded inputs: the axle moves at most v_max h, the heading w_max h
        assert np.all(np.hypot(*(after[:, :2] - before[:, :2]).T) <= v_max * h * (1 + 1e-9) + 1e-15), k
        assert np.all(np.abs(after[:, 2] - before[:, 2]) <= w_max * h * (1 + 1e-9) + 1e-15), k
        worst = np.maximum(worst, [np.max(stages[:, 0] / v_max), np.max(stages[:, 1] / w_max)])
    assert np.max(worst) > 1 - 1e-12  # the limits were hit: the test above could fail


def test_V_p_never_rises_for_a_static_region_under_tight_limits():
    sc = load_scenario("unicycle_tight", overrides={**STATIC, "simulation.stop_time": 8.0})
    result = simulate(sc, "engine")
    V = result.metrics["V"]
    assert np.all(np.diff(V) <= 1e-12 * V[0]), np.max(np.diff(V))
    assert V[-1] < 1e-3 * V[0]


def test_dV_p_dt_matches_the_derived_rate_with_and_without_translation():
    """dV_p/dt = -kp sum lambda |e|^2 - kp sum (1 - lambda) e . x_o' (docs/unicycle.md)
    against a central difference of the measured V_p, while the limits bind."""
    for overrides in (STATIC, {}):
        engine = Engine(load_scenario("unicycle_tight", overrides=overrides))
        engine.advance(0.0, 0.5)
        engine.step = 1e-5  # fine steps for the difference quotient only
        delta = 1e-3
        rate = potential_rate(engine)
        v0 = engine.measure()["V"]
        engine.advance(engine.time, delta)
        v1 = engine.measure()["V"]
        rate1 = potential_rate(engine)
        engine.advance(engine.time, delta)
        v2 = engine.measure()["V"]
        assert rate1["descent"] > 0
        np.testing.assert_allclose((v2 - v0) / (2 * delta), rate1["rate"], rtol=2e-3)
        if not overrides:  # moving ring, limits binding: the lag term is really there
            assert abs(rate1["lag"]) > 0.05 * rate1["descent"]
        else:
            assert rate1["lag"] == 0.0 and rate["lag"] == 0.0


def test_loose_limits_never_bind_so_the_moving_run_is_the_static_run_carried_along():
    moving = simulate(load_scenario("unicycle_ring", overrides={"simulation.stop_time": 2.0}), "engine")
    static = simulate(load_scenario("unicycle_ring", overrides={**STATIC, "simulation.stop_time": 2.0}), "engine")
    xo = moving.scenario.path.sample(moving.time)[0]
    # round-off only (p differs in magnitude between the runs): measured 1.6e-9 m after 2 s
    np.testing.assert_allclose(moving.positions - xo[:, None, :], static.positions, rtol=0, atol=1e-8)
    # ... but not the headings: with lambda = 1, p' = p'_cmd whatever the heading, and the
    # drift x_o' turns the robots differently
    assert np.abs(moving.headings - static.headings).max() > 0.1
    assert np.abs(moving.positions - static.positions).max() > 0.19  # the ring did move (0.2 m)
    np.testing.assert_allclose(moving.metrics["V"], static.metrics["V"], rtol=1e-9)


def test_loose_limits_converge_tight_limits_converge_later():
    loose = simulate(load_scenario("unicycle_ring", overrides={"simulation.stop_time": 7.0}), "engine").summary()
    tight = simulate(load_scenario("unicycle_tight", overrides={"simulation.stop_time": 15.0}), "engine").summary()
    assert loose["converged"] and tight["converged"]
    assert loose["convergence_time"] < 6.5  # measured 5.68 s
    assert tight["convergence_time"] > 2 * loose["convergence_time"]  # measured 14.36 s
    assert loose["final_min_spacing"] >= 0.28 and tight["final_min_spacing"] >= 0.28


def test_robots_fall_behind_a_region_as_fast_as_their_speed_limit():
    sc = load_scenario("unicycle_tight", overrides={"robots.v_max": 0.1, "robots.w_max": 0.5,
                                                    "simulation.stop_time": 8.0})
    result = simulate(sc, "engine")
    V, violation = result.metrics["V"], result.metrics["max_violation"]
    late = result.time >= 4.0
    assert np.min(violation[late]) > 0.6  # never arrives (measured 0.697 m from 4 s to 30 s)
    assert V[-1] > 0.29  # V_p levels off (0.2957 at 8 s, 0.2924 at 30 s), far from 0


# --------------------------------------------------------------------------- results and FMU


@pytest.fixture(scope="module")
def unicycle_fmu9(tmp_path_factory):
    from regionform.fmi.fmu_build import build_fmu

    return build_fmu(9, tmp_path_factory.mktemp("unicycle_fmu"), model="unicycle")


def _tight9(**overrides):
    return load_scenario("unicycle_tight", overrides={"robots.count": 9, "simulation.stop_time": 2.0,
                                                      "robots.heading": list(np.linspace(-60, 60, 9)), **overrides})


def test_engine_and_fmu_agree_including_headings(unicycle_fmu9, tmp_path):
    from regionform.sim.results import load_result

    engine = simulate(_tight9(), "engine")
    fmu = simulate(_tight9(), "fmu", fmu_path=unicycle_fmu9)
    assert fmu.status == "complete", fmu.message
    assert fmu.columns() == engine.columns() and engine.columns()[-1] == "robot[9].heading"
    np.testing.assert_allclose(fmu.table(), engine.table(), rtol=0, atol=1e-9)
    assert np.ptp(engine.headings[:, 0]) > 0.1  # the headings did change
    engine.write_csv(tmp_path / "result.csv")
    engine.write_summary(tmp_path / "summary.json")
    back = load_result(tmp_path)
    np.testing.assert_array_equal(back.headings, engine.headings)
    np.testing.assert_array_equal(back.positions, engine.positions)


def test_fmu_state_replay_is_bit_identical(unicycle_fmu9, open_slave):
    from regionform.fmi.variables import parameters_from_scenario

    values = parameters_from_scenario(_tight9())
    names = [f"robot[{i}].heading" for i in range(1, 10)]

    def run(slave, t0, n, h=0.05):
        rows = []
        for k in range(n):
            slave.fmu.doStep(currentCommunicationPoint=t0 + k * h, communicationStepSize=h)
            rows.append(np.concatenate([slave.outputs(), slave.fmu.getReal([slave.vr[x] for x in names])]))
        return np.array(rows)

    first = open_slave(unicycle_fmu9, "first")
    first.initialize(values)
    run(first, 0.0, 10)
    state = first.fmu.getFMUstate()
    blob = first.fmu.serializeFMUstate(state)
    original = run(first, 0.5, 10)
    assert np.ptp(original[:, -9:], axis=0).max() > 1e-3  # the robots turned: the replay means something
    first.fmu.setFMUstate(state)
    np.testing.assert_array_equal(run(first, 0.5, 10), original)
    first.fmu.freeFMUstate(state)

    second = open_slave(unicycle_fmu9, "second")
    restored = second.fmu.deSerializeFMUstate(blob)
    second.fmu.setFMUstate(restored)
    np.testing.assert_array_equal(run(second, 0.5, 10), original)
    second.fmu.freeFMUstate(restored)
    assert math.isclose(first.real("robot[1].heading0"), -60.0)
