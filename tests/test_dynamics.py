"""Tests of regionform.robots.dynamics: eqs. 1, 2, 18 and Properties 1-3 for both models."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from regionform.robots.dynamics import DynamicsModel
from regionform.robots.robot_registry import MODELS, make_model
from regionform.errors import ParameterError

value = st.floats(-3.0, 3.0, allow_nan=False)


@st.composite
def states(draw, name=None):
    """A model, N robots' q, v, xr', xr'', s, u and a valid true theta."""
    name = name or draw(st.sampled_from(MODELS))
    model = make_model(name)
    n = draw(st.integers(1, 6))
    shape = (n, model.dof)
    q, v, xr_dot, xr_ddot, s, u = (draw(hnp.arrays(np.float64, shape, elements=value)) for _ in range(6))
    if name == "vessel":  # headings over several turns
        q[:, 2] *= 4.0
    p = len(model.param_names)
    masses = [k for k, key in enumerate(model.param_names) if key in ("mass", "m11", "m22", "m33")]
    theta = draw(hnp.arrays(np.float64, (n, p), elements=st.floats(0.0, 40.0)))
    theta[:, masses] = 0.5 + theta[:, masses]
    return model, dict(q=q, v=v, xr_dot=xr_dot, xr_ddot=xr_ddot, s=s, u=u, theta=theta)


def _matvec(matrix, vector):
    return np.einsum("nij,nj->ni", matrix, vector)


def _from_matrices(model, q, v, xr_dot, xr_ddot, theta):
    """Right side of eq. 18 from the matrices: M xr'' + C xr' + D xr' + g."""
    return (
        _matvec(model.mass_matrix(q, theta), xr_ddot)
        + _matvec(model.coriolis_matrix(q, v, theta), xr_dot)
        + _matvec(model.damping_matrix(q, v, theta), xr_dot)
        + model.gravity(q, theta)
    )


def _scale(*arrays):
    return 1.0 + max(np.abs(a).max() for a in arrays)


# ----------------------------------------------------------------------------- eq. 18


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_regressor_times_theta_equals_the_matrices(case):
    model, x = case
    q, v, w, a, theta = x["q"], x["v"], x["xr_dot"], x["xr_ddot"], x["theta"]
    Y = model.regressor(q, v, w, a)
    assert Y.shape == (q.shape[0], model.dof, len(model.param_names))
    expected = _from_matrices(model, q, v, w, a, theta)
    tol = 1e-11 * _scale(theta) * _scale(v, w, a) ** 2
    np.testing.assert_allclose(np.einsum("nkp,np->nk", Y, theta), expected, rtol=0, atol=tol)
    np.testing.assert_allclose(model.y_theta(q, v, w, a, theta), expected, rtol=0, atol=tol)


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_each_regressor_column_is_the_model_at_a_unit_parameter(case):
    # the model is linear in theta (Property 4), so column k of Y is the right side of
    # eq. 18 evaluated with theta = e_k: a second, independent way to build Y
    model, x = case
    q, v, w, a = x["q"], x["v"], x["xr_dot"], x["xr_ddot"]
    n, p = q.shape[0], len(model.param_names)
    Y = model.regressor(q, v, w, a)
    for k in range(p):
        unit = np.zeros((n, p))
        unit[:, k] = 1.0
        np.testing.assert_allclose(Y[:, :, k], _from_matrices(model, q, v, w, a, unit), rtol=0,
                                   atol=1e-12 * _scale(v, w, a) ** 2)


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_fast_paths_equal_the_einsum_of_the_regressor(case):
    model, x = case
    q, v, w, a, s, theta = x["q"], x["v"], x["xr_dot"], x["xr_ddot"], x["s"], x["theta"]
    Y = model.regressor(q, v, w, a)
    tol = 1e-11 * _scale(theta, s) * _scale(v, w, a) ** 2
    np.testing.assert_allclose(model.y_theta(q, v, w, a, theta), np.einsum("nkp,np->nk", Y, theta), rtol=0, atol=tol)
    yts = model.y_transpose_s(q, v, w, a, s)
    assert yts.shape == theta.shape
    np.testing.assert_allclose(yts, np.einsum("nkp,nk->np", Y, s), rtol=0, atol=tol)
    # the generic base-class versions (einsum of Y) agree as well
    np.testing.assert_allclose(DynamicsModel.y_theta(model, q, v, w, a, theta), model.y_theta(q, v, w, a, theta),
                               rtol=0, atol=tol)


@pytest.mark.parametrize("name", MODELS)
def test_fast_paths_do_not_build_the_regressor(name, monkeypatch):
    model = make_model(name)
    rng = np.random.default_rng(1)
    q, v, w, a, s = (rng.normal(size=(4, model.dof)) for _ in range(5))
    theta = model.parameters(4)

    def forbidden(*args, **kwargs):
        raise AssertionError("the fast path built Y")

    monkeypatch.setattr(model, "regressor", forbidden)
    model.y_theta(q, v, w, a, theta)
    model.y_transpose_s(q, v, w, a, s)
    model.accel(q, v, s, theta)


def test_point_mass_regressor_is_xr_ddot_and_xr_dot():
    model = make_model("point_mass")
    w = np.array([[1.0, 2.0], [3.0, 4.0]])
    a = np.array([[5.0, 6.0], [7.0, 8.0]])
    Y = model.regressor(np.zeros((2, 2)), np.zeros((2, 2)), w, a)
    np.testing.assert_array_equal(Y[0], [[5.0, 1.0], [6.0, 2.0]])
    theta = model.parameters(2, mass=[2.0, 3.0], damping=0.5)
    np.testing.assert_allclose(model.y_theta(None, None, w, a, theta), [[10.5, 13.0], [22.5, 26.0]])


def test_vessel_reduces_to_fossen_body_equations_when_xr_is_q():
    # with xr = q, Y theta is R tau of the body-frame equations written out by hand
    model = make_model("vessel")
    m11, m22, m33, d11, d22, d33, d11q, d22q, d33q = theta_row = model.parameters(1)[0]
    psi, (u, v, r), (du, dv, dr) = 0.7, (0.4, -0.3, 0.25), (0.1, 0.2, -0.3)
    c, s = np.cos(psi), np.sin(psi)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    S = np.array([[0, -r, 0], [r, 0, 0], [0, 0, 0]])
    nu, nu_dot = np.array([u, v, r]), np.array([du, dv, dr])
    q_dot = R @ nu
    q_ddot = R @ S @ nu + R @ nu_dot
    tau = np.array([
        m11 * du - m22 * v * r + (d11 + d11q * abs(u)) * u,
        m22 * dv + m11 * u * r + (d22 + d22q * abs(v)) * v,
        m33 * dr + (m22 - m11) * u * v + (d33 + d33q * abs(r)) * r,
    ])
    q = np.array([[1.0, 2.0, psi]])
    got = model.y_theta(q, q_dot[None], q_dot[None], q_ddot[None], theta_row[None])
    np.testing.assert_allclose(got[0], R @ tau, rtol=1e-13, atol=1e-13)


# ----------------------------------------------------------------------------- Properties 1-3


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_property_2_skew_symmetry_with_dm_dt_by_finite_differences(case):
    model, x = case
    q, v, s, theta = x["q"], x["v"], x["s"], x["theta"]
    h = 1e-6
    # dM/dt along a trajectory through q with velocity v
    m_dot = (model.mass_matrix(q + h * v, theta) - model.mass_matrix(q - h * v, theta)) / (2 * h)
    N = m_dot - 2 * model.coriolis_matrix(q, v, theta)
    tol = 1e-6 * _scale(theta) * _scale(v) * _scale(s) ** 2
    np.testing.assert_allclose(np.einsum("nk,nkl,nl->n", s, N, s), 0.0, atol=tol)
    np.testing.assert_allclose(N, -np.swapaxes(N, 1, 2), atol=tol)


def test_property_2_is_not_vacuous_for_the_vessel():
    # s^T M' s = 2 r (m11 - m22) s_u s_v in body axes: nonzero, so the test above does check C
    model = make_model("vessel")
    theta = model.parameters(1)
    q, v, s = np.array([[0.0, 0.0, 0.3]]), np.array([[0.5, 0.2, 0.8]]), np.array([[1.0, 1.0, 0.0]])
    h = 1e-6
    m_dot = (model.mass_matrix(q + h * v, theta) - model.mass_matrix(q - h * v, theta)) / (2 * h)
    rotation = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    sb = rotation.T @ s[0]
    expected = 2 * 0.8 * (theta[0, 0] - theta[0, 1]) * sb[0] * sb[1]
    assert abs(expected) > 1.0
    np.testing.assert_allclose(s[0] @ m_dot[0] @ s[0], expected, rtol=1e-6)
    np.testing.assert_allclose(2 * s[0] @ model.coriolis_matrix(q, v, theta)[0] @ s[0], expected, rtol=1e-9)


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_property_1_mass_matrix_symmetric_positive_definite(case):
    model, x = case
    q, s, theta = x["q"], x["s"], x["theta"]
    M = model.mass_matrix(q, theta)
    assert M.shape == (q.shape[0], model.dof, model.dof)
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), atol=1e-12 * _scale(theta))
    eigenvalues = np.linalg.eigvalsh(M)
    assert np.all(eigenvalues > 0)
    # a rotation does not change the spectrum: the eigenvalues are the masses
    masses = theta[:, :1].repeat(2, axis=1) if model.name == "point_mass" else theta[:, :3]
    np.testing.assert_allclose(eigenvalues, np.sort(masses, axis=1), rtol=1e-10, atol=1e-12 * _scale(theta))
    np.testing.assert_allclose(model.kinetic(q, s, theta), 0.5 * np.einsum("nk,nkl,nl->n", s, M, s),
                               rtol=1e-12, atol=1e-12 * _scale(theta, s) ** 3)
    assert np.all(model.kinetic(q, s, theta) >= 0)


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_property_3_damping_positive_definite(case):
    model, x = case
    q, v, s, theta = x["q"], x["v"], x["s"], x["theta"].copy()
    theta[:, [k for k, key in enumerate(model.param_names) if key in ("damping", "d11", "d22", "d33")]] += 0.1
    D = model.damping_matrix(q, v, theta)
    np.testing.assert_allclose(D, np.swapaxes(D, 1, 2), atol=1e-12 * _scale(theta) * _scale(v))
    assert np.all(np.linalg.eigvalsh(D) > 0)
    np.testing.assert_allclose(model.dissipation(q, v, s, theta), np.einsum("nk,nkl,nl->n", s, D, s),
                               rtol=1e-12, atol=1e-12 * _scale(theta, s) ** 2 * _scale(v))


# ----------------------------------------------------------------------------- eq. 1


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_accel_solves_eq_1(case):
    model, x = case
    q, v, u, theta = x["q"], x["v"], x["u"], x["theta"]
    a = model.accel(q, v, u, theta)
    assert a.shape == q.shape
    left = (_matvec(model.mass_matrix(q, theta), a) + _matvec(model.coriolis_matrix(q, v, theta), v)
            + _matvec(model.damping_matrix(q, v, theta), v) + model.gravity(q, theta))
    np.testing.assert_allclose(left, u, rtol=0, atol=1e-10 * _scale(theta) * _scale(u, v) ** 2)
    # and eq. 18 with xr = q: Y(q, q', q', q'') theta = u
    np.testing.assert_allclose(model.y_theta(q, v, v, a, theta), u, rtol=0,
                               atol=1e-10 * _scale(theta) * _scale(u, v) ** 2)


@settings(max_examples=100, deadline=None)
@given(case=states(name="vessel"))
def test_vessel_accel_matches_body_frame_motion(case):
    # independent route: nu' from the body equations with the body matrices, then
    # q'' = d/dt [R(psi) nu] by a central difference along psi(t) = psi + r t, nu(t) = nu + nu' t
    model, x = case
    q, v, u, theta = x["q"], x["v"], x["u"], x["theta"]
    expected = np.empty_like(q)
    for i in range(q.shape[0]):  # a per-robot reference written for clarity, not speed
        m11, m22, m33, d11, d22, d33, d11q, d22q, d33q = theta[i]
        psi = q[i, 2]

        def R(angle):
            c, s = np.cos(angle), np.sin(angle)
            return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

        nu = R(psi).T @ v[i]
        nu_u, nu_v, nu_r = nu
        Mb = np.diag([m11, m22, m33])
        Cb = np.array([[0, 0, -m22 * nu_v], [0, 0, m11 * nu_u], [m22 * nu_v, -m11 * nu_u, 0]])
        Db = np.diag([d11 + d11q * abs(nu_u), d22 + d22q * abs(nu_v), d33 + d33q * abs(nu_r)])
        nu_dot = np.linalg.solve(Mb, R(psi).T @ u[i] - Cb @ nu - Db @ nu)
        h = 1e-5
        expected[i] = (R(psi + h * nu_r) @ (nu + h * nu_dot) - R(psi - h * nu_r) @ (nu - h * nu_dot)) / (2 * h)
    scale = _scale(u, v) ** 2 * _scale(theta) / 0.5
    np.testing.assert_allclose(model.accel(q, v, u, theta), expected, rtol=0, atol=1e-7 * scale)


@settings(max_examples=100, deadline=None)
@given(case=states())
def test_power_balance(case):
    # d/dt (1/2 q'^T M q') = q'^T u - q'^T D q' (uses Property 2): ties accel, kinetic and dissipation
    model, x = case
    q, v, u, theta = x["q"], x["v"], x["u"], x["theta"]
    a = model.accel(q, v, u, theta)
    h = 1e-6
    kinetic_rate = (model.kinetic(q + h * v, v + h * a, theta) - model.kinetic(q - h * v, v - h * a, theta)) / (2 * h)
    power = np.einsum("nk,nk->n", v, u) - model.dissipation(q, v, v, theta)
    tol = 1e-6 * _scale(theta) * _scale(u, v, a) ** 3
    np.testing.assert_allclose(kinetic_rate, power, rtol=0, atol=tol)


def test_per_robot_masses():
    model = make_model("point_mass")
    theta = model.parameters(3, mass=[1.0, 2.0, 4.0], damping=[0.0, 1.0, 0.5])
    np.testing.assert_array_equal(theta, [[1.0, 0.0], [2.0, 1.0], [4.0, 0.5]])
    u = np.ones((3, 2))
    v = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    a = model.accel(None, v, u, theta)
    np.testing.assert_allclose(a, [[1.0, 1.0], [0.0, 0.5], [0.25, 0.0]])
    np.testing.assert_allclose(model.kinetic(None, u, theta), [1.0, 2.0, 4.0])
    vessel = make_model("vessel")
    theta_v = vessel.parameters(2, m11=[10.0, 20.0], d22q=np.array([1.0, 2.0]))
    assert theta_v.shape == (2, 9)
    np.testing.assert_array_equal(theta_v[:, 0], [10.0, 20.0])
    np.testing.assert_array_equal(theta_v[:, 7], [1.0, 2.0])
    np.testing.assert_array_equal(theta_v[:, 1], [33.8, 33.8])
    # surge force on a vessel at rest heading along x: x'' = F / m11, robot by robot
    q = np.zeros((2, 3))
    acc = vessel.accel(q, np.zeros((2, 3)), np.array([[1.0, 0, 0], [1.0, 0, 0]]), theta_v)
    np.testing.assert_allclose(acc, [[0.1, 0, 0], [0.05, 0, 0]])


def test_defaults_and_constants():
    assert MODELS == ("point_mass", "vessel")
    point = make_model("point_mass")
    assert (point.name, point.dof, point.dim, point.param_names) == ("point_mass", 2, 2, ("mass", "damping"))
    np.testing.assert_array_equal(point.parameters(2), [[1.0, 0.0], [1.0, 0.0]])
    vessel = make_model("vessel")
    assert (vessel.dof, vessel.dim, len(vessel.param_names)) == (3, 2, 9)
    defaults = vessel.parameters(1)[0]
    assert np.all(defaults > 0)
    np.testing.assert_array_equal(defaults[:3], [25.8, 33.8, 2.76])
    assert make_model("vessel") == vessel and repr(vessel) == "make_model('vessel')"


# ----------------------------------------------------------------------------- errors


nan, inf = float("nan"), float("inf")


@pytest.mark.parametrize("name, n, params, key", [
    ("point_mass", 3, {"mass": 0.0}, "mass"),
    ("point_mass", 3, {"mass": -1.0}, "mass"),
    ("point_mass", 3, {"mass": nan}, "mass"),
    ("point_mass", 3, {"mass": inf}, "mass"),
    ("point_mass", 3, {"mass": "1"}, "mass"),
    ("point_mass", 3, {"mass": True}, "mass"),
    ("point_mass", 3, {"mass": None}, "mass"),
    ("point_mass", 3, {"mass": [1.0, 2.0]}, "mass"),
    ("point_mass", 3, {"mass": [[1.0, 2.0, 3.0]]}, "mass"),
    ("point_mass", 3, {"mass": [1.0, 0.0, 3.0]}, "mass"),
    ("point_mass", 3, {"mass": [1.0, [2.0], 3.0]}, "mass"),
    ("point_mass", 3, {"damping": -0.1}, "damping"),
    ("point_mass", 3, {"damping": nan}, "damping"),
    ("point_mass", 3, {"damping": [0.0, 0.0, -1.0]}, "damping"),
    ("point_mass", 3, {"mas": 1.0}, "mas"),
    ("point_mass", 3, {"m11": 1.0}, "m11"),
    ("point_mass", 0, {}, "n_robots"),
    ("point_mass", -1, {}, "n_robots"),
    ("point_mass", 1.5, {}, "n_robots"),
    ("point_mass", True, {}, "n_robots"),
    ("point_mass", "3", {}, "n_robots"),
    ("vessel", 2, {"m11": 0.0}, "m11"),
    ("vessel", 2, {"m33": -2.0}, "m33"),
    ("vessel", 2, {"d11": -1.0}, "d11"),
    ("vessel", 2, {"d22q": -1.0}, "d22q"),
    ("vessel", 2, {"d33q": [1.0, nan]}, "d33q"),
    ("vessel", 2, {"m44": 1.0}, "m44"),
    ("vessel", 2, {"mass": 1.0}, "mass"),
])
def test_bad_parameters_name_the_key(name, n, params, key):
    with pytest.raises(ParameterError) as caught:
        make_model(name).parameters(n, **params)
    assert caught.value.key == key


def test_messages_help():
    with pytest.raises(ParameterError, match="did you mean 'mass'"):
        make_model("point_mass").parameters(2, mas=1.0)
    with pytest.raises(ParameterError, match="did you mean 'd11q'"):
        make_model("vessel").parameters(2, d11qq=1.0)
    with pytest.raises(ParameterError, match="robot 2"):
        make_model("point_mass").parameters(3, mass=[1.0, -2.0, 1.0])


@pytest.mark.parametrize("name, suggestion", [("vesel", "vessel"), ("pointmass", "point_mass"), ("car", None)])
def test_unknown_model_name(name, suggestion):
    with pytest.raises(ParameterError) as caught:
        make_model(name)
    assert caught.value.key == "name"
    if suggestion:
        assert f"did you mean '{suggestion}'" in str(caught.value)
    with pytest.raises(ParameterError):
        make_model(None)
