"""The nodes' cyclic frames (PlantSlow, PlantStatus, EcuStatus) built positionally, through the
codec's packer (compiled where it applies), equal the frames of the quantities' dict and
encode() they replace, bit for bit, counters and the FaultFlags window included."""

from __future__ import annotations

import pytest

from hil.contract import packer_kernel
from hil.controllers import make_controller
from hil.controllers.base import ControllerStatus
from hil.driver import Manoeuvre, manoeuvre_demand, run_loop
from hil.driver._observers import Observer
from hil.nodes import EcuNode, PlantNode
from hil.nodes._ecu import _status_encoder


def _dict_frame(node: PlantNode, mc) -> bytes:
    status = any(b.quantity in ("fault_flags", "cmd_timeout_count", "e2e_error_count") for b in mc.spec.bindings)
    return mc.encode(mc.spec.signal_values(node._quantities(status)))


class _Check(Observer):
    """At the chosen periods, each cyclic frame both ways from the same node state."""

    def __init__(self, at: set[int]) -> None:
        self.at, self.checked = at, []

    def after_period(self, plant: PlantNode) -> None:
        if plant.k not in self.at:
            return
        if plant.k == 400:
            plant._window |= 0b1010_0101  # flags for PlantStatus to carry (and reset)
        for _, _, mc, frame in plant._slow:
            window, reported, counter = plant._window, plant._e2e_reported, mc._next_counter
            quantities = plant._quantities
            plant._quantities = None  # the positional builder must not need the dict
            try:
                got = frame()
            finally:
                plant._quantities = quantities
            after = plant._window, mc._next_counter, mc.last_counter
            plant._window, plant._e2e_reported, mc._next_counter = window, reported, counter
            assert _dict_frame(plant, mc) == got, (mc.spec.name, plant.k)
            assert (plant._window, mc._next_counter, mc.last_counter) == after
            self.checked.append((plant.k, mc.spec.name))


@pytest.mark.parametrize("jit", [True, False])
def test_plant_cyclic_frames_equal_the_quantities_dict(virtual_bus, contract, jit):
    plant = PlantNode(virtual_bus(), contract, demand=manoeuvre_demand(Manoeuvre(v_kmh=30.0)), jit=jit)
    ecu = EcuNode(virtual_bus(), contract, make_controller("ladrc"), jit=jit)
    check = _Check({1, 7, 150, 400, 420, 800})  # from rest into the return
    run_loop(plant, ecu, 801, [check])
    assert len(check.checked) == 6 * 2 and len(plant._slow) == 2
    packers = [frame.__globals__["pack"] for _, _, _, frame in plant._slow]
    assert all(("_kernel" in p.__globals__) == (jit and packer_kernel() is not None) for p in packers)


@pytest.mark.parametrize("jit", [True, False])
def test_ecu_status_frame_equals_the_quantities_dict(contract, jit):
    from hil.contract import Codec

    codec_a, codec_b = Codec(contract, node="ecu"), Codec(contract, node="ecu")
    name = next(m.name for m in contract.sent_by("ecu") if m.role != "command" and m.cycle_ms)
    a, b = codec_a.messages[name], codec_b.messages[name]
    fast = _status_encoder(a, 3, jit)
    for s in (ControllerStatus(), ControllerStatus(-1.234e6, 12.34, True, 3), ControllerStatus(5e9, -1.0, False, 9),
              ControllerStatus(2.5e5, 13.6049, 1, 2)):
        q = {"leso_disturbance": s.leso_disturbance, "leso_bus_voltage": s.leso_u_dc,
             "derating": int(bool(s.derating)), "controller_state": int(s.state), "controller_type": 3}
        assert fast(s) == b.encode(b.spec.signal_values(q)), s
    assert a.saturation == b.saturation and a.saturation.encode  # out of range: counted alike


def test_ecu_status_goes_out_on_the_same_ticks_run_after_run(virtual_bus, contract):
    """The ECU's cyclic frames at each tick % cycle == offset of a run, counted afresh when a new
    run starts (the next due tick is reset with the tick count)."""
    ecu = EcuNode(virtual_bus(), contract, make_controller("ladrc"))
    (cyc, off, _, frame), = ecu._cyclic
    sent: list[int] = []
    send = ecu._send
    ecu._send = lambda msg, data: (sent.append(ecu.ticks - 1) if msg is frame else None, send(msg, data))[1]
    for _ in range(2):
        sent.clear()
        plant = PlantNode(virtual_bus(), contract, demand=manoeuvre_demand(Manoeuvre(v_kmh=30.0)))
        run_loop(plant, ecu, 4 * cyc + 3, [])
        assert sent == [t for t in range(4 * cyc + 3) if t % cyc == off]
    assert ecu.runs == 2
