"""The CAN contract dbc/sbw_hil.dbc and its codec (hil/dbc.py)."""

from __future__ import annotations

import math
import random
from pathlib import Path

import cantools
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from hil.contract._dbc import (
    DEFAULT_DBC,
    Codec,
    CommandMode,
    ContractError,
    ControllerState,
    ControllerType,
    FrameStatus,
    Pacing,
    PlantState,
    RunControl,
    bus_load,
    busiest_tick,
    fd_frame_bits,
    format_schedule,
    frame_bits,
    load_contract,
    schedule,
)
from hil.contract import E2EStatus

DBC_PATH = Path(__file__).resolve().parents[2] / "dbc" / "sbw_hil.dbc"

# name: (id, sender, dlc, cycle ms) as specified in docs/can.md
EXPECTED = {
    "HarnessControl": (0x010, "HARNESS", 8, 0),
    "PlantFast": (0x100, "PLANT", 8, 1),
    "EcuCommand": (0x101, "ECU", 7, 1),
    "PlantSlow": (0x200, "PLANT", 8, 10),
    "EcuStatus": (0x201, "ECU", 8, 10),
    "PlantStatus": (0x300, "PLANT", 8, 100),
}

# Sensor accuracy the resolution must at least match.
ACCURACY = {
    ("PlantFast", "BusVoltage"): 0.05,
    ("PlantFast", "CurrentQ"): 0.05,
    ("PlantFast", "CurrentD"): 0.05,
    ("EcuCommand", "CurrentQRef"): 0.05,
    ("EcuStatus", "LesoBusVoltage"): 0.05,
    ("PlantSlow", "SteerAngle"): 0.1,
    ("PlantSlow", "SteerAngleCmd"): 0.1,
}


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH), strict=True)


def test_default_path_is_the_repo_dbc(contract) -> None:
    assert DEFAULT_DBC == DBC_PATH
    assert contract.path == DBC_PATH
    assert contract.protocol_version == 2
    assert contract.bitrate == 500_000


def test_strict_load_nodes_and_messages(db) -> None:
    assert sorted(n.name for n in db.nodes) == ["ECU", "HARNESS", "PLANT"]
    assert {m.name for m in db.messages} == set(EXPECTED)
    for m in db.messages:
        frame_id, sender, dlc, _ = EXPECTED[m.name]
        assert (m.frame_id, m.senders, m.length) == (frame_id, [sender], dlc)
        assert not m.is_extended_frame and not m.is_fd
    mapped = {m.name: {b.signal for b in m.bindings} for m in load_contract().messages}
    for m in db.messages:  # the default map binds signals of every message
        assert mapped[m.name] and mapped[m.name] <= {s.name for s in m.signals}


def test_every_signal_has_unit_range_intel_order(db) -> None:
    for m in db.messages:
        for s in m.signals:
            where = f"{m.name}.{s.name}"
            assert s.unit, where
            assert s.minimum is not None and s.maximum is not None, where
            assert s.minimum < s.maximum, where
            assert s.byte_order == "little_endian", where
            raw_lo = -(1 << (s.length - 1)) if s.is_signed else 0
            raw_hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            assert raw_lo * s.scale + s.offset <= s.minimum + 1e-9, where
            assert s.maximum <= raw_hi * s.scale + s.offset + 1e-9, where


def test_e2e_layout_cycle_time_and_data_id_lists(db) -> None:
    lists = {}
    for m in db.messages:
        crc = m.get_signal_by_name(f"{m.name}_CRC")
        counter = m.get_signal_by_name(f"{m.name}_Counter")
        assert (crc.start, crc.length, crc.is_signed) == (0, 8, False)
        assert (counter.start, counter.length, counter.is_signed) == (8, 4, False)
        attrs = m.dbc.attributes
        assert attrs["GenMsgCycleTime"].value == EXPECTED[m.name][3]
        text = attrs["E2E_DataIDList"].value
        assert len(text) == 32
        ids = bytes.fromhex(text)
        # Documented rule: byte k = (7*id + 59*(id >> 8) + 17*k) & 0xFF.
        fid = m.frame_id
        assert ids == bytes((7 * fid + 59 * (fid >> 8) + 17 * k) & 0xFF for k in range(16))
        lists[m.name] = ids
    # Masquerade protection: no two messages share a data ID at the same counter value.
    names = sorted(lists)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert all(x != y for x, y in zip(lists[a], lists[b])), (a, b)


def test_contract_parses_cycle_and_ids(contract, db) -> None:
    for spec in contract.messages:
        assert spec.cycle_ms == EXPECTED[spec.name][3]
        assert spec.data_id_list.hex().upper() == (
            db.get_message_by_name(spec.name).dbc.attributes["E2E_DataIDList"].value
        )


def test_resolution_at_least_sensor_accuracy(db) -> None:
    for (msg, sig), accuracy in ACCURACY.items():
        s = db.get_message_by_name(msg).get_signal_by_name(sig)
        assert s.scale <= accuracy, (msg, sig, s.scale)


def test_value_tables_match_python_enums(db) -> None:
    def table(msg: str, sig: str) -> dict[int, str]:
        choices = db.get_message_by_name(msg).get_signal_by_name(sig).choices
        return {int(k): str(v) for k, v in choices.items()}

    assert table("PlantSlow", "PlantState") == {e.value: e.name.lower() for e in PlantState}
    assert table("PlantFast", "PlantFast_State") == {e.value: e.name.lower() for e in PlantState}
    assert table("EcuCommand", "CommandMode") == {e.value: e.name.lower() for e in CommandMode}
    assert table("EcuStatus", "ControllerState") == {
        e.value: e.name.lower() for e in ControllerState
    }
    assert table("EcuStatus", "ControllerType") == {e.value: e.name.lower() for e in ControllerType}
    assert table("HarnessControl", "RunControl") == {e.value: e.name.lower() for e in RunControl}
    assert table("HarnessControl", "Pacing") == {e.value: e.name.lower() for e in Pacing}


def test_bus_load_below_60_percent_computed_from_dlcs(db, contract) -> None:
    bitrate = 500_000
    bits_per_s = 0.0
    for m in db.messages:
        cycle = m.dbc.attributes["GenMsgCycleTime"].value
        if cycle:
            bits_per_s += (55 + 10 * m.length) * 1000.0 / cycle
    expected = 100.0 * bits_per_s / bitrate
    assert expected <= 60.0
    assert bus_load(contract, bitrate) == pytest.approx(expected)
    assert expected == pytest.approx(57.67, abs=0.01)
    rows = schedule(contract, bitrate)
    assert [r.frame_id for r in rows] == sorted(r.frame_id for r in rows)
    fast = next(r for r in rows if r.message == "PlantFast")
    assert (fast.bits_per_frame, fast.load_percent) == (135, pytest.approx(27.0))
    text = format_schedule(contract, bitrate)
    assert "57.67 %" in text and ": OK" in text
    assert "TOO HIGH" in format_schedule(contract, 250_000)


def test_busiest_tick_fits_one_millisecond(contract, tmp_path) -> None:
    tick = busiest_tick(contract, 500_000)
    # PlantFast + EcuCommand + one 10 ms frame: (135 + 125 + 135) bits at 2 us/bit.
    assert (tick.bits, tick.wire_us) == (395, pytest.approx(790.0))
    assert "fits the 1 ms tick" in format_schedule(contract, 500_000)
    # Without the start delays every cyclic frame lands in tick 0: 1330 us, too long.
    text = "\n".join(
        ln for ln in DBC_PATH.read_text().splitlines() if 'GenMsgStartDelayTime" BO_' not in ln
    )
    path = tmp_path / "no_offsets.dbc"
    path.write_text(text)
    burst = busiest_tick(load_contract(path), 500_000)
    assert (burst.tick, burst.bits) == (0, 665)
    assert dbc_command(str(path), 500_000) == 1


def test_frame_lengths_of_29_bit_and_can_fd_frames() -> None:
    """Worst-case bits: classic 55 + 10 n (11-bit ID), 80 + 10 n (29-bit); CAN FD as (nominal,
    data phase): SOF..BRS with stuffing + ACK/EOF/IFS, and ESI/DLC/data with stuffing + stuff count,
    CRC17 (up to 16 bytes) or CRC21 with fixed stuff bits + CRC delimiter."""
    assert (frame_bits(8), frame_bits(8, extended=True), frame_bits(0, extended=True)) == (135, 160, 80)
    assert fd_frame_bits(8) == (33, 5 + 64 + 17 + 21 + 6 + 1)
    assert fd_frame_bits(16) == (33, 194) and fd_frame_bits(16, extended=True) == (56, 194)
    assert fd_frame_bits(64) == (33, 5 + 512 + 129 + 25 + 7 + 1)


def test_can_fd_frames_count_their_data_phase_at_the_data_bitrate(tmp_path) -> None:
    """The example OEM matrix: a 16-byte CAN FD tick at 500 kbit/s with a 2 Mbit/s data phase
    (BaudrateCANFD) is 33 bits + 194 bits = 66 + 97 us; a 29-bit frame 160 bits."""
    oem = load_contract(map_path=DBC_PATH.parent / "examples" / "oem_sbw" / "map.yaml")
    assert oem.data_bitrate == 2_000_000 and oem.has_fd and not load_contract().has_fd
    rows = {r.message: r for r in schedule(oem, 500_000)}
    tick, diag = rows["VDM_SteerActuatorState"], rows["VDM_DiagState"]
    assert (tick.is_fd, tick.bits_per_frame, tick.wire_us, tick.load_percent) == (
        True, 227, pytest.approx(163.0), pytest.approx(16.3))
    assert (diag.is_extended, diag.bits_per_frame, diag.wire_us) == (True, 160, pytest.approx(320.0))
    assert bus_load(oem, 500_000) == pytest.approx(49.02, abs=0.01)
    assert bus_load(oem, 500_000, data_bitrate=500_000) > 60.0  # no bit-rate switch: too much
    assert [r.message for r in schedule(oem)][-1] == "VDM_DiagState"  # a 29-bit ID loses arbitration
    tick_ms = busiest_tick(oem, 500_000)
    assert tick_ms.wire_us == pytest.approx(163 + 270 + 320) and "VDM_DiagState" in tick_ms.messages
    assert "CAN FD, data phase at 2000000 bit/s: 163 us" in format_schedule(oem)


def _random_physical(rng: random.Random, spec) -> dict[str, float]:
    values = {}
    for s in spec.signals:
        if s.name in spec.owned:
            continue
        if s.is_integer:
            values[s.name] = rng.randint(int(s.minimum), int(s.maximum))
        else:
            values[s.name] = rng.uniform(s.minimum, s.maximum)
    return values


def test_round_trip_every_message_within_half_lsb(contract, db) -> None:
    rng = random.Random(7)
    tx = Codec(contract)
    rx = Codec(contract)
    for spec in contract.messages:
        msg = db.get_message_by_frame_id(spec.frame_id)
        for i in range(300):
            values = _random_physical(rng, spec)
            if i == 0:  # the range ends must survive exactly
                values = {k: spec.signal(k).maximum for k in values}
            elif i == 1:
                values = {k: spec.signal(k).minimum for k in values}
            data = tx.encode(spec.name, values)
            assert len(data) == spec.dlc
            name, decoded, status = rx.decode(spec.frame_id, data, now=i * 1e-3)
            assert name == spec.name
            assert status is (E2EStatus.INITIAL if i == 0 else E2EStatus.OK)
            reference = msg.decode(data, decode_choices=False)  # independent decoder
            assert decoded[f"{spec.name}_Counter"] == i & 15
            assert decoded[f"{spec.name}_CRC"] == reference[f"{spec.name}_CRC"]
            for k, v in values.items():
                half_lsb = spec.signal(k).scale / 2 + 1e-9
                assert abs(decoded[k] - v) <= half_lsb, (spec.name, k, v, decoded[k])
                assert decoded[k] == pytest.approx(reference[k], abs=1e-9)
        assert tx.messages[spec.name].saturation.total == 0
        assert rx.messages[spec.name].saturation.total == 0


def test_decode_of_cantools_encoded_frames(contract, db) -> None:
    rng = random.Random(11)
    rx = Codec(contract)
    for spec in contract.messages:
        msg = db.get_message_by_frame_id(spec.frame_id)
        for _ in range(100):
            raw = {}
            for s in msg.signals:
                lo, hi = spec.signal(s.name).raw_limits()
                raw[s.name] = rng.randint(lo, hi)
            data = msg.encode(raw, scaling=False)
            values = rx.messages[spec.name].decode_values(data)
            for s in msg.signals:
                assert values[s.name] == pytest.approx(raw[s.name] * s.scale + s.offset, abs=1e-9)


def test_encode_adds_e2e_crc_and_counter(contract) -> None:
    codec = Codec(contract)
    spec = contract.message("PlantFast")
    for i in range(40):
        data = codec.encode("PlantFast", {"BusVoltage": 24.0, "CurrentQ": -1.5})
        assert data[1] & 0x0F == i & 15
        assert codec.last_counter("PlantFast") == i & 15
        assert data[0] == compute_profile2_crc(data, spec.data_id_list[i & 15])
    forced = codec.encode("PlantFast", {}, counter=9)
    assert forced[1] & 0x0F == 9
    assert codec.encode("PlantFast", {})[1] & 0x0F == 10


def test_saturation_clamps_and_counts(contract, db) -> None:
    codec = Codec(contract)
    data = codec.encode(
        "PlantFast",
        {"BusVoltage": 99.0, "CurrentQ": -1e9, "CurrentD": float("nan"), "MotorSpeed": math.inf},
    )
    ref = db.get_message_by_name("PlantFast").decode(data)
    assert ref["BusVoltage"] == pytest.approx(40.95)
    assert ref["CurrentQ"] == pytest.approx(-40.96)
    assert ref["CurrentD"] == 0  # NaN -> initial value
    assert ref["MotorSpeed"] == pytest.approx(204.7)
    sat = codec.messages["PlantFast"].saturation
    assert sat.encode == {"BusVoltage": 1, "CurrentQ": 1, "CurrentD": 1, "MotorSpeed": 1}
    # Out-of-range raw values on the wire (BrakeDuty 255 > 250, ControllerType 7 > 5).
    slow = db.get_message_by_name("PlantSlow")
    frame = slow.encode({"PlantSlow_CRC": 0, "PlantSlow_Counter": 0, "PlantState": 1,
                         "SteerAngle": 0, "SteerAngleCmd": 0, "VehicleSpeed": 0,
                         "BrakeDuty": 255, "DriverHandsOff": 0}, scaling=False, strict=False)
    values = codec.messages["PlantSlow"].decode_values(frame)
    assert values["BrakeDuty"] == pytest.approx(1.0)
    assert codec.messages["PlantSlow"].saturation.decode == {"BrakeDuty": 1}
    status = db.get_message_by_name("EcuStatus")
    frame = status.encode({s.name: 0 for s in status.signals} | {"ControllerType": 7},
                          scaling=False, strict=False)
    decoded = codec.messages["EcuStatus"].decode_values(frame)
    assert decoded["ControllerType"] == max(ControllerType)  # clamped to the DBC's range, and counted
    assert codec.messages["EcuStatus"].saturation.decode == {"ControllerType": 1}


def test_labels_and_unknown_signals(contract) -> None:
    codec = Codec(contract)
    data = codec.encode("EcuCommand", {"CommandMode": "current", "CurrentQRef": 3.0, "SeqEcho": 4})
    _, values, _ = codec.decode(0x101, data, 0.0)
    assert values["CommandMode"] == CommandMode.CURRENT
    assert values["SeqEcho"] == 4
    with pytest.raises(KeyError, match="NoSuchSignal"):
        codec.encode("EcuCommand", {"NoSuchSignal": 1.0})
    # The codec owns CRC and counter keys: a decoded dict can be re-encoded as is.
    again = codec.encode("EcuCommand", values)
    assert again[2:] == data[2:]


def test_frame_checks_never_raise(contract) -> None:
    codec = Codec(contract, node="PLANT")
    assert codec.check_frame(0x101, 7) is FrameStatus.OK
    assert codec.check_frame(0x101, 8) is FrameStatus.BAD_DLC
    assert codec.check_frame(0x7FF, 8) is FrameStatus.UNKNOWN_ID
    assert codec.check_frame(0x101, 7, is_extended=True) is FrameStatus.UNKNOWN_ID
    assert codec.decode(0x7FF, b"\x00" * 8, 0.0) == (None, {}, FrameStatus.UNKNOWN_ID)
    assert codec.decode(0x101, b"\x00" * 3, 0.0) == ("EcuCommand", {}, FrameStatus.BAD_DLC)
    _, _, status = codec.decode(0x101, b"\x00" * 7, 0.0)
    assert status is E2EStatus.WRONGCRC
    assert codec.e2e_errors() == 1  # the wrong CRC; the bad DLC and the unknown ID are frame errors
    assert sum(codec.frame_errors.values()) == 2
    with pytest.raises(ValueError, match="unknown node"):
        Codec(contract, node="GATEWAY")


def test_lockstep_exchange_and_timeouts(contract) -> None:
    plant = Codec(contract, node="PLANT")
    ecu = Codec(contract, node="ECU")
    for k in range(20):
        now = k * 1e-3
        fast = plant.encode("PlantFast", {"BusVoltage": 24.0})
        _, sensed, st = ecu.decode(0x100, fast, now)
        assert st.valid
        echo = sensed["PlantFast_Counter"]
        cmd = ecu.encode("EcuCommand", {"SeqEcho": echo, "CommandMode": CommandMode.VOLTAGE})
        _, values, st = plant.decode(0x101, cmd, now)
        assert st.valid and values["SeqEcho"] == plant.last_counter("PlantFast")
    assert plant.poll_timeouts(0.0195) == []
    # ECU silent: the plant sees EcuCommand time out (and EcuStatus, never received since arming).
    plant.poll_timeouts(0.020)
    assert "EcuCommand" in plant.poll_timeouts(0.0231)
    assert "PlantFast" not in plant.poll_timeouts(0.0231)  # PLANT does not receive it
    assert plant.receiver("EcuCommand").counts.timeouts == 1


# ---------------------------------------------------------------------------- broken contracts


def _write(tmp_path: Path, text: str, name: str = "broken.dbc") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_syntax_error_names_file_and_line(tmp_path) -> None:
    text = DBC_PATH.read_text().replace("SG_ CurrentQ : 28|12@1-", "SG_ CurrentQ : 28|12@1x")
    path = _write(tmp_path, text)
    with pytest.raises(ContractError) as err:
        load_contract(path)
    assert str(path) in str(err.value)
    line = text.splitlines().index(" SG_ CurrentQ : 28|12@1x (0.02,0) [-40.96|40.94] \"A\" ECU") + 1
    assert f"line {line}" in str(err.value)
    assert "\n" not in str(err.value)


def test_missing_required_signal_is_named(tmp_path) -> None:
    lines = [ln for ln in DBC_PATH.read_text().splitlines() if "SG_ SeqEcho" not in ln]
    lines = [ln for ln in lines if "CM_ SG_ 257 SeqEcho" not in ln]
    path = _write(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(ContractError, match="messages.EcuCommand.signals.SeqEcho': no signal 'SeqEcho'") as err:
        load_contract(path)
    assert str(path) in str(err.value)


def test_missing_message_missing_file_and_bad_attributes(tmp_path) -> None:
    with pytest.raises(ContractError, match="file not found"):
        load_contract(tmp_path / "nope.dbc")
    text = DBC_PATH.read_text()
    no_ids = "\n".join(ln for ln in text.splitlines() if 'E2E_DataIDList" BO_ 513' not in ln)
    with pytest.raises(ContractError, match="P02 needs a 16-byte DataIDList .* E2E_DataIDList attribute of EcuStatus"):
        load_contract(_write(tmp_path, no_ids, "a.dbc"))
    no_cycle = "\n".join(ln for ln in text.splitlines() if 'GenMsgCycleTime" BO_ 512' not in ln)
    with pytest.raises(ContractError, match="message PlantSlow has no GenMsgCycleTime"):
        load_contract(_write(tmp_path, no_cycle, "b.dbc"))
    motorola = text.replace("SG_ ProtocolVersion : 32|8@1+", "SG_ ProtocolVersion : 39|8@0+")
    control = load_contract(_write(tmp_path, motorola, "c.dbc")).message("HarnessControl")
    assert not control.fast  # a Motorola signal: cantools' codec serves the message
    late = text.replace('GenMsgStartDelayTime" BO_ 513 5', 'GenMsgStartDelayTime" BO_ 513 10')
    with pytest.raises(ContractError, match="EcuStatus GenMsgStartDelayTime 10 is not within"):
        load_contract(_write(tmp_path, late, "e.dbc"))
    clash = text.replace('"425364758697A8B9CADBECFD0E1F3041"', '"3B4C5D6E7F90A1B2C3D4E5F60718293A"')
    with pytest.raises(ContractError, match="PlantFast and EcuCommand share an E2E data ID"):
        load_contract(_write(tmp_path, clash, "f.dbc"))
    renamed = text.replace("BO_ 768 PlantStatus:", "BO_ 768 PlantStat:")
    with pytest.raises(ContractError, match="no message 'PlantStatus' in .*d.dbc.*did you mean 'PlantStat'"):
        load_contract(_write(tmp_path, renamed, "d.dbc"))


def dbc_command(dbc: str | None, bitrate: int) -> int:
    """`hil dbc [--dbc DBC] --bitrate B` (hil.cli._dbc): its exit status."""
    from hil.cli import main

    return main(["dbc", "--bitrate", str(bitrate), *(["--dbc", dbc] if dbc else [])])


def test_dbc_command_exit_codes(tmp_path, capsys) -> None:
    assert dbc_command(None, 500_000) == 0
    out = capsys.readouterr().out
    assert "PlantFast" in out and "57.67 %" in out
    assert dbc_command(None, 250_000) == 1  # 115 %: over the limit
    capsys.readouterr()
    assert dbc_command(str(tmp_path / "missing.dbc"), 500_000) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "missing.dbc" in captured.err and captured.err.count("\n") == 1
    assert dbc_command(None, 0) == 2
