"""`hil report` and `hil export`: reports and CAN log exports from MCAP run logs.

    hil report logs/ret/ladrc.mcap logs/ret/pi.mcap [--out DIR]   # report.md + PNGs + report.json
    hil export logs/ret/ladrc.mcap --format asc [--out FILE]       # candump | asc | blf | csv

Bad input (a missing file, not an MCAP file, an unknown format) is one line on stderr and exit
status 2. A truncated log (its writer was killed) is still reported or exported as far as it can
be read; then the one line says so, and the exit status is 2 as well, so a script notices.
hil/report.py and hil/export.py do the work; this module only parses and reports errors.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.errors import LogReadError, ReportError, UsageError, did_you_mean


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
    except OSError as exc:  # the output directory: which one and why
        raise UsageError(f"{exc.filename or out}: {exc.strerror or exc}") from None
    print(res.markdown_path)
    for f in res.files:
        if f != res.markdown_path:
            print(f"  {f}")
    if res.warnings:  # exit 2 after the report, so that a script notices
        raise ReportError(_truncated_note(res.warnings))
    return 0


def _format(args: argparse.Namespace) -> str:
    from hil.logs import FORMATS, SUFFIXES

    fmt = args.fmt
    if fmt is None:  # from the output's suffix, else ask for it
        by_suffix = {suffix: name for name, suffix in SUFFIXES.items()}
        fmt = by_suffix.get(args.out.suffix.lower()) if args.out is not None else None
        if fmt is None:
            raise UsageError(f"--format is required: one of {', '.join(FORMATS)}")
    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt!r}: unknown format{did_you_mean(fmt.lower(), FORMATS, cutoff=0.5)} "
                         f"(one of {', '.join(FORMATS)})")
    return fmt


def cmd_export(args: argparse.Namespace) -> int:
    from hil.logs import SUFFIXES, export_frames, open_log

    fmt = _format(args)
    path: Path = args.log
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory, not a log")
    out: Path = args.out if args.out is not None else path.with_suffix(SUFFIXES[fmt])
    if out.exists() and out.resolve() == path.resolve():
        raise UsageError(f"{out}: is the log itself; choose another --out")
    try:
        log = open_log(path)
        result = export_frames(log.iter_frames(), fmt, out)
    except OSError as exc:  # the output file: which one and why
        raise UsageError(f"{exc.filename or out}: {exc.strerror or exc}") from None
    note = f" ({result.backwards} timestamps went backwards)" if result.backwards else ""
    print(f"{result.frames} frames -> {result.out}{note}")
    if log.damaged:  # exit 2 after the export, so that a script notices
        raise LogReadError(f"{path}: damaged ({log.damaged}); exported the frames before it")
    if not log.complete:
        raise LogReadError(f"{path}: truncated: not closed by its writer, {log.truncated_bytes} bytes "
                           f"after the last complete record dropped; exported the frames before it")
    return 0


def register(sub: Any) -> None:
    r = sub.add_parser("report", help="report (Markdown, PNG plots in the paper's style, tables) from run logs")
    r.add_argument("logs", nargs="+", type=Path, metavar="LOG",
                   help="MCAP run logs (or directories of them); several are overlaid, legend by controller")
    r.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default: next to the first log, <stem>-report/)")
    r.set_defaults(func=cmd_report)

    e = sub.add_parser("export", help="export the CAN frames of a run log: candump, asc, blf or csv")
    e.add_argument("log", type=Path, metavar="LOG", help="MCAP run log")
    e.add_argument("--format", dest="fmt", default=None, metavar="FORMAT",
                   help="candump | asc | blf | csv (default: from --out's suffix)")
    e.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="output file (default: the log's name with the format's suffix)")
    e.set_defaults(func=cmd_export)
