"""`hil sweep-report`: pass rates, the worst cases with the command that reproduces each, and
plots from a sweep's results (hil.report.make_sweep_report; docs/sweeps.md, "Sweep report").

    hil sweep-report sweeps/fig5 [--out DIR] [--x speed --y C_dc] [--metric u_dc_max] [--worst 10]

RESULTS is a results folder (its results.parquet, else its journal.jsonl) or either file. An
empty table, a missing column, a file that is neither, an unknown metric or parameter: one line
and exit 2, before anything is written.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.errors import UsageError

from . import _args


def add_subparser(subparsers: Any) -> None:
    r = subparsers.add_parser("sweep-report", help="pass rates, worst cases and plots from a sweep's results table")
    r.add_argument("results", type=Path, metavar="RESULTS",
                   help="a sweep's results folder (results.parquet, else journal.jsonl) or either file")
    r.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default: report/ in the results folder, or beside the file)")
    r.add_argument("--x", default=None, metavar="KEY",
                   help="parameter on the plots' x axis: its key or its last part, e.g. speed "
                        "(default: the first parameter that varies)")
    r.add_argument("--y", default=None, metavar="KEY", help="parameter on the y axis (default: the next one)")
    # defaults None: hil.report's (not imported here: matplotlib would load for every command)
    r.add_argument("--metric", default=None, metavar="NAME",
                   help="metric of the heat map, histograms and worst cases (default u_dc_max)")
    r.add_argument("--worst", type=int, default=None, metavar="N",
                   help="how many worst cases, highest metric first (default 10)")
    r.set_defaults(func=cmd_sweep_report)


def default_out(results: Path) -> Path:
    """sweeps/fig5/ -> sweeps/fig5/report/; sweeps/fig5/journal.jsonl -> sweeps/fig5/report/."""
    return (results if results.is_dir() else results.parent) / "report"


def cmd_sweep_report(args: argparse.Namespace) -> int:
    from hil.report import SweepReportOptions, make_sweep_report

    if args.worst is not None and args.worst < 1:
        raise UsageError(f"--worst {args.worst}: expected an integer >= 1")
    out = args.out if args.out is not None else default_out(args.results)
    given = {"x": args.x, "y": args.y, "metric": args.metric, "worst": args.worst}
    opt = SweepReportOptions(**{k: v for k, v in given.items() if v is not None})
    try:
        res = make_sweep_report(args.results, out, opt)
    except OSError as exc:  # the output directory
        raise _args.file_error(exc, out) from None
    print(res.markdown_path)
    for f in res.files[1:]:
        print(f"  {f}")
    return 0
