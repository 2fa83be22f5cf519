"""3-D reference paths x_o(t) for robots in space (docs/three_d.md): ``static`` and ``line``
from 3-vectors, and the ``helix``

    x_o = center + (radius cos phi, radius sin phi, climb t),  phi = phase + sign 2 pi t / period,

with keys ``center`` ([x, y, z]), ``radius``, ``period`` (required), ``climb`` (m/s, default
0), ``phase`` (degrees), ``clockwise``. Closed form with two time derivatives, as the planar
paths of regionform.motion.paths (x_o' and x_o'' feed eqs. 14-15).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError, finite_number
from .paths import Path, _check_keys, _clockwise, _real_array

PATH_KEYS_3D = {  # kind -> (allowed keys, required keys)
    "static": (("position",), ()),
    "line": (("start", "velocity"), ("start", "velocity")),
    "helix": (("center", "radius", "period", "climb", "phase", "clockwise"), ("center", "radius", "period")),
}
PATHS_3D: tuple[str, ...] = ("helix",)  # the kinds only space has (static and line are both)


def _vector3(key: str, value) -> tuple[float, float, float]:
    array = _real_array(key, value, "a list of 3 numbers [x, y, z]")
    if array.shape != (3,):
        raise ParameterError(key, f"must be a list of 3 numbers [x, y, z], got {value!r}")
    return float(array[0]), float(array[1]), float(array[2])


def _rows3(values):
    out = np.array(values)
    return out[0:3], out[3:6], out[6:9]


def _rebuild_path_3d(kind: str, params: dict) -> "Path":
    return SPATIAL_PATH_BUILDERS[kind](params)


class _Line3DPath(Path):
    """x_o = start + velocity t in space; ``static`` with zero velocity."""

    __slots__ = ("_start", "_velocity")
    dim = 3

    def __reduce__(self):
        return (_rebuild_path_3d, (self._kind, self.params))

    def __init__(self, kind, params, start, velocity):
        super().__init__(kind, params)
        object.__setattr__(self, "_start", tuple(start))
        object.__setattr__(self, "_velocity", tuple(velocity))

    def __call__(self, t):
        t = float(t)
        (x, y, z), (vx, vy, vz) = self._start, self._velocity
        return _rows3((x + vx * t, y + vy * t, z + vz * t, vx, vy, vz, 0.0, 0.0, 0.0))

    def _sample(self, t):
        velocity = np.array(self._velocity)
        position = np.array(self._start) + t[:, None] * velocity
        return position, np.broadcast_to(velocity, position.shape).copy(), np.zeros_like(position)


class _HelixPath(Path):
    """x_o = center + (R cos phi, R sin phi, climb t), phi = phase + sign 2 pi t / period.

    The paper's path climbs through the plane at a constant rate; the helix is its 3-D
    counterpart with a curvature that never vanishes (the region always turns).
    """

    __slots__ = ("_center", "_radius", "_phase", "_rate", "_climb")
    dim = 3

    def __reduce__(self):
        return (_rebuild_path_3d, (self._kind, self.params))

    def __init__(self, center, radius, period, climb, phase_degrees, clockwise):
        params = {"center": list(center), "radius": radius, "period": period, "climb": climb,
                  "phase": phase_degrees, "clockwise": clockwise}
        super().__init__("helix", params)
        object.__setattr__(self, "_center", tuple(center))
        object.__setattr__(self, "_radius", radius)
        object.__setattr__(self, "_phase", math.radians(phase_degrees))
        object.__setattr__(self, "_rate", (-1.0 if clockwise else 1.0) * 2.0 * math.pi / period)
        object.__setattr__(self, "_climb", climb)

    def __call__(self, t):
        t = float(t)
        angle = self._phase + self._rate * t
        rc, rs, w = self._radius * math.cos(angle), self._radius * math.sin(angle), self._rate
        cx, cy, cz = self._center
        return _rows3((cx + rc, cy + rs, cz + self._climb * t, -w * rs, w * rc, self._climb,
                       -w * w * rc, -w * w * rs, 0.0))

    def _sample(self, t):
        angle = self._phase + self._rate * t
        rc, rs, w = self._radius * np.cos(angle), self._radius * np.sin(angle), self._rate
        cx, cy, cz = self._center
        position = np.column_stack((cx + rc, cy + rs, cz + self._climb * t))
        velocity = np.column_stack((-w * rs, w * rc, np.full_like(t, self._climb)))
        acceleration = np.column_stack((-w * w * rc, -w * w * rs, np.zeros_like(t)))
        return position, velocity, acceleration


def _build_helix(params):
    _check_keys("helix", params, *PATH_KEYS_3D["helix"])
    center = _vector3("center", params["center"])
    radius = finite_number("radius", params["radius"], positive=True)
    period = finite_number("period", params["period"], positive=True)
    climb = finite_number("climb", params.get("climb", 0.0))
    phase = finite_number("phase", params.get("phase", 0.0))
    return _HelixPath(center, radius, period, climb, phase, _clockwise(params))


def _build_static_3d(params):
    _check_keys("static", params, *PATH_KEYS_3D["static"])
    position = _vector3("position", params.get("position", (0.0, 0.0, 0.0)))
    return _Line3DPath("static", {"position": list(position)}, position, (0.0, 0.0, 0.0))


def _build_line_3d(params):
    _check_keys("line", params, *PATH_KEYS_3D["line"])
    start, velocity = _vector3("start", params["start"]), _vector3("velocity", params["velocity"])
    return _Line3DPath("line", {"start": list(start), "velocity": list(velocity)}, start, velocity)


SPATIAL_PATH_BUILDERS = {"static": _build_static_3d, "line": _build_line_3d, "helix": _build_helix}
