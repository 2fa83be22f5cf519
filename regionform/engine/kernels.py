"""Compiled fast path of the engine: whole RK4 steps of the point-mass swarm in numba.

The numpy engine spends its time in call overhead (about 90 numpy calls per right-hand
side at N = 100, see benchmarks/README.md), not in arithmetic. Here one compiled call
advances k whole RK4 steps of the paper's robots (M = m I, C = 0, D = d I, theta = (m, d))
under quadratic objectives f_l(d) = d^T A_l d + b_l.d + c_l, d = x - x_o - offset_l
(eq. 3), with the same formulas, in the same order, as the numpy path:

- region force dxi and its rate (eqs. 8, 31-32),
- inter-robot force drho and its rate over the sorted Verlet pair list (eqs. 9, 13, 33-34),
  summed as the numpy path's two bincounts (one for the i side, one for the j side),
- x_r', x_r'' (eqs. 14-15), s (eq. 16), u (eq. 19), theta_hat' (eq. 20), q'' from eq. 1.

The region reference x_o, x_o', x_o'' at every stage time is computed by the caller.
Before each step after the first the kernel applies the rebuild rule of
:class:`~regionform.control.neighbours.VerletPairs` (some robot moved more than half the skin,
counting 1.5 max|v| h for the coming step) and returns early when the list is stale, so
the pair lists, and therefore the numbers, follow the numpy path's rebuild schedule. Within
a call it sums over the list's near pairs only (see _advance: the others cannot be within r).
After each step it applies the engine's divergence guard; on failure the state is left at the
last good step. The state is held as (2, N) columns so that the per-robot loops run on several
robots at once. No allocation happens inside the step loop: every buffer is in ``work``.

numba is optional. Without it (or with ``REGIONFORM_KERNEL=numpy``) the engine uses numpy.

FMU caching: numba keys its on-disk cache by the source file's path and time stamp; the
FMU's package copy is extracted to a fresh temporary folder each time, so its cache would
always miss (~10 s of compilation per start). :func:`use_stable_copy` copies this file once
to ``$REGIONFORM_CACHE_DIR`` (default ``~/.cache/regionform``) in a folder named by the
file's content hash and loads it from there as the top-level module
``regionform_kernels_<hash>`` (numba's cached code refers to its module by name, so the
name must not carry the build's package name), so every extraction of every build with
the same kernels.py shares one cache. Its companions (:data:`COMPANIONS`: frame_kernels.py,
turning / scaling regions and 3-D; unicycle_kernels.py; vessel_kernels.py; measure_kernels.py, the
frames and exact distances of the output points) are copied and loaded alongside in the same way.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

# No package-relative imports: the FMU loads this file as a top-level module (see use_stable_copy).
try:
    import numba

    AVAILABLE = True
except ImportError:  # numba is the optional extra [fast]
    numba = None
    AVAILABLE = False

KERNEL_ENV = "REGIONFORM_KERNEL"
KERNEL_CHOICES = ("auto", "numba", "numpy")
CACHE_ENV = "REGIONFORM_CACHE_DIR"

STATUS_DONE = 0
STATUS_REBUILD = 1  # the pair list went stale: rebuild, then call again for the rest
STATUS_NOT_FINITE = 2
STATUS_TOO_FAST = 3

# work buffers, each (2, N): the x components of all robots, then the y components
_QS, _TS, _K = 0, 1, 2                  # stage q, theta_hat; k1..k4 of q, v, theta_hat at 2 + 3 * stage + {0, 1, 2}
_Q, _V, _TH, _QN, _VN, _TN = 14, 15, 16, 17, 18, 19  # state and candidate next state (swapped each step)
_THETA, _PLUS, _MINUS, _PLUS_DOT, _MINUS_DOT = 20, 21, 22, 23, 24
_XI, _RATE_A, _RATE_B = 25, 26, 27      # sums over the objectives (eqs. 8, 31-32)
_NEAR_REFERENCE, _N_WORK = 28, 29       # positions where the near pairs were taken
_NEAR_MARGIN = 0.25                     # near pairs: within (1 + this) r


def requested_kernel() -> str:
    """The path asked for by ``REGIONFORM_KERNEL``, lower-cased ("auto" when unset).

    The caller checks it against :data:`KERNEL_CHOICES` (and raises ParameterError).
    """
    return os.environ.get(KERNEL_ENV, "auto").strip().lower() or "auto"


def quadratic_forms(region, dim: int = 2):
    """(offsets (M, dim), matrices (M, dim, dim), linear (M, dim), constants (M,)) or None.

    None when some objective does not expose its quadratic form (then only numpy can run it).
    """
    try:
        objectives = region.objectives
        offsets = np.array([o.offset for o in objectives], dtype=float).reshape(-1, dim)
        matrices = np.array([o.matrix for o in objectives], dtype=float).reshape(-1, dim, dim)
        linear = np.array([o.linear for o in objectives], dtype=float).reshape(-1, dim)
        constants = np.array([o.constant for o in objectives], dtype=float).reshape(-1)
    except (AttributeError, TypeError, ValueError):
        return None
    if not (len(offsets) == len(matrices) == len(linear) == len(constants) >= 1):
        return None
    return offsets, matrices, linear, constants


def unsupported_reason(model, region) -> str | None:
    """Why the compiled path cannot run this swarm (None when it can)."""
    if not AVAILABLE:
        return "numba is not installed (pip install 'regionform[fast]')"
    if getattr(model, "name", None) != "point_mass" or model.dim != 2 or model.dof != 2:
        return f"the compiled path covers the point_mass model only, not {getattr(model, 'name', model)!r}"
    if quadratic_forms(region) is None:
        return "the region does not expose quadratic objectives"
    return None


# ----------------------------------------------------------------------------- compiled code

def _jit(function):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else function


@_jit
def _rhs(x, vel, th, theta, xo0, xo1, vo0, vo1, ao0, ao1, pair_i, pair_j, n_pairs, offsets, hessians, linear,
         constants, kl, ks, gain, scalars, kv, kt, work, f_out, s_out, record):
    """Derivatives of v and theta_hat of all robots at one stage (eqs. 1, 8-20; q' = v); arrays (2, N).

    Each robot's numbers come from the numpy path's operations in its order; robots are the
    inner loops (per objective, then for eqs. 14-20) so that they are computed several at once.
    """
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    n_robots, n_objectives = x.shape[1], offsets.shape[0]
    plus, minus, plus_dot, minus_dot = work[_PLUS], work[_MINUS], work[_PLUS_DOT], work[_MINUS_DOT]
    xi, rate_a, rate_b = work[_XI], work[_RATE_A], work[_RATE_B]
    work[_PLUS:_RATE_B + 1] = 0.0
    # eqs. 9, 13, 33-34: pair (i, j) adds its term to i and subtracts it from j (eq. 11)
    cut = r * r
    for p in range(n_pairs):
        i, j = pair_i[p], pair_j[p]
        dx0, dx1 = x[0, i] - x[0, j], x[1, i] - x[1, j]
        g = cut - (dx0 * dx0 + dx1 * dx1)
        if g > 0.0:
            dv0, dv1 = vel[0, i] - vel[0, j], vel[1, i] - vel[1, j]
            gdot = -2.0 * (dx0 * dv0 + dx1 * dv1)
            c = -2.0 * kij * g
            f0, f1 = c * dx0, c * dx1
            fd0 = (-2.0 * kij) * (gdot * dx0 + g * dv0)
            fd1 = (-2.0 * kij) * (gdot * dx1 + g * dv1)
            plus[0, i], plus[1, i] = plus[0, i] + f0, plus[1, i] + f1
            minus[0, j], minus[1, j] = minus[0, j] + f0, minus[1, j] + f1
            plus_dot[0, i], plus_dot[1, i] = plus_dot[0, i] + fd0, plus_dot[1, i] + fd1
            minus_dot[0, j], minus_dot[1, j] = minus_dot[0, j] + fd0, minus_dot[1, j] + fd1
    for m in range(n_objectives):
        centre0, centre1 = xo0 + offsets[m, 0], xo1 + offsets[m, 1]
        h00, h01, h10, h11 = hessians[m, 0, 0], hessians[m, 0, 1], hessians[m, 1, 0], hessians[m, 1, 1]
        b0, b1, constant, k = linear[m, 0], linear[m, 1], constants[m], kl[m]
        for n in range(n_robots):
            # eq. 3: f = d^T A d + b.d + c, grad = 2 A d + b, Hessian 2 A
            d0 = x[0, n] - centre0
            d1 = x[1, n] - centre1
            dv0, dv1 = vel[0, n] - vo0, vel[1, n] - vo1
            g0 = (d0 * h00 + d1 * h10) + b0
            g1 = (d0 * h01 + d1 * h11) + b1
            f = 0.5 * ((g0 + b0) * d0 + (g1 + b1) * d1) + constant
            if record:
                f_out[n, m] = f
            w = k * max(f, 0.0)
            # eq. 8 and eqs. 31-32 (fdot switches off with the constraint)
            xi[0, n], xi[1, n] = xi[0, n] + w * g0, xi[1, n] + w * g1
            fdot = g0 * dv0 + g1 * dv1 if f > 0.0 else 0.0
            rate_a[0, n], rate_a[1, n] = rate_a[0, n] + (k * fdot) * g0, rate_a[1, n] + (k * fdot) * g1
            rate_b[0, n] += w * (h00 * dv0 + h01 * dv1)
            rate_b[1, n] += w * (h10 * dv0 + h11 * dv1)
    ks0, ks1, gain0, gain1 = ks[0], ks[1], gain[0], gain[1]
    for n in range(n_robots):
        v0, v1 = vel[0, n], vel[1, n]
        xi0, xi1 = xi[0, n], xi[1, n]
        rho0, rho1 = plus[0, n] - minus[0, n], plus[1, n] - minus[1, n]
        rho_dot0, rho_dot1 = plus_dot[0, n] - minus_dot[0, n], plus_dot[1, n] - minus_dot[1, n]
        # eqs. 14-16
        xr_dot0 = vo0 - alpha * xi0 - gamma * rho0
        xr_dot1 = vo1 - alpha * xi1 - gamma * rho1
        xr_ddot0 = ao0 - alpha * (rate_a[0, n] + rate_b[0, n]) - gamma * rho_dot0
        xr_ddot1 = ao1 - alpha * (rate_a[1, n] + rate_b[1, n]) - gamma * rho_dot1
        s0, s1 = v0 - xr_dot0, v1 - xr_dot1
        if record:
            s_out[n, 0], s_out[n, 1] = s0, s1
        # eq. 19 with Y theta_hat = m_hat xr'' + d_hat xr' (eq. 18), then eq. 1: m q'' + d q' = u
        u0 = -ks0 * s0 + (th[0, n] * xr_ddot0 + th[1, n] * xr_dot0)
        u1 = -ks1 * s1 + (th[0, n] * xr_ddot1 + th[1, n] * xr_dot1)
        u0 -= kp * (alpha * xi0 + gamma * rho0)
        u1 -= kp * (alpha * xi1 + gamma * rho1)
        kv[0, n] = (u0 - theta[1, n] * v0) / theta[0, n]
        kv[1, n] = (u1 - theta[1, n] * v1) / theta[0, n]
        # eq. 20: theta_hat' = -L Y^T s
        kt[0, n] = -gain0 * (xr_ddot0 * s0 + xr_ddot1 * s1) if adapt != 0.0 else 0.0
        kt[1, n] = -gain1 * (xr_dot0 * s0 + xr_dot1 * s1) if adapt != 0.0 else 0.0


@_jit
def _near_pairs(x, pair_i, pair_j, reach2, slack2, near, near_reference, count):
    """The pairs of the list (in its order) closer than sqrt(reach2) at positions x (2, N), taken
    anew when ``count`` < 0 or some robot moved more than sqrt(slack2) since: the only pairs
    :func:`_rhs` can find within r. Returns how many there are (the first ``count`` of near)."""
    away = count < 0
    for n in range(x.shape[1]):
        m0, m1 = x[0, n] - near_reference[0, n], x[1, n] - near_reference[1, n]
        away |= m0 * m0 + m1 * m1 > slack2
    if not away:
        return count
    count = 0
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        dx0, dx1 = x[0, i] - x[0, j], x[1, i] - x[1, j]
        near[0, count], near[1, count] = i, j
        count += not (dx0 * dx0 + dx1 * dx1 >= reach2)
    near_reference[:, :] = x
    return count


@_jit
def _guard(qn, vn, tn, max_speed):
    """The engine's divergence guard: (STATUS_DONE, -1, 0.0), or the first non-finite robot, or the
    fastest one (the first of equals) when it exceeds max_speed. Flags first, in vectorised code."""
    bad = too_fast = 0
    for n in range(qn.shape[1]):
        bad |= not (np.isfinite(qn[0, n]) and np.isfinite(qn[1, n]) and np.isfinite(vn[0, n])
                    and np.isfinite(vn[1, n]) and np.isfinite(tn[0, n]) and np.isfinite(tn[1, n]))
        too_fast |= math.sqrt(vn[0, n] * vn[0, n] + vn[1, n] * vn[1, n]) > max_speed
    fastest, top = -1, -1.0
    for n in range(qn.shape[1] if bad or too_fast else 0):
        if not (np.isfinite(qn[0, n]) and np.isfinite(qn[1, n]) and np.isfinite(vn[0, n])
                and np.isfinite(vn[1, n]) and np.isfinite(tn[0, n]) and np.isfinite(tn[1, n])):
            return STATUS_NOT_FINITE, n, 0.0
        speed = math.sqrt(vn[0, n] * vn[0, n] + vn[1, n] * vn[1, n])
        if speed > top:
            fastest, top = n, speed
    return (STATUS_TOO_FAST, fastest, top) if too_fast else (STATUS_DONE, -1, 0.0)


@_jit
def _advance(q, v, th, theta, xo, vo, ao, pair_i, pair_j, reference, half_skin, h, check_first, max_speed, offsets,
             hessians, linear, constants, kl, ks, gain, scalars, work, near, f_out, s_out):
    """Up to len(xo) RK4 steps in place; xo[k] (3, 2) holds x_o at t_k, t_k + h/2, t_k + h.

    The pair list is checked before every step (before the first only if ``check_first``:
    a list just built is fresh). Returns (status, steps done, local robot or -1, speed).
    The state is worked on as (2, N) columns in ``work`` and written back on return.
    """
    n_robots = q.shape[0]
    half, sixth = 0.5 * h, h / 6.0
    qs, ts = work[_QS], work[_TS]
    cq, cv, ct = work[_Q], work[_V], work[_TH]
    nq, nv, nt = work[_QN], work[_VN], work[_TN]
    true_theta, near_reference = work[_THETA], work[_NEAR_REFERENCE]
    cq[:, :], cv[:, :], ct[:, :], true_theta[:, :] = q.T, v.T, th.T, theta.T
    # near pairs: within r + margin; while no robot moved 0.45 margin since they were taken, no
    # other pair of the list can come within r (triangle inequality), so skipping them is exact
    margin = _NEAR_MARGIN * abs(scalars[4])
    reach2 = (abs(scalars[4]) + margin) ** 2
    slack2 = (0.45 * margin) ** 2
    n_near = -1
    status, done, robot, speed = STATUS_DONE, xo.shape[0], -1, 0.0
    for k in range(xo.shape[0]):
        if k > 0 or check_first:
            worst2 = speed2 = 0.0
            for n in range(n_robots):
                m0, m1 = cq[0, n] - reference[n, 0], cq[1, n] - reference[n, 1]
                worst2 = max(worst2, m0 * m0 + m1 * m1)
                speed2 = max(speed2, cv[0, n] * cv[0, n] + cv[1, n] * cv[1, n])
            if not (math.sqrt(worst2) + 1.5 * math.sqrt(speed2) * h <= half_skin):
                status, done = STATUS_REBUILD, k
                break
        for stage in range(4):
            # k of q = stage velocity, written into kq (stage 0: cv): _rhs's last loop then vectorises
            kq, kv, kt = work[_K + 3 * stage], work[_K + 3 * stage + 1], work[_K + 3 * stage + 2]
            if stage == 0:
                sq, sv, st = cq, cv, ct
            else:
                factor = h if stage == 3 else half
                pq = cv if stage == 1 else work[_K + 3 * stage - 3]
                pv, pt = work[_K + 3 * stage - 2], work[_K + 3 * stage - 1]
                for c in range(2):
                    for n in range(n_robots):
                        qs[c, n] = cq[c, n] + factor * pq[c, n]
                        kq[c, n] = cv[c, n] + factor * pv[c, n]
                        ts[c, n] = ct[c, n] + factor * pt[c, n]
                sq, sv, st = qs, kq, ts
            n_near = _near_pairs(sq, pair_i, pair_j, reach2, slack2, near, near_reference, n_near)
            when = 0 if stage == 0 else (2 if stage == 3 else 1)
            _rhs(sq, sv, st, true_theta, xo[k, when, 0], xo[k, when, 1], vo[k, when, 0], vo[k, when, 1],
                 ao[k, when, 0], ao[k, when, 1], near[0], near[1], n_near, offsets, hessians, linear, constants,
                 kl, ks, gain, scalars, kv, kt, work, f_out, s_out, False)
        for c in range(2):
            for n in range(n_robots):
                nq[c, n] = cq[c, n] + sixth * (cv[c, n] + 2.0 * (work[5, c, n] + work[8, c, n]) + work[11, c, n])
                nv[c, n] = cv[c, n] + sixth * (work[3, c, n] + 2.0 * (work[6, c, n] + work[9, c, n]) + work[12, c, n])
                nt[c, n] = ct[c, n] + sixth * (work[4, c, n] + 2.0 * (work[7, c, n] + work[10, c, n]) + work[13, c, n])
        status, robot, speed = _guard(nq, nv, nt, max_speed)
        if status != STATUS_DONE:
            done = k
            break
        cq, nq, cv, nv, ct, nt = nq, cq, nv, cv, nt, ct
    q[:, :], v[:, :], th[:, :] = cq.T, cv.T, ct.T
    return status, done, robot, speed


@_jit
def _metrics(q, v, th, theta, reference, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks, gain,
             scalars, work, f_out, s_out, screen, near):
    """V of eq. 22, robots inside, nearest pair distance^2 at one instant; reference is (3, 2).

    Also fills f_out (N, M), s_out (N, 2) and near (N,): some f_l > -screen (maybe outside).
    V = sum 1/2 m s.s + 1/2 sum dtheta^2 L^-1 + 1/2 alpha kp sum k_l max(0, f_l)^2
      + 1/2 gamma kp k_ij sum_pairs max(0, g_ij)^2 (each unordered pair once), as controller.lyapunov.
    """
    work[_Q][:, :], work[_V][:, :], work[_TH][:, :], work[_THETA][:, :] = q.T, v.T, th.T, theta.T
    _rhs(work[_Q], work[_V], work[_TH], work[_THETA], reference[0, 0], reference[0, 1], reference[1, 0],
         reference[1, 1], reference[2, 0], reference[2, 1], pair_i, pair_j, pair_i.shape[0], offsets, hessians,
         linear, constants, kl, ks, gain, scalars, work[_K + 1], work[_K + 2], work, f_out, s_out, True)
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    kinetic = estimate = region = spacing = 0.0
    n_inside = 0
    for n in range(q.shape[0]):
        kinetic += 0.5 * theta[n, 0] * (s_out[n, 0] * s_out[n, 0] + s_out[n, 1] * s_out[n, 1])
        for c in range(2):
            dtheta = theta[n, c] - th[n, c]
            estimate += dtheta * dtheta * (1.0 / gain[c] if adapt != 0.0 else 1.0)
        inside, worst = True, -np.inf
        for m in range(f_out.shape[1]):
            f = f_out[n, m]
            if not f <= 0.0:
                inside = False
                region += kl[m] * f * f
            worst = max(worst, f)
        n_inside += inside
        near[n] = not worst <= -screen
    nearest2 = np.inf
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        dx0, dx1 = q[i, 0] - q[j, 0], q[i, 1] - q[j, 1]
        d2 = dx0 * dx0 + dx1 * dx1
        nearest2 = min(nearest2, d2)
        g = r * r - d2
        if g > 0.0:
            spacing += g * g
    value = kinetic + 0.5 * estimate + 0.5 * alpha * kp * region + 0.5 * gamma * kp * kij * spacing
    return value, n_inside, nearest2


# ----------------------------------------------------------------------------- the engine's handle

class PointMassKernel:
    """The compiled point-mass path for one engine: constants and work buffers, reused."""

    def __init__(self, region, gains, max_speed: float):
        offsets, matrices, linear, constants = quadratic_forms(region)
        n_objectives = len(constants)
        self.offsets = np.ascontiguousarray(offsets)
        self.hessians = np.ascontiguousarray(2.0 * matrices)
        self.linear = np.ascontiguousarray(linear)
        self.constants = np.ascontiguousarray(constants)
        self.kl = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.kl, dtype=float), (n_objectives,)))
        self.ks = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.Ks, dtype=float), (2,)))
        self.gain = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.adaptation_gain, dtype=float), (2,)))
        self.scalars = np.array([gains.kp, gains.kij, gains.alpha, gains.gamma, gains.r, 1.0 if gains.adapt else 0.0])
        self.max_speed = float(max_speed)
        self._work = np.empty((_N_WORK, 2, 0))
        self._near = np.empty((2, 0), dtype=np.intp)
        self._f = np.empty((0, n_objectives))
        self._s = np.empty((0, 2))
        self._near_robots = np.empty(0, dtype=np.bool_)

    def _buffers(self, n_robots: int):
        if self._work.shape[2] != n_robots:
            self._work = np.zeros((_N_WORK, 2, n_robots))
            self._f = np.zeros((n_robots, len(self.constants)))
            self._s = np.zeros((n_robots, 2))
            self._near_robots = np.zeros(n_robots, dtype=np.bool_)
        return self._work

    def advance(self, q, v, th, theta, xo, vo, ao, pair_i, pair_j, reference, half_skin: float, h: float,
                check_first: bool):
        """Advance (q, v, th) in place by up to len(xo) steps; see :func:`_advance` for the result."""
        work = self._buffers(len(q))
        if self._near.shape[1] < len(pair_i):
            self._near = np.zeros((2, len(pair_i)), dtype=np.intp)
        status, steps, robot, speed = _advance(
            q, v, th, theta, xo, vo, ao, pair_i, pair_j, reference, float(half_skin), float(h), bool(check_first),
            self.max_speed, self.offsets, self.hessians, self.linear, self.constants, self.kl, self.ks, self.gain,
            self.scalars, work, self._near, self._f, self._s)
        return int(status), int(steps), int(robot), float(speed)

    def metrics(self, q, v, th, theta, xo, vo, ao, pair_i, pair_j, screen: float):
        """(V, robots inside, nearest pair distance^2 or inf, mask of robots with some f_l > -screen)."""
        work = self._buffers(len(q))
        reference = np.array([xo, vo, ao], dtype=float).reshape(3, 2)
        value, n_inside, nearest2 = _metrics(
            q, v, th, theta, reference, pair_i, pair_j, self.offsets, self.hessians, self.linear, self.constants,
            self.kl, self.ks, self.gain, self.scalars, work, self._f, self._s, float(screen), self._near_robots)
        return float(value), int(n_inside), float(nearest2), self._near_robots.copy()


# ----------------------------------------------------------------------------- FMU cache

def compile_pending(stable_copy: bool = False, module=None) -> bool:
    """True when the next run's first call into ``module``'s kernels (default this module; or
    one of :data:`COMPANIONS`) compiles: no usable on-disk cache, ~15 s, once.

    ``stable_copy``: the copy an FMU loads (:func:`use_stable_copy`), whose cache lives beside
    it; otherwise the module's own. Reads numba's cache index only; never compiles.
    """
    if not AVAILABLE:
        return False
    module = module if module is not None else sys.modules[__name__]
    try:
        files = [f._cache._cache_file for f in vars(module).values()
                 if hasattr(f, "py_func") and hasattr(f, "_cache") and f.__module__ == module.__name__]
        if not files:
            return False
        if stable_copy:
            folder = stable_source_path(source=Path(module.__file__)).parent / "__pycache__"
            return not all((folder / Path(f._index_name).name).is_file() for f in files)
        return not all(f._load_index() for f in files)  # empty when missing or stale
    except (AttributeError, OSError):  # numba's internals moved: say nothing rather than something wrong
        return False


def cache_root() -> Path:
    """Where stable copies live: $REGIONFORM_CACHE_DIR, else ~/.cache/regionform."""
    configured = os.environ.get(CACHE_ENV)
    return Path(configured) if configured else Path.home() / ".cache" / "regionform"


# Compiled files beside this one that load the same way (no package-relative imports either).
COMPANIONS = ("frame_kernels", "unicycle_kernels", "vessel_kernels", "measure_kernels")


def _digest(source: Path | None = None) -> str:
    return hashlib.sha256(Path(source or __file__).read_bytes()).hexdigest()[:16]


def stable_source_path(root: Path | None = None, source: Path | None = None) -> Path:
    """The stable location of a file's content (default this one): <root>/<stem>-<sha256[:16]>/<stem>.py."""
    source = Path(source or __file__)
    return Path(root if root is not None else cache_root()) / f"{source.stem}-{_digest(source)}" / source.name


def use_stable_copy(package_name: str, root: Path | None = None):
    """Load this file's stable copy as ``regionform_kernels_<hash>``, install it as
    ``<package_name>.kernels`` and return it; the same for each of :data:`COMPANIONS`
    (``regionform_<stem>_<hash>`` as ``<package_name>.<stem>``).

    A copy is written once (atomically: campaigns start many processes at once) and
    never touched again, so numba's cache index (source path and time stamp) keeps hitting.
    Returns this module unchanged when numba is absent or the cache folder is unwritable.
    """
    this = sys.modules[__name__]
    if not AVAILABLE:
        return this
    module = _stable_module(Path(__file__), package_name, root)
    if module is None:
        return this
    package = sys.modules.get(package_name)
    # the package's folder, not this file's: this may already be a stable copy in the cache
    folder = Path(package.__file__).parent if getattr(package, "__file__", None) else Path(__file__).parent
    for stem in COMPANIONS:
        if (folder / f"{stem}.py").is_file():
            _stable_module(folder / f"{stem}.py", package_name, root)
    return module


def _stable_module(source: Path, package_name: str, root):
    """The stable copy of ``source`` loaded and installed as <package_name>.<stem>, or None."""
    name = f"regionform_{source.stem}_{_digest(source)}"
    if name in sys.modules:  # a second FMU (or instance) in this process
        return _install(sys.modules[name], package_name, source.stem)
    try:
        target = stable_source_path(root, source)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile("wb", dir=target.parent, delete=False, suffix=".tmp") as fh:
                fh.write(source.read_bytes())
            os.replace(fh.name, target)
    except OSError:
        return None
    spec = importlib.util.spec_from_file_location(name, target)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception:  # a broken copy must not break the FMU: fall back to the packaged one
        del sys.modules[name]
        return None
    return _install(module, package_name, source.stem)


def _install(module, package_name: str, stem: str = "kernels"):
    sys.modules[f"{package_name}.{stem}"] = module
    package = sys.modules.get(package_name)
    if package is not None:
        setattr(package, stem, module)
    return module
