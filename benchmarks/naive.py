"""The naive baseline: the paper's controller as a user would write it in an afternoon.

Cheah, Hou and Slotine, region following formation control, for the paper's robots
(point masses, M = m I, C = 0, D = d I, g = 0, adaptive theta = (m, d)) inside the paper's
ring (f1 = r1^2 - |dx|^2, f2 = |dx|^2 - r2^2) moving along x_o(t) = (t/2, 2 sin(t/2)).

Deliberately plain: fixed-step RK4 and a full N x N pair matrix on every right-hand-side
evaluation (O(N^2), no neighbour search). It is the yardstick of benchmark target 1 and the
independent second implementation that the engine is compared with, so it imports nothing
from ``regionform`` - only numpy.

Run ``python benchmarks/naive.py --robots 100 --stop 1.0`` to print the wall seconds per
simulated second and the final V.
"""

from __future__ import annotations

import argparse
import difflib
import math
import time

import numpy as np


class ParameterError(ValueError):
    """A bad argument; same shape as ``regionform.errors.ParameterError`` (kept local so the
    baseline stays independent of the package)."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


_SIMULATE_KEYS = (
    "stop_time", "step", "output_interval", "r1", "r2", "r", "Ks", "kp", "kij", "kl",
    "alpha", "gamma", "mass", "damping", "theta_hat0", "adaptation_gain",
)


def paper_ring_grid(n_robots=100, spacing=0.35) -> np.ndarray:
    """Start positions (N, 2): a grid of ceil(sqrt(N)) columns centred on (0, 0).

    Rows are filled left-to-right, bottom-to-top (row-major, as ``np.meshgrid(xs, ys)``
    flattened) and the list is truncated to N, so the last row may be partial.
    """
    if isinstance(n_robots, bool) or not isinstance(n_robots, (int, np.integer)) or n_robots < 1:
        raise ParameterError("n_robots", f"must be a positive integer, got {n_robots!r}")
    if not (isinstance(spacing, (int, float, np.floating)) and math.isfinite(spacing) and spacing > 0):
        raise ParameterError("spacing", f"must be a positive finite number, got {spacing!r}")
    n_columns = math.ceil(math.sqrt(n_robots))
    n_rows = math.ceil(n_robots / n_columns)
    xs = (np.arange(n_columns) - (n_columns - 1) / 2.0) * spacing
    ys = (np.arange(n_rows) - (n_rows - 1) / 2.0) * spacing
    grid_x, grid_y = np.meshgrid(xs, ys)
    return np.column_stack([grid_x.ravel(), grid_y.ravel()])[:n_robots].copy()


def _paper_path(t):
    """x_o, its velocity and acceleration for x_o(t) = (t/2, 2 sin(t/2))."""
    x_o = np.array([0.5 * t, 2.0 * math.sin(0.5 * t)])
    v_o = np.array([0.5, math.cos(0.5 * t)])
    a_o = np.array([0.0, -0.5 * math.sin(0.5 * t)])
    return x_o, v_o, a_o


def _controller_terms(t, positions, velocities, p):
    """Everything the controller needs at one instant, eqs. 8-16 and 31-34 for the ring."""
    x_o, v_o, a_o = _paper_path(t)
    offset = positions - x_o                     # dx_io (the ring's two circles share x_o)
    offset_rate = velocities - v_o               # d/dt dx_io, eqs. 25 / 31
    squared_radius = np.sum(offset**2, axis=1)   # (N,)

    # Ring objectives, eq. 3: f1 (stay outside r1) and f2 (stay inside r2). Their gradients
    # are -2 dx and +2 dx, their Hessians -2 I and +2 I.
    f_values = np.stack([p["r1"] ** 2 - squared_radius, squared_radius - p["r2"] ** 2], axis=1)
    f_signs = np.array([-1.0, 1.0])
    f_gradients = 2.0 * f_signs[None, :, None] * offset[:, None, :]       # (N, 2 objectives, 2)
    f_active = f_values > 0.0
    f_positive = np.where(f_active, f_values, 0.0)

    # eq. 8: dxi_i = sum_l k_l max(0, f_l) grad f_l
    region_force = p["kl"] * np.einsum("il,ilk->ik", f_positive, f_gradients)
    # eqs. 31-32: fdot switches off with the constraint, the Hessian term carries max(0, f).
    f_rates = np.where(f_active, np.einsum("ilk,ik->il", f_gradients, offset_rate), 0.0)
    region_force_rate = p["kl"] * (
        np.einsum("il,ilk->ik", f_rates, f_gradients)
        + np.einsum("il,l->i", f_positive, 2.0 * f_signs)[:, None] * offset_rate
    )

    # Pairs, eq. 9: g_ij = r^2 - |x_i - x_j|^2 on the full N x N matrix.
    pair_offset = positions[:, None, :] - positions[None, :, :]           # (N, N, 2)
    pair_rate = velocities[:, None, :] - velocities[None, :, :]
    g_values = p["r"] ** 2 - np.sum(pair_offset**2, axis=2)
    # A robot is not its own neighbour: g_ii = r^2 > 0 would add a spurious term to V.
    np.fill_diagonal(g_values, -np.inf)
    g_active = g_values > 0.0
    g_positive = np.where(g_active, g_values, 0.0)
    g_gradients = -2.0 * pair_offset                                       # eq. 13 gradient

    # eq. 13: drho_i = sum_j k_ij max(0, g_ij) grad g_ij
    pair_force = p["kij"] * np.einsum("ij,ijk->ik", g_positive, g_gradients)
    # eqs. 33-34 with d/dt dx_ij = v_i - v_j and Hessian -2 I.
    g_rates = np.where(g_active, np.einsum("ijk,ijk->ij", g_gradients, pair_rate), 0.0)
    pair_force_rate = p["kij"] * (
        np.einsum("ij,ijk->ik", g_rates, g_gradients)
        - 2.0 * np.einsum("ij,ijk->ik", g_positive, pair_rate)
    )

    combined = p["alpha"] * region_force + p["gamma"] * pair_force
    reference_velocity = v_o - combined                                                  # eq. 14
    reference_acceleration = a_o - p["alpha"] * region_force_rate - p["gamma"] * pair_force_rate  # eq. 15
    sliding = velocities - reference_velocity                                            # eq. 16
    return {
        "f_positive": f_positive,
        "g_positive": g_positive,
        "combined": combined,
        "reference_velocity": reference_velocity,
        "reference_acceleration": reference_acceleration,
        "sliding": sliding,
    }


def _state_rate(t, state, p):
    """Right-hand side for (positions, velocities, theta_hat), each (N, 2)."""
    positions, velocities, theta_hat = state
    terms = _controller_terms(t, positions, velocities, p)
    sliding = terms["sliding"]
    xr_dot = terms["reference_velocity"]
    xr_ddot = terms["reference_acceleration"]
    # eq. 19 with Y = [xr_ddot, xr_dot], so Y theta_hat = m_hat xr_ddot + d_hat xr_dot.
    control = (
        -p["Ks"] * sliding
        - p["kp"] * terms["combined"]
        + theta_hat[:, :1] * xr_ddot
        + theta_hat[:, 1:] * xr_dot
    )
    # Plant, eq. 1 for a point mass with linear damping: m a + d v = u.
    acceleration = (control - p["damping"] * velocities) / p["mass"]
    # eq. 20: theta_hat_dot = -L Y^T s
    theta_hat_rate = -p["adaptation_gain"] * np.column_stack(
        [np.sum(xr_ddot * sliding, axis=1), np.sum(xr_dot * sliding, axis=1)]
    )
    return (velocities, acceleration, theta_hat_rate)


def _lyapunov(t, state, p):
    """V of eq. 22 (the pair term counts each unordered pair twice, hence the 1/4)."""
    positions, velocities, theta_hat = state
    terms = _controller_terms(t, positions, velocities, p)
    theta_true = np.array([p["mass"], p["damping"]])
    kinetic = 0.5 * p["mass"] * np.sum(terms["sliding"] ** 2)
    estimation = 0.5 * np.sum((theta_true - theta_hat) ** 2) / p["adaptation_gain"]
    region = 0.5 * p["alpha"] * p["kp"] * p["kl"] * np.sum(terms["f_positive"] ** 2)
    pairs = 0.25 * p["gamma"] * p["kp"] * p["kij"] * np.sum(terms["g_positive"] ** 2)
    return kinetic + estimation + region + pairs


def _rk4_step(t, state, h, p):
    k1 = _state_rate(t, state, p)
    k2 = _state_rate(t + 0.5 * h, tuple(y + 0.5 * h * k for y, k in zip(state, k1)), p)
    k3 = _state_rate(t + 0.5 * h, tuple(y + 0.5 * h * k for y, k in zip(state, k2)), p)
    k4 = _state_rate(t + h, tuple(y + h * k for y, k in zip(state, k3)), p)
    return tuple(
        y + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d) for y, a, b, c, d in zip(state, k1, k2, k3, k4)
    )


def _positive_number(key, value, *, allow_zero=False):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(key, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(key, f"must be finite and {bound}, got {value!r}")
    return value


def simulate_naive(positions0, *, stop_time, step=1e-3, output_interval=0.01, r1=0.8, r2=1.7,
                   r=0.3, Ks=10.0, kp=10.0, kij=25.0, kl=1.0, alpha=1.0, gamma=1.0, mass=1.0,
                   damping=0.0, theta_hat0=(0.5, 0.0), adaptation_gain=1.0, **unknown) -> dict:
    """Simulate the paper's ring from rest with fixed-step RK4 and all-pairs distances.

    Returns ``{"time": (T,), "positions": (T, N, 2), "velocities": (T, N, 2),
    "theta_hat": (T, N, 2), "V": (T,)}`` sampled at t = k * output_interval; the
    integrator's time is always n * step, never a running sum. V is eq. 22.
    Raises ParameterError for bad arguments and FloatingPointError when the state stops
    being finite (the run diverged).
    """
    for key in unknown:
        close = difflib.get_close_matches(key, _SIMULATE_KEYS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ParameterError(key, f"unknown argument{hint}")

    positions0 = np.array(positions0, dtype=float)
    if positions0.ndim != 2 or positions0.shape[1] != 2 or positions0.shape[0] < 1:
        raise ParameterError("positions0", f"must have shape (N, 2), got {positions0.shape}")
    if not np.all(np.isfinite(positions0)):
        raise ParameterError("positions0", "must be finite")

    p = {key: _positive_number(key, value) for key, value in
         (("r1", r1), ("r2", r2), ("r", r), ("mass", mass), ("adaptation_gain", adaptation_gain))}
    p.update({key: _positive_number(key, value, allow_zero=True) for key, value in
              (("Ks", Ks), ("kp", kp), ("kij", kij), ("kl", kl), ("alpha", alpha),
               ("gamma", gamma), ("damping", damping))})
    if p["r1"] >= p["r2"]:
        raise ParameterError("r2", f"must exceed r1 = {p['r1']}, got {p['r2']}")
    theta_hat0 = np.array(theta_hat0, dtype=float)
    if theta_hat0.shape != (2,) or not np.all(np.isfinite(theta_hat0)):
        raise ParameterError("theta_hat0", "must be two finite numbers (m_hat, d_hat)")

    stop_time = _positive_number("stop_time", stop_time, allow_zero=True)
    step = _positive_number("step", step)
    output_interval = _positive_number("output_interval", output_interval)
    steps_per_output = round(output_interval / step)
    if steps_per_output < 1 or abs(steps_per_output * step - output_interval) > 1e-9 * output_interval:
        raise ParameterError("output_interval",
                             f"must be a whole multiple of step = {step}, got {output_interval}")
    # The tolerance keeps 1.0 / 0.01 from losing its last sample to round-off.
    n_outputs = int(math.floor(stop_time / output_interval + 1e-9)) + 1

    n_robots = positions0.shape[0]
    state = (positions0, np.zeros((n_robots, 2)), np.tile(theta_hat0, (n_robots, 1)))
    times = np.arange(n_outputs) * output_interval
    positions = np.empty((n_outputs, n_robots, 2))
    velocities = np.empty((n_outputs, n_robots, 2))
    theta_hat = np.empty((n_outputs, n_robots, 2))
    lyapunov = np.empty(n_outputs)

    step_index = 0
    # Overflow is caught below as a non-finite state and reported once, not warned per array.
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_outputs):
            if k > 0:
                for _ in range(steps_per_output):
                    state = _rk4_step(step_index * step, state, step, p)
                    step_index += 1
            if not all(np.all(np.isfinite(y)) for y in state):
                raise FloatingPointError(f"simulation diverged before t = {times[k]:.6g} s")
            positions[k], velocities[k], theta_hat[k] = state
            lyapunov[k] = _lyapunov(step_index * step, state, p)
    return {"time": times, "positions": positions, "velocities": velocities,
            "theta_hat": theta_hat, "V": lyapunov}


def main(argv=None):
    parser = argparse.ArgumentParser(description="Naive all-pairs baseline on the paper's ring.")
    parser.add_argument("--robots", type=int, default=100)
    parser.add_argument("--stop", type=float, default=1.0, help="simulated seconds")
    parser.add_argument("--step", type=float, default=1e-3)
    # The paper's 0.35 m grid is ~11 m wide at 1,000 robots: its corners are so far from the
    # ring that the start diverges at step 1e-3 (measured); a tighter grid keeps it finite.
    parser.add_argument("--spacing", type=float, default=0.35, help="start grid spacing in m")
    args = parser.parse_args(argv)
    try:
        start = paper_ring_grid(args.robots, args.spacing)
        began = time.perf_counter()
        result = simulate_naive(start, stop_time=args.stop, step=args.step)
        elapsed = time.perf_counter() - began
    except (ParameterError, FloatingPointError) as error:
        hint = " (try a smaller --spacing)" if isinstance(error, FloatingPointError) else ""
        parser.exit(2, f"naive.py: {error}{hint}\n")
    per_simulated = elapsed / args.stop if args.stop > 0 else float("nan")
    print(f"robots {args.robots}  stop {args.stop:g} s  step {args.step:g} s  spacing {args.spacing:g} m")
    print(f"wall seconds per simulated second: {per_simulated:.4g}")
    print(f"final V: {result['V'][-1]:.10g}")


if __name__ == "__main__":
    main()
