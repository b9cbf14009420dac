"""`hil sweep`: one test plan at many points (a grid of values of its keys, or a Monte Carlo /
Latin-hypercube sample), on the local process pool or Dask, kept in a results folder that a
second run of the same sweep resumes (the sweep itself: hil.plans._sweep; docs/sweeps.md).

    hil sweep test_plans/paper/fig9_self_alignment_30kmh.yaml --param speed=10,20,30,40 km/h
    hil sweep PLAN --param plant.overrides.bus.C_dc=2200,4700 uF --param seed=1,2 --jobs 2 --json
    hil sweep PLAN --param plant.overrides.bus.C_dc=uniform:3760,5640 uF --samples 200 --lhs --seed 1 \\
        --engine dask --out sweeps/cdc

Exit status as `hil run`'s: 0 every run passed, 1 a run failed or ended in error, 2 bad input, 3 a run
was inconclusive (none failed), 130 interrupted (the journal and the Parquet file are whole).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from hil.errors import UsageError

from ._interrupt import stop_on_signals
from ._run import exit_status


def add_subparser(subparsers: Any) -> None:
    s = subparsers.add_parser("sweep", help="run a plan at many points (a grid or a sample of its keys' values), "
                                            "on the local cores or a Dask cluster, resumable")
    s.add_argument("plan", metavar="PLAN", help="a YAML test plan")
    s.add_argument("--param", action="append", nargs="+", default=[], metavar="KEY=V1,V2,...", required=True,
                   help="a plan key and its values, e.g. speed=10,20,30,40 km/h or plant.overrides.bus.C_dc=2200,4700 uF "
                        "(quotes optional; repeat for every combination); with --samples a distribution: "
                        "KEY=uniform:LO,HI UNIT | normal:MU,SIGMA UNIT | loguniform:LO,HI UNIT | choice:A,B,C")
    s.add_argument("--samples", type=int, default=None, metavar="N",
                   help="draw N points from the --param distributions (Monte Carlo) instead of a grid")
    s.add_argument("--lhs", action="store_true", help="with --samples: a Latin hypercube instead of Monte Carlo")
    s.add_argument("--seed", type=int, default=0, metavar="S",
                   help="with --samples: the sweep seed the draws and each point's plan seed come from (default 0)")
    s.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local: the process pool of hil run --jobs (default); dask: a Dask cluster "
                        "(a local one on 127.0.0.1 without --address)")
    s.add_argument("--address", default=None, metavar="ADDR",
                   help="with --engine dask: a running scheduler, e.g. tcp://127.0.0.1:8786")
    s.add_argument("--jobs", type=int, default=None,
                   help="parallel runs: the pool's processes or the local cluster's workers (default: the usable cores)")
    s.add_argument("--controller", help="run only this controller of the plan")
    s.add_argument("--log-dir", default=None,
                   help="write MCAP logs here, on the worker's filesystem (default: no logs)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="the results folder: journal.jsonl, results.parquet, plans/ (default: "
                        "logs/sweeps/<plan>-<hash of the arguments>); a finished point in it is not run again")
    s.add_argument("--json", action="store_true", help="one JSON object per run: the run's fields plus 'params'")
    s.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from hil.plans import Sampling, default_sweep_out, format_sweep, parse_param, sweep

    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    if args.address is not None and args.engine == "local":
        raise UsageError("--address needs --engine dask")
    if args.samples is None and (args.lhs or args.seed != 0):
        raise UsageError("--lhs and --seed go with --samples N (a grid takes its seeds from the plan or --param seed=...)")
    texts = [" ".join(p) for p in args.param]  # '--param speed=10,20 km/h' unquoted
    params, sampling = [], None
    if args.samples is None:
        params = [parse_param(t) for t in texts]
    else:
        sampling = Sampling(_dists(texts), args.samples, args.seed, "lhs" if args.lhs else "mc")
    spec = [*texts, f"samples={args.samples}", f"lhs={args.lhs}", f"seed={args.seed}", f"controller={args.controller}"]
    out = args.out or str(default_sweep_out(args.plan, spec))
    t0 = time.perf_counter()

    def show(pt: Any) -> None:
        if args.json:
            for r in pt.runs:
                print(json.dumps({"params": pt.values, **r}), flush=True)

    with stop_on_signals() as stop:
        points = sweep(args.plan, params, sampling=sampling, jobs=args.jobs, log_dir=args.log_dir,
                       controller=args.controller, engine=args.engine, address=args.address, out=out,
                       stop=stop.is_set, on_point=show)
        interrupted = stop.is_set()
    wall = time.perf_counter() - t0
    ran = [pt for pt in points if pt.status]
    if not args.json:
        print(format_sweep(ran))
    runs = [r for pt in ran for r in pt.runs]
    failed = [f"{pt.plan}/{r['controller']}" for pt in ran for r in pt.runs if r["verdict"] != "pass"]
    resumed = sum(pt.resumed for pt in points)
    tail = f"; not passed: {', '.join(failed[:20])}{' ...' if len(failed) > 20 else ''}" if failed else ""
    print(f"{len(runs) - len(failed)} of {len(runs)} runs passed at {len(ran)} of {len(points)} points "
          f"({resumed} done before) in {wall:.1f} s wall{tail}; results in {out}", file=sys.stderr)
    if interrupted:
        return 130
    if len(ran) < len(points) or any(pt.status != "done" for pt in ran):
        return 1  # a point without a result (its worker died twice): not a pass
    return exit_status([r["verdict"] for r in runs if not r.get("reference")])


def _dists(texts: list[str]) -> dict[str, Any]:
    from hil.errors import SweepError
    from hil.plans import parse_dist

    dists = {}
    for t in texts:
        if "=" not in t:
            raise SweepError(f"--param {t!r}: expected KEY=DIST, e.g. --param speed=uniform:10,60 km/h")
        key, text = (s.strip() for s in t.split("=", 1))
        d = parse_dist(key, text)
        dists[d.key] = d
    return dists
