"""`hil export`: the CAN frames of a run log through python-can's writers (hil.logs).

    hil export logs/ret/ladrc.mcap --format asc [--out FILE]    # candump | asc | blf | csv | savvycan

A truncated or damaged log is exported up to the damage; then one line on stderr says so, and
the exit status is 2, so a script notices.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.errors import LogReadError, UsageError, did_you_mean

from . import _args


def add_subparser(subparsers: Any) -> None:
    e = subparsers.add_parser("export", help="export the CAN frames of a run log: candump, asc, blf, csv or savvycan")
    e.add_argument("log", type=Path, metavar="LOG", help="MCAP run log")
    e.add_argument("--format", dest="fmt", default=None, metavar="FORMAT",
                   help="candump | asc | blf | csv | savvycan (default: from --out's suffix; "
                        ".savvycan.csv for savvycan)")
    e.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="output file (default: the log's name with the format's suffix)")
    e.set_defaults(func=cmd_export)


def _format(args: argparse.Namespace) -> str:
    from hil.logs import FORMATS, format_of

    fmt = args.fmt
    if fmt is None:  # from the output's suffix, else ask for it
        fmt = format_of(args.out) if args.out is not None else None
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
        result = export_frames(log.iter_frames(), fmt, out, log.metadata)
    except OSError as exc:  # the output file
        raise _args.file_error(exc, out) from None
    notes = [f"{result.backwards} timestamps went backwards"] if result.backwards else []
    if result.left_out:
        notes.append(f"{result.left_out} remote, error or CAN FD frames left out: {fmt} has no room for them")
    note = f" ({'; '.join(notes)})" if notes else ""
    print(f"{result.frames} frames -> {result.out}{note}")
    if log.damaged:  # exit 2 after the export, so that a script notices
        raise LogReadError(f"{path}: damaged ({log.damaged}); exported the frames before it")
    if not log.complete:
        raise LogReadError(f"{path}: truncated: not closed by its writer, {log.truncated_bytes} bytes "
                           f"after the last complete record dropped; exported the frames before it")
    return 0
