"""Dynamic regions: the region rotates by theta(t) and scales by s(t) > 0 about x_o(t).

Beyond the paper (after Hou, Cheah and Slotine, ICRA 2009). Every objective of
eq. (3) is evaluated in the region's own frame,

    f_l(x, t) = f0_l(d'),   d' = R(theta)^T (x - x_o(t)) / s(t) - c_l,

so the region is carried by the velocity field w(x, t) = v_o + omega x (x - x_o) +
(s'/s)(x - x_o), along which every f_l is constant. The controller uses w in place of v_o
in x_r' (eq. 14); the derivation, including what happens to V (eq. 22), is written out in
``docs/dynamic_regions.md``.

``make_motion(rotation=None, scale=None)`` builds a :class:`RegionMotion` from tables:

rotation (degrees, degrees per second)
    ``{kind = "rate", rate = deg/s, start = deg}``            theta = start + rate t
    ``{kind = "sinusoid", amplitude, period, phase, mean}``   theta = mean + A sin(2 pi t / P + phase)
    ``{kind = "waypoints", times = [...], values = [...]}``   clamped C2 spline (as paths.py's waypoints)
scale (dimensionless, > 0 at every time)
    ``{kind = "exponential", rate = 1/s}``                     s = exp(rate t) (a linear rate could reach 0)
    ``{kind = "sinusoid", amplitude, period, phase, mean}``   s = mean + A sin(2 pi t / P + phase), mean > |A|
    ``{kind = "waypoints", times = [...], values = [...]}``   values > 0; the spline must stay > 0

Both are closed form with their first two time derivatives: the controller never
differentiates numerically. The waypoint spline is paths.py's own (a one-coordinate
waypoint path), held at both ends with zero rate.

:class:`ExtrapolatedMotion` is the frame a host sets at each communication point (the FMU's
``reference.angle`` ... ``reference.scale_accel`` inputs, ``Engine.set_external_motion``).
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

import numpy as np

from ..errors import ParameterError, did_you_mean, finite_number
from .path_registry import make_path

# The frame-motion registry: kind -> the FMU's region.rotation.kind / region.scale.kind Integer
# (0 there = no such motion); None: no scalar form (waypoint tables of times and values).
ROTATION_FMI_CODES = {"rate": 1, "sinusoid": 2, "waypoints": None}
SCALE_FMI_CODES = {"exponential": 1, "sinusoid": 2, "waypoints": None}
ROTATION_KINDS = tuple(ROTATION_FMI_CODES)
SCALE_KINDS = tuple(SCALE_FMI_CODES)
LAW_KEYS = {  # kind -> (required, optional)
    "rate": (("rate",), ("start",)),
    "exponential": (("rate",), ()),
    "sinusoid": (("amplitude", "period"), ("phase", "mean")),
    "waypoints": (("times", "values"), ()),
}
_SKEW = np.array([[0.0, -1.0], [1.0, 0.0]])  # omega x y = omega J y in the plane
_SPLINE_CHECK = 64  # samples per spline interval when checking that a scale spline stays > 0


class MotionFrame(NamedTuple):
    """The region frame at one time: what the controller needs from a :class:`RegionMotion`."""

    rotation: np.ndarray   # R(theta), (2, 2)
    scale: float           # s
    spin: np.ndarray       # Omega = omega J, the skew matrix of omega, (2, 2)
    spin_rate: np.ndarray  # Omega' = omega' J
    growth: float          # s'/s
    growth_rate: float     # (s'/s)' = s''/s - (s'/s)^2

    @property
    def frame_rate(self) -> np.ndarray:
        """Omega - (s'/s) I: d/dt grad f = hess f (x' - w) + (Omega - (s'/s) I) grad f."""
        return self.spin - self.growth * np.eye(2)

    def velocity(self, rel, v_o) -> np.ndarray:
        """w = v_o + Omega (x - x_o) + (s'/s)(x - x_o), rel = x - x_o of shape (N, 2)."""
        return v_o + (rel @ self.spin.T + self.growth * rel)

    def acceleration(self, rel, rel_vel, a_o) -> np.ndarray:
        """dw/dt along a trajectory: a_o + Omega'(x - x_o) + Omega (x' - v_o)
        + (s'/s)'(x - x_o) + (s'/s)(x' - v_o); rel_vel = x' - v_o."""
        return a_o + (rel @ self.spin_rate.T + rel_vel @ self.spin.T + self.growth_rate * rel + self.growth * rel_vel)


class RegionMotion:
    """theta(t) and s(t) of a region, each with two time derivatives; immutable."""

    __slots__ = ("_rotation", "_scale", "_params")

    def __init__(self, rotation, scale, params: dict):
        object.__setattr__(self, "_rotation", rotation)
        object.__setattr__(self, "_scale", scale)
        object.__setattr__(self, "_params", params)

    def __setattr__(self, name, value):
        raise AttributeError(f"a RegionMotion is immutable (tried to set {name!r})")

    def __reduce__(self):
        return (_rebuild, (self.params,))

    def __repr__(self):
        return f"make_motion(**{self._params!r})"

    def __eq__(self, other):
        return isinstance(other, RegionMotion) and self._params == other._params

    def __hash__(self):
        return hash(repr(self._params))

    @property
    def params(self) -> dict:
        """{"rotation": table or None, "scale": table or None}, defaults filled in; a copy."""
        return {k: None if v is None else {kk: list(vv) if isinstance(vv, list) else vv for kk, vv in v.items()}
                for k, v in self._params.items()}

    def angle(self, t: float) -> tuple[float, float, float]:
        """(theta, omega, omega') in rad, rad/s, rad/s^2."""
        return (0.0, 0.0, 0.0) if self._rotation is None else self._rotation(float(t))

    def scale(self, t: float) -> tuple[float, float, float]:
        """(s, s', s'')."""
        return (1.0, 0.0, 0.0) if self._scale is None else self._scale(float(t))

    @property
    def law_codes(self):
        """((rotation code, coefficients), (scale code, coefficients)) of the closed-form laws
        (:data:`LAW_CODES`), what frame_kernels evaluates at many times in one call; None when a
        law has no closed form there (a waypoint spline)."""
        codes = [(LAW_CODES["none"], ()) if law is None else getattr(law, "code", None)
                 for law in (self._rotation, self._scale)]
        return None if None in codes else tuple(codes)

    def frame(self, t: float) -> MotionFrame:
        theta, omega, omega_dot = self.angle(t)
        s, s_dot, s_ddot = self.scale(t)
        c, sn = math.cos(theta), math.sin(theta)
        growth = s_dot / s
        return MotionFrame(np.array([[c, -sn], [sn, c]]), s, omega * _SKEW, omega_dot * _SKEW,
                           growth, s_ddot / s - growth * growth)


def _rebuild(params):
    return make_motion(**params)


# ----------------------------------------------------------------------------- frames given to Region

def is_plain_frame(rotation, scale) -> bool:
    """True for the static frame (no rotation or R = I, s = 1): the paper's own evaluation."""
    if not (isinstance(scale, numbers.Real) and scale == 1.0):
        return False
    return rotation is None or np.array_equal(rotation, np.eye(len(rotation)))


def _det(r: np.ndarray) -> float:
    """det R, written out in the plane (np.linalg.det's call overhead dominates a 2 x 2 matrix)."""
    if r.shape == (2, 2):
        return float(r[0, 0] * r[1, 1] - r[0, 1] * r[1, 0])
    return float(np.linalg.det(r))


def checked_frame(rotation, scale, dim: int):
    """Validated (R, s): R a (dim, dim) rotation matrix (or None: I), s > 0 and finite."""
    scale = finite_number("scale", scale, positive=True)
    if rotation is None:
        return np.eye(dim), scale
    try:
        r = np.asarray(rotation, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("rotation", f"must be a {dim} x {dim} rotation matrix, got {rotation!r}") from None
    # called in every right-hand side evaluation: a cheap test (finite, orthonormal, det > 0)
    if r.shape != (dim, dim) or not float(np.max(np.abs(r.T @ r - np.eye(dim)))) <= 1e-9 or _det(r) <= 0.0:
        raise ParameterError("rotation", f"must be a {dim} x {dim} rotation matrix (R^T R = I, det R = 1), got {rotation!r}")
    return r, scale


# ----------------------------------------------------------------------------- laws of motion
# Each closed-form law carries ``code`` = (LAW_CODES[kind], coefficients): measure_kernels.frame_table
# evaluates the same formulas, in the same order, at every stage time of a step in one call.
LAW_CODES = {"none": 0, "rate": 1, "exponential": 2, "sinusoid": 3, "polynomial": 4}


def _coded(law, kind: str, *coefficients):
    law.code = (LAW_CODES[kind], tuple(float(c) for c in coefficients))
    return law


def _rate(start_rad, rate_rad):
    return _coded(lambda t: (start_rad + rate_rad * t, rate_rad, 0.0), "rate", start_rad, rate_rad)


def _exponential(rate):
    def law(t):
        s = math.exp(rate * t)
        return s, rate * s, rate * rate * s
    return _coded(law, "exponential", rate)


def _sinusoid(mean, amplitude, period, phase_rad):
    w = 2.0 * math.pi / period

    def law(t):
        arg = w * t + phase_rad
        sn = math.sin(arg)
        return mean + amplitude * sn, amplitude * w * math.cos(arg), -amplitude * w * w * sn
    return _coded(law, "sinusoid", mean, amplitude, w, phase_rad)


def _spline(path):
    def law(t):
        p, v, a = path(t)
        return float(p[0]), float(v[0]), float(a[0])
    return law


# ----------------------------------------------------------------------------- validation

def _reals(key, value):
    if isinstance(value, (str, bytes, dict)) or not isinstance(value, (list, tuple, np.ndarray)):
        raise ParameterError(key, f"must be a list of numbers, got {value!r}")
    return [finite_number(key, v) for v in value]


def _table(which, table, kinds):
    if not isinstance(table, dict):
        raise ParameterError(which, f"must be a table with a 'kind', got {table!r}")
    kind = table.get("kind")
    if kind not in kinds:
        hint = did_you_mean(kind, kinds)
        raise ParameterError(f"{which}.kind", f"unknown kind {kind!r} (choose one of {', '.join(kinds)}){hint}")
    required, optional = LAW_KEYS[kind]
    allowed = ("kind",) + required + optional
    for key in table:
        if key not in allowed:
            hint = did_you_mean(key, allowed)
            raise ParameterError(f"{which}.{key}", f"unknown key for a {kind!r} {which} (allowed: {', '.join(allowed)}){hint}")
    for key in required:
        if key not in table:
            raise ParameterError(f"{which}.{key}", f"a {kind!r} {which} needs {key!r}")
    return kind


def _waypoint_law(which, table, positive, factor=1.0):
    """The spline law (values times ``factor``, e.g. degrees to radians) and the clean table."""
    times, values = _reals(f"{which}.times", table["times"]), _reals(f"{which}.values", table["values"])
    if len(values) != len(times):
        raise ParameterError(f"{which}.values", f"needs one value per time ({len(times)}), got {len(values)}")
    if positive and min(values, default=1.0) <= 0.0:
        raise ParameterError(f"{which}.values", f"must all be > 0, got {values}")
    try:  # the same clamped spline as a waypoint path, on one coordinate
        path = make_path("waypoints", points=[[factor * v, 0.0] for v in values], times=times)
    except ParameterError as exc:
        key = "values" if exc.key == "points" else exc.key
        raise ParameterError(f"{which}.{key}", exc.message) from None
    if positive:  # a clamped cubic can dip between positive knots
        knots = np.asarray(times)
        fine = np.concatenate([np.linspace(a, b, _SPLINE_CHECK, endpoint=False) for a, b in zip(knots[:-1], knots[1:])])
        lowest = float(np.min(path.sample(fine)[0][:, 0]))
        if lowest <= 0.0:
            raise ParameterError(f"{which}.values", f"the spline through these values reaches {lowest:.3g} <= 0")
    return _spline(path), {"kind": "waypoints", "times": times, "values": values}


def _rotation_law(table):
    kind = _table("rotation", table, ROTATION_KINDS)
    if kind == "rate":
        rate, start = finite_number("rotation.rate", table["rate"]), finite_number("rotation.start", table.get("start", 0.0))
        return _rate(math.radians(start), math.radians(rate)), {"kind": kind, "rate": rate, "start": start}
    if kind == "sinusoid":
        return _sinusoid_law("rotation", table, positive=False, to_radians=True)
    return _waypoint_law("rotation", table, positive=False, factor=math.pi / 180.0)


def _sinusoid_law(which, table, *, positive, to_radians):
    amplitude = finite_number(f"{which}.amplitude", table["amplitude"])
    period = finite_number(f"{which}.period", table["period"], positive=True)
    phase = finite_number(f"{which}.phase", table.get("phase", 0.0))
    mean = finite_number(f"{which}.mean", table.get("mean", 1.0 if positive else 0.0))
    if positive and mean <= abs(amplitude):
        raise ParameterError(f"{which}.mean", f"must exceed |amplitude| = {abs(amplitude):g} so that s > 0, got {mean:g}")
    k = math.pi / 180.0 if to_radians else 1.0
    params = {"kind": "sinusoid", "amplitude": amplitude, "period": period, "phase": phase, "mean": mean}
    return _sinusoid(k * mean, k * amplitude, period, math.radians(phase)), params


def _scale_law(table):
    kind = _table("scale", table, SCALE_KINDS)
    if kind == "exponential":
        rate = finite_number("scale.rate", table["rate"])
        return _exponential(rate), {"kind": kind, "rate": rate}
    if kind == "sinusoid":
        return _sinusoid_law("scale", table, positive=True, to_radians=False)
    return _waypoint_law("scale", table, positive=True)


def make_motion(rotation=None, scale=None) -> RegionMotion:
    """The motion of a region from its ``rotation`` and ``scale`` tables (None: no such motion).

    Raises :class:`ParameterError` naming the key (``rotation.period``, ``scale.kind``, ...).
    """
    rotation_law, rotation_params = (None, None) if rotation is None else _rotation_law(rotation)
    scale_law, scale_params = (None, None) if scale is None else _scale_law(scale)
    return RegionMotion(rotation_law, scale_law, {"rotation": rotation_params, "scale": scale_params})


# ----------------------------------------------------------------------------- motion set by a host

EXTERNAL_MOTION_INPUTS = ("angle", "omega", "omega_dot", "scale", "scale_rate", "scale_accel")


class ExtrapolatedMotion(RegionMotion):
    """theta(t) and s(t) that a host sets at a communication point t_c (Engine.set_external_motion):

        theta = angle + omega dt + omega_dot dt^2 / 2,   s = scale + scale_rate dt + scale_accel dt^2 / 2,

    dt = t - t_c, with their consistent derivatives, so the moving objectives (eq. 3, moved) and
    x_r', x_r'' (eqs. 14-15 with w) see a frame that is C2 over the step. Exact for a constant
    rate of turn (omega_dot = 0) and for any quadratic s.
    """

    __slots__ = ()

    def __init__(self, time, angle, omega, omega_dot, scale, scale_rate, scale_accel):
        def rotation(t):
            dt = t - time
            return angle + omega * dt + 0.5 * omega_dot * dt * dt, omega + omega_dot * dt, omega_dot

        def scaling(t):
            dt = t - time
            return scale + scale_rate * dt + 0.5 * scale_accel * dt * dt, scale_rate + scale_accel * dt, scale_accel

        _coded(rotation, "polynomial", time, angle, omega, omega_dot)
        _coded(scaling, "polynomial", time, scale, scale_rate, scale_accel)

        inputs = dict(zip(("time",) + EXTERNAL_MOTION_INPUTS, (time, angle, omega, omega_dot, scale, scale_rate, scale_accel)))
        super().__init__(rotation, scaling, {"external": inputs})

    def __reduce__(self):
        return (ExtrapolatedMotion, tuple(self._params["external"].values()))

    def __repr__(self):
        return f"ExtrapolatedMotion(**{self._params['external']!r})"

    @property
    def inputs(self) -> tuple[float, ...]:
        """(t_c, angle, omega, omega_dot, scale, scale_rate, scale_accel)."""
        return tuple(self._params["external"].values())

    def lowest_scale(self, t0: float, t1: float) -> tuple[float, float]:
        """(min s, where) over [t0, t1]: at an end, or at the vertex of the parabola when it opens upwards."""
        tc, _, _, _, s0, rate, accel = self.inputs
        candidates = [t0, t1]
        if accel > 0.0:  # s' = 0 at dt = -rate / accel, a minimum
            vertex = tc - rate / accel
            if t0 < vertex < t1:
                candidates.append(vertex)
        values = [self.scale(t)[0] for t in candidates]
        k = int(np.argmin(values))
        return values[k], candidates[k]


def differenced_hold(samples) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration at the newest of ``samples`` ((t, x) pairs, oldest first,
    strictly increasing t) from the polynomial through them: the quadratic through three,

        x(t) = x_2 + d_2 (t - t_2) + dd (t - t_2)(t - t_1),
        d_k = (x_k - x_{k-1}) / (t_k - t_{k-1}),  dd = (d_2 - d_1) / (t_2 - t_0),

    so x' = d_2 + dd (t_2 - t_1), x'' = 2 dd (exact for motion of constant acceleration); the
    line through two (x'' = 0); nothing from one (both 0). What the FMU's external reference
    uses with reference.derivatives = 1, when a host connects only the position inputs.
    """
    times = [float(t) for t, _ in samples]
    points = [np.asarray(x, dtype=float) for _, x in samples]
    zero = np.zeros_like(points[-1])
    if len(points) == 1:
        return zero, zero
    d2 = (points[-1] - points[-2]) / (times[-1] - times[-2])
    if len(points) == 2:
        return d2, zero
    d1 = (points[-2] - points[-3]) / (times[-2] - times[-3])
    dd = (d2 - d1) / (times[-1] - times[-3])
    return d2 + dd * (times[-1] - times[-2]), 2.0 * dd
