"""Measure wake-up lateness of RealtimePacer on this machine.

    python bench/realtime_jitter.py [--seconds 60] [--rate 1000] [--spin-tail-us 0] [--fifo [PRIO]]

Prints configure_realtime's report, the pacing summary, and as its last line exactly:
    lateness_p50_us=<v> lateness_p99_us=<v> lateness_max_us=<v> deadline_misses=<n> ticks=<n>
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from hil.nodes import CATCH_UP_POLICIES, RealtimePacer, configure_realtime  # noqa: E402


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="run length (default 60)")
    ap.add_argument("--rate", type=float, default=1000.0, help="tick rate in Hz (default 1000)")
    ap.add_argument("--spin-tail-us", type=float, default=0.0, help="busy-wait this long before each deadline")
    ap.add_argument(
        "--fifo", type=int, nargs="?", const=80, default=None, metavar="PRIO",
        help="request SCHED_FIFO (priority PRIO, 80 if omitted)",
    )
    ap.add_argument("--cpu", type=int, action="append", default=None, help="pin to this CPU (repeatable)")
    ap.add_argument("--mlock", action="store_true", help="mlockall(MCL_CURRENT|MCL_FUTURE)")
    ap.add_argument("--catch-up", choices=CATCH_UP_POLICIES, default="skip")
    ap.add_argument("--work-us", type=float, default=0.0, help="busy work per tick, to emulate a node")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.rate <= 0:
        ap.error("--seconds and --rate must be > 0")
    return args


def busy(ns: int) -> None:
    end = time.monotonic_ns() + ns
    while time.monotonic_ns() < end:
        pass


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    report = configure_realtime(
        priority=args.fifo,
        cpus=set(args.cpu) if args.cpu else None,
        timer_slack_ns=1,
        lock_memory=args.mlock,
    )
    for line in report.lines():
        print(line)
    pacer = RealtimePacer(1.0 / args.rate, spin_tail_s=args.spin_tail_us * 1e-6, catch_up=args.catch_up)
    n_ticks = round(args.seconds * args.rate)
    work_ns = round(args.work_us * 1e3)
    print(
        f"pacing {n_ticks} ticks at {args.rate:g} Hz, spin tail {args.spin_tail_us:g} us, "
        f"catch_up={args.catch_up}, work {args.work_us:g} us/tick",
        flush=True,
    )
    # Stop on schedule time, not tick count: under "skip" a stall drops ticks.
    end_index = n_ticks - 1
    while True:
        tick = pacer.wait_next()
        if work_ns:
            busy(work_ns)
        pacer.tick_done()
        if tick.index >= end_index:
            break
    s = pacer.stats()
    print(s.summary())
    print(
        f"lateness_p50_us={s.lateness_p50_us:.1f} lateness_p99_us={s.lateness_p99_us:.1f} "
        f"lateness_max_us={s.lateness_max_us:.1f} deadline_misses={s.deadline_misses} ticks={s.ticks}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
