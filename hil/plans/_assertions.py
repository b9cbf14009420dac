"""Assertion evaluation on recorded runs: pure functions of a RunRecord (no bus, no plant).

plan.py turns the YAML assertions into the check dataclasses below, with every limit already in
the native unit of what it is compared with (docs/test_plans.md).  `evaluate` applies them to one
controller's RunRecord (others: the same plan's runs of the other controllers, for `compare`).
Results carry value and limit in a display unit (angles in deg, times in s/ms/us).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence, Union

import numpy as np

from hil.units import Native, display_scale, display_unit, format_quantity

OPS = {"below": "<", "at_most": "<=", "above": ">", "at_least": ">=", "equals": "=="}
DEFAULT_TOL = 1e-9  # absolute, native unit: `equals` without `tol` means equal up to float noise
_EPS = 1e-9  # s, window edges written in decimal include the sample they name


@dataclass(frozen=True)
class Limit:
    op: str  # a key of OPS
    value: float  # native unit of the checked quantity
    tol: float = 0.0  # equals only

    def holds(self, x: float) -> bool:
        if math.isnan(x) or math.isnan(self.value):
            return False
        v = self.value
        return {"below": x < v, "at_most": x <= v, "above": x > v, "at_least": x >= v,
                "equals": abs(x - v) <= self.tol}[self.op]


@dataclass(frozen=True)
class Condition:
    """`signal <op> value` (|signal| with abs) on one sample: what a scenario's wait_until step
    waits for. value in the signal's native unit, as for an assertion on it."""

    signal: str
    native: Native
    limit: Limit
    abs: bool = False

    def holds(self, x: float) -> bool:
        return self.limit.holds(abs(x) if self.abs else x)

    def text(self) -> str:
        """'|SteerAngle| < 0.5 deg', as the plan wrote it."""
        return f"{f'|{self.signal}|' if self.abs else self.signal} {_lim(self.native, self.limit)}"


@dataclass(frozen=True)
class Window:
    start: float = 0.0  # s
    end: float | None = None  # s; None = the end of the record

    @property
    def whole(self) -> bool:
        return self.start == 0.0 and self.end is None

    def text(self) -> str:
        # instants in s as written in plans ("[0.4 s, end]"); durations elsewhere pick ms/us
        end = "end" if self.end is None else f"{self.end:g} s"
        return f"[{self.start:g} s, {end}]"

    def mask(self, t: np.ndarray) -> np.ndarray:
        m = t >= self.start - _EPS
        if self.end is not None:
            m &= t <= self.end + _EPS
        return m


@dataclass(frozen=True)
class StatCheck:
    """max / min / mean / final / integral of a recorded signal over a window. integral: the sum
    of the samples times the control period (each stands for its period, as in TimeCheck), so a
    power gives an energy; `native` is then the integral's unit.

    each: "return": judged in each of `windows` (the scenario's return segments, hil.plans._plan)
    instead of `window`; it holds when it holds in every one, and its value is the worst window's."""

    stat: str
    signal: str
    native: Native
    limit: Limit
    window: Window = Window()
    name: str = ""
    controllers: tuple[str, ...] = ()  # empty: every controller's run
    line: int = field(default=0, compare=False)
    each: str = ""
    windows: tuple[Window, ...] = ()


@dataclass(frozen=True)
class TimeCheck:
    """Time a signal spends above (or below) a threshold in a window; total, or the longest
    uninterrupted stretch with continuous=True. Limit in s."""

    signal: str
    native: Native
    above: bool
    threshold: float  # native unit of the signal
    limit: Limit
    continuous: bool = False
    window: Window = Window()
    name: str = ""
    controllers: tuple[str, ...] = ()
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class SettlingCheck:
    """Settling time after `after`: from `after` until the signal enters target +- band for good
    (to the end of the window). inf if it is outside the band at the window's last sample."""

    signal: str
    native: Native
    target: float
    band: float
    after: float  # s
    limit: Limit  # s
    end: float | None = None
    name: str = ""
    controllers: tuple[str, ...] = ()
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class MetricCheck:
    """A run metric (ledger, figures) or counter (pacing, runner). source "metric" | "pacing"."""

    source: str
    metric: str
    native: Native
    limit: Limit
    name: str = ""
    controllers: tuple[str, ...] = ()
    line: int = field(default=0, compare=False)


TIMEOUT_CYCLES = 3.0
BUS_CHECKS = ("cycle_time_violations", "timeouts", "e2e_errors", "unexpected_ids", "frames")


@dataclass(frozen=True)
class BusCheck:
    """CANoe-style checks on the harness's frame log. messages: (name, expected period s); empty
    = all cyclic messages (unexpected_ids ignores it)."""

    check: str
    messages: tuple[tuple[str, float], ...]
    limit: Limit  # a count
    tolerance: float = 0.1  # fraction of the period (cycle_time_violations)
    timeout: float | None = None  # s, a longer gap is a timeout; None = 3 periods (hil.contract._dbc's Codec)
    window: Window = Window()
    name: str = ""
    controllers: tuple[str, ...] = ()
    line: int = field(default=0, compare=False)
    named: bool = True  # the plan named the messages (else: all that apply)


@dataclass(frozen=True)
class CompareCheck:
    """metric(subject) <op> metric(other) [+- tol], between runs of one plan. subject None: every
    run except `other`'s own."""

    metric: str
    native: Native
    op: str
    other: str
    subject: str | None = None
    tol: float = 0.0
    name: str = ""
    line: int = field(default=0, compare=False)

    @property
    def controllers(self) -> tuple[str, ...]:
        return (self.subject,) if self.subject else ()


@dataclass(frozen=True)
class EventCheck:
    """Detection of a named event (onset times in RunRecord.events).

    within set: the first onset at or after t_ref (a fault's start) comes within `within` s;
    value = that latency (inf if none).  Otherwise the number of onsets in the window is compared
    with `limit`."""

    event: str
    limit: Limit
    t_ref: float | None = None
    ref_label: str = ""
    within: float | None = None
    window: Window = Window()
    name: str = ""
    controllers: tuple[str, ...] = ()
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class ArrivalCheck:
    """A message arrives in a window (present: at least `count` valid frames of it, i.e. its ID
    with its DLC, neither an error nor a remote frame) or stays away (not present: no frame with
    its ID at all). Frames as on the bus (BusLog.frames); E2E is `bus: e2e_errors`' business."""

    message: str
    present: bool
    count: int = 1
    window: Window = Window()
    name: str = ""
    controllers: tuple[str, ...] = ()
    line: int = field(default=0, compare=False)

    @property
    def limit(self) -> Limit:
        return Limit("at_least", float(self.count)) if self.present else Limit("equals", 0.0)


Check = Union[StatCheck, TimeCheck, SettlingCheck, MetricCheck, BusCheck, CompareCheck, EventCheck, ArrivalCheck]

# --------------------------------------------------------------------------- what a run gives


@dataclass
class BusLog:
    """Frames as the harness observed them; timestamps in s of run time (the clock of traces["t"]).

    frames: message name -> receive timestamps of frames with a known ID and right DLC
    e2e_errors: message name -> timestamps of frames whose E2E check failed (any receiver)
    unexpected: timestamps of frames whose ID is not in the DBC; unexpected_ids their IDs
    malformed: message name -> timestamps of the frames in `frames` that were not valid (a wrong
      DLC, an error or remote frame); recorded only for a plan's `arrives` checks
    """

    frames: dict[str, np.ndarray] = field(default_factory=dict)
    e2e_errors: dict[str, np.ndarray] = field(default_factory=dict)
    unexpected: np.ndarray = field(default_factory=lambda: np.zeros(0))
    unexpected_ids: tuple[int, ...] = ()
    malformed: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class RunRecord:
    """What the runner records for one controller's run of a plan.

    traces: "t" (s) plus channels at the control period: truth channels in SI (u_dc V, delta_f
      rad, v m/s, ...), decoded DBC signals by DBC name in DBC units (zero-order hold)
    metrics: ledger and figures (E_R J, eta_rec %, u_dc_max V, ...), floats
    counters: pacing stats (PacingStats.as_dict numbers) and runner counts (frames_tx, ...)
    events: event name -> onset times (s), e.g. "safe_state" when the plant entered it
    folds: the trace checks folded while the run went (TraceFolds); the runner keeps no traces
      then unless asked (RunOptions.keep_traces), and evaluate() judges those checks from here
    bus_folds: the bus and arrival checks folded while the run went (BusFolds): the runner keeps
      no frame times then unless asked (RunOptions.keep_traces)
    """

    controller: str
    traces: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    bus: BusLog = field(default_factory=BusLog)
    counters: dict[str, float] = field(default_factory=dict)
    events: dict[str, np.ndarray] = field(default_factory=dict)
    t_end: float | None = None  # s, where the run ended (the runner sets it; else from the traces)
    period: float = 0.0  # s, the control period (else from the traces)
    folds: TraceFolds | None = None  # the trace checks folded as the run went (else from traces)
    bus_folds: BusFolds | None = None  # the bus and arrival checks folded as the run went (else from bus)

    @property
    def end(self) -> float:
        if self.t_end is not None:
            return self.t_end
        t = self.traces.get("t")
        if t is not None and len(t):
            return float(t[-1])
        stamps = [float(a.max()) for a in self.bus.frames.values() if len(a)]
        return max(stamps, default=0.0)

    @property
    def dt(self) -> float:
        t = self.traces.get("t")
        return self.period or (_period(np.asarray(t)) if t is not None else 0.0)

    def value(self, name: str) -> float | None:
        """A metric, else a counter, else None."""
        for d in (self.metrics, self.counters):
            if name in d:
                return float(d[name])
        return None


PASS, FAIL, INCONCLUSIVE = "pass", "fail", "inconclusive"


@dataclass(frozen=True)
class AssertionResult:
    """One assertion on one controller's run. status: "pass" (evaluated on finite data and
    held), "fail" (evaluated, did not hold), "inconclusive" (could not be judged: no sample in
    its window, a quantity not recorded or not finite, a comparison with a run that did not
    happen; `detail` says which)."""

    name: str
    passed: bool
    value: float  # display unit
    limit: float  # display unit
    detail: str = ""
    unit: str = ""  # display unit of value and limit
    op: str = ""  # "<", "<=", ... as shown
    controller: str = ""
    status: str = ""  # PASS / FAIL / INCONCLUSIVE; "" = from `passed`

    def __post_init__(self) -> None:
        if not self.status:
            object.__setattr__(self, "status", PASS if self.passed else FAIL)
        if self.status not in (PASS, FAIL, INCONCLUSIVE):
            raise ValueError(f"assertion status {self.status!r}")
        if self.passed != (self.status == PASS):
            raise ValueError(f"assertion {self.name!r}: passed={self.passed} with status {self.status!r}")


def onsets(t: np.ndarray, flag: np.ndarray) -> np.ndarray:
    """Times where a boolean trace rises (and t[0] if it starts raised): RunRecord.events."""
    f = np.asarray(flag, dtype=bool)
    rise = f & ~np.concatenate(([False], f[:-1]))
    return np.asarray(t)[rise]


# --------------------------------------------------------------------------- naming


def _q(native: Native, value: float) -> str:
    return format_quantity(value * native.scale, native.dimension)


def _ctl(controllers: tuple[str, ...]) -> str:
    return f" [{', '.join(controllers)}]" if controllers else ""


def _lim(native: Native, lim: Limit) -> str:
    text = f"{OPS[lim.op]} {_q(native, lim.value)}"
    if lim.op == "equals":
        text += f" \u00b1 {_q(native, lim.tol)}"
    return text


_COUNT = Native("dimensionless")
_TIME = Native("time")


def default_name(c: Check) -> str:
    """Readable generated name, e.g. 'max(u_dc) in [0.4 s, end] < 13.6 V'."""
    if isinstance(c, StatCheck):
        where = f" in each {c.each}" if c.each else "" if c.window.whole else f" in {c.window.text()}"
        return f"{c.stat}({c.signal}){where} {_lim(c.native, c.limit)}{_ctl(c.controllers)}"
    if isinstance(c, TimeCheck):
        rel = ">" if c.above else "<"
        what = "longest" if c.continuous else "time"
        where = "" if c.window.whole else f" in {c.window.text()}"
        return (f"{what}({c.signal} {rel} {_q(c.native, c.threshold)}){where} {_lim(_TIME, c.limit)}"
                f"{_ctl(c.controllers)}")
    if isinstance(c, SettlingCheck):
        until = "" if c.end is None else f" until {c.end:g} s"
        return (f"settling({c.signal} -> {_q(c.native, c.target)} \u00b1 {_q(c.native, c.band)} after "
                f"{c.after:g} s{until}) {_lim(_TIME, c.limit)}{_ctl(c.controllers)}")
    if isinstance(c, MetricCheck):
        return f"{c.metric} {_lim(c.native, c.limit)}{_ctl(c.controllers)}"
    if isinstance(c, BusCheck):
        msgs = ", ".join(m for m, _ in c.messages) if c.named else "all"
        extra = f", \u00b1{100 * c.tolerance:g} %" if c.check == "cycle_time_violations" else ""
        if c.check == "timeouts" and c.timeout is not None:
            extra = f", > {format_quantity(c.timeout, 'time')}"
        where = "" if c.window.whole else f" in {c.window.text()}"
        return f"{c.check}({msgs}{extra}){where} {_lim(_COUNT, c.limit)}{_ctl(c.controllers)}"
    if isinstance(c, CompareCheck):
        subject = c.subject or "each"
        tol = f" \u00b1 {_q(c.native, c.tol)}" if c.op == "equals" else ""
        return f"{c.metric}({subject}) {OPS[c.op]} {c.metric}({c.other}){tol}"
    if isinstance(c, EventCheck):
        if c.within is not None:
            return f"{c.event} within {format_quantity(c.within, 'time')} after {c.ref_label}{_ctl(c.controllers)}"
        where = f" during {c.ref_label}" if c.ref_label else ("" if c.window.whole else f" in {c.window.text()}")
        return f"count({c.event}){where} {_lim(_COUNT, c.limit)}{_ctl(c.controllers)}"
    if isinstance(c, ArrivalCheck):
        where = "" if c.window.whole else f" in {c.window.text()}"
        if not c.present:
            return f"absent({c.message}){where}{_ctl(c.controllers)}"
        return f"arrives({c.message}){where} {_lim(_COUNT, c.limit)}{_ctl(c.controllers)}"
    raise TypeError(f"not a check: {c!r}")


# --------------------------------------------------------------------------- evaluation


def _result(c: Check, run: RunRecord, passed: bool, native: Native, value: float, limit: float,
            op: str, detail: str = "") -> AssertionResult:
    # value and limit share one display unit, chosen by the limit (the value if no limit)
    ref = limit if math.isfinite(limit) and limit != 0.0 else value
    ref_si = ref * native.scale if math.isfinite(ref) else 1.0
    k = native.scale / display_scale(native.dimension, ref_si)
    return AssertionResult(c.name or default_name(c), bool(passed), value * k, limit * k, detail,
                           display_unit(native.dimension, ref_si), OPS.get(op, op), run.controller)


def _inconclusive(c: Check, run: RunRecord, native: Native, limit: Limit, detail: str,
                  value: float = math.nan) -> AssertionResult:
    r = _result(c, run, False, native, value, limit.value, limit.op, detail)
    return AssertionResult(r.name, False, r.value, r.limit, detail, r.unit, r.op, r.controller, INCONCLUSIVE)


def _period(t: np.ndarray) -> float:
    d = np.diff(t)
    return float(np.median(d)) if len(d) else 0.0


# --------------------------------------------------------------------------- trace folds

# The trace checks (StatCheck, TimeCheck, SettlingCheck) are judged by folding their signal a
# piece at a time, so a run need not keep its history: the runner folds each chunk of its
# TraceRecorder as it fills (memory flat in run length), and evaluate() folds a RunRecord's
# whole traces in pieces of the same length, so both give the same bits.
FOLD_PIECE = 65536  # samples: hil.driver's TRACE_CHUNK (tests/plans/test_folds.py holds them equal)


class _Span:
    """The samples of one signal inside one window as they stream in, in time order."""

    __slots__ = ("window", "n", "bad")

    def __init__(self, window: Window) -> None:
        self.window = window
        self.n = 0
        self.bad = 0  # samples that are not finite

    def take(self, t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The piece's samples inside the window (one slice: t is in order), counted."""
        w = self.window
        i0 = int(np.searchsorted(t, w.start - _EPS, "left"))
        i1 = len(t) if w.end is None else int(np.searchsorted(t, w.end + _EPS, "right"))
        if i1 <= i0:
            return None
        xs = np.asarray(x[i0:i1], dtype=float)
        self.n += len(xs)
        self.bad += len(xs) - int(np.count_nonzero(np.isfinite(xs)))
        return t[i0:i1], xs

    def problem(self, signal: str, whole: _Timeline, dt: float) -> str:
        """Why the window cannot be judged, else ""."""
        w = self.window
        if not self.n:
            return f"no samples in {w.text()}" + (f" (the run ended at t = {whole.t_last:.4g} s)" if whole.n else "")
        if w.end is not None and whole.n > 1 and w.end > whole.t_last + 1.5 * dt:
            return f"the run ended at t = {whole.t_last:.4g} s, before the window {w.text()} did"
        if self.bad:
            return f"{self.bad} of {self.n} samples of {signal!r} in {w.text()} are not finite"
        return ""


class _Timeline:
    """The run's time trace as it streams in: samples and the last time."""

    __slots__ = ("n", "t_last")

    def __init__(self) -> None:
        self.n = 0
        self.t_last = math.nan

    def add(self, t: np.ndarray) -> None:
        if len(t):
            self.n += len(t)
            self.t_last = float(t[-1])


class _StatAcc:
    """max (and where), min (and where), sum and last value of one window's samples."""

    __slots__ = ("span", "max", "t_max", "min", "t_min", "sum", "last")

    def __init__(self, window: Window) -> None:
        self.span = _Span(window)
        self.max = self.min = self.last = math.nan
        self.t_max = self.t_min = math.nan
        self.sum = 0.0

    def add(self, t: np.ndarray, x: np.ndarray) -> None:
        got = self.span.take(t, x)
        if got is None:
            return
        ts, xs = got
        i, j = int(np.argmax(xs)), int(np.argmin(xs))
        if not xs[i] <= self.max:  # strictly greater (or the first piece): the first maximum stays
            self.max, self.t_max = float(xs[i]), float(ts[i])
        if not xs[j] >= self.min:
            self.min, self.t_min = float(xs[j]), float(ts[j])
        self.sum += float(np.sum(xs))
        self.last = float(xs[-1])

    def value(self, stat: str, dt: float) -> tuple[float, str]:
        if stat == "integral":
            return self.sum * dt, ""
        if stat == "mean":
            return self.sum / self.span.n, ""
        if stat == "final":
            return self.last, ""
        v, at = (self.max, self.t_max) if stat == "max" else (self.min, self.t_min)
        return v, f"at t = {at:.4g} s"


def _runs(flag: np.ndarray) -> tuple[int, int, int]:
    """(leading, longest, trailing) stretches of True in a bool array."""
    off = np.flatnonzero(~flag)
    n = len(flag)
    if not len(off):
        return n, n, n
    inner = int((np.diff(off) - 1).max()) if len(off) > 1 else 0
    lead, trail = int(off[0]), n - 1 - int(off[-1])
    return lead, max(lead, inner, trail), trail


class _StatFold:
    def __init__(self, check: StatCheck) -> None:
        self.check, self.seen = check, False  # seen: the signal came with a piece
        self.accs = [_StatAcc(w) for w in (check.windows if check.each else (check.window,))]

    def add(self, t: np.ndarray, x: np.ndarray) -> None:
        for acc in self.accs:
            acc.add(t, x)

    def result(self, run: RunRecord, whole: _Timeline) -> AssertionResult:
        c: StatCheck = self.check  # type: ignore[assignment]
        dt, lim = run.dt, c.limit
        if not c.each:
            acc = self.accs[0]
            why = acc.span.problem(c.signal, whole, dt)
            if why:
                return _inconclusive(c, run, c.native, lim, why)
            v, detail = acc.value(c.stat, dt)
            return _result(c, run, lim.holds(v), c.native, v, lim.value, lim.op, detail)
        # each: the statistic in each window, the worst one the value (fail closed: one window
        # that cannot be judged makes the whole inconclusive, naming it)
        n = len(self.accs)
        if not n:
            return _inconclusive(c, run, c.native, lim, f"no {c.each} to judge")
        values = []
        for i, acc in enumerate(self.accs):
            why = acc.span.problem(c.signal, whole, dt)
            if why:
                return _inconclusive(c, run, c.native, lim, f"{c.each} {i + 1} of {n} {acc.span.window.text()}: {why}")
            values.append(acc.value(c.stat, dt)[0])
        v = np.asarray(values)
        bad = (v - lim.value if lim.op in ("below", "at_most") else lim.value - v if lim.op != "equals"
               else np.abs(v - lim.value))
        worst = int(np.argmax(bad))
        held = sum(lim.holds(float(x)) for x in v)
        detail = f"worst: {c.each} {worst + 1} of {n} {c.windows[worst].text()}; holds in {held} of {n}"
        return _result(c, run, held == n, c.native, float(v[worst]), lim.value, lim.op, detail)


class _TimeFold:
    def __init__(self, check: TimeCheck) -> None:
        self.check, self.seen = check, False  # seen: the signal came with a piece
        self.span = _Span(check.window)
        self.flagged = 0
        self.longest = self.open = 0  # the longest stretch so far, the one still going
        self.t_first = math.nan  # the first flagged sample

    def add(self, t: np.ndarray, x: np.ndarray) -> None:
        c: TimeCheck = self.check  # type: ignore[assignment]
        got = self.span.take(t, x)
        if got is None:
            return
        ts, xs = got
        flag = xs > c.threshold if c.above else xs < c.threshold
        k = int(np.count_nonzero(flag))
        if k and not self.flagged:
            self.t_first = float(ts[int(np.argmax(flag))])
        self.flagged += k
        lead, longest, trail = _runs(flag)
        self.longest = max(self.longest, self.open + lead, longest)
        self.open = self.open + len(flag) if lead == len(flag) else trail

    def result(self, run: RunRecord, whole: _Timeline) -> AssertionResult:
        c: TimeCheck = self.check  # type: ignore[assignment]
        why = self.span.problem(c.signal, whole, run.dt)
        if why:
            return _inconclusive(c, run, _TIME, c.limit, why)
        n = self.longest if c.continuous else self.flagged
        v = n * run.dt  # each sample stands for one control period
        first = f", first at t = {self.t_first:.4g} s" if self.flagged else ""
        detail = f"{self.flagged} of {self.span.n} samples{first}"
        return _result(c, run, c.limit.holds(v), _TIME, v, c.limit.value, c.limit.op, detail)


class _SettlingFold:
    def __init__(self, check: SettlingCheck) -> None:
        self.check, self.seen = check, False  # seen: the signal came with a piece
        self.span = _Span(Window(check.after, check.end))
        self.outside = False  # any sample outside the band
        self.entered = math.nan  # the time of the sample after the last one outside
        self.waiting = False  # the last sample outside ended a piece: the next piece's first enters
        self.t_last = self.x_last = math.nan
        self.last_outside = False

    def add(self, t: np.ndarray, x: np.ndarray) -> None:
        c: SettlingCheck = self.check  # type: ignore[assignment]
        got = self.span.take(t, x)
        if got is None:
            return
        ts, xs = got
        if self.waiting:
            self.entered, self.waiting = float(ts[0]), False
        out = np.flatnonzero(np.abs(xs - c.target) > c.band)
        if len(out):
            self.outside = True
            last = int(out[-1])
            if last + 1 < len(ts):
                self.entered = float(ts[last + 1])
            else:
                self.waiting = True
        self.t_last, self.x_last = float(ts[-1]), float(xs[-1])
        self.last_outside = bool(len(out)) and int(out[-1]) == len(ts) - 1

    def result(self, run: RunRecord, whole: _Timeline) -> AssertionResult:
        c: SettlingCheck = self.check  # type: ignore[assignment]
        why = self.span.problem(c.signal, whole, run.dt)
        if why:
            return _inconclusive(c, run, _TIME, c.limit, why)
        if not self.outside:
            v, detail = 0.0, "inside the band from the start"
        elif self.last_outside:
            v, detail = math.inf, (f"outside the band at the window's end (t = {self.t_last:.4g} s, "
                                   f"value {self.x_last:.4g})")
        else:
            v = self.entered - c.after
            detail = f"enters the band for good at t = {self.entered:.4g} s"
        return _result(c, run, c.limit.holds(v), _TIME, v, c.limit.value, c.limit.op, detail)


TRACE_CHECKS = (StatCheck, TimeCheck, SettlingCheck)
_FOLDS = {StatCheck: _StatFold, TimeCheck: _TimeFold, SettlingCheck: _SettlingFold}


class TraceFolds:
    """The trace checks of one controller's run, folded as its traces stream in: add() each
    piece of the traces ("t" and the signals, the same length, in time order), then
    RunRecord(folds=...) and evaluate() judge them. A check whose signal never came is "not
    recorded"; without any "t", "no time trace"."""

    def __init__(self, checks: Sequence[Check], controller: str) -> None:
        self.whole = _Timeline()
        self.has_t = False
        self.folds: dict[Check, _StatFold | _TimeFold | _SettlingFold] = {}
        for c in checks:
            if isinstance(c, TRACE_CHECKS) and applies(c, controller) and c not in self.folds:
                self.folds[c] = _FOLDS[type(c)](c)
        self.signals = sorted({c.signal for c in self.folds})  # type: ignore[attr-defined]

    def add(self, traces: Mapping[str, np.ndarray]) -> None:
        t = traces.get("t")
        if t is None:
            return
        self.has_t = True
        t = np.asarray(t)
        self.whole.add(t)
        for c, fold in self.folds.items():
            x = traces.get(c.signal)  # type: ignore[attr-defined]
            if x is not None:
                fold.seen = True
                fold.add(t, x)

    def result(self, c: Check, run: RunRecord) -> AssertionResult:
        fold = self.folds[c]
        native = _TIME if isinstance(c, (TimeCheck, SettlingCheck)) else c.native  # type: ignore[union-attr]
        if not self.has_t:
            return _inconclusive(c, run, native, c.limit, "no time trace 't' recorded")  # type: ignore[union-attr]
        if not fold.seen:
            return _inconclusive(c, run, native, c.limit, f"signal {c.signal!r} not recorded")  # type: ignore[union-attr]
        return fold.result(run, self.whole)


def _trace_result(c: Check, run: RunRecord) -> AssertionResult:
    """A trace check from run.folds, or else from run.traces folded in FOLD_PIECE pieces."""
    if run.folds is not None and c in run.folds.folds:
        return run.folds.result(c, run)
    t, x = run.traces.get("t"), run.traces.get(c.signal)  # type: ignore[union-attr]
    if t is not None and x is not None and len(x) != len(t):
        native = _TIME if isinstance(c, (TimeCheck, SettlingCheck)) else c.native  # type: ignore[union-attr]
        return _inconclusive(c, run, native, c.limit,  # type: ignore[union-attr]
                             f"signal {c.signal!r} has {len(x)} samples, 't' has {len(t)}")  # type: ignore[union-attr]
    folds = TraceFolds([c], run.controller)
    if t is not None:
        t = np.asarray(t)
        for i in range(0, max(len(t), 1), FOLD_PIECE):
            piece = {"t": t[i:i + FOLD_PIECE]}
            if x is not None:
                piece[c.signal] = x[i:i + FOLD_PIECE]  # type: ignore[union-attr]
            folds.add(piece)
    return folds.result(c, run)


# --------------------------------------------------------------------------- bus folds

# The bus checks (but e2e_errors, whose error times are few) and the arrival checks are judged by
# folding frame times a piece at a time, in time order, as TraceFolds does for traces: a soak run
# keeps no frame history. A piece is folded once every window can judge it: its frames up to the
# run's time now (an open window ends at the run's end, which is no earlier); the rest waits for
# the next piece or the end. evaluate() folds a BusLog's whole (sorted) times the same way.
FRAMES, MALFORMED, UNEXPECTED = "frames", "malformed", "unexpected"  # what a piece of times is


class _InWindow:
    """The frame times inside one window, counted, with the first one."""

    __slots__ = ("window", "n", "first")

    def __init__(self, window: Window) -> None:
        self.window, self.n, self.first = window, 0, math.nan

    def take(self, t: np.ndarray, end: float) -> np.ndarray:
        """t's times in the window (t sorted; an open window ends at `end`)."""
        w = self.window
        hi = w.end if w.end is not None else end
        x = t[int(np.searchsorted(t, w.start - _EPS, "left")):int(np.searchsorted(t, hi + _EPS, "right"))]
        if len(x):
            if not self.n:
                self.first = float(x[0])
            self.n += len(x)
        return x

    def add(self, t: np.ndarray, end: float) -> None:
        self.take(t, end)


class _Cycle(_InWindow):
    """Consecutive frames of one message in a window further apart than its period allows."""

    __slots__ = ("period", "slack", "last", "k", "d_min", "d_max")

    def __init__(self, window: Window, period: float, tolerance: float) -> None:
        super().__init__(window)
        self.period, self.slack = period, tolerance * period + _EPS
        self.last, self.k, self.d_min, self.d_max = math.nan, 0, math.inf, -math.inf

    def add(self, t: np.ndarray, end: float) -> None:
        had = self.n
        x = self.take(t, end)
        if not len(x):
            return
        d = np.diff(np.concatenate(([self.last], x)) if had else x)
        bad = d[np.abs(d - self.period) > self.slack]
        if len(bad):
            self.k += len(bad)
            self.d_min, self.d_max = min(self.d_min, float(bad.min())), max(self.d_max, float(bad.max()))
        self.last = float(x[-1])


class _Gaps(_InWindow):
    """The gaps between a window's edges and the frames of one message in it longer than `limit`."""

    __slots__ = ("limit", "prev", "k", "g_max")

    def __init__(self, window: Window, limit: float) -> None:
        super().__init__(window)
        self.limit, self.prev, self.k, self.g_max = limit, window.start, 0, -math.inf

    def add(self, t: np.ndarray, end: float) -> None:
        x = self.take(t, end)
        if len(x):
            self._gaps(np.diff(np.concatenate(([self.prev], x))))
            self.prev = float(x[-1])

    def _gaps(self, gaps: np.ndarray) -> None:
        self.k += int(np.count_nonzero(gaps > self.limit + _EPS))
        self.g_max = max(self.g_max, float(gaps.max()))

    def close(self, end: float) -> None:
        """The gap from the last frame (or the window's start) to the window's end."""
        self._gaps(np.diff(np.array([self.prev, end])))


class BusFolds:
    """The bus checks (all but e2e_errors) and arrival checks of one controller's run, folded as
    its frame times stream in: add() each piece of one kind of times ("frames", "malformed",
    "unexpected") of one message, in time order, with the run's time now; then RunRecord(
    bus_folds=...) and evaluate() judge them. `messages`, `unexpected`, `malformed`: what the
    checks read (the frames of which messages, unexpected IDs, malformed frames)."""

    def __init__(self, checks: Sequence[Check], controller: str) -> None:
        self.folds: dict[Check, list[tuple[str, _InWindow | None]]] = {}
        self._feeds: dict[tuple[str, str | None], list[_InWindow]] = {}  # (kind, message) -> folds
        for c in checks:
            if c in self.folds or not applies(c, controller):
                continue
            if isinstance(c, BusCheck) and c.check != "e2e_errors":
                self.folds[c] = [("", self._fold(UNEXPECTED, None, _InWindow(c.window)))] \
                    if c.check == "unexpected_ids" else [(msg, self._bus_fold(c, msg, period)) for msg, period in c.messages]
            elif isinstance(c, ArrivalCheck):
                self.folds[c] = [(FRAMES, self._fold(FRAMES, c.message, _InWindow(c.window))),
                                 (MALFORMED, self._fold(MALFORMED, c.message, _InWindow(c.window)))]
        self.messages = sorted({m for kind, m in self._feeds if kind != UNEXPECTED})
        self.unexpected = (UNEXPECTED, None) in self._feeds
        self.malformed = any(kind == MALFORMED for kind, _ in self._feeds)
        self._pending: dict[tuple[str, str | None], np.ndarray] = {}
        self._last: dict[tuple[str, str | None], float] = {}
        self.disorder: dict[tuple[str, str | None], int] = {}  # times that came before an earlier one
        self._end: float | None = None

    def _bus_fold(self, c: BusCheck, msg: str, period: float) -> _InWindow:
        if c.check == "cycle_time_violations":
            return self._fold(FRAMES, msg, _Cycle(c.window, period, c.tolerance))
        if c.check == "timeouts":
            return self._fold(FRAMES, msg, _Gaps(c.window, c.timeout if c.timeout is not None else TIMEOUT_CYCLES * period))
        return self._fold(FRAMES, msg, _InWindow(c.window))  # frames

    def _fold(self, kind: str, msg: str | None, fold: _InWindow) -> _InWindow:
        self._feeds.setdefault((kind, msg), []).append(fold)
        return fold

    def add(self, kind: str, message: str | None, t: np.ndarray, now: float) -> None:
        key = (kind, message)
        if key not in self._feeds or not len(t):
            return
        t = np.asarray(t, dtype=float)
        back = int(np.count_nonzero(np.diff(t) < 0)) + int(t[0] < self._last.get(key, -math.inf))
        if back:  # fail closed: the check that reads them is inconclusive (never in lockstep)
            self.disorder[key] = self.disorder.get(key, 0) + back
            t = np.sort(t)
        self._last[key] = float(t[-1])
        pending = self._pending.get(key)
        t = t if pending is None or not len(pending) else np.concatenate((pending, t))
        i = int(np.searchsorted(t, now + _EPS, "right"))  # up to now: every window can judge these
        if i:
            for fold in self._feeds[key]:
                fold.add(t[:i], math.inf)
        self._pending[key] = t[i:]

    def finish(self, end: float) -> None:
        """The run ended at `end`: fold what waited, close the gaps (once)."""
        if self._end is not None:
            return
        self._end = end
        for key, t in self._pending.items():
            if len(t):
                for fold in self._feeds[key]:
                    fold.add(t, end)
        self._pending.clear()
        for folds in self._feeds.values():
            for fold in folds:
                if isinstance(fold, _Gaps):
                    fold.close(end if fold.window.end is None else fold.window.end)

    @classmethod
    def of_log(cls, checks: Sequence[Check], bus: BusLog, controller: str) -> BusFolds:
        """The folds of a BusLog's whole frame times (each sorted), for a record without folds."""
        folds = cls(checks, controller)
        for msg in folds.messages:
            for kind, times in ((FRAMES, bus.frames), (MALFORMED, bus.malformed)):
                if msg in times:
                    folds.add(kind, msg, np.sort(np.asarray(times[msg], dtype=float)), -math.inf)
        if folds.unexpected:
            folds.add(UNEXPECTED, None, np.sort(np.asarray(bus.unexpected, dtype=float)), -math.inf)
        return folds

    def problem(self, c: Check) -> str:
        """Why the check's frame times cannot be judged (some came out of time order), else ""."""
        keys = [(UNEXPECTED, None)] if isinstance(c, BusCheck) and c.check == "unexpected_ids" else \
            [(FRAMES, c.message), (MALFORMED, c.message)] if isinstance(c, ArrivalCheck) else \
            [(FRAMES, msg) for msg, _ in c.messages]  # type: ignore[union-attr]
        bad = [f"{self.disorder[k]} {k[0]} times of {k[1] or 'unexpected IDs'}" for k in keys if k in self.disorder]
        return f"{', '.join(bad)} came before earlier ones (out of time order)" if bad else ""


def _bus_folds(c: Check, run: RunRecord) -> BusFolds:
    """run.bus_folds if it folded c, else c folded from run.bus; finished at the run's end."""
    folds = run.bus_folds if run.bus_folds is not None and c in run.bus_folds.folds else \
        BusFolds.of_log([c], run.bus, run.controller)
    folds.finish(run.end)
    return folds


def _metric(c: MetricCheck, run: RunRecord) -> AssertionResult:
    v = run.value(c.metric)
    if v is None:
        return _inconclusive(c, run, c.native, c.limit, f"{c.source} {c.metric!r} not recorded")
    if not math.isfinite(v):
        return _inconclusive(c, run, c.native, c.limit, f"{c.source} {c.metric!r} is {v} (no finite data)")
    return _result(c, run, c.limit.holds(v), c.native, v, c.limit.value, c.limit.op)


def _in(stamps: np.ndarray, w: Window, end: float) -> np.ndarray:
    s = np.sort(np.asarray(stamps, dtype=float))
    hi = end if w.end is None else w.end
    return s[(s >= w.start - _EPS) & (s <= hi + _EPS)]


def _bus(c: BusCheck, run: RunRecord) -> AssertionResult:
    end = run.end if c.window.end is None else c.window.end
    lo = c.window.start
    unseen = _unobserved(c.window, run)
    if unseen:
        return _inconclusive(c, run, _COUNT, c.limit, unseen)
    notes: list[str] = []
    n = 0
    if c.check != "e2e_errors":
        folds = _bus_folds(c, run)
        why = folds.problem(c)
        if why:
            return _inconclusive(c, run, _COUNT, c.limit, why)
        got = [f for _, f in folds.folds[c]] if c.check != "unexpected_ids" else []
    if c.check == "unexpected_ids":
        n = folds.folds[c][0][1].n  # type: ignore[union-attr]
        if n and run.bus.unexpected_ids:
            notes.append("ids " + ", ".join(f"0x{i:X}" for i in run.bus.unexpected_ids[:5]))
    for i, (msg, period) in enumerate(c.messages if c.check != "unexpected_ids" else ()):
        if c.check == "e2e_errors":
            k = len(_in(run.bus.e2e_errors.get(msg, np.zeros(0)), c.window, end))
        elif c.check == "frames":
            k = got[i].n  # type: ignore[union-attr]
        elif c.check == "cycle_time_violations":
            cyc: _Cycle = got[i]  # type: ignore[assignment]
            k = cyc.k
            if cyc.n < 2 and end - lo >= 2 * period:
                k += 1  # a cyclic message that hardly appears violates its cycle time
                notes.append(f"{msg}: {cyc.n} frames")
            elif k:
                lo_ms, hi_ms = f"{cyc.d_min * 1e3:.3g}", f"{cyc.d_max * 1e3:.3g}"
                notes.append(f"{msg}: {k} periods {lo_ms if lo_ms == hi_ms else f'{lo_ms}..{hi_ms}'} ms "
                             f"vs {period * 1e3:g} ms")
        else:  # timeouts: one per gap longer than timeout_cycles periods, window edges included
            gaps: _Gaps = got[i]  # type: ignore[assignment]
            k = gaps.k
            if k:
                notes.append(f"{msg}: longest gap {gaps.g_max * 1e3:.4g} ms")
        n += k
    v = float(n)
    return _result(c, run, c.limit.holds(v), _COUNT, v, c.limit.value, c.limit.op, "; ".join(notes))


def _compare(c: CompareCheck, run: RunRecord, others: Mapping[str, RunRecord]) -> AssertionResult:
    mine = run.value(c.metric)
    other_run = others.get(c.other)
    theirs = other_run.value(c.metric) if other_run is not None else None
    lim = Limit(c.op, math.nan if theirs is None else theirs, c.tol)
    if other_run is None:
        return _inconclusive(c, run, c.native, lim, f"controller {c.other!r} did not run to its end")
    for who, v in ((run.controller, mine), (c.other, theirs)):
        if v is None or not math.isfinite(v):
            what = "not recorded" if v is None else f"{v} (no finite data)"
            return _inconclusive(c, run, c.native, lim, f"metric {c.metric!r} of {who!r}: {what}")
    return _result(c, run, lim.holds(mine), c.native, mine, theirs, c.op,
                   f"{run.controller}: {_q(c.native, mine)}, {c.other}: {_q(c.native, theirs)}")


def _unobserved(w: Window, run: RunRecord) -> str:
    """Why the run did not cover the window (it ended before its start or its end), else ""."""
    t = run.traces.get("t")
    if run.t_end is None and (t is None or not len(t)) and not run.bus.frames:
        return "nothing was recorded"
    end = run.end
    slack = 1.5 * run.dt
    if w.start > end + slack or (w.end is not None and w.end > end + slack):
        return f"the run ended at t = {end:.4g} s, before the window {w.text()} did"
    return ""


def _event(c: EventCheck, run: RunRecord) -> AssertionResult:
    stamps = np.sort(np.asarray(run.events.get(c.event, np.zeros(0)), dtype=float))
    unseen = _unobserved(Window(c.t_ref, None) if c.within is not None and c.t_ref is not None else c.window, run)
    if unseen:
        lim_native = _TIME if c.within is not None else _COUNT
        return _inconclusive(c, run, lim_native, c.limit, unseen)
    if c.within is not None and c.t_ref is not None:
        later = stamps[stamps >= c.t_ref - _EPS]
        v = float(later[0] - c.t_ref) if len(later) else math.inf
        detail = f"{c.event} at t = {later[0]:.6g} s" if len(later) else f"no {c.event} after t = {c.t_ref:g} s"
        return _result(c, run, c.limit.holds(v), _TIME, v, c.limit.value, c.limit.op, detail)
    n = float(len(_in(stamps, c.window, run.end)))
    return _result(c, run, c.limit.holds(n), _COUNT, n, c.limit.value, c.limit.op)


def _arrival(c: ArrivalCheck, run: RunRecord) -> AssertionResult:
    unseen = _unobserved(c.window, run) or _no_period(c.window, run)
    if unseen:
        return _inconclusive(c, run, _COUNT, c.limit, unseen)
    folds = _bus_folds(c, run)
    why = folds.problem(c)
    if why:
        return _inconclusive(c, run, _COUNT, c.limit, why)
    frames, malformed = (f for _, f in folds.folds[c])
    n = frames.n  # type: ignore[union-attr]
    if c.present:
        bad = malformed.n  # type: ignore[union-attr]
        n -= bad
        detail = f"{n} valid frames" + (f", {bad} malformed" if bad else "")
    else:
        detail = f"{n} frames, the first at t = {frames.first:.6g} s" if n else ""  # type: ignore[union-attr]
    return _result(c, run, c.limit.holds(float(n)), _COUNT, float(n), c.limit.value, c.limit.op, detail)


def _no_period(w: Window, run: RunRecord) -> str:
    """A window that holds no period instant k * dt, else "": in lockstep no frame can fall in it
    (frames are stamped with the period they belong to), so it judges nothing."""
    dt = run.dt
    if dt <= 0.0 or w.end is None:
        return ""
    first = math.ceil(w.start / dt - 1e-6) * dt
    return f"no control period starts in {w.text()}" if first > w.end + _EPS else ""


def applies(c: Check, controller: str) -> bool:
    if isinstance(c, CompareCheck):
        return controller == c.subject if c.subject else controller != c.other
    return not c.controllers or controller in c.controllers


def evaluate(checks: Sequence[Check], run: RunRecord, others: Mapping[str, RunRecord] | None = None
             ) -> list[AssertionResult]:
    """Results of the checks that apply to run.controller, in plan order."""
    others = others or {}
    out: list[AssertionResult] = []
    for c in checks:
        if not applies(c, run.controller):
            continue
        if isinstance(c, TRACE_CHECKS):
            out.append(_trace_result(c, run))
        elif isinstance(c, MetricCheck):
            out.append(_metric(c, run))
        elif isinstance(c, BusCheck):
            out.append(_bus(c, run))
        elif isinstance(c, CompareCheck):
            out.append(_compare(c, run, others))
        elif isinstance(c, EventCheck):
            out.append(_event(c, run))
        elif isinstance(c, ArrivalCheck):
            out.append(_arrival(c, run))
        else:
            raise TypeError(f"not a check: {c!r}")
    return out


def _num(x: float | None, unit: str) -> str:
    if x is None or math.isnan(x):
        return "-"
    text = f"{x:.4g}"
    if unit == "%":
        return f"{text} %"
    return f"{text} {unit}" if unit else text


def format_table(results: Sequence[AssertionResult]) -> str:
    """Verdict table: assertion, controller, value, limit, PASS/FAIL (+ detail for failures)."""
    rows = [("assertion", "controller", "value", "limit", "verdict")]
    for r in results:
        rows.append((r.name, r.controller, _num(r.value, r.unit), f"{r.op} {_num(r.limit, r.unit)}".strip(),
                     r.status.upper()))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = []
    for i, row in enumerate(rows):
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
        if i == 0:
            lines.append("  ".join("-" * w for w in widths))
        elif not results[i - 1].passed and results[i - 1].detail:
            lines.append(f"    {results[i - 1].detail}")
    failed = sum(r.status == FAIL for r in results)
    unjudged = sum(r.status == INCONCLUSIVE for r in results)
    lines.append(f"{len(results) - failed - unjudged} passed, {failed} failed"
                 + (f", {unjudged} inconclusive" if unjudged else ""))
    return "\n".join(lines)
