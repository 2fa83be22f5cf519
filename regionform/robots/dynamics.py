"""Robot dynamics of the paper, eqs. 1, 2 and 18, vectorised over robots.

Each robot i obeys (eq. 1)

    M(q) q'' + C(q, q') q' + D(q, q') q' + g(q) = u,

with Properties 1-4 of the paper: M symmetric positive definite, s^T (M' - 2 C) s = 0,
D positive (semi)definite, and the left side linear in a parameter vector theta (eq. 2):

    Y(q, q', xr', xr'') theta = M(q) xr'' + C(q, q') xr' + D(q, q') xr' + g(q)   (eq. 18).

A robot has ``dof`` generalised coordinates; the first ``dim`` = 2 are its position in
the plane, the only ones the region and the spacing act on. Shapes: q, v (= q'), u, xr',
xr'', s are (N, dof), theta is (N, p) with columns in the order of ``param_names``.

Models: ``point_mass`` (the paper's robots), ``vessel`` (Fossen's 3-DOF surface vessel,
the paper's ref. [17]) and ``point_mass_3d``; regionform.robots.robot_registry is their registry
(``make_model(name)``).

The hot paths (``accel``, ``y_theta``, ``y_transpose_s``) never build Y or a matrix:
they run 4 times per RK4 step.
"""

from __future__ import annotations

import numbers
from types import MappingProxyType

import numpy as np

from ..errors import ParameterError, did_you_mean

_NONNEGATIVE = "nonnegative"
_POSITIVE = "positive"



def _per_robot(key: str, value, n_robots: int, sign: str) -> np.ndarray:
    """A scalar or a per-robot list as an (n_robots,) float array, checked."""
    if isinstance(value, (str, bytes, dict)) or value is None:
        raise ParameterError(key, f"must be a number or a list of {n_robots} numbers, got {value!r}")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise ParameterError(key, f"must be a number or a list of {n_robots} numbers, got {value!r}") from None
    # bool would pass as 0/1 and hide a typo in a scenario file
    if array.dtype.kind not in "iuf":
        raise ParameterError(key, f"must be a number or a list of {n_robots} numbers, got {value!r}")
    if array.ndim == 0:
        array = np.full(n_robots, float(array))
    elif array.ndim != 1 or array.shape[0] != n_robots:
        raise ParameterError(
            key, f"needs one value or one per robot ({n_robots}), got shape {array.shape}"
        )
    array = array.astype(float)
    bad = ~np.isfinite(array)
    if sign == _POSITIVE:
        bad |= ~(array > 0.0)
        rule = "finite and > 0"
    else:
        bad |= ~(array >= 0.0)
        rule = "finite and >= 0"
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        where = f" (robot {first + 1})" if np.ndim(value) == 1 else ""
        raise ParameterError(key, f"must be {rule}, got {array[first]!r}{where}")
    return array


class DynamicsModel:
    """The robot-model interface; this base class is eq. 1, every method works on all N robots at once.

    What every model declares: ``name`` (its registry key), ``dim`` (position coordinates, the
    ones the region and the spacing act on), ``dof`` (stored coordinates, >= dim),
    ``param_names`` (columns of theta) with ``_defaults`` (the value of each parameter when a
    key is not given) and ``_signs`` (``"positive"`` or ``"nonnegative"`` per parameter),
    ``kinematic`` (True: no eq. 1, no velocity state; the stored state is what the model's
    own stepper, listed in regionform.engine.stepper_registry.KINEMATIC_STEPPERS, integrates). Models of
    eq. 1 implement the dynamics below.
    """

    name: str = ""
    dof: int = 0
    dim: int = 2
    kinematic: bool = False
    param_names: tuple[str, ...] = ()
    _defaults = MappingProxyType({})
    _signs = MappingProxyType({})

    def __repr__(self) -> str:
        return f"make_model({self.name!r})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))

    # --- parameters ---------------------------------------------------------------

    def parameters(self, n_robots: int, **params) -> np.ndarray:
        """The true theta, shape (n_robots, p), from scalars or per-robot lists.

        Keys are ``param_names``; a missing key takes its default. Raises
        :class:`ParameterError` naming the key (``n_robots`` for a bad robot count).
        """
        if isinstance(n_robots, (bool, np.bool_)) or not isinstance(n_robots, numbers.Integral) or n_robots < 1:
            raise ParameterError("n_robots", f"must be a whole number >= 1, got {n_robots!r}")
        n_robots = int(n_robots)
        for key in params:
            if key not in self.param_names:
                raise ParameterError(
                    key,
                    f"unknown parameter of the {self.name!r} model (allowed: {', '.join(self.param_names)})"
                    + did_you_mean(key, self.param_names),
                )
        theta = np.empty((n_robots, len(self.param_names)))
        for column, key in enumerate(self.param_names):
            theta[:, column] = _per_robot(key, params.get(key, self._defaults[key]), n_robots, self._signs[key])
        return theta

    # --- the model (eqs. 1, 2, 18) -----------------------------------------------

    def accel(self, q, v, u, theta) -> np.ndarray:
        """q'' solving eq. 1 for the true theta, shape (N, dof)."""
        raise NotImplementedError

    def regressor(self, q, v, xr_dot, xr_ddot) -> np.ndarray:
        """Y of eq. 18, shape (N, dof, p): Y theta = M xr'' + C(q, v) xr' + D(q, v) xr' + g."""
        raise NotImplementedError

    def y_theta(self, q, v, xr_dot, xr_ddot, theta) -> np.ndarray:
        """Y theta (eq. 18, used in eq. 19), shape (N, dof)."""
        return np.einsum("nkp,np->nk", self.regressor(q, v, xr_dot, xr_ddot), theta)

    def y_transpose_s(self, q, v, xr_dot, xr_ddot, s) -> np.ndarray:
        """Y^T s (the adaptation law, eq. 20, without -L), shape (N, p)."""
        return np.einsum("nkp,nk->np", self.regressor(q, v, xr_dot, xr_ddot), s)

    def mass_matrix(self, q, theta) -> np.ndarray:
        """M(q), shape (N, dof, dof); symmetric positive definite (Property 1)."""
        raise NotImplementedError

    def coriolis_matrix(self, q, v, theta) -> np.ndarray:
        """C(q, q'), shape (N, dof, dof); s^T (M' - 2 C) s = 0 (Property 2)."""
        raise NotImplementedError

    def damping_matrix(self, q, v, theta) -> np.ndarray:
        """D(q, q'), shape (N, dof, dof); positive definite when the damping is > 0 (Property 3)."""
        raise NotImplementedError

    def gravity(self, q, theta) -> np.ndarray:
        """g(q), shape (N, dof). Zero for both models here: they move in a horizontal plane."""
        return np.zeros(np.shape(q))

    def kinetic(self, q, s, theta) -> np.ndarray:
        """1/2 s^T M(q) s per robot, shape (N,): the first term of eq. 22."""
        return 0.5 * np.einsum("nk,nkl,nl->n", s, self.mass_matrix(q, theta), s)

    def dissipation(self, q, v, s, theta) -> np.ndarray:
        """s^T D(q, v) s per robot, shape (N,): it appears in dV/dt (after eq. 24)."""
        return np.einsum("nk,nkl,nl->n", s, self.damping_matrix(q, v, theta), s)


class PointMassModel(DynamicsModel):
    """The paper's robots (sec. IV): M = m I, C = 0, D = d I, g = 0, theta = (m, d).

    The regressor is Y = [xr'', xr'] (a (dof, 2) matrix per robot), so
    Y theta = m xr'' + d xr' (eq. 18). Mass must be > 0, damping >= 0.
    """

    name = "point_mass"
    dof = 2
    param_names = ("mass", "damping")
    _defaults = MappingProxyType({"mass": 1.0, "damping": 0.0})
    _signs = MappingProxyType({"mass": _POSITIVE, "damping": _NONNEGATIVE})

    def accel(self, q, v, u, theta):
        # eq. 1: m q'' + d q' = u
        return (u - theta[:, 1:2] * v) / theta[:, 0:1]

    def regressor(self, q, v, xr_dot, xr_ddot):
        return np.stack((xr_ddot, xr_dot), axis=-1)

    def y_theta(self, q, v, xr_dot, xr_ddot, theta):
        return theta[:, 0:1] * xr_ddot + theta[:, 1:2] * xr_dot

    def y_transpose_s(self, q, v, xr_dot, xr_ddot, s):
        out = np.empty((s.shape[0], 2))
        out[:, 0] = np.einsum("nk,nk->n", xr_ddot, s)
        out[:, 1] = np.einsum("nk,nk->n", xr_dot, s)
        return out

    def mass_matrix(self, q, theta):
        return theta[:, 0, None, None] * np.eye(self.dof)

    def coriolis_matrix(self, q, v, theta):
        return np.zeros((np.shape(q)[0], self.dof, self.dof))

    def damping_matrix(self, q, v, theta):
        return theta[:, 1, None, None] * np.eye(self.dof)

    def kinetic(self, q, s, theta):
        return 0.5 * theta[:, 0] * np.einsum("nk,nk->n", s, s)

    def dissipation(self, q, v, s, theta):
        return theta[:, 1] * np.einsum("nk,nk->n", s, s)


def _to_body(cos_psi, sin_psi, w):
    """Components of earth-frame vectors w (N, 3) in the body frame: R(psi)^T w."""
    return (cos_psi * w[:, 0] + sin_psi * w[:, 1], -sin_psi * w[:, 0] + cos_psi * w[:, 1], w[:, 2])


def _to_earth(cos_psi, sin_psi, b0, b1, b2):
    """R(psi) b for body-frame components b, as an (N, 3) array."""
    out = np.empty((np.shape(b0)[0], 3))
    out[:, 0] = cos_psi * b0 - sin_psi * b1
    out[:, 1] = sin_psi * b0 + cos_psi * b1
    out[:, 2] = b2
    return out


def _rotation(psi):
    """The body-to-earth rotation R(psi) as (N, 3, 3): q' = R nu."""
    c, s = np.cos(psi), np.sin(psi)
    rot = np.zeros((psi.shape[0], 3, 3))
    rot[:, 0, 0] = c
    rot[:, 0, 1] = -s
    rot[:, 1, 0] = s
    rot[:, 1, 1] = c
    rot[:, 2, 2] = 1.0
    return rot


def _conjugate(rot, body):
    """R B R^T for per-robot matrices B (N, 3, 3)."""
    return np.einsum("nij,njk,nlk->nil", rot, body, rot)


class VesselModel(DynamicsModel):
    r"""Fossen's 3-DOF surface vessel (the paper's ref. [17]) in earth-fixed coordinates.

    q = (x, y, psi); body velocities nu = (u, v, r) = R(psi)^T q' with

        R(psi) = [[cos psi, -sin psi, 0], [sin psi, cos psi, 0], [0, 0, 1]],  R' = R S(r),
        S(r) = [[0, -r, 0], [r, 0, 0], [0, 0, 0]]  (so psi' = r).

    Body frame: M_b nu' + C_b(nu) nu + D_b(nu) nu = tau with M_b = diag(m11, m22, m33),
    C_b(nu) = [[0, 0, -m22 v], [0, 0, m11 u], [m22 v, -m11 u, 0]] (skew-symmetric) and
    D_b(nu) = diag(d11 + d11q |u|, d22 + d22q |v|, d33 + d33q |r|).

    Earth frame (the form of eq. 1). From q' = R nu, nu = R^T q' and
    nu' = R^T q'' + (R^T)' q' = R^T q'' - S(r) R^T q' (since (R^T)' = S^T R^T = -S R^T).
    Substituting and multiplying by R, with u = R tau:

        M(q)     = R M_b R^T,
        C(q, q') = R (C_b(nu) - M_b S(r)) R^T,
        D(q, q') = R D_b(nu) R^T,          g = 0.

    Property 2: M' = R S M_b R^T - R M_b S R^T, so M' - 2 C = R (S M_b + M_b S - 2 C_b) R^T;
    S M_b + M_b S = [[0, -(m11 + m22) r, 0], [(m11 + m22) r, 0, 0], [0, 0, 0]] and C_b are
    skew-symmetric, hence s^T (M' - 2 C) s = 0.

    Regressor (eq. 18). With a = R^T xr'', w = R^T xr' (body components), the body-frame
    Y_b theta = M_b a + (C_b(nu) - M_b S(r)) w + D_b(nu) w has, for theta =
    (m11, m22, m33, d11, d22, d33, d11q, d22q, d33q), the rows

        surge: [a1 + r w2, -v w3, 0,  w1, 0,  0,  |u| w1, 0,      0     ]
        sway:  [u w3,      a2 - r w1, 0, 0, w2, 0, 0,     |v| w2, 0     ]
        yaw:   [-u w2,     v w1,  a3, 0,  0,  w3, 0,      0,      |r| w3]

    and Y = R Y_b. With xr = q it reduces to Fossen's m11 u' - m22 v r + d11 u + ... = tau1.

    Default parameters: CyberShip II, the 1:70 model supply ship of NTNU's marine
    cybernetics laboratory (Skjetne, Fossen and Kokotovic, "Adaptive maneuvering, with
    experiments, for a model ship in a marine control laboratory", Automatica 41, 2005),
    restricted to the diagonal model above: mass 23.8 kg and yaw inertia 1.76 kg m^2 plus
    added mass -X_u' = 2.0, -Y_v' = 10.0, -N_r' = 1.0 give m11 = 25.8, m22 = 33.8,
    m33 = 2.76; linear damping -X_u = 0.72, -Y_v = 0.86, -N_r = 1.9; quadratic damping
    -X_|u|u = 1.33, -Y_|v|v = 36.3, -N_|r|r = 0.75 (SI units, rounded; the off-diagonal
    terms x_g, Y_r, N_v, ... of the full model are left out). Masses must be > 0 and
    dampings >= 0; D is positive definite when the three linear dampings are > 0.
    """

    name = "vessel"
    dof = 3
    param_names = ("m11", "m22", "m33", "d11", "d22", "d33", "d11q", "d22q", "d33q")
    _defaults = MappingProxyType({"m11": 25.8, "m22": 33.8, "m33": 2.76, "d11": 0.72, "d22": 0.86,
                                  "d33": 1.9, "d11q": 1.33, "d22q": 36.3, "d33q": 0.75})
    _signs = MappingProxyType({key: (_POSITIVE if key.startswith("m") else _NONNEGATIVE) for key in param_names})

    def accel(self, q, v, u, theta):
        m11, m22, m33, d11, d22, d33, d11q, d22q, d33q = theta.T
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        nu_u, nu_v, nu_r = _to_body(c, s, v)
        tau_u, tau_v, tau_r = _to_body(c, s, u)
        # body-frame eq. 1: nu' = M_b^-1 (tau - C_b(nu) nu - D_b(nu) nu)
        du = (tau_u + m22 * nu_v * nu_r - (d11 + d11q * np.abs(nu_u)) * nu_u) / m11
        dv = (tau_v - m11 * nu_u * nu_r - (d22 + d22q * np.abs(nu_v)) * nu_v) / m22
        dr = (tau_r - (m22 - m11) * nu_u * nu_v - (d33 + d33q * np.abs(nu_r)) * nu_r) / m33
        # q'' = R' nu + R nu' = R (nu' + S(r) nu)
        return _to_earth(c, s, du - nu_r * nu_v, dv + nu_r * nu_u, dr)

    def regressor(self, q, v, xr_dot, xr_ddot):
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        nu_u, nu_v, nu_r = _to_body(c, s, v)
        w1, w2, w3 = _to_body(c, s, xr_dot)
        a1, a2, a3 = _to_body(c, s, xr_ddot)
        body = np.zeros((q.shape[0], 3, 9))
        body[:, 0, 0] = a1 + nu_r * w2
        body[:, 0, 1] = -nu_v * w3
        body[:, 0, 3] = w1
        body[:, 0, 6] = np.abs(nu_u) * w1
        body[:, 1, 0] = nu_u * w3
        body[:, 1, 1] = a2 - nu_r * w1
        body[:, 1, 4] = w2
        body[:, 1, 7] = np.abs(nu_v) * w2
        body[:, 2, 0] = -nu_u * w2
        body[:, 2, 1] = nu_v * w1
        body[:, 2, 2] = a3
        body[:, 2, 5] = w3
        body[:, 2, 8] = np.abs(nu_r) * w3
        earth = np.empty_like(body)
        earth[:, 0] = c[:, None] * body[:, 0] - s[:, None] * body[:, 1]
        earth[:, 1] = s[:, None] * body[:, 0] + c[:, None] * body[:, 1]
        earth[:, 2] = body[:, 2]
        return earth

    def y_theta(self, q, v, xr_dot, xr_ddot, theta):
        m11, m22, m33, d11, d22, d33, d11q, d22q, d33q = theta.T
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        nu_u, nu_v, nu_r = _to_body(c, s, v)
        w1, w2, w3 = _to_body(c, s, xr_dot)
        a1, a2, a3 = _to_body(c, s, xr_ddot)
        f1 = m11 * (a1 + nu_r * w2) - m22 * nu_v * w3 + (d11 + d11q * np.abs(nu_u)) * w1
        f2 = m11 * nu_u * w3 + m22 * (a2 - nu_r * w1) + (d22 + d22q * np.abs(nu_v)) * w2
        f3 = -m11 * nu_u * w2 + m22 * nu_v * w1 + m33 * a3 + (d33 + d33q * np.abs(nu_r)) * w3
        return _to_earth(c, s, f1, f2, f3)

    def y_transpose_s(self, q, v, xr_dot, xr_ddot, s):
        c, sn = np.cos(q[:, 2]), np.sin(q[:, 2])
        nu_u, nu_v, nu_r = _to_body(c, sn, v)
        w1, w2, w3 = _to_body(c, sn, xr_dot)
        a1, a2, a3 = _to_body(c, sn, xr_ddot)
        # Y^T s = Y_b^T R^T s: project s on the body axes once
        s1, s2, s3 = _to_body(c, sn, s)
        out = np.empty((q.shape[0], 9))
        out[:, 0] = s1 * (a1 + nu_r * w2) + s2 * nu_u * w3 - s3 * nu_u * w2
        out[:, 1] = -s1 * nu_v * w3 + s2 * (a2 - nu_r * w1) + s3 * nu_v * w1
        out[:, 2] = s3 * a3
        out[:, 3] = s1 * w1
        out[:, 4] = s2 * w2
        out[:, 5] = s3 * w3
        out[:, 6] = s1 * np.abs(nu_u) * w1
        out[:, 7] = s2 * np.abs(nu_v) * w2
        out[:, 8] = s3 * np.abs(nu_r) * w3
        return out

    def mass_matrix(self, q, theta):
        body = np.zeros((q.shape[0], 3, 3))
        body[:, [0, 1, 2], [0, 1, 2]] = theta[:, 0:3]
        return _conjugate(_rotation(q[:, 2]), body)

    def coriolis_matrix(self, q, v, theta):
        m11, m22 = theta[:, 0], theta[:, 1]
        rot = _rotation(q[:, 2])
        nu = np.einsum("nji,nj->ni", rot, v)
        nu_u, nu_v, nu_r = nu[:, 0], nu[:, 1], nu[:, 2]
        body = np.zeros((q.shape[0], 3, 3))  # C_b(nu) - M_b S(r)
        body[:, 0, 1] = m11 * nu_r
        body[:, 0, 2] = -m22 * nu_v
        body[:, 1, 0] = -m22 * nu_r
        body[:, 1, 2] = m11 * nu_u
        body[:, 2, 0] = m22 * nu_v
        body[:, 2, 1] = -m11 * nu_u
        return _conjugate(rot, body)

    def _body_damping(self, nu, theta):
        return theta[:, 3:6] + theta[:, 6:9] * np.abs(nu)

    def damping_matrix(self, q, v, theta):
        rot = _rotation(q[:, 2])
        nu = np.einsum("nji,nj->ni", rot, v)
        body = np.zeros((q.shape[0], 3, 3))
        body[:, [0, 1, 2], [0, 1, 2]] = self._body_damping(nu, theta)
        return _conjugate(rot, body)

    def kinetic(self, q, s, theta):
        c, sn = np.cos(q[:, 2]), np.sin(q[:, 2])
        s1, s2, s3 = _to_body(c, sn, s)
        return 0.5 * (theta[:, 0] * s1 * s1 + theta[:, 1] * s2 * s2 + theta[:, 2] * s3 * s3)

    def dissipation(self, q, v, s, theta):
        c, sn = np.cos(q[:, 2]), np.sin(q[:, 2])
        nu = np.column_stack(_to_body(c, sn, v))
        sb = np.column_stack(_to_body(c, sn, s))
        return np.einsum("nk,nk->n", self._body_damping(nu, theta), sb * sb)


class PointMass3DModel(PointMassModel):
    """The paper's point mass in space: M = m I3, C = 0, D = d I3, theta = (m, d).

    Fully actuated vehicles in a position loop (an underwater vehicle, a quadrotor): g = 0
    because the vehicle's own loop holds its weight (buoyancy, hover thrust). dof = dim = 3;
    every method is PointMassModel's, which never assumed the plane.
    """

    name = "point_mass_3d"
    dof = 3
    dim = 3
