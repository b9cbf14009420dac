"""python-can's configuration in the commands that open a bus (hil.cli._args.plan_bus,
open_bus_from): hil run's precedence flag > plan > environment > config file > a virtual bus of
the plan's own, the line on stderr that says where the bus came from, a misspelt interface named
with its source. The autouse fixture no_python_can_config (tests/conftest.py) leaves every test
without a configuration; these set one on purpose: environment variables, a config file put
where python-can 4.6 looks (can.util.CONFIG_FILES)."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import can
import can.util
import pytest

from hil.cli import main
from hil.cli._main import build_parser
from hil.cli import _args
from hil.plans import load_plan
from tests.plans.test_runner import write_plan

BUS_LINE = "bus: {interface: virtual, channel: "  # what write_plan's plans say about their bus


def _plan(tmp_path: Path, bus: str | None, name: str = "p") -> Path:
    """A short plan (tests/plans/test_runner.SHORT) with `bus` as its bus line (None: no bus key)."""
    p = write_plan(tmp_path, name)
    lines = [line for line in p.read_text().splitlines(keepends=True) if not line.startswith(BUS_LINE)]
    p.write_text("".join(lines) if bus is None else "".join(lines).replace("scenario:", f"bus: {bus}\nscenario:", 1))
    return p


def _conf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, text: str) -> Path:
    """A python-can config file where python-can looks for one."""
    path = tmp_path / "can.conf"
    path.write_text(text)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(path)])
    return path


def _resolve(path: Path, *flags: str) -> tuple[_args.PlanBus, str]:
    """The bus hil run would open for the plan at `path`, and the plan's own virtual channel."""
    args = build_parser().parse_args(["run", str(path), *flags])
    plan = load_plan(path)
    return _args.plan_bus(args, _args.bus_kwargs(args), plan), plan.bus.channel


def _summary(bus: _args.PlanBus) -> tuple:
    return ((bus.interface.typed, bus.interface.source), (str(bus.channel.value), bus.channel.source),
            (bus.bitrate.typed, bus.bitrate.source))


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


CONF = ("[default]\ninterface = socketcan\nchannel = can7\nbitrate = 250000\n"
        "[bench]\ninterface = pcan\nchannel = PCAN_USBBUS1\n")


@pytest.mark.parametrize("bus, flags, env, conf, expected", [
    # nothing names a bus: a virtual one of the plan's own
    (None, [], {}, None, (("virtual", "default"), ("<own>", "default"), (500_000, "default"))),
    # a config file, then the environment key by key over it (as can.util.load_config merges them)
    (None, [], {}, CONF, (("socketcan", "config file"), ("can7", "config file"), (250_000, "config file"))),
    (None, [], {"CAN_INTERFACE": "virtual", "CAN_BITRATE": "125000"}, CONF,
     (("virtual", "environment"), ("can7", "config file"), (125_000, "environment"))),
    (None, ["--bus-kwargs", "config_context=bench"], {}, CONF,
     (("pcan", "config file"), ("PCAN_USBBUS1", "config file"), (250_000, "config file"))),
    (None, [], {"CAN_INTERFACE": "virtual"}, None, (("virtual", "environment"), ("<own>", "default"),
                                                     (500_000, "default"))),
    # the plan over the environment and the config file; its channel goes with its interface
    ("{interface: socketcan, channel: vcan3}", [], {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "envch"}, CONF,
     (("socketcan", "plan"), ("vcan3", "plan"), (250_000, "config file"))),
    ("{interface: virtual}", [], {"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "envch"}, None,
     (("virtual", "plan"), ("<own>", "plan"), (500_000, "default"))),
    ("{bitrate: 1 Mbit/s}", [], {"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "vcan1", "CAN_BITRATE": "125000"}, None,
     (("socketcan", "environment"), ("vcan1", "environment"), (1_000_000, "plan"))),
    ("{channel: mine}", [], {}, CONF, (("socketcan", "config file"), ("can7", "config file"),
                                        (250_000, "config file"))),
    ("{channel: mine}", [], {}, None, (("virtual", "default"), ("mine", "plan"), (500_000, "default"))),
    # flags over everything; an interface of a flag takes python-can's channel, as can.Bus(interface=...)
    ("{interface: socketcan, channel: vcan3}", ["--channel", "vcan9", "--bitrate", "125000"], {}, CONF,
     (("socketcan", "plan"), ("vcan9", "flag"), (125_000, "flag"))),
    ("{interface: socketcan, channel: vcan3}", ["--interface", "socketcan"], {"CAN_CHANNEL": "envch"}, None,
     (("socketcan", "flag"), ("vcan3", "plan"), (500_000, "default"))),
    ("{interface: virtual}", ["--interface", "socketcan"], {"CAN_CHANNEL": "envch"}, None,
     (("socketcan", "flag"), ("envch", "environment"), (500_000, "default"))),
    (None, ["--interface", "virtual"], {"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "envch"}, None,
     (("virtual", "flag"), ("<own>", "default"), (500_000, "default"))),
    (None, ["--channel", "flagch"], {"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "envch"}, None,
     (("socketcan", "environment"), ("flagch", "flag"), (500_000, "default"))),
])
def test_hil_run_takes_each_setting_from_the_first_source_that_gives_it(tmp_path, monkeypatch, bus, flags, env, conf,
                                                                         expected):
    """docs/bench.md, "python-can configuration": the precedence, setting by setting."""
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    if conf is not None:
        _conf(tmp_path, monkeypatch, conf)
    got, own = _resolve(_plan(tmp_path, bus), *flags)
    assert _summary(got) == tuple((v, s) if v != "<own>" else (own, s) for v, s in expected)
    assert got.options() == {"interface": expected[0][0], "channel": str(got.channel.value),
                             "bitrate": expected[2][0]}


def test_the_bus_line_names_each_source_and_python_can_s_further_arguments(tmp_path, monkeypatch):
    conf = _conf(tmp_path, monkeypatch, CONF.replace("[bench]", "receive_own_messages = False\n[bench]"))
    monkeypatch.setenv("CAN_CHANNEL", "vcan0")
    monkeypatch.setenv("CAN_CONFIG", '{"port": 43113}')
    plan = _plan(tmp_path, None)
    line = _resolve(plan, "--bitrate", "500000")[0].describe()
    assert line == (f"bus socketcan vcan0, 500000 bit/s from interface = socketcan in {conf} [default] (config file), "
                    "CAN_CHANNEL=vcan0 (environment), --bitrate 500000 (flag), "
                    "port=43113 in CAN_CONFIG (environment), "
                    f"receive_own_messages = False in {conf} [default] (config file)")
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    for name in ("CAN_CHANNEL", "CAN_CONFIG"):
        monkeypatch.delenv(name)
    bus, own = _resolve(plan)
    assert bus.describe() == (f"bus virtual {own}: the embedded default "
                              "(no flag, plan, environment or config file names a bus)")


@pytest.mark.parametrize("argv, env, conf, needle", [
    (["--interface", "virtul"], {}, None,
     "--interface virtul (flag): unknown interface 'virtul'; did you mean 'virtual'?"),
    ([], {"CAN_INTERFACE": "virtul"}, None,
     "CAN_INTERFACE=virtul (environment): unknown interface 'virtul'; did you mean 'virtual'?"),
    ([], {"CAN_CONFIG": '{"interface": "sockectan"}'}, None,
     "interface=sockectan in CAN_CONFIG (environment): unknown interface 'sockectan'; did you mean 'socketcan'?"),
    ([], {}, "[default]\ninterface = virtul\n",
     "interface = virtul in {conf} [default] (config file): unknown interface 'virtul'; did you mean 'virtual'?"),
    (["--bus-kwargs", "config_context=bench"], {}, "[default]\ninterface = virtual\n[bench]\ninterface = pcann\n",
     "interface = pcann in {conf} [bench] (config file): unknown interface 'pcann'; did you mean 'pcan'?"),
    ([], {"CAN_INTERFACE_bench": "kvasr"}, None, None),  # another context's: not read
    (["--interface", "socketcan"], {}, None,
     "--interface socketcan (flag) needs a channel: --channel, CAN_CHANNEL or channel in a python-can config file"),
    ([], {"CAN_INTERFACE": "socketcan"}, None, "CAN_INTERFACE=socketcan (environment) needs a channel"),
    ([], {"CAN_BITRATE": "500k"}, None, "CAN_BITRATE=500k (environment): expected a positive whole number of bit/s"),
])
def test_hil_run_names_a_bad_bus_setting_with_its_source_before_any_run(tmp_path, monkeypatch, argv, env, conf,
                                                                         needle):
    """One line, exit 2, nothing on stdout, no log begun; with the interface left to python-can
    this said "no interface configured"."""
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    if conf is not None:
        conf = _conf(tmp_path, monkeypatch, conf)
    logs = tmp_path / "logs"
    plans = [str(_plan(tmp_path, None, "first")), str(_plan(tmp_path, None, "second"))]
    if needle is None:  # the control: the same command without a bad setting runs
        plans = plans[:1]
    rc, out, err = _cli(["run", *plans, "--log-dir", str(logs), "--quiet", *argv])
    if needle is None:
        assert rc == 0 and "1 of 1 runs passed" in out and list(logs.glob("*.mcap")), err
        return
    assert (rc, out) == (2, "") and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("hil run: error: " + needle.replace("{conf}", str(conf))), err
    assert not logs.exists()


def test_a_run_that_cannot_start_leaves_its_error_the_only_line(tmp_path, monkeypatch):
    """The bus line comes once the run is under way: a misspelt --controller is still one line."""
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    rc, out, err = _cli(["run", str(_plan(tmp_path, None)), "--no-log", "--controller", "ladcr"])
    assert (rc, out, err.count("\n")) == (2, "", 1) and err.startswith("hil run: error: ") and "'ladrc'" in err


@pytest.mark.parametrize("command", [["plant", "--duration", "0.1"], ["ecu", "--duration", "0.1"],
                                     ["doctor", "--seconds", "0.05"]])
def test_the_node_commands_name_a_misspelt_interface_with_its_source(tmp_path, monkeypatch, command):
    """hil plant/ecu (an error) and hil doctor (a finding) read python-can's configuration as can.Bus does."""
    conf = _conf(tmp_path, monkeypatch, "[default]\ninterface = socketcn\nchannel = vcan0\n")
    rc, out, err = _cli(command)
    needle = f"interface = socketcn in {conf} [default] (config file): unknown interface 'socketcn'; " \
             "did you mean 'socketcan'?"
    if command[0] == "doctor":
        assert rc == 1 and f"bus       FAILED: {needle}" in out
    else:
        assert rc == 2 and err.count("\n") == 1 and f"hil {command[0]}: error: {needle}" in err
    if command[0] == "doctor":  # the environment's interface over the file's, the file's channel kept
        monkeypatch.setenv("CAN_INTERFACE", "virtual")
        rc, out, err = _cli(command)
        assert "bus       ok: Virtual bus channel vcan0" in out


def _frames(bus: can.BusABC) -> int:
    n = 0
    while bus.recv(timeout=0) is not None:
        n += 1
    return n


def test_hil_run_opens_the_bus_the_environment_names_and_says_so_on_stderr(tmp_path, monkeypatch, virtual_bus):
    """CAN_INTERFACE/CAN_CHANNEL: the run's frames are on that virtual channel (a listener hears
    them); stdout stays one JSON line per run, the source is on stderr."""
    channel = f"{virtual_bus.channel}-env"
    listener = virtual_bus(channel=channel)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    rc, out, err = _cli(["run", str(_plan(tmp_path, None)), "--no-log", "--json"])
    assert rc == 0, err
    (line,) = out.splitlines()
    assert json.loads(line)["verdict"] == "pass"
    assert err == (f"hil run: p: bus virtual {channel} from CAN_INTERFACE=virtual (environment), "
                   f"CAN_CHANNEL={channel} (environment)\n")
    assert _frames(listener) > 1000  # 1.2 s of PlantFast, EcuCommand ...


def test_hil_run_opens_the_bus_a_config_file_names_unless_the_plan_names_one(tmp_path, monkeypatch, virtual_bus):
    """A config file's bus for the plan without one; the plan that names its bus keeps it (and the
    environment's channel is not used either). Each checked by listeners on the three channels."""
    names = {k: f"{virtual_bus.channel}-{k}" for k in ("file", "env", "plan")}
    ears = {k: virtual_bus(channel=c) for k, c in names.items()}
    conf = _conf(tmp_path, monkeypatch, f"[default]\ninterface = virtual\nchannel = {names['file']}\n")
    rc, out, err = _cli(["run", str(_plan(tmp_path, None, "bare")), "--no-log"])
    assert rc == 0, err
    assert f"hil run: bare: bus virtual {names['file']} from interface = virtual in {conf} [default]" in err
    assert "== bare / ladrc: PASS" in out
    assert {k: _frames(b) > 1000 for k, b in ears.items()} == {"file": True, "env": False, "plan": False}
    monkeypatch.setenv("CAN_CHANNEL", names["env"])
    named = _plan(tmp_path, f"{{interface: virtual, channel: {names['plan']}}}", "named")
    rc, out, err = _cli(["run", str(named), "--no-log", "--json"])
    assert rc == 0, err
    assert f"hil run: named: bus virtual {names['plan']} from bus.interface virtual in {named} (plan)" in err
    assert {k: _frames(b) > 1000 for k, b in ears.items()} == {"file": False, "env": False, "plan": True}
