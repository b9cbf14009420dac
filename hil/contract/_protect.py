"""How a message is protected on the bus: nothing, a plain rolling counter, or an AUTOSAR E2E
profile (P01, P02, P04, P05, P06, P07, P11) at its standard layout, from the C extension
autosar-e2e. The receiver's state machine is ours (hil.contract._e2e.E2EReceiver); a protection
only says where the counter is, how far it counts, how to write it and whether a frame's CRC
holds.

Standard layouts, header at byte `offset` (autosar-e2e's own, checked in tests/contract):

    P01, P11  CRC8 at o, counter 0..14 in the low nibble of o+1 (data ID mode both/alt/low/nibble)
    P02       CRC8H2F at 0, counter 0..15 in the low nibble of 1, DataIDList[counter]
    P04       length u16, counter u16, data ID u32, CRC32 (big-endian) from o: 12 bytes
    P05       CRC16 at o, o+1; counter 0..255 at o+2: 3 bytes
    P06       CRC16 at o, o+1; length u16; counter 0..255 at o+4: 5 bytes
    P07       CRC64, length u32, counter u32, data ID u32 from o: 20 bytes

A matrix that puts counter and CRC elsewhere names their signals (`crc: SIGNAL`, `counter: SIGNAL`):
the CRC is then chosen by the CRC signal's width, whatever the profile (8 bits: CRC-8 SAE J1850,
16: CRC-16/CCITT-FALSE, 32: CRC-32 of Ethernet), over the data ID (16 bits, 2 bytes little-endian)
and every byte of the frame but the CRC's own, and the counter counts through its signal's bit width. That layer
is ours, not AUTOSAR's: say so to whoever writes the ECU (docs/ecu-integration.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from e2e import crc as _crc
from e2e import p01, p02, p04, p05, p06, p07, p11

_P01_MODES = {"both": p01.E2E_P01_DATAID_BOTH, "alt": p01.E2E_P01_DATAID_ALT, "low": p01.E2E_P01_DATAID_LOW,
              "nibble": p01.E2E_P01_DATAID_NIBBLE}
_P11_MODES = {"both": p11.E2E_P11_DATAID_BOTH, "nibble": p11.E2E_P11_DATAID_NIBBLE}

# profile -> (header bytes, counter byte offset in the header, counter bytes (0: low nibble), modulus)
LAYOUTS: dict[str, tuple[int, int, int, int]] = {
    "P01": (2, 1, 0, 15), "P02": (2, 1, 0, 16), "P11": (2, 1, 0, 15), "P04": (12, 2, 2, 1 << 16),
    "P05": (3, 2, 1, 256), "P06": (5, 4, 1, 256), "P07": (20, 12, 4, 1 << 32),
}
PROFILES = tuple(LAYOUTS)
_CRC_AT = {"P01": 0, "P02": 0, "P11": 0, "P04": 8, "P05": 0, "P06": 0, "P07": 0}  # the CRC's first byte


@dataclass(frozen=True)
class Protection:
    """kind "none" | "counter" | an E2E profile. For a profile: data_id (16 bit; P04/P07 32 bit)
    or, for P02, data_id_list (16 bytes); offset of the header; data_id_mode for P01/P11.
    crc_bits / crc_start and counter_bits / counter_start: where a custom layout puts them (bit
    positions as in the DBC, Intel order); counter_start alone: a plain rolling counter."""

    kind: str = "none"
    data_id: int = 0
    data_id_list: bytes = b""
    offset: int = 0
    data_id_mode: str = "both"
    counter_start: int | None = None
    counter_bits: int = 0
    crc_start: int | None = None
    crc_bits: int = 0

    @property
    def custom(self) -> bool:
        return self.kind in LAYOUTS and self.crc_start is not None

    @property
    def modulus(self) -> int:
        """How far the counter counts (its values are 0 .. modulus - 1); 0 without a counter."""
        if self.kind == "none":
            return 0
        if self.counter_start is not None:
            return 1 << self.counter_bits
        return LAYOUTS[self.kind][3]

    def header_bytes(self) -> int:
        """Bytes of the standard header from `offset` (0 for none, counter and custom layouts)."""
        return LAYOUTS[self.kind][0] if self.kind in LAYOUTS and not self.custom else 0

    @property
    def standard_p02(self) -> bool:
        """P02 at its standard layout at byte 0: the generated codec computes its CRC inline."""
        return self.kind == "P02" and not self.custom and self.offset == 0

    def bits(self) -> frozenset[int]:
        """The frame bits (byte * 8 + bit, bit 0 the LSB) the protection writes: no signal the
        map binds to a quantity may lie on them."""
        if self.kind == "none":
            return frozenset()
        if self.counter_start is not None:
            out = set(range(self.counter_start, self.counter_start + self.counter_bits))
            if self.crc_start is not None:
                out |= set(range(self.crc_start, self.crc_start + self.crc_bits))
            return frozenset(out)
        size, at, width, _ = LAYOUTS[self.kind]
        o = 8 * self.offset
        if width == 0:  # CRC byte, then the counter nibble: the high nibble is payload
            return frozenset(range(o, o + 12))
        return frozenset(range(o, o + 8 * size))

    def field_bit(self, what: str) -> tuple[int, int] | None:
        """(byte, mask) of the least significant bit of its CRC ("crc") or its counter ("counter")
        in the frame, where a fault flips one bit of it; None where the protection has none."""
        if self.kind == "none" or (what == "crc" and self.kind == "counter"):
            return None
        if self.counter_start is not None:  # a plain counter or a custom layout
            start = self.counter_start if what == "counter" else self.crc_start
            return start // 8, 1 << (start % 8)
        size, at, width, _ = LAYOUTS[self.kind]
        if what == "counter":
            return self.offset + at + max(width, 1) - 1, 0x01  # a big-endian counter's last byte
        return self.offset + _CRC_AT[self.kind], 0x01

    # ---------------------------------------------------------------- per frame
    def counter(self, data: bytes) -> int:
        if self.counter_start is not None:
            return (int.from_bytes(data, "little") >> self.counter_start) & ((1 << self.counter_bits) - 1)
        size, at, width, _ = LAYOUTS[self.kind]
        i = self.offset + at
        if width == 0:
            return data[i] & 0x0F
        return int.from_bytes(data[i:i + width], "big")

    def protect(self, buf: bytearray, counter: int) -> None:
        """Write `counter` and the CRC into the encoded frame `buf`, in place."""
        if self.kind == "none":
            return
        self._write_counter(buf, counter % self.modulus)
        if self.kind == "counter":
            return
        if self.custom:
            self._write_bits(buf, self.crc_start, self.crc_bits, self._custom_crc(buf))
            return
        _PROTECT[self.kind](self, buf)

    def crc_ok(self, data: bytes) -> bool:
        if self.kind in ("none", "counter"):
            return True
        if self.custom:
            word = int.from_bytes(data, "little")
            return ((word >> self.crc_start) & ((1 << self.crc_bits) - 1)) == self._custom_crc(bytearray(data))
        return bool(_CHECK[self.kind](self, data))

    # ---------------------------------------------------------------- helpers
    def _write_counter(self, buf: bytearray, value: int) -> None:
        if self.counter_start is not None:
            self._write_bits(buf, self.counter_start, self.counter_bits, value)
            return
        _, at, width, _ = LAYOUTS[self.kind]
        i = self.offset + at
        if width == 0:
            buf[i] = (buf[i] & 0xF0) | (value & 0x0F)
        else:
            buf[i:i + width] = value.to_bytes(width, "big")

    @staticmethod
    def _write_bits(buf: bytearray, start: int, bits: int, value: int) -> None:
        word = int.from_bytes(buf, "little")
        mask = ((1 << bits) - 1) << start
        buf[:] = ((word & ~mask) | ((value << start) & mask)).to_bytes(len(buf), "little")

    def _custom_crc(self, frame: bytearray) -> int:
        """The profile's CRC over the data ID and the frame's bytes without the CRC field's own."""
        first, last = self.crc_start // 8, (self.crc_start + self.crc_bits - 1) // 8
        body = bytes(b for i, b in enumerate(frame) if not first <= i <= last)
        head = self.data_id.to_bytes(2, "little")
        return _CUSTOM_CRC[self.crc_bits](head + body)


def _with_mode(protect_fn: Callable, check_fn: Callable, modes: dict[str, int]) -> tuple[Callable, Callable]:
    """P01 and P11: a data ID inclusion mode besides the ID."""

    def protect(p: Protection, buf: bytearray) -> None:
        protect_fn(buf, p.data_id, data_id_mode=modes[p.data_id_mode], offset=p.offset, increment_counter=False)

    def check(p: Protection, data: bytes) -> bool:
        return check_fn(bytearray(data), p.data_id, data_id_mode=modes[p.data_id_mode], offset=p.offset)

    return protect, check


def _plain(protect_fn: Callable, check_fn: Callable) -> tuple[Callable, Callable]:
    def protect(p: Protection, buf: bytearray) -> None:
        protect_fn(buf, p.data_id, offset=p.offset, increment_counter=False)

    def check(p: Protection, data: bytes) -> bool:
        return check_fn(data, p.data_id, offset=p.offset)

    return protect, check


def _p02_protect(p: Protection, buf: bytearray) -> None:
    p02.e2e_p02_protect(buf, p.data_id_list, increment_counter=False)


def _p02_check(p: Protection, data: bytes) -> bool:
    return p02.e2e_p02_check(data, p.data_id_list)


_PAIRS = {
    "P01": _with_mode(p01.e2e_p01_protect, p01.e2e_p01_check, _P01_MODES),
    "P11": _with_mode(p11.e2e_p11_protect, p11.e2e_p11_check, _P11_MODES),
    "P02": (_p02_protect, _p02_check),
    "P04": _plain(p04.e2e_p04_protect, p04.e2e_p04_check), "P05": _plain(p05.e2e_p05_protect, p05.e2e_p05_check),
    "P06": _plain(p06.e2e_p06_protect, p06.e2e_p06_check), "P07": _plain(p07.e2e_p07_protect, p07.e2e_p07_check),
}
_PROTECT = {k: v[0] for k, v in _PAIRS.items()}
_CHECK = {k: v[1] for k, v in _PAIRS.items()}
_CUSTOM_CRC: dict[int, Callable[[bytes], int]] = {
    8: lambda b: _crc.calculate_crc8(b), 16: lambda b: _crc.calculate_crc16(b), 32: lambda b: _crc.calculate_crc32(b),
}
