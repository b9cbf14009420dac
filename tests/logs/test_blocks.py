"""RunLog.iter_blocks: several topics in one pass, each channel's blocks (joined across chunks)
equal to channel(), JSON records as logged, a span read from its chunks only, a damaged chunk
ending the stream where channel() ends, and a caller that stops early."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.logs import RunLogger, _read, open_log
from hil.logs._mcap import TOPIC_ECU_STATUS, TOPIC_EVENTS, TOPIC_FRAMES, TOPIC_PACING, TOPIC_TRUTH

TOPICS = [TOPIC_FRAMES, TOPIC_TRUTH, TOPIC_ECU_STATUS, TOPIC_EVENTS, TOPIC_PACING]
CDR = (TOPIC_FRAMES, TOPIC_TRUTH, TOPIC_ECU_STATUS)


def write(path: Path, n: int = 4000, compression: str = "zstd") -> Path:
    log = RunLogger(path, metadata={}, chunk_size=16 * 1024, compression=compression)
    for k in range(n):
        t = k * 1e-3
        log.frame(t, 0x100 + k % 3, bytes([k & 0xFF] * (k % 9)), "tx" if k % 2 else "rx", "vcan0")
        log.truth(t, {"t": t, "u_dc": 12.0 + 1e-3 * k, "regen": k % 2})
        if k % 10 == 0:
            log.ecu_status(t, {"leso_disturbance": 0.5 * k})
        if k % 500 == 0:
            log.event(t, "tick", str(k), k=k, **({"extra": True} if k % 1000 else {}))
            log.pacing(t, {"ticks": k}, final=k == n - n % 500)
    log.close()
    return path


def gather(blocks) -> dict[str, list]:
    out: dict[str, list] = {}
    for topic, block in blocks:
        out.setdefault(topic, []).append(block)
    return out


def joined(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@pytest.fixture(scope="module")
def path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write(tmp_path_factory.mktemp("blocks") / "run.mcap")


@pytest.mark.parametrize("group_bytes", [_read.GROUP_BYTES, 20_000], ids=["default", "small_groups"])
def test_one_pass_gives_each_channel_as_channel_does(path: Path, group_bytes: int, monkeypatch) -> None:
    monkeypatch.setattr(_read, "GROUP_BYTES", group_bytes)
    log = open_log(path)
    assert len(log.chunks) > 10
    got = gather(log.iter_blocks(TOPICS, records=True))
    assert set(got) == set(TOPICS)
    for topic, blocks in got.items():
        if isinstance(blocks[0], list):  # a JSON channel: its records as logged, with their log times
            assert topic == TOPIC_EVENTS
            records = [item for block in blocks for item in block]
            assert records == [(ns, rec) for _, ns, rec in log.iter_records(topic)]
            continue
        want = log.channel(topic)
        have = joined(blocks)
        assert set(have) == set(want), topic
        for k in want:
            np.testing.assert_array_equal(have[k], want[k], err_msg=f"{topic} {k}")
        if topic in CDR:  # several chunks' share of a channel in one block, in file order
            assert len(blocks) < len(log.chunks)
    events = [rec for _, rec in (item for block in got[TOPIC_EVENTS] for item in block)]
    assert [e.get("extra") for e in events[:3]] == [None, True, None]  # each record's own keys
    columns = joined([b for _, b in log.iter_blocks(TOPIC_EVENTS)])  # records=False: columns
    np.testing.assert_array_equal(columns["k"], log.channel(TOPIC_EVENTS)["k"])


def test_a_span_is_read_from_its_chunks_only(path: Path) -> None:
    log = open_log(path)
    truth = log.truth()
    ns = truth["log_time_ns"]
    lo, hi = int(ns[1500]), int(ns[1600])
    have = joined([b for _, b in log.iter_blocks(TOPIC_TRUTH, start_ns=lo, end_ns=hi)])
    inside = (have["log_time_ns"] >= lo) & (have["log_time_ns"] <= hi)
    np.testing.assert_array_equal(have["u_dc"][inside], truth["u_dc"][1500:1601])  # every row of the span
    assert 101 <= len(have["t"]) < len(truth["t"]) // 4  # and the chunks around it, not the log
    assert not list(log.iter_blocks(TOPIC_TRUTH, start_ns=int(ns[-1]) + 1))  # after the last message


def test_damaged_chunk_ends_the_blocks_where_channel_ends(tmp_path: Path) -> None:
    path = write(tmp_path / "damaged.mcap", compression="none")
    chunks = open_log(path).chunks
    data = bytearray(path.read_bytes())
    data[chunks[len(chunks) // 2].offset + 200] ^= 0xFF
    path.write_bytes(bytes(data))
    log = open_log(path)
    have = joined([b for t, b in log.iter_blocks(TOPICS, records=True) if t == TOPIC_TRUTH])
    assert "crc" in log.damaged.lower()
    want = open_log(path).truth()
    assert 0 < len(have["t"]) == len(want["t"]) < 4000
    np.testing.assert_array_equal(have["t"], want["t"])


def test_a_caller_may_stop_early(path: Path) -> None:
    log = open_log(path)
    blocks = log.iter_blocks([TOPIC_TRUTH])
    first = next(blocks)
    blocks.close()  # the read-ahead stops with it
    assert first[0] == TOPIC_TRUTH and len(first[1]["t"]) > 0 and not log.damaged


def test_fields_keep_only_what_is_asked_for(path: Path) -> None:
    log = open_log(path)
    asked = {TOPIC_FRAMES: ("t", "id", "is_rx", "direction"), TOPIC_EVENTS: ("kind", "nothing")}
    got = gather(log.iter_blocks([TOPIC_FRAMES, TOPIC_EVENTS], fields=asked))
    frames, events = joined(got[TOPIC_FRAMES]), joined(got[TOPIC_EVENTS])
    assert set(frames) == {"t", "id", "is_rx", "log_time_ns"}  # a CDR channel's own fields: no direction derived
    assert set(events) == {"kind", "log_time_ns"}  # a JSON channel's keys
    want = log.channel(TOPIC_FRAMES)
    for k in frames:
        np.testing.assert_array_equal(frames[k], want[k])
    np.testing.assert_array_equal(events["kind"], log.channel(TOPIC_EVENTS)["kind"])
    assert list(_read.status_names(np.array([0, 2], dtype=np.uint8))) == ["OK", "WRONGCRC"]
