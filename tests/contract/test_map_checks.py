"""I/O map checks at load time: unit conversion of plain-number quantities, custom E2E layouts
(docs/ecu-integration.md, "Writing a map")."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hil.contract import DEFAULT_DBC, DEFAULT_MAP, Codec, ContractError, load_contract


def _write(tmp_path: Path, dbc_sub: tuple[str, str] = ("", ""), map_sub: tuple[str, str] = ("", "")) -> Path:
    dbc, text = DEFAULT_DBC.read_text("cp1252"), DEFAULT_MAP.read_text()
    if dbc_sub[0]:
        assert dbc_sub[0] in dbc
        dbc = dbc.replace(dbc_sub[0], dbc_sub[1])
    if map_sub[0]:
        assert map_sub[0] in text
        text = text.replace(map_sub[0], map_sub[1], 1)
    (tmp_path / "m.dbc").write_text(dbc, "cp1252")
    (tmp_path / "m.yaml").write_text(text.replace("dbc: sbw_hil.dbc", "dbc: m.dbc"))
    return tmp_path / "m.yaml"


def test_a_ratio_in_percent_converts(tmp_path):
    """brake_duty is a ratio whose native unit is "-": a DBC signal in % carries 100 times it
    (it was 'unit '%' does not convert to brake_duty's '-'')."""
    path = _write(tmp_path, ('SG_ BrakeDuty : 52|8@1+ (0.004,0) [0|1] "-"', 'SG_ BrakeDuty : 52|8@1+ (0.4,0) [0|100] "%"'))
    contract = load_contract(None, path)
    assert contract.message("PlantSlow").binding("brake_duty").factor == pytest.approx(100.0)
    # a plain-number quantity still refuses a unit of a dimension it does not have
    path = _write(tmp_path, ('SG_ DriverHandsOff : 60|1@1+ (1,0) [0|1] "-"', 'SG_ DriverHandsOff : 60|1@1+ (1,0) [0|1] "%"'))
    with pytest.raises(ContractError, match=r"m\.yaml:\d+: key 'messages\.PlantSlow\.signals\.DriverHandsOff': "
                                            r"unit '%' does not convert to hands_off's '-'"):
        load_contract(None, path)


def test_a_custom_layout_takes_a_16_bit_data_id(tmp_path):
    """Its CRC covers the data ID as 2 bytes: a P04 data ID above 16 bits was accepted and every
    encode then raised OverflowError."""
    custom = "protection: {profile: P04, data_id: %s, crc: PlantFast_CRC, counter: PlantFast_Counter}"
    old = "  PlantFast:\n    role: tick\n    protection: {profile: P02}"
    path = _write(tmp_path, map_sub=(old, "  PlantFast:\n    role: tick\n    " + custom % "0x12345"))
    with pytest.raises(ContractError) as e:
        load_contract(None, path)
    assert re.fullmatch(r".*m\.yaml:\d+: key 'messages\.PlantFast\.protection\.data_id': "
                        r"a custom layout's CRC covers a 16-bit data ID", str(e.value))
    path = _write(tmp_path, map_sub=(old, "  PlantFast:\n    role: tick\n    " + custom % "0x1234"))
    codec = Codec(load_contract(None, path))
    frame = codec.encode("PlantFast", {"BusVoltage": 12.0}, counter=3)
    _, values, status = codec.decode(0x100, frame, 0.0)
    assert status.valid and values["BusVoltage"] == pytest.approx(12.0) and values["PlantFast_Counter"] == 3



def test_an_echo_signal_holds_every_value_of_the_tick_counter(tmp_path):
    """A tick whose counter counts 0..255 (a custom layout with an 8-bit counter): a 4-bit SeqEcho
    cannot echo it. The map loaded, and in lockstep every command from tick 16 on was stale
    (lockstep timeouts, then "controller silent"); now it is refused at its line."""
    dbc = DEFAULT_DBC.read_text("cp1252")
    lines = [ln for ln in dbc.splitlines() if "PlantFast_State" not in ln]  # its bits become the counter's
    dbc = "\n".join(lines).replace('SG_ PlantFast_Counter : 8|4@1+ (1,0) [0|15]', 'SG_ PlantFast_Counter : 8|8@1+ (1,0) [0|255]')
    (tmp_path / "m.dbc").write_text(dbc + "\n", "cp1252")
    text = DEFAULT_MAP.read_text().replace("dbc: sbw_hil.dbc", "dbc: m.dbc")
    text = "\n".join(ln for ln in text.splitlines() if ln.strip() != "PlantFast_State: plant_state")
    old = "  PlantFast:\n    role: tick\n    protection: {profile: P02}"
    assert old in text
    custom = "  PlantFast:\n    role: tick\n    protection: {profile: P02, crc: PlantFast_CRC, counter: PlantFast_Counter}"
    (tmp_path / "m.yaml").write_text(text.replace(old, custom))
    with pytest.raises(ContractError) as e:
        load_contract(None, tmp_path / "m.yaml")
    assert re.fullmatch(r".*m\.yaml:\d+: key 'messages\.EcuCommand\.signals\.SeqEcho': SeqEcho \(up to 15\) cannot "
                        r"echo PlantFast's counter 0\.\.255 .*", str(e.value))
    (tmp_path / "m.yaml").write_text(text.replace(old, custom).replace("pairing: echo", "pairing: order"))
    assert load_contract(None, tmp_path / "m.yaml").role("tick").protection.modulus == 256
