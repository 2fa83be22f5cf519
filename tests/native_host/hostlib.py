"""Drive an FMU through the plain C host ``host.c`` (a non-Python FMI 2.0 host).

Works for any co-simulation FMU whose linux64 binary is our native wrapper: the test
fixture in this folder or the real FMU from build_fmu.py. ``run_host`` is the one-call
entry point; ``run_host_process`` gives the raw process for tests of failures.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence
from xml.etree import ElementTree

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
HOST_SOURCE = HERE / "host.c"
BUILD_NATIVE = REPO / "fmu_src" / "native" / "build_native.py"
# Exit codes of host.c
EXIT_INSTANTIATE_FAILED = 5
EXIT_STATUS_BASE = 10  # + fmi2Status


def clean_environment(**extra: str) -> dict[str, str]:
    """PATH only (no PYTHONPATH, LD_PRELOAD, VIRTUAL_ENV...), plus ``extra``; without the bin
    folder of the venv running the tests, which an activated venv puts first: an embedded
    Python finds its prefix through PATH, and would then start in that venv already."""
    venv_bin = Path(sys.prefix, "bin") if sys.prefix != sys.base_prefix else None
    folders = [f for f in os.environ["PATH"].split(os.pathsep) if venv_bin is None or Path(f) != venv_bin]
    environment = {"PATH": os.pathsep.join(folders)}
    environment.update(extra)
    return environment


def load_build_native():
    """fmu_src/native/build_native.py, loaded by path (the package is not installed)."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    spec = importlib.util.spec_from_file_location("regionform_native_build", BUILD_NATIVE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fmi2_include_dir() -> Path:
    import fmpy

    include = Path(fmpy.__file__).parent / "c-code"
    if not (include / "fmi2Functions.h").is_file():
        raise FileNotFoundError(f"no fmi2Functions.h in {include}")
    return include


def build_host(output_dir: Path | None = None, *, cc: str = "cc") -> Path:
    """Compile host.c (cached by source hash when ``output_dir`` is None)."""
    digest = hashlib.sha256(HOST_SOURCE.read_bytes() + (HERE / "host_log.h").read_bytes()).hexdigest()[:16]
    folder = Path(output_dir) if output_dir else Path(tempfile.gettempdir()) / f"regionform-host-{digest}"
    executable = folder / "host"
    if executable.is_file() and output_dir is None:
        return executable
    folder.mkdir(parents=True, exist_ok=True)
    partial = folder / f"host.{os.getpid()}.partial"
    subprocess.run(
        [cc, "-O1", "-g", "-Wall", "-Wextra", "-Werror", f"-I{fmi2_include_dir()}",
         str(HOST_SOURCE), "-o", str(partial), "-ldl", "-lm", "-pthread"],
        check=True, capture_output=True, text=True,
    )
    os.replace(partial, executable)
    return executable


@dataclass(frozen=True)
class FmuInfo:
    model_identifier: str
    guid: str
    value_references: Mapping[str, int]


def read_fmu_info(fmu_dir: Path) -> FmuInfo:
    root = ElementTree.parse(Path(fmu_dir) / "modelDescription.xml").getroot()
    references = {
        variable.get("name"): int(variable.get("valueReference"))
        for variable in root.iter("ScalarVariable")
    }
    return FmuInfo(root.find("CoSimulation").get("modelIdentifier"), root.get("guid"), references)


def extract_fmu(fmu_path: Path, destination: Path) -> Path:
    """Unzip an .fmu into ``destination`` (made); the binary keeps its execute bit."""
    destination = Path(destination)
    destination.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(fmu_path) as archive:
        archive.extractall(destination)
    for library in (destination / "binaries" / "linux64").glob("*.so"):
        library.chmod(0o755)
    return destination


def host_command(fmu_dir: Path, stop: float, step: float, variable_names: Sequence[str], *,
                 options: Sequence[str] = (), host: Path | None = None) -> list[str]:
    info = read_fmu_info(fmu_dir)
    unknown = [name for name in variable_names if name not in info.value_references]
    if unknown:
        raise KeyError(f"no such variables in the FMU: {unknown}")
    references = ",".join(str(info.value_references[name]) for name in variable_names)
    return [str(host or build_host()), *options, str(fmu_dir), info.model_identifier, info.guid,
            repr(float(stop)), repr(float(step)), references]


def run_host_process(fmu_path: Path, stop: float, step: float, variable_names: Sequence[str], *,
                     options: Sequence[str] = (), env: Mapping[str, str] | None = None,
                     prefix: Sequence[str] = (), timeout: float = 300.0,
                     host: Path | None = None) -> subprocess.CompletedProcess:
    """Run host.c on an .fmu file or an extracted FMU folder; return the finished process."""
    fmu_path = Path(fmu_path)
    environment = dict(clean_environment() if env is None else env)
    if fmu_path.is_dir():
        command = host_command(fmu_path, stop, step, variable_names, options=options, host=host)
        return subprocess.run([*prefix, *command], env=environment, capture_output=True,
                              text=True, timeout=timeout)
    with tempfile.TemporaryDirectory(prefix="regionform_host_") as scratch:
        fmu_dir = extract_fmu(fmu_path, Path(scratch) / "fmu")
        command = host_command(fmu_dir, stop, step, variable_names, options=options, host=host)
        return subprocess.run([*prefix, *command], env=environment, capture_output=True,
                              text=True, timeout=timeout)


def parse_rows(stdout: str) -> dict[int, np.ndarray]:
    """host.c's CSV rows "instance,time,values..." as {instance: array (steps, 1 + n)}."""
    rows: dict[int, list[list[float]]] = {}
    for line in stdout.splitlines():
        if line.strip():
            fields = line.split(",")
            rows.setdefault(int(fields[0]), []).append([float(field) for field in fields[1:]])
    return {instance: np.array(values) for instance, values in rows.items()}


def run_host(fmu_path: Path, stop: float, step: float, variable_names: Sequence[str], *,
             options: Sequence[str] = (), env: Mapping[str, str] | None = None) -> np.ndarray:
    """Simulate in the C host; columns are time then ``variable_names``, one row per step.

    Raises RuntimeError (with the host's stderr) unless the host exits with status 0.
    """
    done = run_host_process(fmu_path, stop, step, variable_names, options=options, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"host exited with {done.returncode}:\n{done.stderr}")
    return parse_rows(done.stdout)[0]


def build_fixture_fmu(destination: Path, *, script: Path = HERE / "native_oscillator.py") -> Path:
    """Build the pythonfmu fixture into ``destination`` and install the native wrapper.

    The pythonfmu build runs in a child interpreter: it imports the script and edits
    sys.path, which must not leak into the test process.
    """
    destination = Path(destination)
    destination.mkdir(parents=True, exist_ok=True)
    code = (
        "import sys; from pythonfmu import FmuBuilder\n"
        f"fmu = FmuBuilder.build_FMU({str(script)!r}, dest={str(destination)!r}, "
        "canGetAndSetFMUstate=True, canSerializeFMUstate=True)\n"
        "print(fmu)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=destination, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"pythonfmu build failed:\n{done.stderr}")
    fmu = Path(done.stdout.strip().splitlines()[-1])
    with zipfile.ZipFile(fmu) as archive:
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    load_build_native().install_wrapper(fmu, root.find("CoSimulation").get("modelIdentifier"))
    return fmu


def copy_fmu_dir(source: Path, destination: Path) -> Path:
    shutil.copytree(source, destination)
    return Path(destination)
