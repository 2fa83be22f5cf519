"""Unicycle (differential-drive) robots under the region following controller.

A unicycle has the pose (x, y, th) (axle midpoint and heading) and the inputs v (forward
speed) and w (turning rate), limited to |v| <= v_max, |w| <= w_max:

    x' = v cos th,  y' = v sin th,  th' = w.

It cannot move sideways, so the controller acts on the point a distance l > 0 ahead of the
axle (the near-identity diffeomorphism the Robotarium uses):

    p = (x, y) + l (cos th, sin th),   p' = J(th) [v, w]^T,
    J(th) = [[cos th, -l sin th], [sin th, l cos th]],   det J = l > 0.

Kinematic version of the paper's controller: p is commanded to follow x_r' of eq. 14 with
s = 0 (there is no velocity state to slide on),

    p'_cmd = x_o' - alpha dxi - gamma drho          (eqs. 8, 9, 13, 14)
    [v, w] = J^-1 p'_cmd,   then one common factor lambda = min(1, v_max/|v|, w_max/|w|)

scales both inputs, so the limited p' = lambda p'_cmd keeps the commanded direction. A
rotating / scaling region (regionform.motion) uses its velocity field w(p, t) for x_o'.
The derivation of dV_p/dt under the limits is in docs/unicycle.md.

What the engine stores: ``q = (p_x, p_y, th)`` (the controlled point, so that every metric,
neighbour list, event and output of the engine works on p unchanged) and ``v[:, :2] = p'``
at the current state (``v[:, 2] = th'``). Each RK4 step integrates the pose (x, y, th)
itself: the point is converted to the axle at the start of a communication step and back
after every step. Parameters per robot (columns of theta): lookahead l, v_max, w_max. They
are known exactly (nothing to adapt): the engine sets theta_hat = theta, so the estimate
term of eq. 22 vanishes and the engine's V is the potential part V_p of eq. 22.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

from .dynamics import _POSITIVE, DynamicsModel
from .errors import RegionformError
from .swarm import swarm_metrics

__all__ = ["UnicycleModel", "point_from_pose", "pose_from_point", "wheel_speeds", "saturation_factor",
           "commands", "spacing_force", "advance_unicycle", "refresh_point_velocity", "point_details", "potential_rate",
           "UnicycleStepper"]


class UnicycleModel(DynamicsModel):
    """Kinematic unicycle: no mass, no velocity state; :class:`UnicycleStepper` integrates its pose.

    theta columns: ``lookahead`` (l, m), ``v_max`` (m/s), ``w_max`` (rad/s), all > 0.
    Defaults: l = 0.1 m, v_max = 1 m/s, w_max = 5 rad/s (enough for the paper's path, whose
    speed reaches 1.12 m/s only briefly).
    """

    name = "unicycle"
    dof = 3  # stored coordinates: p_x, p_y, th
    dim = 2
    kinematic = True
    param_names = ("lookahead", "v_max", "w_max")
    _defaults = MappingProxyType({"lookahead": 0.1, "v_max": 1.0, "w_max": 5.0})
    _signs = MappingProxyType({"lookahead": _POSITIVE, "v_max": _POSITIVE, "w_max": _POSITIVE})

    def _no_dynamics(self, *args, **kwargs):
        raise RegionformError("the unicycle model is kinematic: it has no eq. 1 (the engine integrates its pose)")

    accel = regressor = y_theta = y_transpose_s = mass_matrix = coriolis_matrix = damping_matrix = _no_dynamics

    def kinetic(self, q, s, theta):
        return np.zeros(np.shape(q)[0])  # no s^T M s term: V is the potential part V_p

    def dissipation(self, q, v, s, theta):
        return np.zeros(np.shape(q)[0])


# ----------------------------------------------------------------------------- geometry


def point_from_pose(pose, lookahead):
    """p = (x, y) + l (cos th, sin th) for poses (N, 3); returns (N, 2)."""
    th = pose[:, 2]
    return pose[:, :2] + lookahead[:, None] * np.column_stack((np.cos(th), np.sin(th)))


def pose_from_point(state, lookahead):
    """The pose (x, y, th) (N, 3) of stored states (p_x, p_y, th): the inverse of point_from_pose."""
    th = state[:, 2]
    pose = np.empty((state.shape[0], 3))
    pose[:, :2] = state[:, :2] - lookahead[:, None] * np.column_stack((np.cos(th), np.sin(th)))
    pose[:, 2] = th
    return pose


def wheel_speeds(point_velocity, heading, lookahead):
    """[v, w] = J(th)^-1 p' (N, 2): v = e . p', w = e_perp . p' / l with e = (cos th, sin th)."""
    c, s = np.cos(heading), np.sin(heading)
    out = np.empty((heading.shape[0], 2))
    out[:, 0] = c * point_velocity[:, 0] + s * point_velocity[:, 1]
    out[:, 1] = (c * point_velocity[:, 1] - s * point_velocity[:, 0]) / lookahead
    return out


def saturation_factor(speeds, v_max, w_max):
    """lambda = min(1, v_max/|v|, w_max/|w|) per robot, written without a division by zero."""
    return 1.0 / np.maximum(1.0, np.maximum(np.abs(speeds[:, 0]) / v_max, np.abs(speeds[:, 1]) / w_max))


# ----------------------------------------------------------------------------- controller


def commands(swarm, pairs, t, point, heading, theta):
    """Commanded and limited inputs at one stage, for the active robots of a one-group
    ``swarm`` (regionform.swarm.OneGroup) with the pair list ``pairs``.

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
        v_new[:, :2] = _point_velocity(applied, pose[:, 2], lookahead)
        v_new[:, 2] = applied[:, 1]
        engine.check_state(t + (k + 1) * h, q_new, v_new, th)
        q, v = q_new, v_new
        engine.store_active(q, v, th)
    _record(engine, "wheel_speeds", applied)
    _record(engine, "stage_wheel_speeds", stage_max)
    refresh_point_velocity(engine, t + n * h)


def _point_velocity(speeds, heading, lookahead):
    """p' = J(th) [v, w]."""
    c, s = np.cos(heading), np.sin(heading)
    v, w = speeds[:, 0], speeds[:, 1]
    return np.column_stack((v * c - lookahead * w * s, v * s + lookahead * w * c))


def _record(engine, name, active_values) -> None:
    full = np.zeros((engine.n_robots, 2))
    full[engine.members] = active_values
    setattr(engine, name, full)


def refresh_point_velocity(engine, t: float) -> None:
    """Set v = (p', th') of the current state at time t (the outputs robot[i].vx, .vy)."""
    q, v, th, theta = engine.active_state()
    if not len(q):
        return
    engine.pairs.update(q[:, :2], np.arange(len(q)))
    c = commands(engine.swarm, engine.pairs, t, q[:, :2], q[:, 2], theta)
    v = np.empty_like(q)
    v[:, :2] = c["point_velocity"]
    v[:, 2] = c["speeds"][:, 1]
    engine.store_active(q, v, th)


def point_details(engine, t, q, theta) -> dict:
    """The closed loop's terms that swarm.swarm_metrics reads: f, s (zero: no sliding vector),
    x_o, the region's frame, the gains and the pair constants."""
    c = commands(engine.swarm, engine.pairs, t, q[:, :2], q[:, 2], theta)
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
    """The unicycle's own stepper (regionform.steppers): RK4 on the pose, the controlled point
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


UnicycleModel.stepper = UnicycleStepper


def _compiled_stepper():
    from .unicycle_stepper import UnicycleCompiledStepper  # numba only when an engine asks

    return UnicycleCompiledStepper


UnicycleModel.compiled_stepper = staticmethod(_compiled_stepper)
