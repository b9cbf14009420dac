"""The optional brake-chopper request in the command message (dbc/sbw_hil.dbc's
EcuCommand.BrakeChopperRequest, the quantity brake_request): bound by the default map, optional
for any other, and only the command message may carry it."""

from __future__ import annotations

import re

import pytest

from hil.contract import DEFAULT_DBC, DEFAULT_MAP, Codec, ContractError, load_contract

_LINE = "      BrakeChopperRequest: brake_request\n"


def test_the_default_contract_binds_it_in_the_command(contract):
    cmd = contract.role("command")
    b = cmd.binding("brake_request")
    assert cmd.name == "EcuCommand" and b is not None and b.signal == "BrakeChopperRequest"
    sig = cmd.signal("BrakeChopperRequest")
    assert (sig.start, sig.length, sig.minimum, sig.maximum) == (54, 1, 0, 1)
    assert cmd.dlc == 7  # in the two spare bits: the frame, the schedule and the bus load are as before


def test_a_frame_without_a_request_is_the_frame_of_before(contract):
    """Bit 54 is 0 without a request: every frame of the controllers that never request (and of
    an ECU that does not know the signal, the firmware's before it) is byte for byte the same."""
    codec = Codec(contract)
    base = {"SeqEcho": 3, "VoltageDRef": -0.5, "VoltageQRef": 2.25, "CommandMode": 1}
    off = codec.encode("EcuCommand", {**base, "BrakeChopperRequest": 0}, counter=5)
    assert codec.encode("EcuCommand", base, counter=5) == off
    on = codec.encode("EcuCommand", {**base, "BrakeChopperRequest": 1}, counter=5)
    assert on[6] == off[6] | 0x40 and on[1:6] == off[1:6]  # bit 54 = byte 6, bit 6 (and the CRC)
    _, values, status = codec.decode(0x101, on, 0.0)
    assert status.valid and values["BrakeChopperRequest"] == 1


def test_a_map_without_it_loads(tmp_path):
    text = DEFAULT_MAP.read_text()
    assert _LINE in text
    (tmp_path / "m.yaml").write_text(text.replace(_LINE, "").replace("dbc: sbw_hil.dbc", f"dbc: {DEFAULT_DBC}"))
    c = load_contract(None, tmp_path / "m.yaml")
    assert c.carrier("brake_request") is None


def test_only_the_command_message_may_carry_it(tmp_path):
    """The plant applies the request with the command; bound in EcuStatus it would be read and
    never applied: refused at its line."""
    dbc = DEFAULT_DBC.read_text("cp1252")
    head = "BO_ 513 EcuStatus: 8 ECU\n"
    assert head in dbc
    (tmp_path / "m.dbc").write_text(dbc.replace(head, head + ' SG_ StatusBrake : 48|1@1+ (1,0) [0|1] "-" PLANT\n'),
                                    "cp1252")
    text = DEFAULT_MAP.read_text().replace("dbc: sbw_hil.dbc", "dbc: m.dbc").replace(_LINE, "")
    text = text.replace("      ControllerType: controller_type\n",
                        "      ControllerType: controller_type\n      StatusBrake: brake_request\n")
    (tmp_path / "m.yaml").write_text(text)
    with pytest.raises(ContractError) as e:
        load_contract(None, tmp_path / "m.yaml")
    line = text.splitlines().index("      StatusBrake: brake_request") + 1
    assert re.fullmatch(rf".*m\.yaml:{line}: key 'messages\.EcuStatus\.signals\.StatusBrake': brake_request "
                        r"belongs in the command message \(role: command\), which the plant applies", str(e.value))
