"""The native runtime's planar regions and paths (fmu_src/native_model/rf_geometry.c, rf_distance.c, rf_paths.c)
against the Python library they mirror: the objectives of eq. (3) as kernels.quadratic_forms
returns them, Region.distance, Path.__call__ and the validators' one-line messages.

The C files are compiled here into a shared library (gcc, the flags the FMU uses) and
called through ctypes.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from regionform.errors import ParameterError, RegionformError
from regionform.fmi.variables import (MAX_OBJECTIVES, MAX_VERTICES, MAX_WAYPOINTS, PATH_CODES, SHAPE_CODES,
                                      region_and_path)
from regionform.engine.kernels import quadratic_forms
from regionform.motion.path_registry import make_path
from regionform.geometry.shape_registry import make_region
from regionform.scenario.core import load_scenario

REPO = Path(__file__).resolve().parent.parent
SOURCES = REPO / "fmu_src" / "native_model"
C_FILES = ("rf_geometry.c", "rf_distance.c", "rf_paths.c")
FLAGS = ["-O2", "-ffp-contract=off", "-std=c99", "-Wall", "-Wextra", "-Werror"]
WAYPOINTS_CODE = PATH_CODES["waypoints"]

# layout probe: every field offset and struct size, so the ctypes mirrors below are checked
LAYOUT_C = r"""
#include <stddef.h>
#include "rf_geometry.h"
#include "rf_paths.h"
#define F(type, field) offsetof(type, field),
static const size_t layout[] = {
    sizeof(rf_region_params), F(rf_region_params, shape) F(rf_region_params, r1) F(rf_region_params, side)
    F(rf_region_params, center) F(rf_region_params, offset) F(rf_region_params, n_vertices)
    F(rf_region_params, vertex)
    sizeof(rf_region), F(rf_region, n) F(rf_region, offset) F(rf_region, matrix) F(rf_region, linear)
    F(rf_region, constant)
    sizeof(rf_path_params), F(rf_path_params, kind) F(rf_path_params, start) F(rf_path_params, velocity)
    F(rf_path_params, radius) F(rf_path_params, clockwise) F(rf_path_params, n_waypoints)
    F(rf_path_params, waypoint_t) F(rf_path_params, waypoint_y)
    sizeof(rf_path)
};
size_t rf_test_layout(int k) { return layout[k]; }
static const int constants[] = {
    RF_MAX_OBJECTIVES, RF_MAX_VERTICES, RF_MAX_WAYPOINTS,
    RF_SHAPE_RING, RF_SHAPE_CRESCENT, RF_SHAPE_CIRCLE, RF_SHAPE_ELLIPSE, RF_SHAPE_RECTANGLE, RF_SHAPE_SQUARE,
    RF_SHAPE_TRIANGLE, RF_SHAPE_POLYGON,
    RF_PATH_PAPER, RF_PATH_STATIC, RF_PATH_LINE, RF_PATH_CIRCLE, RF_PATH_WAYPOINTS
};
int rf_test_constant(int k) { return constants[k]; }
"""

Vec2 = ctypes.c_double * 2


class RegionParams(ctypes.Structure):
    _fields_ = [("shape", ctypes.c_int)] + [(k, ctypes.c_double) for k in (
        "r1", "r2", "radius", "a", "b", "angle_deg", "width", "height", "side")] + [
        ("center", Vec2), ("offset", Vec2), ("n_vertices", ctypes.c_int), ("vertex", Vec2 * MAX_VERTICES)]


class RegionPublic(ctypes.Structure):
    """The public head of rf_region; the library writes the whole struct into a larger buffer."""
    _fields_ = [("n", ctypes.c_int), ("offset", Vec2 * MAX_OBJECTIVES), ("matrix", (Vec2 * 2) * MAX_OBJECTIVES),
                ("linear", Vec2 * MAX_OBJECTIVES), ("constant", ctypes.c_double * MAX_OBJECTIVES)]


class PathParams(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int), ("start", Vec2), ("position", Vec2), ("velocity", Vec2), ("center", Vec2),
                ("radius", ctypes.c_double), ("period", ctypes.c_double), ("phase_deg", ctypes.c_double),
                ("clockwise", ctypes.c_int), ("n_waypoints", ctypes.c_int),
                ("waypoint_t", ctypes.c_double * MAX_WAYPOINTS), ("waypoint_x", ctypes.c_double * MAX_WAYPOINTS),
                ("waypoint_y", ctypes.c_double * MAX_WAYPOINTS)]


def _ctypes_layout():
    o = lambda s, f: getattr(s, f).offset  # noqa: E731
    R, G, P = RegionParams, RegionPublic, PathParams
    return [ctypes.sizeof(R), o(R, "shape"), o(R, "r1"), o(R, "side"), o(R, "center"), o(R, "offset"),
            o(R, "n_vertices"), o(R, "vertex"),
            None, o(G, "n"), o(G, "offset"), o(G, "matrix"), o(G, "linear"), o(G, "constant"),
            ctypes.sizeof(P), o(P, "kind"), o(P, "start"), o(P, "velocity"), o(P, "radius"), o(P, "clockwise"),
            o(P, "n_waypoints"), o(P, "waypoint_t"), o(P, "waypoint_y"), None]


class Native:
    """The compiled library with Python-shaped calls: regions and paths from scenario keys."""

    def __init__(self, library: Path):
        self.lib = lib = ctypes.CDLL(str(library))
        lib.rf_test_layout.restype = ctypes.c_size_t
        lib.rf_region_build.restype = lib.rf_path_build.restype = ctypes.c_int
        lib.rf_region_distance.restype = lib.rf_region_distance_at.restype = ctypes.c_double
        lib.rf_region_distance.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)]
        lib.rf_region_distance_at.argtypes = [ctypes.c_void_p] + [ctypes.POINTER(ctypes.c_double)] * 2
        lib.rf_path_sample.argtypes = [ctypes.c_void_p, ctypes.c_double] + [ctypes.POINTER(ctypes.c_double)] * 3
        self.layout = [lib.rf_test_layout(k) for k in range(len(_ctypes_layout()))]
        self.region_size, self.path_size = self.layout[8], self.layout[-1]

    def region(self, shape: str, **params):
        """(the built rf_region buffer, its public fields) or raise ValueError(message)."""
        p = RegionParams(shape=SHAPE_CODES.get(shape, 99))
        for key in ("r1", "r2", "radius", "a", "b", "width", "height", "side"):
            if key in params:
                setattr(p, key, params[key])
        p.angle_deg = params.get("angle", 0.0)
        p.center[:] = params.get("center", (0.0, 0.0))
        p.offset[:] = params.get("offset", (0.0, 0.0))
        vertices = params.get("vertices", [])
        p.n_vertices = len(vertices)
        for k, vertex in enumerate(vertices[:MAX_VERTICES]):
            p.vertex[k][:] = vertex
        buffer = ctypes.create_string_buffer(self.region_size)
        err = ctypes.create_string_buffer(512)
        if self.lib.rf_region_build(buffer, ctypes.byref(p), err, len(err)) != 0:
            raise ValueError(err.value.decode())
        assert err.value == b""
        return buffer, RegionPublic.from_buffer(buffer)

    def distance(self, region_buffer, points) -> np.ndarray:
        return np.array([self.lib.rf_region_distance(region_buffer, Vec2(*d)) for d in points])

    def distance_at(self, region_buffer, points, x_o) -> np.ndarray:
        return np.array([self.lib.rf_region_distance_at(region_buffer, Vec2(*x), Vec2(*x_o)) for x in points])

    def path(self, kind: str, **params):
        p = PathParams(kind=PATH_CODES.get(kind, 99))
        for key in ("start", "position", "velocity", "center"):
            if key in params:
                getattr(p, key)[:] = params[key]
        for key in ("radius", "period"):
            if key in params:
                setattr(p, key, params[key])
        p.phase_deg = params.get("phase", 0.0)
        p.clockwise = int(bool(params.get("clockwise", False)))
        if kind == "waypoints":
            points, times = params["points"], params["times"]
            p.n_waypoints = len(points)
            for k, ((x, y), t) in enumerate(zip(points[:MAX_WAYPOINTS], times)):
                p.waypoint_t[k], p.waypoint_x[k], p.waypoint_y[k] = t, x, y
        buffer = ctypes.create_string_buffer(self.path_size)
        err = ctypes.create_string_buffer(2048)
        if self.lib.rf_path_build(buffer, ctypes.byref(p), err, len(err)) != 0:
            raise ValueError(err.value.decode())
        return buffer

    def sample(self, path_buffer, t: float):
        pos, vel, acc = Vec2(), Vec2(), Vec2()
        self.lib.rf_path_sample(path_buffer, t, pos, vel, acc)
        return np.array(pos[:]), np.array(vel[:]), np.array(acc[:])


@pytest.fixture(scope="module")
def native(tmp_path_factory):
    folder = tmp_path_factory.mktemp("native_geometry")
    (folder / "layout.c").write_text(LAYOUT_C)
    library = folder / "librf_geometry.so"
    command = ["gcc", *FLAGS, "-shared", "-fPIC", f"-I{SOURCES}", "-o", str(library),
               *[str(SOURCES / f) for f in C_FILES], str(folder / "layout.c"), "-lm"]
    build = subprocess.run(command, capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    assert build.stderr == "", build.stderr  # warning-free (and -Werror)
    return Native(library)


def test_header_constants_are_the_fmu_variable_tables(native):
    shapes = ("ring", "crescent", "circle", "ellipse", "rectangle", "square", "triangle", "polygon")
    kinds = ("paper", "static", "line", "circle", "waypoints")
    expected = [MAX_OBJECTIVES, MAX_VERTICES, MAX_WAYPOINTS] + [SHAPE_CODES[s] for s in shapes] + [PATH_CODES[k] for k in kinds]
    assert sorted(shapes) == sorted(SHAPE_CODES) and sorted(kinds) == sorted(PATH_CODES)
    assert [native.lib.rf_test_constant(k) for k in range(len(expected))] == expected


def test_ctypes_mirrors_match_the_c_layout(native):
    expected = _ctypes_layout()
    assert [c for c, e in zip(native.layout, expected) if e is not None] == [e for e in expected if e is not None]


# ----------------------------------------------------------------------------- regions

EXAMPLES = [
    ("ring", dict(r1=0.8, r2=1.7)),
    ("ring", dict(r1=0.3, r2=2.25, center=[0.4, -1.1])),
    ("crescent", dict(r1=1.8, r2=1.1, offset=[-0.8, -0.8])),
    ("crescent", dict(r1=1.0, r2=0.5, offset=[0.0, 0.0])),
    ("crescent", dict(r1=1.0, r2=2.5, offset=[2.0, 1.0])),
    ("crescent", dict(r1=1.0, r2=0.2, offset=[3.0, 0.0])),   # hole outside the disc: no crossings
    ("circle", dict(radius=1.3)),
    ("circle", dict(radius=0.7, center=[-2.0, 0.25])),
    ("ellipse", dict(a=3.0, b=2.0, angle=30.0)),
    ("ellipse", dict(a=0.5, b=2.5, angle=-117.0, center=[1.0, 2.0])),
    ("ellipse", dict(a=1.5, b=1.5)),
    ("rectangle", dict(width=4.0, height=1.5)),
    ("rectangle", dict(width=2.0, height=3.5, angle=22.5, center=[0.3, -0.7])),
    ("square", dict(side=4.5)),
    ("square", dict(side=1.25, angle=-60.0)),
    ("triangle", dict(vertices=[[-3.25, -1.876], [3.25, -1.876], [0.0, 3.753]])),
    ("triangle", dict(vertices=[[0.0, 3.0], [1.0, -1.0], [-2.0, 0.5]])),     # clockwise: reversed
    ("polygon", dict(vertices=[[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(8)])),
    ("polygon", dict(vertices=[[0.0, 0.0], [2.0, -0.5], [3.0, 1.0], [1.0, 2.5], [-0.5, 1.5]])),
    # 8 vertices whose area sum numpy rounds pairwise, not left to right
    ("polygon", dict(vertices=[[1.514, 1.806], [0.0, 2.161], [-2.22, 1.882], [-2.87, 1.414], [-2.084, 0.451],
                               [-2.018, 0.429], [-1.441, 0.29], [-1.325, 0.271]])),
]


def _numpy_fuses_multiply_adds() -> bool:
    """Whether numpy's BLAS sums the products of a matmul with fused multiply-adds, as the C
    code assumes (fma()); the exact comparisons below hold only then, else to round-off."""
    x = np.array([[1.0, 1.0 + 2.0**-30]] * 4)
    m = np.array([[-1.0, 0.0], [1.0 - 2.0**-30, 0.0]])
    return float((x @ m)[0, 0]) != 0.0  # -1 + (1 + e)(1 - e) = -e^2: lost unless fused


NUMPY_FUSES = _numpy_fuses_multiply_adds()


def _assert_same_objectives(public, region):
    offsets, matrices, linear, constants = quadratic_forms(region)
    n = public.n
    assert n == len(constants) == region.n_objectives
    got = [np.array([[public.offset[l][i] for i in range(2)] for l in range(n)]),
           np.array([[[public.matrix[l][i][j] for j in range(2)] for i in range(2)] for l in range(n)]),
           np.array([[public.linear[l][i] for i in range(2)] for l in range(n)]),
           np.array([public.constant[l] for l in range(n)])]
    for name, c_value, py_value in zip(("offset", "matrix", "linear", "constant"), got,
                                       (offsets, matrices, linear, constants)):
        if NUMPY_FUSES:
            np.testing.assert_array_equal(c_value, py_value, err_msg=name)
        else:
            np.testing.assert_allclose(c_value, py_value, rtol=1e-13, atol=1e-15, err_msg=name)


def _probe_points(region, rng, count=400):
    """(points off the outline, points exactly on it): on the outline "inside" is a matter of
    round-off, which numpy's BLAS (fused multiply-adds) and the C code may settle differently."""
    lo, hi = region.bounding_box(np.zeros(2))
    margin = 0.5 * float(np.max(hi - lo)) + 0.1
    points = rng.uniform(lo - margin, hi + margin, size=(count, 2))
    outline = np.vstack(region.outline(np.zeros(2), 64))
    near = outline + rng.normal(scale=1e-3 * margin, size=outline.shape)  # where the nearest piece switches
    return np.vstack([points, near, [region.interior_point(np.zeros(2))], lo - 1e-3, hi + 1e-3]), outline


def _assert_same_distance(native, buffer, region, probes, x_o=(0.0, 0.0)):
    x_o = np.asarray(x_o, dtype=float)
    for k, points in enumerate(probes):
        expected = region.distance(points + x_o, x_o)
        got = native.distance_at(buffer, points + x_o, x_o)
        # atol: numpy runs the ellipse's Newton iteration until every point of the batch has
        # converged to |step| <= 1e-15 (t + a^2 + b^2), the C code per point; both are exact to
        # ~1e-15 of the region's size, which is a larger relative error for tiny distances
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-13 * (1.0 + float(np.max(np.abs(points)))))
        if k == 0 or NUMPY_FUSES:  # on the outline, inside is settled by round-off
            assert np.array_equal(got == 0.0, expected == 0.0)
            if not x_o.any():
                np.testing.assert_array_equal(native.distance(buffer, points) == 0.0, expected == 0.0)
        assert np.all(got >= 0.0) and np.all(np.isfinite(got))


@pytest.mark.parametrize("shape, params", EXAMPLES, ids=[f"{s}{i}" for i, (s, _) in enumerate(EXAMPLES)])
def test_objectives_and_distance_match_python(native, shape, params):
    region = make_region(shape, **params)
    buffer, public = native.region(shape, **params)
    _assert_same_objectives(public, region)
    _assert_same_distance(native, buffer, region, _probe_points(region, np.random.default_rng(7)))


def test_circles_and_polygons_objectives_are_bit_for_bit(native):
    """Shapes without a rotation or dot product in their objectives agree exactly."""
    for shape, params in EXAMPLES:
        if shape in ("ring", "crescent", "circle") or (shape == "rectangle" and "angle" not in params):
            region = make_region(shape, **params)
            public = native.region(shape, **params)[1]
            offsets, matrices, linear, constants = quadratic_forms(region)
            for l in range(public.n):
                assert public.constant[l] == constants[l] and list(public.linear[l]) == list(linear[l])
                assert [list(row) for row in public.matrix[l]] == matrices[l].tolist()
                assert list(public.offset[l]) == offsets[l].tolist()


def test_crescent_horn_tips_are_the_nearest_points(native):
    """Beyond a horn tip of the crescent the nearest point is the circles' crossing."""
    params = dict(r1=1.8, r2=1.1, offset=[-0.8, -0.8])
    region = make_region("crescent", **params)
    buffer = native.region("crescent", **params)[0]
    tip = region._geometry.crossings[0]
    direction = tip - np.array(params["offset"])  # outward from the removed circle, into the hole side
    direction /= np.linalg.norm(direction)
    points = tip - 0.3 * direction[None] + np.array([[0.0, 0.0], [0.05, -0.05], [-0.05, 0.05]])
    got = native.distance(buffer, points)
    np.testing.assert_allclose(got, region.distance(points, np.zeros(2)), rtol=1e-12)
    np.testing.assert_allclose(got[0], np.linalg.norm(points[0] - tip), rtol=1e-12)
    assert got[0] > 0
    # at either circle's center every direction is radial: both sides fall back to (1, 0)
    centers = np.array([[0.0, 0.0], params["offset"]])
    np.testing.assert_array_equal(native.distance(buffer, centers), region.distance(centers, np.zeros(2)))


def _planar_scenarios():
    found = []
    for file in sorted(glob.glob(str(REPO / "scenarios" / "*.toml"))):
        scenario = load_scenario(file)
        if scenario.region.dim == 2:
            found.append(pytest.param(scenario, id=Path(file).stem))
    return found


@pytest.mark.parametrize("scenario", _planar_scenarios())
def test_every_shipped_planar_scenario(native, scenario):
    """Its region (objectives, distance along its path) and its path, as the FMU would get them."""
    region = scenario.region
    params = {k: v for k, v in scenario.raw["region"].items() if k not in ("shape", "rotation", "scale")}
    buffer, public = native.region(region.shape, **params)
    _assert_same_objectives(public, region)
    rng = np.random.default_rng(3)
    path = scenario.path
    path_params = dict(path.params)
    if path.kind == "waypoints":
        path_params = dict(points=path_params["points"], times=list(path.knot_times))
    native_path = native.path(path.kind, **path_params)
    for t in np.linspace(-1.0, scenario.stop_time + 1.0, 9):
        x_o = path(t)[0]
        _assert_same_distance(native, buffer, region, _probe_points(region, rng, 100), x_o)
    _assert_same_path(native, native_path, path, scenario.stop_time)


def _finite(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def _regions(draw):
    shape = draw(st.sampled_from(sorted(SHAPE_CODES)))
    length, center = _finite(0.05, 20.0), st.lists(_finite(-10, 10), min_size=2, max_size=2)
    angle = _finite(-720.0, 720.0)
    if shape == "ring":
        r1 = draw(length)
        params = dict(r1=r1, r2=r1 * draw(_finite(1.01, 5.0)), center=draw(center))
    elif shape == "crescent":
        r1 = draw(length)
        offset = draw(center)
        r2 = draw(_finite(0.01, 0.99)) * (math.hypot(*offset) + r1)
        params = dict(r1=r1, r2=r2, offset=offset)
    elif shape == "circle":
        params = dict(radius=draw(length), center=draw(center))
    elif shape == "ellipse":
        params = dict(a=draw(length), b=draw(length), angle=draw(angle), center=draw(center))
    elif shape == "rectangle":
        params = dict(width=draw(length), height=draw(length), angle=draw(angle), center=draw(center))
    elif shape == "square":
        params = dict(side=draw(length), angle=draw(angle))
    else:  # a convex polygon: sorted angles on an ellipse, then turned and shifted
        count = 3 if shape == "triangle" else draw(st.integers(3, MAX_VERTICES))
        turns = sorted(draw(st.lists(_finite(0.0, 2 * math.pi), min_size=count, max_size=count, unique=True)))
        a, b, shift = draw(length), draw(length), draw(center)
        vertices = [[shift[0] + a * math.cos(t), shift[1] + b * math.sin(t)] for t in turns]
        if draw(st.booleans()):
            vertices.reverse()
        params = dict(vertices=vertices)
    try:
        make_region(shape, **params)
    except ParameterError:  # e.g. nearly collinear random vertices: covered by the message test
        assume(False)
    return shape, params


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_regions(), st.integers(0, 2**32 - 1))
def test_random_regions_match_python(native, shape_params, seed):
    shape, params = shape_params
    region = make_region(shape, **params)
    buffer, public = native.region(shape, **params)
    _assert_same_objectives(public, region)
    _assert_same_distance(native, buffer, region, _probe_points(region, np.random.default_rng(seed), 100))


BAD_REGIONS = [
    ("ring", dict(r1=0.8, r2=0.5)),
    ("ring", dict(r1=-1.0, r2=0.5)),
    ("ring", dict(r1=1.0, r2=float("inf"))),
    ("ring", dict(r1=1.0, r2=2.0, center=[0.0, float("nan")])),
    ("crescent", dict(r1=1.0, r2=2.0, offset=[0.5, -0.25])),
    ("crescent", dict(r1=1.0, r2=0.0, offset=[0.5, 0.0])),
    ("circle", dict(radius=0.0)),
    ("ellipse", dict(a=1.0, b=-2.0)),
    ("ellipse", dict(a=1.0, b=2.0, angle=float("nan"))),
    ("rectangle", dict(width=1.0, height=0.0)),
    ("rectangle", dict(width=1.0, height=1.0, center=[float("-inf"), 0.0])),
    ("square", dict(side=-3.0)),
    ("square", dict(side=1.0, angle=float("inf"))),
    ("triangle", dict(vertices=[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])),
    ("triangle", dict(vertices=[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])),
    ("triangle", dict(vertices=[[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])),
    ("triangle", dict(vertices=[[0.0, 0.0], [1.0, float("nan")], [0.0, 1.0]])),
    ("polygon", dict(vertices=[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])),
    ("polygon", dict(vertices=[[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [2.0, 2.0], [0.0, 2.0]])),
    ("polygon", dict(vertices=[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])),
]


@pytest.mark.parametrize("shape, params", BAD_REGIONS, ids=[f"{s}{i}" for i, (s, _) in enumerate(BAD_REGIONS)])
def test_bad_region_gives_the_validators_message(native, shape, params):
    _assert_same_message("region", make_region, native.region, shape, params)


def _assert_same_message(section, python_factory, native_factory, name, params):
    """The C message is the scenario checker's: "<section>.<key>: <ParameterError message>"."""
    with pytest.raises(ParameterError) as python:
        python_factory(name, **params)
    with pytest.raises(ValueError) as c_error:
        native_factory(name, **params)
    assert str(c_error.value) == f"{section}.{python.value.key}: {python.value.message}"
    assert "\n" not in str(c_error.value)


def _fmu_message(values) -> str:
    """What the Python FMU says of these region.* / path.* parameter values."""
    defaults = {"region.shape": SHAPE_CODES["circle"], "region.radius": 1.0, "region.center_x": 0.0,
                "region.center_y": 0.0, "path.kind": PATH_CODES["static"], "path.position_x": 0.0,
                "path.position_y": 0.0}
    with pytest.raises(RegionformError) as python:
        region_and_path({**defaults, **values})
    return str(python.value)


def test_bad_region_codes_and_vertex_counts_name_the_fmu_parameter(native):
    with pytest.raises(ValueError) as c_error:
        native.region("primitives")
    assert str(c_error.value) == _fmu_message({"region.shape": 99})
    for count in (2, MAX_VERTICES + 1):
        vertices = [[math.cos(k), math.sin(k)] for k in range(count)]
        with pytest.raises(ValueError) as c_error:
            native.region("polygon", vertices=vertices)
        assert str(c_error.value) == _fmu_message({"region.shape": SHAPE_CODES["polygon"], "region.n_vertices": count})


# ----------------------------------------------------------------------------- paths

def _assert_same_path(native, buffer, path, stop_time, count=241):
    knots = getattr(path, "knot_times", ())
    times = np.concatenate([np.linspace(-1.0, stop_time + 1.0, count), knots, np.nextafter(knots, np.inf),
                            np.nextafter(knots, -np.inf)])
    for t in times:
        for c_value, py_value in zip(native.sample(buffer, float(t)), path(float(t))):
            np.testing.assert_allclose(c_value, py_value, rtol=1e-12, atol=1e-12, err_msg=f"t = {t}")


PATHS = [
    ("paper", dict()),
    ("paper", dict(start=[1.5, -2.0])),
    ("static", dict(position=[0.25, 3.0])),
    ("line", dict(start=[1.0, 1.0], velocity=[0.3, -0.1])),
    ("circle", dict(center=[0.0, 1.0], radius=3.0, period=40.0)),
    ("circle", dict(center=[2.0, -1.0], radius=0.5, period=7.5, phase=135.0, clockwise=True)),
    ("waypoints", dict(points=[[0.0, 0.0], [3.0, 2.0], [6.0, 0.0], [9.0, 2.0]], times=[0.0, 5.0, 10.0, 15.0])),
    ("waypoints", dict(points=[[1.0, 2.0], [-1.0, 0.5]], times=[0.5, 0.75])),
    ("waypoints", dict(points=[[0.0, 0.0], [1.0, 5.0], [1.0, -3.0]], times=[-2.0, 0.1, 9.0])),
]


@pytest.mark.parametrize("kind, params", PATHS, ids=[f"{k}{i}" for i, (k, _) in enumerate(PATHS)])
def test_paths_match_python(native, kind, params):
    path = make_path(kind, **params)
    stop = 20.0 if kind != "waypoints" else params["times"][-1]
    _assert_same_path(native, native.path(kind, **params), path, stop)


@settings(max_examples=100, deadline=None)
@given(st.integers(2, MAX_WAYPOINTS).flatmap(lambda n: st.tuples(
    st.lists(st.tuples(_finite(-50, 50), _finite(-50, 50)), min_size=n, max_size=n),
    st.lists(_finite(0.01, 20.0), min_size=n - 1, max_size=n - 1), _finite(-10.0, 10.0))))
def test_random_waypoint_splines_match_scipy(native, drawn):
    """Gaps above 1 s make LAPACK's tridiagonal solver swap rows: mirrored too."""
    points, gaps, start = drawn
    times = list(start + np.concatenate([[0.0], np.cumsum(gaps)]))
    path = make_path("waypoints", points=[list(p) for p in points], times=times)
    _assert_same_path(native, native.path("waypoints", points=points, times=times), path, times[-1], count=60)


def test_waypoints_are_held_with_zero_velocity_at_the_ends(native):
    buffer = native.path("waypoints", points=[[1.0, 2.0], [4.0, -1.0], [0.0, 0.0]], times=[1.0, 2.0, 4.0])
    for t, point in ((-5.0, [1.0, 2.0]), (1.0, [1.0, 2.0]), (4.0, [0.0, 0.0]), (100.0, [0.0, 0.0])):
        pos, vel, acc = native.sample(buffer, t)
        assert pos.tolist() == point and vel.tolist() == [0.0, 0.0] and acc.tolist() == [0.0, 0.0]
    assert np.all(np.isnan(native.sample(buffer, float("nan"))[0]))


BAD_PATHS = [
    ("paper", dict(start=[0.0, float("nan")])),
    ("static", dict(position=[float("inf"), 0.0])),
    ("line", dict(start=[0.0, 0.0], velocity=[float("nan"), 1.0])),
    ("circle", dict(center=[0.0, 0.0], radius=-1.0, period=10.0)),
    ("circle", dict(center=[0.0, 0.0], radius=1.0, period=0.0)),
    ("circle", dict(center=[0.0, 0.0], radius=1.0, period=10.0, phase=float("inf"))),
    ("waypoints", dict(points=[[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]], times=[0.0, 1.0, 1.0])),
    ("waypoints", dict(points=[[0.0, 0.0], [1.0, 1.0]], times=[2.0, 1.5])),
    ("waypoints", dict(points=[[0.0, 0.0], [1.0, float("nan")]], times=[0.0, 1.0])),
    ("waypoints", dict(points=[[0.0, 0.0], [1.0, 1.0]], times=[0.0, float("inf")])),
]


@pytest.mark.parametrize("kind, params", BAD_PATHS, ids=[f"{k}{i}" for i, (k, _) in enumerate(BAD_PATHS)])
def test_bad_path_gives_the_validators_message(native, kind, params):
    _assert_same_message("path", make_path, native.path, kind, params)


def test_bad_path_codes_and_waypoint_counts_name_the_fmu_parameter(native):
    with pytest.raises(ValueError) as c_error:
        native.path("helix")
    assert str(c_error.value) == _fmu_message({"path.kind": 99})
    for count in (1, MAX_WAYPOINTS + 1):
        with pytest.raises(ValueError) as c_error:
            native.path("waypoints", points=[[float(k), 0.0] for k in range(count)], times=list(range(count)))
        assert str(c_error.value) == _fmu_message({"path.kind": WAYPOINTS_CODE, "path.n_waypoints": count})


# ----------------------------------------------------------------------------- Windows build

MINGW = "x86_64-w64-mingw32-gcc"


def test_sources_compile_warning_free_for_windows(tmp_path):
    """The FMU's win64 binary is cross-compiled with MinGW (CI installs gcc-mingw-w64-x86-64)."""
    compiler = shutil.which(MINGW)
    if compiler is None:
        assert not os.environ.get("CI"), f"{MINGW} is missing; CI must install Debian's gcc-mingw-w64-x86-64"
        pytest.skip(f"{MINGW} is not installed (Debian: gcc-mingw-w64-x86-64)")
    for name in C_FILES:
        build = subprocess.run([compiler, *FLAGS, "-c", "-o", str(tmp_path / (name + ".o")), str(SOURCES / name)],
                               capture_output=True, text=True)
        assert build.returncode == 0 and build.stderr == "", build.stderr
