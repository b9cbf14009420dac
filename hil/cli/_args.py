"""The argument groups several commands share, each defined once, and what reads them.

    bus          --interface --channel --bitrate      plant, ecu, doctor; run (the plan's bus overridden)
                 --bus-kwargs                         (more can.Bus keyword arguments, as python-can's tools take them)
                                                      the rest from python-can's configuration (docs/bench.md)
    dbc          --dbc --map                          plant, ecu, doctor, dbc, run, validate
    pacing       --pacing                             plant, ecu
    realtime     --fifo --cpu                         plant, ecu, doctor
    parameters   --params --set                       simulate, plant (plant parameters); ecu (controller)
    manoeuvre    --speed --angle --steer-time --hold  simulate, plant (and --return-time --after)
    live         --live [PORT] --live-host            run, plant (the live view, docs/live.md)
    jobs         --jobs N                             run (parallel processes; plan_jobs)
    plan runs    --log-dir --no-log --json --quiet    run, rerun
                 --timeout
"""

from __future__ import annotations

import argparse
import ipaddress
import re
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import UsageError

PACINGS = ("lockstep", "realtime")
DEFAULT_PLAN_DIR = Path("test_plans")
LIVE_PORT, LIVE_HOST = 8765, "127.0.0.1"  # hil.logs.LIVE_PORT, LIVE_HOST (hil.logs imported lazily, in live_view)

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


def add_live(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", nargs="?", const=LIVE_PORT, default=None, type=_port, metavar="PORT",
                   help=f"serve the run's channels over the Foxglove WebSocket protocol while it runs, on PORT "
                        f"(default {LIVE_PORT}; 0: any free port), for Foxglove or Lichtblick; a lockstep run is "
                        "held to real time to be watched (docs/live.md)")
    p.add_argument("--live-host", default=None, metavar="HOST",
                   help=f"address the live view listens on (default {LIVE_HOST}: this machine only); another "
                        "(e.g. 0.0.0.0) shows the run to anyone who can reach this machine, with no authentication")


def add_jobs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jobs", type=_positive, default=None, metavar="N",
                   help="run the controllers of a plan and the plans in N parallel processes (default: the usable "
                        "cores on a virtual bus; 1 on any other bus or with --live)")


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, found {text!r}")
    return n


def plan_jobs(args: argparse.Namespace, plans: Sequence[Any], buses: Sequence[PlanBus]) -> int:
    """--jobs, else the usable cores; 1 where runs in parallel would meet: on a bus other than
    python-can's virtual one (each process has its own), or with --live (one view). UsageError
    for --jobs > 1 there, naming the bus and its source."""
    from hil.plans import default_jobs

    shared = [(plan, bus) for plan, bus in zip(plans, buses) if bus.interface.typed != "virtual"]
    if args.jobs is None:
        return 1 if shared or args.live is not None else default_jobs()
    if args.jobs > 1 and args.live is not None:
        raise UsageError(f"--jobs {args.jobs}: --live shows one run at a time; use --jobs 1")
    if args.jobs > 1 and shared:
        plan, bus = shared[0]
        raise UsageError(f"--jobs {args.jobs}: {plan.path} runs on {bus.interface} channel {bus.channel.value}, "
                         "where runs in parallel would hear each other; use --jobs 1")
    return args.jobs


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0..65535, found {text!r} (a plan after --live is taken "
                                         "for its port: put the plans first, or give the port)")
    return port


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


def flag_settings(args: argparse.Namespace, kw: dict[str, Any]) -> dict[str, Any]:
    """--interface/--channel/--bitrate and --bus-kwargs (`kw`) as hil.contract.BusSetting's, source "flag"."""
    from hil.contract import BusSetting

    out = {k: BusSetting(k, v, "flag", f"{flag} {v}") for k, flag in _BUS_FLAGS.items()
           if (v := getattr(args, k)) is not None}
    return {**out, **{k: BusSetting(k, v, "flag", f"--bus-kwargs {k}={v}") for k, v in kw.items()}}


def configured(kw: dict[str, Any], *layers: dict[str, Any]) -> dict[str, Any]:
    """The bus settings of `layers` over python-can's configuration, read as can.Bus will read it
    with these --bus-kwargs (config_context=X selects a context, ignore_config=true none)."""
    from hil.contract import bus_settings

    return bus_settings(*layers, context=kw.get("config_context"), ignore_config=bool(kw.get("ignore_config")))


def open_bus_from(args: argparse.Namespace, contract: Any = None) -> Any:
    """The bus of --interface/--channel/--bitrate/--bus-kwargs, the rest as python-can's
    configuration gives it (a misspelt interface is named with its source before anything is
    opened); opened for CAN FD where the contract has CAN FD frames (--bus-kwargs fd=... decides otherwise)."""
    from hil.contract import open_bus

    kw = bus_kwargs(args)
    configured(kw, flag_settings(args, kw))
    if contract is not None and contract.has_fd:
        kw.setdefault("fd", True)
    return open_bus(args.interface, args.channel, bitrate=args.bitrate, **kw)


@dataclass(frozen=True)
class PlanBus:
    """The bus `hil run` opens for one plan, each setting a hil.contract.BusSetting naming its source."""

    interface: Any
    channel: Any
    bitrate: Any
    more: tuple[Any, ...] = ()  # further can.Bus arguments: --bus-kwargs, python-can's configuration

    def options(self) -> dict[str, Any]:
        """RunOptions' interface, channel and bitrate (the channel as written: can.Bus casts it)."""
        return {"interface": self.interface.typed, "channel": str(self.channel.value), "bitrate": self.bitrate.typed}

    def describe(self) -> str:
        virtual = self.interface.typed == "virtual"  # a virtual bus has no bit rate
        shown = [self.interface, self.channel, *(() if virtual else (self.bitrate,)), *self.more]
        head = f"bus {self.interface.typed} {self.channel.value}" + ("" if virtual else f", {self.bitrate.typed} bit/s")
        if all(s.source == "default" for s in shown):
            return f"{head}: the embedded default (no flag, plan, environment or config file names a bus)"
        return f"{head} from " + ", ".join(map(str, shown))


def plan_bus(args: argparse.Namespace, kw: dict[str, Any], plan: Any) -> PlanBus:
    """The bus of `plan` under hil run's flags (`kw`: --bus-kwargs). Interface and bit rate: the
    flag, else the plan's, else python-can's configuration, else virtual and 500 kbit/s. The
    channel: --channel, else the one that goes with the interface: the plan's where the interface
    is the plan's (also as --interface names it) or the default (for virtual, one of its own);
    else python-can's, as can.Bus(interface=...) reads it. UsageError for a bus without a channel."""
    from hil.contract import BusSetting

    b = plan.bus
    written = {k: BusSetting(k, getattr(b, k), "plan", f"bus.{k} {getattr(b, k)} in {plan.path}")
               for k in ("interface", "bitrate") if k in b.given}
    s = configured(kw, flag_settings(args, kw), written)
    interface = s.get("interface") or BusSetting("interface", "virtual", "default", "interface virtual")
    channel = s.get("channel")
    with_plan = interface.source in ("plan", "default") or (  # the plan's channel goes with its interface
        interface.source == "flag" and interface.typed == b.interface)
    if with_plan and (channel is None or channel.source != "flag"):
        channel = (BusSetting("channel", b.channel, "plan", f"bus.channel {b.channel} in {plan.path}")
                   if "channel" in b.given else None)
    if channel is None and interface.typed != "virtual":
        raise UsageError(f"{interface} needs a channel: --channel, CAN_CHANNEL or channel in a python-can "
                         "config file (e.g. can0, vcan0)")
    if channel is None:  # a virtual bus of the plan's own, so that runs never hear each other
        own = "plan" if "interface" in b.given else "default"
        channel = BusSetting("channel", b.channel, own, f"channel {b.channel}, the plan's own")
    bitrate = s.get("bitrate") or BusSetting("bitrate", b.bitrate, "default", f"bitrate {b.bitrate}")
    # fd is the run's to decide (the plan's bus.fd, the contract's FD frames)
    more = tuple(v for k, v in s.items() if k not in ("interface", "channel", "bitrate", "fd"))
    return PlanBus(interface, channel, bitrate, more)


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


@contextmanager
def live_view(args: argparse.Namespace, command: str) -> Iterator[Any]:
    """The hil.logs.LiveView that --live asks for (None without it), its address on stderr; it is
    closed on the way out, also after an error or Ctrl-C."""
    if args.live is None:
        if args.live_host is not None:
            raise UsageError("--live-host needs --live")
        yield None
        return
    from hil.logs import LiveView

    host = args.live_host or LIVE_HOST
    view = LiveView(args.live, host)
    try:
        print(f"hil {command}: live view on {view.url} (Foxglove or Lichtblick: open connection, "
              "Foxglove WebSocket; docs/live.md)", file=sys.stderr)
        if not _loopback(host):
            print(f"hil {command}: warning: the live view listens on {host}: anyone who can reach this "
                  "machine can watch the run (no authentication)", file=sys.stderr)
        yield view
    finally:
        view.close()


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a name
        return host == "localhost"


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
