"""Pacing tests. Everything runs on a fake clock except one real-clock smoke test, which
asserts structure (counts, indices) only: this VM is descheduled for 10-190 ms at random."""

from __future__ import annotations

import ctypes
import errno
import json
import os
import subprocess
import sys
import tracemalloc
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pytest

from hil.nodes import _pacing as pacing
from hil.nodes._pacing import (
    COARSE_BIN_NS,
    FINE_BIN_NS,
    FINE_LIMIT_NS,
    LatencyHistogram,
    LockstepPacer,
    PacingStats,
    RealtimePacer,
    configure_realtime,
    make_pacer,
)

MS = 1_000_000
US = 1_000
P = 1 * MS  # 1 kHz

STATS_KEYS = {
    "ticks",
    "lateness_p50_us",
    "lateness_p99_us",
    "lateness_max_us",
    "deadline_misses",
    "overruns",
    "skipped_ticks",
    "catch_up",
    "longest_stall_ms",
    "mode",
}


@dataclass
class FakeClock:
    """ns clock that only moves when slept on, worked on, or (optionally) read."""

    now: int = 10**12
    read_cost_ns: int = 0
    oversleep: Callable[[], int] = lambda: 0
    sleeps: list[int] = field(default_factory=list)
    record_sleeps: bool = True

    def __call__(self) -> int:
        t = self.now
        self.now += self.read_cost_ns
        return t

    def sleep(self, seconds: float) -> None:
        ns = round(seconds * 1e9)
        assert ns > 0, "pacer asked for a non-positive sleep"
        if self.record_sleeps:
            self.sleeps.append(ns)
        self.now += ns + self.oversleep()

    def work(self, ns: int) -> None:
        self.now += ns


def fake_pacer(clock: FakeClock, **opts) -> RealtimePacer:
    return RealtimePacer(P / 1e9, clock=clock, sleep=clock.sleep, **opts)


def hist_resolution_ns(value_ns: float) -> int:
    return FINE_BIN_NS if value_ns < FINE_LIMIT_NS else COARSE_BIN_NS


# --- schedule ----------------------------------------------------------------------------


def test_no_drift_over_10k_ticks_with_jittery_sleep_and_work() -> None:
    rng = np.random.default_rng(1)
    over = iter(rng.integers(0, 300 * US, 10_000).tolist())
    clock = FakeClock(oversleep=lambda: next(over))
    pacer = fake_pacer(clock)
    pacer.start()
    t0 = pacer.t0_ns
    work = rng.integers(0, 500 * US, 10_000).tolist()
    for k in range(10_000):
        tick = pacer.wait_next()
        assert tick.index == k
        assert tick.deadline_ns == t0 + k * P
        assert tick.lateness_ns == tick.wake_ns - tick.deadline_ns >= 0
        clock.work(work[k])
    s = pacer.stats()
    assert s.ticks == 10_000 and s.skipped_ticks == 0 and s.overruns == 0
    # A relative "sleep(period) after the work" loop would end ~10k * 400 us = 4 s behind.
    assert clock.now - (t0 + 9_999 * P) < P


def test_lateness_recorded_per_tick_equals_oversleep() -> None:
    lat = [0, 5 * US, 120 * US, 499 * US, 501 * US, 3 * US]
    it = iter(lat)
    clock = FakeClock(oversleep=lambda: next(it))
    pacer = fake_pacer(clock)
    pacer.start()  # tick 0 is at t0: no sleep, lateness 0
    assert pacer.wait_next().lateness_ns == 0
    got = [pacer.wait_next() for _ in lat]
    assert [t.lateness_ns for t in got] == lat
    assert [t.missed for t in got] == [x > P // 2 for x in lat]  # default threshold = 0.5 period
    s = pacer.stats()
    assert s.deadline_misses == 1
    assert s.lateness_max_us == 501.0


def test_start_with_shared_epoch_aligns_phase() -> None:
    clock = FakeClock()
    pacer = fake_pacer(clock)
    pacer.start(t0_ns=clock.now + 250 * US)
    tick = pacer.wait_next()
    assert tick.index == 0 and tick.deadline_ns == pacer.t0_ns and tick.lateness_ns == 0
    assert clock.sleeps == [250 * US]
    with pytest.raises(RuntimeError):
        pacer.start()


def test_spin_tail_sleeps_short_of_deadline_then_spins() -> None:
    clock = FakeClock(read_cost_ns=1 * US, oversleep=lambda: 60 * US)
    pacer = fake_pacer(clock, spin_tail_s=200e-6)
    pacer.start()
    pacer.wait_next()
    for _ in range(50):
        before = clock.now
        tick = pacer.wait_next()
        # Asked to wake 200 us early; a 60 us oversleep is then absorbed by the spin.
        assert clock.sleeps[-1] <= tick.deadline_ns - 200 * US - before
        assert 0 <= tick.lateness_ns < 2 * clock.read_cost_ns
    assert pacer.stats().deadline_misses == 0


def test_without_spin_tail_oversleep_is_lateness() -> None:
    clock = FakeClock(read_cost_ns=1 * US, oversleep=lambda: 60 * US)
    pacer = fake_pacer(clock)
    pacer.start()
    pacer.wait_next()
    ticks = [pacer.wait_next() for _ in range(20)]
    assert all(60 * US <= t.lateness_ns < 60 * US + 2 * US for t in ticks)


# --- statistics ----------------------------------------------------------------------------


def test_histogram_quantiles_match_numpy_within_resolution() -> None:
    rng = np.random.default_rng(7)
    # Body around 80 us plus a 3 % tail of 5-200 ms stalls, so p99 lands in the coarse bins.
    body = rng.lognormal(mean=np.log(80e3), sigma=0.6, size=194_000)
    tail = rng.uniform(5 * MS, 200 * MS, size=6_000)
    data = np.concatenate([body, tail]).astype(np.int64)
    rng.shuffle(data)
    h = LatencyHistogram()
    for v in data.tolist():
        h.record(v)
    assert h.n == data.size
    assert h.max_ns == int(data.max()) and h.min_ns == int(data.min())
    for q in (0.01, 0.25, 0.5, 0.9, 0.95, 0.99, 0.999):
        ref = float(np.percentile(data, q * 100))
        assert abs(h.quantile_ns(q) - ref) <= hist_resolution_ns(ref), q
    assert h.quantile_ns(0.99) > FINE_LIMIT_NS  # the coarse region was exercised


def test_histogram_overflow_reports_exact_max() -> None:
    h = LatencyHistogram()
    for v in (1 * US, 2 * US, 30 * 10**9, 40 * 10**9 + 123):
        h.record(v)
    assert h.quantile_ns(1.0) == 40 * 10**9 + 123
    assert abs(h.quantile_ns(0.5) - 2 * US) <= FINE_BIN_NS  # nearest rank: the 2nd of 4
    with pytest.raises(ValueError):
        h.record(-1)


def test_pacer_stats_percentiles_match_numpy_on_returned_lateness() -> None:
    rng = np.random.default_rng(3)
    over = iter(rng.gamma(shape=2.0, scale=40e3, size=20_000).astype(np.int64).tolist())
    clock = FakeClock(oversleep=lambda: next(over))
    pacer = fake_pacer(clock, catch_up="burst")
    lat = np.array([pacer.wait_next().lateness_ns for _ in range(19_999)])
    s = pacer.stats()
    assert s.ticks == lat.size
    for got_us, q in ((s.lateness_p50_us, 50), (s.lateness_p99_us, 99)):
        ref = float(np.percentile(lat, q))
        assert abs(got_us * 1e3 - ref) <= hist_resolution_ns(ref)
    assert s.lateness_max_us == lat.max() / 1e3


@pytest.mark.slow
def test_memory_stays_bounded() -> None:
    clock = FakeClock(oversleep=lambda: 37 * US, record_sleeps=False)
    pacer = fake_pacer(clock)
    for _ in range(1_000):
        pacer.wait_next()
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for _ in range(100_000):
            pacer.wait_next()
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # Keeping one 8-byte value per tick would add ~800 KB here.
    assert after - before < 16_384
    assert pacer.stats().ticks == 101_000


# --- stalls and catch-up ------------------------------------------------------------------


def run_with_work_stall(catch_up: str) -> tuple[RealtimePacer, list]:
    """Tick 10's work takes 150.3 ms; 200 ticks are requested in all."""
    clock = FakeClock()
    pacer = fake_pacer(clock, catch_up=catch_up)
    ticks = []
    for _ in range(200):
        t = pacer.wait_next()
        ticks.append(t)
        if t.index == 10:
            clock.work(150 * MS + 300 * US)
    return pacer, ticks


def test_work_stall_skip_drops_missed_ticks_and_realigns() -> None:
    pacer, ticks = run_with_work_stall("skip")
    after = ticks[11]
    # Entry at D10 + 150.3 ms = D160 + 0.3 ms: ticks 11..160 are gone, 161 is the next future one.
    assert after.index == 161 and after.skipped == 150 and not after.behind
    assert after.lateness_ns == 0 and after.deadline_ns == pacer.t0_ns + 161 * P
    assert [t.index for t in ticks[12:]] == list(range(162, 162 + 188))
    s = pacer.stats()
    assert s.skipped_ticks == 150
    assert s.deadline_misses == 150
    assert s.overruns == 1  # tick 10's work was longer than a period
    assert s.behind_ticks == 0
    assert s.longest_stall_ms == pytest.approx(151.0)  # wake 10 -> wake 161
    assert s.catch_up == "skip"


def test_work_stall_burst_runs_missed_ticks_back_to_back() -> None:
    pacer, ticks = run_with_work_stall("burst")
    assert [t.index for t in ticks] == list(range(200))
    burst = [t for t in ticks if t.behind]
    assert [t.index for t in burst] == list(range(11, 161))  # 150 back-to-back ticks
    assert all(t.wake_ns == burst[0].wake_ns for t in burst)  # no sleep in between
    assert [t.lateness_ns for t in burst] == [(160 - j) * P + 300 * US for j in range(11, 161)]
    assert not ticks[161].behind and ticks[161].lateness_ns == 0
    s = pacer.stats()
    assert s.skipped_ticks == 0
    assert s.deadline_misses == 149  # tick 160 is 0.3 ms late, under the 0.5 ms threshold
    assert s.overruns == 1
    assert s.behind_ticks == 150
    assert s.lateness_max_us == pytest.approx(149_300.0)
    assert s.longest_stall_ms == pytest.approx(150.3)


@pytest.mark.parametrize("catch_up, misses, skipped", [("skip", 151, 150), ("burst", 150, 0)])
def test_stall_inside_sleep_is_reported_as_lateness(catch_up: str, misses: int, skipped: int) -> None:
    n = {"calls": 0}

    def over() -> int:
        n["calls"] += 1
        return 150 * MS + 300 * US if n["calls"] == 11 else 0  # the sleep before tick 11

    clock = FakeClock(oversleep=over)
    pacer = fake_pacer(clock, catch_up=catch_up)
    ticks = [pacer.wait_next() for _ in range(300)]
    assert ticks[11].index == 11 and ticks[11].lateness_ns == 150 * MS + 300 * US
    assert ticks[11].missed
    s = pacer.stats()
    assert (s.deadline_misses, s.skipped_ticks, s.overruns) == (misses, skipped, 0)
    assert s.lateness_max_us == pytest.approx(150_300.0)


def test_skip_resumes_on_a_deadline_that_is_exactly_now() -> None:
    clock = FakeClock()
    pacer = fake_pacer(clock, catch_up="skip")
    pacer.wait_next()
    clock.work(150 * P)  # entry lands exactly on deadline 150: it is not missed yet
    t = pacer.wait_next()
    assert (t.index, t.skipped, t.lateness_ns, t.behind) == (150, 149, 0, False)
    assert clock.sleeps == []


def test_late_by_less_than_a_period_runs_at_once_even_under_skip() -> None:
    clock = FakeClock()
    pacer = fake_pacer(clock, catch_up="skip")
    pacer.wait_next()
    clock.work(P + 400 * US)  # tick 1 will be 400 us late at entry: not more than a period
    t1 = pacer.wait_next()
    assert (t1.index, t1.behind, t1.skipped, t1.lateness_ns) == (1, True, 0, 400 * US)
    assert pacer.stats().overruns == 1


def test_custom_miss_threshold() -> None:
    it = iter([50 * US, 150 * US, 250 * US])
    clock = FakeClock(oversleep=lambda: next(it))
    pacer = fake_pacer(clock, miss_threshold_s=100e-6)
    pacer.start()
    pacer.wait_next()
    for _ in range(3):
        pacer.wait_next()
    assert pacer.stats().deadline_misses == 2


# --- overruns ------------------------------------------------------------------------------


def test_overrun_marked_by_tick_done_and_inferred_by_next_wait() -> None:
    clock = FakeClock()
    pacer = fake_pacer(clock, catch_up="burst")
    pacer.wait_next()
    clock.work(P - 1)
    pacer.tick_done()  # just under a period: no overrun
    pacer.wait_next()
    clock.work(P + 1)
    pacer.tick_done()  # marked: overrun
    clock.work(5 * P)  # time after tick_done() is not the tick's work
    pacer.tick_done()  # a second mark for the same tick is ignored
    assert pacer.stats().overruns == 1
    pacer.wait_next()
    clock.work(2 * P)  # not marked: the next wait_next() infers it
    pacer.wait_next()
    assert pacer.stats().overruns == 2


# --- lockstep and factory -------------------------------------------------------------------


def test_lockstep_advances_exactly_one_period_per_tick() -> None:
    pacer = LockstepPacer(0.001, start_ns=5_000)
    ticks = [pacer.wait_next() for _ in range(1_000)]
    assert [t.deadline_ns for t in ticks] == [5_000 + k * P for k in range(1_000)]
    assert all(t.lateness_ns == 0 and t.wake_ns == t.deadline_ns and not t.missed for t in ticks)
    assert pacer.now_ns == 5_000 + 999 * P
    pacer.tick_done()
    s = pacer.stats()
    assert (s.ticks, s.mode, s.catch_up, s.deadline_misses, s.lateness_max_us) == (1_000, "lockstep", "none", 0, 0.0)
    assert set(s.as_dict()) == STATS_KEYS
    assert "lockstep" in s.summary() and "1000 ticks" in s.summary()


def test_as_dict_keys_and_summary() -> None:
    pacer, _ = run_with_work_stall("skip")
    s = pacer.stats()
    d = s.as_dict()
    assert set(d) == STATS_KEYS
    assert d["skipped_ticks"] == 150 and d["catch_up"] == "skip" and d["mode"] == "realtime"
    json.dumps(d)
    line = s.summary()
    assert "\n" not in line and "150 skipped" in line and "1 overruns" in line


def test_factory_modes_and_errors() -> None:
    assert isinstance(make_pacer("realtime", 0.001, catch_up="burst"), RealtimePacer)
    # A runner may pass realtime options whatever the mode; lockstep ignores them.
    lp = make_pacer("lockstep", 0.001, spin_tail_s=1e-4, catch_up="skip")
    assert isinstance(lp, LockstepPacer)
    with pytest.raises(ValueError, match="realtime.*lockstep"):
        make_pacer("rt", 0.001)
    with pytest.raises(TypeError):
        make_pacer("lockstep", 0.001, bogus=1)
    with pytest.raises(ValueError, match="skip.*burst"):
        make_pacer("realtime", 0.001, catch_up="drop")
    for bad in (0.0, -0.001, 1e-12):
        with pytest.raises(ValueError):
            make_pacer("realtime", bad)
        with pytest.raises(ValueError):
            make_pacer("lockstep", bad)
    with pytest.raises(ValueError):
        make_pacer("realtime", 0.001, spin_tail_s=-1.0)


def test_both_pacers_satisfy_the_node_interface() -> None:
    def node_loop(p: pacing.Pacer, n: int) -> PacingStats:
        for _ in range(n):
            p.wait_next()
            p.tick_done()
        return p.stats()

    clock = FakeClock()
    for p in (fake_pacer(clock), LockstepPacer(0.001)):
        assert node_loop(p, 25).ticks == 25


def test_real_clock_smoke_structure_only() -> None:
    pacer = RealtimePacer(0.001)
    ticks = [pacer.wait_next() for _ in range(20)]
    s = pacer.stats()
    assert s.ticks == 20
    # Indices only move forward; any gap is accounted for as skipped ticks.
    assert ticks[-1].index == 19 + s.skipped_ticks
    assert all(t.deadline_ns == pacer.t0_ns + t.index * pacer.period_ns for t in ticks)
    assert all(t.lateness_ns >= 0 for t in ticks)


# --- configure_realtime ---------------------------------------------------------------------


def test_configure_realtime_reports_eperm_without_raising(monkeypatch: pytest.MonkeyPatch) -> None:
    def deny(*_a: object) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", deny)
    rep = configure_realtime(priority=80, timer_slack_ns=None)
    fifo = rep.step("sched_fifo")
    assert fifo.requested and not fifo.ok
    assert "SCHED_FIFO not permitted (EPERM)" in fifo.detail and "CAP_SYS_NICE" in fifo.detail
    assert "rtprio" in fifo.detail
    assert not rep.ok
    assert any("sched_fifo: FAILED" in line for line in rep.lines())


def test_configure_realtime_reports_affinity_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    def bad(*_a: object) -> None:
        raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(os, "sched_setaffinity", bad)
    rep = configure_realtime(cpus={63}, timer_slack_ns=None)
    aff = rep.step("affinity")
    assert not aff.ok and "EINVAL" in aff.detail and "[63]" in aff.detail


@dataclass
class FailingLibc:
    err: int

    def _fail(self, *_a: object) -> int:
        ctypes.set_errno(self.err)
        return -1

    prctl = mlockall = _fail


@pytest.mark.parametrize("err, text", [(errno.ENOMEM, "RLIMIT_MEMLOCK"), (errno.EPERM, "CAP_IPC_LOCK")])
def test_configure_realtime_reports_libc_failures(monkeypatch: pytest.MonkeyPatch, err: int, text: str) -> None:
    monkeypatch.setattr(pacing, "_libc", lambda: FailingLibc(err))
    rep = configure_realtime(timer_slack_ns=1, lock_memory=True)
    assert not rep.step("timer_slack").ok and errno.errorcode[err] in rep.step("timer_slack").detail
    lock = rep.step("mlockall")
    assert not lock.ok and text in lock.detail


def test_configure_realtime_nothing_requested() -> None:
    rep = configure_realtime(timer_slack_ns=None)
    assert rep.ok and not any(s.requested for s in rep.steps)
    assert [s.name for s in rep.steps] == ["sched_fifo", "affinity", "timer_slack", "mlockall"]
    assert all("skipped" in line for line in rep.lines())


def test_configure_realtime_bad_arguments_raise() -> None:
    with pytest.raises(ValueError):
        configure_realtime(priority=1000, timer_slack_ns=None)
    with pytest.raises(ValueError):
        configure_realtime(cpus=set(), timer_slack_ns=None)
    with pytest.raises(ValueError):
        configure_realtime(timer_slack_ns=0)


def test_configure_realtime_for_real_in_a_subprocess() -> None:
    # A child process, so SCHED_FIFO and mlockall do not leak into the test runner.
    cpu = min(os.sched_getaffinity(0))
    code = f"""
import json, os, ctypes
from hil.nodes import configure_realtime
rep = configure_realtime(priority=1, cpus={{{cpu}}}, timer_slack_ns=1, lock_memory=True)
slack = ctypes.CDLL(None).prctl(30, 0, 0, 0, 0)
print(json.dumps({{"report": rep.as_dict(), "lines": rep.lines(), "policy": os.sched_getscheduler(0),
                  "fifo": os.SCHED_FIFO, "affinity": sorted(os.sched_getaffinity(0)), "slack": slack}}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    got = json.loads(out.stdout)
    rep = got["report"]
    assert set(rep) == {"sched_fifo", "affinity", "timer_slack", "mlockall"}
    assert all(step["requested"] and isinstance(step["ok"], bool) for step in rep.values())
    assert len(got["lines"]) == 4
    # Whatever was reported as applied must really be in effect.
    if rep["sched_fifo"]["ok"]:
        assert got["policy"] == got["fifo"]
    if rep["affinity"]["ok"]:
        assert got["affinity"] == [cpu]
    if rep["timer_slack"]["ok"]:
        # Linux gives SCHED_FIFO/RR tasks zero slack whatever prctl asked for.
        assert got["slack"] in ((0, 1) if rep["sched_fifo"]["ok"] else (1,))
