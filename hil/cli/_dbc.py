"""`hil dbc`: the CAN schedule of the DBC and its worst-case bus load (docs/can.md).

CAN FD frames count their data phase at --data-bitrate (the DBC's BaudrateCANFD by default).
Exit status: 0 the cyclic load is within the limit (60 %) and the busiest 1 ms tick fits in 1 ms,
1 not, 2 a DBC that does not load or a bad --bitrate.
"""

from __future__ import annotations

import argparse
from typing import Any

from hil.errors import UsageError

from . import _args


def add_subparser(subparsers: Any) -> None:
    d = subparsers.add_parser("dbc", help="print the CAN schedule of the DBC and its worst-case bus load")
    _args.add_dbc(d)
    d.add_argument("--bitrate", type=int, default=500_000, help="bit/s (default 500000)")
    d.add_argument("--data-bitrate", type=int, default=None,
                   help="bit/s of the CAN FD data phase (default: the DBC's BaudrateCANFD, else --bitrate)")
    d.set_defaults(func=cmd_dbc)


def cmd_dbc(args: argparse.Namespace) -> int:
    from hil.contract import LOAD_LIMIT_PERCENT, bus_load, busiest_tick, format_schedule, load_contract

    if args.bitrate <= 0:
        raise UsageError(f"--bitrate must be > 0 bit/s, got {args.bitrate}")
    if args.data_bitrate is not None and args.data_bitrate <= 0:
        raise UsageError(f"--data-bitrate must be > 0 bit/s, got {args.data_bitrate}")
    contract = _args.contract_from(args)
    rates = (args.bitrate, args.data_bitrate)
    print(format_schedule(contract, *rates))
    fits = busiest_tick(contract, *rates).wire_us <= 1000.0
    return 0 if bus_load(contract, *rates) <= LOAD_LIMIT_PERCENT and fits else 1
