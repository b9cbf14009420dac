"""`hil doctor`: can this machine run a realtime plan at a given rate, on a given bus?

Four checks, each one line, then a verdict:

1. bus: the bus opens (python-can configuration fills what --interface/--channel leave out);
2. realtime: what configure_realtime may do here (SCHED_FIFO, mlockall, timer slack), probed in a
   throw-away thread so the measurement below runs as a node would without --fifo; with
   --fifo/--cpu, applied to the measurement instead (as `hil plant --fifo P --cpu N`);
3. pacing: the wake-up lateness of hil.nodes._pacing.RealtimePacer at --rate for --seconds (like
   cyclictest: p50/p99/max, deadline misses, skipped ticks, longest stall between two wakes);
4. ecu: if an ECU answers on the bus, the round trip PlantFast -> EcuCommand with SeqEcho = the
   probe's counter (32 probes, a multiple of 16 so an ECU in lockstep expects counter 0 next).
   Skipped when a plant is already talking on the bus: a second plant would disturb the run.

Verdict (docs/bench.md): a realtime plan at period T is trusted when the bus opened, the lateness
p99 < 20 % of T, the worst lateness < T (no stall longer than a period, no skipped tick) and, if an
ECU answered, its worst round trip < T/2. Otherwise: use --pacing lockstep. Exit 0 trusted, 1 not,
2 bad arguments. The sample is short; a trusted verdict says nothing about rare stalls beyond it.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import statistics
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from hil.errors import UsageError

from . import _args

P99_LIMIT = 0.2  # of the period
RTT_LIMIT = 0.5  # of the period
N_PROBES = 32  # a multiple of 16: the ECU's E2E receiver expects counter 0 afterwards
PROBE_TIMEOUT_S = 0.25
LISTEN_S = 0.3  # quiet time before probing: is a plant already on the bus?


@dataclass
class Rtt:
    """Round trips to an answering ECU. `answered` 0: nobody answered (not an error)."""

    sent: int = 0
    answered: int = 0
    samples_ms: list[float] = field(default_factory=list)
    skipped: str | None = None  # why no probe was sent
    timeout_s: float = PROBE_TIMEOUT_S  # per probe
    tick: str = "PlantFast"  # the contract's tick and command messages, as the lines name them
    command: str = "EcuCommand"

    @property
    def max_ms(self) -> float:
        return max(self.samples_ms) if self.samples_ms else math.nan

    def line(self) -> str:
        if self.skipped:
            return f"not probed: {self.skipped}"
        if not self.answered:
            return f"no answering ECU (no {self.command} within {self.timeout_s * 1e3:.0f} ms of a {self.tick})"
        s = sorted(self.samples_ms)
        return (f"round trip {self.tick} -> {self.command} over {self.answered}/{self.sent} probes: "
                f"min {s[0]:.3f} ms, p50 {statistics.median(s):.3f} ms, max {s[-1]:.3f} ms")


@dataclass
class Verdict:
    trusted: bool
    reasons: list[str]  # why not (empty when trusted)
    passed: list[str]  # criteria met


def verdict(rate_hz: float, bus_ok: bool, pacing: Any, rtt: Rtt | None) -> Verdict:
    """The criteria of the module docstring. `pacing` is a hil.nodes._pacing.PacingStats."""
    period_us = 1e6 / rate_hz
    bad, good = [], []
    if bus_ok:
        good.append("bus opens")
    else:
        bad.append("the bus does not open")
    p99, worst = pacing.lateness_p99_us, pacing.lateness_max_us
    limit = P99_LIMIT * period_us
    (good if p99 < limit else bad).append(
        f"lateness p99 {p99:.0f} us {'<' if p99 < limit else '>='} {limit:.0f} us (20 % of the period)")
    if worst < period_us and pacing.skipped_ticks == 0:
        good.append(f"worst lateness {worst:.0f} us < one period")
    else:
        bad.append(f"a stall of {worst / 1e3:.1f} ms ({pacing.skipped_ticks} ticks skipped, longest gap "
                   f"{pacing.longest_stall_ms:.1f} ms) exceeds one period ({period_us / 1e3:g} ms)")
    if rtt is not None and rtt.answered:
        lim_ms = RTT_LIMIT * period_us / 1e3
        ok = rtt.max_ms < lim_ms and rtt.answered == rtt.sent
        (good if ok else bad).append(
            f"ECU round trip max {rtt.max_ms:.3f} ms {'<' if ok else '>='} {lim_ms:.3f} ms (half a period)"
            + ("" if rtt.answered == rtt.sent else f", {rtt.sent - rtt.answered} probes unanswered"))
    return Verdict(not bad, bad, good)


# ------------------------------------------------------------------------------------ checks


def probe_realtime(priority: int = 80) -> list[str]:
    """configure_realtime's report for SCHED_FIFO + mlockall + 1 ns timer slack, tried in a thread
    that then ends (scheduling policy and slack are per thread; memory is unlocked again)."""
    from hil.nodes import configure_realtime

    out: list[str] = []

    def probe() -> None:
        try:
            rep = configure_realtime(priority=priority, timer_slack_ns=1, lock_memory=True)
            out.extend(rep.lines())
            if rep.step("mlockall").ok:
                ctypes.CDLL(None).munlockall()
        except (ValueError, OSError) as e:
            out.append(f"realtime probe failed: {e}")

    t = threading.Thread(target=probe, name="hil-doctor-rt-probe")
    t.start()
    t.join()
    return out


def measure_lateness(rate_hz: float, seconds: float) -> Any:
    """RealtimePacer at rate_hz for `seconds` of schedule, no work per tick (hil.nodes._pacing defaults,
    as a node uses them); returns PacingStats."""
    from hil.nodes import RealtimePacer

    pacer = RealtimePacer(1.0 / rate_hz)
    last = max(1, round(seconds * rate_hz)) - 1
    while True:  # on schedule time, not tick count: under "skip" a stall drops ticks
        tick = pacer.wait_next()
        pacer.tick_done()
        if tick.index >= last:
            return pacer.stats()


def measure_rtt(bus: Any, contract: Any, n: int = N_PROBES, timeout_s: float = PROBE_TIMEOUT_S,
                listen_s: float = LISTEN_S) -> Rtt:
    """Send tick probes (PlantFast by default, counters 0..n-1) and time each command that
    answers one (by its echo of the counter, or the first after it where the map pairs by order)."""
    import can

    from hil.contract import Codec

    codec = Codec(contract)
    tick, cmd = contract.role("tick"), contract.role("command")
    tick_codec, cmd_codec = codec.messages[tick.name], codec.messages[cmd.name]
    mod = tick.protection.modulus or 1
    echo = cmd.binding("seq_echo") if cmd.pairing == "echo" else None

    def frame(spec: Any, data: bytes) -> Any:
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=spec.is_extended, is_fd=spec.is_fd,
                           bitrate_switch=spec.is_fd, data=data)

    end = time.monotonic() + listen_s
    while (left := end - time.monotonic()) > 0:  # is somebody else the plant?
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == tick.frame_id and msg.is_extended_id == tick.is_extended:
            return Rtt(skipped=f"a plant is already sending {tick.name} on this bus", tick=tick.name, command=cmd.name)
    res = Rtt(timeout_s=timeout_s, tick=tick.name, command=cmd.name)
    # the plant's other frames first, as a plant's tick 0, so the ECU holds sane slow values
    for spec in contract.sent_by("plant"):
        if spec.role != "tick":
            tick0 = spec.signal_values({"plant_state": 0, "vehicle_speed": 0.0})
            bus.send(frame(spec, codec.messages[spec.name].encode(tick0)))
    for k in range(n):
        data = tick_codec.encode(tick.signal_values({"plant_state": 0, "bus_voltage": 12.0}), counter=k % mod)
        t0 = time.perf_counter()
        bus.send(frame(tick, data))
        res.sent += 1
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = bus.recv(left)
            if msg is None:
                break
            d = bytes(msg.data)
            if (msg.arbitration_id != cmd.frame_id or msg.is_extended_id != cmd.is_extended or len(d) != cmd.dlc
                    or not cmd.protection.crc_ok(d)):
                continue
            if echo is None or round(cmd_codec.decode_values(d)[echo.signal] / echo.factor) == k % mod:
                res.samples_ms.append((time.perf_counter() - t0) * 1e3)
                res.answered += 1
                break
        if res.answered == 0:
            break  # nobody answers the first probe: do not wait n timeouts
    return res


# ------------------------------------------------------------------------------------ command


def cmd_doctor(args: argparse.Namespace) -> int:
    from hil.contract import BusError

    if not args.rate > 0 or not args.seconds > 0 or not args.probe_timeout > 0:
        raise UsageError(f"--rate, --seconds and --probe-timeout must be > 0, got {args.rate}, "
                         f"{args.seconds} and {args.probe_timeout}")
    period_ms = 1e3 / args.rate
    print(f"hil doctor: realtime pacing at {args.rate:g} Hz ({period_ms:g} ms), {args.seconds:g} s sample")
    contract = _args.contract_from(args)
    bus = None
    try:
        bus = _args.open_bus_from(args, contract)
        print(f"bus       ok: {bus.channel_info}")
    except BusError as e:  # not an error here: a finding
        print(f"bus       FAILED: {e}")
    try:
        stats, rtt = _measure(args, bus, contract)
    finally:
        if bus is not None:
            bus.shutdown()
    v = verdict(args.rate, bus is not None, stats, rtt)
    for line in v.passed:
        print(f"  ok      {line}")
    for line in v.reasons:
        print(f"  NOT OK  {line}")
    if v.trusted:
        print(f"verdict   TRUSTED: a realtime plan at {args.rate:g} Hz can be trusted here (within this sample)")
        return 0
    print(f"verdict   NOT TRUSTED: a realtime plan at {args.rate:g} Hz cannot be trusted here; "
          f"use --pacing lockstep (docs/bench.md)")
    return 1


def _measure(args: argparse.Namespace, bus: Any, contract: Any) -> tuple[Any, Rtt | None]:
    """Checks 2 to 4, each printed as it ends: realtime, pacing, and the ECU if the bus opened."""
    report = _args.apply_realtime(args)  # measure as `hil plant --fifo P --cpu N` would run
    # without --fifo/--cpu: may it? the sample below runs as a node without them
    lines = probe_realtime() if report is None else report.lines()
    for line in lines:
        if ": skipped:" not in line:  # steps nobody asked for
            print(f"realtime  {line.removeprefix('realtime ')}")
    stats = measure_lateness(args.rate, args.seconds)
    print(f"pacing    {stats.summary()}")
    if bus is None:
        return stats, None
    rtt = measure_rtt(bus, contract, timeout_s=args.probe_timeout)
    print(f"ecu       {rtt.line()}")
    return stats, rtt


def add_subparser(subparsers: Any) -> None:
    d = subparsers.add_parser("doctor", help="check bus, host timing and ECU round trip for a realtime plan")
    _args.add_bus(d)
    _args.add_dbc(d)
    d.add_argument("--rate", type=float, default=1000.0, help="tick rate of the plan, Hz (default 1000)")
    d.add_argument("--seconds", type=float, default=5.0, help="length of the lateness sample (default 5)")
    _args.add_realtime(d, fifo_help="measure under SCHED_FIFO PRIO, as hil plant --fifo (default: only test "
                                    "whether priority 80 would be allowed)",
                       cpu_help="measure pinned to CPU N, as hil plant --cpu")
    d.add_argument("--probe-timeout", type=float, default=PROBE_TIMEOUT_S, metavar="S",
                   help=f"wait this long for each EcuCommand (default {PROBE_TIMEOUT_S:g})")
    d.set_defaults(func=cmd_doctor)
