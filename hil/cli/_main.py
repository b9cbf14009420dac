"""The `hil` command line.

Every subcommand turns bad input into one clear line on stderr and exit status 2 (never a
traceback); a run whose checks fail exits 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, Sequence

from hil.errors import HilError

from . import _args


def cmd_simulate(args: argparse.Namespace) -> int:
    from hil.driver import format_result, run_manoeuvre

    params = _args.plant_params(args)
    man = _args.manoeuvre(args, return_mode=args.ret)
    res = run_manoeuvre(man, params, jit=not args.python)
    print(format_result(res))
    return 0


def cmd_dbc(args: argparse.Namespace) -> int:
    from hil.contract import dbc_command

    return dbc_command(args.dbc, args.bitrate)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil", description="sbw-hil: steer-by-wire energy-recovery HIL harness over CAN")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("simulate", help="plant only: a scripted return-to-center manoeuvre and its energy ledger")
    _args.add_manoeuvre(s)
    s.add_argument("--return", dest="ret", choices=("rate", "free"), default="rate",
                   help="'rate': servo returns on a ramp of --return-time (braking, regenerative); "
                        "'free': i_q* = 0 at release")
    _args.add_return(s)
    _args.add_parameters(s)
    s.add_argument("--python", action="store_true", help="use the plain-Python kernel (slow; for comparison)")
    s.set_defaults(func=cmd_simulate)

    d = sub.add_parser("dbc", help="print the CAN schedule of the DBC and its worst-case bus load")
    _args.add_dbc(d)
    d.add_argument("--bitrate", type=int, default=500_000, help="bit/s (default 500000)")
    d.set_defaults(func=cmd_dbc)

    _register_optional(sub)
    return ap


def _register_optional(sub: Any) -> None:
    """Subcommands that live in their own modules register here (nodes, runner, reports)."""
    import importlib

    for name in ("hil.cli._nodes", "hil.cli._run", "hil.cli._report", "hil.cli._doctor", "hil.cli._sweep"):
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:  # the module exists but something it needs is missing: say so
                raise
            continue
        register: Callable[[Any], None] = mod.register
        register(sub)


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except HilError as e:  # the one place errors become a line and an exit status (hil.errors)
        print(f"hil {args.command}: error: {e}", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
