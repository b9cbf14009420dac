"""MCAP run logs, written as the run goes, at the speed of the loop.

One MCAP file per run. The high-rate channels (frames, decoded signals, plant truth, ledger) are
ROS 2 messages (schema encoding "ros2msg", message encoding "cdr") of one fixed layout each
(hil.logs._cdr); the low-rate ones (events, labels, foxglove.Log) are JSON with a JSON schema.
Foxglove and Lichtblick read both without a plugin. Topics, layouts, metadata and the loss bound on
a kill are in docs/logs.md.

Hot path: a record call appends one tuple to its channel's batch (~0.3 us), a frame is packed
into its record, a recorder() record is the bytes of state arrays (the plant's truth and ledger);
nothing is encoded per record. When the batch reaches `chunk_size` bytes, or `flush_interval_s`
of wall time has passed, the whole chunk is built at once: each channel's messages are one numpy
structured array (the CDR payloads inside the MCAP message records; message indexes only if
asked), then zstd. The decoded channels are derived there too, from the frames, with the
contract's codec and an E2E receiver per message (the AUTOSAR receiver status a receiving node
would have seen), and the recorders' columns from their records. With write_thread=True the
compression and the write run on a thread of their own (_Writer); with defer_chunks=True chunks
are built only in idle(), which a realtime loop calls in its slack.

Durability: records not yet in a chunk are in memory; every write goes straight to the file
descriptor, so a SIGKILL loses only the chunk in progress (and, with the writer thread, the
built chunks it has not written yet: up to two queued and the one in hand). close() (also on
an exception through the context manager) writes the last chunk, the summary and the indexes.
A write that fails (a full disk) raises one LogError naming the log (the writer thread's: from
the next call, close() included); from then on nothing more is written, and close() cuts the
file back to its last whole record so that open_log reads it up to its last chunk.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import json
import math
import os
import platform
import queue
import socket
import struct
import sys
import threading
import time
import zlib
from collections import defaultdict
from collections.abc import Callable, Mapping
from operator import itemgetter
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from hil.contract import EXTENDED_KEY, VALID_STATUSES, FrameStatus
from hil.contract._dbc import MessageCodec
from hil.contract._e2e import block_rows
from hil.errors import LogError

from ._cdr import CDR_HEADER, Field, Layout
from ._channels import logical_channel

LOG_FORMAT_VERSION = "2"
PROFILE = ""  # no MCAP profile: ros2msg/cdr and jsonschema/json channels side by side
MCAP0_MAGIC = b"\x89MCAP0\r\n"

TOPIC_FRAMES = "/can/frames"
TOPIC_DECODED_PREFIX = "/can/decoded/"
TOPIC_TRUTH = "/plant/truth"
TOPIC_LEDGER = "/plant/ledger"
TOPIC_LABELS = "/plant/labels"
TOPIC_ECU_STATUS = "/ecu/status"
TOPIC_PACING = "/pacing"
TOPIC_EVENTS = "/events"
TOPIC_LOG = "/log"  # the events again as foxglove.Log: Foxglove's Log panel

TRUTH_TITLE = "sbw_hil.PlantTruth"
TRUTH_DESCRIPTION = "Plant states and powers before sensor noise (Plant.truth())."
LEDGER_TITLE = "sbw_hil.Ledger"
LEDGER_DESCRIPTION = "Energy ledger, J (eta, capture in %)."
LABEL_KEYS = ("stage", "quadrant", "regen")  # Plant.truth() keys mirrored on /plant/labels

VERSION_PACKAGES = (
    "sbw-hil", "python-can", "cantools", "numpy", "mcap", "numba",
    "autosar-e2e", "zstandard", "pyyaml", "foxglove-sdk",
)

COMPRESSIONS = ("zstd", "none")
# A 1 MiB chunk (mcap's own default) holds ~2.3 s of a 1 kHz run at the default level (classic
# CAN frame records, the plant's records at their raw size). The work per chunk (decode and E2E a message
# at a time, compress) is mostly fixed: 256 KiB chunks cost twice the CPU per frame
# (bench/log_overhead.py) and compress 6 % worse.
DEFAULT_CHUNK_SIZE = 1024 * 1024
DEFAULT_COMPRESSION = "zstd"
# Realtime runs: chunks built in idle(), in the tick's slack, and 4x smaller so one costs little.
REALTIME_OPTIONS: dict[str, Any] = {"chunk_size": 64 * 1024, "compression": "zstd", "defer_chunks": True}
LIVE_INTERVAL_S = 0.05  # a live view gets what was logged at least this often (wall time)

_VALID_CODES = np.array(sorted(int(s) for s in VALID_STATUSES), dtype=np.uint8)
# Frame-check failures on a decoded record: 128 + hil.contract FrameStatus (the E2E codes are < 128)
FRAME_CHECK_BASE = 128

FRAME_FIELDS = (
    Field("t", "float64", comment="s: the run's clock (simulated time in lockstep)"),
    Field("id", "uint32", comment="arbitration ID"),
    Field("bus", "uint8", comment="bus index: its name is the channel's metadata 'bus<index>'"),
    Field("is_rx", "bool", comment="received by the harness (false: sent by it)"),
    Field("is_extended", "bool"),
    Field("is_fd", "bool"),
    Field("is_error", "bool"),
    Field("is_rtr", "bool"),
    Field("dlc", "uint8", comment="python-can's dlc: the data length in bytes (a remote frame: the one it asks for)"),
    Field("size", "uint8", comment="data bytes carried (0 for a remote frame)"),
)

FOXGLOVE_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
    "required": ["sec", "nsec"]}

LABELS_SCHEMA: dict[str, Any] = {
    "title": "sbw_hil.PlantLabels",
    "description": "Table 1 steering stage, PMSM quadrant and regeneration flag of the plant "
    "truth; one record at the first period and at every change.",
    "type": "object",
    "properties": {
        "timestamp": FOXGLOVE_TIME,
        "t": {"type": "number", "description": "s: the run's clock"},
        "stage": {"type": "integer", "description": "0 centred, 1..4 = I..IV"},
        "stage_name": {"type": "string"},
        "quadrant": {"type": "integer", "description": "0 none, 1..4 = QI..QIV"},
        "quadrant_name": {"type": "string"},
        "regen": {"type": "integer", "description": "1 while T_e * omega_m < 0"},
    },
    "required": ["timestamp", "t", "stage", "stage_name", "quadrant", "quadrant_name", "regen"],
}

EVENTS_SCHEMA: dict[str, Any] = {
    "title": "sbw_hil.Event",
    "description": "Faults injected, detections, assertion results, the verdict (also on /log "
    "as foxglove.Log).",
    "type": "object",
    "properties": {
        "timestamp": FOXGLOVE_TIME,
        "t": {"type": "number", "description": "s: the run's clock"},
        "kind": {"type": "string"},
        "detail": {"type": "string"},
    },
    "required": ["timestamp", "t", "kind", "detail"],
    "additionalProperties": True,
}

# foxglove.Log as published in Foxglove's JSON schemas (foxglove/schemas, jsonschema/Log.json)
FOXGLOVE_LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "$comment": "Generated by https://github.com/foxglove/schemas",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "properties": {
            "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
            "description": "Timestamp of log message"},
        "level": {"title": "foxglove.LogLevel", "description": "Log level",
                  "oneOf": [{"title": n, "const": v} for n, v in
                            (("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5))]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}
LOG_INFO, LOG_WARNING, LOG_ERROR = 2, 3, 4
_BAD_KINDS = ("log_aborted", "error")
_WARN_KINDS = ("fault_injected", "detection", "e2e_error")


# ---------------------------------------------------------------------------- JSON helpers


def _json_default(value: object) -> object:
    """numpy scalars/arrays, enums, paths, bytes: what the runner may hand over."""
    if hasattr(value, "tolist"):  # numpy scalar or array
        return json_safe(value.tolist())
    if isinstance(value, (bytes, bytearray, memoryview)):
        return list(bytes(value))
    if isinstance(value, Path):
        return str(value)
    name = getattr(value, "name", None)
    if isinstance(name, str):  # an enum member
        return name
    raise TypeError(f"cannot log {type(value).__name__} value {value!r} as JSON")


def json_safe(value: object) -> object:
    """JSON has no NaN/inf: they become null (read back as NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def to_json(record: Mapping[str, object]) -> str:
    """Any JSON-able mapping, non-finite floats as null."""
    return json.dumps(json_safe(dict(record)), separators=(",", ":"), allow_nan=False,
                      default=_json_default)


def _dumps_value(value: object) -> str:
    return json.dumps(json_safe(value), separators=(",", ":"), allow_nan=False, default=_json_default)


def foxglove_time(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _number_field(name: str, value: object) -> Field:
    if isinstance(value, (bool, np.bool_)):
        return Field(name, "bool")
    if isinstance(value, (int, np.integer)):
        return Field(name, "int64")
    if isinstance(value, (float, np.floating)):
        return Field(name, "float64")
    raise TypeError(value)
# ---------------------------------------------------------------------------- environment


def package_versions(packages: tuple[str, ...] = VERSION_PACKAGES) -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def host_info() -> dict[str, str]:
    try:
        affinity = str(len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        affinity = "unknown"
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python_implementation": platform.python_implementation(),
        "cpu_count": str(os.cpu_count()),
        "cpus_usable": affinity,
        "pid": str(os.getpid()),
    }


def _metadata_record(value: Mapping[str, object] | str) -> dict[str, str]:
    """MCAP metadata is str -> str: text becomes {"text": ...}, non-str values JSON."""
    if isinstance(value, str):
        return {"text": value}
    return {str(k): v if isinstance(v, str) else _dumps_value(v) for k, v in value.items()}


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {".yaml": "application/yaml", ".yml": "application/yaml", ".json": "application/json",
            ".dbc": "text/plain", ".txt": "text/plain"}.get(suffix, "application/octet-stream")


# ---------------------------------------------------------------------------- output


def log_error(path: object, e: OSError) -> LogError:
    """The one-line error for a log file that cannot be written: "log PATH: No space left on device"."""
    return LogError(f"log {path}: {e.strerror or e}")


class _DirectFile:
    """The log's output: every write goes to the kernel at once (os.write), so what was written
    survives a SIGKILL of this process. Only whole records are written (a chunk with its message
    indexes, a metadata record), a few syscalls per chunk."""

    def __init__(self, path: Path, fsync: bool) -> None:
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.pos = 0
        self.fsync = fsync

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        self.pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        if self.fsync:
            os.fsync(self.fd)

    def cut(self) -> None:
        """Drop what a failed write left after the last whole write."""
        os.ftruncate(self.fd, self.pos)

    def close(self) -> None:
        fd, self.fd = self.fd, -1  # released even when close() fails (Linux)
        if fd >= 0:
            os.close(fd)




class _Once:
    """A job that runs once, however often it was queued (only the writer thread calls it)."""

    __slots__ = ("job", "ran")

    def __init__(self, job: Callable[[], None]) -> None:
        self.job, self.ran = job, False

    def __call__(self) -> None:
        if not self.ran:
            self.ran = True
            self.job()


class _Writer:
    """The log's writes on a thread of their own, in the order they were asked for: a chunk's
    compression, CRC and write run there (zstd, zlib and os.write release the GIL), beside the
    run loop when a core is free. A job that fails is given to `failed` (it raised OSError or a
    bug); the jobs after it are dropped. At most two chunks wait: memory stays bounded."""

    def __init__(self, failed: Callable[[BaseException], None]) -> None:
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue(maxsize=2)
        self._failed = failed
        self._broken = False
        self._thread = threading.Thread(target=self._run, name="sbw-hil-log-writer", daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[], None]) -> KeyboardInterrupt | None:
        """Queue the job (waiting while two wait). A Ctrl-C while it waits does not leave it
        unqueued: it is returned, for the caller to raise once its own state is whole. The job
        is queued again after one (the Ctrl-C may have come just after it was queued: it runs
        once all the same)."""
        interrupt, once = None, _Once(job)
        while True:
            try:
                self._jobs.put(once)
                return interrupt
            except KeyboardInterrupt as e:
                interrupt = e

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            try:
                if job is None:
                    return
                if not self._broken:
                    job()
            except BaseException as e:  # noqa: BLE001 - handed to the logger, which raises it
                self._broken = True
                self._failed(e)
            finally:
                self._jobs.task_done()

    def drain(self) -> None:
        """Return once every job asked for so far is done (or dropped)."""
        self._jobs.join()

    def stop(self) -> None:
        self._jobs.put(None)
        self._thread.join()


# ---------------------------------------------------------------------------- channels

_REC_HEAD = struct.Struct("<BQ")


def _message_dtype(payload: int) -> np.dtype:
    """One MCAP Message record (opcode, length, channel id, sequence, log and publish time) with
    a payload of `payload` bytes: N records of one fixed-layout channel are one array."""
    return np.dtype({"names": ["op", "len", "cid", "seq", "log", "pub", "data"],
                     "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8", f"V{payload}" if payload else "V1"],
                     "offsets": [0, 1, 9, 11, 15, 23, 31], "itemsize": 31 + payload})


_INDEX_ENTRY = np.dtype([("log", "<u8"), ("offset", "<u8")])


class _Channel:
    """One topic's schema, its MCAP ids and the records logged since the last chunk."""

    def __init__(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes,
                 encoding: str, layout: Layout | None = None, keys: tuple[str, ...] = (),
                 metadata: Mapping[str, str] | None = None) -> None:
        self.topic, self.schema_name, self.schema_encoding = topic, schema_name, schema_encoding
        self.schema, self.encoding, self.layout = schema, encoding, layout
        self.keys = keys  # CDR: the record keys, in the order rows hold them
        self.metadata = dict(metadata or {})
        self.id = 0  # MCAP channel id, once written
        self.times: list[float] = []  # run-clock s of each pending record
        self.rows: list[Any] = []  # CDR: value tuples; JSON: payload bytes
        self.count = 0  # messages written
        self.size = 31 + (layout.size if layout is not None else 0)  # bytes per record (CDR)
        self.blocks: list[dict[str, np.ndarray]] = []  # columns derived a chunk at a time
        # packed (frames): each record struct-packed into its CDR layout as it comes, so a chunk
        # is np.frombuffer of the buffer, not thousands of tuples taken apart
        self.packer: struct.Struct | None = None
        self.buf = bytearray()
        self.n = 0
        self.live: Any = None
        self.live_from = 0  # pending rows already published live
        self.live_blocks = 0  # and blocks
        self.width = 0  # write(): the number of keys of the first record
        # recorder(): raw records (bytes of one dtype) and their log times, turned into a block of
        # columns by `columns` a chunk at a time
        self.raw: list[bytes] = []
        self.raw_t: list[float] = []
        self.raw_dtype: np.dtype | None = None
        self.columns: Callable[[np.ndarray], Mapping[str, np.ndarray]] | None = None
        self.own_t = False
        self.get: Callable[[Mapping[str, Any]], tuple] = tuple

    def messages(self, epoch_ns: int, start: int = 0, block_start: int = 0) -> tuple[np.ndarray, Any]:
        """(log_time_ns, payloads) of pending rows[start:] and blocks[block_start:]: a
        structured array (CDR) or a list of bytes (JSON)."""
        if self.packer is not None:
            arr = self.packed(start).copy()
            ns = epoch_ns + np.rint(arr["t"] * 1e9).astype(np.int64)
            arr["_cdr"] = np.frombuffer(CDR_HEADER, dtype="V4")[0]
            arr["sec"], arr["nanosec"] = np.divmod(ns, 1_000_000_000)
            return ns, arr
        rows = self.rows[start:]
        t = np.asarray(self.times[start:], dtype=np.float64)
        if self.layout is None:
            return epoch_ns + np.rint(t * 1e9).astype(np.int64), rows
        cols: dict[str, Any] = dict(zip(self.keys, _transpose(rows, len(self.keys)))) if rows else {}
        blocks = self.blocks[block_start:]
        if blocks:  # columns derived a chunk at a time (decoded signals, records), after the rows
            parts = ([{k: np.asarray(v) for k, v in cols.items()}] if rows else []) + blocks
            cols = {k: np.concatenate([p[k] for p in parts]) for k in self.keys}
            times = [b.get(LOG_T, b["t"]) for b in blocks]  # a block's log times, if not its t
            t = np.concatenate([t, *times]) if rows else np.concatenate(times)
        ns = epoch_ns + np.rint(t * 1e9).astype(np.int64)
        return ns, self.layout.encode(ns, cols)

    def packed(self, start: int = 0) -> np.ndarray:
        """The packed records[start:] as a structured array (a view of the buffer)."""
        assert self.layout is not None
        return np.frombuffer(self.buf, dtype=self.layout.dtype, count=self.n - start, offset=start * self.layout.size)

    def pack(self, *values: Any) -> None:
        size = self.layout.size  # type: ignore[union-attr]
        end = (self.n + 1) * size
        if end > len(self.buf):
            self.buf.extend(bytes(max(end, 2 * len(self.buf)) - len(self.buf)))
        self.packer.pack_into(self.buf, self.n * size, *values)  # type: ignore[union-attr]
        self.n += 1

    @property
    def pending(self) -> bool:
        return bool(self.rows or self.blocks or self.n or self.raw)

    def derive(self) -> None:
        """The raw records so far into one block of columns (recorder())."""
        if not self.raw:
            return
        rec = np.frombuffer(b"".join(self.raw), dtype=self.raw_dtype)
        cols = dict(self.columns(rec))  # type: ignore[misc]
        if set(cols) != set(self.keys):
            raise ValueError(f"{self.topic}: the record columns {sorted(cols)} are not the channel's keys")
        cols[LOG_T] = np.array(self.raw_t, dtype=np.float64)
        self.blocks.append(cols)
        self.raw.clear()
        self.raw_t.clear()


LOG_T = "_log_t"  # a block's log times (run-clock s), where they are not its "t" column


def _transpose(rows: list[tuple], width: int) -> list[list[Any]]:
    """Columns of equal-length tuples. zip(*rows) is 6x slower for thousands of rows (one
    iterator per row)."""
    return [[r[i] for r in rows] for i in range(width)]


def _frames_layout(width: int) -> Layout:
    return Layout("sbw_hil/msg/CanFrame", [*FRAME_FIELDS, Field("data", "uint8", width, "the first size bytes")],
                  "One raw CAN frame as sent (is_rx false) or received by the harness.")


_STRUCT_CODES = {"float64": "d", "int64": "q", "uint64": "Q", "float32": "f", "int32": "i", "uint32": "I",
                 "int16": "h", "uint16": "H", "int8": "b", "uint8": "B", "bool": "?", "byte": "B"}


def _packer(layout: Layout) -> struct.Struct:
    """A struct for one message of `layout` without its header and Time (filled per chunk), its
    fields in layout order: Layout packs them without padding, as struct's "<" does."""
    codes = "".join(f"{f.count}s" if f.count else _STRUCT_CODES[f.type] for f in layout.fields)
    packer = struct.Struct("<12x" + codes)
    assert packer.size == layout.size, (packer.size, layout.size)
    return packer


class RunLogger:
    """Writes one run's MCAP log as the run goes. Use as a context manager.

    Every record method takes `t` first (write() after the topic): seconds on the run's clock
    (simulated time in lockstep, wall-clock seconds since the run's start in realtime), >= 0.
    A message's log_time is `epoch_ns` + t in ns: pass the UTC instant of t = 0 (the runner: the
    run's start); the default is the time the log was opened.

    metadata: name -> {key: value} or text, written at once as MCAP metadata records (plan,
    dbc, parameters, seed ...); "versions", "host" and "sbw_hil_log" are added unless given.
    attachments: file name -> content (e.g. {"plan.yaml": text, "sbw_hil.dbc": text}).
    contract: the hil.contract Contract. With it the decoded channels are derived from the
    frames (decode_frames=True) and their schemas carry units and ranges; without it, frames up
    to 64 bytes are accepted (CAN FD).
    chunk_size: uncompressed bytes per chunk before it is built and written; flush_interval_s:
    longest wall time between two writes while records keep coming (see the module docstring).
    defer_chunks: build chunks only in idle() (realtime loops); if idle() is not called, chunks
    are still built at 4 x chunk_size or 2 x flush_interval_s.
    compression: "zstd" (default) or "none". message_indexes: write MCAP message indexes
    after each chunk (optional in MCAP; 16 uncompressed bytes per message, as much as the
    compressed messages themselves: off by default, readers use the chunk indexes). live: a hil.logs LiveView: every channel is also
    published there (at least every LIVE_INTERVAL_S of wall time, from idle()). path None: no
    file, only the live view. digest: gather what hil report reads (hil.logs.Digest) from each
    chunk as it is written and attach it at close (docs/logs.md, "The report digest").
    write_thread: compress and write the chunks on a thread of their own (_Writer), beside the
    caller when a core is free (not with defer_chunks: a realtime loop builds them in its slack).
    A failed write is then raised by the next call (a record, flush(), close()); flush() returns
    once everything is on disk, as without it. frame_width: data bytes a frame record holds, 64
    (CAN FD, the default) or 8 (a classic CAN bus: smaller records; a longer frame is refused).
    """

    def __init__(
        self,
        path: str | Path | None,
        *,
        metadata: Mapping[str, Mapping[str, object] | str],
        attachments: Mapping[str, str | bytes] | None = None,
        contract: Any = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval_s: float = 1.0,
        compression: str = DEFAULT_COMPRESSION,
        defer_chunks: bool = False,
        fsync: bool = False,
        clock: Callable[[], float] = time.monotonic,
        epoch_ns: int | None = None,
        decode_frames: bool = False,
        live: Any = None,
        message_indexes: bool = False,
        digest: bool = True,
        write_thread: bool = False,
        frame_width: int = 64,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: use one of {', '.join(COMPRESSIONS)}")
        if chunk_size <= 0 or flush_interval_s <= 0:
            raise ValueError("chunk_size and flush_interval_s must be positive")
        self.path = Path(path) if path is not None else None
        self.flush_interval_s = float(flush_interval_s)
        self.chunk_size = chunk_size
        self.compression = compression
        self.defer_chunks = defer_chunks
        self.message_indexes = message_indexes
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self._clock = clock
        self._contract = contract
        self._live = live
        self._zstd = zstandard.ZstdCompressor(level=3) if compression == "zstd" else None
        self._stream = None
        if self.path is not None:
            try:
                self._stream = _DirectFile(self.path, fsync)
            except OSError as e:
                raise log_error(self.path, e) from None
        self._channels: dict[str, _Channel] = {}
        self._written_channels: list[_Channel] = []
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._schemas: list[Schema] = []
        self._pending = 0  # bytes of records not yet in a chunk, pending frames apart (_pending_bytes)
        self._limit = chunk_size * (4 if defer_chunks else 1)  # a record call builds a chunk here
        self._grace = self.flush_interval_s if defer_chunks else 0.0  # and here, unless idle() did
        self._bus_of: dict[object, int] = {}
        self.buses: list[str] = []
        # the frames' data bytes: 64 where a CAN FD frame may come (an FD bus, even where the
        # contract has none), 8 on a classic bus (56 zero bytes a frame less to build, compress
        # and CRC, and ~1.4x the periods a chunk)
        if frame_width not in (8, 64):
            raise ValueError(f"frame_width {frame_width!r}: 8 (classic CAN) or 64 (CAN FD)")
        width = frame_width
        self._width = width
        self._frames = self._channel(TOPIC_FRAMES, _frames_layout(width),
                                     keys=tuple(f.name for f in FRAME_FIELDS) + ("data",))
        self._frames.packer = _packer(self._frames.layout)
        # a frame's record, and with decode_frames its decoded one (the layouts' sizes, about)
        self._frame_cost = self._frames.size * (2 if decode_frames and contract is not None else 1)
        self._codec = None
        self._decoders: dict[int, tuple[Any, Any, _Channel | None]] = {}
        self._decoded_from = 0  # frames rows already decoded
        if decode_frames and contract is not None:
            from hil.contract import Codec  # the log's own receivers: the nodes' stay untouched
            self._codec = Codec(contract)
        self._digest = None
        if digest and self.path is not None:
            from ._digest import Digest  # here: _digest reads with _read, which imports this module

            cycles = {m.frame_id: (m.name, m.cycle_ms) for m in contract.messages} if contract is not None else {}
            self._digest = Digest(cycles)
        self._labels: tuple | None = None
        # imported here, not at module level: plant_rt pulls in numba
        from plant_rt.plant import QUADRANT_NAMES, STAGE_NAMES
        self._label_names = (STAGE_NAMES, QUADRANT_NAMES)
        self._closed = False
        self.failure: LogError | None = None  # the write that failed: nothing more is written
        # frames are counted from the packed buffer when a chunk is written (the hot path only
        # packs); the properties add the pending ones
        self._frames_done = self._frames_rx_done = 0
        self._records_other = 0  # records other than frames
        self.flush_count = 0  # chunks written
        self._chunks_built = 0  # chunks handed to the write
        self.frames_flushed = 0  # frames_logged as of the last chunk written
        self.records_flushed = 0
        self._t_other = 0.0  # run-clock s of the last record other than a frame
        self._writer: _Writer | None = None  # started after the header, metadata and attachments
        self._unraised = False  # the writer thread's failure, not yet raised to the caller
        self._t_frames = 0.0  # of the last frame in a chunk already written
        self._stats = Statistics(message_count=0, schema_count=0, channel_count=0, attachment_count=0,
                                 metadata_count=0, chunk_count=0, message_start_time=0, message_end_time=0,
                                 channel_message_counts=defaultdict(int))
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._crc = 0  # data section CRC
        self._start(metadata, attachments or {})
        if write_thread and self._stream is not None and not defer_chunks:  # realtime: idle() writes
            self._writer = _Writer(self._write_failed)
        self._flush_due = self._clock() + self.flush_interval_s
        self._live_due = self._clock() + LIVE_INTERVAL_S

    # ------------------------------------------------------------------ setup

    def _start(self, metadata: Mapping[str, Mapping[str, object] | str], attachments: Mapping[str, str | bytes]) -> None:
        """Header, metadata and attachments, on disk before the first record."""
        try:
            b = RecordBuilder()
            Header(profile=PROFILE, library=f"sbw-hil runlog {LOG_FORMAT_VERSION}").write(b)
            self._emit(MCAP0_MAGIC + b.end())
            auto: dict[str, Mapping[str, object] | str] = {
                "sbw_hil_log": {
                    "format_version": LOG_FORMAT_VERSION,
                    "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                    "epoch_ns": str(self.epoch_ns),
                    "argv": " ".join(sys.argv),
                    "chunk_size": str(self.chunk_size),
                    "compression": self.compression,
                    "flush_interval_s": repr(self.flush_interval_s),
                },
                "versions": package_versions(),
                "host": host_info(),
            }
            for name, value in {**auto, **metadata}.items():
                self._metadata(str(name), _metadata_record(value))
            for name, content in attachments.items():
                data = content.encode() if isinstance(content, str) else bytes(content)
                now_ns = time.time_ns()
                self._attachment(Attachment(create_time=now_ns, log_time=now_ns, name=name,
                                            media_type=_media_type(name), data=data))
        except OSError as e:
            self._closed = True
            self._release(self._fail(e))
            raise self._fail(e) from None
        except BaseException:
            if self._stream is not None:
                self._stream.close()  # e.g. metadata that is not JSON-able: no fd left behind
            raise

    def _emit(self, data: bytes) -> None:
        if self._stream is not None:
            self._stream.write(data)
            self._crc = zlib.crc32(data, self._crc)

    def _pos(self) -> int:
        return self._stream.pos if self._stream is not None else 0

    def _write(self, job: Callable[[], None]) -> KeyboardInterrupt | None:
        """A write (it emits records and notes where they went): on the writer thread, after
        the ones before it, or here and now without one (it raises OSError then). Returns a
        Ctrl-C that came while the job waited for the queue: the caller raises it when done."""
        if self._writer is not None:
            return self._writer.submit(job)
        job()
        return None

    def _write_failed(self, e: BaseException) -> None:
        """The writer thread's failed job: the log's failure, raised by the next call (close()
        included: `unraised` until then)."""
        if self.failure is None:
            self.failure = log_error(self.path, e) if isinstance(e, OSError) else \
                LogError(f"log {self.path}: {type(e).__name__}: {e}")
            self._unraised = True

    def _stop_writer(self) -> None:
        """Every write asked for done; from here on writes are made at once."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.stop()

    def _metadata(self, name: str, record: dict[str, str]) -> None:
        b = RecordBuilder()
        Metadata(name=name, metadata=record).write(b)
        data = b.end()

        def job() -> None:
            offset = self._pos()
            self._emit(data)
            self._stats.metadata_count += 1
            self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(data), name=name))

        interrupt = self._write(job)
        if interrupt is not None:
            raise interrupt

    def _attachment(self, a: Attachment) -> None:
        b = RecordBuilder()
        a.write(b)
        data = b.end()

        def job() -> None:
            offset = self._pos()
            self._emit(data)
            self._stats.attachment_count += 1
            self._attachment_indexes.append(AttachmentIndex(
                offset=offset, length=len(data), create_time=a.create_time, log_time=a.log_time,
                data_size=len(a.data), name=a.name, media_type=a.media_type))

        interrupt = self._write(job)
        if interrupt is not None:
            raise interrupt

    def _channel(self, topic: str, layout: Layout, keys: tuple[str, ...] | None = None,
                 metadata: Mapping[str, str] | None = None) -> _Channel:
        ch = _Channel(topic, layout.name, "ros2msg", layout.text.encode(), "cdr", layout,
                      keys if keys is not None else layout.keys, metadata)
        self._channels[topic] = ch
        return ch

    def _json_channel(self, topic: str, schema: Mapping[str, Any]) -> _Channel:
        ch = _Channel(topic, str(schema["title"]), "jsonschema",
                      json.dumps(schema, separators=(",", ":")).encode(), "json")
        self._channels[topic] = ch
        return ch

    def _declare(self, ch: _Channel) -> bytes:
        """The Schema and Channel records of a channel's first chunk (outside the chunk, so a
        reader finds them walking the file's top level) and its live-view twin."""
        b = RecordBuilder()
        key = (ch.schema_name, ch.schema_encoding, ch.schema)
        sid = self._schema_ids.get(key)
        if sid is None:
            sid = self._schema_ids[key] = len(self._schemas) + 1
            schema = Schema(id=sid, name=ch.schema_name, encoding=ch.schema_encoding, data=ch.schema)
            self._schemas.append(schema)
            self._stats.schema_count += 1
            schema.write(b)
        ch.id = len(self._written_channels) + 1
        self._written_channels.append(ch)
        self._stats.channel_count += 1
        Channel(id=ch.id, topic=ch.topic, message_encoding=ch.encoding, schema_id=sid, metadata=ch.metadata).write(b)
        return b.end()

    # ------------------------------------------------------------------ writing

    def _refuse(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: log already closed")
        assert self.failure is not None
        self._unraised = False
        raise self.failure

    def _fail(self, e: OSError) -> LogError:
        if self.failure is None:
            self.failure = log_error(self.path, e)
        return self.failure

    # ------------------------------------------------------------------ counters

    @property
    def frames_logged(self) -> int:
        return self._frames_done + self._frames.n

    @property
    def frames_rx(self) -> int:
        return self._frames_rx_done + int(np.count_nonzero(self._frames.packed()["is_rx"]))

    @property
    def frames_tx(self) -> int:
        return self.frames_logged - self.frames_rx

    @property
    def records_logged(self) -> int:
        return self._records_other + self.frames_logged

    @property
    def _last_t(self) -> float:
        """Run-clock s of the last record logged (an abort event comes after it)."""
        ch = self._frames
        t = float(ch.packed(ch.n - 1)["t"][0]) if ch.n else self._t_frames
        return max(t, self._t_other)

    def _pending_bytes(self) -> int:
        """Bytes of the records in progress: the others' plus the frames' (a frame's record and,
        decoded, about as much again)."""
        return self._pending + self._frames.n * self._frame_cost

    def _added(self, size: int) -> None:
        """After each record: build a chunk when it is full, or when a flush is due."""
        self._pending += size
        if self._pending_bytes() >= self._limit or self._clock() >= self._flush_due + self._grace:
            self._flush(wait=False)

    def idle(self) -> None:
        """Call where the loop has slack (after the tick's work, before it waits). With
        defer_chunks=True this is where chunks are built and written: once the records in
        progress hold chunk_size bytes or are flush_interval_s old. It also feeds a live view."""
        if self._closed:
            return
        now = self._clock()
        if self._pending_bytes() >= self.chunk_size or now >= self._flush_due:
            self.flush()
        elif self._live is not None and now >= self._live_due:
            self._publish_live()

    def frame(
        self,
        t: float,
        arbitration_id: int,
        data: bytes | bytearray | list[int],
        direction: str = "rx",
        channel: object = None,
        *,
        is_extended: bool = False,
        is_fd: bool = False,
        is_error: bool = False,
        is_rtr: bool = False,
        dlc: int | None = None,
    ) -> None:
        """One raw frame on /can/frames. direction "tx" or "rx"; dlc defaults to len(data);
        channel: the python-can channel (each distinct one is a bus: see logical_channel)."""
        if self._closed or self.failure is not None:
            self._refuse()
        bus = self._bus_of.get(channel)
        if bus is None:
            bus = 0 if channel is None and self.buses else self._new_bus(channel)
        if direction not in ("tx", "rx"):
            raise ValueError(f"direction {direction!r}: use 'tx' or 'rx'")
        if not t >= 0.0:
            raise ValueError(f"log time {t!r} s is negative")
        data = bytes(data)
        if len(data) > self._width:
            raise self._too_long(arbitration_id, len(data))
        self._frames.pack(t, arbitration_id, bus, direction == "rx", is_extended, is_fd, is_error,
                          is_rtr, len(data) if dlc is None else dlc, len(data), data)
        self._added(0)

    def frame_appender(self, channel: object = None,
                       time_of: Callable[[Any], float] = lambda m: m.timestamp) -> Callable[[str, Any], None]:
        """add(direction, msg): frame() for a python-can Message on one bus, for the run loop's
        hot path (a frame hook, hil.driver's on_frame): the record packed at time_of(msg), all
        else at chunk time. The checks frame() makes per call are the caller's."""
        bus = self._bus_of.get(channel)
        if bus is None:
            bus = 0 if channel is None and self.buses else self._new_bus(channel)
        ch = self._frames
        pack_into, size = ch.packer.pack_into, ch.size - 31  # type: ignore[union-attr]
        # full at `cap` frames with nothing else pending. Past it, one _added(0)
        # per frame tests the chunk with the other records too, as every record call does.
        cap = max(1, self._limit // self._frame_cost)
        if len(ch.buf) < cap * size:
            ch.buf.extend(bytes(cap * size - len(ch.buf)))
        buf = ch.buf  # a bytearray that only grows (pack() extends it in place)
        clock, added = self._clock, self._added

        width = self._width

        def add(direction: str, m: Any) -> None:
            if self._closed or self.failure is not None:
                self._refuse()
            n, data = ch.n, m.data
            length = len(data)
            if n >= cap or length > width:
                if length > width:  # never cut short: a log of classic CAN takes no CAN FD frame
                    raise self._too_long(m.arbitration_id, length)
                if (n + 1) * size > len(buf):
                    buf.extend(bytes(len(buf)))
            pack_into(buf, n * size, time_of(m), m.arbitration_id, bus, direction == "rx", m.is_extended_id, m.is_fd,
                      m.is_error_frame, m.is_remote_frame, m.dlc, length, data)
            ch.n = n + 1
            # a chunk when full; a flush due on the wall clock, tested every 64 frames
            if n >= cap or not n & 63 and clock() >= self._flush_due + self._grace:
                added(0)

        return add

    def _too_long(self, arbitration_id: int, length: int) -> LogError:
        if self._width < 64:
            return LogError(f"log {self.path}: frame 0x{arbitration_id:X} of {length} data bytes on a log of "
                            f"classic CAN frames ({self._width} bytes): run with a CAN FD bus (bus: fd: true)")
        return LogError(f"log {self.path}: frame 0x{arbitration_id:X} of {length} data bytes, longer than CAN FD's 64")

    def _new_bus(self, channel: object) -> int:
        index = len(self.buses)
        name = logical_channel(channel, index)
        while name in self.buses:  # two python-can channels that shorten alike
            name = f"can{index}" if name != f"can{index}" else f"bus{index}"
        self.buses.append(name)
        self._bus_of[channel] = index
        self._frames.metadata[f"bus{index}"] = name
        self._frames.metadata[f"bus{index}_channel"] = str(channel)
        if not self._closed and self.failure is None and self._stream is not None:
            try:
                self._metadata(f"bus{index}", {"name": name, "python_can_channel": str(channel)})
            except OSError as e:
                raise self._fail(e) from None
        return index

    def frame_message(self, msg: Any, direction: str | None = None, t: float | None = None) -> None:
        """A python-can Message: direction from msg.is_rx unless given, t from msg.timestamp."""
        self.frame(
            msg.timestamp if t is None else t, msg.arbitration_id, msg.data,
            direction or ("rx" if msg.is_rx else "tx"), msg.channel,
            is_extended=msg.is_extended_id, is_fd=msg.is_fd, is_error=msg.is_error_frame,
            is_rtr=msg.is_remote_frame, dlc=msg.dlc,
        )

    # ------------------------------------------------------------------ decoded channels

    def _decoded_layout(self, message: str, values: Mapping[str, object] | None) -> tuple[Layout, tuple[str, ...]]:
        spec = None
        if self._contract is not None:
            try:
                spec = self._contract.message(message)
            except KeyError:
                spec = None
        head = [Field("t", "float64", comment="s: the run's clock"),
                Field("bus", "uint8"), Field("is_rx", "bool"),
                Field("e2e_status", "uint8", comment="E2E receiver status: 0 OK, 1 NONEWDATA, 2 WRONGCRC, "
                      "4 INITIAL, 8 REPEATED, 32 OKSOMELOST, 64 WRONGSEQUENCE; 128 + frame check: "
                      "129 UNKNOWN_ID, 130 BAD_DLC; 255 none"),
                Field("e2e_valid", "bool", comment="the data may be used (OK, OKSOMELOST, INITIAL)")]
        if spec is not None:
            sigs = []
            for s in spec.signals:
                note = f"{s.unit}, [{s.minimum:g}|{s.maximum:g}]" if s.unit else f"[{s.minimum:g}|{s.maximum:g}]"
                if s.choices:
                    note += "; " + ", ".join(f"{raw}={label}" for label, raw in s.choices.items())
                sigs.append(Field(s.name, _signal_type(s), comment=note))
            description = f"Decoded {message} (0x{spec.frame_id:X}): physical values, NaN where not carried."
        else:
            sigs = [Field(str(k), "float64") for k in (values or {})]
            description = f"Decoded {message} (not in the contract): physical values."
        layout = Layout(f"sbw_hil/msg/decoded/{message}", [*head, *sigs], description)
        return layout, tuple(f.name for f in head) + tuple(f.name for f in sigs)

    def _decoded_channel(self, message: str, values: Mapping[str, object] | None = None) -> _Channel:
        ch = self._channels.get(TOPIC_DECODED_PREFIX + message)
        if ch is None:
            layout, keys = self._decoded_layout(message, values)
            ch = self._channel(TOPIC_DECODED_PREFIX + message, layout, keys)
        return ch

    def decoded(self, t: float, message: str, values: Mapping[str, object], status: object = None,
                direction: str = "rx") -> None:
        """Decoded signals of one frame on /can/decoded/<message>; status: the E2EStatus or
        FrameStatus of that decode (None: not checked). Signals not in `values` are NaN."""
        if self._closed or self.failure is not None:
            self._refuse()
        if direction not in ("tx", "rx"):
            raise ValueError(f"direction {direction!r}: use 'tx' or 'rx'")
        ch = self._decoded_channel(message, values)
        code, valid = _status_code(status)
        sigs = ch.keys[5:]
        unknown = set(values) - set(sigs)
        if unknown:
            raise ValueError(f"{ch.topic}: signals {sorted(unknown)} not in the message")
        ch.times.append(float(t))
        ch.rows.append((float(t), 0, direction == "rx", code, valid,
                        *(_float(values.get(k)) for k in sigs)))
        self._records_other += 1
        self._added(ch.size)

    def _derive_decoded(self) -> None:
        """The decoded records of the pending frames: the frames of each contract message with
        its DLC, decoded (MessageCodec.decode_columns: all of them at once) and checked by this
        log's own E2E receiver for that message (E2EReceiver.check_many)."""
        if self._codec is None:
            return
        ch = self._frames
        start, self._decoded_from = self._decoded_from, ch.n
        if start >= ch.n:
            return
        fr = ch.packed(start)
        key = fr["id"].astype(np.int64)
        key[fr["is_extended"]] |= EXTENDED_KEY
        usable = ~(fr["is_error"] | fr["is_rtr"])
        length = fr["size"]
        for k in np.unique(key[usable]).tolist():
            d = self._decoders.get(k)
            if d is None:
                d = self._decoders[k] = self._decoder(k)
            codec, unpack, ch = d
            if ch is None:
                continue
            sel = np.flatnonzero((key == k) & usable & (length == codec.spec.dlc))
            if not len(sel):
                continue
            block = fr["data"][sel, : codec.spec.dlc]
            status = codec.receiver.check_many(None, fr["t"][sel], block)
            if isinstance(codec, MessageCodec):
                values = codec.decode_columns(block)
            else:  # Motorola, float or multiplexed signals: cantools, frame by frame
                decoded = [unpack(f) for f in block_rows(block)]
                values = [np.array([math.nan if v is None else v for v in col], dtype=np.float64)
                          for col in _transpose(decoded, len(ch.keys) - 5)]
            cols = {"t": fr["t"][sel], "bus": fr["bus"][sel], "is_rx": fr["is_rx"][sel], "e2e_status": status,
                    "e2e_valid": np.isin(status, _VALID_CODES)}
            cols.update(zip(ch.keys[5:], values))
            ch.blocks.append(cols)
            self._records_other += len(sel)

    def _decoder(self, key: int) -> tuple[Any, Any, _Channel | None]:
        codec = self._codec._by_id.get(key)  # noqa: SLF001 - hil.contract's lookup by key
        if codec is None:
            return None, None, None
        names = tuple(s.name for s in codec.spec.signals)
        unpack = None if isinstance(codec, MessageCodec) else codec.unpacker(names)
        ch = self._decoded_channel(codec.spec.name)
        return codec, unpack, ch

    # ------------------------------------------------------------------ numeric channels

    def write(self, topic: str, t: float, record: Mapping[str, object], *, title: str = "",
              description: str = "") -> None:
        """Any record on any topic. Its channel is fixed by its first record: all numbers or
        bools -> a CDR layout with those keys (a later record may omit keys: NaN/0), else JSON."""
        if self._closed or self.failure is not None:
            self._refuse()
        t = float(t)
        if not t >= 0.0:
            raise ValueError(f"log time {t!r} s is negative")
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._numeric_channel(topic, title or f"sbw_hil{topic.replace('/', '.')}", record, description)
        if ch.layout is None:
            ch.rows.append(to_json({"timestamp": foxglove_time(self.epoch_ns + round(t * 1e9)), "t": t,
                                    **record}).encode())
            size = 31 + len(ch.rows[-1])
        else:
            try:
                if len(record) != ch.width:
                    raise KeyError
                row = ch.get(record) if ch.own_t else (t, *ch.get(record))
            except KeyError:  # another key set: missing keys NaN (0 for ints), unknown keys refused
                extra = set(record) - set(ch.keys)
                if extra:
                    raise ValueError(f"{topic}: keys {sorted(extra)} not in the channel's first record") from None
                row = (_float(record.get("t", t)), *(_float(record.get(k)) for k in ch.keys[1:]))
            size = ch.size
            if ch.columns is not None:  # a recorder's channel: after its records, as a block of one
                ch.derive()
                ch.blocks.append({LOG_T: np.array([t]), **{k: np.array([v]) for k, v in zip(ch.keys, row)}})
            else:
                ch.rows.append(row)
        if ch.columns is None:
            ch.times.append(t)
        self._records_other += 1
        self._t_other = max(self._t_other, t)
        self._added(size)

    def _numeric_channel(self, topic: str, title: str, sample: Mapping[str, object], description: str) -> _Channel:
        try:
            fields = [_number_field(str(k), v) for k, v in sample.items() if k != "t"]
        except TypeError:
            props = {str(k): _json_type(v) for k, v in sample.items()}
            schema = {"title": title, "type": "object", "description": description,
                      "properties": {"timestamp": FOXGLOVE_TIME, "t": {"type": "number"}, **props}}
            return self._json_channel(topic, schema)
        layout = Layout(title.replace(".", "/msg/", 1) if "/" not in title else title,
                        [Field("t", "float64", comment="s: the run's clock"), *fields], description)
        ch = self._channel(topic, layout, ("t", *(f.name for f in fields)))
        ch.width = len(sample)
        ch.own_t = "t" in sample  # the record's own t (Plant.truth(), a Ledger) is kept as it is
        names = ch.keys if ch.own_t else ch.keys[1:]
        ch.get = (lambda r: (r[names[0]],)) if len(names) == 1 else itemgetter(*names)
        return ch

    def recorder(self, topic: str, first: bytes, columns: Callable[[np.ndarray], Mapping[str, np.ndarray]],
                 dtype: np.dtype, *, title: str = "", description: str = "") -> Callable[[float, bytes], None]:
        """add(t, record): a record of `dtype` (its bytes) on `topic`, for state arrays logged
        often: `columns` turns a chunk's records into the channel's columns at once (N records
        in, key -> N values out), where write() would take a dict each time. The channel is
        write()'s for the values of `first` (a record: its keys and their types); write() on it
        still works, each of its records then a block of its own."""
        dtype = np.dtype(dtype)
        sample = {k: np.asarray(v)[0].item() for k, v in columns(np.frombuffer(first, dtype)).items()}
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._numeric_channel(topic, title or f"sbw_hil{topic.replace('/', '.')}", sample, description)
        if ch.layout is None or ch.keys != ("t", *(k for k in sample if k != "t")) or ch.times \
                or (ch.columns is not None and ch.columns is not columns):
            raise ValueError(f"{topic}: already holds records of other keys")
        ch.columns, ch.raw_dtype = columns, dtype
        raw, raw_t, itemsize = ch.raw, ch.raw_t, ch.raw_dtype.itemsize
        size = max(ch.size, itemsize)  # a chunk's bytes in memory: the raw record, or its message

        def add(t: float, record: bytes) -> None:
            if self._closed or self.failure is not None:
                self._refuse()
            if not t >= 0.0:
                raise ValueError(f"log time {t!r} s is negative")
            if len(record) != itemsize:
                raise ValueError(f"{topic}: a record of {len(record)} bytes, its dtype has {itemsize}")
            raw.append(record)
            raw_t.append(t)
            self._records_other += 1
            if t > self._t_other:
                self._t_other = t
            self._added(size)

        return add

    def _derive_records(self) -> None:
        for ch in self._channels.values():
            if ch.raw:
                ch.derive()

    def truth_recorder(self, first: bytes, columns: Callable[[np.ndarray], Mapping[str, np.ndarray]],
                       dtype: np.dtype) -> Callable[[float, bytes], None]:
        """recorder() on /plant/truth: the plant's records (plant_rt's Plant.record(), RECORD and
        truth_columns). /plant/labels then takes labels() calls of its own."""
        return self.recorder(TOPIC_TRUTH, first, columns, dtype, title=TRUTH_TITLE, description=TRUTH_DESCRIPTION)

    def truth(self, t: float, values: Mapping[str, object]) -> None:
        """Plant truth (Plant.truth(): values before sensor noise) on /plant/truth; stage,
        quadrant and regen changes also go to /plant/labels."""
        self.write(TOPIC_TRUTH, t, values, title=TRUTH_TITLE, description=TRUTH_DESCRIPTION)
        self.labels(t, values.get("stage"), values.get("quadrant"), values.get("regen"))

    def labels(self, t: float, stage: object, quadrant: object, regen: object) -> None:
        """/plant/labels gets a record when (stage, quadrant, regen) changes (cheap: call it
        every period)."""
        labels = (stage, quadrant, regen)
        if labels == self._labels or stage is None:
            return
        self._labels = labels
        ch = self._channels.get(TOPIC_LABELS) or self._json_channel(TOPIC_LABELS, LABELS_SCHEMA)
        stages, quadrants = self._label_names
        t = float(t)
        record = {
            "timestamp": foxglove_time(self.epoch_ns + round(t * 1e9)), "t": t,
            "stage": int(stage), "stage_name": stages.get(int(stage), str(stage)),
            "quadrant": int(quadrant) if quadrant is not None else 0,
            "quadrant_name": quadrants.get(int(quadrant), str(quadrant)) if quadrant is not None else "",
            "regen": int(regen) if regen is not None else 0,
        }
        self._json(ch, t, record)

    def _json(self, ch: _Channel, t: float, record: Mapping[str, object]) -> None:
        if self._closed or self.failure is not None:
            self._refuse()
        payload = to_json(record).encode()
        self._t_other = max(self._t_other, t)
        ch.times.append(t)
        ch.rows.append(payload)
        self._records_other += 1
        self._added(31 + len(payload))

    def ledger(self, t: float, ledger: Any, final: bool = False) -> None:
        """The energy ledger (a plant_rt Ledger or its as_dict()) on /plant/ledger; the runner
        calls it once with final=True at the end (and its ledger_recorder() every 50 ms)."""
        values = ledger if isinstance(ledger, Mapping) else ledger.as_dict()
        self.write(TOPIC_LEDGER, t, {**values, "final": bool(final)}, title=LEDGER_TITLE, description=LEDGER_DESCRIPTION)

    def ledger_recorder(self, first: bytes, columns: Callable[[np.ndarray], Mapping[str, np.ndarray]],
                        dtype: np.dtype) -> Callable[[float, bytes], None]:
        """recorder() on /plant/ledger: the plant's records (Plant.record(), RECORD, and
        ledger_columns of their "lg"), each with final false; ledger(final=True) after them."""
        def with_final(records: np.ndarray) -> dict[str, np.ndarray]:
            return {**columns(records), "final": np.zeros(len(records), dtype=bool)}

        return self.recorder(TOPIC_LEDGER, first, with_final, dtype, title=LEDGER_TITLE,
                             description=LEDGER_DESCRIPTION)

    def ecu_status(self, t: float, values: Mapping[str, object]) -> None:
        """Controller internals the ECU reports (LESO disturbance, derating, state ...). With a
        contract the layout holds every quantity its ecu_status message binds (a multiplexed
        status brings them page by page; the others are NaN until then)."""
        if TOPIC_ECU_STATUS not in self._channels and self._contract is not None:
            spec = self._contract.role("ecu_status")
            if spec is not None and set(values) <= {b.quantity for b in spec.bindings}:
                values = {b.quantity: float(values.get(b.quantity, math.nan)) for b in spec.bindings}
        self.write(TOPIC_ECU_STATUS, t, values, title="sbw_hil.EcuInternals",
                   description="Controller internals reported by the ECU (its status message's quantities).")

    def pacing(self, t: float, stats: Any, final: bool = False) -> None:
        """PacingStats (or its as_dict()) on /pacing: periodic, and final=True at the end."""
        values = stats if isinstance(stats, Mapping) else stats.as_dict()
        self.write(TOPIC_PACING, t, {**values, "final": final}, title="sbw_hil.Pacing",
                   description="Pacing statistics (hil.nodes PacingStats).")

    def event(self, t: float, kind: str, detail: str = "", **fields: object) -> None:
        """Fault injected, detection, assertion result, verdict ... on /events, and as a
        foxglove.Log on /log."""
        t = float(t)
        stamp = foxglove_time(self.epoch_ns + round(max(t, 0.0) * 1e9))
        ch = self._channels.get(TOPIC_EVENTS) or self._json_channel(TOPIC_EVENTS, EVENTS_SCHEMA)
        self._json(ch, t, {"timestamp": stamp, "t": t, "kind": kind, "detail": detail, **fields})
        log = self._channels.get(TOPIC_LOG) or self._json_channel(TOPIC_LOG, FOXGLOVE_LOG_SCHEMA)
        level = LOG_INFO
        if kind in _BAD_KINDS or (kind == "verdict" and detail in ("error", "aborted")):
            level = LOG_ERROR
        elif kind in _WARN_KINDS or (kind == "assertion" and fields.get("status") != "pass") or kind == "verdict" \
                and detail != "pass":
            level = LOG_WARNING
        text = f"{kind}: {detail}" if detail else kind
        if kind == "assertion":
            text += f" [{fields.get('status')}] value={fields.get('value')} limit={fields.get('limit')}"
        self._json(log, t, {"timestamp": stamp, "level": level, "message": text, "name": "sbw-hil",
                            "file": "", "line": 0})

    def add_metadata(self, name: str, data: Mapping[str, object] | str) -> None:
        """One more metadata record (e.g. the verdict summary at the end of the run)."""
        if self._closed or self.failure is not None:
            self._refuse()
        try:
            self._metadata(name, _metadata_record(data))
        except OSError as e:
            raise self._fail(e) from None

    # ------------------------------------------------------------------ chunks

    def flush(self) -> None:
        """Build and write the chunk of everything logged since the last one; return once it is
        on disk (with everything asked for before it)."""
        self._flush(wait=True)

    def _flush(self, wait: bool) -> None:
        """Build the chunk; its write goes to the writer thread if there is one (wait: and is
        waited for). Raises the log's failure, this write's or an earlier one's."""
        if self._closed:
            return
        if self.failure is not None:
            self._refuse()
        self._derive_decoded()
        self._derive_records()
        if self._live is not None:
            self._publish_live()
        try:
            self._write_chunk()
        except OSError as e:
            raise self._fail(e) from None
        if wait and self._writer is not None:
            self._writer.drain()
        if self.failure is not None:
            self._refuse()
        self._flush_due = self._clock() + self.flush_interval_s

    def _publish_live(self) -> None:
        """What was logged since the last publication, to the live view, message by message."""
        self._live_due = self._clock() + LIVE_INTERVAL_S
        self._derive_decoded()
        self._derive_records()
        for ch in list(self._channels.values()):
            if len(ch.rows) + ch.n <= ch.live_from and len(ch.blocks) <= ch.live_blocks:
                continue
            if ch.live is None:
                ch.live = self._live.channel(ch.topic, schema_name=ch.schema_name, schema_encoding=ch.schema_encoding,
                                             schema=ch.schema, message_encoding=ch.encoding)
            ns, payloads = ch.messages(self.epoch_ns, ch.live_from, ch.live_blocks)
            data = payloads if ch.layout is None else [p.tobytes() for p in payloads]
            for when, payload in zip(ns.tolist(), data):
                ch.live.log(payload, when)
            ch.live_from, ch.live_blocks = len(ch.rows) + ch.n, len(ch.blocks)

    def _write_chunk(self) -> None:
        pending = [ch for ch in self._channels.values() if ch.pending]
        if not pending:
            return
        declare = b"".join(self._declare(ch) for ch in pending if not ch.id)
        blocks: list[bytes] = []
        indexes: list[tuple[_Channel, np.ndarray, np.ndarray]] = []
        pos = 0
        start = end = None
        for ch in pending:
            ns, payloads = ch.messages(self.epoch_ns)
            n = len(ns)
            if self._digest is not None:
                self._feed_digest(ch, ns, payloads)
            seq = np.arange(ch.count + 1, ch.count + n + 1, dtype=np.uint32) if ch is self._frames else 0
            if ch.layout is not None:
                rec = np.zeros(n, dtype=_message_dtype(ch.layout.size))
                rec["op"], rec["len"], rec["cid"] = Opcode.MESSAGE, 22 + ch.layout.size, ch.id
                rec["seq"], rec["log"], rec["pub"] = seq, ns, ns
                rec["data"] = payloads.view(f"V{ch.layout.size}")
                block = rec.tobytes()
                offsets = pos + np.arange(n, dtype=np.uint64) * rec.itemsize
            else:
                parts, offs, off = [], [], pos
                for when, payload in zip(ns.tolist(), payloads):
                    head = struct.pack("<BQHIQQ", Opcode.MESSAGE, 22 + len(payload), ch.id, 0, when, when)
                    parts += (head, payload)
                    offs.append(off)
                    off += 31 + len(payload)
                block = b"".join(parts)
                offsets = np.array(offs, dtype=np.uint64)
            blocks.append(block)
            indexes.append((ch, ns, offsets))
            pos += len(block)
            lo, hi = int(ns.min()), int(ns.max())
            start = lo if start is None else min(start, lo)
            end = hi if end is None else max(end, hi)
            self._stats.channel_message_counts[ch.id] += n
            self._stats.message_count += n
            ch.count += n
        data = b"".join(blocks)
        self._chunks_built += 1
        done = (self._chunks_built, self.frames_logged, self.records_logged)
        interrupt = self._write(lambda: self._write_built(declare, data, start, end, indexes, done))
        fr = self._frames
        if fr.n:
            packed = fr.packed()
            self._frames_rx_done += int(np.count_nonzero(packed["is_rx"]))
            self._t_frames = float(packed["t"][-1])
            self._frames_done += fr.n
            del packed  # a view of the buffer: it would pin its size
        for ch in pending:
            ch.times.clear()
            ch.rows.clear()
            ch.blocks.clear()
            ch.n = 0
            ch.live_from = ch.live_blocks = 0
        self._pending = self._decoded_from = 0
        if interrupt is not None:  # the chunk is queued and its records are out of the batch
            raise interrupt

    def _write_built(self, declare: bytes, data: bytes, start: int, end: int,
                     indexes: list[tuple[_Channel, np.ndarray, np.ndarray]], done: tuple[int, int, int]) -> None:
        """A built chunk's records (the channels it declares first, its message indexes after
        it) compressed and written, its index noted; done: the counters as of this chunk."""
        compressed = self._zstd.compress(data) if self._zstd is not None else data
        chunk = Chunk(compression=self.compression if self._zstd is not None else "", data=compressed,
                      message_start_time=start, message_end_time=end,
                      uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data))
        b = RecordBuilder()
        chunk.write(b)
        chunk_bytes = b.end()
        chunk_start = self._pos() + len(declare)
        index_start = chunk_start + len(chunk_bytes)
        index_parts, index_offsets = [], {}
        off = index_start
        for ch, ns, offsets in indexes if self.message_indexes else ():
            entries = np.empty(len(ns), dtype=_INDEX_ENTRY)
            entries["log"], entries["offset"] = ns, offsets
            order = np.argsort(entries["log"], kind="stable")  # an index is sorted by log time
            body = entries[order].tobytes()
            record = _REC_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(body)) + struct.pack("<HI", ch.id, len(body)) + body
            index_offsets[ch.id] = off
            index_parts.append(record)
            off += len(record)
        index_bytes = b"".join(index_parts)
        self._emit(declare + chunk_bytes + index_bytes)  # one write: a kill leaves whole records or a cut one
        if self._stream is not None:
            self._stream.flush()
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=len(chunk_bytes), message_index_offsets=index_offsets,
            message_index_length=len(index_bytes), compression=chunk.compression,
            compressed_size=len(compressed), uncompressed_size=len(data)))
        st = self._stats
        st.message_start_time = start if st.chunk_count == 0 else min(st.message_start_time, start)
        st.message_end_time = max(st.message_end_time, end)
        st.chunk_count += 1
        self.flush_count, self.frames_flushed, self.records_flushed = done

    def _feed_digest(self, ch: _Channel, ns: np.ndarray, payloads: Any) -> None:
        """A chunk's messages of one channel to the digest. A digest that fails is dropped (the
        report then scans the log), never the log."""
        try:
            self._digest.add_chunk(ch.topic, ns, payloads, ch.layout)
        except Exception:  # noqa: BLE001 - a bug in the digest must not cost the run its log
            self._digest = None

    # ------------------------------------------------------------------ closing

    def close(self, error: BaseException | None = None) -> None:
        """Write the last chunk, a "run_end" metadata record and the summary. Idempotent. A write
        that fails here raises LogError; after an earlier failed write it writes nothing and
        raises nothing (that failure was raised already)."""
        if self._closed:
            return
        failed = None
        try:
            if self._writer is not None:  # what it still has to write, done (or failed) first
                self._writer.drain()
            failed = self.failure_raised
            if self.failure is None:
                self._finish(error)
        except OSError as e:
            self._fail(e)
        except LogError:
            pass  # self.failure, from the last chunk
        finally:
            self._closed = True
            self._stop_writer()
            self._release(self.failure)
        if self.failure is not None and failed is False:
            self._unraised = False
            raise self.failure

    @property
    def failure_raised(self) -> bool:
        """A write failed and a call has raised it (a failure of the writer thread is raised by
        the call after it)."""
        return self.failure is not None and not self._unraised

    def _finish(self, error: BaseException | None) -> None:
        if error is not None:
            self.event(self._last_t, "log_aborted", f"{type(error).__name__}: {error}")
        self.flush()
        self._stop_writer()  # the rest is written here, in order
        self._metadata("run_end", {
            "frames_logged": str(self.frames_logged),
            "frames_tx": str(self.frames_tx),
            "frames_rx": str(self.frames_rx),
            "records_logged": str(self.records_logged),
            "buses": json.dumps(self.buses),
            "clean": "false" if error is not None else "true",
            "error": "" if error is None else f"{type(error).__name__}: {error}",
        })
        if self._digest is not None:  # after the last chunk: it sums up every message
            from ._digest import DIGEST_ATTACHMENT

            try:
                data = self._digest.to_bytes()
            except Exception:  # noqa: BLE001 - as in _feed_digest: no digest, the log closed all the same
                data = None
            if data is not None:
                now_ns = time.time_ns()
                self._attachment(Attachment(create_time=now_ns, log_time=now_ns, name=DIGEST_ATTACHMENT,
                                            media_type="application/x-npz", data=data))
        if self._stream is None:
            return
        b = RecordBuilder()
        DataEnd(data_section_crc=self._crc).write(b)
        self._emit(b.end())
        self._stream.write(self._summary(self._stream.pos))
        self._stream.flush()

    def _summary(self, summary_start: int) -> bytes:
        """Schemas, channels, statistics and the indexes, their offsets, the footer, the magic
        (what mcap's Writer.finish writes)."""
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list[Any]) -> None:
            begin = b.count
            for r in records:
                r.write(b)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=b.count - begin))

        group(Opcode.SCHEMA, self._schemas)
        sids = {(s.name, s.encoding, s.data): s.id for s in self._schemas}
        group(Opcode.CHANNEL, [Channel(id=ch.id, topic=ch.topic, message_encoding=ch.encoding,
                                       schema_id=sids[(ch.schema_name, ch.schema_encoding, ch.schema)],
                                       metadata=ch.metadata) for ch in self._written_channels])
        group(Opcode.STATISTICS, [self._stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start), crc)
        f = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc).write(f)
        return summary + f.end() + MCAP0_MAGIC

    def _release(self, failure: LogError | None) -> None:
        """Close the file; after a failed write, cut it back to its last whole record first."""
        if self._stream is None:
            return
        if failure is not None:
            try:
                self._stream.cut()
            except OSError:
                pass  # best effort: open_log stops at a partial last record anyway
        try:
            self._stream.close()
        except OSError as e:  # a file system that reports a lost write only here (NFS)
            self._fail(e)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(exc)


def _signal_type(s: Any) -> str:
    """float64 for a scaled or float signal; an integer signal (scale 1, offset 0: CRC, counter,
    state) in the smallest integer type that holds its raw range, which compresses better."""
    if not s.is_integer or s.is_float or s.multiplexer_ids:
        return "float64"
    for typ, lo, hi in (("uint8", 0, 255), ("int8", -128, 127), ("uint16", 0, 65535), ("int16", -32768, 32767),
                        ("uint32", 0, 2**32 - 1), ("int32", -2**31, 2**31 - 1)):
        if lo <= s.raw_min and s.raw_max <= hi:
            return typ
    return "float64"


def _float(value: object) -> float:
    return math.nan if value is None else float(value)  # type: ignore[arg-type]


def _json_type(value: object) -> dict[str, Any]:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, (int, float)) or hasattr(value, "dtype"):
        return {"type": ["number", "null"]}  # NaN is written as null
    if isinstance(value, str):
        return {"type": "string"}
    return {}


def _status_code(status: object) -> tuple[int, bool]:
    """A decode's status as (e2e_status, e2e_valid): E2EStatus codes as they are, FrameStatus as
    128 + code, None as 255 (not checked, data usable)."""
    if status is None:
        return 255, True
    valid = bool(getattr(status, "valid", True))
    if isinstance(status, FrameStatus):
        return FRAME_CHECK_BASE + int(status), valid  # type: ignore[call-overload]
    return int(status), valid  # type: ignore[call-overload]
