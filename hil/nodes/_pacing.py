"""Pacing shared by every node: a real-time pacer on absolute monotonic deadlines and a
lockstep pacer that advances simulated time, behind one interface.

Definitions (see docs/pacing.md):
- tick k has deadline t0 + k*period (integer ns, so no drift accumulates);
- lateness = wake time - deadline, recorded for every tick that runs;
- deadline miss = a tick whose lateness exceeds miss_threshold (default half a period),
  or a tick dropped by the "skip" catch-up policy;
- overrun = a tick whose work (wake to tick_done(), or to the next wait_next()) took
  longer than one period.
"""

from __future__ import annotations

import ctypes
import errno
import math
import os
import resource
import sys
import time
from array import array
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from hil.errors import NodeError

CATCH_UP_POLICIES = ("skip", "burst")
PACER_MODES = ("realtime", "lockstep")

# Options that only describe how to wait on a real clock; lockstep accepts and ignores them so
# a runner can pass the same options whichever mode it was asked for.
_REALTIME_ONLY_OPTS = frozenset({"spin_tail_s", "catch_up", "clock", "sleep", "miss_threshold_s"})

# Histogram layout: 1 us bins below 10 ms, 1 ms bins from 10 ms to 10 s, then one overflow bin.
FINE_BIN_NS = 1_000
FINE_LIMIT_NS = 10_000_000
COARSE_BIN_NS = 1_000_000
COARSE_LIMIT_NS = 10_000_000_000
_N_FINE = FINE_LIMIT_NS // FINE_BIN_NS
_N_COARSE = (COARSE_LIMIT_NS - FINE_LIMIT_NS) // COARSE_BIN_NS
_OVERFLOW = _N_FINE + _N_COARSE


@dataclass
class LatencyHistogram:
    """Fixed-size histogram of non-negative durations in ns (~160 KB whatever the count).

    Quantiles are nearest-rank, reported at the bin centre clamped to the exact min/max, so
    they are within one bin width of the true sample quantile: 1 us below 10 ms, 1 ms from
    10 ms to 10 s. A quantile falling in the overflow bin (>= 10 s) is reported as the max.
    """

    counts: array = field(default_factory=lambda: array("Q", bytes(8 * (_OVERFLOW + 1))))
    n: int = 0
    min_ns: int = 0
    max_ns: int = 0

    def record(self, value_ns: int) -> None:
        if value_ns < 0:
            raise NodeError(f"negative duration {value_ns} ns")
        if value_ns < FINE_LIMIT_NS:
            idx = value_ns // FINE_BIN_NS
        elif value_ns < COARSE_LIMIT_NS:
            idx = _N_FINE + (value_ns - FINE_LIMIT_NS) // COARSE_BIN_NS
        else:
            idx = _OVERFLOW
        self.counts[idx] += 1
        if self.n == 0:
            self.min_ns = self.max_ns = value_ns
        elif value_ns > self.max_ns:
            self.max_ns = value_ns
        elif value_ns < self.min_ns:
            self.min_ns = value_ns
        self.n += 1

    def quantile_ns(self, q: float) -> float:
        """Nearest-rank q-quantile (0 <= q <= 1) in ns; 0.0 when empty."""
        if not 0.0 <= q <= 1.0:
            raise NodeError(f"quantile {q} outside [0, 1]")
        if self.n == 0:
            return 0.0
        rank = max(1, math.ceil(q * self.n))
        cum = np.cumsum(np.frombuffer(self.counts, dtype=np.uint64))
        idx = int(np.searchsorted(cum, rank))
        if idx == _OVERFLOW:
            return float(self.max_ns)
        if idx < _N_FINE:
            centre = idx * FINE_BIN_NS + FINE_BIN_NS / 2
        else:
            centre = FINE_LIMIT_NS + (idx - _N_FINE) * COARSE_BIN_NS + COARSE_BIN_NS / 2
        return min(max(centre, float(self.min_ns)), float(self.max_ns))


@dataclass(frozen=True)
class TickInfo:
    """One tick as returned by wait_next(). Times are ns on the pacer's clock."""

    index: int  # k; jumps forward by `skipped` + 1 after a skip
    deadline_ns: int  # t0 + k*period exactly
    wake_ns: int  # when wait_next() returned control (== deadline in lockstep)
    lateness_ns: int  # wake - deadline, >= 0
    missed: bool  # lateness > miss threshold
    behind: bool  # the deadline had already passed when wait_next() was called: no sleep
    skipped: int = 0  # ticks dropped just before this one ("skip" policy)

    @property
    def lateness_us(self) -> float:
        return self.lateness_ns / 1e3


@dataclass(frozen=True)
class PacingStats:
    mode: str  # "realtime" | "lockstep"
    catch_up: str  # "skip" | "burst" | "none" (lockstep)
    period_ns: int
    miss_threshold_ns: int
    ticks: int  # ticks that ran (returned by wait_next); skipped ticks are not included
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    deadline_misses: int  # late ticks beyond the threshold + skipped ticks
    overruns: int
    skipped_ticks: int
    behind_ticks: int  # ticks that started at once because their deadline had passed
    longest_stall_ms: float  # longest gap between two consecutive tick wakes (nominal: 1 period)

    def as_dict(self) -> dict[str, object]:
        return {
            "ticks": self.ticks,
            "lateness_p50_us": self.lateness_p50_us,
            "lateness_p99_us": self.lateness_p99_us,
            "lateness_max_us": self.lateness_max_us,
            "deadline_misses": self.deadline_misses,
            "overruns": self.overruns,
            "skipped_ticks": self.skipped_ticks,
            "catch_up": self.catch_up,
            "longest_stall_ms": self.longest_stall_ms,
            "mode": self.mode,
        }

    def summary(self) -> str:
        rate_hz = 1e9 / self.period_ns
        if self.mode == "lockstep":
            return f"lockstep {rate_hz:g} Hz: {self.ticks} ticks (simulated time, lateness 0 by definition)"
        return (
            f"realtime {rate_hz:g} Hz catch_up={self.catch_up}: {self.ticks} ticks, lateness "
            f"p50 {self.lateness_p50_us:.1f} us p99 {self.lateness_p99_us:.1f} us "
            f"max {self.lateness_max_us:.1f} us, {self.deadline_misses} deadline misses "
            f"(late > {self.miss_threshold_ns / 1e3:g} us or skipped), {self.skipped_ticks} skipped, "
            f"{self.overruns} overruns, longest stall {self.longest_stall_ms:.1f} ms"
        )


class Pacer(Protocol):
    """What a node needs from a pacer; RealtimePacer and LockstepPacer both provide it."""

    mode: str
    period_ns: int

    def start(self, t0_ns: int | None = None) -> None: ...

    def wait_next(self) -> TickInfo: ...

    def tick_done(self) -> None: ...

    def stats(self) -> PacingStats: ...


def _period_to_ns(period_s: float) -> int:
    period_ns = round(period_s * 1e9)
    if not period_s > 0 or period_ns < 1:
        raise NodeError(f"period_s must be > 0 (got {period_s!r})")
    return period_ns


class RealtimePacer:
    """Paces a loop on absolute deadlines t0 + k*period of a monotonic ns clock.

    Sleeps until (deadline - spin_tail), then busy-waits the tail. `clock` returns ns and
    `sleep` takes seconds (time.sleep's contract) so tests can inject a fake pair.
    Not thread-safe: one pacer per loop.
    """

    mode = "realtime"

    def __init__(
        self,
        period_s: float,
        *,
        spin_tail_s: float = 0.0,
        catch_up: str = "skip",
        miss_threshold_s: float | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.period_ns = _period_to_ns(period_s)
        if catch_up not in CATCH_UP_POLICIES:
            raise NodeError(f"catch_up must be one of {', '.join(CATCH_UP_POLICIES)} (got {catch_up!r})")
        if spin_tail_s < 0:
            raise NodeError(f"spin_tail_s must be >= 0 (got {spin_tail_s!r})")
        if miss_threshold_s is not None and miss_threshold_s < 0:
            raise NodeError(f"miss_threshold_s must be >= 0 (got {miss_threshold_s!r})")
        self.catch_up = catch_up
        self.spin_tail_ns = round(spin_tail_s * 1e9)
        self.miss_threshold_ns = (
            self.period_ns // 2 if miss_threshold_s is None else round(miss_threshold_s * 1e9)
        )
        self._clock = clock
        self._sleep = sleep
        self._t0: int | None = None
        self._next_index = 0
        self._last_wake: int | None = None
        self._work_open = False  # a tick has been returned and its end not yet accounted
        self._hist = LatencyHistogram()
        self._ticks = 0
        self._misses = 0
        self._overruns = 0
        self._skipped = 0
        self._behind = 0
        self._longest_gap_ns = 0

    @property
    def t0_ns(self) -> int | None:
        return self._t0

    def start(self, t0_ns: int | None = None) -> None:
        """Fix the epoch (deadline of tick 0). Pass a shared t0 to phase-align several nodes;
        without a call, the first wait_next() starts the schedule at its own clock reading."""
        if self._t0 is not None:
            raise RuntimeError("pacer already started")
        self._t0 = self._clock() if t0_ns is None else int(t0_ns)

    def deadline_ns(self, index: int) -> int:
        if self._t0 is None:
            raise RuntimeError("pacer not started")
        return self._t0 + index * self.period_ns

    def tick_done(self) -> None:
        """Mark the end of the current tick's work (else the next wait_next() infers it)."""
        if self._work_open:
            self._close_work(self._clock())

    def _close_work(self, now: int) -> None:
        self._work_open = False
        if self._last_wake is not None and now - self._last_wake > self.period_ns:
            self._overruns += 1

    def wait_next(self) -> TickInfo:
        now = self._clock()
        if self._t0 is None:
            self._t0 = now
        if self._work_open:
            self._close_work(now)
        period = self.period_ns
        k = self._next_index
        deadline = self._t0 + k * period
        skipped = 0
        if self.catch_up == "skip" and now - deadline > period:
            # Realign to the first deadline not yet passed; every dropped tick is a miss.
            j = -((self._t0 - now) // period)  # ceil((now - t0) / period)
            skipped = j - k
            k = j
            deadline = self._t0 + k * period
        behind = now > deadline
        wake_target = deadline - self.spin_tail_ns
        while now < wake_target:
            self._sleep((wake_target - now) / 1e9)
            now = self._clock()
        while now < deadline:  # spin tail; also absorbs a sleep that returned early
            now = self._clock()
        lateness = now - deadline
        missed = lateness > self.miss_threshold_ns
        self._hist.record(lateness)
        self._ticks += 1
        self._skipped += skipped
        self._misses += skipped + missed
        self._behind += behind
        if self._last_wake is not None and now - self._last_wake > self._longest_gap_ns:
            self._longest_gap_ns = now - self._last_wake
        self._last_wake = now
        self._work_open = True
        self._next_index = k + 1
        return TickInfo(
            index=k,
            deadline_ns=deadline,
            wake_ns=now,
            lateness_ns=lateness,
            missed=missed,
            behind=behind,
            skipped=skipped,
        )

    def stats(self) -> PacingStats:
        h = self._hist
        return PacingStats(
            mode=self.mode,
            catch_up=self.catch_up,
            period_ns=self.period_ns,
            miss_threshold_ns=self.miss_threshold_ns,
            ticks=self._ticks,
            lateness_p50_us=h.quantile_ns(0.50) / 1e3,
            lateness_p99_us=h.quantile_ns(0.99) / 1e3,
            lateness_max_us=h.max_ns / 1e3,
            deadline_misses=self._misses,
            overruns=self._overruns,
            skipped_ticks=self._skipped,
            behind_ticks=self._behind,
            longest_stall_ms=self._longest_gap_ns / 1e6,
        )


class LockstepPacer:
    """Simulated time: wait_next() returns at once and time advances exactly one period per
    tick, so lateness, misses and overruns are 0 by definition."""

    mode = "lockstep"

    def __init__(self, period_s: float, *, start_ns: int = 0) -> None:
        self.period_ns = _period_to_ns(period_s)
        self._t0: int | None = None
        self._default_t0 = int(start_ns)
        self._next_index = 0

    @property
    def t0_ns(self) -> int | None:
        return self._t0

    def start(self, t0_ns: int | None = None) -> None:
        if self._t0 is not None:
            raise RuntimeError("pacer already started")
        self._t0 = self._default_t0 if t0_ns is None else int(t0_ns)

    def deadline_ns(self, index: int) -> int:
        if self._t0 is None:
            raise RuntimeError("pacer not started")
        return self._t0 + index * self.period_ns

    @property
    def now_ns(self) -> int:
        """Simulated time of the tick last returned (t0 before the first tick)."""
        t0 = self._default_t0 if self._t0 is None else self._t0
        return t0 + max(self._next_index - 1, 0) * self.period_ns

    def tick_done(self) -> None:
        """Nothing to measure in simulated time; kept for interface parity."""

    def wait_next(self) -> TickInfo:
        if self._t0 is None:
            self._t0 = self._default_t0
        k = self._next_index
        self._next_index = k + 1
        t = self._t0 + k * self.period_ns
        return TickInfo(index=k, deadline_ns=t, wake_ns=t, lateness_ns=0, missed=False, behind=False)

    def stats(self) -> PacingStats:
        return PacingStats(
            mode=self.mode,
            catch_up="none",
            period_ns=self.period_ns,
            miss_threshold_ns=0,
            ticks=self._next_index,
            lateness_p50_us=0.0,
            lateness_p99_us=0.0,
            lateness_max_us=0.0,
            deadline_misses=0,
            overruns=0,
            skipped_ticks=0,
            behind_ticks=0,
            longest_stall_ms=0.0,
        )


def make_pacer(mode: str, period_s: float, **opts: object) -> RealtimePacer | LockstepPacer:
    """Build a pacer by mode name. For "lockstep", realtime-only options (spin_tail_s,
    catch_up, miss_threshold_s, clock, sleep) are accepted and ignored; any other unknown
    option raises TypeError in either mode."""
    if mode == "realtime":
        return RealtimePacer(period_s, **opts)  # type: ignore[arg-type]
    if mode == "lockstep":
        kept = {k: v for k, v in opts.items() if k not in _REALTIME_ONLY_OPTS}
        return LockstepPacer(period_s, **kept)  # type: ignore[arg-type]
    raise NodeError(f"unknown pacing mode {mode!r}: valid modes are {', '.join(PACER_MODES)}")


# --- real-time process configuration ------------------------------------------------------

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
MCL_CURRENT = 1
MCL_FUTURE = 2


@dataclass(frozen=True)
class RealtimeStep:
    name: str  # "sched_fifo" | "affinity" | "timer_slack" | "mlockall"
    requested: bool
    ok: bool  # True when applied; False when requested and not applied (or not requested)
    detail: str


@dataclass(frozen=True)
class RealtimeReport:
    steps: tuple[RealtimeStep, ...]

    @property
    def ok(self) -> bool:
        """Every requested step was applied."""
        return all(s.ok for s in self.steps if s.requested)

    def step(self, name: str) -> RealtimeStep:
        for s in self.steps:
            if s.name == name:
                return s
        raise KeyError(name)

    def lines(self) -> list[str]:
        out = []
        for s in self.steps:
            status = "ok" if s.ok else ("FAILED" if s.requested else "skipped")
            out.append(f"realtime {s.name}: {status}: {s.detail}")
        return out

    def as_dict(self) -> dict[str, dict[str, object]]:
        return {s.name: {"requested": s.requested, "ok": s.ok, "detail": s.detail} for s in self.steps}


def _errno_name(exc: OSError) -> str:
    return errno.errorcode.get(exc.errno or 0, str(exc.errno))


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def _libc_call(fn_name: str, first: int, *rest: int) -> tuple[int, int]:
    """Call prctl/mlockall-shaped libc functions (int, unsigned long...); returns (result, errno)."""
    fn = getattr(_libc(), fn_name)
    res = int(fn(ctypes.c_int(first), *(ctypes.c_ulong(a) for a in rest)))
    return res, (ctypes.get_errno() if res == -1 else 0)


def _set_fifo(priority: int) -> RealtimeStep:
    name = "sched_fifo"
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return RealtimeStep(name, True, False, f"SCHED_FIFO unsupported on {sys.platform}")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise NodeError(f"SCHED_FIFO priority must be in [{lo}, {hi}] (got {priority})")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        rtprio = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        return RealtimeStep(
            name,
            True,
            False,
            f"SCHED_FIFO not permitted ({_errno_name(exc)}): run as root or grant CAP_SYS_NICE / "
            f"rtprio in limits.conf (RLIMIT_RTPRIO soft limit is {rtprio}; "
            f"a container or cgroup without RT runtime refuses even root)",
        )
    except OSError as exc:
        return RealtimeStep(name, True, False, f"SCHED_FIFO failed ({_errno_name(exc)}): {exc.strerror}")
    return RealtimeStep(
        name, True, True, f"SCHED_FIFO priority {priority} (this thread; threads it starts inherit it)"
    )


def _set_affinity(cpus: set[int]) -> RealtimeStep:
    name = "affinity"
    if not hasattr(os, "sched_setaffinity"):
        return RealtimeStep(name, True, False, f"CPU affinity unsupported on {sys.platform}")
    wanted = sorted(cpus)
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        allowed = sorted(os.sched_getaffinity(0))
        hint = "CPUs offline or outside this cpuset" if exc.errno == errno.EINVAL else exc.strerror
        return RealtimeStep(
            name, True, False, f"CPU affinity {wanted} failed ({_errno_name(exc)}): {hint}; allowed {allowed}"
        )
    return RealtimeStep(name, True, True, f"CPU affinity {sorted(os.sched_getaffinity(0))}")


def _set_timer_slack(slack_ns: int) -> RealtimeStep:
    name = "timer_slack"
    if not sys.platform.startswith("linux"):
        return RealtimeStep(name, True, False, f"timer slack unsupported on {sys.platform}")
    before, _ = _libc_call("prctl", PR_GET_TIMERSLACK, 0, 0, 0, 0)
    res, err = _libc_call("prctl", PR_SET_TIMERSLACK, slack_ns, 0, 0, 0)
    if res != 0:
        return RealtimeStep(
            name, True, False, f"PR_SET_TIMERSLACK failed ({errno.errorcode.get(err, err)}): {os.strerror(err)}"
        )
    after, _ = _libc_call("prctl", PR_GET_TIMERSLACK, 0, 0, 0, 0)
    detail = f"timer slack {after} ns (asked {slack_ns} ns, was {before} ns)"
    if after == 0 and slack_ns != 0:
        detail += "; the kernel gives SCHED_FIFO/RR tasks zero slack"
    # Tighter than asked (0 for RT tasks) is fine; looser means the request did not take.
    return RealtimeStep(name, True, 0 <= after <= slack_ns, detail)


def _lock_memory() -> RealtimeStep:
    name = "mlockall"
    if not sys.platform.startswith("linux"):
        return RealtimeStep(name, True, False, f"mlockall unsupported on {sys.platform}")
    res, err = _libc_call("mlockall", MCL_CURRENT | MCL_FUTURE)
    if res == 0:
        return RealtimeStep(name, True, True, "mlockall(MCL_CURRENT|MCL_FUTURE): no page faults on touched memory")
    if err == errno.ENOMEM:
        limit = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
        hint = f"RLIMIT_MEMLOCK ({limit} B) too low: raise memlock in limits.conf or run as root"
    elif err == errno.EPERM:
        hint = "needs CAP_IPC_LOCK or a memlock limit in limits.conf"
    else:
        hint = os.strerror(err)
    return RealtimeStep(name, True, False, f"mlockall failed ({errno.errorcode.get(err, err)}): {hint}")


def configure_realtime(
    priority: int | None = None,
    cpus: set[int] | None = None,
    timer_slack_ns: int | None = 1,
    *,
    lock_memory: bool = False,
) -> RealtimeReport:
    """Best-effort real-time setup of the calling thread/process. Lack of permission or
    platform support is reported in the returned RealtimeReport, never raised; only
    invalid arguments raise ValueError."""
    if cpus is not None and not cpus:
        raise NodeError("cpus must be a non-empty set (or None to leave affinity alone)")
    if timer_slack_ns is not None and timer_slack_ns < 1:
        raise NodeError("timer_slack_ns must be >= 1 (0 resets to the default slack)")
    steps = [
        _set_fifo(priority)
        if priority is not None
        else RealtimeStep("sched_fifo", False, False, "not requested (policy unchanged)"),
        _set_affinity(set(cpus))
        if cpus is not None
        else RealtimeStep("affinity", False, False, "not requested (affinity unchanged)"),
        _set_timer_slack(timer_slack_ns)
        if timer_slack_ns is not None
        else RealtimeStep("timer_slack", False, False, "not requested (slack unchanged)"),
        _lock_memory() if lock_memory else RealtimeStep("mlockall", False, False, "not requested"),
    ]
    return RealtimeReport(tuple(steps))
