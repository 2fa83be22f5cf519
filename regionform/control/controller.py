"""The region following controller of Cheah, Hou and Slotine, eqs. 8-20.

Plain functions of arrays, vectorised over the active robots; no state lives here.
Shapes: N robots, ``dim`` position coordinates, ``dof`` generalised coordinates
(``dof >= dim``; the region and the spacing act on the first ``dim``), M objectives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Gains:
    """Controller constants (paper eqs. 8, 13, 14, 19, 20)."""

    Ks: np.ndarray  # (dof,) diagonal of K_s
    kp: float
    kij: float
    kl: np.ndarray  # (M,)
    alpha: float
    gamma: float
    r: float
    adaptation_gain: np.ndarray  # (p,) diagonal of L
    adapt: bool


def region_terms(f, grad, hess, kl, dv, frame_rate=None):
    """Region force dxi (eq. 8) and its time derivative (eqs. 31-32).

    dxi_i      = sum_l k_l max(0, f_l) grad f_l
    dxi_dot_i  = sum_l k_l f_l_dot grad f_l + k_l max(0, f_l) hess f_l dv_i
    with f_l_dot = grad f_l . dv_i where f_l > 0 and 0 elsewhere (eq. 32), dv_i = x_i' - x_o'.

    A rotating and scaling region (regionform.motion.region_motion) passes dv_i = x_i' - w(x_i, t) and
    ``frame_rate`` = Omega - (s'/s) I: its gradients also turn and shrink with the frame,
    d/dt grad f_l = hess f_l dv_i + (Omega - (s'/s) I) grad f_l (docs/dynamic_regions.md).
    """
    w = kl * np.maximum(f, 0.0)  # (N, M)
    dxi = np.einsum("nm,nmk->nk", w, grad)
    fdot = np.where(f > 0.0, np.einsum("nmk,nk->nm", grad, dv), 0.0)
    hess_dv = np.einsum("nmkl,nl->nmk", hess, dv)
    dxi_dot = np.einsum("nm,nmk->nk", kl * fdot, grad) + np.einsum("nm,nmk->nk", w, hess_dv)
    if frame_rate is not None:
        dxi_dot += dxi @ np.asarray(frame_rate).T  # sum_l k_l max(0, f_l) (Omega - (s'/s) I) grad f_l
    return dxi, dxi_dot


def spacing_terms(pos, vel, pi, pj, r, kij, n):
    """Inter-robot force drho (eqs. 9, 13) and its time derivative (eqs. 33-34).

    g_ij = r^2 - |x_i - x_j|^2, grad g_ij = -2 (x_i - x_j), hess g_ij = -2 I:
    drho_i     = sum_j k_ij max(0, g_ij) (-2 dx_ij)
    drho_dot_i = sum_j k_ij [g_ij_dot (-2 dx_ij) + max(0, g_ij) (-2 dv_ij)],
    g_ij_dot = -2 dx_ij . dv_ij where g_ij > 0 (eq. 34). Pairs (pi, pj) are unordered, i < j;
    by eq. 11 robot j receives the opposite of robot i's term. Indices are into ``pos`` (n rows).
    ``r`` and ``kij`` are scalars or per-pair arrays (groups.pair_spacing_terms): the same
    elementwise operations either way, so the results are bit-identical.
    """
    dim = pos.shape[1]
    dx = pos[pi] - pos[pj]
    g = r * r - np.einsum("pk,pk->p", dx, dx)
    close = g > 0.0
    drho = np.zeros((n, dim))
    drho_dot = np.zeros((n, dim))
    if not close.any():
        return drho, drho_dot
    ci, cj = pi[close], pj[close]
    per_pair = np.ndim(kij) > 0
    if per_pair:
        kij = kij[close]
    dx = dx[close]
    g = g[close]
    dvij = vel[ci] - vel[cj]
    gdot = -2.0 * np.einsum("pk,pk->p", dx, dvij)
    force = (-2.0 * kij * g)[:, None] * dx
    scale = -2.0 * kij
    force_dot = (scale[:, None] if per_pair else scale) * (gdot[:, None] * dx + g[:, None] * dvij)
    for k in range(dim):
        drho[:, k] = np.bincount(ci, force[:, k], n) - np.bincount(cj, force[:, k], n)
        drho_dot[:, k] = np.bincount(ci, force_dot[:, k], n) - np.bincount(cj, force_dot[:, k], n)
    return drho, drho_dot


def reference_velocity(vo, ao, dxi, dxi_dot, drho, drho_dot, alpha, gamma, dof):
    """x_r' (eq. 14) and x_r'' (eq. 15) for all ``dof`` coordinates.

    Coordinates beyond the position (e.g. a vessel's heading) have no objective: their
    reference rate is zero, so the controller only damps them.
    """
    n, dim = dxi.shape
    xr_dot = np.zeros((n, dof))
    xr_ddot = np.zeros((n, dof))
    xr_dot[:, :dim] = vo - alpha * dxi - gamma * drho
    xr_ddot[:, :dim] = ao - alpha * dxi_dot - gamma * drho_dot
    return xr_dot, xr_ddot


def control(model, q, v, theta_hat, xr_dot, xr_ddot, dxi, drho, gains: Gains):
    """Sliding vector s (eq. 16), control u (eq. 19) and adaptation rate (eq. 20).

    s = x' - x_r',  u = -K_s s - k_p (alpha dxi + gamma drho) + Y(x, x', x_r', x_r'') theta_hat,
    theta_hat' = -L Y^T s.
    """
    dim = dxi.shape[1]
    s = v - xr_dot
    u = -gains.Ks * s + model.y_theta(q, v, xr_dot, xr_ddot, theta_hat)
    u[:, :dim] -= gains.kp * (gains.alpha * dxi + gains.gamma * drho)
    if gains.adapt:
        theta_hat_dot = -gains.adaptation_gain * model.y_transpose_s(q, v, xr_dot, xr_ddot, s)
    else:
        theta_hat_dot = np.zeros_like(theta_hat)
    return s, u, theta_hat_dot


def lyapunov(model, q, s, theta, theta_hat, f, pair_g, gains: Gains, pair_weight=None):
    """The Lyapunov-like function V of eq. 22, all four terms.

    V = sum_i 1/2 s_i^T M_i s_i + sum_i 1/2 dtheta_i^T L_i^-1 dtheta_i
      + sum_i 1/2 alpha_i k_p,i sum_l k_l max(0, f_l)^2
      + 1/4 gamma k_p sum_i sum_{j in N_i} k_ij max(0, g_ij)^2.
    ``pair_g`` holds g_ij once per unordered pair, so the last double sum is twice its sum.
    Without adaptation L^-1 is taken as the identity: the term is then constant.

    Gains are scalars (one group: the constants factor out of the sums) or one row per robot
    (several groups, docs/groups.md); then ``pair_weight`` is gamma k_p k_ij per pair.
    """
    dtheta = theta - theta_hat
    inv_l = 1.0 / gains.adaptation_gain if gains.adapt else np.ones_like(gains.adaptation_gain)
    # ndarray.sum: np.sum's reduction without its dispatch (V is measured at every output point)
    kinetic = float(model.kinetic(q, s, theta).sum())
    estimate = 0.5 * float((dtheta * dtheta * inv_l).sum())
    if pair_weight is None:
        region = 0.5 * gains.alpha * gains.kp * float((gains.kl * np.maximum(f, 0.0) ** 2).sum())
        spacing = 0.5 * gains.gamma * gains.kp * gains.kij * float((np.maximum(pair_g, 0.0) ** 2).sum())
    else:
        region = 0.5 * float((gains.alpha * gains.kp * gains.kl * np.maximum(f, 0.0) ** 2).sum())
        spacing = 0.5 * float((pair_weight * np.maximum(pair_g, 0.0) ** 2).sum())
    return kinetic + estimate + region + spacing


def scaling_rate(growth, pair_g, pair_dx2, gains: Gains) -> float:
    """The term a scaling region adds to dV/dt (docs/dynamic_regions.md, after eq. 30):

    -2 gamma k_p (s'/s) sum_pairs k_ij max(0, g_ij) |x_i - x_j|^2,

    ``pair_g`` and ``pair_dx2`` once per unordered pair. Rotation adds nothing (dx . Omega dx = 0).
    With adaptation (or exact estimates) dV/dt = -sum s^T (K_s + D) s - k_p sum |alpha dxi +
    gamma drho|^2 + this, so max(0, this) bounds V's rate of rise.
    """
    return -2.0 * gains.gamma * gains.kp * gains.kij * float(growth) * float(np.sum(np.maximum(pair_g, 0.0) * pair_dx2))
