"""The client side of a campaign on dask.distributed: reach (or start) the scheduler, submit
the runs, collect their summary rows as they finish, report progress, and tell a lost
scheduler apart from a failed run.

Progress goes to stderr: a tqdm bar in a terminal; anywhere else (a log file, a pipe) one
plain line per finished run, never a carriage return.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import uuid
from concurrent.futures import CancelledError
from pathlib import Path

from ..errors import RegionformError
from .plots import failed_row, summary_frame, write_summary
from .task import execute_run

SUMMARY_REFRESH_SECONDS = 1.0  # summary.csv is rewritten at most this often while runs finish
CLOSE_TIMEOUT_SECONDS = 5  # closing a client whose scheduler is gone: do not wait for its reconnects


class SchedulerLost(RegionformError):
    """The scheduler went away in the middle of a campaign; the runs that finished are kept."""

    def __init__(self, address: str | None):
        self.address = address
        super().__init__(f"lost the dask scheduler at {address or '(unknown address)'}")


def start_client(client, scheduler, workers):
    """(client, things to close): the given client, one connected to ``scheduler``, or a LocalCluster."""
    if client is not None:
        return client, []
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise RegionformError(f"cannot reach the dask scheduler at {scheduler}: {exc}") from None
        return client, [client]
    n = workers or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    # Processes with one thread each: the runs are numpy-bound and threads share one GIL.
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, silence_logs=logging.ERROR)
    client = Client(cluster)
    return client, [client, cluster]


def _dashboard(client) -> str | None:
    try:
        if "dashboard" in client.scheduler_info().get("services", {}):
            return client.dashboard_link
    except Exception:  # the address is a nicety: never fail a campaign over it
        pass
    return None


def _connected(client) -> bool:
    return client.status == "running"  # "connecting" while it tries to reach a lost scheduler again


def _running(client, pending) -> int:
    """Runs executing now: a worker holds more tasks than it has threads, the rest wait in its queue."""
    if not _connected(client):
        return 0  # asking a lost scheduler would block until the client gives up on it
    try:
        keys, threads = {f.key for f in pending}, client.nthreads()
        return sum(min(len(keys.intersection(v)), threads.get(w, 1)) for w, v in client.processing().items())
    except Exception:  # the count is a nicety: a scheduler hiccup must not stop the campaign
        return 0


class _BarProgress:
    """A tqdm bar with the number of runs executing and failed (a terminal)."""

    def __init__(self, name, total, already, client):
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=already, unit="run", desc=name, file=sys.stderr)
        self.client, self.shown = client, None

    def update(self, finished, pending, failed):
        state = {"running": _running(self.client, pending), "failed": failed}
        if finished or state != self.shown:
            self.bar.update(len(finished))
            self.bar.set_postfix(state, refresh=True)
            self.shown = state

    def close(self):
        self.bar.close()


class _LineProgress:
    """One line per finished run, nothing in between (a log file or a pipe)."""

    def __init__(self, name, total, already, client):
        self.name, self.total, self.done = name, total, already
        print(f"{name}: {total} runs, {already} already done, {total - already} to run", file=sys.stderr, flush=True)

    def update(self, finished, pending, failed):
        for rid, row in finished:
            self.done += 1
            wall = row.get("wall_time")
            print(f"{self.name}: {self.done}/{self.total} done ({failed} failed): {rid} {row['status']}"
                  + (f" in {wall:.1f} s" if isinstance(wall, float) else ""), file=sys.stderr, flush=True)

    def close(self):
        pass


def run_pending(sweep, todo, run_ids, rows, out, backend, runtime, fmu_dir, client, scheduler, workers, progress):
    """Run ``todo`` (RunSpecs) on dask, filling ``rows`` (run id -> summary row) as runs finish.

    Raises :class:`SchedulerLost` when the connection to the scheduler goes: the runs that had
    finished are in ``rows`` and on disk, the others are not run.
    """
    from distributed import wait

    client, to_close = start_client(client, scheduler, workers)
    address = getattr(getattr(client, "scheduler", None), "address", None) or scheduler
    reporter, lost = None, False
    # dask's client logs a lost connection at INFO with a traceback (distributed.batched): the
    # campaign says what happened in one line, so below WARNING it stays quiet while it runs
    client_logs = logging.getLogger("distributed")
    level = client_logs.level
    client_logs.setLevel(max(level, logging.WARNING))
    try:
        link = _dashboard(client)
        if progress and link:
            print(f"dask dashboard: {link}", file=sys.stderr)
        token = uuid.uuid4().hex[:8]  # keys unique per campaign: a shared scheduler never mixes two up
        futures = {}
        for spec in todo:
            rid = run_ids[spec.index]
            task = {"run_id": rid, "raw": spec.raw, "source": sweep.base, "base_dir": sweep.base_dir,
                    "out": str(out.resolve()), "backend": backend, "runtime": runtime,
                    "fmu_dir": str(Path(fmu_dir).resolve()), "overrides": spec.overrides}
            futures[client.submit(execute_run, task, key=f"regionform-run-{rid}-{token}", pure=False)] = rid
        if progress:
            kind = _BarProgress if sys.stderr.isatty() else _LineProgress
            reporter = kind(sweep.name, len(sweep.runs), len(sweep.runs) - len(todo), client)
        pending, failed, last_write = set(futures), 0, time.monotonic()
        while pending:
            try:
                done, pending = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            except CancelledError:  # every future cancelled at once: the scheduler connection went
                done = {f for f in pending if f.cancelled()}
                pending -= done
            finished = []
            for future in done:
                rid = futures[future]
                if future.cancelled():
                    if not _connected(client):
                        lost = True
                        continue  # not a result: "not run" in the summary, run by the next campaign
                    rows[rid] = failed_row("cancelled on the scheduler")
                else:
                    try:
                        rows[rid] = future.result()
                    except Exception as exc:  # e.g. KilledWorker: the run took down workers too often
                        rows[rid] = failed_row(f"{type(exc).__name__}: {exc}")
                failed += rows[rid]["status"] == "failed"
                finished.append((rid, rows[rid]))
                future.release()
            if lost or client.status in ("closing", "closed"):
                lost = True
                break
            if reporter is not None:
                reporter.update(finished, pending, failed)
            if finished and time.monotonic() - last_write >= SUMMARY_REFRESH_SECONDS:
                write_summary(out, summary_frame(sweep, run_ids, rows, backend, runtime))
                last_write = time.monotonic()
    except KeyboardInterrupt:
        try:
            client.cancel(list(futures))  # a task already running still completes its folder: harmless
        except Exception:
            pass
        raise
    finally:
        if reporter is not None:
            reporter.close()
        _close(to_close, quiet=lost)
        client_logs.setLevel(level)
    if lost:
        raise SchedulerLost(address)


def _close(things, quiet: bool) -> None:
    """Close clients and clusters; after a lost scheduler without dask's reconnect tracebacks."""
    if quiet:
        logging.disable(logging.CRITICAL)  # the campaign says what happened, in one line
    try:
        for thing in things:
            try:
                thing.close(timeout=CLOSE_TIMEOUT_SECONDS) if quiet else thing.close()
            except Exception:  # closing a cluster that lost its workers may complain: nothing to save
                pass
    finally:
        if quiet:
            logging.disable(logging.NOTSET)
