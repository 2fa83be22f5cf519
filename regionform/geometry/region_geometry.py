"""Geometry of the region shapes: exact distances, outlines, areas, bounding boxes.

Split from :mod:`regionform.geometry.regions`, which builds the objectives (eq. 3) and validates
parameters; here is what figures and metrics need of a shape beyond f, grad f and hess f.
"""

from __future__ import annotations

import math

import numpy as np

DIM = 2  # the plane; 3-D shapes would come with their own geometry
_NEWTON_STEPS = 60
_BISECTION_STEPS = 60
_AREA_GRID = 512


def _rotate(points, phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.asarray(points, dtype=float) @ np.array([[c, s], [-s, c]])


def _ellipse_distance(u, v, a: float, b: float) -> np.ndarray:
    """Distance from (u, v) to the axis-aligned ellipse's disc (0 inside).

    The nearest boundary point is (a^2 u/(t + a^2), b^2 v/(t + b^2)) with t >= 0 the root of
    F(t) = (a u/(t + a^2))^2 + (b v/(t + b^2))^2 - 1. F is convex and decreasing for t > -min(a, b)^2,
    and sqrt((a u)^2 + (b v)^2) - max(a, b)^2 lies below the root, so Newton from there (or 0)
    climbs monotonically to it. Inside points have F(0) <= 0 and stay at t = 0: distance 0.
    """
    a2, b2 = a * a, b * b
    au2, bv2 = (a * u) ** 2, (b * v) ** 2
    t = np.maximum(0.0, np.sqrt(au2 + bv2) - max(a2, b2))
    for _ in range(_NEWTON_STEPS):
        pa, pb = t + a2, t + b2
        F = au2 / pa**2 + bv2 / pb**2 - 1.0
        dF = -2.0 * (au2 / pa**3 + bv2 / pb**3)
        # at t = 0 with F <= 0 (inside) the step would only push t below 0, and F / dF overflows
        # for points ~1e-155 from the centre: leave those at 0 without dividing
        step = np.divide(F, dF, out=np.zeros_like(F), where=(dF < 0) & ((t > 0) | (F > 0)))
        t = np.maximum(0.0, t - step)
        if np.all(np.abs(step) <= 1e-15 * (t + a2 + b2)):
            break
    return np.hypot(u - a2 * u / (t + a2), v - b2 * v / (t + b2))


def _unit(v) -> np.ndarray:
    """Rows of v scaled to length 1; a zero row (every direction equally near) becomes (1, 0)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    fallback = np.zeros_like(v)
    fallback[..., 0] = 1.0
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), fallback)


# ----------------------------------------------------------------------------- outlines

def _feasible(objectives, skip: int, points, tol: float, by_distance: bool = False) -> np.ndarray:
    """Points with f <= tol (or, ``by_distance``, no farther than tol from the set) for every
    objective but objective ``skip``."""
    ok = np.ones(len(points), dtype=bool)
    for k, obj in enumerate(objectives):
        if k != skip:
            d = points - obj.offset
            ok &= (obj.set_distance(d) if by_distance else obj.value(d)) <= tol
    return ok


def _trace_outline(objectives, lo, hi, n_points: int) -> list[np.ndarray]:
    """Closed boundary polylines of the intersection, from the pieces of every zero set f_l = 0
    that satisfy the other objectives; piece ends are bisected onto the corners, then chained.

    A point counts as satisfying an objective within a *distance* of its set, small against the
    box: a tolerance on f itself would be a distance of tol / |grad f|, large for a small circle
    (|grad f| = 2 R), and a corner between nearly parallel edges would slide along the edge by
    that distance over the sine of their angle. The slack only absorbs rounding where two
    zero sets coincide or touch.
    """
    reach = 1e-12 * float(np.max(hi - lo))
    loops, arcs = [], []
    for l, obj in enumerate(objectives):
        points_at, t0, t1, periodic = obj.curve(lo, hi)
        t = np.linspace(t0, t1, n_points, endpoint=not periodic)
        ok = _feasible(objectives, l, points_at(t), reach, by_distance=True)
        if not ok.any():
            continue
        if periodic and ok.all():
            loops.append(np.vstack([points_at(t), points_at(t[:1])]))
            continue
        if periodic:  # start the parameter at an infeasible sample so no piece wraps around
            t = t[np.argmin(ok)] + (t1 - t0) / n_points * np.arange(n_points + 1)
            ok = np.append(np.roll(ok, -int(np.argmin(ok))), False)
        edges = np.diff(np.concatenate([[False], ok, [False]]).astype(np.int8))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        # bisect each piece end between its last feasible and first infeasible parameter
        inside = np.concatenate([t[starts], t[stops]])
        outside = np.concatenate([t[np.maximum(starts - 1, 0)], t[np.minimum(stops + 1, len(t) - 1)]])
        for _ in range(_BISECTION_STEPS):
            mid = 0.5 * (inside + outside)
            good = _feasible(objectives, l, points_at(mid), reach, by_distance=True)
            inside, outside = np.where(good, mid, inside), np.where(good, outside, mid)
        ends = points_at(inside)
        for k, (i, j) in enumerate(zip(starts, stops)):
            arcs.append(np.vstack([ends[k], points_at(t[i:j + 1]), ends[k + len(starts)]]))
    while arcs:
        chain = [arcs.pop(0)]
        while arcs:
            end = chain[-1][-1]
            gaps = [(np.linalg.norm(a[0] - end), k, False) for k, a in enumerate(arcs)]
            gaps += [(np.linalg.norm(a[-1] - end), k, True) for k, a in enumerate(arcs)]
            gap, k, flip = min(gaps)
            if np.linalg.norm(chain[0][0] - end) <= gap:
                break
            arc = arcs.pop(k)
            chain.append((arc[::-1] if flip else arc)[1:])
        loops.append(np.vstack(chain + [chain[0][:1]]))
    return loops


# ----------------------------------------------------------------------------- geometries
# Each works in region coordinates p = x - x_o; Region.distance zeroes the points it contains.

class _Discs:
    """Disc (c1, r1), minus the open disc (c2, r2) if given: circle, ring and crescent."""

    def __init__(self, objectives, c1, r1, c2=None, r2=None):
        self.objectives, self.c1, self.r1, self.c2, self.r2 = objectives, np.asarray(c1, float), r1, c2, r2
        self.crossings = np.zeros((0, DIM))
        if c2 is not None:
            self.c2 = np.asarray(c2, float)
            gap = float(np.linalg.norm(self.c2 - self.c1))
            if abs(r1 - r2) < gap < r1 + r2:
                along = (gap * gap + r1 * r1 - r2 * r2) / (2 * gap)  # products, as the C runtime
                axis = (self.c2 - self.c1) / gap
                base, side = self.c1 + along * axis, math.sqrt(max(r1 * r1 - along * along, 0.0)) * np.array([-axis[1], axis[0]])
                self.crossings = np.array([base + side, base - side])

    def distance_form(self):
        """The compiled measure()'s form of :meth:`distance` (engine.measure_kernels):
        ("balls", (r_out, r_in or NaN, *centre)) for a disc or an annulus (the radial gap);
        ("crescent", (r1, r2, *c1, *c2, number of crossings, *crossings, zero-padded)) otherwise."""
        if self.c2 is None or np.array_equal(self.c1, self.c2):
            return "balls", (self.r1, math.nan if self.c2 is None else self.r2, *self.c1)
        crossings = np.zeros((2, DIM))
        crossings[: len(self.crossings)] = self.crossings
        return "crescent", (self.r1, self.r2, *self.c1, *self.c2, float(len(self.crossings)), *crossings.ravel())

    def distance(self, p):
        if self.c2 is None or np.array_equal(self.c1, self.c2):
            # disc or annulus: the nearest boundary point is radial, so the distance is the
            # radial gap (this runs at every output point: keep it to a few numpy calls)
            rho = np.sqrt(np.einsum("ij,ij->i", p - self.c1, p - self.c1))
            gap = np.maximum(rho - self.r1, 0.0)
            return gap if self.c2 is None else np.maximum(gap, self.r2 - rho)
        outer = self.c1 + self.r1 * _unit(p - self.c1)
        # the nearest point of each boundary arc is its radial projection if that lies on the
        # arc, else an arc end: an intersection point of the two circles
        inner = self.c2 + self.r2 * _unit(p - self.c2)
        on_outer = np.linalg.norm(outer - self.c2, axis=1) >= self.r2 * (1 - 1e-12)
        on_inner = np.linalg.norm(inner - self.c1, axis=1) <= self.r1 * (1 + 1e-12)
        candidates = [np.where(on_outer, np.linalg.norm(p - outer, axis=1), np.inf),
                      np.where(on_inner, np.linalg.norm(p - inner, axis=1), np.inf)]
        candidates += [np.linalg.norm(p - q, axis=1) for q in self.crossings]
        return np.min(candidates, axis=0)

    def outline(self, n_points):
        lo, hi = self.bounding_box()
        return _trace_outline(self.objectives, lo, hi, n_points)

    def area(self):
        if self.c2 is None:
            return math.pi * self.r1**2
        r1, r2, gap = self.r1, self.r2, float(np.linalg.norm(self.c2 - self.c1))
        if gap >= r1 + r2:
            lens = 0.0
        elif gap <= abs(r1 - r2):
            lens = math.pi * min(r1, r2) ** 2
        else:  # area of the lens D1 n D2
            lens = (r1**2 * math.acos((gap**2 + r1**2 - r2**2) / (2 * gap * r1))
                    + r2**2 * math.acos((gap**2 + r2**2 - r1**2) / (2 * gap * r2))
                    - 0.5 * math.sqrt((-gap + r1 + r2) * (gap + r1 - r2) * (gap - r1 + r2) * (gap + r1 + r2)))
        return math.pi * r1**2 - lens

    def bounding_box(self):
        # extremes lie at the outer circle's axis points that survive the hole, or at the
        # crossings (the inner arc is concave, it never holds an extreme)
        extremes = self.c1 + self.r1 * np.vstack([np.eye(DIM), -np.eye(DIM)])
        if self.c2 is not None:
            extremes = extremes[np.linalg.norm(extremes - self.c2, axis=1) >= self.r2 * (1 - 1e-12)]
            extremes = np.vstack([extremes, self.crossings])
        return extremes.min(axis=0), extremes.max(axis=0)

    def interior_point(self):
        if self.c2 is None:
            return self.c1.copy()
        # middle of the widest chord through c1 on the side away from the hole
        away = self.c1 - self.c2
        gap = float(np.linalg.norm(away))
        direction = away / gap if gap > 0 else np.array([1.0, 0.0])
        near = max(-self.r1, self.r2 - gap)
        return self.c1 + 0.5 * (near + self.r1) * direction


class _Ellipse:
    def __init__(self, objective):
        self.objective = objective
        self.center = objective.offset
        self.a, self.b, self.phi = objective.geometry

    def distance(self, p):
        return self.objective.set_distance(p - self.center)

    def distance_form(self):
        """("ellipse", (a, b, cos(-angle), sin(-angle), *centre)): what frame_kernels' compiled
        distance takes (Objective.set_distance's rotation, then _ellipse_distance)."""
        return "ellipse", (self.a, self.b, math.cos(-self.phi), math.sin(-self.phi), *self.center)

    def outline(self, n_points):
        points_at = self.objective.curve(None, None)[0]
        t = np.linspace(0.0, 2 * np.pi, n_points)
        return [points_at(t)]

    def area(self):
        return math.pi * self.a * self.b

    def bounding_box(self):
        c, s = math.cos(self.phi), math.sin(self.phi)
        half = np.array([math.hypot(self.a * c, self.b * s), math.hypot(self.a * s, self.b * c)])
        return self.center - half, self.center + half

    def interior_point(self):
        return self.center.copy()


class _Polygon:
    """Convex polygon, vertices counter-clockwise."""

    def __init__(self, vertices):
        self.vertices = vertices
        self.edges = np.roll(vertices, -1, axis=0) - vertices

    def distance(self, p):
        rel = p[:, None, :] - self.vertices  # (N, K, 2)
        along = np.clip(np.einsum("nkd,kd->nk", rel, self.edges) / np.einsum("kd,kd->k", self.edges, self.edges), 0, 1)
        return np.min(np.linalg.norm(rel - along[..., None] * self.edges, axis=2), axis=1)

    def outline(self, n_points):
        return [np.vstack([self.vertices, self.vertices[:1]])]

    def area(self):
        return _polygon_area(self.vertices)

    def bounding_box(self):
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def interior_point(self):
        return _polygon_centroid(self.vertices)


class _Primitives:
    def __init__(self, objectives, lo, hi, interior):
        self.objectives, self.lo, self.hi, self.interior = objectives, lo, hi, interior
        self._area = None

    def distance(self, p):
        return np.max([obj.set_distance(p - obj.offset) for obj in self.objectives], axis=0)

    def outline(self, n_points):
        return _trace_outline(self.objectives, self.lo, self.hi, n_points)

    def area(self):
        if self._area is None:
            cells = _grid(self.lo, self.hi, _AREA_GRID, midpoints=True)
            inside = _feasible(self.objectives, -1, cells, 0.0)
            self._area = float(np.mean(inside) * np.prod(self.hi - self.lo))
        return self._area

    def bounding_box(self):
        return self.lo.copy(), self.hi.copy()

    def interior_point(self):
        return self.interior.copy()


def _grid(lo, hi, n: int, midpoints=False) -> np.ndarray:
    axes = [np.linspace(a, b, n + 1)[:-1] + (b - a) / (2 * n) if midpoints else np.linspace(a, b, n) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))


def _polygon_area(v) -> float:
    """Signed (shoelace) area: positive counter-clockwise."""
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _polygon_centroid(v) -> np.ndarray:
    x, y, xn, yn = v[:, 0], v[:, 1], np.roll(v[:, 0], -1), np.roll(v[:, 1], -1)
    cross = x * yn - xn * y
    return np.array([np.dot(x + xn, cross), np.dot(y + yn, cross)]) / (3 * np.sum(cross))


def _clip(poly, normal, level) -> np.ndarray:
    """The part of the convex polygon ``poly`` with normal.p <= level (one Sutherland-Hodgman pass)."""
    side = poly @ normal - level
    kept = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if side[i] <= 0:
            kept.append(poly[i])
        if side[i] * side[j] < 0:
            kept.append(poly[i] + (poly[j] - poly[i]) * side[i] / (side[i] - side[j]))
    return np.array(kept).reshape(-1, DIM)
