"""python-can's udp_multicast as the cross-process bus where there is no SocketCAN.

Every test runs inside a network namespace of its own, with only a loopback routed for 239.0.0.0/8
(tests/nodes/_netns.py: `unshare -n`, checked to have no interface and no route but lo before the
test body runs), and a UDP port of its own: no frame leaves the machine, and parallel runs do not
hear each other. Where unshare is not permitted the tests skip with the reason. Nothing here
measures time: every wait only bounds a hang.
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from tests.nodes._netns import GROUP, ROOT, in_netns, port

MAIN_PLAN = ROOT / "test_plans" / "return_to_center.yaml"
WAIT_S = 300.0
E2E_CLEAN = "wrong crc 0, repeated 0, wrong sequence 0, some lost 0 (lost 0), timeouts 0"


def _bus(**kw):
    from hil.contract import open_bus

    return open_bus("udp_multicast", GROUP, port=kw.pop("port", port()), **kw)


def _counters(text: str, node: str) -> dict[str, int]:
    """A node's summary line: `plant: N periods, frames tx .. rx ..` or `ecu: answered N PlantFast,
    frames rx .. tx ..`, with its tx errors and own-id frames."""
    pats = {"plant": (r"plant: (\d+) periods, frames tx (\d+) rx (\d+) \(tx errors (\d+), own-id (\d+)\)",
                      ("periods", "tx", "rx", "tx_errors", "own_id")),
            "ecu": (r"ecu: answered (\d+) PlantFast, frames rx (\d+) tx (\d+) \(tx errors (\d+), own-id (\d+)\)",
                    ("answered", "rx", "tx", "tx_errors", "own_id"))}
    pat, keys = pats[node]
    m = re.search(pat, text)
    assert m, f"no {node} summary in:\n{text}"
    return dict(zip(keys, map(int, m.groups())))


class _Proc:
    """A `hil` child process with stdout/stderr in files (no pipe can fill up and block it)."""

    def __init__(self, tmp: Path, name: str, *args: str, env: dict[str, str] | None = None) -> None:
        self.out, self.err = tmp / f"{name}.out", tmp / f"{name}.err"
        with open(self.out, "w") as o, open(self.err, "w") as e:
            self.p = subprocess.Popen([sys.executable, "-m", "hil.cli", *args], stdout=o, stderr=e, cwd=ROOT,
                                      env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})

    def text(self) -> str:
        return f"--- stdout\n{self.out.read_text()}--- stderr\n{self.err.read_text()}"

    def wait_for(self, needle: str) -> None:
        end = time.monotonic() + WAIT_S
        while needle not in self.err.read_text():
            assert self.p.poll() is None, f"exited {self.p.returncode} before {needle!r}:\n{self.text()}"
            assert time.monotonic() < end, f"no {needle!r} after {WAIT_S:g} s:\n{self.text()}"
            time.sleep(0.05)

    def wait(self) -> int:
        try:
            return self.p.wait(WAIT_S)
        finally:
            if self.p.poll() is None:
                self.p.kill()


def _udp(*more: str) -> tuple[str, ...]:
    return ("--interface", "udp_multicast", "--channel", GROUP, *more)


# ------------------------------------------------------------------------------------ in one process


@in_netns
def test_own_frames_come_back_and_the_nodes_ignore_them(tmp_path):
    """udp_multicast loops every frame back to its sender (python-can cannot switch that off:
    receive_own_messages=True is refused, False does not stop the echo). Plant and ECU in one
    process on two udp_multicast buses: each counts its own frames as own_id_rx and nothing
    else, and the run is the virtual bus's bit for bit."""
    import can

    from hil.contract import BusError
    from hil.driver import Manoeuvre, run_closed_loop

    a, b = _bus(), _bus()
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        got_b, got_a = b.recv(10), a.recv(10)
        assert got_b is not None and got_b.arbitration_id == 0x123, "the other bus did not get the frame"
        assert got_a is not None and bytes(got_a.data) == b"\x01\x02", "the sender did not get its echo"
    finally:
        a.shutdown()
        b.shutdown()
    with pytest.raises(BusError, match="receiving own messages is not yet implemented"):
        _bus(receive_own_messages=True)

    man = Manoeuvre(v_kmh=30.0, delta_deg=9.0, t_start=0.05, t_steer=0.1, t_hold=0.05, t_return=0.1, t_after=0.1)
    udp = run_closed_loop(man, "ladrc", bus_factory=_bus, seed=2)
    ref = run_closed_loop(man, "ladrc", seed=2)  # the private virtual bus
    ps, es = udp.plant_stats, udp.ecu_stats
    assert udp.fault is None and ps.lockstep_timeouts == 0 and ps.e2e_error_count == 0, ps.summary()
    assert es.answered == udp.periods and es.e2e_error_count == 0, es.summary()
    # frames_rx is what came from the other node only; the echoes are counted apart, and every
    # frame a node sent came back to it but those sent after its last read
    assert (ps.frames_rx, es.frames_rx) == (ref.plant_stats.frames_rx, ref.ecu_stats.frames_rx)
    assert 0 < ps.frames_tx - ps.own_id_rx <= 3 and 0 <= es.frames_tx - es.own_id_rx <= 3, (ps, es)
    assert ref.plant_stats.own_id_rx == ref.ecu_stats.own_id_rx == 0
    for name in ref.trace:
        assert (udp.trace[name] == ref.trace[name]).all(), name


@in_netns
def test_hop_limit_0_keeps_the_frames_on_this_host(tmp_path):
    """python-can's default hop limit 1 sends each frame out of the interface that routes the
    group (the local network); hop_limit=0 delivers it to this host's sockets only. Checked on a
    veth pair inside the test's namespace (both ends in it), counting UDP packets leaving veth0."""
    import can

    setup = ["ip link add veth0 type veth peer name veth1", "ip addr add 10.99.0.1/24 dev veth0",
             "ip link set veth0 up", "ip link set veth1 up", "ip route del 239.0.0.0/8 dev lo",
             "ip route add 239.0.0.0/8 dev veth0"]
    for cmd in setup:
        r = subprocess.run(cmd.split(), capture_output=True, text=True, timeout=30, check=False)
        if r.returncode != 0 and cmd == setup[0]:
            pytest.skip(f"no veth pair in the namespace: {r.stderr.strip()}")
        assert r.returncode == 0, (cmd, r.stderr)
    out = {}
    for hop_limit in (1, 0):
        sniff = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0003))  # ETH_P_ALL: outgoing too
        sniff.bind(("veth0", 0))
        a, b = _bus(hop_limit=hop_limit), _bus(hop_limit=hop_limit)
        try:
            a.send(can.Message(arbitration_id=0x100 + hop_limit, data=b"\x5a", is_extended_id=False))
            assert b.recv(10) is not None and a.recv(10) is not None, f"hop_limit={hop_limit}: not delivered here"
            sniff.settimeout(0.2)  # bounds the drain only; what counts is what was captured
            n = 0
            try:
                while True:
                    packet = sniff.recv(65535)
                    n += packet[12:14] == b"\x08\x00" and packet[14 + 9] == socket.IPPROTO_UDP  # IPv4, UDP
            except TimeoutError:
                pass
            out[hop_limit] = n
        finally:
            a.shutdown()
            b.shutdown()
            sniff.close()
    assert out == {1: 1, 0: 0}, out


@in_netns
def test_udp_multicast_bus_errors_are_one_line(tmp_path):
    """A channel that is no multicast group, a group no interface routes, no port: one line
    naming interface, channel and cause; `hil plant` exits 2 without a traceback."""
    from hil.cli import main
    from hil.contract import BusError, open_bus

    with pytest.raises(BusError, match=r"interface=udp_multicast channel=can0: channel can0 is not a multicast group"):
        open_bus("udp_multicast", "can0", port=port())
    with pytest.raises(BusError, match="Port config must be inside 0-65535 range"):
        _bus(port=70000)
    err = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(err):
        rc = main(["plant", "--interface", "udp_multicast", "--channel", "127.0.0.1", "--duration", "0.01"])
    assert rc == 2 and err.getvalue().count("\n") == 1 and "not a multicast group" in err.getvalue(), err.getvalue()
    subprocess.run(["ip", "route", "del", "239.0.0.0/8", "dev", "lo"], check=True, timeout=30)
    with pytest.raises(BusError, match=r"cannot join multicast group 239\.74\.163\.2: no interface routes it"):
        _bus()


# ----------------------------------------------------------------------------------- across processes


@pytest.mark.slow
@in_netns
def test_hil_plant_and_hil_ecu_exchange_frames_over_udp_multicast(tmp_path):
    """`hil ecu` and `hil plant` as processes over udp_multicast, 300 lockstep ticks: the ECU takes
    its port from python-can's own configuration (CAN_CONFIG), the plant from --bus-kwargs."""
    p = port()
    ecu = _Proc(tmp_path, "ecu", "ecu", *_udp("--duration", "0.3"), env={"CAN_CONFIG": json.dumps({"port": p})})
    ecu.wait_for(f"hil ecu: ladrc on udp_multicast {GROUP} port={p}")
    plant = _Proc(tmp_path, "plant", "plant", *_udp("--bus-kwargs", f"port={p}", "--duration", "0.3",
                                                    "--lockstep-timeout", "10"))
    assert plant.wait() == 0, plant.text()
    assert ecu.wait() == 0, ecu.text()  # --duration 0.3: it stops after 300 answers
    ps, es = _counters(plant.out.read_text(), "plant"), _counters(ecu.out.read_text(), "ecu")
    assert f"hil plant: udp_multicast {GROUP} port={p}, lockstep" in plant.err.read_text()
    assert ps["periods"] == 300 and es["answered"] == 300, (ps, es)
    assert "missed periods 0, stale 0, timeouts 0, lockstep timeouts 0" in plant.out.read_text(), plant.text()
    assert E2E_CLEAN in plant.out.read_text() and E2E_CLEAN in ecu.out.read_text()
    assert es["tx"] == ps["rx"] and ps["tx_errors"] == es["tx_errors"] == 0, (ps, es)
    assert 0 < ps["tx"] - ps["own_id"] <= 3 and 0 <= es["tx"] - es["own_id"] <= 3, (ps, es)  # echoes ignored


@pytest.mark.slow
@in_netns
def test_hil_ecu_serves_hil_run_controller_external_over_udp_multicast(tmp_path):
    """The main plan with `--controller external` against `hil ecu` in another process, over
    udp_multicast: the verdict is pass and hil run exits 0; the ECU read every plant frame."""
    p = port()
    ecu = _Proc(tmp_path, "ecu", "ecu", *_udp("--bus-kwargs", f"port={p}"))
    ecu.wait_for("hil ecu: ladrc on udp_multicast")
    run = _Proc(tmp_path, "run", "run", str(MAIN_PLAN), "--controller", "external",
                *_udp("--bus-kwargs", f"port={p}", "--no-log", "--json"))
    assert run.wait() == 0, run.text()
    (line,) = [x for x in run.out.read_text().splitlines() if x.startswith("{")]
    out = json.loads(line)
    assert out["verdict"] == "pass" and out["controller"] == "external", out
    assert out["metrics"]["u_dc_max"] < 13.6 and out["metrics"]["E_R"] == 0.0 and out["metrics"]["e2e_errors"] == 0
    ecu.p.send_signal(signal.SIGINT)
    assert ecu.wait() == 130, ecu.text()
    es = _counters(ecu.out.read_text(), "ecu")
    assert es["rx"] == out["metrics"]["frames_tx"] and es["own_id"] == es["tx"], (es, out["metrics"])
    assert E2E_CLEAN in ecu.out.read_text(), ecu.text()
