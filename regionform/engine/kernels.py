"""Compiled fast path of the engine: whole RK4 steps of the point-mass swarm in numba.

The numpy engine spends its time in call overhead (about 90 numpy calls per right-hand
side at N = 100, see benchmarks/README.md), not in arithmetic. Here one compiled call
advances k whole RK4 steps of the paper's robots (M = m I, C = 0, D = d I, theta = (m, d))
under quadratic objectives f_l(d) = d^T A_l d + b_l.d + c_l, d = x - x_o - offset_l
(eq. 3), with the same formulas, in the same order, as the numpy path:

- region force dxi and its rate (eqs. 8, 31-32),
- inter-robot force drho and its rate over the sorted Verlet pair list (eqs. 9, 13, 33-34),
  summed as the numpy path's two bincounts (one for the i side, one for the j side),
- x_r', x_r'' (eqs. 14-15), s (eq. 16), u (eq. 19), theta_hat' (eq. 20), q'' from eq. 1.

The region reference x_o, x_o', x_o'' at every stage time is computed by the caller.
Before each step after the first the kernel applies the rebuild rule of
:class:`~regionform.control.neighbours.VerletPairs` (some robot moved more than half the skin,
counting 1.5 max|v| h for the coming step) and returns early when the list is stale, so
the pair lists, and therefore the numbers, follow the numpy path's rebuild schedule. After
each step it applies the engine's divergence guard; on failure the state is left at the
last good step. No allocation happens inside the step loop: every buffer is in ``work``.

numba is optional. Without it (or with ``REGIONFORM_KERNEL=numpy``) the engine uses numpy.

FMU caching: numba keys its on-disk cache by the source file's path and time stamp; the
FMU's package copy is extracted to a fresh temporary folder each time, so its cache would
always miss (~10 s of compilation per start). :func:`use_stable_copy` copies this file once
to ``$REGIONFORM_CACHE_DIR`` (default ``~/.cache/regionform``) in a folder named by the
file's content hash and loads it from there as the top-level module
``regionform_kernels_<hash>`` (numba's cached code refers to its module by name, so the
name must not carry the build's package name), so every extraction of every build with
the same kernels.py shares one cache. Its companions (:data:`COMPANIONS`: frame_kernels.py,
turning / scaling regions and 3-D; unicycle_kernels.py; vessel_kernels.py; measure_kernels.py, the
frames and exact distances of the output points) are copied and loaded alongside in the same way.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

# No package-relative imports: the FMU loads this file as a top-level module (see use_stable_copy).
try:
    import numba

    AVAILABLE = True
except ImportError:  # numba is the optional extra [fast]
    numba = None
    AVAILABLE = False

KERNEL_ENV = "REGIONFORM_KERNEL"
KERNEL_CHOICES = ("auto", "numba", "numpy")
CACHE_ENV = "REGIONFORM_CACHE_DIR"

STATUS_DONE = 0
STATUS_REBUILD = 1  # the pair list went stale: rebuild, then call again for the rest
STATUS_NOT_FINITE = 2
STATUS_TOO_FAST = 3

# work buffers, each (N, 2)
_QS, _VS, _TS = 0, 1, 2                       # stage state
_K = 3                                        # k1..k4 of q, v, theta_hat: 3 + 3 * stage + {0, 1, 2}
_QN, _VN, _TN = 15, 16, 17                    # candidate new state
_PLUS, _MINUS, _PLUS_DOT, _MINUS_DOT = 18, 19, 20, 21
_N_WORK = 22


def requested_kernel() -> str:
    """The path asked for by ``REGIONFORM_KERNEL``, lower-cased ("auto" when unset).

    The caller checks it against :data:`KERNEL_CHOICES` (and raises ParameterError).
    """
    return os.environ.get(KERNEL_ENV, "auto").strip().lower() or "auto"


def quadratic_forms(region, dim: int = 2):
    """(offsets (M, dim), matrices (M, dim, dim), linear (M, dim), constants (M,)) or None.

    None when some objective does not expose its quadratic form (then only numpy can run it).
    """
    try:
        objectives = region.objectives
        offsets = np.array([o.offset for o in objectives], dtype=float).reshape(-1, dim)
        matrices = np.array([o.matrix for o in objectives], dtype=float).reshape(-1, dim, dim)
        linear = np.array([o.linear for o in objectives], dtype=float).reshape(-1, dim)
        constants = np.array([o.constant for o in objectives], dtype=float).reshape(-1)
    except (AttributeError, TypeError, ValueError):
        return None
    if not (len(offsets) == len(matrices) == len(linear) == len(constants) >= 1):
        return None
    return offsets, matrices, linear, constants


def unsupported_reason(model, region) -> str | None:
    """Why the compiled path cannot run this swarm (None when it can)."""
    if not AVAILABLE:
        return "numba is not installed (pip install 'regionform[fast]')"
    if getattr(model, "name", None) != "point_mass" or model.dim != 2 or model.dof != 2:
        return f"the compiled path covers the point_mass model only, not {getattr(model, 'name', model)!r}"
    if quadratic_forms(region) is None:
        return "the region does not expose quadratic objectives"
    return None


# ----------------------------------------------------------------------------- compiled code

def _jit(function):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else function


@_jit
def _rhs(x, vel, th, theta, xo0, xo1, vo0, vo1, ao0, ao1, pair_i, pair_j, offsets, hessians, linear,
         constants, kl, ks, gain, scalars, kq, kv, kt, plus, minus, plus_dot, minus_dot, f_out, s_out, record):
    """Derivatives of (q, v, theta_hat) of all robots at one stage (eqs. 1, 8-20)."""
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    n_robots, n_objectives = x.shape[0], offsets.shape[0]
    plus[:, :] = 0.0
    minus[:, :] = 0.0
    plus_dot[:, :] = 0.0
    minus_dot[:, :] = 0.0
    # eqs. 9, 13, 33-34: pair (i, j) adds its term to i and subtracts it from j (eq. 11)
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
    for n in range(n_robots):
        x0, x1 = x[n, 0], x[n, 1]
        v0, v1 = vel[n, 0], vel[n, 1]
        dv0, dv1 = v0 - vo0, v1 - vo1
        xi0 = xi1 = 0.0
        rate_a0 = rate_a1 = rate_b0 = rate_b1 = 0.0
        for m in range(n_objectives):
            # eq. 3: f = d^T A d + b.d + c, grad = 2 A d + b, Hessian 2 A
            d0 = x0 - (xo0 + offsets[m, 0])
            d1 = x1 - (xo1 + offsets[m, 1])
            h00, h01, h10, h11 = hessians[m, 0, 0], hessians[m, 0, 1], hessians[m, 1, 0], hessians[m, 1, 1]
            b0, b1 = linear[m, 0], linear[m, 1]
            g0 = (d0 * h00 + d1 * h10) + b0
            g1 = (d0 * h01 + d1 * h11) + b1
            f = 0.5 * ((g0 + b0) * d0 + (g1 + b1) * d1) + constants[m]
            if record:
                f_out[n, m] = f
            w = kl[m] * max(f, 0.0)
            # eq. 8 and eqs. 31-32 (fdot switches off with the constraint)
            xi0 += w * g0
            xi1 += w * g1
            fdot = g0 * dv0 + g1 * dv1 if f > 0.0 else 0.0
            rate_a0 += (kl[m] * fdot) * g0
            rate_a1 += (kl[m] * fdot) * g1
            rate_b0 += w * (h00 * dv0 + h01 * dv1)
            rate_b1 += w * (h10 * dv0 + h11 * dv1)
        rho0, rho1 = plus[n, 0] - minus[n, 0], plus[n, 1] - minus[n, 1]
        rho_dot0, rho_dot1 = plus_dot[n, 0] - minus_dot[n, 0], plus_dot[n, 1] - minus_dot[n, 1]
        # eqs. 14-16
        xr_dot0 = vo0 - alpha * xi0 - gamma * rho0
        xr_dot1 = vo1 - alpha * xi1 - gamma * rho1
        xr_ddot0 = ao0 - alpha * (rate_a0 + rate_b0) - gamma * rho_dot0
        xr_ddot1 = ao1 - alpha * (rate_a1 + rate_b1) - gamma * rho_dot1
        s0, s1 = v0 - xr_dot0, v1 - xr_dot1
        if record:
            s_out[n, 0], s_out[n, 1] = s0, s1
        # eq. 19 with Y theta_hat = m_hat xr'' + d_hat xr' (eq. 18), then eq. 1: m q'' + d q' = u
        u0 = -ks[0] * s0 + (th[n, 0] * xr_ddot0 + th[n, 1] * xr_dot0)
        u1 = -ks[1] * s1 + (th[n, 0] * xr_ddot1 + th[n, 1] * xr_dot1)
        u0 -= kp * (alpha * xi0 + gamma * rho0)
        u1 -= kp * (alpha * xi1 + gamma * rho1)
        kq[n, 0], kq[n, 1] = v0, v1
        kv[n, 0] = (u0 - theta[n, 1] * v0) / theta[n, 0]
        kv[n, 1] = (u1 - theta[n, 1] * v1) / theta[n, 0]
        # eq. 20: theta_hat' = -L Y^T s
        if adapt != 0.0:
            kt[n, 0] = -gain[0] * (xr_ddot0 * s0 + xr_ddot1 * s1)
            kt[n, 1] = -gain[1] * (xr_dot0 * s0 + xr_dot1 * s1)
        else:
            kt[n, 0] = 0.0
            kt[n, 1] = 0.0


@_jit
def _advance(q, v, th, theta, xo, vo, ao, pair_i, pair_j, reference, half_skin, h, check_first, max_speed, offsets,
             hessians, linear, constants, kl, ks, gain, scalars, work, f_out, s_out):
    """Up to len(xo) RK4 steps in place; xo[k] (3, 2) holds x_o at t_k, t_k + h/2, t_k + h.

    The pair list is checked before every step (before the first only if ``check_first``:
    a list just built is fresh). Returns (status, steps done, local robot or -1, speed).
    """
    n_robots = q.shape[0]
    half = 0.5 * h
    sixth = h / 6.0
    qs, vs, ts = work[_QS], work[_VS], work[_TS]
    qn, vn, tn = work[_QN], work[_VN], work[_TN]
    plus, minus, plus_dot, minus_dot = work[_PLUS], work[_MINUS], work[_PLUS_DOT], work[_MINUS_DOT]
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
            kq, kv, kt = work[_K + 3 * stage], work[_K + 3 * stage + 1], work[_K + 3 * stage + 2]
            if stage == 0:
                sq, sv, st = q, v, th
            else:
                factor = h if stage == 3 else half
                pq, pv, pt = work[_K + 3 * stage - 3], work[_K + 3 * stage - 2], work[_K + 3 * stage - 1]
                for n in range(n_robots):
                    for c in range(2):
                        qs[n, c] = q[n, c] + factor * pq[n, c]
                        vs[n, c] = v[n, c] + factor * pv[n, c]
                        ts[n, c] = th[n, c] + factor * pt[n, c]
                sq, sv, st = qs, vs, ts
            when = 0 if stage == 0 else (2 if stage == 3 else 1)
            _rhs(sq, sv, st, theta, xo[k, when, 0], xo[k, when, 1], vo[k, when, 0], vo[k, when, 1],
                 ao[k, when, 0], ao[k, when, 1], pair_i, pair_j, offsets, hessians, linear, constants, kl, ks,
                 gain, scalars, kq, kv, kt, plus, minus, plus_dot, minus_dot, f_out, s_out, False)
        for n in range(n_robots):
            for c in range(2):
                qn[n, c] = q[n, c] + sixth * (work[3, n, c] + 2.0 * (work[6, n, c] + work[9, n, c]) + work[12, n, c])
                vn[n, c] = v[n, c] + sixth * (work[4, n, c] + 2.0 * (work[7, n, c] + work[10, n, c]) + work[13, n, c])
                tn[n, c] = th[n, c] + sixth * (work[5, n, c] + 2.0 * (work[8, n, c] + work[11, n, c]) + work[14, n, c])
        # the engine's divergence guard: first non-finite robot, then the fastest one
        for n in range(n_robots):
            if not (np.isfinite(qn[n, 0]) and np.isfinite(qn[n, 1]) and np.isfinite(vn[n, 0])
                    and np.isfinite(vn[n, 1]) and np.isfinite(tn[n, 0]) and np.isfinite(tn[n, 1])):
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
def _metrics(q, v, th, theta, reference, pair_i, pair_j, offsets, hessians, linear, constants, kl, ks, gain,
             scalars, work, f_out, s_out, screen, near):
    """V of eq. 22, robots inside, nearest pair distance^2 at one instant; reference is (3, 2).

    Also fills f_out (N, M), s_out (N, 2) and near (N,): some f_l > -screen (maybe outside).
    V = sum 1/2 m s.s + 1/2 sum dtheta^2 L^-1 + 1/2 alpha kp sum k_l max(0, f_l)^2
      + 1/2 gamma kp k_ij sum_pairs max(0, g_ij)^2 (each unordered pair once), as controller.lyapunov.
    """
    _rhs(q, v, th, theta, reference[0, 0], reference[0, 1], reference[1, 0], reference[1, 1], reference[2, 0],
         reference[2, 1], pair_i, pair_j, offsets, hessians, linear, constants, kl, ks, gain, scalars,
         work[3], work[4], work[5], work[_PLUS], work[_MINUS], work[_PLUS_DOT], work[_MINUS_DOT], f_out, s_out, True)
    kp, kij, alpha, gamma, r, adapt = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    kinetic = estimate = region = spacing = 0.0
    n_inside = 0
    for n in range(q.shape[0]):
        kinetic += 0.5 * theta[n, 0] * (s_out[n, 0] * s_out[n, 0] + s_out[n, 1] * s_out[n, 1])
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
        dx0, dx1 = q[i, 0] - q[j, 0], q[i, 1] - q[j, 1]
        d2 = dx0 * dx0 + dx1 * dx1
        nearest2 = min(nearest2, d2)
        g = r * r - d2
        if g > 0.0:
            spacing += g * g
    value = kinetic + 0.5 * estimate + 0.5 * alpha * kp * region + 0.5 * gamma * kp * kij * spacing
    return value, n_inside, nearest2


# ----------------------------------------------------------------------------- the engine's handle

class PointMassKernel:
    """The compiled point-mass path for one engine: constants and work buffers, reused."""

    def __init__(self, region, gains, max_speed: float):
        offsets, matrices, linear, constants = quadratic_forms(region)
        n_objectives = len(constants)
        self.offsets = np.ascontiguousarray(offsets)
        self.hessians = np.ascontiguousarray(2.0 * matrices)
        self.linear = np.ascontiguousarray(linear)
        self.constants = np.ascontiguousarray(constants)
        self.kl = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.kl, dtype=float), (n_objectives,)))
        self.ks = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.Ks, dtype=float), (2,)))
        self.gain = np.ascontiguousarray(np.broadcast_to(np.asarray(gains.adaptation_gain, dtype=float), (2,)))
        self.scalars = np.array([gains.kp, gains.kij, gains.alpha, gains.gamma, gains.r, 1.0 if gains.adapt else 0.0])
        self.max_speed = float(max_speed)
        self._work = np.empty((_N_WORK, 0, 2))
        self._f = np.empty((0, n_objectives))
        self._s = np.empty((0, 2))
        self._near = np.empty(0, dtype=np.bool_)

    def _buffers(self, n_robots: int):
        if self._work.shape[1] != n_robots:
            self._work = np.zeros((_N_WORK, n_robots, 2))
            self._f = np.zeros((n_robots, len(self.constants)))
            self._s = np.zeros((n_robots, 2))
            self._near = np.zeros(n_robots, dtype=np.bool_)
        return self._work

    def advance(self, q, v, th, theta, xo, vo, ao, pair_i, pair_j, reference, half_skin: float, h: float,
                check_first: bool):
        """Advance (q, v, th) in place by up to len(xo) steps; see :func:`_advance` for the result."""
        work = self._buffers(len(q))
        status, steps, robot, speed = _advance(
            q, v, th, theta, xo, vo, ao, pair_i, pair_j, reference, float(half_skin), float(h), bool(check_first),
            self.max_speed,
            self.offsets, self.hessians, self.linear, self.constants, self.kl, self.ks, self.gain, self.scalars,
            work, self._f, self._s)
        return int(status), int(steps), int(robot), float(speed)

    def metrics(self, q, v, th, theta, xo, vo, ao, pair_i, pair_j, screen: float):
        """(V, robots inside, nearest pair distance^2 or inf, mask of robots with some f_l > -screen)."""
        work = self._buffers(len(q))
        reference = np.array([xo, vo, ao], dtype=float).reshape(3, 2)
        value, n_inside, nearest2 = _metrics(
            q, v, th, theta, reference, pair_i, pair_j, self.offsets, self.hessians, self.linear, self.constants,
            self.kl, self.ks, self.gain, self.scalars, work, self._f, self._s, float(screen), self._near)
        return float(value), int(n_inside), float(nearest2), self._near.copy()


# ----------------------------------------------------------------------------- FMU cache

def compile_pending(stable_copy: bool = False, module=None) -> bool:
    """True when the next run's first call into ``module``'s kernels (default this module; or
    one of :data:`COMPANIONS`) compiles: no usable on-disk cache, ~15 s, once.

    ``stable_copy``: the copy an FMU loads (:func:`use_stable_copy`), whose cache lives beside
    it; otherwise the module's own. Reads numba's cache index only; never compiles.
    """
    if not AVAILABLE:
        return False
    module = module if module is not None else sys.modules[__name__]
    try:
        files = [f._cache._cache_file for f in vars(module).values()
                 if hasattr(f, "py_func") and hasattr(f, "_cache") and f.__module__ == module.__name__]
        if not files:
            return False
        if stable_copy:
            folder = stable_source_path(source=Path(module.__file__)).parent / "__pycache__"
            return not all((folder / Path(f._index_name).name).is_file() for f in files)
        return not all(f._load_index() for f in files)  # empty when missing or stale
    except (AttributeError, OSError):  # numba's internals moved: say nothing rather than something wrong
        return False


def cache_root() -> Path:
    """Where stable copies live: $REGIONFORM_CACHE_DIR, else ~/.cache/regionform."""
    configured = os.environ.get(CACHE_ENV)
    return Path(configured) if configured else Path.home() / ".cache" / "regionform"


# Compiled files beside this one that load the same way (no package-relative imports either).
COMPANIONS = ("frame_kernels", "unicycle_kernels", "vessel_kernels", "measure_kernels")


def _digest(source: Path | None = None) -> str:
    return hashlib.sha256(Path(source or __file__).read_bytes()).hexdigest()[:16]


def stable_source_path(root: Path | None = None, source: Path | None = None) -> Path:
    """The stable location of a file's content (default this one): <root>/<stem>-<sha256[:16]>/<stem>.py."""
    source = Path(source or __file__)
    return Path(root if root is not None else cache_root()) / f"{source.stem}-{_digest(source)}" / source.name


def use_stable_copy(package_name: str, root: Path | None = None):
    """Load this file's stable copy as ``regionform_kernels_<hash>``, install it as
    ``<package_name>.kernels`` and return it; the same for each of :data:`COMPANIONS`
    (``regionform_<stem>_<hash>`` as ``<package_name>.<stem>``).

    A copy is written once (atomically: campaigns start many processes at once) and
    never touched again, so numba's cache index (source path and time stamp) keeps hitting.
    Returns this module unchanged when numba is absent or the cache folder is unwritable.
    """
    this = sys.modules[__name__]
    if not AVAILABLE:
        return this
    module = _stable_module(Path(__file__), package_name, root)
    if module is None:
        return this
    package = sys.modules.get(package_name)
    # the package's folder, not this file's: this may already be a stable copy in the cache
    folder = Path(package.__file__).parent if getattr(package, "__file__", None) else Path(__file__).parent
    for stem in COMPANIONS:
        if (folder / f"{stem}.py").is_file():
            _stable_module(folder / f"{stem}.py", package_name, root)
    return module


def _stable_module(source: Path, package_name: str, root):
    """The stable copy of ``source`` loaded and installed as <package_name>.<stem>, or None."""
    name = f"regionform_{source.stem}_{_digest(source)}"
    if name in sys.modules:  # a second FMU (or instance) in this process
        return _install(sys.modules[name], package_name, source.stem)
    try:
        target = stable_source_path(root, source)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile("wb", dir=target.parent, delete=False, suffix=".tmp") as fh:
                fh.write(source.read_bytes())
            os.replace(fh.name, target)
    except OSError:
        return None
    spec = importlib.util.spec_from_file_location(name, target)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception:  # a broken copy must not break the FMU: fall back to the packaged one
        del sys.modules[name]
        return None
    return _install(module, package_name, source.stem)


def _install(module, package_name: str, stem: str = "kernels"):
    sys.modules[f"{package_name}.{stem}"] = module
    package = sys.modules.get(package_name)
    if package is not None:
        setattr(package, stem, module)
    return module
