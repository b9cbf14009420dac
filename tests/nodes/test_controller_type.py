"""EcuStatus.ControllerType: every registered controller has a code of its own, named as the
controller in the DBC's value table, and an ECU node running it sends that code."""

from __future__ import annotations

import pytest

from hil.contract import ControllerType, default_contract
from hil.controllers.registry import CONTROLLERS
from hil.driver import Manoeuvre, TraceRecorder, run_closed_loop
from hil.nodes._ecu import controller_type


def test_every_registered_controller_has_its_own_code() -> None:
    codes = {name: controller_type(name) for name in CONTROLLERS}
    assert ControllerType.EXTERNAL not in codes.values(), codes  # "other" is for an ECU of one's own
    assert len(set(codes.values())) == len(codes), codes
    assert controller_type("someone_elses") is ControllerType.EXTERNAL
    spec = default_contract().message("EcuStatus").signal("ControllerType")
    assert (spec.minimum, spec.maximum) == (min(ControllerType), max(ControllerType))  # every code on the wire


@pytest.mark.parametrize("name", ["traditional", "dissipation"])
def test_the_ecu_node_sends_its_controllers_code(name: str) -> None:
    rec = TraceRecorder(["controller_type"], 100)
    run_closed_loop(Manoeuvre(v_kmh=30.0, delta_deg=5.0, t_return=0.3), name, duration=0.1, observers=[rec])
    sent = set(rec.traces()["controller_type"][50:].tolist())  # EcuStatus every 10 ms: on the bus by now
    assert sent == {float(controller_type(name))}, sent
