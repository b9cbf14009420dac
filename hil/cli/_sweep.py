"""`hil sweep`: one test plan at several values of one or more of its keys, in parallel
(the sweep itself: hil.plans._sweep).

    hil sweep test_plans/paper/fig9_self_alignment_30kmh.yaml --param speed=10,20,30,40 km/h
    hil sweep PLAN --param plant.overrides.bus.C_dc=2200,4700 uF --param seed=1,2 --jobs 2 --json

Exit status as `hil run`'s: 0 every run passed, 1 a run failed or ended in error, 2 bad input, 3 a run
was inconclusive (none failed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from hil.errors import UsageError

from ._run import exit_status


def add_subparser(subparsers: Any) -> None:
    s = subparsers.add_parser("sweep", help="run a plan at several values of its keys, in parallel on the local cores")
    s.add_argument("plan", metavar="PLAN", help="a YAML test plan")
    s.add_argument("--param", action="append", nargs="+", default=[], metavar="KEY=V1,V2,...", required=True,
                   help="a plan key and its values, e.g. speed=10,20,30,40 km/h or plant.overrides.bus.C_dc=2200,4700 uF; "
                        "(quotes optional); repeat for every combination")
    s.add_argument("--jobs", type=int, default=None, help="parallel runs (default: the usable cores)")
    s.add_argument("--controller", help="run only this controller of the plan")
    s.add_argument("--log-dir", default=None, help="write MCAP logs here (default: no logs)")
    s.add_argument("--json", action="store_true", help="one JSON object per run: the run's fields plus 'params'")
    s.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from hil.plans import format_sweep, parse_param, sweep

    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    params = [parse_param(" ".join(p)) for p in args.param]  # '--param speed=10,20 km/h' unquoted
    t0 = time.perf_counter()
    points = sweep(args.plan, params, jobs=args.jobs, log_dir=args.log_dir, controller=args.controller)
    wall = time.perf_counter() - t0
    if args.json:
        for pt in points:
            for r in pt.runs:
                print(json.dumps({"params": pt.values, **r}), flush=True)
    else:
        print(format_sweep(points))
        failed = [f"{pt.plan}/{r['controller']}" for pt in points for r in pt.runs if r["verdict"] != "pass"]
        n = sum(len(pt.runs) for pt in points)
        tail = f"; not passed: {', '.join(failed)}" if failed else ""
        print(f"{n - len(failed)} of {n} runs passed in {wall:.1f} s wall{tail}", file=sys.stderr)
    return exit_status([r["verdict"] for pt in points for r in pt.runs])
