"""Compiled path of the kinematic unicycles (regionform.robots.unicycle): whole RK4 steps of the poses.

Per stage, for every robot, as regionform.control.unicycle_control.commands in its order of operations:
the controlled point p = (x, y) + l (cos th, sin th), the region's objectives there (eq. 3,
in the region's frame when it turns or scales), dxi (eq. 8), drho over the Verlet pair list
(eqs. 9, 13, summed as the numpy path's two bincounts), the commanded p' = carrier - alpha dxi
- gamma drho (eq. 14 with s = 0), [v, w] = J(th)^-1 p', one common limit factor lambda, and
the pose rates (v cos th, v sin th, w). After each RK4 step: the stored point and its
velocity J(th) [v, w] of the RK4-weighted inputs, then the engine's divergence guard.

:func:`commands` alone gives the same commands at the stored states (p' of the outputs, f for
measuring), and :func:`metric_terms` the terms of V (eq. 22), the robots inside, the nearest
pair and the violation screen, for numpy's sums (the numpy path's floats).

Before each step (before the first only when asked) the Verlet list's rebuild rule of
regionform.control.neighbours.VerletPairs.update with the unicycle's margin 1.5 |p'|_max h; a stale
list returns early (regionform.engine.kernels' status codes) and the caller rebuilds and resumes.
No package-relative imports: the FMU loads this file from a stable copy by path.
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

# frame values per stage as regionform.engine.frame_kernels.FRAME_WIDTH: R (4), s, Omega (4), Omega' (4), s'/s, (s'/s)'
_R, _S, _SPIN, _GROWTH = 0, 4, 5, 13

# work buffers, each (N, 3): stage pose, k1..k4, new pose, stage speeds (v, w) x 4, the drho sums, stage p' and
# lambda, cos and sin of the headings
_PS, _K, _PN, _SPEEDS, _PLUS, _MINUS, _EXTRA, _TRIG = 0, 1, 5, 6, 10, 11, 12, 13
_N_WORK = 14

_STILL_FRAME = np.zeros(15)  # the frame row of a translating region: R = I, s = 1 (read only where s divides)
_STILL_FRAME[_R] = _STILL_FRAME[_R + 3] = _STILL_FRAME[_S] = 1.0


def _jit(function):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else function


@_jit
def _rates(pose, xo, vo, frame, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, scalars, theta,
           rates, speeds, plus, minus, f_out, point_out, trig):
    """Pose rates (N, 3) and limited [v, w] (N, 2 of 3) at one stage."""
    for n in range(pose.shape[0]):  # the controlled points, kept in rates until the pose rates overwrite them
        trig[n, 0], trig[n, 1] = math.cos(pose[n, 2]), math.sin(pose[n, 2])
        rates[n, 0] = pose[n, 0] + theta[n, 0] * trig[n, 0]
        rates[n, 1] = pose[n, 1] + theta[n, 0] * trig[n, 1]
    commands(rates, pose, xo, vo, frame, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, scalars,
             theta, rates, speeds, plus, minus, f_out, point_out, trig, False)


@_jit
def commands(point, heading, xo, vo, frame, moving, pair_i, pair_j, offsets, hessians, linear, constants, kl, scalars,
             theta, rates, speeds, plus, minus, f_out, point_out, trig, fill_trig):
    """The commands of regionform.control.unicycle_control.commands at the points ``point`` (N, >= 2)
    with the headings heading[:, 2]: f_out (N, M) the objectives (eq. 3), speeds (N, 2 of >= 2) the
    limited [v, w], point_out (N, 3) the limited p' = lambda p'_cmd (eq. 14 with s = 0) and lambda,
    rates (N, 3) the pose rates; plus, minus (N, >= 2) hold the two sums of drho (eqs. 9, 13).
    ``rates`` may be ``point``: robot n's point is read before its rates are written. trig (N, >= 2):
    cos and sin of the headings, computed here when ``fill_trig``, else the caller's."""
    kij, alpha, gamma, r = scalars[0], scalars[1], scalars[2], scalars[3]
    n_robots, n_objectives = point.shape[0], offsets.shape[0]
    plus[:, :] = 0.0
    minus[:, :] = 0.0
    cut = r * r
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        dx0, dx1 = point[i, 0] - point[j, 0], point[i, 1] - point[j, 1]
        g = cut - (dx0 * dx0 + dx1 * dx1)
        if g > 0.0:
            c = -2.0 * kij * g
            plus[i, 0] += c * dx0
            plus[i, 1] += c * dx1
            minus[j, 0] += c * dx0
            minus[j, 1] += c * dx1
    s = frame[_S]
    for n in range(n_robots):
        x0, x1 = point[n, 0], point[n, 1]
        rel0, rel1 = x0 - xo[0], x1 - xo[1]
        if moving:
            carrier0 = vo[0] + ((rel0 * frame[_SPIN] + rel1 * frame[_SPIN + 1]) + frame[_GROWTH] * rel0)
            carrier1 = vo[1] + ((rel0 * frame[_SPIN + 2] + rel1 * frame[_SPIN + 3]) + frame[_GROWTH] * rel1)
            local0 = (rel0 * frame[_R] + rel1 * frame[_R + 2]) / s
            local1 = (rel0 * frame[_R + 1] + rel1 * frame[_R + 3]) / s
        else:
            carrier0, carrier1 = vo[0], vo[1]
        xi0 = xi1 = 0.0
        for m in range(n_objectives):
            if moving:
                d0, d1 = local0 - offsets[m, 0], local1 - offsets[m, 1]
            else:
                d0, d1 = x0 - (xo[0] + offsets[m, 0]), x1 - (xo[1] + offsets[m, 1])
            b0, b1 = linear[m, 0], linear[m, 1]
            g0 = (d0 * hessians[m, 0, 0] + d1 * hessians[m, 1, 0]) + b0
            g1 = (d0 * hessians[m, 0, 1] + d1 * hessians[m, 1, 1]) + b1
            f = 0.5 * ((g0 + b0) * d0 + (g1 + b1) * d1) + constants[m]
            f_out[n, m] = f
            if moving:
                g0, g1 = (g0 * frame[_R] + g1 * frame[_R + 1]) / s, (g0 * frame[_R + 2] + g1 * frame[_R + 3]) / s
            w = kl[m] * max(f, 0.0)
            xi0 += w * g0
            xi1 += w * g1
        # p'_cmd = carrier - (alpha dxi + gamma drho), then [v, w] = J^-1 p'_cmd, limited by one factor
        wanted0 = carrier0 - (alpha * xi0 + gamma * (plus[n, 0] - minus[n, 0]))
        wanted1 = carrier1 - (alpha * xi1 + gamma * (plus[n, 1] - minus[n, 1]))
        if fill_trig:
            trig[n, 0], trig[n, 1] = math.cos(heading[n, 2]), math.sin(heading[n, 2])
        c, sn = trig[n, 0], trig[n, 1]
        raw_v = c * wanted0 + sn * wanted1
        raw_w = (c * wanted1 - sn * wanted0) / theta[n, 0]
        lam = 1.0 / max(1.0, max(abs(raw_v) / theta[n, 1], abs(raw_w) / theta[n, 2]))
        v, w = lam * raw_v, lam * raw_w
        speeds[n, 0], speeds[n, 1] = v, w
        point_out[n, 0], point_out[n, 1], point_out[n, 2] = lam * wanted0, lam * wanted1, lam
        rates[n, 0] = v * c
        rates[n, 1] = v * sn
        rates[n, 2] = w


@_jit
def _advance(q, v, pose, theta, xo, vo, frames, moving, pair_i, pair_j, reference, half_skin, margin, h, check_first,
             max_speed, offsets, hessians, linear, constants, kl, scalars, work, applied, stage_max, stage_f):
    """Up to len(xo) RK4 steps of the poses in place, q and v (N, 3) following;
    xo[k] (3, 2) and frames[k] (3, width) at t_k, t_k + h/2, t_k + h.
    Returns (status, steps done, local robot or -1, speed)."""
    n_robots = q.shape[0]
    half = 0.5 * h
    sixth = h / 6.0
    ps, pn = work[_PS], work[_PN]
    for k in range(xo.shape[0]):
        if k > 0 or check_first:
            worst2 = 0.0
            for n in range(n_robots):
                m0, m1 = q[n, 0] - reference[n, 0], q[n, 1] - reference[n, 1]
                worst2 = max(worst2, m0 * m0 + m1 * m1)
            if not (math.sqrt(worst2) + margin <= half_skin):
                return STATUS_REBUILD, k, -1, 0.0
        for stage in range(4):
            if stage == 0:
                stage_pose = pose
            else:
                factor = h if stage == 3 else half
                previous = work[_K + stage - 1]
                for n in range(n_robots):
                    for c in range(3):
                        ps[n, c] = pose[n, c] + factor * previous[n, c]
                stage_pose = ps
            when = 0 if stage == 0 else (2 if stage == 3 else 1)
            _rates(stage_pose, xo[k, when], vo[k, when], frames[k, when], moving, pair_i, pair_j, offsets, hessians,
                   linear, constants, kl, scalars, theta, work[_K + stage], work[_SPEEDS + stage], work[_PLUS],
                   work[_MINUS], stage_f, work[_EXTRA], work[_TRIG])
        s1, s2, s3, s4 = work[_SPEEDS], work[_SPEEDS + 1], work[_SPEEDS + 2], work[_SPEEDS + 3]
        for n in range(n_robots):
            for c in range(3):
                pn[n, c] = pose[n, c] + sixth * (work[_K, n, c] + 2.0 * (work[_K + 1, n, c] + work[_K + 2, n, c])
                                                 + work[_K + 3, n, c])
            for c in range(2):
                applied[n, c] = (s1[n, c] + 2.0 * (s2[n, c] + s3[n, c]) + s4[n, c]) / 6.0
                for speeds in (s1, s2, s3, s4):
                    stage_max[n, c] = max(stage_max[n, c], abs(speeds[n, c]))
        # the stored state: the point, its velocity J(th) [v, w] of the applied inputs, th'
        fastest, top = -1, -1.0
        for n in range(n_robots):
            c, sn = math.cos(pn[n, 2]), math.sin(pn[n, 2])
            lookahead = theta[n, 0]
            point0, point1 = pn[n, 0] + lookahead * c, pn[n, 1] + lookahead * sn
            vel0 = applied[n, 0] * c - lookahead * applied[n, 1] * sn
            vel1 = applied[n, 0] * sn + lookahead * applied[n, 1] * c
            if not (np.isfinite(point0) and np.isfinite(point1) and np.isfinite(pn[n, 2]) and np.isfinite(vel0)
                    and np.isfinite(vel1) and np.isfinite(applied[n, 1])):
                return STATUS_NOT_FINITE, k, n, 0.0
            ps[n, 0], ps[n, 1], ps[n, 2] = point0, point1, pn[n, 2]
            speed = math.sqrt(vel0 * vel0 + vel1 * vel1)
            work[_PLUS, n, 0], work[_PLUS, n, 1], work[_PLUS, n, 2] = vel0, vel1, applied[n, 1]
            if speed > top:
                fastest, top = n, speed
        if n_robots and top > max_speed:
            return STATUS_TOO_FAST, k, fastest, top
        pose[:, :] = pn
        q[:, :] = ps
        v[:, :] = work[_PLUS]
    return STATUS_DONE, xo.shape[0], -1, 0.0


@_jit
def speed_limit(theta):
    """regionform.control.unicycle_control.speed_limit, the same float: the largest
    sqrt(v_max^2 + l^2 w_max^2) over the rows (l, v_max, w_max) of theta; 0 for none."""
    if theta.shape[0] == 0:
        return 0.0
    top = -np.inf
    for n in range(theta.shape[0]):
        reach = theta[n, 0] * theta[n, 2]
        value = theta[n, 1] * theta[n, 1] + reach * reach
        if value != value:
            return math.nan
        top = max(top, value)
    return math.sqrt(top)


@_jit
def metric_terms(q, f, theta, theta_hat, inverse_gain, kl, pair_i, pair_j, r2, screen, region, estimate, spacing,
                 near):
    """The terms of V (eq. 22) as regionform.control.controller.lyapunov forms them, for numpy's sums:
    region[n M + m] = k_l max(0, f_l)^2, estimate[n p + c] = dtheta^2 L^-1, spacing[pair] =
    max(0, g_ij)^2 with g_ij = r^2 - |p_i - p_j|^2 (``r2`` = r^2 as Python squares it); near[n]:
    some f_l > -screen (the violation screen of swarm.OneGroup.max_violation).
    Returns (robots inside, nearest pair distance^2 or inf)."""
    n_robots, n_objectives = f.shape
    n_inside = 0
    for n in range(n_robots):
        inside, worst, unknown = True, -np.inf, False
        for m in range(n_objectives):
            value = f[n, m]
            inside = inside and value <= 0.0
            unknown = unknown or math.isnan(value)
            active = value if (value >= 0.0 or math.isnan(value)) else 0.0  # np.maximum(f, 0)
            region[n * n_objectives + m] = kl[m] * (active * active)
            worst = max(worst, value)
        n_inside += inside
        near[n] = worst > -screen and not unknown  # np.max(f, axis=1) > -screen: NaN is not near
    width = theta.shape[1]
    for n in range(n_robots):
        for c in range(width):
            dtheta = theta[n, c] - theta_hat[n, c]
            estimate[n * width + c] = dtheta * dtheta * inverse_gain[c]
    nearest2 = np.inf
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        dx0, dx1 = q[i, 0] - q[j, 0], q[i, 1] - q[j, 1]
        d2 = dx0 * dx0 + dx1 * dx1
        nearest2 = min(nearest2, d2)
        g = r2 - d2
        active = g if (g >= 0.0 or math.isnan(g)) else 0.0
        spacing[p] = active * active
    return n_inside, nearest2


class UnicycleKernel:
    """The compiled unicycle path for one engine: constants and work buffers, reused."""

    def __init__(self, forms, gains, max_speed: float):
        offsets, matrices, linear, constants = forms
        n_objectives = len(constants)
        self.offsets = np.ascontiguousarray(offsets, dtype=float)
        self.hessians = np.ascontiguousarray(2.0 * np.asarray(matrices, dtype=float))
        self.linear = np.ascontiguousarray(linear, dtype=float)
        self.constants = np.ascontiguousarray(constants, dtype=float)
        self.kl = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.kl, dtype=float), (n_objectives,)))
        self.scalars = np.array([gains.kij, gains.alpha, gains.gamma, gains.r])
        self.max_speed = float(max_speed)
        self.still_frame = _STILL_FRAME
        self._still_frames = np.empty((0, 3, 15))  # still_frame at every stage of the last step count asked for
        self._n = -1

    def buffers(self, n_robots: int):
        """(applied [v, w] (N, 2), largest |v|, |w| of any stage (N, 2)) of the last advance."""
        if self._n != n_robots:
            self._n = n_robots
            self._work = np.zeros((_N_WORK, n_robots, 3))
            self._stage_f = np.zeros((n_robots, len(self.constants)))
            self.applied = np.zeros((n_robots, 2))
            self.stage_max = np.zeros((n_robots, 2))
        return self.applied, self.stage_max

    def commands(self, q, theta, xo, vo, frame, pair_i, pair_j):
        """(f (N, M), limited [v, w] (N, 2), limited p' and lambda (N, 3)) at the stored states q
        (p_x, p_y, th), new arrays; ``frame`` a frame row (frame_kernels.FRAME_WIDTH) or None."""
        self.buffers(len(q))
        n_robots = len(q)
        f, speeds, point = np.empty((n_robots, len(self.constants))), np.empty((n_robots, 2)), np.empty((n_robots, 3))
        moving = frame is not None
        commands(q, q, xo, vo, frame if moving else _STILL_FRAME, moving, pair_i, pair_j, self.offsets, self.hessians,
                 self.linear, self.constants, self.kl, self.scalars, theta, self._work[_PS], speeds, self._work[_PLUS],
                 self._work[_MINUS], f, point, self._work[_TRIG], True)
        return f, speeds, point

    def advance(self, q, v, pose, theta, xo, vo, frames, pair_i, pair_j, reference, half_skin: float, margin: float,
                h: float, check_first: bool):
        """(status, steps, robot, speed); ``frames`` (K, 3, width) or (K, 3, 0) for a translating region."""
        self.buffers(len(q))
        moving = frames.shape[-1] != 0
        if not moving:
            if self._still_frames.shape[:-1] != frames.shape[:-1]:
                self._still_frames = np.ascontiguousarray(np.broadcast_to(_STILL_FRAME, frames.shape[:-1] + (15,)))
            frames = self._still_frames
        status, steps, robot, speed = _advance(
            q, v, pose, theta, xo, vo, np.ascontiguousarray(frames), moving, pair_i, pair_j, reference,
            float(half_skin), float(margin), float(h), bool(check_first), self.max_speed, self.offsets,
            self.hessians, self.linear, self.constants, self.kl, self.scalars, self._work, self.applied,
            self.stage_max, self._stage_f)
        return int(status), int(steps), int(robot), float(speed)
