"""The naive baseline (benchmarks/naive.py) keeps eq. 22's V non-increasing on the paper's ring.

V alone is a weak test here: with Ks = 10 a wrong feed-forward term (a sign in eqs. 31-34, the
adaptation law) still leaves V falling. So the same run is also checked against an independent
recomputation, from the returned samples, of V (eq. 22) and of its balance (eq. 30):
V(T) - V(0) = -int_0^T sum_i [s_i^T (Ks + D) s_i + kp |alpha dxi_i + gamma drho_i|^2] dt.
"""

import importlib.util
from pathlib import Path

import numpy as np

_NAIVE_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "naive.py"


def _load_naive():
    # benchmarks/ is a folder of scripts, not a package: load the file itself.
    spec = importlib.util.spec_from_file_location("naive_baseline_under_test", _NAIVE_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _lyapunov_and_dissipation(result, r1=0.8, r2=1.7, r=0.3, Ks=10.0, kp=10.0, kij=25.0, kl=1.0):
    """Eq. 22 and minus eq. 30 for the default paper ring (m = 1, d = 0, alpha = gamma = L = 1)."""
    t = result["time"][:, None, None]
    x, v, theta_hat = result["positions"], result["velocities"], result["theta_hat"]
    x_o = np.concatenate([t / 2, 2 * np.sin(t / 2)], axis=-1)
    v_o = np.concatenate([np.full_like(t, 0.5), np.cos(t / 2)], axis=-1)
    d = x - x_o
    q = np.sum(d * d, axis=-1, keepdims=True)
    f1, f2 = np.maximum(0, r1**2 - q), np.maximum(0, q - r2**2)
    dxi = kl * 2 * (f2 - f1) * d
    pair = x[:, :, None] - x[:, None]
    g = np.maximum(0, r**2 - np.sum(pair * pair, axis=-1))
    n = x.shape[1]
    g[:, np.arange(n), np.arange(n)] = 0
    drho = -2 * kij * np.einsum("tij,tijk->tik", g, pair)
    combined = dxi + drho
    s = v - v_o + combined
    V = (0.5 * np.sum(s * s, axis=(1, 2)) + 0.5 * np.sum((np.array([1.0, 0.0]) - theta_hat) ** 2, axis=(1, 2))
         + 0.5 * kp * kl * np.sum(f1**2 + f2**2, axis=(1, 2)) + 0.25 * kp * kij * np.sum(g**2, axis=(1, 2)))
    dissipation = Ks * np.sum(s * s, axis=(1, 2)) + kp * np.sum(combined * combined, axis=(1, 2))
    return V, dissipation


def test_lyapunov_function_never_rises_on_paper_ring():
    naive = _load_naive()
    start = naive.paper_ring_grid(25)
    result = naive.simulate_naive(start, stop_time=2.0, step=1e-3, output_interval=1e-3)

    V = result["V"]
    assert result["positions"].shape == (2001, 25, 2)
    np.testing.assert_allclose(result["time"], np.arange(2001) * 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(result["positions"][0], start)
    assert np.all(np.isfinite(V))
    relative_rise = np.diff(V) / V[:-1]
    assert relative_rise.max() < 1e-3, f"V rose by {relative_rise.max():.3g}"
    assert V[-1] < 0.5 * V[0]  # the run does something: the grid starts far from rest

    expected_V, dissipation = _lyapunov_and_dissipation(result)
    np.testing.assert_allclose(V, expected_V, rtol=1e-9, atol=0)
    dissipated = np.sum(0.5 * (dissipation[1:] + dissipation[:-1])) * 1e-3  # trapezoid
    # Measured: 1.5e-5 V(0) for the correct code, >= 7e-3 V(0) with any sign flipped in eqs. 20, 31-34.
    assert abs((V[0] - V[-1]) - dissipated) < 1e-3 * V[0]
