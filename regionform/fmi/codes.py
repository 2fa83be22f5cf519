"""The codes and keys of FMU parameters, and the region and path tables they decode to.

The enumerations (``region.shape``, ``path.kind``, the region's rotation and scale kinds) are
generated from the registries of region shapes, path kinds and frame motions, each entry of
which carries its FMI code. regionform.fmi.table declares the variables from these,
regionform.fmi.variables maps scenarios to and from them, and regionform.fmi.groups does both
for the [[groups]] parameters.
"""

from __future__ import annotations

from ..errors import ParameterError, RegionformError
from ..geometry.shape_registry import SHAPE_REGISTRY, make_region
from ..motion.path_registry import PATH_REGISTRY
from ..motion.region_motion import LAW_KEYS, ROTATION_FMI_CODES, SCALE_FMI_CODES
from .units import ADAPTATION_GAIN_UNITS, GAIN_UNITS, ks_unit

SHAPE_CODES = {n: e.fmi_code for n, e in SHAPE_REGISTRY.items() if e.dim == 2 and e.fmi_code is not None}
SHAPE_KEYS = {n: e.keys for n, e in SHAPE_REGISTRY.items() if e.fmi_code is not None}
PATH_CODES = {n: e.fmi_code for n, e in PATH_REGISTRY.items() if 2 in e.dims}
# path.waypoint[k].t/.x/.y, k = 1..MAX_WAYPOINTS: a waypoint path's knots (times, not speed)
MAX_WAYPOINTS = 16
# FMUs built for 3-D robots (--dim 3) use these codes and keys instead
SHAPE_CODES_3D = {n: e.fmi_code for n, e in SHAPE_REGISTRY.items() if e.dim == 3 and e.fmi_code is not None}
REGION_SCALARS_3D = ("r1", "r2", "radius", "a", "b", "c", "width", "depth", "height", "yaw", "pitch", "roll")
PATH_CODES_3D = {n: e.fmi_code for n, e in PATH_REGISTRY.items() if 3 in e.dims}
AXES = ("x", "y", "z")
# a waypoint path's speed becomes knot times in the FMU (path.waypoint[k].t)
PATH_KEYS = {n: tuple(k for k in e.keys if k != "speed") for n, e in PATH_REGISTRY.items()}
# A rotating / scaling region (regionform.motion.region_motion): kind codes, 0 = no such motion. Waypoint
# motions (tables of times and values) have no scalar form.
ROTATION_CODES = {n: code for n, code in ROTATION_FMI_CODES.items() if code is not None}
SCALE_CODES = {n: code for n, code in SCALE_FMI_CODES.items() if code is not None}
MOTION_KEYS = {n: required + optional for n, (required, optional) in LAW_KEYS.items()
               if ROTATION_FMI_CODES.get(n) is not None or SCALE_FMI_CODES.get(n) is not None}
MAX_VERTICES = 8
# reference.derivatives: where the external reference's velocity and acceleration come from
REFERENCE_DERIVATIVE_CODES = {"given": 0, "differenced": 1}
MAX_OBJECTIVES = 8
VECTOR_KEYS = {"center", "offset", "start", "position", "velocity"}
UNITS = {"r1": "m", "r2": "m", "radius": "m", "a": "m", "b": "m", "angle": "deg", "width": "m", "height": "m",
         "side": "m", "period": "s", "phase": "deg", "c": "m", "depth": "m", "yaw": "deg", "pitch": "deg",
         "roll": "deg", "climb": "m/s"}


def _enum_doc(codes):
    return ", ".join(f"{v} = {k}" for k, v in codes.items())


def _code_range(codes, *extra) -> dict:
    """min/max of an Integer code variable holding one of ``codes`` (or one of ``extra``)."""
    values = [*codes.values(), *extra]
    return {"min": min(values), "max": max(values)}


def _gain_parameters(par, model, prefix: str, who: str) -> None:
    """The gains of eqs. 6, 12-14, 19 and 20 (tunable: a new value acts from the next step on),
    as ``{prefix}Ks[k]`` ...; ``who`` ("group 2 ") starts their descriptions."""
    for k in range(1, model.dof + 1):
        par(f"{prefix}Ks[{k}]", ks_unit(k, model.dim), f"{who}K_s diagonal entry {k} (eq. 19, > 0)", min=0.0,
            tunable=True)
    par(f"{prefix}kp", GAIN_UNITS["kp"], f"{who}k_p, gain of the region and spacing forces in u (eq. 19, > 0)",
        min=0.0, tunable=True)
    par(f"{prefix}kij", GAIN_UNITS["kij"], f"{who}k_ij, weight of the spacing potential (eqs. 12-13, > 0)",
        min=0.0, tunable=True)
    for k in range(1, MAX_OBJECTIVES + 1):
        par(f"{prefix}kl[{k}]", GAIN_UNITS["kl"], f"{who}k_l of region objective {k} (eq. 6, > 0); unused beyond "
            "the region's objectives", start=1.0, min=0.0, tunable=True)
    par(f"{prefix}alpha", GAIN_UNITS["alpha"], f"{who}alpha, weight of the region force in x_r' (eq. 14, > 0)",
        min=0.0, tunable=True)
    par(f"{prefix}gamma", GAIN_UNITS["gamma"], f"{who}gamma, weight of the spacing force in x_r' (eq. 14, > 0)",
        min=0.0, tunable=True)
    if not prefix.startswith("group"):
        par(f"{prefix}adapt", "", "adapt the parameter estimates (eq. 20); false: fixed estimates", "Boolean", True,
            tunable=True)
    for k, pname in enumerate(model.param_names, start=1):
        par(f"{prefix}adaptation_gain[{k}]", ADAPTATION_GAIN_UNITS[pname],
            f"{who}L diagonal entry for {pname} (eq. 20, > 0)", start=1.0, min=0.0, tunable=True)


def _region_limits(key: str) -> dict:
    """Lengths are >= 0; angles are free."""
    return {} if UNITS[key] == "deg" else {"min": 0.0}


def decode(code, codes, name: str, *, also: str = "") -> str:
    """The name whose code (``codes``: name -> code) is ``int(code)``; a RegionformError naming
    the variable ``name`` and listing ``also`` then every code when there is none."""
    code = int(code)
    names = {v: k for k, v in codes.items()}
    if code not in names:
        raise RegionformError(f"{name}: {code} is not one of {also}{_enum_doc(codes)}")
    return names[code]


def _waypoint_table(values, prefix: str) -> dict:
    """The waypoint path table that ``values`` describe (keys ``path.n_waypoints`` ...)."""
    n = int(values["path.n_waypoints"])
    if not 2 <= n <= MAX_WAYPOINTS:
        raise RegionformError(f"{prefix}path.n_waypoints: {n} is not in 2..{MAX_WAYPOINTS}")
    rows = range(1, n + 1)
    return {"points": [[float(values[f"path.waypoint[{k}].x"]), float(values[f"path.waypoint[{k}].y"])] for k in rows],
            "times": [float(values[f"path.waypoint[{k}].t"]) for k in rows]}


def _motion_tables(values) -> dict:
    """The region's rotation / scale tables that FMU parameter ``values`` describe."""
    tables = {}
    for which, codes in (("rotation", ROTATION_CODES), ("scale", SCALE_CODES)):
        code = int(values[f"region.{which}.kind"])
        if code == 0:
            continue
        kind = decode(code, codes, f"region.{which}.kind", also="0 = none, ")
        tables[which] = {"kind": kind, **{key: float(values[f"region.{which}.{key}"]) for key in MOTION_KEYS[kind]}}
    return tables


def _xy(prefix, key, values, dim=2):
    return [float(values[f"{prefix}.{key}_{axis}"]) for axis in AXES[:dim]]


def region_and_path(values, dim: int = 2, prefix: str = "", *, motion: bool = False,
                    path_codes: dict | None = None) -> tuple[dict, dict]:
    """The region and path tables that ``values`` (keyed region.* / path.*) describe; ``prefix``
    is put back in front of the names in messages; ``motion`` adds the region's rotation /
    scale tables (after its shape keys, decoded before the path); ``path_codes`` replaces
    the path kinds these values may hold."""
    shape_codes, own_path_codes = (SHAPE_CODES, PATH_CODES) if dim == 2 else (SHAPE_CODES_3D, PATH_CODES_3D)
    path_codes = own_path_codes if path_codes is None else path_codes
    shape = decode(values["region.shape"], shape_codes, f"{prefix}region.shape")
    region: dict = {"shape": shape}
    for key in SHAPE_KEYS[shape]:
        if key == "vertices":
            nv = int(values["region.n_vertices"])
            if not 3 <= nv <= MAX_VERTICES:
                raise RegionformError(f"{prefix}region.n_vertices: {nv} is not in 3..{MAX_VERTICES}")
            region["vertices"] = [
                [float(values[f"region.vertex[{k}].x"]), float(values[f"region.vertex[{k}].y"])] for k in range(1, nv + 1)
            ]
        elif key in VECTOR_KEYS:
            region[key] = _xy("region", key, values, dim)
        else:
            region[key] = float(values[f"region.{key}"])
    if motion:
        region.update(_motion_tables(values))

    kind = decode(values["path.kind"], path_codes, f"{prefix}path.kind")
    path: dict = {"kind": kind}
    if kind == "waypoints":
        path.update(_waypoint_table(values, prefix))
        return region, path
    for key in PATH_KEYS[kind]:
        if key in VECTOR_KEYS:
            path[key] = _xy("path", key, values, dim)
        elif key == "clockwise":
            path[key] = bool(values["path.clockwise"])
        else:
            path[key] = float(values[f"path.{key}"])
    return region, path


def _kl_for(region: dict, values) -> list[float]:
    """k_l for as many objectives as the region has (an invalid region keeps one value, so
    that the scenario validation reports the region's own error)."""
    params = {k: v for k, v in region.items() if k not in ("shape", "rotation", "scale")}
    try:
        n_objectives = make_region(region["shape"], **params).n_objectives
    except ParameterError:
        n_objectives = 1
    return [float(values[f"controller.kl[{k}]"]) for k in range(1, min(n_objectives, MAX_OBJECTIVES) + 1)]
