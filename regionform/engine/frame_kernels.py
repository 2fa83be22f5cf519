"""Compiled point-mass path for turning and scaling regions and for swarms in space.

The companion of regionform.engine.kernels (the paper's planar case with a translating region):
whole RK4 steps of point masses (M = m I, C = 0, D = d I, theta = (m, d)) in 2-D or 3-D
under quadratic objectives f_l(d) = d^T A_l d + b_l.d + c_l (eq. 3), where the region may
rotate by theta(t) and scale by s(t) about x_o(t) (regionform.motion.region_motion, docs/dynamic_regions.md):

- each objective is evaluated in the region's frame, d' = R^T (x - x_o) / s - c_l, with
  grad f = R grad f0 / s and hess f = R hess f0 R^T / s^2 (regionform.geometry.regions.Region.evaluate);
- the region carries robot i with w = v_o + Omega (x_i - x_o) + (s'/s)(x_i - x_o), which
  takes v_o's place in x_r' (eq. 14), and dw/dt takes a_o's in x_r'' (eq. 15);
- dxi's rate gains (Omega - (s'/s) I) dxi (eqs. 31-32 in a moving frame).

Every formula is written in the numpy path's order of operations (regionform.control.controller,
regionform.motion.frames, regionform.motion.region_motion), so the numbers agree to round-off of the few sums
whose order numpy leaves to BLAS. The rebuild rule of the Verlet list, the near pairs the
spacing sums run over and the divergence guard are those of regionform.engine.kernels (whose
status codes this file repeats), and so is the layout: (dim, N) rows, robots innermost.

The caller passes x_o, x_o', x_o'' and the frame at every stage time: ``frames[k, stage]``
holds R (row-major 4), s, Omega (4), Omega' (4), s'/s, (s'/s)' (:data:`FRAME_WIDTH` values).
regionform.engine.frame_stepper.FramePointMassKernel holds the constants and buffers.

Like kernels.py this file has no package-relative imports: the FMU loads it from a stable
copy by path so that numba's on-disk cache keeps hitting.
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

FRAME_WIDTH = 15
_R, _S, _SPIN, _SPIN_RATE, _GROWTH, _GROWTH_RATE = 0, 4, 5, 9, 13, 14

# work buffers, each (dim, N): one row per coordinate, robots innermost
_QS, _VS, _K = 0, 1, 2                   # stage state; k_q, k_v of stage k at 2 + 2 k, 3 + 2 k
_Q, _V, _QN, _VN = 10, 11, 12, 13         # state and candidate next state (swapped each step)
_PLUS, _MINUS, _PLUS_DOT, _MINUS_DOT = 14, 15, 16, 17
_XI, _RATE_A, _RATE_B, _CARRIER, _CARRIER_RATE, _DV, _LOCAL = 18, 19, 20, 21, 22, 23, 24
_NEAR_REFERENCE, _SLIDING, _N_WORK = 25, 26, 27  # positions where the near pairs were taken; s (eq. 16)
# theta buffers, each (2, N): stage theta_hat, k_t of stage k at 1 + k, theta_hat, next, true theta
_TS, _KT, _TH, _TN, _THETA, _N_THETA = 0, 1, 5, 6, 7, 8
# per-robot constants of its group, each row (N,): k_p, alpha, gamma, adapt, K_s (3), L (2)
_KP, _ALPHA, _GAMMA, _ADAPT, _KS, _GAIN, _N_ROBOT = 0, 1, 2, 3, 4, 7, 9
# objective rows of forms: offset (3), Hessian 2 A (3 x 3, row-major), b (3), c, k_l
_OFFSET, _HESS, _LINEAR, _CONSTANT, _KL, _N_FORM = 0, 3, 12, 15, 16, 17
_NEAR_MARGIN = 0.25                      # near pairs: within (1 + this) r, as regionform.engine.kernels


def frame_row(frame) -> np.ndarray:
    """The :data:`FRAME_WIDTH` values of a motion.MotionFrame (identity for None)."""
    row = np.zeros(FRAME_WIDTH)
    if frame is None:
        row[_R], row[_R + 3], row[_S] = 1.0, 1.0, 1.0
        return row
    row[_R:_R + 4] = np.asarray(frame.rotation, dtype=float).reshape(4)
    row[_S] = frame.scale
    row[_SPIN:_SPIN + 4] = np.asarray(frame.spin, dtype=float).reshape(4)
    row[_SPIN_RATE:_SPIN_RATE + 4] = np.asarray(frame.spin_rate, dtype=float).reshape(4)
    row[_GROWTH], row[_GROWTH_RATE] = frame.growth, frame.growth_rate
    return row


def _jit(function):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else function


def _jit_inlined(function):
    """_jit, and numba inlines the function into its callers (only calls of at most 30 arguments)."""
    return (numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(function) if AVAILABLE
            else function)


@_jit_inlined
def _load_state(q, v, th, theta, work, theta_work, group_of, ks, gain, scalars, robot, axes):
    """The state into rows _Q, _V, _TH, _THETA; each robot's k_p, alpha, gamma, adapt, K_s, L: its group's."""
    for n in range(q.shape[0]):
        for c in range(len(axes)):
            work[_Q, c, n], work[_V, c, n] = q[n, c], v[n, c]
        for c in range(2):
            theta_work[_TH, c, n], theta_work[_THETA, c, n] = th[n, c], theta[n, c]
        g = group_of[n]
        robot[_KP, n], robot[_ALPHA, n], robot[_GAMMA, n] = scalars[g, 0], scalars[g, 2], scalars[g, 3]
        robot[_ADAPT, n], robot[_GAIN, n], robot[_GAIN + 1, n] = scalars[g, 5], gain[g, 0], gain[g, 1]
        for c in range(len(axes)):
            robot[_KS + c, n] = ks[g, c]


@_jit_inlined
def _guard(work, theta_work, x, t, max_speed, axes):
    """The engine's divergence guard on work[x], work[x + 1], theta_work[t]: (STATUS_DONE, -1, 0.0),
    or the first non-finite robot, or the fastest one (the first of equals) when it exceeds
    max_speed. Flags first, in vectorised code."""
    bad = too_fast = False
    for n in range(work.shape[2]):
        finite = np.isfinite(theta_work[t, 0, n]) and np.isfinite(theta_work[t, 1, n])
        vel2 = 0.0
        for c in range(len(axes)):
            finite = finite and np.isfinite(work[x, c, n]) and np.isfinite(work[x + 1, c, n])
            vel2 += work[x + 1, c, n] * work[x + 1, c, n]
        bad |= not finite
        too_fast |= math.sqrt(vel2) > max_speed
    fastest, top = -1, -1.0
    for n in range(work.shape[2] if bad or too_fast else 0):
        finite = np.isfinite(theta_work[t, 0, n]) and np.isfinite(theta_work[t, 1, n])
        vel2 = 0.0
        for c in range(len(axes)):
            finite = finite and np.isfinite(work[x, c, n]) and np.isfinite(work[x + 1, c, n])
            vel2 += work[x + 1, c, n] * work[x + 1, c, n]
        if not finite:
            return STATUS_NOT_FINITE, n, 0.0
        if math.sqrt(vel2) > top:
            fastest, top = n, math.sqrt(vel2)
    return (STATUS_TOO_FAST, fastest, top) if too_fast else (STATUS_DONE, -1, 0.0)


@_jit
def _advance(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, group_of, n_objectives, inter, reference,
             half_skin, h, check_first, max_speed, forms, ks, gain, scalars, work, theta_work, robot, f_rows, near,
             pair_constants, f_out, s_out, instant, axes):
    """Up to len(xo) RK4 steps in place; xo[k] (3, G, dim) and frames[k] (3, FRAME_WIDTH) at t_k, t_k + h/2,
    t_k + h. The pair-list check, the near pairs and the guard are regionform.engine.kernels._advance's.
    Returns (status, steps done, local robot or -1, speed). The state is worked on as (dim, N)
    rows of ``work`` and written back on return. ``instant``: no step, f (N, M) and s (N, dim) of
    the state at xo[0, 0] over the whole pair list into f_out, s_out (what measure() reads).

    The whole step loop is this one function: numba counts references to arrays with atomic
    operations wherever an array is handed to a function or a view is made, which took a
    quarter to a third of the time of 30 robots (perf); so neither happens in the loop."""
    n_robots, dim = q.shape[0], len(axes)
    half, sixth = 0.5 * h, h / 6.0
    _load_state(q, v, th, theta, work, theta_work, group_of, ks, gain, scalars, robot, axes)
    # near pairs: within r + margin (the largest r_ij); while no robot moved 0.45 margin since they
    # were taken, no other pair of the list can come within r_ij (triangle inequality): skipping is exact
    reach = np.abs(scalars[:, 4]).max()
    reach = max(reach, abs(inter[0])) if scalars.shape[0] > 1 else reach
    margin = _NEAR_MARGIN * reach
    reach2, slack2 = ((reach + margin) ** 2, (0.45 * margin) ** 2) if not instant else (np.inf, 0.0)
    n_near = -1
    cur, cur_t = _Q, _TH  # rows of the state (q, then v); each step writes the other pair
    status, done, robot_index, speed = STATUS_DONE, xo.shape[0], -1, 0.0
    for k in range(xo.shape[0]):
        if k > 0 or check_first:
            worst2 = speed2 = 0.0
            for n in range(n_robots):
                moved2 = vel2 = 0.0
                for c in range(dim):
                    moved2 += (work[cur, c, n] - reference[n, c]) * (work[cur, c, n] - reference[n, c])
                    vel2 += work[cur + 1, c, n] * work[cur + 1, c, n]
                worst2 = max(worst2, moved2)
                speed2 = max(speed2, vel2)
            if not (math.sqrt(worst2) + 1.5 * math.sqrt(speed2) * h <= half_skin):
                status, done = STATUS_REBUILD, k
                break
        for stage in range(1 if instant else 4):
            kr, ktr = _K + 2 * stage, _KT + stage
            x, t = cur, cur_t
            if stage > 0:
                factor = h if stage == 3 else half
                for c in range(dim):
                    for n in range(n_robots):
                        work[_QS, c, n] = work[cur, c, n] + factor * work[kr - 2, c, n]
                        work[_VS, c, n] = work[cur + 1, c, n] + factor * work[kr - 1, c, n]
                for c in range(2):
                    for n in range(n_robots):
                        theta_work[_TS, c, n] = theta_work[cur_t, c, n] + factor * theta_work[ktr - 1, c, n]
                x, t = _QS, _TS
            # the near pairs at work[x] (dim, N), in the list's order, with each one's r_ij^2 and k_ij (its
            # group's, or the inter-group ones: regionform.control.groups), taken anew when some robot
            # moved more than sqrt(slack2) since: the only pairs that can be within r_ij
            away = n_near < 0
            for n in range(work.shape[2]):
                moved2 = 0.0
                for c in range(len(axes)):
                    moved2 += (work[x, c, n] - work[_NEAR_REFERENCE, c, n]) * (work[x, c, n] - work[_NEAR_REFERENCE, c, n])
                away |= moved2 > slack2
            if away:
                n_near = 0
                for p in range(pair_i.shape[0]):
                    i, j = pair_i[p], pair_j[p]
                    d2 = 0.0
                    for c in range(len(axes)):
                        d2 += (work[x, c, i] - work[x, c, j]) * (work[x, c, i] - work[x, c, j])
                    a = group_of[i]
                    r, kij = (scalars[a, 4], scalars[a, 1]) if a == group_of[j] else (inter[0], inter[1])
                    near[0, n_near], near[1, n_near] = i, j
                    pair_constants[0, n_near], pair_constants[1, n_near] = r * r, kij
                    n_near += not (d2 >= reach2)
                for c in range(len(axes)):
                    for n in range(work.shape[2]):
                        work[_NEAR_REFERENCE, c, n] = work[x, c, n]
            # the right-hand side (eqs. 1, 8-20) of q, v at rows x, x + 1 of work and theta_hat at
            # theta_work[t] into work[kr], work[kr + 1], theta_work[ktr]; robot n follows group group_of[n]:
            # x_o etc. at [k, when] (G, dim), its gains in ``robot``. Each robot's numbers come from the numpy
            # path's operations in its order; robots are the inner loops (per objective, then for eqs.
            # 14-20) so that they are computed several at once. f and s go to f_rows and work[_SLIDING].
            when = 0 if stage == 0 else (2 if stage == 3 else 1)
            # eqs. 9, 13, 33-34 over the near pairs: i gets +term, j gets -term (eq. 11), summed as two bincounts
            for row in range(_PLUS, _MINUS_DOT + 1):
                for c in range(len(axes)):
                    for n in range(work.shape[2]):
                        work[row, c, n] = 0.0
            for p in range(n_near):
                i, j = near[0, p], near[1, p]
                cut, kij = pair_constants[0, p], pair_constants[1, p]
                dx2 = 0.0
                for c in range(len(axes)):
                    dx2 += (work[x, c, i] - work[x, c, j]) * (work[x, c, i] - work[x, c, j])
                gap = cut - dx2
                if gap > 0.0:
                    gdot = 0.0
                    for c in range(len(axes)):
                        gdot += (work[x, c, i] - work[x, c, j]) * (work[x + 1, c, i] - work[x + 1, c, j])
                    gdot = -2.0 * gdot
                    coefficient = -2.0 * kij * gap
                    for c in range(len(axes)):
                        dx = work[x, c, i] - work[x, c, j]
                        force = coefficient * dx
                        force_dot = (-2.0 * kij) * (gdot * dx + gap * (work[x + 1, c, i] - work[x + 1, c, j]))
                        work[_PLUS, c, i] += force
                        work[_MINUS, c, j] += force
                        work[_PLUS_DOT, c, i] += force_dot
                        work[_MINUS_DOT, c, j] += force_dot
            # the velocity carrying each robot, its rate, v - carrier and (moving) R^T (x - x_o) / s: v_o, a_o
            # of the robot's group, or w(x, t) and dw/dt of the moving frame (motion.MotionFrame; one group, planar)
            for row in range(_XI, _RATE_B + 1):
                for c in range(len(axes)):
                    for n in range(work.shape[2]):
                        work[row, c, n] = 0.0
            if moving:
                xo0, xo1, vo0, vo1 = xo[k, when, 0, 0], xo[k, when, 0, 1], vo[k, when, 0, 0], vo[k, when, 0, 1]
                ao0, ao1, s = ao[k, when, 0, 0], ao[k, when, 0, 1], frames[k, when, _S]
                r00, r01, r10, r11 = frames[k, when, _R], frames[k, when, _R + 1], frames[k, when, _R + 2], frames[k, when, _R + 3]
                w00, w01 = frames[k, when, _SPIN], frames[k, when, _SPIN + 1]
                w10, w11 = frames[k, when, _SPIN + 2], frames[k, when, _SPIN + 3]
                a00, a01 = frames[k, when, _SPIN_RATE], frames[k, when, _SPIN_RATE + 1]
                a10, a11 = frames[k, when, _SPIN_RATE + 2], frames[k, when, _SPIN_RATE + 3]
                growth, growth_rate = frames[k, when, _GROWTH], frames[k, when, _GROWTH_RATE]
                for n in range(work.shape[2]):
                    rel0, rel1 = work[x, 0, n] - xo0, work[x, 1, n] - xo1
                    rel_vel0, rel_vel1 = work[x + 1, 0, n] - vo0, work[x + 1, 1, n] - vo1
                    carrier0 = vo0 + ((rel0 * w00 + rel1 * w01) + growth * rel0)
                    carrier1 = vo1 + ((rel0 * w10 + rel1 * w11) + growth * rel1)
                    work[_CARRIER, 0, n], work[_CARRIER, 1, n] = carrier0, carrier1
                    work[_CARRIER_RATE, 0, n] = ao0 + ((((rel0 * a00 + rel1 * a01) + (rel_vel0 * w00 + rel_vel1 * w01))
                                                       + growth_rate * rel0) + growth * rel_vel0)
                    work[_CARRIER_RATE, 1, n] = ao1 + ((((rel0 * a10 + rel1 * a11) + (rel_vel0 * w10 + rel_vel1 * w11))
                                                       + growth_rate * rel1) + growth * rel_vel1)
                    work[_LOCAL, 0, n] = (rel0 * r00 + rel1 * r10) / s
                    work[_LOCAL, 1, n] = (rel0 * r01 + rel1 * r11) / s
                    work[_DV, 0, n] = work[x + 1, 0, n] - carrier0
                    work[_DV, 1, n] = work[x + 1, 1, n] - carrier1
            else:
                for g in range(xo.shape[2]):
                    for c in range(len(axes)):
                        vo_c, ao_c = vo[k, when, g, c], ao[k, when, g, c]
                        for n in range(work.shape[2]):
                            mine = group_of[n] == g
                            work[_CARRIER, c, n] = vo_c if mine else work[_CARRIER, c, n]
                            work[_CARRIER_RATE, c, n] = ao_c if mine else work[_CARRIER_RATE, c, n]
                            work[_DV, c, n] = work[x + 1, c, n] - vo_c if mine else work[_DV, c, n]
            for g in range(xo.shape[2]):
                for m in range(n_objectives[g]):
                    # objective m of group g (eq. 3: f = d^T A d + b.d + c, grad = 2 A d + b, Hessian 2 A, in the
                    # region's frame) into dxi and its rates (eq. 8, eqs. 31-32: fdot switches off with the constraint)
                    three, last = len(axes) == 3, len(axes) - 1
                    o0, o1, o2 = forms[g, m, _OFFSET], forms[g, m, _OFFSET + 1], forms[g, m, _OFFSET + 2]
                    c0, c1, c2 = xo[k, when, g, 0] + o0, xo[k, when, g, 1] + o1, xo[k, when, g, last] + o2
                    h00, h01, h02 = forms[g, m, _HESS], forms[g, m, _HESS + 1], forms[g, m, _HESS + 2]
                    h10, h11, h12 = forms[g, m, _HESS + 3], forms[g, m, _HESS + 4], forms[g, m, _HESS + 5]
                    h20, h21, h22 = forms[g, m, _HESS + 6], forms[g, m, _HESS + 7], forms[g, m, _HESS + 8]
                    b0, b1, b2 = forms[g, m, _LINEAR], forms[g, m, _LINEAR + 1], forms[g, m, _LINEAR + 2]
                    constant, kl = forms[g, m, _CONSTANT], forms[g, m, _KL]
                    r00, r01, r10, r11 = frames[k, when, _R], frames[k, when, _R + 1], frames[k, when, _R + 2], frames[k, when, _R + 3]
                    s = frames[k, when, _S]
                    e00, e01, e02, e10, e11, e12, e20, e21, e22 = h00, h01, h02, h10, h11, h12, h20, h21, h22
                    if moving:  # hess f in the frame: (R hess f0) R^T / s^2, as Region._evaluate_moving (one group, planar)
                        rh00, rh01, rh10, rh11 = r00 * h00 + r01 * h10, r00 * h01 + r01 * h11, r10 * h00 + r11 * h10, r10 * h01 + r11 * h11
                        s2 = s * s
                        e00, e01 = (rh00 * r00 + rh01 * r01) / s2, (rh00 * r10 + rh01 * r11) / s2
                        e10, e11 = (rh10 * r00 + rh11 * r01) / s2, (rh10 * r10 + rh11 * r11) / s2
                    for n in range(work.shape[2]):
                        mine = group_of[n] == g
                        if moving:
                            d0, d1, d2 = work[_LOCAL, 0, n] - o0, work[_LOCAL, 1, n] - o1, 0.0
                        else:
                            d0, d1, d2 = work[x, 0, n] - c0, work[x, 1, n] - c1, (work[x, last, n] - c2 if three else 0.0)
                        a0, a1, a2 = (0.0 + d0 * h00) + d1 * h10, (0.0 + d0 * h01) + d1 * h11, (0.0 + d0 * h02) + d1 * h12
                        if three:
                            a0, a1, a2 = a0 + d2 * h20, a1 + d2 * h21, a2 + d2 * h22
                        q0, q1, q2 = a0 + b0, a1 + b1, a2 + b2
                        f = (0.0 + (q0 + b0) * d0) + (q1 + b1) * d1
                        if three:
                            f += (q2 + b2) * d2
                        f = 0.5 * f + constant
                        if moving:
                            q0, q1 = (q0 * r00 + q1 * r01) / s, (q0 * r10 + q1 * r11) / s
                        f_rows[m, n] = f if mine else f_rows[m, n]
                        w = kl * max(f, 0.0)
                        dv0, dv1, dv2 = work[_DV, 0, n], work[_DV, 1, n], work[_DV, last, n]
                        fdot = (0.0 + q0 * dv0) + q1 * dv1
                        if three:
                            fdot += q2 * dv2
                        fdot = fdot if f > 0.0 else 0.0
                        hdv0, hdv1, hdv2 = (0.0 + e00 * dv0) + e01 * dv1, (0.0 + e10 * dv0) + e11 * dv1, (0.0 + e20 * dv0) + e21 * dv1
                        if three:
                            hdv0, hdv1, hdv2 = hdv0 + e02 * dv2, hdv1 + e12 * dv2, hdv2 + e22 * dv2
                        work[_XI, 0, n] = work[_XI, 0, n] + w * q0 if mine else work[_XI, 0, n]
                        work[_XI, 1, n] = work[_XI, 1, n] + w * q1 if mine else work[_XI, 1, n]
                        work[_RATE_A, 0, n] = work[_RATE_A, 0, n] + (kl * fdot) * q0 if mine else work[_RATE_A, 0, n]
                        work[_RATE_A, 1, n] = work[_RATE_A, 1, n] + (kl * fdot) * q1 if mine else work[_RATE_A, 1, n]
                        work[_RATE_B, 0, n] = work[_RATE_B, 0, n] + w * hdv0 if mine else work[_RATE_B, 0, n]
                        work[_RATE_B, 1, n] = work[_RATE_B, 1, n] + w * hdv1 if mine else work[_RATE_B, 1, n]
                        if three:
                            work[_XI, last, n] = work[_XI, last, n] + w * q2 if mine else work[_XI, last, n]
                            work[_RATE_A, last, n] = work[_RATE_A, last, n] + (kl * fdot) * q2 if mine else work[_RATE_A, last, n]
                            work[_RATE_B, last, n] = work[_RATE_B, last, n] + w * hdv2 if mine else work[_RATE_B, last, n]
            w00, w01 = frames[k, when, _SPIN], frames[k, when, _SPIN + 1]
            w10, w11, growth = frames[k, when, _SPIN + 2], frames[k, when, _SPIN + 3], frames[k, when, _GROWTH]
            for n in range(work.shape[2]):
                kp, alpha, gamma = robot[_KP, n], robot[_ALPHA, n], robot[_GAMMA, n]
                # eqs. 14-16, then eq. 19 with Y theta_hat = m_hat xr'' + d_hat xr' (eq. 18) and eq. 1
                s_dot_xr_ddot = s_dot_xr_dot = 0.0
                for c in range(len(axes)):
                    xi = work[_XI, c, n]
                    xi_rate = work[_RATE_A, c, n] + work[_RATE_B, c, n]
                    if moving:  # + (Omega - (s'/s) I) dxi: the frame turns and shrinks the gradients
                        xi_rate += (work[_XI, 0, n] * (w00 if c == 0 else w10) + work[_XI, 1, n] * (w01 if c == 0 else w11)
                                    - growth * xi)
                    rho = work[_PLUS, c, n] - work[_MINUS, c, n]
                    rho_dot = work[_PLUS_DOT, c, n] - work[_MINUS_DOT, c, n]
                    xr_dot = work[_CARRIER, c, n] - alpha * xi - gamma * rho
                    xr_ddot = work[_CARRIER_RATE, c, n] - alpha * xi_rate - gamma * rho_dot
                    vel = work[x + 1, c, n]
                    sliding = vel - xr_dot
                    work[_SLIDING, c, n] = sliding
                    u = -robot[_KS + c, n] * sliding + (theta_work[t, 0, n] * xr_ddot + theta_work[t, 1, n] * xr_dot)
                    u -= kp * (alpha * xi + gamma * rho)
                    work[kr, c, n] = vel
                    work[kr + 1, c, n] = (u - theta_work[_THETA, 1, n] * vel) / theta_work[_THETA, 0, n]
                    s_dot_xr_ddot += xr_ddot * sliding
                    s_dot_xr_dot += xr_dot * sliding
                # eq. 20: theta_hat' = -L Y^T s
                theta_work[ktr, 0, n] = -robot[_GAIN, n] * s_dot_xr_ddot if robot[_ADAPT, n] != 0.0 else 0.0
                theta_work[ktr, 1, n] = -robot[_GAIN + 1, n] * s_dot_xr_dot if robot[_ADAPT, n] != 0.0 else 0.0
        if instant:
            break
        nxt, nxt_t = _Q + _QN - cur, _TH + _TN - cur_t
        for c in range(dim):
            for n in range(n_robots):
                work[nxt, c, n] = work[cur, c, n] + sixth * (work[2, c, n] + 2.0 * (work[4, c, n] + work[6, c, n])
                                                             + work[8, c, n])
                work[nxt + 1, c, n] = work[cur + 1, c, n] + sixth * (work[3, c, n] + 2.0 * (work[5, c, n] + work[7, c, n])
                                                                     + work[9, c, n])
        for c in range(2):
            for n in range(n_robots):
                theta_work[nxt_t, c, n] = theta_work[cur_t, c, n] + sixth * (
                    theta_work[1, c, n] + 2.0 * (theta_work[2, c, n] + theta_work[3, c, n]) + theta_work[4, c, n])
        status, robot_index, speed = _guard(work, theta_work, nxt, nxt_t, max_speed, axes)
        if status != STATUS_DONE:
            done = k
            break
        cur, cur_t = nxt, nxt_t
    for n in range(0 if instant else n_robots):
        for c in range(dim):
            q[n, c], v[n, c] = work[cur, c, n], work[cur + 1, c, n]
        th[n, 0], th[n, 1] = theta_work[cur_t, 0, n], theta_work[cur_t, 1, n]
    return status, done, robot_index, speed


@_jit
def _terms(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, group_of, n_objectives, inter, forms, ks, gain,
           scalars, work, theta_work, robot, f_rows, near, pair_constants, f_out, s_out, axes):
    """f (N, M) and s (N, dim) at one instant, x_o etc. (1, 1, G, dim), over the whole pair list."""
    _advance(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, group_of, n_objectives, inter, q, 0.0, 0.0,
             False, 0.0, forms, ks, gain, scalars, work, theta_work, robot, f_rows, near, pair_constants, f_out, s_out,
             True, axes)
    for n in range(q.shape[0]):  # a smaller group's padding: inactive and satisfied (control.groups.PADDED_OBJECTIVE)
        for m in range(f_out.shape[1]):
            f_out[n, m] = f_rows[m, n] if m < n_objectives[group_of[n]] else -1.0
        for c in range(len(axes)):
            s_out[n, c] = work[_SLIDING, c, n]

@_jit
def _metrics(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, group_of, n_objectives, inter, forms, ks,
             gain, scalars, work, theta_work, robot, f_rows, near, pair_constants, f_out, s_out, screen, near_robots,
             axes):
    """V of eq. 22, robots inside, nearest pair distance^2 at one instant (as regionform.engine.kernels._metrics)
    of one group (x_o etc. (1, 1, 1, dim)); also fills f_out, s_out and near_robots (robots with some f_l > -screen)."""
    _terms(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, group_of, n_objectives, inter, forms, ks, gain,
           scalars, work, theta_work, robot, f_rows, near, pair_constants, f_out, s_out, axes)
    kp, kij, alpha, gamma, r, adapt = scalars[0, 0], scalars[0, 1], scalars[0, 2], scalars[0, 3], scalars[0, 4], scalars[0, 5]
    dim = len(axes)
    kinetic = estimate = region = spacing = 0.0
    n_inside = 0
    for n in range(q.shape[0]):
        s2 = 0.0
        for c in range(dim):
            s2 += s_out[n, c] * s_out[n, c]
        kinetic += 0.5 * theta[n, 0] * s2
        for c in range(2):
            dtheta = theta[n, c] - th[n, c]
            estimate += dtheta * dtheta * (1.0 / gain[0, c] if adapt != 0.0 else 1.0)
        inside, worst = True, -np.inf
        for m in range(f_out.shape[1]):
            f = f_out[n, m]
            if not f <= 0.0:
                inside = False
                region += forms[0, m, _KL] * f * f
            worst = max(worst, f)
        n_inside += inside
        near_robots[n] = not worst <= -screen
    nearest2 = np.inf
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        d2 = 0.0
        for c in range(dim):
            d2 += (q[i, c] - q[j, c]) * (q[i, c] - q[j, c])
        nearest2 = min(nearest2, d2)
        g = r * r - d2
        if g > 0.0:
            spacing += g * g
    value = kinetic + 0.5 * estimate + 0.5 * alpha * kp * region + 0.5 * gamma * kp * kij * spacing
    return value, n_inside, nearest2


def pack_forms(forms, gains, dim: int):
    """(objectives per group, forms (G, M, _N_FORM), K_s (G, dim), L (G, 2), scalars (G, 6)) of the
    groups' quadratic forms (regionform.engine.kernels.quadratic_forms) and controller.Gains, as
    :func:`_advance` reads them; a smaller group's rows are padded with zeros."""
    n_groups, width = len(forms), max(len(f[3]) for f in forms)
    n_objectives = np.array([len(f[3]) for f in forms], dtype=np.intp)
    # one row per objective, padded to 3 coordinates: the plane's forms go through the same code as space's
    table, ks = np.zeros((n_groups, width, _N_FORM)), np.zeros((n_groups, dim))
    gain, scalars = np.zeros((n_groups, 2)), np.zeros((n_groups, 6))
    for g, ((offsets, matrices, linear, constants), gains_g) in enumerate(zip(forms, gains)):
        m = len(constants)
        hessians = np.zeros((m, 3, 3))
        hessians[:, :dim, :dim] = 2.0 * np.asarray(matrices, dtype=float)
        table[g, :m, _OFFSET:_OFFSET + dim] = offsets
        table[g, :m, _HESS:_HESS + 9] = hessians.reshape(m, 9)
        table[g, :m, _LINEAR:_LINEAR + dim] = linear
        table[g, :m, _CONSTANT] = constants
        table[g, :m, _KL] = np.broadcast_to(np.asarray(gains_g.kl, dtype=float), (m,))
        ks[g] = np.broadcast_to(np.asarray(gains_g.Ks, dtype=float), (dim,))
        gain[g] = np.broadcast_to(np.asarray(gains_g.adaptation_gain, dtype=float), (2,))
        scalars[g] = (gains_g.kp, gains_g.kij, gains_g.alpha, gains_g.gamma, gains_g.r, 1.0 if gains_g.adapt else 0.0)
    return n_objectives, table, ks, gain, scalars


def work_buffers(dim: int, n_robots: int, n_objectives: int):
    """The buffers :func:`_advance` works in for n_robots: (work, theta_work, robot, f_rows)."""
    return (np.zeros((_N_WORK, dim, n_robots)), np.zeros((_N_THETA, 2, n_robots)), np.zeros((_N_ROBOT, n_robots)),
            np.zeros((n_objectives, n_robots)))


IDENTITY_FRAME = frame_row(None)  # a translating region's frame row, made once
