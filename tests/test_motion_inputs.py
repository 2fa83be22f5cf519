"""A host turns and scales the region (issue 8, item 1: FMU inputs for the region's angle and scale).

Engine.set_external_motion and the FMU inputs reference.use_external_motion, reference.angle,
.omega, .omega_dot, .scale, .scale_rate, .scale_accel: over a communication step the frame is
theta = angle + omega dt + omega_dot dt^2/2, s = scale + scale_rate dt + scale_accel dt^2/2.
Checked against the built-in laws of regionform.motion.region_motion (a second, closed-form computation), finite
differences, dense sampling, and the in-process engine.
"""

import itertools
import math
import re
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import FMI_STATUS, engine_outputs
from fmpy.fmi1 import FMICallException
from hypothesis import given, settings
from hypothesis import strategies as st

from regionform.fmi import variables as fv
from regionform.engine.core import Engine
from regionform.errors import ParameterError, RegionformError
from regionform.motion.region_motion import EXTERNAL_MOTION_INPUTS, ExtrapolatedMotion, make_motion
from regionform.scenario.core import load_scenario, parse_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
H = 0.01  # communication step
MOTION_INPUT_NAMES = ["reference.use_external_motion"] + [f"reference.{k}" for k in EXTERNAL_MOTION_INPUTS]


def scenario_from(name, n_robots=9, **region):
    """Scenario ``name`` for ``n_robots`` robots, its region keys replaced by ``region`` (None: removed)."""
    with open(SCENARIOS / f"{name}.toml", "rb") as fh:
        doc = tomllib.load(fh)
    doc["robots"]["count"] = n_robots
    for key, value in region.items():
        if value is None:
            doc["region"].pop(key, None)
        else:
            doc["region"][key] = value
    return parse_scenario(doc, source=name)


def rate_law(rate_deg, start_deg):
    """The built-in "rate" rotation written out anew: (theta, omega, omega') at t."""
    rate, start = math.radians(rate_deg), math.radians(start_deg)
    return lambda t: (start + rate * t, rate, 0.0)


def sinusoid_law(mean, amplitude, period, phase_deg):
    """s = mean + A sin(2 pi t / P + phase) with two derivatives, written out anew."""
    w, phase = 2 * math.pi / period, math.radians(phase_deg)
    return lambda t: (mean + amplitude * math.sin(w * t + phase), amplitude * w * math.cos(w * t + phase),
                      -amplitude * w * w * math.sin(w * t + phase))


def motion_inputs(angle_law=None, scale_law=None):
    """Inputs at t from laws (t -> value, rate, acceleration): None holds the angle at 0 / the scale at 1."""
    def at(t):
        theta = (0.0, 0.0, 0.0) if angle_law is None else angle_law(t)
        s = (1.0, 0.0, 0.0) if scale_law is None else scale_law(t)
        return dict(zip(EXTERNAL_MOTION_INPUTS, (*theta, *s)))
    return at


def run_engine(engine, n_steps, inputs=None, k0=0):
    """Advance ``n_steps`` communication steps from k0 H; ``inputs(t)`` (when given) sets the external motion first."""
    outs = []
    for k in range(k0, k0 + n_steps):
        t = k * H
        if inputs is not None:
            engine.set_external_motion(True, **inputs(t))
        engine.advance(t, H)
        outs.append(np.concatenate([engine.q.ravel(), engine.v.ravel(), engine.theta_hat.ravel(), [engine.measure()["V"]]]))
    return np.array(outs)


# ----------------------------------------------------------------------------- the extrapolated law

@settings(max_examples=100, deadline=None)
@given(values=st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6), tc=st.floats(0.0, 5.0), dt=st.floats(0.0, 0.05))
def test_extrapolated_motion_has_consistent_derivatives(values, tc, dt):
    angle, omega, omega_dot, scale, scale_rate, scale_accel = values
    scale = 1.0 + abs(scale)  # > 0 over the sampled dt for |rate|, |accel| <= 3
    motion = ExtrapolatedMotion(tc, angle, omega, omega_dot, scale, scale_rate, scale_accel)
    t, e = tc + dt, 1e-5
    for law, (v0, v1, v2) in ((motion.angle, (angle, omega, omega_dot)), (motion.scale, (scale, scale_rate, scale_accel))):
        value, rate, accel = law(t)
        assert value == pytest.approx(v0 + v1 * dt + v2 * dt * dt / 2, rel=1e-12, abs=1e-12)
        assert rate == pytest.approx((law(t + e)[0] - law(t - e)[0]) / (2 * e), rel=1e-6, abs=1e-7)
        assert accel == pytest.approx((law(t + e)[1] - law(t - e)[1]) / (2 * e), rel=1e-6, abs=1e-7)
    assert motion.angle(tc) == (angle, omega, omega_dot) and motion.scale(tc) == (scale, scale_rate, scale_accel)


@settings(max_examples=150, deadline=None)
@given(scale=st.floats(0.01, 2.0), rate=st.floats(-50.0, 50.0), accel=st.floats(-5000.0, 5000.0),
       start=st.floats(-0.02, 0.02))
def test_lowest_scale_over_a_step_matches_dense_sampling(scale, rate, accel, start):
    motion = ExtrapolatedMotion(0.0, 0.0, 0.0, 0.0, scale, rate, accel)
    t0, t1 = start, start + H
    lowest, where = motion.lowest_scale(t0, t1)
    sampled = np.array([motion.scale(t)[0] for t in np.linspace(t0, t1, 2001)])
    assert t0 <= where <= t1 and motion.scale(where)[0] == lowest
    assert lowest <= sampled.min() + 1e-12  # no sample is lower ...
    # ... and no lower value hides between two samples: the parabola rises by at most accel/2 spacing^2
    assert lowest >= sampled.min() - abs(accel) / 2 * (H / 2000) ** 2 - 1e-12


# ----------------------------------------------------------------------------- the engine

def test_engine_inputs_of_a_constant_rate_reproduce_the_builtin_rotation():
    # theta = start + rate t extrapolated as angle + omega dt is exact: only round-off may differ
    builtin = Engine(scenario_from("rotating_ellipse"))
    static = Engine(scenario_from("rotating_ellipse", rotation=None))
    assert builtin.motion is not None and static.motion is None
    expected = run_engine(builtin, 30)
    steered = run_engine(static, 30, motion_inputs(rate_law(20.0, 0.0)))
    np.testing.assert_allclose(steered, expected, rtol=0, atol=1e-12)
    assert static.kernel_name == "numpy"  # the moving-region path while the switch is on
    assert np.ptp(expected[:, 0]) > 1e-3  # the swarm moved


@settings(max_examples=12, deadline=None)
@given(rate=st.floats(-90.0, 90.0), start=st.floats(-180.0, 180.0))
def test_engine_inputs_override_a_builtin_motion(rate, start):
    # a scenario with a sinusoidal rotation and scale, steered by a constant rate and s = 1, equals
    # the built-in rate rotation without scaling: the inputs replace the whole built-in frame
    expected = run_engine(Engine(scenario_from("rotating_ellipse", rotation={"kind": "rate", "rate": rate, "start": start})), 10)
    other = Engine(scenario_from("rotating_ellipse", rotation={"kind": "sinusoid", "amplitude": 40.0, "period": 2.0},
                                 scale={"kind": "sinusoid", "amplitude": 0.3, "period": 3.0}))
    steered = run_engine(other, 10, motion_inputs(rate_law(rate, start)))
    np.testing.assert_allclose(steered, expected, rtol=0, atol=1e-12)


def test_at_rest_the_moving_path_gives_the_static_numbers_bit_for_bit(monkeypatch):
    # angle 0, scale 1: the frame is plain and Region.evaluate takes the paper's own branch
    monkeypatch.setenv("REGIONFORM_KERNEL", "numpy")
    expected = run_engine(Engine(scenario_from("ring")), 20)
    monkeypatch.delenv("REGIONFORM_KERNEL")
    steered = run_engine(Engine(scenario_from("ring")), 20, motion_inputs())
    np.testing.assert_array_equal(steered, expected)


def test_switching_off_returns_to_the_scenario_frame():
    for rotation in (None, {"kind": "rate", "rate": 20.0}):
        scenario = scenario_from("rotating_ellipse", rotation=rotation)
        engine = Engine(scenario)
        run_engine(engine, 5, motion_inputs(rate_law(-45.0, 30.0), sinusoid_law(1.0, 0.2, 2.0, 0.0)))
        engine.set_external_motion(False)
        assert engine.motion is scenario.motion and engine.kernel_name == Engine(scenario).kernel_name
        twin = Engine(scenario)
        twin.set_state(engine.get_state())
        np.testing.assert_array_equal(run_engine(engine, 5, k0=5), run_engine(twin, 5, k0=5))


def test_engine_state_restores_the_external_motion():
    engine = Engine(scenario_from("ring"))
    run_engine(engine, 5, motion_inputs(rate_law(30.0, 10.0), sinusoid_law(1.0, 0.15, 2.0, 30.0)))
    state = engine.get_state()
    # no new inputs after the snapshot: the extrapolation from t = 0.04 s carries on
    ahead = run_engine(engine, 5, k0=5)
    twin = Engine(scenario_from("ring"))
    twin.set_state(state)
    np.testing.assert_array_equal(run_engine(twin, 5, k0=5), ahead)
    assert twin.motion == engine.motion and twin.kernel_name == "numpy"


@pytest.mark.parametrize("key, value", [("scale", 0.0), ("scale", -0.5), ("scale", math.nan), ("scale", math.inf),
                                        ("angle", math.nan), ("omega", -math.inf), ("scale_accel", "1"),
                                        ("omega_dot", True)])
def test_engine_rejects_bad_inputs_naming_the_key(key, value):
    engine = Engine(scenario_from("ring"))
    with pytest.raises(ParameterError) as failure:
        engine.set_external_motion(True, **{key: value})
    assert failure.value.key == key
    assert engine.motion is None  # nothing was switched on


def test_engine_rejects_unknown_inputs_with_a_suggestion():
    with pytest.raises(ParameterError, match="did you mean 'scale_rate'") as failure:
        Engine(scenario_from("ring")).set_external_motion(True, scale_rat=0.1)
    assert failure.value.key == "scale_rat"


@pytest.mark.parametrize("scale, rate, accel", [(1.0, -200.0, 0.0),   # reaches 0 at the end of the step
                                                (0.009, -2.0, 100.0)])  # > 0 at both ends, < 0 at the vertex dt = 0.01
def test_advance_refuses_a_step_over_which_the_scale_would_vanish(scale, rate, accel):
    engine = Engine(scenario_from("ring"))
    before = engine.get_state()
    engine.set_external_motion(True, scale=scale, scale_rate=rate, scale_accel=accel)
    with pytest.raises(RegionformError, match=r"reaches -?[0-9.e-]+ <= 0"):
        engine.advance(0.0, 2 * H)
    assert engine.time == 0.0 and np.array_equal(engine.q, before["q"])  # nothing was integrated
    engine.set_external_motion(True, scale=1.0, scale_rate=-5.0)  # s >= 0.9 over the step: accepted
    engine.advance(0.0, 2 * H)
    assert engine.time == 2 * H


def test_groups_and_3d_refuse_an_external_motion():
    with pytest.raises(RegionformError, match="groups"):
        Engine(load_scenario("two_groups_crossing")).set_external_motion(True, omega=1.0)
    with pytest.raises(RegionformError, match="planar"):
        Engine(load_scenario("sphere_shell_3d", overrides={"robots.count": 4})).set_external_motion(True, omega=1.0)


# ----------------------------------------------------------------------------- the FMU

def fmu_values(scenario):
    return fv.parameters_from_scenario(scenario)


def run_fmu(handle, k0, k1, inputs=None):
    """doStep from k0 H to k1 H; ``inputs(t)`` sets the reference.* motion inputs before each step."""
    outs = []
    for k in range(k0, k1):
        t = k * H
        if inputs is not None:
            handle.set({f"reference.{key}": value for key, value in inputs(t).items()})
        handle.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
        outs.append(handle.outputs())
    return np.array(outs)


def engine_run(scenario, n_steps, inputs=None):
    engine = Engine(scenario)
    outs = []
    for k in range(n_steps):
        if inputs is not None:
            engine.set_external_motion(True, **inputs(k * H))
        engine.advance(k * H, H)
        outs.append(engine_outputs(engine))
    return np.array(outs)


def test_fmu_inputs_of_a_constant_rate_equal_the_builtin_engine_run(fmu9, open_slave):
    expected = engine_run(scenario_from("rotating_ellipse"), 30)
    handle = open_slave(fmu9)
    handle.initialize(fmu_values(scenario_from("rotating_ellipse", rotation=None)))  # static: inputs only
    handle.set({"reference.use_external_motion": True})
    steered = run_fmu(handle, 0, 30, motion_inputs(rate_law(20.0, 0.0)))
    np.testing.assert_allclose(steered, expected, rtol=0, atol=1e-9)
    # and the FMU equals the engine fed the same inputs
    same = engine_run(scenario_from("rotating_ellipse", rotation=None), 30, motion_inputs(rate_law(20.0, 0.0)))
    np.testing.assert_allclose(steered, same, rtol=0, atol=1e-9)


# s = 1 + 0.2 sin(2 pi t / 6) (scenarios/breathing_ring.toml), fed as s, s', s'' at each point.
# Over a step the extrapolation holds s'' at its value at t_c, while the true s'' moves by
# s''' dt, |s'''| <= A w^3 = 0.2 (2 pi / 6)^3 = 0.23 1/s^3: on average |s'''| h / 2 = 1.2e-3
# 1/s^2 at h = 0.01 s (the errors in s and s', |s'''| h^3/6 and h^2/2, are far smaller). In
# dw/dt that is (s''/s)(x - x_o); the nine robots start within 0.5 m of x_o and stay within
# r1 s + r = 1.26 m of it: at most 1.5e-3 m/s^2, which the velocity loop (Ks/m = 10 1/s) turns
# into a velocity offset of 1.5e-4 m/s; a robot inside the region feels no position feedback
# and drifts by up to 1.5e-4 m in the 1 s run (measured: 1.4e-5 m, the robots stay nearer x_o).
# 3e-4 m allows a factor 2 on that bound.
SINUSOID_SCALE_TOLERANCE = 3e-4


def test_fmu_sinusoidal_scale_by_inputs_follows_the_builtin_sinusoid(fmu9, open_slave):
    expected = engine_run(scenario_from("breathing_ring"), 100)
    handle = open_slave(fmu9)
    handle.initialize(fmu_values(scenario_from("breathing_ring", scale=None)))
    handle.set({"reference.use_external_motion": True})
    steered = run_fmu(handle, 0, 100, motion_inputs(None, sinusoid_law(1.0, 0.2, 6.0, 0.0)))
    pos = lambda out: out[:, :-3].reshape(len(out), -1, 4)[:, :, :2]  # noqa: E731
    difference = np.abs(pos(steered) - pos(expected))
    assert difference.max() <= SINUSOID_SCALE_TOLERANCE
    assert difference.max() > 1e-8  # the extrapolation is visible: the inputs were used
    static = engine_run(scenario_from("breathing_ring", scale=None), 100)
    assert np.abs(pos(static) - pos(expected)).max() > 20 * SINUSOID_SCALE_TOLERANCE  # scaling matters


@pytest.mark.parametrize("inputs, message", [
    ({"reference.scale": 0.0}, r"reference\.scale: must be > 0"),
    ({"reference.scale": -1.0}, r"reference\.scale: must be > 0"),
    ({"reference.scale": math.nan}, r"reference\.scale: must be a finite number"),
    ({"reference.omega": math.inf}, r"reference\.omega: must be a finite number"),
    ({"reference.scale": 1.0, "reference.scale_rate": -150.0}, r"external region scale .* reaches -0\.5 <= 0"),
])
def test_fmu_bad_scale_is_an_error_with_a_message(fmu9, open_slave, inputs, message):
    handle = open_slave(fmu9)
    handle.initialize()
    run_fmu(handle, 0, 2)
    handle.set({"reference.use_external_motion": True, **inputs})
    with pytest.raises(FMICallException) as failure:
        handle.fmu.doStep(currentCommunicationPoint=2 * H, communicationStepSize=H)
    assert FMI_STATUS[failure.value.status] == "ERROR"
    assert re.search(message, handle.errors()), handle.messages


def test_fmu_state_replay_is_bit_identical_with_external_motion(fmu9, open_slave):
    inputs = motion_inputs(sinusoid_law(0.3, 0.5, 1.5, 20.0), sinusoid_law(1.0, 0.2, 2.0, 60.0))
    handle = open_slave(fmu9)
    handle.initialize()
    handle.set({"reference.use_external_motion": True})
    first = run_fmu(handle, 0, 10, inputs)
    state = handle.fmu.getFMUstate()
    rest = run_fmu(handle, 10, 30, inputs)
    handle.fmu.setFMUstate(state)
    # the metrics right after a restore come from the restored frame (V uses the moved objectives)
    np.testing.assert_array_equal(handle.outputs(), first[-1])
    np.testing.assert_array_equal(run_fmu(handle, 10, 30, inputs), rest)
    handle.fmu.freeFMUstate(state)
    # a fresh instance given the serialised state replays the same numbers
    data = handle.fmu.serializeFMUstate(handle.fmu.getFMUstate())
    other = open_slave(fmu9, "other")
    other.initialize()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(data))
    handle.fmu.setFMUstate(handle.fmu.deSerializeFMUstate(data))
    np.testing.assert_array_equal(run_fmu(other, 30, 35, inputs), run_fmu(handle, 30, 35, inputs))
    # and it equals the engine with the same inputs
    np.testing.assert_allclose(np.vstack([first, rest]), engine_run(scenario_from("ring"), 30, inputs), rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- info and documentation

def test_info_lists_the_inputs_and_the_documentation_describes_them(fmu9, capsys):
    from regionform.cli import main

    assert main(["info", str(fmu9)]) == 0
    listed = {line.split()[0]: line for line in capsys.readouterr().out.splitlines() if line.strip()}
    for name in MOTION_INPUT_NAMES:
        assert name in listed and " input " in f" {listed[name]} ", name
    assert "rad/s2" in listed["reference.omega_dot"] and "1/s2" in listed["reference.scale_accel"]
    assert float(listed["reference.scale"].split()[3]) == 1.0  # start value: the region at its own size
    with zipfile.ZipFile(fmu9) as z:
        page = z.read("documentation/index.html").decode()
    for name in MOTION_INPUT_NAMES:
        assert f"<td>{name}</td>" in page, name
    assert "theta = angle + omega dt + omega_dot dt^2/2" in page
    assert "s = scale + scale_rate dt + scale_accel dt^2/2" in page


def test_the_inputs_are_declared_for_planar_fmus_only():
    from regionform.robots.robot_registry import make_model

    for model, present in (("point_mass", True), ("unicycle", True), ("point_mass_3d", False)):
        names = {v.name: v for v in fv.fmu_variables(2, make_model(model))}
        assert all((name in names) == present for name in MOTION_INPUT_NAMES), model
    names = {v.name: v for v in fv.fmu_variables(2, make_model("point_mass"))}
    assert [names[n].causality for n in MOTION_INPUT_NAMES] == ["input"] * 7
    assert names["reference.use_external_motion"].start is False and names["reference.scale"].start == 1.0
    assert [names[f"reference.{k}"].unit for k in EXTERNAL_MOTION_INPUTS] == ["rad", "rad/s", "rad/s2", "1", "1/s", "1/s2"]


def test_builtin_motion_objects_are_untouched_by_the_new_law():
    # ExtrapolatedMotion is a RegionMotion; the scenario's own motion keeps its value semantics
    built = make_motion(rotation={"kind": "rate", "rate": 20.0})
    assert built != ExtrapolatedMotion(0.0, 0.0, math.radians(20.0), 0.0, 1.0, 0.0, 0.0)
    assert built.frame(1.0).rotation == pytest.approx(
        ExtrapolatedMotion(0.0, 0.0, math.radians(20.0), 0.0, 1.0, 0.0, 0.0).frame(1.0).rotation, abs=1e-15)
