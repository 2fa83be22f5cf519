"""What a master needs of an FMU's modelDescription.xml, read in one streaming pass.

fmpy's ``read_model_description`` validates the document against the FMI schema and builds an
object per variable with every attribute: at 10,000 robots (130,000 variables, 33 MB of XML)
that took 8 s, most of a 1 s run's start-up. A master stepping the swarm needs only the root's
GUID and generation tool, the co-simulation model identifier, and each variable's name, value
reference, type and causality. :func:`read_variable_index` reads the root and ``CoSimulation``
with expat; the variables of a description regionform wrote (its generation tool, its exact
layout, no comment or processing instruction among them) with one regular expression, any
other with expat up to ``ModelStructure``. A Python-runtime FMU regionform built also carries
these columns in ``resources/variable_index.npz`` (:func:`variable_index_bytes`): when its GUID is
the description's, they are read instead of the variables' XML (a tenth of the time at 10,000
robots). A document expat cannot parse, or a variable without a name, value reference or type,
is an :class:`~regionform.errors.FMUError` naming the file.
"""

from __future__ import annotations

import io
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple
from xml.parsers import expat

import numpy as np

from ..errors import FMUError
from .table import paused_gc
from .value_store import pack_lines, unpack_lines

_VALUE_TYPES = frozenset(("Real", "Integer", "Boolean", "String", "Enumeration"))
INDEX_RESOURCE = "resources/variable_index.npz"
_INDEX_COLUMNS = ("type", "causality", "variability")  # each as codes into its own list of words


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
    with paused_gc():
        return _read_variable_index(Path(fmu_path))


def _read_variable_index(path: Path) -> VariableIndex:
    shipped = _shipped_index(path)
    if shipped is not None:
        return shipped
    data = _description_bytes(path)
    root: dict = {}
    co_simulation: dict = {}
    variables, types = [], []  # each ScalarVariable's attributes; the tag of its type element

    def start(tag, attributes):
        if tag == "ScalarVariable":
            if len(types) != len(variables):
                raise FMUError(f"{path}: not a readable FMU (variable {variables[-1].get('name')!r} has no "
                               "type element)")
            variables.append(attributes)
        elif tag in _VALUE_TYPES and len(types) < len(variables):  # a ScalarVariable's first child
            types.append(tag)
        elif tag == "fmiModelDescription":
            root.update(attributes)
        elif tag == "CoSimulation":
            co_simulation.update(attributes)
        elif tag == "ModelStructure" or (tag == "ModelVariables" and fast is not None):
            raise _Done

    section = _variables_section(data)
    fast = None
    parser = expat.ParserCreate()
    parser.StartElementHandler = start
    try:
        if section is not None:  # the root and CoSimulation first: which writer wrote it?
            parser.Parse(data[:section[0]], False)
            fast = _regionform_variables(data[section[0]:section[1]], root)
        if fast is None:
            parser = expat.ParserCreate()
            parser.StartElementHandler = start
            parser.Parse(data, True)
    except _Done:
        pass
    except expat.ExpatError as exc:
        raise FMUError(f"{path}: not a readable FMU (modelDescription.xml: {exc})") from None
    if "guid" not in root:
        raise FMUError(f"{path}: not a readable FMU (modelDescription.xml has no fmiModelDescription guid)")
    if fast is not None:
        names, references, causalities, variabilities, types = fast
    else:
        names = [a.get("name") for a in variables]
        references = [a.get("valueReference") for a in variables]
        causalities = [a.get("causality", "local") for a in variables]
        variabilities = [a.get("variability", "continuous") for a in variables]
    if len(types) != len(names) or None in names or None in references:
        raise FMUError(f"{path}: not a readable FMU (a ScalarVariable without name, valueReference or type)")
    try:
        value_references = dict(zip(names, map(int, references)))
    except ValueError:
        raise FMUError(f"{path}: not a readable FMU (a valueReference that is not an integer)") from None
    if len(value_references) != len(names):
        raise FMUError(f"{path}: not a readable FMU (a variable name declared twice)")
    return _index(root, co_simulation, names, value_references, types, causalities, variabilities)


def _index(root, co_simulation, names, value_references, types, causalities, variabilities) -> VariableIndex:
    return VariableIndex(
        guid=root["guid"], generationTool=root.get("generationTool"),
        coSimulation=SimpleNamespace(**co_simulation) if "modelIdentifier" in co_simulation else None,
        names=names, value_references=value_references, types=dict(zip(names, types)),
        causalities=dict(zip(names, causalities)), variabilities=dict(zip(names, variabilities)))


def variable_index_bytes(variables, guid: str) -> bytes:
    """``resources/variable_index.npz`` of the build ``guid`` whose table is ``variables``
    (regionform.fmi.table.Variable, in value-reference order): names, types, causalities and
    variabilities as the description declares them, uncompressed."""
    columns = {"guid": pack_lines([guid]), "names": pack_lines(v.name for v in variables),
               "value_references": np.arange(len(variables), dtype=np.int64)}
    for column in _INDEX_COLUMNS:
        words = sorted({getattr(v, column) for v in variables})
        code = {w: k for k, w in enumerate(words)}
        columns[f"{column}_words"] = pack_lines(words)
        columns[f"{column}_codes"] = np.array([code[getattr(v, column)] for v in variables], dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **columns)
    return buffer.getvalue()


def _shipped_index(path: Path) -> VariableIndex | None:
    """The index from ``resources/variable_index.npz`` when the FMU has one of its own GUID, else None."""
    try:
        if path.is_dir():
            head = _description_head((path / "modelDescription.xml").open("rb"))
            shipped = (path / INDEX_RESOURCE).read_bytes() if (path / INDEX_RESOURCE).exists() else None
        else:
            with zipfile.ZipFile(path) as archive:
                if INDEX_RESOURCE not in archive.namelist():
                    return None
                head = _description_head(archive.open("modelDescription.xml"))
                shipped = archive.read(INDEX_RESOURCE)
    except (OSError, zipfile.BadZipFile, KeyError):
        return None  # the full read names what is wrong
    if head is None or shipped is None:
        return None
    root: dict = {}
    co_simulation: dict = {}

    def start(tag, attributes):
        if tag == "fmiModelDescription":
            root.update(attributes)
        elif tag == "CoSimulation":
            co_simulation.update(attributes)

    parser = expat.ParserCreate()
    parser.StartElementHandler = start
    try:
        parser.Parse(head, False)
        with np.load(io.BytesIO(shipped), allow_pickle=False) as z:
            columns = {key: z[key] for key in z.files}
        if not (root.get("generationTool") or "").startswith("regionform ") or \
                columns["guid"].tobytes().decode("utf-8", "replace") != root.get("guid"):
            return None  # not this description's: the description itself is read
        names = unpack_lines(columns["names"])
        decoded = []
        for column in _INDEX_COLUMNS:
            words = unpack_lines(columns[f"{column}_words"])
            decoded.append([words[k] for k in columns[f"{column}_codes"].tolist()])
        references = columns["value_references"].tolist()
    except (expat.ExpatError, OSError, ValueError, KeyError, IndexError, UnicodeDecodeError):
        return None
    if not all(len(c) == len(names) for c in (references, *decoded)):
        return None
    return _index(root, co_simulation, names, dict(zip(names, references)), *decoded)


def _description_head(stream, chunk: int = 1 << 16):
    """The bytes of a modelDescription up to its ModelVariables element (None if it has none)."""
    head = b""
    with stream:
        while True:
            data = stream.read(chunk)
            head += data
            at = head.find(b"<ModelVariables")
            if at >= 0:
                return head[:at]
            if not data:
                return None





# How regionform.fmi.model_description writes a variable (attributes in this order, double quotes,
# the type element next); a description written so is read by this pattern, ten times faster
# than by expat's callbacks. Anything else (another writer, a comment, CDATA) goes to expat.
_REGIONFORM_VARIABLE = re.compile(r'<ScalarVariable name="([^"<&]*)" valueReference="([0-9]+)" description="[^"<]*" '
                                  r'causality="([a-zA-Z]+)" variability="([a-zA-Z]+)">\s*<([a-zA-Z]+)[\s/>]')


def _variables_section(data: bytes):
    """(start, end) of the ModelVariables element, or None when there is no such plain span."""
    start, end = data.find(b"<ModelVariables"), data.find(b"</ModelVariables>")
    return None if start < 0 or end < start else (start, end)


def _regionform_variables(section: bytes, root: dict):
    """(names, value references, causalities, variabilities, type tags) of a section that
    regionform wrote, else None."""
    if not (root.get("generationTool") or "").startswith("regionform ") or b"<!" in section or b"<?" in section:
        return None
    try:
        text = section.decode("utf-8")
    except UnicodeDecodeError:  # not as regionform writes it: expat's reading names what is wrong
        return None
    found = _REGIONFORM_VARIABLE.findall(text)
    if len(found) != text.count("<ScalarVariable"):
        return None
    columns = tuple(map(list, zip(*found))) if found else ([], [], [], [], [])
    return columns if set(columns[4]) <= _VALUE_TYPES else None


def _description_bytes(path: Path) -> bytes:
    """modelDescription.xml of the FMU at ``path`` (a .fmu file or an extracted folder)."""
    try:
        if path.is_dir():
            return (path / "modelDescription.xml").read_bytes()
        with zipfile.ZipFile(path) as archive:
            return archive.read("modelDescription.xml")
    except (OSError, zipfile.BadZipFile, KeyError) as exc:
        raise FMUError(f"{path}: not a readable FMU ({exc})") from None


