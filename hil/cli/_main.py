"""The `hil` command line.

Every subcommand turns bad input into one clear line on stderr and exit status 2 (never a
traceback); a run whose checks fail exits 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, Sequence

from hil.errors import HilError, UsageError


def _parse_set(items: Sequence[str]) -> dict[str, Any]:
    """--set name=value pairs; values parsed as YAML scalars (numbers, true/false, strings)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected NAME=VALUE, e.g. --set bus.C_dc=2200e-6")
        name, text = item.split("=", 1)
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = text
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                pass
        out[name.strip()] = value
    return out


def plant_params_from_args(args: argparse.Namespace) -> Any:
    """--params SET and --set NAME=VALUE... as PlantParams (else ParamError), and a positive --speed."""
    from plant_rt.params import parameter_set

    params = parameter_set(args.params).with_overrides(_parse_set(args.set))
    if args.speed <= 0:
        raise UsageError(f"--speed must be > 0 km/h, got {args.speed}")
    return params


def cmd_simulate(args: argparse.Namespace) -> int:
    from hil.driver import Manoeuvre, format_result, run_manoeuvre

    params = plant_params_from_args(args)
    man = Manoeuvre(v_kmh=args.speed, delta_deg=args.angle, t_steer=args.steer_time, t_hold=args.hold,
                    return_mode=args.ret, t_return=args.return_time, t_after=args.after)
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
    s.add_argument("--speed", type=float, default=30.0, help="vehicle speed, km/h (default 30)")
    s.add_argument("--angle", type=float, default=9.0, help="road-wheel angle to steer to, deg (default 9 = 180 deg / 20)")
    s.add_argument("--steer-time", type=float, default=1.0, help="ramp time to the angle, s")
    s.add_argument("--hold", type=float, default=1.0, help="hold time, s")
    s.add_argument("--return", dest="ret", choices=("rate", "free"), default="rate",
                   help="'rate': servo returns on a ramp (braking, regenerative); 'free': i_q* = 0 at release")
    s.add_argument("--return-time", type=float, default=0.6, help="return ramp time for --return rate, s")
    s.add_argument("--after", type=float, default=1.5, help="time simulated after the return, s")
    s.add_argument("--params", default="paper", help="parameter set (default: paper)")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a plant parameter by dotted name, e.g. --set bus.source=battery")
    s.add_argument("--python", action="store_true", help="use the plain-Python kernel (slow; for comparison)")
    s.set_defaults(func=cmd_simulate)

    d = sub.add_parser("dbc", help="print the CAN schedule of the DBC and its worst-case bus load")
    d.add_argument("--dbc", default=None, help="DBC file (default: the packaged dbc/sbw_hil.dbc)")
    d.add_argument("--bitrate", type=int, default=500_000, help="bit/s (default 500000)")
    d.set_defaults(func=cmd_dbc)

    _register_optional(sub)
    return ap


def _register_optional(sub: Any) -> None:
    """Subcommands that live in their own modules register here (nodes, runner, reports)."""
    import importlib

    for name in ("hil.cli._nodes", "hil.cli._run", "hil.cli._report", "hil.cli._doctor", "hil.plans._sweep"):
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
