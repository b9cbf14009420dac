"""The third-party ECU (examples/third_party_ecu/ecu.py), written from docs/ecu-integration.md and
the DBC alone, against the bench as the page runs it: `hil run test_plans/return_to_center.yaml
--controller external` over udp_multicast, twice against one ECU process, inside a network
namespace of the test's own (so no frame leaves the machine). Plus fast checks of its E2E and run
protocol against the DBC, with a fake bus."""
from __future__ import annotations

import importlib.util
import io
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ECU_PY = ROOT / "examples" / "third_party_ecu" / "ecu.py"
DBC = ROOT / "dbc" / "sbw_hil.dbc"
GROUP, PORT = "239.74.163.71", 43271  # this test's own; the namespace isolates it anyway


def _load_ecu():
    spec = importlib.util.spec_from_file_location("third_party_ecu", ECU_PY)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


ecu = _load_ecu()


# ------------------------------------------------------------------ fast: contract and protocol

def test_crc8h2f_check_value():
    assert ecu.crc8h2f(b"123456789") == 0xDF


def test_data_id_lists_and_dlcs_match_the_dbc():
    text = DBC.read_text()
    pattern = r'BA_ "E2E_DataIDList" BO_ (\d+) "([0-9A-F]{32})"'
    lists = {int(m[1]): bytes.fromhex(m[2]) for m in re.finditer(pattern, text)}
    dlcs = {int(m[1]): int(m[2]) for m in re.finditer(r"^BO_ (\d+) \w+: (\d+) ", text, re.MULTILINE)}
    assert lists == ecu.DATA_ID_LIST
    assert dlcs == ecu.DLC


class FakeBus:
    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


def _plant_frame(fid, counter, fields):
    word = 0
    for name, value in fields.items():
        word |= ecu.encode(name, value)
    data = bytearray(word.to_bytes(8, "little"))
    data[1] = (data[1] & 0xF0) | counter
    data[0] = ecu.p02_crc(fid, data)
    return ecu.can.Message(arbitration_id=fid, is_extended_id=False, data=data)


def _tick(k, state=1):
    return _plant_frame(ecu.ID_FAST, k % 16, {"PlantFast_State": state, "BusVoltage": 12.0})


def _slow(k):
    return _plant_frame(ecu.ID_SLOW, (k // 10) % 16, {"PlantState": 1, "VehicleSpeed": 30.0})


def _run(node, bus, ticks, first_state=0):
    for k in range(ticks):
        if k % 10 == 0:
            node.handle(_slow(k))
        node.handle(_tick(k, first_state if k == 0 else 1))
    return [m for m in bus.sent]


def test_answers_every_tick_with_dlc7_echo_and_valid_e2e():
    bus = FakeBus()
    node = ecu.Ecu(bus, log=io.StringIO())
    sent = _run(node, bus, 40)
    cmds = [m for m in sent if m.arbitration_id == ecu.ID_CMD]
    status = [m for m in sent if m.arbitration_id == ecu.ID_ECUSTAT]
    assert len(cmds) == 40 and len(status) == 4  # EcuStatus after ticks 5, 15, 25, 35
    assert sent.index(status[0]) == sent.index(cmds[5]) + 1
    for i, m in enumerate(cmds):
        d = bytes(m.data)
        assert len(d) == 7 and d[0] == ecu.p02_crc(ecu.ID_CMD, d)
        assert d[1] & 0x0F == i % 16 and d[1] >> 4 == i % 16  # own counter, SeqEcho
        assert ecu.decode(int.from_bytes(d, "little"), "CommandMode") == 1
    assert [m.data[1] & 0x0F for m in status] == [0, 1, 2, 3]


def test_repeated_or_corrupt_tick_is_not_answered():
    bus = FakeBus()
    node = ecu.Ecu(bus, log=io.StringIO())
    _run(node, bus, 3)
    node.handle(_tick(2))  # REPEATED
    bad = _tick(3)
    bad.data[0] ^= 0xFF  # WRONGCRC
    node.handle(bad)
    assert len([m for m in bus.sent if m.arbitration_id == ecu.ID_CMD]) == 3


def test_fresh_tick_zero_starts_a_new_run_without_harness_control():
    bus = FakeBus()
    node = ecu.Ecu(bus, log=io.StringIO())
    _run(node, bus, 23)
    bus.sent.clear()
    sent = _run(node, bus, 6)  # the plant's counters restart: tick 0 in state init
    cmds = [m for m in sent if m.arbitration_id == ecu.ID_CMD]
    assert [m.data[1] >> 4 for m in cmds] == [0, 1, 2, 3, 4, 5]
    assert node.runs == 1 and node.answered == 6
    # the new run's PlantSlow 0 (sent before its PlantFast 0) is taken as that run's first
    assert node.rx[ecu.ID_SLOW].counts["INITIAL"] == 2


def test_harness_control_start_resets_the_receivers():
    bus = FakeBus()
    node = ecu.Ecu(bus, log=io.StringIO())
    _run(node, bus, 7)
    start = _plant_frame(ecu.ID_HARNESS, 0, {"RunControl": 1, "ProtocolVersion": 2})
    node.handle(start)
    bus.sent.clear()
    sent = _run(node, bus, 3, first_state=1)  # tick 0 is answered even though it is not init
    assert len([m for m in sent if m.arbitration_id == ecu.ID_CMD]) == 3


# ------------------------------------------------------------------ slow: against the bench

def _unshare_prefix():
    if not shutil.which("unshare") or not shutil.which("ip"):
        return None, "unshare or ip not installed"
    for prefix in (["unshare", "-n"], ["unshare", "-rn"]):
        probe = subprocess.run(prefix + ["sh", "-c", "ip link set lo up"], capture_output=True, text=True, check=False)
        if probe.returncode == 0:
            return prefix, ""
    return None, f"unshare -n is not permitted here: {probe.stderr.strip()}"


def _hil():
    here = Path(sys.executable).parent / "hil"
    return str(here) if here.exists() else shutil.which("hil")


@pytest.mark.slow
def test_third_party_ecu_passes_the_main_plan_twice_over_udp_multicast(tmp_path):
    prefix, why = _unshare_prefix()
    if prefix is None:
        pytest.skip(why)
    hil = _hil()
    if hil is None:
        pytest.skip("the hil command is not installed")
    bus = f"--interface udp_multicast --channel {GROUP} --bus-kwargs port={PORT} hop_limit=0"
    run = (f"{shlex.quote(hil)} run test_plans/return_to_center.yaml --controller external {bus}"
           f" --log-dir {shlex.quote(str(tmp_path))} --quiet")
    script = "\n".join([
        "ip link set lo up", "ip link set lo multicast on", "ip route add 239.0.0.0/8 dev lo",
        f"{shlex.quote(sys.executable)} {shlex.quote(str(ECU_PY))} udp_multicast {GROUP} port={PORT} hop_limit=0 &",
        "ECU=$!", "sleep 1",
        f"{run}; echo RC1=$?",
        f"{run}; echo RC2=$?",
        "kill $ECU; wait $ECU; echo ECU_RC=$?",
    ])
    proc = subprocess.Popen(prefix + ["sh", "-c", script], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"the runs did not finish:\n{out}")
    assert "RC1=0" in out and "RC2=0" in out, out
    assert out.count("== return_to_center / external: PASS") == 2, out
    assert "ECU_RC=0" in out, out
    assert "ecu: 2 runs, 8002 commands" in out, out
