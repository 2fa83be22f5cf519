"""SSP 1.0 archives (System Structure and Parameterization): write a system, read one back.

An archive written by :func:`write_ssp` holds

* ``SystemStructure.ssd``: one ``ssd:Component`` per FMU (``source="resources/<name>.fmu"``)
  with a connector for each of its inputs and outputs, the connections, and the default
  experiment (start and stop time; the communication step as OSP's
  ``osp:FixedStepAlgorithm baseStepSize`` annotation, which libcosim reads);
* ``resources/<name>.fmu`` and ``resources/<name>.ssv``: the FMU and its start values as an
  SSV parameter set named ``scenario`` (ecos applies it with ``--parameterSet scenario``,
  libcosim applies it by default).

:func:`read_ssp` turns an archive (ours or one assembled by hand or by another tool) into a
:class:`regionform.sim.cosim.System`: the top-level system's FMU components, their parameter
bindings (component-level, and system-level ones named ``component.variable``) and the
connections between components.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from ..errors import RegionformError
from ..fmi.fmu_build import ensure_fmu
from ..fmi.fmu_driver import read_fmu_description, robot_capacity, start_values_for
from ..fmi.units import UNIT_DEFINITIONS, base_unit_attributes
from ..fmi.variables import document_from_parameters, fmu_variables
from ..robots.robot_registry import make_model
from ..scenario.core import parse_scenario
from .cosim import Component, Connection, System, check_connections, is_swarm
from .leader_fmu import leader_system
from .results import atomic_write

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
PARAMETER_SET = "scenario"
OSP_ANNOTATION = "com.opensimulationplatform"
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _format(type_: str, value) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Integer":
        return str(int(value))
    return repr(float(value))


def parameter_set(values: dict, types: dict) -> bytes:
    """An SSV 1.0 parameter set of ``values`` (name -> value), typed as the FMU's variables."""
    root = ET.Element(_q("ssv", "ParameterSet"), version="1.0", name=PARAMETER_SET)
    parameters = ET.SubElement(root, _q("ssv", "Parameters"))
    for name, value in values.items():
        if types.get(name) not in ("Real", "Integer", "Boolean"):
            raise RegionformError(f"parameter {name}: the FMU has no Real, Integer or Boolean variable of that name")
        if types[name] == "Real" and not math.isfinite(float(value)):
            raise RegionformError(f"parameter {name} = {value}: an SSV parameter set holds finite numbers only")
        p = ET.SubElement(parameters, _q("ssv", "Parameter"), name=name)
        ET.SubElement(p, _q("ssv", types[name]), value=_format(types[name], value))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def system_structure(system: System, descriptions: dict) -> bytes:
    """The SystemStructure.ssd of ``system`` (``descriptions``: component -> model description)."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=system.name)
    top = ET.SubElement(root, _q("ssd", "System"), name=system.name,
                        **({"description": system.description} if system.description else {}))
    elements = ET.SubElement(top, _q("ssd", "Elements"))
    for c in system.components:
        comp = ET.SubElement(elements, _q("ssd", "Component"), name=c.name, type="application/x-fmu-sharedlibrary",
                             source=f"resources/{c.name}.fmu")
        connectors = ET.SubElement(comp, _q("ssd", "Connectors"))
        for v in descriptions[c.name].modelVariables:
            if v.causality in ("input", "output") and v.type in ("Real", "Integer", "Boolean"):
                connector = ET.SubElement(connectors, _q("ssd", "Connector"), name=v.name, kind=v.causality)
                typed = ET.SubElement(connector, _q("ssc", v.type))
                if v.type == "Real" and v.unit:
                    typed.set("unit", v.unit)
        if c.start_values:
            bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            ET.SubElement(bindings, _q("ssd", "ParameterBinding"), source=f"resources/{c.name}.ssv")
    if system.connections:
        connections = ET.SubElement(top, _q("ssd", "Connections"))
        for c in system.connections:
            ET.SubElement(connections, _q("ssd", "Connection"), startElement=c.source, startConnector=c.output,
                          endElement=c.target, endConnector=c.input)
    units = sorted({v.unit for d in descriptions.values() for v in d.modelVariables
                    if v.causality in ("input", "output") and v.type == "Real" and v.unit})
    if units:
        unit_defs = ET.SubElement(root, _q("ssd", "Units"))
        for unit in units:
            u = ET.SubElement(unit_defs, _q("ssc", "Unit"), name=unit)
            # the SI exponents of regionform's units (regionform.fmi.units), as in the FMUs
            ET.SubElement(u, _q("ssc", "BaseUnit"), base_unit_attributes(unit) if unit in UNIT_DEFINITIONS else {})
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"), startTime=repr(float(system.start_time)),
                               **({"stopTime": repr(float(system.stop_time))} if system.stop_time is not None else {}))
    if system.step is not None:
        annotations = ET.SubElement(experiment, _q("ssd", "Annotations"))
        annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), type=OSP_ANNOTATION)
        algorithm = ET.SubElement(annotation, _q("osp", "Algorithm"))
        ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(float(system.step)))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def write_ssp(system: System, path) -> Path:
    """Write ``system`` as an SSP archive at ``path`` (through a temporary file: never half an archive)."""
    path = Path(path)
    if path.suffix != ".ssp":
        raise RegionformError(f"{path}: an SSP archive must end in .ssp")
    descriptions = {c.name: read_fmu_description(c.fmu) for c in system.components}
    check_connections(system, descriptions)
    bound = {c.name: _bindable(c, descriptions[c.name]) for c in system.components}
    ssd = system_structure(system, descriptions)

    def write(handle):
        with zipfile.ZipFile(handle, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            for c in system.components:
                z.write(c.fmu, f"resources/{c.name}.fmu")
                if c.start_values:
                    types = {v.name: v.type for v in descriptions[c.name].modelVariables}
                    z.writestr(f"resources/{c.name}.ssv", parameter_set(bound[c.name], types))

    atomic_write(path, write)
    return path


def _bindable(component, model_description) -> dict:
    """The start values an SSV can carry: SSV reals are finite (hosts read them as numbers), so a
    NaN is left out where it is the FMU's own start value (``robot[i].x_entry``: no entry given)."""
    starts = {v.name: v.start for v in model_description.modelVariables}
    values = {}
    for name, value in component.start_values.items():
        if isinstance(value, float) and not math.isfinite(value):
            if math.isnan(value) and str(starts.get(name)).lower() == "nan":
                continue
            raise RegionformError(f"{component.name}.{name} = {value}: an SSV parameter set holds finite numbers only")
        values[name] = value
    return values


# ------------------------------------------------------------------------------------ reading

def read_ssp(path, folder) -> System:
    """The system of the SSP archive ``path``, its FMUs unpacked into ``folder``.

    The SSD and its SSV files are validated against the SSP 1.0 schemas (fmpy ships them);
    every way the archive can be wrong is a one-line RegionformError naming the file.
    """
    from fmpy.ssp.ssd import Component as SSDComponent
    from fmpy.ssp.ssd import read_ssd

    path = Path(path)
    if not path.is_file():
        raise RegionformError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise RegionformError(f"{path}: not an SSP archive (a zip file with SystemStructure.ssd)")
    try:
        ssd = read_ssd(str(path), validate=True)
    except KeyError:
        raise RegionformError(f"{path}: the archive has no SystemStructure.ssd (or a file it refers to)") from None
    except Exception as exc:  # fmpy raises plain exceptions for schema violations
        text = " ".join(str(exc).split())
        raise RegionformError(f"{path}: not a valid SSP 1.0 system ({text[:300]})") from None
    top = ssd.system
    nested = [e.name for e in top.elements if not isinstance(e, SSDComponent) and hasattr(e, "elements")]
    if nested:
        raise RegionformError(f"{path}: sub-system '{nested[0]}': only components at the top level are supported")
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        components = []
        for e in top.elements:
            if not isinstance(e, SSDComponent):
                continue
            if e.type not in (None, "application/x-fmu-sharedlibrary"):
                raise RegionformError(f"{path}: component {e.name}: type {e.type} is not an FMU")
            source = (e.source or "").removeprefix("./")
            if source not in names:
                raise RegionformError(f"{path}: component {e.name}: no '{e.source}' in the archive")
            target = Path(folder) / f"{len(components)}_{Path(source).name}"
            target.write_bytes(z.read(source))
            components.append(Component(e.name, target, _binding_values(e.parameterBindings)))
    by_name = {c.name: c for c in components}
    for name, value in _binding_values(top.parameterBindings).items():  # system level: "component.variable"
        comp, _, variable = name.partition(".")
        if comp in by_name and variable:
            by_name[comp].start_values[variable] = value
    connections = []
    for c in top.connections:
        if c.startElement is None or c.endElement is None:
            raise RegionformError(f"{path}: connection {c.startElement}.{c.startConnector} -> {c.endElement}."
                                  f"{c.endConnector}: connections to the system's own connectors are not supported")
        if getattr(c, "linearTransformation", None) is not None:
            raise RegionformError(f"{path}: connection {c.startElement}.{c.startConnector}: linear transformations "
                                  "are not supported")
        connections.append(Connection(c.startElement, c.startConnector, c.endElement, c.endConnector))
    start, stop, step = _default_experiment(path)
    return System(ssd.name or top.name or path.stem, components, connections, start, stop, step,
                  top.description or "")


def _binding_values(bindings) -> dict:
    """name -> value (text, converted by the FMU variable's type when set) of parameter bindings."""
    values = {}
    for binding in bindings:
        prefix = getattr(binding, "prefix", None) or ""
        for parameter_set in binding.parameterValues:
            for p in parameter_set.parameters:
                name = p.name[len(prefix):] if prefix and p.name.startswith(prefix) else p.name
                values[name] = _typed(p.type, p.value)
    return values


def _typed(type_, text):
    if type_ == "Real":
        return float(text)
    if type_ == "Integer":
        return int(text)
    if type_ == "Boolean":
        return text.strip() in ("true", "1")
    raise RegionformError(f"SSV parameters of type {type_} are not supported (Real, Integer, Boolean)")


def _default_experiment(path: Path):
    """(startTime, stopTime or None, step or None): the step from OSP's FixedStepAlgorithm annotation."""
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    experiment = root.find("ssd:DefaultExperiment", NS)
    if experiment is None:
        return 0.0, None, None
    start = float(experiment.get("startTime", 0.0))
    stop = float(experiment.get("stopTime")) if experiment.get("stopTime") is not None else None
    step = None
    for annotation in experiment.findall("ssd:Annotations/ssc:Annotation", NS):
        if annotation.get("type") == OSP_ANNOTATION:
            fixed = annotation.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
            if fixed is not None and fixed.get("baseStepSize") is not None:
                step = float(fixed.get("baseStepSize"))
    return start, stop, step


# ------------------------------------------------------------------------------------ scenarios

def scenario_system(scenario, fmu_path=None, runtime: str = "python") -> System:
    """The system of a scenario: the swarm FMU alone, or with its [leader] (regionform.scenario.leader)."""
    if scenario.events:
        raise RegionformError("events: robots joining or leaving have no SSP form (the master applies them "
                              "between steps); remove [[events]] to export this scenario")
    if scenario.leader is not None:
        return leader_system(scenario, fmu_path, runtime=runtime)
    fmu = fmu_path or ensure_fmu(scenario.n_robots, scenario.model.name, quiet=False, runtime=runtime,
                                 groups=scenario.groups is not None)
    values = start_values_for(scenario, read_fmu_description(fmu))
    return System(scenario.name, [Component("swarm", Path(fmu), values)], [],
                  scenario.start_time, scenario.stop_time, scenario.output_interval, scenario.description)


def swarm_component(system: System, path) -> tuple:
    """(component, model description) of the one regionform swarm FMU in ``system``."""
    found = []
    for c in system.components:
        md = read_fmu_description(c.fmu)
        if is_swarm(md):
            found.append((c, md))
    if len(found) != 1:
        raise RegionformError(f"{path}: the master runs systems with exactly one regionform swarm FMU (outputs "
                              f"robot[i].x, V, ...); this one has {len(found)}")
    return found[0]


def swarm_scenario(system: System, component, md, *, stop_time=None, step=None):
    """The scenario a swarm component of an SSP runs: its FMU's start values, then its bindings."""
    start = system.start_time
    stop = stop_time if stop_time is not None else system.stop_time
    step = step if step is not None else system.step
    if stop is None:
        raise RegionformError(f"{system.name}: the SSP's DefaultExperiment has no stopTime: give --stop-time")
    if step is None:
        raise RegionformError(f"{system.name}: the SSP gives no communication step (osp:FixedStepAlgorithm "
                              "baseStepSize): give --step")
    names = {v.name for v in md.modelVariables}
    model = "point_mass_3d" if "robot[1].z" in names else "unicycle" if "robot[1].heading" in names else "point_mass"
    # what an FMU leaves out (the native runtime has no rotating regions, ...) is off: the
    # variable table's placeholders, then the FMU's own start values, then the bindings
    values = {v.name: v.start for v in fmu_variables(robot_capacity(md), make_model(model)) if v.causality == "parameter"}
    values.update({v.name: _typed(v.type, v.start) for v in md.modelVariables
                   if v.causality == "parameter" and v.start is not None})
    values.update({k: v for k, v in component.start_values.items() if k in values})
    doc = document_from_parameters(values, robot_capacity(md), make_model(model), start_time=start, stop_time=stop)
    doc["name"] = system.name
    doc["description"] = system.description
    doc["simulation"]["output_interval"] = step
    active = [k for k, v in component.start_values.items() if k.endswith("].active") and not v]
    doc["robots"]["inactive"] = sorted(int(k[len("robot["):-len("].active")]) for k in active)
    return parse_scenario(doc, source=f"{system.name} ({component.name})")
