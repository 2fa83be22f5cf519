"""modelDescription.xml of a regionform FMU, written from the variable table (regionform.fmi.table).

One writer for every runtime: the caller gives the variables, their start values and the
``CoSimulation`` capabilities of its binary; everything else follows from the table:

* ``UnitDefinitions``: every unit used, each with its ``BaseUnit`` (regionform.fmi.units);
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
import re

from ..version import __version__
from .units import base_unit_attributes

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
    return _guid_from_digest(hashlib.sha256(xml_without_guid).hexdigest())


def _guid_from_digest(h: str) -> str:
    return f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}"


def model_description_xml(variables, defaults: dict, *, model_identifier: str, description: str,
                          co_simulation: dict, log_categories=PYTHONFMU_LOG_CATEGORIES, source_files=(),
                          default_experiment=None, model_name: str | None = None, tool_note: str = "") -> bytes:
    """The modelDescription.xml (UTF-8 bytes) of an FMU declaring ``variables`` in this order.

    ``defaults``: start values by name (else ``Variable.start``); ``co_simulation``: the
    ``CoSimulation`` attributes besides modelIdentifier (capability flags as "true"/"false");
    ``source_files``: file names for a ``SourceFiles`` list (a source FMU); ``tool_note``: added
    to generationTool (which runtime).

    Written in one pass, line by line, as ElementTree would serialise and indent the same
    document (two spaces a level, ``<X a="..." />`` for an empty element): an FMU of 10,000
    robots declares 130,000 variables, whose element tree cost seconds and hundreds of MB.
    """
    root = {
        "fmiVersion": "2.0",
        "modelName": model_name or model_identifier,
        "guid": "",
        "description": description,
        "author": "regionform",
        "generationTool": generation_tool(tool_note),
        "variableNamingConvention": "structured",
    }
    body = "\n".join(_body_lines(variables, defaults, model_identifier, co_simulation, log_categories, source_files,
                                 default_experiment)).encode("utf-8")
    unhashed = hashlib.sha256(_declaration_and_root(root))
    unhashed.update(body)
    root["guid"] = _guid_from_digest(unhashed.hexdigest())
    return _declaration_and_root(root) + body


def guid_of(xml: bytes) -> str:
    """The guid attribute of a description written by :func:`model_description_xml` (read from
    its root element, without parsing the variables)."""
    start = xml.find(b"<fmiModelDescription")
    match = re.search(rb' guid="([^"]*)"', xml[start:xml.find(b">", start)]) if start >= 0 else None
    if match is None:
        raise ValueError("the description's root element has no guid")
    return match[1].decode("utf-8")


def _declaration_and_root(root: dict) -> bytes:
    return (f"<?xml version='1.0' encoding='UTF-8'?>\n{_start_tag('fmiModelDescription', root)}\n").encode("utf-8")


# ElementTree's escapes of an attribute value, in its order ("&" first)
_ATTRIBUTE_ESCAPES = (("&", "&amp;"), ("<", "&lt;"), (">", "&gt;"), ('"', "&quot;"), ("\r", "&#13;"), ("\n", "&#10;"),
                      ("\t", "&#09;"))


def _escape(text: str) -> str:
    """An attribute value as ElementTree escapes it."""
    for char, entity in _ATTRIBUTE_ESCAPES:
        if char in text:
            text = text.replace(char, entity)
    return text


def _start_tag(tag: str, attributes: dict, indent: str = "", empty: bool = False) -> str:
    attrs = "".join(f' {key}="{_escape(value)}"' for key, value in attributes.items())
    return f"{indent}<{tag}{attrs}{' />' if empty else '>'}"


def _container(tag: str, indent: str, attributes: dict, children: list[str]) -> list[str]:
    """The lines of an element holding ``children`` (already indented), or one empty element."""
    if not children:
        return [_start_tag(tag, attributes, indent, empty=True)]
    return [_start_tag(tag, attributes, indent), *children, f"{indent}</{tag}>"]


def _body_lines(variables, defaults, model_identifier, co_simulation, log_categories, source_files,
                default_experiment):
    """Every line after the root's start tag, the root's end tag last."""
    files = _container("SourceFiles", "    ", {}, [_start_tag("File", {"name": name}, "      ", True)
                                                   for name in source_files]) if source_files else []
    yield from _container("CoSimulation", "  ", {"modelIdentifier": model_identifier, **co_simulation}, files)
    units = []
    for unit in sorted({v.unit for v in variables if v.type == "Real" and v.unit}):
        units += _container("Unit", "    ", {"name": unit}, [_start_tag("BaseUnit", base_unit_attributes(unit),
                                                                        "      ", True)])
    yield from _container("UnitDefinitions", "  ", {}, units)
    yield from _container("LogCategories", "  ", {}, [
        _start_tag("Category", {"name": name, "description": text}, "    ", True) for name, text in log_categories])
    yield _start_tag("DefaultExperiment", default_experiment or DEFAULT_EXPERIMENT, "  ", True)

    index = {}  # name -> 1-based index in ModelVariables, as ModelStructure counts
    lines = []
    for vr, var in enumerate(variables):
        index[var.name] = vr + 1
        typed = ""
        if var.causality != "output":
            typed = f' start="{_escape(format_value(defaults.get(var.name, var.start), var.type))}"'
        if var.type == "Real" and var.unit:
            typed += f' unit="{_escape(var.unit)}"'
        if var.min is not None:
            typed += f' min="{format_value(var.min, var.type)}"'
        if var.max is not None:
            typed += f' max="{format_value(var.max, var.type)}"'
        lines.append(f'    <ScalarVariable name="{_escape(var.name)}" valueReference="{vr}" '
                     f'description="{_escape(var.description)}" causality="{var.causality}" '
                     f'variability="{var.variability}">\n      <{var.type}{typed} />\n    </ScalarVariable>')
    yield from _container("ModelVariables", "  ", {}, lines)
    del lines

    outputs, initial = [], []
    for var in variables:
        if var.causality != "output":
            continue
        outputs.append(f'      <Unknown index="{index[var.name]}" dependencies="" />')
        if var.depends_on is None:
            initial.append(f'      <Unknown index="{index[var.name]}" />')
        else:
            # a known this FMU does not declare (a runtime's subset of the table) is no dependency
            known = sorted(index[name] for name in var.depends_on if name in index)
            initial.append(f'      <Unknown index="{index[var.name]}" dependencies="{" ".join(map(str, known))}" />')
    yield "  <ModelStructure>"
    yield from _container("Outputs", "    ", {}, outputs)
    yield from _container("InitialUnknowns", "    ", {}, initial)
    yield "  </ModelStructure>"
    yield "</fmiModelDescription>"
