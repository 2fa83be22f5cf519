"""Build the self-contained ("native") FMU: the paper's model in C99, no Python inside.

The FMU's variables are the Python FMU's (:func:`regionform.fmi.variables.fmu_variables`),
less what the native runtime does not cover (groups, rotating and scaling regions); its
modelDescription and documentation come from the same code as the Python build
(:func:`regionform.fmi.model_description.model_description_xml`, ``fmu_files.documentation_html``). From that
table this module generates ``rf_model_data.c``: one row per value reference with the engine
field it maps to (the field codes are read from ``rf_model.h``, never copied), the names and
the start values. The C sources go into the FMU's ``sources/`` folder and are declared in
the modelDescription, so any tool can compile them; ``binaries/linux64`` holds them compiled
with gcc ``-O2 -std=c99 -ffp-contract=off`` (never -ffast-math; loops vectorised, see COMPILE_FLAGS),
linked against libc and libm only, and ``binaries/win64`` the same sources cross-compiled with MinGW-w64 (KERNEL32 and msvcrt only)
when the build machine has it.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..errors import FMUError, RegionformError, ScenarioError
from ..robots.robot_registry import make_model
from .fmu_files import _fmu_src_dir, default_values, documentation_html, install_fmu_file, model_identifier
from .model_description import guid_of, model_description_xml
from .variables import MAX_OBJECTIVES, PATH_CODES, SHAPE_CODES, fmu_variables, parameters_from_scenario

MODEL_SOURCES = ("rf_engine.c", "rf_engine_setup.c", "rf_pairs.c", "rf_geometry.c", "rf_distance.c", "rf_paths.c",
                 "rf_values.c", "rf_state.c", "rf_fmi2.c")
GENERATED_SOURCE = "rf_model_data.c"
GENERATION_TOOL_MARK = "(native runtime)"
WIN64_CC = "x86_64-w64-mingw32-gcc"  # Debian: gcc-mingw-w64-x86-64
# mingw's own C99 printf for the model's messages (msvcrt's prints exponents with 3 digits)
WIN64_FLAGS = ("-D__USE_MINGW_ANSI_STDIO=1", "-s")
FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
# -fvect-cost-model=dynamic lets -O2 vectorise the loops over robots (with run-time alias checks),
# -fno-trapping-math lets it evaluate both sides of their `f > 0 ? ... : 0.0` (eqs. 31-32): the same
# IEEE operations on each robot, several at once, so the same numbers; the FMU's outputs equal the
# engine's bit for bit with or without these two (a tool compiling sources/ with plain -O2 gets them
# too, slower).
COMPILE_FLAGS = ("-O2", "-std=c99", "-ffp-contract=off", "-fno-fast-math", "-fvect-cost-model=dynamic",
                 "-fno-trapping-math", "-fvisibility=hidden", "-Wall", "-Wextra")
LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with fmi2Warning status.",
    "logStatusDiscard": "Log messages with fmi2Discard status (a diverged run).",
    "logStatusError": "Log messages with fmi2Error status.",
    "logStatusFatal": "Log messages with fmi2Fatal status.",
    "logAll": "Log all messages.",
}

# Variables of the Python FMU the native runtime leaves out: [[groups]] and rotating / scaling
# regions. A scenario needing them is refused before building (unsupported_key).
_NOT_COVERED = re.compile(
    r"^(groups\.|group\[|controller\.inter_group_|robot\[\d+\]\.group$|region\.rotation\.|region\.scale\."
    r"|reference\.(use_external_motion|angle|omega|omega_dot|scale|scale_rate|scale_accel)$)")
_AXIS = {"x": 0, "y": 1}
_SCALARS = {
    "simulation.step": "STEP", "simulation.max_speed": "MAX_SPEED", "controller.kp": "KP",
    "controller.kij": "KIJ", "controller.alpha": "ALPHA", "controller.gamma": "GAMMA", "controller.r": "R",
    "controller.rN": "RN", "controller.adapt": "ADAPT", "region.shape": "REGION_SHAPE",
    "region.n_vertices": "REGION_N_VERTICES", "path.kind": "PATH_KIND", "path.radius": "PATH_RADIUS",
    "path.period": "PATH_PERIOD", "path.phase": "PATH_PHASE", "path.clockwise": "PATH_CLOCKWISE",
    "path.n_waypoints": "PATH_N_WAYPOINTS", "reference.use_external": "USE_EXTERNAL",
    "reference.derivatives": "REFERENCE_DERIVATIVES", "V": "OUT_V",
    "max_violation": "OUT_MAX_VIOLATION", "min_spacing": "OUT_MIN_SPACING", "n_inside": "OUT_N_INSIDE",
    "n_active": "OUT_N_ACTIVE",
    **{f"region.{key}": f"REGION_{key.upper()}"
       for key in ("r1", "r2", "radius", "a", "b", "angle", "width", "height", "side")},
}
_PATTERNS = [  # (pattern, field, index from the match)
    (re.compile(r"controller\.Ks\[(\d+)\]"), "KS", lambda m: int(m[1]) - 1),
    (re.compile(r"controller\.kl\[(\d+)\]"), "KL", lambda m: int(m[1]) - 1),
    (re.compile(r"controller\.adaptation_gain\[(\d+)\]"), "ADAPTATION_GAIN", lambda m: int(m[1]) - 1),
    (re.compile(r"region\.(center|offset)_([xy])"), lambda m: f"REGION_{m[1].upper()}", lambda m: _AXIS[m[2]]),
    (re.compile(r"region\.vertex\[(\d+)\]\.([xy])"), "REGION_VERTEX", lambda m: 2 * (int(m[1]) - 1) + _AXIS[m[2]]),
    (re.compile(r"path\.(start|position|velocity|center)_([xy])"), lambda m: f"PATH_{m[1].upper()}",
     lambda m: _AXIS[m[2]]),
    (re.compile(r"path\.waypoint\[(\d+)\]\.([txy])"), lambda m: f"PATH_WAYPOINT_{m[2].upper()}",
     lambda m: int(m[1]) - 1),
    (re.compile(r"reference\.(v|a|)([xy])"), "REFERENCE", lambda m: 2 * ("", "v", "a").index(m[1]) + _AXIS[m[2]]),
    (re.compile(r"robot\[(\d+)\]\.([xy])0"), "ROBOT_X0", lambda m: 2 * (int(m[1]) - 1) + _AXIS[m[2]]),
    (re.compile(r"robot\[(\d+)\]\.(mass|damping|mass_hat0|damping_hat0)"), lambda m: f"ROBOT_{m[2].upper()}",
     lambda m: int(m[1]) - 1),
    (re.compile(r"robot\[(\d+)\]\.active"), "ACTIVE", lambda m: int(m[1]) - 1),
    (re.compile(r"robot\[(\d+)\]\.([xy])_entry"), "ENTRY", lambda m: 2 * (int(m[1]) - 1) + _AXIS[m[2]]),
    (re.compile(r"robot\[(\d+)\]\.([xy])"), "OUT_POSITION", lambda m: 2 * (int(m[1]) - 1) + _AXIS[m[2]]),
    (re.compile(r"robot\[(\d+)\]\.v([xy])"), "OUT_VELOCITY", lambda m: 2 * (int(m[1]) - 1) + _AXIS[m[2]]),
]
_TYPES = {"Real": 0, "Integer": 1, "Boolean": 2}
_CAUSALITIES = {"parameter": 0, "input": 1, "output": 2}
_VARIABILITIES = {"fixed": 0, "tunable": 1, "discrete": 2, "continuous": 3}


def model_dir() -> Path:
    """fmu_src/native_model (installed: regionform/_fmu_src/native_model)."""
    return _fmu_src_dir() / "native_model"


def fmi2_include_dir() -> Path:
    spec = importlib.util.find_spec("fmpy")
    folder = Path(spec.origin).parent / "c-code" if spec is not None and spec.origin else None
    if folder is None or not (folder / "fmi2Functions.h").is_file():
        raise FMUError("fmpy's FMI 2.0 headers (fmpy/c-code/fmi2Functions.h) are missing: pip install fmpy")
    return folder


def c_sources(sources_dir: Path) -> tuple[list[Path], list[Path]]:
    """The C files to compile and the include folders of an FMU's ``sources/`` folder (for
    cross compilers: ``CC -shared -O2 -std=c99 -ffp-contract=off -I<dirs> <files> -lm``)."""
    sources_dir = Path(sources_dir)
    files = [sources_dir / name for name in (*MODEL_SOURCES, GENERATED_SOURCE)]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise FMUError(f"{sources_dir}: not a native-runtime sources folder (missing {', '.join(missing)})")
    return files, [sources_dir]


def native_variables(n_robots: int) -> list:
    """The Python FMU's variable table for planar point masses, less what the runtime lacks."""
    return [v for v in fmu_variables(n_robots, make_model("point_mass")) if not _NOT_COVERED.match(v.name)]


def field_of(name: str) -> tuple[str, int]:
    """(field of rf_model.h without the RF_F_ prefix, index) of an FMU variable name."""
    if name in _SCALARS:
        return _SCALARS[name], 0
    for pattern, field, index in _PATTERNS:
        match = pattern.fullmatch(name)
        if match:
            return (field(match) if callable(field) else field), index(match)
    raise FMUError(f"the native runtime has no field for FMU variable {name!r} (rf_model.h / native_build.py)")


def field_codes() -> dict[str, int]:
    """RF_F_* codes in the order rf_model.h declares them."""
    text = (model_dir() / "rf_model.h").read_text()
    body = text[text.index("RF_F_STEP"):text.index("RF_N_FIELDS")]
    return {name[len("RF_F_"):]: code for code, name in enumerate(re.findall(r"RF_F_[A-Z0-9_]+", body))}


def unsupported_key(scenario) -> str | None:
    """One line naming the scenario key the native runtime does not cover, or None."""
    model = scenario.model
    if model.name != "point_mass" or model.dim != 2:
        return f"robots.model: '{model.name}' is not covered by the native runtime (planar point masses only)"
    if getattr(scenario, "groups", None) is not None:
        return "groups: [[groups]] are not covered by the native runtime"
    region = scenario.raw["region"]
    for key in ("rotation", "scale"):
        if key in region:
            return f"region.{key}: rotating and scaling regions are not covered by the native runtime"
    if region["shape"] not in SHAPE_CODES:
        return f"region.shape: '{region['shape']}' is not covered by the native runtime"
    if scenario.region.n_objectives > MAX_OBJECTIVES:
        return f"region: {scenario.region.n_objectives} objectives, the native runtime holds {MAX_OBJECTIVES}"
    kind = scenario.raw["path"]["kind"]
    names = {v.name for v in native_variables(1)}
    if kind not in PATH_CODES and not (kind == "waypoints" and "path.n_waypoints" in names):
        return f"path.kind: '{kind}' is not covered by the native runtime"
    return None


def check_supported(scenario) -> None:
    """A ScenarioError (one line, naming the key) unless the native runtime covers ``scenario``."""
    reason = unsupported_key(scenario)
    if reason is not None:
        raise ScenarioError(f"{reason}; use --runtime python or --backend engine",
                            source=getattr(scenario, "source", None))


def is_native(model_description) -> bool:
    """Whether fmpy's ``model_description`` is of a native-runtime FMU (its generationTool)."""
    return GENERATION_TOOL_MARK in (model_description.generationTool or "")


def native_parameters(scenario, names) -> dict:
    """parameters_from_scenario restricted to the FMU's ``names`` (what is left out is off)."""
    check_supported(scenario)
    return {k: v for k, v in parameters_from_scenario(scenario).items() if k in names}


def _c_number(value) -> str:
    x = float(value)
    return repr(x) if x == x and abs(x) != float("inf") else "0.0"


def model_data_source(ident: str, guid: str, n_robots: int, variables, defaults) -> str:
    """rf_model_data.c: the variable table of this build (see rf_model.h)."""
    codes = field_codes()
    rows, names, starts = [], [], []
    for v in variables:
        field, index = field_of(v.name)
        if field not in codes:
            raise FMUError(f"field RF_F_{field} of {v.name!r} is not in rf_model.h")
        rows.append(f"{{{_TYPES[v.type]},{_CAUSALITIES[v.causality]},{_VARIABILITIES[v.variability]},"
                    f"{codes[field]},{index}}}")
        names.append('"' + v.name.replace("\\", "\\\\").replace('"', '\\"') + '"')
        start = defaults.get(v.name, v.start)
        starts.append(_c_number(0.0 if start is None else start))
    return "\n".join([
        f"/* Generated by regionform.fmi.native_build for {ident}: do not edit. */",
        '#include "rf_model.h"',
        f"static const rf_variable VARIABLES[{len(rows)}] = {{",
        ",\n".join(rows), "};",
        f"static const char *const NAMES[{len(names)}] = {{",
        ",\n".join(names), "};",
        f"static const double START[{len(starts)}] = {{",
        ",\n".join(starts), "};",
        f'const rf_model rf_model_data = {{"{ident}", "{guid}", {n_robots}, {len(rows)}, VARIABLES, NAMES, START}};',
        "",
    ])


# The CoSimulation capabilities of the native runtime (rf_fmi2.c)
CO_SIMULATION = {
    "needsExecutionTool": "false", "canHandleVariableCommunicationStepSize": "true",
    "canInterpolateInputs": "false", "maxOutputDerivativeOrder": "0", "canRunAsynchronuously": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false", "canNotUseMemoryManagementFunctions": "true",
    "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true", "providesDirectionalDerivative": "false",
}


HOST_NEEDS = """<li>Nothing but the FMU: this is the native runtime, the model in C99 (no Python, no other library;
<code>binaries/linux64</code> links only libc and libm{win64}). The C sources are in <code>sources/</code> (declared in the
modelDescription), so a host can compile them for another platform.</li>
<li>It covers planar point masses, every planar region shape and the paths paper, static, line, circle (and
waypoints where the table has them), join/leave and entry inputs and the external reference; FMU states are a
versioned binary layout checked on reading (a state of another build, another robot count, truncated or
corrupted, is refused with fmi2Error naming the failed check).</li>"""


def compile_library(sources_dir: Path, output: Path, cc: str = "gcc", extra: tuple[str, ...] = ()) -> Path:
    """Compile an FMU's sources/ folder into a shared library (libc and libm only)."""
    compiler = shutil.which(cc)
    if compiler is None:
        raise FMUError(f"C compiler {cc!r} not found: the native runtime must be compiled (Debian: apt-get install gcc)")
    files, includes = c_sources(sources_dir)
    command = [compiler, "-shared", "-fPIC", *COMPILE_FLAGS, *extra, *(f"-I{d}" for d in includes),
               *map(str, files), "-o", str(output), "-lm"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise FMUError(f"compiling the native runtime failed ({' '.join(command[:3])} ...):\n{done.stderr.strip()}")
    return output


def compile_win64_library(sources_dir: Path, output: Path) -> Path | None:
    """The win64 DLL of an FMU's sources/ cross-compiled with MinGW-w64; None (and one line
    on stderr saying what the FMU lacks) when the build machine has no such compiler."""
    if shutil.which(WIN64_CC) is None:
        print(f"regionform: no {WIN64_CC} here: the FMU gets no binaries/win64 (linux64 and sources/ only; "
              "Debian: apt-get install gcc-mingw-w64-x86-64)", file=sys.stderr)
        return None
    return compile_library(sources_dir, output, cc=WIN64_CC, extra=WIN64_FLAGS)


def build_native_fmu(n_robots: int, output=None) -> Path:
    """Build the native FMU for ``n_robots`` robots; ``output`` a .fmu path or a folder (default dist/)."""
    if not isinstance(n_robots, int) or isinstance(n_robots, bool) or n_robots < 1:
        raise RegionformError(f"--robots must be a positive integer, got {n_robots!r}")
    ident = model_identifier(n_robots, runtime="native")
    output = Path(output) if output is not None else Path.cwd() / "dist"
    target = output if output.suffix == ".fmu" else output / f"{ident}.fmu"
    variables = native_variables(n_robots)
    names = {v.name for v in variables}
    defaults = {k: v for k, v in default_values(n_robots).items() if k in names}
    # The description first: its content hash is the GUID, which the C data carries too.
    xml = model_description_xml(variables, defaults, model_identifier=ident, co_simulation=CO_SIMULATION,
                                description=f"Region following formation control of a swarm ({ident})",
                                log_categories=tuple(LOG_CATEGORIES.items()),
                                source_files=[*MODEL_SOURCES, GENERATED_SOURCE], tool_note=GENERATION_TOOL_MARK)
    guid = guid_of(xml)
    here = model_dir()
    with tempfile.TemporaryDirectory(prefix="regionform_native_") as tmp:
        tmp = Path(tmp)
        sources = tmp / "sources"
        sources.mkdir()
        for path in sorted(here.glob("*.[ch]")):
            shutil.copyfile(path, sources / path.name)
        for name in FMI2_HEADERS:
            shutil.copyfile(fmi2_include_dir() / name, sources / name)
        (sources / GENERATED_SOURCE).write_text(model_data_source(ident, guid, n_robots, variables, defaults))
        with ThreadPoolExecutor(max_workers=2) as pool:  # the two compilers run at once
            linux64 = pool.submit(compile_library, sources, tmp / f"{ident}.so")
            win64 = pool.submit(compile_win64_library, sources, tmp / f"{ident}.dll")
            library, dll = linux64.result(), win64.result()
        win64 = (", <code>binaries/win64</code> only KERNEL32 and msvcrt" if dll is not None
                 else "; this build has no win64 binary")
        html = documentation_html(ident, n_robots, variables, defaults, host_needs=HOST_NEEDS.format(win64=win64))
        final = tmp / "final.fmu"
        with zipfile.ZipFile(final, "w", zipfile.ZIP_DEFLATED) as fmu:
            fmu.writestr("modelDescription.xml", xml)
            fmu.writestr("documentation/index.html", html)
            fmu.write(library, f"binaries/linux64/{ident}.so")
            if dll is not None:
                fmu.write(dll, f"binaries/win64/{ident}.dll")
            for path in sorted(sources.iterdir()):
                fmu.write(path, f"sources/{path.name}")
        install_fmu_file(final, target)
    return target
