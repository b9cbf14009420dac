"""The `hil` command line: one module per command, each with add_subparser(subparsers) adding its
parser and its function (cantools' subparsers style), all listed in COMMANDS.

Every command turns bad input into one clear line on stderr and exit status 2 (never a
traceback): its errors are hil.errors' tree, mapped here once; a run whose checks fail exits 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from hil.errors import HilError

from . import (
    _dbc,
    _doctor,
    _ecu,
    _export,
    _list,
    _plant,
    _report,
    _rerun,
    _run,
    _simulate,
    _sweep,
    _sweep_report,
    _validate,
)
from ._interrupt import interrupt_on_signals

# every command, in the order `hil --help` lists them
COMMANDS = (_simulate, _dbc, _plant, _ecu, _run, _rerun, _validate, _list, _report, _export, _doctor, _sweep,
            _sweep_report)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil", description="sbw-hil: steer-by-wire energy-recovery HIL harness over CAN")
    subparsers = ap.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        command.add_subparser(subparsers)
    return ap


def run(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        if getattr(args, "polls_stop", False):  # its loop polls the flag (hil.cli._interrupt)
            return int(args.func(args) or 0)
        with interrupt_on_signals():
            return int(args.func(args) or 0)
    except HilError as e:  # the one place errors become a line and an exit status (hil.errors)
        print(f"hil {args.command}: error: {e}", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130
