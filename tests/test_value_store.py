"""The Python FMU's value store (regionform.fmi.value_store), without an FMU around it: slots,
lookups and FMI 2.0's rules on what may be set when, each checked against the variable table."""

import numpy as np
import pytest

from regionform.errors import RegionformError
from regionform.fmi.table import fmu_variables
from regionform.fmi.value_store import TYPE_CODES, ValueStore, VariableLayout
from regionform.metrics import METRIC_NAMES
from regionform.robots.robot_registry import make_model

VARIABLES = fmu_variables(4, make_model("point_mass"))
LAYOUT = VariableLayout(VARIABLES, METRIC_NAMES)


def _by(predicate):
    return [vr for vr, v in enumerate(VARIABLES) if predicate(v)]


def test_every_variable_has_its_own_slot_in_its_types_array():
    for kind in TYPE_CODES.values():
        slots = LAYOUT.slot[LAYOUT.kind == kind]
        assert sorted(slots.tolist()) == list(range(LAYOUT.value_counts[kind]))
    store = ValueStore(LAYOUT, {})
    for vr, v in enumerate(VARIABLES):  # the table's own start values, read back by reference
        value = store.values[TYPE_CODES[v.type]][LAYOUT.slot[vr]]
        assert np.array_equal(value, 0 if v.start is None else v.start, equal_nan=v.type == "Real"), v.name


def test_start_values_override_the_tables_and_unknown_names_are_ignored():
    store = ValueStore(LAYOUT, {"controller.kp": 7.5, "no.such.variable": 1.0})
    assert store.parameter_values()["controller.kp"] == 7.5


def test_a_repeated_lookup_returns_what_the_first_one_computed():
    reals = _by(lambda v: v.type == "Real" and v.causality == "output")
    store = ValueStore(LAYOUT, {})
    first = store.lookup(list(reals), 0)
    again = store.lookup(list(reals), 0)
    assert np.array_equal(first[0], LAYOUT.slot[reals]) and np.array_equal(again[0], first[0])
    assert first[1] == again[1] == any(VARIABLES[vr].name in METRIC_NAMES for vr in reals)
    positions = [LAYOUT.reference["robot[1].x"]]
    slots, metrics = store.lookup(positions, 0)
    assert np.array_equal(slots, LAYOUT.slot[positions]) and metrics is False
    assert store.lookup([LAYOUT.reference["V"]], 0)[1] is True


@pytest.mark.parametrize("vrs, kind, message", [
    ([10**6], 0, "unknown value reference 1000000"),
    ([-1], 0, "unknown value reference -1"),
    ([LAYOUT.reference["robot[1].active"]], 0, "robot[1].active (vr"),
])
def test_a_wrong_reference_or_type_is_named(vrs, kind, message):
    with pytest.raises(RegionformError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        ValueStore(LAYOUT, {}).lookup(vrs, kind)


def test_what_may_be_set_when():
    store = ValueStore(LAYOUT, {})
    output = LAYOUT.reference["robot[1].x"]
    tunable = next(vr for vr, v in enumerate(VARIABLES) if v.variability == "tunable" and v.type == "Real")
    fixed = next(vr for vr, v in enumerate(VARIABLES)
                 if v.causality == "parameter" and v.variability == "fixed" and v.type == "Real")
    with pytest.raises(RegionformError, match="is an output and cannot be set"):
        store.set([output], [1.0], 0, "initialization")
    assert store.set([fixed], [2.0], 0, "initialization") is False  # before the end of initialisation
    with pytest.raises(RegionformError, match="is a fixed parameter and cannot be set after initialisation"):
        store.set([fixed], [3.0], 0, "stepping")
    assert store.set([tunable], [4.0], 0, "stepping") is True  # taken at the next step
    with pytest.raises(RegionformError, match="no variable can be set after fmi2Terminate"):
        store.set([tunable], [5.0], 0, "terminated")
    values = store.parameter_values()
    assert values[VARIABLES[fixed].name] == 2.0 and values[VARIABLES[tunable].name] == 4.0


def test_a_saved_copy_restores_and_compares():
    store = ValueStore(LAYOUT, {})
    saved = store.copy_values()
    tunable = next(vr for vr, v in enumerate(VARIABLES) if v.variability == "tunable" and v.type == "Real")
    store.set([tunable], [9.0], 0, "stepping")
    assert not store.same_parameters(saved)
    assert store.parameter_values(saved) != store.parameter_values()
    store.restore(saved)
    assert store.same_parameters(saved) and store.parameter_values(saved) == store.parameter_values()
