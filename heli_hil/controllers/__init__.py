"""Controllers by name: ``make_controller(table, rig, dt)``; ``table["name"]`` picks, the rest are parameters."""
from __future__ import annotations

from typing import Any, Mapping

from heli_plant.params import RigParams

from .adrc import AdrcController
from .backstepping import BacksteppingController
from .base import Controller, ControllerConfigError, Reference
from .fuzzy import FuzzyController
from .lqr import LqrController
from .pid import PID, PidController

_CLASSES: dict[str, type[Controller]] = {
    c.name: c for c in (AdrcController, FuzzyController, BacksteppingController, LqrController, PidController)
}
CONTROLLERS: tuple[str, ...] = tuple(_CLASSES)


def controller_class(name: str) -> type[Controller]:
    try:
        return _CLASSES[name]
    except KeyError:
        raise ControllerConfigError(f"controller.name: {name!r} is not one of {', '.join(CONTROLLERS)}") from None


def make_controller(table: Mapping[str, Any], rig: RigParams, dt: float) -> Controller:
    """Build the controller ``table["name"]`` with the table's other keys as its parameters."""
    if not isinstance(table, Mapping):
        raise ControllerConfigError(f"controller: expected a table, got {table!r}")
    if "name" not in table:
        raise ControllerConfigError(f"controller.name: missing (one of {', '.join(CONTROLLERS)})")
    name = table["name"]
    if not isinstance(name, str):
        raise ControllerConfigError(f"controller.name: expected a string, got {name!r}")
    return controller_class(name)(table, rig, dt)


__all__ = ["CONTROLLERS", "PID", "Controller", "ControllerConfigError", "Reference",
           "controller_class", "make_controller"]
