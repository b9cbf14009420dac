"""The argument groups several commands share, each defined once, and what reads them.

    bus          --interface --channel --bitrate      plant, ecu, doctor; run (the plan's bus overridden)
                 --bus-kwargs                         (more can.Bus keyword arguments, as python-can's tools take them)
    dbc          --dbc --map                          plant, ecu, doctor, dbc, run, validate
    pacing       --pacing                             plant, ecu
    realtime     --fifo --cpu                         plant, ecu, doctor
    parameters   --params --set                       simulate, plant (plant parameters); ecu (controller)
    manoeuvre    --speed --angle --steer-time --hold  simulate, plant (and --return-time --after)
    plan runs    --log-dir --no-log --json --quiet    run, rerun
                 --timeout
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hil.errors import UsageError

PACINGS = ("lockstep", "realtime")
DEFAULT_PLAN_DIR = Path("test_plans")

# help of --interface, --channel, --bitrate: a node opens the bus python-can's configuration
# names unless told otherwise; a plan names its own bus, which these override
NODE_BUS = {
    "interface": "python-can interface, e.g. socketcan (default: python-can's configuration)",
    "channel": "e.g. can0, vcan0, or a multicast group for udp_multicast (default: python-can's configuration)",
    "bitrate": "bit/s, for interfaces that set it",
}
PLAN_BUS = {
    "interface": "python-can interface, overrides the plan's bus (e.g. socketcan, pcan, virtual)",
    "channel": "python-can channel (e.g. can0, vcan0, PCAN_USBBUS1, 239.74.163.2 for udp_multicast)",
    "bitrate": "bit/s",
}


def add_bus(p: argparse.ArgumentParser, helps: dict[str, str] = NODE_BUS) -> None:
    p.add_argument("--interface", default=None, help=helps["interface"])
    p.add_argument("--channel", default=None, help=helps["channel"])
    p.add_argument("--bitrate", type=int, default=None, help=helps["bitrate"])
    p.add_argument("--bus-kwargs", nargs="+", action="extend", default=[], metavar="NAME=VALUE",
                   help="more keyword arguments for can.Bus, as python-can's own tools take them, e.g. "
                        "--bus-kwargs port=43113 hop_limit=0 (udp_multicast; docs/bench.md)")


def add_dbc(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dbc", default=None,
                   help="DBC file (default: the map's; without --map the packaged dbc/sbw_hil.dbc)")
    p.add_argument("--map", default=None, metavar="FILE",
                   help="I/O map binding the harness's quantities to the DBC (default: dbc/sbw_hil.map.yaml; "
                        "docs/ecu-integration.md)")


def contract_from(args: argparse.Namespace) -> Any:
    """The contract --dbc and --map name (the default one without either); ContractError else."""
    from hil.contract import load_contract

    return load_contract(getattr(args, "dbc", None), getattr(args, "map", None))


def add_plan_runs(p: argparse.ArgumentParser) -> None:
    """Where a plan run's log goes, how its result is printed, its wall-clock limit."""
    p.add_argument("--log-dir", default="logs", help="where MCAP logs go (default logs/)")
    p.add_argument("--no-log", action="store_true", help="write no MCAP log")
    p.add_argument("--json", action="store_true", help="one JSON object per plan-and-controller run on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="wall-clock limit per run: a run still going after S seconds ends with verdict error")


def add_pacing(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pacing", choices=PACINGS, default="lockstep",
                   help="lockstep (default): the plant waits for each answer; realtime: wall clock")


def add_realtime(p: argparse.ArgumentParser, fifo_help: str = "SCHED_FIFO priority (best effort)",
                 cpu_help: str = "pin to CPU N (best effort)") -> None:
    p.add_argument("--fifo", type=int, default=None, metavar="PRIO", help=fifo_help)
    p.add_argument("--cpu", type=int, default=None, metavar="N", help=cpu_help)


def add_parameters(p: argparse.ArgumentParser, params_help: str = "plant parameter set (default: paper)",
                   set_help: str = "override a plant parameter by dotted name, e.g. --set bus.source=battery") -> None:
    p.add_argument("--params", default="paper", help=params_help)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help=set_help)


def add_manoeuvre(p: argparse.ArgumentParser) -> None:
    """The scripted manoeuvre: steer, hold, return (hil.driver.Manoeuvre)."""
    p.add_argument("--speed", type=float, default=30.0, help="vehicle speed, km/h (default 30)")
    p.add_argument("--angle", type=float, default=9.0, help="road-wheel angle to steer to, deg (default 9 = 180 deg / 20)")
    p.add_argument("--steer-time", type=float, default=1.0, help="ramp time to the angle, s")
    p.add_argument("--hold", type=float, default=1.0, help="hold time, s")


def add_return(p: argparse.ArgumentParser) -> None:
    """After the hold: the return ramp and what follows it (after --return, where a command has it)."""
    p.add_argument("--return-time", type=float, default=0.6, help="return ramp time, s")
    p.add_argument("--after", type=float, default=1.5, help="time simulated after the return, s")


# ------------------------------------------------------------------------------------ reading them


def parse_set(items: Sequence[str]) -> dict[str, Any]:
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


def plant_params(args: argparse.Namespace) -> Any:
    """--params SET and --set NAME=VALUE... as PlantParams (else ParamError)."""
    from plant_rt.params import parameter_set

    return parameter_set(args.params).with_overrides(parse_set(args.set))


def manoeuvre(args: argparse.Namespace, **more: Any) -> Any:
    """The manoeuvre group as a hil.driver.Manoeuvre (`more`: what only one command sets)."""
    from hil.driver import Manoeuvre

    if args.speed <= 0:
        raise UsageError(f"--speed must be > 0 km/h, got {args.speed}")
    return Manoeuvre(v_kmh=args.speed, delta_deg=args.angle, t_steer=args.steer_time, t_hold=args.hold,
                     t_return=args.return_time, t_after=args.after, **more)


_BUS_KWARG = re.compile(r"(?P<name>[A-Za-z_][A-Za-z0-9_]*)=(?P<value>.*)")
_BUS_FLAGS = {"interface": "--interface", "channel": "--channel", "bitrate": "--bitrate"}


def bus_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """--bus-kwargs NAME=VALUE... as can.Bus keyword arguments, each value cast as python-can's
    own --bus-kwargs casts it (can.util.cast_from_string: int, float, true/false, else a string)."""
    from can.util import cast_from_string

    out: dict[str, Any] = {}
    for item in args.bus_kwargs:
        m = _BUS_KWARG.fullmatch(item)
        if m is None:
            raise UsageError(f"--bus-kwargs {item!r}: expected NAME=VALUE, e.g. port=43113 (a plan file after "
                             "--bus-kwargs is taken for one: put the plans first, or end the list with --)")
        name = m["name"]
        if name in _BUS_FLAGS:
            raise UsageError(f"--bus-kwargs {item!r}: {name} has its own option, {_BUS_FLAGS[name]}")
        if name in out:
            raise UsageError(f"--bus-kwargs {name} given twice")
        out[name] = cast_from_string(m["value"])
    return out


def open_bus_from(args: argparse.Namespace, contract: Any = None) -> Any:
    """The bus of --interface/--channel/--bitrate/--bus-kwargs; opened for CAN FD where the
    contract has CAN FD frames (--bus-kwargs fd=... decides otherwise)."""
    from hil.contract import open_bus

    kw = bus_kwargs(args)
    if contract is not None and contract.has_fd:
        kw.setdefault("fd", True)
    return open_bus(args.interface, args.channel, bitrate=args.bitrate, **kw)


def apply_realtime(args: argparse.Namespace) -> Any:
    """--fifo/--cpu applied to this process: configure_realtime's report, None without either."""
    if args.fifo is None and args.cpu is None:
        return None
    from hil.nodes import configure_realtime

    return configure_realtime(priority=args.fifo, cpus=None if args.cpu is None else {args.cpu})


@contextmanager
def node_bus(args: argparse.Namespace) -> Iterator[tuple[Any, Any]]:
    """What a node does around its run: load the DBC, apply --fifo/--cpu (their report on stderr),
    open the bus; the bus is shut down on the way out, also after an error or Ctrl-C."""
    contract = contract_from(args)
    report = apply_realtime(args)
    if report is not None:
        print("\n".join(report.lines()), file=sys.stderr)
    bus = open_bus_from(args, contract)
    try:
        yield contract, bus
    finally:
        bus.shutdown()


def load_plans_from(paths: list[str], contract: Any = None) -> list[Any]:
    """The plans named on the command line (files or folders), validated (else PlanError) against
    `contract` (--dbc/--map) or each plan's own. A folder that holds no plan is a mistake in the
    command, not a run that passed or failed."""
    from hil.plans import load_plans, plan_files, vocabulary

    files: list[Path] = []
    for p in paths:
        if not Path(p).exists():
            raise UsageError(f"{p}: no such file or folder")
        if Path(p).is_dir():
            found = plan_files(p)
            if not found:
                raise UsageError(f"no test plans in {p} (*.yaml, *.yml, in sub-folders too)")
            files += found
        else:
            files.append(Path(p))
    # an unreadable plan is a PlanError naming it
    return load_plans(files, vocabulary(contract) if contract is not None else None)


def file_error(e: OSError, path: object = None) -> UsageError:
    """An OSError as one line: the file (`path` where the error names none) and why."""
    return UsageError(f"{e.filename or path}: {e.strerror or e}")
