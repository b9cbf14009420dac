"""`hil plant`: the plant emulator node alone on a real (or virtual) bus, for a bench with a real ECU.

Ctrl-C stops it at a period boundary and still prints its counters and energy ledger (exit 130);
a stop on a fault (a silent ECU) exits 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hil.errors import UsageError

from . import _args
from ._interrupt import stop_on_signals


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser("plant", help="run the plant emulator node on a CAN bus (a bench with a real ECU)")
    _args.add_bus(p)
    _args.add_dbc(p)
    _args.add_pacing(p)
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: the manoeuvre; with --repeat: until Ctrl-C)")
    _args.add_manoeuvre(p)
    _args.add_return(p)
    p.add_argument("--repeat", action="store_true", help="cycle the manoeuvre")
    _args.add_parameters(p)
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--cmd-timeout", type=int, default=3, metavar="N",
                   help="periods without a valid EcuCommand before the safe state (default 3)")
    p.add_argument("--lockstep-timeout", type=float, default=1.0, metavar="S",
                   help="lockstep: wall seconds to wait for each EcuCommand (default 1)")
    p.add_argument("--abort-after", type=int, default=10, metavar="N",
                   help="lockstep: stop after N consecutive lockstep timeouts (default 10)")
    _args.add_realtime(p)
    p.set_defaults(func=cmd_plant, polls_stop=True)


def cmd_plant(args: argparse.Namespace) -> int:
    from hil.driver import manoeuvre_demand, run_loop
    from hil.nodes import PlantNode

    params = _args.plant_params(args)
    man = _args.manoeuvre(args)
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if args.cmd_timeout < 1 or (args.abort_after is not None and args.abort_after < 1):
        raise UsageError("--cmd-timeout and --abort-after must be >= 1 period")
    if args.lockstep_timeout <= 0:
        raise UsageError(f"--lockstep-timeout must be > 0 s, got {args.lockstep_timeout}")
    duration = args.duration if args.duration is not None else (None if args.repeat else man.duration)
    with _args.node_bus(args) as (contract, bus):
        node = PlantNode(bus, contract, params, pacing=args.pacing, seed=args.seed,
                         demand=manoeuvre_demand(man, args.repeat), cmd_timeout_periods=args.cmd_timeout,
                         lockstep_timeout_s=args.lockstep_timeout, silence_abort_periods=args.abort_after)
        with stop_on_signals() as stop:  # Ctrl-C/SIGTERM end the loop at a period boundary
            print(f"hil plant: {bus.channel_info}, {args.pacing}, "
                  f"{'until Ctrl-C' if duration is None else f'{duration:g} s simulated'}", file=sys.stderr)
            n = sys.maxsize if duration is None else round(duration / node.period)
            run_loop(node, None, n, stop=stop.is_set)  # the ECU is elsewhere on the bus
            interrupted = stop.is_set()
        stats = node.stats()
        print(stats.summary())
        print(f"plant state {node.state.name.lower()} at t = {node.t:.3f} s"
              + (f"; stopped: {node.fault}" if node.fault else ""))
        print("energy ledger of the run (eq (14)-(19)):")
        print(node.plant.ledger().table())
    if interrupted:
        return 130
    return 1 if node.fault else 0
