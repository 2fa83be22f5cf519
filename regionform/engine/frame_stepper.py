"""The compiled stepper of point masses in a turning or scaling region, and in space.

It plugs regionform.engine.frame_kernels into the engine's stepper interface (regionform.engine.steppers):
the same pair-list schedule, divergence guard and metrics as
:class:`~regionform.engine.steppers.CompiledStepper`, with the region's frame (rotation R(theta),
scale s and their rates, docs/dynamic_regions.md) handed to the kernel at every RK4 stage.
It also runs while a host turns or scales the region (the FMU's reference.angle ... inputs).
"""

from __future__ import annotations

import math

import numpy as np

from ..control.neighbours import nearest_pair_distance
from ..control.swarm import VIOLATION_SCREEN
from .steppers import (CompiledStepper, StageTable, compile_pair_list, compiled_distances, frame_rows,
                       sampled_stage_inputs, stage_times)

# the compiled path's point-mass models: M = m I, C = 0, D = d I, theta = (m, d) (eq. 1)
POINT_MASS_MODELS = {"point_mass": 2, "point_mass_3d": 3}


def kept_views(kept: list, arrays: tuple, make) -> tuple:
    """make(*arrays), remembered in ``kept`` while ``arrays`` are the same objects, when all are
    contiguous float arrays: then make's reshapes are views that follow what is written into them
    (the stage table's buffers, the same at every output point), so they are made once."""
    if len(kept) == len(arrays) + 1 and all(a is b for a, b in zip(kept, arrays)):
        return kept[-1]
    made = make(*arrays)
    if all(type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous for a in arrays):
        kept[:] = (*arrays, made)
    return made


def _point_mass_reason(model) -> str | None:
    from . import kernels  # its AVAILABLE is the one switch of the compiled paths

    if not kernels.AVAILABLE:
        return "numba is not installed (pip install 'regionform[fast]')"
    if POINT_MASS_MODELS.get(getattr(model, "name", None)) != model.dim or model.dof != model.dim:
        return f"the compiled path covers the point-mass models only, not {getattr(model, 'name', model)!r}"
    return None


class FrameCompiledStepper(CompiledStepper):
    """Whole RK4 steps of point masses (2-D with any region motion, or 3-D) in one numba call."""

    name = "numba"
    _table_rows = False  # the kernel takes x_o etc. as (K, 3, G, dim)

    @staticmethod
    def unsupported_reason(engine) -> str | None:
        from . import kernels

        reason = _point_mass_reason(engine.model)
        if reason is not None:
            return reason
        if not engine.swarm.uniform:
            return "the compiled path has one region and one r for all robots, not [[groups]]"
        if kernels.quadratic_forms(engine.region, engine.dim) is None:
            return "the region does not expose quadratic objectives"
        return None

    def __init__(self, engine):
        from . import kernels

        self._kernel = FramePointMassKernel(
            [kernels.quadratic_forms(engine.region, engine.dim)], [engine.gains], engine.max_speed, engine.dim)
        self._distance = compiled_distances([engine.region], engine.dim)
        self._start_table(engine)

    def _start_table(self, engine) -> None:
        from . import frame_kernels, measure_kernels  # numba; in an FMU, the stable copies

        self._measure_kernels = measure_kernels  # measure() uses them at every output point
        self._still_frame = frame_kernels.IDENTITY_FRAME
        self._one_group = np.zeros(0, dtype=np.intp)
        self._violation_inputs = []  # kept_views of measure()
        self._table = StageTable()
        compile_pair_list(engine.pairs, engine.dim)

    def measure(self, engine, q, v, th, theta) -> dict:
        """V, counts, the violation screen and the exact distance of the robots near the boundary
        in two kernel calls (regions with a compiled distance form; the others as CompiledStepper)."""
        if self._distance is None:
            return super().measure(engine, q, v, th, theta)
        xo, vo, ao, frame = self._instant_kernel_inputs(engine)
        contiguous = np.ascontiguousarray
        q, v, th, theta = contiguous(q, dtype=float), contiguous(v, dtype=float), contiguous(th, dtype=float), \
            contiguous(theta, dtype=float)
        pairs = engine.pairs
        value, n_inside, nearest2, near = self._kernel.metrics(q, v, th, theta, xo, vo, ao, frame, pairs.i, pairs.j,
                                                               VIOLATION_SCREEN)
        nearest = math.sqrt(nearest2)
        moving = len(frame) != 0
        positions = contiguous(q[:, : engine.dim])  # q itself for point masses; a vessel's heading dropped
        if len(self._one_group) != len(q):
            self._one_group = np.zeros(len(q), dtype=np.intp)  # every robot follows the one region
        kinds, geometries = self._distance
        xo_row, frame = kept_views(self._violation_inputs, (xo, frame), self._violation_views)
        violation = self._measure_kernels.max_violation(positions, xo_row, self._one_group, frame, moving,
                                                        self._kernel.objectives, near, kinds, geometries)
        return {
            "V": value,
            "max_violation": float(violation),
            "min_spacing": nearest if nearest < pairs.cutoff else nearest_pair_distance(q[:, : engine.dim], pairs.cutoff),
            "n_inside": n_inside,
            "n_active": len(q),
        }

    def _violation_views(self, xo, frame) -> tuple:
        """x_o (1, dim) and the frame row (the identity for a translating region) as max_violation takes them."""
        return np.ascontiguousarray(xo, dtype=float).reshape(1, -1), frame if len(frame) else self._still_frame

    def runs_now(self, swarm) -> bool:
        return True  # built-in and host-driven frames alike

    def _stage_inputs(self, engine, times) -> tuple:
        return sampled_stage_inputs(engine.swarm.frames, times)

    def _stages_of_step(self, engine, t: float, h: float, n: int) -> tuple:
        return self._table.of_step(engine.swarm.frames, t, h, n, rows=self._table_rows)

    def _instant_kernel_inputs(self, engine) -> tuple:
        """(x_o, x_o', x_o'' (1, dim) or (dim,), the frame row or (0,)) at the engine's time."""
        return self._table.instant_of(engine.swarm.frames, engine.time)

    def _instant_inputs(self, engine, placement: bool = True) -> tuple:
        xo, vo, ao = engine.swarm.reference(engine.time)
        motion = engine.swarm.motion
        if motion is None:
            return (xo, vo, ao, np.empty(0)), ()
        row = frame_rows(motion, engine.time)
        if not placement:
            return (xo, vo, ao, row), ()
        frame = motion.frame(engine.time)
        return (xo, vo, ao, row), (frame.rotation, frame.scale)


class GroupsCompiledStepper(FrameCompiledStepper):
    """Several groups (regionform.control.groups) in the same kernel: each robot follows its group's
    x_o, region and gains, pairs use r_ij, k_ij of their group or the inter-group ones. Measuring
    reads f and s from the kernel and sums V (eq. 22) and inter_group_rate in compiled code, in
    numpy's order of additions (measure_kernels.groups_metrics): swarm.swarm_metrics' floats."""

    @staticmethod
    def unsupported_reason(engine) -> str | None:
        from . import kernels

        reason = _point_mass_reason(engine.model)
        if reason is not None:
            return reason
        groups = getattr(engine.swarm, "groups", None)
        if engine.swarm.uniform or groups is None or engine.swarm.moving:
            return "the compiled groups path runs [[groups]] only"
        if any(kernels.quadratic_forms(region, engine.dim) is None for region in groups.regions):
            return "some group's region does not expose quadratic objectives"
        return None

    def __init__(self, engine):
        from . import kernels

        swarm = engine.swarm
        self._distances = compiled_distances([group.region for group in swarm.members], engine.dim)
        self._everyone = np.ones(0, dtype=np.bool_)  # the near mask of the groups' distance: every robot
        self._kernel = FramePointMassKernel(
            [kernels.quadratic_forms(group.region, engine.dim) for group in swarm.members],
            [group.gains for group in swarm.members], engine.max_speed, engine.dim,
            inter=(swarm.groups.inter_r, swarm.groups.inter_kij))
        self._members_of = None  # the engine's members array group_of was taken for
        self._weights_of = (None, ())  # (view, its per-robot weights of V)
        self._start_table(engine)
        # no host steers [[groups]] (GroupsSwarm refuses), so each group's path is for good
        self._references = [group.frames.reference_code() for group in swarm.members]

    def _stages_of_step(self, engine, t: float, h: float, n: int) -> tuple:
        if None in self._references:
            return self._stage_inputs(engine, stage_times(t, h, n))
        self._use_members(engine)
        return self._table.stages(self._references, None, t, h, n)

    def _stage_inputs(self, engine, times) -> tuple:
        self._use_members(engine)
        xo, vo, ao = engine.swarm.reference_samples(times)  # (K, 3, G, dim)
        return xo, vo, ao, np.empty(np.shape(times) + (0,))

    def _use_members(self, engine) -> None:
        members = engine.members
        if members is not self._members_of or len(self._kernel.group_of) != len(members):
            self._members_of = members
            self._kernel.group_of = np.ascontiguousarray(engine.swarm.groups.group_of[members], dtype=np.intp)

    def _robot_weights(self, view) -> tuple:
        """(alpha k_p k_l (N, M), gamma k_p (N,), L^-1 (N, p)) of the view's robots, as
        controller.lyapunov and _GroupsView.pair_weight form them; kept while the view is the same."""
        if view is not self._weights_of[0]:
            gains = view.gains
            inverse = 1.0 / gains.adaptation_gain if gains.adapt else np.ones_like(gains.adaptation_gain)
            weights = (gains.alpha * gains.kp * gains.kl, (gains.gamma * gains.kp)[:, 0], inverse)
            self._weights_of = (view, tuple(np.ascontiguousarray(w, dtype=float) for w in weights))
        return self._weights_of[1]

    def measure(self, engine, q, v, th, theta) -> dict:
        """The metrics of swarm.swarm_metrics (V with per-pair weights, inter_group_rate), the same
        floats, in two kernel calls on f and s from the stepping kernel (three with the distance)."""
        measure_kernels = self._measure_kernels
        self._use_members(engine)
        q, v, th, theta = (np.ascontiguousarray(a, dtype=float) for a in (q, v, th, theta))
        xo, vo, ao = engine.swarm.references(engine.time)
        pairs, view = engine.pairs, engine.swarm_view()
        f, s = self._kernel.terms(q, v, th, theta, xo, vo, ao, pairs.i, pairs.j)
        r_pair, k_pair = view.pair_constants(pairs.i, pairs.j)
        value, n_inside, nearest2, rate = measure_kernels.groups_metrics(
            s, theta, th, f, q, self._kernel.group_of, *self._robot_weights(view), pairs.i, pairs.j, r_pair, k_pair,
            vo)
        positions = np.ascontiguousarray(q[:, : engine.dim])
        if self._distances is not None:  # each robot's distance to its own group's region, as _GroupsView's
            if len(self._everyone) != len(q):
                self._everyone = np.ones(len(q), dtype=np.bool_)
            violation = float(measure_kernels.max_violation(
                positions, xo, self._kernel.group_of, self._still_frame, False, f, self._everyone,
                *self._distances))
        else:
            violation = view.max_violation(positions, {"xo": xo})
        nearest = math.sqrt(nearest2)
        return {
            "V": float(value),
            "max_violation": violation,
            "min_spacing": nearest if nearest < pairs.cutoff else nearest_pair_distance(positions, pairs.cutoff),
            "n_inside": int(n_inside),
            "n_active": len(q),
            "inter_group_rate": float(rate),
        }


class FramePointMassKernel:
    """The compiled path (regionform.engine.frame_kernels) for one engine: constants and buffers, reused.

    ``forms`` and ``gains`` hold one entry per group (regionform.engine.kernels.quadratic_forms and
    controller.Gains); ``inter`` = (r, k_ij) between robots of different groups; the rows of
    the state follow group ``group_of[n]`` (all 0 for one group), set before each call.
    """

    def __init__(self, forms, gains, max_speed: float, dim: int, inter=(float("nan"), float("nan"))):
        from . import frame_kernels  # numba; in an FMU, the stable copy (kernels.use_stable_copy)

        self.kernel_module = frame_kernels
        self.dim = int(dim)
        # the kernels take dim as len(axes): a tuple's length is a compile-time constant to numba,
        # so each dimension gets its own machine code with the loops over coordinates unrolled
        self._axes = tuple(range(self.dim))
        self.n_objectives, self.forms, self.ks, self.gain, self.scalars = frame_kernels.pack_forms(forms, gains, dim)
        self._constants = (self.forms, self.ks, self.gain, self.scalars)
        self.inter = np.array(inter, dtype=float)
        self.max_speed = float(max_speed)
        self.group_of = np.zeros(0, dtype=np.intp)
        self._n = -1
        self._pairs = np.zeros((2, 0), dtype=np.intp)  # the near pairs (i, j) and their (r_ij^2, k_ij)
        self._pair_constants = np.zeros((2, 0))
        self._identity = np.empty((0, 3, frame_kernels.FRAME_WIDTH))  # the longest run of identity frames yet
        self._instant = []  # kept_views of metrics()

    def _buffers(self, n_robots: int, n_pairs: int) -> tuple:
        """(work buffers, near pairs, their constants, f, s) of the kernel calls, grown as needed."""
        if self._n != n_robots:
            self._n = n_robots
            self._work = self.kernel_module.work_buffers(self.dim, n_robots, self.forms.shape[1])
            self._f = np.zeros((n_robots, self.forms.shape[1]))
            self._s = np.zeros((n_robots, self.dim))
            self._near = np.zeros(n_robots, dtype=np.bool_)
        if len(self.group_of) != n_robots:
            self.group_of = np.zeros(n_robots, dtype=np.intp)
        if self._pairs.shape[1] < n_pairs:
            self._pairs = np.zeros((2, n_pairs), dtype=np.intp)
            self._pair_constants = np.zeros((2, n_pairs))
        return (*self._work, self._pairs, self._pair_constants, self._f, self._s)

    def _identity_frames(self, shape) -> np.ndarray:
        """Identity frames of shape (K, 3, FRAME_WIDTH), contiguous: a slice of one array kept."""
        if len(self._identity) < shape[0] or self._identity.shape[1:-1] != tuple(shape[1:]):
            row = self.kernel_module.IDENTITY_FRAME
            self._identity = np.ascontiguousarray(np.broadcast_to(row, tuple(shape) + row.shape))
        return self._identity[: shape[0]]

    def advance(self, q, v, th, theta, xo, vo, ao, frames, pair_i, pair_j, reference, half_skin: float, h: float,
                check_first: bool):
        """Advance (q, v, th) in place by up to len(xo) steps: (status, steps, robot, speed).

        x_o etc. (K, 3, G, dim) or (K, 3, dim) for one group; ``frames`` (K, 3, FRAME_WIDTH),
        or (K, 3, 0) for a translating region."""
        buffers = self._buffers(len(q), len(pair_i))
        moving = frames.shape[-1] != 0
        if not moving:
            frames = self._identity_frames(frames.shape[:-1])
        if xo.ndim == 3:  # one group: (K, 3, 1, dim)
            xo, vo, ao = xo[:, :, None, :], vo[:, :, None, :], ao[:, :, None, :]
        contiguous = np.ascontiguousarray
        status, steps, robot, speed = self.kernel_module._advance(
            q, v, th, theta, contiguous(xo, dtype=float), contiguous(vo, dtype=float), contiguous(ao, dtype=float),
            contiguous(frames), moving, pair_i, pair_j, self.group_of,
            self.n_objectives, self.inter, reference, float(half_skin), float(h), bool(check_first), self.max_speed,
            *self._constants, *buffers, False, self._axes)
        return int(status), int(steps), int(robot), float(speed)

    def metrics(self, q, v, th, theta, xo, vo, ao, frame, pair_i, pair_j, screen: float):
        """(V, robots inside, nearest pair distance^2 or inf, mask of robots with some f_l > -screen:
        the kernel's buffer, overwritten by the next call) of one group; ``frame`` (FRAME_WIDTH,), or
        empty for a translating region."""
        buffers = self._buffers(len(q), len(pair_i))
        instant = kept_views(self._instant, (xo, vo, ao, frame), self._instant_views)
        value, n_inside, nearest2 = self.kernel_module._metrics(
            q, v, th, theta, *instant, pair_i, pair_j, self.group_of, self.n_objectives, self.inter,
            *self._constants, *buffers, float(screen), self._near, self._axes)
        return float(value), int(n_inside), float(nearest2), self._near

    def _instant_views(self, xo, vo, ao, frame) -> tuple:
        """x_o, x_o', x_o'' (1, 1, 1, dim), the frame row (1, 1, FRAME_WIDTH) and moving, as _metrics takes them."""
        moving = frame.shape[-1] != 0
        frame = np.ascontiguousarray(frame, dtype=float) if moving else self.kernel_module.IDENTITY_FRAME
        return (*(np.ascontiguousarray(a, dtype=float).reshape(1, 1, 1, -1) for a in (xo, vo, ao)),
                frame.reshape(1, 1, -1), moving)

    @property
    def objectives(self) -> np.ndarray:
        """f (N, M) of the last :meth:`metrics` or :meth:`terms` call (the kernel's buffer)."""
        return self._f

    def terms(self, q, v, th, theta, xo, vo, ao, pair_i, pair_j):
        """(f (N, M), s (N, dim)) of a translating region at one instant, x_o etc. (G, dim): the
        kernel's buffers, overwritten by the next call."""
        buffers = self._buffers(len(q), len(pair_i))
        xo, vo, ao = (np.ascontiguousarray(a, dtype=float)[None, None] for a in (xo, vo, ao))
        self.kernel_module._terms(q, v, th, theta, xo, vo, ao, self.kernel_module.IDENTITY_FRAME.reshape(1, 1, -1), False,
                             pair_i, pair_j, self.group_of, self.n_objectives, self.inter, *self._constants, *buffers,
                             self._axes)
        return self._f, self._s
