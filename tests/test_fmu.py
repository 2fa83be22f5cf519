"""System tests of the FMU itself, driven through fmpy (issue 3).

The FMU runs the same engine as the in-process backend, so every numerical check here
compares the FMU with an :class:`~regionform.engine.Engine` advanced over the same
communication points (a second, independent path through fmpy, pythonfmu or our native
wrapper, the FMU's copy of the package and its parameter mapping), or the FMU with itself
(replays). The FMUs are built once per session by the fixtures in ``conftest.py``.
"""

from __future__ import annotations

import html
import math
import re
import zipfile

import numpy as np
import pytest
from conftest import FMI_STATUS, engine_outputs, fmu_is_native, ring_scenario
from fmpy.fmi1 import FMICallException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from regionform.engine import Engine, substep_count

H = 0.01  # the FMU's default communication step (DefaultExperiment stepSize)


def run_steps(handle, points):
    """doStep over consecutive communication ``points``; outputs after each step."""
    outs = []
    for t0, t1 in zip(points[:-1], points[1:]):
        handle.fmu.doStep(currentCommunicationPoint=float(t0), communicationStepSize=float(t1 - t0))
        outs.append(handle.outputs())
    return np.array(outs)


def run_engine(engine, points):
    outs = []
    for t0, t1 in zip(points[:-1], points[1:]):
        engine.advance(float(t0), float(t1 - t0))
        outs.append(engine_outputs(engine))
    return np.array(outs)


def grid(k0, k1, h=H):
    """Communication points t0 + k h, k = k0..k1 (never a running sum)."""
    return np.arange(k0, k1 + 1) * h


# ------------------------------------------------------------------- build, fmpy, files

def test_simulate_fmu_with_its_own_defaults_reproduces_the_paper_ring(fmu100, ring_engine_1s):
    from fmpy import simulate_fmu

    result = simulate_fmu(str(fmu100), stop_time=1.0)
    assert result.dtype.names[0] == "time"
    assert result["time"][-1] == pytest.approx(1.0)
    reference = ring_engine_1s
    np.testing.assert_allclose(result["time"], reference.time, rtol=0, atol=1e-12)
    columns = reference.columns()
    table = reference.table()
    for name in ("robot[1].x", "robot[37].vy", "robot[100].y", "V", "max_violation", "min_spacing", "n_active"):
        np.testing.assert_allclose(result[name], table[:, columns.index(name)], rtol=0, atol=1e-9, err_msg=name)
    # V falls during the first second of the paper's ring (eq. 22 is non-increasing).
    assert result["V"][-1] < result["V"][0]


def test_fmpy_validation_reports_no_problems(fmu100, fmu9):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu100)) == []
    assert validate_fmu(str(fmu9)) == []


def _model_variables(fmu):
    from fmpy import read_model_description

    return read_model_description(str(fmu)).modelVariables


def test_documentation_lists_every_variable_with_unit_and_meaning(fmu9):
    with zipfile.ZipFile(fmu9) as z:
        page = z.read("documentation/index.html").decode("utf-8")
    rows = re.findall(r"<tr>((?:<td>.*?</td>)+)</tr>", page)
    cells = [[html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", row)] for row in rows]
    documented = {c[1]: c for c in cells}
    variables = _model_variables(fmu9)
    assert len(cells) == len(variables)
    for v in variables:
        vr, name, type_, causality, unit, _start, meaning = documented[v.name]
        assert (int(vr), type_, causality) == (v.valueReference, v.type, v.causality), v.name
        assert unit == (v.unit or ""), v.name
        assert meaning.strip(), v.name
    for need in ("numpy", "scipy", "Python"):
        assert need in page


def test_fmu_carries_requirements_and_the_package(fmu9):
    with zipfile.ZipFile(fmu9) as z:
        names = z.namelist()
        requirements = z.read("resources/requirements.txt").decode()
    packages = {re.split(r"[<>=! ]", line)[0] for line in requirements.split()}
    assert {"numpy", "scipy"} <= packages
    assert any(re.fullmatch(r"resources/regionform_[0-9a-f]+/engine\.py", n) for n in names)


def test_info_prints_the_variable_table(fmu9, capsys):
    from regionform.cli import main

    assert main(["info", str(fmu9)]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:5] == ["name", "causality", "type", "start", "unit"])
    table = {line.split()[0]: line.split() for line in lines[header + 1:] if line and not line.startswith("(")}
    variables = _model_variables(fmu9)
    shown = [v for v in variables if not v.name.startswith("robot[") or v.name.startswith("robot[1].")]
    assert set(table) == {v.name for v in shown}
    assert table["controller.kp"][:4] == ["controller.kp", "parameter", "Real", "10.0"]
    assert table["robot[1].x"][:3] == ["robot[1].x", "output", "Real"]

    assert main(["info", str(fmu9), "--all"]) == 0
    everything = {line.split()[0] for line in capsys.readouterr().out.splitlines()[header + 1:] if line.strip()}
    assert {v.name for v in variables} <= everything


# ------------------------------------------------------------------- state, reset, steps

def test_state_replay_is_bit_identical_also_in_a_new_instance(fmu100, open_slave):
    first = open_slave(fmu100, "first")
    first.initialize()
    run_steps(first, grid(0, 10))  # to t1 = 0.1 s
    at_t1 = first.outputs()
    state = first.fmu.getFMUstate()
    blob = first.fmu.serializeFMUstate(state)
    original = run_steps(first, grid(10, 30))  # t1 -> t2 = 0.3 s
    assert not np.array_equal(original[-1], at_t1)  # the swarm moved: the replay means something

    first.fmu.setFMUstate(state)
    np.testing.assert_array_equal(first.outputs(), at_t1)
    np.testing.assert_array_equal(run_steps(first, grid(10, 30)), original)
    first.fmu.freeFMUstate(state)

    second = open_slave(fmu100, "second")  # instantiated only: the state brings everything
    restored = second.fmu.deSerializeFMUstate(blob)
    second.fmu.setFMUstate(restored)
    np.testing.assert_array_equal(second.outputs(), at_t1)
    np.testing.assert_array_equal(run_steps(second, grid(10, 30)), original)
    second.fmu.freeFMUstate(restored)


def test_reset_then_rerun_equals_a_fresh_instance(fmu9, open_slave):
    used = open_slave(fmu9, "used")
    used.initialize({"controller.kp": 12.0, "robot[3].x0": 0.4})
    run_steps(used, grid(0, 20))
    used.fmu.reset()
    assert used.real("controller.kp") == 10.0  # start values are back
    used.initialize({"controller.kij": 30.0})
    rerun = run_steps(used, grid(0, 20))

    fresh = open_slave(fmu9, "fresh")
    fresh.initialize({"controller.kij": 30.0})
    np.testing.assert_array_equal(rerun, run_steps(fresh, grid(0, 20)))


def test_variable_communication_steps_match_the_engine(fmu100, open_slave):
    steps = np.resize([0.01, 0.003, 0.02], 15)
    points = np.concatenate([[0.0], np.cumsum(steps)])
    handle = open_slave(fmu100)
    handle.initialize()
    fmu_out = run_steps(handle, points)
    engine_out = run_engine(Engine(ring_scenario(100)), points)
    np.testing.assert_allclose(fmu_out, engine_out, rtol=0, atol=1e-9)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(st.floats(min_value=1e-4, max_value=4e-3), min_size=1, max_size=4))
def test_any_step_sequence_matches_the_engine(fmu9, open_slave, steps):
    points = np.concatenate([[0.0], np.cumsum(steps)])
    handle = open_slave(fmu9)
    try:
        handle.initialize()
        fmu_out = run_steps(handle, points)
    finally:
        handle.close()
    np.testing.assert_allclose(fmu_out, run_engine(Engine(ring_scenario(9)), points), rtol=0, atol=1e-9)


def test_internal_substeps_are_counted_with_a_tolerance(fmu100, open_slave):
    # fmpy passes sizes such as 0.010000000000000009: still 10 RK4 steps of 1e-3.
    h_fmpy = 0.010000000000000009
    assert h_fmpy / 1e-3 > 10 and math.ceil(h_fmpy / 1e-3) == 11
    assert substep_count(h_fmpy, 1e-3) == 10

    exact = open_slave(fmu100, "exact")
    exact.initialize()
    fuzzy = open_slave(fmu100, "fuzzy")
    fuzzy.initialize()
    eleven = open_slave(fmu100, "eleven")  # what a plain ceil() would do: 11 steps per 0.01 s
    eleven.initialize({"simulation.step": H / 11})
    n = 20
    a = run_steps(exact, grid(0, n))[-1]
    b = run_steps(fuzzy, grid(0, n, h_fmpy))[-1]
    c = run_steps(eleven, grid(0, n))[-1]
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    assert np.max(np.abs(c - a)) > 1e-9  # the check above can tell 10 from 11 substeps


def test_two_fmus_of_different_sizes_in_one_process(fmu100, fmu9, open_slave):
    big, small = open_slave(fmu100, "big"), open_slave(fmu9, "small")
    assert big.model_description.coSimulation.modelIdentifier != small.model_description.coSimulation.modelIdentifier
    big.initialize()
    small.initialize()
    engines = {100: Engine(ring_scenario(100)), 9: Engine(ring_scenario(9))}
    for k in range(12):
        t = k * H
        for handle, n in ((big, 100), (small, 9)):
            handle.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            engines[n].advance(t, H)
            out = handle.outputs()
            assert out.shape == (4 * n + 3,)
            np.testing.assert_allclose(out, engine_outputs(engines[n]), rtol=0, atol=1e-9, err_msg=f"{n} robots")


# ------------------------------------------------------------------- errors

def expected_error_status(fmu) -> str:
    """Our native wrapper returns fmi2Error; pythonfmu's binary turns any Python exception
    into fmi2Fatal (measured with pythonfmu 0.7.0), with the message logged either way."""
    return "ERROR" if fmu_is_native(fmu) else "FATAL"


BAD_PARAMETERS = [
    ({"controller.kp": -1.0}, "controller.kp"),
    ({"controller.Ks[1]": -10.0}, "controller.Ks"),
    ({"controller.kij": -25.0}, "controller.kij"),
    ({"controller.rN": 0.3}, "controller.rN"),  # rN == r
    ({"controller.rN": 0.2}, "controller.rN"),  # rN < r
    ({"region.r1": 1.7}, "region.r2"),  # r1 == r2 for the ring
    ({"region.r1": 2.5}, "region.r2"),  # r1 > r2
    ({"region.shape": 2, "region.r1": 1.0, "region.r2": 2.0, "region.offset_x": 0.0, "region.offset_y": 0.0},
     "region.r2"),  # a crescent that removes everything
    ({"region.shape": 99}, "region.shape"),
    ({"controller.kp": float("nan")}, "controller.kp"),
    ({"controller.gamma": float("nan")}, "controller.gamma"),
]


@pytest.mark.parametrize(("values", "key"), BAD_PARAMETERS, ids=[f"{k}:{v}" for v, k in BAD_PARAMETERS])
def test_bad_parameter_is_rejected_at_exit_initialization(fmu9, open_slave, values, key):
    handle = open_slave(fmu9)
    handle.set(values)
    handle.fmu.setupExperiment(startTime=0.0)
    handle.fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as failure:
        handle.fmu.exitInitializationMode()
    assert FMI_STATUS[failure.value.status] == expected_error_status(fmu9)
    assert re.search(rf"(^|\W){re.escape(key)}\W", handle.errors()), handle.messages


def test_do_step_before_initialisation_is_an_error(fmu9, open_slave):
    handle = open_slave(fmu9)
    handle.fmu.setupExperiment(startTime=0.0)
    with pytest.raises(FMICallException) as failure:
        handle.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
    assert FMI_STATUS[failure.value.status] == expected_error_status(fmu9)
    assert "initialis" in handle.errors()


@pytest.mark.parametrize("step", [-0.01, 0.0])
def test_non_positive_step_is_an_error(fmu9, open_slave, step):
    handle = open_slave(fmu9)
    handle.initialize()
    before = handle.outputs()
    with pytest.raises(FMICallException) as failure:
        handle.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=step)
    assert FMI_STATUS[failure.value.status] == expected_error_status(fmu9)
    assert "step" in handle.errors() and "positive" in handle.errors()
    np.testing.assert_array_equal(handle.outputs(), before)


def test_fixed_parameter_cannot_be_set_after_initialisation(fmu9, open_slave):
    handle = open_slave(fmu9)
    handle.initialize()
    with pytest.raises(FMICallException) as failure:
        handle.set({"controller.kp": 3.0})
    assert FMI_STATUS[failure.value.status] == expected_error_status(fmu9)
    assert "controller.kp" in handle.errors()
    assert handle.real("controller.kp") == 10.0


def test_divergence_returns_an_error_with_a_message_not_nans(fmu9, open_slave):
    handle = open_slave(fmu9)
    handle.initialize({"robot[1].x0": 20.0, "robot[1].y0": 20.0})  # NOTES: far robots blow up
    with pytest.raises(FMICallException) as failure:
        run_steps(handle, grid(0, 10))
    assert FMI_STATUS[failure.value.status] in ("DISCARD", "ERROR")
    assert re.search(r"diverged at t = [0-9.e+-]+ s \(robot 1\)", handle.errors()), handle.messages
    assert np.isfinite(handle.outputs()).all()
    with pytest.raises(FMICallException):  # and it stays failed
        handle.fmu.doStep(currentCommunicationPoint=H, communicationStepSize=H)


# ------------------------------------------------------------------- external reference

def paper_path(t, start=(0.0, 0.0)):
    """x_o = start + (t/2, 2 sin(t/2)) and its first two derivatives, written out anew."""
    p = np.array([start[0] + t / 2, start[1] + 2 * math.sin(t / 2)])
    v = np.array([0.5, math.cos(t / 2)])
    a = np.array([0.0, -0.5 * math.sin(t / 2)])
    return p, v, a


def run_external(handle, points, start):
    handle.set({"reference.use_external": True})
    outs = []
    for t0, t1 in zip(points[:-1], points[1:]):
        p, v, a = paper_path(float(t0), start)
        handle.set({"reference.x": p[0], "reference.y": p[1], "reference.vx": v[0], "reference.vy": v[1],
                    "reference.ax": a[0], "reference.ay": a[1]})
        handle.fmu.doStep(currentCommunicationPoint=float(t0), communicationStepSize=float(t1 - t0))
        outs.append(handle.outputs())
    return np.array(outs)


# Over one step the FMU extrapolates x_o + v dt + a dt^2/2. The paper path's third
# derivative is (0, -cos(t/2)/4), so within a step of h = 0.01 s the extrapolated reference
# is off by at most h^3/24 = 4e-8 m in position, h^2/8 = 1.3e-5 m/s in velocity and
# h/4 = 2.5e-3 m/s^2 in acceleration, all reset to exact values at the next communication
# point. The acceleration error acts on the robots for one step only (a velocity error of
# at most h^2/8 per step), and the closed loop (Ks/m = 10 1/s, kp = 10 1/s) damps it rather
# than summing it: the positions stay within ~1e-6 m. 1e-5 m leaves a factor of 10.
EXTERNAL_TOLERANCE = 1e-5


def test_external_reference_follows_the_paper_path(fmu100, open_slave):
    points = grid(0, 50)
    builtin = open_slave(fmu100, "builtin")
    builtin.initialize()
    expected = run_steps(builtin, points)

    external = open_slave(fmu100, "external")
    external.initialize()
    steered = run_external(external, points, start=(0.0, 0.0))
    np.testing.assert_allclose(steered, expected, rtol=0, atol=EXTERNAL_TOLERANCE)

    # The inputs really steer: a reference shifted by 0.5 m gives the built-in path
    # shifted by 0.5 m, and not the unshifted run.
    shifted = open_slave(fmu100, "shifted")
    shifted.initialize()
    steered_shifted = run_external(shifted, points, start=(0.5, 0.0))
    builtin_shifted = open_slave(fmu100, "builtin_shifted")
    builtin_shifted.initialize({"path.start_x": 0.5})
    np.testing.assert_allclose(steered_shifted, run_steps(builtin_shifted, points), rtol=0, atol=EXTERNAL_TOLERANCE)
    assert np.max(np.abs(steered_shifted - expected)) > 0.01
