"""The modelDescription as an FMI engineer reads it: initialization-mode outputs, tunable gains,
machine-usable units, model-structure dependencies, min/max, GUID and generation tool."""

from __future__ import annotations

import itertools
import math
import re
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from conftest import engine_outputs, ring_scenario

from regionform.fmi import units as fmi_units
from regionform.fmi import variables as fv
from regionform.engine.core import Engine

H = 0.01


@pytest.fixture(scope="module")
def small_fmus(fmu_folder):
    """One small FMU of each kind: planar, with groups, unicycle, 3-D."""
    from regionform.fmi.fmu_build import build_fmu

    folder = fmu_folder / "model_description"
    return {
        "point_mass": build_fmu(3, folder),
        "groups": build_fmu(3, folder, groups=True),
        "unicycle": build_fmu(3, folder, model="unicycle"),
        "point_mass_3d": build_fmu(3, folder, model="point_mass_3d"),
    }


def description_of(fmu) -> ET.Element:
    with zipfile.ZipFile(fmu) as archive:
        return ET.fromstring(archive.read("modelDescription.xml"))


def variables_of(root):
    return {sv.get("name"): sv for sv in root.find("ModelVariables")}


# ----------------------------------------------------------------- the XML itself

def test_every_kind_of_fmu_validates_against_the_fmi2_schema_and_fmpy(small_fmus):
    import fmpy
    from fmpy.validation import validate_fmu
    from lxml import etree

    schema = etree.XMLSchema(file=str(Path(fmpy.__file__).parent / "schema" / "fmi2" / "fmi2ModelDescription.xsd"))
    for kind, fmu in small_fmus.items():
        with zipfile.ZipFile(fmu) as archive:
            document = etree.fromstring(archive.read("modelDescription.xml"))
        assert schema.validate(document), (kind, [str(e) for e in schema.error_log])
        assert validate_fmu(str(fmu)) == [], kind


def test_generation_tool_and_guid_are_regionforms(small_fmus, fmu_folder):
    from regionform import __version__
    from regionform.fmi.fmu_build import build_fmu
    from regionform.fmi.model_description import content_guid

    root = description_of(small_fmus["point_mass"])
    assert root.get("generationTool") == f"regionform {__version__}"
    guid = root.get("guid")
    root.set("guid", "")
    assert guid == content_guid(ET.tostring(root, encoding="UTF-8", xml_declaration=True))
    again = build_fmu(3, fmu_folder / "model_description_again")  # an identical model elsewhere
    assert description_of(again).get("guid") == guid
    guids = {description_of(f).get("guid") for f in small_fmus.values()}
    assert len(guids) == len(small_fmus)  # different models, different GUIDs


# ------------------------------------------------------------------------ units

def test_every_unit_has_a_base_unit_and_every_real_a_defined_unit(small_fmus):
    for kind, fmu in small_fmus.items():
        root = description_of(fmu)
        units = {u.get("name"): u for u in root.find("UnitDefinitions")}
        for name, unit in units.items():
            base = unit.find("BaseUnit")
            assert base is not None, (kind, name)
            powers, factor = fmi_units.UNIT_DEFINITIONS[name]
            assert {k: int(v) for k, v in base.attrib.items() if k != "factor"} == powers
            assert float(base.get("factor", "1")) == factor
        for name, sv in variables_of(root).items():
            real = sv.find("Real")
            if real is not None:
                assert real.get("unit") in units, (kind, name)
            # the unit is an attribute, not repeated in the text
            assert not re.match(r"\[[^\]]*\]", sv.get("description")), (kind, name)


def test_degrees_are_radians_times_pi_over_180_and_angles_carry_rad(small_fmus):
    units = {u.get("name"): u.find("BaseUnit").attrib for u in description_of(small_fmus["unicycle"]).find("UnitDefinitions")}
    assert units["deg"] == {"rad": "1", "factor": repr(math.pi / 180)}
    assert units["rad"] == {"rad": "1"}
    assert units["1"] == {}
    sv = variables_of(description_of(small_fmus["unicycle"]))
    assert sv["controller.Ks[3]"].find("Real").get("unit") == "N.m.s/rad"  # the heading channel
    assert sv["robot[1].heading0"].find("Real").get("unit") == "deg"
    assert sv["robot[1].heading"].find("Real").get("unit") == "rad"
    assert sv["robot[1].w_max"].find("Real").get("unit") == "rad/s"


def _dimension(*factors):
    total = {}
    for unit, power in factors:
        for base, p in fmi_units.exponents(unit).items():
            total[base] = total.get(base, 0) + power * p
    return {k: v for k, v in total.items() if v}


NEWTON = {"kg": 1, "m": 1, "s": -2}
JOULE = {"kg": 1, "m": 2, "s": -2}


def test_the_gain_units_make_the_control_law_and_v_dimensionally_consistent():
    g = fmi_units.GAIN_UNITS
    # dxi = k_l max(0, f) grad f with f in m^2, x_r' = x_o' - alpha dxi: alpha dxi is a velocity
    assert _dimension((g["alpha"], 1), (g["kl"], 1), ("m", 3)) == _dimension(("m/s", 1))
    assert _dimension((g["gamma"], 1), (g["kij"], 1), ("m", 3)) == _dimension(("m/s", 1))
    # u = -K_s s - k_p (alpha dxi + gamma drho) + Y theta_hat: every term a force
    assert _dimension((g["kp"], 1), ("m/s", 1)) == NEWTON
    assert _dimension((fmi_units.ks_unit(1, 2), 1), ("m/s", 1)) == NEWTON
    assert _dimension(("kg", 1), ("m/s2", 1)) == NEWTON and _dimension(("N.s/m", 1), ("m/s", 1)) == NEWTON
    # V (eq. 22): 1/2 s^T M s, 1/2 dtheta^2 / L, alpha k_p k_l f^2, gamma k_p k_ij g^2 are energies
    assert _dimension(("kg", 1), ("m/s", 2)) == JOULE
    for name, unit in fmi_units.PARAMETER_UNITS.items():
        assert _dimension((unit, 2), (fmi_units.ADAPTATION_GAIN_UNITS[name], -1)) == JOULE, name
    assert _dimension((g["alpha"], 1), (g["kp"], 1), (g["kl"], 1), ("m", 4)) == JOULE
    assert _dimension((g["gamma"], 1), (g["kp"], 1), (g["kij"], 1), ("m", 4)) == JOULE
    from regionform.robots.robot_registry import make_model

    declared = {v.name: v.unit for v in fv.fmu_variables(2, make_model("point_mass"))}
    assert _dimension((declared["V"], 1)) == JOULE and declared["controller.kp"] == g["kp"]


# ----------------------------------------------------------------- min / max

def test_coded_integers_have_their_range_and_code_table(small_fmus):
    sv = variables_of(description_of(small_fmus["groups"]))
    expected = {"region.shape": (1, 8), "path.kind": (1, 6), "region.n_vertices": (3, 8), "path.n_waypoints": (2, 16),
                "region.rotation.kind": (0, 2), "region.scale.kind": (0, 2), "groups.count": (0, 4),
                "robot[1].group": (1, 4), "group[2].region.shape": (1, 8), "group[2].path.kind": (1, 4),
                "reference.derivatives": (0, 1), "n_active": (0, 3)}
    for name, (low, high) in expected.items():
        typed = sv[name].find("Integer")
        assert (int(typed.get("min")), int(typed.get("max"))) == (low, high), name
    assert "1 = ring" in sv["region.shape"].get("description") and "8 = polygon" in sv["region.shape"].get("description")
    assert "6 = waypoints" in sv["path.kind"].get("description")
    assert "waypoints" not in sv["group[2].path.kind"].get("description")
    for name in ("controller.kp", "controller.Ks[1]", "robot[1].mass", "region.r1", "simulation.step"):
        assert float(sv[name].find("Real").get("min")) == 0.0, name
    for name, var in sv.items():  # no Integer parameter without a range
        if var.get("causality") == "parameter" and var.find("Integer") is not None:
            assert var.find("Integer").get("min") is not None, name


# -------------------------------------------------------- tunable parameters

def test_gains_are_tunable_and_geometry_is_fixed(small_fmus):
    sv = variables_of(description_of(small_fmus["groups"]))
    tunable = {n for n, v in sv.items() if v.get("variability") == "tunable"}
    for name in ("controller.kp", "controller.kij", "controller.alpha", "controller.gamma", "controller.Ks[2]",
                 "controller.kl[1]", "controller.adaptation_gain[1]", "controller.adapt", "simulation.max_speed",
                 "group[1].controller.kp", "controller.inter_group_kij"):
        assert name in tunable, name
    for name in ("controller.r", "controller.rN", "region.r1", "path.kind", "robot[1].x0", "simulation.step"):
        assert sv[name].get("variability") == "fixed", name


def _steps(handle, k0, k1, tune=None):
    outs = []
    for k in range(k0, k1):
        if tune and k in tune:
            handle.set(tune[k])
        handle.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        outs.append(handle.outputs())
    return np.array(outs)


def test_a_tuned_gain_acts_from_the_next_step_as_in_the_engine_and_replays(fmu9, open_slave):
    scenario = ring_scenario(9)
    plain = open_slave(fmu9, "plain")
    plain.initialize(fv.parameters_from_scenario(scenario))
    untuned = _steps(plain, 0, 20)

    tuned = open_slave(fmu9, "tuned")
    tuned.initialize(fv.parameters_from_scenario(scenario))
    first = _steps(tuned, 0, 5)
    saved_before = tuned.fmu.getFMUstate()
    middle = _steps(tuned, 5, 15, tune={10: {"controller.kp": 25.0, "controller.Ks[1]": 4.0}})
    saved_after = tuned.fmu.serializeFMUstate(tuned.fmu.getFMUstate())
    last = _steps(tuned, 15, 20)
    trajectory = np.vstack([first, middle, last])
    np.testing.assert_array_equal(trajectory[:10], untuned[:10])  # unchanged up to the step it is set
    assert np.abs(trajectory[10:] - untuned[10:]).max() > 1e-6  # and different from then on

    # the same thing computed by the engine, retuned at t = 0.1 s
    engine = Engine(scenario)
    expected = []
    for k in range(20):
        if k == 10:
            engine.retune(ring_scenario(9, **{"controller.kp": 25.0, "controller.Ks": [4.0, 10.0]}))
        engine.advance(k * H, H)
        expected.append(engine_outputs(engine))
    np.testing.assert_allclose(trajectory, np.array(expected), rtol=0, atol=1e-9)

    # a replay from before the change, tuning again, and one from after it in a fresh instance
    tuned.fmu.setFMUstate(saved_before)
    replay = _steps(tuned, 5, 20, tune={10: {"controller.kp": 25.0, "controller.Ks[1]": 4.0}})
    np.testing.assert_array_equal(replay, trajectory[5:])
    fresh = open_slave(fmu9, "fresh")
    fresh.initialize(fv.parameters_from_scenario(scenario))
    fresh.fmu.setFMUstate(fresh.fmu.deSerializeFMUstate(saved_after))
    assert fresh.real("controller.kp") == 25.0  # the state carries the tunable values
    np.testing.assert_array_equal(_steps(fresh, 15, 20), last)


def test_a_bad_tuned_value_is_an_error_naming_it(fmu9, open_slave):
    from fmpy.fmi1 import FMICallException

    handle = open_slave(fmu9)
    handle.initialize()
    _steps(handle, 0, 2)
    handle.set({"controller.kp": -1.0})
    with pytest.raises(FMICallException):
        _steps(handle, 2, 3)
    assert "controller.kp" in handle.errors()


# ------------------------------------------------------- Initialization Mode

def _enter_initialization(handle, values):
    handle.set(values)
    handle.fmu.setupExperiment(startTime=0.0)
    handle.fmu.enterInitializationMode()


def test_outputs_hold_the_start_state_in_initialization_mode(fmu9, open_slave):
    scenario = ring_scenario(9)
    values = fv.parameters_from_scenario(scenario)
    handle = open_slave(fmu9)
    _enter_initialization(handle, {**values, "robot[4].active": False})
    n = 9
    pos = handle.fmu.getReal([handle.vr[f"robot[{i}].{a}"] for i in range(1, n + 1) for a in ("x", "y")])
    starts = [values[f"robot[{i}].{a}0"] for i in range(1, n + 1) for a in ("x", "y")]
    assert pos == starts
    assert handle.fmu.getReal([handle.vr[f"robot[{i}].vx"] for i in range(1, n + 1)]) == [0.0] * n
    assert handle.fmu.getInteger([handle.vr["n_active"]]) == [8]
    engine = Engine(ring_scenario(9, **{"robots.inactive": [4]}))
    m = engine.measure()
    assert handle.fmu.getReal([handle.vr["V"], handle.vr["max_violation"]]) == [m["V"], m["max_violation"]]
    # a value set later in Initialization Mode shows at the next read
    handle.set({"robot[2].x0": 1.25})
    assert handle.real("robot[2].x") == 1.25
    before = handle.outputs()
    handle.fmu.exitInitializationMode()
    np.testing.assert_array_equal(handle.outputs(), before)


def test_initial_metrics_use_the_external_reference_when_it_is_on(fmu9, open_slave):
    scenario = ring_scenario(9)
    values = fv.parameters_from_scenario(scenario)
    reference = {"reference.use_external": True, "reference.x": 0.6, "reference.y": -0.4, "reference.vx": 0.5}
    handle = open_slave(fmu9)
    _enter_initialization(handle, {**values, **reference})
    engine = Engine(scenario)
    builtin = engine.measure()
    engine.set_external_reference(True, [0.6, -0.4], [0.5, 0.0], [0.0, 0.0])
    external = engine.measure()
    assert external["max_violation"] != builtin["max_violation"]
    assert handle.real("max_violation") == external["max_violation"]
    assert handle.real("V") == external["V"]
    handle.fmu.exitInitializationMode()
    assert handle.real("max_violation") == external["max_violation"]


# ----------------------------------------------------------- model structure

def test_outputs_declare_no_direct_feedthrough_and_initial_dependencies(small_fmus):
    from fmpy import read_model_description

    for kind, fmu in small_fmus.items():
        md = read_model_description(str(fmu), validate=True, validate_model_structure=True)
        assert all(u.dependencies == [] for u in md.outputs), kind
        unknowns = {u.variable.name: u for u in md.initialUnknowns}
        assert set(unknowns) == {u.variable.name for u in md.outputs}
        x = unknowns["robot[2].x"]
        assert [v.name for v in x.dependencies] == ["robot[2].x0"]
        assert {v.name for v in unknowns["n_active"].dependencies} == {f"robot[{i}].active" for i in (1, 2, 3)}
        root = description_of(fmu)
        initial = root.find("ModelStructure/InitialUnknowns")
        v_index = str(list(variables_of(root)).index("V") + 1)
        assert next(u for u in initial if u.get("index") == v_index).get("dependencies") is None  # all knowns


def test_initial_dependencies_cover_every_known_that_changes_an_output(small_fmus, open_slave):
    """Perturb each known in Initialization Mode: an output that changes must list it."""
    from fmpy import read_model_description
    from fmpy.fmi1 import FMICallException

    fmu = small_fmus["point_mass"]
    md = read_model_description(str(fmu))
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    declared = {u.variable.name: None if u.dependencies is None else {d.name for d in u.dependencies}
                for u in md.initialUnknowns}
    knowns = [v for v in md.modelVariables if v.causality in ("parameter", "input")]
    handle = open_slave(fmu)
    handle.fmu.setupExperiment(startTime=0.0)
    handle.fmu.enterInitializationMode()

    def read():
        reals = handle.fmu.getReal([v.valueReference for v in outputs if v.type == "Real"])
        ints = handle.fmu.getInteger([v.valueReference for v in outputs if v.type == "Integer"])
        names = [v.name for v in outputs if v.type == "Real"] + [v.name for v in outputs if v.type == "Integer"]
        return dict(zip(names, reals + ints))

    base = read()
    checked = 0
    for var in knowns:
        start = {"Real": float, "Integer": int, "Boolean": lambda s: s == "true"}[var.type](var.start)
        changed = {"Real": start + 0.05, "Integer": start + 1, "Boolean": not start}[var.type]
        handle.set({var.name: changed})
        try:
            now = read()
        except FMICallException:  # a value the model refuses: nothing to observe
            now = None
        handle.set({var.name: start})
        if now is None:
            continue
        checked += 1
        for name, value in now.items():
            if value != base[name]:
                assert declared[name] is None or var.name in declared[name], (name, var.name)
    assert checked > 0.8 * len(knowns)
    assert read() == base


# ----------------------------------------------------- the external reference

def test_differenced_hold_is_exact_for_constant_acceleration():
    from regionform.motion.region_motion import differenced_hold

    def x(t):
        return np.array([1.0 + 0.5 * t - 0.3 * t * t, -2.0 + 0.25 * t * t])

    times = [0.3, 0.35, 0.41]
    velocity, acceleration = differenced_hold([(t, x(t)) for t in times])
    np.testing.assert_allclose(velocity, [0.5 - 0.6 * 0.41, 0.5 * 0.41], rtol=0, atol=1e-12)
    np.testing.assert_allclose(acceleration, [-0.6, 0.5], rtol=0, atol=1e-9)
    v2, a2 = differenced_hold([(t, x(t)) for t in times[1:]])
    np.testing.assert_allclose(v2, (x(0.41) - x(0.35)) / 0.06)
    np.testing.assert_array_equal(a2, [0.0, 0.0])


def _follow_paper_path_with_positions_only(handle, derivatives, seconds=4.0):
    handle.initialize({"reference.derivatives": derivatives, "reference.use_external": True})
    steps = int(round(seconds / H))
    for k in range(steps):
        t = k * H
        handle.set({"reference.x": t / 2, "reference.y": 2 * math.sin(t / 2)})
        handle.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
    return handle.real("max_violation")


def test_differencing_the_positions_recovers_the_feed_forward(fmu100, open_slave):
    from regionform.sim.master import simulate

    builtin = simulate(ring_scenario(100, **{"simulation.stop_time": 4.0}), "engine")
    expected = float(builtin.metrics["max_violation"][-1])
    given = _follow_paper_path_with_positions_only(open_slave(fmu100, "given"), 0)
    differenced = _follow_paper_path_with_positions_only(open_slave(fmu100, "differenced"), 1)
    assert given > 0.1  # without velocity and acceleration the swarm lags the region
    assert abs(differenced - expected) < 0.005, (differenced, expected)  # as if the path were built in


# ------------------------------------------------------------- smaller items

def test_a_divergence_is_a_discard_with_outputs_at_the_last_successful_time(fmu9, open_slave):
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2LastSuccessfulTime

    handle = open_slave(fmu9)
    sv = {v.name: v for v in handle.model_description.modelVariables}
    assert "fmi2Discard" in sv["simulation.max_speed"].description
    handle.initialize({"robot[1].x0": 20.0, "robot[1].y0": 20.0})  # far robots blow up (measured)
    last = None
    for k in itertools.count():
        before = handle.outputs()
        try:
            handle.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        except FMICallException as exc:
            last = (k, exc.status)
            break
    k, status = last
    assert status == 2  # fmi2Discard
    assert handle.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(k * H, abs=1e-15)
    np.testing.assert_array_equal(handle.outputs(), before)  # the state at that time
    # the discard says what the engine says (as the native runtime and an in-process run); a line
    # of its own says which state the outputs hold
    assert re.fullmatch(r"simulation diverged at t = [0-9.e+-]+ s \(robot 1\).*", handle.errors().splitlines()[-1])
    assert f"the outputs hold the state at t = {k * H:.6g} s (fmi2LastSuccessfulTime)" in [m for _, m in handle.messages]


def test_group_gains_describe_themselves_and_start_at_the_swarms_values(small_fmus):
    sv = variables_of(description_of(small_fmus["groups"]))
    for gain in ("kp", "kij", "alpha", "gamma", "r", "Ks[1]", "kl[1]", "adaptation_gain[2]"):
        top, group = sv[f"controller.{gain}"], sv[f"group[3].controller.{gain}"]
        assert group.find("Real").get("start") == top.find("Real").get("start"), gain
        assert group.find("Real").get("unit") == top.find("Real").get("unit"), gain
        assert group.get("description").startswith("group 3 "), gain
    assert not any("equal in every group" in v.get("description") for v in sv.values())
