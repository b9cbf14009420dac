"""E2E Profile 2 wrapper and receiver state machine (hil/e2e.py)."""

from __future__ import annotations

import random

import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from hil.contract import E2ECounts, E2EReceiver, E2EStatus, crc_ok, protect

IDS = bytes.fromhex("3B4C5D6E7F90A1B2C3D4E5F60718293A")
OTHER_IDS = bytes.fromhex("425364758697A8B9CADBECFD0E1F3041")


def frame(counter: int, payload: bytes = b"\x10\x20\x30\x40\x50\x60", ids: bytes = IDS) -> bytes:
    buf = bytearray(b"\x00\x00" + payload)
    protect(buf, ids, counter)
    return bytes(buf)


def test_crc_matches_cantools_profile2_for_all_counters_and_lengths() -> None:
    rng = random.Random(1)
    for dlc in range(2, 9):
        for counter in range(16):
            buf = bytearray(rng.randrange(256) for _ in range(dlc))
            protect(buf, IDS, counter)
            assert buf[1] & 0x0F == counter
            assert buf[0] == compute_profile2_crc(bytes(buf), IDS[counter])


def test_protect_keeps_high_nibble_and_wraps_counter() -> None:
    buf = bytearray(b"\x00\xa7\x01\x02")
    protect(buf, IDS, 17)  # 17 mod 16 = 1
    assert buf[1] == 0xA1
    assert crc_ok(bytes(buf), IDS)


def test_crc_detects_corruption_and_masquerade() -> None:
    good = frame(3)
    assert crc_ok(good, IDS)
    for i in range(len(good)):
        bad = bytearray(good)
        bad[i] ^= 0x04
        assert not crc_ok(bytes(bad), IDS)
    # Same payload and counter under another message's DataIDList must not verify.
    for c in range(16):
        assert not crc_ok(frame(c, ids=OTHER_IDS), IDS)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="16 bytes"):
        E2EReceiver(b"\x01\x02")
    with pytest.raises(ValueError, match="max_delta_counter"):
        E2EReceiver(IDS, max_delta_counter=0)
    with pytest.raises(ValueError, match="max_delta_counter"):
        E2EReceiver(IDS, max_delta_counter=16)


def test_in_sequence_frames_are_initial_then_ok_across_wrap() -> None:
    rx = E2EReceiver(IDS)
    statuses = [rx.check(frame(c & 15), now=c * 1e-3) for c in range(10, 40)]
    assert statuses[0] is E2EStatus.INITIAL
    assert all(s is E2EStatus.OK for s in statuses[1:])
    assert rx.counts == E2ECounts(ok=29, initial=1)
    assert all(s.valid for s in statuses)


def test_wrong_crc_does_not_disturb_sequence() -> None:
    rx = E2EReceiver(IDS)
    assert rx.check(frame(0), 0.0) is E2EStatus.INITIAL
    bad = bytearray(frame(1))
    bad[5] ^= 0xFF
    assert rx.check(bytes(bad), 0.001) is E2EStatus.WRONGCRC
    assert not E2EStatus.WRONGCRC.valid
    # The corrupted frame is not taken as "counter 1 seen": a clean counter 1 is OK.
    assert rx.check(frame(1), 0.002) is E2EStatus.OK
    assert rx.counts.wrong_crc == 1
    assert rx.counts.ok == 1


def test_repeated_frame() -> None:
    rx = E2EReceiver(IDS)
    f = frame(4)
    rx.check(f, 0.0)
    assert rx.check(f, 0.001) is E2EStatus.REPEATED
    assert rx.check(f, 0.002) is E2EStatus.REPEATED
    assert rx.check(frame(5), 0.003) is E2EStatus.OK
    assert rx.counts.repeated == 2
    assert not E2EStatus.REPEATED.valid


def test_skipped_counter_is_wrong_sequence_with_max_delta_1() -> None:
    rx = E2EReceiver(IDS, max_delta_counter=1)
    rx.check(frame(0), 0.0)
    assert rx.check(frame(2), 0.001) is E2EStatus.WRONGSEQUENCE
    # Resynchronised on the received counter: the next in-order frame is OK again.
    assert rx.check(frame(3), 0.002) is E2EStatus.OK
    assert rx.counts.wrong_sequence == 1
    assert rx.counts.lost == 0


def test_skipped_counters_are_ok_some_lost_within_max_delta() -> None:
    rx = E2EReceiver(IDS, max_delta_counter=3)
    rx.check(frame(14), 0.0)
    assert rx.check(frame(0), 0.001) is E2EStatus.OKSOMELOST  # 15 lost, across the wrap
    assert rx.check(frame(3), 0.002) is E2EStatus.OKSOMELOST  # 1, 2 lost
    assert rx.check(frame(7), 0.003) is E2EStatus.WRONGSEQUENCE  # delta 4 > 3
    assert rx.check(frame(8), 0.004) is E2EStatus.OK
    assert rx.counts.ok_some_lost == 2
    assert rx.counts.lost == 3
    assert rx.counts.wrong_sequence == 1
    assert E2EStatus.OKSOMELOST.valid


def test_timeout_gives_nonewdata_once_per_episode_then_initial() -> None:
    rx = E2EReceiver(IDS, cycle_s=0.001, timeout_cycles=3)
    assert not rx.poll_timeout(0.0)  # arms the timer, no frame expected yet
    assert not rx.poll_timeout(0.003)
    assert rx.poll_timeout(0.0031)  # nothing for more than 3 cycles since arming
    assert rx.status is E2EStatus.NONEWDATA
    assert rx.check(frame(0), 0.004) is E2EStatus.INITIAL
    assert rx.check(frame(1), 0.005) is E2EStatus.OK
    assert not rx.poll_timeout(0.008)
    assert rx.poll_timeout(0.0081)
    assert rx.poll_timeout(0.009)  # still timed out, same episode
    assert rx.counts.timeouts == 2
    # After a timeout the sender's counter may be anywhere: resynchronise with INITIAL.
    assert rx.check(frame(9), 0.010) is E2EStatus.INITIAL
    assert rx.check(frame(10), 0.011) is E2EStatus.OK
    assert rx.counts == E2ECounts(ok=2, initial=2, timeouts=2)
    assert rx.counts.errors == 2


def test_unpolled_gap_still_counts_as_timeout() -> None:
    rx = E2EReceiver(IDS, cycle_s=0.001, timeout_cycles=2)
    rx.check(frame(0), 0.0)
    assert rx.check(frame(5), 0.010) is E2EStatus.INITIAL
    assert rx.counts.timeouts == 1
    assert rx.counts.wrong_sequence == 0


def test_event_message_never_times_out() -> None:
    rx = E2EReceiver(IDS, cycle_s=None)
    rx.poll_timeout(0.0)
    assert not rx.poll_timeout(1e6)
    assert rx.counts.timeouts == 0


def test_reset_forgets_state() -> None:
    rx = E2EReceiver(IDS)
    rx.check(frame(0), 0.0)
    rx.check(frame(0), 0.0)
    rx.reset()
    assert rx.counts == E2ECounts()
    assert rx.check(frame(7), 0.0) is E2EStatus.INITIAL


def test_the_running_total_is_errors_and_lost_whatever_happened() -> None:
    """E2ECounts.running (one add where an error is counted; the run loop reads it every
    period) equals errors_and_lost after every frame and poll of a stream with every outcome."""
    rng = random.Random(7)
    rx = E2EReceiver(IDS, max_delta_counter=3, cycle_s=0.001, timeout_cycles=3)
    c, now, kinds = 0, 0.0, set()
    for _ in range(3000):
        r = rng.random()
        now += 0.001 if r > 0.02 else 0.01  # some gaps time out (a poll sees some, a frame the rest)
        if r < 0.1:
            rx.poll_timeout(now)
        data = frame(c & 15)
        if 0.1 <= r < 0.15:
            data = bytes([data[0] ^ 0x11]) + data[1:]
        kinds.add(rx.check(data, now))
        c += 1 if r < 0.8 else 0 if r < 0.85 else rng.choice((2, 3, 7))
        assert rx.counts.running == rx.counts.errors_and_lost
    assert len(kinds) == len(E2EStatus) - 1  # every outcome but NONEWDATA (a poll's) happened
    assert rx.counts.timeouts and rx.counts.lost
    assert E2ECounts(repeated=2, lost=3).running == 5  # built (replace, +) from its fields
