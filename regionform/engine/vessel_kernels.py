"""Compiled path of Fossen's 3-DOF surface vessel (regionform.robots.dynamics.VesselModel): whole RK4 steps.

The companion of regionform.engine.kernels for the vessel (q = (x, y, psi), theta = (m11, m22, m33,
d11, d22, d33, d11q, d22q, d33q)) in a translating, rotating or scaling region: per stage, for
every robot, in the numpy path's order of operations (regionform.control.controller, regionform.motion.frames,
regionform.robots.dynamics):

- the region force dxi and its rate under quadratic objectives f_l(d) = d^T A_l d + b_l.d + c_l,
  d = x - x_o - offset_l (eqs. 3, 8, 31-32), as regionform.engine.kernels; a region turning by theta(t)
  and scaling by s(t) is evaluated in its frame and carries the robot with w = v_o +
  Omega (x - x_o) + (s'/s)(x - x_o) in v_o's place, as regionform.engine.frame_kernels;
- drho and its rate over the near pairs of the Verlet list (eqs. 9, 13, 33-34, the numpy path's two
  bincounts, in the list's order): the pairs within 1.25 r, retaken whenever a robot has moved 0.45
  of the 0.25 r margin since, so no skipped pair can come within r, as regionform.engine.kernels;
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
allocation in the step loop. The layout is frame_kernels.py's: one row per coordinate (q, q',
theta_hat, the sums), robots innermost, so that each term is computed for several robots at once.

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
# work rows, each (N,): robots innermost, so that LLVM computes several robots at once. A state block
# holds q (3 rows), q' (3) and theta_hat (9): the RK4 sums and the guard run over its 15 rows alike.
_STATE, _VEL, _EST = 2 * DOF + N_PARAMS, DOF, 2 * DOF  # block size; where q' and theta_hat start in it
_A, _B, _STAGE, _K = 0, 15, 30, 45  # state, next state (swapped each step), stage state, k of stage s at 45 + 15 s
_THETA = 105                               # the true theta (9 rows)
_PLUS, _MINUS, _PLUS_DOT, _MINUS_DOT = 114, 116, 118, 120  # the pair sums (2 rows each)
_XI, _RATE_A, _RATE_B, _CARRIER, _CARRIER_RATE, _DV, _LOCAL = 122, 124, 126, 128, 130, 132, 134
_COS, _SIN, _SLIDING, _NEAR_REFERENCE, _N_WORK = 136, 137, 138, 141, 143  # heading; s (eq. 16); near pairs' positions
_NEAR_MARGIN = 0.25  # near pairs: within (1 + this) r, as regionform.engine.kernels


def _jit(function):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else function


@_jit
def _advance(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, reference, half_skin, h, check_first,
             max_speed, offsets, hessians, linear, constants, kl, ks, gain, scalars, work, near, f_rows, instant):
    """Up to len(xo) RK4 steps in place; xo[k] (3, 2) and frames[k] (3, FRAME_WIDTH) at t_k, t_k + h/2, t_k + h.

    The pair list is checked before every step (before the first only if ``check_first``).
    Returns (status, steps done, local robot or -1, speed), as regionform.engine.kernels._advance.
    The state is worked on in rows of ``work`` and written back on return. ``instant``: no step,
    f (M, N) into f_rows and s into work[_SLIDING] at xo[0, 0] over the whole pair list (measure()).

    The whole step loop is this one function, with no array view made in it: numba counts
    references to arrays with atomic operations wherever an array is handed to a function or a
    view is made (a quarter to a third of the time of the point-mass kernels at 30 robots).
    """
    n_robots, n_objectives = q.shape[0], offsets.shape[0]
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    half, sixth = 0.5 * h, h / 6.0
    for n in range(n_robots):
        for c in range(DOF):
            work[_A + c, n], work[_A + _VEL + c, n] = q[n, c], v[n, c]
        for c in range(N_PARAMS):
            work[_A + _EST + c, n], work[_THETA + c, n] = th[n, c], theta[n, c]
    # near pairs: within r + margin; while no robot moved 0.45 margin since they were taken, no
    # other pair of the list can come within r (triangle inequality), so skipping them is exact
    margin = _NEAR_MARGIN * abs(r)
    reach2, slack2 = ((abs(r) + margin) ** 2, (0.45 * margin) ** 2) if not instant else (np.inf, 0.0)
    n_near = -1
    cut = r * r
    cur = _A
    status, done, robot, speed = STATUS_DONE, xo.shape[0], -1, 0.0
    for k in range(xo.shape[0]):
        if k > 0 or check_first:
            worst2 = speed2 = 0.0
            for n in range(n_robots):
                m0, m1 = work[cur, n] - reference[n, 0], work[cur + 1, n] - reference[n, 1]
                worst2 = max(worst2, m0 * m0 + m1 * m1)
                speed2 = max(speed2, work[cur + _VEL, n] * work[cur + _VEL, n]
                             + work[cur + _VEL + 1, n] * work[cur + _VEL + 1, n])
            if not (math.sqrt(worst2) + 1.5 * math.sqrt(speed2) * h <= half_skin):
                status, done = STATUS_REBUILD, k
                break
        for stage in range(1 if instant else 4):
            kr, x = _K + _STATE * stage, cur  # k of this stage; the stage state's block
            if stage > 0:
                factor = h if stage == 3 else half
                for c in range(_STATE):
                    for n in range(n_robots):
                        work[_STAGE + c, n] = work[cur + c, n] + factor * work[kr - _STATE + c, n]
                x = _STAGE
            vel, est = x + _VEL, x + _EST
            # the near pairs at the stage's positions, in the list's order, taken anew when some robot
            # moved more than sqrt(slack2) since: the only pairs that can be within r
            away = n_near < 0
            for n in range(n_robots):
                m0, m1 = work[x, n] - work[_NEAR_REFERENCE, n], work[x + 1, n] - work[_NEAR_REFERENCE + 1, n]
                away |= m0 * m0 + m1 * m1 > slack2
            if away:
                n_near = 0
                for p in range(pair_i.shape[0]):
                    i, j = pair_i[p], pair_j[p]
                    dx0, dx1 = work[x, i] - work[x, j], work[x + 1, i] - work[x + 1, j]
                    near[0, n_near], near[1, n_near] = i, j
                    n_near += not (dx0 * dx0 + dx1 * dx1 >= reach2)
                for n in range(n_robots):
                    work[_NEAR_REFERENCE, n], work[_NEAR_REFERENCE + 1, n] = work[x, n], work[x + 1, n]
            # eqs. 9, 13, 33-34 over the near pairs: pair (i, j) adds its term to i and subtracts it from j (eq. 11)
            for c in range(_PLUS, _MINUS_DOT + 2):
                for n in range(n_robots):
                    work[c, n] = 0.0
            for p in range(n_near):
                i, j = near[0, p], near[1, p]
                dx0, dx1 = work[x, i] - work[x, j], work[x + 1, i] - work[x + 1, j]
                g = cut - (dx0 * dx0 + dx1 * dx1)
                if g > 0.0:
                    dv0, dv1 = work[vel, i] - work[vel, j], work[vel + 1, i] - work[vel + 1, j]
                    gdot = -2.0 * (dx0 * dv0 + dx1 * dv1)
                    c = -2.0 * kij * g
                    f0, f1 = c * dx0, c * dx1
                    fd0 = (-2.0 * kij) * (gdot * dx0 + g * dv0)
                    fd1 = (-2.0 * kij) * (gdot * dx1 + g * dv1)
                    work[_PLUS, i] += f0
                    work[_PLUS + 1, i] += f1
                    work[_MINUS, j] += f0
                    work[_MINUS + 1, j] += f1
                    work[_PLUS_DOT, i] += fd0
                    work[_PLUS_DOT + 1, i] += fd1
                    work[_MINUS_DOT, j] += fd0
                    work[_MINUS_DOT + 1, j] += fd1
            when = 0 if stage == 0 else (2 if stage == 3 else 1)
            xo0, xo1, vo0, vo1, ao0, ao1 = (xo[k, when, 0], xo[k, when, 1], vo[k, when, 0], vo[k, when, 1],
                                            ao[k, when, 0], ao[k, when, 1])
            r00, r01 = frames[k, when, _R], frames[k, when, _R + 1]
            r10, r11 = frames[k, when, _R + 2], frames[k, when, _R + 3]
            w00, w01, w10, w11 = (frames[k, when, _SPIN], frames[k, when, _SPIN + 1], frames[k, when, _SPIN + 2],
                                  frames[k, when, _SPIN + 3])
            scale, growth, growth_rate = frames[k, when, _S], frames[k, when, _GROWTH], frames[k, when, _GROWTH_RATE]
            # the carrier w and dw/dt (v_o, a_o, or those of the moving frame: motion.MotionFrame), v - w,
            # the robot in the region's frame, and cos / sin of the heading (libm's, one robot at a time)
            if moving:
                a00, a01 = frames[k, when, _SPIN_RATE], frames[k, when, _SPIN_RATE + 1]
                a10, a11 = frames[k, when, _SPIN_RATE + 2], frames[k, when, _SPIN_RATE + 3]
                for n in range(n_robots):
                    rel0, rel1 = work[x, n] - xo0, work[x + 1, n] - xo1
                    rv0, rv1 = work[vel, n] - vo0, work[vel + 1, n] - vo1
                    carrier0 = vo0 + ((rel0 * w00 + rel1 * w01) + growth * rel0)
                    carrier1 = vo1 + ((rel0 * w10 + rel1 * w11) + growth * rel1)
                    work[_CARRIER, n], work[_CARRIER + 1, n] = carrier0, carrier1
                    work[_CARRIER_RATE, n] = ao0 + ((((rel0 * a00 + rel1 * a01) + (rv0 * w00 + rv1 * w01))
                                                     + growth_rate * rel0) + growth * rv0)
                    work[_CARRIER_RATE + 1, n] = ao1 + ((((rel0 * a10 + rel1 * a11) + (rv0 * w10 + rv1 * w11))
                                                         + growth_rate * rel1) + growth * rv1)
                    work[_LOCAL, n] = (rel0 * r00 + rel1 * r10) / scale
                    work[_LOCAL + 1, n] = (rel0 * r01 + rel1 * r11) / scale
                    work[_DV, n], work[_DV + 1, n] = work[vel, n] - carrier0, work[vel + 1, n] - carrier1
            else:
                for n in range(n_robots):
                    work[_CARRIER, n], work[_CARRIER + 1, n] = vo0, vo1
                    work[_CARRIER_RATE, n], work[_CARRIER_RATE + 1, n] = ao0, ao1
                    work[_DV, n], work[_DV + 1, n] = work[vel, n] - vo0, work[vel + 1, n] - vo1
            for n in range(n_robots):
                work[_COS, n], work[_SIN, n] = math.cos(work[x + 2, n]), math.sin(work[x + 2, n])
            # eq. 3 f = d^T A d + b.d + c, grad 2 A d + b, Hessian 2 A (in the region's frame), into dxi and
            # its rates (eq. 8, eqs. 31-32: fdot switches off with the constraint), one objective at a time
            for c in range(_XI, _RATE_B + 2):
                for n in range(n_robots):
                    work[c, n] = 0.0
            for m in range(n_objectives):
                o0, o1, b0, b1 = offsets[m, 0], offsets[m, 1], linear[m, 0], linear[m, 1]
                centre0, centre1 = xo0 + o0, xo1 + o1
                h00, h01, h10, h11 = hessians[m, 0, 0], hessians[m, 0, 1], hessians[m, 1, 0], hessians[m, 1, 1]
                e00, e01, e10, e11 = h00, h01, h10, h11
                if moving:  # hess f in the frame: (R hess f0) R^T / s^2, as Region._evaluate_moving
                    rh00, rh01 = r00 * h00 + r01 * h10, r00 * h01 + r01 * h11
                    rh10, rh11 = r10 * h00 + r11 * h10, r10 * h01 + r11 * h11
                    s2 = scale * scale
                    e00, e01 = (rh00 * r00 + rh01 * r01) / s2, (rh00 * r10 + rh01 * r11) / s2
                    e10, e11 = (rh10 * r00 + rh11 * r01) / s2, (rh10 * r10 + rh11 * r11) / s2
                constant, k_l = constants[m], kl[m]
                for n in range(n_robots):
                    if moving:
                        d0, d1 = work[_LOCAL, n] - o0, work[_LOCAL + 1, n] - o1
                    else:
                        d0, d1 = work[x, n] - centre0, work[x + 1, n] - centre1
                    g0 = (d0 * h00 + d1 * h10) + b0
                    g1 = (d0 * h01 + d1 * h11) + b1
                    f = 0.5 * ((g0 + b0) * d0 + (g1 + b1) * d1) + constant
                    if moving:  # grad f = R grad f0 / s
                        g0, g1 = (g0 * r00 + g1 * r01) / scale, (g0 * r10 + g1 * r11) / scale
                    f_rows[m, n] = f
                    w = k_l * max(f, 0.0)
                    dv0, dv1 = work[_DV, n], work[_DV + 1, n]
                    fdot = g0 * dv0 + g1 * dv1 if f > 0.0 else 0.0
                    work[_XI, n] += w * g0
                    work[_XI + 1, n] += w * g1
                    work[_RATE_A, n] += (k_l * fdot) * g0
                    work[_RATE_A + 1, n] += (k_l * fdot) * g1
                    work[_RATE_B, n] += w * (e00 * dv0 + e01 * dv1)
                    work[_RATE_B + 1, n] += w * (e10 * dv0 + e11 * dv1)
            for n in range(n_robots):
                v0, v1, v2 = work[vel, n], work[vel + 1, n], work[vel + 2, n]
                xi0, xi1 = work[_XI, n], work[_XI + 1, n]
                xi_rate0, xi_rate1 = work[_RATE_A, n] + work[_RATE_B, n], work[_RATE_A + 1, n] + work[_RATE_B + 1, n]
                if moving:  # + (Omega - (s'/s) I) dxi: the frame turns and shrinks the gradients
                    xi_rate0 += xi0 * w00 + xi1 * w01 - growth * xi0
                    xi_rate1 += xi0 * w10 + xi1 * w11 - growth * xi1
                rho0, rho1 = work[_PLUS, n] - work[_MINUS, n], work[_PLUS + 1, n] - work[_MINUS + 1, n]
                rho_dot0 = work[_PLUS_DOT, n] - work[_MINUS_DOT, n]
                rho_dot1 = work[_PLUS_DOT + 1, n] - work[_MINUS_DOT + 1, n]
                # eqs. 14-16; the heading has no objective: x_r' = x_r'' = 0 there
                xr_dot0 = work[_CARRIER, n] - alpha * xi0 - gamma * rho0
                xr_dot1 = work[_CARRIER + 1, n] - alpha * xi1 - gamma * rho1
                xr_ddot0 = work[_CARRIER_RATE, n] - alpha * xi_rate0 - gamma * rho_dot0
                xr_ddot1 = work[_CARRIER_RATE + 1, n] - alpha * xi_rate1 - gamma * rho_dot1
                s0, s1, s2 = v0 - xr_dot0, v1 - xr_dot1, v2 - 0.0
                work[_SLIDING, n], work[_SLIDING + 1, n], work[_SLIDING + 2, n] = s0, s1, s2
                # body components (R^T of earth vectors) of q', x_r', x_r'' and s
                c, sn = work[_COS, n], work[_SIN, n]
                nu_u, nu_v, nu_r = c * v0 + sn * v1, -sn * v0 + c * v1, v2
                w1, w2, w3 = c * xr_dot0 + sn * xr_dot1, -sn * xr_dot0 + c * xr_dot1, 0.0
                a1, a2, a3 = c * xr_ddot0 + sn * xr_ddot1, -sn * xr_ddot0 + c * xr_ddot1, 0.0
                # eq. 18: Y theta_hat = R Y_b theta_hat (VesselModel.y_theta)
                m11, m22, m33 = work[est, n], work[est + 1, n], work[est + 2, n]
                f1 = m11 * (a1 + nu_r * w2) - m22 * nu_v * w3 + (work[est + 3, n] + work[est + 6, n] * abs(nu_u)) * w1
                f2 = m11 * nu_u * w3 + m22 * (a2 - nu_r * w1) + (work[est + 4, n] + work[est + 7, n] * abs(nu_v)) * w2
                f3 = (-m11 * nu_u * w2 + m22 * nu_v * w1 + m33 * a3
                      + (work[est + 5, n] + work[est + 8, n] * abs(nu_r)) * w3)
                # eq. 19
                u0 = -ks[0] * s0 + (c * f1 - sn * f2)
                u1 = -ks[1] * s1 + (sn * f1 + c * f2)
                u2 = -ks[2] * s2 + f3
                u0 -= kp * (alpha * xi0 + gamma * rho0)
                u1 -= kp * (alpha * xi1 + gamma * rho1)
                # eq. 1 in the body frame (VesselModel.accel), true parameters
                tau_u, tau_v, tau_r = c * u0 + sn * u1, -sn * u0 + c * u1, u2
                t11, t22, t33 = work[_THETA, n], work[_THETA + 1, n], work[_THETA + 2, n]
                du = (tau_u + t22 * nu_v * nu_r - (work[_THETA + 3, n] + work[_THETA + 6, n] * abs(nu_u)) * nu_u) / t11
                dv = (tau_v - t11 * nu_u * nu_r - (work[_THETA + 4, n] + work[_THETA + 7, n] * abs(nu_v)) * nu_v) / t22
                dr = (tau_r - (t22 - t11) * nu_u * nu_v
                      - (work[_THETA + 5, n] + work[_THETA + 8, n] * abs(nu_r)) * nu_r) / t33
                b0, b1 = du - nu_r * nu_v, dv + nu_r * nu_u
                work[kr, n], work[kr + 1, n], work[kr + 2, n] = v0, v1, v2
                work[kr + _VEL, n] = c * b0 - sn * b1
                work[kr + _VEL + 1, n] = sn * b0 + c * b1
                work[kr + _VEL + 2, n] = dr
                # eq. 20: theta_hat' = -L Y^T s, Y^T s = Y_b^T R^T s (VesselModel.y_transpose_s)
                e1, e2, e3 = c * s0 + sn * s1, -sn * s0 + c * s1, s2
                on = adapt != 0.0
                ke = kr + _EST
                work[ke, n] = -gain[0] * (e1 * (a1 + nu_r * w2) + e2 * nu_u * w3 - e3 * nu_u * w2) if on else 0.0
                work[ke + 1, n] = -gain[1] * (-e1 * nu_v * w3 + e2 * (a2 - nu_r * w1) + e3 * nu_v * w1) if on else 0.0
                work[ke + 2, n] = -gain[2] * (e3 * a3) if on else 0.0
                work[ke + 3, n] = -gain[3] * (e1 * w1) if on else 0.0
                work[ke + 4, n] = -gain[4] * (e2 * w2) if on else 0.0
                work[ke + 5, n] = -gain[5] * (e3 * w3) if on else 0.0
                work[ke + 6, n] = -gain[6] * (e1 * abs(nu_u) * w1) if on else 0.0
                work[ke + 7, n] = -gain[7] * (e2 * abs(nu_v) * w2) if on else 0.0
                work[ke + 8, n] = -gain[8] * (e3 * abs(nu_r) * w3) if on else 0.0
        if instant:
            break
        nxt = _A + _B - cur
        for c in range(_STATE):
            for n in range(n_robots):
                work[nxt + c, n] = work[cur + c, n] + sixth * (
                    work[_K + c, n] + 2.0 * (work[_K + _STATE + c, n] + work[_K + 2 * _STATE + c, n])
                    + work[_K + 3 * _STATE + c, n])
        # the engine's divergence guard: the first non-finite robot, then the fastest one (plane speed);
        # flags first, in vectorised code
        bad = too_fast = False
        for n in range(n_robots):
            finite = True
            for c in range(_STATE):
                finite &= np.isfinite(work[nxt + c, n])
            bad |= not finite
            too_fast |= math.sqrt(work[nxt + _VEL, n] * work[nxt + _VEL, n]
                                  + work[nxt + _VEL + 1, n] * work[nxt + _VEL + 1, n]) > max_speed
        fastest, top = -1, -1.0
        for n in range(n_robots if bad or too_fast else 0):
            finite = True
            for c in range(_STATE):
                finite &= np.isfinite(work[nxt + c, n])
            if not finite:
                status, robot = STATUS_NOT_FINITE, n
                break
            plane_speed = math.sqrt(work[nxt + _VEL, n] * work[nxt + _VEL, n]
                                    + work[nxt + _VEL + 1, n] * work[nxt + _VEL + 1, n])
            if plane_speed > top:
                fastest, top = n, plane_speed
        if status == STATUS_DONE and too_fast:
            status, robot, speed = STATUS_TOO_FAST, fastest, top
        if status != STATUS_DONE:
            done = k
            break
        cur = nxt
    for n in range(0 if instant else n_robots):
        for c in range(DOF):
            q[n, c], v[n, c] = work[cur + c, n], work[cur + _VEL + c, n]
        for c in range(N_PARAMS):
            th[n, c] = work[cur + _EST + c, n]
    return status, done, robot, speed


@_jit
def _terms(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks,
           gain, scalars, work, near, f_rows, f_out, s_out):
    """f (N, M) and s (N, 3) at one instant, x_o etc. (1, 1, 2), over the whole pair list."""
    _advance(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, q, 0.0, 0.0, False, 0.0, offsets, hessians,
             linear, constants, kl, ks, gain, scalars, work, near, f_rows, True)
    for n in range(q.shape[0]):
        for m in range(f_out.shape[1]):
            f_out[n, m] = f_rows[m, n]
        for c in range(DOF):
            s_out[n, c] = work[_SLIDING + c, n]


@_jit
def _metrics(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks,
             gain, scalars, work, near, f_rows, f_out, s_out, screen, near_robots):
    """V of eq. 22, robots inside, nearest pair distance^2 at one instant, as regionform.engine.kernels._metrics
    with the vessel's kinetic term 1/2 s^T M(q) s = 1/2 sum_k M_b,kk (R^T s)_k^2 (VesselModel.kinetic)
    and nine estimates; also fills f_out, s_out and near_robots (robots with some f_l > -screen)."""
    _terms(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks,
           gain, scalars, work, near, f_rows, f_out, s_out)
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
        near_robots[n] = not worst <= -screen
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
        self._constants = (self.offsets, self.hessians, self.linear, self.constants, self.kl, self.ks, self.gain,
                           self.scalars)
        self.max_speed = float(max_speed)
        self._n = -1
        self._pairs = np.zeros((2, 0), dtype=np.intp)  # the near pairs (i, j)
        self._identity = np.empty((0, 3, FRAME_WIDTH))  # the longest run of identity frames yet

    def _buffers(self, n_robots: int, n_pairs: int) -> tuple:
        """(work rows, near pairs, f (M, N)) of the kernel calls, grown as needed."""
        if self._n != n_robots:
            self._n = n_robots
            self._work = np.zeros((_N_WORK, n_robots))
            self._f_rows = np.zeros((len(self.constants), n_robots))
            self._f = np.zeros((n_robots, len(self.constants)))
            self._s = np.zeros((n_robots, DOF))
            self._near = np.zeros(n_robots, dtype=np.bool_)
        if self._pairs.shape[1] < n_pairs:
            self._pairs = np.zeros((2, n_pairs), dtype=np.intp)
        return self._work, self._pairs, self._f_rows

    def _identity_frames(self, shape) -> np.ndarray:
        """A translating region's frames (R = I, s = 1, no rates), (K, 3, FRAME_WIDTH): a slice of one array kept."""
        if len(self._identity) < shape[0] or self._identity.shape[1:-1] != tuple(shape[1:]):
            self._identity = np.ascontiguousarray(np.broadcast_to(IDENTITY_FRAME, tuple(shape) + (FRAME_WIDTH,)))
        return self._identity[: shape[0]]

    def advance(self, q, v, th, theta, xo, vo, ao, frames, pair_i, pair_j, reference, half_skin: float, h: float,
                check_first: bool):
        """Advance (q, v, th) in place by up to len(xo) steps; see :func:`_advance` for the result.

        ``frames`` (K, 3, FRAME_WIDTH), or (K, 3, 0) for a translating region."""
        buffers = self._buffers(len(q), len(pair_i))
        moving = frames.shape[-1] != 0
        frames = np.ascontiguousarray(frames, dtype=float) if moving else self._identity_frames(frames.shape[:-1])
        status, steps, robot, speed = _advance(
            q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, reference, float(half_skin), float(h),
            bool(check_first), self.max_speed, *self._constants, *buffers, False)
        return int(status), int(steps), int(robot), float(speed)

    def metrics(self, q, v, th, theta, xo, vo, ao, frame, pair_i, pair_j, screen: float):
        """(V, robots inside, nearest pair distance^2 or inf, mask of robots with some f_l > -screen);
        ``frame`` (FRAME_WIDTH,), or empty for a translating region."""
        buffers = self._buffers(len(q), len(pair_i))
        moving = frame.shape[-1] != 0
        frame = np.ascontiguousarray(frame, dtype=float) if moving else IDENTITY_FRAME
        xo, vo, ao = (np.ascontiguousarray(a, dtype=float).reshape(1, 1, 2) for a in (xo, vo, ao))
        value, n_inside, nearest2 = _metrics(
            q, v, th, theta, xo, vo, ao, frame.reshape(1, 1, FRAME_WIDTH), moving, pair_i, pair_j, *self._constants,
            *buffers, self._f, self._s, float(screen), self._near)
        return float(value), int(n_inside), float(nearest2), self._near.copy()

    @property
    def objectives(self) -> np.ndarray:
        """f (N, M) of the last :meth:`metrics` call (the kernel's buffer)."""
        return self._f


IDENTITY_FRAME = np.array([1.0, 0.0, 0.0, 1.0, 1.0] + [0.0] * (FRAME_WIDTH - 5))  # R = I, s = 1, no rates
