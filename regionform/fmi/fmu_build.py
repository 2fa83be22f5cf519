"""Build the regionform FMU: the slave (a pythonfmu Fmi2Slave, laid out as pythonfmu's builder
does), regionform.fmi.model_description for the modelDescription.xml (from the variable table), the
documentation and the native FMI wrapper, written into the FMU zip in one pass.

Every build gets a model identifier ``regionform_n<N>_<hash>`` (regionform.fmi.fmu_files, shared
with the native runtime's build): an FMU in ``dist/`` is reused exactly when nothing that went
into it has changed.
"""

from __future__ import annotations

import os
import py_compile
import re
import shutil
import sys
import tempfile
import zipfile
from importlib import metadata
from pathlib import Path

from ..errors import RegionformError
from ..metrics import METRIC_NAMES
from .groups import mirror_top_level
from .variables import fmu_variables, parameters_from_scenario, require_fmu_model
from .fmu_files import (PACKAGE_DIR, _NOT_IN_FMU, _fmu_src_dir, _native_default, default_values, documentation_html,
                        install_fmu_file, model_identifier)
from ..robots.robot_registry import make_model
from .fmu_description import INDEX_RESOURCE, variable_index_bytes
from .model_description import guid_of, model_description_xml
from .native_build import build_native_fmu
from .value_store import VariableLayout

# The CoSimulation capabilities of the Python runtime's binary (pythonfmu's slave behind our
# native wrapper, or pythonfmu's own), as pythonfmu declares them for the build flags below.
PYTHON_CO_SIMULATION = {
    "needsExecutionTool": "true",
    "canHandleVariableCommunicationStepSize": "true",
    "canInterpolateInputs": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canGetAndSetFMUstate": "true",
    "canSerializeFMUstate": "true",
    "canNotUseMemoryManagementFunctions": "true",
}


RUNTIMES = ("python", "native")


def default_fmu_path(n_robots: int, model: str = "point_mass", dist: Path | None = None, *,
                     groups: bool = False, runtime: str = "python") -> Path:
    ident = model_identifier(n_robots, model, groups=groups, runtime=runtime)
    return Path(dist or Path.cwd() / "dist") / f"{ident}.fmu"


def ensure_fmu(n_robots: int, model: str = "point_mass", dist: Path | None = None, *, quiet: bool = True,
               groups: bool = False, runtime: str = "python") -> Path:
    """The FMU for ``n_robots`` in ``dist`` (default ``./dist``), built if missing or stale;
    ``groups``: one with the [[groups]] parameters; ``runtime``: "python" or "native"."""
    path = default_fmu_path(n_robots, model, dist, groups=groups, runtime=runtime)
    if not path.exists():
        if not quiet:
            print(f"building {path.name} ({n_robots} robots, {runtime} runtime) ...", file=sys.stderr)
        build_fmu(n_robots, path, model=model, groups=groups, runtime=runtime)
    return path


def build_fmu(n_robots: int = 100, output=None, *, model: str = "point_mass", native: bool | None = None,
              groups: bool = False, runtime: str = "python", start_scenario=None) -> Path:
    """Build the FMU for ``n_robots`` robots; ``output`` is a .fmu path or a folder (default dist/).

    ``runtime`` "python" packs the engine with pythonfmu; "native" builds the self-contained
    C runtime (regionform.fmi.native_build), which needs no Python at all. ``native`` (Python
    runtime; default: true unless the environment sets REGIONFORM_FMU_NATIVE=0) replaces
    pythonfmu's binary by our own FMI wrapper, which also runs in non-Python hosts.
    ``groups`` adds the [[groups]] parameters (groups.count, group[g].*, robot[i].group),
    which an FMU for one swarm does without. ``start_scenario``: a scenario whose values become
    the start values and default experiment (by default the paper's ring), so that the FMU
    run with its own defaults is that scenario (the FMI cross-check models).
    """
    if not isinstance(n_robots, int) or isinstance(n_robots, bool) or n_robots < 1:
        raise RegionformError(f"--robots must be a positive integer, got {n_robots!r}")
    if runtime not in RUNTIMES:
        raise RegionformError(f"--runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    if runtime == "native":
        if groups:
            raise RegionformError("--groups: the native runtime has no [[groups]] (use --runtime python)")
        if model != "point_mass":
            raise RegionformError(f"--model {model}: the native runtime covers planar point masses only "
                                  "(use --runtime python)")
        if start_scenario is not None:
            raise RegionformError("start_scenario: the native build starts from the paper's ring only")
        return build_native_fmu(n_robots, output)
    if native is None:
        native = _native_default()
    dyn = make_model(model)
    require_fmu_model(dyn, "--model")
    if start_scenario is not None:
        if (start_scenario.n_robots, start_scenario.model.name) != (n_robots, model):
            raise RegionformError(f"the start scenario has {start_scenario.n_robots} {start_scenario.model.name} "
                                  f"robots, the FMU {n_robots} {model}")
        defaults = parameters_from_scenario(start_scenario)
    else:
        defaults = default_values(n_robots, model)
    if groups:  # every group starts with the swarm's own gains
        defaults.update(mirror_top_level(defaults))
    ident = model_identifier(n_robots, model, native, groups=groups,
                             start_values=None if start_scenario is None else defaults)
    output = Path(output) if output is not None else Path.cwd() / "dist"
    target = output if output.suffix == ".fmu" else output / f"{ident}.fmu"
    variables = fmu_variables(n_robots, dyn, groups=groups)
    experiment = None if start_scenario is None else {
        "startTime": repr(start_scenario.start_time), "stopTime": repr(start_scenario.stop_time),
        "stepSize": repr(start_scenario.output_interval)}
    # The description first: its content hash is the GUID, which the slave carries too.
    xml = model_description_xml(variables, defaults, model_identifier=ident, co_simulation=PYTHON_CO_SIMULATION,
                                description=f"Region following formation control of a swarm ({ident})",
                                default_experiment=experiment)
    guid = guid_of(xml)
    package_name = f"regionform_{ident.rsplit('_', 1)[1]}"
    class_name = ident  # pythonfmu's binary takes the class name for the model identifier
    script = ((_fmu_src_dir() / "slave_template.py").read_text()
              .replace("__N_ROBOTS__", str(n_robots))
              .replace("__MODEL_NAME__", model)
              .replace("__GROUPS__", str(bool(groups)))
              .replace("__PACKAGE__", package_name)
              .replace("__CLASS_NAME__", class_name)
              .replace("__GUID__", guid))
    resources = {
        f"{ident}.py": script,
        "slavemodule.txt": ident,  # which module pythonfmu's loader (and our wrapper) imports
        # the slave's value layout with these start values, checked against the GUID on load
        "layout.npz": VariableLayout(variables, METRIC_NAMES).with_starts(defaults).to_bytes(guid),
        # the master's index of the variables, read instead of the description's XML when the GUIDs agree
        INDEX_RESOURCE.removeprefix("resources/"): variable_index_bytes(variables, guid),
        "requirements.txt": _requirements(),
    }
    documentation = documentation_html(ident, n_robots, variables, defaults,
                                       **({} if start_scenario is None else {"starts": f"scenario {start_scenario.name}"}))
    with tempfile.TemporaryDirectory(prefix="regionform_build_") as tmp:
        final = Path(tmp) / "final.fmu"
        _write_python_fmu(final, ident, package_name, xml, resources, documentation, native, guid)
        _add_bytecode(final)
        install_fmu_file(final, target)
    return target


def _write_python_fmu(path: Path, ident: str, package_name: str, xml: bytes, resources: dict, documentation: str,
                      native: bool, guid: str) -> None:
    """The Python runtime's FMU in one pass, laid out as pythonfmu's builder lays it out:
    ``resources/`` holds the slave script, pythonfmu's own modules, this package's copy as
    ``package_name`` and the files of ``resources``; ``binaries/`` our native wrapper
    (``native``) or pythonfmu's stock binaries. Nothing is imported or instantiated: every
    variable and start value is in the table, so the build costs the same per variable as
    writing its description."""
    import pythonfmu

    pythonfmu_dir = Path(pythonfmu.__file__).resolve().parent
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as fmu:
        fmu.writestr("modelDescription.xml", xml)
        fmu.writestr("documentation/index.html", documentation)
        for name, text in resources.items():
            fmu.writestr(f"resources/{name}", text)
        for module in sorted(pythonfmu_dir.glob("*.py")):  # the slave's base class travels inside
            fmu.write(module, f"resources/pythonfmu/{module.name}")
        for source in _package_files():
            fmu.write(source, f"resources/{package_name}/{source.relative_to(PACKAGE_DIR).as_posix()}")
        if native:
            for info, data in _wrapper_entries(ident, guid):
                fmu.writestr(info, data)
            return
        stock = pythonfmu_dir / "resources" / "binaries"
        for binary in sorted(p for p in stock.rglob("*") if p.suffix in (".so", ".dll", ".dylib")):
            relative = binary.relative_to(stock)
            fmu.write(binary, f"binaries/{relative.parent.as_posix()}/{ident}{binary.suffix}")


def _package_files() -> list[Path]:
    """The package's files that go into the FMU's copy of it (shutil.copytree with _NOT_IN_FMU ignored)."""
    ignored = shutil.ignore_patterns(*_NOT_IN_FMU)
    files = []
    for folder, subfolders, names in os.walk(PACKAGE_DIR, followlinks=True):
        skip = ignored(folder, subfolders + names)
        subfolders[:] = sorted(d for d in subfolders if d not in skip)
        files += [Path(folder) / name for name in sorted(names) if name not in skip]
    return files


def _requirements() -> str:
    """resources/requirements.txt: the ranges regionform itself declares (pyproject.toml), not
    this machine's versions, bounded above by the next major release of the installed one."""
    declared = {}
    try:
        for requirement in metadata.requires("regionform") or ():
            match = re.match(r"\s*([A-Za-z0-9_.-]+)\s*([^;]*)", requirement)
            if match and ";" not in requirement:
                declared[match.group(1).lower()] = match.group(2).strip()
    except metadata.PackageNotFoundError:
        pass
    lines = [f"# CPython {sys.version_info[0]}.{sys.version_info[1]} (the minor version this FMU's "
             "wrapper was built for); pythonfmu and regionform travel inside the FMU"]
    for name, why in (("numpy", ""), ("scipy", ""), ("numba", "  # optional: the compiled point-mass kernel")):
        lower = declared.get(name, "")
        try:
            major = int(metadata.version(name).split(".")[0])
            upper = f"<{major + 1}"
        except (metadata.PackageNotFoundError, ValueError):
            upper = ""
        spec = ",".join(part for part in (lower, upper) if part)
        lines.append(f"{name}{spec}{why}")
    return "\n".join(lines) + "\n"


def _wrapper_entries(ident: str, guid: str):
    from .._fmu_src.native.build_native import wrapper_entries

    return wrapper_entries(ident, guid)


def _add_bytecode(fmu: Path) -> None:
    """This Python's bytecode beside every Python source in ``fmu``'s resources (checked-hash
    .pyc files, which Python uses while the source is unchanged, whatever its file times): a
    host unpacks the FMU into a new folder at every start, so without them the package copy
    would be compiled from source at every instantiation. Other Python versions ignore them."""
    with tempfile.TemporaryDirectory(prefix="regionform_pyc_") as tmp, \
            zipfile.ZipFile(fmu, "a", zipfile.ZIP_DEFLATED) as z:
        source, compiled = Path(tmp) / "source.py", Path(tmp) / "compiled.pyc"
        for name in [n for n in z.namelist() if n.startswith("resources/") and n.endswith(".py")]:
            source.write_bytes(z.read(name))
            py_compile.compile(str(source), cfile=str(compiled), dfile=name, doraise=True,
                               invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)
            folder, _, file = name.rpartition("/")
            z.write(compiled, arcname=f"{folder}/__pycache__/{file[:-3]}.{sys.implementation.cache_tag}.pyc")


def native_build_tools():
    """(find_compiler, fmi2_include_dir) of the native build, for other C FMUs (the leader)."""
    from .._fmu_src.native import build_native

    return build_native._find_compiler, build_native._fmi2_include_dir


