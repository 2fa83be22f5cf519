"""Compiled path of Fossen's 3-DOF surface vessel (regionform.robots.dynamics.VesselModel): whole RK4 steps.

The companion of regionform.engine.kernels for the vessel (q = (x, y, psi), theta = (m11, m22, m33,
d11, d22, d33, d11q, d22q, d33q)) in a translating, rotating or scaling region: per stage, for
every robot, in the numpy path's order of operations (regionform.control.controller, regionform.motion.frames,
regionform.robots.dynamics):

- the region force dxi and its rate under quadratic objectives f_l(d) = d^T A_l d + b_l.d + c_l,
  d = x - x_o - offset_l (eqs. 3, 8, 31-32), as regionform.engine.kernels; a region turning by theta(t)
  and scaling by s(t) is evaluated in its frame and carries the robot with w = v_o +
  Omega (x - x_o) + (s'/s)(x - x_o) in v_o's place, as regionform.engine.frame_kernels;
- drho and its rate over the Verlet pair list (eqs. 9, 13, 33-34, the numpy path's two bincounts);
- x_r', x_r'' (eqs. 14-15, zero in the heading), s (eq. 16);
- u = -K_s s - k_p (alpha dxi + gamma drho) + Y theta_hat (eqs. 18-19) and theta_hat' =
  -L Y^T s (eq. 20) from the body-frame regressor rows of VesselModel, with a = R^T x_r'',
  w = R^T x_r' and nu = R^T q';
- q'' from eq. 1 in the body frame, nu' = M_b^-1 (tau - C_b(nu) nu - D_b(nu) nu), then
  q'' = R (nu' + S(r) nu).

The caller passes x_o, x_o', x_o'' and the frame at every stage time: ``frames[k, stage]`` holds
R (row-major 4), s, Omega (4), Omega' (4), s'/s, (s'/s)' (:data:`FRAME_WIDTH` values, the layout
of regionform.engine.frame_kernels). cos psi and sin psi are computed once per robot and stage (the
numpy path recomputes the same values in each model call). The pair-list rebuild rule and the
divergence guard are those of regionform.engine.kernels, whose status codes this file repeats. No
allocation in the step loop.

Like kernels.py this file has no package-relative imports: the FMU loads it from a stable
copy by path so that numba's on-disk cache keeps hitting. For the same reason it calls no
compiled function of another file: numba checks a cached function against its own file only,
so code compiled in from kernels.py would go stale unnoticed when kernels.py changes; the
region, frame and pair loops are kernels.py's and frame_kernels.py's, written out again.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba

    AVAILABLE = True
except ImportError:
    numba = None
    AVAILABLE = False

STATUS_DONE, STATUS_REBUILD, STATUS_NOT_FINITE, STATUS_TOO_FAST = 0, 1, 2, 3  # as regionform.engine.kernels

DOF, N_PARAMS = 3, 9
FRAME_WIDTH = 15  # as regionform.engine.frame_kernels
_R, _S, _SPIN, _SPIN_RATE, _GROWTH, _GROWTH_RATE = 0, 4, 5, 9, 13, 14
# work buffers, numbered as in regionform.engine.kernels: (N, 3) for q and v, (N, 9) for theta_hat
_QS, _VS, _TS = 0, 1, 2
_K = 3                                        # k1..k4 of q, v, theta_hat: 3 + 3 * stage + {0, 1, 2}
_QN, _VN, _TN = 15, 16, 17
_N_WORK = 18
# the pair sums, each (N, 2)
_PLUS, _MINUS, _PLUS_DOT, _MINUS_DOT = 0, 1, 2, 3


def _jit(function):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else function


@_jit
def _spacing(x, vel, pair_i, pair_j, r, kij, sums):
    """eqs. 9, 13, 33-34: pair (i, j) adds its term to i and subtracts it from j (eq. 11)."""
    plus, minus, plus_dot, minus_dot = sums[_PLUS], sums[_MINUS], sums[_PLUS_DOT], sums[_MINUS_DOT]
    sums[:, :, :] = 0.0
    cut = r * r
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        dx0, dx1 = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
        g = cut - (dx0 * dx0 + dx1 * dx1)
        if g > 0.0:
            dv0, dv1 = vel[i, 0] - vel[j, 0], vel[i, 1] - vel[j, 1]
            gdot = -2.0 * (dx0 * dv0 + dx1 * dv1)
            c = -2.0 * kij * g
            f0, f1 = c * dx0, c * dx1
            fd0 = (-2.0 * kij) * (gdot * dx0 + g * dv0)
            fd1 = (-2.0 * kij) * (gdot * dx1 + g * dv1)
            plus[i, 0] += f0
            plus[i, 1] += f1
            minus[j, 0] += f0
            minus[j, 1] += f1
            plus_dot[i, 0] += fd0
            plus_dot[i, 1] += fd1
            minus_dot[j, 0] += fd0
            minus_dot[j, 1] += fd1


@_jit
def _stage_hessians(hessians, frame, moving, out):
    """hess f_l in the frame: (R hess f0_l) R^T / s^2, as Region._evaluate_moving (frame_kernels)."""
    if not moving:
        out[:, :, :] = hessians
        return
    s2 = frame[_S] * frame[_S]
    for m in range(hessians.shape[0]):
        rh00 = frame[_R] * hessians[m, 0, 0] + frame[_R + 1] * hessians[m, 1, 0]
        rh01 = frame[_R] * hessians[m, 0, 1] + frame[_R + 1] * hessians[m, 1, 1]
        rh10 = frame[_R + 2] * hessians[m, 0, 0] + frame[_R + 3] * hessians[m, 1, 0]
        rh11 = frame[_R + 2] * hessians[m, 0, 1] + frame[_R + 3] * hessians[m, 1, 1]
        out[m, 0, 0] = (rh00 * frame[_R] + rh01 * frame[_R + 1]) / s2
        out[m, 0, 1] = (rh00 * frame[_R + 2] + rh01 * frame[_R + 3]) / s2
        out[m, 1, 0] = (rh10 * frame[_R] + rh11 * frame[_R + 1]) / s2
        out[m, 1, 1] = (rh10 * frame[_R + 2] + rh11 * frame[_R + 3]) / s2


@_jit
def _rhs(x, vel, th, theta, xo0, xo1, vo0, vo1, ao0, ao1, frame, moving, pair_i, pair_j, offsets, hessians, linear,
         constants, kl, ks, gain, scalars, kq, kv, kt, sums, stage_hess, f_out, s_out, record):
    """Derivatives of (q, v, theta_hat) of all vessels at one stage (eqs. 1, 8-20)."""
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    n_robots, n_objectives = x.shape[0], offsets.shape[0]
    _spacing(x, vel, pair_i, pair_j, r, kij, sums)
    _stage_hessians(hessians, frame, moving, stage_hess)
    plus, minus, plus_dot, minus_dot = sums[_PLUS], sums[_MINUS], sums[_PLUS_DOT], sums[_MINUS_DOT]
    growth, growth_rate, scale = frame[_GROWTH], frame[_GROWTH_RATE], frame[_S]
    for n in range(n_robots):
        x0, x1 = x[n, 0], x[n, 1]
        v0, v1, v2 = vel[n, 0], vel[n, 1], vel[n, 2]
        rel0, rel1 = x0 - xo0, x1 - xo1
        if moving:  # the carrier w and dw/dt of the moving frame (motion.MotionFrame), the robot in the frame
            rv0, rv1 = v0 - vo0, v1 - vo1
            carrier0 = vo0 + ((rel0 * frame[_SPIN] + rel1 * frame[_SPIN + 1]) + growth * rel0)
            carrier1 = vo1 + ((rel0 * frame[_SPIN + 2] + rel1 * frame[_SPIN + 3]) + growth * rel1)
            carrier_rate0 = ao0 + ((((rel0 * frame[_SPIN_RATE] + rel1 * frame[_SPIN_RATE + 1])
                                     + (rv0 * frame[_SPIN] + rv1 * frame[_SPIN + 1])) + growth_rate * rel0)
                                   + growth * rv0)
            carrier_rate1 = ao1 + ((((rel0 * frame[_SPIN_RATE + 2] + rel1 * frame[_SPIN_RATE + 3])
                                     + (rv0 * frame[_SPIN + 2] + rv1 * frame[_SPIN + 3])) + growth_rate * rel1)
                                   + growth * rv1)
            local0 = (rel0 * frame[_R] + rel1 * frame[_R + 2]) / scale
            local1 = (rel0 * frame[_R + 1] + rel1 * frame[_R + 3]) / scale
        else:
            carrier0, carrier1, carrier_rate0, carrier_rate1 = vo0, vo1, ao0, ao1
            local0 = local1 = 0.0
        dv0, dv1 = v0 - carrier0, v1 - carrier1
        xi0 = xi1 = 0.0
        rate_a0 = rate_a1 = rate_b0 = rate_b1 = 0.0
        for m in range(n_objectives):
            # eq. 3: f = d^T A d + b.d + c, grad = 2 A d + b, Hessian 2 A (in the region's frame)
            if moving:
                d0, d1 = local0 - offsets[m, 0], local1 - offsets[m, 1]
            else:
                d0 = x0 - (xo0 + offsets[m, 0])
                d1 = x1 - (xo1 + offsets[m, 1])
            b0, b1 = linear[m, 0], linear[m, 1]
            g0 = (d0 * hessians[m, 0, 0] + d1 * hessians[m, 1, 0]) + b0
            g1 = (d0 * hessians[m, 0, 1] + d1 * hessians[m, 1, 1]) + b1
            f = 0.5 * ((g0 + b0) * d0 + (g1 + b1) * d1) + constants[m]
            if moving:  # grad f = R grad f0 / s
                g0, g1 = ((g0 * frame[_R] + g1 * frame[_R + 1]) / scale,
                          (g0 * frame[_R + 2] + g1 * frame[_R + 3]) / scale)
            if record:
                f_out[n, m] = f
            w = kl[m] * max(f, 0.0)
            # eq. 8 and eqs. 31-32 (fdot switches off with the constraint)
            xi0 += w * g0
            xi1 += w * g1
            fdot = g0 * dv0 + g1 * dv1 if f > 0.0 else 0.0
            rate_a0 += (kl[m] * fdot) * g0
            rate_a1 += (kl[m] * fdot) * g1
            rate_b0 += w * (stage_hess[m, 0, 0] * dv0 + stage_hess[m, 0, 1] * dv1)
            rate_b1 += w * (stage_hess[m, 1, 0] * dv0 + stage_hess[m, 1, 1] * dv1)
        xi_rate0, xi_rate1 = rate_a0 + rate_b0, rate_a1 + rate_b1
        if moving:  # + (Omega - (s'/s) I) dxi: the frame turns and shrinks the gradients
            xi_rate0 += xi0 * frame[_SPIN] + xi1 * frame[_SPIN + 1] - growth * xi0
            xi_rate1 += xi0 * frame[_SPIN + 2] + xi1 * frame[_SPIN + 3] - growth * xi1
        rho0, rho1 = plus[n, 0] - minus[n, 0], plus[n, 1] - minus[n, 1]
        rho_dot0, rho_dot1 = plus_dot[n, 0] - minus_dot[n, 0], plus_dot[n, 1] - minus_dot[n, 1]
        # eqs. 14-16; the heading has no objective: x_r' = x_r'' = 0 there
        xr_dot0 = carrier0 - alpha * xi0 - gamma * rho0
        xr_dot1 = carrier1 - alpha * xi1 - gamma * rho1
        xr_ddot0 = carrier_rate0 - alpha * xi_rate0 - gamma * rho_dot0
        xr_ddot1 = carrier_rate1 - alpha * xi_rate1 - gamma * rho_dot1
        s0, s1, s2 = v0 - xr_dot0, v1 - xr_dot1, v2 - 0.0
        if record:
            s_out[n, 0], s_out[n, 1], s_out[n, 2] = s0, s1, s2
        # body components (R^T of earth vectors) of q', x_r', x_r'' and s
        c, sn = math.cos(x[n, 2]), math.sin(x[n, 2])
        nu_u, nu_v, nu_r = c * v0 + sn * v1, -sn * v0 + c * v1, v2
        w1, w2, w3 = c * xr_dot0 + sn * xr_dot1, -sn * xr_dot0 + c * xr_dot1, 0.0
        a1, a2, a3 = c * xr_ddot0 + sn * xr_ddot1, -sn * xr_ddot0 + c * xr_ddot1, 0.0
        # eq. 18: Y theta_hat = R Y_b theta_hat (VesselModel.y_theta)
        m11, m22, m33 = th[n, 0], th[n, 1], th[n, 2]
        f1 = m11 * (a1 + nu_r * w2) - m22 * nu_v * w3 + (th[n, 3] + th[n, 6] * abs(nu_u)) * w1
        f2 = m11 * nu_u * w3 + m22 * (a2 - nu_r * w1) + (th[n, 4] + th[n, 7] * abs(nu_v)) * w2
        f3 = -m11 * nu_u * w2 + m22 * nu_v * w1 + m33 * a3 + (th[n, 5] + th[n, 8] * abs(nu_r)) * w3
        # eq. 19
        u0 = -ks[0] * s0 + (c * f1 - sn * f2)
        u1 = -ks[1] * s1 + (sn * f1 + c * f2)
        u2 = -ks[2] * s2 + f3
        u0 -= kp * (alpha * xi0 + gamma * rho0)
        u1 -= kp * (alpha * xi1 + gamma * rho1)
        # eq. 1 in the body frame (VesselModel.accel), true parameters
        tau_u, tau_v, tau_r = c * u0 + sn * u1, -sn * u0 + c * u1, u2
        t11, t22, t33 = theta[n, 0], theta[n, 1], theta[n, 2]
        du = (tau_u + t22 * nu_v * nu_r - (theta[n, 3] + theta[n, 6] * abs(nu_u)) * nu_u) / t11
        dv = (tau_v - t11 * nu_u * nu_r - (theta[n, 4] + theta[n, 7] * abs(nu_v)) * nu_v) / t22
        dr = (tau_r - (t22 - t11) * nu_u * nu_v - (theta[n, 5] + theta[n, 8] * abs(nu_r)) * nu_r) / t33
        b0, b1 = du - nu_r * nu_v, dv + nu_r * nu_u
        kq[n, 0], kq[n, 1], kq[n, 2] = v0, v1, v2
        kv[n, 0] = c * b0 - sn * b1
        kv[n, 1] = sn * b0 + c * b1
        kv[n, 2] = dr
        # eq. 20: theta_hat' = -L Y^T s, Y^T s = Y_b^T R^T s (VesselModel.y_transpose_s)
        if adapt != 0.0:
            e1, e2, e3 = c * s0 + sn * s1, -sn * s0 + c * s1, s2
            kt[n, 0] = -gain[0] * (e1 * (a1 + nu_r * w2) + e2 * nu_u * w3 - e3 * nu_u * w2)
            kt[n, 1] = -gain[1] * (-e1 * nu_v * w3 + e2 * (a2 - nu_r * w1) + e3 * nu_v * w1)
            kt[n, 2] = -gain[2] * (e3 * a3)
            kt[n, 3] = -gain[3] * (e1 * w1)
            kt[n, 4] = -gain[4] * (e2 * w2)
            kt[n, 5] = -gain[5] * (e3 * w3)
            kt[n, 6] = -gain[6] * (e1 * abs(nu_u) * w1)
            kt[n, 7] = -gain[7] * (e2 * abs(nu_v) * w2)
            kt[n, 8] = -gain[8] * (e3 * abs(nu_r) * w3)
        else:
            for c9 in range(N_PARAMS):
                kt[n, c9] = 0.0


@_jit
def _advance(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, reference, half_skin, h, check_first,
             max_speed, offsets, hessians, linear, constants, kl, ks, gain, scalars, work, theta_work, sums, stage_hess,
             f_out, s_out):
    """Up to len(xo) RK4 steps in place; xo[k] (3, 2) and frames[k] (3, FRAME_WIDTH) at t_k, t_k + h/2, t_k + h.

    The pair list is checked before every step (before the first only if ``check_first``).
    Returns (status, steps done, local robot or -1, speed), as regionform.engine.kernels._advance.
    """
    n_robots = q.shape[0]
    half = 0.5 * h
    sixth = h / 6.0
    qs, vs, ts = work[_QS], work[_VS], theta_work[_TS]
    qn, vn, tn = work[_QN], work[_VN], theta_work[_TN]
    for k in range(xo.shape[0]):
        if k > 0 or check_first:
            worst2 = 0.0
            speed2 = 0.0
            for n in range(n_robots):
                m0, m1 = q[n, 0] - reference[n, 0], q[n, 1] - reference[n, 1]
                worst2 = max(worst2, m0 * m0 + m1 * m1)
                speed2 = max(speed2, v[n, 0] * v[n, 0] + v[n, 1] * v[n, 1])
            if not (math.sqrt(worst2) + 1.5 * math.sqrt(speed2) * h <= half_skin):
                return STATUS_REBUILD, k, -1, 0.0
        for stage in range(4):
            kq, kv, kt = work[_K + 3 * stage], work[_K + 3 * stage + 1], theta_work[_K + 3 * stage + 2]
            if stage == 0:
                sq, sv, st = q, v, th
            else:
                factor = h if stage == 3 else half
                pq, pv, pt = work[_K + 3 * stage - 3], work[_K + 3 * stage - 2], theta_work[_K + 3 * stage - 1]
                for n in range(n_robots):
                    for c in range(DOF):
                        qs[n, c] = q[n, c] + factor * pq[n, c]
                        vs[n, c] = v[n, c] + factor * pv[n, c]
                    for c in range(N_PARAMS):
                        ts[n, c] = th[n, c] + factor * pt[n, c]
                sq, sv, st = qs, vs, ts
            when = 0 if stage == 0 else (2 if stage == 3 else 1)
            _rhs(sq, sv, st, theta, xo[k, when, 0], xo[k, when, 1], vo[k, when, 0], vo[k, when, 1],
                 ao[k, when, 0], ao[k, when, 1], frames[k, when], moving, pair_i, pair_j, offsets, hessians, linear,
                 constants, kl, ks, gain, scalars, kq, kv, kt, sums, stage_hess, f_out, s_out, False)
        for n in range(n_robots):
            for c in range(DOF):
                qn[n, c] = q[n, c] + sixth * (work[3, n, c] + 2.0 * (work[6, n, c] + work[9, n, c]) + work[12, n, c])
                vn[n, c] = v[n, c] + sixth * (work[4, n, c] + 2.0 * (work[7, n, c] + work[10, n, c]) + work[13, n, c])
            for c in range(N_PARAMS):
                tn[n, c] = th[n, c] + sixth * (theta_work[5, n, c] + 2.0 * (theta_work[8, n, c] + theta_work[11, n, c])
                                               + theta_work[14, n, c])
        # the engine's divergence guard: first non-finite robot, then the fastest one (plane speed)
        for n in range(n_robots):
            finite = True
            for c in range(DOF):
                finite = finite and np.isfinite(qn[n, c]) and np.isfinite(vn[n, c])
            for c in range(N_PARAMS):
                finite = finite and np.isfinite(tn[n, c])
            if not finite:
                return STATUS_NOT_FINITE, k, n, 0.0
        fastest, top = -1, -1.0
        for n in range(n_robots):
            speed = math.sqrt(vn[n, 0] * vn[n, 0] + vn[n, 1] * vn[n, 1])
            if speed > top:
                fastest, top = n, speed
        if n_robots and top > max_speed:
            return STATUS_TOO_FAST, k, fastest, top
        q[:, :] = qn
        v[:, :] = vn
        th[:, :] = tn
    return STATUS_DONE, xo.shape[0], -1, 0.0


@_jit
def _terms(q, v, th, theta, reference, frame, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks,
           gain, scalars, work, theta_work, sums, stage_hess, f_out, s_out):
    """f (N, M) and s (N, 3) at one instant; reference is (3, 2): x_o, x_o', x_o''."""
    _rhs(q, v, th, theta, reference[0, 0], reference[0, 1], reference[1, 0], reference[1, 1], reference[2, 0],
         reference[2, 1], frame, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks, gain, scalars,
         work[3], work[4], theta_work[5], sums, stage_hess, f_out, s_out, True)


@_jit
def _metrics(q, v, th, theta, reference, frame, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks,
             gain, scalars, work, theta_work, sums, stage_hess, f_out, s_out, screen, near):
    """V of eq. 22, robots inside, nearest pair distance^2 at one instant, as regionform.engine.kernels._metrics
    with the vessel's kinetic term 1/2 s^T M(q) s = 1/2 sum_k M_b,kk (R^T s)_k^2 (VesselModel.kinetic)
    and nine estimates; also fills f_out, s_out and near (robots with some f_l > -screen)."""
    _terms(q, v, th, theta, reference, frame, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks,
           gain, scalars, work, theta_work, sums, stage_hess, f_out, s_out)
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    kinetic = estimate = region = spacing = 0.0
    n_inside = 0
    for n in range(q.shape[0]):
        c, sn = math.cos(q[n, 2]), math.sin(q[n, 2])
        e1, e2, e3 = c * s_out[n, 0] + sn * s_out[n, 1], -sn * s_out[n, 0] + c * s_out[n, 1], s_out[n, 2]
        kinetic += 0.5 * (theta[n, 0] * e1 * e1 + theta[n, 1] * e2 * e2 + theta[n, 2] * e3 * e3)
        for k in range(N_PARAMS):
            dtheta = theta[n, k] - th[n, k]
            estimate += dtheta * dtheta * (1.0 / gain[k] if adapt != 0.0 else 1.0)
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


class VesselKernel:
    """The compiled vessel path for one engine: constants and work buffers, reused.

    ``forms`` is regionform.engine.kernels.quadratic_forms of the region, ``gains`` a controller.Gains.
    """

    def __init__(self, forms, gains, max_speed: float):
        offsets, matrices, linear, constants = forms
        n_objectives = len(constants)
        self.offsets = np.ascontiguousarray(offsets, dtype=float)
        self.hessians = np.ascontiguousarray(2.0 * np.asarray(matrices, dtype=float))
        self.linear = np.ascontiguousarray(linear, dtype=float)
        self.constants = np.ascontiguousarray(constants, dtype=float)
        self.kl = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.kl, dtype=float), (n_objectives,)))
        self.ks = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.Ks, dtype=float), (DOF,)))
        self.gain = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.adaptation_gain, dtype=float), (N_PARAMS,)))
        self.scalars = np.array([gains.kp, gains.kij, gains.alpha, gains.gamma, gains.r, 1.0 if gains.adapt else 0.0])
        self.max_speed = float(max_speed)
        self._stage_hess = np.zeros_like(self.hessians)
        self._n = -1

    def _buffers(self, n_robots: int) -> None:
        if self._n != n_robots:
            self._n = n_robots
            self._work = np.zeros((_N_WORK, n_robots, DOF))
            self._theta_work = np.zeros((_N_WORK, n_robots, N_PARAMS))
            self._sums = np.zeros((4, n_robots, 2))
            self._f = np.zeros((n_robots, len(self.constants)))
            self._s = np.zeros((n_robots, DOF))
            self._near = np.zeros(n_robots, dtype=np.bool_)

    def advance(self, q, v, th, theta, xo, vo, ao, frames, pair_i, pair_j, reference, half_skin: float, h: float,
                check_first: bool):
        """Advance (q, v, th) in place by up to len(xo) steps; see :func:`_advance` for the result.

        ``frames`` (K, 3, FRAME_WIDTH), or (K, 3, 0) for a translating region."""
        self._buffers(len(q))
        moving = frames.shape[-1] != 0
        frames = np.ascontiguousarray(frames, dtype=float) if moving else _identity_frames(frames.shape[:-1])
        status, steps, robot, speed = _advance(
            q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, reference, float(half_skin), float(h),
            bool(check_first), self.max_speed, self.offsets, self.hessians, self.linear, self.constants, self.kl,
            self.ks, self.gain, self.scalars, self._work, self._theta_work, self._sums, self._stage_hess, self._f,
            self._s)
        return int(status), int(steps), int(robot), float(speed)

    def metrics(self, q, v, th, theta, xo, vo, ao, frame, pair_i, pair_j, screen: float):
        """(V, robots inside, nearest pair distance^2 or inf, mask of robots with some f_l > -screen);
        ``frame`` (FRAME_WIDTH,), or empty for a translating region."""
        self._buffers(len(q))
        moving = frame.shape[-1] != 0
        frame = np.ascontiguousarray(frame, dtype=float).reshape(-1) if moving else _identity_frames(())
        reference = np.array([xo, vo, ao], dtype=float).reshape(3, 2)
        value, n_inside, nearest2 = _metrics(
            q, v, th, theta, reference, frame, moving, pair_i, pair_j, self.offsets, self.hessians, self.linear,
            self.constants, self.kl, self.ks, self.gain, self.scalars, self._work, self._theta_work, self._sums,
            self._stage_hess, self._f, self._s, float(screen), self._near)
        return float(value), int(n_inside), float(nearest2), self._near.copy()

    @property
    def objectives(self) -> np.ndarray:
        """f (N, M) of the last :meth:`metrics` call (the kernel's buffer)."""
        return self._f


def _identity_frames(shape) -> np.ndarray:
    """R = I, s = 1 and no rates, in every row of ``shape``: the frame of a translating region."""
    row = np.zeros(FRAME_WIDTH)
    row[_R] = row[_R + 3] = row[_S] = 1.0
    return np.ascontiguousarray(np.broadcast_to(row, tuple(shape) + (FRAME_WIDTH,)))
