"""`hil plant`: the plant emulator node alone on a real (or virtual) bus, for a bench with a real ECU.

Ctrl-C stops it at a period boundary and still prints its counters and energy ledger (exit 130);
a stop on a fault (a silent ECU) exits 1. With --log-dir (or --live) the session is logged as a
`hil run` is, and --live serves that log's channels to Foxglove or Lichtblick as it runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict
from pathlib import Path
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
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="write an MCAP log of the session in DIR (default: none; with --live, logs/)")
    _args.add_live(p)
    p.set_defaults(func=cmd_plant, polls_stop=True)


def cmd_plant(args: argparse.Namespace) -> int:
    from hil.driver import RunClock, manoeuvre_demand, run_loop
    from hil.logs import WallClockHold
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
    log_dir = args.log_dir or ("logs" if args.live is not None else None)
    with _args.live_view(args, "plant") as live, _args.node_bus(args) as (contract, bus):
        clock = RunClock(args.pacing == "lockstep", time.time())
        log = _session_log(Path(log_dir), args, contract, params, bus, clock, duration, live) if log_dir else None
        try:
            node = PlantNode(bus, contract, params, pacing=args.pacing, seed=args.seed,
                             demand=manoeuvre_demand(man, args.repeat), cmd_timeout_periods=args.cmd_timeout,
                             lockstep_timeout_s=args.lockstep_timeout, silence_abort_periods=args.abort_after,
                             frame_hook=log.on_frame if log is not None else None)
            # --live on lockstep: held to real time, to be watched (docs/live.md)
            hold = WallClockHold(node.period) if live is not None and node.lockstep else None
            with stop_on_signals() as stop:  # Ctrl-C/SIGTERM end the loop at a period boundary
                print(f"hil plant: {bus.channel_info}, {args.pacing}, "
                      f"{'until Ctrl-C' if duration is None else f'{duration:g} s simulated'}", file=sys.stderr)
                n = sys.maxsize if duration is None else round(duration / node.period)
                # the clock stamps the log's frames; with no log (no --live either) the loop has no observer
                observers = [o for o in (hold, clock, log) if o is not None] if log is not None else []
                run_loop(node, None, n, observers, stop=stop.is_set)  # the ECU is elsewhere on the bus
                interrupted = stop.is_set()
            stats = node.stats()
            if log is not None:
                log.logger.ledger(node.t, node.plant.ledger(), final=True)
                log.logger.pacing(node.t, stats.pacing, final=True)
        except BaseException as e:
            if log is not None:  # never lose what the log already holds
                log.close(error=e)
            raise
        if log is not None:
            log.close()
            print(f"log: {log.path}")
        print(stats.summary())
        print(f"plant state {node.state.name.lower()} at t = {node.t:.3f} s"
              + (f"; stopped: {node.fault}" if node.fault else ""))
        print("energy ledger of the run (eq (14)-(19)):")
        print(node.plant.ledger().table())
    if interrupted:
        return 130
    return 1 if node.fault else 0


def _session_log(log_dir: Path, args: argparse.Namespace, contract: Any, params: Any, bus: Any, clock: Any,
                 duration: float | None, live: Any) -> Any:
    """The session's LogObserver (hil run's logging observer), publishing to the live view too."""
    from hil.logs import LogObserver, new_log_path

    run = {"command": "hil plant", "pacing": args.pacing, "bus": str(bus.channel_info), "seed": str(args.seed),
           "duration_s": "until stopped" if duration is None else repr(duration)}
    metadata = {"run": run, "dbc": contract.source.decode("cp1252"), "params": asdict(params)}
    return LogObserver(new_log_path(log_dir, "plant"), metadata=metadata, attachments={"sbw_hil.dbc": contract.source},
                       contract=contract, clock=clock, bus=bus.channel_info, live=live)
