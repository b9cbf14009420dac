"""make_controller: the reference controllers by name, with validated parameter overrides."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Any

from hil.errors import ControllerError, did_you_mean
from plant_rt.params import PlantParams

from .base import Controller, Nominal
from .dissipation import DissipationController, DissipationParams
from .ladrc import LadrcController, LadrcParams
from .pi import PiController, PidController, PidParams, PiParams
from .traditional import TraditionalController, TraditionalParams

MAX_MAGNITUDE = 1e12  # |value| of any numeric controller parameter (docs/controllers.md)

CONTROLLERS: dict[str, tuple[type, type]] = {
    "ladrc": (LadrcController, LadrcParams),
    "pi": (PiController, PiParams),
    "pid": (PidController, PidParams),
    "dissipation": (DissipationController, DissipationParams),
    "traditional": (TraditionalController, TraditionalParams),
}


def parameter_names(name: str) -> list[str]:
    """The override keys a controller accepts (fields of its parameter dataclass)."""
    return [f.name for f in fields(_lookup(name)[1])]


def _lookup(name: str) -> tuple[type, type]:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ControllerError(f"unknown controller {name!r}{did_you_mean(name, CONTROLLERS)} "
                              f"(known: {', '.join(CONTROLLERS)})") from None


def _check_type(name: str, key: str, default: Any, value: Any) -> None:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif default is None:  # optional number (u_dc_ref)
        ok = value is None or number
    else:
        ok = number
    if ok and number and not (math.isfinite(value) and abs(value) <= MAX_MAGNITUDE):
        # fail closed: .inf, .nan or 1e300 give garbage commands (or overflow in the gains)
        raise ControllerError(f"parameter {key!r} for controller {name!r}: expected a finite number of magnitude "
                              f"<= {MAX_MAGNITUDE:g}, got {value!r}")
    if not ok:
        kind = "an integer" if isinstance(default, int) and not isinstance(default, bool) else "a number"
        raise ControllerError(f"parameter {key!r} for controller {name!r}: expected {kind} like {default!r}, got {value!r}")


def make_controller(name: str, nominal: PlantParams | None = None, T: float = 1e-3, **overrides: Any) -> Controller:
    """A fresh controller; nominal gives the datasheet values (default: the "paper" set)."""
    cls, par_cls = _lookup(name)
    known = [f.name for f in fields(par_cls)]
    for key in overrides:
        if key not in known:
            raise ControllerError(f"unknown parameter {key!r} for controller {name!r}{did_you_mean(key, known)}")
    defaults = par_cls()
    for key, value in overrides.items():
        _check_type(name, key, getattr(defaults, key), value)
    params = replace(defaults, **overrides)
    try:
        return cls(Nominal.from_plant(nominal or PlantParams()), params, T)
    except ArithmeticError as e:  # gains that overflow: parameters far outside any design
        raise ControllerError(f"controller {name!r}: parameters out of range ({e})") from None
