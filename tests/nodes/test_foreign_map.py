"""The nodes on a map other than the default: a command message of another name, a tick that
carries no plant state, a map without the control message (docs/ecu-integration.md)."""

from __future__ import annotations

from pathlib import Path

from hil.contract import DEFAULT_DBC, DEFAULT_MAP, load_contract
from hil.controllers import make_controller
from hil.driver import Manoeuvre, manoeuvre_demand, open_nodes, run_loop
from hil.nodes import EcuNode, PlantNode
from plant_rt.params import PlantParams


def _contract(tmp_path: Path, rename: dict[str, str] | None = None, drop_line: str = "", drop_message: str = ""):
    """The default DBC and map with names replaced, one map line or one message's block left out."""
    dbc, text = DEFAULT_DBC.read_text("cp1252"), DEFAULT_MAP.read_text()
    for a, b in (rename or {}).items():
        dbc, text = dbc.replace(a, b), text.replace(a, b)
    lines, skip = [], False
    for ln in text.splitlines():
        if ln.startswith("  ") and not ln.startswith("   "):  # a message of the map
            skip = ln.strip() == f"{drop_message}:"
        if not skip and ln.strip() != drop_line:
            lines.append("dbc: m.dbc" if ln.startswith("dbc:") else ln)
    (tmp_path / "m.dbc").write_text(dbc, "cp1252")
    (tmp_path / "m.yaml").write_text("\n".join(lines) + "\n")
    return load_contract(None, tmp_path / "m.yaml")


def test_in_process_loop_on_a_command_message_of_another_name(virtual_bus, tmp_path):
    """open_nodes took the command's receiver by the name EcuCommand (KeyError on any other)."""
    contract = _contract(tmp_path, {"EcuCommand": "SbwCommand"})
    assert contract.role("command").name == "SbwCommand"
    nodes = open_nodes(virtual_bus, contract, PlantParams(), make_controller("ladrc"), period=1e-3,
                       demand=manoeuvre_demand(Manoeuvre()))
    try:
        run_loop(nodes.plant, nodes.ecu, 50)
    finally:
        nodes.close()
    assert nodes.ecu.counters.answered == 50 and nodes.plant.counters.cmd_missed == 0


def _serve(virtual_bus, contract, plant_runs: int, ticks: int) -> EcuNode:
    """One ECU node serving `plant_runs` plant nodes in turn, `ticks` lockstep ticks each."""
    ecu = EcuNode(virtual_bus(), contract, make_controller("ladrc"))
    for _ in range(plant_runs):
        plant = PlantNode(virtual_bus(), contract, demand=manoeuvre_demand(Manoeuvre()))
        run_loop(plant, ecu, ticks)
        assert plant.counters.cmd_missed == 0
    return ecu


def test_a_tick_without_plant_state_does_not_restart_the_ecu(virtual_bus, tmp_path):
    """Without plant_state in the tick the fresh-tick-0 rule cannot apply: the ECU restarted its
    controller every time the tick counter wrapped to 0 (40 times in 600 ticks)."""
    contract = _contract(tmp_path, drop_line="PlantFast_State: plant_state")
    assert contract.role("tick").binding("plant_state") is None
    ecu = _serve(virtual_bus, contract, 1, 600)
    assert ecu.runs == 1 and ecu.counters.answered == 600


def test_a_fresh_tick_0_in_state_init_starts_a_new_run_without_the_control_message(virtual_bus, tmp_path):
    """Where the tick carries the state the rule holds: two plants in turn, no HarnessControl in the
    map, the second plant's tick 0 starts the ECU afresh and every period of both had its command
    (the ECU's last answer to the first plant goes unheard)."""
    contract = _contract(tmp_path, drop_message="HarnessControl")
    assert contract.role("control") is None
    ecu = _serve(virtual_bus, contract, 2, 40)
    assert ecu.runs == 2
