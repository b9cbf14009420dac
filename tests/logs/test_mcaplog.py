"""MCAP run logs: round trip of every channel, truncated files and a real SIGKILL, flushing by
size and by (fake) time, closing on exceptions, memory. No assertion depends on wall time."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hil.contract import DEFAULT_DBC, Codec, FrameStatus
from hil.contract import E2EStatus
from hil.logs import LogValidationError, columns, open_log, parse_layout, validate
from hil.logs._mcap import (
    TOPIC_DECODED_PREFIX,
    TOPIC_ECU_STATUS,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_LABELS,
    TOPIC_LEDGER,
    TOPIC_LOG,
    TOPIC_PACING,
    TOPIC_TRUTH,
    RunLogger,
)
from plant_rt.plant import Ledger, Plant

TRUTH_KEYS = tuple(Plant(jit=False).truth())
LEDGER_KEYS = tuple(Ledger.__dataclass_fields__)
INT_TRUTH = {"stage", "quadrant", "regen", "overspeed", "diode", "v_sat"}
REL = 1e-11  # 12 significant digits in the log


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def truth_at(k: int) -> dict[str, float | int]:
    t = k * 1e-3
    rec: dict[str, float | int] = {}
    for i, key in enumerate(TRUTH_KEYS):
        if key in INT_TRUTH:
            rec[key] = (k // (250 + 50 * i)) % 5 if key in ("stage", "quadrant") else (k // 400) % 2
        else:
            rec[key] = (i + 1) * math.sin(0.37 * t * (i + 1)) + 1e-7 * k
    rec["t"] = t
    return rec


def ledger_at(k: int) -> dict[str, float]:
    return {key: (i + 1) * 0.001 * k + 1e-9 * i for i, key in enumerate(LEDGER_KEYS)}


def frame_at(k: int) -> tuple[float, int, bytes, str, str]:
    direction = "tx" if k % 2 == 0 else "rx"
    return 12.5 + k * 1e-3 + (1.7e-5 if direction == "rx" else 0.0), 0x100 + k % 3, \
        bytes((k + j) & 0xFF for j in range(k % 9)), direction, "vcan0" if k % 5 else "vcan1"


# ---------------------------------------------------------------------------- round trip


@pytest.fixture(scope="module")
def synthetic_run(tmp_path_factory: pytest.TempPathFactory, contract) -> dict:
    """A 3 s synthetic run at 1 kHz through every RunLogger method."""
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    tx, rx = Codec(contract), Codec(contract)
    dbc_text = DEFAULT_DBC.read_text()
    plan_text = "name: round trip\nsteps:\n  - hold: 3 s\n"
    meta = {"plan": plan_text, "dbc": dbc_text, "parameters": {"bus.u_dc0": 12.0, "mode": "lockstep"},
            "seed": {"seed": "1234"}}
    frames, decoded, truths, ledgers, events, ecu = [], [], [], [], [], []
    with RunLogger(path, metadata=meta, contract=contract, chunk_size=64 * 1024,
                   attachments={"plan.yaml": plan_text, "sbw_hil.dbc": dbc_text}) as log:
        for k in range(3000):
            t = k * 1e-3
            f = frame_at(k)
            log.frame(*f)
            frames.append(f)
            data = tx.encode("PlantFast", {"BusVoltage": 12 + math.sin(t), "CurrentQ": 3 * math.cos(t),
                                           "CurrentD": -0.5, "MotorSpeed": 40.0, "PlantFast_State": 1})
            log.frame(t, 0x100, data, "tx", "vcan0")
            frames.append((t, 0x100, data, "tx", "vcan0"))
            name, values, status = rx.decode(0x100, data, t)
            log.decoded(t, name, values, status, "rx")
            decoded.append((t, values, status))
            tr = truth_at(k)
            log.truth(t, tr)
            truths.append(tr)
            if k % 10 == 0:
                lg = ledger_at(k)
                log.ledger(t, lg)
                ledgers.append(lg)
                st = {"leso_disturbance": 0.01 * k, "derating": 0.0, "state": "RUN"}
                log.ecu_status(t, st)
                ecu.append(st)
            if k % 1000 == 999:
                log.pacing(t, {"ticks": k + 1, "deadline_misses": 0, "mode": "lockstep"})
            if k in (500, 1500):
                log.event(t, "fault_injected", "PlantFast dropped", fault="drop", count=3)
                events.append((t, "fault_injected"))
        # frames the contract never sends: extended, FD, RTR, error
        specials = [
            dict(t=3.0, arbitration_id=0x1ABCDE0, data=b"\x01\x02", is_extended=True),
            dict(t=3.001, arbitration_id=0x300, data=bytes(range(16)), is_fd=True),
            dict(t=3.002, arbitration_id=0x301, data=b"", is_rtr=True, dlc=4),
            dict(t=3.003, arbitration_id=0x0, data=b"", is_error=True),
        ]
        for s in specials:
            log.frame(**s)
        log.decoded(3.004, "PlantFast", {}, FrameStatus.BAD_DLC)
        final = ledger_at(3000)
        log.ledger(3.004, final, final=True)
        log.pacing(3.004, {"ticks": 3000, "deadline_misses": 0, "mode": "lockstep"}, final=True)
        log.event(3.004, "verdict", "PASS", passed=True)
        counts = dict(frames=log.frames_logged, tx=log.frames_tx, rx=log.frames_rx)
    return dict(path=path, epoch_ns=log.epoch_ns, frames=frames, specials=specials, decoded=decoded, truths=truths,
                ledgers=ledgers, final=final, events=events, ecu=ecu, meta=meta, counts=counts,
                plan=plan_text, dbc=dbc_text)


def test_frame_counts_equal_calls(synthetic_run: dict) -> None:
    n_calls = len(synthetic_run["frames"]) + len(synthetic_run["specials"])
    c = synthetic_run["counts"]
    assert c["frames"] == n_calls == c["tx"] + c["rx"]
    log = open_log(synthetic_run["path"])
    assert log.complete and log.truncated_bytes == 0
    assert log.frame_count == n_calls
    assert len(log.frames()) == n_calls
    assert int(log.metadata["run_end"]["frames_logged"]) == n_calls


def test_frames_round_trip(synthetic_run: dict) -> None:
    fr = open_log(synthetic_run["path"]).frames()
    for row, (t, fid, data, direction, channel) in zip(fr, synthetic_run["frames"]):
        assert row["timestamp"] == t  # exact: the run's clock is a float64 field
        assert row["log_time_ns"] == synthetic_run["epoch_ns"] + round(t * 1e9)  # UTC
        assert (row["id"], row["direction"], row["channel"]) == (fid, direction, channel)
        assert row["dlc"] == len(data)
        assert bytes(row["data"][: len(data)]) == data and not row["data"][len(data):].any()
        assert not (row["is_extended"] or row["is_fd"] or row["is_rtr"] or row["is_error"])
    ext, fd, rtr, err = fr[-4:]
    assert ext["is_extended"] and ext["id"] == 0x1ABCDE0
    assert fd["is_fd"] and fd["dlc"] == 16 and bytes(fd["data"][:16]) == bytes(range(16))
    assert fr.dtype["data"].shape == (64,)  # the frame layout has room for CAN FD
    assert rtr["is_rtr"] and rtr["dlc"] == 4
    assert err["is_error"]


def test_truth_and_labels_round_trip(synthetic_run: dict) -> None:
    log = open_log(synthetic_run["path"])
    truth = log.truth()
    expected = columns(synthetic_run["truths"])
    assert set(truth) == set(TRUTH_KEYS) | {"log_time_ns"}
    for key in TRUTH_KEYS:
        if key in INT_TRUTH:
            assert truth[key].dtype == np.int64
            np.testing.assert_array_equal(truth[key], expected[key])
        else:
            np.testing.assert_allclose(truth[key], expected[key], rtol=REL, atol=1e-300)
    labels = log.labels()
    stages = expected["stage"]
    changes = 1 + int(np.count_nonzero(
        (np.diff(stages) != 0) | (np.diff(expected["quadrant"]) != 0) | (np.diff(expected["regen"]) != 0)))
    assert len(labels["t"]) == changes
    assert labels["stage_name"][0] == "centred" and set(labels["stage_name"]) <= {"centred", "I", "II", "III", "IV"}
    k = np.searchsorted(expected["t"], labels["t"])
    np.testing.assert_array_equal(labels["stage"], stages[k])


def test_decoded_round_trip(synthetic_run: dict) -> None:
    dec = open_log(synthetic_run["path"]).decoded("PlantFast")
    rows = synthetic_run["decoded"]
    assert len(dec["timestamp"]) == len(rows) + 1
    assert dec["e2e"][0] == "INITIAL" and dec["e2e"][1] == "OK"
    assert dec["e2e_status"][1] == int(E2EStatus.OK) and dec["e2e_valid"][1]
    for key in ("BusVoltage", "CurrentQ", "PlantFast_Counter"):
        np.testing.assert_allclose(dec[key][:-1], [v[key] for _, v, _ in rows], rtol=REL)
    # the BAD_DLC decode has no values: its signal columns are NaN there
    assert dec["e2e"][-1] == "BAD_DLC" and math.isnan(dec["BusVoltage"][-1])


def test_ledger_ecu_pacing_events_round_trip(synthetic_run: dict) -> None:
    log = open_log(synthetic_run["path"])
    ledger = log.ledger()
    assert len(ledger["t"]) == len(synthetic_run["ledgers"]) + 1
    np.testing.assert_allclose(ledger["E_SAT_ava"][:-1], [x["E_SAT_ava"] for x in synthetic_run["ledgers"]],
                               rtol=REL)
    final = log.ledger_final()
    assert final is not None and final["final"] == 1
    for key in LEDGER_KEYS:
        assert final[key] == pytest.approx(synthetic_run["final"][key], rel=REL)
    ecu = log.ecu_status()
    assert list(ecu["state"][:3]) == ["RUN"] * 3
    np.testing.assert_allclose(ecu["leso_disturbance"], [x["leso_disturbance"] for x in synthetic_run["ecu"]])
    pacing = log.pacing()
    assert [p["final"] for p in pacing] == [False, False, False, True]
    events = log.events()
    assert [(e["t"], e["kind"]) for e in events[:2]] == synthetic_run["events"]
    assert events[0]["fault"] == "drop" and events[0]["count"] == 3
    assert events[-1]["kind"] == "verdict" and events[-1]["passed"] is True


def test_metadata_and_attachments(synthetic_run: dict) -> None:
    log = open_log(synthetic_run["path"])
    assert log.metadata_text("plan") == synthetic_run["plan"]
    assert log.metadata_text("dbc") == synthetic_run["dbc"]
    assert log.metadata["parameters"] == {"bus.u_dc0": "12.0", "mode": "lockstep"}
    assert log.metadata["seed"] == {"seed": "1234"}
    versions = log.metadata["versions"]
    for pkg in ("sbw-hil", "python-can", "cantools", "numpy", "mcap", "numba"):
        assert versions[pkg] not in ("", "not installed")
    assert int(log.metadata["host"]["cpu_count"]) >= 1 and log.metadata["host"]["hostname"]
    assert log.metadata["run_end"]["clean"] == "true"
    assert log.attachments["plan.yaml"].decode() == synthetic_run["plan"]
    assert log.attachments["sbw_hil.dbc"].decode() == synthetic_run["dbc"]


def test_channels_are_json_schema_and_valid(synthetic_run: dict) -> None:
    report = validate(synthetic_run["path"])
    log = open_log(synthetic_run["path"])
    assert report.topic_counts == log.topic_counts
    assert set(log.topics) == {TOPIC_FRAMES, TOPIC_TRUTH, TOPIC_LEDGER, TOPIC_LABELS, TOPIC_ECU_STATUS,
                               TOPIC_PACING, TOPIC_EVENTS, TOPIC_LOG, TOPIC_DECODED_PREFIX + "PlantFast"}
    assert_every_channel_valid(synthetic_run["path"])


def assert_every_channel_valid(path: Path, sample: int = 50) -> None:
    """Up to `sample` messages of every channel against its schema, read by other code than ours:
    a JSON channel's records validate against its JSON schema (jsonschema); a ros2msg/CDR
    channel's messages decode with mcap-ros2-support (the ROS 2 CDR reader of the mcap project)
    and agree with hil.logs' reader, field by field."""
    import re

    import jsonschema
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    log = open_log(path)
    ours = {t: log.channel(t) for t in log.topics}
    seen: dict[int, int] = {}
    by_time: dict[str, dict[int, list[int]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        names = [s.name for s in summary.schemas.values()]
        assert len(names) == len(set(names)), "schema names are unique"
        for schema, ch, msg in reader.iter_messages(log_time_order=False):
            i = seen.get(ch.id, 0)
            if i >= sample:
                continue
            seen[ch.id] = i + 1
            if ch.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                jsonschema.validate(json.loads(msg.data), json.loads(schema.data))  # strict JSON: no NaN
                continue
            assert (ch.message_encoding, schema.encoding) == ("cdr", "ros2msg"), ch.topic
            # mcap_ros2 holds field names to ROS 2's lower-case rule, which the paper's symbols
            # (P_R, T_e) and DBC signal names break: it reads the bytes under neutral names
            keys = parse_layout(schema.name, schema.data.decode()).keys
            text = schema.data.decode().split("=" * 80)[0]
            for i, key in enumerate(keys):
                text = re.sub(rf"^(\S+) {re.escape(key)}(\s|$)", rf"\1 f{i}\2", text, flags=re.M)
            neutral = Schema(id=schema.id, name=schema.name, encoding=schema.encoding,
                             data=(text + schema.data.decode()[len(schema.data.decode().split("=" * 80)[0]):]).encode())
            decoded = DecoderFactory().decoder_for(ch.message_encoding, neutral)(msg.data)
            stamp = decoded.timestamp.sec * 10**9 + decoded.timestamp.nanosec
            assert stamp == msg.log_time, ch.topic  # the Time field is the log time
            cols = ours[ch.topic]
            # our row for it: the next unused one with its log time (mcap's reader may order
            # messages differently from ours; several frames share a period's time)
            rows = by_time.setdefault(ch.topic, {})
            if not rows:
                for j, ns in enumerate(cols["log_time_ns"].tolist()):
                    rows.setdefault(ns, []).append(j)
            row = rows[msg.log_time].pop(0)
            for i, field in enumerate(keys):
                theirs, mine = getattr(decoded, f"f{i}"), cols[field][row]
                if isinstance(mine, np.ndarray):
                    assert list(theirs) == mine.tolist(), (ch.topic, field)
                elif isinstance(theirs, float) and math.isnan(theirs):
                    assert math.isnan(mine), (ch.topic, field)
                else:
                    assert theirs == mine, (ch.topic, field)
    assert set(seen) == {c.id for c in summary.channels.values()}


def test_decoded_schema_has_units(synthetic_run: dict) -> None:
    with open(synthetic_run["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    ch = next(c for c in summary.channels.values() if c.topic == TOPIC_DECODED_PREFIX + "PlantFast")
    text = summary.schemas[ch.schema_id].data.decode()
    line = next(x for x in text.splitlines() if " BusVoltage" in x)
    assert line.startswith("float64 BusVoltage  # V, [")


# ---------------------------------------------------------------------------- values


def test_non_finite_and_numpy_values(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    with RunLogger(path, metadata={}) as log:
        log.write("/x", 0.0, {"a": 1.5, "b": 2})
        log.write("/x", 0.001, {"a": float("nan"), "b": 3})
        log.write("/x", 0.002, {"a": float("inf"), "b": 4})
        log.write("/x", 0.003, {"a": np.float64(2.5), "b": np.int64(5)})
        log.write("/x", 0.004, {"a": 0.1})  # another key set: a missing int is 0
        with pytest.raises(ValueError, match="extra"):
            log.write("/x", 0.005, {"a": 0.1, "b": 6, "extra": 1.0})  # the layout is the first record's
    x = open_log(path).channel("/x")
    assert x["a"][0] == 1.5 and math.isnan(x["a"][1]) and math.isinf(x["a"][2]) and x["a"][3] == 2.5
    assert list(x["b"]) == [2, 3, 4, 5, 0]
    validate(path)


def test_frame_message_takes_direction_from_is_rx(tmp_path: Path) -> None:
    import can

    path = tmp_path / "msg.mcap"
    with RunLogger(path, metadata={}) as log:
        log.frame_message(can.Message(timestamp=1.5, arbitration_id=0x7FF, is_extended_id=False,
                                      data=b"\x01\x02", is_rx=False, channel="vcan0"))
        log.frame_message(can.Message(timestamp=1.6, arbitration_id=0x1FFFFFFF, data=b"", is_rx=True))
        log.frame_message(can.Message(timestamp=9.9, arbitration_id=0x10, data=b"\x00",
                                      is_extended_id=False), direction="tx", t=1.7)
        assert (log.frames_tx, log.frames_rx) == (2, 1)
    fr = open_log(path).frames()
    assert list(fr["direction"]) == ["tx", "rx", "tx"]
    assert list(fr["channel"]) == ["vcan0"] * 3  # no channel: the log's (first) bus
    assert list(fr["is_extended"]) == [False, True, False]
    assert list(fr["timestamp"]) == [1.5, 1.6, 1.7]


def test_bad_direction_and_time_rejected(tmp_path: Path) -> None:
    with RunLogger(tmp_path / "bad.mcap", metadata={}) as log:
        with pytest.raises(ValueError, match="direction"):
            log.frame(0.0, 0x100, b"\x00", "up")
        with pytest.raises(ValueError, match="negative"):
            log.truth(-1.0, {"t": -1.0})
        assert log.frames_logged == 0
    with pytest.raises(ValueError, match="closed"):
        log.frame(0.0, 0x100, b"\x00", "tx")


# ---------------------------------------------------------------------------- durability


def test_flush_by_time(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "time.mcap"
    log = RunLogger(path, metadata={}, chunk_size=1 << 30, flush_interval_s=1.0, clock=clock)
    for k in range(10):
        log.frame(k * 1e-3, 0x100, b"\x01", "tx")
    clock.now = 0.999
    log.frame(0.010, 0x100, b"\x01", "tx")
    assert log.flush_count == 0 and open_log(path).frame_count == 0  # all still in memory
    clock.now = 1.0
    log.frame(0.011, 0x100, b"\x01", "tx")
    assert log.flush_count == 1 and log.frames_flushed == 12
    assert open_log(path).frame_count == 12  # read while the writer is still open
    clock.now = 1.5
    log.frame(0.012, 0x100, b"\x01", "tx")
    assert log.flush_count == 1  # the interval restarts at each write
    log.close()
    assert open_log(path).frame_count == 13


def test_flush_by_size(tmp_path: Path) -> None:
    path = tmp_path / "size.mcap"
    log = RunLogger(path, metadata={}, chunk_size=8 * 1024, clock=FakeClock())
    for k in range(2000):
        log.frame(k * 1e-3, 0x100, bytes(8), "rx")
    assert log.flush_count >= 2000 * log._frames.size // (8 * 1024) - 1
    assert open_log(path).frame_count == log.frames_flushed > 1900
    log.close()
    validate(path)


def test_the_write_thread_writes_what_the_caller_would(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """write_thread=True: the same messages, metadata and attachments as written in the caller,
    in the same order (a metadata record between chunks stays between them), and flush()
    returns with everything on disk."""
    import threading

    from hil.logs import _mcap

    writers: set[str] = set()
    real = _mcap._DirectFile.write

    def write(f: _mcap._DirectFile, data: bytes) -> int:
        writers.add(threading.current_thread().name)
        return real(f, data)

    monkeypatch.setattr(_mcap._DirectFile, "write", write)  # the threads the file is written from
    logs = {}
    for threaded in (False, True):
        writers.clear()
        path = tmp_path / f"threaded-{threaded}.mcap"
        log = RunLogger(path, metadata={"plan": "threaded"}, chunk_size=8 * 1024, clock=FakeClock(),
                        epoch_ns=1_700_000_000_000_000_000, write_thread=threaded)
        for k in range(3000):
            log.frame(*frame_at(k))
            if k % 10 == 0:
                log.truth(k * 1e-3, truth_at(k))
            if k == 1500:
                log.add_metadata("halfway", {"k": str(k)})
                log.flush()
                assert open_log(path).frame_count == log.frames_flushed == k + 1  # on disk
        log.event(3.0, "verdict", "pass")
        log.close()
        # the header and the summary in the caller; with the thread, the chunks there
        assert writers == ({threading.current_thread().name, "sbw-hil-log-writer"} if threaded
                           else {threading.current_thread().name})
        validate(path)
        logs[threaded] = open_log(path)
    a, b = logs[False], logs[True]
    assert a.frames().tobytes() == b.frames().tobytes()
    for key, col in a.truth().items():
        np.testing.assert_array_equal(col, b.truth()[key])
    assert a.events() == b.events() and a.metadata["halfway"] == b.metadata["halfway"] == {"k": "1500"}
    seq = record_sequence(a.path)
    assert seq == record_sequence(b.path) and sum(r.startswith("Chunk ") for r in seq) > 10
    assert seq.index("Metadata halfway") < len(seq) - 5  # between the chunks, not at the end


@pytest.mark.parametrize("queued", [False, True])
def test_a_ctrl_c_while_a_chunk_is_queued_leaves_the_log_whole(tmp_path: Path, queued: bool) -> None:
    """A KeyboardInterrupt in the writer thread's queue while a record call hands it a chunk,
    before or just after the chunk went in: the call raises it once the chunk is queued and out
    of the batch, and the log holds every frame once (its statistics and indexes valid)."""
    path = tmp_path / "ctrl-c.mcap"
    log = RunLogger(path, metadata={}, chunk_size=8 * 1024, clock=FakeClock(), write_thread=True)
    jobs = log._writer._jobs  # noqa: SLF001 - the queue a chunk waits in
    put, hits = jobs.put, []

    def interrupted_put(item: object, *a: object, **k: object) -> None:
        if not hits and log._chunks_built:  # noqa: SLF001 - the first chunk's hand-over
            hits.append(item)
            if queued:
                put(item, *a, **k)
            raise KeyboardInterrupt
        put(item, *a, **k)

    jobs.put = interrupted_put
    n, caught = 0, 0
    while n < 400:
        try:
            log.frame(*frame_at(n))
        except KeyboardInterrupt:
            caught += 1
        n += 1  # the frame was logged before the chunk was built
    log.close()
    validate(path)
    assert caught == 1 and len(hits) == 1
    fr = open_log(path).frames()
    assert len(fr) == n and list(fr["id"]) == [0x100 + k % 3 for k in range(n)]


def record_sequence(path: Path) -> list[str]:
    """The file's records in order: kind, and a metadata record's name or a chunk's size."""
    from mcap.records import Chunk, Metadata
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        return [f"{type(r).__name__} {r.name if isinstance(r, Metadata) else r.uncompressed_size if isinstance(r, Chunk) else ''}"
                for r in StreamReader(f, skip_magic=False, emit_chunks=True).records]


def test_defer_chunks_writes_in_idle(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "defer.mcap"
    log = RunLogger(path, metadata={}, chunk_size=8 * 1024, defer_chunks=True, clock=clock)
    n = 0
    while log._pending_bytes() < 8 * 1024:  # noqa: SLF001 - filling exactly one chunk's worth
        log.frame(n * 1e-3, 0x100, bytes(8), "tx")
        n += 1
    assert log.flush_count == 0  # a full chunk, but no record call writes it
    log.idle()
    assert log.flush_count == 1 and open_log(path).frame_count == n
    pending = 0
    while log.flush_count == 1:  # without idle(): written inline at the 4x hard cap
        pending = log._pending_bytes()  # noqa: SLF001
        log.frame(n * 1e-3, 0x100, bytes(8), "tx")
        n += 1
    assert 0.95 * 4 * 8 * 1024 < pending <= 4 * 8 * 1024
    assert open_log(path).frame_count == n
    log.close()
    validate(path)


@pytest.mark.slow
def test_truncated_file_reads_up_to_last_complete_chunk(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    log = RunLogger(path, metadata={"plan": "x"}, chunk_size=16 * 1024, clock=FakeClock())
    for k in range(5000):
        log.frame(*frame_at(k))
        log.truth(k * 1e-3, truth_at(k))
    flushed = log.frames_flushed
    size = path.stat().st_size
    snapshot = tmp_path / "killed.mcap"
    shutil.copy(path, snapshot)  # what a SIGKILL right now would leave
    log.close()
    with pytest.raises(LogValidationError, match="summary"):
        validate(snapshot)
    full = open_log(snapshot)
    assert not full.complete and full.frame_count == flushed
    chunk_offsets = [c.offset for c in full.chunks]
    # cut at the end of the last chunk (the file's last record: no message indexes follow),
    # inside it, inside its record header, at its start: never an error, only that chunk is lost
    last = chunk_offsets[-1]
    for cut, n_chunks in ((size - 1, len(chunk_offsets) - 1), (last + 20, len(chunk_offsets) - 1),
                          (last + 3, len(chunk_offsets) - 1), (last, len(chunk_offsets) - 1)):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(snapshot.read_bytes()[:cut])
        log_cut = open_log(cut_path)
        assert len(log_cut.chunks) == n_chunks
        fr = log_cut.frames()
        if n_chunks < len(chunk_offsets):
            assert 0 < len(fr) < flushed and log_cut.truncated_bytes == cut - last
        else:
            assert len(fr) == flushed and log_cut.truncated_bytes > 0
        for k in (0, len(fr) // 2, len(fr) - 1):
            t, fid, data, direction, channel = frame_at(k)
            assert (fr[k]["timestamp"], fr[k]["id"], fr[k]["direction"]) == (t, fid, direction)
            assert bytes(fr[k]["data"][: len(data)]) == data
        assert log_cut.metadata_text("plan") == "x"
        assert len(log_cut.truth()["t"]) > 0


def test_damaged_chunk_stops_reading_there(tmp_path: Path) -> None:
    path = tmp_path / "damaged.mcap"
    log = RunLogger(path, metadata={}, chunk_size=8 * 1024, clock=FakeClock(), compression="none")
    for k in range(3000):
        log.frame(*frame_at(k))
    chunks = open_log(path).chunks
    log.close()
    data = bytearray(path.read_bytes())
    data[chunks[-2].offset + 200] ^= 0xFF  # one flipped byte in the second-to-last chunk
    path.write_bytes(bytes(data))
    damaged = open_log(path)
    assert damaged.frame_count == 3000  # a closed file: what was written, from the summary
    fr = damaged.frames()  # what can be read: the chunks before the damaged one
    assert "crc" in damaged.damaged.lower()
    assert 0 < len(fr) < 3000
    t, fid, data, direction, channel = frame_at(len(fr) - 1)
    assert (fr[-1]["timestamp"], fr[-1]["id"]) == (t, fid)
    with pytest.raises(LogValidationError, match="crc"):
        validate(path)


CHILD = textwrap.dedent("""
    import sys
    from hil.logs import RunLogger
    log = RunLogger(sys.argv[1], metadata={"plan": "kill test"}, chunk_size=1 << 20,
                    flush_interval_s=0.05)
    seen, k = 0, 0
    while True:
        log.frame(k * 1e-3, 0x100 + k % 4, k.to_bytes(4, "little") + bytes(4),
                  "tx" if k % 2 == 0 else "rx", "vcan0")
        k += 1
        if log.flush_count != seen:
            seen = log.flush_count
            print(f"flushed {log.frames_flushed}", flush=True)
""")


def test_sigkill_keeps_flushed_records(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE,
                            text=True, cwd=Path(__file__).resolve().parents[2])
    flushed = 0
    try:
        assert proc.stdout is not None
        for _ in range(3):  # three flushes reported: the third count is surely on disk
            line = proc.stdout.readline()
            assert line.startswith("flushed "), line
            flushed = int(line.split()[1])
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    log = open_log(path)
    assert not log.complete and log.metadata_text("plan") == "kill test"
    fr = log.frames()
    assert len(fr) >= flushed > 0
    k = np.arange(len(fr))
    np.testing.assert_array_equal(fr["id"], 0x100 + k % 4)
    np.testing.assert_array_equal(fr["timestamp"], k * 1e-3)
    np.testing.assert_array_equal(fr["direction"], np.where(k % 2 == 0, "tx", "rx"))
    got = fr["data"][:, :4].astype(np.uint32) @ np.array([1, 1 << 8, 1 << 16, 1 << 24], dtype=np.uint32)
    np.testing.assert_array_equal(got, k.astype(np.uint32))


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_exception_closes_the_log(tmp_path: Path, error: BaseException) -> None:
    path = tmp_path / "exc.mcap"
    with pytest.raises(type(error)):
        with RunLogger(path, metadata={}) as log:
            for k in range(100):
                log.frame(k * 1e-3, 0x100, b"\x01\x02", "tx")
            raise error
    assert log.closed
    report = validate(path)
    assert report.topic_counts[TOPIC_FRAMES] == 100
    run = open_log(path)
    assert run.complete and run.metadata["run_end"]["clean"] == "false"
    assert run.events()[-1]["kind"] == "log_aborted"
    assert type(error).__name__ in run.metadata["run_end"]["error"]


# ---------------------------------------------------------------------------- memory


@pytest.mark.slow  # tracemalloc makes the 200k records ~8x slower (~15 s)
def test_memory_flat_for_200k_truth_records(tmp_path: Path) -> None:
    truth = truth_at(1234)
    with RunLogger(tmp_path / "mem.mcap", metadata={}, chunk_size=256 * 1024) as log:
        for k in range(5000):  # warm up: channels registered, first chunks written
            log.truth(k * 1e-3, truth)
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            chunks_before = log.flush_count
            for k in range(5000, 205000):
                truth["t"] = k * 1e-3
                log.truth(k * 1e-3, truth)
            grown = tracemalloc.get_traced_memory()[0] - before
            chunks = log.flush_count - chunks_before
        finally:
            tracemalloc.stop()
    # ~150 MB of records went through; what stays is the chunk in progress (< chunk_size)
    # and the summary's ~1 KB chunk index per written chunk
    assert chunks > 100
    assert grown < 2 * 1024 * 1024, grown


def test_decoded_records_carry_the_receiver_status_of_the_frames(tmp_path: Path, contract) -> None:
    """decode_frames=True: the log's own E2E receiver per message over the frames as logged; a
    repeated, a skipped and a corrupted frame show as AUTOSAR's REPEATED, WRONGSEQUENCE, WRONGCRC."""
    tx = Codec(contract)
    frames = [tx.encode("PlantFast", {"BusVoltage": 12.0}) for _ in range(4)]
    bad = bytes([frames[3][0] ^ 0xFF]) + frames[3][1:]
    skipped = tx.encode("PlantFast", {"BusVoltage": 12.0})
    skipped = tx.encode("PlantFast", {"BusVoltage": 12.0})  # counter + 2: one frame never sent
    path = tmp_path / "e2e.mcap"
    with RunLogger(path, metadata={}, contract=contract, decode_frames=True) as log:
        for k, data in enumerate([frames[0], frames[1], frames[1], frames[2], bad, frames[3], skipped]):
            log.frame(k * 1e-3, 0x100, data, "tx")
    dec = open_log(path).decoded("PlantFast")
    assert list(dec["e2e"]) == ["INITIAL", "OK", "REPEATED", "OK", "WRONGCRC", "OK", "WRONGSEQUENCE"]
    assert list(dec["e2e_valid"]) == [True, True, False, True, False, True, False]
    assert list(dec["BusVoltage"]) == [12.0] * 7
