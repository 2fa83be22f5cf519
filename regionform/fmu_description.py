"""What a master needs of an FMU's modelDescription.xml, read in one streaming pass.

fmpy's ``read_model_description`` validates the document against the FMI schema and builds an
object per variable with every attribute: at 10,000 robots (130,000 variables, 33 MB of XML)
that took 8 s, most of a 1 s run's start-up. A master stepping the swarm needs only the root's
GUID and generation tool, the co-simulation model identifier, and each variable's name, value
reference, type and causality. :func:`read_variable_index` reads those with expat, stopping at
``ModelStructure``; a document expat cannot parse, or a variable without a name, value
reference or type, is an :class:`~regionform.errors.FMUError` naming the file.
"""

from __future__ import annotations

import zipfile
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple
from xml.parsers import expat

from .errors import FMUError

VALUE_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")


class ModelVariable(NamedTuple):
    """One variable, with the attribute names of fmpy's ScalarVariable."""

    name: str
    valueReference: int
    type: str
    causality: str
    variability: str


@dataclass
class VariableIndex:
    """The variables of one modelDescription by name, with the root attributes a master uses
    (named as fmpy names them, so that code reading either gets the same answers)."""

    guid: str
    generationTool: str | None
    coSimulation: SimpleNamespace | None  # .modelIdentifier
    names: list[str]
    value_references: dict[str, int]
    types: dict[str, str]
    causalities: dict[str, str]
    variabilities: dict[str, str]

    @property
    def modelVariables(self) -> list[ModelVariable]:
        """Every variable as a :class:`ModelVariable`, in the document's order."""
        return [ModelVariable(n, self.value_references[n], self.types[n], self.causalities[n], self.variabilities[n])
                for n in self.names]


class _Done(Exception):
    """ModelStructure reached: everything the index holds has been read."""


def read_variable_index(fmu_path) -> VariableIndex:
    """The :class:`VariableIndex` of the FMU (a .fmu file, or an extracted FMU folder)."""
    path = Path(fmu_path)
    root: dict = {}
    co_simulation: dict = {}
    names, references, causalities, variabilities, types = [], [], [], [], []

    def start(tag, attributes):
        if tag in VALUE_TYPES:
            types.append(tag)
        elif tag == "ScalarVariable":
            if len(types) != len(names):
                raise FMUError(f"{path}: variable '{names[-1]}' has no type element")
            names.append(attributes.get("name"))
            references.append(attributes.get("valueReference"))
            causalities.append(attributes.get("causality", "local"))
            variabilities.append(attributes.get("variability", "continuous"))
        elif tag == "fmiModelDescription":
            root.update(attributes)
        elif tag == "CoSimulation":
            co_simulation.update(attributes)
        elif tag == "ModelStructure":
            raise _Done

    parser = expat.ParserCreate()
    parser.StartElementHandler = start
    try:
        with ExitStack() as files:
            parser.ParseFile(_open_description(path, files))
    except _Done:
        pass
    except expat.ExpatError as exc:
        raise FMUError(f"{path}: not a readable FMU (modelDescription.xml: {exc})") from None
    if "guid" not in root:
        raise FMUError(f"{path}: not a readable FMU (modelDescription.xml has no fmiModelDescription guid)")
    if len(types) != len(names) or None in names or None in references:
        raise FMUError(f"{path}: not a readable FMU (a ScalarVariable without name, valueReference or type)")
    try:
        value_references = dict(zip(names, map(int, references)))
    except ValueError:
        raise FMUError(f"{path}: not a readable FMU (a valueReference that is not an integer)") from None
    if len(value_references) != len(names):
        raise FMUError(f"{path}: not a readable FMU (a variable name declared twice)")
    return VariableIndex(
        guid=root["guid"], generationTool=root.get("generationTool"),
        coSimulation=SimpleNamespace(**co_simulation) if "modelIdentifier" in co_simulation else None,
        names=names, value_references=value_references, types=dict(zip(names, types)),
        causalities=dict(zip(names, causalities)), variabilities=dict(zip(names, variabilities)))


def _open_description(path: Path, files: ExitStack):
    """modelDescription.xml of the FMU at ``path`` as a binary stream, closed with ``files``."""
    try:
        if path.is_dir():
            return files.enter_context(open(path / "modelDescription.xml", "rb"))
        archive = files.enter_context(zipfile.ZipFile(path))
        return files.enter_context(archive.open("modelDescription.xml"))
    except (OSError, zipfile.BadZipFile, KeyError) as exc:
        raise FMUError(f"{path}: not a readable FMU ({exc})") from None
