"""Simulation campaigns: parameter sweeps of a scenario, run on dask.distributed.

A sweep file (TOML) names a base scenario and what varies, by dotted scenario key::

    name = "ring_gains"              # default: the file's stem
    base = "ring"                    # a scenario name, or a file (relative to this file, then to the cwd)
    [fixed]                          # optional: overrides applied to every run
    "simulation.stop_time" = 5.0
    [grid]                           # full factorial
    "controller.kp" = [5.0, 10.0, 20.0]
    "robots.seed" = [1, 2, 3]
    [random]                         # n samples, seeded; crossed with every grid point
    n = 8
    seed = 1
    [random.ranges]                  # [low, high]: uniform (whole numbers at both ends: integers);
    "controller.kij" = [10.0, 50.0]  # { low = 1, high = 100, log = true }: log-uniform
    [[cases]]                        # explicit runs, appended after grid x random
    "controller.kp" = 40.0

Every key (the sweep's own and each dotted scenario key) and every run's values are
validated before anything runs: a mistake is a :class:`ScenarioError` naming the file and
the key, with a did-you-mean.

A run is identified by a hash of its fully validated scenario (base plus overrides, defaults
filled in), the backend and, on the fmu backend, the FMU runtime (python or native); its
folder ``DIR/runs/<run_id>/`` holds ``result.csv`` and ``summary.json``. A worker writes a
run into a temporary folder and renames it into place, so a run is either there completely
or not at all; a run whose folder exists is never computed again (resume), and a task
retried after its worker died finds the folder and stops. ``DIR/summary.csv`` (one row per
run of the sweep: backend, runtime, the varied values, the summary metrics, ``status``
complete / incomplete / failed / not run and ``error``) is rewritten as runs finish and once
more at the end, also after Ctrl-C or a lost scheduler. ``DIR/runs.log`` is a journal of
every attempt (JSON lines: start, finish, skip, duplicate, fail; duplicate: a second attempt
finished after another one had stored the run, and was discarded). Failed runs leave no folder and are tried
again by the next campaign in the same folder.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import numbers
import shlex
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import package_data
from ..engine.core import COMPILE_NOTICE, kernels_compile_first
from ..errors import EXIT_INCOMPLETE, EXIT_INPUT, EXIT_SCHEDULER_LOST, ParameterError, ScenarioError, did_you_mean
from ..fmi.fmu_build import RUNTIMES
from ..fmi.fmu_driver import scenario_fits_fmu
from ..fmi.native_build import check_supported
from ..scenario.checks import check_top_level
from ..scenario.core import apply_overrides, parse_scenario, read_toml_file, scenario_path
from ..scenario.overrides import lookup
from .on_dask import SchedulerLost, run_pending
from .plots import METRICS, RESULT_STATUSES, plot_campaign, finished_on_disk, summary_frame, write_summary
from .task import canonical_json, execute_run  # noqa: F401 - execute_run: the worker task, public here too

__all__ = ["RunSpec", "Sweep", "load_sweep", "run", "add_parser", "METRICS", "SchedulerLost"]

SWEEP_KEYS = ("name", "description", "base", "fixed", "grid", "random", "cases")
RANDOM_KEYS = ("n", "seed", "ranges")
RANGE_KEYS = ("low", "high", "log")
BACKENDS = ("engine", "fmu")
MAX_RUNS = 1_000_000


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its overrides and its validated scenario document."""
    index: int          # 1-based position in the sweep
    overrides: dict     # [fixed] plus this run's varied keys, dotted
    varied: dict        # every varied key of the sweep -> this run's value (the base's when it does not set it)
    raw: dict           # Scenario.raw: validated, defaults filled in (parsing it again gives the scenario)
    digest: str         # hash of raw

    def run_id(self, backend: str, runtime: str = "python") -> str:
        # The Python runtime keeps the ids campaigns had before there was a choice of runtime.
        setting = backend if runtime == "python" else f"{backend}|{runtime}"
        return hashlib.sha256(f"{self.digest}|{setting}".encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Sweep:
    name: str
    description: str
    source: str
    base: str           # the base scenario's file
    base_dir: str       # where the base's relative files (robots.initial.path) resolve
    varied_keys: tuple  # in sweep order: grid, random, then keys only the cases set
    runs: tuple         # RunSpec, duplicates removed
    warnings: tuple


# ----------------------------------------------------------------------------- reading sweep files


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _resolve_base(value, sweep_path: Path) -> Path:
    if not isinstance(value, str) or not value:
        raise ScenarioError("expected a scenario name or file", source=str(sweep_path), key="base")
    if package_data.is_name(value):
        try:
            return scenario_path(value)
        except ScenarioError as exc:
            raise ScenarioError(exc.message, source=str(sweep_path), key="base") from None
    for candidate in (sweep_path.parent / value, Path(value)):
        if candidate.is_file():
            return candidate
    raise ScenarioError(f"no such scenario file {value!r} (looked next to the sweep file and in the current directory)",
                        source=str(sweep_path), key="base")


def _table(value, where, key) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ScenarioError(f"expected a table, got {type(value).__name__}", source=where, key=key)
    return value


def _random_samples(spec, where) -> list[dict]:
    """n draws from [random.ranges]: uniform, integer or log-uniform per key, seeded."""
    unknown = [k for k in spec if k not in RANDOM_KEYS]
    if unknown:
        raise ScenarioError(f"unknown key{did_you_mean(unknown[0], RANDOM_KEYS)}", source=where,
                            key=f"random.{unknown[0]}")
    n, seed = spec.get("n"), spec.get("seed", 0)
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_RUNS:
        raise ScenarioError(f"expected a whole number of samples >= 1, got {n!r}", source=where, key="random.n")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError(f"expected a whole number >= 0, got {seed!r}", source=where, key="random.seed")
    ranges = _table(spec.get("ranges"), where, "random.ranges")
    if not ranges:
        raise ScenarioError("expected [random.ranges] with at least one key = [low, high]", source=where,
                            key="random.ranges")
    rng = np.random.default_rng(seed)
    columns = {}
    for key, bounds in ranges.items():  # file order: the same file always draws the same values
        where_key = f"random.ranges.{key}"
        log = False
        if isinstance(bounds, dict):
            bad = [k for k in bounds if k not in RANGE_KEYS]
            if bad:
                raise ScenarioError(f"unknown key{did_you_mean(bad[0], RANGE_KEYS)}", source=where,
                                    key=f"{where_key}.{bad[0]}")
            log = bounds.get("log", False)
            if not isinstance(log, bool):
                raise ScenarioError(f"log: expected true or false, got {log!r}", source=where, key=where_key)
            bounds = [bounds.get("low"), bounds.get("high")]
        if not (isinstance(bounds, list) and len(bounds) == 2 and all(_is_number(b) and math.isfinite(b)
                                                                      for b in bounds)):
            raise ScenarioError("expected [low, high] (two finite numbers) or { low, high, log }", source=where,
                                key=where_key)
        low, high = bounds
        if not low <= high:
            raise ScenarioError(f"low must not exceed high, got [{low}, {high}]", source=where, key=where_key)
        if log and not low > 0:
            raise ScenarioError(f"a log-uniform range needs low > 0, got {low}", source=where, key=where_key)
        if log:
            draws = np.exp(rng.uniform(math.log(low), math.log(high), n))
        elif isinstance(low, int) and isinstance(high, int):
            draws = rng.integers(low, high, n, endpoint=True)
        else:
            draws = rng.uniform(low, high, n)
        columns[key] = draws.tolist()
    return [{k: v[i] for k, v in columns.items()} for i in range(n)]


def load_sweep(source) -> Sweep:
    """Read and validate a sweep file: every key and every run's scenario, before anything runs.

    ``source``: a file, or a name (``"ring_gains"``: ``sweeps/ring_gains.toml`` of the current
    directory, else the sweep shipped with the package).
    """
    path = package_data.named_file(package_data.SWEEPS, source) if package_data.is_name(source) else Path(source)
    where = str(path)
    doc = read_toml_file(path, "sweep")
    check_top_level(doc, SWEEP_KEYS, ("fixed", "grid", "random", "cases"), ("cases",), where)
    if "base" not in doc:
        raise ScenarioError("missing required key (the base scenario: a name or a file)", source=where, key="base")
    for key in ("name", "description"):
        if not isinstance(doc.get(key, ""), str):
            raise ScenarioError("expected a string", source=where, key=key)
    base = _resolve_base(doc["base"], path)
    base_doc = read_toml_file(base)
    fixed = _table(doc.get("fixed"), where, "fixed")
    grid = _table(doc.get("grid"), where, "grid")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ScenarioError("expected a non-empty list of values", source=where, key=f"grid.{key}")
    samples = _random_samples(_table(doc["random"], where, "random"), where) if "random" in doc else [{}]
    cases = doc.get("cases", [])
    if not isinstance(cases, list) or not all(isinstance(c, dict) and c for c in cases):
        raise ScenarioError("expected [[cases]] tables, each setting at least one key", source=where, key="cases")
    if not grid and "random" not in doc and not cases:
        raise ScenarioError("nothing varies: give [grid], [random] or [[cases]]", source=where)
    random_keys = list(samples[0])
    for key in random_keys:
        if key in grid:
            raise ScenarioError("varied both in [grid] and in [random.ranges]", source=where, key=f"grid.{key}")
    varied_keys = list(grid) + random_keys
    varied_keys += [k for case in cases for k in case if k not in varied_keys]
    varied_keys = list(dict.fromkeys(varied_keys))
    for key in fixed:
        if key in varied_keys:
            raise ScenarioError("set in [fixed] and also varied", source=where, key=f"fixed.{key}")

    combos = [{**dict(zip(grid, point)), **sample} for point in itertools.product(*grid.values())
              for sample in samples]
    if len(combos) + len(cases) > MAX_RUNS:
        raise ScenarioError(f"{len(combos) + len(cases)} runs: more than {MAX_RUNS}", source=where)
    plans = [(varied, None) for varied in combos] + [(dict(c), i) for i, c in enumerate(cases, start=1)]

    def label(key, case):  # the sweep file's name of a dotted scenario key
        if key in fixed:
            return f"fixed.{key}"
        if case:
            return f"cases[{case}].{key}"
        return f"grid.{key}" if key in grid else f"random.ranges.{key}"

    runs, seen, warnings, scenario_warnings = [], {}, [], {}
    for number, (varied, case) in enumerate(plans, start=1):
        overrides = {**fixed, **varied}
        try:
            document = apply_overrides(base_doc, overrides)
        except ScenarioError as exc:  # an unknown key: the same for every run, so name only the key
            raise ScenarioError(exc.message, source=where, key=label(exc.key, case)) from None
        try:
            scenario = parse_scenario(document, source=str(base), base_dir=base.parent)
        except ScenarioError as exc:  # a bad value, or a combination that does not work: name the run
            what = ", ".join(f"{k} = {canonical_json(v)}" for k, v in varied.items())
            if exc.key in overrides:
                raise ScenarioError(f"{exc.message} (run {number}: {what})", source=where,
                                    key=label(exc.key, case)) from None
            raise ScenarioError(f"run {number} ({what}) of {base}: {exc.key}: {exc.message}", source=where,
                                key=f"cases[{case}]" if case else None) from None
        for w in scenario.warnings:
            scenario_warnings.setdefault(w, []).append(number)
        raw = json.loads(canonical_json(scenario.raw))
        digest = hashlib.sha256(canonical_json(raw).encode()).hexdigest()
        if digest in seen:
            warnings.append(f"run {number} is the same scenario as run {seen[digest]}: run once")
            continue
        seen[digest] = number
        values = {k: varied[k] if k in varied else lookup(raw, k) for k in varied_keys}
        runs.append(RunSpec(len(runs) + 1, overrides, values, raw, digest))
    for w, numbers in scenario_warnings.items():  # one line per message, not one per run
        warnings.append(f"{w} (" + ("every run" if len(numbers) == len(plans) else
                                   "runs " + ", ".join(map(str, numbers))) + ")")
    return Sweep(name=doc.get("name") or path.stem, description=doc.get("description", ""), source=where,
                 base=str(base), base_dir=str(base.parent), varied_keys=tuple(varied_keys), runs=tuple(runs),
                 warnings=tuple(warnings))


# ----------------------------------------------------------------------------- the campaign (client side)

def _check_options(options: dict, known) -> None:
    for key in options:
        raise ParameterError(key, f"unknown keyword argument{did_you_mean(key, known)}")


def _scenario(spec: RunSpec, sweep: Sweep):
    return parse_scenario(spec.raw, source=sweep.base, base_dir=Path(sweep.base_dir))


def _layout(value):
    """A scenario document with its numbers and lists left out: what picks the kernels a run compiles."""
    if isinstance(value, dict):
        return {k: _layout(v) for k, v in value.items()}
    return value if isinstance(value, (str, bool)) else None


def _kernels_compile_first(sweep: Sweep, todo, backend: str, runtime: str) -> bool:
    """Whether one of the ``todo`` runs will first compile the numba kernels (one run of each layout asked)."""
    seen = set()
    for spec in todo:
        layout = canonical_json(_layout(spec.raw))
        if layout not in seen:
            seen.add(layout)
            if kernels_compile_first(_scenario(spec, sweep), backend, runtime):
                return True
    return False


def run(sweep, client=None, out=None, backend: str = "engine", *, scheduler: str | None = None,
        workers: int | None = None, fmu_dir=None, progress: bool = False, figures: bool = True,
        runtime: str = "python", **options):
    """Run a sweep (file or :class:`Sweep`) and return its summary as a pandas DataFrame.

    ``client``: a dask ``distributed.Client`` to use; else ``scheduler`` (``tcp://host:port``)
    to connect to; else a LocalCluster of ``workers`` processes (default: one per core), one
    thread each. ``out``: the campaign folder (default ``results/<sweep name>``). ``fmu_dir``:
    where workers build or find FMUs (default ``out/fmu``; a shared folder lets campaigns
    reuse them). ``runtime``: the fmu backend's FMU, "python" (pythonfmu) or "native" (the
    self-contained C one; every run's scenario is checked against it before anything runs).
    Runs already in ``out`` are not run again. ``progress``: progress on stderr, and a line
    before the runs when they will first compile the numba kernels. Ctrl-C writes the summary of what
    finished and raises KeyboardInterrupt; a lost scheduler writes it and raises
    :class:`SchedulerLost`. The summary marks runs without a result ``not run``.
    """
    _check_options(options, ("client", "out", "backend", "scheduler", "workers", "fmu_dir", "progress", "figures",
                             "runtime"))
    if backend not in BACKENDS:
        raise ParameterError("backend", f"expected one of {', '.join(BACKENDS)}, got {backend!r}"
                                        f"{did_you_mean(backend, BACKENDS)}")
    if runtime not in RUNTIMES:
        raise ParameterError("runtime", f"expected one of {', '.join(RUNTIMES)}, got {runtime!r}"
                                        f"{did_you_mean(runtime, RUNTIMES)}")
    if runtime != "python" and backend != "fmu":
        raise ParameterError("runtime", "only applies to the fmu backend")
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 1):
        raise ParameterError("workers", f"expected a whole number >= 1, got {workers!r}")
    if client is not None and scheduler is not None:
        raise ParameterError("scheduler", "give a client or a scheduler address, not both")
    import pandas  # noqa: F401  here, in this thread: imported first by dask's threads it can half-initialise

    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    if backend == "fmu":  # before anything runs or is built: the same refusal as `regionform run`
        check = check_supported if runtime == "native" else scenario_fits_fmu
        for spec in sweep.runs:
            check(_scenario(spec, sweep))
    out = Path(out) if out is not None else Path("results") / sweep.name
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else out / "fmu"
    (out / "runs").mkdir(parents=True, exist_ok=True)
    for stale in (out / "runs").glob(".tmp-*"):  # left by workers that died; one campaign per folder at a time
        shutil.rmtree(stale, ignore_errors=True)
    run_ids = {spec.index: spec.run_id(backend, runtime) for spec in sweep.runs}
    rows = finished_on_disk(out, run_ids.values())
    todo = [spec for spec in sweep.runs if run_ids[spec.index] not in rows]
    if progress and todo and _kernels_compile_first(sweep, todo, backend, runtime):
        print(COMPILE_NOTICE, file=sys.stderr, flush=True)
    try:
        if todo:
            run_pending(sweep, todo, run_ids, rows, out, backend, runtime, fmu_dir, client, scheduler, workers,
                        progress)
    finally:  # also after Ctrl-C: what finished, read back from the run folders
        rows.update(finished_on_disk(out, run_ids.values()))
        frame = summary_frame(sweep, run_ids, rows, backend, runtime)
        write_summary(out, frame)
        if figures and frame["status"].isin(RESULT_STATUSES).any():
            plot_campaign(frame, sweep.varied_keys, out / "figures")
    return frame


# ----------------------------------------------------------------------------- command line

def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def add_parser(sub) -> None:
    """Register the ``campaign`` subcommand."""
    c = sub.add_parser("campaign", help="run a parameter sweep on dask (local processes or a cluster)",
                       epilog="Exit status: 0 every run finished; 3 a run failed, or Ctrl-C; 5 the dask scheduler was "
                              "lost. In each case the finished runs are kept in OUT and the same command resumes.")
    c.add_argument("sweep", help="sweep file (TOML: base, [fixed], [grid], [random], [[cases]]) or the name of a "
                                 "shipped one (ring_gains)")
    c.add_argument("--out", "--output", dest="out", metavar="FOLDER",
                   help="campaign folder (default: results/<sweep name>); rerunning resumes")
    c.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="submit to this dask scheduler (default: local worker processes)")
    c.add_argument("--workers", type=_positive_int, metavar="K", help="local worker processes (default: one per core)")
    c.add_argument("--backend", choices=BACKENDS, default="engine",
                   help="engine: in-process on every worker; fmu: each worker builds or reuses the FMU once "
                        "(`run` defaults to fmu, the shipped product; a campaign to engine, no FMU build per worker)")
    c.add_argument("--runtime", choices=RUNTIMES, default="python",
                   help="FMU runtime of the fmu backend: python (pythonfmu) or native (self-contained C)")
    c.add_argument("--fmu-dir", help="where workers build or find FMUs (default: OUT/fmu)")
    c.add_argument("--no-figures", action="store_true", help="write no campaign figures")
    c.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    c.set_defaults(func=cmd_campaign)


def cmd_campaign(args) -> int:
    if args.scheduler is not None and args.workers is not None:
        print("regionform: --workers only applies without --scheduler", file=sys.stderr)
        return EXIT_INPUT
    if args.runtime != "python" and args.backend != "fmu":
        print("regionform: --runtime only applies to the fmu backend (add --backend fmu)", file=sys.stderr)
        return EXIT_INPUT
    sweep = load_sweep(args.sweep)
    for w in sweep.warnings:
        print(f"warning: {w}", file=sys.stderr)
    out = Path(args.out) if args.out else Path("results") / sweep.name
    try:
        frame = run(sweep, out=out, backend=args.backend, scheduler=args.scheduler, workers=args.workers,
                    fmu_dir=args.fmu_dir, progress=not args.quiet, figures=not args.no_figures, runtime=args.runtime)
    except KeyboardInterrupt:
        finished = _count_finished(out, sweep, args.backend, args.runtime)
        print(f"regionform: campaign interrupted: {finished} of {len(sweep.runs)} runs finished, summary in "
              f"{out / 'summary.csv'}; run the same command again to resume", file=sys.stderr)
        return EXIT_INCOMPLETE
    except SchedulerLost as exc:
        finished = _count_finished(out, sweep, args.backend, args.runtime)
        command = shlex.join(["regionform", *getattr(args, "argv", ["campaign", args.sweep])])
        print(f"regionform: {exc}: {finished} of {len(sweep.runs)} runs finished and are kept in {out} (summary.csv "
              f"marks the other {len(sweep.runs) - finished} 'not run'); once the scheduler is back, resume with the "
              f"same command: {command}", file=sys.stderr)
        return EXIT_SCHEDULER_LOST
    counts = frame["status"].value_counts().to_dict()
    if not args.quiet:
        print(f"{sweep.name}: {len(frame)} runs: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
              + f"; wrote {out / 'summary.csv'}")
    if counts.get("failed"):
        first = frame.loc[frame["status"] == "failed", ["run_id", "error"]].iloc[0]
        print(f"regionform: {counts['failed']} runs failed (first: {first['run_id']}: {first['error']})",
              file=sys.stderr)
        return EXIT_INCOMPLETE
    return 0


def _count_finished(out: Path, sweep: Sweep, backend: str, runtime: str) -> int:
    return sum((out / "runs" / spec.run_id(backend, runtime) / "summary.json").is_file() for spec in sweep.runs)
