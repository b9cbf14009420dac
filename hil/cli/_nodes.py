"""`hil plant` and `hil ecu`: the two nodes as standalone programs on a real (or virtual) bus.

Registered by hil.cli._main when this module exists. Bad interface/channel, unknown controller or bad
--set: one line on stderr, exit 2. Ctrl-C stops a node cleanly and still prints its summary.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hil.errors import UsageError

from ._interrupt import stop_on_signals
from ._main import _parse_set, plant_params_from_args

PACINGS = ("lockstep", "realtime")


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", default=None,
                   help="python-can interface, e.g. socketcan (default: python-can's configuration)")
    p.add_argument("--channel", default=None, help="e.g. can0, vcan0 (default: python-can's configuration)")
    p.add_argument("--bitrate", type=int, default=None, help="bit/s, for interfaces that set it")
    p.add_argument("--dbc", default=None, help="DBC file (default: the packaged dbc/sbw_hil.dbc)")
    p.add_argument("--pacing", choices=PACINGS, default="lockstep",
                   help="lockstep (default): the plant waits for each answer; realtime: wall clock")


def _open(args: argparse.Namespace) -> Any:
    from hil.contract import open_bus

    return open_bus(args.interface, args.channel, bitrate=args.bitrate)


def _contract(args: argparse.Namespace) -> Any:
    from hil.contract import load_contract

    return load_contract(args.dbc)


def _realtime_setup(args: argparse.Namespace) -> None:
    if args.fifo is None and args.cpu is None:
        return
    from hil.nodes import configure_realtime

    report = configure_realtime(priority=args.fifo, cpus=None if args.cpu is None else {args.cpu})
    print("\n".join(report.lines()), file=sys.stderr)


# ------------------------------------------------------------------------------------ plant


def cmd_plant(args: argparse.Namespace) -> int:
    from hil.driver import Manoeuvre, manoeuvre_demand
    from hil.nodes import PlantNode

    params = plant_params_from_args(args)
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if args.cmd_timeout < 1 or (args.abort_after is not None and args.abort_after < 1):
        raise UsageError("--cmd-timeout and --abort-after must be >= 1 period")
    if args.lockstep_timeout <= 0:
        raise UsageError(f"--lockstep-timeout must be > 0 s, got {args.lockstep_timeout}")
    man = Manoeuvre(v_kmh=args.speed, delta_deg=args.angle, t_steer=args.steer_time, t_hold=args.hold,
                    t_return=args.return_time, t_after=args.after)
    duration = args.duration if args.duration is not None else (None if args.repeat else man.duration)
    contract = _contract(args)
    _realtime_setup(args)
    bus = _open(args)
    try:
        node = PlantNode(bus, contract, params, pacing=args.pacing, seed=args.seed,
                         demand=manoeuvre_demand(man, args.repeat), cmd_timeout_periods=args.cmd_timeout,
                         lockstep_timeout_s=args.lockstep_timeout, silence_abort_periods=args.abort_after)
        with stop_on_signals() as stop:  # Ctrl-C/SIGTERM end the loop at a period boundary
            print(f"hil plant: {bus.channel_info}, {args.pacing}, "
                  f"{'until Ctrl-C' if duration is None else f'{duration:g} s simulated'}", file=sys.stderr)
            node.run(duration, stop_event=stop)
            interrupted = stop.is_set()
        stats = node.stats()
        print(stats.summary())
        print(f"plant state {node.state.name.lower()} at t = {node.t:.3f} s"
              + (f"; stopped: {node.fault}" if node.fault else ""))
        print("energy ledger of the run (eq (14)-(19)):")
        print(node.plant.ledger().table())
    finally:
        bus.shutdown()
    if interrupted:
        return 130
    return 1 if node.fault else 0


# ------------------------------------------------------------------------------------ ecu


def cmd_ecu(args: argparse.Namespace) -> int:
    from hil.controllers.registry import make_controller
    from hil.nodes import EcuNode
    from plant_rt.params import parameter_set

    controller = make_controller(args.controller, parameter_set(args.params), **_parse_set(args.set))
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    contract = _contract(args)
    _realtime_setup(args)
    bus = _open(args)
    try:
        ecu = EcuNode(bus, contract, controller, max_delta_counter=1 if args.pacing == "lockstep" else 3)
        with stop_on_signals() as stop:
            print(f"hil ecu: {controller.name} on {bus.channel_info}", file=sys.stderr)
            ecu.run(stop, duration=args.duration, idle_timeout=args.idle_timeout)
            interrupted = stop.is_set()
        print(ecu.stats().summary())
    finally:
        bus.shutdown()
    return 130 if interrupted else 0


# ------------------------------------------------------------------------------------ parser


def register(sub: Any) -> None:
    p = sub.add_parser("plant", help="run the plant emulator node on a CAN bus (a bench with a real ECU)")
    _bus_args(p)
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: the manoeuvre; with --repeat: until Ctrl-C)")
    p.add_argument("--speed", type=float, default=30.0, help="vehicle speed, km/h (default 30)")
    p.add_argument("--angle", type=float, default=9.0, help="road-wheel angle demand, deg (default 9)")
    p.add_argument("--steer-time", type=float, default=1.0, help="ramp time to the angle, s")
    p.add_argument("--hold", type=float, default=1.0, help="hold time, s")
    p.add_argument("--return-time", type=float, default=0.6, help="return ramp time, s")
    p.add_argument("--after", type=float, default=1.5, help="time after the return, s")
    p.add_argument("--repeat", action="store_true", help="cycle the manoeuvre")
    p.add_argument("--params", default="paper", help="plant parameter set (default: paper)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a plant parameter by dotted name, e.g. --set bus.P_L=10")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--cmd-timeout", type=int, default=3, metavar="N",
                   help="periods without a valid EcuCommand before the safe state (default 3)")
    p.add_argument("--lockstep-timeout", type=float, default=1.0, metavar="S",
                   help="lockstep: wall seconds to wait for each EcuCommand (default 1)")
    p.add_argument("--abort-after", type=int, default=10, metavar="N",
                   help="lockstep: stop after N consecutive lockstep timeouts (default 10)")
    p.add_argument("--fifo", type=int, default=None, metavar="PRIO", help="SCHED_FIFO priority (best effort)")
    p.add_argument("--cpu", type=int, default=None, metavar="N", help="pin to CPU N (best effort)")
    p.set_defaults(func=cmd_plant)

    e = sub.add_parser("ecu", help="run the reference ECU node on a CAN bus")
    _bus_args(e)
    e.add_argument("--controller", default="ladrc", help="ladrc (default), pi, pid or dissipation")
    e.add_argument("--duration", type=float, default=None,
                   help="stop after this much ECU time (answered PlantFast x 1 ms); default: Ctrl-C")
    e.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="stop after S wall seconds without a frame")
    e.add_argument("--params", default="paper", help="nominal (datasheet) parameter set")
    e.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a controller parameter, e.g. --set omega_s=25")
    e.add_argument("--fifo", type=int, default=None, metavar="PRIO", help="SCHED_FIFO priority (best effort)")
    e.add_argument("--cpu", type=int, default=None, metavar="N", help="pin to CPU N (best effort)")
    e.set_defaults(func=cmd_ecu)
