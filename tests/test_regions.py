"""Tests of regionform.geometry.regions (paper eqs. 3-8).

Every check compares against something computed independently here: finite differences,
the paper's formulas written out literally, boundaries sampled from the parameters, grids.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from regionform.errors import ParameterError
from regionform.geometry.regions import Objective, Region
from regionform.geometry.shape_registry import SHAPES, make_region

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MEDIUM = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
EXACT_SHAPES = tuple(s for s in SHAPES if s != "primitives")


def num(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def vec(draw, lim=1.0):
    return [draw(num(-lim, lim)), draw(num(-lim, lim))]


@st.composite
def convex_vertices(draw, n=None):
    """Points on a stretched circle at sorted angles are always in strictly convex position."""
    n = n or draw(st.integers(3, 8))
    gaps = np.array(draw(st.lists(num(0.3, 1.0), min_size=n, max_size=n)))
    angles = draw(num(0, 2 * np.pi)) + 2 * np.pi * np.cumsum(gaps) / gaps.sum()
    sx, sy, radius = draw(num(0.5, 2.0)), draw(num(0.5, 2.0)), draw(num(0.3, 2.0))
    pts = radius * np.stack([sx * np.cos(angles), sy * np.sin(angles)], axis=1) + draw(vec(0.5))
    if draw(st.booleans()):
        pts = pts[::-1]
    return pts.tolist()


@st.composite
def primitive_tables(draw):
    """Objectives that all hold, with margin, at a point c0 (so the intersection is not empty)."""
    c0 = np.array(draw(vec(1.0)))
    tables = []
    base = draw(st.sampled_from(["circle", "ellipse", "half_planes"]))
    size = draw(num(0.5, 2.0))
    if base == "circle":
        tables.append(dict(kind="circle_inside", radius=size, center=c0.tolist()))
    elif base == "ellipse":
        a, b = draw(num(0.5, 2.0)), draw(num(0.5, 2.0))
        shift = 0.3 * min(a, b) * np.array(draw(vec(0.7)))
        tables.append(dict(kind="ellipse", a=a, b=b, angle=draw(num(-180, 180)), center=(c0 + shift).tolist()))
    else:  # enough half-planes around c0 to close the region
        n = draw(st.integers(3, 5))
        jitter = np.array(draw(st.lists(num(-0.2, 0.2), min_size=n, max_size=n)))
        angles = draw(num(0, 2 * np.pi)) + 2 * np.pi / n * (np.arange(n) + jitter)
        for ang in angles:
            normal = np.array([np.cos(ang), np.sin(ang)])
            tables.append(dict(kind="half_plane", normal=normal.tolist(), point=(c0 + size * normal).tolist()))
    for _ in range(draw(st.integers(0, 2))):
        ang, h = draw(num(0, 2 * np.pi)), draw(num(0.2, 1.5)) * size
        normal = np.array([np.cos(ang), np.sin(ang)])
        tables.append(dict(kind="half_plane", normal=(draw(num(0.5, 3)) * normal).tolist(), point=(c0 + h * normal).tolist()))
    for _ in range(draw(st.integers(0, 2))):
        ang, rho = draw(num(0, 2 * np.pi)), draw(num(0.3, 2.5))
        center = c0 + rho * np.array([np.cos(ang), np.sin(ang)])
        tables.append(dict(kind="circle_outside", radius=draw(num(0.05, 0.8)) * rho, center=center.tolist()))
    return tables


@st.composite
def region_params(draw, shapes=SHAPES):
    shape = draw(st.sampled_from(shapes))
    center, angle = draw(vec(1.0)), draw(num(-180, 180))
    if shape == "ring":
        r1 = draw(num(0.2, 2.0))
        return shape, dict(r1=r1, r2=r1 + draw(num(0.1, 2.0)), center=center)
    if shape == "crescent":
        r1, r2 = draw(num(0.5, 2.5)), draw(num(0.2, 2.5))
        ang, dist = draw(num(0, 2 * np.pi)), draw(num(0.0, r1 + r2 + 0.5))
        assume(dist + r1 > r2 + 0.05)
        return shape, dict(r1=r1, r2=r2, offset=[dist * np.cos(ang), dist * np.sin(ang)])
    if shape == "circle":
        return shape, dict(radius=draw(num(0.1, 3.0)), center=center)
    if shape == "ellipse":
        return shape, dict(a=draw(num(0.1, 3.0)), b=draw(num(0.1, 3.0)), angle=angle, center=center)
    if shape == "rectangle":
        return shape, dict(width=draw(num(0.1, 3.0)), height=draw(num(0.1, 3.0)), angle=angle, center=center)
    if shape == "square":
        return shape, dict(side=draw(num(0.1, 3.0)), angle=angle)
    if shape == "triangle":
        return shape, dict(vertices=draw(convex_vertices(3)))
    if shape == "polygon":
        return shape, dict(vertices=draw(convex_vertices()))
    return shape, dict(objectives=draw(primitive_tables()), scale=draw(num(0.5, 2.0)))


@st.composite
def regions(draw, shapes=SHAPES):
    shape, params = draw(region_params(shapes))
    return make_region(shape, **params)


def sample_points(region, x_o, rng, n=400, spread=1.5):
    lo, hi = region.bounding_box(x_o)
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * spread + 1e-3
    return mid + rng.uniform(-1, 1, size=(n, 2)) * half


def size_of(region):
    lo, hi = region.bounding_box(np.zeros(2))
    return float(np.max(hi - lo))


def penalty(region, x, x_o, kl=1.0):
    """P_G of eqs. (5)-(6)."""
    f = region.evaluate(x, x_o)[0]
    return 0.5 * np.sum(kl * np.maximum(0.0, f) ** 2, axis=1)


def region_force(region, x, x_o, kl=1.0):
    """dxi of eq. (8)."""
    f, grad, _ = region.evaluate(x, x_o)
    return np.einsum("nm,nmd->nd", kl * np.maximum(0.0, f), grad)


# ----------------------------------------------------------------------------- derivatives

@FAST
@given(regions(), st.integers(0, 2**32 - 1), vec(3.0))
def test_gradient_and_hessian_match_central_differences(region, seed, x_o):
    rng = np.random.default_rng(seed)
    x = sample_points(region, x_o, rng, n=20, spread=2.0)
    f, grad, hess = region.evaluate(x, x_o)
    assert f.shape == (20, region.n_objectives) and grad.shape == (20, region.n_objectives, 2)
    assert hess.shape == (20, region.n_objectives, 2, 2)
    for l, obj in enumerate(region.objectives):
        d = x - np.asarray(x_o) - obj.offset
        # the fast path and the per-objective methods agree
        np.testing.assert_allclose(f[:, l], obj.value(d), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(grad[:, l], obj.gradient(d), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(hess[:, l], obj.hessian(d), rtol=1e-12, atol=1e-12)
        h = 1e-5 * (1.0 + np.abs(d).max())
        for i in range(2):
            e = np.zeros(2)
            e[i] = h
            fd_grad = (obj.value(d + e) - obj.value(d - e)) / (2 * h)
            fd_hess = (obj.gradient(d + e) - obj.gradient(d - e)) / (2 * h)
            scale = 1.0 + np.abs(obj.gradient(d)).max()
            np.testing.assert_allclose(obj.gradient(d)[:, i], fd_grad, atol=1e-6 * scale)
            np.testing.assert_allclose(obj.hessian(d)[:, :, i], fd_hess, atol=1e-6 * (1 + np.abs(obj.hessian(d)).max()))


@FAST
@given(regions(), st.integers(0, 2**32 - 1))
def test_objectives_follow_the_documented_scaling(region, seed):
    """Circles |d|^2 - R^2 / R^2 - |d|^2, ellipses a b ((u/a)^2 + (v/b)^2 - 1), half-planes 2 L (n.d - c)."""
    rng = np.random.default_rng(seed)
    x = sample_points(region, [0, 0], rng, n=30)
    f = region.evaluate(x, np.zeros(2))[0]
    p = region.params
    if region.shape in ("rectangle", "square", "triangle", "polygon"):
        if region.shape in ("rectangle", "square"):
            w, hgt = (p["side"], p["side"]) if region.shape == "square" else (p["width"], p["height"])
            ang = math.radians(p["angle"])
            rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
            v = (rot @ (0.5 * np.array([[-w, -hgt], [w, -hgt], [w, hgt], [-w, hgt]])).T).T + p.get("center", [0, 0])
        else:
            v = np.array(p["vertices"])
        x_, y_ = v[:, 0], v[:, 1]
        cross = x_ * np.roll(y_, -1) - np.roll(x_, -1) * y_
        centroid = np.array([np.sum((x_ + np.roll(x_, -1)) * cross), np.sum((y_ + np.roll(y_, -1)) * cross)]) / (3 * cross.sum())
        big_l = np.max(np.linalg.norm(v - centroid, axis=1))
        expected = []
        for k in range(len(v)):
            edge = v[(k + 1) % len(v)] - v[k]
            n = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge) * np.sign(cross.sum())
            expected.append(2 * big_l * ((x - v[k]) @ n))
        # one objective per edge, in some order: compare as sets of columns
        got = sorted(f.T.tolist())
        np.testing.assert_allclose(got, sorted(np.array(expected).tolist()), rtol=1e-9, atol=1e-9)
    elif region.shape == "ellipse":
        ang = math.radians(p["angle"])
        d = x - p["center"]
        u = d[:, 0] * math.cos(ang) + d[:, 1] * math.sin(ang)
        v = -d[:, 0] * math.sin(ang) + d[:, 1] * math.cos(ang)
        np.testing.assert_allclose(f[:, 0], p["a"] * p["b"] * ((u / p["a"]) ** 2 + (v / p["b"]) ** 2 - 1), rtol=1e-9, atol=1e-9)
    elif region.shape == "circle":
        np.testing.assert_allclose(f[:, 0], np.sum((x - p["center"]) ** 2, 1) - p["radius"] ** 2, rtol=1e-12, atol=1e-12)
    elif region.shape == "primitives":
        for l, t in enumerate(p["objectives"]):
            if t["kind"] == "half_plane":
                n = np.array(t["normal"]) / np.linalg.norm(t["normal"])
                want = 2 * p["scale"] * ((x - t["point"]) @ n)
            elif t["kind"] == "ellipse":
                ang, d = math.radians(t["angle"]), x - t["center"]
                u = d[:, 0] * math.cos(ang) + d[:, 1] * math.sin(ang)
                v = -d[:, 0] * math.sin(ang) + d[:, 1] * math.cos(ang)
                want = t["a"] * t["b"] * ((u / t["a"]) ** 2 + (v / t["b"]) ** 2 - 1)
            else:
                sign = 1 if t["kind"] == "circle_inside" else -1
                want = sign * (np.sum((x - t["center"]) ** 2, 1) - t["radius"] ** 2)
            np.testing.assert_allclose(f[:, l], want, rtol=1e-9, atol=1e-9)


@FAST
@given(num(0.1, 2.0), num(0.05, 2.0), num(0.0, 30.0), st.integers(0, 2**32 - 1))
def test_ring_is_the_papers_formula(r1, dr, t, seed):
    r2 = r1 + dr
    region = make_region("ring", r1=r1, r2=r2)
    x_o11, x_o12 = t / 2, 2 * math.sin(t / 2)  # the paper's path
    x = np.random.default_rng(seed).uniform(-3, 3, size=(50, 2)) + [x_o11, x_o12]
    f, grad, hess = region.evaluate(x, np.array([x_o11, x_o12]))
    x1, x2 = x[:, 0], x[:, 1]
    np.testing.assert_allclose(f[:, 0], r1**2 - (x1 - x_o11) ** 2 - (x2 - x_o12) ** 2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f[:, 1], (x1 - x_o11) ** 2 + (x2 - x_o12) ** 2 - r2**2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(grad[:, 0], -2 * (x - [x_o11, x_o12]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hess[:, 1], np.broadcast_to(2 * np.eye(2), (50, 2, 2)))


@FAST
@given(num(1.0, 2.5), num(0.3, 1.5), vec(1.0), num(0.0, 30.0), st.integers(0, 2**32 - 1))
def test_crescent_is_the_papers_formula(r1, r2, offset, t, seed):
    assume(np.linalg.norm(offset) + r1 > r2)
    region = make_region("crescent", r1=r1, r2=r2, offset=offset)
    x_o11, x_o12 = t / 2, 2 * math.sin(t / 2)
    x_o21, x_o22 = x_o11 + offset[0], x_o12 + offset[1]
    x = np.random.default_rng(seed).uniform(-3, 3, size=(50, 2)) + [x_o11, x_o12]
    f = region.evaluate(x, np.array([x_o11, x_o12]))[0]
    x1, x2 = x[:, 0], x[:, 1]
    np.testing.assert_allclose(f[:, 0], (x1 - x_o11) ** 2 + (x2 - x_o12) ** 2 - r1**2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f[:, 1], r2**2 - (x1 - x_o21) ** 2 - (x2 - x_o22) ** 2, rtol=1e-12, atol=1e-12)


def test_paper_crescent_numbers():
    region = make_region("crescent", r1=1.8, r2=1.1, offset=[-0.8, -0.8])
    x_o = np.array([0.5, 2 * math.sin(0.5)])
    x = x_o + np.array([[1.0, 1.0], [-0.8, -0.8], [0.0, 0.0], [2.0, 0.0]])
    f = region.evaluate(x, x_o)[0]
    np.testing.assert_allclose(f[:, 0], [2 - 3.24, 1.28 - 3.24, -3.24, 4 - 3.24])
    np.testing.assert_allclose(f[:, 1], [1.21 - 2 * 1.8**2, 1.21, 1.21 - 1.28, 1.21 - (2.8**2 + 0.64)])
    assert region.contains(x, x_o).tolist() == [True, False, True, False]  # the hole misses x_o by 3 cm


# ----------------------------------------------------------------------------- contains / distance

def boundary_samples(region, n=20000):
    """The boundary sampled from the parameters, independently of the module's outline code."""
    p, t = region.params, np.linspace(0, 2 * np.pi, n, endpoint=False)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    if region.shape == "ring":
        pts = np.vstack([p["r1"] * circle, p["r2"] * circle]) + p["center"]
    elif region.shape == "crescent":
        pts = np.vstack([p["r1"] * circle, p["r2"] * circle + p["offset"]])
    elif region.shape == "circle":
        pts = p["radius"] * circle + p["center"]
    elif region.shape == "ellipse":
        ang = math.radians(p["angle"])
        rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
        pts = (np.stack([p["a"] * np.cos(t), p["b"] * np.sin(t)], 1)) @ rot.T + p["center"]
    else:
        if region.shape in ("rectangle", "square"):
            w, hgt = (p["side"], p["side"]) if region.shape == "square" else (p["width"], p["height"])
            ang = math.radians(p["angle"])
            rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
            v = (0.5 * np.array([[-w, -hgt], [w, -hgt], [w, hgt], [-w, hgt]])) @ rot.T + p.get("center", [0, 0])
        else:
            v = np.array(p["vertices"])
        s = np.linspace(0, 1, n // len(v), endpoint=False)[:, None]
        pts = np.vstack([v[k] + s * (v[(k + 1) % len(v)] - v[k]) for k in range(len(v))])
    f = region.evaluate(pts, np.zeros(2))[0]
    keep = np.max(f, axis=1) <= 1e-9 * size_of(region) ** 2  # the crescent's arcs only where they bound it
    spacing = np.max(np.linalg.norm(np.diff(pts[keep], axis=0), axis=1)[:n // 2]) if keep.sum() > 1 else 0.0
    return pts[keep], spacing


@FAST
@given(regions(), st.integers(0, 2**32 - 1), vec(2.0))
def test_contains_is_distance_zero(region, seed, x_o):
    rng = np.random.default_rng(seed)
    x = np.vstack([sample_points(region, x_o, rng), region.interior_point(x_o)[None]] + region.outline(x_o, 64))
    inside = region.contains(x, x_o)
    dist = region.distance(x, x_o)
    assert np.all(dist >= 0)
    assert np.array_equal(inside, dist == 0)
    assert np.array_equal(inside, np.all(region.evaluate(x, x_o)[0] <= 0, axis=1))


@pytest.mark.parametrize("shape", ["ellipse", "primitives"])
def test_ellipse_distance_near_the_centre_is_zero_without_overflow(shape):
    """A Newton step F / dF overflows where (a u)^2 is subnormal; inside points need no step."""
    region = (make_region("ellipse", a=2.0, b=0.5) if shape == "ellipse" else
              make_region("primitives", objectives=[dict(kind="ellipse", a=2.0, b=0.5)]))
    x = np.array([[u, u] for u in (0.0, 1e-170, 1e-160, 1e-155, 1e-150, 0.3)])
    with np.errstate(all="raise", under="ignore"):
        dist = region.distance(x, np.zeros(2))
    np.testing.assert_array_equal(dist, 0.0)
    assert region.distance(np.array([[3.0, 0.0]]), np.zeros(2))[0] == pytest.approx(1.0)


@FAST
@given(regions(EXACT_SHAPES), st.integers(0, 2**32 - 1))
def test_exact_distance_against_dense_boundary(region, seed):
    rng = np.random.default_rng(seed)
    x = sample_points(region, [0, 0], rng, n=150, spread=2.0)
    far = region.interior_point([0, 0]) + rng.normal(size=(20, 2)) * 20 * size_of(region)
    x = np.vstack([x, far])
    outside = ~region.contains(x, np.zeros(2))
    assume(outside.any())
    pts, spacing = boundary_samples(region)
    brute = cKDTree(pts).query(x[outside])[0]
    dist = region.distance(x, np.zeros(2))[outside]
    # brute force samples real boundary points: it can only overestimate, by < one sample spacing
    assert np.all(dist <= brute + 1e-9 * (1 + brute))
    assert np.all(brute <= dist + spacing + 1e-12)


@MEDIUM
@given(regions(), st.integers(0, 2**32 - 1))
def test_distance_against_interior_grid(region, seed):
    """For every shape the distance is at most the distance to the nearest grid point inside;
    exact shapes also match it within a grid cell where the region is fat enough."""
    lo, hi = region.bounding_box(np.zeros(2))
    n = 250
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)), -1).reshape(-1, 2)
    g = g[region.contains(g, np.zeros(2))]
    assume(len(g) > 50)
    x = sample_points(region, [0, 0], np.random.default_rng(seed), n=60, spread=2.0)
    x = x[~region.contains(x, np.zeros(2))]
    brute = cKDTree(g).query(x)[0]
    dist = region.distance(x, np.zeros(2))
    assert np.all(dist > 0)
    assert np.all(dist <= brute + 1e-9)
    if region.shape in ("circle", "ring", "ellipse", "rectangle", "square"):
        assert np.all(brute - dist <= 1.5 * np.max(hi - lo) / (n - 1) + 1e-9)


def test_primitives_distance_is_exact_for_one_objective_and_a_lower_bound():
    region = make_region("primitives", objectives=[dict(kind="circle_inside", radius=1.0, center=[1, 0])])
    x = np.array([[3.0, 0.0], [1.0, 5.0], [0.0, 0.0]])
    np.testing.assert_allclose(region.distance(x, [0, 0]), [1.0, 4.0, 0.0])
    hole = make_region("primitives", objectives=[dict(kind="circle_inside", radius=2.0),
                                                 dict(kind="circle_outside", radius=0.5)])
    np.testing.assert_allclose(hole.distance(np.array([[0.0, 0.0], [0.2, 0.0]]), [0, 0]), [0.5, 0.3])
    square = make_region("primitives", scale=2.0, objectives=[
        dict(kind="half_plane", normal=[1, 0], point=[1, 0]), dict(kind="half_plane", normal=[-1, 0], point=[-1, 0]),
        dict(kind="half_plane", normal=[0, 3], point=[0, 1]), dict(kind="half_plane", normal=[0, -1], point=[0, -1])])
    assert square.area() == pytest.approx(4.0, rel=1e-2)
    d = square.distance(np.array([[4.0, 5.0]]), [0, 0])  # true distance 5, lower bound max(3, 4)
    assert d[0] == pytest.approx(4.0)


@pytest.mark.parametrize("a,b,angle", [(3.0, 0.1, 0.0), (0.1, 3.0, 37.0), (2.0, 2.0, 10.0), (5.0, 0.02, -60.0)])
def test_ellipse_distance_newton_against_brute_force(a, b, angle):
    region = make_region("ellipse", a=a, b=b, angle=angle, center=[0.3, -0.2])
    rng = np.random.default_rng(1)
    x = np.vstack([rng.uniform(-2 * a - 1, 2 * a + 1, size=(300, 2)), rng.normal(size=(30, 2)) * 1000,
                   [[0.3, -0.2 + 1.5 * max(a, b)], [0.3 + 1e-7, -0.2 + 1.0001 * b]]])
    outside = ~region.contains(x, np.zeros(2))
    t = np.linspace(0, 2 * np.pi, 200000, endpoint=False)
    ang = math.radians(angle)
    rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    pts = np.stack([a * np.cos(t), b * np.sin(t)], 1) @ rot.T + [0.3, -0.2]
    spacing = np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1))
    dist = region.distance(x, np.zeros(2))[outside]
    brute = cKDTree(pts).query(x[outside])[0]
    assert np.all(dist <= brute + 1e-9 * (1 + brute)) and np.all(brute <= dist + spacing)
    assert np.all(dist > 0)


# ----------------------------------------------------------------------------- the region force (eq. 8)

@FAST
@given(regions(), st.integers(0, 2**32 - 1), vec(2.0), num(0.2, 5.0))
@example(make_region("primitives", objectives=[
    dict(kind="ellipse", a=2.0, b=0.5, angle=0.0, center=[0.0, 0.0]),
    dict(kind="half_plane", normal=[0.8775825618903728, 0.479425538604203], point=[0.8775825618903728, 0.479425538604203])],
    scale=1.0), 0, [0.0, 0.0], 1.0)
def test_region_force_zero_inside_and_pulls_in_outside(region, seed, x_o, kl):
    rng = np.random.default_rng(seed)
    x = sample_points(region, x_o, rng, n=200, spread=1.6)
    f = region.evaluate(x, x_o)[0]
    inside = region.contains(x, x_o)
    dxi = region_force(region, x, x_o, kl)
    assert np.all(np.maximum(0.0, f[inside]) == 0.0)
    assert np.all(dxi[inside] == 0.0)
    # outside: dxi = grad P_G (eq. 7), so it vanishes only where the active gradients do
    # (the centre of a removed circle: an equilibrium of the paper's own functions)
    grad = region.evaluate(x, x_o)[1]
    active_grad = np.linalg.norm(grad, axis=2) * (f > 0)
    regular = ~inside & np.all((f <= 0) | (active_grad > 1e-3 * size_of(region)), axis=1)
    norm = np.linalg.norm(dxi, axis=1)
    assert np.all(norm[regular] > 0)
    x, dxi, norm, f = x[regular], dxi[regular], norm[regular], f[regular]
    step = 1e-6 * size_of(region)
    moved = x - step * dxi / norm[:, None]
    assert np.all(penalty(region, moved, x_o, kl) < penalty(region, x, x_o, kl))
    before, after = region.distance(x, x_o), region.distance(moved, x_o)
    # distance falls along -dxi where P_G is convex (then grad P . (nearest - x) <= -P < 0), and
    # wherever a single objective is violated and (ring/primitives) its own nearest point counts.
    # The convex argument is about the exact distance: primitives' distance is the largest
    # per-objective distance, a lower bound (documented), which can rise where several are violated
    convex = region.shape != "primitives" and all(o.kind in ("circle_inside", "ellipse", "half_plane")
                                                  for o in region.objectives)
    single = np.sum(f > 0, axis=1) == 1
    if region.shape == "crescent":  # one violated circle: falls unless the nearest point is a horn tip
        tips = boundary_tips(region, x_o)
        tip_dist = np.min(np.linalg.norm(x[:, None] - tips[None], axis=2), axis=1) if len(tips) else np.inf
        single &= before < tip_dist - 1e-9
    must_fall = np.full(len(x), convex) | (single if region.shape in ("ring", "primitives", "crescent") else False)
    assert np.all(after[must_fall] < before[must_fall])


def boundary_tips(region, x_o):
    p = region.params
    r1, r2, o = p["r1"], p["r2"], np.array(p["offset"])
    gap = np.linalg.norm(o)
    if not abs(r1 - r2) < gap < r1 + r2:
        return np.zeros((0, 2))
    along = (gap**2 + r1**2 - r2**2) / (2 * gap)
    h = math.sqrt(r1**2 - along**2)
    u = o / gap
    return np.array([along * u + h * np.array([-u[1], u[0]]), along * u - h * np.array([-u[1], u[0]])]) + x_o


def test_paper_crescent_force_can_push_away_near_a_horn_tip():
    """Documented property of the paper's crescent functions, not of this code: deep inside the
    removed circle, past the horn tips, -dxi points away from the removed circle's centre and the
    robot first moves away from the crescent (it must go round a horn tip)."""
    region = make_region("crescent", r1=1.8, r2=1.1, offset=[-0.8, -0.8])
    x = np.array([[-1.18, -1.15]])
    dxi = region_force(region, x, np.zeros(2))
    moved = x - 1e-6 * dxi / np.linalg.norm(dxi)
    assert region.distance(moved, np.zeros(2))[0] > region.distance(x, np.zeros(2))[0]


# ----------------------------------------------------------------------------- outline, area, box, interior

# a 15-degree tip between half-planes: a corner found within a tolerance on f slides along the edge
SHARP_TIP = make_region("primitives", objectives=[
    dict(kind="half_plane", normal=[1.0, 0.0], point=[1.0, 0.0]),
    dict(kind="half_plane", normal=[-0.13052619222005138, 0.9914448613738105], point=[-0.13052619222005138, 0.9914448613738105]),
    dict(kind="half_plane", normal=[-0.1305261922200525, -0.9914448613738103], point=[-0.1305261922200525, -0.9914448613738103])],
    scale=1.0)
# a small hole on an edge (|grad f| = 2 R = 0.25) of a triangle whose box comes from clipping a huge box
SMALL_HOLE = make_region("primitives", objectives=[
    dict(kind="half_plane", normal=[1.0, 0.0], point=[1.0, 0.0]),
    dict(kind="half_plane", normal=[-0.4999999999999998, 0.8660254037844387], point=[-0.4999999999999998, 0.8660254037844387]),
    dict(kind="half_plane", normal=[-0.5000000000000004, -0.8660254037844384], point=[-0.5000000000000004, -0.8660254037844384]),
    dict(kind="circle_outside", radius=0.125, center=[1.0, 0.0])], scale=1.0)


@FAST
@given(regions(), vec(2.0))
@example(SHARP_TIP, [0.0, 0.0])
@example(SMALL_HOLE, [0.0, 0.0])
def test_outline_lies_on_the_boundary(region, x_o):
    loops = region.outline(x_o, n_points=120)
    assert loops
    size = size_of(region)
    lo, hi = region.bounding_box(x_o)
    for loop in loops:
        assert loop.ndim == 2 and loop.shape[1] == 2 and len(loop) >= 4
        np.testing.assert_allclose(loop[0], loop[-1], atol=1e-12 * size)
        assert np.all(region.distance(loop, x_o) <= 1e-9 * size)
        f, grad, _ = region.evaluate(loop, x_o)
        level = np.abs(f) / np.maximum(np.linalg.norm(grad, axis=2), 1e-300)
        assert np.all(np.min(level, axis=1) <= 1e-7 * size)
        assert np.all(loop >= lo - 1e-9 * size) and np.all(loop <= hi + 1e-9 * size)
        # no chord of the polyline jumps across the region
        assert np.max(np.linalg.norm(np.diff(loop, axis=0), axis=1)) <= 0.5 * size + 1e-9 or region.shape in (
            "rectangle", "square", "triangle", "polygon")


@MEDIUM
@given(regions())
def test_area_box_and_interior_point_against_a_grid(region):
    lo, hi = region.bounding_box([0, 0])
    pad = 0.05 * (hi - lo)
    n = 400
    axes = [np.linspace(a, b, n + 1)[:-1] + (b - a) / (2 * n) for a, b in zip(lo - pad, hi + pad)]
    g = np.stack(np.meshgrid(*axes), -1).reshape(-1, 2)
    inside = region.contains(g, np.zeros(2))
    cell = np.prod((hi - lo + 2 * pad) / n)
    assert region.area() == pytest.approx(inside.sum() * cell, rel=0.03, abs=4 * cell * n)
    # every contained point lies in the box; exact shapes' boxes are tight
    assert np.all(g[inside] >= lo) and np.all(g[inside] <= hi)
    if region.shape != "primitives":
        pts = np.vstack(region.outline(np.zeros(2), 400))
        np.testing.assert_allclose(pts.min(0), lo, atol=2e-3 * size_of(region))
        np.testing.assert_allclose(pts.max(0), hi, atol=2e-3 * size_of(region))
    # interior point: inside, and at least a quarter as deep as the deepest grid point
    p = region.interior_point([0, 0])
    assert region.contains(p[None], np.zeros(2))[0]
    boundary = np.vstack(region.outline(np.zeros(2), 400))
    tree = cKDTree(boundary)
    best = np.max(tree.query(g[inside])[0])
    assert tree.query(p)[0] >= 0.25 * best


def test_known_areas():
    assert make_region("ring", r1=0.8, r2=1.7).area() == pytest.approx(math.pi * (1.7**2 - 0.8**2))
    assert make_region("ellipse", a=2, b=0.5, angle=33).area() == pytest.approx(math.pi)
    assert make_region("rectangle", width=2, height=3, angle=20).area() == pytest.approx(6.0)
    assert make_region("triangle", vertices=[[0, 0], [0, 1], [2, 0]]).area() == pytest.approx(1.0)
    # crescent removing a circle lying wholly inside: a disc with a hole
    assert make_region("crescent", r1=2, r2=0.5, offset=[0.5, 0]).area() == pytest.approx(math.pi * (4 - 0.25))
    assert len(make_region("crescent", r1=2, r2=0.5, offset=[0.5, 0]).outline([0, 0])) == 2
    assert len(make_region("crescent", r1=1.8, r2=1.1, offset=[-0.8, -0.8]).outline([0, 0])) == 1
    assert len(make_region("ring", r1=0.8, r2=1.7).outline([0, 0])) == 2


@FAST
@given(convex_vertices())
def test_primitives_box_of_half_planes_is_the_polygons_vertex_box(vertices):
    """Half-planes through a convex polygon's edges: the box is the vertices' box to rounding
    (not to the rounding of the huge box the intersection is first clipped from)."""
    v = np.array(vertices)
    (ax, ay), (bx, by) = v[1] - v[0], v[2] - v[1]
    if ax * by - ay * bx < 0:  # clockwise
        v = v[::-1]
    edges = np.roll(v, -1, axis=0) - v
    tables = [dict(kind="half_plane", normal=[e[1], -e[0]], point=p.tolist()) for e, p in zip(edges, v)]
    lo, hi = make_region("primitives", objectives=tables).bounding_box([0.0, 0.0])
    size = float(np.max(np.ptp(v, axis=0)))
    np.testing.assert_allclose(lo, v.min(axis=0), rtol=0, atol=1e-13 * size)
    np.testing.assert_allclose(hi, v.max(axis=0), rtol=0, atol=1e-13 * size)


def test_crescent_box_drops_extremes_the_hole_removes():
    lo, hi = make_region("crescent", r1=1.0, r2=1.0, offset=[1.0, 0.0]).bounding_box([1.0, 2.0])
    np.testing.assert_allclose(lo, [0.0, 1.0])
    np.testing.assert_allclose(hi, [1.5, 3.0])  # (2, 2) is removed; the horn tips (1.5, 2 +- 0.87) bound x


# ----------------------------------------------------------------------------- API and parameters

def test_api_shapes_and_immutability():
    region = make_region("ring", r1=0.8, r2=1.7)
    assert isinstance(region, Region) and region.shape == "ring" and region.dim == 2 and region.n_objectives == 2
    assert set(SHAPES) == {"ring", "crescent", "circle", "ellipse", "rectangle", "square", "triangle", "polygon",
                           "primitives"}
    assert region.params == {"r1": 0.8, "r2": 1.7, "center": [0.0, 0.0]}
    region.params["r1"] = 5.0
    assert region.params["r1"] == 0.8
    obj = region.objectives[0]
    assert isinstance(obj, Objective)
    with pytest.raises(AttributeError):
        obj.offset = np.ones(2)
    with pytest.raises(ValueError):
        obj.offset[0] = 1.0
    f, grad, hess = region.evaluate(np.zeros((0, 2)), np.zeros(2))
    assert f.shape == (0, 2) and grad.shape == (0, 2, 2) and hess.shape == (0, 2, 2, 2)
    assert not make_region("square", side=1.0).evaluate(np.zeros((3, 2)), np.zeros(2))[2].flags.writeable
    assert make_region("square", side=2.0, angle=45).params == {"side": 2.0, "angle": 45.0}
    import pickle
    again = pickle.loads(pickle.dumps(region))
    np.testing.assert_array_equal(again.evaluate(np.ones((2, 2)), np.zeros(2))[0], region.evaluate(np.ones((2, 2)), np.zeros(2))[0])


BAD = [
    ("ring", dict(r1=2.0, r2=1.0), "r2"),
    ("ring", dict(r1=1.0, r2=1.0), "r2"),
    ("ring", dict(r1=-1.0, r2=1.0), "r1"),
    ("ring", dict(r1=0.0, r2=1.0), "r1"),
    ("ring", dict(r1=float("nan"), r2=1.0), "r1"),
    ("ring", dict(r1=0.5, r2=float("inf")), "r2"),
    ("ring", dict(r1="0.5", r2=1.0), "r1"),
    ("ring", dict(r1=True, r2=2.0), "r1"),
    ("ring", dict(r1=0.5), "r2"),
    ("ring", dict(r1=0.5, r2=1.0, center=[0, float("nan")]), "center"),
    ("ring", dict(r1=0.5, r2=1.0, center=[0, 0, 0]), "center"),
    ("ring", dict(r1=0.5, r2=1.0, center="0,0"), "center"),
    ("ring", dict(r1=0.5, r2=1.0, centre=[0, 0]), "centre"),
    ("circle", dict(radius=-1.0), "radius"),
    ("circle", dict(radius=None), "radius"),
    ("circle", dict(radius=[1.0]), "radius"),
    ("ellipse", dict(a=1.0, b=0.0), "b"),
    ("ellipse", dict(a=1.0, b=1.0, angle="ten"), "angle"),
    ("rectangle", dict(width=1.0, height=-2.0), "height"),
    ("square", dict(side=float("nan")), "side"),
    ("square", dict(side=1.0, center=[0, 0]), "center"),
    ("crescent", dict(r1=1.0, r2=3.0, offset=[0.5, 0.5]), "r2"),
    ("crescent", dict(r1=1.0, r2=2.0, offset=[1.0, 0.0]), "r2"),
    ("crescent", dict(r1=1.0, r2=0.5, offset=[1.0]), "offset"),
    ("crescent", dict(r1=1.0, r2=0.5), "offset"),
    ("triangle", dict(vertices=[[0, 0], [1, 0]]), "vertices"),
    ("triangle", dict(vertices=[[0, 0], [1, 0], [1, 1], [0, 1]]), "vertices"),
    ("polygon", dict(vertices=[[0, 0], [1, 0]]), "vertices"),
    ("polygon", dict(vertices=[[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]]), "vertices"),   # non-convex
    ("polygon", dict(vertices=[[0, 0], [2, 0], [0, 2], [2, 2]]), "vertices"),             # self-crossing
    ("polygon", dict(vertices=[[0, 0], [1, 1], [2, 2]]), "vertices"),                     # collinear
    ("polygon", dict(vertices=[[0, 0], [1, 0], [1, 0], [0, 1]]), "vertices"),             # repeated
    ("polygon", dict(vertices=[[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0]]), "vertices"),    # non-convex, collinear
    ("polygon", dict(vertices=[[0, 0], [1, float("nan")], [0, 1]]), "vertices"),
    ("polygon", dict(vertices=[[0, 0], [1, "x"], [0, 1]]), "vertices"),
    ("polygon", dict(vertices="square"), "vertices"),
    ("polygon", dict(vertices=[[0, 0], [2, 0], [2, 2], [0, 2], [2, 0], [2, 2]]), "vertices"),  # winds twice-ish
    ("primitives", dict(objectives=[]), "objectives"),
    ("primitives", dict(objectives="circle"), "objectives"),
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0)], scale=0), "scale"),
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0), dict(kind="circle_inside", radius=-1.0)]),
     "objectives[1].radius"),
    ("primitives", dict(objectives=[dict(kind="circle_insid", radius=1.0)]), "objectives[0].kind"),
    ("primitives", dict(objectives=[dict(radius=1.0)]), "objectives[0].kind"),
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0, centre=[0, 0])]), "objectives[0].centre"),
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0), 3]), "objectives[1]"),
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0), dict(kind="half_plane", normal=[0, 0])]),
     "objectives[1].normal"),
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0),
                                    dict(kind="ellipse", a=1.0, b=2.0, angle=float("inf"))]), "objectives[1].angle"),
    ("primitives", dict(objectives=[dict(kind="half_plane", normal=[1, 0]), dict(kind="half_plane", normal=[0, 1])]),
     "objectives"),                                                                      # unbounded
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0),
                                    dict(kind="circle_inside", radius=1.0, center=[3, 0])]), "objectives"),  # disjoint
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0),
                                    dict(kind="half_plane", normal=[1, 0], point=[-2, 0])]), "objectives"),  # cut away
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0), dict(kind="circle_outside", radius=1.5)]),
     "objectives"),                                                                      # hole covers it
    ("primitives", dict(objectives=[dict(kind="circle_inside", radius=1.0)], scael=2), "scael"),
    ("hexagon", dict(), "shape"),
    ("rign", dict(r1=1, r2=2), "shape"),
]


@pytest.mark.parametrize("shape,params,key", BAD, ids=[f"{s}-{k}-{i}" for i, (s, _, k) in enumerate(BAD)])
def test_bad_parameters_name_the_key(shape, params, key):
    with pytest.raises(ParameterError) as info:
        make_region(shape, **params)
    assert info.value.key == key
    assert isinstance(info.value, ValueError)


def test_did_you_mean():
    with pytest.raises(ParameterError, match="did you mean 'center'"):
        make_region("ring", r1=1, r2=2, centre=[0, 0])
    with pytest.raises(ParameterError, match="did you mean 'ring'"):
        make_region("rign", r1=1, r2=2)
    with pytest.raises(ParameterError, match="did you mean 'circle_inside'"):
        make_region("primitives", objectives=[dict(kind="circle_insde", radius=1.0)])
    with pytest.raises(ParameterError) as info:
        make_region("ring", r1=1, r2=2, zzzz=3)
    assert "did you mean" not in str(info.value) and info.value.key == "zzzz"
    with pytest.raises(ParameterError) as info:
        make_region("ring", r1=1, r2=2).outline(np.zeros(2), n_points=2)
    assert info.value.key == "n_points"


def test_good_parameters_of_every_kind_are_accepted():
    import numpy as np_
    region = make_region("ellipse", a=np_.float32(2), b=np_.int64(1), angle=np_.array(30.0), center=np_.array([1.0, 2.0]))
    assert region.params == {"a": 2.0, "b": 1.0, "angle": 30.0, "center": [1.0, 2.0]}
    clockwise = make_region("polygon", vertices=[[0, 0], [0, 1], [1, 1], [1, 0]])
    counter = make_region("polygon", vertices=[[0, 0], [1, 0], [1, 1], [0, 1]])
    x = np.random.default_rng(0).uniform(-1, 2, size=(200, 2))
    np.testing.assert_array_equal(clockwise.contains(x, [0, 0]), counter.contains(x, [0, 0]))
    assert clockwise.contains(np.array([[0.5, 0.5]]), [0, 0])[0]
