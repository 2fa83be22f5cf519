"""Typed value checks for scenario documents: every failure is a ScenarioError naming the key."""

from __future__ import annotations

import math
import numbers
from typing import Mapping

import numpy as np

from ..errors import ParameterError, ScenarioError, closest_match, did_you_mean

_REQUIRED = object()
DEMAND_WARNING = 50.0    # m/s; measured: starts this far from the region blow up




def _describe(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, (list, tuple, np.ndarray)):
        return f"a list of {len(value)}"
    return repr(value) if isinstance(value, (str, float)) else (
        str(value) if isinstance(value, numbers.Real) else f"a {type(value).__name__}")


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_list(value) -> bool:
    return isinstance(value, (list, tuple)) or (isinstance(value, np.ndarray) and value.ndim >= 1)


def _numeric(value, shape, kinds="iuf") -> np.ndarray | None:
    """``value`` as a float array of ``shape`` when it is all finite numbers (no bools), else None."""
    try:
        array = np.asarray(value)
    except (ValueError, OverflowError):  # ragged lists
        return None
    if array.dtype.kind not in kinds or array.shape != shape:
        return None
    array = array.astype(float)
    return array if np.all(np.isfinite(array)) else None


class _Checker:
    """Value checks raising ScenarioError ``source: key: message``."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, message: str):
        raise ScenarioError(message, source=self.source, key=key)

    def table(self, value, key: str, known, required: bool = False) -> dict:
        if value is None and not required:
            return {}
        if value is None:
            self.fail(key, "missing section" if "[" not in key else "missing table")
        if not isinstance(value, Mapping):
            self.fail(key, f"expected a table, got {_describe(value)}")
        unknown = [name for name in value if known is not None and name not in known]
        if unknown:
            self.fail(f"{key}.{unknown[0]}", f"unknown key{did_you_mean(unknown[0], known)}")
        return dict(value)

    def finite(self, value, key: str, kind: str = "number") -> float:
        if not _is_number(value):
            self.fail(key, f"expected a {kind}, got {_describe(value)}")
        try:
            number = float(value)
        except OverflowError:  # an int beyond float range
            number = math.inf
        if not math.isfinite(number):
            self.fail(key, f"expected a finite {kind}, got {value}")
        return number

    def number(self, table, name, prefix, default=_REQUIRED, *, positive=False, nonnegative=False,
               high=math.inf) -> float:
        key, value = f"{prefix}.{name}", table.get(name, default)
        if value is _REQUIRED:
            self.fail(key, "missing required key")
        kind = "positive number" if positive else "non-negative number" if nonnegative else "number"
        number = self.finite(value, key, kind)
        if (positive and number <= 0) or (nonnegative and number < 0):
            self.fail(key, f"expected a {kind}, got {_describe(value)}")
        if number > high:
            self.fail(key, f"must not exceed {high:g}, got {number:g}")
        return number

    def integer(self, value, key: str, low: int, high: int | None = None) -> int:
        whole = isinstance(value, numbers.Integral) or (isinstance(value, float) and value.is_integer())
        if not _is_number(value) or not whole:
            self.fail(key, f"expected a whole number, got {_describe(value)}")
        if int(value) < low or (high is not None and int(value) > high):
            self.fail(key, f"expected a whole number in {low}..{high}, got {int(value)}" if high is not None
                      else f"expected a whole number >= {low}, got {int(value)}")
        return int(value)

    def per_item(self, value, key: str, length: int, what: str, *, strict=True) -> np.ndarray:
        """A number or a list of ``length`` numbers (one per ``what``), > 0 (or >= 0), as (length,)."""
        kind = "positive number" if strict else "non-negative number"
        if not _is_list(value):
            value, keys = [value], (lambda i: key)
        elif len(value) != length:
            self.fail(key, f"expected a {kind} or a list of {length} (one per {what}), got {_describe(value)}")
        else:
            keys = lambda i: f"{key}[{i + 1}]"  # noqa: E731
        out = _numeric(value, (len(value),))
        if out is None:  # something is not a finite number: find and name it
            out = np.array([self.finite(v, keys(i), kind) for i, v in enumerate(value)])
        bad = np.flatnonzero(out <= 0 if strict else out < 0)
        if bad.size:
            self.fail(keys(bad[0]), f"expected a {kind}, got {_describe(value[bad[0]])}")
        return np.broadcast_to(out, (length,)).copy()

    def points(self, value, key: str, n: int | None, dim: int) -> np.ndarray:
        """``n`` positions ``[[x, y], ...]`` as an (n, dim) array."""
        if not _is_list(value) or (n is not None and len(value) != n):
            self.fail(key, f"expected a list of {n} positions [[x, y], ...], got {_describe(value)}")
        out = _numeric(value, (len(value), dim))
        if out is not None:
            return out
        for i, p in enumerate(value):  # only to name the bad entry
            if not _is_list(p) or len(p) != dim:
                self.fail(f"{key}[{i + 1}]", f"expected a position of {dim} numbers, got {_describe(p)}")
            for c in p:
                self.finite(c, f"{key}[{i + 1}]")
        self.fail(key, "expected finite numbers")  # not reached: one entry above was bad

    def robots(self, value, key: str, count: int) -> tuple[int, ...]:
        """Distinct 1-based robot numbers, returned 0-based."""
        if not _is_list(value):
            self.fail(key, f"expected a list of robot numbers (1..{count}), got {_describe(value)}")
        chosen = _numeric(value, (len(value),), kinds="iu") if len(value) else np.empty(0)
        if chosen is None or not np.all((chosen >= 1) & (chosen <= count)):  # name the bad entry (or take 3.0)
            chosen = np.array([self.integer(v, f"{key}[{i + 1}]", 1, count) for i, v in enumerate(value)])
        chosen = chosen.astype(int)
        unique, first = np.unique(chosen, return_index=True)
        if len(unique) < len(chosen):
            self.fail(key, f"robot {chosen[np.setdiff1d(np.arange(len(chosen)), first)[0]]} is listed twice")
        return tuple((chosen - 1).tolist())

    def choice(self, value, key: str, options) -> str:
        if value is None:
            self.fail(key, f"missing required key (one of {', '.join(options)})")
        if not isinstance(value, str) or value not in options:
            hint = did_you_mean(value, options) if isinstance(value, str) else ""
            self.fail(key, f"unknown {key.rsplit('.', 1)[-1]} {_describe(value)}{hint} "
                           f"(known: {', '.join(options)})")
        return value

    def plain(self, value, key: str):
        """A JSON-ready copy of a free-form value (region, path, vessel keys); no NaN, inf or dates."""
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        if isinstance(value, (str, numbers.Integral)):
            return value if isinstance(value, str) else int(value)
        if _is_number(value):
            return self.finite(value, key)
        if _is_list(value):
            return [self.plain(v, f"{key}[{i + 1}]") for i, v in enumerate(value)]
        if isinstance(value, Mapping):
            return {str(k): self.plain(v, f"{key}.{k}") for k, v in value.items()}
        self.fail(key, f"expected a number, string, list or table, got {_describe(value)}")

    def build(self, call, prefix: str, *args, **params):
        """Call a region/path/model factory, keying its ParameterError under ``prefix``."""
        try:
            return call(*args, **params)
        except ParameterError as exc:
            self.fail(f"{prefix}.{exc.key}" if exc.key else prefix, exc.message)
        except ArithmeticError as exc:  # e.g. r2 = 1e300 squared: out of range, not a bug of the caller
            self.fail(prefix, f"parameters out of range ({exc})")

    def position(self, path, t: float, dim: int) -> np.ndarray:
        """x_o(t), refusing paths whose parameters make it non-finite there."""
        try:
            with np.errstate(all="ignore"):
                x_o = np.ravel(np.asarray(path(t)[0], dtype=float))[:dim]
        except (ArithmeticError, ValueError) as exc:
            self.fail("path", f"cannot be evaluated at t = {t:g} ({exc})")
        if not np.all(np.isfinite(x_o)):
            self.fail("path", f"its position at t = {t:g} is not finite: {x_o.tolist()}")
        return x_o


def _section_name(name: str, array: bool) -> str:
    return f"[[{name}]]" if array else f"[{name}]"


def check_top_level(document: Mapping, keys, sections, array_sections, source: str) -> None:
    """Unknown top-level names: a table is a misspelled section, named in the file's own brackets
    ("unknown section [simualtion]; did you mean [simulation]?"), anything else a key."""
    for name, value in document.items():
        if name in keys:
            continue
        array = isinstance(value, list) and bool(value) and all(isinstance(v, Mapping) for v in value)
        if isinstance(value, Mapping) or array:
            close = closest_match(name, sections)
            hint = f"; did you mean {_section_name(close, close in array_sections)}?" if close else ""
            listed = ", ".join(_section_name(k, k in array_sections) for k in sections)
            raise ScenarioError(f"unknown section {_section_name(name, array)}{hint} (sections: {listed})",
                                source=source)
        raise ScenarioError(f"unknown key{did_you_mean(name, keys)}", source=source, key=name)


# ----------------------------------------------------------------------------- shared by scenarios and [[groups]]

def factory_section(chk, doc, section, name_key, options, default, factory):
    """region / path: a name plus free keys handed to the factory; raw = what it reports back."""
    table = chk.table(doc.get(section), section, None, required=default is None)
    name = chk.choice(table.get(name_key, default), f"{section}.{name_key}", options)
    params = {k: chk.plain(v, f"{section}.{k}") for k, v in table.items() if k != name_key}
    built = chk.build(factory, section, name, **params)
    reported = getattr(built, "params", None)
    return built, {name_key: name, **(reported if isinstance(reported, dict) else params)}


def demand_warnings(region, kl, alpha, x, x_o, robots, when: str, frame=None) -> list[str]:
    """A warning when alpha |dxi| (eq. 8: dxi = sum_l k_l max(0, f_l) grad f_l) exceeds 50 m/s."""
    rotation, scale = (None, 1.0) if frame is None else (frame.rotation, frame.scale)
    with np.errstate(all="ignore"):  # absurdly far starts overflow to inf: still a warning
        f, grad, _ = region.evaluate(x, np.asarray(x_o, float), rotation, scale)
        demand = alpha * np.linalg.norm(np.einsum("nm,nmd->nd", kl * np.maximum(0.0, f), grad), axis=1)
    demand = np.where(np.isnan(demand), np.inf, demand)
    fast = np.flatnonzero(demand > DEMAND_WARNING)
    if not fast.size:
        return []
    worst = fast[np.argmax(demand[fast])]
    return [f"{when}: robot {robots[worst] + 1} (worst of {fast.size}) starts with a region demand alpha |dxi| = "
            f"{demand[worst]:.4g} m/s > {DEMAND_WARNING:g} m/s; runs started this far from the region diverge "
            f": start the robots nearer to it"]
