"""Every closed set of choices, once: ``Literal`` types that the config, the constructors and the
command line all use, and :func:`options` to list or check them.
"""

from __future__ import annotations

import typing
from typing import Any, Literal, TypeVar

__all__ = [
    "ControllerType",
    "NetworkName",
    "TrajectoryShape",
    "Plane",
    "BoundMode",
    "FilterOrder",
    "InitMode",
    "DType",
    "StabilityPolicy",
    "EmbeddedRobot",
    "options",
    "check_choice",
]

ControllerType = Literal["nn_observer", "nn_filtered", "lagrangian"]
NetworkName = Literal["M", "B", "g", "tau"]
TrajectoryShape = Literal["circle", "figure_eight", "point_to_point", "sweep"]
Plane = Literal["xy", "xz", "yz"]
BoundMode = Literal["stop", "projection"]  # eq. (61): the paper's stop rule, or projection
FilterOrder = Literal[1, 2, 3]
InitMode = Literal["zero", "random"]
DType = Literal["float32", "float64"]
StabilityPolicy = Literal["raise", "warn", "ignore"]
EmbeddedRobot = Literal["puma560", "ur5e", "panda", "fr3"]


_T = TypeVar("_T")


def options(choice_type: object) -> tuple[Any, ...]:
    """The values of a ``Literal`` type, in declaration order: ``options(BoundMode)``."""
    return typing.get_args(choice_type)


def check_choice(value: _T, choice_type: object, name: str, error: type[Exception] = ValueError) -> _T:
    """Return ``value`` if it is one of ``choice_type``'s values, else raise ``error`` naming ``name``."""
    allowed = options(choice_type)
    if isinstance(value, bool) or value not in allowed:
        raise error(f"{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value
