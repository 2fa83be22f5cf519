"""Frame sources: where the region is, x_o(t) (eqs. 14-15), and how it turns and scales.

One interface, :class:`RegionFrames`, covers the three kinds a swarm can follow:

- static: a path x_o(t) (regionform.motion.paths) and no motion, the paper's translating region;
- rotating / scaling: a path and a :class:`~regionform.motion.region_motion.RegionMotion` (the region's
  ``rotation`` / ``scale`` tables, docs/dynamic_regions.md);
- host-driven: a host sets x_o and its rates (:meth:`RegionFrames.set_external_reference`)
  and / or the angle and scale (:meth:`RegionFrames.set_external_motion`) at each
  communication point; both are extrapolated over the step with consistent derivatives.

What the closed loop asks of a frame source is :meth:`RegionFrames.carriers`: x_o, the
velocity the region carries a robot with (v_o, or the field w(x, t) of a moving region, in
place of v_o in eq. 14), its rate along the robot's path (in place of a_o in eq. 15), the
frame the objectives are evaluated in (eq. 3, moved) and Omega - (s'/s) I (eqs. 31-32, moved).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import ParameterError, RegionformError, did_you_mean, finite_number
from .paths import PATH_CODES
from .region_motion import EXTERNAL_MOTION_INPUTS, ExtrapolatedMotion

__all__ = ["Carriers", "RegionFrames", "EXTERNAL_MOTION_INPUTS"]


class Carriers(NamedTuple):
    """The region's part of x_r' and x_r'' at one stage (eqs. 14-15)."""

    xo: np.ndarray            # x_o(t)
    vo: np.ndarray            # x_o'(t)
    velocity: np.ndarray      # v_o (static frame) or w(x_i, t) (moving frame), broadcast to (N, dim)
    acceleration: np.ndarray  # a_o or dw/dt along the robot's path
    placement: tuple          # () or (R(theta), s): the frame Region.evaluate / distance take
    frame_rate: np.ndarray | None  # None (static) or Omega - (s'/s) I
    frame: object             # motion.MotionFrame or None


class RegionFrames:
    """x_o(t) from a path or a host, and R(theta(t)), s(t) from a motion, a host, or none."""

    def __init__(self, path, motion=None, dim: int = 2):
        self.path = path
        self.dim = int(dim)
        self.builtin_motion = motion
        self.motion = motion          # the one in use: the built-in one or the host's
        self.external = None          # (t_c, position, velocity, acceleration) while a host sets x_o
        self.external_motion = None   # ExtrapolatedMotion while a host turns / scales the region

    @property
    def moving(self) -> bool:
        """True while the region rotates or scales (built-in or host-driven)."""
        return self.motion is not None

    # ------------------------------------------------------------------ x_o(t)
    def reference(self, t: float):
        """Region reference x_o(t), its velocity and acceleration."""
        if self.external is None:
            return self.path(t)
        tc, p, v, a = self.external
        dt = t - tc
        return p + v * dt + 0.5 * a * dt * dt, v + a * dt, a

    def reference_samples(self, times):
        """x_o, x_o', x_o'' at an array of times (shape times.shape + (dim,)), as :meth:`reference`."""
        if self.external is None:
            xo, vo, ao = self.path.sample(times)
        else:
            tc, p, vel, a = self.external
            dt = (np.asarray(times, dtype=float) - tc)[..., None]
            xo, vo, ao = p + vel * dt + 0.5 * a * dt * dt, vel + a * dt, np.broadcast_to(a, dt.shape[:-1] + a.shape)
        return tuple(np.ascontiguousarray(x, dtype=float) for x in (xo, vo, ao))

    def reference_code(self):
        """x_o(t) as it is now in the form the compiled paths evaluate it (regionform.engine.steppers.
        StageTable): (PATH_CODES kind, coefficients) of the path's closed form, or of a host's
        extrapolated reference (t_c, p, v, a); None for a spline or outside the plane."""
        if self.dim != 2:
            return None
        if self.external is None:
            return self.path.law_code
        tc, p, v, a = self.external
        return PATH_CODES["extrapolated"], (float(tc), *p.tolist(), *v.tolist(), *a.tolist())

    def frame(self, t: float):
        """The region's frame (motion.MotionFrame) at t, or None for a translating region."""
        return None if self.motion is None else self.motion.frame(t)

    def carriers(self, t: float, pos: np.ndarray, vel: np.ndarray | None = None) -> Carriers:
        """What eqs. 3, 8, 14-15 need from the region's motion at time t for robots at ``pos``
        moving with ``vel`` (None: no acceleration wanted, as for a kinematic controller).

        A moving region carries robot i with w = v_o + Omega (x_i - x_o) + (s'/s)(x_i - x_o);
        its rate along the robot's path is dw/dt (docs/dynamic_regions.md).
        """
        xo, vo, ao = self.reference(t)
        if self.motion is None:
            return Carriers(xo, vo, vo, ao, (), None, None)
        frame = self.motion.frame(t)
        rel = pos - xo
        acceleration = None if vel is None else frame.acceleration(rel, vel - vo, ao)
        return Carriers(xo, vo, frame.velocity(rel, vo), acceleration, (frame.rotation, frame.scale),
                        frame.frame_rate, frame)

    # ------------------------------------------------------------------ a host steers
    def set_external_reference(self, time: float, enabled: bool, position=None, velocity=None,
                               acceleration=None) -> None:
        """x_o(t) = p + v (t - t_c) + a (t - t_c)^2 / 2 from t_c = ``time`` on (off: the path again)."""
        if not enabled:
            self.external = None
            return
        values = [np.asarray(x, dtype=float).reshape(self.dim) for x in (position, velocity, acceleration)]
        if not all(np.all(np.isfinite(x)) for x in values):
            raise RegionformError("external region reference is not finite")
        self.external = (time, *values)

    def set_external_motion(self, time: float, enabled: bool, **inputs) -> None:
        """theta(t) and s(t) set by a host from t_c = ``time`` on (see Engine.set_external_motion)."""
        unknown = [key for key in inputs if key not in EXTERNAL_MOTION_INPUTS]
        if unknown:
            key = unknown[0]
            raise ParameterError(key, "not an external motion input (known: " + ", ".join(EXTERNAL_MOTION_INPUTS)
                                 + ")" + did_you_mean(key, EXTERNAL_MOTION_INPUTS))
        if not enabled:
            self.use_external_motion(None)
            return
        if self.dim != 2:
            raise RegionformError("an external region motion is planar only (rotating and scaling regions are 2-D)")
        defaults = {"angle": 0.0, "omega": 0.0, "omega_dot": 0.0, "scale": 1.0, "scale_rate": 0.0, "scale_accel": 0.0}
        values = {key: inputs.get(key, default) for key, default in defaults.items()}
        values = {key: finite_number(key, value) for key, value in values.items()}
        if not values["scale"] > 0.0:
            raise ParameterError("scale", f"must be > 0 (the region's size factor), got {values['scale']!r}")
        self.use_external_motion((time, *values.values()))

    def use_external_motion(self, inputs) -> None:
        """Switch to the host's motion of ``inputs`` (t_c, angle, ..., scale_accel), or back (None)."""
        self.external_motion = None if inputs is None else ExtrapolatedMotion(*inputs)
        self.motion = self.builtin_motion if inputs is None else self.external_motion

    def check_step(self, t: float, interval: float) -> None:
        """The host's s(t) must stay > 0 over [t, t + interval]: a region of size 0 has no inside."""
        if self.external_motion is None:
            return
        lowest, where = self.external_motion.lowest_scale(t, t + interval)
        if not lowest > 0.0:
            _, _, _, _, scale, rate, accel = self.external_motion.inputs
            raise RegionformError(
                f"external region scale s = scale + scale_rate dt + scale_accel dt^2/2 (scale = {scale:g}, "
                f"scale_rate = {rate:g}, scale_accel = {accel:g}) reaches {lowest:.6g} <= 0 at t = {where:.6g} s, "
                f"within the step [{t:.6g}, {t + interval:.6g}] s; it must stay > 0")

    # ------------------------------------------------------------------ state
    def get_state(self) -> tuple:
        """(external reference, external motion inputs): what a saved engine state holds."""
        external = None if self.external is None else tuple(np.copy(x) for x in self.external)
        return external, None if self.external_motion is None else self.external_motion.inputs

    def set_state(self, external, external_motion) -> None:
        self.external = None if external is None else (float(external[0]), *(np.copy(x) for x in external[1:]))
        self.use_external_motion(external_motion)
