"""The reference-path registry: every kind a scenario's ``path.kind`` can name.

A path kind is a builder of :class:`~regionform.motion.paths.Path` (x_o(t) with x_o' and x_o'' in
closed form, eqs. 14-15) and its keys: the planar kinds in regionform.motion.paths, the 3-D ones in
regionform.motion.paths3d. A new kind is its builder plus one entry in the builder module's tables
and one here (its FMI code); tests/test_registries.py checks that every kind is documented
and has its FMI code (or is listed as having no scalar form).
"""

from __future__ import annotations

from typing import NamedTuple

from ..errors import ParameterError, did_you_mean
from .paths import PATH_KEYS, PATHS, PLANAR_PATH_BUILDERS, Path
from .paths3d import PATH_KEYS_3D, PATHS_3D, SPATIAL_PATH_BUILDERS

__all__ = ["PATHS", "PATHS_3D", "PATH_REGISTRY", "PathEntry", "make_path", "Path"]
_SPATIAL = tuple(PATH_KEYS_3D)


class PathEntry(NamedTuple):
    dims: tuple[int, ...]        # 2, 3 or both
    keys: tuple[str, ...]        # every key the kind takes
    required: tuple[str, ...]
    fmi_code: int                # the FMU's path.kind Integer (FMI 2.0 has no strings)


_FMI_CODES = {"paper": 1, "static": 2, "line": 3, "circle": 4, "helix": 5, "waypoints": 6}
PATH_REGISTRY: dict[str, PathEntry] = {
    kind: PathEntry(tuple(d for d, table in ((2, PATH_KEYS), (3, PATH_KEYS_3D)) if kind in table),
                    *(PATH_KEYS.get(kind) or PATH_KEYS_3D[kind]), _FMI_CODES[kind])
    for kind in PATHS + PATHS_3D
}


def make_path(kind: str, *, dim: int = 2, **params) -> Path:
    """Build the reference path x_o(t) of the given ``kind`` (one of :data:`PATHS`).

    ``dim = 3`` (robots in space) builds ``static`` and ``line`` from 3-vectors and allows
    ``helix`` (:data:`PATHS_3D`); the planar kinds are refused there, and the helix in the plane.

    Raises :class:`ParameterError` naming the offending key: ``kind`` for an unknown
    kind, the key itself for an unknown, missing or invalid parameter.
    """
    if not isinstance(kind, str) or kind not in PATHS + PATHS_3D:
        raise ParameterError(
            "kind", f"unknown path kind {kind!r} (choose one of {', '.join(PATHS + PATHS_3D)})"
            + did_you_mean(kind, PATHS + PATHS_3D)
        )
    if isinstance(dim, bool) or dim not in (2, 3):
        raise ParameterError("dim", f"must be 2 or 3, got {dim!r}")
    if (dim == 3) != (kind in PATHS_3D) and kind not in ("static", "line"):
        where = "3-D only (dim = 3, robots in space)" if kind in PATHS_3D else "planar only"
        raise ParameterError("kind", f"the {kind!r} path is {where} (3-D paths: {', '.join(_SPATIAL)})")
    return (SPATIAL_PATH_BUILDERS if dim == 3 else PLANAR_PATH_BUILDERS)[kind](params)
