"""The leader vehicle FMU: a waypoint-tracking unicycle in C (``fmu_src/leader/leader.c``).

The FMU needs no Python at run time: :func:`build_leader_fmu` compiles the C source with
the machine's C compiler into ``binaries/linux64/<id>.so`` and writes the
``modelDescription.xml`` itself, from :data:`LEADER_VARIABLES` - the same table that
numbers the variables for the C code (``leader_variables.h``), so the two cannot disagree.
The sources travel in ``sources/`` too. Its position, velocity and acceleration outputs
are what a swarm FMU's ``reference.*`` inputs take (see :mod:`regionform.scenario.leader`).
"""

from __future__ import annotations

import hashlib
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from ..errors import FMUError
from ..fmi.fmu_build import ensure_fmu, native_build_tools
from ..fmi.fmu_driver import read_fmu_description, start_values_for
from ..fmi.fmu_files import _fmu_src_dir
from ..fmi.variables import Variable
from ..scenario.leader import MAX_WAYPOINTS
from .cosim import Component, Connection, System
from .results import atomic_write

BUILD_VERSION = "1"


def _variables() -> list[Variable]:
    V = []

    def par(name, unit, desc, type_="Real", start=0.0):
        V.append(Variable(name, type_, "parameter", "fixed", start, unit, desc))

    def out(name, unit, desc, type_="Real"):
        V.append(Variable(name, type_, "output", "continuous" if type_ == "Real" else "discrete", None, unit, desc))

    par("step", "s", "internal RK4 step; each communication step is split into equal steps no longer", start=1e-3)
    par("x0", "m", "start position, x")
    par("y0", "m", "start position, y")
    par("heading0", "deg", "start heading (0 = along +x)")
    par("speed0", "m/s", "start forward speed")
    par("cruise_speed", "m/s", "forward speed while waypoints remain (>= 0)", start=0.5)
    par("speed_time_constant", "s", "time constant of the first-order speed response (> 0)", start=1.0)
    par("turn_gain", "1/s", "turn rate per radian of heading error, before saturation (> 0)", start=2.0)
    par("max_turn_rate", "rad/s", "saturation of the turn rate, w = w_max tanh(k e / w_max) (> 0)", start=1.0)
    par("acceptance_radius", "m", "a waypoint counts as reached this close (> 0)", start=0.3)
    for k in range(1, MAX_WAYPOINTS + 1):
        par(f"waypoint[{k}].x", "m", f"waypoint {k}, x")
        par(f"waypoint[{k}].y", "m", f"waypoint {k}, y")
    par("n_waypoints", "", f"number of waypoints in use (1..{MAX_WAYPOINTS})", "Integer", 1)
    par("loop", "", "after the last waypoint start over at the first (false: stop there)", "Boolean", True)
    out("x", "m", "position, x")
    out("y", "m", "position, y")
    out("vx", "m/s", "velocity, x")
    out("vy", "m/s", "velocity, y")
    out("ax", "m/s2", "acceleration, x")
    out("ay", "m/s2", "acceleration, y")
    out("heading", "rad", "heading (unwrapped)")
    out("speed", "m/s", "forward speed")
    out("turn_rate", "rad/s", "turn rate")
    out("waypoint", "", "waypoint being tracked (1-based; 0 once the last one is reached)", "Integer")
    return V


LEADER_VARIABLES = _variables()
LEADER_OUTPUTS = tuple(v.name for v in LEADER_VARIABLES if v.causality == "output")
# the swarm FMU input each leader output drives (regionform.fmi.variables, reference.*)
REFERENCE_CONNECTIONS = (("x", "reference.x"), ("y", "reference.y"), ("vx", "reference.vx"),
                         ("vy", "reference.vy"), ("ax", "reference.ax"), ("ay", "reference.ay"))


def value_references() -> dict[str, int]:
    """name -> value reference: Reals, Integers and Booleans are each numbered from 0."""
    counters: dict[str, int] = {}
    refs = {}
    for v in LEADER_VARIABLES:
        refs[v.name] = counters.get(v.type, 0)
        counters[v.type] = refs[v.name] + 1
    return refs


def _c_name(name: str) -> str:
    return name.upper().replace("[", "_").replace("].", "_").replace(".", "_").replace("]", "")


def _c_value(v: Variable) -> str:
    if v.start is None:
        return "0"
    if v.type == "Boolean":
        return "1" if v.start else "0"
    return repr(float(v.start)) if v.type == "Real" else str(int(v.start))


def variables_header(guid: str) -> str:
    """leader_variables.h: value references, start values, names and causalities for leader.c."""
    refs = value_references()
    lines = ["/* written by regionform/sim/leader_fmu.py from LEADER_VARIABLES: do not edit */",
             f'#define LEADER_GUID "{guid}"', f"#define MAX_WAYPOINTS {MAX_WAYPOINTS}"]
    for type_, prefix, ctype in (("Real", "R", "double"), ("Integer", "I", "int"), ("Boolean", "B", "int")):
        group = [v for v in LEADER_VARIABLES if v.type == type_]
        plural = {"Real": "REALS", "Integer": "INTEGERS", "Boolean": "BOOLEANS"}[type_]
        lines.append("enum { " + ", ".join(f"{prefix}_{_c_name(v.name)} = {refs[v.name]}" for v in group)
                     + f", N_{plural} = {len(group)} }};")
        lines.append(f"static const {ctype} {type_.upper()}_START[N_{plural}] = {{"
                     + ", ".join(_c_value(v) for v in group) + "};")
        lines.append(f"static const char *const {type_.upper()}_NAMES[N_{plural}] = {{"
                     + ", ".join(f'"{v.name}"' for v in group) + "};")
        lines.append(f"static const int {type_.upper()}_IS_PARAMETER[N_{plural}] = {{"
                     + ", ".join("1" if v.causality == "parameter" else "0" for v in group) + "};")
    # leader.c reads waypoint k at R_WAYPOINT_X + 2 k: the table must keep x, y interleaved
    assert all(refs[f"waypoint[{k}].x"] == refs["waypoint[1].x"] + 2 * (k - 1) and
               refs[f"waypoint[{k}].y"] == refs[f"waypoint[{k}].x"] + 1 for k in range(1, MAX_WAYPOINTS + 1))
    lines.append("#define R_WAYPOINT_X R_WAYPOINT_1_X")
    return "\n".join(lines) + "\n"


def model_description(ident: str, guid: str) -> bytes:
    refs = value_references()
    root = ET.Element("fmiModelDescription", fmiVersion="2.0", modelName="regionform leader", guid=guid,
                      description="A unicycle tracking waypoints: the leader a regionform swarm follows",
                      generationTool="regionform", variableNamingConvention="structured",
                      numberOfEventIndicators="0")
    cosim = ET.SubElement(root, "CoSimulation", modelIdentifier=ident, canHandleVariableCommunicationStepSize="true",
                          canGetAndSetFMUstate="true", canSerializeFMUstate="true",
                          canNotUseMemoryManagementFunctions="true")
    sources = ET.SubElement(cosim, "SourceFiles")  # a source FMU too: sources/leader.c
    ET.SubElement(sources, "File", name="leader.c")
    units = ET.SubElement(root, "UnitDefinitions")
    for unit in sorted({v.unit for v in LEADER_VARIABLES if v.unit}):
        ET.SubElement(units, "Unit", name=unit)
    ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime="20", stepSize="0.01")
    variables = ET.SubElement(root, "ModelVariables")
    for v in LEADER_VARIABLES:
        sv = ET.SubElement(variables, "ScalarVariable", name=v.name, valueReference=str(refs[v.name]),
                           causality=v.causality, variability=v.variability, description=v.description)
        typed = ET.SubElement(sv, v.type)
        if v.causality == "parameter":
            typed.set("start", ("true" if v.start else "false") if v.type == "Boolean" else _c_value(v))
        if v.type == "Real" and v.unit:
            typed.set("unit", v.unit)
    structure = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for index, v in enumerate(LEADER_VARIABLES, start=1):
        if v.causality == "output":
            ET.SubElement(outputs, "Unknown", index=str(index), dependencies="")
            ET.SubElement(initial, "Unknown", index=str(index), dependencies="")
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _source() -> Path:
    return _fmu_src_dir() / "leader" / "leader.c"


def leader_identifier() -> str:
    digest = hashlib.sha256(BUILD_VERSION.encode())
    digest.update(_source().read_bytes())
    digest.update(Path(__file__).read_bytes())
    return f"regionform_leader_{digest.hexdigest()[:10]}"


def build_leader_fmu(output=None) -> Path:
    """Compile the leader FMU; ``output`` is a .fmu path or a folder (default ./dist)."""
    find_compiler, fmi2_include_dir = native_build_tools()
    ident = leader_identifier()
    output = Path(output) if output is not None else Path.cwd() / "dist"
    target = output if output.suffix == ".fmu" else output / f"{ident}.fmu"
    # the GUID names this build's variable table: any change to it makes a new identifier
    guid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"regionform:{ident}"))
    compiler = find_compiler(None)
    with tempfile.TemporaryDirectory(prefix="regionform_leader_") as tmp:
        tmp = Path(tmp)
        (tmp / "leader_variables.h").write_text(variables_header(guid), encoding="ascii")
        library = tmp / f"{ident}.so"
        command = [compiler, "-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-fvisibility=hidden",
                   f"-I{fmi2_include_dir()}", f"-I{tmp}", str(_source()), "-o", str(library), "-lm"]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise FMUError(f"compiling the leader FMU failed (exit {done.returncode}):\n"
                           f"{' '.join(command)}\n{done.stderr.strip()}")

        def write(handle):
            with zipfile.ZipFile(handle, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr("modelDescription.xml", model_description(ident, guid))
                binary = zipfile.ZipInfo(f"binaries/linux64/{ident}.so")
                binary.external_attr = 0o755 << 16
                binary.compress_type = zipfile.ZIP_DEFLATED
                z.writestr(binary, library.read_bytes())
                z.write(_source(), "sources/leader.c")
                z.write(tmp / "leader_variables.h", "sources/leader_variables.h")

        atomic_write(target, write)
    return target


def ensure_leader_fmu(dist: Path | None = None) -> Path:
    """The leader FMU in ``dist`` (default ./dist), built if missing or stale."""
    path = Path(dist or Path.cwd() / "dist") / f"{leader_identifier()}.fmu"
    return path if path.exists() else build_leader_fmu(path)


def leader_system(scenario, fmu_path=None, *, dist=None, runtime: str = "python", swarm_fmu: bool = True):
    """The two-FMU system of a scenario with a [leader]: components swarm and leader, and the
    connections leader.x -> swarm.reference.x, ... (see :mod:`regionform.sim.cosim`).
    ``swarm_fmu`` false: the swarm runs in-process (engine backend) and has no FMU."""
    leader = scenario.leader
    swarm = Component("swarm", None, {"reference.use_external": True})
    if swarm_fmu:
        swarm.fmu = fmu_path or ensure_fmu(scenario.n_robots, scenario.model.name, dist, quiet=False, runtime=runtime)
        swarm.start_values = {**start_values_for(scenario, read_fmu_description(swarm.fmu)), **swarm.start_values}
    components = [swarm,
                  Component("leader", ensure_leader_fmu(dist), dict(leader.start_values))]
    connections = [Connection("leader", out, "swarm", inp) for out, inp in REFERENCE_CONNECTIONS]
    return System(scenario.name, components, connections, scenario.start_time, scenario.stop_time,
                  scenario.output_interval, scenario.description)
