"""Quantities with units, as written in test plans ("13.6 V", "4700 uF", "15 deg/s").

One rule for every value: it is converted to the *native unit of the slot it fills*, described by
a `Native(dimension, scale)` where `scale` is the size of one native unit in SI (rad: 1.0,
deg: pi/180, km/h: 1/3.6).  Native units are SI for plan fields and truth traces (so angles are
rad internally), the DBC unit for decoded DBC signals, and the named unit where a metric's name
says so (lateness_p99_us).  Reports go back in a display unit per dimension (angles in deg).

A plain number is read in the native unit, except where the dimension is an angle, an angular
rate or a speed: there a unit is required (0 excepted), because "ramp_to: 9" would otherwise mean
9 rad and "set: 30" 30 m/s, neither of which anyone means.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass

from hil.errors import UnitError, did_you_mean

DEG = math.pi / 180.0
KMH = 1.0 / 3.6

# dimension -> (article + noun for messages, {unit: size in SI}); the first unit is the SI one.
_TABLE: dict[str, tuple[str, dict[str, float]]] = {
    "voltage": ("a voltage", {"V": 1.0, "mV": 1e-3, "kV": 1e3}),
    "current": ("a current", {"A": 1.0, "mA": 1e-3, "uA": 1e-6, "kA": 1e3}),
    "time": ("a time", {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "min": 60.0, "h": 3600.0}),
    "speed": ("a speed", {"m/s": 1.0, "km/h": KMH, "kph": KMH, "mph": 0.44704}),
    "angle": ("an angle", {"rad": 1.0, "mrad": 1e-3, "deg": DEG}),
    "angular_rate": ("an angular rate", {"rad/s": 1.0, "deg/s": DEG, "rpm": 2.0 * math.pi / 60.0}),
    "power": ("a power", {"W": 1.0, "mW": 1e-3, "kW": 1e3}),
    "energy": ("an energy", {"J": 1.0, "mJ": 1e-3, "uJ": 1e-6, "kJ": 1e3, "Ws": 1.0, "Wh": 3600.0,
                             "mWh": 3.6, "kWh": 3.6e6}),
    "capacitance": ("a capacitance", {"F": 1.0, "mF": 1e-3, "uF": 1e-6, "nF": 1e-9, "pF": 1e-12}),
    "resistance": ("a resistance", {"ohm": 1.0, "mohm": 1e-3, "kohm": 1e3}),
    "frequency": ("a frequency", {"Hz": 1.0, "kHz": 1e3, "MHz": 1e6}),
    "ratio": ("a ratio", {"": 1.0, "%": 0.01}),
    "bitrate": ("a bitrate", {"bit/s": 1.0, "kbit/s": 1e3, "Mbit/s": 1e6, "bps": 1.0, "kbps": 1e3,
                              "Mbps": 1e6}),
    "dimensionless": ("a plain number", {"": 1.0}),
    "inductance": ("an inductance", {"H": 1.0, "mH": 1e-3, "uH": 1e-6}),
    "flux": ("a flux linkage", {"Wb": 1.0, "mWb": 1e-3}),
    "torque": ("a torque", {"N m": 1.0, "mN m": 1e-3}),
    "force": ("a force", {"N": 1.0, "kN": 1e3}),
    "mass": ("a mass", {"kg": 1.0, "g": 1e-3}),
    "length": ("a length", {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "km": 1e3}),
}

# Spellings folded onto the table's units before lookup: symbols inside a unit, then whole words.
_SYMBOLS = {"\u00b5": "u", "\u03bc": "u", "\u03a9": "ohm", "\u2126": "ohm", "Ohm": "ohm", "\u00b0": "deg",
            "\u00b7": " "}
_ALIASES = {
    "Nm": "N m", "N*m": "N m", "N.m": "N m", "sec": "s", "percent": "%", "degree": "deg", "degrees": "deg",
    "rad/sec": "rad/s", "kmh": "km/h", "km/hr": "km/h",
}

DIMENSIONS = tuple(_TABLE)

# The largest magnitude a value of each dimension may have, in SI, and as the docs write it
# (docs/test_plans.md, "Ranges"): far beyond a steer-by-wire bench, far below what overflows, so
# a value that is finite but absurd ('1e300 V') is an error where it was written, not an
# infinity three conversions later.
MAGNITUDE: dict[str, tuple[float, str]] = {
    "voltage": (1e3, "1 kV"), "current": (1e3, "1 kA"), "time": (1e6, "1e6 s"), "speed": (500 * KMH, "500 km/h"),
    "angle": (3600 * DEG, "3600 deg"), "angular_rate": (1e4, "1e4 rad/s"), "power": (1e6, "1 MW"),
    "energy": (1e9, "1e9 J"), "capacitance": (100.0, "100 F"), "resistance": (1e9, "1e9 ohm"),
    "frequency": (1e6, "1 MHz"), "ratio": (1e6, "1e6 (1e8 %)"), "bitrate": (1e9, "1e9 bit/s"),
    "dimensionless": (1e12, "1e12"), "inductance": (10.0, "10 H"), "flux": (10.0, "10 Wb"),
    "torque": (1e4, "1e4 N m"), "force": (1e6, "1e6 N"), "mass": (1e5, "1e5 kg"), "length": (1e4, "1e4 m"),
}
UNIT_REQUIRED = frozenset({"angle", "angular_rate", "speed"})

# How each dimension is shown in reports: (unit, size in SI).  Time picks ms/us below 1 s.
_DISPLAY = {
    "voltage": ("V", 1.0), "current": ("A", 1.0), "speed": ("km/h", KMH), "angle": ("deg", DEG),
    "angular_rate": ("rad/s", 1.0), "power": ("W", 1.0), "energy": ("J", 1.0),
    "capacitance": ("uF", 1e-6), "resistance": ("ohm", 1.0), "frequency": ("Hz", 1.0),
    "ratio": ("%", 0.01), "bitrate": ("kbit/s", 1e3), "dimensionless": ("", 1.0),
    "inductance": ("mH", 1e-3), "flux": ("Wb", 1.0), "torque": ("N m", 1.0), "force": ("N", 1.0),
    "mass": ("kg", 1.0), "length": ("m", 1.0),
}

_FLOAT_MAX = int(sys.float_info.max)
_NUMBER = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*(.*?)\s*$")


@dataclass(frozen=True)
class Native:
    """The unit a slot stores its value in: `scale` SI units per native unit."""

    dimension: str
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.dimension not in _TABLE:
            raise ValueError(f"unknown dimension {self.dimension!r}")


# each dimension's SI unit: the one of size 1 in its table ("" for a plain number)
SI_UNITS = {dim: next((u for u, size in units.items() if size == 1.0), "") for dim, (_, units) in _TABLE.items()}


def describe(dimension: str) -> str:
    """'a voltage (V, mV, kV)' for error messages."""
    noun, units = _TABLE[dimension]
    shown = [u for u in units if u]
    if dimension == "ratio":
        return "a ratio (a fraction, or %)"
    return f"{noun} ({', '.join(shown)})" if shown else noun


def _normalise(unit: str) -> str:
    u = unit
    for a, b in _SYMBOLS.items():
        u = u.replace(a, b)
    u = " ".join(u.split())
    return _ALIASES.get(u, u)


def dimension_of(unit: str) -> tuple[str, float] | None:
    """(dimension, SI size) of a unit string, or None if unknown. '' is dimensionless."""
    u = _normalise(unit)
    if u == "":
        return "dimensionless", 1.0
    for dim, (_, units) in _TABLE.items():
        if u in units:
            return dim, units[u]
    return None


def split(value: object) -> tuple[float, str] | None:
    """(number, unit text) of a plan value, or None if it is not a number with an optional unit."""
    if isinstance(value, bool):
        return None
    if isinstance(value, float):
        return value, ""
    if isinstance(value, int):  # an integer no float holds is infinite: out of every range
        return (float(value) if abs(value) <= _FLOAT_MAX else (math.inf if value > 0 else -math.inf)), ""
    if isinstance(value, str):
        m = _NUMBER.match(value)
        if m:
            return float(m.group(1)), m.group(2)
    return None


def parse_quantity(value: object, native: Native | str, *, unit_required: bool | None = None) -> float:
    """Value in the native unit of the slot. `native` may be a dimension name (then SI).

    unit_required: None applies the module rule (angles, angular rates and speeds need a unit);
    False accepts a plain number in the native unit everywhere.
    """
    nat = Native(native) if isinstance(native, str) else native
    dim = nat.dimension
    parts = split(value)
    if parts is None:
        raise UnitError(describe(dim), _found(value))
    x, unit = parts
    if not math.isfinite(x):
        raise UnitError(describe(dim), _found(value))
    if unit == "":
        needs = dim in UNIT_REQUIRED if unit_required is None else unit_required
        if needs and x != 0.0:
            example = {"angle": "'9 deg'", "angular_rate": "'15 deg/s'", "speed": "'30 km/h'"}.get(dim, "")
            raise UnitError(f"{describe(dim)} with a unit, e.g. {example}", f"{_found(value)} (no unit)")
        _within_magnitude(x * nat.scale, dim, value)
        return x  # a plain number is already in the native unit
    units = _TABLE[dim][1]
    u = _normalise(unit)
    if u in units:
        _within_magnitude(x * units[u], dim, value)
        return x * units[u] / nat.scale
    other = dimension_of(u)
    if other is not None:
        raise UnitError(describe(dim), f"{_found(value)} ({_TABLE[other[0]][0]})")
    # case slips first ("uf", "kv"): units are case-sensitive (ms vs Ms), so only a hint
    raise UnitError(describe(dim), f"{_found(value)} (unknown unit {unit!r}{did_you_mean(u, units)})")


def _within_magnitude(si: float, dim: str, value: object) -> None:
    """Finite after the conversion ('1e308 h' is not) and within the dimension's MAGNITUDE."""
    most, text = MAGNITUDE[dim]
    if not abs(si) <= most:
        raise UnitError(f"{describe(dim)} within +-{text}", _found(value))


def to_si(value: object, dimension: str, *, unit_required: bool | None = None) -> float:
    return parse_quantity(value, Native(dimension), unit_required=unit_required)


def display_unit(dimension: str, si_value: float = 1.0) -> str:
    if dimension == "time":
        a = abs(si_value)
        return "s" if a >= 1.0 or a == 0.0 or not math.isfinite(a) else ("ms" if a >= 1e-3 else "us")
    return _DISPLAY[dimension][0]


def display_scale(dimension: str, si_value: float = 1.0) -> float:
    if dimension == "time":
        return {"s": 1.0, "ms": 1e-3, "us": 1e-6}[display_unit("time", si_value)]
    return _DISPLAY[dimension][1]


def format_quantity(si_value: float, dimension: str, digits: int = 4) -> str:
    """'13.6 V', '50 ms', '9 deg', '10 %'. Non-finite values print as nan/inf with the unit."""
    if dimension not in _TABLE:
        raise ValueError(f"unknown dimension {dimension!r}")
    x = si_value / display_scale(dimension, si_value)
    unit = display_unit(dimension, si_value)
    text = f"{x:.{digits}g}"
    if dimension == "ratio":
        return f"{text} %"
    return f"{text} {unit}" if unit else text


def _found(value: object) -> str:
    if isinstance(value, str) or (isinstance(value, (int, float)) and not isinstance(value, bool)):
        return repr(value)
    kind = {bool: "a boolean", list: "a list", dict: "a mapping", type(None): "nothing"}.get(type(value))
    return f"{value!r} ({kind or type(value).__name__})"
