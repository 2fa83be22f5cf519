"""Run an FMU (or an SSP) in the third-party FMI hosts our users run FMUs in.

Each host runs as a separate process from a clean environment (``env -i`` with only PATH,
HOME and what the host itself needs: no PYTHONPATH, LD_PRELOAD or VIRTUAL_ENV), as a user
starting it from a shell would:

* OSP libcosim through its Python binding libcosimpy (:func:`run_libcosim`), in a child
  interpreter of this venv;
* Vico's ``ecos`` command line shipped in the ecospy wheel (:func:`run_ecos`; needs
  Debian's libtbb12);
* a win64 C host cross-compiled with ``x86_64-w64-mingw32-gcc`` (native_host/host_win64.c),
  run under wine (:func:`build_win64_host`, :class:`Wine`, :func:`run_win64_host`).

Every runner returns a :class:`HostRun`: the communication points and the named variables'
values there. ``host_unavailable`` turns a missing host into a skip locally and into a
failure when the CI environment variable is set, so CI never skips these tests silently.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

HERE = Path(__file__).resolve().parent
WIN64_HOST_SOURCE = HERE / "native_host" / "host_win64.c"
SYSTEM_PATH = "/usr/local/bin:/usr/bin:/bin"
MINGW_GCC = "x86_64-w64-mingw32-gcc"
# Debian's wine64 package installs the loader here; /usr/bin/wine (package wine) is a wrapper.
WINE_CANDIDATES = ("/usr/lib/wine/wine64", "wine64", "wine")
WINESERVER_CANDIDATES = ("/usr/lib/wine/wineserver64", "wineserver")


@dataclass
class HostRun:
    """Values of named variables at the communication points ``time`` (one row per point)."""

    time: np.ndarray
    values: dict[str, np.ndarray]
    # Half a unit of the last digit the host printed (0 when values are exact doubles).
    resolution: float = 0.0
    log: str = field(default="", repr=False)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]

    def last(self, name: str) -> float:
        return float(self.values[name][-1])


def clean_environment(**extra: str) -> dict[str, str]:
    """What ``env -i PATH=... HOME=...`` gives a process, plus ``extra``."""
    environment = {"PATH": SYSTEM_PATH, "HOME": os.environ.get("HOME", "/root")}
    environment.update(extra)
    return environment


def host_unavailable(reason: str) -> None:
    """Skip the calling test, or fail it in CI (CI installs every host; a missing one is a bug)."""
    import pytest

    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI must provide it: see .ci/run)")
    pytest.skip(reason)


def _finished(done: subprocess.CompletedProcess, what: str) -> subprocess.CompletedProcess:
    if done.returncode != 0:
        raise RuntimeError(f"{what} exited with {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return done


def _unpacked(path: Path, scratch: Path) -> Path:
    """An FMU or SSP given as a zip file, unzipped into ``scratch``; a folder as it is."""
    path = Path(path).resolve()
    if path.is_dir():
        return path
    folder = scratch / path.stem
    with zipfile.ZipFile(path) as archive:
        archive.extractall(folder)
    return folder


# --------------------------------------------------------------------------------------
# OSP libcosim (libcosimpy)


def libcosim_available() -> bool:
    return importlib.util.find_spec("libcosimpy") is not None


def run_libcosim(model: Path, stop_time: float, step_size: float, names: Sequence[str], *,
                 start_values: Mapping[str, float | int | bool] | None = None,
                 instance_name: str = "swarm", timeout: float = 600.0) -> HostRun:
    """Simulate an FMU (``.fmu`` file) or an SSP (``.ssp`` file or unzipped folder holding
    SystemStructure.ssd) in libcosim with a fixed step, from t = 0 to ``stop_time``.

    ``names`` are variable names of the one FMU (``"V"``) or ``"instance::variable"`` for an
    SSP's components; ``start_values`` (same naming) are set as initial values. Returns the
    values after every step, t_k = k * step_size for k = 1..n (libcosim's last-value
    observer has nothing before the first step).
    """
    with tempfile.TemporaryDirectory(prefix="regionform_libcosim_") as scratch:
        request = {
            "model": str(Path(model).resolve()), "stop_time": stop_time, "step_size": step_size,
            "names": list(names), "start_values": dict(start_values or {}),
            "instance_name": instance_name, "result": str(Path(scratch) / "result.json"),
        }
        done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "libcosim", json.dumps(request)],
                              env=clean_environment(), capture_output=True, text=True,
                              timeout=timeout, cwd=scratch)
        _finished(done, "libcosim")
        result = json.loads(Path(request["result"]).read_text())
    return HostRun(np.array(result["time"]),
                   {name: np.array(column) for name, column in zip(names, result["columns"])},
                   log=done.stderr)


def _libcosim_child(request: dict) -> None:
    """Runs in the child interpreter started by :func:`run_libcosim`."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    step_ns = round(request["step_size"] * 1e9)
    model = Path(request["model"])
    with tempfile.TemporaryDirectory(prefix="regionform_ssp_") as scratch:
        if model.suffix == ".fmu":
            execution = CosimExecution.from_step_size(step_size=step_ns)
            slave = CosimLocalSlave(fmu_path=str(model), instance_name=request["instance_name"])
            if execution.add_local_slave(local_slave=slave) < 0:
                sys.exit(f"libcosim could not load {model}")
        else:
            execution = CosimExecution.from_ssp_file(ssp_path=str(_unpacked(model, Path(scratch))),
                                                     step_size=step_ns)
        observer = CosimObserver.create_last_value()
        execution.add_observer(observer=observer)
        slaves = {info.name.decode(): info.index for info in execution.slave_infos()}
        variables = {
            (instance, v.name.decode()): (index, v.reference, CosimVariableType(v.type))
            for instance, index in slaves.items() for v in execution.slave_variables(slave_index=index)
        }

        def lookup(name):
            instance, _, variable = name.rpartition("::")
            if not instance:
                if len(slaves) != 1:
                    sys.exit(f"name {name!r}: say which of {sorted(slaves)} it belongs to (INSTANCE::{name})")
                instance = next(iter(slaves))
            if (instance, variable) not in variables:
                sys.exit(f"no variable {variable!r} in instance {instance!r}")
            return variables[(instance, variable)]

        setters = {CosimVariableType.REAL: (execution.real_initial_value, float),
                   CosimVariableType.INTEGER: (execution.integer_initial_value, int),
                   CosimVariableType.BOOLEAN: (execution.boolean_initial_value, bool)}
        for name, value in request["start_values"].items():
            index, reference, kind = lookup(name)
            setter, convert = setters[kind]
            if not setter(slave_index=index, variable_reference=reference, value=convert(value)):
                sys.exit(f"libcosim refused the start value {name} = {value!r}")
        readers = {CosimVariableType.REAL: observer.last_real_values,
                   CosimVariableType.INTEGER: observer.last_integer_values,
                   CosimVariableType.BOOLEAN: observer.last_boolean_values}
        targets = [lookup(name) for name in request["names"]]
        times, rows = [], []
        for _ in range(round(request["stop_time"] / request["step_size"])):
            if not execution.step():
                sys.exit(f"libcosim step failed at t = {execution.status().current_time * 1e-9}: "
                         f"{execution.status().error_code}")
            times.append(execution.status().current_time * 1e-9)
            rows.append([readers[kind](slave_index=index, variable_references=[reference])[0]
                         for index, reference, kind in targets])
    columns = [list(column) for column in zip(*rows)] if rows else [[] for _ in targets]
    Path(request["result"]).write_text(json.dumps({"time": times, "columns": columns}))


# --------------------------------------------------------------------------------------
# Vico ecos (ecospy's command line)


def ecos_executable() -> Path | None:
    """The ``ecos`` binary of the installed ecospy wheel, made executable (pip drops the bit)."""
    spec = importlib.util.find_spec("ecospy")
    if spec is None or spec.origin is None:
        return None
    binaries = Path(spec.origin).parent / "binaries"
    for program in (binaries / "ecos", binaries / "proxyfmu"):
        if program.is_file() and not os.access(program, os.X_OK):
            program.chmod(program.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    executable = binaries / "ecos"
    return executable if executable.is_file() else None


def ecos_available() -> str | None:
    """None when ``ecos`` runs here, else why not (no ecospy, or a library such as libtbb missing)."""
    executable = ecos_executable()
    if executable is None:
        return "ecospy is not installed"
    done = subprocess.run([str(executable), "--version"], env=clean_environment(), capture_output=True, text=True)
    if done.returncode != 0:
        return f"ecos does not start: {done.stderr.strip() or done.stdout.strip()}"
    return None


def run_ecos(model: Path, stop_time: float, step_size: float, names: Sequence[str] | None = None, *,
             parameter_set: str | None = None, timeout: float = 600.0) -> HostRun:
    """Simulate an FMU or SSP with ``ecos simulate`` from t = 0 to ``stop_time`` and read its CSV.

    Columns are named like ecos's headers without the type suffix: ``"instance::V"``; when the
    CSV holds a single instance the bare variable name (``"V"``) works too. ``names`` selects
    columns (all when None). ecos prints a fixed number of decimals; ``resolution`` is half
    its last digit. Its rows are t_k = k * step_size for k = 0..n (the first row is the
    state after initialisation).
    """
    executable = ecos_executable()
    if executable is None:
        raise RuntimeError("ecospy is not installed")
    with tempfile.TemporaryDirectory(prefix="regionform_ecos_") as scratch:
        # ecos stops one step short of stopTime when it is a multiple of the step: ask for half a step more.
        command = [str(executable), "simulate", "--path", str(Path(model).resolve()),
                   "--stopTime", repr(stop_time + step_size / 2), "--stepSize", repr(step_size),
                   "--noParallel", "-l", "warn"]
        if parameter_set is not None:
            command += ["--parameterSet", parameter_set]
        done = _finished(subprocess.run(command, env=clean_environment(), capture_output=True, text=True,
                                        timeout=timeout, cwd=scratch), "ecos")
        written = sorted(Path(scratch).glob("*.csv"))
        if len(written) != 1:
            raise RuntimeError(f"ecos wrote {[p.name for p in written]}, expected one CSV:\n{done.stderr}")
        run = read_ecos_csv(written[0], names)
    run.log = done.stderr
    return run


def read_ecos_csv(path: Path, names: Sequence[str] | None = None) -> HostRun:
    """Parse an ecos result CSV (header ``iterations, time, inst::var[REAL], ...``)."""
    with open(path, newline="") as handle:
        rows = [[cell.strip() for cell in row] for row in csv.reader(handle) if row]
    header, body = rows[0], rows[1:]
    if header[:2] != ["iterations", "time"]:
        raise RuntimeError(f"{path}: not an ecos CSV (header starts {header[:2]})")
    columns = {}
    for index, title in enumerate(header[2:], start=2):
        columns[title.rsplit("[", 1)[0]] = index
    instances = {title.split("::", 1)[0] for title in columns}
    if len(instances) == 1:
        columns.update({title.split("::", 1)[1]: index for title, index in list(columns.items())})
    wanted = list(columns) if names is None else list(names)
    missing = [name for name in wanted if name not in columns]
    if missing:
        raise KeyError(f"{path.name} has no columns {missing}")
    decimals = max((len(cell.partition(".")[2]) for row in body for cell in row[2:] if "e" not in cell.lower()),
                   default=0)
    data = np.array([[float(cell) for cell in row] for row in body]).reshape(len(body), len(header))
    return HostRun(data[:, 1], {name: data[:, columns[name]] for name in wanted},
                   resolution=0.5 * 10.0 ** -decimals)


# --------------------------------------------------------------------------------------
# win64 host under wine


def _first_program(candidates: Sequence[str]) -> str | None:
    for candidate in candidates:
        found = candidate if os.path.isabs(candidate) and os.access(candidate, os.X_OK) else shutil.which(candidate)
        if found:
            return found
    return None


def win64_unavailable() -> str | None:
    """None when the mingw cross compiler and wine are installed, else what is missing."""
    missing = [what for what, program in ((MINGW_GCC, shutil.which(MINGW_GCC)),
                                          ("wine64", _first_program(WINE_CANDIDATES)))
               if program is None]
    return f"not installed: {', '.join(missing)}" if missing else None


def build_win64_host(folder: Path) -> Path:
    """Cross-compile native_host/host_win64.c into ``folder``/host_win64.exe (static: no DLLs needed).

    mingw's own printf/strtod (``__USE_MINGW_ANSI_STDIO``) print and read every double exactly.
    """
    from native_host import hostlib

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    executable = folder / "host_win64.exe"
    _finished(subprocess.run(
        [MINGW_GCC, "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-D__USE_MINGW_ANSI_STDIO=1",
         f"-I{hostlib.fmi2_include_dir()}", "-static", str(WIN64_HOST_SOURCE), "-o", str(executable)],
        capture_output=True, text=True), MINGW_GCC)
    return executable


def windows_path(path: Path) -> str:
    """The path wine shows a Windows program for a Unix path (drive Z: is the Unix root)."""
    return "Z:" + str(Path(path).resolve()).replace("/", "\\")


class Wine:
    """A private wine prefix (the slow first start happens in the constructor, once)."""

    def __init__(self, prefix: Path):
        self.wine = _first_program(WINE_CANDIDATES)
        if self.wine is None:
            raise RuntimeError("wine64 is not installed")
        self.environment = clean_environment(WINEPREFIX=str(prefix), WINEDEBUG="-all")
        _finished(subprocess.run([self.wine, "wineboot", "--init"], env=self.environment,
                                 capture_output=True, text=True, timeout=300), "wineboot")

    def run(self, command: Sequence[str], timeout: float = 300.0) -> subprocess.CompletedProcess:
        return subprocess.run([self.wine, *command], env=self.environment, capture_output=True,
                              text=True, timeout=timeout)

    def close(self) -> None:
        """Stop this prefix's wineserver (it would linger a few seconds after the last program)."""
        server = _first_program(WINESERVER_CANDIDATES)
        if server:
            subprocess.run([server, "-k"], env=self.environment, capture_output=True)


def win64_host_command(host: Path, fmu_dir: Path, stop_time: float, step_size: float,
                       names: Sequence[str], start_values: Mapping[str, float] | None = None) -> list[str]:
    """The host_win64.exe command line for an unzipped FMU: Real outputs ``names``, Real ``start_values``."""
    from fmpy import read_model_description

    description = read_model_description(str(fmu_dir))
    variables = {v.name: v for v in description.modelVariables}
    for name in [*names, *(start_values or {})]:
        if name not in variables or variables[name].type != "Real":
            raise KeyError(f"{name!r} is not a Real variable of the FMU (the win64 host handles Reals only)")
    settings = [part for n, v in (start_values or {}).items()
                for part in ("--set", f"{variables[n].valueReference}={float(v)!r}")]
    return [str(host), *settings, windows_path(fmu_dir), description.coSimulation.modelIdentifier,
            description.guid, repr(float(stop_time)), repr(float(step_size)),
            ",".join(str(variables[name].valueReference) for name in names)]


def run_win64_host(wine: Wine, host: Path, fmu_dir: Path, stop_time: float, step_size: float,
                   names: Sequence[str], start_values: Mapping[str, float] | None = None) -> HostRun:
    """Simulate an unzipped FMU's win64 DLL in host_win64.exe under wine; rows t_k = k * h, k = 0..n."""
    from native_host import hostlib

    done = _finished(wine.run(win64_host_command(host, fmu_dir, stop_time, step_size, names, start_values)),
                     "host_win64.exe")
    rows = hostlib.parse_rows(done.stdout)[0]
    return HostRun(rows[:, 0], {name: rows[:, i + 1] for i, name in enumerate(names)}, log=done.stderr)


# --------------------------------------------------------------------------------------
# fmpy, the reference the hosts are compared with


def run_fmpy(model: Path, stop_time: float, step_size: float, names: Sequence[str], *,
             start_values: Mapping[str, float | int | bool] | None = None) -> HostRun:
    """fmpy.simulate_fmu with output_interval = step_size (rows t_k = k * h, k = 0..n), in this process."""
    from fmpy import simulate_fmu

    result = simulate_fmu(str(model), stop_time=stop_time, output_interval=step_size, output=list(names),
                          start_values=dict(start_values or {}))
    return HostRun(np.asarray(result["time"], dtype=float),
                   {name: np.asarray(result[name], dtype=float) for name in names})


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "libcosim":
        sys.exit("usage: fmi_hosts.py libcosim REQUEST_JSON")
    _libcosim_child(json.loads(sys.argv[2]))
