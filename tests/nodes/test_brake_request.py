"""The brake-chopper request through the nodes: the ECU node sends Command.brake_request as
EcuCommand.BrakeChopperRequest, the plant node applies it with the command it answers (held
over a missed period as the voltages are), never in safe state, and not at all on a map that
leaves it out (docs/ecu-integration.md)."""

from __future__ import annotations

import pytest

from hil.contract import DEFAULT_DBC, DEFAULT_MAP, load_contract
from hil.controllers.base import Command, ControllerStatus
from hil.driver import Observer, run_loop
from hil.nodes import EcuNode, FaultSet, FrameFault, PlantNode
from plant_rt import model as M


class _Requester:
    """Current mode, i_q* = 0; requests the chopper in ECU ticks start <= k < stop."""

    name = "requester"

    def __init__(self, start: int, stop: int) -> None:
        self.start, self.stop, self.k = start, stop, 0

    def reset(self) -> None:
        self.k = 0

    def step(self, m):
        k, self.k = self.k, self.k + 1
        return Command(2, i_q=0.0, brake_request=self.start <= k < self.stop)

    def status(self):
        return ControllerStatus()


class _Duty(Observer):
    def __init__(self) -> None:
        self.duty: list[float] = []
        self.request: list[int] = []

    def after_period(self, node) -> None:
        self.duty.append(float(node.plant.aux[M.A_DUTY]))
        self.request.append(int(node.command[4]))


def _run(contract, virtual_bus, n=60, faults=None):
    plant = PlantNode(virtual_bus(), contract, faults=faults)
    ecu = EcuNode(virtual_bus(), contract, _Requester(20, 30))
    rec = _Duty()
    run_loop(plant, ecu, n, [rec])
    return plant, rec


def test_the_request_closes_the_chopper_for_the_periods_it_answers(contract, virtual_bus):
    """The command answering tick k acts in period k+1: requests of ticks 20-29 close the
    switch in periods 21-30 (after_period index k is period k+1), and only there."""
    plant, rec = _run(contract, virtual_bus)
    on = [i for i, d in enumerate(rec.duty) if d > 0.0]
    assert on == list(range(20, 30))
    assert all(rec.duty[i] == 1.0 for i in on) and rec.request == [int(d > 0) for d in rec.duty]
    led = plant.plant.ledger()
    assert led.E_R == pytest.approx(12.0**2 / 10.0 * 0.010, rel=0.02)  # 10 ms at ~12 V into 10 ohm


def test_a_missed_command_holds_it_and_safe_state_drops_it(contract, virtual_bus):
    """The commands collected from tick 23 on are dropped: periods 23 and 24 run on the held
    command of tick 21 (zero-order hold, like the voltages), request included; the third miss
    puts the plant in safe state (period 25), where the chopper opens while the ECU still
    requests (eq (17) alone guards the bus)."""
    faults = FaultSet(frames=[FrameFault("drop", "EcuCommand", "rx", start=23, stop=31)])
    plant, rec = _run(contract, virtual_bus, faults=faults)
    assert [i for i, d in enumerate(rec.duty) if d > 0.0] == [20, 21, 22, 23]  # periods 21-24
    assert plant.counters.safe_state_entries == 1


def test_a_map_without_it_never_requests(tmp_path, virtual_bus):
    text = DEFAULT_MAP.read_text().replace("      BrakeChopperRequest: brake_request\n", "")
    (tmp_path / "m.yaml").write_text(text.replace("dbc: sbw_hil.dbc", f"dbc: {DEFAULT_DBC}"))
    c = load_contract(None, tmp_path / "m.yaml")
    plant, rec = _run(c, virtual_bus)
    assert max(rec.duty) == 0.0 and plant.plant.ledger().E_R == 0.0
