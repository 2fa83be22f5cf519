"""3-D desired regions: sphere, spherical shell, ellipsoid, box, cylinder.

Each region is, as in the plane, an intersection of objectives f_l(x - x_o) <= 0 (eq. 3),
every one quadratic or linear in d = x - x_o - c_l: f = d^T A d + b.d + c, so grad f =
2 A d + b and hess f = 2 A are closed form and :class:`regionform.geometry.regions.Region` evaluates
them unchanged (its evaluate() takes its dimension from the objectives' offsets). Built by
:func:`regionform.geometry.shape_registry.make_region`, which hands the shapes of ``SHAPES_3D`` to
:func:`make_region_3d`.

Scaling follows the planar shapes (units m^2), so gains tuned on the paper's ring carry over:

``sphere``            radius R, center:        f = |d|^2 - R^2
``spherical_shell``   r1 < r2, center:         f1 = r1^2 - |d|^2 (outside the inner ball, the
                                              paper's ring f1), f2 = |d|^2 - r2^2
``ellipsoid``         a, b, c, yaw, pitch, roll (degrees), center:
                      f = k ((u/a)^2 + (v/b)^2 + (w/c)^2 - 1), u = R^T d, k = (a b c)^(2/3),
                      R = Rz(yaw) Ry(pitch) Rx(roll); k makes a = b = c = R the sphere's f
``box``               width (x), depth (y), height (z), yaw, pitch, roll, center: six
                      half-spaces f = 2 L (n.d - h_n), |n| = 1, L the half diagonal (as the
                      polygons' circumradius in the plane)
``cylinder``          radius, height (axis z), center: f1 = u^2 + v^2 - R^2 (A = diag(1, 1, 0)),
                      caps f = 2 L (+-w - height/2), L = sqrt(R^2 + (height/2)^2)

Distances (:meth:`Region.distance`) are exact for all five: radial for the sphere and the shell,
the box's clamped offset, hypot(radial excess, axial excess) for the cylinder, and for the
ellipsoid the nearest-point equation solved by Newton from below its root (as the planar
ellipse: sqrt(sum (a_i u_i)^2) - max a_i^2 lies below the root in any dimension).

Outlines for plots. ``Region.outline`` of a 3-D shape returns 3-D polylines (K, 3) of a
wireframe: the three principal sections of a sphere / ellipsoid (both spheres of a shell), the
box's top and bottom rectangles and vertical edges, the cylinder's rims and four generators.
:func:`projected_outline` gives the exact silhouette of the region (each ball, for the shell)
projected on two axes, as the convex hull of dense surface samples: what a projection plot needs.
``Region.area()`` of a 3-D shape is its volume (m^3).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from .regions import Objective, Region, _check_keys, _number, _vector

DIM3 = 3
SHAPE_KEYS_3D = {  # shape -> (required, optional)
    "sphere": (("radius",), ("center",)),
    "spherical_shell": (("r1", "r2"), ("center",)),
    "ellipsoid": (("a", "b", "c"), ("yaw", "pitch", "roll", "center")),
    "box": (("width", "depth", "height"), ("yaw", "pitch", "roll", "center")),
    "cylinder": (("radius", "height"), ("center",)),
}
SHAPES_3D = tuple(SHAPE_KEYS_3D)
_NEWTON_STEPS = 80
_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


def rotation_matrix(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (z-y-x, degrees): its columns are the body axes in the world."""
    y, p, r = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    cz, sz, cy, sy, cx, sx = math.cos(y), math.sin(y), math.cos(p), math.sin(p), math.cos(r), math.sin(r)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return rz @ ry @ rx


def _sphere_points(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = _GOLDEN * k
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _circle(n: int, u, v) -> np.ndarray:
    """Closed polyline t -> cos t u + sin t v, (n + 1, 3)."""
    t = np.linspace(0.0, 2 * np.pi, n + 1)
    return np.cos(t)[:, None] * np.asarray(u) + np.sin(t)[:, None] * np.asarray(v)


# ----------------------------------------------------------------------------- objectives

def _ball(kind: str, radius: float, center) -> Objective:
    sign = 1.0 if kind == "sphere_inside" else -1.0  # outside: R^2 - |d|^2
    return Objective(kind, center, sign * np.eye(DIM3), np.zeros(DIM3), -sign * radius**2, (radius,))


def _half_space(normal, level: float, scale: float, center) -> Objective:
    """f = 2 L (n.d - level), |n| = 1 (the planar half-plane's scaling)."""
    normal = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    return Objective("half_space", center, np.zeros((DIM3, DIM3)), 2 * scale * normal, -2 * scale * level,
                     (*normal, level))


# ----------------------------------------------------------------------------- geometries
# Each works in region coordinates p = x - x_o; Region.distance zeroes the points it contains.

class _Balls:
    """Ball (center, r_out), minus the open ball of radius r_in when given: sphere and shell."""

    def __init__(self, center, r_out, r_in=None):
        self.center, self.r_out, self.r_in = np.asarray(center, float), r_out, r_in

    def distance_form(self):
        """("balls", (r_out, r_in or NaN, *centre)): frame_kernels' compiled distance."""
        return "balls", (self.r_out, math.nan if self.r_in is None else self.r_in, *self.center)

    def distance(self, p):
        r = np.linalg.norm(p - self.center, axis=1)
        out = np.maximum(0.0, r - self.r_out)
        return out if self.r_in is None else np.maximum(out, self.r_in - r)

    def _radii(self):
        return (self.r_out,) if self.r_in is None else (self.r_out, self.r_in)

    def outline(self, n_points):
        e = np.eye(DIM3)
        return [self.center + radius * _circle(n_points, e[i], e[j])
                for radius in self._radii() for i, j in ((0, 1), (0, 2), (1, 2))]

    def surfaces(self, n_points):
        return [self.center + radius * _sphere_points(n_points) for radius in self._radii()]

    def area(self):
        return 4.0 / 3.0 * math.pi * (self.r_out**3 - (self.r_in or 0.0) ** 3)

    def bounding_box(self):
        return self.center - self.r_out, self.center + self.r_out

    def interior_point(self):
        if self.r_in is None:
            return self.center.copy()
        return self.center + np.array([0.5 * (self.r_in + self.r_out), 0.0, 0.0])


class _Ellipsoid:
    def __init__(self, center, axes, rotation):
        self.center, self.axes, self.rotation = np.asarray(center, float), np.asarray(axes, float), rotation

    def distance(self, p):
        u = (p - self.center) @ self.rotation       # body coordinates R^T (p - center)
        a2 = self.axes**2
        au2 = (self.axes * u) ** 2
        # the nearest boundary point is a_i^2 u_i / (t + a_i^2), t >= 0 the root of
        # F(t) = sum (a_i u_i / (t + a_i^2))^2 - 1 (convex, decreasing): Newton from below it
        t = np.maximum(0.0, np.sqrt(au2.sum(axis=1)) - a2.max())
        for _ in range(_NEWTON_STEPS):
            pa = t[:, None] + a2
            F = np.sum(au2 / pa**2, axis=1) - 1.0
            dF = -2.0 * np.sum(au2 / pa**3, axis=1)
            step = np.divide(F, dF, out=np.zeros_like(F), where=dF < 0)
            t = np.maximum(0.0, t - step)
            if np.all(np.abs(step) <= 1e-15 * (t + a2.sum())):
                break
        return np.linalg.norm(u - a2 * u / (t[:, None] + a2), axis=1)

    def outline(self, n_points):
        axes = self.rotation * self.axes  # columns a_i e_i in the world
        return [self.center + _circle(n_points, axes[:, i], axes[:, j]) for i, j in ((0, 1), (0, 2), (1, 2))]

    def surfaces(self, n_points):
        return [self.center + (_sphere_points(n_points) * self.axes) @ self.rotation.T]

    def area(self):
        return 4.0 / 3.0 * math.pi * float(np.prod(self.axes))

    def bounding_box(self):
        half = np.sqrt(((self.rotation * self.axes) ** 2).sum(axis=1))
        return self.center - half, self.center + half

    def interior_point(self):
        return self.center.copy()


class _Box:
    def __init__(self, center, half, rotation):
        self.center, self.half, self.rotation = np.asarray(center, float), np.asarray(half, float), rotation

    def _corners(self):
        signs = np.array([[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], dtype=float)
        return self.center + (signs * self.half) @ self.rotation.T

    def distance(self, p):
        u = (p - self.center) @ self.rotation
        return np.linalg.norm(np.maximum(np.abs(u) - self.half, 0.0), axis=1)

    def outline(self, n_points):
        c = self._corners()  # index = x + 2 y + 4 z of the sign bits
        ring = [0, 1, 3, 2, 0]
        loops = [c[ring], c[[k + 4 for k in ring]]]
        return loops + [c[[k, k + 4]] for k in range(4)]

    def surfaces(self, n_points):
        return [self._corners()]  # a box's silhouette is the hull of its corners

    def area(self):
        return 8.0 * float(np.prod(self.half))

    def bounding_box(self):
        c = self._corners()
        return c.min(axis=0), c.max(axis=0)

    def interior_point(self):
        return self.center.copy()


class _Cylinder:
    def __init__(self, center, radius, half_height):
        self.center, self.radius, self.half_height = np.asarray(center, float), radius, half_height

    def distance(self, p):
        u = p - self.center
        radial = np.maximum(np.hypot(u[:, 0], u[:, 1]) - self.radius, 0.0)
        axial = np.maximum(np.abs(u[:, 2]) - self.half_height, 0.0)
        return np.hypot(radial, axial)

    def outline(self, n_points):
        rims = [self.center + np.array([0.0, 0.0, z]) + self.radius * _circle(n_points, (1, 0, 0), (0, 1, 0))
                for z in (-self.half_height, self.half_height)]
        angles = np.arange(4) * 0.5 * np.pi
        sides = [self.center + np.array([[self.radius * math.cos(a), self.radius * math.sin(a), z]
                                         for z in (-self.half_height, self.half_height)]) for a in angles]
        return rims + sides

    def surfaces(self, n_points):
        t = np.linspace(0.0, 2 * np.pi, max(8, n_points // 2), endpoint=False)
        rim = self.radius * np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=1)
        return [self.center + np.vstack([rim + [0, 0, -self.half_height], rim + [0, 0, self.half_height]])]

    def area(self):
        return math.pi * self.radius**2 * 2.0 * self.half_height

    def bounding_box(self):
        half = np.array([self.radius, self.radius, self.half_height])
        return self.center - half, self.center + half

    def interior_point(self):
        return self.center.copy()


# ----------------------------------------------------------------------------- builders

def _center(p):
    return _vector("center", p.get("center", (0.0, 0.0, 0.0)), DIM3)


def _angles(p):
    return tuple(_number(k, p.get(k, 0.0)) for k in ("yaw", "pitch", "roll"))


def _build_sphere(p):
    radius, center = _number("radius", p["radius"], positive=True), _center(p)
    return Region("sphere", dict(radius=radius, center=center.tolist()), [_ball("sphere_inside", radius, center)],
                  _Balls(center, radius))


def _build_shell(p):
    r1, r2, center = _number("r1", p["r1"], positive=True), _number("r2", p["r2"], positive=True), _center(p)
    if r1 >= r2:
        raise ParameterError("r2", f"must be greater than r1 = {r1:g} (got {r2:g})")
    objectives = [_ball("sphere_outside", r1, center), _ball("sphere_inside", r2, center)]  # as the paper's ring
    return Region("spherical_shell", dict(r1=r1, r2=r2, center=center.tolist()), objectives, _Balls(center, r2, r1))


def _build_ellipsoid(p):
    axes = np.array([_number(k, p[k], positive=True) for k in ("a", "b", "c")])
    yaw, pitch, roll = _angles(p)
    center, rot = _center(p), rotation_matrix(yaw, pitch, roll)
    k = float(np.prod(axes)) ** (2.0 / 3.0)  # a = b = c = R gives |d|^2 - R^2
    matrix = k * rot @ np.diag(1.0 / axes**2) @ rot.T
    objective = Objective("ellipsoid", center, 0.5 * (matrix + matrix.T), np.zeros(DIM3), -k,
                          (*axes, yaw, pitch, roll))
    params = dict(a=float(axes[0]), b=float(axes[1]), c=float(axes[2]), yaw=yaw, pitch=pitch, roll=roll,
                  center=center.tolist())
    return Region("ellipsoid", params, [objective], _Ellipsoid(center, axes, rot))


def _build_box(p):
    half = 0.5 * np.array([_number(k, p[k], positive=True) for k in ("width", "depth", "height")])
    yaw, pitch, roll = _angles(p)
    center, rot = _center(p), rotation_matrix(yaw, pitch, roll)
    scale = float(np.linalg.norm(half))  # L: the half diagonal
    objectives = [_half_space(sign * rot[:, axis], float(half[axis]), scale, center)
                  for axis in range(3) for sign in (1.0, -1.0)]
    params = dict(width=2 * float(half[0]), depth=2 * float(half[1]), height=2 * float(half[2]),
                  yaw=yaw, pitch=pitch, roll=roll, center=center.tolist())
    return Region("box", params, objectives, _Box(center, half, rot))


def _build_cylinder(p):
    radius, height = _number("radius", p["radius"], positive=True), _number("height", p["height"], positive=True)
    center = _center(p)
    lateral = Objective("cylinder_inside", center, np.diag([1.0, 1.0, 0.0]), np.zeros(DIM3), -radius**2, (radius,))
    scale = math.hypot(radius, 0.5 * height)
    caps = [_half_space((0.0, 0.0, sign), 0.5 * height, scale, center) for sign in (1.0, -1.0)]
    return Region("cylinder", dict(radius=radius, height=height, center=center.tolist()), [lateral, *caps],
                  _Cylinder(center, radius, 0.5 * height))


_BUILDERS = {"sphere": _build_sphere, "spherical_shell": _build_shell, "ellipsoid": _build_ellipsoid,
             "box": _build_box, "cylinder": _build_cylinder}


def make_region_3d(shape: str, **params) -> Region:
    """The 3-D region ``shape`` (a key of :data:`SHAPE_KEYS_3D`); keys checked as for the planar shapes."""
    required, optional = SHAPE_KEYS_3D[shape]
    _check_keys(params, required, optional)
    return _BUILDERS[shape](params)


# ----------------------------------------------------------------------------- projections

def projected_outline(region, x_o, axes=(0, 1), n_points: int = 2000) -> list[np.ndarray]:
    """Closed silhouettes (K, 2) of a 3-D region projected on the coordinate ``axes``.

    The convex hull of each boundary surface's samples (the outer and the inner ball of a
    shell: the second loop marks the hollow core, which a projection cannot show as a hole).
    """
    from scipy.spatial import ConvexHull  # here: only drawing a 3-D region needs it

    geometry = region._geometry
    if region.dim != DIM3 or not hasattr(geometry, "surfaces"):
        raise ParameterError("region", f"projected_outline needs a 3-D region, got {region.shape!r}")
    axes = list(axes)
    loops = []
    for points in geometry.surfaces(n_points):
        flat = points[:, axes] + np.asarray(x_o, dtype=float)[axes]
        hull = ConvexHull(flat)
        loop = flat[hull.vertices]  # counter-clockwise for 2-D hulls
        loops.append(np.vstack([loop, loop[:1]]))
    return loops
