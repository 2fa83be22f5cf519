"""The leader vehicle FMU (C, our own modelDescription) and the [leader] scenario section."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from regionform.errors import ScenarioError
from regionform.scenario.core import load_scenario

SQUARE = {"n_waypoints": 4, "waypoint[1].x": 6.0, "waypoint[2].x": 6.0, "waypoint[2].y": 6.0,
          "waypoint[3].y": 6.0, "waypoint[4].x": 0.0, "waypoint[4].y": 0.0, "speed0": 0.5}


@pytest.fixture(scope="module")
def leader_fmu(tmp_path_factory):
    from regionform.sim.leader_fmu import build_leader_fmu

    return build_leader_fmu(tmp_path_factory.mktemp("leader"))


def test_leader_fmu_is_valid_and_needs_no_python(leader_fmu):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(leader_fmu)) == []
    md = read_model_description(str(leader_fmu))
    assert md.generationTool == "regionform"
    with zipfile.ZipFile(leader_fmu) as z:
        names = z.namelist()
        binary = z.read(f"binaries/linux64/{md.coSimulation.modelIdentifier}.so")
    assert "sources/leader.c" in names and not any("python" in n.lower() for n in names)
    assert b"libpython" not in binary and b"Py_Initialize" not in binary


def test_leader_outputs_are_consistent_derivatives_and_reach_the_waypoints(leader_fmu):
    from fmpy import simulate_fmu

    h = 0.01
    r = simulate_fmu(str(leader_fmu), stop_time=60, output_interval=h, start_values=SQUARE,
                     output=["x", "y", "vx", "vy", "ax", "ay", "waypoint"])
    # velocity is the derivative of position, acceleration that of velocity (central differences
    # away from the waypoint switches, where the turn rate jumps)
    steady = np.ones(len(r), bool)
    steady[[0, -1]] = False
    for k in np.flatnonzero(np.diff(r["waypoint"]) != 0):
        steady[max(k - 2, 0):k + 3] = False
    assert steady.sum() > 0.95 * len(r)
    for pos, vel, acc in (("x", "vx", "ax"), ("y", "vy", "ay")):
        assert np.abs(np.gradient(r[pos], h) - r[vel])[steady].max() < 1e-4
        assert np.abs(np.gradient(r[vel], h) - r[acc])[steady].max() < 1e-3
    # every corner of the square is passed within the acceptance radius, in order, and the loop restarts
    visited = [int(w) for k, w in enumerate(r["waypoint"]) if k == 0 or w != r["waypoint"][k - 1]]
    assert visited[:6] == [1, 2, 3, 4, 1, 2]
    corners = np.array([[6, 0], [6, 6], [0, 6], [0, 0]])
    xy = np.column_stack([r["x"], r["y"]])
    assert all(np.min(np.linalg.norm(xy - c, axis=1)) <= 0.3 + 1e-9 for c in corners)


def test_leader_state_replay_is_bit_identical(leader_fmu):
    from regionform.fmi.fmu_driver import FMUInstance

    leader = FMUInstance(leader_fmu, SQUARE, 0.0, "leader")
    try:
        names = ["x", "y", "vx", "vy", "ax", "ay"]
        for k in range(100):
            leader.do_step(k * 0.05, 0.05)
        blob = leader.fmu.serializeFMUstate(leader.fmu.getFMUstate())
        runs = []
        for _ in range(2):
            leader.fmu.setFMUstate(leader.fmu.deSerializeFMUstate(blob))
            rows = []
            for k in range(100, 300):
                leader.do_step(k * 0.05, 0.05)
                rows.append(leader.get_values(names))
            runs.append(rows)
        assert runs[0] == runs[1] and runs[0][0] != runs[0][-1]
    finally:
        leader.close()


def test_bad_leader_parameter_fails_initialisation_naming_it(leader_fmu):
    from regionform.errors import FMUError
    from regionform.fmi.fmu_driver import FMUInstance

    with pytest.raises(FMUError, match="exitInitializationMode failed: turn_gain: must be > 0, got -1"):
        FMUInstance(leader_fmu, {**SQUARE, "turn_gain": -1.0}, 0.0, "leader")


@pytest.mark.parametrize("override, key, text", [
    ({"leader.waypionts": [[1, 0]]}, "leader.waypionts", "did you mean 'waypoints'"),
    ({"leader.waypoints": []}, "leader.waypoints", "expected 1..16 positions"),
    ({"leader.cruise_speed": -1}, "leader.cruise_speed", "non-negative"),
    ({"leader.loop": "yes"}, "leader.loop", "expected true or false"),
    ({"path": {"kind": "line", "start": [0, 0], "velocity": [1, 0]}}, "path", "leave [path] out"),
])
def test_leader_section_errors_name_the_key(override, key, text):
    with pytest.raises(ScenarioError) as info:
        load_scenario("leader_follow", overrides=override)
    assert info.value.key == key and text in str(info.value)


def test_leader_scenario_starts_at_the_leader_and_round_trips():
    from regionform.scenario.core import parse_scenario

    sc = load_scenario("leader_follow", overrides={"leader.start": [2.0, 1.0]})
    assert np.allclose(sc.path(0.0)[0], [2.0, 1.0]) and np.allclose(sc.initial_positions.mean(axis=0), [2.0, 1.0])
    again = parse_scenario(sc.raw, source="again")
    assert again.raw == sc.raw and again.leader == sc.leader


def test_engine_and_fmu_follow_the_same_leader():
    """The swarm in-process (engine backend) and in its FMU, both coupled to the leader FMU."""
    from regionform.sim.master import simulate

    sc = load_scenario("leader_follow", overrides={"robots.count": 9, "simulation.stop_time": 1.0})
    engine, fmu = simulate(sc, "engine"), simulate(sc, "fmu")
    assert np.array_equal(engine.signals["leader.x"], fmu.signals["leader.x"])
    assert engine.signals["leader.x"][-1] > 0.1
    assert np.abs(engine.positions - fmu.positions).max() < 1e-9
    assert np.abs(engine.metrics["V"] - fmu.metrics["V"]).max() < 1e-9


def test_leader_in_a_c_host_two_instances_threads_replay_and_valgrind(leader_fmu, tmp_path):
    """The leader FMU dlopen-ed by a plain C host (RTLD_LOCAL, no Python anywhere): the same
    numbers as through fmpy, two instances in two threads, a state replay, and valgrind clean."""
    import os
    import subprocess

    from native_host import hostlib

    from regionform.fmi.fmu_driver import FMUInstance
    from regionform.sim.leader_fmu import value_references

    names = ["x", "y", "vx", "vy", "ax", "ay"]
    settings = ["--set", f"{value_references()['x0']}=2.0", "--set", f"{value_references()['heading0']}=90"]
    host = hostlib.build_host(tmp_path / "host")
    threaded = hostlib.parse_rows(_host_ok(hostlib.run_host_process(
        leader_fmu, 4.0, 0.05, names, options=["--instances", "2", "--threads", *settings], host=host)).stdout)
    reference = FMUInstance(leader_fmu, {"x0": 2.0, "heading0": 90.0}, 0.0, "leader")
    try:
        expected = [reference.get_values(names)]
        for k in range(80):
            reference.do_step(k * 0.05, 0.05)
            expected.append(reference.get_values(names))
    finally:
        reference.close()
    for instance in (0, 1):
        assert np.array_equal(threaded[instance][:, 1:], np.array(expected))
    replayed = hostlib.parse_rows(_host_ok(hostlib.run_host_process(
        leader_fmu, 4.0, 0.05, names, options=["--replay", *settings], host=host)).stdout)
    half = len(replayed[1])
    assert half > 10 and np.array_equal(replayed[1], replayed[0][-half:])
    valgrind = "/usr/bin/valgrind"
    if not os.access(valgrind, os.X_OK):
        from fmi_hosts import host_unavailable

        host_unavailable("valgrind is not installed")
    done = hostlib.run_host_process(leader_fmu, 1.0, 0.05, names, options=["--replay", "--instances", "2", *settings],
                                    host=host, prefix=[valgrind, "--error-exitcode=99", "--leak-check=full",
                                                       "--errors-for-leak-kinds=definite,indirect"])
    assert done.returncode == 0, done.stderr[-3000:]


def _host_ok(done):
    assert done.returncode == 0, done.stderr[-3000:]
    return done
