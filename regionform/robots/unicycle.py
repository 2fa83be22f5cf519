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
rotating / scaling region (regionform.motion.region_motion) uses its velocity field w(p, t) for x_o'.
The derivation of dV_p/dt under the limits is in docs/unicycle.md; the controller and the
stepper that integrates the pose are regionform.control.unicycle_control.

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

from ..errors import RegionformError
from .dynamics import _POSITIVE, DynamicsModel

__all__ = ["UnicycleModel", "point_from_pose", "pose_from_point", "wheel_speeds", "saturation_factor",
           "point_velocity"]


class UnicycleModel(DynamicsModel):
    """Kinematic unicycle: no mass, no velocity state; regionform.control.unicycle_control integrates its pose.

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
    pose[:, 0] = state[:, 0] - lookahead * np.cos(th)  # column by column: column_stack costs more at N ~ 30
    pose[:, 1] = state[:, 1] - lookahead * np.sin(th)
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


def point_velocity(speeds, heading, lookahead):
    """p' = J(th) [v, w]."""
    c, s = np.cos(heading), np.sin(heading)
    v, w = speeds[:, 0], speeds[:, 1]
    return np.column_stack((v * c - lookahead * w * s, v * s + lookahead * w * c))
