"""3-D swarms (issue 8, item 3; docs/three_d.md): shapes, paths, starts, engine, FMU.

Independent computations throughout: finite differences for gradients and Hessians, dense
boundary samples (built here, from scipy's rotation convention) for distances, a planar run
for the 3-D controller, the in-process engine for the FMU.
"""

from __future__ import annotations

import glob
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from regionform.robots.robot_registry import make_model
from regionform.errors import ParameterError, ScenarioError
from regionform.sim.master import simulate
from regionform.motion.path_registry import make_path
from regionform.geometry.shape_registry import SHAPES_3D, make_region
from regionform.geometry.regions3d import projected_outline
from regionform.scenario.core import load_scenario, parse_scenario

ORIGIN = np.zeros(3)
lengths = st.floats(0.3, 2.5)
angles = st.floats(-180.0, 180.0)


@st.composite
def shapes_3d(draw):
    shape = draw(st.sampled_from(SHAPES_3D))
    center = draw(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
    if shape == "sphere":
        params = dict(radius=draw(lengths))
    elif shape == "spherical_shell":
        r1 = draw(st.floats(0.2, 1.5))
        params = dict(r1=r1, r2=r1 + draw(st.floats(0.2, 1.5)))
    elif shape == "ellipsoid":
        params = dict(a=draw(lengths), b=draw(lengths), c=draw(lengths), yaw=draw(angles), pitch=draw(angles),
                      roll=draw(angles))
    elif shape == "box":
        params = dict(width=draw(lengths), depth=draw(lengths), height=draw(lengths), yaw=draw(angles),
                      pitch=draw(angles), roll=draw(angles))
    else:
        params = dict(radius=draw(lengths), height=draw(lengths))
    return shape, dict(params, center=center)


def world_rotation(params) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): scipy's intrinsic z-y-x Euler angles."""
    return Rotation.from_euler("ZYX", [params.get(k, 0.0) for k in ("yaw", "pitch", "roll")], degrees=True).as_matrix()


def boundary_samples(shape, p, n=120):
    """Dense points on the boundary of the region, from the shape's definition (not the module)."""
    center = np.asarray(p["center"])
    u, v = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n), indexing="ij")
    unit = np.stack([np.sin(u) * np.cos(v), np.sin(u) * np.sin(v), np.cos(u)], axis=-1).reshape(-1, 3)
    if shape == "sphere":
        return center + p["radius"] * unit
    if shape == "spherical_shell":
        return center + np.vstack([p["r1"] * unit, p["r2"] * unit])
    if shape == "ellipsoid":
        return center + (unit * [p["a"], p["b"], p["c"]]) @ world_rotation(p).T
    g = np.linspace(-1, 1, n)
    a, b = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    if shape == "box":
        half = 0.5 * np.array([p["width"], p["depth"], p["height"]])
        faces = []
        for axis in range(3):
            for side in (-1.0, 1.0):
                face = np.insert(np.stack([a, b], axis=1), axis, side, axis=1)
                faces.append(face)
        return center + (np.vstack(faces) * half) @ world_rotation(p).T
    radius, half_h = p["radius"], 0.5 * p["height"]
    phi = np.linspace(0, 2 * np.pi, 4 * n)
    zz = np.linspace(-half_h, half_h, n)
    P, Z = (x.ravel() for x in np.meshgrid(phi, zz, indexing="ij"))
    side = np.stack([radius * np.cos(P), radius * np.sin(P), Z], axis=1)
    rr, pp = (x.ravel() for x in np.meshgrid(np.linspace(0, radius, n), phi, indexing="ij"))
    disc = np.stack([rr * np.cos(pp), rr * np.sin(pp), np.zeros_like(rr)], axis=1)
    return center + np.vstack([side, disc + [0, 0, half_h], disc - [0, 0, half_h]])


def inside_reference(shape, p, x) -> np.ndarray:
    d = x - np.asarray(p["center"])
    r = np.linalg.norm(d, axis=1)
    if shape == "sphere":
        return r <= p["radius"]
    if shape == "spherical_shell":
        return (r >= p["r1"]) & (r <= p["r2"])
    body = d @ world_rotation(p)
    if shape == "ellipsoid":
        return np.sum((body / [p["a"], p["b"], p["c"]]) ** 2, axis=1) <= 1.0
    if shape == "box":
        return np.all(np.abs(body) <= 0.5 * np.array([p["width"], p["depth"], p["height"]]), axis=1)
    return (np.hypot(d[:, 0], d[:, 1]) <= p["radius"]) & (np.abs(d[:, 2]) <= 0.5 * p["height"])


# ----------------------------------------------------------------------------- shapes

@settings(max_examples=60, deadline=None)
@given(shapes_3d(), st.integers(0, 2**32 - 1))
def test_gradients_and_hessians_match_finite_differences(spec, seed):
    shape, params = spec
    region = make_region(shape, **params)
    x_o = np.array([0.3, -0.2, 0.5])
    x = np.random.default_rng(seed).normal(scale=1.5, size=(6, 3)) + x_o
    f, grad, hess = region.evaluate(x, x_o)
    h = 1e-5
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        fp, gp, _ = region.evaluate(x + step, x_o)
        fm, gm, _ = region.evaluate(x - step, x_o)
        np.testing.assert_allclose((fp - fm) / (2 * h), grad[:, :, k], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose((gp - gm) / (2 * h), hess[:, :, :, k], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(hess, np.swapaxes(hess, 2, 3))  # symmetric


@settings(max_examples=25, deadline=None)
@given(shapes_3d(), st.integers(0, 2**32 - 1))
def test_distance_is_exact_against_brute_force(spec, seed):
    shape, params = spec
    region = make_region(shape, **params)
    x = np.random.default_rng(seed).uniform(-4, 4, size=(300, 3))
    inside = region.contains(x, ORIGIN)
    np.testing.assert_array_equal(inside, inside_reference(shape, params, x))
    distance = region.distance(x, ORIGIN)
    assert np.all(distance[inside] == 0) and np.all(distance[~inside] > 0)
    samples = boundary_samples(shape, params)
    brute = cKDTree(samples).query(x[~inside])[0]
    gap = cKDTree(samples).query(samples, k=2)[0][:, 1].max()  # the sampling's resolution
    exact = distance[~inside]
    assert np.all(exact <= brute + 1e-9)   # no boundary point is nearer than the exact distance
    assert np.all(brute - exact <= gap)    # and the samples come as near as their resolution allows


@settings(max_examples=30, deadline=None)
@given(shapes_3d())
def test_volume_bounds_and_interior_point(spec):
    shape, params = spec
    region = make_region(shape, **params)
    lo, hi = region.bounding_box(ORIGIN)
    n = 48
    axes = [lo[k] + (hi[k] - lo[k]) * (np.arange(n) + 0.5) / n for k in range(3)]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    counted = np.mean(inside_reference(shape, params, cells)) * np.prod(hi - lo)
    assert abs(region.area() - counted) <= 0.05 * region.area()  # area() of a 3-D shape is its volume
    samples = boundary_samples(shape, params, 40)
    assert np.all(samples >= lo - 1e-9) and np.all(samples <= hi + 1e-9)
    assert np.all(samples.min(axis=0) <= lo + 0.05 * (hi - lo)) and np.all(samples.max(axis=0) >= hi - 0.05 * (hi - lo))
    assert region.contains(region.interior_point(ORIGIN)[None], ORIGIN)[0]


@settings(max_examples=15, deadline=None)
@given(shapes_3d())
def test_wireframe_lies_on_the_boundary_and_silhouettes_bound_the_projection(spec):
    shape, params = spec
    region = make_region(shape, **params)
    x_o = np.array([1.0, 2.0, -1.0])
    for line in region.outline(x_o, 64):
        assert line.shape[1] == 3
        assert np.all(region.distance(line, x_o) <= 1e-9)  # on the region
        f = region.evaluate(line, x_o)[0]
        assert np.all(np.max(f, axis=1) >= -1e-9 * max(1.0, np.abs(f).max()))  # on its boundary
    samples = boundary_samples(shape, params, 40) + x_o
    for axes in ((0, 1), (0, 2), (1, 2)):
        loop = projected_outline(region, x_o, axes)[0]
        assert np.allclose(loop[0], loop[-1])
        # every projected boundary sample lies inside the silhouette, which is not much larger
        span = np.ptp(samples[:, list(axes)], axis=0)
        assert np.allclose(np.ptp(loop, axis=0), span, rtol=0.02, atol=1e-6)
        edges = np.diff(loop, axis=0)
        rel = samples[:, None, list(axes)] - loop[None, :-1]
        cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
        assert np.all(cross >= -1e-3 * span.max() * np.linalg.norm(edges, axis=1))


def test_ellipsoid_silhouette_is_the_projected_ellipse():
    p = dict(a=2.0, b=1.0, c=0.5, yaw=30.0, pitch=20.0, roll=10.0, center=[0.0, 0.0, 0.0])
    region = make_region("ellipsoid", **p)
    rot = world_rotation(p)
    inverse = rot @ np.diag([4.0, 1.0, 0.25]) @ rot.T  # Q^-1 of x^T Q x <= 1
    for axes in ((0, 1), (0, 2)):
        loop = projected_outline(region, ORIGIN, axes, n_points=20000)[0]
        shadow = np.linalg.inv(inverse[np.ix_(axes, axes)])  # the projected ellipse's matrix
        np.testing.assert_allclose(np.einsum("ni,ij,nj->n", loop, shadow, loop), 1.0, atol=2e-3)


def test_scaling_matches_the_planar_shapes_and_bad_keys_are_named():
    x = np.array([[0.3, 0.4, 1.2]])
    f = make_region("ellipsoid", a=1.0, b=1.0, c=1.0).evaluate(x, ORIGIN)[0]
    np.testing.assert_allclose(f, make_region("sphere", radius=1.0).evaluate(x, ORIGIN)[0])
    with pytest.raises(ParameterError) as err:
        make_region("sphere", radus=1.0)
    assert err.value.key == "radus" and "radius" in str(err.value)
    for shape, params, key in [("spherical_shell", dict(r1=2.0, r2=1.0), "r2"), ("ellipsoid", dict(a=1, b=-1, c=1), "b"),
                               ("box", dict(width=1, depth=1, height=1, center=[0, 0]), "center"),
                               ("cylinder", dict(radius=1.0, height=float("nan")), "height"),
                               ("spheer", dict(radius=1.0), "shape")]:
        with pytest.raises(ParameterError) as err:
            make_region(shape, **params)
        assert err.value.key == key
    with pytest.raises(ParameterError, match="did you mean 'sphere'"):
        make_region("spheer", radius=1.0)


# ----------------------------------------------------------------------------- paths

@settings(max_examples=50, deadline=None)
@given(st.floats(0.1, 3.0), st.floats(1.0, 40.0), st.floats(-1.0, 1.0), angles, st.booleans(), st.floats(0.0, 20.0))
def test_helix_derivatives_match_finite_differences(radius, period, climb, phase, clockwise, t):
    path = make_path("helix", dim=3, center=[1.0, -2.0, 0.5], radius=radius, period=period, climb=climb, phase=phase,
                     clockwise=clockwise)
    h = 1e-5
    x, v, a = path(t)
    np.testing.assert_allclose((path(t + h)[0] - path(t - h)[0]) / (2 * h), v, atol=1e-6)
    np.testing.assert_allclose((path(t + h)[1] - path(t - h)[1]) / (2 * h), a, atol=1e-6)
    np.testing.assert_allclose(np.hypot(*(x[:2] - [1.0, -2.0])), radius)
    assert x[2] == pytest.approx(0.5 + climb * t)
    sampled = path.sample(np.array([t, t]))
    for got, want in zip(sampled, (x, v, a)):
        np.testing.assert_allclose(got, [want, want], rtol=1e-12, atol=1e-12)


def test_static_and_line_paths_in_space_and_unchanged_in_the_plane():
    import pickle

    line = make_path("line", dim=3, start=[1.0, 2.0, 3.0], velocity=[0.1, 0.0, -0.2])
    assert line.dim == 3 and line.sample(np.zeros((2, 4)))[0].shape == (2, 4, 3)
    np.testing.assert_allclose(line(2.0)[0], [1.2, 2.0, 2.6])
    assert make_path("static", dim=3, position=[0.0, 0.0, 1.0])(5.0)[0].tolist() == [0.0, 0.0, 1.0]
    assert make_path("static", dim=3)(1.0)[0].tolist() == [0.0, 0.0, 0.0]
    helix = make_path("helix", dim=3, center=[0, 0, 1], radius=1.0, period=5.0)
    for path in (line, helix):
        assert pickle.loads(pickle.dumps(path)) == path  # rebuilt in 3-D (dask workers, campaigns)
    planar = make_path("line", start=[1.0, 2.0], velocity=[0.5, -1.0])
    assert planar.dim == 2 and planar(2.0)[0].tolist() == [2.0, 0.0]
    for kind, params, dim, key in [("line", dict(start=[0.0, 0.0, 0.0], velocity=[1.0, 0.0]), 3, "velocity"),
                                   ("static", dict(position=[0.0, 0.0, 1.0]), 2, "position"),  # planar as before
                                   ("helix", dict(center=[0, 0, 0], radius=1.0, period=5.0), 2, "kind"),
                                   ("paper", {}, 3, "kind"), ("static", {}, 4, "dim")]:
        with pytest.raises(ParameterError) as err:
            make_path(kind, dim=dim, **params)
        assert err.value.key == key, (kind, err.value)
    with pytest.raises(ParameterError, match="did you mean 'climb'") as err:
        make_path("helix", dim=3, center=[0, 0, 0], radius=1.0, period=5.0, climbing=0.1)
    assert err.value.key == "climbing"


# ----------------------------------------------------------------------------- scenarios and starts

def doc_3d(**changes):
    doc = {
        "simulation": {"stop_time": 1.0},
        "robots": {"count": 9, "model": "point_mass_3d", "initial": {"kind": "grid", "spacing": 0.35}},
        "region": {"shape": "sphere", "radius": 1.2},
        "path": {"kind": "static", "position": [0.0, 0.0, 0.0]},
    }
    for dotted, value in changes.items():
        section, key = dotted.split(".", 1)
        doc[section] = dict(doc[section], **{key: value}) if key != "*" else value
    return doc


def test_dimension_mismatches_are_scenario_errors_naming_the_key():
    cases = [({"region.*": {"shape": "ring", "r1": 0.8, "r2": 1.7}}, "region.shape"),
             ({"path.*": {"kind": "paper"}}, "path.kind"),
             ({"region.rotation": {"kind": "rate", "rate": 10.0}}, "region.rotation"),
             ({"robots.model": "point_mass"}, "path.position"),
             ({"robots.model": "point_mass", "path.*": {"kind": "static"}}, "region.shape")]
    for changes, key in cases:
        with pytest.raises(ScenarioError) as err:
            parse_scenario(doc_3d(**changes))
        assert err.value.key == key, (changes, err.value)
    with pytest.raises(ScenarioError, match="did you mean 'point_mass_3d'"):
        parse_scenario(doc_3d(**{"robots.model": "point_mass3d"}))


def test_starts_in_space(tmp_path):
    sc = parse_scenario(doc_3d(**{"robots.count": 30}))
    pos = sc.initial_positions
    assert pos.shape == (30, 3) and np.ptp(pos[:, 2]) > 0
    np.testing.assert_allclose(cKDTree(pos).query(pos, k=2)[0][:, 1], 0.35)  # a cubic lattice, 0.35 m apart
    random = parse_scenario(doc_3d(**{"robots.count": 50, "robots.initial": {"kind": "random", "radius": 1.5,
                                                                             "min_distance": 0.2}}))
    pos = random.initial_positions
    assert np.all(np.linalg.norm(pos, axis=1) <= 1.5) and cKDTree(pos).query(pos, k=2)[0][:, 1].min() >= 0.2
    assert np.ptp(pos[:, 2]) > 1.0  # a ball, not a disc
    with pytest.raises(ScenarioError, match="ball"):
        parse_scenario(doc_3d(**{"robots.count": 500, "robots.initial": {"kind": "random", "radius": 0.5,
                                                                         "min_distance": 0.2}}))
    (tmp_path / "start.csv").write_text("x,y,z\n" + "\n".join(f"{k * 0.4},0,{k * 0.1}" for k in range(9)) + "\n")
    from_file = parse_scenario(doc_3d(**{"robots.initial": {"kind": "file", "path": "start.csv"}}), base_dir=tmp_path)
    np.testing.assert_allclose(from_file.initial_positions[:, 2], 0.1 * np.arange(9))


def test_point_mass_3d_model():
    model = make_model("point_mass_3d")
    assert (model.dim, model.dof, model.param_names) == (3, 3, ("mass", "damping"))
    rng = np.random.default_rng(1)
    q, v, u, xr1, xr2, s = (rng.normal(size=(5, 3)) for _ in range(6))
    theta = np.column_stack([rng.uniform(0.5, 2, 5), rng.uniform(0, 1, 5)])
    np.testing.assert_allclose(model.accel(q, v, u, theta), (u - theta[:, 1:] * v) / theta[:, :1])
    Y = model.regressor(q, v, xr1, xr2)
    np.testing.assert_allclose(model.y_theta(q, v, xr1, xr2, theta), np.einsum("nkp,np->nk", Y, theta))
    np.testing.assert_allclose(model.y_transpose_s(q, v, xr1, xr2, s), np.einsum("nkp,nk->np", Y, s))


# ----------------------------------------------------------------------------- engine

PLANAR_TWINS = [  # a 3-D region whose z = 0 section is the planar region, with the same f there
    ({"shape": "circle", "radius": 1.0}, {"shape": "sphere", "radius": 1.0}),
    ({"shape": "ring", "r1": 0.5, "r2": 1.2}, {"shape": "spherical_shell", "r1": 0.5, "r2": 1.2}),
    ({"shape": "ellipse", "a": 1.6, "b": 0.9, "angle": 25.0},
     {"shape": "ellipsoid", "a": 1.6, "b": 0.9, "c": math.sqrt(1.6 * 0.9), "yaw": 25.0}),
    ({"shape": "circle", "radius": 1.0}, {"shape": "cylinder", "radius": 1.0, "height": 10.0}),
]


@pytest.mark.parametrize("planar, spatial", PLANAR_TWINS)
def test_a_flat_3d_swarm_reproduces_the_planar_run(planar, spatial, monkeypatch):
    """The controller has no hidden 2-D assumption: in the plane z = 0 every 3-D force has no
    z component, so the 3-D run must reproduce the planar one (numpy path for both)."""
    monkeypatch.setenv("REGIONFORM_KERNEL", "numpy")
    start = np.random.default_rng(3).uniform(-1.3, 1.3, size=(12, 2))
    common = {"simulation": {"stop_time": 0.6, "output_interval": 0.05}, "controller": {"Ks": 10.0}}
    flat = parse_scenario({**common, "region": planar, "path": {"kind": "line", "start": [0.0, 0.0], "velocity": [0.3, -0.2]},
                           "robots": {"count": 12, "initial": {"kind": "list", "positions": start.tolist()}}})
    space = parse_scenario({**common, "region": spatial,
                            "path": {"kind": "line", "start": [0.0, 0.0, 0.0], "velocity": [0.3, -0.2, 0.0]},
                            "robots": {"count": 12, "model": "point_mass_3d", "initial": {
                                "kind": "list", "positions": np.column_stack([start, np.zeros(12)]).tolist()}}})
    a, b = simulate(flat, "engine"), simulate(space, "engine")
    assert np.abs(a.positions[-1] - a.positions[0]).max() > 0.1  # the swarm moved
    np.testing.assert_allclose(b.positions[..., :2], a.positions, atol=1e-10)
    np.testing.assert_allclose(b.velocities[..., :2], a.velocities, atol=1e-10)
    assert np.all(b.positions[..., 2] == 0.0) and np.all(b.velocities[..., 2] == 0.0)
    np.testing.assert_allclose(b.metrics["V"], a.metrics["V"], rtol=1e-9)


def test_sphere_shell_scenario_converges_with_v_non_increasing(tmp_path):
    # the shipped scenario at a coarser step (V stayed non-increasing up to 8e-3 in the plane)
    sc = load_scenario("sphere_shell_3d", overrides={"simulation.step": 5e-3, "simulation.stop_time": 5.0})
    assert sc.n_robots == 100 and sc.model.dim == 3 and sc.path.kind == "helix" and not sc.warnings
    result = simulate(sc, "engine")
    V = result.metrics["V"]
    assert np.all(np.diff(V) <= 1e-9 * V[:-1])  # eq. 30: V never rises
    assert V[-1] < 0.5 * V[0]
    assert result.metrics["max_violation"][-1] <= sc.region_tolerance
    assert result.metrics["min_spacing"][-1] >= sc.r - sc.spacing_tolerance
    assert result.summary()["converged"] and result.summary()["convergence_time"] < 3.0
    final = result.positions[-1]
    radius = np.linalg.norm(final - sc.path(result.time[-1])[0], axis=1)
    assert np.all((radius >= 0.8 - 0.02) & (radius <= 1.7 + 0.02))  # in the shell, measured independently
    assert np.ptp(final[:, 2]) > 1.5 and np.ptp(final[:, 0]) > 1.5  # spread in z as in x: a 3-D formation
    # CSV columns gain z and vz, and the result reads back
    assert result.columns()[1:8] == ["robot[1].x", "robot[1].y", "robot[1].z", "robot[1].vx", "robot[1].vy",
                                     "robot[1].vz", "robot[1].active"]
    result.write_csv(tmp_path / "result.csv")
    result.write_summary(tmp_path / "summary.json")
    from regionform.sim.results import load_result

    back = load_result(tmp_path)
    np.testing.assert_array_equal(back.positions, result.positions)


# ----------------------------------------------------------------------------- FMU

@pytest.fixture(scope="module")
def fmu3d(tmp_path_factory):
    """A 9-robot 3-D FMU, built through the command line as a user would (`--dim 3`)."""
    from regionform.cli import main

    folder = tmp_path_factory.mktemp("fmu3d")
    assert main(["build", "--robots", "9", "--dim", "3", "--output", str(folder)]) == 0
    (path,) = glob.glob(str(folder / "*.fmu"))
    return path


def small_3d_scenario(**overrides):
    return load_scenario("sphere_shell_3d", overrides={"robots.count": 9, "simulation.stop_time": 0.6, **overrides})


def test_fmu_variables_and_engine_equality(fmu3d):
    from fmpy import read_model_description

    names = {v.name: v for v in read_model_description(fmu3d).modelVariables}
    for name, causality in [("robot[9].z", "output"), ("robot[9].vz", "output"), ("robot[9].z0", "parameter"),
                            ("robot[9].z_entry", "input"), ("reference.z", "input"), ("reference.az", "input"),
                            ("region.c", "parameter"), ("region.center_z", "parameter"), ("path.climb", "parameter")]:
        assert names[name].causality == causality, name
    for region in (None, {"shape": "box", "width": 2.4, "depth": 2.0, "height": 1.2, "yaw": 20.0},
                   {"shape": "ellipsoid", "a": 1.6, "b": 1.3, "c": 1.0, "pitch": 15.0}):
        sc = small_3d_scenario() if region is None else small_3d_scenario(region=region)
        engine, fmu = simulate(sc, "engine"), simulate(sc, "fmu", fmu_path=fmu3d)
        assert np.abs(engine.positions[-1] - engine.positions[0]).max() > 0.05
        np.testing.assert_allclose(fmu.positions, engine.positions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fmu.velocities, engine.velocities, rtol=0, atol=1e-9)
        for m in engine.metrics:
            np.testing.assert_allclose(fmu.metrics[m], engine.metrics[m], rtol=1e-9, atol=1e-9)


def _all_outputs(handle):
    names = [f"robot[{i}].{a}" for i in range(1, handle.n_robots + 1) for a in ("x", "y", "z", "vx", "vy", "vz")]
    return np.array(handle.fmu.getReal([handle.vr[n] for n in names + ["V", "max_violation", "min_spacing"]]))


def test_fmu_state_replay_is_bit_identical(fmu3d, open_slave):
    first = open_slave(fmu3d, "first")
    first.initialize()
    h = 0.01

    def run(handle, k0, k1):
        rows = []
        for k in range(k0, k1):
            handle.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            rows.append(_all_outputs(handle))
        return np.array(rows)

    run(first, 0, 10)
    at_t1 = _all_outputs(first)
    state = first.fmu.getFMUstate()
    blob = first.fmu.serializeFMUstate(state)
    original = run(first, 10, 30)
    assert not np.array_equal(original[-1], at_t1)
    assert np.ptp(original[-1][2:9 * 6:6]) > 0  # z outputs carry the third coordinate
    first.fmu.setFMUstate(state)
    np.testing.assert_array_equal(_all_outputs(first), at_t1)
    np.testing.assert_array_equal(run(first, 10, 30), original)
    first.fmu.freeFMUstate(state)
    second = open_slave(fmu3d, "second")
    restored = second.fmu.deSerializeFMUstate(blob)
    second.fmu.setFMUstate(restored)
    np.testing.assert_array_equal(run(second, 10, 30), original)
    second.fmu.freeFMUstate(restored)


def test_fmu_parameters_of_3d_scenarios():
    import dataclasses

    from regionform.errors import RegionformError
    from regionform.fmi.variables import parameters_from_scenario

    line = small_3d_scenario(path={"kind": "line", "start": [0, 0, 0], "velocity": [0.1, 0, 0.2]})
    values = parameters_from_scenario(line)
    assert (values["path.kind"], values["path.velocity_z"], values["region.shape"]) == (3, 0.2, 12)
    values = parameters_from_scenario(parse_scenario(doc_3d()))
    assert (values["path.kind"], values["region.shape"], values["robot[9].z0"]) == (2, 11, 0.0)
    sc = parse_scenario(doc_3d())  # a path kind without a 3-D FMU code is refused, naming the key
    with pytest.raises(RegionformError, match="path.kind"):
        parameters_from_scenario(dataclasses.replace(sc, raw=dict(sc.raw, path={"kind": "paper", "start": [0, 0]})))


def test_the_snapshot_figure_keeps_its_title_and_labels_apart(tmp_path, monkeypatch):
    """The 3-D view's labels must not run into the next panel, and the title must lie inside the figure."""
    from pathlib import Path

    from regionform.analysis import plots

    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig) or Path(path))
    plots.plot_snapshots_3d(simulate(small_3d_scenario(**{"simulation.stop_time": 0.2}), "engine"), tmp_path / "s.png")
    (fig,) = figures
    renderer = fig.canvas.get_renderer()
    fig.canvas.draw()
    whole = fig.bbox
    titles = [t for t in [fig._suptitle, *(ax.title for ax in fig.axes)] if t is not None and t.get_text()]
    assert any("sphere_shell_3d" in t.get_text() for t in titles)
    for title in titles:
        box = title.get_window_extent(renderer)
        assert whole.x0 <= box.x0 and box.x1 <= whole.x1, title.get_text()
    view, first_plane = fig.axes[0], fig.axes[1]
    assert view.get_tightbbox(renderer).x1 <= first_plane.get_tightbbox(renderer).x0
