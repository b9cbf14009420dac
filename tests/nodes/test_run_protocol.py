"""The run protocol (docs/ecu-integration.md) and lockstep with an ECU in another thread: one ECU
serves any number of runs (HarnessControl start/stop/reset, or a fresh tick 0 for a plant that
does not announce), and command faults the harness injects cost no lockstep wait."""

from __future__ import annotations

import threading

import pytest

from hil.contract import RunControl
from hil.controllers.registry import make_controller
from hil.driver import run_loop
from hil.nodes import EcuNode, FaultSet, FrameFault, PlantNode


@pytest.fixture
def ecu_thread(contract, virtual_bus):
    """An EcuNode (LADRC) answering on its own bus in a thread, as `hil ecu` does in its process."""
    stop = threading.Event()
    ecu = EcuNode(virtual_bus(), contract, make_controller("ladrc"))
    t = threading.Thread(target=ecu.run, kwargs={"stop_event": stop, "recv_timeout": 0.01}, daemon=True)
    t.start()
    yield ecu
    stop.set()
    t.join(5)


def _run(contract, bus, n=120, announce=True, **kw):
    node = PlantNode(bus, contract, lockstep_timeout_s=2.0, **kw)
    if not announce:
        node._control = None  # a harness that ignores the run protocol
    end = run_loop(node, None, n, alive_timeout_s=5.0)
    return node, end


@pytest.mark.parametrize("announce", [True, False], ids=["harness-control", "fresh-tick-0"])
def test_one_ecu_serves_run_after_run(contract, virtual_bus, ecu_thread, announce):
    for i in range(3):
        node, end = _run(contract, virtual_bus(), announce=announce)
        st = node.stats()
        assert end.fault is None and end.periods == 120, (i, end.fault)
        assert st.lockstep_timeouts == st.cmd_missed == 0, i
        # the ECU's answer to the last tick of the run before may reach this run's fresh bus: its
        # echo does not match, it is counted stale and ignored
        assert st.stale_commands <= (1 if i else 0), i
        assert st.e2e_error_count == 0, i
    assert ecu_thread.runs == 3
    assert ecu_thread.stats().e2e_errors()["repeated"] == 0  # tick 0 of a new run is INITIAL, not REPEATED


def test_harness_control_says_start_then_stop(contract, virtual_bus):
    sniffer = virtual_bus()
    node = PlantNode(virtual_bus(), contract, silence_abort_periods=None)
    node.start()
    node.finish()
    from hil.contract import Codec

    codec, seen = Codec(contract), []
    while (m := sniffer.recv(0.0)) is not None:
        name, values, _ = codec.decode(m.arbitration_id, bytes(m.data), 0.0)
        if name == "HarnessControl":
            seen.append((values["RunControl"], values["Pacing"], values["ProtocolVersion"]))
    assert seen == [(RunControl.START, 0, contract.protocol_version), (RunControl.STOP, 0, contract.protocol_version)]


@pytest.mark.parametrize("kind", ["drop", "corrupt", "delay"])
def test_command_faults_against_an_ecu_elsewhere_cost_no_lockstep_wait(contract, virtual_bus, ecu_thread, kind):
    """30 answers taken by the harness itself: the plant does not wait out a timeout for any of
    them and is not 'controller silent'; the commands are missing and the safe state follows."""
    faults = FaultSet(frames=[FrameFault(kind, "EcuCommand", "rx", start=40, stop=70)])
    node, end = _run(contract, virtual_bus(), n=150, faults=faults, silence_abort_periods=10)
    st = node.stats()
    assert end.fault is None and end.periods == 150
    assert st.lockstep_timeouts == 0 and st.faults_injected == 30
    assert st.cmd_missed >= 30 and st.safe_state_entries == 1
