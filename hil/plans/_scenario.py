"""A plan's scenario as data, and its compilation into time functions at the control period.

Units: every value here is SI and at the road wheel (plan.py has already converted "9 deg" and
divided steering-wheel angles by steering.i_s).  The wheel starts centred, so the driver's demand
starts at 0 rad; the speed starts at 30 km/h unless an event at 0 s says otherwise.

Steering segments run one after another; a segment with `at` starts at that absolute time and the
gap before it holds the previous demand.  What "release" means: at the release instant the
driver lets go of the steering wheel.  The demand delta_cmd snaps to 0 rad (a step, no ramp) and
the `released` flag is raised; it stays raised through the holds that follow and is lowered by the
next segment that moves the demand (ramp_to, return_to, sine).  The runner hands the flag to the
plant node, which publishes it as PlantSlow.DriverHandsOff; while it is up the ECU does not track
the 0 rad step but returns the wheel itself (the reference controllers: an active return at
EcuParams.return_rate from the demand they were holding, docs/controllers.md).

Time base: sample k of the compiled arrays is t_k = k * period, the start of control period k,
when the command for that period is taken.  A timed event at t takes effect at the start of the
first period with t_k >= t (see `tick_of`).

Waits: a wait_until step takes no time in the layout (the steering's own time axis).  In a run
the demand holds its value there until the run's WaitSteps observer (hil.plans._waits) finds
the condition held, and the steering segments after it continue shifted by the periods the wait
took (`SteeringClock`, which the demand reads).  Speed, LV events and faults keep the plan's
absolute time.  Everything here stays a pure function of the plan; the clock is the one piece
of run state, owned by the run.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, replace
from typing import Callable, Union

import numpy as np

from hil.errors import ScenarioError

from ._assertions import Condition

DEFAULT_SPEED = 30.0 / 3.6  # m/s
_EPS = 1e-9  # s, tolerance on times written in decimal (0.1 + 0.2 != 0.3)


# --------------------------------------------------------------------------- steering segments


@dataclass(frozen=True)
class Ramp:
    """Linear move of the demand to `target` over `over` seconds or at `rate` rad/s (one of them).
    kind "return" (return_to) is the same motion, named so traces and reports read as the paper."""

    target: float  # rad
    over: float | None = None  # s
    rate: float | None = None  # rad/s, > 0
    kind: str = "ramp"  # "ramp" | "return"
    at: float | None = None
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


@dataclass(frozen=True)
class Hold:
    duration: float  # s
    at: float | None = None
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


@dataclass(frozen=True)
class Release:
    """The driver lets go (see the module docstring). Takes no time."""

    at: float | None = None
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


@dataclass(frozen=True)
class Sine:
    """offset + amplitude * sin(2 pi f tau) for `cycles` periods; offset None = the demand at the
    segment start, so the sine starts without a step."""

    amplitude: float  # rad
    frequency: float  # Hz
    cycles: float = 1.0
    offset: float | None = None  # rad
    at: float | None = None
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


@dataclass(frozen=True)
class Repeat:
    count: int
    segments: tuple["Segment", ...]
    at: float | None = None
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


@dataclass(frozen=True)
class Wait:
    """Hold the demand and the release state until `condition` holds on what the plant published
    or received, at most `timeout` s (then the run ends in error). Takes no time in the layout."""

    condition: Condition
    timeout: float  # s
    at: float | None = None
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


Segment = Union[Ramp, Hold, Release, Sine, Repeat, Wait]

# --------------------------------------------------------------------------- speed, LV, faults


@dataclass(frozen=True)
class SpeedSet:
    at: float
    value: float  # m/s
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


@dataclass(frozen=True)
class SpeedRamp:
    at: float
    target: float  # m/s
    over: float  # s
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


@dataclass(frozen=True)
class SpeedSine:
    """offset + amplitude * sin(2 pi f (t - at)) for `cycles` periods (Fig. 7's speed profile)."""

    at: float
    amplitude: float  # m/s
    frequency: float  # Hz
    cycles: float
    offset: float | None = None  # m/s; None = the speed at `at`
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


SpeedEvent = Union[SpeedSet, SpeedRamp, SpeedSine]


@dataclass(frozen=True)
class LvEvent:
    """A change of the low-voltage side at `at`: kind "load" (value W), "source" (value 1.0 on,
    0.0 off) or "source_kind" (text "bench" | "battery" | "none")."""

    at: float
    kind: str
    value: float = 0.0
    text: str = ""
    line: int = field(default=0, compare=False)
    key: str = field(default="", compare=False)


FAULT_KINDS = ("drop", "delay", "duplicate", "corrupt", "silence_controller", "sensor_offset",
               "sensor_stuck", "source_loss", "capacitance", "load_step")


@dataclass(frozen=True)
class Fault:
    """One injected fault, active on [at, end).  Fields used depend on `kind`:

    drop / delay / duplicate / corrupt: message (DBC name), direction ("plant_to_ecu",
      "ecu_to_plant", "harness"; from the DBC sender), by (delay, s), what (corrupt: "crc" |
      "counter" | "data")
    sensor_offset / sensor_stuck: signal (a sensor quantity or the DBC signal bound to one, as
      written), sensor (that quantity), value in the quantity's native unit, which is the unit of
      plant_rt.sensors (deg, km/h, V, A, rad/s); sensor_stuck with value None freezes the last
      sample
    capacitance: value F; load_step: value W; silence_controller, source_loss: no fields
    """

    index: int
    kind: str
    at: float
    end: float  # s; the plan duration when no duration was given
    duration: float | None = None  # as written; None = to the end of the run
    name: str = ""
    message: str = ""
    direction: str = ""
    by: float = 0.0
    what: str = ""
    signal: str = ""
    sensor: str = ""
    value: float | None = None
    line: int = field(default=0, compare=False)

    @property
    def label(self) -> str:
        target = self.message or self.signal
        who = f"fault {self.name!r}" if self.name else f"fault {self.index}"
        return f"{who} ({self.kind}{' ' + target if target else ''})"


@dataclass(frozen=True)
class Scenario:
    steering: tuple[Segment, ...] = ()
    speed: tuple[SpeedEvent, ...] = ()
    lv: tuple[LvEvent, ...] = ()
    steering_wheel: bool = False  # the plan wrote angles at the steering wheel (already divided)


# --------------------------------------------------------------------------- layout


@dataclass(frozen=True)
class Piece:
    """One placed piece of the demand: value(t) = f(t) on [t0, t1)."""

    t0: float
    t1: float
    kind: str  # "ramp" | "return" | "hold" | "release" | "sine" | "wait"
    start: float  # demand at t0, rad
    end: float  # demand at t1, rad
    released: bool
    amplitude: float = 0.0
    frequency: float = 0.0
    offset: float = 0.0
    line: int = 0
    key: str = ""
    wait: Wait | None = None  # kind "wait": the step


def _flatten(segments: tuple[Segment, ...], inside_repeat: bool) -> list[Segment]:
    out: list[Segment] = []
    for s in segments:
        if inside_repeat and s.at is not None:
            raise ScenarioError(s.line, s.key + ".at", "no 'at' inside a repeat (a repeated cycle is relative)",
                                f"at: {s.at:g} s")
        if isinstance(s, Repeat):
            body = _flatten(s.segments, True)
            for i in range(s.count):
                # the repeat's own `at` places its first iteration
                if i == 0 and s.at is not None and body:
                    out.append(_with_at(body[0], s.at))
                    out.extend(body[1:])
                else:
                    out.extend(body)
        else:
            out.append(s)
    return out


def _with_at(s: Segment, at: float) -> Segment:
    return replace(s, at=at)


def layout(segments: tuple[Segment, ...]) -> list[Piece]:
    """Place the steering segments on the time axis; raise ScenarioError on overlaps."""
    pieces: list[Piece] = []
    t, demand, released = 0.0, 0.0, False
    for s in _flatten(segments, False):
        if s.at is not None:
            if s.at < t - _EPS:
                raise ScenarioError(s.line, s.key + ".at",
                                    f"a start at or after {t:g} s (where the previous segment ends)",
                                    f"{s.at:g} s")
            if s.at > t + _EPS:
                pieces.append(Piece(t, s.at, "hold", demand, demand, released, line=s.line, key=s.key))
            t = max(t, s.at)
        if isinstance(s, Hold):
            pieces.append(Piece(t, t + s.duration, "hold", demand, demand, released, line=s.line, key=s.key))
            t += s.duration
        elif isinstance(s, Release):
            demand, released = 0.0, True
            pieces.append(Piece(t, t, "release", 0.0, 0.0, True, line=s.line, key=s.key))
        elif isinstance(s, Wait):
            pieces.append(Piece(t, t, "wait", demand, demand, released, line=s.line, key=s.key, wait=s))
        elif isinstance(s, Ramp):
            dur = s.over if s.over is not None else abs(s.target - demand) / s.rate  # type: ignore[operator]
            pieces.append(Piece(t, t + dur, s.kind, demand, s.target, False, line=s.line, key=s.key))
            t, demand, released = t + dur, s.target, False
        elif isinstance(s, Sine):
            off = demand if s.offset is None else s.offset
            dur = s.cycles / s.frequency
            end = off + s.amplitude * math.sin(2.0 * math.pi * s.cycles)
            pieces.append(Piece(t, t + dur, "sine", demand, end, False, s.amplitude, s.frequency, off, s.line, s.key))
            t, demand, released = t + dur, end, False
    return pieces


def return_windows(pieces: list[Piece]) -> tuple[tuple[float, float], ...]:
    """[t0, t1] of each return_to segment that takes time, in order: a plan's `each: return`."""
    return tuple((p.t0, p.t1) for p in pieces if p.kind == "return" and p.t1 > p.t0)


def steering_end(pieces: list[Piece]) -> float:
    return pieces[-1].t1 if pieces else 0.0


def demand_extremes(pieces: list[Piece]) -> list[tuple[float, Piece]]:
    """(largest |demand|, piece) per piece, for range checks that name the piece's line."""
    out = []
    for p in pieces:
        a = max(abs(p.start), abs(p.end))
        if p.kind == "sine":  # sampled: a partial sine need not reach its peak
            a = max(a, float(np.max(np.abs(_sine(p, np.linspace(p.t0, p.t1, 1025))))))
        out.append((a, p))
    return out


def speed_end(events: tuple[SpeedEvent, ...]) -> float:
    end = 0.0
    for e in events:
        if isinstance(e, SpeedRamp):
            end = max(end, e.at + e.over)
        elif isinstance(e, SpeedSine):
            end = max(end, e.at + e.cycles / e.frequency)
        else:
            end = max(end, e.at)
    return end


def scenario_end(scn: Scenario, faults: tuple[Fault, ...] = ()) -> float:
    """Time at which the last scripted thing has happened (steering, speed, LV, fault edges).
    A fault without a duration counts by its start: it lasts to the end, whatever that is."""
    end = max(steering_end(layout(scn.steering)), speed_end(scn.speed))
    for e in scn.lv:
        end = max(end, e.at)
    for f in faults:
        end = max(end, f.at if f.duration is None else f.at + f.duration)
    return end


# --------------------------------------------------------------------------- evaluation


def _sine(p: Piece, t: np.ndarray) -> np.ndarray:
    return p.offset + p.amplitude * np.sin(2.0 * math.pi * p.frequency * (t - p.t0))


def _piece_values(p: Piece, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(demand, rate) of one piece at times t inside it."""
    if p.kind == "sine":
        w = 2.0 * math.pi * p.frequency
        return _sine(p, t), p.amplitude * w * np.cos(w * (t - p.t0))
    if p.kind in ("ramp", "return") and p.t1 > p.t0:
        slope = (p.end - p.start) / (p.t1 - p.t0)
        return p.start + slope * (t - p.t0), np.full_like(t, slope)
    return np.full_like(t, p.end), np.zeros_like(t)


def steering_arrays(pieces: list[Piece], t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(delta_cmd rad, its rate rad/s, released bool) at the sorted times t. Piece i covers
    [t0, t1); after the last piece its final demand (and release state) holds."""
    delta = np.zeros_like(t, dtype=float)
    rate = np.zeros_like(t, dtype=float)
    rel = np.zeros(t.shape, dtype=bool)
    if not pieces:
        return delta, rate, rel
    last = pieces[-1]
    i = int(np.searchsorted(t, last.t1 - _EPS))
    delta[i:], rel[i:] = last.end, last.released
    # index ranges by binary search: O(n + pieces log n) for 1800 s cycles at 1 kHz
    for p in pieces:
        if p.t1 <= p.t0:
            continue  # a step: the next piece (or the tail above) carries its value
        i0, i1 = (int(x) for x in np.searchsorted(t, [p.t0 - _EPS, p.t1 - _EPS]))
        if i1 > i0:
            d, r = _piece_values(p, t[i0:i1])
            delta[i0:i1], rate[i0:i1], rel[i0:i1] = d, r, p.released
    return delta, rate, rel


def _speed_fn(e: SpeedEvent, start: float) -> Callable[[np.ndarray], np.ndarray]:
    """Speed as a function of time while event e rules, starting from `start` m/s at e.at."""
    if isinstance(e, SpeedSet):
        return lambda t: np.full_like(t, e.value, dtype=float)
    if isinstance(e, SpeedRamp):
        if e.over <= 0:
            return lambda t: np.full_like(t, e.target, dtype=float)
        return lambda t: start + (e.target - start) * np.clip((t - e.at) / e.over, 0.0, 1.0)
    off = start if e.offset is None else e.offset
    t1 = e.at + e.cycles / e.frequency
    # after its last cycle the final value holds
    return lambda t: off + e.amplitude * np.sin(2.0 * math.pi * e.frequency * (np.minimum(t, t1) - e.at))


def _speed_pieces(events: tuple[SpeedEvent, ...]) -> list[tuple[SpeedEvent, float, float]]:
    """(event, speed at its start, time the next event takes over) in order."""
    out = []
    start = DEFAULT_SPEED
    for i, e in enumerate(events):
        if i:
            prev, prev_start, _ = out[-1]
            start = float(_speed_fn(prev, prev_start)(np.array([e.at]))[0])
        nxt = events[i + 1].at if i + 1 < len(events) else math.inf
        out.append((e, start, nxt))
    return out


def speed_arrays(events: tuple[SpeedEvent, ...], t: np.ndarray) -> np.ndarray:
    """Vehicle speed (m/s) at the sorted times t. Each event starts from the speed at its `at` and
    rules until the next event's `at`, so a later event takes over from an unfinished one."""
    v = np.full_like(t, DEFAULT_SPEED, dtype=float)
    for e, start, nxt in _speed_pieces(events):
        i0 = int(np.searchsorted(t, e.at - _EPS))
        i1 = int(np.searchsorted(t, nxt - _EPS)) if math.isfinite(nxt) else len(t)
        if i1 > i0:
            v[i0:i1] = _speed_fn(e, start)(t[i0:i1])
    return v


def speed_extremes(events: tuple[SpeedEvent, ...]) -> list[tuple[float, float, SpeedEvent]]:
    """(min, max) speed while each event rules, to reject negative speeds at the event's line."""
    out = []
    for e, start, nxt in _speed_pieces(events):
        if isinstance(e, SpeedSet):
            lo = hi = e.value
        elif isinstance(e, SpeedRamp):
            lo, hi = min(start, e.target), max(start, e.target)
            if e.over > 0 and nxt < e.at + e.over:  # cut short: only part of the ramp happens
                end = float(_speed_fn(e, start)(np.array([nxt]))[0])
                lo, hi = min(start, end), max(start, end)
        else:
            t1 = min(e.at + e.cycles / e.frequency, nxt)
            vals = _speed_fn(e, start)(np.linspace(e.at, t1, 1025))
            lo, hi = float(vals.min()), float(vals.max())
        out.append((lo, hi, e))
    return out


# --------------------------------------------------------------------------- compiled form


@dataclass(frozen=True)
class TimedEvent:
    """An LV event or a fault edge, in time order. `tick` = the control period it applies at."""

    t: float
    tick: int
    kind: str  # "lv" | "fault_start" | "fault_end"
    lv: LvEvent | None = None
    fault: Fault | None = None


CHUNK = 4096  # periods of demand computed at a time: memory does not grow with the run's length


@dataclass(frozen=True)
class WaitPoint:
    """A wait as a run meets it: from period `tick` of the steering's own time axis (tick_of its
    instant `t`) the demand holds `delta` and `released`, until the condition held."""

    tick: int
    t: float  # s, the wait's instant in the layout
    delta: float  # rad
    released: bool
    step: Wait


class SteeringClock:
    """Which period of the steering's own time axis run period k plays: k - offset, `offset` being
    the periods the waits so far took; None while the pending wait holds the demand. The run's
    WaitSteps observer advances it (`done`); the demand only reads it."""

    def __init__(self, waits: tuple[WaitPoint, ...]) -> None:
        self.waits = waits
        self.i = 0  # index of the pending wait; len(waits) once all are over
        self.offset = 0  # periods

    @property
    def pending(self) -> WaitPoint | None:
        return self.waits[self.i] if self.i < len(self.waits) else None

    def waiting(self, k: int) -> bool:
        """Run period k is held by the pending wait (it has begun and not held yet)."""
        w = self.pending
        return w is not None and k - self.offset >= w.tick

    def start(self) -> int:
        """The run period the pending wait began (or will begin) in."""
        return self.waits[self.i].tick + self.offset

    def done(self, k: int) -> None:
        """The pending wait held: run period k plays its period, the segments after it follow."""
        self.offset = k - self.waits[self.i].tick
        self.i += 1

    def steering_tick(self, k: int) -> int | None:
        return None if self.waiting(k) else k - self.offset


class _Chunks:
    """Arrays f(k0, k1) over periods k0 .. k1-1, computed CHUNK periods at a time, one chunk held,
    as rows of Python values (a row is one index, not a numpy scalar read per array)."""

    def __init__(self, f: Callable[[int, int], tuple[np.ndarray, ...]]) -> None:
        self.f = f
        self.k0 = self.k1 = -1
        self.rows: list[tuple] = []

    def at(self, k: int) -> tuple:
        if not self.k0 <= k < self.k1:
            k0 = k - k % CHUNK
            self.rows = list(zip(*(a.tolist() for a in self.f(k0, k0 + CHUNK))))
            self.k0, self.k1 = k0, k0 + len(self.rows)
        return self.rows[k - self.k0]


@dataclass(frozen=True)
class CompiledScenario:
    """The scenario at the control period over [0, duration), computed in chunks as a run asks
    for it (window, demand): a 4-hour soak plan holds one chunk, not 14.4 M samples. The whole-run
    arrays (t, delta_cmd, delta_rate, released, v) are there for short plans and the tests; they
    are the layout's, every wait taking no time."""

    period: float
    duration: float
    end: float  # scenario_end: when the last scripted thing has happened
    n: int  # periods: t_k = k * period, k = 0 .. n-1
    events: tuple[TimedEvent, ...]  # sorted by time, list order kept for equal times
    pieces: tuple[Piece, ...] = field(repr=False, default=())
    speed_events: tuple[SpeedEvent, ...] = field(repr=False, default=())
    piece_starts: tuple[float, ...] = field(repr=False, default=())
    waits: tuple[WaitPoint, ...] = ()  # in the order a run meets them (a repeat's once per cycle)

    def window(self, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, delta_cmd rad, its rate rad/s, released, v m/s) at periods k0 .. k1-1."""
        t = self._t(k0, k1)
        delta, rate, rel = steering_arrays(list(self.pieces), t)
        return t, delta, rate, rel, speed_arrays(self.speed_events, t)

    def _t(self, k0: int, k1: int) -> np.ndarray:
        return np.arange(max(0, k0), min(self.n, k1)) * self.period

    def demand(self, clock: SteeringClock | None = None) -> Callable[[float], tuple[float, float, bool]]:
        """t -> (delta_cmd rad, v m/s, released) on the period grid (the nearest period, the last
        one past the end), one chunk of CHUNK periods held at a time. With a clock, the steering
        is read at the clock's period (held during a wait); the speed at the run's."""
        period, last, pieces = self.period, self.n - 1, list(self.pieces)

        def steering(k0: int, k1: int) -> tuple[np.ndarray, ...]:
            delta, _, rel = steering_arrays(pieces, self._t(k0, k1))
            return delta, rel

        steer = _Chunks(steering)
        speed = _Chunks(lambda k0, k1: (speed_arrays(self.speed_events, self._t(k0, k1)),))

        def demand(t: float) -> tuple[float, float, bool]:
            k = min(int(round(t / period)), last)
            ks = k if clock is None else clock.steering_tick(k)
            if ks is None:
                held = clock.pending  # type: ignore[union-attr]
                return held.delta, speed.at(k)[0], held.released
            d, r = steer.at(ks)
            return d, speed.at(k)[0], r

        return demand

    @property
    def t(self) -> np.ndarray:
        return self.window(0, self.n)[0]

    @property
    def delta_cmd(self) -> np.ndarray:
        return self.window(0, self.n)[1]

    @property
    def delta_rate(self) -> np.ndarray:
        return self.window(0, self.n)[2]

    @property
    def released(self) -> np.ndarray:
        return self.window(0, self.n)[3]

    @property
    def v(self) -> np.ndarray:
        return self.window(0, self.n)[4]

    def tick_of(self, t: float) -> int:
        return tick_of(t, self.period)

    def delta_cmd_at(self, t: float) -> float:
        """Demand at any time t (not only on the period grid), rad; same rule as the arrays."""
        p = self._piece_at(t)
        if p is None:
            return 0.0
        if t >= p.t1 - _EPS:
            return p.end
        return float(_piece_values(p, np.array([float(t)]))[0][0])

    def released_at(self, t: float) -> bool:
        p = self._piece_at(t)
        return p.released if p is not None else False

    def v_at(self, t: float) -> float:
        return float(speed_arrays(self.speed_events, np.array([float(t)]))[0])

    def _piece_at(self, t: float) -> Piece | None:
        # the last piece starting at or before t: a step (release, ramp over 0 s) at the same
        # instant as the next piece is overruled by it, as in steering_arrays
        i = bisect.bisect_right(self.piece_starts, t + _EPS) - 1
        return self.pieces[i] if i >= 0 else None

    def events_at(self, tick: int) -> list[TimedEvent]:
        """Events that apply at the start of period `tick` (binary search)."""
        ticks = [e.tick for e in self.events]
        lo, hi = bisect.bisect_left(ticks, tick), bisect.bisect_right(ticks, tick)
        return list(self.events[lo:hi])


def tick_of(t: float, period: float) -> int:
    return max(0, math.ceil(t / period - 1e-6))


def compile_scenario(scn: Scenario, faults: tuple[Fault, ...], period: float, duration: float) -> CompiledScenario:
    """The scenario at the control period over [0, duration) and the sorted timed events."""
    n = max(1, math.ceil(duration / period - 1e-6))
    pieces = layout(scn.steering)
    evs: list[tuple[float, int, TimedEvent]] = []
    order = 0
    for e in scn.lv:
        evs.append((e.at, order, TimedEvent(e.at, tick_of(e.at, period), "lv", lv=e)))
        order += 1
    for f in faults:
        evs.append((f.at, order, TimedEvent(f.at, tick_of(f.at, period), "fault_start", fault=f)))
        order += 1
        if f.end < duration - _EPS:
            evs.append((f.end, order, TimedEvent(f.end, tick_of(f.end, period), "fault_end", fault=f)))
            order += 1
    evs.sort(key=lambda x: (x[2].tick, x[0], x[1]))
    waits = tuple(WaitPoint(tick_of(p.t0, period), p.t0, p.end, p.released, p.wait) for p in pieces if p.wait)
    return CompiledScenario(
        period=period, duration=duration, end=scenario_end(scn, faults), n=n, events=tuple(e for _, _, e in evs),
        pieces=tuple(pieces), speed_events=scn.speed, piece_starts=tuple(p.t0 for p in pieces), waits=waits,
    )

