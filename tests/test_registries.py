"""Every registry entry - region shapes, path kinds, frame motions, robot models - has its FMI
code and its documentation, and every code round-trips through the FMU's parameters.

The FMU parameter tables (regionform.fmi.variables) are generated from these registries; the
round trip scenario -> FMU parameter values -> scenario document -> scenario checks that a
code decodes to the entry that produced it, with the same keys and values.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from regionform.fmi import variables as fv
from regionform.errors import RegionformError
from regionform.motion.region_motion import LAW_KEYS, ROTATION_FMI_CODES, SCALE_FMI_CODES
from regionform.motion.path_registry import PATH_REGISTRY
from regionform.robots.robot_registry import KINEMATIC_MODELS, MODELS, MODELS_3D, ROBOT_MODELS, make_model
from regionform.scenario.core import parse_scenario
from regionform.geometry.shape_registry import SHAPE_REGISTRY
from regionform.engine.stepper_registry import KINEMATIC_STEPPERS

REPO = Path(__file__).resolve().parent.parent
DOCS = "\n".join(p.read_text(encoding="utf-8") for p in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))])
# Entries an FMU's scalar parameters cannot express, and why.
NO_SCALAR_FORM = {
    "shape": {"primitives": "a list of objective tables"},
    "rotation": {"waypoints": "tables of times and values"},
    "scale": {"waypoints": "tables of times and values"},
    "model": {"vessel": "its heading is a coordinate beyond the position (engine backend only)"},
}
# One example per entry (the README's own where it has one), for the round trip.
SHAPE_EXAMPLES = {
    "ring": {"r1": 0.8, "r2": 1.7}, "crescent": {"r1": 1.6, "r2": 1.0, "offset": [0.5, 0.0]},
    "circle": {"radius": 1.5}, "ellipse": {"a": 2.0, "b": 1.0, "angle": 30.0},
    "rectangle": {"width": 3.0, "height": 2.0, "angle": 10.0}, "square": {"side": 2.5},
    "triangle": {"vertices": [[-1.5, -1.0], [1.5, -1.0], [0.0, 1.6]]},
    "polygon": {"vertices": [[-1.5, -1.0], [1.5, -1.0], [1.8, 0.8], [0.0, 1.8], [-1.6, 0.6]]},
    "sphere": {"radius": 1.5}, "spherical_shell": {"r1": 0.8, "r2": 1.7},
    "ellipsoid": {"a": 2.0, "b": 1.5, "c": 1.0, "yaw": 20.0}, "box": {"width": 3.0, "depth": 2.0, "height": 1.5},
    "cylinder": {"radius": 1.5, "height": 2.0},
}
PATH_EXAMPLES = {
    "paper": {"start": [0.5, 0.0]}, "static": {"position": [0.5, 0.25]},
    "line": {"start": [0.0, 0.0], "velocity": [0.2, 0.1]},
    "circle": {"center": [0.0, 0.0], "radius": 1.0, "period": 20.0, "phase": 30.0, "clockwise": True},
    "waypoints": {"points": [[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]], "times": [0.0, 5.0, 10.0]},
    "helix": {"center": [0.0, 0.0, 0.0], "radius": 1.0, "period": 20.0, "climb": 0.05},
}
PATH_EXAMPLES_3D = {"static": {"position": [0.5, 0.25, -0.5]}, "line": {"start": [0.0, 0.0, 1.0], "velocity": [0.2, 0.1, -0.1]},
                    "helix": PATH_EXAMPLES["helix"]}
MOTION_EXAMPLES = {
    ("rotation", "rate"): {"kind": "rate", "rate": 20.0, "start": 5.0},
    ("rotation", "sinusoid"): {"kind": "sinusoid", "amplitude": 30.0, "period": 4.0, "phase": 10.0, "mean": 5.0},
    ("scale", "exponential"): {"kind": "exponential", "rate": 0.05},
    ("scale", "sinusoid"): {"kind": "sinusoid", "amplitude": 0.2, "period": 6.0, "phase": 0.0, "mean": 1.0},
}


def _documented(name: str) -> bool:
    return re.search(rf"`{name}`|\"{name}\"", DOCS) is not None


def _scenario(model="point_mass", region=None, path=None):
    dim = make_model(model).dim
    positions = [[0.1 * k, 1.2 if k % 2 else -1.2, 0.0][:dim] for k in range(3)]
    return parse_scenario({
        "simulation": {"stop_time": 1.0},
        "robots": {"count": 3, "model": model, "initial": {"kind": "list", "positions": positions}},
        "region": region or ({"shape": "ring", "r1": 0.8, "r2": 1.7} if dim == 2 else {"shape": "sphere", "radius": 2}),
        "path": path or {"kind": "static", "position": [0.0] * dim},
    }, source="<registry test>")


def _round_trip(scenario):
    """The scenario an FMU builds from the parameter values of ``scenario``."""
    values = {v.name: v.start for v in fv.fmu_variables(scenario.n_robots, scenario.model)}
    values.update(fv.parameters_from_scenario(scenario))
    document = fv.document_from_parameters(values, scenario.n_robots, scenario.model,
                                           start_time=scenario.start_time, stop_time=scenario.stop_time)
    return parse_scenario(document, source="FMU parameters")


def _same(a, b):
    return np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=1e-12, atol=0.0)


# ----------------------------------------------------------------------------- region shapes

@pytest.mark.parametrize("name", sorted(SHAPE_REGISTRY))
def test_every_shape_has_its_fmi_code_and_its_docs(name):
    entry = SHAPE_REGISTRY[name]
    assert _documented(name), name
    if name in NO_SCALAR_FORM["shape"]:
        assert entry.fmi_code is None and name not in fv.SHAPE_KEYS
    else:
        assert isinstance(entry.fmi_code, int) and entry.fmi_code > 0
        assert fv.SHAPE_KEYS[name] == entry.required + entry.optional
        assert (fv.SHAPE_CODES if entry.dim == 2 else fv.SHAPE_CODES_3D)[name] == entry.fmi_code


def test_shape_codes_are_unique():
    codes = [e.fmi_code for e in SHAPE_REGISTRY.values() if e.fmi_code is not None]
    assert len(codes) == len(set(codes))


@pytest.mark.parametrize("name", sorted(set(SHAPE_REGISTRY) - set(NO_SCALAR_FORM["shape"])))
def test_every_shape_code_round_trips_through_the_fmu_parameters(name):
    model = "point_mass" if SHAPE_REGISTRY[name].dim == 2 else "point_mass_3d"
    scenario = _scenario(model, region={"shape": name, **SHAPE_EXAMPLES[name]})
    back = _round_trip(scenario)
    assert back.region.shape == name
    assert back.region.params.keys() == scenario.region.params.keys()
    for key, value in scenario.region.params.items():
        assert _same(back.region.params[key], value), (name, key)


# ----------------------------------------------------------------------------- path kinds

@pytest.mark.parametrize("kind", sorted(PATH_REGISTRY))
def test_every_path_kind_has_its_fmi_code_and_its_docs(kind):
    entry = PATH_REGISTRY[kind]
    assert _documented(kind), kind
    assert isinstance(entry.fmi_code, int) and entry.fmi_code > 0
    for dim, codes in ((2, fv.PATH_CODES), (3, fv.PATH_CODES_3D)):
        assert (codes.get(kind) == entry.fmi_code) if dim in entry.dims else kind not in codes


@pytest.mark.parametrize("kind, dim", sorted((kind, dim) for kind, e in PATH_REGISTRY.items() for dim in e.dims))
def test_every_path_code_round_trips_through_the_fmu_parameters(kind, dim):
    model = "point_mass" if dim == 2 else "point_mass_3d"
    scenario = _scenario(model, path={"kind": kind, **(PATH_EXAMPLES if dim == 2 else PATH_EXAMPLES_3D)[kind]})
    back = _round_trip(scenario)
    times = np.linspace(0.0, 12.0, 25)
    assert back.raw["path"]["kind"] == kind
    for k in range(3):  # x_o, x_o', x_o'' at many times: the same path
        assert _same(back.path.sample(times)[k], scenario.path.sample(times)[k]), (kind, k)


# ----------------------------------------------------------------------------- frame motions

@pytest.mark.parametrize("which, codes", [("rotation", ROTATION_FMI_CODES), ("scale", SCALE_FMI_CODES)])
def test_every_motion_kind_has_its_fmi_code_and_its_docs(which, codes):
    table = fv.ROTATION_CODES if which == "rotation" else fv.SCALE_CODES
    for kind, code in codes.items():
        assert _documented(kind), kind
        if kind in NO_SCALAR_FORM[which]:
            assert code is None and kind not in table
        else:
            assert isinstance(code, int) and code > 0 and table[kind] == code
            assert fv.MOTION_KEYS[kind] == LAW_KEYS[kind][0] + LAW_KEYS[kind][1]


@pytest.mark.parametrize("which, kind", sorted(MOTION_EXAMPLES))
def test_every_motion_code_round_trips_through_the_fmu_parameters(which, kind):
    scenario = _scenario(region={"shape": "ellipse", "a": 2.0, "b": 1.0, which: MOTION_EXAMPLES[which, kind]})
    back = _round_trip(scenario)
    assert back.motion == scenario.motion
    for t in (0.0, 0.7, 3.1):
        assert _same(back.motion.angle(t) + back.motion.scale(t), scenario.motion.angle(t) + scenario.motion.scale(t))


# ----------------------------------------------------------------------------- robot models

@pytest.mark.parametrize("name", sorted(ROBOT_MODELS))
def test_every_robot_model_is_documented_and_has_its_fmu_variables(name):
    model = make_model(name)
    assert _documented(name), name
    assert model.name == name and 1 <= model.dim <= model.dof
    assert (name in MODELS, name in MODELS_3D, name in KINEMATIC_MODELS).count(True) == 1
    assert (name in KINEMATIC_STEPPERS) == model.kinematic  # no eq. 1: the model has its own stepper
    if name in NO_SCALAR_FORM["model"]:
        return  # engine backend only (the next test checks the FMU refuses it)
    names = {v.name for v in fv.fmu_variables(2, model)}
    for param in model.param_names:  # every parameter of the model is an FMU parameter per robot
        assert f"robot[2].{param}" in names, (name, param)


@pytest.mark.parametrize("name", sorted(ROBOT_MODELS))
def test_every_robot_model_round_trips_through_the_fmu_parameters(name):
    scenario = _scenario(name)
    if name in NO_SCALAR_FORM["model"]:
        with pytest.raises(RegionformError, match=f"robots.model: '{name}' is not available in the FMU"):
            fv.parameters_from_scenario(scenario)
        return
    back = _round_trip(scenario)
    assert back.model == scenario.model
    assert np.array_equal(back.theta, scenario.theta)
