"""The Python FMU's value store: every variable's value in one array per FMI type, served by
value reference, vectorised, with FMI 2.0's rules on what may be set when.

The native runtime's counterpart is ``rf_values.c``. A variable's value reference is its
position in the FMU's variable table (:func:`regionform.fmi.variables.fmu_variables`); its
*slot* is its position among the variables of its type, which index the type's array.
"""

from __future__ import annotations

import numpy as np

from ..errors import RegionformError

TYPE_CODES = {"Real": 0, "Integer": 1, "Boolean": 2}
TYPE_NAMES = tuple(TYPE_CODES)
_DTYPES = (float, np.int32, bool)


class VariableLayout:
    """Where each variable of one FMU build lives and what it may do: computed once per build."""

    def __init__(self, variables, metric_names):
        self.variables = variables
        self.kind = np.array([TYPE_CODES[v.type] for v in variables], dtype=np.int8)
        self.slot = np.zeros(len(variables), dtype=np.intp)
        for k in range(len(TYPE_NAMES)):
            self.slot[self.kind == k] = np.arange(int(np.count_nonzero(self.kind == k)))
        self.parameter = np.array([v.causality == "parameter" for v in variables])
        self.tunable = np.array([v.variability == "tunable" for v in variables])
        self.output = np.array([v.causality == "output" for v in variables])
        self.reference = {v.name: vr for vr, v in enumerate(variables)}
        self.metric = np.zeros(len(variables), dtype=bool)
        self.metric[[self.reference[n] for n in metric_names]] = True
        # the table's own start values per type (outputs start at 0)
        self.starts = [np.array([0 if v.start is None else v.start for v in variables if TYPE_CODES[v.type] == k],
                                dtype=dtype) for k, dtype in enumerate(_DTYPES)]
        self.parameter_slots = [self.slot[(self.kind == k) & self.parameter] for k in range(len(TYPE_NAMES))]
        self.tunable_slots = [self.slot[(self.kind == k) & self.tunable] for k in range(len(TYPE_NAMES))]
        self.value_counts = tuple(int(np.count_nonzero(self.kind == k)) for k in range(len(TYPE_NAMES)))

    def slot_of(self, name: str) -> int:
        return int(self.slot[self.reference[name]])

    def slots(self, names) -> np.ndarray:
        return np.array([self.slot[self.reference[n]] for n in names], dtype=np.intp)

    def real_outputs(self) -> list[int]:
        """The Real outputs' value references."""
        return np.flatnonzero(self.output & (self.kind == 0)).tolist()

    def check(self, vrs: np.ndarray, kind: int) -> None:
        """Every value reference known and of type ``kind``, else one line naming the first culprit."""
        if len(vrs) and (vrs.min() < 0 or vrs.max() >= len(self.variables)):
            raise RegionformError(f"unknown value reference {int(vrs.max() if vrs.max() >= len(self.variables) else vrs.min())}")
        wrong = self.kind[vrs] != kind
        if wrong.any():
            vr = int(vrs[wrong][0])
            raise RegionformError(f"{self.variables[vr].name} (vr {vr}) is a {self.variables[vr].type}, "
                                  f"not a {TYPE_NAMES[kind]}")


class ValueStore:
    """The values of one FMU instance: ``values[kind][slot]``."""

    def __init__(self, layout: VariableLayout, start_values: dict):
        self.layout = layout
        self.values = [starts.copy() for starts in layout.starts]
        for name, start in start_values.items():  # the build's defaults.json
            vr = layout.reference.get(name)
            if vr is not None:
                self.values[layout.kind[vr]][layout.slot[vr]] = start
        self._last_get = [None] * len(TYPE_NAMES)  # (value references, slots, metrics) per type

    def lookup(self, vrs, kind: int) -> tuple[np.ndarray, bool]:
        """The slots of ``vrs`` and whether any of them is a metric output. A master asks for the
        same outputs at every output point: a repeat of the last request of a type costs one list
        comparison instead of the checks."""
        last = self._last_get[kind]
        if last is not None and isinstance(vrs, list) and last[0] == vrs:
            return last[1], last[2]
        array = np.asarray(vrs, dtype=np.intp)
        self.layout.check(array, kind)
        slots = self.layout.slot[array]
        metrics = bool(self.layout.metric[array].any())
        self._last_get[kind] = (list(vrs), slots, metrics)
        return slots, metrics

    def set(self, vrs, values, kind: int, phase: str) -> bool:
        """Set values in FMU phase ``phase``; True when a tunable parameter was set while stepping
        (the engine takes it at the next step). Outputs are never set, nothing after
        fmi2Terminate, and fixed parameters only before initialisation ends."""
        layout = self.layout
        vrs = np.asarray(vrs, dtype=np.intp)
        layout.check(vrs, kind)
        if layout.output[vrs].any():
            raise RegionformError(f"{layout.variables[vrs[layout.output[vrs]][0]].name} is an output and cannot be set")
        if phase == "terminated":
            raise RegionformError(f"{layout.variables[vrs[0]].name}: no variable can be set after fmi2Terminate")
        retune = False
        if phase == "stepping" and layout.parameter[vrs].any():
            fixed = vrs[layout.parameter[vrs] & ~layout.tunable[vrs]]
            if len(fixed):
                name = layout.variables[fixed[0]].name
                raise RegionformError(f"{name} is a fixed parameter and cannot be set after initialisation")
            retune = True
        self.values[kind][layout.slot[vrs]] = values
        return retune

    def parameter_values(self, values=None) -> dict:
        """Every parameter by name, from this store's values or from ``values`` (a saved state's)."""
        values = self.values if values is None else values
        layout = self.layout
        return {v.name: values[layout.kind[vr]][layout.slot[vr]].item()
                for vr, v in enumerate(layout.variables) if layout.parameter[vr]}

    def tunable_values(self) -> list[np.ndarray]:
        return [self.values[k][slots].copy() for k, slots in enumerate(self.layout.tunable_slots)]

    def same_parameters(self, values) -> bool:
        """Whether ``values`` (a saved state's) hold this store's parameter values (NaN equal to NaN)."""
        return all(np.array_equal(values[k][slots], self.values[k][slots], equal_nan=k == 0)
                   for k, slots in enumerate(self.layout.parameter_slots))

    def copy_values(self) -> list[np.ndarray]:
        return [a.copy() for a in self.values]

    def restore(self, values) -> None:
        self.values = [a.copy() for a in values]
