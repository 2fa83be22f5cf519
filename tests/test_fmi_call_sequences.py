"""The FMU as a careless or hostile host calls it (tests/fmi_call_sequences.py), and two
instances stepped from two host threads. Every test takes the FMU of each runtime the build
offers. A longer random run: ``python tests/fmi_call_sequences.py FMU --seeds 500``."""

from __future__ import annotations

import inspect
import math
import threading

import numpy as np
import pytest

import fmi_call_sequences as fcs
from native_host import hostlib
from regionform.fmi.fmu_build import build_fmu
from regionform.fmi.fmu_state import StateLayout, state_to_bytes

CI_SEEDS = range(16)  # about 30 s on 2 cores; the script runs any number
CALLS = 80


def runtimes() -> list[str]:
    """"python", and "native" once build_fmu can build that runtime."""
    return ["python"] + (["native"] if "runtime" in inspect.signature(build_fmu).parameters else [])


@pytest.fixture(scope="module", params=runtimes())
def runtime_fmu(request, fmu9, tmp_path_factory):
    if request.param == "python":
        return fmu9
    return build_fmu(9, tmp_path_factory.mktemp("native") / "native9.fmu", runtime=request.param)


@pytest.fixture(scope="module")
def runtime_dir(runtime_fmu, tmp_path_factory):
    return hostlib.extract_fmu(runtime_fmu, tmp_path_factory.mktemp("unzipped"))


@pytest.fixture(scope="module")
def foreign_blob(tmp_path_factory):
    """A well-formed state of another build (9 robots, another model identifier)."""
    ident = "regionform_n9_0000000000"
    layout = StateLayout(guid="7d0f0c3e-5a4b-4c2e-9f1a-000000000009", model_identifier=ident, n_robots=9, dim=2, dof=2, n_params=2,
                         value_counts=(3, 1, 1))
    state = {"values": [np.zeros(3), np.zeros(1, dtype=np.int32), np.zeros(1, dtype=bool)],
             "phase": "instantiated", "start_time": 0.0, "failed": None, "stale": False, "engine": None}
    path = tmp_path_factory.mktemp("foreign") / "state.bin"
    path.write_bytes(state_to_bytes(state, layout))
    return path


def test_random_call_sequences_keep_the_calling_rules(runtime_dir, foreign_blob):
    problems, outcomes = fcs.run_many(runtime_dir, CI_SEEDS, CALLS, other_blob=foreign_blob, workers=2)
    assert problems == [], "\n".join(problems[:20])
    records = [r for o in outcomes for r in o.records if "status" in r]
    assert len(records) == len(CI_SEEDS) * CALLS
    # The seeds reach what they are meant to: legal steps, every kind of illegal call.
    def count(prefix, expected, status=None):
        return sum(1 for r in records if r["call"].startswith(prefix) and r["expected"] == expected
                   and (status is None or r["status"] == status))
    assert count("doStep", "ok", fcs.OK) > 100
    assert count("doStep", "error") > 50
    for bad in ("pickle", "truncated", "flipped", "foreign", "random"):
        assert count(f"deSerializeFMUstate({bad}", "error") > 0, bad
    assert count("deSerializeFMUstate(", "ok", fcs.OK) > 5  # good blobs restore
    assert count("setFMUstate", "ok", fcs.OK) > 10
    assert any("doStep(nan" in r["call"] or "doStep(inf" in r["call"] for r in records)
    assert any(", 1e+300)" in r["call"] for r in records)
    assert count("reset", "ok", fcs.OK) > 10
    assert all(o.final is not None for o in outcomes)


def test_the_checker_reports_each_kind_of_broken_rule():
    final = [[1.0, 2.0]]

    def outcome(*records, final=final, returncode=0, timed_out=False):
        return fcs.Outcome(7, list(records), final, returncode, "boom", timed_out)

    def call(expected, status, messages=(("ERROR", "why"),)):
        return {"k": 0, "call": "doStep(0.0, 0.01)", "expected": expected, "status": status, "messages": list(messages)}

    assert fcs.check_sequence(outcome(call("ok", fcs.OK, ()), call("error", fcs.ERROR), call("any", fcs.DISCARD)),
                              final) == []
    cases = {
        "legal call answered ERROR": outcome(call("ok", fcs.ERROR)),
        "illegal call answered OK": outcome(call("error", fcs.OK, ())),
        "ERROR without a logged message": outcome(call("any", fcs.ERROR, ())),
        "fmi2Fatal": outcome(call("any", fcs.FATAL)),
        "child exited with -11 at doStep": outcome({"k": 0, "call": "doStep(0.0, 0.01)", "expected": "ok"},
                                                   returncode=-11, final=None),
        "no answer within the time limit": outcome(returncode=None, timed_out=True, final=None),
        "differs from a fresh instance": outcome(final=[[1.0, 2.5]]),
    }
    for message, case in cases.items():
        problems = fcs.check_sequence(case, final)
        assert len(problems) == 1 and message in problems[0], (message, problems)


def test_a_hanging_or_crashing_child_is_reported(tmp_path, monkeypatch):
    def fake_interpreter(name, body):
        script = tmp_path / name
        script.write_text(f"#!/bin/sh\n{body}\n")
        script.chmod(0o755)
        monkeypatch.setattr(fcs.sys, "executable", str(script))

    fake_interpreter("hangs", 'echo \'{"k": 0, "call": "doStep(0.0, 1e+300)", "expected": "error"}\'; sleep 30')
    hung = fcs.run_sequence(tmp_path, 3, 5, timeout=1.0)
    assert hung.timed_out
    assert "no answer within the time limit, last call doStep(0.0, 1e+300)" in fcs.check_sequence(hung, [])[0]
    fake_interpreter("crashes", "kill -SEGV $$")
    crashed = fcs.run_sequence(tmp_path, 3, 5)
    assert crashed.returncode == -11 and "child exited with -11" in fcs.check_sequence(crashed, [])[0]


# ---------------------------------------------------------------------------------- threads


OUTPUTS = ["robot[1].x", "robot[5].vy", "robot[9].y", "V", "min_spacing"]


def test_two_instances_in_two_c_host_threads_equal_one_instance(runtime_dir, tmp_path_factory):
    host = hostlib.build_host(tmp_path_factory.mktemp("host"))
    runs = [hostlib.run_host_process(runtime_dir, 1.0, 0.01, OUTPUTS, options=options,
                                     env=hostlib.clean_environment(), host=host)
            for options in ([], ["--instances", "2", "--threads"])]
    for done in runs:
        assert done.returncode == 0, done.stderr
    single, both = hostlib.parse_rows(runs[0].stdout)[0], hostlib.parse_rows(runs[1].stdout)
    assert single.shape == (101, 1 + len(OUTPUTS))
    np.testing.assert_array_equal(both[0], single)
    np.testing.assert_array_equal(both[1], single)
    assert np.ptp(single[:, 1]) > 1e-3  # the swarm moved


def test_two_instances_in_two_fmpy_threads_equal_one_instance(runtime_fmu, open_slave):
    """Two host threads, each stepping its own instance with its own parameters, at once."""
    gains = (4.0, 9.0)
    alone = []
    for kp in gains:
        handle = open_slave(runtime_fmu, f"alone{kp}")
        alone.append(stepped(handle, kp))
    handles = [open_slave(runtime_fmu, f"thread{kp}") for kp in gains]
    results = [None, None]
    barrier = threading.Barrier(2)

    def work(k):
        barrier.wait()
        results[k] = stepped(handles[k], gains[k])

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    for k in range(2):
        np.testing.assert_array_equal(results[k], alone[k])
    assert not np.array_equal(alone[0], alone[1])  # the two instances really differ


def stepped(handle, kp, steps=60):
    handle.initialize({"controller.kp": kp})
    rows = []
    for k in range(steps):
        handle.fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        rows.append(handle.outputs())
    assert math.isfinite(rows[-1][-3])
    return np.array(rows)



def test_the_documentation_states_the_calling_rules(runtime_fmu):
    import zipfile

    with zipfile.ZipFile(runtime_fmu) as archive:
        page = archive.read("documentation/index.html").decode()
    assert "Calling rules a host can rely on" in page
    for rule in ("GUID must be the one in this FMU", "pass allocateMemory and freeMemory\nboth or neither",
                 "fmi2Terminate only after initialisation", "nothing\nin it is ever executed or imported",
                 "written by another build", "give the same numbers as one instance alone"):
        assert rule in page, rule
