"""What every regionform FMU build shares, the Python runtime's (regionform.fmi.fmu_build) and the
native one's (regionform.fmi.native_build): the model identifier, the start values, the
documentation page and installing the finished file.

The model identifier ``regionform_n<N>_<hash>`` hashes the package sources, the slave
template, the robot count and the dynamics model: FMUs of different sizes (or versions) never
share a Python module in one process, and an FMU in ``dist/`` is reused exactly when nothing
that went into it has changed.
"""

from __future__ import annotations

import hashlib
import html
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from .. import package_data
from ..errors import FMUError, RegionformError
from ..scenario.core import load_scenario
from .variables import parameters_from_scenario

PACKAGE_DIR = Path(__file__).resolve().parent.parent  # regionform/, above this fmi/ subpackage
BUILD_VERSION = "1"  # bump to force rebuilds when the build itself changes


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
    defaults_name = _defaults_scenario_name(model)
    try:
        defaults_scenario = load_scenario(package_data.shipped_file(package_data.SCENARIOS, defaults_name),
                                          overrides={"robots.count": n_robots})
    except RegionformError as exc:
        raise FMUError(f"cannot derive the FMU's start values from the shipped {defaults_name} scenario: {exc}") from None
    return parameters_from_scenario(defaults_scenario)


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
        # one escape per row: the cells joined by NUL (no cell holds one, escape keeps it)
        cells = f"{vr}\0{v.name}\0{v.type}\0{v.causality}\0{v.unit}\0{'' if start is None else start}\0{v.description}"
        rows.append("<tr><td>" + html.escape(cells).replace("\0", "</td><td>") + "</td></tr>")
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
