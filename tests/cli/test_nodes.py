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
