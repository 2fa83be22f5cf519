"""Desired regions: intersections of objectives f_l(x - x_ol) <= 0 (Cheah, Hou, Slotine, eqs. 3-8).

A region is M objective functions, each with a constant offset c_l from the region's moving
reference point x_o(t), so x_ol = x_o + c_l and x_ol' = x_o' (eq. 3). The engine needs, per
robot and objective, f_l, grad f_l and the Hessian (eqs. 8, 31-32): :meth:`Region.evaluate`.
Arrays are (N, dim). The planar shapes are built here, the 3-D ones in regionform.geometry.regions3d.

Scaling. Circles use the paper's functions (units m^2): inside |d|^2 - R^2, outside R^2 - |d|^2.
An ellipse uses a b ((u/a)^2 + (v/b)^2 - 1) with (u, v) the rotated coordinates, which equals
the circle's function for a = b = R, so gains tuned on the paper's shapes carry over. A
half-plane uses 2 L (n.d - c) with |n| = 1 and L a length of the shape (a polygon's circumradius
about its centroid; the ``scale`` key of ``primitives``, default 1): its gradient 2 L matches a
circle of radius L at its boundary. The paper asks f_l -> infinity as |d| -> infinity; a
half-plane does so on one side only, which is harmless when the intersection is bounded (every
shape here is; ``primitives`` rejects unbounded intersections).

Distance (:meth:`Region.distance`, 0 exactly where :meth:`Region.contains`). Exact for circle,
ring, crescent (nearest point among the radial projections onto both circles and the circles'
intersection points), ellipse (Newton on the nearest-point equation, started below its root so
it converges monotonically) and convex polygons (nearest edge segment). For ``primitives`` it
is the largest of the exact distances to each objective's own set {f_l <= 0}: a lower bound,
exact whenever the nearest point of the most violated set satisfies the other objectives.

``primitives`` checks: every key, a bounded intersection (the bounding boxes of the
circle_inside/ellipse objectives, or a huge box, clipped by every half-plane; the clipped
polygon must not reach the huge box), and non-emptiness on a 201 x 201 grid over that box
(a region thinner than a grid cell is rejected; robots could not use it anyway). Its area
counts a 512 x 512 midpoint grid (relative error ~1e-3); its bounding box is that clipped box.
"""

from __future__ import annotations

import copy
import math
import numbers

import numpy as np

from ..errors import ParameterError, closest_match
from ..errors import finite_number as _number
from ..motion.region_motion import checked_frame as _frame, is_plain_frame as _is_plain_frame
from .region_geometry import (DIM, _clip, _Discs, _Ellipse, _ellipse_distance, _feasible, _grid, _Polygon,
                              _polygon_area, _polygon_centroid, _Primitives, _rotate)

SHAPES = ("ring", "crescent", "circle", "ellipse", "rectangle", "square", "triangle", "polygon", "primitives")
PRIMITIVE_KINDS = ("circle_inside", "circle_outside", "ellipse", "half_plane")
_EMPTY_GRID = 201
_HUGE = 1e6


# ----------------------------------------------------------------------------- objectives

class Objective:
    """One objective f(d) = d^T A d + b.d + c of eq. (3), d = x - x_o - offset; immutable.

    Every kind is quadratic (circles, ellipses) or linear (half-planes) in d, so the gradient
    2 A d + b and the constant Hessian 2 A are closed form. ``geometry`` holds what the
    distance and the outline need: (R,) for circles, (a, b, angle_rad) for an ellipse,
    (nx, ny, level) for the half-plane n.d <= level.
    """

    __slots__ = ("kind", "offset", "matrix", "linear", "constant", "geometry")

    def __init__(self, kind: str, offset, matrix, linear, constant: float, geometry: tuple):
        values = dict(kind=kind, constant=float(constant), geometry=tuple(float(g) for g in geometry))
        for name, array in (("offset", offset), ("matrix", matrix), ("linear", linear)):
            array = np.array(array, dtype=float)  # a private copy, frozen below
            array.setflags(write=False)
            values[name] = array
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"Objective is immutable (tried to set {name!r})")

    def __reduce__(self):
        return (Objective, (self.kind, self.offset, self.matrix, self.linear, self.constant, self.geometry))

    def __repr__(self):
        return f"Objective({self.kind!r}, offset={self.offset.tolist()}, geometry={self.geometry})"

    @property
    def dim(self) -> int:
        return self.offset.shape[0]

    def value(self, d) -> np.ndarray:
        d = np.asarray(d, dtype=float)
        return np.einsum("...i,...i->...", d, d @ self.matrix + self.linear) + self.constant

    def gradient(self, d) -> np.ndarray:
        d = np.asarray(d, dtype=float)
        return 2.0 * (d @ self.matrix) + self.linear  # matrix is symmetric

    def hessian(self, d) -> np.ndarray:
        d = np.asarray(d, dtype=float)
        return np.broadcast_to(2.0 * self.matrix, d.shape[:-1] + self.matrix.shape).copy()

    def set_distance(self, d) -> np.ndarray:
        """Exact distance from d (N, dim) to this objective's own set {f <= 0}."""
        d = np.asarray(d, dtype=float)
        if self.kind == "half_plane":
            return np.maximum(0.0, d @ self.geometry[:2] - self.geometry[2])
        if self.kind == "ellipse":
            a, b, phi = self.geometry
            u, v = _rotate(d, -phi).T
            return _ellipse_distance(u, v, a, b)
        r = np.linalg.norm(d, axis=-1)
        radius = self.geometry[0]
        return np.maximum(0.0, r - radius if self.kind == "circle_inside" else radius - r)

    def curve(self, lo, hi):
        """Its zero set as (points(t) in region coordinates, t0, t1, periodic); lines span [lo, hi]."""
        if self.kind == "half_plane":
            normal, level = np.array(self.geometry[:2]), self.geometry[2]
            base = self.offset + level * normal
            tangent = np.array([-normal[1], normal[0]])
            corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
            reach = 1.1 * np.max(np.linalg.norm(corners - base, axis=1)) + 1e-9
            return (lambda t: base + t[:, None] * tangent), -reach, reach, False
        if self.kind == "ellipse":
            a, b, phi = self.geometry
        else:
            a = b = self.geometry[0]
            phi = 0.0
        return (lambda t: self.offset + _rotate(np.stack([a * np.cos(t), b * np.sin(t)], 1), phi)), 0.0, 2 * np.pi, True


def _circle(kind: str, radius: float, center) -> Objective:
    sign = 1.0 if kind == "circle_inside" else -1.0  # outside: R^2 - |d|^2, the paper's ring f1
    # squares as products, never ``**2``: a float's ** goes through libm's pow, which is not
    # always correctly rounded, and the native runtime (C) must find the same constants
    return Objective(kind, center, sign * np.eye(DIM), np.zeros(DIM), -sign * (radius * radius), (radius,))


def _ellipse(a: float, b: float, angle_deg: float, center) -> Objective:
    phi = math.radians(angle_deg)
    axes = _rotate(np.eye(DIM), phi).T  # columns: the rotated semi-axis directions
    matrix = a * b * axes @ np.diag([1 / (a * a), 1 / (b * b)]) @ axes.T
    return Objective("ellipse", center, matrix, np.zeros(DIM), -a * b, (a, b, phi))


def _half_plane(normal, level: float, scale: float, offset) -> Objective:
    """f = 2 L (n.d - level), |n| = 1 (see the module docstring on scaling)."""
    normal = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    return Objective("half_plane", offset, np.zeros((DIM, DIM)), 2 * scale * normal, -2 * scale * level,
                     (normal[0], normal[1], level))


# ----------------------------------------------------------------------------- the region

class Region:
    """The intersection of ``objectives`` (eq. 3); build it with :func:`make_region`."""

    def __init__(self, shape: str, params: dict, objectives, geometry):
        self._shape, self._params, self._objectives, self._geometry = shape, params, tuple(objectives), geometry
        self._offsets = np.array([o.offset for o in self._objectives])       # (M, dim)
        self._matrices = np.array([o.matrix for o in self._objectives])      # (M, dim, dim)
        self._linear = np.array([o.linear for o in self._objectives])        # (M, dim)
        self._constants = np.array([o.constant for o in self._objectives])   # (M,)
        self._hessians = 2.0 * self._matrices
        self._hessians.setflags(write=False)
        self._hess_view = None
        # evaluate() works on D = (d_1, ..., d_M) per robot, (N, M dim): a few small matmuls beat
        # einsum/broadcasting here (the engine calls it 4 times per RK4 step)
        m, dim = self._offsets.shape
        self._tile = np.tile(np.eye(dim), (1, m))                                # x @ tile = (x, ..., x)
        self._block_hessian = np.kron(np.eye(m), np.ones((dim, dim))) * np.tile(self._hessians.reshape(m * dim, dim), (1, m))
        self._flat_linear = self._linear.reshape(-1)
        self._half_sum = 0.5 * np.kron(np.eye(m), np.ones((dim, 1)))             # sums each objective's dim entries

    shape = property(lambda self: self._shape, doc="the shape name it was made from")
    objectives = property(lambda self: self._objectives)
    dim = property(lambda self: self._offsets.shape[1])
    n_objectives = property(lambda self: len(self._objectives))

    @property
    def params(self) -> dict:
        """The validated parameters (defaults filled in), as plain floats and lists; a copy."""
        return copy.deepcopy(self._params)

    def __repr__(self):
        return f"Region({self._shape!r}, {self._params!r})"

    def evaluate(self, x, x_o, rotation=None, scale=1.0):
        """f (N, M), grad f (N, M, dim), Hessian (N, M, dim, dim) of every objective at x (eqs. 3, 8).

        The Hessian is constant for every kind here, so it is returned as a read-only broadcast
        view (no allocation); copy it before writing into it.

        A rotated (``rotation`` = R, a (dim, dim) matrix) and scaled (``scale`` = s > 0) region
        (regionform.motion.region_motion) is evaluated in its own frame: f(x) = f0(R^T (x - x_o) / s - c_l),
        grad f = R grad f0 / s, hess f = R hess f0 R^T / s^2. R = I and s = 1 take the plain
        path, so a motion at rest gives the static region's numbers bit for bit.
        """
        if not _is_plain_frame(rotation, scale):
            return self._evaluate_moving(x, x_o, rotation, scale)
        x = np.asarray(x, dtype=float)
        n, (m, dim) = len(x), self._offsets.shape
        d = x @ self._tile
        d -= (np.asarray(x_o, dtype=float) + self._offsets).reshape(-1)
        grad = d @ self._block_hessian        # 2 A d + b, then f = d.(A d + b) + c = d.(grad + b) / 2 + c
        grad += self._flat_linear
        f = ((grad + self._flat_linear) * d) @ self._half_sum
        f += self._constants
        if self._hess_view is None or self._hess_view.shape[0] != n:
            self._hess_view = np.broadcast_to(self._hessians, (n,) + self._hessians.shape)
        return f, grad.reshape(n, m, dim), self._hess_view

    def _evaluate_moving(self, x, x_o, rotation, scale):
        rotation, scale = _frame(rotation, scale, self.dim)
        x = np.asarray(x, dtype=float)
        local = ((x - np.asarray(x_o, dtype=float)) @ rotation) / scale  # rows: R^T (x - x_o) / s
        f, grad0, _ = self.evaluate(local, np.zeros(self.dim))
        grad = (grad0 @ rotation.T) / scale                               # rows: R g0 / s
        hessians = (rotation @ self._hessians @ rotation.T) / (scale * scale)
        hessians.setflags(write=False)
        return f, grad, np.broadcast_to(hessians, (len(x),) + hessians.shape)

    def contains(self, x, x_o, rotation=None, scale=1.0) -> np.ndarray:
        """(N,) True where every f_l <= 0, with f exactly as :meth:`evaluate` rounds it."""
        return np.all(self.evaluate(_points(x, self.dim, "x"), x_o, rotation, scale)[0] <= 0.0, axis=1)

    def distance(self, x, x_o, rotation=None, scale=1.0) -> np.ndarray:
        """(N,) Euclidean distance to the region: 0 exactly where :meth:`contains`, > 0 elsewhere.

        A rotated and scaled region is the static one mapped by x -> x_o + s R y: distances
        scale with s (rotation preserves them).
        """
        x = _points(x, self.dim, "x")
        inside = self.contains(x, x_o, rotation, scale)
        if _is_plain_frame(rotation, scale):
            outside_distance = self._geometry.distance(x - np.asarray(x_o, dtype=float))
        else:
            rotation, scale = _frame(rotation, scale, self.dim)
            local = ((x - np.asarray(x_o, dtype=float)) @ rotation) / scale
            outside_distance = scale * self._geometry.distance(local)
        return np.where(inside, 0.0, np.maximum(outside_distance, np.finfo(float).tiny))

    def distance_form(self):
        """(kind, coefficients) of :meth:`distance` for the compiled metrics (frame_kernels:
        "balls" for discs, annuli, balls and shells, "crescent", "ellipse"), or None for other shapes."""
        form = getattr(self._geometry, "distance_form", None)
        return None if form is None else form()

    def outline(self, x_o, n_points: int = 200, rotation=None, scale=1.0) -> list[np.ndarray]:
        """Closed polylines (K, 2) (first point repeated last) of the boundary, for plots."""
        if isinstance(n_points, bool) or not isinstance(n_points, numbers.Integral) or n_points < 8:
            raise ParameterError("n_points", f"must be an integer >= 8, got {n_points!r}")
        loops = self._geometry.outline(int(n_points))
        if not _is_plain_frame(rotation, scale):
            rotation, scale = _frame(rotation, scale, self.dim)
            loops = [scale * (loop @ rotation.T) for loop in loops]
        return [loop + np.asarray(x_o, dtype=float) for loop in loops]

    def area(self) -> float:
        return float(self._geometry.area())

    def bounding_box(self, x_o):
        lo, hi = self._geometry.bounding_box()
        x_o = np.asarray(x_o, dtype=float)
        return lo + x_o, hi + x_o

    def interior_point(self, x_o) -> np.ndarray:
        return self._geometry.interior_point() + np.asarray(x_o, dtype=float)


def _points(x, dim: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {x.shape}")
    return x


# ----------------------------------------------------------------------------- validation

def _vector(key: str, value, dim: int = DIM) -> np.ndarray:
    try:
        items = None if isinstance(value, (str, bytes, dict)) else list(value)
    except TypeError:
        items = None
    if items is None or len(items) != dim:
        raise ParameterError(key, f"must be a list of {dim} numbers, got {value!r}")
    out = []
    for i, item in enumerate(items):
        try:
            out.append(_number(key, item))
        except ParameterError as exc:
            raise ParameterError(key, f"element {i}: {exc.message}") from None
    return np.array(out)


def _check_keys(given, required, optional, prefix: str = "") -> None:
    allowed = tuple(required) + tuple(optional)
    for name in given:
        if name not in allowed:
            close = closest_match(name, allowed)
            hint = f"did you mean {close!r}? " if close is not None else ""
            raise ParameterError(f"{prefix}{name}", f"unknown parameter; {hint}(expected: {', '.join(allowed)})")
    for name in required:
        if name not in given:
            raise ParameterError(f"{prefix}{name}", "missing required parameter")


def _convex_polygon(key: str, value, exact: int | None = None) -> np.ndarray:
    """Validated convex polygon vertices (K, 2), counter-clockwise."""
    try:
        items = None if isinstance(value, (str, bytes, dict)) else list(value)
    except TypeError:
        items = None
    if items is None:
        raise ParameterError(key, f"must be a list of [x, y] vertices, got {value!r}")
    if exact is not None and len(items) != exact:
        raise ParameterError(key, f"needs exactly {exact} vertices, got {len(items)}")
    if len(items) < 3:
        raise ParameterError(key, f"needs at least 3 vertices, got {len(items)}")
    try:
        v = np.array([_vector(key, item) for item in items])
    except ParameterError as exc:
        raise ParameterError(key, f"vertex {exc.message}") from None
    span = float(np.max(np.ptp(v, axis=0)))
    pair_gaps = np.linalg.norm(v[:, None] - v[None], axis=2)
    np.fill_diagonal(pair_gaps, np.inf)
    if span == 0 or pair_gaps.min() <= 1e-9 * span:
        raise ParameterError(key, "has repeated vertices")
    e_in, e_out = v - np.roll(v, 1, axis=0), np.roll(v, -1, axis=0) - v
    cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
    if np.any(np.abs(cross) <= 1e-9 * np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1)):
        raise ParameterError(key, "is degenerate: three consecutive vertices are collinear")
    turning = np.sum(np.arctan2(cross, np.einsum("kd,kd->k", e_in, e_out)))
    if not (np.all(cross > 0) or np.all(cross < 0)) or abs(abs(turning) - 2 * np.pi) > 1e-6:
        raise ParameterError(key, "must be a convex polygon (vertices in order, no self-crossing)")
    return v if _polygon_area(v) > 0 else v[::-1].copy()


def _polygon_region(shape: str, params: dict, vertices: np.ndarray) -> Region:
    scale = float(np.max(np.linalg.norm(vertices - _polygon_centroid(vertices), axis=1)))  # L, circumradius
    edges = np.roll(vertices, -1, axis=0) - vertices
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1)[:, None]
    objectives = [_half_plane(n, float(n @ p), scale, np.zeros(DIM)) for n, p in zip(normals, vertices)]
    return Region(shape, params, objectives, _Polygon(vertices))


def _center(params, key="center"):
    return _vector(key, params.get(key, (0.0, 0.0)))


def _build_ring(p):
    r1, r2, center = _number("r1", p["r1"], positive=True), _number("r2", p["r2"], positive=True), _center(p)
    if r1 >= r2:
        raise ParameterError("r2", f"must be greater than r1 = {r1:g} (got {r2:g})")
    objectives = [_circle("circle_outside", r1, center), _circle("circle_inside", r2, center)]  # paper sec. IV-A
    return Region("ring", dict(r1=r1, r2=r2, center=center.tolist()), objectives,
                  _Discs(objectives, center, r2, center, r1))


def _build_crescent(p):
    r1, r2 = _number("r1", p["r1"], positive=True), _number("r2", p["r2"], positive=True)
    offset = _vector("offset", p["offset"])
    if np.linalg.norm(offset) + r1 <= r2:
        raise ParameterError("r2", f"the removed circle (radius {r2:g} at offset {offset.tolist()}) covers the whole "
                                   f"outer disc of radius {r1:g}: a crescent that removes everything")
    objectives = [_circle("circle_inside", r1, np.zeros(DIM)), _circle("circle_outside", r2, offset)]  # sec. IV-B
    return Region("crescent", dict(r1=r1, r2=r2, offset=offset.tolist()), objectives,
                  _Discs(objectives, np.zeros(DIM), r1, offset, r2))


def _build_circle(p):
    radius, center = _number("radius", p["radius"], positive=True), _center(p)
    objectives = [_circle("circle_inside", radius, center)]
    return Region("circle", dict(radius=radius, center=center.tolist()), objectives, _Discs(objectives, center, radius))


def _build_ellipse(p):
    a, b = _number("a", p["a"], positive=True), _number("b", p["b"], positive=True)
    angle, center = _number("angle", p.get("angle", 0.0)), _center(p)
    objective = _ellipse(a, b, angle, center)
    return Region("ellipse", dict(a=a, b=b, angle=angle, center=center.tolist()), [objective], _Ellipse(objective))


def _build_rectangle(p, shape="rectangle"):
    if shape == "square":
        width = height = _number("side", p["side"], positive=True)
        params, center = dict(side=width), np.zeros(DIM)
    else:
        width, height = _number("width", p["width"], positive=True), _number("height", p["height"], positive=True)
        center = _center(p)
        params = dict(width=width, height=height)
    angle = _number("angle", p.get("angle", 0.0))
    params["angle"] = angle
    if shape != "square":
        params["center"] = center.tolist()
    corners = 0.5 * np.array([[-width, -height], [width, -height], [width, height], [-width, height]])
    return _polygon_region(shape, params, _rotate(corners, math.radians(angle)) + center)


def _build_polygon(p, shape="polygon"):
    vertices = _convex_polygon("vertices", p["vertices"], exact=3 if shape == "triangle" else None)
    return _polygon_region(shape, dict(vertices=vertices.tolist()), vertices)


_PRIMITIVE_KEYS = {
    "circle_inside": (("radius",), ("center",)),
    "circle_outside": (("radius",), ("center",)),
    "ellipse": (("a", "b"), ("angle", "center")),
    "half_plane": (("normal",), ("point",)),
}


def _primitive(index: int, table, scale: float):
    prefix = f"objectives[{index}]."
    if not isinstance(table, dict):
        raise ParameterError(f"objectives[{index}]", f"must be a table with a 'kind', got {table!r}")
    kind = table.get("kind")
    if kind not in PRIMITIVE_KINDS:
        close = closest_match(kind, PRIMITIVE_KINDS)
        hint = f"did you mean {close!r}? " if close is not None else ""
        raise ParameterError(prefix + "kind", f"unknown kind {kind!r}; {hint}(known: {', '.join(PRIMITIVE_KINDS)})")
    required, optional = _PRIMITIVE_KEYS[kind]
    _check_keys({k: v for k, v in table.items() if k != "kind"}, required, optional, prefix)
    if kind == "half_plane":
        normal, point = _vector(prefix + "normal", table["normal"]), _vector(prefix + "point", table.get("point", (0, 0)))
        if np.linalg.norm(normal) == 0:
            raise ParameterError(prefix + "normal", "must not be the zero vector")
        clean = dict(kind=kind, normal=normal.tolist(), point=point.tolist())
        return _half_plane(normal, 0.0, scale, point), clean
    center = _vector(prefix + "center", table.get("center", (0, 0)))
    if kind == "ellipse":
        a, b = _number(prefix + "a", table["a"], positive=True), _number(prefix + "b", table["b"], positive=True)
        angle = _number(prefix + "angle", table.get("angle", 0.0))
        return _ellipse(a, b, angle, center), dict(kind=kind, a=a, b=b, angle=angle, center=center.tolist())
    radius = _number(prefix + "radius", table["radius"], positive=True)
    return _circle(kind, radius, center), dict(kind=kind, radius=radius, center=center.tolist())


def _clipped_box(objectives, lo, hi) -> np.ndarray:
    """The box [lo, hi] clipped by every half-plane objective: a convex polygon, maybe empty."""
    poly = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]) if np.all(lo < hi) else np.zeros((0, DIM))
    for o in objectives:
        if o.kind == "half_plane" and len(poly):
            normal = np.array(o.geometry[:2])
            poly = _clip(poly, normal, float(normal @ o.offset))
    return poly


def _build_primitives(p):
    scale = _number("scale", p.get("scale", 1.0), positive=True)
    tables = p["objectives"]
    if isinstance(tables, (str, bytes, dict)) or not isinstance(tables, (list, tuple)) or not tables:
        raise ParameterError("objectives", f"must be a non-empty list of tables, got {tables!r}")
    built = [_primitive(i, table, scale) for i, table in enumerate(tables)]
    objectives = [obj for obj, _ in built]
    bounded = [_Ellipse(o).bounding_box() if o.kind == "ellipse" else (o.offset - o.geometry[0], o.offset + o.geometry[0])
               for o in objectives if o.kind in ("circle_inside", "ellipse")]
    huge = _HUGE * max([scale] + [float(np.max(np.abs(o.offset))) + 1.0 for o in objectives])
    lo = np.max([b[0] for b in bounded], axis=0) if bounded else np.full(DIM, -huge)
    hi = np.min([b[1] for b in bounded], axis=0) if bounded else np.full(DIM, huge)
    poly = _clipped_box(objectives, lo, hi)
    if len(poly) < 3:
        raise ParameterError("objectives", "the intersection is empty (the bounded objectives and half-planes do not meet)")
    if not bounded:
        if np.max(np.abs(poly)) >= 0.5 * huge:
            raise ParameterError("objectives", "the intersection is unbounded; add a circle_inside, an ellipse or "
                                               "half-planes that close it")
        # clipping the huge box rounds its vertices to ~1e-16 * huge, 1e-10 of a unit region: clip
        # again a box just round the result, so the bounding box is exact to the region's own size
        margin = 1e-6 * float(np.max(np.ptp(poly, axis=0)))
        poly = _clipped_box(objectives, poly.min(axis=0) - margin, poly.max(axis=0) + margin)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    grid = _grid(lo, hi, _EMPTY_GRID)
    inside = _feasible(objectives, -1, grid, 0.0)
    if not inside.any():
        raise ParameterError("objectives", f"the intersection looks empty: no point of a {_EMPTY_GRID} x {_EMPTY_GRID} "
                                           f"grid over {lo.tolist()} .. {hi.tolist()} satisfies every objective")
    # interior point: the grid point deepest inside, depth ~ min_l -f_l / |grad f_l|
    depth = np.min([-o.value(grid[inside] - o.offset) / np.maximum(np.linalg.norm(o.gradient(grid[inside] - o.offset), axis=1), 1e-12)
                    for o in objectives], axis=0)
    params = dict(objectives=[clean for _, clean in built], scale=scale)
    return Region("primitives", params, objectives, _Primitives(objectives, lo, hi, grid[inside][np.argmax(depth)]))


PLANAR_SHAPE_SPECS = {  # shape -> (required keys, optional keys, builder)
    "ring": (("r1", "r2"), ("center",), _build_ring),
    "crescent": (("r1", "r2", "offset"), (), _build_crescent),
    "circle": (("radius",), ("center",), _build_circle),
    "ellipse": (("a", "b"), ("angle", "center"), _build_ellipse),
    "rectangle": (("width", "height"), ("angle", "center"), _build_rectangle),
    "square": (("side",), ("angle",), lambda p: _build_rectangle(p, "square")),
    "triangle": (("vertices",), (), lambda p: _build_polygon(p, "triangle")),
    "polygon": (("vertices",), (), _build_polygon),
    "primitives": (("objectives",), ("scale",), _build_primitives),
}


def make_planar_region(shape: str, **params) -> Region:
    """The planar region ``shape`` (one of :data:`SHAPES`); raises ParameterError(key, message)."""
    required, optional, build = PLANAR_SHAPE_SPECS[shape]
    _check_keys(params, required, optional)
    return build(params)
