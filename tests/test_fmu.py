"""System tests of the FMU itself, driven through fmpy (issue 3).

The FMU runs the same engine as the in-process backend, so every numerical check here
compares the FMU with an :class:`~regionform.engine.core.Engine` advanced over the same
communication points (a second, independent path through fmpy, pythonfmu or our native
wrapper, the FMU's copy of the package and its parameter mapping), or the FMU with itself
(replays). The FMUs are built once per session by the fixtures in ``conftest.py``.
"""

from __future__ import annotations

import html
import itertools
import math
import re
import zipfile

import numpy as np
import pytest
from conftest import FMI_STATUS, engine_outputs, fmu_is_native, ring_scenario
from fmpy.fmi1 import FMICallException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from regionform.engine.core import Engine, substep_count

H = 0.01  # the FMU's default communication step (DefaultExperiment stepSize)


def run_steps(handle, points):
    """doStep over consecutive communication ``points``; outputs after each step."""
    outs = []
    for t0, t1 in itertools.pairwise(points):
        handle.fmu.doStep(currentCommunicationPoint=float(t0), communicationStepSize=float(t1 - t0))
        outs.append(handle.outputs())
    return np.array(outs)


def run_engine(engine, points):
    outs = []
    for t0, t1 in itertools.pairwise(points):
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
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    # The full validation parses every variable name with a grammar (~20 ms per name, 30 s
    # for the 1,377 variables of 100 robots): run it on the 9-robot build, whose variables
    # are the same apart from the count, and the model-structure checks on the 100-robot one.
    assert validate_fmu(str(fmu9)) == []
    md = read_model_description(str(fmu100), validate=True, validate_model_structure=True)
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert len(outputs) == 4 * 100 + 5
    assert {u.variable.name for u in md.initialUnknowns} == {v.name for v in outputs}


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
        vr, _name, type_, causality, unit, _start, meaning = documented[v.name]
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
    assert any(re.fullmatch(r"resources/regionform_[0-9a-f]+/engine/core\.py", n) for n in names)


def test_fmu_carries_checked_bytecode_of_every_python_source(fmu9):
    """A host unpacks the FMU afresh at every start: the package copy comes with its bytecode
    (this Python's, checked against the source's hash), so it is not compiled at every start."""
    import importlib.util
    import sys

    with zipfile.ZipFile(fmu9) as z:
        names = set(z.namelist())
        sources = sorted(n for n in names if n.startswith("resources/") and n.endswith(".py"))
        assert any(n.endswith("/engine/core.py") for n in sources) and any(n.endswith("/fmi2slave.py") for n in sources)
        for name in sources:
            folder, _, file = name.rpartition("/")
            pyc = z.read(f"{folder}/__pycache__/{file[:-3]}.{sys.implementation.cache_tag}.pyc")
            assert pyc[:4] == importlib.util.MAGIC_NUMBER, name
            assert int.from_bytes(pyc[4:8], "little") == 0b11, name  # hash-based, checked
            assert pyc[8:16] == importlib.util.source_hash(z.read(name)), name


def test_a_run_unpacks_reads_and_instantiates_the_fmu_once(fmu9, monkeypatch):
    import fmpy
    import fmpy.fmi2

    from regionform.fmi import fmu_driver
    from regionform.sim.master import simulate

    calls = {"extract": 0, "read_model_description": 0, "read_variable_index": 0, "instantiate": 0}

    def counted(owner, name):
        original = getattr(owner, name)

        def wrapper(*args, **kwargs):
            calls[name] += 1
            return original(*args, **kwargs)

        monkeypatch.setattr(owner, name, wrapper)

    # a process unpacks each FMU file once (fmu_driver._Extractions): start from none unpacked,
    # whichever test ran fmu9 before
    monkeypatch.setattr(fmu_driver, "_EXTRACTIONS", fmu_driver._Extractions())
    counted(fmpy, "extract")
    counted(fmpy, "read_model_description")
    counted(fmu_driver, "read_variable_index")
    counted(fmpy.fmi2.FMU2Slave, "instantiate")
    result = simulate(ring_scenario(9, **{"simulation.stop_time": 0.05}), "fmu", fmu_path=fmu9)
    assert result.status == "complete" and len(result.time) == 6
    # the description is read once, in one pass (regionform.fmi.fmu_description), not by fmpy's full parse
    assert calls == {"extract": 1, "read_model_description": 0, "read_variable_index": 1, "instantiate": 1}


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
        handle.set({"controller.r": 0.2})
    assert FMI_STATUS[failure.value.status] == expected_error_status(fmu9)
    assert "controller.r is a fixed parameter" in handle.errors()
    assert handle.real("controller.r") == 0.3


def test_divergence_returns_an_error_with_a_message_not_nans(fmu9, open_slave):
    handle = open_slave(fmu9)
    handle.initialize({"robot[1].x0": 20.0, "robot[1].y0": 20.0})  # far robots blow up (measured)
    with pytest.raises(FMICallException) as failure:
        run_steps(handle, grid(0, 10))
    assert FMI_STATUS[failure.value.status] in ("DISCARD", "ERROR")
    assert re.search(r"diverged at t = [0-9.e+-]+ s \(robot 1\)", handle.errors()), handle.messages
    assert np.isfinite(handle.outputs()).all()
    with pytest.raises(FMICallException):  # and it stays failed
        handle.fmu.doStep(currentCommunicationPoint=H, communicationStepSize=H)


# ------------------------------------------------------------------- external reference

def paper_path(t):
    """x_o = (t/2, 2 sin(t/2)) and its first two derivatives, written out anew."""
    return (np.array([t / 2, 2 * math.sin(t / 2)]), np.array([0.5, math.cos(t / 2)]),
            np.array([0.0, -0.5 * math.sin(t / 2)]))


def line_path(t, start=(0.3, -0.2), velocity=(0.6, 0.25)):
    start, velocity = np.asarray(start), np.asarray(velocity)
    return start + velocity * t, velocity, np.zeros(2)


def run_external(handle, points, reference):
    """Step with reference.use_external on, the inputs set from ``reference(t)`` at each point."""
    handle.set({"reference.use_external": True})
    outs = []
    for t0, t1 in itertools.pairwise(points):
        p, v, a = reference(float(t0))
        handle.set({"reference.x": p[0], "reference.y": p[1], "reference.vx": v[0], "reference.vy": v[1],
                    "reference.ax": a[0], "reference.ay": a[1]})
        handle.fmu.doStep(currentCommunicationPoint=float(t0), communicationStepSize=float(t1 - t0))
        outs.append(handle.outputs())
    return np.array(outs)


def positions(outputs):
    return outputs[:, :-3].reshape(len(outputs), -1, 4)[:, :, :2]


def test_external_reference_with_exact_extrapolation_equals_the_builtin_path(fmu100, open_slave):
    # Over a step the FMU extrapolates x_o + v dt + a dt^2/2: exact for a straight line,
    # so steering from outside must give the built-in line path to round-off.
    points = grid(0, 30)
    builtin = open_slave(fmu100, "builtin_line")
    builtin.initialize({"path.kind": 3, "path.start_x": 0.3, "path.start_y": -0.2,
                        "path.velocity_x": 0.6, "path.velocity_y": 0.25})
    expected = run_steps(builtin, points)
    external = open_slave(fmu100, "external_line")
    external.initialize()  # its built-in path is the paper's: only the inputs make it a line
    np.testing.assert_allclose(run_external(external, points, line_path), expected, rtol=0, atol=1e-9)


# The paper path's third derivative is (0, -cos(t/2)/4), |x'''| <= 1/4. Within a step the
# extrapolated reference acceleration lags the true one by |x'''| dt, on average
# |x'''| h/2 = 1.25e-3 m/s^2 at h = 0.01 s (the position and velocity errors, h^3/24 and
# h^2/8, are far smaller). The velocity loop (Ks/m = 10 1/s) turns that into a velocity
# offset of about 1.25e-3 / 10 = 1.25e-4 m/s, and a robot inside the region feels no
# position feedback, so its position drifts by that offset times t: 6e-5 m after 0.5 s
# (measured: 5.4e-5 m; 3.5e-5 m at h = 0.005 s). 2e-4 m allows a factor 3.
EXTERNAL_POSITION_TOLERANCE = 2e-4


def test_external_reference_following_the_paper_path(fmu100, open_slave):
    points = grid(0, 50)
    builtin = open_slave(fmu100, "builtin")
    builtin.initialize()
    expected = run_steps(builtin, points)
    external = open_slave(fmu100, "external")
    external.initialize({"path.kind": 2, "path.position_x": 5.0})  # a static path far away: inputs only
    steered = run_external(external, points, paper_path)
    difference = np.abs(positions(steered) - positions(expected))
    assert difference.max() <= EXTERNAL_POSITION_TOLERANCE
    assert difference.max() > 1e-7  # the extrapolation is visible: the inputs were not ignored
