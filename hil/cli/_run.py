"""`hil run`: test plans run, their verdicts printed (or --json, --junit), their MCAP logs written.

--jobs N runs the controllers of a plan and the plans given in parallel processes
(hil.plans.run_plans): the results print in the serial order, with the same verdicts and status.

Exit status: 0 every run passed, 1 an assertion failed (or a run ended in error), 2 invalid
input or a run could not start, 3 nothing failed but something could not be judged (verdict
"inconclusive"), 130 interrupted (the log is finalised, the verdict says "aborted").
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from contextlib import closing
from dataclasses import replace
from pathlib import Path
from typing import Any

from hil.errors import UsageError

from . import _args
from ._interrupt import stop_on_signals

EXPORT_FORMATS = ("candump", "asc", "blf", "csv", "savvycan")  # hil.logs._export.FORMATS (imported lazily there: python-can io)
LOG_LEVELS = ("frames", "default", "full")  # hil.logs LOG_LEVELS (lazily imported likewise)


def add_subparser(subparsers: Any) -> None:
    r = subparsers.add_parser("run", help="run test plans: plant and controller over CAN, assertions, verdict, MCAP log")
    r.add_argument("plans", nargs="*", metavar="PLAN",
                   help="YAML plan files or folders (default: test_plans/return_to_center.yaml)")
    _args.add_bus(r, _args.PLAN_BUS)
    _args.add_dbc(r)
    r.add_argument("--controller", help="run only this controller (or another one on the plan's scenario)")
    _args.add_plan_runs(r)
    r.add_argument("--log-level", choices=LOG_LEVELS, default="default",
                   help="frames: frames, ledger, events; default: also decoded signals, the plant truth every 10 ms, "
                   "the ECU's internals; full: the truth every period (docs/logs.md)")
    r.add_argument("--also", action="append", default=[], choices=EXPORT_FORMATS,
                   help="also write the frames in this format next to the MCAP log")
    r.add_argument("--junit", metavar="FILE", help="write a JUnit XML report")
    _args.add_jobs(r)
    _args.add_live(r)
    r.set_defaults(func=cmd_run, polls_stop=True)


class _Progress:
    """A one-line progress bar on stderr, only on a terminal and for runs longer than a few seconds."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.shown = False

    def __call__(self, label: str, t: float, duration: float) -> None:
        if not self.enabled or time.monotonic() - self.t0 < 2.0:
            return
        frac = min(max(t / duration, 0.0), 1.0) if duration > 0 else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r  {label:<14} [{bar:<30}] {100 * frac:5.1f} %  {t:8.1f} / {duration:g} s")
        sys.stderr.flush()
        self.shown = True

    def done(self) -> None:
        if self.shown:
            sys.stderr.write("\r" + " " * 78 + "\r")
            sys.stderr.flush()
            self.shown = False
        self.t0 = time.monotonic()


def _saying_once(line: str, progress: _Progress) -> Callable[[str, float, float], None]:
    """`progress`, which first puts `line` on stderr (stdout is the runs'), once: after the first
    period of the plan's first run, so that a run that cannot start leaves its error the only line."""
    said: list[str] = []

    def call(label: str, t: float, duration: float) -> None:
        if not said:
            said.append(line)
            print(line, file=sys.stderr, flush=True)
        progress(label, t, duration)

    return call


def cmd_run(args: argparse.Namespace) -> int:
    from hil.plans import RunOptions, format_table, run_plans

    bus_kwargs = _args.bus_kwargs(args)  # first: a plan taken for one is named before plans are looked for
    paths = args.plans or [str(_args.DEFAULT_PLAN_DIR / "return_to_center.yaml")]
    contract = _args.contract_from(args) if args.dbc or args.map else None  # else each plan's own
    plans = _args.load_plans_from(paths, contract)
    progress = _Progress(not args.quiet and not args.json)
    opts = RunOptions(interface=args.interface, channel=args.channel, bitrate=args.bitrate,
                      bus_kwargs=bus_kwargs, controller=args.controller, log_dir=None if args.no_log else Path(args.log_dir),
                      also=tuple(args.also), progress=progress, timeout_s=args.timeout, log_level=args.log_level)
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError(f"--timeout must be > 0 s, got {args.timeout}")
    if args.live is not None and args.no_log:
        raise UsageError("--live serves the channels the log writes: drop --no-log")
    # every plan's bus (flag > plan > python-can's configuration > a virtual bus) before any run:
    # a misspelt interface is one line naming its source, and no log is begun
    buses = [_args.plan_bus(args, bus_kwargs, plan) for plan in plans]
    jobs = _args.plan_jobs(args, plans, buses)
    # Ctrl-C and SIGTERM set a flag the loop polls every period: the run ends "aborted" with
    # its log closed, even when the signal lands inside a C callback (see hil.cli._interrupt)
    results = []
    interrupted = False
    started = time.time()  # the JUnit suite's timestamp and time
    with _args.live_view(args, "run") as live, stop_on_signals() as stop:
        opts.live = live  # one view for every run of the command: each run's log advertises its channels again
        items = [(plan, replace(opts, progress=_saying_once(f"hil run: {plan.name}: {bus.describe()}", progress),
                                **bus.options())) for plan, bus in zip(plans, buses)]
        # none begins after a Ctrl-C; with --jobs the later ones may run already: closing stops them
        with closing(run_plans(items, jobs, contract=contract, stop=stop.is_set)) as each:
            for res in each:
                progress.done()
                results.append(res)
                for out in res.runs:
                    if args.json:
                        print(json.dumps(out.as_json()), flush=True)
                    else:
                        _print_run(out, format_table)
                if any(o.verdict == "aborted" for o in res.runs):
                    interrupted = True
                    break
        interrupted = interrupted or stop.is_set()
    if args.junit:
        _write_junit(Path(args.junit), results, started)
    runs = [o for r in results for o in r.runs]
    if not args.json:
        print(_summary(runs))
    if interrupted:
        return 130
    return exit_status([o.verdict for o in runs if not o.reference])


def exit_status(verdicts: list[str]) -> int:
    """0 every run passed; 1 one failed or ended in error; 3 none failed but one (or the whole
    selection) could not be judged (docs/test_plans.md)."""
    if any(v in ("fail", "error") for v in verdicts):
        return 1
    if not verdicts or any(v != "pass" for v in verdicts):
        return 3
    return 0


def _print_run(out: Any, format_table: Any) -> None:
    ref = "  [reference for the comparisons: not in the exit status]" if out.reference else ""
    print(f"== {out.plan} / {out.controller}: {out.verdict.upper()}  "
          f"(simulated {out.sim_time_s:.3f} s in {out.wall_time_s:.2f} s wall){ref}")
    if out.error:
        print(f"   run error: {out.error}")
    if out.results:
        print(format_table(out.results))
    if out.ledger is not None:
        L = out.ledger
        m = out.metrics
        print(f"   u_dc max {m.get('u_dc_max', math.nan):.3f} V, min {m.get('u_dc_min', math.nan):.3f} V;  "
              f"frames tx {int(m.get('frames_tx', 0))} rx {int(m.get('frames_rx', 0))}, "
              f"E2E errors {int(m.get('e2e_errors', 0))}")
        print("   energy ledger (J): "
              f"E_SAT_ava {L.E_SAT_ava:.4f}  E_rec_gross {L.E_rec_gross:.4f}  E_rec_net {L.E_rec_net:.4f}  "
              f"E_R {L.E_R:.4f}  E_cu {L.E_cu:.4f}  E_Fe {L.E_Fe:.4f}  E_inv {L.E_inv:.4f}  "
              f"E_mech {L.E_mech:.4f}  E_bat {L.E_bat:.4f}  dE_C {L.dE_C:.4f}  "
              f"eta_rec {L.eta_rec:.1f} %  eta_steer {L.eta_steer:.1f} %  residual {L.residual:.2e}")
    if out.log:
        print(f"   log: {out.log}")
    print()


def _summary(runs: list[Any]) -> str:
    peaks = [o.peak_rss_mb for o in runs if o.peak_rss_mb is not None]  # the references ran too
    memory = f"; peak memory {max(peaks):.0f} MiB in one process" if peaks else ""
    runs = [o for o in runs if not o.reference]  # the references' verdicts are shown above theirs
    n_pass = sum(o.verdict == "pass" for o in runs)
    others = [f"{o.plan}/{o.controller}: {o.verdict}" for o in runs if o.verdict != "pass"]
    tail = f"; not passed: {', '.join(others)}" if others else ""
    return f"{n_pass} of {len(runs)} runs passed{memory}{tail}"


def _write_junit(path: Path, results: list[Any], started: float) -> None:
    """pytest's --junitxml for the same plans, as the plugin's items give it: one suite named
    "pytest" (its junit_suite_name default), a testcase per run of a controller the selection chose
    (--controller's references are not selected, as pytest -k leaves them out), classname the plan's
    path from the working directory with "." for "/" (pytest's from its rootdir), name the
    controller's label, time its run, hil.plans.run_properties as <properties>."""
    import os
    import platform
    import xml.etree.ElementTree as ET
    from datetime import datetime, timezone

    from hil.plans import format_table, run_properties

    runs = [(res.plan, o) for res in results for o in res.runs if not o.reference]
    failures = sum(o.verdict == "fail" for _, o in runs)
    errors = sum(o.verdict not in ("pass", "fail") for _, o in runs)
    root = ET.Element("testsuites", name="pytest tests")
    suite = ET.SubElement(root, "testsuite", name="pytest", errors=str(errors), failures=str(failures), skipped="0",
                          tests=str(len(runs)), time=f"{time.time() - started:.3f}",
                          timestamp=datetime.fromtimestamp(started, timezone.utc).astimezone().isoformat(),
                          hostname=platform.node())
    for plan, o in runs:
        case = ET.SubElement(suite, "testcase", classname=os.path.relpath(plan.path).replace(os.sep, "."),
                             name=o.controller, time=f"{o.wall_time_s:.3f}")
        props = ET.SubElement(case, "properties")
        for name, value in run_properties(o):
            ET.SubElement(props, "property", name=name, value=value)
        if o.verdict == "fail":
            failed = [r.name for r in o.results if not r.passed]
            el = ET.SubElement(case, "failure", message="; ".join(failed)[:500])
            el.text = format_table(o.results)
        elif o.verdict == "inconclusive":
            unjudged = [f"{r.name}: {r.detail}" for r in o.results if r.status == "inconclusive"]
            el = ET.SubElement(case, "error", message=("inconclusive: " + "; ".join(unjudged or
                                                                                  ["no assertion applies"]))[:500])
            el.text = format_table(o.results) if o.results else "no assertion was evaluated"
        elif o.verdict in ("error", "aborted"):
            el = ET.SubElement(case, "error", message=o.error or o.verdict)
            el.text = format_table(o.results) if o.results else (o.error or "")
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
