"""Compiled per-output-point work of the compiled paths: the region's frame at many times, and
the exact region distance of measure().

- :func:`frame_table`: the frame values (frame_kernels.FRAME_WIDTH: R, s, Omega, Omega', s'/s,
  (s'/s)') of a turning / scaling region at every stage time of a communication step in one
  call, from the closed-form laws of regionform.motion.region_motion (:data:`LAW_CODES` there), the same
  formulas in the same order (cos, sin and exp from libm, as Python's math module);
- :func:`max_violation`: Region.distance (regionform.geometry.region_geometry, regionform.geometry.regions3d) of
  the robots near the boundary, for discs, annuli, balls and shells (the radial gap) and
  ellipses (Newton on the nearest-point equation, every point iterated until all have
  converged, as the numpy code), in the region's frame when it turns and scales.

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

# the frame row's layout, as frame_kernels: R (row-major 4), s, Omega (4), Omega' (4), s'/s, (s'/s)'
FRAME_WIDTH = 15
_R, _S = 0, 4


def _jit(function):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else function


@_jit
def _law(code, c, t):
    """(value, rate, acceleration) of one closed-form law of regionform.motion.region_motion (LAW_CODES: none,
    rate, exponential, sinusoid, polynomial), its own formulas in its own order, at time t."""
    if code == 1:  # rate: start + rate t
        return c[0] + c[1] * t, c[1], 0.0
    if code == 2:  # exponential: exp(rate t)
        s = math.exp(c[0] * t)
        return s, c[0] * s, c[0] * c[0] * s
    if code == 3:  # sinusoid: mean + A sin(w t + phase)
        arg = c[2] * t + c[3]
        sn = math.sin(arg)
        return c[0] + c[1] * sn, c[1] * c[2] * math.cos(arg), -c[1] * c[2] * c[2] * sn
    if code == 4:  # polynomial from t_c: value + rate dt + accel dt^2 / 2
        dt = t - c[0]
        return c[1] + c[2] * dt + 0.5 * c[3] * dt * dt, c[2] + c[3] * dt, c[3]
    return 0.0, 0.0, 0.0


@_jit
def frame_table(times, rotation_code, rotation, scale_code, scale, out):
    """out[k] = the FRAME_WIDTH values of regionform.engine.frame_stepper.frame_rows at times[k] (1-D),
    from the rotation's and the scale's law codes and coefficients (motion.RegionMotion.law_codes)."""
    for k in range(times.shape[0]):
        t = times[k]
        theta, omega, omega_dot = _law(rotation_code, rotation, t)
        if scale_code == 0:
            s, s_dot, s_ddot = 1.0, 0.0, 0.0
        else:
            s, s_dot, s_ddot = _law(scale_code, scale, t)
        c, sn = math.cos(theta), math.sin(theta)
        growth = s_dot / s
        row = out[k]
        row[0], row[1], row[2], row[3], row[4] = c, -sn, sn, c, s
        row[5], row[6], row[7], row[8] = omega * 0.0, omega * -1.0, omega * 1.0, omega * 0.0
        row[9], row[10], row[11], row[12] = omega_dot * 0.0, omega_dot * -1.0, omega_dot * 1.0, omega_dot * 0.0
        row[13], row[14] = growth, s_ddot / s - growth * growth


# exact region distance (regionform.geometry.region_geometry): 0 no compiled form, then these kinds
DISTANCE_NONE, DISTANCE_BALLS, DISTANCE_ELLIPSE = 0, 1, 2
_NEWTON_STEPS = 60  # as region_geometry._ellipse_distance


@_jit
def _ellipse_distances(u, v, a, b, out):
    """out[k] = distance from (u[k], v[k]) to the axis-aligned ellipse's disc: region_geometry's
    _ellipse_distance point by point, Newton's iterations ending when every point has converged."""
    a2, b2 = a * a, b * b
    n = u.shape[0]
    au2, bv2, t = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        au2[k] = (a * u[k]) * (a * u[k])
        bv2[k] = (b * v[k]) * (b * v[k])
        start = math.sqrt(au2[k] + bv2[k]) - max(a2, b2)
        t[k] = 0.0 if start < 0.0 else start
    for _ in range(_NEWTON_STEPS):
        converged = True
        for k in range(n):
            pa, pb = t[k] + a2, t[k] + b2
            F = au2[k] / (pa * pa) + bv2[k] / (pb * pb) - 1.0
            dF = -2.0 * (au2[k] / math.pow(pa, 3.0) + bv2[k] / math.pow(pb, 3.0))
            step = F / dF if (dF < 0 and (t[k] > 0 or F > 0)) else 0.0
            moved = t[k] - step
            t[k] = 0.0 if moved < 0.0 else moved
            converged = converged and abs(step) <= 1e-15 * (t[k] + a2 + b2)
        if converged:
            break
    for k in range(n):
        out[k] = math.hypot(u[k] - a2 * u[k] / (t[k] + a2), v[k] - b2 * v[k] / (t[k] + b2))


@_jit
def max_violation(q, xo, group_of, frame, moving, f, near, kinds, geometries):
    """The largest distance of the robots ``near`` the boundary to their region (Region.distance:
    0 where every f_l <= 0, else at least the smallest normal float), in the region's own frame
    when it turns and scales (distances scale with s); 0 when no robot is near.

    Robot n follows group ``group_of[n]``: its x_o ``xo[g]``, distance kind ``kinds[g]`` and
    coefficients ``geometries[g]``; each group's robots are one Region.distance call (one
    Newton iteration count for an ellipse's points), as _GroupsView.max_violation makes them."""
    worst = 0.0
    for g in range(xo.shape[0]):
        rows = np.flatnonzero(near & (group_of == g))
        if rows.shape[0]:
            worst = max(worst, _group_violation(q, rows, xo[g], frame, moving, f, kinds[g], geometries[g]))
    return worst


@_jit
def _group_violation(q, rows, xo, frame, moving, f, kind, geometry):
    """max_violation of the robots ``rows`` of one region."""
    dim = q.shape[1]
    n = rows.shape[0]
    p = np.empty((n, dim))
    for k in range(n):
        for c in range(dim):
            p[k, c] = q[rows[k], c] - xo[c]
        if moving:
            local0 = (p[k, 0] * frame[_R] + p[k, 1] * frame[_R + 2]) / frame[_S]
            local1 = (p[k, 0] * frame[_R + 1] + p[k, 1] * frame[_R + 3]) / frame[_S]
            p[k, 0], p[k, 1] = local0, local1
    distance = np.empty(n)
    if kind == DISTANCE_BALLS:  # geometry: r_out, r_in (NaN: none), centre
        for k in range(n):
            rho2 = 0.0
            for c in range(dim):
                rho2 += (p[k, c] - geometry[2 + c]) * (p[k, c] - geometry[2 + c])
            rho = math.sqrt(rho2)
            gap = rho - geometry[0]
            gap = 0.0 if gap < 0.0 else gap
            if not math.isnan(geometry[1]):
                gap = max(gap, geometry[1] - rho)
            distance[k] = gap
    else:  # ellipse: a, b, cos and sin of -angle, centre
        u, v = np.empty(n), np.empty(n)
        for k in range(n):
            d0, d1 = p[k, 0] - geometry[4], p[k, 1] - geometry[5]
            u[k] = d0 * geometry[2] + d1 * -geometry[3]
            v[k] = d0 * geometry[3] + d1 * geometry[2]
        _ellipse_distances(u, v, geometry[0], geometry[1], distance)
    tiny = np.finfo(np.float64).tiny
    worst = 0.0
    for k in range(n):
        inside = True
        for m in range(f.shape[1]):
            inside = inside and f[rows[k], m] <= 0.0
        if not inside:
            d = frame[_S] * distance[k] if moving else distance[k]
            worst = max(worst, max(d, tiny))
    return worst
