"""`hil dbc`: the CAN schedule of the DBC and its worst-case bus load."""

from __future__ import annotations

import argparse
from typing import Any

from . import _args


def add_subparser(subparsers: Any) -> None:
    d = subparsers.add_parser("dbc", help="print the CAN schedule of the DBC and its worst-case bus load")
    _args.add_dbc(d)
    d.add_argument("--bitrate", type=int, default=500_000, help="bit/s (default 500000)")
    d.set_defaults(func=cmd_dbc)


def cmd_dbc(args: argparse.Namespace) -> int:
    from hil.contract import dbc_command

    return dbc_command(args.dbc, args.bitrate)
