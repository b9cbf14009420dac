"""`hil doctor` (hil.cli._doctor) on the host: its verdict criteria, no probing next to a running
plant, the command line. (Its round trip to the C ECU: tests/nodes/test_firmware_host.py; on
SocketCAN: tests/nodes/test_socketcan.py.)"""

from __future__ import annotations

import uuid

import can

from hil.contract import Codec


def _stats(p99_us: float, max_us: float, skipped: int = 0):
    from hil.nodes import PacingStats

    return PacingStats(mode="realtime", catch_up="skip", period_ns=1_000_000, miss_threshold_ns=500_000,
                       ticks=1000, lateness_p50_us=p99_us / 2, lateness_p99_us=p99_us, lateness_max_us=max_us,
                       deadline_misses=skipped, overruns=0, skipped_ticks=skipped, behind_ticks=0,
                       longest_stall_ms=1.0 + max_us / 1e3)


def test_doctor_verdict_criteria():
    from hil.cli._doctor import Rtt, verdict

    fast = Rtt(sent=32, answered=32, samples_ms=[0.2] * 32)
    assert verdict(1000, True, _stats(150, 900), fast).trusted
    assert verdict(1000, True, _stats(150, 900), None).trusted  # no ECU: host criteria only
    v = verdict(1000, True, _stats(250, 900), fast)  # p99 >= 20 % of the period
    assert not v.trusted and "p99" in v.reasons[0]
    assert not verdict(1000, True, _stats(150, 1000), fast).trusted  # a stall of one period
    assert not verdict(1000, True, _stats(150, 900, skipped=1), fast).trusted
    assert not verdict(1000, False, _stats(150, 900), None).trusted  # no bus
    slow = Rtt(sent=32, answered=32, samples_ms=[0.2] * 31 + [0.6])
    assert not verdict(1000, True, _stats(150, 900), slow).trusted  # round trip >= T/2
    assert verdict(500, True, _stats(350, 1900), slow).trusted  # ... which is fine at 500 Hz
    lossy = Rtt(sent=32, answered=31, samples_ms=[0.2] * 31)
    assert not verdict(1000, True, _stats(150, 900), lossy).trusted


def test_doctor_does_not_probe_next_to_a_running_plant(contract, virtual_bus):
    from hil.cli._doctor import measure_rtt

    plant, probe = virtual_bus(), virtual_bus()
    plant.send(can.Message(arbitration_id=0x100, is_extended_id=False,
                           data=Codec(contract).encode("PlantFast", {})))
    rtt = measure_rtt(probe, contract, listen_s=0.5)
    assert rtt.sent == 0 and "plant is already" in rtt.skipped


def test_doctor_command_line(capsys):
    from hil.cli import main

    rc = main(["doctor", "--interface", "virtual", "--channel", f"doctor-{uuid.uuid4().hex[:8]}", "--seconds", "0.05"])
    out = capsys.readouterr().out
    assert rc in (0, 1)  # the verdict depends on this machine's timing: not asserted
    assert "bus       ok" in out and "pacing    realtime 1000 Hz" in out and "no answering ECU" in out
    assert ("verdict   TRUSTED" in out) == (rc == 0) and ("verdict   NOT TRUSTED" in out) == (rc == 1)
    rc = main(["doctor", "--interface", "nosuch_interface", "--channel", "x", "--seconds", "0.05"])
    out = capsys.readouterr().out
    assert rc == 1 and "bus       FAILED: --interface nosuch_interface (flag): unknown interface" in out
    assert main(["doctor", "--rate", "0"]) == 2


def test_doctor_probes_an_ecu_on_another_contract(virtual_bus):
    """The example OEM contract: the probes are its CAN FD tick (P05 counters 0..31), the answers
    its Motorola command echoing them; the report names the contract's messages."""
    import threading
    from pathlib import Path

    from hil.cli._doctor import N_PROBES, measure_rtt
    from hil.contract import load_contract
    from hil.controllers.registry import make_controller
    from hil.nodes import EcuNode
    from plant_rt.params import PlantParams

    oem = load_contract(map_path=Path(__file__).resolve().parents[2] / "dbc" / "examples" / "oem_sbw" / "map.yaml")
    ecu = EcuNode(virtual_bus(), oem, make_controller("ladrc", PlantParams(), T=1e-3))
    stop = threading.Event()
    th = threading.Thread(target=ecu.run, args=(stop,), daemon=True)
    th.start()
    try:
        rtt = measure_rtt(virtual_bus(), oem, listen_s=0.05, timeout_s=5.0)
    finally:
        stop.set()
        th.join(10)
    assert rtt.answered == rtt.sent == N_PROBES, rtt.line()
    assert rtt.line().startswith(f"round trip VDM_SteerActuatorState -> SBW_ActuatorCmd over {N_PROBES}/{N_PROBES}")
    st = ecu.stats()
    assert st.answered == N_PROBES and st.e2e["VDM_SteerActuatorState"].wrong_crc == 0
