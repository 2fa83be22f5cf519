"""The unicycle's kinematic controller and its stepper (regionform.engine.steppers' interface).

The robot (pose, point p, wheel speeds, limits) is regionform.robots.unicycle; here p is commanded
to follow x_r' of eq. 14 with s = 0,

    p'_cmd = x_o' - alpha dxi - gamma drho          (eqs. 8, 9, 13, 14)
    [v, w] = J^-1 p'_cmd,   then one common factor lambda = min(1, v_max/|v|, w_max/|w|),

and RK4 integrates the pose (docs/unicycle.md).
"""

from __future__ import annotations

import numpy as np

from ..robots.unicycle import point_from_pose, point_velocity, pose_from_point, saturation_factor, wheel_speeds
from .swarm import swarm_metrics

__all__ = ["commands", "state_commands", "spacing_force", "advance_unicycle", "refresh_point_velocity", "point_details",
           "potential_rate", "UnicycleStepper"]


def commands(swarm, pairs, t, point, heading, theta):
    """Commanded and limited inputs at one stage, for the active robots of a one-group
    ``swarm`` (regionform.control.swarm.OneGroup) with the pair list ``pairs``.

    Returns a dict: f (N, M), xo, frame (None for a translating region), placement (the
    region's frame for Region.evaluate), carrier (x_o' or w(p, t), N x 2), push = alpha dxi +
    gamma drho (N, 2), lam (N,), speeds = the limited [v, w] (N, 2) and point_velocity = the
    limited p' = lambda p'_cmd (N, 2).
    """
    gains = swarm.gains
    c = swarm.frames.carriers(t, point)
    f, grad, _ = swarm.region.evaluate(point, c.xo, *c.placement)
    carrier = c.velocity if c.frame is not None else np.broadcast_to(c.vo, point.shape)
    dxi = np.einsum("nm,nmk->nk", gains.kl * np.maximum(f, 0.0), grad)  # eq. 8
    drho = spacing_force(point, pairs.i, pairs.j, gains.r, gains.kij)
    push = gains.alpha * dxi + gains.gamma * drho
    wanted = carrier - push  # x_r' of eq. 14, commanded to p
    raw = wheel_speeds(wanted, heading, theta[:, 0])
    lam = saturation_factor(raw, theta[:, 1], theta[:, 2])
    return {"f": f, "xo": c.xo, "frame": c.frame, "placement": c.placement, "carrier": carrier, "push": push,
            "lam": lam, "speeds": lam[:, None] * raw, "point_velocity": lam[:, None] * wanted}


def spacing_force(point, pair_i, pair_j, r, kij):
    """drho_i = sum_j k_ij max(0, g_ij) (-2 (p_i - p_j)), g_ij = r^2 - |p_i - p_j|^2 (eqs. 9, 13).

    controller.spacing_terms without the rate (eqs. 33-34), which a kinematic controller
    does not need; the same sums in the same order, so the same numbers.
    """
    n = len(point)
    drho = np.zeros((n, 2))
    dx = point[pair_i] - point[pair_j]
    g = r * r - np.einsum("pk,pk->p", dx, dx)
    close = g > 0.0
    if not close.any():
        return drho
    ci, cj = pair_i[close], pair_j[close]
    force = (-2.0 * kij * g[close])[:, None] * dx[close]
    for k in range(2):  # the two coordinates, not robots
        drho[:, k] = np.bincount(ci, force[:, k], n) - np.bincount(cj, force[:, k], n)
    return drho


def _pose_rates(engine, t, pose, theta):
    """d/dt (x, y, th) of the unicycle kinematics under the limited commands."""
    point = point_from_pose(pose, theta[:, 0])
    c = commands(engine.swarm, engine.pairs, t, point, pose[:, 2], theta)
    v, w = c["speeds"][:, 0], c["speeds"][:, 1]
    return np.column_stack((v * np.cos(pose[:, 2]), v * np.sin(pose[:, 2]), w)), c


def _rk4_pose_step(engine, t, h, pose, theta):
    """One RK4 step of the pose; also the RK4-weighted [v, w] and p' actually applied."""
    k1, c1 = _pose_rates(engine, t, pose, theta)
    k2, c2 = _pose_rates(engine, t + 0.5 * h, pose + 0.5 * h * k1, theta)
    k3, c3 = _pose_rates(engine, t + 0.5 * h, pose + 0.5 * h * k2, theta)
    k4, c4 = _pose_rates(engine, t + h, pose + h * k3, theta)
    sixth = h / 6.0
    pose = pose + sixth * (k1 + 2.0 * (k2 + k3) + k4)
    # a convex combination of limited stage inputs: within the limits too
    applied = (c1["speeds"] + 2.0 * (c2["speeds"] + c3["speeds"]) + c4["speeds"]) / 6.0
    return pose, applied, [c["speeds"] for c in (c1, c2, c3, c4)]


def speed_limit(theta) -> float:
    """Largest |p'| any robot can reach: |p'|^2 = v^2 + l^2 w^2 <= v_max^2 + l^2 w_max^2."""
    if not len(theta):
        return 0.0
    return float(np.sqrt(np.max(theta[:, 1] ** 2 + (theta[:, 0] * theta[:, 2]) ** 2)))


def advance_unicycle(engine, t: float, h: float, n: int) -> None:
    """n RK4 steps of length h of the active unicycles (UnicycleStepper.advance).

    Leaves ``engine.wheel_speeds`` (N, 2) = the [v, w] applied in the last step (RK4 weights)
    and ``engine.stage_wheel_speeds`` = the largest |v| and |w| of any stage of the advance,
    per robot (N, 2): what tests check against the limits. The divergence guard applies.
    """
    q, v, th, theta = engine.active_state()
    if not len(q):
        return
    members = np.arange(len(q))
    lookahead = theta[:, 0]
    pose = pose_from_point(q, lookahead)
    margin = 1.5 * speed_limit(theta) * h
    stage_max = np.zeros((len(q), 2))
    for k in range(n):
        engine.pairs.update(q[:, :2], members, margin=margin)
        pose, applied, stages = _rk4_pose_step(engine, t + k * h, h, pose, theta)
        for speeds in stages:  # four stages, not robots
            np.maximum(stage_max, np.abs(speeds), out=stage_max)
        q_new = np.empty_like(q)
        q_new[:, :2] = point_from_pose(pose, lookahead)
        q_new[:, 2] = pose[:, 2]
        v_new = np.empty_like(v)
        v_new[:, :2] = point_velocity(applied, pose[:, 2], lookahead)
        v_new[:, 2] = applied[:, 1]
        engine.check_state(t + (k + 1) * h, q_new, v_new, th)
        q, v = q_new, v_new
        engine.store_active(q, v, th)
    _record(engine, "wheel_speeds", applied)
    _record(engine, "stage_wheel_speeds", stage_max)
    refresh_point_velocity(engine, t + n * h)


def _record(engine, name, active_values) -> None:
    """engine.<name> = a new (n_robots, 2) array: the active robots' rows, zeros for the others."""
    if len(active_values) == engine.n_robots:  # all active: the rows are the robots
        setattr(engine, name, np.array(active_values, dtype=float))
        return
    full = np.zeros((engine.n_robots, 2))
    full[engine.members] = active_values
    setattr(engine, name, full)


def numpy_state_commands(engine, t: float, q, theta) -> dict:
    """:func:`commands` at the stored states q (p_x, p_y, th) of the active robots."""
    return commands(engine.swarm, engine.pairs, t, q[:, :2], q[:, 2], theta)


def state_commands(engine, t: float, q, theta, compute=numpy_state_commands) -> dict:
    """:func:`commands` of the active robots (``q``, ``theta``) at time t, the pair list up to date,
    by ``compute(engine, t, q, theta)`` (a compiled stepper's holds at least f, xo, speeds and
    point_velocity, the same numbers).

    The last refresh_point_velocity of a step and the measure() of the output point that
    follows ask for the same commands: they are kept (``engine.unicycle_commands``) and handed
    out again while the time, the state, the pair list, the swarm and its frame source's
    state are the ones they were computed from (the same numbers, computed once).
    """
    frames = engine.swarm.frames
    depends = (engine.pairs.i, engine.pairs.j, engine.swarm, frames.external, frames.motion, theta, compute)
    kept = getattr(engine, "unicycle_commands", None)
    if (kept is not None and kept[0] == t and all(a is b for a, b in zip(kept[1], depends))
            and np.array_equal(kept[2], q)):
        return kept[3]
    c = compute(engine, t, q, theta)
    engine.unicycle_commands = (t, depends, q.copy(), c)
    return c


def refresh_point_velocity(engine, t: float, compute=numpy_state_commands) -> None:
    """Set v = (p', th') of the current state at time t (the outputs robot[i].vx, .vy), the
    commands from ``compute`` (as :func:`state_commands`)."""
    q, v, th, theta = engine.active_state()
    if not len(q):
        return
    engine.pairs.update(q[:, :2])  # the rows are the active robots (members 0..N-1)
    c = state_commands(engine, t, q, theta, compute)
    v = np.empty_like(q)
    v[:, :2] = c["point_velocity"]
    v[:, 2] = c["speeds"][:, 1]
    engine.store_active(q, v, th)


def point_details(engine, t, q, theta) -> dict:
    """The closed loop's terms that swarm.swarm_metrics reads: f, s (zero: no sliding vector),
    x_o, the region's frame, the gains and the pair constants."""
    c = state_commands(engine, t, q, theta)
    gains = engine.gains
    return {"f": c["f"], "s": np.zeros_like(q), "xo": c["xo"], "frame": c["frame"], "placement": c["placement"],
            "gains": gains, "r_pair": gains.r, "k_pair": gains.kij}


def potential_rate(engine) -> dict:
    """dV_p/dt at the current state (docs/unicycle.md), for a translating region:

    dV_p/dt = -k_p sum_i lambda_i |e_i|^2 - k_p sum_i (1 - lambda_i) e_i . x_o',
    e_i = alpha dxi_i + gamma drho_i. Returns both sums (without -k_p) and their total.
    """
    q, _, _, theta = engine.active_state()
    engine.pairs.update(q[:, :2], np.arange(len(q)))
    c = commands(engine.swarm, engine.pairs, engine.time, q[:, :2], q[:, 2], theta)
    e, lam = c["push"], c["lam"]
    descent = float(np.sum(lam * np.einsum("nk,nk->n", e, e)))
    lag = float(np.sum((1.0 - lam) * np.einsum("nk,nk->n", e, c["carrier"])))
    kp = engine.gains.kp
    return {"descent": descent, "lag": lag, "rate": -kp * (descent + lag)}


class UnicycleStepper:
    """The unicycle's own stepper (regionform.engine.steppers): RK4 on the pose, the controlled point
    stored. Its parameters are known, so the estimates are the true values (nothing adapts)."""

    name = "numpy"

    def runs_now(self, swarm) -> bool:
        return True

    def start(self, engine) -> None:
        engine.theta_hat = engine.theta.copy()
        refresh_point_velocity(engine, engine.time)  # v holds p' of the state, from the start

    def advance(self, engine, t: float, h: float, n: int) -> None:
        advance_unicycle(engine, t, h, n)

    def measure(self, engine, q, v, th, theta) -> dict:
        details = point_details(engine, engine.time, q, theta)
        return swarm_metrics(engine.model, engine.swarm_view(), engine.pairs, q, theta, th, details)

