"""Reference ECU controllers as pure algorithms (no CAN): see docs/controllers.md."""

from .base import Command, Controller, ControllerStatus, Measurement, Nominal
from .registry import CONTROLLERS, make_controller, parameter_names

__all__ = [
    "CONTROLLERS", "Command", "Controller", "ControllerStatus", "Measurement", "Nominal",
    "make_controller", "parameter_names",
]
