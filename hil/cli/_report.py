"""`hil report`: a report from MCAP run logs (report.md, PNG plots, report.json; hil.report).

    hil report logs/ret/ladrc.mcap logs/ret/pi.mcap [--out DIR]

A truncated log (its writer was killed) is still reported as far as it can be read; then one
line on stderr says so, and the exit status is 2, so a script notices.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.errors import ReportError, UsageError

from . import _args


def add_subparser(subparsers: Any) -> None:
    r = subparsers.add_parser("report", help="report (Markdown, PNG plots in the paper's style, tables) from run logs")
    r.add_argument("logs", nargs="+", type=Path, metavar="LOG",
                   help="MCAP run logs (or directories of them); several are overlaid, legend by controller")
    r.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default: next to the first log, <stem>-report/)")
    r.set_defaults(func=cmd_report)


def _expand(paths: list[Path]) -> list[Path]:
    """A directory stands for the .mcap logs in it (a plan's run directory)."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise UsageError(f"{p}: a directory with no .mcap logs")
            out += found
        else:
            out.append(p)
    return out


def default_report_dir(first: Path) -> Path:
    """logs/run.mcap -> logs/run-report/; a directory logs/plan/ -> logs/plan-report/."""
    return first.parent / f"{first.stem if not first.is_dir() else first.name}-report"


def _truncated_note(problems: list[str]) -> str:
    more = f" (and {len(problems) - 1} more truncated log(s))" if len(problems) > 1 else ""
    return problems[0] + more


def cmd_report(args: argparse.Namespace) -> int:
    from hil.report import make_report

    logs = _expand(list(args.logs))
    out = args.out if args.out is not None else default_report_dir(args.logs[0])
    try:
        res = make_report(logs, out)
    except OSError as exc:  # the output directory
        raise _args.file_error(exc, out) from None
    print(res.markdown_path)
    for f in res.files:
        if f != res.markdown_path:
            print(f"  {f}")
    if res.warnings:  # exit 2 after the report, so that a script notices
        raise ReportError(_truncated_note(res.warnings))
    return 0
