"""The robot-model registry: every model a scenario's ``robots.model`` can name.

A model is a class with the interface of :class:`~regionform.robots.dynamics.DynamicsModel`: it
declares ``name``, ``dim``, ``dof``, ``param_names`` (with defaults and signs, checked by
``parameters()``), ``kinematic`` and ``stepper``. A new model is one module with its class
plus one entry in :data:`ROBOT_MODELS`; tests/test_registries.py checks that every entry is
documented and builds an FMU variable list.
"""

from __future__ import annotations

from ..errors import ParameterError, did_you_mean
from .dynamics import DynamicsModel, PointMass3DModel, PointMassModel, VesselModel
from .unicycle import UnicycleModel

__all__ = ["ROBOT_MODELS", "MODELS", "MODELS_3D", "KINEMATIC_MODELS", "make_model", "DynamicsModel"]

ROBOT_MODELS: dict[str, type[DynamicsModel]] = {
    cls.name: cls for cls in (PointMassModel, VesselModel, PointMass3DModel, UnicycleModel)
}
# planar models of eq. 1; models in space; kinematic models (no eq. 1, their own stepper)
MODELS: tuple[str, ...] = tuple(n for n, c in ROBOT_MODELS.items() if c.dim == 2 and not c.kinematic)
MODELS_3D: tuple[str, ...] = tuple(n for n, c in ROBOT_MODELS.items() if c.dim == 3)
KINEMATIC_MODELS: tuple[str, ...] = tuple(n for n, c in ROBOT_MODELS.items() if c.kinematic)


def make_model(name: str) -> DynamicsModel:
    """The robot model called ``name`` (a key of :data:`ROBOT_MODELS`).

    Raises :class:`ParameterError` with key ``"name"`` for an unknown name.
    """
    if not isinstance(name, str) or name not in ROBOT_MODELS:
        known = MODELS + MODELS_3D + KINEMATIC_MODELS
        raise ParameterError("name", f"unknown dynamics model {name!r} (choose one of {', '.join(known)})"
                             + did_you_mean(name, known))
    return ROBOT_MODELS[name]()
