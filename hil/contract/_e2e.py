"""The E2E receiver state machine (ours, for every protection) and AUTOSAR E2E Profile 2.

Profile 2's layout (every message of dbc/sbw_hil.dbc): byte 0 = CRC8H2F (polynomial 0x2F),
low nibble of byte 1 = counter 0..15. The CRC covers bytes 1..DLC-1 plus DataIDList[counter].
The CRCs come from the autosar-e2e C extension (hil.contract._protect for the other profiles);
this module adds the counter handling and the receiver state machine.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields
from typing import Iterable

import numpy as np

from e2e.p02 import e2e_p02_check, e2e_p02_protect

COUNTER_MODULO = 16  # Profile 2 counter is 4 bit, 0..15, wrapping
DATA_ID_LIST_LEN = 16


class E2EStatus(enum.IntEnum):
    """Receiver status, names as in AUTOSAR E2E_P02CheckStatusType."""

    OK = 0
    NONEWDATA = 1
    WRONGCRC = 2
    INITIAL = 4
    REPEATED = 8
    OKSOMELOST = 32
    WRONGSEQUENCE = 64

    @property
    def valid(self) -> bool:
        """True if the frame's data may be used (AUTOSAR: OK, OKSOMELOST, INITIAL)."""
        return self in VALID_STATUSES


VALID_STATUSES = frozenset((E2EStatus.OK, E2EStatus.OKSOMELOST, E2EStatus.INITIAL))  # data usable
# the members as module constants for check(): E2EStatus.OK costs a class-attribute lookup
# through the enum machinery (~70 ns) on every frame
_OK, _INITIAL, _REPEATED = E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.REPEATED
_OKSOMELOST, _WRONGSEQUENCE, _WRONGCRC = E2EStatus.OKSOMELOST, E2EStatus.WRONGSEQUENCE, E2EStatus.WRONGCRC


def _check_data_id_list(data_id_list: bytes) -> bytes:
    data_id_list = bytes(data_id_list)
    if len(data_id_list) != DATA_ID_LIST_LEN:
        raise ValueError(f"E2E Profile 2 DataIDList must have 16 bytes, got {len(data_id_list)}")
    return data_id_list


def protect(buf: bytearray, data_id_list: bytes, counter: int) -> None:
    """Write `counter` (mod 16) into the low nibble of byte 1, then the CRC into byte 0, in place.

    The high nibble of byte 1 (payload) is preserved.
    """
    buf[1] = (buf[1] & 0xF0) | (counter & 0x0F)
    e2e_p02_protect(buf, data_id_list, increment_counter=False)


def crc_ok(data: bytes, data_id_list: bytes) -> bool:
    """True if byte 0 of `data` is the Profile 2 CRC of the rest."""
    return bool(e2e_p02_check(data, data_id_list, length=0))


def _crc8h2f_table() -> np.ndarray:
    """CRC8H2F (polynomial 0x2F, MSB first) of each byte value: one table step per byte."""
    table = np.zeros(256, dtype=np.uint8)
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[b] = crc
    return table


_CRC8H2F = _crc8h2f_table()


def crc_ok_many(block: np.ndarray, data_id_list: bytes) -> np.ndarray:
    """crc_ok() of each row of an (N, DLC >= 2) uint8 array at once: the CRC8H2F (start and final
    XOR 0xFF) of bytes 1..DLC-1 and then DataIDList[counter], one column at a time. Equal to
    autosar-e2e's check (tests/contract/test_columns.py); a log checks a chunk's frames so."""
    crc = np.full(len(block), 0xFF, dtype=np.uint8)
    for j in range(1, block.shape[1]):
        crc = _CRC8H2F[crc ^ block[:, j]]
    ids = np.frombuffer(data_id_list, dtype=np.uint8)[block[:, 1] & 0x0F]  # DLC >= 2: byte 1 holds the counter
    return (_CRC8H2F[crc ^ ids] ^ 0xFF) == block[:, 0]


def block_rows(block: np.ndarray) -> list[bytes]:
    """The rows of an (N, DLC) uint8 array as N frames' bytes."""
    raw, dlc = block.tobytes(), block.shape[1]
    return [raw[i:i + dlc] for i in range(0, len(raw), dlc)]


@dataclass
class E2ECounts:
    """How often each receiver outcome happened. `lost` counts missing counter values
    inside OKSOMELOST gaps only (a WRONGSEQUENCE gap is ambiguous modulo 16)."""

    ok: int = 0
    initial: int = 0
    ok_some_lost: int = 0
    lost: int = 0
    repeated: int = 0
    wrong_sequence: int = 0
    wrong_crc: int = 0
    timeouts: int = 0

    def __post_init__(self) -> None:
        # errors_and_lost kept as it is counted (one add where an error is counted), not a field:
        # the run loop reads it every period, and as_dict, ==, + stay the fields'
        self.running = self.errors_and_lost

    @property
    def errors(self) -> int:
        """Frames or periods that were not usable data (for an E2E error counter)."""
        return self.repeated + self.wrong_sequence + self.wrong_crc + self.timeouts

    @property
    def errors_and_lost(self) -> int:
        """`errors` plus the frames lost inside OKSOMELOST gaps: the `e2e_errors` metric of a run
        (`running` is the same total as the receiver counted it)."""
        return self.errors + self.lost

    def __add__(self, other: E2ECounts) -> E2ECounts:
        return E2ECounts(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def total(counts: Iterable[E2ECounts]) -> E2ECounts:
    """The counts of several receivers added up, kind by kind."""
    return sum(counts, E2ECounts())


def e2e_error_count(counts: Iterable[E2ECounts]) -> int:
    """The one E2E total sbw-hil reports (the `e2e_errors` metrics, PlantStatus.E2eErrorCount):
    every receiver outcome that was not usable data (WRONGCRC, REPEATED, WRONGSEQUENCE, a
    NONEWDATA timeout) plus every frame lost inside an OKSOMELOST gap. Lost frames count: in
    lockstep none may be lost, in realtime a lost frame is a period without fresh data.
    Frame-level errors (an ID the contract lacks, a wrong DLC) are counted apart."""
    return total(counts).errors_and_lost


class E2EReceiver:
    """Receiver-side Profile 2 check for one message.

    Simplifications against AUTOSAR E2E_P02Check, chosen for a deterministic HIL link:
    - NONEWDATA is time based (`poll_timeout`): no frame for more than
      `timeout_cycles` * `cycle_s`. `timeouts` counts episodes, not polls.
    - The first CRC-valid frame, and the first after a timeout, gives INITIAL and
      (re)synchronises the expected counter.
    - WRONGSEQUENCE resynchronises to the received counter, so a single jump costs one frame.
    - MaxDeltaCounter is fixed (AUTOSAR widens it on every empty check call; here
      reception gaps are handled by the timeout/INITIAL path instead).
    A WRONGCRC frame never touches the sequence state.
    """

    __slots__ = (
        "data_id_list",
        "protection",
        "modulus",
        "_crc_ok",
        "_counter",
        "max_delta_counter",
        "timeout_s",
        "counts",
        "status",
        "_last_counter",
        "_last_rx",
        "_timed_out",
    )

    def __init__(
        self,
        data_id_list: bytes,
        max_delta_counter: int = 1,
        cycle_s: float | None = None,
        timeout_cycles: float = 3.0,
        protection: object = None,
    ) -> None:
        """protection: a hil.contract Protection (any profile, a plain counter, none); None is
        Profile 2 with `data_id_list` at its standard layout."""
        self.protection = protection
        if protection is None:
            self.data_id_list = ids = _check_data_id_list(data_id_list)
            self.modulus = COUNTER_MODULO
            self._crc_ok = lambda data: e2e_p02_check(data, ids)  # length 0 (the default): the whole frame
            self._counter = lambda data: data[1] & 0x0F
        else:
            self.data_id_list = b""
            self.modulus = protection.modulus  # 0: no counter
            self._crc_ok = protection.crc_ok
            self._counter = protection.counter if self.modulus else (lambda data: 0)
        if self.modulus and not 1 <= max_delta_counter <= self.modulus - 1:
            raise ValueError(f"max_delta_counter must be 1..{self.modulus - 1}, got {max_delta_counter}")
        self.max_delta_counter = max_delta_counter
        # cycle_s None or 0: event message, no timeout supervision.
        self.timeout_s: float | None = (
            cycle_s * timeout_cycles if cycle_s and timeout_cycles > 0 else None
        )
        self.counts = E2ECounts()
        self.status = E2EStatus.NONEWDATA
        self._last_counter = -1  # -1: waiting for first data
        self._last_rx: float | None = None
        self._timed_out = False

    def reset(self) -> None:
        """Forget sequence state and counts (e.g. on a harness reset)."""
        self.counts = E2ECounts()
        self.status = E2EStatus.NONEWDATA
        self._last_counter = -1
        self._last_rx = None
        self._timed_out = False

    def check(self, data: bytes, now: float) -> E2EStatus:
        """Check one received frame (full DLC, CRC in byte 0) at time `now` [s]."""
        counts = self.counts
        p02 = self.protection is None  # Profile 2 at its standard layout: CRC and counter inline
        if not (e2e_p02_check(data, self.data_id_list) if p02 else self._crc_ok(data)):
            counts.wrong_crc += 1
            counts.running += 1
            self.status = _WRONGCRC
            return _WRONGCRC
        timeout_s = self.timeout_s
        last_rx = self._last_rx
        # A gap the caller never polled for still counts as a timeout episode.
        if (
            timeout_s is not None
            and last_rx is not None
            and not self._timed_out
            and now - last_rx > timeout_s
        ):
            self._timed_out = True
            counts.timeouts += 1
            counts.running += 1
        self._last_rx = now
        counter = data[1] & 0x0F if p02 else self._counter(data)
        last = self._last_counter
        self._last_counter = counter
        mod = self.modulus
        if last < 0 or self._timed_out:
            self._timed_out = False
            counts.initial += 1
            status = _INITIAL
        elif not mod:  # no counter: every CRC-valid frame is fresh data
            counts.ok += 1
            status = _OK
        else:
            delta = (counter - last) % mod
            if delta == 1:
                counts.ok += 1
                status = _OK
            elif delta == 0:
                counts.repeated += 1
                counts.running += 1
                status = _REPEATED
            elif delta <= self.max_delta_counter:
                counts.ok_some_lost += 1
                counts.lost += delta - 1
                counts.running += delta - 1
                status = _OKSOMELOST
            else:
                counts.wrong_sequence += 1
                counts.running += 1
                status = _WRONGSEQUENCE
        self.status = status
        return status

    def check_many(self, frames: list[bytes] | None, times: np.ndarray, block: np.ndarray | None = None) -> np.ndarray:
        """check() of each frame in order (the log checks a chunk's frames at once): the same
        statuses, counts and state, the sequence logic with numpy. uint8 status codes. block:
        the same frames as an (N, dlc) uint8 array, where Profile 2's CRC and counter are
        computed at once (frames None: taken from the block where another protection needs them)."""
        vector = block is not None and self.protection is None and block.shape[1] >= 2  # Profile 2 at once
        if frames is None:
            if block is None:
                raise ValueError("check_many needs the frames or their block")
            frames = [] if vector else block_rows(block)
        n = len(block) if vector else len(frames)  # type: ignore[arg-type]
        status = np.full(n, int(_WRONGCRC), dtype=np.uint8)
        if not n:
            return status
        crc_ok, counter = self._crc_ok, self._counter
        if vector:
            valid = crc_ok_many(block, self.data_id_list)
        else:
            valid = np.fromiter((bool(crc_ok(d)) for d in frames), dtype=bool, count=n)
        idx = np.flatnonzero(valid)
        counts = self.counts
        counts.wrong_crc += n - len(idx)
        counts.running += n - len(idx)
        if not len(idx):
            self.status = _WRONGCRC if n else self.status
            return status
        t = np.asarray(times, dtype=np.float64)[idx]
        if vector:  # Profile 2: the counter is byte 1's low nibble
            c = (block[idx, 1] & 0x0F).astype(np.int64)
        else:
            c = np.fromiter((counter(frames[i]) for i in idx), dtype=np.int64, count=len(idx))
        last_c = np.concatenate(([self._last_counter], c[:-1]))
        last_t = np.concatenate(([np.nan if self._last_rx is None else self._last_rx], t[:-1]))
        timeout = np.zeros(len(idx), dtype=bool)
        if self.timeout_s is not None:
            with np.errstate(invalid="ignore"):
                timeout = t - last_t > self.timeout_s  # NaN (no frame yet) compares False
            if self._timed_out:  # a poll timed out before this chunk's first valid frame
                timeout[0] = True
        initial = (last_c < 0) | timeout
        out = np.full(len(idx), int(_OK), dtype=np.uint8)
        mod = self.modulus
        if mod:
            delta = (c - last_c) % mod
            out[delta == 0] = int(_REPEATED)
            some = (delta > 1) & (delta <= self.max_delta_counter)
            out[some] = int(_OKSOMELOST)
            out[delta > self.max_delta_counter] = int(_WRONGSEQUENCE)
            lost = int((delta[some & ~initial] - 1).sum())
            counts.lost += lost
            counts.running += lost
        out[initial] = int(_INITIAL)
        for code, field in ((_OK, "ok"), (_REPEATED, "repeated"), (_OKSOMELOST, "ok_some_lost"),
                            (_WRONGSEQUENCE, "wrong_sequence"), (_INITIAL, "initial")):
            k = int(np.count_nonzero(out == int(code)))
            setattr(counts, field, getattr(counts, field) + k)
            if code in (_REPEATED, _WRONGSEQUENCE):
                counts.running += k
        timeouts = int(np.count_nonzero(timeout[1:] if self._timed_out else timeout))
        counts.timeouts += timeouts
        counts.running += timeouts
        status[idx] = out
        self._last_counter, self._last_rx, self._timed_out = int(c[-1]), float(t[-1]), False
        self.status = E2EStatus(int(status[-1]))
        return status

    def poll_timeout(self, now: float) -> bool:
        """True while no CRC-valid frame arrived within the timeout.

        The first poll before any frame starts the timer, so a receiver created early
        does not time out before the sender had its chance.
        """
        timeout_s = self.timeout_s
        if timeout_s is None:
            return False
        last = self._last_rx
        if last is None:
            self._last_rx = now
            return False
        if now - last <= timeout_s:
            return False
        if not self._timed_out:
            self._timed_out = True
            self.counts.timeouts += 1
            self.counts.running += 1
        self.status = E2EStatus.NONEWDATA
        return True

