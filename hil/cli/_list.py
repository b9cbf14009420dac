"""`hil list`: the test plans in folders, one line each; an invalid one is named on stderr (exit 2)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hil.errors import UsageError

from . import _args


def add_subparser(subparsers: Any) -> None:
    ls = subparsers.add_parser("list", help="list the test plans in folders (default test_plans/)")
    ls.add_argument("dirs", nargs="*", metavar="DIR")
    ls.set_defaults(func=cmd_list)


def cmd_list(args: argparse.Namespace) -> int:
    from hil.plans import PlanError, load_plan, plan_files

    dirs = [Path(d) for d in (args.dirs or [str(_args.DEFAULT_PLAN_DIR)])]
    rc = 0
    for d in dirs:
        if not d.is_dir():
            raise UsageError(f"{d}: not a folder")
        for f in plan_files(d):
            try:
                p = load_plan(f)
            except PlanError as e:
                print(f"{f}: INVALID: {e}", file=sys.stderr)
                rc = 2
                continue
            desc = " ".join(p.description.split())
            print(f"{p.name:<28} {str(f):<44} {desc[:70]}")
    return rc
