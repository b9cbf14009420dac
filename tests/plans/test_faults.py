"""A plan's corrupt faults flip the bit the message's protection says (hil.plans._faults): the
lowest bit of its CRC or counter wherever the contract's map puts them, on the default contract
(P02: byte 0, the low nibble of byte 1) as on the example OEM contract (P05, P01, a counter
signal)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.contract import load_contract
from hil.errors import RunError
from hil.plans import load_plan, vocabulary
from hil.plans._faults import fault_set

OEM_MAP = Path(__file__).resolve().parents[2] / "dbc" / "examples" / "oem_sbw" / "map.yaml"
PLAN = """\
name: corrupt_everywhere
duration: 2 s
scenario:
  speed: 30 km/h
  steering:
    - {hold: 2 s}
controllers: ladrc
faults:
%s
assertions:
  - {bus: e2e_errors, at_least: 1}
"""


@pytest.fixture(scope="module")
def oem():
    return load_contract(map_path=OEM_MAP)


def _corrupted(tmp_path: Path, contract, faults: list[str]) -> list[tuple[str, str, int, int]]:
    path = tmp_path / "plan.yaml"
    path.write_text(PLAN % "\n".join(f"  - {{at: 1 s, duration: 10 ms, kind: corrupt, {f}}}" for f in faults))
    frames = fault_set(load_plan(path, vocabulary(contract)), contract)[0].frames
    return [(f.message, f.direction, f.byte, f.mask) for f in frames]


def test_default_contract_corrupts_the_p02_crc_and_counter(tmp_path, contract):
    assert _corrupted(tmp_path, contract, ["message: EcuCommand, what: crc", "message: EcuCommand, what: counter",
                                           "message: tick, what: data"]) == [
        ("EcuCommand", "rx", 0, 0x01), ("EcuCommand", "rx", 1, 0x01), ("PlantFast", "tx", -1, 0x01)]


def test_oem_contract_corrupts_where_each_protection_puts_crc_and_counter(tmp_path, oem):
    got = _corrupted(tmp_path, oem, [
        "message: command, what: crc",  # P01: CRC8 byte 0
        "message: command, what: counter",  # P01: counter in the low nibble of byte 1
        "message: tick, what: crc",  # P05: CRC16 bytes 0-1
        "message: tick, what: counter",  # P05: counter byte 2
        "message: VDM_SteerAngleState, what: counter",  # the counter signal at bits 60..63
        "message: EcuCommand, what: counter",  # the default contract's name for the command
    ])
    assert got == [("SBW_ActuatorCmd", "rx", 0, 0x01), ("SBW_ActuatorCmd", "rx", 1, 0x01),
                   ("VDM_SteerActuatorState", "tx", 0, 0x01), ("VDM_SteerActuatorState", "tx", 2, 0x01),
                   ("VDM_SteerAngleState", "tx", 7, 0x10), ("SBW_ActuatorCmd", "rx", 1, 0x01)]


@pytest.mark.parametrize("fault, kind", [("message: ecu_status, what: crc", "none"),
                                         ("message: VDM_SteerAngleState, what: crc", "counter")])
def test_a_crc_the_protection_lacks_is_a_run_error(tmp_path, oem, fault, kind):
    with pytest.raises(RunError, match=rf"plan.yaml:\d+: .*has no crc to corrupt \(its protection: {kind}\)"):
        _corrupted(tmp_path, oem, [fault])
