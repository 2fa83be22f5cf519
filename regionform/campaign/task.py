"""The task a dask worker runs for one campaign run: simulate the scenario, write its folder.

regionform.campaign.sweep (the client side) and regionform.campaign.on_dask (the scheduling) both
import :func:`execute_run` from here, so neither imports the other back.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

try:
    import fcntl
except ImportError:  # no flock (Windows): build_fmu still replaces the file atomically
    fcntl = None

from ..sim import master  # master.simulate looked up at each run, so it stays replaceable (as the tests do)
from ..errors import RegionformError
from ..fmi.fmu_build import ensure_fmu
from ..scenario.core import parse_scenario
from .plots import failed_row, summary_row

_WORKER_FMUS: dict = {}  # (robots, model, folder, groups, runtime) -> FMU path: each worker builds or finds it once


def canonical_json(value) -> str:
    """``value`` as JSON with sorted keys and no spaces (the same document gives the same text)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _journal(out: Path, event: str, run_id: str, **extra) -> None:
    """One JSON line per event in DIR/runs.log; a single O_APPEND write, so lines never interleave."""
    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):
        worker = None
    line = canonical_json({"event": event, "run_id": run_id, "pid": os.getpid(), "worker": worker, **extra}) + "\n"
    fd = os.open(out / "runs.log", os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line.encode())
    finally:
        os.close(fd)


def _worker_fmu(n_robots: int, model: str, folder: Path, groups: bool = False, runtime: str = "python") -> Path:
    """Build or reuse the FMU of this size and runtime (with group parameters when ``groups``);
    a lock file serialises builds across processes, so the first run builds it and every other
    run, on any worker, finds it."""
    key = (n_robots, model, str(folder), groups, runtime)
    if key not in _WORKER_FMUS:
        folder.mkdir(parents=True, exist_ok=True)
        suffix = ("-groups" if groups else "") + ("" if runtime == "python" else f"-{runtime}")
        with open(folder / f".build-{model}-{n_robots}{suffix}.lock", "w") as lock:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_EX)  # released if the process dies: no stale locks
            _WORKER_FMUS[key] = ensure_fmu(n_robots, model, dist=folder, groups=groups, runtime=runtime)
    return _WORKER_FMUS[key]


def execute_run(task: dict) -> dict:
    """Run one scenario and write ``runs/<run_id>/``; the dask task. Never raises: a failure is a row.

    ``task``: run_id, raw (the scenario document), source, base_dir, out, backend, fmu_dir and
    runtime (the fmu backend's FMU runtime, "python" or "native"; default python).
    Idempotent: a run already in place is read back, not computed again.
    """
    out, run_id = Path(task["out"]), task["run_id"]
    final = out / "runs" / run_id
    try:
        if (final / "summary.json").is_file():
            _journal(out, "skip", run_id)
            return summary_row(json.loads((final / "summary.json").read_text(encoding="utf-8")))
        _journal(out, "start", run_id)
        scenario = parse_scenario(task["raw"], source=task["source"], base_dir=Path(task["base_dir"]))
        fmu_path, runtime, settings = None, task.get("runtime", "python"), {}
        if task["backend"] == "fmu":
            fmu_path = _worker_fmu(scenario.n_robots, scenario.model.name, Path(task["fmu_dir"]),
                                   getattr(scenario, "groups", None) is not None, runtime)
            settings["runtime"] = runtime
        result = master.simulate(scenario, task["backend"], fmu_path=fmu_path, runtime=runtime)
        if result.status != "complete" and str(result.message).startswith("interrupted"):
            raise RegionformError(result.message)  # not a result: the next campaign runs it again
        result.extra.update(run_id=run_id, overrides=task.get("overrides", {}), **settings)
        staging = out / "runs" / f".tmp-{run_id}-{uuid.uuid4().hex[:8]}"
        result.write_csv(staging / "result.csv")
        result.write_summary(staging / "summary.json")
        try:
            os.rename(staging, final)
        except OSError:  # another attempt got there first (a retry after a lost worker): keep that one
            shutil.rmtree(staging, ignore_errors=True)
            if not (final / "summary.json").is_file():
                raise
            # dask runs a task at least once: a worker the scheduler wrongly took for dead may
            # finish after the retry. Only the attempt whose folder was kept counts as "finish".
            _journal(out, "duplicate", run_id)
        else:
            _journal(out, "finish", run_id)
        return summary_row(json.loads((final / "summary.json").read_text(encoding="utf-8")))
    except Exception as exc:  # one failed run must not stop the campaign: report it in its row
        error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, RegionformError) else str(exc)
        try:
            _journal(out, "fail", run_id, error=error)
        except OSError:
            pass
        return failed_row(error)
