"""`hil ecu`: a reference controller as an ECU node alone on a real (or virtual) bus.

Ctrl-C stops it cleanly and still prints its counters (exit 130).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hil.errors import UsageError

from . import _args
from ._interrupt import stop_on_signals


class _ControllerName(argparse.Action):
    """--controller NAME; its help lists the registry's controllers, read only when help is
    printed (the registry loads the compiled controllers: no cost to every other command)."""

    @property  # type: ignore[override]
    def help(self) -> str:
        from hil.controllers.registry import CONTROLLERS

        return f"a reference controller: {', '.join(CONTROLLERS)} (default ladrc)"

    @help.setter
    def help(self, value: Any) -> None:  # argparse sets it; the registry's list is the help
        pass

    def __call__(self, parser: Any, namespace: argparse.Namespace, values: Any, option_string: Any = None) -> None:
        setattr(namespace, self.dest, values)


def add_subparser(subparsers: Any) -> None:
    e = subparsers.add_parser("ecu", help="run the reference ECU node on a CAN bus")
    _args.add_bus(e)
    _args.add_dbc(e)
    _args.add_pacing(e)
    e.add_argument("--controller", default="ladrc", action=_ControllerName)
    e.add_argument("--duration", type=float, default=None,
                   help="stop after this much ECU time (answered PlantFast x 1 ms); default: Ctrl-C")
    e.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="stop after S wall seconds without a frame")
    _args.add_parameters(e, params_help="nominal (datasheet) parameter set",
                         set_help="override a controller parameter, e.g. --set omega_s=25")
    _args.add_realtime(e)
    e.set_defaults(func=cmd_ecu, polls_stop=True)


def cmd_ecu(args: argparse.Namespace) -> int:
    from hil.controllers.registry import make_controller
    from hil.nodes import EcuNode
    from plant_rt.params import parameter_set

    controller = make_controller(args.controller, parameter_set(args.params), **_args.parse_set(args.set))
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    with _args.node_bus(args) as (contract, bus):
        ecu = EcuNode(bus, contract, controller, max_delta_counter=1 if args.pacing == "lockstep" else 3)
        with stop_on_signals() as stop:
            print(f"hil ecu: {controller.name} on {bus.channel_info}", file=sys.stderr)
            ecu.run(stop, duration=args.duration, idle_timeout=args.idle_timeout)
            interrupted = stop.is_set()
        print(ecu.stats().summary())
    return 130 if interrupted else 0
