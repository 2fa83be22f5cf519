"""Tests of regionform.control.controller (eqs. 8-22, 31-34) against numerical derivatives.

Every quantity the controller differentiates in closed form (dxi' and drho' of eqs. 31-34,
x_r'' of eq. 15) is compared with a central difference of the undifferentiated quantity,
either along a trajectory integrated by the engine or along straight lines through random
configurations. Forces are also checked as gradients of the potentials in V (eq. 22), and
Y theta against the dynamics (eq. 18) with an independent body-frame computation for the
vessel. Pair sums use every pair (np.triu_indices), not the engine's neighbour list.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from regionform.control.controller import (
    Gains,
    control,
    lyapunov,
    reference_velocity,
    region_terms,
    spacing_terms,
)
from regionform.robots.robot_registry import make_model
from regionform.engine.core import Engine
from regionform.motion.path_registry import make_path
from regionform.geometry.shape_registry import make_region
from regionform.scenario.core import parse_scenario

# Shapes with several objectives, offsets (crescent), rotations and half-planes (square, triangle).
SHAPES = {
    "ring": dict(r1=0.8, r2=1.7),
    "crescent": dict(r1=1.8, r2=1.1, offset=[-0.8, -0.8]),
    "ellipse": dict(a=1.5, b=0.7, angle=30.0),
    "square": dict(side=1.6, angle=20.0),
    "triangle": dict(vertices=[[-1.0, -0.8], [1.2, -0.5], [0.1, 1.3]]),
}


def _all_pairs(n):
    i, j = np.triu_indices(n, k=1)
    return i.astype(np.intp), j.astype(np.intp)


def _terms(region, path, kl, r, kij, alpha, gamma, dof, t, pos, vel):
    """dxi, drho, their rates and x_r', x_r'' at one instant (eqs. 8, 13-15, 31-34)."""
    xo, vo, ao = path(t)
    f, grad, hess = region.evaluate(pos, xo)
    dxi, dxi_dot = region_terms(f, grad, hess, kl, vel - vo)
    pi, pj = _all_pairs(len(pos))
    drho, drho_dot = spacing_terms(pos, vel, pi, pj, r, kij, len(pos))
    xr_dot, xr_ddot = reference_velocity(vo, ao, dxi, dxi_dot, drho, drho_dot, alpha, gamma, dof)
    dx = pos[pi] - pos[pj]
    g = r * r - np.einsum("pk,pk->p", dx, dx)
    return dict(f=f, g=g, dxi=dxi, dxi_dot=dxi_dot, drho=drho, drho_dot=drho_dot, xr_dot=xr_dot, xr_ddot=xr_ddot)


def _unswitched_robots(samples, n):
    """Robots whose every constraint (f_l > 0, g_ij > 0) keeps its state over the samples:
    the closed-form rates hold only away from switching points (the max() terms)."""
    f_same = np.all([(s["f"] > 0) == (samples[0]["f"] > 0) for s in samples], axis=0).all(axis=1)
    g_switch = ~np.all([(s["g"] > 0) == (samples[0]["g"] > 0) for s in samples], axis=0)
    pi, pj = _all_pairs(n)
    ok = f_same.copy()
    ok[pi[g_switch]] = False
    ok[pj[g_switch]] = False
    return ok


# ----------------------------------------------------------------------------- along an engine trajectory

def _crowded_scenario(shape, model):
    """36 robots on a 0.25 m grid (every neighbour pair closer than r = 0.3), centred in the
    ring's hole / the crescent's removed disc: robots outside the region AND in conflict with
    their neighbours, which is what eqs. 31-34 must cover."""
    center = [-0.8, -0.8] if shape == "crescent" else [0.0, 0.0]
    robots = {"count": 36, "model": model, "initial": {"kind": "grid", "spacing": 0.25, "center": center}}
    if model == "vessel":
        robots["heading"] = 35.0  # a rotated body frame, so R(psi) is not the identity
    document = {
        "simulation": {"stop_time": 1.0, "step": 1e-3},
        "robots": robots,
        "controller": {"r": 0.3, "rN": 0.5, "Ks": 10.0 if model == "point_mass" else [10.0, 10.0, 5.0]},
        "region": {"shape": shape, **SHAPES[shape]},
        "path": {"kind": "paper"},
    }
    return parse_scenario(document, source="<crowded>")


@pytest.mark.parametrize("shape, model", [("ring", "point_mass"), ("crescent", "vessel")])
def test_rates_match_central_differences_along_an_engine_trajectory(shape, model):
    scenario = _crowded_scenario(shape, model)
    engine = Engine(scenario)
    engine.advance(0.0, 0.08)  # from rest: let velocities build up so dv, v_i - v_j != 0
    h = 1e-5  # one RK4 step of h per sample (advance over less than a step is one step)
    samples = []
    for k in range(3):
        pos = engine.q[:, :2].copy()
        vel = engine.v[:, :2].copy()
        samples.append(
            _terms(scenario.region, scenario.path, scenario.kl, scenario.r, scenario.kij, scenario.alpha,
                   scenario.gamma, scenario.model.dof, engine.time, pos, vel)
        )
        if k < 2:
            engine.advance(engine.time, h)
    before, mid, after = samples
    ok = _unswitched_robots(samples, scenario.n_robots)
    outside = np.any(mid["f"] > 0, axis=1)
    pi, pj = _all_pairs(scenario.n_robots)
    crowded = np.zeros(scenario.n_robots, bool)
    crowded[pi[mid["g"] > 0]] = crowded[pj[mid["g"] > 0]] = True
    # the test means something only if most robots are outside the region and in a close pair
    assert np.count_nonzero(ok & outside & crowded) >= 20
    assert np.abs(mid["dxi_dot"][ok]).max() > 0.1 and np.abs(mid["drho_dot"][ok]).max() > 0.1

    for name in ("dxi", "drho", "xr_dot"):
        numerical = (after[name] - before[name]) / (2.0 * h)
        exact = mid[name + "_dot" if name != "xr_dot" else "xr_ddot"]
        scale = np.abs(exact[ok]).max()
        np.testing.assert_allclose(numerical[ok], exact[ok], rtol=0, atol=1e-6 * scale, err_msg=name)


# ----------------------------------------------------------------------------- random configurations

coordinate = st.floats(-2.5, 2.5, allow_nan=False)
speed = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(
    shape=st.sampled_from(sorted(SHAPES)),
    n=st.integers(2, 12),
    data=st.data(),
    t=st.floats(0.0, 20.0),
    kl_scale=st.floats(0.2, 3.0),
    r=st.floats(0.3, 1.5),
)
def test_rates_match_central_differences_along_straight_lines(shape, n, data, t, kl_scale, r):
    """x_i(t) = x_i + v_i t and the paper's x_o(t): d/dt of eqs. 8, 13, 14 against 31-34, 15."""
    region = make_region(shape, **SHAPES[shape])
    path = make_path("paper")
    pos = data.draw(hnp.arrays(np.float64, (n, 2), elements=coordinate))
    vel = data.draw(hnp.arrays(np.float64, (n, 2), elements=speed))
    kl = kl_scale * (1.0 + np.arange(region.n_objectives))  # distinct per objective
    xo0 = path(t)[0]
    pos = pos + xo0  # around the region, wherever the path has taken it
    h = 1e-6
    args = (region, path, kl, r, 25.0, 1.3, 0.7, 2)
    samples = [_terms(*args, t + k * h, pos + k * h * vel, vel) for k in (-1, 0, 1)]
    before, mid, after = samples
    ok = _unswitched_robots(samples, n)
    for name, rate in (("dxi", "dxi_dot"), ("drho", "drho_dot"), ("xr_dot", "xr_ddot")):
        numerical = (after[name] - before[name]) / (2.0 * h)
        scale = 1.0 + np.abs(mid[rate]).max() + np.abs(mid[name]).max()
        np.testing.assert_allclose(numerical[ok], mid[rate][ok], rtol=0, atol=1e-6 * scale, err_msg=name)


def _region_potential(region, kl, xo, pos):
    f, _, _ = region.evaluate(pos, xo)
    return 0.5 * np.sum(kl * np.maximum(f, 0.0) ** 2)


def _spacing_potential(pos, r, kij):
    """1/4 sum_i sum_{j != i} k_ij max(0, g_ij)^2 over ordered pairs (the last term of eq. 22)."""
    diff = pos[:, None, :] - pos[None, :, :]
    g = r * r - np.sum(diff * diff, axis=-1)
    np.fill_diagonal(g, -np.inf)
    return 0.25 * kij * np.sum(np.maximum(g, 0.0) ** 2)


@settings(max_examples=50, deadline=None)
@given(shape=st.sampled_from(sorted(SHAPES)), n=st.integers(2, 8), data=st.data(), r=st.floats(0.3, 1.5))
def test_forces_are_gradients_of_the_potentials_in_v(shape, n, data, r):
    """dxi_i (eq. 8) = d/dx_i of 1/2 sum_l k_l max(0, f_l)^2 and drho_i (eq. 13) = d/dx_i of
    1/4 sum_i sum_j k_ij max(0, g_ij)^2: the terms of V (eq. 22) whose decrease eq. 30 uses."""
    region = make_region(shape, **SHAPES[shape])
    xo = np.array([0.3, -0.2])
    pos = xo + data.draw(hnp.arrays(np.float64, (n, 2), elements=coordinate))
    kl = 1.0 + np.arange(region.n_objectives)
    kij = 25.0
    f, grad, hess = region.evaluate(pos, xo)
    dxi, _ = region_terms(f, grad, hess, kl, np.zeros_like(pos))
    pi, pj = _all_pairs(n)
    drho, _ = spacing_terms(pos, np.zeros_like(pos), pi, pj, r, kij, n)
    dx = pos[pi] - pos[pj]
    # a central difference across a switching point (f = 0 or g = 0) measures a kink, not a rate
    assume(np.abs(f).min() > 1e-4 and np.abs(r * r - np.einsum("pk,pk->p", dx, dx)).min() > 1e-4)
    h = 1e-6
    num_dxi = np.zeros_like(pos)
    num_drho = np.zeros_like(pos)
    # a loop over the 2 n coordinates of a tiny test configuration, not over robots in the code
    for i in range(n):
        for k in range(2):
            step = np.zeros_like(pos)
            step[i, k] = h
            num_dxi[i, k] = (_region_potential(region, kl, xo, pos + step)
                             - _region_potential(region, kl, xo, pos - step)) / (2 * h)
            num_drho[i, k] = (_spacing_potential(pos + step, r, kij) - _spacing_potential(pos - step, r, kij)) / (2 * h)
    scale = 1.0 + np.abs(dxi).max()
    np.testing.assert_allclose(num_dxi, dxi, rtol=0, atol=1e-5 * scale)
    scale = 1.0 + np.abs(drho).max()
    np.testing.assert_allclose(num_drho, drho, rtol=0, atol=1e-5 * scale)


def test_pair_forces_are_equal_and_opposite_and_vanish_beyond_r():
    """Eq. 11: robot j receives the opposite of robot i's term; pairs at >= r contribute nothing."""
    pos = np.array([[0.0, 0.0], [0.2, 0.1], [1.0, 1.0], [1.29, 1.0]])
    vel = np.array([[0.1, 0.0], [0.0, -0.3], [0.2, 0.2], [-0.1, 0.0]])
    pi, pj = _all_pairs(4)
    drho, drho_dot = spacing_terms(pos, vel, pi, pj, 0.3, 25.0, 4)
    np.testing.assert_allclose(drho.sum(axis=0), 0.0, atol=1e-14)
    np.testing.assert_allclose(drho_dot.sum(axis=0), 0.0, atol=1e-14)
    # robots 1 and 2: g = 0.09 - 0.05 = 0.04, force on 1 = 25 * 0.04 * (-2) * (x1 - x2)
    np.testing.assert_allclose(drho[0], 25 * 0.04 * -2 * (pos[0] - pos[1]), rtol=1e-12)
    # robots 3 and 4 are 0.29 apart: in conflict; move 4 to 0.3 and it is gone
    assert np.abs(drho[2]).max() > 0
    pos[3, 0] = 1.3 + 1e-12
    drho, drho_dot = spacing_terms(pos, vel, pi, pj, 0.3, 25.0, 4)
    assert not drho[2:].any() and not drho_dot[2:].any()


# ----------------------------------------------------------------------------- eq. 18: Y theta

value = st.floats(-3.0, 3.0, allow_nan=False)


@st.composite
def model_states(draw, name):
    model = make_model(name)
    n = draw(st.integers(1, 6))
    q, v, w, a = (draw(hnp.arrays(np.float64, (n, model.dof), elements=value)) for _ in range(4))
    p = len(model.param_names)
    theta = draw(hnp.arrays(np.float64, (n, p), elements=st.floats(0.0, 40.0)))
    is_mass = np.array([key in ("mass", "m11", "m22", "m33") for key in model.param_names])
    theta[:, is_mass] += 0.5
    return model, q, v, w, a, theta


def _vessel_body_frame(q, v, w, a, theta):
    """Y theta for the vessel written from Fossen's body-frame model, independently of dynamics.py:
    R [M_b (R^T xr'') + (C_b(nu) - M_b S(r)) (R^T xr') + D_b(nu) (R^T xr')], nu = R^T q'."""
    n = len(q)
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    to_body = lambda x: np.einsum("nji,nj->ni", R, x)  # noqa: E731 - R^T x
    nu = to_body(v)
    m11, m22, m33, d11, d22, d33, q11, q22, q33 = theta.T
    Mb = np.zeros((n, 3, 3))
    Mb[:, 0, 0], Mb[:, 1, 1], Mb[:, 2, 2] = m11, m22, m33
    Cb = np.zeros((n, 3, 3))
    Cb[:, 0, 2], Cb[:, 1, 2] = -m22 * nu[:, 1], m11 * nu[:, 0]
    Cb[:, 2, 0], Cb[:, 2, 1] = m22 * nu[:, 1], -m11 * nu[:, 0]
    S = np.zeros((n, 3, 3))
    S[:, 0, 1], S[:, 1, 0] = -nu[:, 2], nu[:, 2]
    Db = np.zeros((n, 3, 3))
    Db[:, 0, 0] = d11 + q11 * np.abs(nu[:, 0])
    Db[:, 1, 1] = d22 + q22 * np.abs(nu[:, 1])
    Db[:, 2, 2] = d33 + q33 * np.abs(nu[:, 2])
    wb, ab = to_body(w), to_body(a)
    body = (np.einsum("nij,nj->ni", Mb, ab) + np.einsum("nij,nj->ni", Cb - Mb @ S, wb)
            + np.einsum("nij,nj->ni", Db, wb))
    return np.einsum("nij,nj->ni", R, body)


@settings(max_examples=100, deadline=None)
@given(case=model_states("point_mass"))
def test_point_mass_y_theta_is_m_xr_ddot_plus_d_xr_dot(case):
    model, q, v, w, a, theta = case
    expected = theta[:, :1] * a + theta[:, 1:] * w
    np.testing.assert_allclose(model.y_theta(q, v, w, a, theta), expected, rtol=1e-12, atol=1e-12)
    M, D = model.mass_matrix(q, theta), model.damping_matrix(q, v, theta)
    from_matrices = np.einsum("nij,nj->ni", M, a) + np.einsum("nij,nj->ni", D, w)
    np.testing.assert_allclose(expected, from_matrices, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nkp,np->nk", model.regressor(q, v, w, a), theta), expected,
                               rtol=1e-12, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(case=model_states("vessel"))
def test_vessel_y_theta_matches_an_independent_body_frame_computation(case):
    model, q, v, w, a, theta = case
    expected = _vessel_body_frame(q, v, w, a, theta)
    scale = 1.0 + np.abs(expected).max()
    np.testing.assert_allclose(model.y_theta(q, v, w, a, theta), expected, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(np.einsum("nkp,np->nk", model.regressor(q, v, w, a), theta), expected,
                               rtol=0, atol=1e-11 * scale)
    # the same from the model's matrices: M xr'' + C xr' + D xr' (eq. 18)
    matrices = (np.einsum("nij,nj->ni", model.mass_matrix(q, theta), a)
                + np.einsum("nij,nj->ni", model.coriolis_matrix(q, v, theta) + model.damping_matrix(q, v, theta), w))
    np.testing.assert_allclose(matrices, expected, rtol=0, atol=1e-11 * scale)


@settings(max_examples=100, deadline=None)
@given(name=st.sampled_from(["point_mass", "vessel"]), data=st.data())
def test_exact_feed_forward_reproduces_the_wanted_acceleration(name, data):
    """With x_r = x (x_r' = q', x_r'' = a), u = Y theta makes eq. 1 give q'' = a: Y against accel."""
    model, q, v, _, a, theta = data.draw(model_states(name))
    u = model.y_theta(q, v, v, a, theta)
    np.testing.assert_allclose(model.accel(q, v, u, theta), a, rtol=0, atol=1e-10 * (1.0 + np.abs(a).max()))


# ----------------------------------------------------------------------------- eqs. 19, 20, 22

def _gains(dof, p, adapt=True):
    return Gains(Ks=np.linspace(4.0, 9.0, dof), kp=7.0, kij=25.0, kl=np.array([1.0, 2.0]), alpha=1.3, gamma=0.6,
                 r=0.3, adaptation_gain=np.linspace(0.5, 2.0, p), adapt=adapt)


@pytest.mark.parametrize("name", ["point_mass", "vessel"])
@pytest.mark.parametrize("adapt", [True, False])
def test_control_law_and_adaptation_law(name, adapt):
    rng = np.random.default_rng(7)
    model = make_model(name)
    n, dof, p = 5, model.dof, len(model.param_names)
    q, v, w, a = (rng.normal(size=(n, dof)) for _ in range(4))
    dxi, drho = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    theta_hat = rng.uniform(0.5, 3.0, size=(n, p))
    gains = _gains(dof, p, adapt)
    s, u, rate = control(model, q, v, theta_hat, w, a, dxi, drho, gains)
    Y = model.regressor(q, v, w, a)
    np.testing.assert_allclose(s, v - w, rtol=1e-14)
    expected_u = -gains.Ks * s + np.einsum("nkp,np->nk", Y, theta_hat)  # eq. 19
    expected_u[:, :2] -= gains.kp * (gains.alpha * dxi + gains.gamma * drho)
    np.testing.assert_allclose(u, expected_u, rtol=1e-12, atol=1e-12)
    expected_rate = -gains.adaptation_gain * np.einsum("nkp,nk->np", Y, s) if adapt else np.zeros((n, p))  # eq. 20
    np.testing.assert_allclose(rate, expected_rate, rtol=1e-12, atol=1e-12)


def test_lyapunov_function_has_all_four_terms():
    """Eq. 22 recomputed with the ordered double sum over j in N_i and its 1/4."""
    rng = np.random.default_rng(3)
    model = make_model("point_mass")
    n = 8
    pos = rng.uniform(-0.4, 0.4, size=(n, 2))
    s = rng.normal(size=(n, 2))
    theta = np.column_stack([rng.uniform(0.5, 2, n), rng.uniform(0, 1, n)])
    theta_hat = rng.normal(size=(n, 2))
    f = rng.normal(size=(n, 2))
    gains = _gains(2, 2)
    pi, pj = _all_pairs(n)
    dx = pos[pi] - pos[pj]
    pair_g = gains.r**2 - np.einsum("pk,pk->p", dx, dx)
    assert (pair_g > 0).any() and (pair_g < 0).any()
    V = lyapunov(model, pos, s, theta, theta_hat, f, pair_g, gains)
    kinetic = 0.5 * np.sum(theta[:, 0] * np.sum(s * s, axis=1))
    estimate = 0.5 * np.sum((theta - theta_hat) ** 2 / gains.adaptation_gain)
    region = 0.5 * gains.alpha * gains.kp * np.sum(gains.kl * np.maximum(f, 0) ** 2)
    spacing = gains.gamma * gains.kp * _spacing_potential(pos, gains.r, gains.kij)
    assert V == pytest.approx(kinetic + estimate + region + spacing, rel=1e-12)
