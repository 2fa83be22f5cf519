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
whose order numpy leaves to BLAS. The rebuild rule of the Verlet list and the divergence
guard are those of regionform.engine.kernels, whose status codes this file repeats.

The caller passes x_o, x_o', x_o'' and the frame at every stage time: ``frames[k, stage]``
holds R (row-major 4), s, Omega (4), Omega' (4), s'/s, (s'/s)' (:data:`FRAME_WIDTH` values).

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

# work buffers, each (N, dim), numbered as in regionform.engine.kernels
_QS, _VS, _TS = 0, 1, 2
_K = 3
_QN, _VN, _TN = 15, 16, 17
_PLUS, _MINUS, _PLUS_DOT, _MINUS_DOT = 18, 19, 20, 21
_N_WORK = 22
# per-robot scratch rows, each (3,)
_REL, _REL_VEL, _CARRIER, _CARRIER_RATE, _DV, _LOCAL, _GRAD0, _GRAD, _XI, _RATE_A, _RATE_B, _HDV = range(12)
_N_SCRATCH = 12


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
    """_jit, and numba inlines the function into its callers: a call that hands over some thirty
    arrays costs about as much as the right-hand side of 30 robots (measured: one RK4 step 20%
    faster). numba inlines only calls of at most 30 arguments (CPython passes more as *args)."""
    return (numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(function) if AVAILABLE
            else function)


@_jit
def _stage_hessians(hessians, frame, moving, out):
    """hess f_l in the frame: (R hess f0_l) R^T / s^2, as Region._evaluate_moving (one group: a
    moving region is never one of several groups)."""
    if not moving:
        out[:, :, :, :] = hessians
        return
    hessians, out = hessians[0], out[0]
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
def _spacing(x, vel, pair_i, pair_j, group_of, scalars, inter, plus, minus, plus_dot, minus_dot, axes):
    """eqs. 9, 13, 33-34 over the pair list: i gets +term, j gets -term (eq. 11), summed as two
    bincounts; r_ij, k_ij of the pair's group, or the inter-group ones (regionform.control.groups)."""
    dim = len(axes)
    plus[:, :] = 0.0
    minus[:, :] = 0.0
    plus_dot[:, :] = 0.0
    minus_dot[:, :] = 0.0
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        a = group_of[i]
        if a == group_of[j]:
            r, kij = scalars[a, 4], scalars[a, 1]
        else:
            r, kij = inter[0], inter[1]
        cut = r * r
        dx2 = 0.0
        for c in range(dim):
            dx2 += (x[i, c] - x[j, c]) * (x[i, c] - x[j, c])
        g = cut - dx2
        if g > 0.0:
            gdot = 0.0
            for c in range(dim):
                gdot += (x[i, c] - x[j, c]) * (vel[i, c] - vel[j, c])
            gdot = -2.0 * gdot
            coefficient = -2.0 * kij * g
            for c in range(dim):
                dx = x[i, c] - x[j, c]
                force = coefficient * dx
                force_dot = (-2.0 * kij) * (gdot * dx + g * (vel[i, c] - vel[j, c]))
                plus[i, c] += force
                minus[j, c] += force
                plus_dot[i, c] += force_dot
                minus_dot[j, c] += force_dot


@_jit_inlined
def _rhs(x, vel, th, theta, xo_all, vo_all, ao_all, frame, moving, pair_i, pair_j, group_of, n_objectives, inter,
         forms, kq, kv, kt, plus, minus, plus_dot, minus_dot, stage_hess, f_out, s_out, record, axes):
    """Derivatives of (q, v, theta_hat) of all robots at one stage (eqs. 1, 8-20). Robot n follows
    group g = group_of[n]: x_o etc. (G, dim), objectives and gains per group (one row: one group);
    ``forms`` = (offsets, Hessians, linear terms, constants, k_l, K_s, adaptation gains, scalars)."""
    offsets_all, hessians, linear_all, constants_all, kl_all, ks_all, gain_all, scalars = forms
    n_robots, dim = x.shape[0], len(axes)
    _spacing(x, vel, pair_i, pair_j, group_of, scalars, inter, plus, minus, plus_dot, minus_dot, axes)
    _stage_hessians(hessians, frame, moving, stage_hess)
    scratch = np.empty((_N_SCRATCH, 3))  # one per call: measured ~5% faster than a buffer passed in
    rel, rel_vel, carrier, carrier_rate = scratch[_REL], scratch[_REL_VEL], scratch[_CARRIER], scratch[_CARRIER_RATE]
    dv, local, grad0, grad = scratch[_DV], scratch[_LOCAL], scratch[_GRAD0], scratch[_GRAD]
    xi, rate_a, rate_b, hdv = scratch[_XI], scratch[_RATE_A], scratch[_RATE_B], scratch[_HDV]
    growth, growth_rate, s = frame[_GROWTH], frame[_GROWTH_RATE], frame[_S]
    for n in range(n_robots):
        g = group_of[n]
        kp, alpha, gamma, adapt = scalars[g, 0], scalars[g, 2], scalars[g, 3], scalars[g, 5]
        # plain indexing, no per-robot views: a view per robot costs more than its arithmetic here
        # the carrier: v_o, a_o, or w(x, t) and dw/dt of the moving frame (motion.MotionFrame)
        for c in range(dim):
            rel[c] = x[n, c] - xo_all[g, c]
            rel_vel[c] = vel[n, c] - vo_all[g, c]
        if moving:
            for c in range(2):
                spin_rel = rel[0] * frame[_SPIN + 2 * c] + rel[1] * frame[_SPIN + 2 * c + 1]
                carrier[c] = vo_all[g, c] + (spin_rel + growth * rel[c])
            for c in range(2):
                spin_rate_rel = rel[0] * frame[_SPIN_RATE + 2 * c] + rel[1] * frame[_SPIN_RATE + 2 * c + 1]
                spin_rel_vel = rel_vel[0] * frame[_SPIN + 2 * c] + rel_vel[1] * frame[_SPIN + 2 * c + 1]
                carrier_rate[c] = ao_all[g, c] + (((spin_rate_rel + spin_rel_vel) + growth_rate * rel[c])
                                           + growth * rel_vel[c])
            for c in range(2):
                local[c] = (rel[0] * frame[_R + c] + rel[1] * frame[_R + 2 + c]) / s
        else:
            for c in range(dim):
                carrier[c] = vo_all[g, c]
                carrier_rate[c] = ao_all[g, c]
        for c in range(dim):
            dv[c] = vel[n, c] - carrier[c]
            xi[c] = 0.0
            rate_a[c] = 0.0
            rate_b[c] = 0.0
        for m in range(n_objectives[g]):
            # eq. 3: f = d^T A d + b.d + c, grad = 2 A d + b, Hessian 2 A (in the region's frame)
            for c in range(dim):
                if moving:
                    local_d = local[c] - offsets_all[g, m, c]
                else:
                    local_d = x[n, c] - (xo_all[g, c] + offsets_all[g, m, c])
                rel[c] = local_d  # rel is free once the carrier is known
            f = 0.0
            for c in range(dim):
                acc = 0.0
                for k in range(dim):
                    acc += rel[k] * hessians[g, m, k, c]
                grad0[c] = acc + linear_all[g, m, c]
                f += (grad0[c] + linear_all[g, m, c]) * rel[c]
            f = 0.5 * f + constants_all[g, m]
            if moving:
                for c in range(2):
                    grad[c] = (grad0[0] * frame[_R + 2 * c] + grad0[1] * frame[_R + 2 * c + 1]) / s
            else:
                for c in range(dim):
                    grad[c] = grad0[c]
            if record:
                f_out[n, m] = f
            w = kl_all[g, m] * max(f, 0.0)
            # eq. 8 and eqs. 31-32 (fdot switches off with the constraint)
            fdot = 0.0
            if f > 0.0:
                for c in range(dim):
                    fdot += grad[c] * dv[c]
            for c in range(dim):
                acc = 0.0
                for k in range(dim):
                    acc += stage_hess[g, m, c, k] * dv[k]
                hdv[c] = acc
            for c in range(dim):
                xi[c] += w * grad[c]
                rate_a[c] += (kl_all[g, m] * fdot) * grad[c]
                rate_b[c] += w * hdv[c]
        if record:  # a smaller group's padding: inactive and satisfied (regionform.control.groups.PADDED_OBJECTIVE)
            for m in range(n_objectives[g], f_out.shape[1]):
                f_out[n, m] = -1.0
        # eqs. 14-16, then eq. 19 with Y theta_hat = m_hat xr'' + d_hat xr' (eq. 18) and eq. 1
        s_dot_xr_ddot = 0.0
        s_dot_xr_dot = 0.0
        for c in range(dim):
            xi_rate = rate_a[c] + rate_b[c]
            if moving:  # + (Omega - (s'/s) I) dxi: the frame turns and shrinks the gradients
                xi_rate += xi[0] * frame[_SPIN + 2 * c] + xi[1] * frame[_SPIN + 2 * c + 1] - growth * xi[c]
            rho = plus[n, c] - minus[n, c]
            rho_dot = plus_dot[n, c] - minus_dot[n, c]
            xr_dot = carrier[c] - alpha * xi[c] - gamma * rho
            xr_ddot = carrier_rate[c] - alpha * xi_rate - gamma * rho_dot
            sliding = vel[n, c] - xr_dot
            if record:
                s_out[n, c] = sliding
            u = -ks_all[g, c] * sliding + (th[n, 0] * xr_ddot + th[n, 1] * xr_dot)
            u -= kp * (alpha * xi[c] + gamma * rho)
            kq[n, c] = vel[n, c]
            kv[n, c] = (u - theta[n, 1] * vel[n, c]) / theta[n, 0]
            s_dot_xr_ddot += xr_ddot * sliding
            s_dot_xr_dot += xr_dot * sliding
        # eq. 20: theta_hat' = -L Y^T s
        if adapt != 0.0:
            kt[n, 0] = -gain_all[g, 0] * s_dot_xr_ddot
            kt[n, 1] = -gain_all[g, 1] * s_dot_xr_dot
        else:
            kt[n, 0] = 0.0
            kt[n, 1] = 0.0


@_jit
def _advance(q, v, th, theta, xo, vo, ao, frames, moving, pair_i, pair_j, group_of, n_objectives, inter, reference,
             half_skin, h, check_first, max_speed, offsets, hessians, linear, constants, kl, ks, gain, scalars, work, theta_work, stage_hess,
             f_out, s_out, axes):
    """Up to len(xo) RK4 steps in place; xo[k] (3, G, dim) and frames[k] (3, FRAME_WIDTH) at t_k, t_k + h/2,
    t_k + h. The pair-list check and the guard are regionform.engine.kernels._advance's.
    Returns (status, steps done, local robot or -1, speed)."""
    n_robots, dim = q.shape[0], len(axes)
    half = 0.5 * h
    sixth = h / 6.0
    qs, vs = work[_QS], work[_VS]
    qn, vn = work[_QN], work[_VN]
    ts, tn = theta_work[_TS], theta_work[_TN]
    plus, minus, plus_dot, minus_dot = work[_PLUS], work[_MINUS], work[_PLUS_DOT], work[_MINUS_DOT]
    forms = (offsets, hessians, linear, constants, kl, ks, gain, scalars)
    for k in range(xo.shape[0]):
        if k > 0 or check_first:
            worst2 = 0.0
            speed2 = 0.0
            for n in range(n_robots):
                moved2 = 0.0
                vel2 = 0.0
                for c in range(dim):
                    moved2 += (q[n, c] - reference[n, c]) * (q[n, c] - reference[n, c])
                    vel2 += v[n, c] * v[n, c]
                worst2 = max(worst2, moved2)
                speed2 = max(speed2, vel2)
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
                    for c in range(dim):
                        qs[n, c] = q[n, c] + factor * pq[n, c]
                        vs[n, c] = v[n, c] + factor * pv[n, c]
                    for c in range(2):
                        ts[n, c] = th[n, c] + factor * pt[n, c]
                sq, sv, st = qs, vs, ts
            when = 0 if stage == 0 else (2 if stage == 3 else 1)
            _rhs(sq, sv, st, theta, xo[k, when], vo[k, when], ao[k, when], frames[k, when], moving, pair_i, pair_j,
                 group_of, n_objectives, inter, forms, kq, kv, kt, plus, minus, plus_dot, minus_dot, stage_hess, f_out,
                 s_out, False, axes)
        for n in range(n_robots):
            for c in range(dim):
                qn[n, c] = q[n, c] + sixth * (work[3, n, c] + 2.0 * (work[6, n, c] + work[9, n, c]) + work[12, n, c])
                vn[n, c] = v[n, c] + sixth * (work[4, n, c] + 2.0 * (work[7, n, c] + work[10, n, c]) + work[13, n, c])
            for c in range(2):
                tn[n, c] = th[n, c] + sixth * (theta_work[5, n, c] + 2.0 * (theta_work[8, n, c] + theta_work[11, n, c])
                                               + theta_work[14, n, c])
        for n in range(n_robots):
            finite = np.isfinite(tn[n, 0]) and np.isfinite(tn[n, 1])
            for c in range(dim):
                finite = finite and np.isfinite(qn[n, c]) and np.isfinite(vn[n, c])
            if not finite:
                return STATUS_NOT_FINITE, k, n, 0.0
        fastest, top = -1, -1.0
        for n in range(n_robots):
            vel2 = 0.0
            for c in range(dim):
                vel2 += vn[n, c] * vn[n, c]
            speed = math.sqrt(vel2)
            if speed > top:
                fastest, top = n, speed
        if n_robots and top > max_speed:
            return STATUS_TOO_FAST, k, fastest, top
        q[:, :] = qn
        v[:, :] = vn
        th[:, :] = tn
    return STATUS_DONE, xo.shape[0], -1, 0.0


@_jit
def _metrics(q, v, th, theta, xo, vo, ao, frame, moving, pair_i, pair_j, group_of, n_objectives, inter, offsets,
             hessians, linear, constants, kl_all, ks, gain_all, scalars_all, work, theta_work, stage_hess, f_out,
             s_out, screen, near, axes):
    """V of eq. 22, robots inside, nearest pair distance^2 at one instant (as regionform.engine.kernels._metrics)
    of one group (x_o etc. (1, dim)); also fills f_out, s_out and near (robots with some f_l > -screen)."""
    _rhs(q, v, th, theta, xo, vo, ao, frame, moving, pair_i, pair_j, group_of, n_objectives, inter,
         (offsets, hessians, linear, constants, kl_all, ks, gain_all, scalars_all), work[3], work[4], theta_work[5],
         work[_PLUS], work[_MINUS], work[_PLUS_DOT], work[_MINUS_DOT], stage_hess, f_out, s_out, True, axes)
    scalars, kl, gain = scalars_all[0], kl_all[0], gain_all[0]
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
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
        d2 = 0.0
        for c in range(dim):
            d2 += (q[i, c] - q[j, c]) * (q[i, c] - q[j, c])
        nearest2 = min(nearest2, d2)
        g = r * r - d2
        if g > 0.0:
            spacing += g * g
    value = kinetic + 0.5 * estimate + 0.5 * alpha * kp * region + 0.5 * gamma * kp * kij * spacing
    return value, n_inside, nearest2


@_jit
def _terms(q, v, th, theta, xo, vo, ao, frame, moving, pair_i, pair_j, group_of, n_objectives, inter, offsets,
           hessians, linear, constants, kl, ks, gain, scalars, work, theta_work, stage_hess, f_out, s_out, axes):
    """f (N, M) and s (N, dim) at one instant, x_o etc. (G, dim): what the metrics of several groups read."""
    _rhs(q, v, th, theta, xo, vo, ao, frame, moving, pair_i, pair_j, group_of, n_objectives, inter,
         (offsets, hessians, linear, constants, kl, ks, gain, scalars), work[3], work[4], theta_work[5], work[_PLUS],
         work[_MINUS], work[_PLUS_DOT], work[_MINUS_DOT], stage_hess, f_out, s_out, True, axes)


class FramePointMassKernel:
    """The compiled path for one engine: constants and buffers, reused.

    ``forms`` and ``gains`` hold one entry per group (regionform.engine.kernels.quadratic_forms and
    controller.Gains); ``inter`` = (r, k_ij) between robots of different groups; the rows of
    the state follow group ``group_of[n]`` (all 0 for one group), set before each call.
    """

    def __init__(self, forms, gains, max_speed: float, dim: int, inter=(float("nan"), float("nan"))):
        self.dim = int(dim)
        # the kernels take dim as len(axes): a tuple's length is a compile-time constant to numba,
        # so each dimension gets its own machine code with the loops over coordinates unrolled
        self._axes = tuple(range(self.dim))
        n_groups = len(forms)
        width = max(len(f[3]) for f in forms)
        self.n_objectives = np.array([len(f[3]) for f in forms], dtype=np.intp)
        self.offsets = np.zeros((n_groups, width, self.dim))
        self.hessians = np.zeros((n_groups, width, self.dim, self.dim))
        self.linear = np.zeros((n_groups, width, self.dim))
        self.constants = np.zeros((n_groups, width))
        self.kl = np.zeros((n_groups, width))
        self.ks = np.zeros((n_groups, self.dim))
        self.gain = np.zeros((n_groups, 2))
        self.scalars = np.zeros((n_groups, 6))
        for g, ((offsets, matrices, linear, constants), gain) in enumerate(zip(forms, gains)):
            m = len(constants)
            self.offsets[g, :m] = offsets
            self.hessians[g, :m] = 2.0 * np.asarray(matrices, dtype=float)
            self.linear[g, :m] = linear
            self.constants[g, :m] = constants
            self.kl[g, :m] = np.broadcast_to(np.asarray(gain.kl, dtype=float), (m,))
            self.ks[g] = np.broadcast_to(np.asarray(gain.Ks, dtype=float), (self.dim,))
            self.gain[g] = np.broadcast_to(np.asarray(gain.adaptation_gain, dtype=float), (2,))
            self.scalars[g] = (gain.kp, gain.kij, gain.alpha, gain.gamma, gain.r, 1.0 if gain.adapt else 0.0)
        self.inter = np.array(inter, dtype=float)
        self.max_speed = float(max_speed)
        self.group_of = np.zeros(0, dtype=np.intp)
        self._stage_hess = np.zeros_like(self.hessians)
        self._n = -1

    def _buffers(self, n_robots: int) -> None:
        if self._n != n_robots:
            self._n = n_robots
            self._work = np.zeros((_N_WORK, n_robots, self.dim))
            self._theta_work = np.zeros((_N_WORK, n_robots, 2))
            self._f = np.zeros((n_robots, self.constants.shape[1]))
            self._s = np.zeros((n_robots, self.dim))
            self._near = np.zeros(n_robots, dtype=np.bool_)
        if len(self.group_of) != n_robots:
            self.group_of = np.zeros(n_robots, dtype=np.intp)

    def advance(self, q, v, th, theta, xo, vo, ao, frames, pair_i, pair_j, reference, half_skin: float, h: float,
                check_first: bool):
        """Advance (q, v, th) in place by up to len(xo) steps: (status, steps, robot, speed).

        x_o etc. (K, 3, G, dim) or (K, 3, dim) for one group; ``frames`` (K, 3, FRAME_WIDTH),
        or (K, 3, 0) for a translating region."""
        self._buffers(len(q))
        moving = frames.shape[-1] != 0
        if not moving:
            frames = _identity_frames(frames.shape[:-1])
        if xo.ndim == 3:  # one group: (K, 3, 1, dim)
            xo, vo, ao = xo[:, :, None, :], vo[:, :, None, :], ao[:, :, None, :]
        xo, vo, ao = (np.ascontiguousarray(xo, dtype=float), np.ascontiguousarray(vo, dtype=float),
                      np.ascontiguousarray(ao, dtype=float))
        status, steps, robot, speed = _advance(
            q, v, th, theta, xo, vo, ao, np.ascontiguousarray(frames), moving, pair_i, pair_j, self.group_of,
            self.n_objectives, self.inter, reference, float(half_skin), float(h), bool(check_first), self.max_speed,
            self.offsets, self.hessians, self.linear, self.constants, self.kl, self.ks, self.gain, self.scalars,
            self._work, self._theta_work, self._stage_hess, self._f, self._s, self._axes)
        return int(status), int(steps), int(robot), float(speed)

    def metrics(self, q, v, th, theta, xo, vo, ao, frame, pair_i, pair_j, screen: float):
        """(V, robots inside, nearest pair distance^2 or inf, mask of robots with some f_l > -screen)
        of one group; ``frame`` (FRAME_WIDTH,), or empty for a translating region."""
        self._buffers(len(q))
        moving = frame.shape[-1] != 0
        frame = np.ascontiguousarray(frame, dtype=float) if moving else IDENTITY_FRAME
        xo, vo, ao = (np.ascontiguousarray(a, dtype=float).reshape(1, -1) for a in (xo, vo, ao))
        value, n_inside, nearest2 = _metrics(
            q, v, th, theta, xo, vo, ao, frame, moving, pair_i, pair_j, self.group_of, self.n_objectives, self.inter,
            self.offsets, self.hessians, self.linear, self.constants, self.kl, self.ks, self.gain, self.scalars,
            self._work, self._theta_work, self._stage_hess, self._f, self._s, float(screen),
            self._near, self._axes)
        return float(value), int(n_inside), float(nearest2), self._near.copy()

    @property
    def objectives(self) -> np.ndarray:
        """f (N, M) of the last :meth:`metrics` or :meth:`terms` call (the kernel's buffer)."""
        return self._f


    def terms(self, q, v, th, theta, xo, vo, ao, pair_i, pair_j):
        """(f (N, M), s (N, dim)) of a translating region at one instant, x_o etc. (G, dim): the
        kernel's buffers, overwritten by the next call."""
        self._buffers(len(q))
        xo, vo, ao = (np.ascontiguousarray(a, dtype=float) for a in (xo, vo, ao))
        _terms(q, v, th, theta, xo, vo, ao, IDENTITY_FRAME, False, pair_i, pair_j, self.group_of, self.n_objectives,
               self.inter, self.offsets, self.hessians, self.linear, self.constants, self.kl, self.ks, self.gain,
               self.scalars, self._work, self._theta_work, self._stage_hess, self._f, self._s,
               self._axes)
        return self._f, self._s


IDENTITY_FRAME = frame_row(None)  # a translating region's frame row, made once


_IDENTITY_FRAMES = [np.empty((0, 3, FRAME_WIDTH))]  # the longest run of identity frames asked for yet


def _identity_frames(shape) -> np.ndarray:
    """Identity frames of shape (K, 3, FRAME_WIDTH), contiguous: a slice of one array kept."""
    if len(_IDENTITY_FRAMES[0]) < shape[0] or _IDENTITY_FRAMES[0].shape[1:-1] != tuple(shape[1:]):
        _IDENTITY_FRAMES[0] = np.ascontiguousarray(np.broadcast_to(IDENTITY_FRAME, tuple(shape) + (FRAME_WIDTH,)))
    return _IDENTITY_FRAMES[0][: shape[0]]
