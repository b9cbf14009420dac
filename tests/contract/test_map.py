"""The I/O map (hil/contract/_map.py) on the example OEM contract dbc/examples/oem_sbw: bad maps
are one line naming file, line and key (exit 2 from `hil dbc --map`); the example loads; every
message of it round-trips through both codec paths with its protection (P05, P01, a plain
counter, none)."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from hil.cli import main
from hil.contract import E2EStatus, load_contract
from hil.contract._dbc import CantoolsMessageCodec, MessageCodec

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "dbc" / "examples" / "oem_sbw"
EXAMPLE_DBC, EXAMPLE_MAP = EXAMPLE / "oem_sbw.dbc", EXAMPLE / "map.yaml"


@pytest.fixture(scope="module")
def oem():
    return load_contract(map_path=EXAMPLE_MAP)


# ------------------------------------------------------------------------------------ bad maps


def _bad_map(tmp_path: Path, old: str, new: str, dbc: Path = EXAMPLE_DBC) -> tuple[Path, int]:
    """The example map with `old` replaced by `new` (once), its DBC by absolute path; the path and
    the 1-based line `new` starts on."""
    text = EXAMPLE_MAP.read_text().replace("dbc: oem_sbw.dbc", f"dbc: {dbc}")
    assert text.count(old) == 1, old
    text = text.replace(old, new)
    path = tmp_path / "map.yaml"
    path.write_text(text)
    return path, text[: text.index(new)].count("\n") + 1


def _hil_dbc_error(capsys, path: Path) -> str:
    assert main(["dbc", "--map", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1, err
    return err


BAD = {
    # case: (old, new, key, what the line says)
    "missing_message": ("  VDM_DiagState:\n", "  VDM_DiagStatus:\n", "messages.VDM_DiagStatus",
                        "no message 'VDM_DiagStatus'"),
    "missing_signal": ("VDM_FaultFlags: fault_flags", "VDM_FaultFlag: fault_flags",
                       "messages.VDM_DiagState.signals.VDM_FaultFlag", "no signal 'VDM_FaultFlag'"),
    "too_narrow": ("SBW_Derating: derating", "SBW_Derating: controller_state",
                   "messages.SBW_ActuatorStatus.signals.SBW_Derating",
                   "SBW_Derating [0|1]  is too narrow for controller_state (0..4"),
    "bound_twice": ("VDM_E2eErrorCnt: e2e_error_count", "VDM_E2eErrorCnt: cmd_timeout_count",
                    "messages.VDM_DiagState.signals.VDM_E2eErrorCnt",
                    "cmd_timeout_count is bound twice (VDM_DiagState.VDM_CmdTimeoutCnt and "
                    "VDM_DiagState.VDM_E2eErrorCnt)"),
    "header_does_not_fit": ("    role: plant_status\n    protection: none",
                            "    role: plant_status\n    protection: {profile: P05, data_id: 0x0A10, offset: 6}",
                            "messages.VDM_DiagState.protection",
                            "P05's header (3 bytes at byte 6) does not fit VDM_DiagState's 8 bytes"),
    "unknown_quantity": ("VDM_FaultFlags: fault_flags", "VDM_FaultFlags: fault_flag",
                         "messages.VDM_DiagState.signals.VDM_FaultFlags",
                         "unknown quantity 'fault_flag'; did you mean 'fault_flags'"),
    "wrong_unit": ("VDM_RotorSpeed: motor_speed", "VDM_RotorSpeed: {quantity: motor_speed, unit: V}",
                   "messages.VDM_SteerActuatorState.signals.VDM_RotorSpeed",
                   "unit 'V' does not convert to motor_speed's 'rad/s'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_map_is_one_line_naming_file_line_and_key(tmp_path, capsys, case):
    old, new, key, says = BAD[case]
    path, line = _bad_map(tmp_path, old, new)
    if case == "header_does_not_fit":
        line += 1  # the protection's own line
    err = _hil_dbc_error(capsys, path)
    assert err.startswith(f"hil dbc: error: {path}:{line}: key {key!r}: "), err
    assert says in err, err


def test_an_echo_narrower_than_the_ticks_counter_is_refused(tmp_path, capsys):
    """The tick's P05 counter runs 0..255: a 4-bit echo signal could not pair a command with it."""
    dbc = tmp_path / "oem_sbw.dbc"
    text = EXAMPLE_DBC.read_text()
    old = "SBW_TickEcho : 23|8@0+ (1,0) [0|255]"
    assert old in text
    dbc.write_text(text.replace(old, "SBW_TickEcho : 23|4@0+ (1,0) [0|15]"))
    path, line = _bad_map(tmp_path, "SBW_TickEcho: seq_echo", "SBW_TickEcho: seq_echo", dbc=dbc)
    err = _hil_dbc_error(capsys, path)
    assert err.startswith(f"hil dbc: error: {path}:{line}: key 'messages.SBW_ActuatorCmd.signals.SBW_TickEcho': "
                          "SBW_TickEcho (up to 15) cannot echo VDM_SteerActuatorState's counter 0..255 (P05)"), err


# ------------------------------------------------------------------------------------ the example


def test_the_example_contract_loads(oem, capsys):
    assert main(["dbc", "--dbc", str(EXAMPLE_DBC), "--map", str(EXAMPLE_MAP)]) == 0
    out = capsys.readouterr().out
    assert ": OK" in out and "fits the 1 ms tick" in out and "CAN FD, data phase at 2000000 bit/s" in out
    by_role = {m.role: m for m in oem.messages if m.role}
    tick, cmd = by_role["tick"], by_role["command"]
    assert (tick.name, tick.frame_id, tick.dlc, tick.is_fd, tick.protection.kind) == (
        "VDM_SteerActuatorState", 0x1A0, 16, True, "P05")
    assert tick.fast and not cmd.fast and cmd.pairing == "echo" and cmd.protection.kind == "P01"
    status = by_role["ecu_status"]
    assert status.multiplexer is not None and status.protection.kind == "none"
    diag = by_role["plant_status"]
    assert diag.is_extended and diag.frame_id == 0x18FF1A10 and diag.cycle_ms == 100 and diag.offset_ms == 2
    assert {s.byte_order for s in cmd.signals} == {s.byte_order for s in status.signals} == {"big_endian"}
    angle = oem.message("VDM_SteerAngleState")
    assert angle.protection.kind == "counter" and angle.cycle_ms == 10
    # the DBC's gateway message is left out of the map: ignored on receive, never sent
    assert [m.name for m in oem.messages if m.name == "CGW_VehicleInfo"] == []
    assert 0x3E0 in oem.ignored_keys
    # the units: mV and rpm on the tick, % on the chopper duty, mV on the voltage references
    binding = {b.quantity: b for m in oem.messages for b in m.bindings}
    assert binding["bus_voltage"].factor == 1000.0 and binding["brake_duty"].factor == 100.0
    assert binding["motor_speed"].factor == pytest.approx(60 / (2 * 3.141592653589793))
    assert binding["voltage_d_ref"].factor == 1000.0 and binding["steer_angle"].factor == 1.0


# ------------------------------------------------------------------------------------ round trips


def _codecs(oem, spec):
    """The message's codecs: cantools' always, the generated one where it applies."""
    out = {"cantools": CantoolsMessageCodec(spec, oem.database.get_message_by_name(spec.name))}
    if spec.fast:
        out["generated"] = MessageCodec(spec)
    return out


def _pages(spec) -> list[int | None]:
    mux = spec.multiplexer
    return sorted({i for s in spec.signals for i in s.multiplexer_ids}) if mux is not None else [None]


def _values(rng: random.Random, spec, page: int | None) -> dict[str, float]:
    """Random physical values anywhere in each payload signal's range (off the grid, mostly)."""
    out: dict[str, float] = {}
    for s in spec.signals:
        if s.name in spec.owned or s.is_multiplexer or (s.multiplexer_ids and page not in s.multiplexer_ids):
            continue
        out[s.name] = rng.randint(*s.raw_limits()) if s.is_integer else rng.uniform(s.minimum, s.maximum)
    if page is not None:
        out[spec.multiplexer.name] = page
    return out


def _payload_bit(spec) -> tuple[int, int]:
    """(byte, mask) of the last payload bit outside the protection's CRC and counter."""
    bit = max(set(range(8 * spec.dlc)) - spec.protection.bits())
    return bit // 8, 1 << (bit % 8)


_OK, _CRC, _REP = E2EStatus.OK, E2EStatus.WRONGCRC, E2EStatus.REPEATED
EXPECTED = {  # protection kind -> statuses of the next frame with a payload bit flipped, then of that
    # frame intact, then of it repeated
    "P05": (_CRC, _OK, _REP),
    "P01": (_CRC, _OK, _REP),
    "counter": (_OK, _REP, _REP),  # no CRC: the flipped bit goes unseen, its counter was used
    "none": (_OK, _OK, _OK),  # nothing to check: every frame is fresh data
}


def test_the_example_covers_every_protection(oem):
    assert {m.protection.kind for m in oem.messages} == set(EXPECTED)


@pytest.mark.parametrize("name", ["HIL_RunControl", "VDM_SteerActuatorState", "SBW_ActuatorCmd",
                                  "VDM_SteerAngleState", "SBW_ActuatorStatus", "VDM_DiagState"])
def test_every_example_message_round_trips_through_both_codec_paths(oem, name):
    spec = oem.message(name)
    rng = random.Random(name)
    codecs = _codecs(oem, spec)
    assert ("generated" in codecs) == spec.fast
    expected = EXPECTED[spec.protection.kind]
    for tx_path, tx in codecs.items():
        for rx_path, rx in _codecs(oem, spec).items():  # fresh receivers: INITIAL first
            t = 0.0
            for i in range(40):
                page = _pages(spec)[i % len(_pages(spec))]
                values = _values(rng, spec, page)
                frame = tx.encode(values)
                assert len(frame) == spec.dlc
                got, status = rx.decode(frame, t)
                t += max(spec.cycle_ms, 1) / 1000.0
                assert status == (E2EStatus.INITIAL if i == 0 else E2EStatus.OK), (tx_path, rx_path, i)
                for sig, x in values.items():
                    lsb = spec.signal(sig).scale
                    assert abs(got[sig] - x) <= lsb / 2 * (1 + 1e-9), (tx_path, rx_path, sig, x, got[sig])
            nxt = tx.encode(_values(rng, spec, _pages(spec)[0]))
            byte, mask = _payload_bit(spec)
            flipped = bytearray(nxt)
            flipped[byte] ^= mask
            got = tuple(rx.decode(f, t)[1] for f in (bytes(flipped), nxt, nxt))
            assert got == expected, (tx_path, rx_path)
    if spec.fast:  # where both apply, the two paths write the same frames
        gen, ct = codecs["generated"], codecs["cantools"]
        for i in range(20):
            values = _values(rng, spec, None)
            assert gen.encode(values, counter=i) == ct.encode(values, counter=i), values


def test_the_counter_protection_counts_through_its_signal(oem):
    """VDM_SteerAngleState's rolling counter is its 4-bit signal at bits 60..63: 0..15, wrapping."""
    spec = oem.message("VDM_SteerAngleState")
    codec = MessageCodec(spec)
    counters = [int.from_bytes(codec.encode({}), "little") >> 60 for _ in range(18)]
    assert counters == [*range(16), 0, 1]


@pytest.mark.parametrize("kind", ["P01", "P02", "P04", "P05", "P06", "P07", "P11"])
def test_field_bit_is_the_lowest_bit_of_each_profiles_crc_and_counter(kind):
    """Where a corrupt fault flips (hil.plans._faults): the counter's least significant bit (its
    value changes by one) and a bit of the CRC (the check fails), at offset 2 of a 32-byte frame."""
    from hil.contract._protect import Protection

    p = Protection(kind, data_id=0x1234, data_id_list=bytes(range(16)), offset=0 if kind == "P02" else 2)
    frame = bytearray(32)
    p.protect(frame, 6)
    assert p.crc_ok(bytes(frame)) and p.counter(bytes(frame)) == 6
    for what in ("crc", "counter"):
        byte, mask = p.field_bit(what)
        bad = bytearray(frame)
        bad[byte] ^= mask
        assert not p.crc_ok(bytes(bad)), what
        if what == "counter":
            assert p.counter(bytes(bad)) == 7
    assert Protection().field_bit("crc") is None
    assert Protection("counter", counter_start=60, counter_bits=4).field_bit("counter") == (7, 0x10)
