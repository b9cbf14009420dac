"""`hil plant` and `hil ecu` (hil.cli._nodes): usage errors, and the two closing the loop on a
virtual bus."""

from __future__ import annotations

import io
import re
import threading
from contextlib import redirect_stderr, redirect_stdout

import can
import can.interfaces.virtual
import pytest

from hil.cli import main as cli_main


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = cli_main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("argv, needle", [
    (["ecu", "--controller", "lardc", "--interface", "virtual", "--channel", "c"], "did you mean 'ladrc'"),
    (["plant", "--interface", "socketcn", "--channel", "vcan0"], "did you mean 'socketcan'"),
    (["plant", "--interface", "virtual", "--channel", "c", "--set", "bus.C_dcc=1"], "did you mean 'bus.C_dc'"),
    (["plant", "--interface", "virtual", "--channel", "c", "--set", "bus.C_dc"], "NAME=VALUE"),
    (["ecu", "--interface", "virtual", "--channel", "c", "--set", "nosuch=1"], "nosuch"),
    (["plant", "--interface", "virtual", "--channel", "c", "--bus-kwargs", "port"], "expected NAME=VALUE"),
    (["ecu", "--interface", "virtual", "--bus-kwargs", "channel=c"], "channel has its own option, --channel"),
    (["plant", "--interface", "virtual", "--channel", "c", "--bus-kwargs", "port=1", "port=2"], "port given twice"),
    (["run", "--interface", "udp_multicast", "--bus-kwargs", "port=1", "plan.yaml"], "put the plans first"),
    (["doctor", "--interface", "virtual", "--channel", "c", "--bus-kwargs", "9=1"], "--bus-kwargs '9=1'"),
])
def test_cli_usage_errors_are_one_line_exit_2(argv, needle):
    rc, out, err = _cli(argv)
    assert rc == 2
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_cli_plant_and_ecu_close_the_loop(capsys):
    channel = "sbw-hil-cli-test"
    rcs = {}
    worker = threading.Thread(target=lambda: rcs.setdefault("ecu", cli_main(
        ["ecu", "--interface", "virtual", "--channel", channel, "--duration", "0.3",
         "--bus-kwargs", "receive_own_messages=true"])))  # python-can's keyword, passed on: its echo counted
    worker.start()
    # the ECU's bus must exist before the plant sends tick 0 (a virtual bus keeps no history)
    while channel not in can.interfaces.virtual.channels and worker.is_alive():
        worker.join(0.001)
    rcs["plant"] = cli_main(["plant", "--interface", "virtual", "--channel", channel, "--duration", "0.3"])
    worker.join()
    out = capsys.readouterr().out  # both nodes print to the same stdout
    assert rcs == {"ecu": 0, "plant": 0}
    assert "plant: 300 periods" in out and "missed periods 0" in out and "E_SAT_ava" in out
    assert "ecu: answered 300 PlantFast" in out
    ecu_tx, own = map(int, re.search(r"ecu: answered 300 PlantFast, frames rx \d+ tx (\d+) \(tx errors 0, own-id (\d+)",
                                     out).groups())
    assert own == ecu_tx - 1 and ecu_tx > 300  # all but the echo of its last answer, after which it stopped


def test_a_contract_with_can_fd_frames_opens_an_fd_bus(monkeypatch):
    """hil ecu/plant/doctor (hil.cli._args.open_bus_from) and hil run (the runner's bus factory) open
    the bus for CAN FD where the contract has an FD frame (SocketCAN sends none otherwise); an
    explicit --bus-kwargs fd=... and a classic contract are left as they are."""
    import argparse
    from pathlib import Path

    import hil.contract
    import hil.plans._runner as runner
    from hil.cli import _args
    from hil.contract import load_contract
    from hil.plans import RunOptions, load_plan

    root = Path(__file__).resolve().parents[2]
    oem = load_contract(map_path=root / "dbc" / "examples" / "oem_sbw" / "map.yaml")
    seen: list[dict] = []
    fake = lambda interface, channel, **kw: seen.append(kw)  # noqa: E731
    monkeypatch.setattr(hil.contract, "open_bus", fake)
    monkeypatch.setattr(runner, "open_bus", fake)

    def args(*kw: str) -> argparse.Namespace:
        return argparse.Namespace(interface="socketcan", channel="vcan0", bitrate=None, bus_kwargs=list(kw))

    _args.open_bus_from(args(), oem)
    _args.open_bus_from(args("fd=false"), oem)
    _args.open_bus_from(args(), load_contract())
    assert [k.get("fd") for k in seen] == [True, False, None]
    plan = load_plan(root / "test_plans" / "return_to_center.yaml")
    for contract in (oem, load_contract()):
        runner._bus_factory(plan, RunOptions(interface="socketcan", channel="vcan0"), contract)[0]()
    assert [k["fd"] for k in seen[3:]] == [True, False]
