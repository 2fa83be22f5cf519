"""The FMU's units, machine-readable: every unit name with its SI base-unit exponents.

FMI 2.0 (section 2.2.2) describes a unit by a ``BaseUnit``: the exponents of kg, m, s, A,
K, mol, cd and rad, and ``factor``/``offset`` so that value_SI = factor * value + offset.
Angles are kept apart from pure numbers by the ``rad`` exponent (deg = pi/180 rad).

The controller's gains get the units that make eqs. 14, 19 and 22 of the paper
dimensionally consistent, with every objective f_l in m^2 (the region objectives of
regionform.geometry.regions are scaled so) and the region and spacing forces dxi, drho of eqs. 8
and 13 lengths:

    dxi  = sum_l k_l max(0, f_l) grad f_l          k_l   in 1/m^2 -> dxi in m
    drho = sum_j k_ij max(0, g_ij) grad g_ij        k_ij  in 1/m^2 -> drho in m
    x_r' = x_o' - alpha dxi - gamma drho            alpha, gamma in 1/s
    u    = -K_s s - k_p (alpha dxi + gamma drho)    K_s, k_p in N.s/m (u in N, s in m/s)
    V    = 1/2 s^T M s + 1/2 dtheta^T L^-1 dtheta + ...   in J, so L_k in [theta_k]^2 / J.
"""

from __future__ import annotations

import math

BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

# name -> (exponents {base unit: power}, factor)
UNIT_DEFINITIONS: dict[str, tuple[dict[str, int], float]] = {
    "1": ({}, 1.0),
    "m": ({"m": 1}, 1.0),
    "s": ({"s": 1}, 1.0),
    "kg": ({"kg": 1}, 1.0),
    "rad": ({"rad": 1}, 1.0),
    "deg": ({"rad": 1}, math.pi / 180.0),
    "m/s": ({"m": 1, "s": -1}, 1.0),
    "m/s2": ({"m": 1, "s": -2}, 1.0),
    "1/s": ({"s": -1}, 1.0),
    "1/s2": ({"s": -2}, 1.0),
    "1/m2": ({"m": -2}, 1.0),
    "rad/s": ({"rad": 1, "s": -1}, 1.0),
    "rad/s2": ({"rad": 1, "s": -2}, 1.0),
    "deg/s": ({"rad": 1, "s": -1}, math.pi / 180.0),
    "N.s/m": ({"kg": 1, "s": -1}, 1.0),
    "N.m.s/rad": ({"kg": 1, "m": 2, "s": -1, "rad": -1}, 1.0),
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "kg.s2/m2": ({"kg": 1, "s": 2, "m": -2}, 1.0),
    "kg/m2": ({"kg": 1, "m": -2}, 1.0),
    "s2/kg": ({"kg": -1, "s": 2}, 1.0),
    "1/kg": ({"kg": -1}, 1.0),
    "rad2/(kg.m2)": ({"rad": 2, "kg": -1, "m": -2}, 1.0),
}

# The true robot parameters of eq. 2 (theta columns of regionform.robots.dynamics / .unicycle)
PARAMETER_UNITS = {"mass": "kg", "damping": "N.s/m", "lookahead": "m", "v_max": "m/s", "w_max": "rad/s"}
# The adaptation gain L_k of eq. 20 for each parameter: [theta_k]^2 / J (see the module docstring)
ADAPTATION_GAIN_UNITS = {"mass": "kg.s2/m2", "damping": "kg/m2", "lookahead": "s2/kg", "v_max": "1/kg",
                         "w_max": "rad2/(kg.m2)"}

GAIN_UNITS = {"kp": "N.s/m", "kij": "1/m2", "kl": "1/m2", "alpha": "1/s", "gamma": "1/s", "r": "m"}


def ks_unit(k: int, dim: int) -> str:
    """Unit of K_s entry k (1-based): a force per velocity on a position, a torque per turn
    rate on a coordinate beyond it (a heading)."""
    return "N.s/m" if k <= dim else "N.m.s/rad"


def exponents(unit: str) -> dict[str, int]:
    """The SI exponents of ``unit`` (a KeyError for a unit that has no definition)."""
    return dict(UNIT_DEFINITIONS[unit][0])


def base_unit_attributes(unit: str) -> dict[str, str]:
    """The attributes of ``unit``'s ``<BaseUnit>`` element (exponents that are not 0, factor != 1)."""
    powers, factor = UNIT_DEFINITIONS[unit]
    attributes = {base: str(powers[base]) for base in BASE_UNITS if powers.get(base)}
    if factor != 1.0:
        attributes["factor"] = repr(factor)
    return attributes
