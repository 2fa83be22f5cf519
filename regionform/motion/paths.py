"""Reference paths x_o(t) that carry the desired region (paper sec. III, eqs. 3-7, 14-15).

The region objectives f_l(x - x_o(t)) move with x_o(t); the controller also needs
x_o' (eq. 14) and x_o'' (eq. 15). Every path returns all three in closed form, so the
controller never differentiates numerically.

Kinds (``path_registry.make_path(kind, **params)`` builds every kind; the 3-D ones live in
regionform.motion.paths3d):

``paper``
    x_o = start + (t/2, 2 sin(t/2)), the path of the paper's sec. IV. Key: ``start``
    (default [0, 0]).
``static``
    x_o = position (default [0, 0]); the region stands still.
``line``
    x_o = start + velocity t. Keys: ``start``, ``velocity`` (both required).
``circle``
    x_o = center + radius (cos phi, sin phi), phi = phase + sign 2 pi t / period.
    Keys: ``center``, ``radius`` (> 0), ``period`` (> 0, seconds per turn), optional
    ``phase`` (degrees, default 0: the path starts at center + (radius, 0)) and
    ``clockwise`` (bool, default False: counter-clockwise, sign = +1).
``waypoints``
    A clamped cubic spline through ``points`` (>= 2 points [[x, y], ...]) at ``times``
    (strictly increasing, one per point) or, instead, at times from the chord lengths
    divided by ``speed`` (> 0), starting at t = 0.
``helix`` (3-D, :data:`PATHS_3D`)
    x_o = center + (radius cos phi, radius sin phi, climb t), phi as for ``circle``. Keys:
    ``center`` ([x, y, z]), ``radius``, ``period`` (required), ``climb`` (m/s, default 0),
    ``phase``, ``clockwise``. ``make_path(kind, dim=3, ...)`` builds it and the 3-D
    ``static`` and ``line`` (3-vectors); the default dim = 2 is the planar behaviour, unchanged.

Why the waypoint spline is clamped and held (the design choice): the controller feeds
x_o'' into xr'' (eq. 15) and from there into the control law (eq. 19), so a path whose
velocity or acceleration jumps kicks every robot at once. A C2 cubic spline
(``scipy.interpolate.CubicSpline``) has continuous position, velocity and acceleration
across every interior knot. "Clamped" boundary conditions put zero velocity at both
ends, so the region starts from rest and comes to rest; before the first time the first
point is held and after the final time the last point is held, with zero velocity and
acceleration there. Velocity is therefore continuous everywhere; the acceleration is
continuous for all t strictly between the first and the last time and steps to zero
at the two end times (a cubic cannot also be clamped in acceleration).

A path is immutable; evaluating it is cheap because the controller calls it 4 times
per RK4 step: the scalar call works on Python floats (``math.sin``) and allocates one
(3, dim) array whose rows it returns.
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from ..errors import ParameterError, did_you_mean, finite_number

PATH_KEYS = {  # kind -> (allowed keys, required keys)
    "paper": (("start",), ()),
    "static": (("position",), ()),
    "line": (("start", "velocity"), ("start", "velocity")),
    "circle": (("center", "radius", "period", "phase", "clockwise"), ("center", "radius", "period")),
    "waypoints": (("points", "times", "speed"), ("points",)),
}
PATHS: tuple[str, ...] = tuple(PATH_KEYS)
# Path.law_code's kinds, the numbers regionform.engine.measure_kernels.stage_table evaluates them by
# ("extrapolated": a host's reference, regionform.motion.frames.RegionFrames.reference_code)
PATH_CODES = {"line": 1, "paper": 2, "circle": 3, "extrapolated": 4}

_DIM = 2
MAX_COORDINATE = 1e9  # m; beyond any arena: a spline through points this far out overflows


# ----------------------------------------------------------------------------- validation

def _clockwise(params) -> bool:
    """The ``clockwise`` flag of a circling path (default false): true or false, nothing else."""
    clockwise = params.get("clockwise", False)
    if not isinstance(clockwise, (bool, np.bool_)):
        raise ParameterError("clockwise", f"must be true or false, got {clockwise!r}")
    return bool(clockwise)


def _real_array(key: str, value, shape_text: str) -> np.ndarray:
    if isinstance(value, (str, bytes, dict)) or value is None:
        raise ParameterError(key, f"must be {shape_text}, got {value!r}")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):  # ragged nested lists
        raise ParameterError(key, f"must be {shape_text}, got {value!r}") from None
    if array.dtype.kind not in "iuf":
        raise ParameterError(key, f"must be {shape_text} of real numbers, got {value!r}")
    array = array.astype(float)
    if not np.all(np.isfinite(array)):
        raise ParameterError(key, f"must be finite, got {value!r}")
    return array


def _vector(key: str, value) -> tuple[float, float]:
    array = _real_array(key, value, f"a list of {_DIM} numbers [x, y]")
    if array.shape != (_DIM,):
        raise ParameterError(key, f"must be a list of {_DIM} numbers [x, y], got {value!r}")
    return float(array[0]), float(array[1])


def _check_keys(kind: str, params: dict, allowed: tuple[str, ...], required: tuple[str, ...]) -> None:
    for key in params:
        if key not in allowed:
            raise ParameterError(
                key,
                f"unknown key for a {kind!r} path (allowed: {', '.join(allowed)})"
                + did_you_mean(key, allowed),
            )
    for key in required:
        if key not in params:
            raise ParameterError(key, f"a {kind!r} path needs {key!r}")


# ----------------------------------------------------------------------------- paths


def _rebuild_path(kind: str, params: dict) -> "Path":
    return PLANAR_PATH_BUILDERS[kind](params)


class Path:
    """A reference path x_o(t) in the plane: position, velocity and acceleration.

    Build one with :func:`make_path`. ``kind`` is one of :data:`PATHS`, ``params`` a
    fresh dict of the normalised parameters (defaults filled in, plain Python values),
    ``dim`` the number of coordinates (2).
    """

    __slots__ = ("_kind", "_params")
    dim: int = _DIM

    def __init__(self, kind: str, params: dict):
        object.__setattr__(self, "_kind", kind)
        object.__setattr__(self, "_params", params)

    def __setattr__(self, name, value):
        raise AttributeError(f"a Path is immutable; build a new one with make_path (tried to set {name!r})")

    def __delattr__(self, name):
        raise AttributeError("a Path is immutable")

    def __reduce__(self):
        # rebuilt from its parameters: the spline and cached floats are derived data
        return (_rebuild_path, (self._kind, self.params))

    @property
    def kind(self) -> str:
        return self._kind

    @property
    def params(self) -> dict:
        # a deep copy (values are floats, bools and nested lists) keeps the path immutable
        return {key: _copy_value(value) for key, value in self._params.items()}

    def __repr__(self) -> str:
        args = ", ".join(f"{key}={value!r}" for key, value in self._params.items())
        return f"make_path({self._kind!r}{', ' if args else ''}{args})"

    def __eq__(self, other) -> bool:
        if not isinstance(other, Path):
            return NotImplemented
        return self._kind == other._kind and self._params == other._params

    def __hash__(self) -> int:
        return hash((self._kind, repr(self._params)))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x_o(t), x_o'(t), x_o''(t), each of shape (dim,)."""
        raise NotImplementedError

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised over times: for ``t`` of shape (T,) each result has shape (T, dim).

        Any array shape works: the results get ``t.shape + (dim,)``.
        """
        times = np.asarray(t, dtype=float)
        position, velocity, acceleration = self._sample(times.ravel())
        shape = times.shape + (self.dim,)
        return position.reshape(shape), velocity.reshape(shape), acceleration.reshape(shape)

    def _sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    @property
    def law_code(self) -> tuple[int, tuple[float, ...]] | None:
        """(PATH_CODES kind, coefficients) of a closed form the compiled paths evaluate with
        this path's own formulas, or None (a spline: sampled by :meth:`sample`)."""
        return None


def _copy_value(value):
    if isinstance(value, list):
        return [_copy_value(item) for item in value]
    return value


def _rows(px, py, vx, vy, ax, ay):
    # one allocation per call (a flat array from a tuple is the cheapest to build); the
    # three results are views of it
    out = np.array((px, py, vx, vy, ax, ay))
    return out[0:2], out[2:4], out[4:6]


class _PaperPath(Path):
    """x_o = start + (t/2, 2 sin(t/2)) (paper sec. IV)."""

    __slots__ = ("_x0", "_y0")

    def __init__(self, start):
        super().__init__("paper", {"start": list(start)})
        object.__setattr__(self, "_x0", start[0])
        object.__setattr__(self, "_y0", start[1])

    def __call__(self, t):
        half = 0.5 * float(t)
        sin_half = math.sin(half)
        return _rows(self._x0 + half, self._y0 + 2.0 * sin_half, 0.5, math.cos(half), 0.0, -0.5 * sin_half)

    def _sample(self, t):
        # one block filled column by column (np.column_stack's calls cost more than the arithmetic
        # at a communication step's 30 stage times); sin and cos of the whole contiguous column,
        # as before: a vectorised libm may round differently from a strided or scalar call
        half = 0.5 * t
        sin_half = np.sin(half)
        out = np.empty((3, t.shape[0], 2))
        out[0, :, 0] = self._x0 + half
        out[0, :, 1] = self._y0 + 2.0 * sin_half
        out[1, :, 0] = 0.5
        out[1, :, 1] = np.cos(half)
        out[2, :, 0] = 0.0
        out[2, :, 1] = -0.5 * sin_half
        return out[0], out[1], out[2]

    @property
    def law_code(self):
        return PATH_CODES["paper"], (self._x0, self._y0)


class _LinePath(Path):
    """x_o = start + velocity t; ``static`` is the line with zero velocity."""

    __slots__ = ("_x0", "_y0", "_vx", "_vy")

    def __init__(self, kind, params, start, velocity):
        super().__init__(kind, params)
        object.__setattr__(self, "_x0", start[0])
        object.__setattr__(self, "_y0", start[1])
        object.__setattr__(self, "_vx", velocity[0])
        object.__setattr__(self, "_vy", velocity[1])

    def __call__(self, t):
        t = float(t)
        return _rows(self._x0 + self._vx * t, self._y0 + self._vy * t, self._vx, self._vy, 0.0, 0.0)

    def _sample(self, t):
        # filled column by column: the same x0 + t vx as the scalar call, without broadcasting
        # machinery (called for every group at every communication step)
        position, velocity = np.empty((t.shape[0], 2)), np.empty((t.shape[0], 2))
        position[:, 0] = self._x0 + t * self._vx
        position[:, 1] = self._y0 + t * self._vy
        velocity[:, 0], velocity[:, 1] = self._vx, self._vy
        return position, velocity, np.zeros_like(position)

    @property
    def law_code(self):
        return PATH_CODES["line"], (self._x0, self._y0, self._vx, self._vy)


class _CirclePath(Path):
    """x_o = center + R (cos phi, sin phi), phi = phase + sign omega t, omega = 2 pi / period."""

    __slots__ = ("_cx", "_cy", "_radius", "_phase", "_rate")

    def __init__(self, center, radius, period, phase_degrees, clockwise):
        params = {"center": list(center), "radius": radius, "period": period,
                  "phase": phase_degrees, "clockwise": clockwise}
        super().__init__("circle", params)
        object.__setattr__(self, "_cx", center[0])
        object.__setattr__(self, "_cy", center[1])
        object.__setattr__(self, "_radius", radius)
        object.__setattr__(self, "_phase", math.radians(phase_degrees))
        object.__setattr__(self, "_rate", (-1.0 if clockwise else 1.0) * 2.0 * math.pi / period)

    def __call__(self, t):
        angle = self._phase + self._rate * float(t)
        rc = self._radius * math.cos(angle)
        rs = self._radius * math.sin(angle)
        w = self._rate
        return _rows(self._cx + rc, self._cy + rs, -w * rs, w * rc, -w * w * rc, -w * w * rs)

    def _sample(self, t):
        angle = self._phase + self._rate * t
        rc = self._radius * np.cos(angle)
        rs = self._radius * np.sin(angle)
        w = self._rate
        position = np.column_stack((self._cx + rc, self._cy + rs))
        velocity = np.column_stack((-w * rs, w * rc))
        acceleration = np.column_stack((-w * w * rc, -w * w * rs))
        return position, velocity, acceleration

    @property
    def law_code(self):
        return PATH_CODES["circle"], (self._cx, self._cy, self._radius, self._phase, self._rate)


class _WaypointPath(Path):
    """Clamped cubic spline through the points, held at both ends (see the module docstring)."""

    __slots__ = ("_spline", "_knots", "_coefficients", "_first", "_last")

    def __init__(self, params, points: np.ndarray, times: np.ndarray):
        super().__init__("waypoints", params)
        from scipy.interpolate import CubicSpline  # here, not at import: it costs ~0.5 s to load

        spline = CubicSpline(times, points, axis=0, bc_type="clamped")
        object.__setattr__(self, "_spline", spline)
        object.__setattr__(self, "_knots", [float(x) for x in times])
        # per interval (c3x, c2x, c1x, c0x, c3y, ...) as floats: the scalar call then
        # evaluates the cubic without touching numpy (PPoly.c[k] multiplies dt**(3-k))
        coefficients = [tuple(float(c) for c in spline.c[:, i, :].T.ravel()) for i in range(len(times) - 1)]
        object.__setattr__(self, "_coefficients", coefficients)
        object.__setattr__(self, "_first", (float(points[0, 0]), float(points[0, 1])))
        object.__setattr__(self, "_last", (float(points[-1, 0]), float(points[-1, 1])))

    @property
    def knot_times(self) -> tuple[float, ...]:
        """The time at which the path passes each point (from ``times`` or from ``speed``)."""
        return tuple(self._knots)

    def __call__(self, t):
        t = float(t)
        knots = self._knots
        if t <= knots[0]:
            return _rows(self._first[0], self._first[1], 0.0, 0.0, 0.0, 0.0)
        if t >= knots[-1]:
            return _rows(self._last[0], self._last[1], 0.0, 0.0, 0.0, 0.0)
        # the min() only matters for t = nan, which then comes out as nan instead of an IndexError
        i = min(bisect_right(knots, t) - 1, len(self._coefficients) - 1)
        dt = t - knots[i]
        a3, a2, a1, a0, b3, b2, b1, b0 = self._coefficients[i]
        return _rows(
            ((a3 * dt + a2) * dt + a1) * dt + a0,
            ((b3 * dt + b2) * dt + b1) * dt + b0,
            (3.0 * a3 * dt + 2.0 * a2) * dt + a1,
            (3.0 * b3 * dt + 2.0 * b2) * dt + b1,
            6.0 * a3 * dt + 2.0 * a2,
            6.0 * b3 * dt + 2.0 * b2,
        )

    def _sample(self, t):
        knots = self._knots
        inside = (t > knots[0]) & (t < knots[-1])
        clipped = np.clip(t, knots[0], knots[-1])
        position = self._spline(clipped)
        velocity = np.where(inside[:, None], self._spline(clipped, 1), 0.0)
        acceleration = np.where(inside[:, None], self._spline(clipped, 2), 0.0)
        # exact held end points, as the scalar call returns them
        position[t <= knots[0]] = self._first
        position[t >= knots[-1]] = self._last
        return position, velocity, acceleration


# ----------------------------------------------------------------------------- builders


def _build_paper(params):
    _check_keys("paper", params, *PATH_KEYS["paper"])
    return _PaperPath(_vector("start", params.get("start", (0.0, 0.0))))


def _build_static(params):
    _check_keys("static", params, *PATH_KEYS["static"])
    position = _vector("position", params.get("position", (0.0, 0.0)))
    return _LinePath("static", {"position": list(position)}, position, (0.0, 0.0))


def _build_line(params):
    _check_keys("line", params, *PATH_KEYS["line"])
    start = _vector("start", params["start"])
    velocity = _vector("velocity", params["velocity"])
    return _LinePath("line", {"start": list(start), "velocity": list(velocity)}, start, velocity)


def _build_circle(params):
    _check_keys("circle", params, *PATH_KEYS["circle"])
    center = _vector("center", params["center"])
    radius = finite_number("radius", params["radius"], positive=True)
    period = finite_number("period", params["period"], positive=True)
    phase = finite_number("phase", params.get("phase", 0.0))
    return _CirclePath(center, radius, period, phase, _clockwise(params))


def _build_waypoints(params):
    _check_keys("waypoints", params, *PATH_KEYS["waypoints"])
    points = _real_array("points", params["points"], "a list of [x, y] points")
    if points.ndim != 2 or points.shape[1] != _DIM:
        raise ParameterError("points", f"must be a list of [x, y] points, got shape {points.shape}")
    if not np.all(np.abs(points) <= MAX_COORDINATE):
        raise ParameterError("points", f"must lie within {MAX_COORDINATE:g} m of the origin, got {points.tolist()}")
    count = points.shape[0]
    if count < 2:
        raise ParameterError("points", f"needs at least 2 points, got {count}")
    has_times, has_speed = "times" in params, "speed" in params
    if has_times and has_speed:
        raise ParameterError("speed", "give either 'times' or 'speed', not both")
    if not (has_times or has_speed):
        raise ParameterError("times", "a 'waypoints' path needs 'times' (one per point) or 'speed'")
    normalised = {"points": points.tolist()}
    if has_times:
        times = _real_array("times", params["times"], "a list of times")
        if times.shape != (count,):
            raise ParameterError("times", f"needs one time per point ({count}), got shape {times.shape}")
        if np.any(np.diff(times) <= 0.0):
            raise ParameterError("times", f"must be strictly increasing, got {times.tolist()}")
        normalised["times"] = times.tolist()
    else:
        speed = finite_number("speed", params["speed"], positive=True)
        chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
        if np.any(chords == 0.0):
            first = int(np.flatnonzero(chords == 0.0)[0])
            raise ParameterError(
                "points", f"points {first + 1} and {first + 2} coincide, so 'speed' gives them the same time"
            )
        times = np.concatenate(((0.0,), np.cumsum(chords) / speed))
        if np.any(np.diff(times) <= 0.0):  # chords far below the speed's resolution
            raise ParameterError("speed", f"{speed!r} is too large for points this close together")
        normalised["speed"] = speed
    return _WaypointPath(normalised, points, times)


PLANAR_PATH_BUILDERS = {
    "paper": _build_paper,
    "static": _build_static,
    "line": _build_line,
    "circle": _build_circle,
    "waypoints": _build_waypoints,
}
