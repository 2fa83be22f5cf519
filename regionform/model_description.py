"""modelDescription.xml of a regionform FMU, written from the variable table (regionform.fmi_table).

One writer for every runtime: the caller gives the variables, their start values and the
``CoSimulation`` capabilities of its binary; everything else follows from the table:

* ``UnitDefinitions``: every unit used, each with its ``BaseUnit`` (regionform.fmi_units);
* ``ModelVariables``: value reference = position in the table (0-based), causality,
  variability (gains are ``tunable``), start, unit, min/max;
* ``ModelStructure``: every output with ``dependencies=""`` (no direct feedthrough: an output
  read after fmi2DoStep never changes when an input is set before the next step), and
  ``InitialUnknowns`` with the knowns each output depends on in Initialization Mode
  (``Variable.depends_on``; no attribute = all knowns);
* ``guid``: a content hash of the description without its guid, so the same model always
  gets the same GUID and any change of a variable, start value or capability a new one.
"""

from __future__ import annotations

import hashlib
from xml.etree import ElementTree as ET

from .fmi_units import base_unit_attributes
from .version import __version__

PYTHONFMU_LOG_CATEGORIES = (
    ("logStatusWarning", "Log messages with fmi2Warning status."),
    ("logStatusDiscard", "Log messages with fmi2Discard status."),
    ("logStatusError", "Log messages with fmi2Error status."),
    ("logStatusFatal", "Log messages with fmi2Fatal status."),
    ("logAll", "Log all messages."),
)
DEFAULT_EXPERIMENT = {"startTime": "0", "stopTime": "20", "stepSize": "0.01"}


def generation_tool(note: str = "") -> str:
    return f"regionform {__version__}" + (f" {note}" if note else "")


def format_value(value, type_: str) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Integer":
        return str(int(value))
    value = float(value)
    if value != value:  # xs:double spells them NaN, INF, -INF
        return "NaN"
    if value in (float("inf"), float("-inf")):
        return "INF" if value > 0 else "-INF"
    return repr(value)


def content_guid(xml_without_guid: bytes) -> str:
    """A GUID (8-4-4-4-12 hex digits) from the SHA-256 of the description written with guid=""."""
    h = hashlib.sha256(xml_without_guid).hexdigest()
    return f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}"


def model_description_xml(variables, defaults: dict, *, model_identifier: str, description: str,
                          co_simulation: dict, log_categories=PYTHONFMU_LOG_CATEGORIES, source_files=(),
                          default_experiment=None, model_name: str | None = None, tool_note: str = "") -> bytes:
    """The modelDescription.xml (UTF-8 bytes) of an FMU declaring ``variables`` in this order.

    ``defaults``: start values by name (else ``Variable.start``); ``co_simulation``: the
    ``CoSimulation`` attributes besides modelIdentifier (capability flags as "true"/"false");
    ``source_files``: file names for a ``SourceFiles`` list (a source FMU); ``tool_note``: added
    to generationTool (which runtime).
    """
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": model_name or model_identifier,
        "guid": "",
        "description": description,
        "author": "regionform",
        "generationTool": generation_tool(tool_note),
        "variableNamingConvention": "structured",
    })
    cs = ET.SubElement(root, "CoSimulation", {"modelIdentifier": model_identifier, **co_simulation})
    if source_files:
        files = ET.SubElement(cs, "SourceFiles")
        for name in source_files:
            ET.SubElement(files, "File", name=name)
    units = ET.SubElement(root, "UnitDefinitions")
    for unit in sorted({v.unit for v in variables if v.type == "Real" and v.unit}):
        ET.SubElement(ET.SubElement(units, "Unit", name=unit), "BaseUnit", base_unit_attributes(unit))
    categories = ET.SubElement(root, "LogCategories")
    for name, text in log_categories:
        ET.SubElement(categories, "Category", name=name, description=text)
    ET.SubElement(root, "DefaultExperiment", default_experiment or DEFAULT_EXPERIMENT)

    model_variables = ET.SubElement(root, "ModelVariables")
    index = {}  # name -> 1-based index in ModelVariables, as ModelStructure counts
    for vr, var in enumerate(variables):
        index[var.name] = vr + 1
        sv = ET.SubElement(model_variables, "ScalarVariable", {
            "name": var.name, "valueReference": str(vr), "description": var.description,
            "causality": var.causality, "variability": var.variability,
        })
        typed = ET.SubElement(sv, var.type)
        if var.causality != "output":
            typed.set("start", format_value(defaults.get(var.name, var.start), var.type))
        if var.type == "Real" and var.unit:
            typed.set("unit", var.unit)
        for bound in ("min", "max"):
            value = getattr(var, bound)
            if value is not None:
                typed.set(bound, format_value(value, var.type))

    structure = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for var in variables:
        if var.causality != "output":
            continue
        ET.SubElement(outputs, "Unknown", index=str(index[var.name]), dependencies="")
        unknown = ET.SubElement(initial, "Unknown", index=str(index[var.name]))
        if var.depends_on is not None:
            # a known this FMU does not declare (a runtime's subset of the table) is no dependency
            known = sorted(index[name] for name in var.depends_on if name in index)
            unknown.set("dependencies", " ".join(map(str, known)))

    ET.indent(root)
    unhashed = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    root.set("guid", content_guid(unhashed))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
