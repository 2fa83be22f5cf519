"""Faults a batch user meets: ``regionform run`` killed at any moment, the dask scheduler lost
in the middle of a campaign, progress written into a log file instead of a terminal.

Everything runs as a real process, as a user would start it.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from regionform.result_folder import RUN_FILES, ResultSet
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
    for attempt in range(10):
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
    import regionform.result_folder as rf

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
