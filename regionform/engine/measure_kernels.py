"""Compiled per-output-point work of the compiled paths: the region's frame at many times, the
exact region distance of measure(), and the metrics of several groups.

- :func:`stage_table`: x_o, x_o', x_o'' of closed-form planar paths (and a host's extrapolated
  reference) and the region's frame at every RK4 stage time of a communication step, in one call;
- :func:`frame_table`: the frame values (frame_kernels.FRAME_WIDTH: R, s, Omega, Omega', s'/s,
  (s'/s)') of a turning / scaling region at every stage time of a communication step in one
  call, from the closed-form laws of regionform.motion.region_motion (:data:`LAW_CODES` there), the same
  formulas in the same order (cos, sin and exp from libm, as Python's math module);
- :func:`max_violation`: Region.distance (regionform.geometry.region_geometry, regionform.geometry.regions3d) of
  the robots near the boundary, for discs, annuli, balls and shells (the radial gap) and
  ellipses (Newton on the nearest-point equation, every point iterated until all have
  converged, as the numpy code), in the region's frame when it turns and scales;
- :func:`largest_planar_move`: how far the robots moved since the pair list was built
  (control.neighbours.VerletPairs.update's check, the same floats for planar positions);
- :func:`close_pairs`: the pair list's search (control.neighbours.close_pairs: the same sweep
  along the same projection, the same squared distances, so the same pairs);
- :func:`groups_metrics`: V of eq. 22 with per-pair weights, the robots inside, the nearest
  pair and inter_group_rate of several groups (regionform.control.groups), every sum in numpy's
  order of additions (:func:`numpy_order_sum`), so the same floats as the numpy path.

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
def _frame_row(rotation_code, rotation, scale_code, scale, t, row):
    """row[:] = the FRAME_WIDTH values of regionform.engine.steppers.frame_rows at time t."""
    theta, omega, omega_dot = _law(rotation_code, rotation, t)
    if scale_code == 0:
        s, s_dot, s_ddot = 1.0, 0.0, 0.0
    else:
        s, s_dot, s_ddot = _law(scale_code, scale, t)
    c, sn = math.cos(theta), math.sin(theta)
    growth = s_dot / s
    row[0], row[1], row[2], row[3], row[4] = c, -sn, sn, c, s
    row[5], row[6], row[7], row[8] = omega * 0.0, omega * -1.0, omega * 1.0, omega * 0.0
    row[9], row[10], row[11], row[12] = omega_dot * 0.0, omega_dot * -1.0, omega_dot * 1.0, omega_dot * 0.0
    row[13], row[14] = growth, s_ddot / s - growth * growth


@_jit
def frame_table(times, rotation_code, rotation, scale_code, scale, out):
    """out[k] = the FRAME_WIDTH values of regionform.engine.steppers.frame_rows at times[k] (1-D),
    from the rotation's and the scale's law codes and coefficients (motion.RegionMotion.law_codes)."""
    for k in range(times.shape[0]):
        _frame_row(rotation_code, rotation, scale_code, scale, times[k], out[k])


# closed-form planar paths x_o(t) (regionform.motion.paths: Path.law_code, PATH_CODES there)
PATH_LINE, PATH_PAPER, PATH_CIRCLE, PATH_EXTRAPOLATED = 1, 2, 3, 4


@_jit
def _path_point(code, c, t):
    """(x, y, x', y', x'', y'') of a planar path at time t, its own formulas in its own order:
    line x0 + t v; the paper's start + (t/2, 2 sin(t/2)); circle center + R (cos, sin)(phase +
    rate t); a host's reference extrapolated from t_c, p + v dt + a dt^2 / 2 (motion.frames)."""
    if code == 1:
        return c[0] + t * c[2], c[1] + t * c[3], c[2], c[3], 0.0, 0.0
    if code == 2:
        half = 0.5 * t
        sin_half = math.sin(half)
        return c[0] + half, c[1] + 2.0 * sin_half, 0.5, math.cos(half), 0.0, -0.5 * sin_half
    if code == 3:
        angle = c[3] + c[4] * t
        rc = c[2] * math.cos(angle)
        rs = c[2] * math.sin(angle)
        w = c[4]
        return c[0] + rc, c[1] + rs, -w * rs, w * rc, -w * w * rc, -w * w * rs
    dt = t - c[0]
    return (c[1] + c[3] * dt + 0.5 * c[5] * dt * dt, c[2] + c[4] * dt + 0.5 * c[6] * dt * dt,
            c[3] + c[5] * dt, c[4] + c[6] * dt, c[5], c[6])


@_jit
def stage_table(t, h, path_codes, paths, rotation_code, rotation, scale_code, scale, xo, vo, ao, frames):
    """x_o, x_o', x_o'' (xo etc. (K, 3, G, 2)) of G planar paths and, when frames (K, 3, FRAME_WIDTH)
    has width, the region's frame, at the RK4 stage times of K steps from t: t_k, t_k + h/2,
    t_k + h with t_k = t + k h (regionform.engine.steppers.stage_times' floats). ``paths[g]``
    holds group g's coefficients (:func:`_path_point`); h = 0 and K = 1 give the instant t."""
    half = 0.5 * h
    moving = frames.shape[2] != 0
    for k in range(xo.shape[0]):
        tk = t + k * h
        for stage in range(3):
            ts = tk if stage == 0 else (tk + half if stage == 1 else tk + h)
            for g in range(path_codes.shape[0]):
                x, y, vx, vy, ax, ay = _path_point(path_codes[g], paths[g], ts)
                xo[k, stage, g, 0], xo[k, stage, g, 1] = x, y
                vo[k, stage, g, 0], vo[k, stage, g, 1] = vx, vy
                ao[k, stage, g, 0], ao[k, stage, g, 1] = ax, ay
            if moving:
                _frame_row(rotation_code, rotation, scale_code, scale, ts, frames[k, stage])


# exact region distance (regionform.geometry.region_geometry): 0 no compiled form, then these kinds
DISTANCE_NONE, DISTANCE_BALLS, DISTANCE_ELLIPSE, DISTANCE_CRESCENT = 0, 1, 2, 3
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
def _radial_point(p0, p1, c0, c1, radius):
    """c + radius (p - c) / |p - c| (region_geometry._unit: (1, 0) for p = c), in numpy's order."""
    u0, u1 = p0 - c0, p1 - c1
    length = math.sqrt(u0 * u0 + u1 * u1)
    if length > 0:
        u0, u1 = u0 / length, u1 / length
    else:
        u0, u1 = 1.0, 0.0
    return c0 + radius * u0, c1 + radius * u1


@_jit
def _crescent_distance(p0, p1, geometry):
    """region_geometry._Discs.distance of one point p (= x - x_o) for two circles that cross
    or nest off-centre (the crescent): the nearer of each arc's radial projection, where it lies
    on the arc, and the arcs' ends (the circles' crossings); numpy's operations in its order."""
    r1, r2, c10, c11, c20, c21 = geometry[0], geometry[1], geometry[2], geometry[3], geometry[4], geometry[5]
    best = math.inf
    o0, o1 = _radial_point(p0, p1, c10, c11, r1)
    if math.sqrt((o0 - c20) * (o0 - c20) + (o1 - c21) * (o1 - c21)) >= r2 * (1 - 1e-12):
        best = min(best, math.sqrt((p0 - o0) * (p0 - o0) + (p1 - o1) * (p1 - o1)))
    i0, i1 = _radial_point(p0, p1, c20, c21, r2)
    if math.sqrt((i0 - c10) * (i0 - c10) + (i1 - c11) * (i1 - c11)) <= r1 * (1 + 1e-12):
        best = min(best, math.sqrt((p0 - i0) * (p0 - i0) + (p1 - i1) * (p1 - i1)))
    for m in range(int(geometry[6])):
        x0, x1 = geometry[7 + 2 * m], geometry[8 + 2 * m]
        best = min(best, math.sqrt((p0 - x0) * (p0 - x0) + (p1 - x1) * (p1 - x1)))
    return best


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
    elif kind == DISTANCE_CRESCENT:  # geometry: r1, r2, c1, c2, number of crossings, the crossings
        for k in range(n):
            distance[k] = _crescent_distance(p[k, 0], p[k, 1], geometry)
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


# numpy's float64 add reduction (np.sum, ndarray.sum of a contiguous array): runs of at most
# _PAIRWISE_BLOCK terms summed in 8 interleaved partial sums, longer runs split in halves
_PAIRWISE_BLOCK = 128
_STACK = 192  # pending halves of numpy_order_sum: more than 2 per halving of any array length


@_jit
def largest_planar_move(positions, reference):
    """max over rows of |positions[n] - reference[n]| ((N, 2) each): sqrt of the largest
    d0 d0 + d1 d1, the floats of numpy's einsum("ij,ij->i") for two columns; NaN when a row is."""
    worst2 = 0.0
    for n in range(positions.shape[0]):
        d0, d1 = positions[n, 0] - reference[n, 0], positions[n, 1] - reference[n, 1]
        moved2 = d0 * d0 + d1 * d1
        if moved2 != moved2:
            return math.nan
        worst2 = max(worst2, moved2)
    return math.sqrt(worst2)


# control.neighbours' projection (x + 0.618 y + 0.414 z) and its window: the same pairs
_PROJECTION = (1.0, 0.6180339887498949, 0.41421356237309515)


@_jit
def close_pairs(points, limit, candidates_per_row):
    """(i, j, swept): i < j, every pair of rows of ``points`` (N, dim) at most ``limit`` apart, in
    no particular order - control.neighbours.close_pairs' sweep (rows sorted by the projection,
    each compared with those within 2.03 ``limit`` of it there), its squares added first to last -
    or swept False (and no pairs) once it would compare more than ``candidates_per_row`` pairs
    per row, its rule for asking a tree instead."""
    n, dim = points.shape
    key = np.zeros(n)
    weight_sum = 0.0
    for k in range(dim):
        weight_sum += _PROJECTION[k]
    for r in range(n):
        for k in range(dim):
            key[r] += points[r, k] * _PROJECTION[k]
    order = np.argsort(key, kind="mergesort")
    # the rows and keys in sorted order, side by side in memory: the sweep then reads ahead
    ordered = np.empty((n, dim))
    ordered_key = np.empty(n)
    largest = 0.0
    for a in range(n):
        ordered_key[a] = key[order[a]]
        largest = max(largest, abs(ordered_key[a]))
        for k in range(dim):
            ordered[a, k] = points[order[a], k]
    reach = limit * weight_sum + 1e-12 * max(1.0, largest)  # as the numpy sweep: its rounding covered
    ends = np.searchsorted(ordered_key, ordered_key + reach, side="right")  # each row's window
    room = 8 * n + 16
    if (ends - np.arange(n) - 1).sum() > candidates_per_row * n:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp), False
    while True:
        first = np.empty(room, dtype=np.intp)
        second = np.empty(room, dtype=np.intp)
        count = _sweep_pairs(ordered, ends, order, limit * limit, first, second)
        if count <= room:
            return first[:count], second[:count], True
        room = count  # every pair counted: room for all of them the second time


@_jit
def _sweep_pairs(ordered, ends, order, limit2, first, second):
    """close_pairs' sweep over the sorted rows, each compared with those before its window's end:
    stores the pairs while there is room in first and second, and returns how many there are
    (more than the room: call again with that much)."""
    n, dim = ordered.shape
    count = 0
    for a in range(n):
        for b in range(a + 1, ends[a]):
            d = ordered[a, 0] - ordered[b, 0]
            d2 = d * d
            for k in range(1, dim):
                d = ordered[a, k] - ordered[b, k]
                d2 += d * d
            if d2 <= limit2:
                if count < len(first):
                    ia, ib = order[a], order[b]
                    first[count], second[count] = min(ia, ib), max(ia, ib)
                count += 1
    return count


@_jit
def numpy_order_sum(terms, start, count):
    """terms[start:start + count].sum() with numpy's order of additions: 0.0 plus numpy's pairwise
    sum, whose halves are summed apart down to runs of at most _PAIRWISE_BLOCK terms (:func:`_run_sum`)
    and added back up the same tree. The same float as ndarray.sum on a contiguous array.

    The tree is walked with explicit stacks, not recursion (numba's on-disk cache cannot hold a
    function that calls itself)."""
    todo_start, todo_count = np.empty(_STACK, dtype=np.intp), np.empty(_STACK, dtype=np.intp)
    todo_join = np.empty(_STACK, dtype=np.bool_)  # True: both halves are summed, add them
    partial = np.empty(_STACK)
    top, n_partial = 1, 0
    todo_start[0], todo_count[0], todo_join[0] = start, count, False
    while top:
        top -= 1
        at, n = todo_start[top], todo_count[top]
        if todo_join[top]:
            n_partial -= 1
            partial[n_partial - 1] = partial[n_partial - 1] + partial[n_partial]
        elif n <= _PAIRWISE_BLOCK:
            partial[n_partial] = _run_sum(terms, at, n)
            n_partial += 1
        else:
            half = n // 2
            half -= half % 8
            # popped in the reverse order: the first half, the second half, then their sum
            todo_start[top], todo_count[top], todo_join[top] = at, n, True
            todo_start[top + 1], todo_count[top + 1], todo_join[top + 1] = at + half, n - half, False
            todo_start[top + 2], todo_count[top + 2], todo_join[top + 2] = at, half, False
            top += 3
    return 0.0 + partial[0]


@_jit
def _run_sum(terms, start, count):
    """numpy's pairwise sum of at most _PAIRWISE_BLOCK terms: in order below 8, else 8 interleaved
    partial sums added as a tree, then the last count % 8 terms in order."""
    if count < 8:
        total = -0.0
        for k in range(start, start + count):
            total += terms[k]
        return total
    r0, r1, r2, r3 = terms[start], terms[start + 1], terms[start + 2], terms[start + 3]
    r4, r5, r6, r7 = terms[start + 4], terms[start + 5], terms[start + 6], terms[start + 7]
    k = 8
    while k < count - count % 8:
        at = start + k
        r0 += terms[at]
        r1 += terms[at + 1]
        r2 += terms[at + 2]
        r3 += terms[at + 3]
        r4 += terms[at + 4]
        r5 += terms[at + 5]
        r6 += terms[at + 6]
        r7 += terms[at + 7]
        k += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while k < count:
        total += terms[start + k]
        k += 1
    return total


@_jit
def groups_metrics(s, theta, theta_hat, f, q, group_of, region_weight, pair_scale, inverse_gain, pair_i, pair_j,
                   r_pair, k_pair, vo):
    """(V, robots inside, nearest pair distance^2 or inf, E) of several groups at one instant,
    each sum term by term and in the order of regionform.control.controller.lyapunov and
    regionform.control.groups._GroupsView.inter_group_rate, so the same floats as numpy's:

    V = sum_i 1/2 m_i |s_i|^2 + 1/2 sum_i dtheta_i^T L_i^-1 dtheta_i
      + 1/2 sum_i alpha_i k_p,i sum_l k_l max(0, f_l)^2 + 1/2 sum_pairs gamma k_p k_ij max(0, g_ij)^2 (eq. 22),
    E = -2 sum_{pairs of different groups, g_ij > 0} gamma k_p k_ij g_ij (x_i - x_j).(x_o,a' - x_o,b').

    Per robot: ``region_weight`` (N, M) alpha k_p k_l, ``pair_scale`` (N,) gamma k_p,
    ``inverse_gain`` (N, 2) L^-1 (ones without adaptation); per pair r_ij, k_ij; x_o' (G, dim).
    """
    n_robots, dim = s.shape
    n_pairs = pair_i.shape[0]
    kinetic = np.empty(n_robots)
    for n in range(n_robots):
        s2 = 0.0
        for c in range(dim):
            s2 += s[n, c] * s[n, c]
        kinetic[n] = 0.5 * theta[n, 0] * s2
    width = theta.shape[1]
    estimate = np.empty(n_robots * width)
    for n in range(n_robots):
        for c in range(width):
            dtheta = theta[n, c] - theta_hat[n, c]
            estimate[n * width + c] = dtheta * dtheta * inverse_gain[n, c]
    n_objectives = f.shape[1]
    region = np.empty(n_robots * n_objectives)
    n_inside = 0
    for n in range(n_robots):
        inside = True
        for m in range(n_objectives):
            value = f[n, m]
            inside = inside and value <= 0.0
            active = value if (value >= 0.0 or math.isnan(value)) else 0.0  # np.maximum(f, 0)
            region[n * n_objectives + m] = region_weight[n, m] * (active * active)
        n_inside += inside
    spacing = np.empty(n_pairs)
    across = np.empty(n_pairs)
    n_across = 0
    nearest2 = np.inf
    for p in range(n_pairs):
        i, j = pair_i[p], pair_j[p]
        d2 = 0.0
        for c in range(dim):
            d2 += (q[i, c] - q[j, c]) * (q[i, c] - q[j, c])
        nearest2 = min(nearest2, d2)
        g = r_pair[p] * r_pair[p] - d2
        weight = pair_scale[i] * k_pair[p]
        active = g if (g >= 0.0 or math.isnan(g)) else 0.0
        spacing[p] = weight * (active * active)
        a, b = group_of[i], group_of[j]
        if a != b and g > 0.0:
            dot = 0.0
            for c in range(dim):
                dot += (q[i, c] - q[j, c]) * (vo[a, c] - vo[b, c])
            across[n_across] = weight * g * dot
            n_across += 1
    value = (numpy_order_sum(kinetic, 0, n_robots) + 0.5 * numpy_order_sum(estimate, 0, estimate.shape[0])
             + 0.5 * numpy_order_sum(region, 0, region.shape[0]) + 0.5 * numpy_order_sum(spacing, 0, n_pairs))
    return value, n_inside, nearest2, -2.0 * numpy_order_sum(across, 0, n_across)
