"""Campaigns: sweep files, and runs on a real dask scheduler and workers started as subprocesses."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from conftest import BOUNDED, dask_environment, start_scheduler, start_workers, stop_process
from regionform.campaign import sweep as campaign
from regionform.cli import main
from regionform.errors import ParameterError, ScenarioError

REPO = Path(__file__).resolve().parent.parent
RING = REPO / "scenarios" / "ring.toml"
TINY = f"""
base = "{RING}"
[fixed]
"simulation.stop_time" = 0.5
"simulation.step" = 5e-3
[grid]
"controller.kp" = [5.0, 10.0]
"robots.count" = [9, 16]
"""

SIX_LONG_RUNS = f"""
base = "{RING}"
[grid]
"controller.kp" = [5.0, 10.0, 20.0]
"robots.count" = [49, 64]
"""  # the ring's own 20 s at 1 ms steps: ~0.2 s a run once compiled, long beside the ~1 ms a test
# takes from reading the journal to a signal (TINY's runs take ~6 ms)


def write(tmp_path, text, name="sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def comparable(frame):
    """A summary without what legitimately differs between two executions of the same runs."""
    return frame.drop(columns=["wall_time"]).sort_values("run_id").reset_index(drop=True)


def journal(out) -> list[dict]:
    path = Path(out) / "runs.log"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


# ----------------------------------------------------------------------------- sweep files

def test_grid_is_full_factorial_and_cases_are_appended(tmp_path):
    sweep = campaign.load_sweep(write(tmp_path, TINY + '[[cases]]\n"controller.kij" = 50.0\n"robots.count" = 4\n'))
    assert sweep.varied_keys == ("controller.kp", "robots.count", "controller.kij")
    grid = [(r.varied["controller.kp"], r.varied["robots.count"]) for r in sweep.runs[:4]]
    assert grid == [(5.0, 9), (5.0, 16), (10.0, 9), (10.0, 16)]
    case = sweep.runs[4]
    # values a case does not set are the base's, read from the validated scenario
    assert case.varied == {"controller.kp": 10.0, "robots.count": 4, "controller.kij": 50.0}
    assert case.raw["controller"]["kij"] == 50.0 and case.raw["simulation"]["stop_time"] == 0.5
    assert all(r.raw["controller"]["kij"] == 25.0 for r in sweep.runs[:4])
    assert len({r.run_id("engine") for r in sweep.runs}) == 5


def test_run_ids_are_stable_and_depend_on_the_scenario_only(tmp_path):
    a = campaign.load_sweep(write(tmp_path, TINY, "a.toml"))
    # the same runs written differently: other key order, an int where a float was, base by name
    b = campaign.load_sweep(write(tmp_path, """
base = "ring"
[fixed]
"simulation.step" = 0.005
"simulation.stop_time" = 0.5
[grid]
"robots.count" = [9, 16]
"controller.kp" = [5, 10]
""", "b.toml"))
    assert {r.run_id("engine") for r in a.runs} == {r.run_id("engine") for r in b.runs}
    assert {r.run_id("engine") for r in a.runs}.isdisjoint(r.run_id("fmu") for r in a.runs)
    assert a.runs[0].run_id("engine") == campaign.load_sweep(tmp_path / "a.toml").runs[0].run_id("engine")


def test_duplicate_runs_are_run_once(tmp_path):
    sweep = campaign.load_sweep(write(tmp_path, TINY + '[[cases]]\n"controller.kp" = 5.0\n"robots.count" = 9\n'))
    assert len(sweep.runs) == 4 and "same scenario as run 1" in sweep.warnings[0]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 2**32), low=st.floats(0.5, 50), width=st.floats(0, 50),
       ilow=st.integers(0, 50), iwidth=st.integers(0, 20))
def test_random_samples_lie_in_their_ranges_and_repeat_with_the_seed(n, seed, low, width, ilow, iwidth):
    spec = {"n": n, "seed": seed, "ranges": {"controller.kp": [low, low + width], "robots.seed": [ilow, ilow + iwidth],
                                             "controller.alpha": {"low": low, "high": low + width, "log": True}}}
    samples = campaign._random_samples(spec, "<test>")
    assert samples == campaign._random_samples(spec, "<test>") and len(samples) == n
    kp = np.array([s["controller.kp"] for s in samples])
    alpha = np.array([s["controller.alpha"] for s in samples])
    seeds = [s["robots.seed"] for s in samples]
    assert np.all((kp >= low) & (kp <= low + width))
    assert np.all((alpha >= low * (1 - 1e-12)) & (alpha <= (low + width) * (1 + 1e-12)))
    assert all(isinstance(v, int) and ilow <= v <= ilow + iwidth for v in seeds)


def test_random_is_crossed_with_the_grid(tmp_path):
    text = TINY + '[random]\nn = 3\nseed = 4\n[random.ranges]\n"controller.kij" = [20.0, 40.0]\n'
    sweep = campaign.load_sweep(write(tmp_path, text))
    assert len(sweep.runs) == 12
    kij = [r.varied["controller.kij"] for r in sweep.runs]
    assert kij[:3] == kij[3:6] and len(set(kij[:3])) == 3 and all(20 <= k <= 40 for k in kij)


@pytest.mark.parametrize("text, key, hint", [
    ('nmae = "x"\n' + TINY, "nmae", "name"),  # a misspelled section: tests/test_usability.py
    (TINY.replace('"controller.kp" =', '"controller.kpp" ='), "grid.controller.kpp", "kp"),
    (TINY.replace('"simulation.step"', '"simulation.stpe"'), "fixed.simulation.stpe", "step"),
    (TINY + '[random]\nn = 2\n[random.ranges]\n"controller.kj" = [1.0, 2.0]\n', "random.ranges.controller.kj", "kij"),
    (TINY + '[[cases]]\n"robot.count" = 4\n', "cases[1].robot.count", "robots"),
    (TINY + '[random]\nn = 2\nsed = 3\n', "random.sed", "seed"),
])
def test_unknown_keys_are_named_with_a_did_you_mean(tmp_path, text, key, hint):
    with pytest.raises(ScenarioError) as err:
        campaign.load_sweep(write(tmp_path, text))
    assert err.value.key == key and f"did you mean '{hint}'" in str(err.value)


@pytest.mark.parametrize("text, key, words", [
    (TINY.replace("[5.0, 10.0]", "[5.0, -1.0]"), "grid.controller.kp", "run 3"),
    (TINY.replace("[5.0, 10.0]", "[]"), "grid.controller.kp", "non-empty"),
    (TINY + '[random]\nn = 0\n[random.ranges]\n"controller.kij" = [1.0, 2.0]\n', "random.n", "whole number"),
    (TINY + '[random]\nn = 2\n[random.ranges]\n"controller.kij" = [3.0, 2.0]\n', "random.ranges.controller.kij", "low"),
    (TINY.replace(f'base = "{RING}"', 'base = "nowhere.toml"'), "base", "no such scenario file"),
    (TINY + '[[cases]]\n"controller.rN" = 0.1\n', "cases[1].controller.rN", "must exceed r"),
])
def test_bad_values_are_caught_before_any_run(tmp_path, text, key, words):
    with pytest.raises(ScenarioError) as err:
        campaign.load_sweep(write(tmp_path, text))
    assert err.value.key == key and words in str(err.value)


@pytest.mark.parametrize("text", [TINY.replace("[grid]", "[gird]"), "base = ", TINY.replace("[5.0, 10.0]", "[-5.0]"),
                                  'base = "ring"\n'])
def test_bad_sweep_files_exit_2_with_one_line(tmp_path, capsys, text):
    out = tmp_path / "out"
    assert main(["campaign", str(write(tmp_path, text)), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("regionform: ")
    assert not out.exists()  # nothing ran


def test_bad_arguments_are_parameter_errors(tmp_path):
    sweep = write(tmp_path, TINY)
    with pytest.raises(ParameterError, match="did you mean 'workers'") as err:
        campaign.run(sweep, out=tmp_path / "o", worker=2)
    assert err.value.key == "worker"
    with pytest.raises(ParameterError) as err:
        campaign.run(sweep, out=tmp_path / "o", backend="engin")
    assert err.value.key == "backend" and "did you mean 'engine'" in str(err.value)
    with pytest.raises(ParameterError) as err:
        campaign.run(sweep, out=tmp_path / "o", workers=0)
    assert err.value.key == "workers"


def test_a_failed_run_does_not_stop_the_campaign_and_is_retried(tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    import regionform.sim.master

    real = regionform.sim.master.simulate

    def flaky(scenario, *args, **kwargs):  # fails for one gain only
        if scenario.kp == 10.0 and scenario.n_robots == 16:
            raise RuntimeError("injected\nfailure")
        return real(scenario, *args, **kwargs)

    monkeypatch.setattr(regionform.sim.master, "simulate", flaky)
    sweep = write(tmp_path, TINY)
    out = tmp_path / "out"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False) as cluster, Client(cluster) as client:
        frame = campaign.run(sweep, client=client, out=out)
        assert list(frame["status"]) == ["complete", "complete", "complete", "failed"]
        assert frame["error"].iloc[3] == "RuntimeError: injected failure" and np.isnan(frame["V_final"].iloc[3])
        on_disk = pd.read_csv(out / "summary.csv")
        assert list(on_disk["status"]) == list(frame["status"])
        assert len(list((out / "runs").iterdir())) == 3  # a failed run leaves no folder
        monkeypatch.setattr(regionform.sim.master, "simulate", real)
        again = campaign.run(sweep, client=client, out=out)
    assert list(again["status"]) == ["complete"] * 4
    starts = [e["run_id"] for e in journal(out) if e["event"] == "start"]
    assert len(starts) == 5 and starts[-1] == frame["run_id"].iloc[3]  # only the failed run ran again
    for name in ("controller.kp", "robots.count"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 1000


def test_summary_matches_each_run_folder_and_a_direct_simulation(tmp_path):
    """An independent computation: the same scenario simulated here, without dask."""
    from distributed import Client, LocalCluster

    from regionform.sim.master import simulate
    from regionform.scenario.core import load_scenario

    sweep = campaign.load_sweep(write(tmp_path, TINY))
    out = tmp_path / "out"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False) as cluster, Client(cluster) as client:
        frame = campaign.run(sweep, client=client, out=out, figures=False)
    row = frame.iloc[1]
    direct = simulate(load_scenario(RING, overrides=sweep.runs[1].overrides), "engine")
    table = np.loadtxt(out / "runs" / row["run_id"] / "result.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(table, direct.table())
    expected = direct.summary()
    for metric in ("final_max_violation", "final_min_spacing", "V_initial", "V_final", "final_n_inside"):
        assert row[metric] == expected[metric]
    assert json.loads((out / "runs" / row["run_id"] / "summary.json").read_text())["run_id"] == row["run_id"]


# ----------------------------------------------------------------------------- a real scheduler and workers

@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``dask scheduler`` on a free port of 127.0.0.1 and ``dask worker`` with 2 processes of 1 thread."""
    from distributed import Client

    folder = tmp_path_factory.mktemp("dask")
    processes = []
    try:
        scheduler, address = start_scheduler(folder)
        processes.append(scheduler)
        assert address.startswith("tcp://127.0.0.1:")
        processes.append(start_workers(address, folder))
        with Client(address, timeout=BOUNDED) as client:
            client.wait_for_workers(2, timeout=BOUNDED)
            yield client
    finally:
        for process in reversed(processes):
            stop_process(process)


def test_a_cluster_gives_the_summary_of_a_local_run(tmp_path, cluster):
    sweep = write(tmp_path, TINY)
    remote = campaign.run(sweep, client=cluster, out=tmp_path / "remote")
    local = campaign.run(sweep, out=tmp_path / "local", workers=2)
    assert len(remote) == 4 and set(remote["status"]) == {"complete"}
    pd.testing.assert_frame_equal(comparable(remote), comparable(local))
    workers = {e["worker"] for e in journal(tmp_path / "remote") if e["event"] == "finish"}
    assert workers <= set(cluster.scheduler_info()["workers"])  # the runs really ran on the cluster
    on_disk = pd.read_csv(tmp_path / "remote" / "summary.csv")
    assert list(on_disk["run_id"]) == list(remote["run_id"])


def test_the_scheduler_address_works_from_the_command_line(tmp_path, cluster):
    address = cluster.scheduler.address
    out = tmp_path / "out"
    code = main(["campaign", str(write(tmp_path, TINY)), "--out", str(out), "--scheduler", address, "--quiet",
                 "--no-figures"])
    assert code == 0 and len(pd.read_csv(out / "summary.csv")) == 4


def test_an_interrupted_campaign_resumes_without_recomputing(tmp_path):
    """Ctrl-C (SIGINT) on the command line, then the same command again."""
    sweep = write(tmp_path, SIX_LONG_RUNS)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "regionform.cli", "campaign", str(sweep), "--out", str(out), "--workers", "2",
               "--quiet", "--no-figures"]
    process = subprocess.Popen(command, env=dask_environment(), cwd=tmp_path, start_new_session=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + BOUNDED
        while not any(e["event"] == "finish" for e in journal(out)):
            assert time.monotonic() < deadline and process.poll() is None, "no run finished"
            time.sleep(0.05)
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=BOUNDED)
    finally:
        stop_process(process)
    finished = {e["run_id"] for e in journal(out) if e["event"] == "finish"}
    assert process.returncode == 3 and "interrupted" in err, err
    summary = pd.read_csv(out / "summary.csv")
    folders = {p.name for p in (out / "runs").iterdir() if not p.name.startswith(".")}
    kept = summary[summary["status"] != "not run"]
    assert len(summary) == 6 and 1 <= len(kept) < 6 and set(kept["run_id"]) == folders  # consistent with the disk
    mtimes = {rid: (out / "runs" / rid / "summary.json").stat().st_mtime_ns for rid in folders}
    events_before = len(journal(out))

    assert main(["campaign", str(sweep), "--out", str(out), "--workers", "2", "--quiet", "--no-figures"]) == 0
    after = journal(out)[events_before:]
    rerun = {e["run_id"] for e in after if e["event"] == "start"}
    assert rerun.isdisjoint(folders) and rerun.isdisjoint(finished)  # nothing that finished ran again
    assert all((out / "runs" / rid / "summary.json").stat().st_mtime_ns == t for rid, t in mtimes.items())
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 6 and set(summary["status"]) == {"complete"}


def _campaign_with_a_worker_killed(tmp_path, cluster, out):
    """Run SIX_LONG_RUNS on ``cluster`` and SIGKILL a worker that the journal shows in a run."""
    sweep = write(tmp_path, SIX_LONG_RUNS)
    result, problem = {}, []

    def go():
        try:
            result["frame"] = campaign.run(sweep, client=cluster, out=out, figures=False)
        except BaseException as exc:  # handed to the test thread
            problem.append(exc)

    thread = threading.Thread(target=go)
    thread.start()
    victim = None
    deadline = time.monotonic() + BOUNDED
    while victim is None:  # kill a worker in the middle of a run, not between runs
        assert time.monotonic() < deadline, "no run started"
        time.sleep(0.02)
        started = {e["run_id"]: e["pid"] for e in journal(out) if e["event"] == "start"}
        done = {e["run_id"] for e in journal(out) if e["event"] == "finish"}
        busy = [pid for rid, pid in started.items() if rid not in done]
        victim = busy[0] if busy else None
    os.kill(victim, signal.SIGKILL)
    thread.join(timeout=4 * BOUNDED)
    assert not thread.is_alive() and not problem, problem
    return result["frame"], victim


def test_dask_client_info_logs_stay_quiet_while_a_campaign_runs(tmp_path, cluster, monkeypatch):
    """dask's client logs a lost connection at INFO with a traceback (distributed.batched); a
    campaign reports in its own lines, so nothing below WARNING is emitted while it runs, and
    the logger's level is the user's again afterwards."""
    import logging

    from distributed import wait as dask_wait

    emitted = []

    class Collect(logging.Handler):
        def emit(self, record):
            emitted.append(record)

    def noisy_wait(*args, **kwargs):
        try:
            raise ConnectionError("the scheduler went away")
        except ConnectionError:
            logging.getLogger("distributed.batched").info("Batched Comm Closed", exc_info=True)
        logging.getLogger("distributed.batched").warning("a warning still shows")
        return dask_wait(*args, **kwargs)

    monkeypatch.setattr("distributed.wait", noisy_wait)
    collect = Collect()
    logging.getLogger("distributed.batched").addHandler(collect)
    before = logging.getLogger("distributed").level
    try:
        frame = campaign.run(write(tmp_path, TINY), client=cluster, out=tmp_path / "out", figures=False)
    finally:
        logging.getLogger("distributed.batched").removeHandler(collect)
    assert len(frame) == 4 and set(frame["status"]) == {"complete"}
    messages = {record.getMessage() for record in emitted}
    assert messages == {"a warning still shows"}  # the INFO and its traceback were never emitted
    assert logging.getLogger("distributed").level == before


def test_killing_a_worker_still_gives_every_run_exactly_once(tmp_path, cluster):
    """Last of the cluster tests: its nanny restarts the killed worker, but later tests need not care.

    A run may still end between the journal's read and the kill; then that campaign proves
    nothing about an interrupted run, and it is done again (a new folder), at most three times."""
    pids = cluster.run(os.getpid)  # worker address -> pid
    for attempt in range(3):
        out = tmp_path / f"out{attempt}"
        frame, victim = _campaign_with_a_worker_killed(tmp_path, cluster, out)
        events = journal(out)
        assert victim in pids.values()
        assert len(frame) == 6 and frame["run_id"].is_unique and set(frame["status"]) == {"complete"}
        finishes = [e["run_id"] for e in events if e["event"] == "finish"]
        assert sorted(finishes) == sorted(frame["run_id"])  # each run computed to the end exactly once
        assert {p.name for p in (out / "runs").iterdir() if not p.name.startswith(".")} == set(frame["run_id"])
        cluster.wait_for_workers(2, timeout=BOUNDED)
        interrupted = {e["run_id"] for e in events if e["event"] == "start" and e["pid"] == victim} - {
            e["run_id"] for e in events if e["event"] == "finish" and e["pid"] == victim}
        if interrupted:  # the killed worker really was in the middle of a run ...
            break
        pids = cluster.run(os.getpid)  # the nanny's new worker
    assert interrupted, "in three campaigns, every kill came just after the run had ended"
    for rid in interrupted:  # ... which another worker ran again
        assert any(e["event"] == "finish" and e["run_id"] == rid and e["pid"] != victim for e in events)


def test_an_attempt_that_loses_the_race_is_journalled_as_a_duplicate(tmp_path, monkeypatch):
    """dask runs a task at least once: a second attempt may overlap the first (a worker taken for
    dead while it still runs). The run is stored once, and only the stored attempt says "finish"."""
    import regionform.sim.master

    sweep = campaign.load_sweep(write(tmp_path, TINY))
    spec = sweep.runs[0]
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    task = {"run_id": "r0", "raw": spec.raw, "source": sweep.base, "base_dir": sweep.base_dir, "out": str(out),
            "backend": "engine", "fmu_dir": str(tmp_path / "fmus"), "overrides": spec.overrides}
    real = regionform.sim.master.simulate
    overlapped = []

    def overlapping(scenario, *args, **kwargs):  # the other attempt starts and stores the run meanwhile
        if not overlapped:
            overlapped.append(None)
            overlapped[0] = campaign.execute_run(dict(task))
        return real(scenario, *args, **kwargs)

    monkeypatch.setattr(regionform.sim.master, "simulate", overlapping)
    first = campaign.execute_run(dict(task))
    assert first["status"] == overlapped[0]["status"] == "complete", (first, overlapped)
    assert [e["event"] for e in journal(out)] == ["start", "start", "finish", "duplicate"]
    assert [p.name for p in (out / "runs").iterdir()] == ["r0"]  # no staging folder left behind
