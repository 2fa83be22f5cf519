"""Swarm structures and the one closed-loop right-hand side (eqs. 1, 8-20) with V (eq. 22).

A swarm structure says, for the active robots, what region each one follows and with which
gains; the closed loop below is the same for every structure. Two structures exist:

- :class:`OneGroup`: one region, one frame source (regionform.motion.frames), one set of gains,
  the paper's swarm;
- several groups (regionform.control.groups): a composition of one-group structures, each robot
  following its own group's region, with per-pair r_ij, k_ij (docs/groups.md).

The interface a structure implements (and what the engine and the steppers call):

``view(members, all_active)``
    the structure for these active robots (0-based indices, in the engine's order), with
    ``gains`` (one row per robot or uniform), ``forcing(t, pos, vel)`` (eqs. 3, 8, 31-32:
    :class:`Forcing`), ``pair_constants(i, j)`` (r_ij, k_ij), ``pair_weight(i, k_ij)`` (the
    spacing weight of V, None when uniform), ``max_violation(pos, details)`` and
    ``extra_metrics(pos, pairs, details)``;
``reference(t)``, ``motion``, ``moving``, ``uniform``
    x_o(t), the region's motion (None: translating), whether it turns / scales now, and
    whether one region and one set of gains hold for every robot (what the compiled path needs);
``set_external_reference`` / ``set_external_motion`` / ``check_step`` / ``frame_state`` /
``set_frame_state``
    the host-driven frame source, and its part of a saved state;
``rise_bound(t, pos, pairs, measure)``
    a bound on dV/dt where V may rise by design (a scaling region, groups moving apart).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..metrics import empty_metrics
from ..motion.frames import RegionFrames
from .controller import control, lyapunov, reference_velocity, region_terms, scaling_rate, spacing_terms
from .neighbours import nearest_spacing

# measure(): robots with every objective f_l below -VIOLATION_SCREEN (m^2) are inside for sure.
VIOLATION_SCREEN = 1e-6


class Forcing(NamedTuple):
    """The region's part of the closed loop for the active robots at one stage."""

    f: np.ndarray         # (N, M) objectives (eq. 3)
    dxi: np.ndarray       # (N, dim) region force (eq. 8)
    dxi_dot: np.ndarray   # (N, dim) its rate (eqs. 31-32)
    carrier: np.ndarray   # x_o' or w(x_i, t), broadcast to (N, dim): the first term of eq. 14
    carrier_rate: np.ndarray  # x_o'' or dw/dt: the first term of eq. 15
    xo: np.ndarray        # x_o (dim,) of the region, or (G, dim) one per group
    vo: np.ndarray        # x_o' in the same shape
    frame: object         # motion.MotionFrame of a moving region, else None
    placement: tuple      # () or (R, s): the frame the region is evaluated in


class OneGroup:
    """The paper's swarm: every robot follows one region along one frame source with one set of gains."""

    uniform = True

    def __init__(self, region, frames: RegionFrames, gains):
        self.region = region
        self.frames = frames
        self.gains = gains
        self.dim = region.dim

    # the structure is its own view: nothing depends on who is active
    def view(self, members, all_active) -> OneGroup:
        return self

    @property
    def motion(self):
        return self.frames.motion

    @property
    def moving(self) -> bool:
        return self.frames.moving

    def reference(self, t: float):
        return self.frames.reference(t)

    def forcing(self, t, pos, vel) -> Forcing:
        c = self.frames.carriers(t, pos, vel)
        f, grad, hess = self.region.evaluate(pos, c.xo, *c.placement)
        dxi, dxi_dot = region_terms(f, grad, hess, self.gains.kl, vel - c.velocity, c.frame_rate)
        return Forcing(f, dxi, dxi_dot, c.velocity, c.acceleration, c.xo, c.vo, c.frame, c.placement)

    def pair_constants(self, pair_i, pair_j):
        return self.gains.r, self.gains.kij

    def pair_weight(self, pair_i, k_pair):
        return None  # uniform: gamma kp kij factors out of V's spacing sum

    def max_violation(self, pos, details) -> float:
        # The exact distance is costly (nearest points on the boundary): only robots not deep
        # inside need it; the margin covers round-off between f and Region.contains.
        near = np.max(details["f"], axis=1) > -VIOLATION_SCREEN
        distance = self.region.distance(pos[near], details["xo"], *details["placement"]) if near.any() else np.zeros(1)
        return float(distance.max())

    def extra_metrics(self, pos, pairs, details) -> dict:
        return {}

    def rise_bound(self, t, pos, pairs, measure) -> float:
        """The bound on dV/dt of a scaling region (docs/dynamic_regions.md):

        dV/dt <= 2 gamma k_p max(0, -s'/s) sum_pairs k_ij max(0, g_ij) |x_i - x_j|^2,

        0 for a static or only rotating region (then V is non-increasing, eq. 30).
        """
        if not self.moving:
            return 0.0
        pairs.update(pos, np.arange(len(pos)))
        dx = pos[pairs.i] - pos[pairs.j]
        dx2 = np.einsum("pk,pk->p", dx, dx)
        return max(0.0, scaling_rate(self.frames.frame(t).growth, self.gains.r**2 - dx2, dx2, self.gains))

    # ------------------------------------------------------------------ the host's frame
    def set_external_reference(self, time, enabled, position=None, velocity=None, acceleration=None) -> None:
        self.frames.set_external_reference(time, enabled, position, velocity, acceleration)

    def set_external_motion(self, time, enabled, **inputs) -> None:
        self.frames.set_external_motion(time, enabled, **inputs)

    def check_step(self, t, interval) -> None:
        self.frames.check_step(t, interval)

    @property
    def host_moves_region(self) -> bool:
        return self.frames.external_motion is not None

    def frame_state(self) -> tuple:
        return self.frames.get_state()

    def set_frame_state(self, external, external_motion) -> None:
        self.frames.set_state(external, external_motion)


def swarm_structure(scenario, gains):
    """The structure of a scenario: its groups' composition, or one group."""
    if scenario.groups is not None:
        return scenario.groups.structure(scenario.model.dim, gains.adapt, scenario.path)
    return OneGroup(scenario.region, RegionFrames(scenario.path, scenario.motion, scenario.model.dim), gains)


# ----------------------------------------------------------------------------- the closed loop

def closed_loop(model, view, pairs, t, q, v, theta_hat, theta, details=False):
    """Time derivatives of (q, v, theta_hat) of the active robots (eqs. 1, 8-20).

    x_r' = (carrier) - alpha dxi - gamma drho (eq. 14), x_r'' likewise (eq. 15), s (eq. 16),
    u (eq. 19), theta_hat' (eq. 20), q'' from eq. 1. ``details`` returns every term instead.
    """
    dim = view.dim
    pos, vel = q[:, :dim], v[:, :dim]
    fc = view.forcing(t, pos, vel)
    gains = view.gains
    r_pair, k_pair = view.pair_constants(pairs.i, pairs.j)
    drho, drho_dot = spacing_terms(pos, vel, pairs.i, pairs.j, r_pair, k_pair, len(q))
    xr_dot, xr_ddot = reference_velocity(fc.carrier, fc.carrier_rate, fc.dxi, fc.dxi_dot, drho, drho_dot,
                                         gains.alpha, gains.gamma, model.dof)
    s, u, theta_hat_dot = control(model, q, v, theta_hat, xr_dot, xr_ddot, fc.dxi, drho, gains)
    if details:
        return {"f": fc.f, "s": s, "u": u, "xo": fc.xo, "vo": fc.vo, "frame": fc.frame, "placement": fc.placement,
                "dxi": fc.dxi, "dxi_dot": fc.dxi_dot, "drho": drho, "drho_dot": drho_dot, "xr_dot": xr_dot,
                "xr_ddot": xr_ddot, "gains": gains, "r_pair": r_pair, "k_pair": k_pair}
    return v, model.accel(q, v, u, theta), theta_hat_dot


def swarm_metrics(model, view, pairs, q, theta, theta_hat, details) -> dict:
    """The metrics of the active robots from the closed loop's ``details``: V (eq. 22), the
    largest distance outside the region, the smallest spacing, the counts (metrics.METRIC_NAMES)."""
    n_active = len(q)
    if n_active == 0:
        return empty_metrics()
    pos = q[:, : view.dim]
    dx = pos[pairs.i] - pos[pairs.j]
    dx2 = np.einsum("pk,pk->p", dx, dx)
    pair_g = details["r_pair"] ** 2 - dx2
    details = {**details, "pair_dx": dx, "pair_g": pair_g}  # what extra_metrics may reuse
    weight = view.pair_weight(pairs.i, details["k_pair"])
    return {
        "V": lyapunov(model, q, details["s"], theta, theta_hat, details["f"], pair_g, details["gains"], weight),
        # a compiled stepper may hand in the distance it computed (the same numbers)
        "max_violation": details["max_violation"] if "max_violation" in details else view.max_violation(pos, details),
        "min_spacing": nearest_spacing(pos, pairs, dx2),
        "n_inside": int(np.count_nonzero((details["f"] <= 0.0).all(axis=1))),
        "n_active": n_active,
        **view.extra_metrics(pos, pairs, details),
    }
