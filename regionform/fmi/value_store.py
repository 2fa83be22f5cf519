"""The Python FMU's value store: every variable's value in one array per FMI type, served by
value reference, vectorised, with FMI 2.0's rules on what may be set when.

The native runtime's counterpart is ``rf_values.c``. A variable's value reference is its
position in the FMU's variable table (:func:`regionform.fmi.variables.fmu_variables`); its
*slot* is its position among the variables of its type, which index the type's array.
"""

from __future__ import annotations

import io

import numpy as np

from ..errors import RegionformError

TYPE_CODES = {"Real": 0, "Integer": 1, "Boolean": 2}
TYPE_NAMES = tuple(TYPE_CODES)
_DTYPES = (float, np.int32, bool)
_LAYOUT_KEYS = ("guid", "names", "kind", "parameter", "tunable", "output", "metric",
                *(f"starts_{name}" for name in TYPE_NAMES))


def pack_lines(words) -> np.ndarray:
    """Strings (without newlines) as one uint8 array, as the FMU's shipped tables store them (an
    .npz holds no Python objects without pickle)."""
    return np.frombuffer("\n".join(words).encode(), dtype=np.uint8)


def unpack_lines(array: np.ndarray) -> list[str]:
    """The strings :func:`pack_lines` packed."""
    return array.tobytes().decode("utf-8").split("\n")


class VariableLayout:
    """Where each variable of one FMU build lives and what it may do: computed once per build."""

    def __init__(self, variables, metric_names):
        reference = {v.name: vr for vr, v in enumerate(variables)}
        kind = np.array([TYPE_CODES[v.type] for v in variables], dtype=np.int8)
        metric = np.zeros(len(variables), dtype=bool)
        metric[[reference[n] for n in metric_names]] = True
        # the table's own start values per type (outputs start at 0)
        starts = [np.array([0 if v.start is None else v.start for v in variables if TYPE_CODES[v.type] == k],
                           dtype=dtype) for k, dtype in enumerate(_DTYPES)]
        self._set_columns([v.name for v in variables], kind,
                          np.array([v.causality == "parameter" for v in variables], dtype=bool),
                          np.array([v.variability == "tunable" for v in variables], dtype=bool),
                          np.array([v.causality == "output" for v in variables], dtype=bool), metric, starts,
                          reference)

    def _set_columns(self, names, kind, parameter, tunable, output, metric, starts, reference=None) -> None:
        self.names = names
        self.kind = kind
        self.slot = np.zeros(len(names), dtype=np.intp)
        for k in range(len(TYPE_NAMES)):
            self.slot[kind == k] = np.arange(int(np.count_nonzero(kind == k)))
        self.parameter, self.tunable, self.output, self.metric = parameter, tunable, output, metric
        self.reference = reference if reference is not None else dict(zip(names, range(len(names))))
        self.starts = starts
        self.parameter_slots = [self.slot[(kind == k) & parameter] for k in range(len(TYPE_NAMES))]
        self.tunable_slots = [self.slot[(kind == k) & tunable] for k in range(len(TYPE_NAMES))]
        self.value_counts = tuple(int(np.count_nonzero(kind == k)) for k in range(len(TYPE_NAMES)))

    def with_starts(self, start_values: dict) -> "VariableLayout":
        """This layout with ``start_values`` (name -> value, e.g. a build's defaults) as its starts."""
        starts = ValueStore(self, start_values).values
        layout = VariableLayout.__new__(VariableLayout)
        layout._set_columns(self.names, self.kind, self.parameter, self.tunable, self.output, self.metric, starts,
                            self.reference)
        return layout

    def to_bytes(self, guid: str) -> bytes:
        """The layout as an uncompressed .npz for the build ``guid``: read back by :meth:`from_bytes`
        in a fraction of the time rebuilding the variable table takes (a second at 10,000 robots)."""
        buffer = io.BytesIO()
        np.savez(buffer, guid=pack_lines([guid]), names=pack_lines(self.names),
                 kind=self.kind, parameter=self.parameter, tunable=self.tunable, output=self.output,
                 metric=self.metric, **{f"starts_{TYPE_NAMES[k]}": a for k, a in enumerate(self.starts)})
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes, guid: str, source: str = "value layout") -> "VariableLayout":
        """The layout :meth:`to_bytes` wrote, checked to be the one of build ``guid``; anything
        else is one line naming ``source``."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                columns = {key: z[key] for key in _LAYOUT_KEYS}
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise RegionformError(f"{source}: not a regionform value layout ({exc})") from None
        found = columns["guid"].tobytes().decode("utf-8", "replace")
        if found != guid:
            raise RegionformError(f"{source}: the value layout of build {found}, not of this build {guid} "
                                  "(rebuild the FMU)")
        names = unpack_lines(columns["names"])
        starts = [columns[f"starts_{name}"] for name in TYPE_NAMES]
        masks = [columns[key] for key in ("parameter", "tunable", "output", "metric")]
        kind = columns["kind"]
        if (len(names) != len(kind) or any(len(m) != len(kind) or m.dtype != bool for m in masks)
                or kind.dtype != np.int8 or [len(a) for a in starts] != [int(np.count_nonzero(kind == k)) for k in
                                                                         range(len(TYPE_NAMES))]):
            raise RegionformError(f"{source}: a value layout whose columns disagree in length or type")
        layout = cls.__new__(cls)
        layout._set_columns(names, kind, *masks, [a.astype(d) for a, d in zip(starts, _DTYPES)])
        return layout

    def slot_of(self, name: str) -> int:
        return int(self.slot[self.reference[name]])

    def slots(self, names) -> np.ndarray:
        return np.array([self.slot[self.reference[n]] for n in names], dtype=np.intp)

    def real_outputs(self) -> list[int]:
        """The Real outputs' value references."""
        return np.flatnonzero(self.output & (self.kind == 0)).tolist()

    def check(self, vrs: np.ndarray, kind: int) -> None:
        """Every value reference known and of type ``kind``, else one line naming the first culprit."""
        size = len(self.names)
        if len(vrs) and (vrs.min() < 0 or vrs.max() >= size):
            raise RegionformError(f"unknown value reference {int(vrs.max() if vrs.max() >= size else vrs.min())}")
        wrong = self.kind[vrs] != kind
        if wrong.any():
            vr = int(vrs[wrong][0])
            raise RegionformError(f"{self.names[vr]} (vr {vr}) is a {TYPE_NAMES[self.kind[vr]]}, "
                                  f"not a {TYPE_NAMES[kind]}")


class ValueStore:
    """The values of one FMU instance: ``values[kind][slot]``."""

    def __init__(self, layout: VariableLayout, start_values: dict):
        self.layout = layout
        self.values = [starts.copy() for starts in layout.starts]
        for name, start in start_values.items():  # e.g. a build's start values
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
            raise RegionformError(f"{layout.names[vrs[layout.output[vrs]][0]]} is an output and cannot be set")
        if phase == "terminated":
            raise RegionformError(f"{layout.names[vrs[0]]}: no variable can be set after fmi2Terminate")
        retune = False
        if phase == "stepping" and layout.parameter[vrs].any():
            fixed = vrs[layout.parameter[vrs] & ~layout.tunable[vrs]]
            if len(fixed):
                name = layout.names[fixed[0]]
                raise RegionformError(f"{name} is a fixed parameter and cannot be set after initialisation")
            retune = True
        self.values[kind][layout.slot[vrs]] = values
        return retune

    def parameter_values(self, values=None) -> dict:
        """Every parameter by name, from this store's values or from ``values`` (a saved state's)."""
        values = self.values if values is None else values
        layout = self.layout
        chosen = np.flatnonzero(layout.parameter)
        kinds, slots = layout.kind[chosen].tolist(), layout.slot[chosen].tolist()
        as_lists = [a.tolist() for a in values]  # Python numbers, as .item() gives them
        names = layout.names
        return {names[vr]: as_lists[k][s] for vr, k, s in zip(chosen.tolist(), kinds, slots)}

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
