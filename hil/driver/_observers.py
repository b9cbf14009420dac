"""Observers of a run: small objects the run loop calls (python-can's Listener, for periods).

The loop calls `on_start(node, ecu)` once before the plant node publishes tick 0 (ecu: the ECU
node when it runs in this thread, else None), `before_period(node)`
before each period (the only place an observer may change the plant: a fault schedule),
`after_period(node)` after it, `on_frame(direction, msg)` for every frame the plant node sends
("tx") or receives ("rx"), and `stop()` when the run is over, whatever ended it. An observer
overrides only what it needs; the loop calls nothing else, so an idle hook costs nothing.

`node` is the PlantNode (or the plant-only view of hil.driver._simulate): observers read
node.k, node.t, node.plant (x, aux, u, p), node.sensors.out (the published measurement),
node.delta_cmd, node.hands_off, node.state, node.command and node.ecu_status.
"""

from __future__ import annotations

import math
import time
from array import array
from typing import Any, Callable, Iterable, Mapping

import can
import numpy as np

from plant_rt import model as M
from plant_rt.sensors import S_DELTA_DEG, S_ID, S_IQ, S_OMEGA, S_UDC, S_V_KMH


class Observer:
    """Base class: every hook does nothing. Subclass and override what the observer needs."""

    def on_start(self, node: Any, ecu: Any = None) -> None:
        """Before the plant node publishes tick 0; ecu: the in-process ECU node, or None."""

    def before_period(self, node: Any) -> None:
        """Before the period node.k .. node.k + 1 runs."""

    def after_period(self, node: Any) -> None:
        """After a period: node.k and node.t are its end."""

    def on_frame(self, direction: str, msg: can.Message) -> None:
        """A frame the plant node sent ("tx") or received ("rx")."""

    def stop(self) -> None:
        """The run is over (finished, stopped or failed)."""


def overridden(observers: Iterable[Observer], hook: str) -> list[Callable[..., None]]:
    """The bound `hook` of each observer that overrides it (the loop calls only those). An
    observer whose instance sets the hook to None has nothing to do in it for this run."""
    base = getattr(Observer, hook)
    return [f for o in observers if getattr(type(o), hook) is not base and (f := getattr(o, hook)) is not None]


def frame_fanout(observers: Iterable[Observer]) -> Callable[[str, can.Message], None] | None:
    """One frame hook for the plant node: None when no observer wants frames (the node keeps its
    fast send path), the observer's own method for one, a fan-out for several."""
    calls = overridden(observers, "on_frame")
    if not calls:
        return None
    if len(calls) == 1:
        return calls[0]

    def fanout(direction: str, msg: can.Message) -> None:
        for call in calls:
            call(direction, msg)

    return fanout


class RunClock(Observer):
    """The time a frame happened on the run's clock: simulated time in lockstep; in realtime the
    frame's own timestamp (wall clock, python-can and SocketCAN stamp frames so) since `clock0`."""

    def __init__(self, lockstep: bool, clock0: float) -> None:
        self.lockstep = lockstep
        self.clock0 = clock0
        self.node: Any = None

    def on_start(self, node: Any, ecu: Any = None) -> None:
        self.node = node

    def frame_time(self, msg: can.Message) -> float:
        if self.lockstep:
            return self.node.t
        return msg.timestamp - self.clock0 if msg.timestamp else time.time() - self.clock0


# ------------------------------------------------------------------------------------ channels

# name -> (source, index or key, dimension). Sources: "x" plant state, "aux" plant outputs of the
# period, "u" plant inputs, "meas" the measurement the plant published (DBC units), "node" a node
# attribute, "cmd" the applied EcuCommand field, "ecu" the last EcuStatus signal. Recorded per
# period as they are; _post turns the few derived ones into their quantity after the run.
# The truth of the plant a plan may name, SI:
TRUTH_CHANNELS: dict[str, tuple[str, Any, str]] = {
    "u_dc": ("x", M.X_UDC, "voltage"), "u_dc_max": ("aux", M.A_UDC_MAX, "voltage"),
    "i_q": ("x", M.X_IQ, "current"), "i_d": ("x", M.X_ID, "current"),
    "delta_f": ("x", M.X_DELTA, "angle"), "omega_m": ("x", M.X_DDELTA, "angular_rate"),
    "delta_cmd": ("node", "delta_cmd", "angle"), "hands_off": ("node", "hands_off", "dimensionless"),
    "P_SAT": ("aux", M.A_PSAT, "power"), "P_SAT_ava": ("aux", M.A_PEQ14, "power"),
    "P_rec": ("aux", M.A_PDC, "power"), "P_dc": ("aux", M.A_PDC, "power"), "P_R": ("aux", M.A_PR, "power"),
    "duty": ("aux", M.A_DUTY, "ratio"), "T_e": ("aux", M.A_TE, "torque"), "tau_a": ("aux", M.A_TAU_A, "torque"),
    "stage": ("aux", M.A_STAGE, "dimensionless"), "quadrant": ("aux", M.A_QUAD, "dimensionless"),
    "regen": ("aux", M.A_REGEN, "dimensionless"), "v": ("u", M.U_V, "speed"),
}
# more of the plant and the node, recorded for manoeuvres and the report (plans do not name them)
DETAIL_CHANNELS: dict[str, tuple[str, Any, str]] = {
    "u_dc_min": ("aux", M.A_UDC_MIN, "voltage"), "i_src": ("aux", M.A_ISRC, "current"),
    "u_d": ("aux", M.A_UD, "voltage"), "u_q": ("aux", M.A_UQ, "voltage"),
    "state": ("node", "state", "dimensionless"), "u_dc_meas": ("meas", S_UDC, "voltage"),
}
# The harness's quantities (hil.contract's QUANTITIES) as the plant published or last received
# them, in their native units (deg, km/h); a DBC signal bound to one is that channel times the
# binding's factor (TraceRecorder's `signals`).
QUANTITY_CHANNELS: dict[str, tuple[str, Any, str]] = {
    "bus_voltage": ("meas", S_UDC, "voltage"), "current_q": ("meas", S_IQ, "current"),
    "current_d": ("meas", S_ID, "current"), "motor_speed": ("meas", S_OMEGA, "angular_rate"),
    "steer_angle": ("meas", S_DELTA_DEG, "angle"), "vehicle_speed": ("meas", S_V_KMH, "speed"),
    "steer_angle_cmd": ("node", "delta_cmd", "angle"), "brake_duty": ("aux", M.A_DUTY, "ratio"),
    "hands_off": ("node", "hands_off", "dimensionless"), "plant_state": ("node", "state", "dimensionless"),
    "command_mode": ("cmd", 0, "dimensionless"), "voltage_d_ref": ("cmd", 1, "voltage"),
    "voltage_q_ref": ("cmd", 2, "voltage"), "current_q_ref": ("cmd", 3, "current"),
    "brake_request": ("cmd", 4, "dimensionless"),
    **{k: ("ecu", k, "dimensionless") for k in ("leso_disturbance", "leso_bus_voltage", "derating",
                                                 "controller_state", "controller_type")},
}
CHANNELS = {**TRUTH_CHANNELS, **DETAIL_CHANNELS, **QUANTITY_CHANNELS}


def _post(params: Any) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    return {
        "omega_m": lambda a: params[M.P_KAPPA] * a,  # motor speed from the road-wheel rate
        "P_rec": lambda a: np.maximum(-a, 0.0),  # power the bus receives from the machine
        "v": lambda a: np.maximum(a, params[M.P_VMIN]),  # the model's floor on the speed
        "steer_angle_cmd": np.degrees,  # the node holds the demand in rad, the quantity is in deg
    }


TRACE_CHUNK = 65536  # periods per recorded chunk: nothing is allocated for periods not yet run


class TraceRecorder(Observer):
    """Records the named CHANNELS once per period (only those asked for) plus "t", at most
    n_periods, into chunks of TRACE_CHUNK periods allocated as the run goes."""

    def __init__(self, names: Iterable[str], n_periods: int,
                 on_bus: Mapping[str, Callable[[np.ndarray], np.ndarray]] | None = None,
                 signals: Mapping[str, tuple[str, float]] | None = None, *,
                 sink: Callable[[dict[str, np.ndarray]], None] | None = None, keep: bool = True) -> None:
        """on_bus: for the signals (and quantities) a node publishes, what a receiver decodes from
        the values (hil.contract's SignalSpec.on_bus): their traces are the values that were on
        the bus. signals: DBC signal -> (quantity, factor), the contract's bindings
        (Contract.signal_quantity()); a signal's channel is its quantity's times the factor.
        sink: called with each chunk's traces ("t" and the channels, as traces() gives them) when
        it is full and, at stop(), with the last one; keep=False: the chunks are not kept after
        it (traces() is then empty), so memory stays one chunk whatever the run's length."""
        self.sink, self.keep = sink, keep
        self._done = 0  # periods in the chunks before the current one
        self.signals = dict(signals) if signals is not None else _default_signals()
        self.names = sorted(n for n in set(names) if n in CHANNELS or n in self.signals)
        self.on_bus = dict(on_bus or {})
        self.n_periods = n_periods
        self._chunks: list[dict[str, np.ndarray]] = []  # the traces of the chunks handed over, when kept
        self.t = np.zeros(0)
        self.data: dict[str, np.ndarray] = {k: np.zeros(0) for k in self.names}
        self.i = 0  # samples in the current chunk
        self._sources: list[tuple[str, Any, Any]] = []  # (name, array or reader, index)
        self._direct: list[tuple[np.ndarray, np.ndarray, int]] = []
        self._other: list[tuple[np.ndarray, Callable[[Any], float]]] = []
        self._params: np.ndarray | None = None
        self._stopped = False

    def on_start(self, node: Any, ecu: Any = None) -> None:
        plant = node.plant
        self._params = plant.p
        for name in self.names:
            source, key = _source(name, self.signals)[2:]
            if source in ("x", "aux", "u"):
                self._sources.append((name, getattr(plant, source), key))
            elif source == "meas":  # the sensor model's output array, updated in place
                self._sources.append((name, node.sensors.out, key))
            else:
                self._sources.append((name, _reader(node, source, key), None))
        self._next_chunk()

    def _next_chunk(self) -> None:
        if self.i:
            self._hand_over()
            self._done += self.i
        size = max(0, min(TRACE_CHUNK, self.n_periods - self._done)) if self.names else 0  # no channel: no "t"
        self.t, self.data, self.i = np.zeros(size), {k: np.zeros(size) for k in self.names}, 0
        # written and read through memoryviews: a Python float a read, ~50 ns a write, where
        # numpy's item access costs about twice that (the arrays are C-contiguous float64)
        self._t = memoryview(self.t)
        self._direct = [(memoryview(self.data[n]), memoryview(src), j) for n, src, j in self._sources if j is not None]
        self._other = [(memoryview(self.data[n]), src) for n, src, j in self._sources if j is None]

    def after_period(self, node: Any) -> None:
        i = self.i
        if i >= len(self.t):
            if not len(self.t):
                return  # n_periods recorded, or nothing asked for
            self._next_chunk()
            i = 0
            if not len(self.t):
                return
        self._t[i] = node.t
        for dst, src, j in self._direct:
            dst[i] = src[j]
        for dst, read in self._other:
            dst[i] = read(node)
        self.i = i + 1

    def _fixed(self, t: np.ndarray, data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Raw samples as their traces (each fix works sample by sample, so a chunk at a time)."""
        out = {}
        for k in self.names:
            v = data[k]
            for fix in _fixes(k, self._params, self.on_bus, self.signals):
                v = fix(v)
            out[k] = v
        out["t"] = t
        return out

    def _current(self) -> dict[str, np.ndarray]:
        """The traces of the chunk in progress (its samples so far)."""
        return self._fixed(self.t[: self.i], {k: v[: self.i] for k, v in self.data.items()})

    def _hand_over(self) -> None:
        """A chunk is done: its traces, fixed once, to the sink and (keep) to the kept ones."""
        if self.i and (self.sink is not None or self.keep):
            done = self._current()
            if self.sink is not None:
                self.sink(done)
            if self.keep:
                self._chunks.append(done)

    def stop(self) -> None:
        """The run is over: the last chunk to the sink and the kept ones (once)."""
        if not self._stopped:
            self._hand_over()
            self.i, self.t, self.data = 0, np.zeros(0), {k: np.zeros(0) for k in self.names}
        self._stopped = True

    def traces(self) -> dict[str, np.ndarray]:
        if not self.keep:
            return {}
        parts = [*self._chunks, *((self._current(),) if self.i or not self._chunks else ())]
        if len(parts) == 1:
            return parts[0]
        return {k: np.concatenate([d[k] for d in parts]) for k in ("t", *self.names)}


def _source(name: str, signals: Mapping[str, tuple[str, float]]) -> tuple[str, float, str, Any]:
    """(quantity, factor, source, key) of a channel: its own, or for a DBC signal its quantity's."""
    quantity, factor = (name, 1.0) if name in CHANNELS else signals[name]
    source, key, _ = CHANNELS[quantity]
    return quantity, factor, source, key


def _fixes(name: str, params: Any, on_bus: Mapping[str, Callable[[np.ndarray], np.ndarray]],
           signals: Mapping[str, tuple[str, float]]) -> list[Callable[[np.ndarray], np.ndarray]]:
    """What turns a channel's raw samples into its trace, in order: the quantity's derivation
    (_post), a signal's factor, and for what a node publishes what a receiver decodes of it."""
    quantity, factor = _source(name, signals)[:2]
    post = _post(params).get(quantity) if params is not None else None
    published = name in QUANTITY_CHANNELS or name in signals
    return [f for f in (post, (lambda a: a * factor) if factor != 1.0 else None,
                        on_bus.get(name) if published else None) if f is not None]


def _default_signals() -> dict[str, tuple[str, float]]:
    """The default contract's bindings (dbc/sbw_hil.dbc with its map)."""
    from hil.contract import default_contract

    return default_contract().signal_quantity()


def channel_reader(node: Any, name: str, on_bus: Mapping[str, Callable[[np.ndarray], np.ndarray]] | None = None,
                   signals: Mapping[str, tuple[str, float]] | None = None) -> Callable[[], float]:
    """The value channel `name` has now, as TraceRecorder records it (its derived quantity; a DBC
    signal as its quantity times the factor; for what a node publishes, what a receiver decodes
    from the bus): for what a run judges while it goes (a plan's waits). `t` is the node's time.
    signals: as TraceRecorder's (default: the default contract's). KeyError for an unknown name."""
    if name == "t":
        return lambda: float(node.t)
    signals = dict(signals) if signals is not None else _default_signals()
    source, key = _source(name, signals)[2:]
    if source in ("x", "aux", "u", "meas"):  # arrays the plant and the sensor model update in place
        arr = node.sensors.out if source == "meas" else getattr(node.plant, source)
        raw = lambda: float(arr[key])  # noqa: E731
    else:
        read = _reader(node, source, key)
        raw = lambda: read(node)  # noqa: E731
    fix = _fixes(name, node.plant.p, on_bus or {}, signals)
    if not fix:
        return raw

    def value() -> float:
        a = np.array([raw()])
        for f in fix:
            a = f(a)
        return float(a[0])

    return value


def _reader(node: Any, source: str, key: Any) -> Callable[[Any], float]:
    if source == "node":
        return lambda n: float(getattr(n, key))
    if source == "cmd":
        return lambda n: n.command[key]
    return lambda n: float(n.ecu_status.get(key, math.nan))  # "ecu"


# ------------------------------------------------------------------------------------ events

SAFE_STATE = 2  # PlantState.SAFE_STATE
CONTROLLER_FAULT = 4  # EcuStatus.ControllerState fault

# RunRecord.events: rising edges of each flag, as onset times. PlantStatus.FaultFlags bits,
# plant and ECU states, derived flags.
EVENTS = ("safe_state", "cmd_timeout", "e2e_error", "overvoltage", "overspeed", "lockstep_timeout",
          "diode_conduction", "source_lost", "braking", "regen", "derating", "controller_fault")


class EventEdges(Observer):
    """The onset times of the flags of EVENTS; `emit(t, kind, detail)` (a log) sees each onset.

    names: watch only these flags (None: all of them). A run without a log watches only what its
    assertions name: each flag is a reader called every period, so the others would cost time
    for nothing. The flags are one tuple built per period, compared whole with the last one: a
    period where nothing changed costs one comparison, not one per flag."""

    def __init__(self, U_br: float, emit: Callable[..., None] | None = None,
                 names: Iterable[str] | None = None) -> None:
        self.U_br = U_br
        self.emit = emit
        wanted = EVENTS if names is None else set(names)
        unknown = set(wanted) - set(EVENTS)
        if unknown:
            raise ValueError(f"unknown event(s): {', '.join(sorted(unknown))} (known: {', '.join(EVENTS)})")
        self.names = tuple(k for k in EVENTS if k in wanted)  # in the order of EVENTS
        # doubles, not a list of floats: a flag that flaps for hours (the traditional drive's
        # chopper request rises ~25 times a second) costs 8 bytes an onset, not 32
        self.onsets: dict[str, array] = {k: array("d") for k in self.names}
        self._prev: tuple[bool, ...] = (False,) * len(self.names)
        self._state: Callable[[Any], tuple[bool, ...]] = lambda n: self._prev

    def on_start(self, node: Any, ecu: Any = None) -> None:
        self._state = flag_state(node, ecu, self.U_br, self.names)

    def after_period(self, node: Any) -> None:
        now = self._state(node)
        prev = self._prev
        if now == prev:
            return
        t = node.t
        for j, on in enumerate(now):
            if on and not prev[j]:
                self.onsets[self.names[j]].append(t)
                if self.emit is not None:
                    self.emit(t, self.names[j], "onset")
        self._prev = now


# Each flag of EVENTS as an expression on the node after a period. Names: n the node; A[i] the
# plant's aux[i] and U[i] its inputs u[i], each through a memoryview; counters its PlantStats;
# n_to its command timeout; U_br. A flag that counts ("rise": a count's expression) is on in a
# period where the count grew since the period before. Every flag is a Python bool: a memoryview
# reads a Python float (~60 ns), since a numpy item's comparison gives a numpy bool, and
# comparing that with the False of a tuple of Python bools costs ~1.5 us (numpy's comparison),
# where two bools compare by identity.
_FLAGS: dict[str, tuple[str, str]] = {
    "safe_state": ("is", f"n.state == {SAFE_STATE}"),
    "cmd_timeout": ("is", "n.missed_periods >= n_to"),
    "e2e_error": ("rise", "e2e()"),
    "overvoltage": ("is", f"A[{M.A_UDC_MAX}] > U_br"),
    "overspeed": ("is", f"A[{M.A_OVERSPEED}] > 0.5"),
    "lockstep_timeout": ("rise", "counters.lockstep_timeouts"),
    "diode_conduction": ("is", f"A[{M.A_DIODE}] > 0.5"),
    "source_lost": ("is", f"U[{M.U_SRCON}] < 0.5"),
    "braking": ("is", f"A[{M.A_DUTY}] > 0.0"),
    "regen": ("is", f"A[{M.A_REGEN}] > 0.5"),
    "derating": ("is", "bool(n.ecu_status.get('derating', 0))"),
    "controller_fault": ("is", f"n.ecu_status.get('controller_state', 0) == {CONTROLLER_FAULT}"),
}


def flag_state(node: Any, ecu: Any, U_br: float, names: Iterable[str] = EVENTS) -> Callable[[Any], tuple[bool, ...]]:
    """state(node) -> the flags `names` after a period, as one tuple: one generated function,
    not a reader call per flag (a logged run reads all twelve every period)."""
    env: dict[str, Any] = {"A": memoryview(node.plant.aux), "U": memoryview(node.plant.u), "counters": node.counters,
                           "n_to": node.cmd_timeout_periods, "U_br": U_br, "e2e": e2e_errors(node, ecu)}
    lines, items = ["def state(n):"], []
    for j, name in enumerate(names):
        kind, expr = _FLAGS[name]
        if kind == "is":
            items.append(expr)
        else:  # the count now against the period before's, kept in last{j}
            env[f"last{j}"] = [0]
            lines += [f"    c{j} = {expr}", f"    r{j} = c{j} > last{j}[0]", f"    last{j}[0] = c{j}"]
            items.append(f"r{j}")
    lines.append(f"    return ({''.join(i + ', ' for i in items)})")
    exec(compile("\n".join(lines) + "\n", "<event flags>", "exec"), env)  # noqa: S102 - our own text
    return env["state"]


def e2e_errors(node: Any, ecu: Any) -> Callable[[], int]:
    """The E2E errors of every receiver the harness runs so far (errors_and_lost summed), from
    each receiver's running total (E2ECounts.running): an observer asks every period."""
    rx = [c for _, c in receivers(node, ecu)]

    def total() -> int:
        n = 0
        for c in rx:  # a plain loop: a generator costs twice as much here
            n += c.running
        return n

    return total


# ------------------------------------------------------------------------------------ bus

FRAME_CHUNK = 4096  # frame times per message handed to a FrameTimes sink at a time


class FrameTimes(Observer):
    """What the bus checks of a plan read: the times of every frame per message, and of the
    frames with an ID the contract does not have.

    names: keep only these messages (and no unexpected IDs); None: all. lengths (ID -> DLC): also
    keep, in `malformed`, the times of the frames of a known ID that were not valid (another DLC,
    an error or remote frame), for the `arrives` checks. sink: called as sink(kind, message,
    times, now) with each FRAME_CHUNK times of one kind ("frames", "malformed", "unexpected" with
    message None) of one message, in the order they came, and at stop() with the rest (now: the
    run's time then); keep=False: the times are not kept after it (frames, malformed and
    unexpected stay empty), so memory stays a chunk per message whatever the run's length."""

    def __init__(self, id_names: dict[int, str], clock: RunClock, *, names: Iterable[str] | None = None,
                 lengths: Mapping[int, int] | None = None,
                 sink: Callable[[str, str | None, np.ndarray, float], None] | None = None, keep: bool = True) -> None:
        keep_names = None if names is None else set(names)
        self.id_names = {i: n for i, n in id_names.items() if keep_names is None or n in keep_names}
        self.clock = clock
        self.lengths = dict(lengths) if lengths is not None else None
        self.sink, self.keep = sink, keep or sink is None
        self.frames: dict[str, list[float]] = {}
        self.malformed: dict[str, list[float]] = {}
        self.unexpected: list[float] = []
        self.unexpected_ids: set[int] = set()
        self._unexpected = keep_names is None  # filtered, another message is not unexpected
        self._chunks: dict[tuple[str, str | None], list[float]] = {}  # what the sink has not had yet

    def _times(self, kind: str, name: str | None) -> list[float]:
        """Where the times of this kind of this message go: the kept lists, or the sink's chunk."""
        key = (kind, name)
        got = self._chunks.get(key)
        if got is None:
            if self.sink is not None:
                got = self._chunks[key] = []
            elif kind == "unexpected":
                got = self._chunks[key] = self.unexpected
            else:
                got = self._chunks[key] = (self.frames if kind == "frames" else self.malformed).setdefault(name, [])  # type: ignore[arg-type]
        return got

    def on_frame(self, direction: str, msg: can.Message) -> None:
        name = self.id_names.get(msg.arbitration_id)
        if name is None:
            if self._unexpected:
                self._add("unexpected", None, self.clock.frame_time(msg))
                self.unexpected_ids.add(msg.arbitration_id)
            return
        t = self.clock.frame_time(msg)
        self._add("frames", name, t)
        if self.lengths is not None and (len(msg.data) != self.lengths.get(msg.arbitration_id)
                                         or msg.is_error_frame or msg.is_remote_frame):
            self._add("malformed", name, t)

    def _add(self, kind: str, name: str | None, t: float) -> None:
        times = self._times(kind, name)
        times.append(t)
        if self.sink is not None and len(times) >= FRAME_CHUNK:
            self._hand_over(kind, name, times)

    def _hand_over(self, kind: str, name: str | None, times: list[float]) -> None:
        if not times:
            return
        self.sink(kind, name, np.array(times), self.clock.node.t)  # type: ignore[misc]
        if self.keep:
            kept = self.unexpected if kind == "unexpected" else (self.frames if kind == "frames" else
                                                                 self.malformed).setdefault(name, [])  # type: ignore[arg-type]
            kept.extend(times)
        times.clear()

    def stop(self) -> None:
        """The run is over: the rest of every message's times to the sink."""
        if self.sink is not None:
            for (kind, name), times in self._chunks.items():
                self._hand_over(kind, name, times)


def receivers(node: Any, ecu: Any) -> list[tuple[str, Any]]:
    """(message, live E2E counts) of every receiver the harness runs: the plant node's, and the
    in-process ECU node's."""
    return [*node.rx_counts(), *(ecu.rx_counts() if ecu is not None else ())]


class E2EErrorTimes(Observer):
    """The times of the E2E errors of every receiver the harness runs (plant and in-process ECU),
    per message: one entry per error as hil.contract counts them (errors_and_lost)."""

    def __init__(self) -> None:
        self.times: dict[str, list[float]] = {}
        self._rx: list[tuple[int, str, Any]] = []
        self._prev: list[int] = []
        self._total: Callable[[], int] = lambda: 0
        self._seen = 0

    def on_start(self, node: Any, ecu: Any = None) -> None:
        self._rx = [(i, name, counts) for i, (name, counts) in enumerate(receivers(node, ecu))]
        self._prev = [0] * len(self._rx)
        self._total = e2e_errors(node, ecu)

    def after_period(self, node: Any) -> None:
        total = self._total()
        if total == self._seen:  # no new error anywhere: nothing to look up per receiver
            return
        self._seen = total
        prev = self._prev
        for i, name, counts in self._rx:
            errs = counts.errors_and_lost
            if errs > prev[i]:
                self.times.setdefault(name, []).extend([node.t] * (errs - prev[i]))
                prev[i] = errs


class Progress(Observer):
    """Calls progress(label, t, duration) every 5 % of the run."""

    def __init__(self, progress: Callable[[str, float, float], None], label: str, duration: float) -> None:
        self.progress, self.label, self.duration = progress, label, duration
        self._next = 0.0

    def after_period(self, node: Any) -> None:
        if node.t >= self._next:
            self.progress(self.label, node.t, self.duration)
            self._next = node.t + 0.05 * self.duration
