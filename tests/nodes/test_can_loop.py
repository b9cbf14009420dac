"""The plant and ECU nodes on python-can's virtual bus: their send schedule, and garbage on the bus
counted by kind without disturbing the loop.

Everything runs in lockstep, so results are exact functions of the seed; no test looks at the
wall clock. (The closed loop itself: tests/driver/test_can_loop.py.)
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from hil.contract import crc_ok
from hil.controllers.base import Command, ControllerStatus
from hil.driver import Observer, run_closed_loop
from hil.nodes import EcuNode, PlantNode
from tests.driver.test_can_loop import SHORT, _assert_same


# ------------------------------------------------------------------ schedule


def test_phase_offsets_on_the_bus(contract, virtual_bus):
    """Slow frames precede PlantFast in their tick; EcuStatus follows the answer to PlantFast k=5
    mod 10; PlantStatus goes in k = 2 mod 100 (DBC GenMsgStartDelayTime)."""
    sniffer = virtual_bus()
    run_closed_loop(SHORT, "ladrc", bus_factory=virtual_bus, duration=0.25, contract=contract)
    frames = []
    while (msg := sniffer.recv(0.0)) is not None:
        frames.append(msg)
    ids = [m.arbitration_id for m in frames]
    fast = [i for i, x in enumerate(ids) if x == 0x100]
    assert len(fast) == 251
    for k, pos in enumerate(fast):
        before = ids[fast[k - 1] + 1: pos] if k else ids[:pos]
        plant_slow = [x for x in before if x in (0x200, 0x300)]
        expect = ([0x200] if k % 10 == 0 else []) + ([0x300] if k % 100 == 2 else [])
        assert plant_slow == expect, k
        ecu = [x for x in before if x in (0x101, 0x201)]
        if k:
            assert ecu == [0x101] + ([0x201] if (k - 1) % 10 == 5 else []), k


# ------------------------------------------------------------------ garbage


class _Hold:
    """A trivial controller: current mode, i_q* = 0 (no dependence on the real controllers)."""

    name = "hold"

    def reset(self) -> None:
        pass

    def step(self, m):
        return Command(2, i_q=0.0)

    def status(self):
        return ControllerStatus()


def test_plant_never_crashes_on_garbage(contract, virtual_bus):
    """Random frames, unknown IDs, wrong DLC, remote/error/extended frames and bad CRCs from a
    third bus instance: all counted by kind, none disturbs the loop."""
    rng = np.random.default_rng(1)
    known = {m.frame_id for m in contract.messages}

    def bad_crc(name):
        spec = contract.message(name)
        data = bytearray(rng.bytes(spec.dlc))
        if crc_ok(bytes(data), spec.data_id_list):
            data[0] ^= 0xFF
        return bytes(data)

    sent = {"unknown": 0, "bad_dlc": 0, "own": 0, "wrong_crc": 0, "remote": 0, "error": 0}
    injector = virtual_bus()

    class Garbage(Observer):
        def after_period(self, node):
            if node.k % 7 == 0:
                inject()

    def inject():
        fid = int(rng.integers(0, 0x800))
        while fid in known:
            fid = int(rng.integers(0, 0x800))
        n = int(rng.integers(0, 9))
        frames = [
            (can.Message(arbitration_id=fid, is_extended_id=False, data=rng.bytes(n)), "unknown"),
            (can.Message(arbitration_id=0x101, is_extended_id=True, data=rng.bytes(7)), "unknown"),
            (can.Message(arbitration_id=0x101, is_extended_id=False, data=rng.bytes(8)), "bad_dlc"),
            (can.Message(arbitration_id=0x101, is_extended_id=False, data=rng.bytes(2)), "bad_dlc"),
            (can.Message(arbitration_id=0x100, is_extended_id=False, data=bad_crc("PlantFast")), "own"),
            (can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True, dlc=7), "remote"),
            (can.Message(arbitration_id=0x0, is_error_frame=True, is_extended_id=False), "error"),
        ]
        frames.append((can.Message(arbitration_id=0x101, is_extended_id=False, data=bad_crc("EcuCommand")),
                       "wrong_crc"))
        for msg, kind in frames:
            injector.send(msg)
            sent[kind] += 1

    res = run_closed_loop(SHORT, "ladrc", bus_factory=virtual_bus, contract=contract, observers=[Garbage()],
                          duration=0.3)
    ps = res.plant_stats
    assert res.fault is None and res.periods == 300
    assert sent["unknown"] > 40
    # injected in ticks 7, 14, ... 294, each batch read in the next tick
    assert ps.unexpected_ids == sent["unknown"]
    assert ps.bad_dlc == sent["bad_dlc"]
    assert ps.own_id_rx == sent["own"]
    assert ps.remote_frames == sent["remote"]
    assert ps.error_frames == sent["error"]
    assert ps.e2e_errors()["wrong_crc"] == sent["wrong_crc"]
    assert ps.cmd_missed == 0 and ps.e2e_errors()["wrong_sequence"] == 0
    # the garbage changed nothing in the physics
    _assert_same(res, run_closed_loop(SHORT, "ladrc", contract=contract, duration=0.3))


def test_ecu_never_crashes_on_garbage(contract, virtual_bus):
    ecu_bus, injector = virtual_bus(), virtual_bus()
    ecu = EcuNode(ecu_bus, contract, _Hold())
    rng = np.random.default_rng(2)
    for _ in range(500):
        fid = int(rng.integers(0, 0x800))
        injector.send(can.Message(arbitration_id=fid, is_extended_id=bool(rng.integers(0, 2)),
                                  data=rng.bytes(int(rng.integers(0, 9)))))
    while ecu.poll(0.0):
        pass
    st = ecu.stats()
    assert st.frames_rx + st.own_id_rx == 500
    assert st.answered <= st.e2e["PlantFast"].initial + st.e2e["PlantFast"].ok


# ------------------------------------------------------------------ nodes directly


def test_plant_node_counts_its_own_echo_as_not_received(contract, virtual_bus):
    bus = virtual_bus(receive_own_messages=True)
    node = PlantNode(bus, contract, silence_abort_periods=None)
    node.start()  # HarnessControl start, tick 0: PlantSlow + PlantFast, all echoed into our own queue
    node.step(0.0)  # reads the three echoes, no command: a lockstep timeout; sends PlantFast 1
    st = node.stats()
    assert st.frames_tx == 4
    assert st.frames_rx == 0 and st.own_id_rx == 3
    assert st.lockstep_timeouts == 1 and st.cmd_missed == 1


def test_plant_node_validates_arguments(contract, virtual_bus):
    bus = virtual_bus()
    with pytest.raises(ValueError, match="pacing"):
        PlantNode(bus, contract, pacing="fast")
    with pytest.raises(ValueError, match="whole number"):
        PlantNode(bus, contract, period=1.5e-4)
