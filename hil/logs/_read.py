"""Reading sbw-hil MCAP run logs back as numpy arrays.

    from ._read import open_log
    log = open_log("logs/run.mcap")
    truth = log.truth()                     # {"t": array, "u_dc": array, ...}
    frames = log.frames()                   # structured array, one row per logged frame
    print(log.frame_count, log.ledger_final()["eta_rec"], log.metadata["seed"])

open_log() walks the file's top-level records itself (9-byte record header, then the body
parsed by mcap's own record classes), so it reads a log whose writer was killed: no summary, a
partial last record. It keeps every record that is complete and stops at the first that is
not; chunk contents are decompressed and CRC-checked by mcap (get_chunk_data_stream) when read.
validate() is the strict counterpart: it reads with the summary through mcap's readers and
checks that summary, statistics and indices agree with the data. See docs/logs.md.
"""

from __future__ import annotations

import functools
import heapq
import io
import itertools
import json
import os
import struct
from collections import Counter, deque
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream

from hil.contract import E2EStatus, FrameStatus
from hil.errors import LogReadError, LogValidationError

from ._cdr import Layout, parse_layout
from ._mcap import (
    FRAME_CHECK_BASE,
    TOPIC_DECODED_PREFIX,
    TOPIC_ECU_STATUS,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_LABELS,
    TOPIC_LEDGER,
    TOPIC_PACING,
    TOPIC_TRUTH,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
LOG_TIME_COLUMN = "log_time_ns"
READ_AHEAD_BYTES = 8 << 20  # decompressed chunk bytes read ahead of the chunk in use (RunLog._chunk_datas)
GROUP_BYTES = 4 << 20  # decompressed chunk bytes whose runs iter_blocks joins into one block per channel
# A damaged record can fail in the parser (struct.error, McapError), the decompressor (zstd and
# lz4 raise their own types) or the CRC check (ValueError): all of them mean "stop here".
_DAMAGE = (Exception,)


@dataclass(frozen=True)
class ChunkRef:
    """Where a complete chunk record sits in the file (offset of its opcode byte)."""

    offset: int
    length: int
    message_start_time: int
    message_end_time: int
    uncompressed_size: int = 0  # bytes of its records once decompressed


@dataclass
class RunLog:
    """A run log opened by open_log(). Messages are read from the file on demand, chunk by
    chunk, so opening is cheap and memory holds only what a call returns."""

    path: Path
    header: Header | None
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    chunks: list[ChunkRef]
    complete: bool  # the footer was reached: the writer closed the file
    statistics: Statistics | None  # from the summary, if complete
    truncated_bytes: int  # bytes after the last complete record (0 for a closed file)
    damaged: str = ""  # why the walk stopped early (a damaged chunk), "" if it did not
    _counts: dict[str, int] | None = field(default=None, repr=False)
    _layouts: dict[int, Layout | None] = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ overview

    @property
    def topics(self) -> list[str]:
        return sorted({c.topic for c in self.channels.values()})

    @property
    def topic_counts(self) -> dict[str, int]:
        """Messages per topic: from the summary statistics of a closed file, else counted."""
        if self._counts is None:
            if self.statistics is not None and not self.damaged:
                counts: Counter[str] = Counter()
                for cid, n in self.statistics.channel_message_counts.items():
                    counts[self.channels[cid].topic] += n
            else:
                counts = Counter()
                for cid, rows in self._runs(None):
                    counts[self.channels[cid].topic] += len(rows)
            self._counts = dict(counts)
        return self._counts

    @property
    def frame_count(self) -> int:
        return self.topic_counts.get(TOPIC_FRAMES, 0)

    def metadata_text(self, name: str) -> str:
        """A metadata record written from text (RunLogger stores text as {"text": ...})."""
        return self.metadata[name]["text"]

    # ------------------------------------------------------------------ records

    def _layout(self, cid: int) -> Layout | None:
        """The fixed CDR layout of a channel written by RunLogger, else None (JSON)."""
        if cid not in self._layouts:
            ch = self.channels[cid]
            schema = self.schemas.get(ch.schema_id)
            layout = None
            if ch.message_encoding == "cdr" and schema is not None and schema.encoding == "ros2msg":
                layout = parse_layout(schema.name, schema.data.decode())
                if layout is None:
                    raise LogReadError(f"{self.path}: channel {ch.topic}: a ros2msg schema this reader "
                                       "does not know (not written by sbw-hil)")
            elif ch.message_encoding != "json":
                raise LogReadError(f"{self.path}: channel {ch.topic}: message encoding {ch.message_encoding!r}")
            self._layouts[cid] = layout
        return self._layouts[cid]

    def _runs(self, channel_ids: set[int] | None) -> Iterator[tuple[int, np.ndarray]]:
        """(channel_id, rows) in file order: rows is (n, record size) uint8, n message records
        of one channel side by side (bytes 15:23 the log time, 31: the payload)."""
        for runs in self._chunk_runs(channel_ids):
            yield from runs

    def _chunk_runs(self, channel_ids: set[int] | None) -> Iterator[list[tuple[int, np.ndarray]]]:
        """The runs of each chunk (see _runs), a list per chunk."""
        for data in self._chunk_datas(self.chunks):
            yield list(_chunk_runs(data, channel_ids))

    def _chunk_datas(self, chunks: Iterable[ChunkRef]) -> Iterator[bytes]:
        """Each chunk's records, decompressed and CRC-checked, in file order. Stops quietly at a
        chunk that does not decompress or fails its CRC, recording why in .damaged.

        A worker thread reads and decompresses up to READ_AHEAD_BYTES ahead (two chunks at least):
        the decompressor and the CRC release the GIL, so on a second core their cost hides behind
        the caller's. The slack matters: between its C calls the worker waits for the GIL, up to
        the 5 ms switch interval while the caller runs Python."""
        chunks = list(chunks)
        with open(self.path, "rb") as f, ThreadPoolExecutor(1) as pool:
            ahead: deque[tuple[ChunkRef, Any]] = deque()  # (chunk, its future), in file order
            queued = n = 0
            try:
                while ahead or n < len(chunks):
                    while n < len(chunks) and (len(ahead) < 2 or queued < READ_AHEAD_BYTES):
                        ahead.append((chunks[n], pool.submit(_chunk_data, f, chunks[n])))
                        queued += chunks[n].uncompressed_size
                        n += 1
                    ref, future = ahead.popleft()
                    queued -= ref.uncompressed_size
                    try:
                        data = future.result()
                    except _DAMAGE as exc:
                        self.damaged = f"chunk at offset {ref.offset}: {type(exc).__name__}: {exc}"
                        return
                    yield data
            finally:
                pool.shutdown(cancel_futures=True)  # stopped early (damage, or the caller): no further

    def _grouped_runs(self, channel_ids: set[int], chunks: Iterable[ChunkRef]
                      ) -> Iterator[tuple[int, list[np.ndarray]]]:
        """(channel_id, runs): a channel's runs (see _runs) of consecutive chunks of about
        GROUP_BYTES in all, a channel at a time in order of first appearance in the group; each
        channel's runs keep their file order. Why: a chunk's share of a channel is a few dozen
        rows, and numpy costs per call, not per row."""
        group: dict[int, list[np.ndarray]] = {}
        size = 0
        for data in self._chunk_datas(chunks):
            for cid, rows in _chunk_runs(data, channel_ids):
                group.setdefault(cid, []).append(rows)
            size += len(data)
            if size >= GROUP_BYTES:
                yield from group.items()
                group, size = {}, 0
        yield from group.items()  # what was read before the end or a damaged chunk

    def _messages(self, channel_ids: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        """(channel_id, log_time_ns, payload) in file order."""
        for cid, rows in self._runs(channel_ids):
            times = rows[:, 15:23].copy().view("<u8").reshape(-1)
            for ns, row in zip(times.tolist(), rows):
                yield cid, ns, row[31:].tobytes()

    def _ids(self, topics: Iterable[str]) -> set[int]:
        wanted = set(topics)
        return {cid for cid, c in self.channels.items() if c.topic in wanted}

    def iter_records(self, topics: str | Iterable[str]) -> Iterator[tuple[str, int, dict[str, Any]]]:
        """(topic, log_time_ns, record) for every message on the topics, chunk by chunk, and in
        log-time order within a chunk (the writer stores a chunk channel by channel); a CDR
        record as a dict of Python values (slow: for the low-rate channels)."""
        topics = [topics] if isinstance(topics, str) else list(topics)
        for runs in self._chunk_runs(self._ids(topics)):
            by_channel: dict[int, list[np.ndarray]] = {}  # a channel's records keep their file order
            for cid, rows in runs:
                by_channel.setdefault(cid, []).append(rows)
            blocks = [itertools.chain.from_iterable(map(functools.partial(self._records, cid), parts))
                      for cid, parts in by_channel.items()]
            yield from blocks[0] if len(blocks) == 1 else heapq.merge(*blocks, key=itemgetter(1))

    def _records(self, cid: int, rows: np.ndarray) -> Iterator[tuple[str, int, dict[str, Any]]]:
        topic, layout = self.channels[cid].topic, self._layout(cid)
        times = rows[:, 15:23].copy().view("<u8").reshape(-1).tolist()
        if layout is None:
            for ns, row in zip(times, rows):
                yield topic, ns, json.loads(row[31:].tobytes())
            return
        cols = _legacy(topic, layout.decode(rows[:, 31:]), self)
        del cols["timestamp_ns"]  # = the log time, which comes with each record
        lists = {k: v.tolist() for k, v in cols.items()}  # numpy -> Python values, a row at a time
        for i, ns in enumerate(times):
            yield topic, ns, {k: v[i] for k, v in lists.items()}

    def iter_blocks(self, topics: str | Iterable[str], *, records: bool = False,
                    fields: Mapping[str, Iterable[str]] | None = None, start_ns: int | None = None,
                    end_ns: int | None = None) -> Iterator[tuple[str, Any]]:
        """(topic, block) for the topics in one pass over the file, a block of consecutive
        messages of one channel at a time: a long log streamed with numpy instead of a dict per
        record. A block holds a channel's messages of a few consecutive chunks (about
        GROUP_BYTES of the log); each channel's blocks come in file order.

        A block is columns as channel() gives them (log_time_ns included; a CDR channel's fields
        are views of the block's rows: copy what you keep); with records=True a JSON channel's
        block is a list of (log_time_ns, record) instead, the records exactly as logged (events
        and pacing vary in their keys). fields (topic -> names): that topic's columns only those,
        and of a CDR channel then none of the JSON-era names (timestamp, direction, channel,
        e2e; status_names() gives e2e): what is not asked for is neither copied nor derived.
        start_ns / end_ns (log time): only the chunks whose messages overlap that span are read,
        whole (a second look at one stretch of a long log, at the cost of that stretch)."""
        topics = [topics] if isinstance(topics, str) else list(topics)
        keep = {t: {*names, LOG_TIME_COLUMN} for t, names in (fields or {}).items()}
        chunks = self.chunks
        if start_ns is not None or end_ns is not None:
            lo = start_ns if start_ns is not None else -(1 << 63)
            hi = end_ns if end_ns is not None else 1 << 63
            chunks = [c for c in chunks if c.message_end_time >= lo and c.message_start_time <= hi]
        for cid, parts in self._grouped_runs(self._ids(topics), chunks):
            topic, layout = self.channels[cid].topic, self._layout(cid)
            if layout is None:  # JSON: a run holds records of one size, so the parts differ in width
                times = [ns for rows in parts for ns in rows[:, 15:23].copy().view("<i8").reshape(-1).tolist()]
                recs = [json.loads(r[31:].tobytes()) for rows in parts for r in rows]
                if records:
                    yield topic, list(zip(times, recs))
                    continue
                cols = columns(recs, times)
            else:
                rows = np.concatenate(parts) if len(parts) > 1 else np.ascontiguousarray(parts[0])
                cols = layout.view(rows, 31)  # no copies: a frame's data bytes are seldom used
                cols = _legacy(topic, cols, self) if topic not in keep else cols
                cols[LOG_TIME_COLUMN] = np.ndarray((len(rows),), "<i8", rows, 15, (rows.shape[1],))  # a view too
            yield topic, cols if topic not in keep else {k: v for k, v in cols.items() if k in keep[topic]}

    def read(self, topics: Iterable[str]) -> dict[str, dict[str, np.ndarray]]:
        """Several topics in one pass over the file: topic -> columns (see channel())."""
        topics = list(topics)
        ids = self._ids(topics)
        parts: dict[int, list[np.ndarray]] = {cid: [] for cid in ids}
        for cid, rows in self._runs(ids):
            parts[cid].append(rows)
        out: dict[str, dict[str, np.ndarray]] = {t: {} for t in topics}
        for cid, chunks in parts.items():
            topic = self.channels[cid].topic
            if not chunks:
                continue
            layout = self._layout(cid)
            if layout is not None:
                rows = np.concatenate(chunks) if len(chunks) > 1 else chunks[0]
                cols = layout.decode(rows[:, 31:])
                cols[LOG_TIME_COLUMN] = rows[:, 15:23].copy().view("<i8").reshape(-1)
                del cols["timestamp_ns"]
                out[topic] = _legacy(topic, cols, self)
            else:
                recs, times = [], []
                for rows in chunks:
                    times += rows[:, 15:23].copy().view("<i8").reshape(-1).tolist()
                    recs += [json.loads(r[31:].tobytes()) for r in rows]
                out[topic] = columns(recs, times)
        return out

    def channel(self, topic: str) -> dict[str, np.ndarray]:
        """All records of a topic as columns: key -> array, plus "log_time_ns" (int64, UTC).
        CDR channels: each field in its type (float64 with NaN where a value was missing);
        JSON channels: float64 with NaN for null or a missing key, int64 / bool when every value
        is one, str or object otherwise. An unknown topic gives {} (a run may not log it).
        Frames and decoded records also get the names they had in JSON logs (timestamp = the
        run's clock in s, direction "tx"/"rx", e2e = the status name)."""
        return self.read([topic])[topic]

    def records(self, topic: str) -> list[dict[str, Any]]:
        return [rec for _, _, rec in self.iter_records(topic)]

    # ------------------------------------------------------------------ channels by name

    def truth(self) -> dict[str, np.ndarray]:
        return self.channel(TOPIC_TRUTH)

    def labels(self) -> dict[str, np.ndarray]:
        return self.channel(TOPIC_LABELS)

    def decoded(self, message: str) -> dict[str, np.ndarray]:
        return self.channel(TOPIC_DECODED_PREFIX + message)

    def ecu_status(self) -> dict[str, np.ndarray]:
        return self.channel(TOPIC_ECU_STATUS)

    def ledger(self) -> dict[str, np.ndarray]:
        return self.channel(TOPIC_LEDGER)

    def ledger_final(self) -> dict[str, Any] | None:
        """The ledger record logged with final=True (the last one if several), else the last
        ledger record (a killed run), else None."""
        cols = self.ledger()
        if not cols:
            return None
        final = np.flatnonzero(cols["final"]) if "final" in cols else np.array([], dtype=int)
        i = int(final[-1]) if len(final) else len(cols[LOG_TIME_COLUMN]) - 1
        return {k: v[i].tolist() for k, v in cols.items() if k != LOG_TIME_COLUMN}

    def pacing(self) -> list[dict[str, Any]]:
        return self.records(TOPIC_PACING)

    def events(self) -> list[dict[str, Any]]:
        return self.records(TOPIC_EVENTS)

    @property
    def buses(self) -> list[str]:
        """The logical bus names, by bus index (the frames channel's metadata)."""
        meta = next((c.metadata for c in self.channels.values() if c.topic == TOPIC_FRAMES), {})
        names = []
        while f"bus{len(names)}" in meta:
            names.append(meta[f"bus{len(names)}"])
        return names

    # ------------------------------------------------------------------ frames

    def iter_frames(self) -> Iterator[dict[str, Any]]:
        """Frame records (dicts: timestamp = the run's clock in s, log_time_ns, channel = the
        bus name, direction, id, is_extended, is_fd, is_error, is_rtr, dlc, data as a list of
        ints) in logged order, streamed chunk by chunk."""
        ids = self._ids([TOPIC_FRAMES])
        for cid, rows in self._runs(ids):
            layout = self._layout(cid)
            if layout is None:  # a log of format 1 (JSON frames, the same keys)
                for row in rows:
                    yield json.loads(row[31:].tobytes())
                continue
            cols = _legacy(TOPIC_FRAMES, layout.decode(rows[:, 31:]), self)
            n = len(cols["t"])
            lists = {k: cols[k].tolist() for k in ("timestamp", "channel", "direction", "id", "is_extended",
                                                     "is_fd", "is_error", "is_rtr", "dlc")}
            lists["log_time_ns"] = cols["timestamp_ns"].tolist()
            data = cols["data"]
            size = cols["size"].tolist() if "size" in cols else \
                [0 if r else d for r, d in zip(lists["is_rtr"], lists["dlc"])]  # a remote frame: a DLC, no data
            for i in range(n):
                rec = {k: v[i] for k, v in lists.items()}
                rec["data"] = data[i, : size[i]].tolist()
                yield rec

    def frames(self) -> np.ndarray:
        """Every logged frame as a structured array: timestamp f8 (the run's clock),
        log_time_ns i8, channel U (bus name), direction U2, id u4, is_extended/is_fd/is_error/
        is_rtr ?, dlc u2, data u1[N] (unused bytes 0): N the log's frame width, 64 where the bus
        may carry CAN FD frames, 8 on a classic CAN bus (format-1 logs: 8 unless a frame is longer)."""
        cols = self.channel(TOPIC_FRAMES)
        if cols and "t" not in cols:  # format 1: JSON frames
            recs = list(self.iter_frames())
            width = 8 if all(len(r["data"]) <= 8 for r in recs) else 64
            data = np.zeros((len(recs), width), dtype=np.uint8)
            for i, r in enumerate(recs):
                data[i, : len(r["data"])] = r["data"]
            cols = {**cols, "data": data}
        n = len(cols["timestamp"]) if cols else 0
        width = cols["data"].shape[1] if cols else 8
        chan = max([1] + [len(b) for b in self.buses] + ([len(str(c)) for c in cols["channel"]] if n else []))
        dtype = np.dtype([
            ("timestamp", "f8"), (LOG_TIME_COLUMN, "i8"), ("channel", f"U{chan}"),
            ("direction", "U2"), ("id", "u4"), ("is_extended", "?"), ("is_fd", "?"),
            ("is_error", "?"), ("is_rtr", "?"), ("dlc", "u2"), ("data", "u1", (width,)),
        ])
        out = np.zeros(n, dtype=dtype)
        for key in dtype.names:
            if n:
                out[key] = cols[key]
        return out


# ---------------------------------------------------------------------------- chunks

_MSG_HEAD = struct.Struct("<BQHIQ")  # opcode, record length, channel_id, sequence, log_time
_REC_HEAD = struct.Struct("<BQ")


def _chunk_data(f: io.BufferedReader, ref: ChunkRef) -> bytes:
    """The chunk's records, decompressed and CRC-checked by mcap."""
    f.seek(ref.offset + 9)
    chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(ref.length))))
    stream, length = get_chunk_data_stream(chunk, validate_crc=True)
    return stream.read(length)


def _chunk_runs(data: bytes, channel_ids: set[int] | None) -> Iterator[tuple[int, np.ndarray]]:
    """Walk the records of a decompressed chunk (opcode u8, length u64) and yield the wanted
    messages as runs: consecutive message records with the same 11-byte head (opcode, length,
    channel) are one (n, size) view, found with numpy, so a fixed-layout channel written as a
    block costs a few numpy calls per chunk, not a Python step per message."""
    buf = np.frombuffer(data, dtype=np.uint8)
    off, end = 0, len(data)
    while off < end:
        opcode, length = _REC_HEAD.unpack_from(data, off)
        size = 9 + length
        if opcode != Opcode.MESSAGE:
            off += size
            continue
        k = (end - off) // size
        if k == 1 or data[off + size: off + size + 11] != data[off: off + 11]:
            n = 1  # a record of its own (JSON records differ in size): no numpy
        else:  # the 11-byte heads of the rows that could follow, as one void column
            heads = np.ndarray((k,), "V11", data, off, (size,))
            n = int((heads != heads[0]).argmax()) or k  # 0: none differs
        cid = int(buf[off + 9]) | int(buf[off + 10]) << 8
        if channel_ids is None or cid in channel_ids:
            yield cid, buf[off: off + n * size].reshape(n, size)
        off += n * size


def _chunk_schemas_channels(data: bytes) -> Iterator[Schema | Channel]:
    off, end = 0, len(data)
    while off < end:
        opcode, length = _REC_HEAD.unpack_from(data, off)
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            body = ReadDataStream(io.BytesIO(data[off + 9 : off + 9 + length]))
            yield Schema.read(body) if opcode == Opcode.SCHEMA else Channel.read(body)
        off += 9 + length


# ---------------------------------------------------------------------------- columns


_NONE = type(None)


def _column(values: list[Any]) -> np.ndarray:
    types = set(map(type, values))
    if types == {bool}:
        return np.array(values, dtype=bool)
    if types == {int}:
        return np.array(values, dtype=np.int64)
    if types <= {int, float, bool, _NONE}:
        if _NONE in types:
            values = [np.nan if v is None else v for v in values]
        return np.array(values, dtype=np.float64)
    if types <= {str, _NONE}:
        return np.array(["" if v is None else v for v in values], dtype=str)
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out


def columns(records: list[dict[str, Any]], log_times: list[int] | None = None) -> dict[str, np.ndarray]:
    """Records -> columns, keys in order of first appearance; a key missing from a record is
    None there (NaN in a float column)."""
    if not records:
        return {}
    first = records[0].keys()
    if all(rec.keys() == first for rec in records):  # the usual case: one key set
        keys = list(first)
        if len(keys) == 1:
            cols = [[rec[keys[0]] for rec in records]]
        else:
            cols = [list(c) for c in zip(*map(itemgetter(*keys), records))]
        out = {k: _column(c) for k, c in zip(keys, cols)}
    else:
        seen: dict[str, None] = {}
        for rec in records:
            for k in rec:
                seen.setdefault(k, None)
        out = {k: _column([rec.get(k) for rec in records]) for k in seen}
    if log_times is not None and LOG_TIME_COLUMN not in out:
        out[LOG_TIME_COLUMN] = np.array(log_times, dtype=np.int64)
    return out


def _legacy(topic: str, cols: dict[str, np.ndarray], log: RunLog) -> dict[str, np.ndarray]:
    """The names frames and decoded records had in JSON logs, next to the CDR fields."""
    if topic == TOPIC_FRAMES or topic.startswith(TOPIC_DECODED_PREFIX):
        cols = {"timestamp": cols["t"], **cols}
        cols["direction"] = _DIRECTIONS[cols["is_rx"].astype(np.intp)]
        if "bus" in cols:
            names = np.array(log.buses or ["can0"])
            cols["channel"] = names[np.minimum(cols["bus"], len(names) - 1)]
    if topic.startswith(TOPIC_DECODED_PREFIX):
        cols["e2e"] = status_names(cols["e2e_status"])
    return cols


def status_names(codes: np.ndarray) -> np.ndarray:
    """A decoded record's e2e_status codes as names (the `e2e` column): E2EStatus, FrameStatus."""
    if codes.dtype == np.uint8:  # as logged: a lookup, not a loop
        return _STATUS_TABLE[codes]
    return np.array([_STATUS_NAMES.get(int(c), str(int(c))) for c in codes], dtype=str)


_DIRECTIONS = np.array(["tx", "rx"])
_STATUS_NAMES = {int(s): s.name for s in E2EStatus} | {FRAME_CHECK_BASE + int(s): s.name for s in FrameStatus} \
    | {255: ""}
_STATUS_TABLE = np.array([_STATUS_NAMES.get(c, str(c)) for c in range(256)], dtype=str)


# ---------------------------------------------------------------------------- opening


def open_log(path: str | Path) -> RunLog:
    """Open a run log, closed or not (see the module docstring). Raises LogReadError if the
    file is not MCAP."""
    path = Path(path)
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    chunks: list[ChunkRef] = []
    header = None
    statistics = None
    complete = False
    damaged = ""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogReadError(f"{path}: not an MCAP file (bad magic)")
        pos = len(MCAP_MAGIC)
        while True:
            head = f.read(9)
            if len(head) < 9:
                break
            opcode, length = struct.unpack("<BQ", head)
            if pos + 9 + length > size:  # the record was being written when the writer died
                break
            try:
                if opcode == Opcode.CHUNK:
                    # Only the chunk header is parsed here; contents are checked when read.
                    stream = ReadDataStream(f)
                    start, end, size_records = stream.read8(), stream.read8(), stream.read8()
                    f.seek(pos + 9 + length)
                    chunks.append(ChunkRef(pos, length, start, end, size_records))
                elif opcode == Opcode.FOOTER:
                    complete = True
                    pos += 9 + length
                    break
                else:
                    body = ReadDataStream(io.BytesIO(f.read(length)))
                    if opcode == Opcode.HEADER:
                        header = Header.read(body)
                    elif opcode == Opcode.SCHEMA:
                        s = Schema.read(body)
                        schemas[s.id] = s
                    elif opcode == Opcode.CHANNEL:
                        c = Channel.read(body)
                        channels[c.id] = c
                    elif opcode == Opcode.METADATA:
                        m = Metadata.read(body)
                        metadata[m.name] = dict(m.metadata)
                    elif opcode == Opcode.ATTACHMENT:
                        a = Attachment.read(body)
                        attachments[a.name] = bytes(a.data)
                    elif opcode == Opcode.STATISTICS:
                        statistics = Statistics.read(body)
            except _DAMAGE as exc:
                damaged = f"record 0x{opcode:02X} at offset {pos}: {type(exc).__name__}: {exc}"
                break
            pos += 9 + length
    log = RunLog(
        path=path, header=header, metadata=metadata, attachments=attachments, schemas=schemas,
        channels=channels, chunks=chunks, complete=complete, statistics=statistics,
        truncated_bytes=size - pos if not complete else 0, damaged=damaged,
    )
    # Format 2 writes schemas and channels at the top level (found above); format 1 (mcap's
    # Writer) put them inside the chunks, so such a file without a summary lists them only here.
    if not complete:
        _learn_channels(log)
    return log


def _learn_channels(log: RunLog) -> None:
    """Channels and schemas from inside the chunks; drops chunks after a damaged one."""
    good: list[ChunkRef] = []
    with open(log.path, "rb") as f:
        for ref in log.chunks:
            try:
                data = _chunk_data(f, ref)
                found = list(_chunk_schemas_channels(data))
            except _DAMAGE as exc:
                log.damaged = f"chunk at offset {ref.offset}: {type(exc).__name__}: {exc}"
                break
            for rec in found:
                if isinstance(rec, Schema):
                    log.schemas[rec.id] = rec
                else:
                    log.channels[rec.id] = rec
            good.append(ref)
    log.chunks = good


# ---------------------------------------------------------------------------- validation


@dataclass(frozen=True)
class ValidationReport:
    message_count: int
    topic_counts: dict[str, int]
    chunk_count: int
    metadata_count: int
    attachment_count: int
    message_start_time: int
    message_end_time: int


def validate(path: str | Path) -> ValidationReport:
    """Read the log strictly through mcap's readers, with the summary: the summary and
    statistics must exist and agree with the messages found through the chunk indexes
    (SeekingReader) and through a linear pass that checks every chunk CRC, the data section
    CRC and every message index (StreamReader). Raises LogValidationError listing problems."""
    path = Path(path)
    with open(path, "rb") as f:
        f.seek(max(0, os.fstat(f.fileno()).st_size - len(MCAP_MAGIC)))
        if f.read() != MCAP_MAGIC:
            raise LogValidationError(path, ["no footer and summary (the log was not closed)"])
        f.seek(0)
        try:
            return _validate(path, f)
        except LogValidationError:
            raise
        except _DAMAGE as exc:  # mcap's readers raise on damage: that is a finding too
            raise LogValidationError(path, [f"mcap cannot read it: {type(exc).__name__}: {exc}"]) from exc


def _validate(path: Path, f: io.BufferedReader) -> ValidationReport:
    problems: list[str] = []
    reader = make_reader(f, validate_crcs=True)
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        raise LogValidationError(path, ["no summary/statistics"])
    stats = summary.statistics
    by_id: Counter[int] = Counter()
    times: list[int] = []
    for _, channel, message in reader.iter_messages(log_time_order=False):
        by_id[channel.id] += 1
        times.append(message.log_time)
    n = sum(by_id.values())
    if n != stats.message_count:
        problems.append(f"{n} messages via the chunk indexes, statistics say {stats.message_count}")
    if dict(by_id) != {k: v for k, v in stats.channel_message_counts.items() if v}:
        problems.append(f"per-channel counts {dict(by_id)} != statistics "
                        f"{dict(stats.channel_message_counts)}")
    if len(summary.chunk_indexes) != stats.chunk_count:
        problems.append(f"{len(summary.chunk_indexes)} chunk indexes, statistics say {stats.chunk_count}")
    if len(summary.channels) != stats.channel_count:
        problems.append(f"{len(summary.channels)} channels in the summary, statistics say {stats.channel_count}")
    if len(summary.schemas) != stats.schema_count:
        problems.append(f"{len(summary.schemas)} schemas in the summary, statistics say {stats.schema_count}")
    n_meta = sum(1 for _ in reader.iter_metadata())
    if not n_meta == len(summary.metadata_indexes) == stats.metadata_count:
        problems.append(f"metadata: {n_meta} read, {len(summary.metadata_indexes)} indexed, "
                        f"statistics say {stats.metadata_count}")
    n_att = sum(1 for _ in reader.iter_attachments())
    if not n_att == len(summary.attachment_indexes) == stats.attachment_count:
        problems.append(f"attachments: {n_att} read, {len(summary.attachment_indexes)} indexed, "
                        f"statistics say {stats.attachment_count}")
    if times and (min(times) != stats.message_start_time or max(times) != stats.message_end_time):
        problems.append("message start/end times differ from the statistics")
    for ci in summary.chunk_indexes:
        if ci.message_start_time > ci.message_end_time:
            problems.append(f"chunk at {ci.chunk_start_offset}: start time after end time")

    f.seek(0)
    index_problems, linear = _check_message_indexes(f)  # one linear pass, every CRC checked
    if linear != n:
        problems.append(f"linear pass found {linear} messages, the indexed pass {n}")
    problems += index_problems
    if problems:
        raise LogValidationError(path, problems)
    return ValidationReport(
        message_count=n,
        topic_counts={summary.channels[c].topic: k for c, k in by_id.items()},
        chunk_count=stats.chunk_count,
        metadata_count=stats.metadata_count,
        attachment_count=stats.attachment_count,
        message_start_time=stats.message_start_time,
        message_end_time=stats.message_end_time,
    )


def _check_message_indexes(f: io.BufferedReader) -> tuple[list[str], int]:
    """Each chunk's MessageIndex records (which follow it) list exactly its messages; also the
    number of messages the linear pass read (in chunks or not)."""
    problems: list[str] = []
    pending: dict[int, list[int]] | None = None
    n_chunk = n_before = 0
    n_messages = 0

    indexed: list[bool] = []  # per chunk: did any message index follow it

    def settle() -> None:
        if pending is not None:
            indexed.append(len(pending) < n_before)
            if pending and len(pending) < n_before:  # some channels indexed, not all
                problems.append(f"chunk {n_chunk}: channels {sorted(pending)} have no message index")

    for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
        if isinstance(rec, Chunk):
            settle()
            n_chunk += 1
            pending = {}
            for m in breakup_chunk(rec, validate_crc=True):
                if isinstance(m, Message):
                    pending.setdefault(m.channel_id, []).append(m.log_time)
                    n_messages += 1
            n_before = len(pending)
        elif isinstance(rec, Message):
            n_messages += 1
        elif isinstance(rec, MessageIndex) and pending is not None:
            expected = sorted(pending.pop(rec.channel_id, []))
            got = sorted(t for t, _ in rec.records)
            if got != expected:
                problems.append(f"chunk {n_chunk}: message index of channel {rec.channel_id} "
                                f"lists {len(got)} messages, the chunk has {len(expected)}")
    settle()
    if any(indexed) and not all(indexed):
        problems.append("message indexes after some chunks only")
    return problems, n_messages
