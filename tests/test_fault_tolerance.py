"""Faults a batch user meets: ``regionform run`` killed at any moment, the dask scheduler lost
in the middle of a campaign, progress written into a log file instead of a terminal.

Everything runs as a real process, as a user would start it.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from conftest import BOUNDED, start_scheduler, start_workers, stop_process
from regionform.sim.result_folder import RUN_FILES, ResultSet
from test_reliability import cli_env, edit

REPO = Path(__file__).resolve().parent.parent
TIMEOUT = 300  # a safety net for hung subprocesses, never a measurement

def scenario_text(kp: str) -> str:
    """test_reliability's 9-robot ring, 0.3 s, with gain ``kp``."""
    return edit(("kp = 10.0", f"kp = {kp}"), ("stop_time = 0.5", "stop_time = 0.3"))


def environment() -> dict:
    return cli_env()  # the numpy kernel: no numba compilation per process, what is tested is the files


def regionform(*args) -> list[str]:
    return [sys.executable, "-m", "regionform.cli", *map(str, args)]


def fingerprint(folder: Path) -> dict:
    """What identifies a result set: the bytes of each file (summary.json without its wall time)."""
    found = {}
    for name in RUN_FILES:
        path = folder / name
        if path.exists():
            data = path.read_bytes()
            if name == "summary.json":
                summary = json.loads(data)
                summary.pop("wall_time")
                data = json.dumps(summary, sort_keys=True).encode()
            found[name] = hashlib.sha256(data).hexdigest()
    return found


def leftovers(parent: Path, out: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{out.name}."))


@pytest.fixture(scope="module")
def two_sets(tmp_path_factory):
    """Scenarios ``old.toml`` (kp 10) and ``new.toml`` (kp 20), each run once to the end: their
    fingerprints, and when (seconds after its start) the run of new.toml began staging its files,
    put them in place and ended: the kills are spread over those moments."""
    root = tmp_path_factory.mktemp("sets")
    sets, moments = {}, {}
    for name, kp in (("old", "10.0"), ("new", "20.0")):
        (root / f"{name}.toml").write_text(scenario_text(kp))
        out = root / f"ref_{name}"
        started = time.monotonic()
        proc = subprocess.Popen(regionform("run", root / f"{name}.toml", "--out", out, "--backend", "engine",
                                           "--quiet"), cwd=root, env=environment())
        while proc.poll() is None:
            if "staging" not in moments and leftovers(root, out):
                moments["staging"] = time.monotonic() - started
            if "commit" not in moments and out.exists():
                moments["commit"] = time.monotonic() - started
            time.sleep(0.002)
        assert proc.wait(timeout=TIMEOUT) == 0
        moments["end"] = time.monotonic() - started
        sets[name] = fingerprint(out)
        assert set(sets[name]) == set(RUN_FILES)
    assert all(sets["old"][n] != sets["new"][n] for n in RUN_FILES)  # every file tells the two sets apart
    print(f"\nrun of new.toml: {moments}")
    return root, sets, moments


def _start_from_old_set(root: Path, out: Path) -> None:
    import shutil

    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(root / "ref_old", out)
    (out / "notes.txt").write_text("the user's own file\n")
    (out / "own").mkdir()
    (out / "own" / "data.csv").write_text("1,2\n")


def test_sigkill_at_random_moments_leaves_the_old_set_or_the_new_one(two_sets, tmp_path):
    """Half the kills at a random time of a run's life, half once the run has begun writing."""
    root, sets, moments = two_sets
    writing = moments.get("commit", moments["end"]) - moments.get("staging", 0.0)
    out = tmp_path / "out"
    rng = random.Random(17)
    seen = {"old": 0, "new": 0}
    for attempt in range(8):
        _start_from_old_set(root, out)
        before = {p.name for p in tmp_path.iterdir()}
        inode = (out / "result.csv").stat().st_ino
        proc = subprocess.Popen(regionform("run", root / "new.toml", "--out", out, "--backend", "engine", "--quiet"),
                                cwd=tmp_path, env=environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            if attempt % 2:
                time.sleep(rng.uniform(0.0, moments["end"]))
            else:  # wait until it writes (anything new beside out, or a new result.csv), then a little more
                deadline = time.monotonic() + TIMEOUT
                while ({p.name for p in tmp_path.iterdir()} == before and (out / "result.csv").stat().st_ino == inode
                       and proc.poll() is None):
                    assert time.monotonic() < deadline
                    time.sleep(0.002)
                time.sleep(rng.uniform(0.0, 1.3 * writing))  # most before the set is in place, some after
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.wait(timeout=TIMEOUT)
        found = fingerprint(out)
        which = [name for name, fp in sets.items() if fp == found]
        assert which, f"attempt {attempt}: a mixed set {found} (old {sets['old']}, new {sets['new']})"
        seen[which[0]] += 1
        assert (out / "notes.txt").read_text() == "the user's own file\n"
        assert (out / "own" / "data.csv").read_text() == "1,2\n"
    print(f"\nafter SIGKILL: {seen}")
    # the next run clears what killed runs left beside the folder and puts the new set in place
    subprocess.run(regionform("run", root / "new.toml", "--out", out, "--backend", "engine", "--quiet"),
                   cwd=tmp_path, env=environment(), check=True, timeout=TIMEOUT)
    assert fingerprint(out) == sets["new"]
    assert leftovers(tmp_path, out) == []
    assert (out / "notes.txt").read_text() == "the user's own file\n"


def test_a_rerun_replaces_only_regionform_files_and_drops_figures_it_did_not_write(two_sets, tmp_path):
    root, sets, _ = two_sets
    out = tmp_path / "out"
    _start_from_old_set(root, out)
    (out / "animation.gif").write_bytes(b"GIF89a made by regionform animate")
    os.symlink("notes.txt", out / "link")
    os.chmod(out, 0o750)
    notes_inode = (out / "notes.txt").stat().st_ino
    subprocess.run(regionform("run", root / "new.toml", "--out", out, "--backend", "engine", "--quiet",
                              "--no-figures"), cwd=tmp_path, env=environment(), check=True, timeout=TIMEOUT)
    expected = {n: sets["new"][n] for n in ("result.csv", "summary.json")}
    assert fingerprint(out) == expected  # the old figures went with the old set
    assert sorted(p.name for p in out.iterdir()) == ["animation.gif", "link", "notes.txt", "own", "result.csv",
                                                     "summary.json"]
    assert (out / "notes.txt").stat().st_ino == notes_inode  # the same file, not a copy
    assert os.readlink(out / "link") == "notes.txt" and (out / "own" / "data.csv").read_text() == "1,2\n"
    assert (out / "animation.gif").read_bytes() == b"GIF89a made by regionform animate"
    assert os.stat(out).st_mode & 0o777 == 0o750
    assert leftovers(tmp_path, out) == []


def test_stale_staging_of_a_dead_run_is_removed_and_a_live_one_kept(tmp_path):
    out = tmp_path / "out"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".out.staging-{dead.pid}-0123abcd"
    live = tmp_path / f".out.staging-{os.getppid()}-0123abcd"  # pytest's parent: alive, not this process
    other = tmp_path / f".other.staging-{dead.pid}-0123abcd"  # another folder's: not ours to touch
    for folder in (stale, live, other):
        folder.mkdir()
        (folder / "result.csv").write_text("x\n")
    with ResultSet(out) as files:
        files.path("result.csv").write_text("time\n0\n")
        files.commit()
    assert (out / "result.csv").read_text() == "time\n0\n"
    assert not stale.exists() and live.exists() and other.exists()


def test_an_old_set_left_aside_is_put_back_before_anything_else(tmp_path):
    """Without an atomic exchange the old folder is renamed aside first; a run killed right then
    leaves no OUT, and the next run restores the old set before staging its own."""
    out = tmp_path / "out"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    aside = tmp_path / f".out.replaced-{dead.pid}-0123abcd"
    aside.mkdir()
    (aside / "result.csv").write_text("old\n")
    (aside / "notes.txt").write_text("mine\n")
    with pytest.raises(RuntimeError):
        with ResultSet(out) as files:
            assert (out / "result.csv").read_text() == "old\n" and not aside.exists()
            files.path("result.csv").write_text("new\n")
            raise RuntimeError("the run fails before its commit")
    assert (out / "result.csv").read_text() == "old\n" and (out / "notes.txt").read_text() == "mine\n"
    assert leftovers(tmp_path, out) == []


def test_the_rename_fallback_gives_the_same_folder(tmp_path, monkeypatch):
    import regionform.sim.result_folder as rf

    monkeypatch.setattr(rf, "_exchange", lambda a, b: False)  # a system without RENAME_EXCHANGE
    out = tmp_path / "out"
    out.mkdir()
    (out / "result.csv").write_text("old\n")
    (out / "metrics.png").write_text("old figure\n")
    (out / "notes.txt").write_text("mine\n")
    with ResultSet(out) as files:
        files.path("result.csv").write_text("new\n")
        files.commit()
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "result.csv"]
    assert (out / "result.csv").read_text() == "new\n" and leftovers(tmp_path, out) == []


def test_a_read_only_parent_stages_inside_the_folder(tmp_path, monkeypatch):
    """A writable OUT in a folder the user may not write: staged inside OUT, files renamed one by one."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "result.csv").write_text("old\n")
    (out / "snapshots.png").write_text("old figure\n")
    (out / "notes.txt").write_text("mine\n")
    real_mkdir = os.mkdir

    def mkdir(path, *args, **kwargs):  # the tests run as root, who may write anywhere
        if Path(path).parent == tmp_path:
            raise PermissionError(13, "Permission denied", str(path))
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(os, "mkdir", mkdir)
    with ResultSet(out) as files:
        assert files.path("result.csv").parent.parent == out
        files.path("result.csv").write_text("new\n")
        files.path("summary.json").write_text("{}\n")
        files.commit()
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "result.csv", "summary.json"]
    assert (out / "result.csv").read_text() == "new\n" and leftovers(tmp_path, out) == []


# ----------------------------------------------------------------------------- campaigns

SWEEP = f"""\
name = "sw"
base = "{REPO / 'scenarios' / 'ring.toml'}"
[fixed]
"simulation.stop_time" = 0.5
"simulation.step" = 5e-3
[grid]
"controller.kp" = [5.0, 10.0, 20.0]
"robots.count" = [9, 16]
"""


def journal(out: Path) -> list[dict]:
    path = out / "runs.log"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_a_lost_scheduler_is_one_line_exit_5_and_the_same_command_resumes(tmp_path):
    """A real ``dask scheduler`` SIGKILLed once a run has finished; then a new one at the same address."""
    # 5 s runs (~0.4 s each on the numpy path): the other five cannot all end in the ~50 ms
    # between the first "finish" and the kill, as SWEEP's 0.5 s runs (~40 ms) might
    (tmp_path / "sweep.toml").write_text(SWEEP.replace('"simulation.stop_time" = 0.5', '"simulation.stop_time" = 5.0'))
    out = tmp_path / "out"
    port = free_port()
    scheduler, address = start_scheduler(tmp_path, port)
    workers = start_workers(address, tmp_path, REGIONFORM_KERNEL="numpy")
    arguments = ["campaign", "sweep.toml", "--out", "out", "--scheduler", address, "--no-figures", "--quiet"]
    try:
        proc = subprocess.Popen(regionform(*arguments), cwd=tmp_path, env=environment(), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + BOUNDED
        while not any(e["event"] == "finish" for e in journal(out)):
            assert time.monotonic() < deadline and proc.poll() is None, "no run finished"
            time.sleep(0.05)
        os.killpg(scheduler.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=BOUNDED)
    finally:
        stop_process(scheduler)
        stop_process(workers)  # a run still going on a worker is cut short: it has no folder
    lines = err.splitlines()
    assert proc.returncode == 5 and len(lines) == 1 and "Traceback" not in err, err
    found = re.fullmatch(r"regionform: lost the dask scheduler at (\S+): (\d+) of 6 runs finished and are kept in "
                         r"out \(summary.csv marks the other (\d+) 'not run'\); once the scheduler is back, resume "
                         r"with the same command: regionform (.*)", lines[0])
    assert found, lines[0]
    assert found.group(1) == address and int(found.group(2)) + int(found.group(3)) == 6
    assert found.group(4) == " ".join(arguments)
    folders = {p.name for p in (out / "runs").iterdir() if not p.name.startswith(".")}
    summary = pd.read_csv(out / "summary.csv")
    kept = summary[summary["status"] != "not run"]
    assert len(summary) == 6 and set(kept["status"]) == {"complete"}
    assert set(kept["run_id"]) <= folders and len(kept) <= int(found.group(2)) <= len(folders) < 6
    assert summary.loc[summary["status"] == "not run", "V_final"].isna().all()
    before = len(journal(out))

    scheduler, again = start_scheduler(tmp_path, port)  # the scheduler is back, at the same address
    workers = start_workers(again, tmp_path, REGIONFORM_KERNEL="numpy")
    try:
        assert again == address
        resumed = subprocess.run(regionform(*arguments), cwd=tmp_path, env=environment(), capture_output=True,
                                 text=True, timeout=4 * BOUNDED)
    finally:
        stop_process(scheduler)
        stop_process(workers)
    assert resumed.returncode == 0, resumed.stderr
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 6 and set(summary["status"]) == {"complete"} and summary["run_id"].is_unique
    events = journal(out)
    assert not {e["run_id"] for e in events[before:] if e["event"] == "start"} & folders  # kept runs not redone
    finishes = [e["run_id"] for e in events if e["event"] == "finish"]
    assert sorted(finishes) == sorted(summary["run_id"])  # every run computed to the end exactly once
    assert {p.name for p in (out / "runs").iterdir()} == set(summary["run_id"])


def test_progress_in_a_log_file_is_one_line_per_run_and_a_bar_in_a_terminal(tmp_path):
    import pty

    (tmp_path / "sweep.toml").write_text(SWEEP.replace("[5.0, 10.0, 20.0]", "[5.0]"))
    with open(tmp_path / "log", "w") as log:
        subprocess.run(regionform("campaign", "sweep.toml", "--out", "out", "--workers", "2", "--no-figures"),
                       cwd=tmp_path, env=environment(), stdout=log, stderr=log, check=True, timeout=4 * BOUNDED)
    text = (tmp_path / "log").read_bytes().decode()
    assert "\r" not in text and "\x1b" not in text
    run_ids = list(pd.read_csv(tmp_path / "out" / "summary.csv")["run_id"])
    lines = [line for line in text.splitlines() if not line.startswith("dask dashboard: ")]
    assert lines[0] == "sw: 2 runs, 0 already done, 2 to run"
    progress = [re.fullmatch(r"sw: (\d)/2 done \(0 failed\): ([0-9a-f]{16}) complete in [0-9.]+ s", line)
                for line in lines[1:3]]
    assert all(progress), lines
    assert [m.group(1) for m in progress] == ["1", "2"] and {m.group(2) for m in progress} == set(run_ids)
    assert lines[3:] == [f"sw: 2 runs: 2 complete; wrote {Path('out') / 'summary.csv'}"]

    # The same sweep in a terminal (80 columns) draws a bar, redrawn in place with carriage returns.
    import fcntl
    import struct
    import termios

    controller, terminal = pty.openpty()
    fcntl.ioctl(terminal, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    try:
        subprocess.run(regionform("campaign", "sweep.toml", "--out", "more", "--workers", "1", "--no-figures"),
                       cwd=tmp_path, env=environment(), stdout=terminal, stderr=terminal, check=True,
                       timeout=4 * BOUNDED)
        os.close(terminal)
        terminal = None
        shown = b""
        while True:
            try:
                chunk = os.read(controller, 65536)
            except OSError:  # EIO: the terminal's other side is closed and everything was read
                break
            if not chunk:
                break
            shown += chunk
    finally:
        if terminal is not None:
            os.close(terminal)
        os.close(controller)
    assert re.search(rb"\r(?!\n)", shown) and re.search(rb"sw: 100%\|.*\| 2/2 \[", shown), shown
