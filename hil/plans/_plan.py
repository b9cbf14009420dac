"""Test plans: YAML files loaded into typed dataclasses and fully validated before anything runs.

Every error is a PlanError whose message is one line,
    FILE:LINE: key 'a.b.c': expected ..., found ...
with a did-you-mean for misspelt keys and names.  Line numbers come from the composed YAML node
tree (hil.plans._document, which reads the file once and holds the input bounds), which is walked
here instead of being constructed into Python objects, so duplicate keys are seen and every key
and value keeps its line.  Plan content is data only: scalars are built by yaml's SafeConstructor,
nothing is evaluated.

The format is documented in docs/test_plans.md; units and the plain-number rule in
hil/units.py.
"""

from __future__ import annotations

import functools
import math
import os
import re
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml
from yaml.constructor import ConstructorError, SafeConstructor

from hil.contract import QUANTITIES
from hil.driver import COUNTER_METRICS, EVENTS, FIGURES, PLAN_FIGURES, QUANTITY_CHANNELS, TRUTH_CHANNELS
from hil.errors import PlanError, did_you_mean
from hil.controllers.registry import CONTROLLERS as REGISTERED_CONTROLLERS
from hil.controllers.registry import MAX_MAGNITUDE as CONTROLLER_MAGNITUDE
from plant_rt.params import MAX_MAGNITUDE as PARAM_MAGNITUDE
from plant_rt.params import (
    PARAMETER_SETS,
    SOURCES,
    ParamError,
    PlantParams,
    apply_overrides,
    parameter_names,
    parameter_set,
)

from . import _assertions as A
from . import _scenario as S
from ._document import check_size, compose, read_source
from hil.units import (
    DEG,
    KMH,
    MAGNITUDE,
    Native,
    UnitError,
    dimension_of,
    format_quantity,
    parse_quantity,
    split,
)

# --------------------------------------------------------------------------- vocabulary

REFERENCE_CONTROLLERS = tuple(REGISTERED_CONTROLLERS)  # ladrc, pi, pid, dissipation, traditional
CONTROLLERS = REFERENCE_CONTROLLERS + ("external",)  # external: an ECU already on the bus

# Recorded truth channels (SI) a plan may put statistics on (hil.driver's recorder).
TRUTH_SIGNALS: dict[str, Native] = {"t": Native("time"),
                                    **{k: Native(dim) for k, (_, _, dim) in TRUTH_CHANNELS.items()}}

_E, _PCT, _N = Native("energy"), Native("ratio", 0.01), Native("dimensionless")
# Run metrics: the ledger (plant_rt.plant.Ledger), the run figures and node counters (hil.driver).
METRICS: dict[str, Native] = {
    **{k: _E for k in ("E_SAT_ava", "E_SAT_abs", "E_SAT_eq14", "E_rec_gross", "E_rec_net", "E_steer", "E_R",
                       "E_cu", "E_Fe", "E_inv", "E_mech", "E_bat", "E_L", "E_dist", "dE_C", "dE_kin", "dE_mag",
                       "ledger_residual")},
    "eta_rec": _PCT, "eta_steer": _PCT, "capture_gross": _PCT,  # the Ledger gives them in %
    "ledger_residual_rel": Native("ratio"), "t_regen": Native("time"),
    **{k: Native(FIGURES[k].dimension) for k in PLAN_FIGURES},
    **{k: _N for k in COUNTER_METRICS},
}

# hil.nodes' PacingStats fields (RunRecord.counters).
PACING_METRICS: dict[str, Native] = {
    "ticks": _N, "deadline_misses": _N, "overruns": _N, "skipped_ticks": _N, "behind_ticks": _N,
    "lateness_p50_us": Native("time", 1e-6), "lateness_p99_us": Native("time", 1e-6),
    "lateness_max_us": Native("time", 1e-6), "longest_stall_ms": Native("time", 1e-3),
}

# the plant's sensors, by quantity (a sensor fault may also name the DBC signal bound to one)
SENSOR_QUANTITIES = ("bus_voltage", "current_q", "current_d", "motor_speed", "steer_angle", "vehicle_speed")
DEFAULT_SENSORS = {**{q: q for q in SENSOR_QUANTITIES}, "BusVoltage": "bus_voltage", "CurrentQ": "current_q",
                   "CurrentD": "current_d", "MotorSpeed": "motor_speed", "SteerAngle": "steer_angle",
                   "VehicleSpeed": "vehicle_speed"}  # dbc/sbw_hil.dbc's signals (vocabulary() reads the map)

# Units of plant parameters, so overrides may be written with units.  Native scale = the unit
# params.py stores (deg for *_deg, km/h for *_kmh).  Not listed: plain numbers only.
PARAM_UNITS: dict[str, Native] = {
    "vehicle.m": Native("mass"), "vehicle.l_f": Native("length"), "vehicle.l_r": Native("length"),
    "vehicle.v_min": Native("speed"), "sat.t_p": Native("length"), "sat.xi_2": Native("length"),
    "sat.D": Native("length"), "sat.beta_kp": Native("angle"), "sat.Q": Native("force"),
    "sat.F_w": Native("torque"), "sat.tau_c": Native("torque"), "sat.rate_eps": Native("angular_rate"),
    "steering.delta_max": Native("angle"), "pmsm.R_s": Native("resistance"), "pmsm.L_d": Native("inductance"),
    "pmsm.L_q": Native("inductance"), "pmsm.psi_f": Native("flux"), "pmsm.f_m": Native("torque"),
    "pmsm.k_h": Native("torque"), "pmsm.I_max": Native("current"), "pmsm.P_rated": Native("power"),
    "inverter.f_sw": Native("frequency"), "inverter.R_on": Native("resistance"), "inverter.t_sw": Native("time"),
    "inverter.omega_cc": Native("angular_rate"), "inverter.u_margin": Native("ratio"),
    "bus.C_dc": Native("capacitance"), "bus.u_dc_ref": Native("voltage"), "bus.u_dc0": Native("voltage"),
    "bus.U_br": Native("voltage"), "bus.R_L": Native("resistance"), "bus.U_src": Native("voltage"),
    "bus.R_src": Native("resistance"), "bus.I_src_max": Native("current"), "bus.I_chg_max": Native("current"),
    "bus.P_L": Native("power"), "sensors.du_dc": Native("voltage"), "sensors.di_q": Native("current"),
    "sensors.ddelta_deg": Native("angle", DEG), "sensors.domega_m": Native("angular_rate"),
    "sensors.dv_kmh": Native("speed", KMH), "sensors.q_u_dc": Native("voltage"), "sensors.q_i": Native("current"),
    "sensors.q_delta_deg": Native("angle", DEG), "sensors.q_omega_m": Native("angular_rate"),
    "dt": Native("time"),
}


@dataclass(frozen=True)
class MessageInfo:
    sender: str  # the map's node that sends it: plant | ecu | harness
    cycle: float  # s, GenMsgCycleTime; 0 = event-driven
    offset: float = 0.0  # s, GenMsgStartDelayTime: sent in the periods k with k % cycle == offset
    name: str = ""  # the DBC message (what a role names)
    role: str | None = None  # tick, command, plant_status, ecu_status, control


@dataclass(frozen=True)
class Vocabulary:
    """The names a plan is validated against; inject a different one in tests or for another DBC."""

    signals: Mapping[str, Native]
    messages: Mapping[str, MessageInfo]
    roles: Mapping[str, str] = field(default_factory=dict)  # message role -> DBC message name
    sensors: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_SENSORS))  # name -> sensor quantity
    metrics: Mapping[str, Native] = field(default_factory=lambda: dict(METRICS))
    pacing: Mapping[str, Native] = field(default_factory=lambda: dict(PACING_METRICS))
    controllers: tuple[str, ...] = CONTROLLERS
    events: tuple[str, ...] = EVENTS


def _dbc_native(unit: str) -> Native:
    if unit in ("", "-"):
        return Native("dimensionless")
    dim = dimension_of(unit)
    if dim is None:
        return Native("dimensionless")  # e.g. V^2/s^2: limits as plain numbers in that unit
    return Native(dim[0], dim[1])


def vocabulary(contract: Any = None, *, signals: Iterable[str] | Mapping[str, Native] | None = None) -> Vocabulary:
    """Default vocabulary: truth channels + the DBC's signals and messages (hil.contract._dbc contract).
    `signals` replaces the signal list; plain names get their known unit or none."""
    if contract is None:
        from hil.contract import default_contract

        contract = default_contract()
    messages = {m.name: MessageInfo(m.side, m.cycle_ms / 1000.0, m.offset_ms / 1000.0, m.name, m.role)
                for m in contract.messages}
    roles = {m.role: m.name for m in contract.messages if m.role}
    # the signals the map binds (recorded as their quantity times the factor, hil.driver) and the quantities
    # (only those the recorder has a channel for: SeqEcho, FaultFlags ... are
    # not recorded, and a plan naming one is refused at its line rather than failing in the run)
    dbc_signals = {b.signal: _dbc_native(m.signal(b.signal).unit) for m in contract.messages for b in m.bindings
                   if b.quantity in QUANTITY_CHANNELS}
    quantities = {name: _quantity_native(q.unit) for name, q in QUANTITIES.items() if name in QUANTITY_CHANNELS}
    sensors = {q: q for q in SENSOR_QUANTITIES}
    sensors.update({b.signal: b.quantity for m in contract.messages for b in m.bindings if b.quantity in sensors})
    # the default contract's names the contract in use lacks (none on the default contract itself)
    default_signals, default_roles = _default_names()
    aliases = default_signal_aliases(contract)
    sensors.update({a: q for a, (q, _) in aliases.items() if q in sensors})
    roles.update({old: roles[role] for old, role in default_roles if old not in messages and role in roles})
    known = {**TRUTH_SIGNALS, **quantities,
             **{a: _dbc_native(default_signals[a][2]) for a, (q, _) in aliases.items() if q in QUANTITY_CHANNELS},
             **dbc_signals}
    if signals is None:
        sig: dict[str, Native] = known
    elif isinstance(signals, Mapping):
        sig = dict(signals)
    else:
        sig = {n: known.get(n, Native("dimensionless")) for n in signals}
    return Vocabulary(signals=sig, messages=messages, roles=roles, sensors=sensors)


def _default_names() -> tuple[dict[str, tuple[str, float, str]], tuple[tuple[str, str], ...]]:
    """The default contract's bound signals, {signal: (quantity, factor, unit)}, and its messages
    with a role, ((message, role), ...)."""
    from hil.contract import default_contract

    c = default_contract()
    return ({b.signal: (b.quantity, b.factor, m.signal(b.signal).unit) for m in c.messages for b in m.bindings},
            tuple((m.name, m.role) for m in c.messages if m.role))


def default_signal_aliases(contract: Any) -> dict[str, tuple[str, float]]:
    """The default contract's signal names `contract` does not bind, each as (quantity, factor):
    on any contract such a name (SteerAngle) stands for the quantity the default map binds it to,
    in the default signal's unit, as its message names (EcuCommand) stand for their role. So a
    plan written for the default contract, as the shipped ones are, runs on any contract."""
    bound = {b.signal for m in contract.messages for b in m.bindings}
    return {s: (q, f) for s, (q, f, _) in _default_names()[0].items()
            if s not in bound and s not in TRUTH_SIGNALS and s not in QUANTITIES}


def _quantity_native(unit: str) -> Native:
    """A quantity's native unit (hil.contract's QUANTITIES: deg, km/h, V ...) as plans read it."""
    return _dbc_native("" if unit == "-" else unit)


def _message(w: _Walker, node: yaml.Node, key: str, vocab: Vocabulary) -> str:
    """A DBC message or a message role (tick, command, ...) -> the DBC message's name."""
    name = w.choice(node, key, [*vocab.messages, *(r for r in vocab.roles if r not in vocab.messages)],
                    "a DBC message or role:")
    return vocab.roles.get(name, name) if name not in vocab.messages else name


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class BusConfig:
    interface: str = "virtual"
    channel: str = ""  # for virtual: unique per loaded plan, so parallel runs do not hear each other
    bitrate: int = 500_000
    fd: bool = False
    given: frozenset[str] = frozenset()  # the keys the plan writes (hil run: the rest from python-can)


@dataclass(frozen=True)
class PacingConfig:
    mode: str = "lockstep"  # "lockstep" | "realtime"
    spin_tail: float = 0.0  # s, busy-wait before each deadline (realtime)
    catch_up: str = "skip"  # "skip" | "burst" (realtime)
    fifo: bool = False  # ask for SCHED_FIFO (hil.nodes._pacing.configure_realtime)
    cpu: int | None = None  # pin to this CPU


@dataclass(frozen=True)
class PlantConfig:
    set: str = "paper"
    overrides: Mapping[str, Any] = field(default_factory=dict)  # dotted name -> value, params.py units
    params: PlantParams = field(default_factory=PlantParams)  # the set with the overrides applied


@dataclass(frozen=True)
class ControllerSpec:
    name: str  # a name of REFERENCE_CONTROLLERS (the registry's), or external
    label: str  # unique in the plan; results are keyed by it (default: name)
    overrides: Mapping[str, Any] = field(default_factory=dict)  # scalars, checked by the registry


@dataclass(frozen=True)
class Plan:
    name: str
    path: Path
    duration: float  # s
    description: str = ""
    bus: BusConfig = BusConfig()
    pacing: PacingConfig = PacingConfig()
    control_period: float = 1e-3  # s
    seed: int = 0
    plant: PlantConfig = PlantConfig()
    noise: bool = True  # sensors.noise
    scenario: S.Scenario = S.Scenario()
    controllers: tuple[ControllerSpec, ...] = (ControllerSpec("ladrc", "ladrc"),)
    faults: tuple[S.Fault, ...] = ()
    assertions: tuple[A.Check, ...] = ()
    source: bytes = field(default=b"", repr=False)  # the bytes read and validated: what a run logs
    contract_files: tuple[Path | None, Path | None] = (None, None)  # `contract: {dbc, map}`, resolved

    @property
    def steps_per_period(self) -> int:
        return round(self.control_period / self.plant.params.dt)

    @property
    def n_periods(self) -> int:
        return n_periods(self.duration, self.control_period)

    def compile(self) -> S.CompiledScenario:
        return S.compile_scenario(self.scenario, self.faults, self.control_period, self.duration)


def n_periods(duration: float, period: float) -> int:
    """Control periods in a run (the scenario's rule: hil.plans._scenario.compile_scenario)."""
    return max(1, math.ceil(duration / period - 1e-6))


# --------------------------------------------------------------------------- node walking

MAX_NAME = 64  # plan names, controller labels, fault names
MAX_ASSERTION_NAME = 256
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,%d}$" % (MAX_NAME - 1))
_SHOWN = 120  # characters of a value shown in an error; the rest is cut
MAX_DURATION = MAGNITUDE["time"][0]  # s, the longest run: 11.6 days; a 4-hour soak is 14400 s
MAX_CONTROL_PERIOD = 0.1  # s
MAX_STEPS_PER_PERIOD = 10_000  # plant steps (dt) in one control period
MAX_CPU = 1023  # glibc's CPU_SETSIZE - 1
_MAX_SEGMENTS = 100_000  # after repeats are expanded: a 4-hour soak of Fig. 8's cycle is 5760; laid out
# and range-checked at ~0.1 ms each, more would make validating a plan take minutes


def _t(seconds: float) -> str:
    return format_quantity(seconds, "time")


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _join(key: str, sub: str) -> str:
    return f"{key}.{sub}" if key else sub


def _hint(word: str, choices: Iterable[str]) -> str:
    return did_you_mean(word, choices)


def _one_of(choices: Iterable[str]) -> str:
    c = list(choices)
    return "one of " + ", ".join(c) if len(c) > 1 else c[0]


class _Walker:
    """Helpers that read typed values from yaml nodes and raise PlanError at their line."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.scalars = SafeConstructor()  # builds plain scalars only; one per file (it caches nodes)

    def error(self, node: yaml.Node | int, key: str, expected: str, found: str) -> PlanError:
        if len(found) > _SHOWN:  # a 4 kB value or a number of thousands of digits: its start is enough
            found = found[:_SHOWN] + f"... ({len(found)} characters)"
        return PlanError(self.file, node if isinstance(node, int) else _line(node), key, expected, found)

    def found(self, node: yaml.Node) -> str:
        if isinstance(node, yaml.MappingNode):
            return "a mapping"
        if isinstance(node, yaml.SequenceNode):
            return "a list"
        try:
            v = self._construct(node)
        except ValueError:
            return repr(node.value)
        return "nothing" if v is None else repr(v)

    def _construct(self, node: yaml.ScalarNode) -> Any:
        """A scalar built by yaml's safe constructor; ValueError if it cannot be."""
        try:
            return self.scalars.construct_object(node, deep=True)
        except ConstructorError as e:
            raise ValueError(f"{node.tag} ({e.problem})") from None
        except Exception as e:  # noqa: BLE001 - on odd scalars ('!!bool maybe', '2001-13-45') yaml's
            # constructors raise what their parsing does: KeyError, AttributeError, ValueError
            raise ValueError(f"{node.tag} ({type(e).__name__}: {e})") from None

    def value(self, node: yaml.Node, key: str) -> Any:
        """A scalar's Python value (str, int, float, bool, None)."""
        if not isinstance(node, yaml.ScalarNode):
            raise self.error(node, key, "a single value", self.found(node))
        try:
            v = self._construct(node)
        except ValueError as e:
            raise self.error(node, key, "a plain YAML value", str(e)) from None
        if not isinstance(v, (str, int, float, bool, type(None))):
            raise self.error(node, key, "a number, true/false or text", f"{node.value!r} ({type(v).__name__})")
        return v

    def mapping(self, node: yaml.Node, key: str, allowed: Sequence[str], required: Sequence[str] = ()
                ) -> dict[str, tuple[yaml.Node, yaml.Node]]:
        if not isinstance(node, yaml.MappingNode):
            raise self.error(node, key or "(document)", "a mapping of " + ", ".join(allowed), self.found(node))
        out: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        for k, v in node.value:
            if not isinstance(k, yaml.ScalarNode):
                raise self.error(k, key or "(document)", "a text key", self.found(k))
            name = str(k.value)
            if name in out:
                raise self.error(k, _join(key, name), "each key once",
                                 f"a second {name!r} (first on line {_line(out[name][0])})")
            if name not in allowed:
                raise self.error(k, _join(key, name), _one_of(allowed), f"{name!r}{_hint(name, allowed)}")
            out[name] = (k, v)
        for r in required:
            if r not in out:
                raise self.error(node, _join(key, r), f"an entry {r!r}", "none")
        return out

    def seq(self, node: yaml.Node, key: str, what: str) -> list[yaml.Node]:
        if not isinstance(node, yaml.SequenceNode):
            raise self.error(node, key, f"a list of {what}", self.found(node))
        return list(node.value)

    def quantity(self, node: yaml.Node, key: str, native: Native | str, *, unit_required: bool | None = None,
                 lo: float | None = None, lo_open: bool = False) -> float:
        v = self.value(node, key)
        try:
            x = parse_quantity(v, native, unit_required=unit_required)
        except UnitError as e:
            raise self.error(node, key, e.expected, e.found) from None
        if lo is not None and (x < lo or (lo_open and x == lo)):
            raise self.error(node, key, f"a value {'>' if lo_open else '>='} {lo:g}", repr(v))
        return x

    def time(self, node: yaml.Node, key: str, *, positive: bool = False) -> float:
        return self.quantity(node, key, "time", lo=0.0, lo_open=positive)

    def integer(self, node: yaml.Node, key: str, lo: int | None = None, hi: int | None = None) -> int:
        v = self.value(node, key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(node, key, "an integer", repr(v))
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise self.error(node, key, f"an integer {rng}", repr(v))
        return v

    def boolean(self, node: yaml.Node, key: str) -> bool:
        v = self.value(node, key)
        if not isinstance(v, bool):
            raise self.error(node, key, "true or false", repr(v))
        return v

    def text(self, node: yaml.Node, key: str, most: int | None = None) -> str:
        v = self.value(node, key)
        if not isinstance(v, str) or not v:
            raise self.error(node, key, "a text", "nothing" if v is None else repr(v))
        if most is not None and len(v) > most:
            raise self.error(node, key, f"a text of at most {most} characters", f"{len(v)} characters")
        return v

    def choice(self, node: yaml.Node, key: str, choices: Sequence[str], what: str = "") -> str:
        v = self.value(node, key)
        if not isinstance(v, str) or v not in choices:
            shown = repr(v) if v is not None else "nothing"
            hint = _hint(v, choices) if isinstance(v, str) else ""
            label = f"{what} " if what else ""
            raise self.error(node, key, f"{label}{_one_of(choices)}", f"{shown}{hint}")
        return v


# --------------------------------------------------------------------------- sections


def _plant(w: _Walker, node: yaml.Node | None, key: str) -> PlantConfig:
    if node is None:
        return PlantConfig()
    m = w.mapping(node, key, ("set", "overrides"))
    set_name = "paper"
    if "set" in m:
        set_name = w.choice(m["set"][1], _join(key, "set"), list(PARAMETER_SETS), "a parameter set:")
    try:
        params = parameter_set(set_name)
    except ParamError as e:  # pragma: no cover - choice() already checked the name
        raise w.error(node, _join(key, "set"), "a known parameter set", str(e)) from None
    overrides: dict[str, Any] = {}
    if "overrides" in m:
        known = parameter_names(params)
        for name, knode, vnode in _flat_overrides(w, m["overrides"][1], _join(key, "overrides"), ""):
            okey = _join(_join(key, "overrides"), name)
            if name not in known:
                raise w.error(knode, okey, "a plant parameter (plant_rt.params)", f"{name!r}{_hint(name, known)}")
            value = _param_value(w, vnode, okey, name, _param_default(params, name))
            _magnitude(w, vnode, okey, value, PARAM_MAGNITUDE, "plant_rt.params")
            try:
                params = apply_overrides(params, {name: value})
            except ParamError as e:
                raise w.error(vnode, okey, "a value the plant accepts", f"{vnode.value!r} ({e})") from None
            overrides[name] = value
    return PlantConfig(set_name, overrides, params)


def _flat_overrides(w: _Walker, node: yaml.Node, key: str, prefix: str
                    ) -> list[tuple[str, yaml.Node, yaml.Node]]:
    """'bus.C_dc: x' and 'bus: {C_dc: x}' both give ('bus.C_dc', key node, value node)."""
    if not isinstance(node, yaml.MappingNode):
        raise w.error(node, key, "a mapping of parameter: value", w.found(node))
    out: list[tuple[str, yaml.Node, yaml.Node]] = []
    seen: dict[str, yaml.Node] = {}
    for k, v in node.value:
        if not isinstance(k, yaml.ScalarNode):
            raise w.error(k, key, "a parameter name", w.found(k))
        name = f"{prefix}{k.value}"
        if isinstance(v, yaml.MappingNode):
            out += _flat_overrides(w, v, _join(key, str(k.value)), name + ".")
            continue
        if name in seen:
            raise w.error(k, _join(key, str(k.value)), "each parameter once",
                          f"a second {name!r} (first on line {_line(seen[name])})")
        seen[name] = k
        out.append((name, k, v))
    return out


def _param_default(p: PlantParams, name: str) -> Any:
    obj: Any = p
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def _param_value(w: _Walker, node: yaml.Node, key: str, name: str, old: Any) -> Any:
    """The override in params.py's unit; a unit written is checked against PARAM_UNITS."""
    v = w.value(node, key)
    if isinstance(old, bool) or isinstance(old, str):
        return v  # apply_overrides checks the type and the allowed texts
    if isinstance(old, int):
        parts = split(v) if isinstance(v, str) else None
        if parts is not None and not parts[1]:  # "4" written as text
            return int(parts[0]) if parts[0].is_integer() else parts[0]
        return v
    native = PARAM_UNITS.get(name)
    if native is None:
        parts = split(v)
        if parts is not None and parts[1]:
            raise w.error(node, key, f"a plain number in params.py's unit (no unit is known for {name})", repr(v))
        return parts[0] if parts is not None else v
    try:
        return parse_quantity(v, native, unit_required=False)
    except UnitError as e:
        raise w.error(node, key, e.expected, e.found) from None


def _magnitude(w: _Walker, node: yaml.Node, key: str, v: Any, most: float, owner: str) -> None:
    """A number for plant or controller parameters: finite and within their owner's bound, checked
    here because a number of hundreds of digits overflows the float checks there."""
    if isinstance(v, (int, float)) and not isinstance(v, bool) and not abs(v) <= most:
        raise w.error(node, key, f"a finite number of magnitude <= {most:g} ({owner})", repr(v))


def _control_period(w: _Walker, node: yaml.Node | None, key: str, dt: float, vocab: Vocabulary) -> float:
    period = 1e-3 if node is None else w.time(node, key, positive=True)
    where = node if node is not None else 1
    if period > MAX_CONTROL_PERIOD:
        raise w.error(where, key, f"a control period of at most {_t(MAX_CONTROL_PERIOD)}", _t(period))
    n = round(period / dt)
    if n < 1 or abs(n * dt - period) > 1e-9 * max(period, dt):
        raise w.error(where, key, f"a whole number of plant steps of {_t(dt)} (plant dt)", _t(period))
    if n > MAX_STEPS_PER_PERIOD:
        raise w.error(where, key, f"at most {MAX_STEPS_PER_PERIOD} plant steps of {_t(dt)} (plant dt)",
                      f"{n} steps")
    for name, info in vocab.messages.items():
        if info.sender == "plant" and info.role != "tick" and info.cycle > 0 and _ticks(info.cycle, n * dt) < 1:
            raise w.error(where, key, f"a control period the plant's {name} fits in (its {_t(info.cycle)} "
                          "cycle rounds to no period at all: the plant node refuses it)", _t(period))
    return n * dt


def _ticks(seconds: float, period: float) -> int:
    """A DBC time (cycle, start delay) in control periods, rounded as the plant node rounds it."""
    return round(round(seconds * 1000) * 1e-3 / period)


def _bus(w: _Walker, node: yaml.Node | None, key: str) -> BusConfig:
    if node is None:
        return BusConfig(channel=_unique_channel())
    m = w.mapping(node, key, ("interface", "channel", "bitrate", "fd"))
    interface = "virtual"
    if "interface" in m:
        interface = w.choice(m["interface"][1], _join(key, "interface"), _interfaces(), "a python-can interface:")
    if "channel" in m:
        ch = w.value(m["channel"][1], _join(key, "channel"))
        if isinstance(ch, (bool, float)) or ch is None or ch == "":  # .inf would be channel 'inf'
            raise w.error(m["channel"][1], _join(key, "channel"), "a channel name or number", repr(ch))
        channel = str(ch)
    elif interface == "virtual":
        channel = _unique_channel()
    else:
        raise w.error(node, _join(key, "channel"), f"a channel for interface {interface!r} (e.g. vcan0)", "none")
    bitrate = 500_000
    if "bitrate" in m:
        b = w.quantity(m["bitrate"][1], _join(key, "bitrate"), "bitrate")
        if not (10_000 <= b <= 1_000_000) or not float(b).is_integer():
            raise w.error(m["bitrate"][1], _join(key, "bitrate"), "a CAN bitrate from 10 kbit/s to 1 Mbit/s",
                          repr(m["bitrate"][1].value))
        bitrate = int(b)
    fd = w.boolean(m["fd"][1], _join(key, "fd")) if "fd" in m else False
    return BusConfig(interface, channel, bitrate, fd, frozenset(m))


def _unique_channel() -> str:
    return f"sbw-hil-{uuid.uuid4().hex[:12]}"


def _interfaces() -> list[str]:
    import can  # only when a plan names an interface: python-can is slow to import

    return sorted(can.VALID_INTERFACES)


def _pacing(w: _Walker, node: yaml.Node | None, key: str, period: float) -> PacingConfig:
    modes = ("lockstep", "realtime")
    if node is None:
        return PacingConfig()
    if isinstance(node, yaml.ScalarNode):
        return PacingConfig(mode=w.choice(node, key, modes))
    m = w.mapping(node, key, ("mode", "spin_tail", "catch_up", "fifo", "cpu"))
    return PacingConfig(
        mode=w.choice(m["mode"][1], _join(key, "mode"), modes) if "mode" in m else "lockstep",
        spin_tail=_spin_tail(w, m["spin_tail"][1], _join(key, "spin_tail"), period) if "spin_tail" in m else 0.0,
        catch_up=w.choice(m["catch_up"][1], _join(key, "catch_up"), ("skip", "burst")) if "catch_up" in m else "skip",
        fifo=w.boolean(m["fifo"][1], _join(key, "fifo")) if "fifo" in m else False,
        cpu=w.integer(m["cpu"][1], _join(key, "cpu"), lo=0, hi=MAX_CPU) if "cpu" in m else None,
    )


def _spin_tail(w: _Walker, node: yaml.Node, key: str, period: float) -> float:
    tail = w.time(node, key)
    if tail > period + 1e-12:  # longer, the pacer would spin through every period
        raise w.error(node, key, f"a time of at most the control period ({_t(period)})", _t(tail))
    return tail


def _controllers(w: _Walker, node: yaml.Node | None, key: str, vocab: Vocabulary) -> tuple[ControllerSpec, ...]:
    if node is None:
        return (ControllerSpec("ladrc", "ladrc"),)
    items = [(node, key)] if not isinstance(node, yaml.SequenceNode) else [
        (n, f"{key}[{i}]") for i, n in enumerate(node.value)]
    if not items:
        raise w.error(node, key, "at least one controller", "an empty list")
    out: list[ControllerSpec] = []
    labels: dict[str, int] = {}
    for n, k in items:
        if isinstance(n, yaml.ScalarNode):
            name = w.choice(n, k, vocab.controllers, "a controller:")
            spec = ControllerSpec(name, name)
        else:
            m = w.mapping(n, k, ("name", "label", "overrides"), required=("name",))
            name = w.choice(m["name"][1], _join(k, "name"), vocab.controllers, "a controller:")
            label = name
            if "label" in m:
                label = w.text(m["label"][1], _join(k, "label"))
                if not _NAME.match(label):
                    raise w.error(m["label"][1], _join(k, "label"), f"a label of at most {MAX_NAME} letters, "
                                  "digits, _ . -", repr(label))
            overrides: dict[str, Any] = {}
            if "overrides" in m:
                onode = m["overrides"][1]
                if name == "external":
                    raise w.error(onode, _join(k, "overrides"), "no overrides for 'external' (its ECU owns its "
                                  "parameters)", "a mapping")
                if not isinstance(onode, yaml.MappingNode):
                    raise w.error(onode, _join(k, "overrides"), "a mapping of parameter: value", w.found(onode))
                for ok, ov in onode.value:
                    if not isinstance(ok, yaml.ScalarNode):
                        raise w.error(ok, _join(k, "overrides"), "a parameter name", w.found(ok))
                    okey = _join(_join(k, "overrides"), str(ok.value))
                    if str(ok.value) in overrides:
                        raise w.error(ok, okey, "each parameter once", f"a second {ok.value!r}")
                    if not isinstance(ov, yaml.ScalarNode):
                        raise w.error(ov, okey, "a scalar (number, true/false or text)", w.found(ov))
                    v = w.value(ov, okey)
                    if v is None:
                        raise w.error(ov, okey, "a scalar (number, true/false or text)", "nothing")
                    parts = split(v) if isinstance(v, str) else None
                    v = parts[0] if parts is not None and not parts[1] else v
                    _magnitude(w, ov, okey, v, CONTROLLER_MAGNITUDE, "hil.controllers")
                    overrides[str(ok.value)] = v
            spec = ControllerSpec(name, label, overrides)
        if spec.label in labels:
            raise w.error(n, k, "each controller once (give a 'label' to run one twice)",
                          f"a second {spec.label!r} (first on line {labels[spec.label]})")
        labels[spec.label] = _line(n)
        out.append(spec)
    return tuple(out)


# ---- scenario


_SEGMENT_KINDS = {
    "ramp_to": ("ramp_to", "over", "rate", "at"),
    "return_to": ("return_to", "over", "rate", "at"),
    "hold": ("hold", "at"),
    "release": ("release", "at"),
    "sine": ("sine", "at"),
    "repeat": ("repeat", "segments", "at"),
    "wait_until": ("wait_until", "below", "at_most", "above", "at_least", "equals", "tol", "abs", "timeout", "at"),
}


def _kind(w: _Walker, node: yaml.Node, key: str, kinds: Mapping[str, Sequence[str]], what: str) -> str:
    """The one kind key of an item such as {ramp_to: 9 deg, over: 1 s}."""
    if not isinstance(node, yaml.MappingNode):
        raise w.error(node, key, f"a {what} mapping with {_one_of(kinds)}", w.found(node))
    present = [str(k.value) for k, _ in node.value if isinstance(k, yaml.ScalarNode) and str(k.value) in kinds]
    if len(present) == 1:
        return present[0]
    if len(present) > 1:
        raise w.error(node, key, f"exactly one of {', '.join(kinds)}", " and ".join(repr(p) for p in present))
    everything = sorted({k for ks in kinds.values() for k in ks} | set(kinds))
    for k, _ in node.value:
        if not isinstance(k, yaml.ScalarNode):
            raise w.error(k, key, "a text key", w.found(k))
        name = str(k.value)
        if name not in everything:
            raise w.error(k, _join(key, name), f"a {what} with {_one_of(kinds)}", f"{name!r}{_hint(name, kinds)}")
    raise w.error(node, key, f"a {what} with {_one_of(kinds)}", "none of them")


class _Angles:
    """Reads steering angles and rates; at the steering wheel they are divided by i_s."""

    def __init__(self, w: _Walker, ratio: float) -> None:
        self.w, self.ratio = w, ratio

    def angle(self, node: yaml.Node, key: str) -> float:
        return self.w.quantity(node, key, "angle") / self.ratio

    def rate(self, node: yaml.Node, key: str) -> float:
        return self.w.quantity(node, key, "angular_rate", lo=0.0, lo_open=True) / self.ratio


def _segments(w: _Walker, node: yaml.Node, key: str, ang: _Angles, signals: Mapping[str, Native]
              ) -> tuple[S.Segment, ...]:
    out: list[S.Segment] = []
    for i, n in enumerate(w.seq(node, key, "steering segments")):
        k = f"{key}[{i}]"
        kind = _kind(w, n, k, _SEGMENT_KINDS, "steering segment")
        m = w.mapping(n, k, _SEGMENT_KINDS[kind])
        at = w.time(m["at"][1], _join(k, "at")) if "at" in m else None
        line = _line(n)
        if kind in ("ramp_to", "return_to"):
            target = ang.angle(m[kind][1], _join(k, kind))
            if ("over" in m) == ("rate" in m):
                raise w.error(n, k, f"'{kind}' with exactly one of 'over' (a time) or 'rate' (an angular rate)",
                              "both" if "over" in m else "neither")
            over = w.time(m["over"][1], _join(k, "over"), positive=True) if "over" in m else None
            rate = ang.rate(m["rate"][1], _join(k, "rate")) if "rate" in m else None
            out.append(S.Ramp(target, over, rate, "ramp" if kind == "ramp_to" else "return", at, line, k))
        elif kind == "hold":
            out.append(S.Hold(w.time(m["hold"][1], _join(k, "hold"), positive=True), at, line, k))
        elif kind == "release":
            if w.boolean(m["release"][1], _join(k, "release")) is not True:
                raise w.error(m["release"][1], _join(k, "release"), "true (the driver lets go)", "false")
            out.append(S.Release(at, line, k))
        elif kind == "wait_until":
            out.append(_wait(w, n, k, m, signals, at))
        elif kind == "sine":
            sk = _join(k, "sine")
            sm = w.mapping(m["sine"][1], sk, ("amplitude", "frequency", "period", "cycles", "offset"),
                           required=("amplitude",))
            out.append(S.Sine(
                amplitude=ang.angle(sm["amplitude"][1], _join(sk, "amplitude")),
                frequency=_frequency(w, m["sine"][1], sk, sm),
                cycles=w.quantity(sm["cycles"][1], _join(sk, "cycles"), "dimensionless", lo=0.0, lo_open=True)
                if "cycles" in sm else 1.0,
                offset=ang.angle(sm["offset"][1], _join(sk, "offset")) if "offset" in sm else None,
                at=at, line=line, key=k))
        else:
            if "segments" not in m:
                raise w.error(n, _join(k, "segments"), "a 'segments' list to repeat", "none")
            count = w.integer(m["repeat"][1], _join(k, "repeat"), lo=1, hi=_MAX_SEGMENTS)
            body = _segments(w, m["segments"][1], _join(k, "segments"), ang, signals)
            if not body:
                raise w.error(m["segments"][1], _join(k, "segments"), "at least one segment", "an empty list")
            if count * _count(body) > _MAX_SEGMENTS:
                raise w.error(m["repeat"][1], _join(k, "repeat"),
                              f"at most {_MAX_SEGMENTS} segments after expansion", f"{count} x {_count(body)}")
            out.append(S.Repeat(count, body, at, line, k))
    return tuple(out)


def _wait(w: _Walker, n: yaml.Node, k: str, m: Mapping[str, tuple[yaml.Node, yaml.Node]],
          signals: Mapping[str, Native], at: float | None) -> S.Wait:
    """{wait_until: SteerAngle, below: 0.5 deg, abs: true, timeout: 2 s}: a condition written as
    an assertion's limit on one sample of a signal the vocabulary knows."""
    sig, native = _signal_of(w, signals, m["wait_until"][1], _join(k, "wait_until"))
    lim = _comparator(w, n, k, m, native)
    absolute = w.boolean(m["abs"][1], _join(k, "abs")) if "abs" in m else False
    # |x| < 0 never holds: such a wait could only time out
    if absolute and ((lim.op == "below" and lim.value <= 0) or (lim.op in ("at_most", "equals")
                                                                 and lim.value + lim.tol < 0)):
        raise w.error(m[lim.op][1], _join(k, lim.op), "a limit an absolute value can meet (abs: true)",
                      repr(m[lim.op][1].value))
    if "timeout" not in m:
        raise w.error(n, _join(k, "timeout"), "a 'timeout' (the longest the wait may take)", "none")
    timeout = w.time(m["timeout"][1], _join(k, "timeout"), positive=True)
    return S.Wait(A.Condition(sig, native, lim, absolute), timeout, at, _line(n), k)


def _frequency(w: _Walker, node: yaml.Node, key: str, m: Mapping[str, tuple[yaml.Node, yaml.Node]]) -> float:
    """A sine's 'frequency' (Hz) or 'period' (s): exactly one."""
    if ("frequency" in m) == ("period" in m):
        raise w.error(node, key, "exactly one of 'frequency' or 'period'", "both" if "period" in m else "neither")
    if "frequency" in m:
        return w.quantity(m["frequency"][1], _join(key, "frequency"), "frequency", lo=0.0, lo_open=True)
    return 1.0 / w.time(m["period"][1], _join(key, "period"), positive=True)


def _count(segs: tuple[S.Segment, ...]) -> int:
    return sum(s.count * _count(s.segments) if isinstance(s, S.Repeat) else 1 for s in segs)


_SPEED_KINDS = {"set": ("at", "set"), "ramp_to": ("at", "ramp_to", "over"), "sine": ("at", "sine")}


def _speed(w: _Walker, node: yaml.Node, key: str, period: float) -> tuple[S.SpeedEvent, ...]:
    if isinstance(node, yaml.ScalarNode):  # a constant: speed: 20 km/h
        return (S.SpeedSet(0.0, w.quantity(node, key, "speed", lo=0.0), _line(node), key),)
    out: list[S.SpeedEvent] = []
    last = 0.0
    for i, n in enumerate(w.seq(node, key, "speed events")):
        k = f"{key}[{i}]"
        kind = _kind(w, n, k, _SPEED_KINDS, "speed event")
        m = w.mapping(n, k, _SPEED_KINDS[kind], required=("at",))
        at = w.time(m["at"][1], _join(k, "at"))
        if at < last - 1e-12:
            raise w.error(m["at"][1], _join(k, "at"), f"speed events in time order (at >= {last:g} s)", f"{at:g} s")
        last = at
        if kind == "set":
            out.append(S.SpeedSet(at, w.quantity(m["set"][1], _join(k, "set"), "speed"), _line(n), k))
        elif kind == "ramp_to":
            if "over" not in m:
                raise w.error(n, _join(k, "over"), "an 'over' time for the ramp", "none")
            out.append(S.SpeedRamp(at, w.quantity(m["ramp_to"][1], _join(k, "ramp_to"), "speed"),
                                   w.time(m["over"][1], _join(k, "over"), positive=True), _line(n), k))
        else:
            sk = _join(k, "sine")
            sm = w.mapping(m["sine"][1], sk, ("amplitude", "frequency", "period", "cycles", "offset"),
                           required=("amplitude", "cycles"))
            out.append(S.SpeedSine(
                at, w.quantity(sm["amplitude"][1], _join(sk, "amplitude"), "speed"),
                _frequency(w, m["sine"][1], sk, sm),
                w.quantity(sm["cycles"][1], _join(sk, "cycles"), "dimensionless", lo=0.0, lo_open=True),
                w.quantity(sm["offset"][1], _join(sk, "offset"), "speed") if "offset" in sm else None,
                _line(n), k))
            _nyquist(w, _line(n), sk, out[-1].frequency, period)
        if S.speed_end(out[-1:]) > MAX_DURATION:
            raise w.error(n, k, f"an event that ends within {MAGNITUDE['time'][1]} (the longest run)",
                          f"an end at {_t(S.speed_end(out[-1:]))}")
    top = MAGNITUDE["speed"][0]
    for lo, hi, e in S.speed_extremes(tuple(out)):
        if lo < -1e-9 or hi > top * (1 + 1e-12):
            raise w.error(e.line, e.key, f"a speed profile that stays >= 0 km/h and at most {MAGNITUDE['speed'][1]}",
                          f"{(lo if lo < 0 else hi) / KMH:.4g} km/h")
    return tuple(out)


_LV_KINDS = {"load": ("at", "load"), "source": ("at", "source"), "source_kind": ("at", "source_kind")}


def _lv(w: _Walker, node: yaml.Node, key: str) -> tuple[S.LvEvent, ...]:
    out = []
    for i, n in enumerate(w.seq(node, key, "LV events")):
        k = f"{key}[{i}]"
        kind = _kind(w, n, k, _LV_KINDS, "LV event")
        m = w.mapping(n, k, _LV_KINDS[kind], required=("at",))
        at = w.time(m["at"][1], _join(k, "at"))
        vk, vn = _join(k, kind), m[kind][1]
        if kind == "load":
            out.append(S.LvEvent(at, "load", w.quantity(vn, vk, "power", lo=0.0), line=_line(n), key=k))
        elif kind == "source":
            v = w.value(vn, vk)  # YAML reads on/off as true/false
            if not isinstance(v, bool):
                raise w.error(vn, vk, "on or off", repr(v))
            out.append(S.LvEvent(at, "source", 1.0 if v else 0.0, line=_line(n), key=k))
        else:
            out.append(S.LvEvent(at, "source_kind", text=w.choice(vn, vk, SOURCES), line=_line(n), key=k))
    return tuple(out)


def _scenario(w: _Walker, node: yaml.Node | None, key: str, params: PlantParams, period: float,
              signals: Mapping[str, Native]) -> S.Scenario:
    if node is None:
        return S.Scenario()
    m = w.mapping(node, key, ("steering", "speed", "lv", "steering_wheel"))
    wheel = w.boolean(m["steering_wheel"][1], _join(key, "steering_wheel")) if "steering_wheel" in m else False
    steering = (_steering(w, m["steering"][1], _join(key, "steering"), params, wheel, period, signals)
                if "steering" in m else ())
    speed = _speed(w, m["speed"][1], _join(key, "speed"), period) if "speed" in m else ()
    lv = _lv(w, m["lv"][1], _join(key, "lv")) if "lv" in m else ()
    return S.Scenario(steering, speed, lv, wheel)


def _steering(w: _Walker, node: yaml.Node, key: str, params: PlantParams, wheel: bool, period: float,
              signals: Mapping[str, Native]) -> tuple[S.Segment, ...]:
    steering = _segments(w, node, key, _Angles(w, params.steering.i_s if wheel else 1.0), signals)
    if _count(steering) > _MAX_SEGMENTS:
        raise w.error(node, key, f"at most {_MAX_SEGMENTS} segments after expansion", f"{_count(steering)}")
    try:
        pieces = S.layout(steering)
    except S.ScenarioError as e:
        raise w.error(e.line, e.key, e.expected, e.found) from None
    for p in pieces:
        if p.t1 > MAX_DURATION:  # a slow rate, a long sine, or segments that add up
            raise w.error(p.line, p.key, f"a segment that ends within {MAGNITUDE['time'][1]} (the longest run)",
                          f"an end at {_t(p.t1)}")
        if p.kind == "sine":
            _nyquist(w, p.line, p.key + ".sine", p.frequency, period)
    limit = params.steering.delta_max
    for a, p in S.demand_extremes(pieces):
        if a > limit + 1e-12:
            side = " (steering-wheel angle / steering.i_s)" if wheel else ""
            where = p.key + {"ramp": ".ramp_to", "return": ".return_to", "sine": ".sine"}.get(p.kind, "")
            raise w.error(p.line, where, f"a road-wheel demand within +-{math.degrees(limit):.4g} deg "
                          f"(steering.delta_max){side}", f"{math.degrees(a):.4g} deg")
    return steering


def _nyquist(w: _Walker, line: int, key: str, frequency: float, period: float) -> None:
    """A sine the control period can sample: faster, its samples are another, slower sine."""
    if not frequency <= 0.5 / period:
        raise w.error(line, key, f"a frequency of at most {0.5 / period:.4g} Hz (half the control rate)",
                      f"{frequency:.4g} Hz")


# ---- faults

_BUS_FAULTS = ("drop", "delay", "duplicate", "corrupt")
_FAULT_KEYS = {
    "drop": ("message",), "duplicate": ("message",), "delay": ("message", "by"), "corrupt": ("message", "what"),
    "silence_controller": (), "sensor_offset": ("signal", "value"), "sensor_stuck": ("signal", "value"),
    "source_loss": (), "capacitance": ("value",), "load_step": ("value",),
}
_DIRECTIONS = {"plant": "plant_to_ecu", "ecu": "ecu_to_plant", "harness": "harness"}


def _faults(w: _Walker, node: yaml.Node | None, key: str, vocab: Vocabulary) -> tuple[S.Fault, ...]:
    if node is None:
        return ()
    out: list[S.Fault] = []
    names: dict[str, int] = {}
    for i, n in enumerate(w.seq(node, key, "faults")):
        k = f"{key}[{i}]"
        if not isinstance(n, yaml.MappingNode):
            raise w.error(n, k, "a fault mapping with 'at' and 'kind'", w.found(n))
        kind_node = next((v for kn, v in n.value if isinstance(kn, yaml.ScalarNode) and kn.value == "kind"), None)
        if kind_node is None:
            raise w.error(n, _join(k, "kind"), f"a fault 'kind': {_one_of(S.FAULT_KINDS)}", "none")
        kind = w.choice(kind_node, _join(k, "kind"), S.FAULT_KINDS, "a fault kind:")
        m = w.mapping(n, k, ("at", "duration", "kind", "name") + _FAULT_KEYS[kind], required=("at",))
        at = w.time(m["at"][1], _join(k, "at"))
        dur = w.time(m["duration"][1], _join(k, "duration"), positive=True) if "duration" in m else None
        if dur is not None and at + dur > MAX_DURATION:
            raise w.error(m["duration"][1], _join(k, "duration"), f"a fault that ends within "
                          f"{MAGNITUDE['time'][1]} (the longest run)", f"an end at {_t(at + dur)}")
        f = S.Fault(index=i, kind=kind, at=at, end=math.inf if dur is None else at + dur, duration=dur, line=_line(n))
        if "name" in m:
            name = w.text(m["name"][1], _join(k, "name"), MAX_NAME)
            if name in names:
                raise w.error(m["name"][1], _join(k, "name"), "a fault name used once",
                              f"{name!r} again (first on line {names[name]})")
            names[name] = _line(n)
            f = replace(f, name=name)
        if kind in _BUS_FAULTS:
            if "message" not in m:
                raise w.error(n, _join(k, "message"), f"the DBC message to {kind}", "none")
            msg = _message(w, m["message"][1], _join(k, "message"), vocab)
            f = replace(f, message=msg, direction=_DIRECTIONS.get(vocab.messages[msg].sender, "unknown"))
            if kind == "delay":
                if "by" not in m:
                    raise w.error(n, _join(k, "by"), "a delay time 'by'", "none")
                f = replace(f, by=w.time(m["by"][1], _join(k, "by"), positive=True))
            if kind == "corrupt":
                what = w.choice(m["what"][1], _join(k, "what"), ("crc", "counter", "data")) if "what" in m else "crc"
                f = replace(f, what=what)
        elif kind in ("sensor_offset", "sensor_stuck"):
            if "signal" not in m:
                raise w.error(n, _join(k, "signal"), f"a sensor signal: {_one_of(list(vocab.sensors))}", "none")
            sig = w.choice(m["signal"][1], _join(k, "signal"), list(vocab.sensors), "a sensor signal:")
            sensor = vocab.sensors[sig]
            native = _quantity_native(QUANTITIES[sensor].unit)  # the sensor's unit (plant_rt.sensors)
            if "value" in m:
                f = replace(f, signal=sig, sensor=sensor, value=w.quantity(m["value"][1], _join(k, "value"), native))
            elif kind == "sensor_offset":
                raise w.error(n, _join(k, "value"), "the offset 'value'", "none")
            else:
                f = replace(f, signal=sig, sensor=sensor)  # stuck at the last sample
        elif kind in ("capacitance", "load_step"):
            if "value" not in m:
                raise w.error(n, _join(k, "value"), "a 'value'", "none")
            dim = "capacitance" if kind == "capacitance" else "power"
            f = replace(f, value=w.quantity(m["value"][1], _join(k, "value"), dim, lo=0.0, lo_open=kind == "capacitance"))
        out.append(f)
    return tuple(out)


# ---- assertions

_CMP = tuple(A.OPS)
_MAX_COUNT = int(MAGNITUDE["dimensionless"][0])  # counts: the magnitude of plain numbers
_STATS = ("max", "min", "mean", "final", "integral")
EACH = ("return",)  # `each:` windows: the scenario's return_to segments
_COMMON = ("name", "controller")
_ASSERT_KINDS: dict[str, tuple[str, ...]] = {
    **{s: (s, "window", "each", "tol") + _CMP + _COMMON for s in _STATS},
    "time_above": ("time_above", "threshold", "window", "continuous") + _CMP + _COMMON,
    "time_below": ("time_below", "threshold", "window", "continuous") + _CMP + _COMMON,
    "settling": ("settling", "target", "band", "after", "until") + _CMP + _COMMON,
    "metric": ("metric", "tol") + _CMP + _COMMON,
    "pacing": ("pacing",) + _CMP + _COMMON,
    "bus": ("bus", "message", "tolerance", "timeout", "window") + _CMP + _COMMON,
    "compare": ("compare", "controller", "tol", "name") + _CMP,
    "event": ("event", "after_fault", "within", "window") + _CMP + _COMMON,
    "arrives": ("arrives", "window", "at_least") + _COMMON,
    "absent": ("absent", "window") + _COMMON,
}


@dataclass
class _Ctx:
    w: _Walker
    vocab: Vocabulary
    duration: float
    period: float
    controllers: tuple[str, ...]
    faults: tuple[S.Fault, ...]
    returns: tuple[tuple[float, float], ...] = ()  # the scenario's return_to segments, [t0, t1] s
    waits: bool = False  # the scenario has wait_until steps: its times move in the run


def _limit(c: _Ctx, n: yaml.Node, k: str, m: Mapping[str, tuple[yaml.Node, yaml.Node]], native: Native,
           of: str = "") -> A.Limit:
    """The comparator and its value. of="time": a time within the run (a longer one passes or fails
    whatever the run does); of="count": a count >= 0 (at_least: -1 passes whatever)."""
    lim = _comparator(c.w, n, k, m, native)
    op, value = lim.op, lim.value
    if of == "time" and not 0 <= value <= c.duration + 1e-9:
        raise c.w.error(m[op][1], _join(k, op), f"a time of at most the run's duration ({_t(c.duration)})",
                        _t(value))
    if of == "count" and value < 0:
        raise c.w.error(m[op][1], _join(k, op), "a count >= 0", repr(m[op][1].value))
    return lim


def _comparator(w: _Walker, n: yaml.Node, k: str, m: Mapping[str, tuple[yaml.Node, yaml.Node]],
                native: Native) -> A.Limit:
    """Exactly one of below, at_most, above, at_least, equals (with an optional tol) in `native`."""
    ops = [o for o in _CMP if o in m]
    if len(ops) != 1:
        raise w.error(n, k, f"exactly one comparator ({', '.join(_CMP)})",
                      "none" if not ops else " and ".join(repr(o) for o in ops))
    op = ops[0]
    value = w.quantity(m[op][1], _join(k, op), native)
    tol = 0.0
    if "tol" in m:
        if op != "equals":
            raise w.error(m["tol"][0], _join(k, "tol"), "'tol' only with 'equals'", f"'tol' with {op!r}")
        tol = w.quantity(m["tol"][1], _join(k, "tol"), native, lo=0.0)
    elif op == "equals":
        tol = A.DEFAULT_TOL
    return A.Limit(op, value, tol)


def _window(c: _Ctx, m: Mapping[str, tuple[yaml.Node, yaml.Node]], k: str) -> A.Window:
    if "window" not in m:
        return A.Window()
    node = m["window"][1]
    wk = _join(k, "window")
    items = c.w.seq(node, wk, "[start, end] times")
    if len(items) != 2:
        raise c.w.error(node, wk, "[start, end] (two times; 'end' = the end of the run)", f"{len(items)} items")
    start = 0.0 if _word(c, items[0], "start") else c.w.time(items[0], wk + "[0]")
    end = None if _word(c, items[1], "end") else c.w.time(items[1], wk + "[1]")
    if start >= c.duration - 1e-12:
        raise c.w.error(items[0], wk + "[0]", f"a start before the end of the run ({c.duration:g} s)", f"{start:g} s")
    if end is not None:
        if end <= start:
            raise c.w.error(items[1], wk + "[1]", f"an end after the start ({start:g} s)", f"{end:g} s")
        if end > c.duration + 1e-9:
            raise c.w.error(items[1], wk + "[1]", f"an end within the run (<= {c.duration:g} s) or 'end'",
                            f"{end:g} s")
    return A.Window(start, end)


def _each(c: _Ctx, m: Mapping[str, tuple[yaml.Node, yaml.Node]], k: str) -> tuple[str, tuple[A.Window, ...]]:
    """`each: return`: one window per return_to segment of the scenario, [its start, its end]."""
    if "each" not in m:
        return "", ()
    ek = _join(k, "each")
    node = m["each"][1]
    if "window" in m:
        raise c.w.error(m["each"][0], ek, "'each' or 'window', not both", "both")
    each = c.w.choice(node, ek, EACH, "a kind of window:")
    if c.waits:
        raise c.w.error(node, ek, "a scenario without wait_until steps (they move the returns to where the "
                                  "run finds the condition)", "wait_until steps")
    if not c.returns:
        raise c.w.error(node, ek, "a scenario with return_to segments", "none")
    return each, tuple(A.Window(t0, t1) for t0, t1 in c.returns)


def _word(c: _Ctx, node: yaml.Node, word: str) -> bool:
    return isinstance(node, yaml.ScalarNode) and node.tag.endswith(":str") and node.value == word


def _signal_name(c: _Ctx, node: yaml.Node, k: str) -> tuple[str, Native]:
    return _signal_of(c.w, c.vocab.signals, node, k)


def _signal_of(w: _Walker, signals: Mapping[str, Native], node: yaml.Node, k: str) -> tuple[str, Native]:
    v = w.value(node, k)
    if not isinstance(v, str) or v not in signals:
        shown = repr(v) if v is not None else "nothing"
        hint = _hint(v, signals) if isinstance(v, str) else ""
        raise w.error(node, k, "a recorded signal (a truth channel, a quantity of the I/O map, or a DBC signal it binds)",
                      f"{shown}{hint}")
    return v, signals[v]


def _filter(c: _Ctx, m: Mapping[str, tuple[yaml.Node, yaml.Node]], k: str) -> tuple[str, ...]:
    if "controller" not in m:
        return ()
    node = m["controller"][1]
    nodes = node.value if isinstance(node, yaml.SequenceNode) else [node]
    return tuple(c.w.choice(x, _join(k, "controller"), c.controllers, "a controller of this plan:") for x in nodes)


def _fault_ref(c: _Ctx, node: yaml.Node, k: str) -> S.Fault:
    v = c.w.value(node, k)
    names = {f.name: f for f in c.faults if f.name}
    if isinstance(v, int) and not isinstance(v, bool):
        if 0 <= v < len(c.faults):
            return c.faults[v]
        raise c.w.error(node, k, f"a fault index 0..{len(c.faults) - 1}" if c.faults else "a fault (the plan has none)",
                        repr(v))
    if isinstance(v, str) and v in names:
        return names[v]
    hint = _hint(v, names) if isinstance(v, str) else ""
    raise c.w.error(node, k, "a fault index or name", f"{v!r}{hint}")


def _within(c: _Ctx, node: yaml.Node, k: str) -> float:
    """A time, or a number of control periods ('5 periods'), within the run."""
    expected = f"a time or a number of control periods ('5 periods') of at most the run's duration ({_t(c.duration)})"
    v = c.w.value(node, k)
    parts = split(v) if isinstance(v, str) else None
    if parts is not None and parts[1] in ("period", "periods") and parts[0] >= 0:
        within = parts[0] * c.period
    else:
        try:
            within = c.w.time(node, k)
        except PlanError as e:
            raise c.w.error(node, k, expected, e.found) from None
    if not within <= c.duration + 1e-9:  # '1e999 periods' too: it would pass whenever the event comes
        raise c.w.error(node, k, expected, repr(v))
    return within


def _assertion(c: _Ctx, n: yaml.Node, k: str) -> A.Check:
    w = c.w
    kind = _kind(w, n, k, _ASSERT_KINDS, "assertion")
    m = w.mapping(n, k, _ASSERT_KINDS[kind])
    name = w.text(m["name"][1], _join(k, "name"), MAX_ASSERTION_NAME) if "name" in m else ""
    line = _line(n)
    kn = m[kind][1]
    kk = _join(k, kind)
    if kind in _STATS:
        sig, native = _signal_name(c, kn, kk)
        if kind == "integral":  # of a power: an energy (the only integral a plan needs so far)
            if native.dimension != "power":
                raise w.error(kn, kk, "a power signal (its integral over the window is an energy)",
                              f"{sig!r} ({native.dimension})")
            native = Native("energy", native.scale)
        each, windows = _each(c, m, k)
        return A.StatCheck(kind, sig, native, _limit(c, n, k, m, native), _window(c, m, k), name, _filter(c, m, k), line,
                           each, windows)
    if kind in ("time_above", "time_below"):
        sig, native = _signal_name(c, kn, kk)
        if "threshold" not in m:
            raise w.error(n, _join(k, "threshold"), "a 'threshold'", "none")
        thr = w.quantity(m["threshold"][1], _join(k, "threshold"), native)
        cont = w.boolean(m["continuous"][1], _join(k, "continuous")) if "continuous" in m else False
        return A.TimeCheck(sig, native, kind == "time_above", thr, _limit(c, n, k, m, Native("time"), "time"), cont,
                           _window(c, m, k), name, _filter(c, m, k), line)
    if kind == "settling":
        sig, native = _signal_name(c, kn, kk)
        for req in ("target", "band"):
            if req not in m:
                raise w.error(n, _join(k, req), f"a {req!r}", "none")
        target = w.quantity(m["target"][1], _join(k, "target"), native)
        band = w.quantity(m["band"][1], _join(k, "band"), native, lo=0.0, lo_open=True)
        after = w.time(m["after"][1], _join(k, "after")) if "after" in m else 0.0
        until = None
        if "until" in m and not _word(c, m["until"][1], "end"):
            until = w.time(m["until"][1], _join(k, "until"))
            if until <= after or until > c.duration + 1e-9:
                raise w.error(m["until"][1], _join(k, "until"), f"a time after 'after' and <= {c.duration:g} s",
                              f"{until:g} s")
        if after >= c.duration:
            raise w.error(m["after"][1], _join(k, "after"), f"a time before the end ({c.duration:g} s)", f"{after:g} s")
        return A.SettlingCheck(sig, native, target, band, after, _limit(c, n, k, m, Native("time"), "time"), until, name,
                               _filter(c, m, k), line)
    if kind in ("metric", "pacing"):
        table = c.vocab.metrics if kind == "metric" else c.vocab.pacing
        metric = w.choice(kn, kk, list(table), "a run metric:" if kind == "metric" else "a pacing figure:")
        return A.MetricCheck(kind, metric, table[metric], _limit(c, n, k, m, table[metric]), name, _filter(c, m, k), line)
    if kind == "bus":
        check = w.choice(kn, kk, A.BUS_CHECKS, "a bus check:")
        return _bus_check(c, n, k, m, check, name, line)
    if kind == "compare":
        return _compare(c, n, k, m, name, line)
    if kind in ("arrives", "absent"):
        msg = _message(w, kn, kk, c.vocab)
        count = w.integer(m["at_least"][1], _join(k, "at_least"), lo=1, hi=_MAX_COUNT) if "at_least" in m else 1
        return A.ArrivalCheck(msg, kind == "arrives", count, _window(c, m, k), name, _filter(c, m, k), line)
    return _event(c, n, k, m, name, line)


def _bus_check(c: _Ctx, n: yaml.Node, k: str, m: Mapping[str, tuple[yaml.Node, yaml.Node]], check: str,
               name: str, line: int) -> A.BusCheck:
    w = c.w
    timed = check in ("cycle_time_violations", "timeouts")
    if "message" in m and check == "unexpected_ids":
        raise w.error(m["message"][0], _join(k, "message"), "no 'message' (unexpected IDs are not in the DBC)",
                      "a message")
    msgs: list[tuple[str, float]] = []
    if "message" in m:
        node = m["message"][1]
        for x in node.value if isinstance(node, yaml.SequenceNode) else [node]:
            msg = _message(w, x, _join(k, "message"), c.vocab)
            cyc = c.vocab.messages[msg].cycle
            if timed and cyc <= 0:
                raise w.error(x, _join(k, "message"), "a cyclic message (GenMsgCycleTime > 0)",
                              f"{msg!r} (event-driven)")
            msgs.append((msg, cyc))
    elif check != "unexpected_ids":
        msgs = [(mn, mi.cycle) for mn, mi in c.vocab.messages.items() if mi.cycle > 0 or not timed]
    tolerance = 0.1
    if "tolerance" in m:
        if check != "cycle_time_violations":
            raise w.error(m["tolerance"][0], _join(k, "tolerance"), "'tolerance' only with cycle_time_violations",
                          f"'tolerance' with {check!r}")
        tolerance = w.quantity(m["tolerance"][1], _join(k, "tolerance"), "ratio", lo=0.0, lo_open=True)
        if tolerance > 1.0:  # beyond, a frame may come at no time at all and be on time
            raise w.error(m["tolerance"][1], _join(k, "tolerance"), "a tolerance of at most 100 %",
                          repr(m["tolerance"][1].value))
    timeout = None
    if "timeout" in m:
        if check != "timeouts":
            raise w.error(m["timeout"][0], _join(k, "timeout"), "'timeout' only with timeouts", f"'timeout' with {check!r}")
        timeout = w.time(m["timeout"][1], _join(k, "timeout"), positive=True)
        if timeout > c.duration + 1e-9:
            raise w.error(m["timeout"][1], _join(k, "timeout"), f"a time of at most the run's duration "
                          f"({_t(c.duration)})", _t(timeout))
    lim = _limit(c, n, k, m, Native("dimensionless"), "count")
    return A.BusCheck(check, tuple(msgs), lim, tolerance, timeout, _window(c, m, k), name, _filter(c, m, k), line,
                      named="message" in m)


def _compare(c: _Ctx, n: yaml.Node, k: str, m: Mapping[str, tuple[yaml.Node, yaml.Node]], name: str,
             line: int) -> A.CompareCheck:
    w = c.w
    table = {**c.vocab.metrics, **c.vocab.pacing}
    metric = w.choice(m["compare"][1], _join(k, "compare"), list(table), "a run metric:")
    if len(c.controllers) < 2:
        raise w.error(n, k, "a plan with two or more controllers to compare", f"{len(c.controllers)} controller")
    subject = None
    if "controller" in m:
        subject = w.choice(m["controller"][1], _join(k, "controller"), c.controllers, "a controller of this plan:")
    ops = [o for o in _CMP if o in m]
    if len(ops) != 1:
        raise w.error(n, k, f"exactly one comparator ({', '.join(_CMP)}) naming the other controller",
                      "none" if not ops else " and ".join(repr(o) for o in ops))
    op = ops[0]
    other = w.choice(m[op][1], _join(k, op), c.controllers, "a controller of this plan:")
    if other == subject:
        raise w.error(m[op][1], _join(k, op), "a different controller than 'controller'", repr(other))
    tol = 0.0
    if "tol" in m:
        if op != "equals":
            raise w.error(m["tol"][0], _join(k, "tol"), "'tol' only with 'equals'", f"'tol' with {op!r}")
        tol = w.quantity(m["tol"][1], _join(k, "tol"), table[metric], lo=0.0)
    elif op == "equals":
        tol = A.DEFAULT_TOL
    return A.CompareCheck(metric, table[metric], op, other, subject, tol, name, line)


def _event(c: _Ctx, n: yaml.Node, k: str, m: Mapping[str, tuple[yaml.Node, yaml.Node]], name: str,
           line: int) -> A.EventCheck:
    w = c.w
    event = w.choice(m["event"][1], _join(k, "event"), c.vocab.events, "an event:")
    fault = _fault_ref(c, m["after_fault"][1], _join(k, "after_fault")) if "after_fault" in m else None
    if "within" in m:
        if fault is None:
            raise w.error(m["within"][0], _join(k, "after_fault"), "'after_fault' with 'within'", "none")
        ops = [o for o in _CMP if o in m]
        if ops or "window" in m:
            bad = ops[0] if ops else "window"
            raise w.error(m[bad][0], _join(k, bad), "'within' alone (it is the limit)", repr(bad))
        within = _within(c, m["within"][1], _join(k, "within"))
        return A.EventCheck(event, A.Limit("at_most", within), fault.at, fault.label, within, A.Window(), name,
                            _filter(c, m, k), line)
    if fault is not None and "window" in m:
        raise w.error(m["window"][0], _join(k, "window"), "'after_fault' or 'window', not both", "both")
    lim = _limit(c, n, k, m, Native("dimensionless"), "count")
    if fault is not None:
        win = A.Window(fault.at, None if fault.end >= c.duration else fault.end)
        return A.EventCheck(event, lim, fault.at, fault.label, None, win, name, _filter(c, m, k), line)
    return A.EventCheck(event, lim, None, "", None, _window(c, m, k), name, _filter(c, m, k), line)


def _assertions(c: _Ctx, node: yaml.Node | None, key: str) -> tuple[A.Check, ...]:
    if node is None:
        return ()
    out: list[A.Check] = []
    seen: dict[str, int] = {}
    for i, n in enumerate(c.w.seq(node, key, "assertions")):
        chk = _assertion(c, n, f"{key}[{i}]")
        if not chk.name:
            chk = replace(chk, name=A.default_name(chk))
        if chk.name in seen:
            raise c.w.error(n, f"{key}[{i}]", "assertion names used once (give a 'name')",
                            f"{chk.name!r} again (first on line {seen[chk.name]})")
        seen[chk.name] = _line(n)
        out.append(chk)
    return tuple(out)


# --------------------------------------------------------------------------- entry points

_TOP = ("name", "description", "contract", "bus", "pacing", "control_period", "duration", "seed", "plant", "sensors",
        "scenario", "controllers", "faults", "assertions")


def _timed_events(w: _Walker, lv: tuple[S.LvEvent, ...], faults: tuple[S.Fault, ...], duration: float,
                  period: float, vocab: Vocabulary) -> None:
    """LV events and faults that would change nothing, known at load: they start in no period of
    the run, or (faults) act in none once rounded to periods as the scenario rounds them, or wait
    for a frame of the plant's that its schedule never sends in their window."""
    n = n_periods(duration, period)
    for e in lv:
        if S.tick_of(e.at, period) >= n:
            raise w.error(e.line, e.key + ".at", f"an LV event before the end of the run ({_t(duration)})",
                          f"{e.at:.9g} s (period {S.tick_of(e.at, period)}; the run's are 0 .. {n - 1})")
    for f in faults:
        k = f"faults[{f.index}]"
        start, stop = S.tick_of(f.at, period), S.tick_of(f.end, period)
        if start >= n:
            raise w.error(f.line, k + ".at", f"a start before the end of the run ({_t(duration)})",
                          f"{f.at:.9g} s (period {start}; the run's are 0 .. {n - 1})")
        if stop <= start:
            raise w.error(f.line, k + ".duration", f"a fault of at least one control period ({_t(period)}): rounded "
                          "to periods it acts in none", f"{_t(f.end - f.at)} at {f.at:.9g} s (from the start of "
                          f"period {start} to the start of period {stop})")
        if f.by > duration + 1e-9:  # held longer than the run, a delayed frame is a dropped one
            raise w.error(f.line, k + ".by", f"a time of at most the run's duration ({_t(duration)})", _t(f.by))
        if f.message:
            _frame_in_window(w, f, start, stop, period, vocab)


def _wait_timeouts(w: _Walker, scn: S.Scenario, duration: float) -> None:
    """Each wait's timeout ends within the run, the wait starting where the layout puts it (the
    waits before it taking no time): a longer one could never time out, the run would end first."""
    for p in S.layout(scn.steering):
        if p.wait is not None and p.t0 + p.wait.timeout > duration + 1e-9:
            raise w.error(p.line, p.key + ".timeout", f"a timeout that ends within the run (the wait starts at "
                          f"{_t(p.t0)}, the run lasts {_t(duration)}: at most {_t(max(0.0, duration - p.t0))})",
                          _t(p.wait.timeout))


def _frame_in_window(w: _Walker, f: S.Fault, start: int, stop: int, period: float, vocab: Vocabulary) -> None:
    """A frame fault on a frame the plant sends acts only in the periods that frame goes out: every
    period for PlantFast, k % cycle == start delay for the others (the plant node's schedule). The
    ECU's frames (an external ECU's) are not known here: the run reports a fault that met none."""
    info = vocab.messages[f.message]
    if info.sender != "plant" or info.role == "tick" or info.cycle <= 0:
        return
    cycle = _ticks(info.cycle, period)
    offset = _ticks(info.offset, period) % cycle
    if start + (offset - start) % cycle >= stop:  # the first period at or after start that sends it
        raise w.error(f.line, f"faults[{f.index}]", f"a window in which the plant sends {f.message} (every "
                      f"{cycle} periods, in periods k with k % {cycle} == {offset})", f"periods {start} .. {stop - 1}")


def load_plan(path: str | Path, vocab: Vocabulary | None = None, source: bytes | None = None) -> Plan:
    """Read and validate one plan; raise PlanError (one line) on the first problem. `source`: the
    plan's bytes as kept elsewhere (a run log's), validated as if read from `path`, which names
    it in errors, gives its default name and is where its contract files are relative to."""
    return _load(path, vocab, source=source)[0]


def _load(path: str | Path, vocab: Vocabulary | None,
          default: Callable[[], Vocabulary] = lambda: vocabulary(), source: bytes | None = None) -> tuple[Plan, int]:
    """The plan and the line of its 'name' key (1 without one). The file is read once: a pipe
    (`hil run <(cat plan.yaml)`) gives its bytes once, and they are the bytes the plan keeps."""
    file = str(path)
    source = read_source(file) if source is None else check_size(source, file)
    root = compose(source, file)
    w = _Walker(file)
    m = w.mapping(root, "", _TOP)
    files: tuple[Path | None, Path | None] = (None, None)
    if "contract" in m:
        files = _contract_files(w, m["contract"][1], "contract", Path(path))
        if vocab is None:  # the command line's --dbc/--map (a vocabulary given) win over the plan's
            vocab = vocabulary(_plan_contract(w, m["contract"][1], files))
    plan = _plan_of(w, root, m, vocab or default(), Path(path))
    return replace(plan, source=source, contract_files=files), _line(m["name"][0]) if "name" in m else 1


def _contract_files(w: _Walker, node: yaml.Node, key: str, plan: Path) -> tuple[Path | None, Path | None]:
    """`contract: {dbc: FILE, map: FILE}`, each relative to the plan's folder."""
    cm = w.mapping(node, key, ("dbc", "map"))
    out = []
    for k in ("dbc", "map"):
        if k in cm:
            text = w.text(cm[k][1], _join(key, k))
            out.append((plan.parent / text) if not Path(text).is_absolute() else Path(text))
        else:
            out.append(None)
    if out == [None, None]:
        raise w.error(node, key, "a dbc, a map or both", "neither")
    return out[0], out[1]


def _plan_contract(w: _Walker, node: yaml.Node, files: tuple[Path | None, Path | None]) -> Any:
    from hil.contract import load_contract
    from hil.errors import ContractError

    try:
        return load_contract(*files)
    except ContractError as e:
        raise w.error(node, "contract", "a DBC and I/O map that load", str(e)) from None


def _plan_of(w: _Walker, root: yaml.Node, m: Mapping[str, tuple[yaml.Node, yaml.Node]], vocab: Vocabulary,
             p: Path) -> Plan:
    get = lambda k: m[k][1] if k in m else None  # noqa: E731

    name = p.stem
    if "name" in m:
        name = w.text(m["name"][1], "name")
    if not _NAME.match(name):
        raise w.error(m["name"][1] if "name" in m else 1, "name", f"a plan name of at most {MAX_NAME} letters, "
                      "digits, _ . - (it names the run's log directory)", repr(name))
    description = w.text(m["description"][1], "description") if "description" in m else ""
    plant = _plant(w, get("plant"), "plant")
    period = _control_period(w, get("control_period"), "control_period", plant.params.dt, vocab)
    seed = w.integer(m["seed"][1], "seed", lo=0, hi=2**32 - 1) if "seed" in m else 0
    bus = _bus(w, get("bus"), "bus")
    pacing = _pacing(w, get("pacing"), "pacing", period)
    noise = True
    if "sensors" in m:
        sm = w.mapping(m["sensors"][1], "sensors", ("noise",))
        noise = w.boolean(sm["noise"][1], "sensors.noise") if "noise" in sm else True
    controllers = _controllers(w, get("controllers"), "controllers", vocab)
    scn = _scenario(w, get("scenario"), "scenario", plant.params, period, vocab.signals)
    faults = _faults(w, get("faults"), "faults", vocab)

    end = S.scenario_end(scn, faults)
    if "duration" in m:
        duration = w.time(m["duration"][1], "duration", positive=True)
    elif end > 0:
        duration = end
    else:
        raise w.error(root, "duration", "a 'duration' (or a scenario whose end gives one)", "none")
    faults = tuple(replace(f, end=min(f.end, duration)) for f in faults)
    _timed_events(w, scn.lv, faults, duration, period, vocab)
    if duration < end - 1e-9:
        raise w.error(m["duration"][1], "duration", f"a duration covering the scenario (>= {_t(end)})", _t(duration))
    _wait_timeouts(w, scn, duration)

    pieces = S.layout(scn.steering)
    ctx = _Ctx(w, vocab, duration, period, tuple(s.label for s in controllers), faults,
               S.return_windows(pieces), any(p.kind == "wait" for p in pieces))
    checks = _assertions(ctx, get("assertions"), "assertions")
    return Plan(name=name, path=p, duration=duration, description=description, bus=bus, pacing=pacing,
                control_period=period, seed=seed, plant=plant, noise=noise, scenario=scn,
                controllers=controllers, faults=faults, assertions=checks)


def plan_files(folder: str | Path) -> list[Path]:
    """The *.yaml and *.yml files under a folder, in sub-folders too, sorted. A folder that cannot
    be listed is a PlanError naming it (Path.rglob would skip it, and its plans with it)."""

    def unreadable(e: OSError) -> None:
        raise PlanError(str(e.filename or folder), 0, "(folder)", "a readable folder",
                        f"{type(e).__name__}: {e.strerror or e}")

    out: list[Path] = []
    for top, _, names in os.walk(folder, onerror=unreadable):
        out += [Path(top, n) for n in names if n.endswith((".yaml", ".yml"))]
    return sorted(out)


def load_plans(paths: Iterable[str | Path], vocab: Vocabulary | None = None) -> list[Plan]:
    """Load every plan (a directory means its plan_files) and validate all before returning.
    Plan names must be unique (they name the log directories)."""
    default = functools.cache(vocabulary)  # the default contract's, read once for all the plans
    files: list[Path] = []
    for path in paths:
        files += plan_files(path) if Path(path).is_dir() else [Path(path)]
    plans: list[Plan] = []
    seen: dict[str, Path] = {}
    for f in files:
        plan, name_line = _load(f, vocab, default)
        if plan.name in seen:
            raise PlanError(str(f), name_line, "name", "plan names used once in a run",
                            f"{plan.name!r} again (also {seen[plan.name]})")
        seen[plan.name] = f
        plans.append(plan)
    return plans
