"""Steppers: what advances a swarm over a communication step and measures it.

A stepper implements

``unsupported_reason(engine)`` (static)
    None when it can run this engine's swarm, else why not (one sentence);
``runs_now(swarm)``
    whether it can run the swarm as it is now (a host may start turning the region);
``start(engine)``
    called once when the engine is built;
``advance(engine, t, h, n)``
    n RK4 steps of length h from t, through the engine's public state access
    (``active_state``, ``store_active``, ``check_state``, ``pairs``), leaving the last good
    step stored when the divergence guard raises;
``measure(engine, q, v, theta_hat, theta)``
    the metrics (metrics.METRIC_NAMES) of the active robots, the pair list up to date.

Here: :class:`RK4Stepper` (numpy, every swarm) and :class:`CompiledStepper` (the numba
point-mass kernel of regionform.engine.kernels, a standalone file the FMU loads by path), the
loop every compiled stepper drives its kernel with, and :class:`StageTable`, which gives the
compiled steppers x_o and the region's frame at every stage time of a step in one call
(the region frames of :func:`frame_rows` sampled by the motion otherwise). The compiled path of moving regions,
3-D point masses and groups is regionform.engine.frame_stepper, the unicycle's are regionform.control.unicycle_control
and regionform.engine.unicycle_stepper, the vessel's regionform.engine.vessel_stepper; regionform.engine.stepper_registry chooses.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from ..control.neighbours import nearest_pair_distance
from ..control.swarm import VIOLATION_SCREEN, swarm_metrics
from ..errors import DivergenceError


def speed_bound(v, dim: int) -> float:
    """1.5 max |x_i'|: how far a robot may move per unit time over a coming step (pair-list margin)."""
    speed2 = np.einsum("ij,ij->i", v[:, :dim], v[:, :dim])
    return 1.5 * math.sqrt(float(speed2.max())) if len(speed2) else 0.0


def stage_times(t: float, h: float, n: int) -> np.ndarray:
    """(n, 3): t_k, t_k + h/2, t_k + h with t_k = t + k h, the numpy loop's stage times (filled
    column by column: np.stack's call costs more than the arithmetic at a few steps)."""
    tk = t + np.arange(n) * h
    times = np.empty((n, 3))
    times[:, 0] = tk
    times[:, 1] = tk + 0.5 * h
    times[:, 2] = tk + h
    return times


_CODED_LAWS = [(None, None)]  # (the motion coded_laws saw last, its laws as measure_kernels takes them)


def coded_laws(motion):
    """(rotation code, its coefficients, scale code, its coefficients) of ``motion``'s closed-form
    laws (motion.RegionMotion.law_codes) as measure_kernels' frame functions take them, or None
    (a waypoint spline); kept for the last motion asked about (motions are immutable, and a
    host's ExtrapolatedMotion is a new object at every change)."""
    seen, laws = _CODED_LAWS[0]  # one read: another thread may replace the pair
    if seen is not motion:
        codes = motion.law_codes
        laws = None if codes is None else tuple(
            part for code, coefficients in codes for part in (code, np.array(coefficients, dtype=float)))
        _CODED_LAWS[0] = (motion, laws)
    return laws


def frame_rows(motion, times) -> np.ndarray:
    """The kernel's frame values (frame_kernels.FRAME_WIDTH) at each time, shape times.shape + (width,).

    The same floats as motion.RegionMotion.frame: R(theta) from math.cos / math.sin,
    Omega = omega J, Omega' = omega' J, s'/s and (s'/s)' = s''/s - (s'/s)^2. Closed-form laws
    (motion.RegionMotion.law_codes) are evaluated in one compiled call, the same formulas in
    the same order (libm's cos, sin and exp as Python's math); a waypoint spline law row by row.
    """
    coded = coded_laws(motion)
    if coded is not None:
        from . import measure_kernels  # numba, when installed

        flat = np.ascontiguousarray(times, dtype=float).reshape(-1)
        out = np.empty((flat.shape[0], 15))
        measure_kernels.frame_table(flat, *coded, out)
        return out.reshape(np.shape(times) + (15,))
    rows = []
    for t in np.asarray(times, dtype=float).ravel().tolist():
        theta, omega, omega_dot = motion.angle(t)
        s, s_dot, s_ddot = motion.scale(t)
        c, sn = math.cos(theta), math.sin(theta)
        growth = s_dot / s
        rows.append((c, -sn, sn, c, s, omega * 0.0, omega * -1.0, omega * 1.0, omega * 0.0,
                     omega_dot * 0.0, omega_dot * -1.0, omega_dot * 1.0, omega_dot * 0.0,
                     growth, s_ddot / s - growth * growth))
    return np.array(rows, dtype=float).reshape(np.shape(times) + (15,))


def sampled_stage_inputs(frames, times) -> tuple:
    """x_o, x_o', x_o'' (times.shape + (dim,)) and the frame rows (or times.shape + (0,) for a
    translating region) at ``times``, by the path's and the motion's own sampling."""
    xo, vo, ao = frames.reference_samples(times)
    motion = frames.motion
    rows = frame_rows(motion, times) if motion is not None else np.empty(np.shape(times) + (0,))
    return xo, vo, ao, rows


class StageTable:
    """x_o, x_o', x_o'' of G planar paths (and the region's frame) at the stage times of a
    communication step in one compiled call (measure_kernels.stage_table), into buffers kept
    between steps: the floats of stage_times, RegionFrames.reference_samples and
    frame_rows, without their dozen numpy calls per step.

    ``references``: one (PATH_CODES kind, coefficients) per group (RegionFrames.reference_code);
    ``laws``: the rotation's and scale's (code, coefficients, code, coefficients) of a turning or
    scaling region (frame_stepper's coded laws), or None for a translating one (frames (K, 3, 0)).
    The arrays returned are the table's buffers, overwritten by its next call.
    """

    _STILL = (0, np.zeros(0), 0, np.zeros(0))

    def __init__(self):
        from . import measure_kernels  # numba

        self._fill = measure_kernels.stage_table
        self._frame_width = measure_kernels.FRAME_WIDTH
        self._references = None  # the references the code arrays below were made of
        self._codes = np.zeros(0, dtype=np.intp)
        self._paths = np.zeros((0, 0))
        self._layouts = {}  # (K, G, moving) -> (buffers, what the caller gets)
        self._sources_of = (None, None, None, None)  # (path, host reference, motion, their sources)

    def sources(self, frames):
        """([reference code], coded laws or None) of one group's RegionFrames as they are now, or
        None when the path or a law has no closed form here (a spline, 3-D); kept while the path,
        the host's reference and the motion are the same objects (all three are immutable)."""
        path, external, motion = frames.path, frames.external, frames.motion
        seen = self._sources_of
        if seen[0] is path and seen[1] is external and seen[2] is motion:
            return seen[3]
        reference = frames.reference_code()
        laws = None if motion is None else coded_laws(motion)
        found = None if reference is None or (motion is not None and laws is None) else ([reference], laws)
        self._sources_of = (path, external, motion, found)
        return found

    def of_step(self, frames, t: float, h: float, n: int, rows: bool = False) -> tuple:
        """(xo, vo, ao, frames) of one group's RegionFrames at stage_times(t, h, n): :meth:`stages`
        when the path and the motion have closed forms, else :func:`sampled_stage_inputs`."""
        sources = self.sources(frames)
        if sources is None:
            return sampled_stage_inputs(frames, stage_times(t, h, n))
        return self.stages(*sources, t, h, n, rows=rows)

    def instant_of(self, frames, t: float) -> tuple:
        """(xo, vo, ao, the frame row or (0,)) of one group's RegionFrames at time t: :meth:`instant`
        when the path and the motion have closed forms, else their own scalar calls."""
        sources = self.sources(frames)
        if sources is not None:
            return self.instant(*sources, t)
        xo, vo, ao = frames.reference(t)
        return xo, vo, ao, np.empty(0) if frames.motion is None else frame_rows(frames.motion, t)

    def _use(self, references) -> None:
        if references != self._references:
            width = max(len(coefficients) for _, coefficients in references)
            self._codes = np.array([code for code, _ in references], dtype=np.intp)
            self._paths = np.zeros((len(references), width))
            for g, (_, coefficients) in enumerate(references):
                self._paths[g, : len(coefficients)] = coefficients
            self._references = references

    def _layout(self, n: int, groups: int, moving: bool, instant: bool, rows: bool = False) -> tuple:
        key = (n, groups, moving, instant, rows)
        if key not in self._layouts:
            if len(self._layouts) > 8:  # a host varying its communication step: keep the latest few
                self._layouts.clear()
            buffers = (*(np.empty((n, 3, groups, 2)) for _ in range(3)),
                       np.empty((n, 3, self._frame_width if moving else 0)))
            if instant:  # the first stage of the one step: (G, 2) and (width,)
                given = (*(b[0, 0] for b in buffers[:3]), buffers[3][0, 0])
            elif rows:  # (K, 3, 2) for the point-mass kernel of kernels.py
                given = (*(b[:, :, 0] for b in buffers[:3]), buffers[3])
            else:
                given = buffers
            self._layouts[key] = (buffers, given)
        return self._layouts[key]

    def stages(self, references, laws, t: float, h: float, n: int, rows: bool = False) -> tuple:
        """(xo, vo, ao, frames) at t_k, t_k + h/2, t_k + h, k < n: (n, 3, G, 2) each, or (n, 3, 2)
        with ``rows`` (one group); frames (n, 3, FRAME_WIDTH), or (n, 3, 0) when ``laws`` is None."""
        self._use(references)
        buffers, given = self._layout(n, len(references), laws is not None, False, rows)
        self._fill(t, h, self._codes, self._paths, *(laws or self._STILL), *buffers)
        return given

    def instant(self, references, laws, t: float) -> tuple:
        """(xo, vo, ao (G, 2), frame (FRAME_WIDTH,) or (0,)) at time t."""
        self._use(references)
        buffers, given = self._layout(1, len(references), laws is not None, True)
        self._fill(t, 0.0, self._codes, self._paths, *(laws or self._STILL), *buffers)
        return given


def rk4_step(rhs, t, h, q, v, th, theta):
    """One classical RK4 step of (q, v, theta_hat) under ``rhs(t, q, v, th, theta)``."""
    k1 = rhs(t, q, v, th, theta)
    half = 0.5 * h
    k2 = rhs(t + half, q + half * k1[0], v + half * k1[1], th + half * k1[2], theta)
    k3 = rhs(t + half, q + half * k2[0], v + half * k2[1], th + half * k2[2], theta)
    k4 = rhs(t + h, q + h * k3[0], v + h * k3[1], th + h * k3[2], theta)
    sixth = h / 6.0
    q = q + sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
    v = v + sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
    th = th + sixth * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
    return q, v, th


def compiled_distance(region, dim: int):
    """(measure_kernels' distance kind, its coefficients) of ``region``'s exact distance, or None
    when it has no compiled form (polygons, primitives, boxes, ...)."""
    from . import measure_kernels

    form = region.distance_form() if hasattr(region, "distance_form") else None
    if form is None or (form[0] in ("ellipse", "crescent") and dim != 2):
        return None
    kind = {"balls": measure_kernels.DISTANCE_BALLS, "ellipse": measure_kernels.DISTANCE_ELLIPSE,
            "crescent": measure_kernels.DISTANCE_CRESCENT}[form[0]]
    return kind, np.array(form[1], dtype=float)


def compiled_distances(regions, dim: int):
    """(kinds (G,), coefficients (G, width), zero-padded) of one region per group, what
    measure_kernels.max_violation takes; None when some region has no compiled form."""
    forms = [compiled_distance(region, dim) for region in regions]
    if None in forms:
        return None
    width = max(len(coefficients) for _, coefficients in forms)
    geometries = np.zeros((len(forms), width))
    for g, (_, coefficients) in enumerate(forms):
        geometries[g, : len(coefficients)] = coefficients
    return np.array([kind for kind, _ in forms], dtype=np.intp), geometries


def exact_compiled_distance(region, dim: int):
    """:func:`compiled_distances` of ``region`` alone when, in a translating frame, it gives
    Region.distance's numbers to the last bit - the radial gap of discs and annuli, a crescent's
    arcs and crossings: Region.distance's operations in its order - else None. The ellipse's
    Newton iteration starts from numpy's matrix product (~1e-12 apart), so a static ellipse
    keeps Region.distance in the steppers whose measure() must be the numpy path's."""
    from . import measure_kernels

    distance = compiled_distances([region], dim)
    exact = (measure_kernels.DISTANCE_BALLS, measure_kernels.DISTANCE_CRESCENT)
    return distance if distance is not None and distance[0][0] in exact else None


_STATUS_CODES = []  # kernels' STATUS_NOT_FINITE, STATUS_REBUILD, STATUS_TOO_FAST


def run_compiled_steps(engine, q, t: float, h: float, n: int, margin, call) -> None:
    """Drive a compiled kernel over n RK4 steps from t: ``call(done, check)`` advances the
    state in place from step ``done`` and returns (status, steps, local robot, speed) with
    regionform.engine.kernels' status codes.

    The kernel applies VerletPairs.update's rule itself (before its first step only when
    ``check``); when it finds the list stale (or there is none) update() rebuilds it with
    ``margin()``, and the kernel resumes on the fresh list. A failed guard raises the numpy
    path's DivergenceError (time and robot).
    """
    if not _STATUS_CODES:  # kernels.py imports numba: taken from it once, at the first compiled step
        from .kernels import STATUS_NOT_FINITE, STATUS_REBUILD, STATUS_TOO_FAST

        _STATUS_CODES.extend((STATUS_NOT_FINITE, STATUS_REBUILD, STATUS_TOO_FAST))
    STATUS_NOT_FINITE, STATUS_REBUILD, STATUS_TOO_FAST = _STATUS_CODES
    pairs, dim = engine.pairs, engine.dim
    done = 0
    check = pairs.reference_positions is not None
    while done < n:
        if not check:
            pairs.update(q[:, :dim], margin=margin())
        status, steps, robot, speed = call(done, check)
        done += steps
        check = status != STATUS_REBUILD
        if status == STATUS_NOT_FINITE:
            raise DivergenceError(t + (done + 1) * h, engine.global_robot(robot) + 1, "state is not finite")
        if status == STATUS_TOO_FAST:
            raise DivergenceError(t + (done + 1) * h, engine.global_robot(robot) + 1,
                                  f"speed {speed:.3g} m/s exceeds max_speed {engine.max_speed:g} m/s")


class RK4Stepper:
    """Fixed-step RK4 in numpy: runs every swarm of eq. 1 robots."""

    name = "numpy"

    @staticmethod
    def unsupported_reason(engine) -> str | None:
        return None

    def runs_now(self, swarm) -> bool:
        return True

    def start(self, engine) -> None:
        pass

    def advance(self, engine, t: float, h: float, n: int) -> None:
        q, v, th, theta = engine.active_state()
        dim = engine.dim
        for k in range(n):
            tk = t + k * h
            if len(q):
                engine.pairs.update(q[:, :dim], margin=speed_bound(v, dim) * h)
                q_new, v_new, th_new = rk4_step(engine.rhs, tk, h, q, v, th, theta)
                engine.check_state(t + (k + 1) * h, q_new, v_new, th_new)
                q, v, th = q_new, v_new, th_new
                engine.store_active(q, v, th)

    def measure(self, engine, q, v, th, theta) -> dict:
        details = engine.details(engine.time, q, v, th, theta)
        return swarm_metrics(engine.model, engine.swarm_view(), engine.pairs, q, theta, th, details)


def compile_pair_list(pairs, dim: int) -> None:
    """The pair list's search for a rebuild, and in the plane its check of how far the robots
    moved, in compiled code (measure_kernels.close_pairs, largest_planar_move): the same pairs
    and the same floats as the numpy code, without its per-call overhead or scipy's import."""
    from . import measure_kernels  # numba; in an FMU, the stable copy

    pairs.compiled_sweep = measure_kernels.close_pairs
    if dim == 2:
        pairs.largest_move = measure_kernels.largest_planar_move


class CompiledStepper(RK4Stepper):
    """Whole RK4 steps of the point-mass swarm in one numba call (regionform.engine.kernels), the
    same formulas in the same order as :class:`RK4Stepper`: the same numbers."""

    name = "numba"

    @staticmethod
    def unsupported_reason(engine) -> str | None:
        from . import kernels  # imports numba when installed

        reason = kernels.unsupported_reason(engine.model, engine.region)
        if reason is None and engine.swarm.moving:
            reason = "the compiled path has no rotating or scaling regions (region.rotation / region.scale)"
        if reason is None and engine.dim != 2:
            reason = "the compiled path is planar; 3-D swarms (docs/three_d.md) run on numpy"
        if reason is None and not engine.swarm.uniform:
            reason = "the compiled path has one region and one r for all robots, not [[groups]]"
        return reason

    def __init__(self, engine):
        from . import frame_kernels, kernels, measure_kernels

        self._kernel = kernels.PointMassKernel(engine.region, engine.gains, engine.max_speed)
        self._distance = exact_compiled_distance(engine.region, engine.dim)
        self._max_violation = measure_kernels.max_violation
        compile_pair_list(engine.pairs, engine.dim)
        self._still_frame = frame_kernels.IDENTITY_FRAME  # unread: the region translates
        self._one_group = np.zeros(0, dtype=np.intp)
        self._table = StageTable()

    def runs_now(self, swarm) -> bool:
        return not swarm.moving  # the kernel knows no rotating or scaling region

    def advance(self, engine, t: float, h: float, n: int) -> None:
        """The same n RK4 steps as RK4Stepper.advance, in kernel calls between list rebuilds."""
        q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in engine.active_state())
        if not len(q):
            return
        pairs, dim = engine.pairs, engine.dim
        stages = self._stages_of_step(engine, t, h, n)

        def call(done, check):
            steps = stages if not done else tuple(stage[done:] for stage in stages)  # done > 0 after a rebuild
            return self._kernel.advance(q, v, th, theta, *steps, pairs.i, pairs.j, pairs.reference_positions,
                                        0.5 * pairs.skin, h, check)

        try:
            run_compiled_steps(engine, q, t, h, n, lambda: speed_bound(v, dim) * h, call)
        finally:
            engine.store_active(q, v, th)  # the last good step (the kernel never writes a failed one)

    def _stage_inputs(self, engine, times) -> tuple:
        """What the kernel takes per stage time (``times`` (n, 3)): x_o, x_o', x_o''."""
        return engine.swarm.frames.reference_samples(times)

    def _stages_of_step(self, engine, t: float, h: float, n: int) -> tuple:
        """:meth:`_stage_inputs` at stage_times(t, h, n): one StageTable call when the path has a
        closed form (RegionFrames.reference_code), else the path's own sampling."""
        return self._table.of_step(engine.swarm.frames, t, h, n, rows=True)[:3]  # translating (runs_now)

    def _instant_inputs(self, engine) -> tuple:
        """(the kernel's inputs at the engine's time, the frame Region.distance takes)."""
        return engine.swarm.reference(engine.time), ()

    def measure(self, engine, q, v, th, theta) -> dict:
        """V, counts and the violation screen in one kernel call, then the exact distance of the
        robots near the boundary in another (regions with a compiled distance form; the others
        through Region.distance): the numpy path's numbers."""
        inputs, placement = self._instant_inputs(engine)
        q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in (q, v, th, theta))
        pairs = engine.pairs
        value, n_inside, nearest2, near = self._kernel.metrics(
            q, v, th, theta, *inputs, pairs.i, pairs.j, VIOLATION_SCREEN)
        pos = q[:, : engine.dim]
        nearest = math.sqrt(nearest2)
        xo = inputs[0]
        if self._distance is not None:
            violation = self._compiled_violation(pos, xo, near)
        else:
            violation = float(engine.region.distance(pos[near], xo, *placement).max()) if near.any() else 0.0
        return {
            "V": value,
            "max_violation": violation,
            "min_spacing": nearest if nearest < pairs.cutoff else nearest_pair_distance(pos, pairs.cutoff),
            "n_inside": n_inside,
            "n_active": len(q),
        }

    def _compiled_violation(self, pos, xo, near) -> float:
        """Region.distance's largest value over the robots ``near`` the boundary of the one
        translating region (0 for none), from the f of the last metrics call."""
        if len(self._one_group) != len(pos):
            self._one_group = np.zeros(len(pos), dtype=np.intp)  # every robot follows the one region
        kinds, geometries = self._distance
        return float(self._max_violation(
            np.ascontiguousarray(pos), np.ascontiguousarray(xo, dtype=float).reshape(1, -1), self._one_group,
            self._still_frame, False, self._kernel._f, near, kinds, geometries))  # f of that metrics call


def compiles_first(stepper, *, stable_copy: bool) -> bool:
    """True when ``stepper`` is a compiled one whose kernels numba has not yet compiled (and
    cached): its first step then waits for the compiler. A compiled stepper holds its kernel:
    an object of the module with the numba functions (kernels.py, unicycle_kernels.py,
    vessel_kernels.py), or one that names that module as ``kernel_module`` (frame_kernels.py's)."""
    kernel = getattr(stepper, "_kernel", None)
    if kernel is None:
        return False
    from . import kernels

    module = getattr(kernel, "kernel_module", None) or sys.modules[type(kernel).__module__]
    return kernels.compile_pending(stable_copy=stable_copy, module=module)
