"""The FMU at scale: the modelDescription written in one pass is what an element tree of the
same document serialises to, byte for byte, and validates; the master's one-pass variable
index reads what fmpy reads; an FMU laid out without pythonfmu's builder runs on both the
native wrapper and pythonfmu's own binary with the engine's numbers."""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from conftest import ring_scenario

from regionform.fmi import native_build
from regionform.errors import FMUError
from regionform.fmi.table import fmu_variables
from regionform.fmi.fmu_build import PYTHON_CO_SIMULATION
from regionform.fmi.fmu_description import read_variable_index
from regionform.fmi.fmu_files import default_values
from regionform.fmi.groups import mirror_top_level
from regionform.fmi.units import base_unit_attributes
from regionform.fmi.model_description import (DEFAULT_EXPERIMENT, PYTHONFMU_LOG_CATEGORIES, format_value, generation_tool,
                                          guid_of, model_description_xml)
from regionform.robots.robot_registry import make_model


def element_tree_description(variables, defaults, *, model_identifier, description, co_simulation,
                             log_categories=PYTHONFMU_LOG_CATEGORIES, source_files=(), default_experiment=None,
                             tool_note=""):
    """The same document built as an ElementTree and serialised by it (how it was written
    before it was streamed): an independent writer to compare against."""
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": model_identifier, "guid": "", "description": description,
        "author": "regionform", "generationTool": generation_tool(tool_note), "variableNamingConvention": "structured"})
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
    index = {}
    for vr, var in enumerate(variables):
        index[var.name] = vr + 1
        sv = ET.SubElement(model_variables, "ScalarVariable", {
            "name": var.name, "valueReference": str(vr), "description": var.description,
            "causality": var.causality, "variability": var.variability})
        typed = ET.SubElement(sv, var.type)
        if var.causality != "output":
            typed.set("start", format_value(defaults.get(var.name, var.start), var.type))
        if var.type == "Real" and var.unit:
            typed.set("unit", var.unit)
        for bound in ("min", "max"):
            if getattr(var, bound) is not None:
                typed.set(bound, format_value(getattr(var, bound), var.type))
    structure = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for var in (v for v in variables if v.causality == "output"):
        ET.SubElement(outputs, "Unknown", index=str(index[var.name]), dependencies="")
        unknown = ET.SubElement(initial, "Unknown", index=str(index[var.name]))
        if var.depends_on is not None:
            unknown.set("dependencies", " ".join(map(str, sorted(index[n] for n in var.depends_on if n in index))))
    ET.indent(root)
    h = hashlib.sha256(ET.tostring(root, encoding="UTF-8", xml_declaration=True)).hexdigest()
    root.set("guid", f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _python_table(n, model="point_mass", groups=False):
    defaults = default_values(n, model)
    if groups:
        defaults.update(mirror_top_level(defaults))
    return fmu_variables(n, make_model(model), groups=groups), defaults


@pytest.mark.parametrize("n, model, groups", [(1, "point_mass", False), (7, "point_mass", True), (5, "unicycle", False),
                                              (4, "point_mass_3d", False), (300, "point_mass", False)])
def test_the_streamed_description_is_the_element_trees_byte_for_byte(n, model, groups):
    variables, defaults = _python_table(n, model, groups)
    # a description with every character an attribute must escape
    options = dict(model_identifier=f"regionform_n{n}_0123456789", co_simulation=PYTHON_CO_SIMULATION,
                   description='swarm <"a" & b>\n\tc\r')
    streamed = model_description_xml(variables, defaults, **options)
    assert streamed == element_tree_description(variables, defaults, **options)
    assert guid_of(streamed) == ET.fromstring(streamed).get("guid")


def test_the_native_runtimes_streamed_description_is_the_element_trees():
    variables = native_build.native_variables(6)
    names = {v.name for v in variables}
    defaults = {k: v for k, v in default_values(6).items() if k in names}
    options = dict(model_identifier="regionform_native_n6_0123456789", co_simulation=native_build.CO_SIMULATION,
                   description="native", log_categories=tuple(native_build.LOG_CATEGORIES.items()),
                   source_files=[*native_build.MODEL_SOURCES, native_build.GENERATED_SOURCE],
                   default_experiment={"startTime": "0.0", "stopTime": "2.5", "stepSize": "0.01"},
                   tool_note=native_build.GENERATION_TOOL_MARK)
    assert model_description_xml(variables, defaults, **options) == element_tree_description(variables, defaults,
                                                                                             **options)
    # nothing to list: empty elements, as the tree writes them
    empty = dict(model_identifier="m", co_simulation={}, description="", log_categories=())
    assert model_description_xml([], {}, **empty) == element_tree_description([], {}, **empty)


def test_a_large_streamed_description_validates_and_fmpy_reads_the_table(tmp_path):
    import fmpy
    from fmpy import read_model_description
    from lxml import etree

    variables, defaults = _python_table(2000)
    xml = model_description_xml(variables, defaults, model_identifier="regionform_n2000_0123456789",
                                co_simulation=PYTHON_CO_SIMULATION, description="2,000 robots")
    schema = etree.XMLSchema(file=str(Path(fmpy.__file__).parent / "schema" / "fmi2" / "fmi2ModelDescription.xsd"))
    assert schema.validate(etree.fromstring(xml)), [str(e) for e in schema.error_log][:3]
    path = tmp_path / "modelDescription.xml"
    path.write_bytes(xml)
    md = read_model_description(str(path), validate=True)
    assert [v.name for v in md.modelVariables] == [v.name for v in variables]
    assert [v.valueReference for v in md.modelVariables] == list(range(len(variables)))
    for read, var in zip(md.modelVariables, variables):
        assert (read.type, read.causality, read.variability) == (var.type, var.causality, var.variability), var.name
    starts = {v.name: v.start for v in md.modelVariables}
    assert float(starts["robot[2000].x0"]) == defaults["robot[2000].x0"]
    assert float(starts["controller.kp"]) == defaults["controller.kp"]


# ------------------------------------------------------------ the master's variable index

def _same_as_fmpy(path):
    from fmpy import read_model_description

    md = read_model_description(str(path))
    index = read_variable_index(path)
    assert [tuple(v) for v in index.modelVariables] == [
        (v.name, v.valueReference, v.type, v.causality, v.variability) for v in md.modelVariables]
    assert (index.guid, index.generationTool) == (md.guid, md.generationTool)
    assert index.coSimulation.modelIdentifier == md.coSimulation.modelIdentifier
    return index


def test_the_variable_index_reads_what_fmpy_reads(fmu9, fmu_folder):
    index = _same_as_fmpy(fmu9)
    assert index.value_references["robot[9].x"] == [v.name for v in index.modelVariables].index("robot[9].x")
    native = native_build.build_native_fmu(3, fmu_folder / "scale_native")
    assert native_build.is_native(_same_as_fmpy(native))


def test_the_fast_and_the_expat_reading_of_a_regionform_description_agree(fmu9, tmp_path):
    with zipfile.ZipFile(fmu9) as archive:
        xml = archive.read("modelDescription.xml").decode()
    plain = tmp_path / "plain"  # the description alone, without the shipped index: the regular expression's reading
    plain.mkdir()
    (plain / "modelDescription.xml").write_text(xml)
    fast = read_variable_index(plain)
    # another writer's name, or a comment among the variables: read by expat instead
    for k, text in enumerate((xml.replace('generationTool="regionform ', 'generationTool="another tool '),
                              xml.replace("<ModelVariables>", "<ModelVariables><!-- by hand -->"))):
        folder = tmp_path / str(k)
        folder.mkdir()
        (folder / "modelDescription.xml").write_text(text)
        slow = read_variable_index(folder)
        assert (slow.names, slow.value_references, slow.types, slow.causalities, slow.variabilities) == (
            fast.names, fast.value_references, fast.types, fast.causalities, fast.variabilities)


HAND_WRITTEN = """<?xml version="1.0" encoding="UTF-8"?>
<!-- attributes in another order, defaults left out, a comment and a String -->
<fmiModelDescription guid="g-1" fmiVersion="2.0" modelName="m">
  <CoSimulation modelIdentifier="m" needsExecutionTool="true"/>
  <ModelVariables>
    <ScalarVariable valueReference="7" name="a&amp;b"><Real/></ScalarVariable>
    <!-- <ScalarVariable name="commented" valueReference="9"><Real/></ScalarVariable> -->
    <ScalarVariable causality="parameter" variability="fixed" name="k" valueReference="3">
      <Integer start="2"/>
    </ScalarVariable>
    <ScalarVariable name="s" valueReference="4" causality="output" variability="discrete"><String/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="3"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def test_the_variable_index_follows_xml_not_one_writers_layout(tmp_path):
    folder = tmp_path / "extracted"
    folder.mkdir()
    (folder / "modelDescription.xml").write_text(HAND_WRITTEN)
    index = _same_as_fmpy(folder)
    assert index.value_references == {"a&b": 7, "k": 3, "s": 4}
    assert index.causalities == {"a&b": "local", "k": "parameter", "s": "output"}
    assert index.types == {"a&b": "Real", "k": "Integer", "s": "String"}


@pytest.mark.parametrize("text, says", [
    (HAND_WRITTEN.replace("<Real/></ScalarVariable>", "<Real/></Scalar>"), "mismatched tag"),
    (HAND_WRITTEN[:HAND_WRITTEN.index('<ScalarVariable name="s"')], "no element found"),
    (HAND_WRITTEN.replace('guid="g-1" ', ""), "no fmiModelDescription guid"),
    (HAND_WRITTEN.replace('<ScalarVariable valueReference="7"', '<ScalarVariable valueReference="x"'), "integer"),
    (HAND_WRITTEN.replace('name="k"', 'name="a&amp;b"'), "declared twice"),
    (HAND_WRITTEN.replace("<Integer start=\"2\"/>", ""), "no type element"),
])
def test_a_broken_description_is_an_fmu_error_naming_the_file(tmp_path, text, says):
    fmu = tmp_path / "broken.fmu"
    with zipfile.ZipFile(fmu, "w") as archive:
        archive.writestr("modelDescription.xml", text)
    with pytest.raises(FMUError, match=says) as caught:
        read_variable_index(fmu)
    assert str(fmu) in str(caught.value)


def test_a_regionform_description_with_a_byte_that_is_no_utf8_is_an_fmu_error(fmu9, tmp_path):
    """Not as regionform writes it: the regular expression gives way to expat, whose error names the file."""
    with zipfile.ZipFile(fmu9) as archive:
        xml = archive.read("modelDescription.xml")
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "modelDescription.xml").write_bytes(xml.replace(b'description="', b'description="\xff', 1))
    with pytest.raises(FMUError) as caught:
        read_variable_index(folder)
    assert str(folder) in str(caught.value)


def test_a_file_that_is_no_fmu_is_an_fmu_error(tmp_path):
    (tmp_path / "not.fmu").write_text("plain text")
    for path in (tmp_path / "not.fmu", tmp_path / "missing.fmu"):
        with pytest.raises(FMUError, match="not a readable FMU"):
            read_variable_index(path)


# ------------------------------------------------------------ the FMU without pythonfmu's builder

def test_pythonfmus_own_binary_runs_the_fmu_laid_out_without_its_builder(fmu_folder):
    import regionform
    from regionform.fmi.fmu_build import build_fmu

    fmu = build_fmu(4, fmu_folder / "stock_binary", native=False)
    with zipfile.ZipFile(fmu) as archive:
        names = set(archive.namelist())
        module = archive.read("resources/slavemodule.txt").decode()
    assert "resources/python_env.json" not in names  # pythonfmu's binary, not our wrapper
    assert f"resources/{module}.py" in names and "resources/pythonfmu/fmi2slave.py" in names
    assert any(n.startswith("binaries/win64/") for n in names)
    scenario = ring_scenario(4, **{"simulation.stop_time": 0.2})
    through_fmu = regionform.simulate(scenario, "fmu", fmu_path=fmu)
    engine = regionform.simulate(scenario, "engine")
    assert np.array_equal(through_fmu.positions, engine.positions)
    assert np.array_equal(through_fmu.velocities, engine.velocities)
