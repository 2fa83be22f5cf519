"""Build the regionform FMU: pythonfmu for the slave, regionform.model_description for the
modelDescription.xml (from the variable table), the documentation and the native FMI wrapper.

Every build gets a model identifier ``regionform_n<N>_<hash>`` where the hash covers the
package sources, the slave template, the robot count and the dynamics model: FMUs of
different sizes (or versions) never share a Python module in one process, and an FMU in
``dist/`` is reused exactly when nothing that went into it has changed.
"""

from __future__ import annotations


import hashlib
import html
import json
import os
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from . import package_data
from .errors import FMUError, RegionformError

PACKAGE_DIR = Path(__file__).resolve().parent
BUILD_VERSION = "1"  # bump to force rebuilds when the build itself changes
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


# Folders of the installed package that are not part of the FMU's copy of it: the FMU's own
# sources and the shipped scenario and sweep files (the FMU's start values are built in).
_NOT_IN_FMU = ("__pycache__", "_fmu_src", "_scenarios", "_sweeps")


def _fmu_src_dir() -> Path:
    return package_data.shipped_folder(package_data.FMU_SOURCES)


def _defaults_scenario_name(model: str) -> str:
    """The shipped scenario whose values are the FMU's start values."""
    return {"unicycle": "unicycle_ring", "point_mass_3d": "sphere_shell_3d"}.get(model, "ring")


def _source_files(model: str):
    files = sorted(p for p in PACKAGE_DIR.rglob("*.py") if not set(_NOT_IN_FMU).intersection(p.parts))
    src = _fmu_src_dir()
    files += sorted(p for p in src.rglob("*") if p.is_file() and p.suffix in (".py", ".c", ".h") and "__pycache__" not in p.parts)
    return files + [package_data.shipped_file(package_data.SCENARIOS, _defaults_scenario_name(model))]


def _native_default() -> bool:
    return os.environ.get("REGIONFORM_FMU_NATIVE", "1") != "0"


RUNTIMES = ("python", "native")


def model_identifier(n_robots: int, model: str = "point_mass", native: bool | None = None, *,
                     groups: bool = False, runtime: str = "python", start_values: dict | None = None) -> str:
    """``regionform_n<N>_<hash>`` (``regionform_native_n<N>_<hash>`` for the native runtime);
    ``start_values`` other than the default ones go into the hash."""
    native = _native_default() if native is None else native
    key = (f"{BUILD_VERSION}|{n_robots}|{model}|{native}|{bool(groups)}" if runtime == "python"
           else f"{BUILD_VERSION}|{n_robots}|{runtime}")
    digest = hashlib.sha256(key.encode())
    if start_values is not None:  # an FMU whose start values are a scenario's (build_fmu(start_scenario=...))
        digest.update(json.dumps(start_values, sort_keys=True).encode())
    for path in _source_files(model):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    prefix = "regionform" if runtime == "python" else f"regionform_{runtime}"
    return f"{prefix}_n{n_robots}_{digest.hexdigest()[:10]}"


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
    C runtime (regionform.native_build), which needs no Python at all. ``native`` (Python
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
        from .native_build import build_native_fmu

        if start_scenario is not None:
            raise RegionformError("start_scenario: the native build starts from the paper's ring only")
        return build_native_fmu(n_robots, output)
    if native is None:
        native = _native_default()
    from .robot_registry import make_model
    from .fmi_groups import mirror_top_level
    from .fmi_variables import fmu_variables, parameters_from_scenario
    from .model_description import model_description_xml

    dyn = make_model(model)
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
    guid = ET.fromstring(xml).get("guid")
    package_name = f"regionform_{ident.rsplit('_', 1)[1]}"
    class_name = ident  # pythonfmu uses the class name as the model identifier

    with tempfile.TemporaryDirectory(prefix="regionform_build_") as tmp:
        tmp = Path(tmp)
        shutil.copytree(PACKAGE_DIR, tmp / package_name, ignore=shutil.ignore_patterns(*_NOT_IN_FMU))
        template = (_fmu_src_dir() / "slave_template.py").read_text()
        script = tmp / f"{ident}.py"
        script.write_text(
            template.replace("__N_ROBOTS__", str(n_robots))
            .replace("__MODEL_NAME__", model)
            .replace("__GROUPS__", str(bool(groups)))
            .replace("__PACKAGE__", package_name)
            .replace("__CLASS_NAME__", class_name)
            .replace("__GUID__", guid)
        )
        (tmp / "defaults.json").write_text(json.dumps(defaults))
        (tmp / "requirements.txt").write_text(_requirements())
        doc_dir = tmp / "doc"
        doc_dir.mkdir()
        (doc_dir / "index.html").write_text(documentation_html(
            ident, n_robots, variables, defaults,
            **({} if start_scenario is None else {"starts": f"scenario {start_scenario.name}"})))
        raw = tmp / "raw.fmu"
        _run_pythonfmu(script, raw, [tmp / package_name, tmp / "defaults.json", tmp / "requirements.txt"], doc_dir, package_name, ident)
        final = tmp / "final.fmu"
        _replace_model_description(raw, final, variables, xml)
        if native:
            _install_native_wrapper(final, ident)
        install_fmu_file(final, target)
    return target


def install_fmu_file(final: Path, target: Path) -> None:
    """Copy a finished FMU to ``target`` atomically (no half-written file is ever visible)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    # A staging file of its own: two builds of the same FMU may run at once (two shells,
    # campaign workers); each replace is atomic and both FMUs are identical.
    fd, staged = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        shutil.copyfile(final, staged)
        os.chmod(staged, 0o644)
        os.replace(staged, target)
    finally:
        if os.path.exists(staged):
            os.unlink(staged)


def default_values(n_robots: int, model: str = "point_mass") -> dict:
    """The FMU's start values (name -> value): the paper's ring (unicycle_ring for --model
    unicycle, sphere_shell_3d for --dim 3; docs/three_d.md) with ``n_robots`` robots, always
    the shipped file, whatever the working directory holds."""
    from .fmi_variables import parameters_from_scenario
    from .scenario import load_scenario

    defaults_name = _defaults_scenario_name(model)
    try:
        defaults_scenario = load_scenario(package_data.shipped_file(package_data.SCENARIOS, defaults_name),
                                          overrides={"robots.count": n_robots})
    except RegionformError as exc:
        raise FMUError(f"cannot derive the FMU's start values from the shipped {defaults_name} scenario: {exc}") from None
    return parameters_from_scenario(defaults_scenario)


def _requirements() -> str:
    """resources/requirements.txt: the ranges regionform itself declares (pyproject.toml), not
    this machine's versions, bounded above by the next major release of the installed one."""
    import re
    from importlib import metadata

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


def _run_pythonfmu(script, dest, project_files, doc_dir, package_name, ident) -> None:
    from pythonfmu import FmuBuilder

    saved_path = list(sys.path)
    saved_modules = set(sys.modules)
    try:
        FmuBuilder.build_FMU(
            script,
            dest=dest,
            project_files=project_files,
            documentation_folder=doc_dir,
            canGetAndSetFMUstate=True,
            canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True,
            needsExecutionTool=True,
        )
    except RegionformError:
        raise
    except Exception as exc:  # pythonfmu raises plain exceptions: give them a name and a cause
        raise FMUError(f"pythonfmu failed to build {ident}: {type(exc).__name__}: {exc}") from exc
    finally:
        # The builder imports the slave from the temporary folder; forget it, so that a later
        # load of the real FMU in this process imports its own copy.
        sys.path[:] = saved_path
        for name in set(sys.modules) - saved_modules:
            if name == ident or name == package_name or name.startswith(package_name + "."):
                del sys.modules[name]


def _replace_model_description(raw: Path, final: Path, variables, xml: bytes) -> None:
    """Copy the FMU ``raw`` that pythonfmu built to ``final`` with regionform's own
    modelDescription.xml (regionform.model_description), after checking that pythonfmu
    declared the same variables in the same order."""
    with zipfile.ZipFile(raw) as zin:
        root = ET.fromstring(zin.read("modelDescription.xml"))
        declared = [(sv.get("name"), sv.get("valueReference")) for sv in root.find("ModelVariables")]
        expected = [(v.name, str(vr)) for vr, v in enumerate(variables)]
        if declared != expected:
            wrong = next((d, e) for d, e in zip(declared + [None] * len(expected), expected) if d != e)
            raise FMUError(f"pythonfmu declared the variables out of order at {wrong[0]} / {wrong[1]}")
        with zipfile.ZipFile(final, "w", zipfile.ZIP_DEFLATED) as zout:
            for item in zin.infolist():
                data = xml if item.filename == "modelDescription.xml" else zin.read(item.filename)
                zout.writestr(item, data)


def _install_native_wrapper(fmu: Path, ident: str) -> None:
    from ._fmu_src.native.build_native import install_wrapper

    install_wrapper(fmu, ident)


def native_build_tools():
    """(find_compiler, fmi2_include_dir) of the native build, for other C FMUs (the leader)."""
    from ._fmu_src.native import build_native

    return build_native._find_compiler, build_native._fmi2_include_dir


# What a host may rely on, for both runtimes (tests/fmi_call_sequences.py drives every rule).
CALLING_RULES_HTML = """<h2>Calling rules a host can rely on</h2>
<ul>
<li><b>fmi2Instantiate</b>: co-simulation only. The GUID must be the one in this FMU's modelDescription.xml;
another GUID (the description of another FMU or of another build) gives NULL and a logged message naming both.
Memory callbacks are optional (canNotUseMemoryManagementFunctions="true"): pass allocateMemory and freeMemory
both or neither. Without a logger, messages go to standard error.</li>
<li><b>Messages</b>: every fmi2Error and fmi2Discard comes with a logged message saying why, in full. Warnings
(category logStatusWarning) are always logged: for the Python runtime every fallback at instantiation (the
recorded Python environment, libpython or Python home missing, numba missing, packages found outside the
recorded environment). Information (fmi2OK, category logAll: which libpython, Python home, site folders and kernel
an instance uses) only with loggingOn / fmi2SetDebugLogging.</li>
<li><b>Order</b>: parameters and inputs may be set after fmi2Instantiate and in initialisation mode;
fmi2SetupExperiment (finite start time) and fmi2EnterInitializationMode only once, before initialisation;
fmi2ExitInitializationMode checks the parameters: fmi2Error naming the first bad one, and the instance stays in
initialisation mode to be corrected. Then fmi2DoStep(t, h) needs t = the end of the previous step (the start time
first), h &gt; 0 and finite, and at most 10<sup>7</sup> RK4 steps of simulation.step per call; anything else is
fmi2Error and changes nothing. Parameters of variability "tunable" (the gains) may be set between steps and act
from the next step; the other parameters are fixed after initialisation; inputs may change before any step.
fmi2Terminate only after initialisation; after it only gets, FMU states, fmi2Reset and fmi2FreeInstance.</li>
<li><b>Failures</b>: an illegal call returns fmi2Error (never fmi2Fatal) and leaves the instance as it was.
A diverging step returns fmi2Discard; further steps are fmi2Error, while fmi2SetFMUstate to an earlier state or
fmi2Reset (a fresh instance with the start values) continue.</li>
<li><b>FMU states</b>: fmi2GetFMUstate / fmi2SetFMUstate at any time; replays are bit-identical, also from a
serialised state into a fresh instance of the same FMU. A serialised state is a versioned binary layout (magic,
format version, GUID and model identifier, sizes, raw little-endian arrays, CRC-32 checksum): data only, nothing
in it is ever executed or imported. fmi2DeSerializeFMUstate refuses with fmi2Error and a message naming the
failed check any blob that is not such a state, of another format version, truncated or extended, corrupted,
or written by another build (other robot count, model or version of the FMU): states are for this FMU only.</li>
<li><b>Threads</b>: any host thread may call; several instances may step at the same time in different threads
and give the same numbers as one instance alone.</li>
</ul>"""


def documentation_html(ident, n_robots, variables, defaults, host_needs: str | None = None,
                       starts: str = "the paper's ring (sec. IV-A)") -> str:
    """The FMU's documentation/index.html; ``host_needs`` is the HTML of its "What the host
    machine needs" list (default: the Python runtime's); ``starts`` what the start values are."""
    rows = []
    for vr, v in enumerate(variables):
        start = defaults.get(v.name, v.start)
        rows.append(
            "<tr>" + "".join(
                f"<td>{html.escape(str(x))}</td>"
                for x in (vr, v.name, v.type, v.causality, v.unit, "" if start is None else start, v.description)
            ) + "</tr>"
        )
    py = sys.version_info
    if host_needs is None:
        host_needs = f"""<li>CPython {py.major}.{py.minor} (64-bit Linux), the version that built this FMU, with numpy and scipy installed
(see <code>resources/requirements.txt</code>); no other package, pythonfmu and regionform travel inside the FMU.</li>
<li>In a Python host (fmpy) the host's interpreter is used. In any other host the FMU loads libpython itself:
by default the one recorded at build time in <code>resources/python_env.json</code>; override with the
environment variables <code>REGIONFORM_LIBPYTHON</code> (path of libpython3.x.so), <code>REGIONFORM_PYTHONHOME</code>
(the interpreter's prefix) and <code>REGIONFORM_PYTHONPATH</code> (extra folders holding numpy and scipy, separated
by <code>:</code>). When Python cannot start, fmi2Instantiate logs what it tried and returns NULL.</li>"""
    hold = """<p>The external reference (reference.use_external) is a second-order hold: from the communication point
t_c the region reference is x_o(t) = x + vx (t - t_c) + ax (t - t_c)^2 / 2, exact for motion of constant
acceleration.</p>
"""
    if any(v.name == "reference.derivatives" for v in variables):
        hold = hold.replace("</p>", """ A host that connects only reference.x and reference.y sets reference.derivatives = 1:
the velocity and acceleration then come from the quadratic through the positions at the last three communication
points (the line through two at the second, zero at the first), so the controller keeps its feed-forward x_o' and
x_o'' (eqs. 14-15).</p>""")
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{ident}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:auto}} td,th{{border-bottom:1px solid #ccc;padding:2px 6px}}</style>
</head><body>
<h1>{ident}: region following formation control, {n_robots} robots</h1>
<p>FMI 2.0 co-simulation FMU of the controller of Cheah, Hou and Slotine, "Region following formation control
for multi-robot systems" (eqs. 1-20): {n_robots} fully actuated point-mass robots move as a group inside a moving
region while keeping a minimum distance r from each other. Start values reproduce {html.escape(starts)}.</p>
<h2>What the host machine needs</h2>
<ul>
{host_needs}
</ul>
<h2>Using it</h2>
<p>Set parameters before initialisation; they are validated when the outputs are first read in Initialization
Mode and in fmi2ExitInitializationMode, which return fmi2Error with a message naming the parameter when one is out
of range (min/max in the model description give the closed ranges; the codes of every Integer choice are in its
description). In Initialization Mode the outputs hold the start state: positions from their start values, the
metrics with the external reference when reference.use_external is set. The gains (variability tunable: K_s, k_p,
k_ij, k_l, alpha, gamma, L, adapt, max_speed and the groups' gains) may be set between steps and act from the next
step on; the FMU state carries them, so replays stay bit-identical. Each communication step is split into
ceil(h / simulation.step) equal RK4 steps. A diverging run (a robot faster than simulation.max_speed, or a state
that is not finite) returns fmi2Discard from fmi2DoStep with a message naming time and robot; the outputs then hold
the state at the time fmi2GetRealStatus(fmi2LastSuccessfulTime) reports.</p>
{hold}<p>Outputs have no direct feedthrough (ModelStructure lists them with dependencies=""). The FMU supports
fmi2GetFMUstate/SetFMUstate and serialisation (replays are bit-identical), fmi2Reset and variable communication
step sizes. Units are SI with their BaseUnit; angles carry the rad exponent (deg = pi/180 rad).</p>
<h2>Robots leaving and joining</h2>
<p>Set <code>robot[i].active</code> false and robot i is frozen where it is, at rest: its <code>vx</code>,
<code>vy</code> outputs read 0 and nobody sees it. Set it true again and the robot starts at rest where it left,
unless <code>robot[i].x_entry</code>/<code>y_entry</code> hold a position (their start value NaN means "where it
left"). Inputs are applied at the next fmi2DoStep.</p>
<p>Driving one input from fmpy: fmpy prints <code>Warning: missing input for variable ...</code> for every input
missing from the signal table it is given, so give it every input, the undriven ones at their start values:</p>
<pre>inputs = [v for v in read_model_description(fmu).modelVariables if v.causality == "input"]
signals = np.zeros(3, dtype=[("time", float)] + [(v.name, bool if v.type == "Boolean" else float) for v in inputs])
signals["time"] = [0.0, 2.0, 4.0]
for v in inputs:
    signals[v.name] = v.start in ("true", "1") if v.type == "Boolean" else float(v.start)
signals["robot[7].active"] = [True, False, True]   # robot 7 leaves at 2 s, rejoins where it left at 4 s
simulate_fmu(fmu, stop_time=6.0, input=signals)</pre>
{CALLING_RULES_HTML}
<h2>Variables</h2>
<table><tr><th>vr</th><th>name</th><th>type</th><th>causality</th><th>unit</th><th>start</th><th>meaning</th></tr>
{chr(10).join(rows)}
</table></body></html>
"""
