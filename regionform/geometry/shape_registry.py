"""The region-shape registry: every shape a scenario's ``region.shape`` can name.

A shape is a builder of :class:`~regionform.geometry.regions.Region` (an intersection of objectives
f_l(x - x_o) <= 0, eq. 3) with its required and optional keys: the planar ones in
regionform.geometry.regions, the 3-D ones in regionform.geometry.regions3d. A new shape is its builder plus one
entry in the builder module's table; tests/test_registries.py checks that every shape is
documented and has its FMI code (or is listed as having no scalar form).
"""

from __future__ import annotations

from typing import NamedTuple

from ..errors import ParameterError, closest_match
from .regions import PLANAR_SHAPE_SPECS, SHAPES, Region, make_planar_region
from .regions3d import SHAPE_KEYS_3D, SHAPES_3D, make_region_3d

__all__ = ["SHAPES", "SHAPES_3D", "SHAPE_REGISTRY", "ShapeEntry", "make_region", "Region"]


class ShapeEntry(NamedTuple):
    dim: int
    required: tuple[str, ...]
    optional: tuple[str, ...]
    fmi_code: int | None  # the FMU's region.shape Integer (FMI 2.0 has no strings); None: no scalar form

    @property
    def keys(self) -> tuple[str, ...]:
        return self.required + self.optional


# "primitives" (a list of objective tables) has no scalar form: FMUs cannot take it.
_FMI_CODES = {"ring": 1, "crescent": 2, "circle": 3, "ellipse": 4, "rectangle": 5, "square": 6, "triangle": 7,
              "polygon": 8, "sphere": 11, "spherical_shell": 12, "ellipsoid": 13, "box": 14, "cylinder": 15}
SHAPE_REGISTRY: dict[str, ShapeEntry] = {
    **{name: ShapeEntry(2, required, optional, _FMI_CODES.get(name))
       for name, (required, optional, _) in PLANAR_SHAPE_SPECS.items()},
    **{name: ShapeEntry(3, required, optional, _FMI_CODES.get(name)) for name, (required, optional) in SHAPE_KEYS_3D.items()},
}


def make_region(shape: str, **params) -> Region:
    """The region ``shape`` (one of :data:`SHAPES` or :data:`SHAPES_3D`) with its keys; raises ParameterError(key, message)."""
    if not isinstance(shape, str) or shape not in SHAPE_REGISTRY:
        close = closest_match(shape, SHAPES + SHAPES_3D)
        hint = f"did you mean {close!r}? " if close is not None else ""
        raise ParameterError("shape", f"unknown shape {shape!r}; {hint}(known: {', '.join(SHAPES + SHAPES_3D)})")
    if SHAPE_REGISTRY[shape].dim == 3:
        return make_region_3d(shape, **params)
    return make_planar_region(shape, **params)
