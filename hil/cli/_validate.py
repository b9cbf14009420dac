"""`hil validate`: check test plans without running them (exit 0 all valid, 2 the first that is not)."""

from __future__ import annotations

import argparse
from typing import Any

from . import _args


def add_subparser(subparsers: Any) -> None:
    v = subparsers.add_parser("validate", help="check test plans without running them")
    v.add_argument("plans", nargs="+", metavar="PLAN")
    _args.add_dbc(v)
    v.set_defaults(func=cmd_validate)


def cmd_validate(args: argparse.Namespace) -> int:
    plans = _args.load_plans_from(args.plans, _args.contract_from(args) if args.dbc or args.map else None)
    for p in plans:
        ctrls = ", ".join(c.label for c in p.controllers)
        print(f"ok  {p.path}: {p.name} ({p.duration:g} s, controllers {ctrls}, {len(p.faults)} faults, "
              f"{len(p.assertions)} assertions)")
    return 0
