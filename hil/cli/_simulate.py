"""`hil simulate`: the plant alone, no CAN: a scripted return-to-center manoeuvre and its energy ledger."""

from __future__ import annotations

import argparse
from typing import Any

from . import _args


def add_subparser(subparsers: Any) -> None:
    s = subparsers.add_parser("simulate", help="plant only: a scripted return-to-center manoeuvre and its energy ledger")
    _args.add_manoeuvre(s)
    s.add_argument("--return", dest="ret", choices=("rate", "free"), default="rate",
                   help="'rate': servo returns on a ramp of --return-time (braking, regenerative); "
                        "'free': i_q* = 0 at release")
    _args.add_return(s)
    _args.add_parameters(s)
    s.add_argument("--python", action="store_true", help="use the plain-Python kernel (slow; for comparison)")
    s.set_defaults(func=cmd_simulate)


def cmd_simulate(args: argparse.Namespace) -> int:
    from hil.driver import format_result, run_manoeuvre

    params = _args.plant_params(args)
    man = _args.manoeuvre(args, return_mode=args.ret)
    res = run_manoeuvre(man, params, jit=not args.python)
    print(format_result(res))
    return 0
