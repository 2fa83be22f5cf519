"""The tables a Python-runtime FMU carries so that neither side rebuilds them at start-up: the
slave's value layout (resources/layout.npz) and the master's variable index
(resources/variable_index.npz), each checked against the build's GUID."""

import io
import math
import shutil
import zipfile

import numpy as np
import pytest

from regionform.errors import RegionformError
from regionform.fmi.fmu_description import INDEX_RESOURCE, read_variable_index, variable_index_bytes
from regionform.fmi.fmu_files import default_values
from regionform.fmi.table import fmu_variables
from regionform.fmi.value_store import TYPE_NAMES, ValueStore, VariableLayout
from regionform.metrics import METRIC_NAMES
from regionform.robots.robot_registry import make_model

COLUMNS = ("kind", "slot", "parameter", "tunable", "output", "metric")


def _resource(fmu, name):
    with zipfile.ZipFile(fmu) as archive:
        return archive.read(name)


def _guid(fmu):
    return read_variable_index(fmu).guid


def _with_resource(fmu, target, name, data):
    """A copy of ``fmu`` whose ``name`` holds ``data``."""
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as out:
        for info in source.infolist():
            out.writestr(info, data if info.filename == name else source.read(info.filename))
    return target


def test_the_shipped_layout_is_the_tables_with_the_builds_start_values(fmu9):
    shipped = VariableLayout.from_bytes(_resource(fmu9, "resources/layout.npz"), _guid(fmu9))
    built = VariableLayout(fmu_variables(9, make_model("point_mass")), METRIC_NAMES)
    for column in COLUMNS:
        assert np.array_equal(getattr(shipped, column), getattr(built, column)), column
    assert shipped.names == [v.name for v in fmu_variables(9, make_model("point_mass"))]
    assert shipped.reference == built.reference
    assert shipped.value_counts == built.value_counts
    expected = ValueStore(built, default_values(9)).values
    for k, (got, want) in enumerate(zip(shipped.starts, expected)):
        assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=k == 0), TYPE_NAMES[k]


def test_the_shipped_starts_are_the_descriptions_start_values(fmu9):
    """The same numbers two ways: the layout's array against fmpy's reading of the XML."""
    from fmpy import read_model_description

    layout = VariableLayout.from_bytes(_resource(fmu9, "resources/layout.npz"), _guid(fmu9))
    described = read_model_description(str(fmu9)).modelVariables
    compared = 0
    for vr, variable in enumerate(described):
        if variable.start is None:
            continue
        value = layout.starts[layout.kind[vr]][layout.slot[vr]]
        if variable.type == "Real":
            want = float(variable.start)
            assert (math.isnan(value) and math.isnan(want)) or value == want, variable.name
        elif variable.type == "Integer":
            assert value == int(variable.start), variable.name
        else:
            assert bool(value) == (variable.start in ("true", "1")), variable.name
        compared += 1
    assert compared > 9 * 7  # every robot's parameters and inputs at least


def test_a_layout_of_another_build_or_no_layout_at_all_is_refused(fmu9):
    data = _resource(fmu9, "resources/layout.npz")
    with pytest.raises(RegionformError, match="value layout of build .* not of this build other-guid"):
        VariableLayout.from_bytes(data, "other-guid", source="layout.npz")
    with pytest.raises(RegionformError, match="layout.npz: not a regionform value layout"):
        VariableLayout.from_bytes(b"not an npz", _guid(fmu9), source="layout.npz")
    layout = VariableLayout(fmu_variables(2, make_model("point_mass")), METRIC_NAMES)
    buffer = io.BytesIO()
    with np.load(io.BytesIO(layout.to_bytes("g")), allow_pickle=False) as z:
        columns = {key: z[key] for key in z.files}
    columns["kind"] = columns["kind"][:-1]
    np.savez(buffer, **columns)
    with pytest.raises(RegionformError, match="columns disagree"):
        VariableLayout.from_bytes(buffer.getvalue(), "g")


def test_the_shipped_index_is_what_the_description_says(fmu9, tmp_path):
    shipped = read_variable_index(fmu9)
    folder = tmp_path / "description_only"  # no index beside it: the XML is read
    folder.mkdir()
    (folder / "modelDescription.xml").write_bytes(_resource(fmu9, "modelDescription.xml"))
    described = read_variable_index(folder)
    assert shipped == described
    assert _resource(fmu9, INDEX_RESOURCE)  # and the FMU does carry one


def test_an_index_of_another_build_is_ignored_for_the_description(fmu9, tmp_path):
    described = read_variable_index(fmu9)
    wrong = list(reversed(fmu_variables(9, make_model("point_mass"))))  # names at other references
    with np.load(io.BytesIO(variable_index_bytes(wrong, described.guid)), allow_pickle=False) as z:
        cut = {key: z[key][:-1] if key == "type_codes" else z[key] for key in z.files}
    buffer = io.BytesIO()
    np.savez(buffer, **cut)
    for k, data in enumerate((variable_index_bytes(wrong, "another-guid"),  # another GUID
                              buffer.getvalue(),  # this GUID, but a column cut short
                              b"not an npz")):
        copy = _with_resource(fmu9, tmp_path / f"copy{k}.fmu", INDEX_RESOURCE, data)
        assert read_variable_index(copy) == described
    extracted = tmp_path / "extracted"
    shutil.unpack_archive(str(_with_resource(fmu9, tmp_path / "x.fmu", INDEX_RESOURCE,
                                             variable_index_bytes(wrong, "another-guid"))), extracted, "zip")
    assert read_variable_index(extracted) == described
