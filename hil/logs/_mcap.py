"""MCAP run logs, written as the run goes.

One MCAP file per run, every channel a JSON-schema channel (schema encoding "jsonschema",
message encoding "json") so Foxglove and Lichtblick open and plot it without a plugin. Topics,
record layouts, the metadata records and the loss bound on a kill are in docs/logs.md.

Hot path: at 1 kHz the runner logs 2-4 frames, up to a few decoded messages and one truth record
per ms. Records are formatted with a %-template built once per channel (float values with
`float_digits` significant digits, default 12: relative error <= 5e-13) rather than json.dumps,
which is 3x slower on 38 floats because of the shortest-repr float formatting. Anything the
template cannot format exactly (NaN/inf, strings, a changed key set) goes through json.dumps,
non-finite floats becoming null.

Durability: the mcap Writer keeps the chunk in progress in memory. It is written when it
exceeds `chunk_size` bytes (uncompressed) or, at the first record call after `flush_interval_s`
of wall time since the last write, by Writer.flush(), which finishes the chunk early (with
defer_chunks=True both happen in idle(), which a realtime loop calls in its slack). Writes go
straight to the file descriptor (no user-space buffer), so a SIGKILL loses only the chunk in
progress. `close()` (also on an exception or KeyboardInterrupt through the context manager)
writes the summary and indices.

A write that fails (a full disk) raises one LogError naming the log; from then on nothing more
is written, and close() only cuts the file back to its last whole record, so that open_log reads
it up to its last complete chunk.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import json
import math
import os
import platform
import socket
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from types import TracebackType
from typing import Any

from mcap.writer import CompressionType, Writer

from hil.errors import LogError

LOG_FORMAT_VERSION = "1"
PROFILE = ""  # no MCAP profile: plain JSON channels

TOPIC_FRAMES = "/can/frames"
TOPIC_DECODED_PREFIX = "/can/decoded/"
TOPIC_TRUTH = "/plant/truth"
TOPIC_LEDGER = "/plant/ledger"
TOPIC_LABELS = "/plant/labels"
TOPIC_ECU_STATUS = "/ecu/status"
TOPIC_PACING = "/pacing"
TOPIC_EVENTS = "/events"

LABEL_KEYS = ("stage", "quadrant", "regen")  # Plant.truth() keys mirrored on /plant/labels

VERSION_PACKAGES = (
    "sbw-hil", "python-can", "cantools", "numpy", "mcap", "numba",
    "autosar-e2e", "zstandard", "lz4", "pyyaml",
)

COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}

# Measured with bench/log_overhead.py (docs/logs.md): zstd gives the smallest files (~0.38 MB
# per simulated s vs 0.60 lz4, 1.38 none) for ~4 us more CPU per simulated ms than lz4. Writing a
# 256 KiB chunk takes ~1.3 ms (zstd; half of it is the mcap Writer's message index loop): fine
# in lockstep, too long for a realtime tick, hence REALTIME_OPTIONS.
DEFAULT_CHUNK_SIZE = 256 * 1024
DEFAULT_COMPRESSION = "zstd"
# Realtime runs: chunks written in idle(), in the tick's slack, and 4x smaller so one takes
# ~0.35 ms. Costs ~20 chunk index entries per s (~17 KB/s of summary index held until close).
REALTIME_OPTIONS: dict[str, Any] = {"chunk_size": 64 * 1024, "compression": "zstd",
                                    "defer_chunks": True}

FRAME_SCHEMA: dict[str, Any] = {
    "title": "sbw_hil.CanFrame",
    "description": "One raw CAN frame as sent (tx) or received (rx) by the harness. Field names "
    "follow ROS can_msgs/Frame; channel, direction, is_fd and timestamp are added.",
    "type": "object",
    "properties": {
        "timestamp": {"type": "number", "description": "s: simulated time in lockstep, "
                      "CLOCK_MONOTONIC in realtime (same as the record's log_time)"},
        "channel": {"type": "string", "description": "CAN bus (python-can channel)"},
        "direction": {"type": "string", "enum": ["tx", "rx"]},
        "id": {"type": "integer", "minimum": 0, "description": "arbitration ID"},
        "is_extended": {"type": "boolean"},
        "is_fd": {"type": "boolean"},
        "is_error": {"type": "boolean"},
        "is_rtr": {"type": "boolean"},
        "dlc": {"type": "integer", "minimum": 0, "description": "data length in bytes"},
        "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
    },
    "required": ["timestamp", "channel", "direction", "id", "is_extended", "is_fd", "is_error",
                 "is_rtr", "dlc", "data"],
}

LABELS_SCHEMA: dict[str, Any] = {
    "title": "sbw_hil.PlantLabels",
    "description": "Table 1 steering stage, PMSM quadrant and regeneration flag of the plant "
    "truth; one record at the first truth record and at every change.",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "s"},
        "stage": {"type": "integer", "description": "0 centred, 1..4 = I..IV"},
        "stage_name": {"type": "string"},
        "quadrant": {"type": "integer", "description": "0 none, 1..4 = QI..QIV"},
        "quadrant_name": {"type": "string"},
        "regen": {"type": "integer", "description": "1 while T_e * omega_m < 0"},
    },
}

EVENTS_SCHEMA: dict[str, Any] = {
    "title": "sbw_hil.Event",
    "description": "Faults injected, detections, assertion results, the verdict.",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "s"},
        "kind": {"type": "string"},
        "detail": {"type": "string"},
    },
    "required": ["t", "kind", "detail"],
    "additionalProperties": True,
}


# ---------------------------------------------------------------------------- JSON helpers

_FRAME_FMT = '{"timestamp":%r,%s,"id":%d,%s,"dlc":%d,"data":%s}'


def _frame_flags(is_extended: bool, is_fd: bool, is_error: bool, is_rtr: bool) -> str:
    b = ("false", "true")
    return (f'"is_extended":{b[bool(is_extended)]},"is_fd":{b[bool(is_fd)]},'
            f'"is_error":{b[bool(is_error)]},"is_rtr":{b[bool(is_rtr)]}')


_NO_FLAGS = _frame_flags(False, False, False, False)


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
    """The slow, general path: any JSON-able mapping, non-finite floats as null."""
    return json.dumps(json_safe(dict(record)), separators=(",", ":"), allow_nan=False,
                      default=_json_default)


def _dumps_value(value: object) -> str:
    return json.dumps(json_safe(value), separators=(",", ":"), allow_nan=False, default=_json_default)


def _json_type(value: object) -> dict[str, str]:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, (int, float)) or hasattr(value, "dtype"):
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    return {}


def schema_for(title: str, sample: Mapping[str, object], description: str = "") -> dict[str, Any]:
    """A JSON schema with one property per key of `sample`, typed from its values."""
    schema: dict[str, Any] = {
        "title": title,
        "type": "object",
        "properties": {str(k): _json_type(v) for k, v in sample.items()},
    }
    if description:
        schema["description"] = description
    return schema


class _Template:
    """A %-format for records with a fixed key set whose values are all numbers.

    format() returns None when the record does not fit (another key set, a non-number, NaN or
    inf); the caller then takes the json.dumps path. sum() is the cheap test: it raises
    TypeError on a string and is non-finite iff some value is (or on float overflow, which only
    sends a finite record down the slow path).
    """

    def __init__(self, keys: tuple[str, ...], digits: int, prefix: str = "") -> None:
        self.keys = keys
        self.n = len(keys)
        if self.n == 1:
            only = keys[0]
            self.get: Callable[[Mapping[str, Any]], tuple] = lambda d: (d[only],)
        else:
            self.get = itemgetter(*keys)
        body = ",".join(f"{json.dumps(k)}:%.{digits}g" for k in keys)
        self.fmt = "{" + prefix + ("," if prefix and body else "") + body + "}"

    def format(self, record: Mapping[str, Any], head: tuple = ()) -> str | None:
        try:
            values = self.get(record)
            total = sum(values)
        except (KeyError, TypeError):
            return None
        if len(record) != self.n or total - total != 0.0:
            return None
        return self.fmt % (head + values)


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
    """The mcap Writer's output: every write goes to the kernel at once (os.write), so what
    the Writer has written survives a SIGKILL of this process. The Writer writes only whole
    records (a chunk, its message indexes, a metadata record), a few syscalls per chunk."""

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


@dataclass
class _Channel:
    id: int
    template: _Template | None = None


class RunLogger:
    """Writes one run's MCAP log as the run goes. Use as a context manager.

    Every record method takes `t` first (write() after the topic): seconds on the run's clock
    (simulated time in lockstep, CLOCK_MONOTONIC in realtime), >= 0; it becomes the record's
    log_time in ns.

    metadata: name -> {key: value} or text, written at once as MCAP metadata records (plan,
    dbc, parameters, seed ...); "versions", "host" and "sbw_hil_log" are added unless given.
    attachments: file name -> content (e.g. {"plan.yaml": text, "sbw_hil.dbc": text}).
    contract: the hil.contract._dbc Contract, for the /can/decoded/<Message> schemas (units, ranges).
    chunk_size: uncompressed bytes per chunk before it is written; flush_interval_s: longest
    wall time between two writes while records keep coming (see the module docstring).
    defer_chunks: write chunks only in idle() (realtime loops: the time a chunk write takes,
    ~5 us per KiB of chunk with zstd, then falls in the tick's slack, not inside a record
    call); if idle() is not called, chunks are written inline at 4 x chunk_size or
    2 x flush_interval_s.
    compression: "zstd" (default), "lz4" or "none", per chunk. Realtime loops: pass
    **REALTIME_OPTIONS and call idle() after each tick's work.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        metadata: Mapping[str, Mapping[str, object] | str],
        attachments: Mapping[str, str | bytes] | None = None,
        contract: Any = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval_s: float = 1.0,
        compression: str = DEFAULT_COMPRESSION,
        float_digits: int = 12,
        defer_chunks: bool = False,
        fsync: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: use one of {', '.join(COMPRESSIONS)}")
        if chunk_size <= 0 or flush_interval_s <= 0:
            raise ValueError("chunk_size and flush_interval_s must be positive")
        if not 1 <= float_digits <= 17:
            raise ValueError(f"float_digits {float_digits} outside 1..17")
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self.float_digits = float_digits
        self._clock = clock
        self._contract = contract
        self.chunk_size = chunk_size
        self.defer_chunks = defer_chunks
        try:
            self._stream = _DirectFile(self.path, fsync)
        except OSError as e:
            raise log_error(self.path, e) from None
        self._writer = Writer(
            # deferred: the Writer's own size check is only the hard cap, idle() writes chunks
            self._stream, chunk_size=chunk_size * (4 if defer_chunks else 1),
            compression=COMPRESSIONS[compression], enable_data_crcs=True,
        )
        self._pending = 0  # message bytes in the chunk in progress
        self._channels: dict[str, _Channel] = {}
        self._dir_json = {"tx": '"tx"', "rx": '"rx"'}
        self._frame_heads: dict[tuple[object, str], str] = {}
        self._status_json: dict[tuple[type, object], tuple[str, bool | None]] = {}
        self._labels: tuple | None = None
        # imported here, not at module level: plant_rt pulls in numba, and not in the hot path
        # (first truth record) either, where the import would stall a realtime tick ~0.1 s
        from plant_rt.plant import QUADRANT_NAMES, STAGE_NAMES
        self._label_names = (STAGE_NAMES, QUADRANT_NAMES)
        self._closed = False
        self.failure: LogError | None = None  # the write that failed: nothing more is written
        self.frames_logged = 0
        self.frames_tx = 0
        self.frames_rx = 0
        self.records_logged = 0
        self.flush_count = 0  # times logged records reached the file (chunk written)
        self.frames_flushed = 0  # frames_logged as of the last chunk written
        self.records_flushed = 0
        self._last_t = 0.0

        self._start(metadata, attachments or {}, chunk_size, compression)
        self._last_pos = self._stream.pos
        self._flush_due = self._clock() + self.flush_interval_s

    # ------------------------------------------------------------------ setup

    def _start(self, metadata: Mapping[str, Mapping[str, object] | str], attachments: Mapping[str, str | bytes],
               chunk_size: int, compression: str) -> None:
        """Header, metadata and attachments, on disk before the first record."""
        try:
            self._writer.start(profile=PROFILE, library=f"sbw-hil mcaplog {LOG_FORMAT_VERSION}")
            self._frames = self._register(TOPIC_FRAMES, FRAME_SCHEMA)
            self._write_metadata(metadata, chunk_size, compression)
            for name, content in attachments.items():
                data = content.encode() if isinstance(content, str) else bytes(content)
                now_ns = time.time_ns()
                self._writer.add_attachment(now_ns, now_ns, name, _media_type(name), data)
            self._writer.flush()
        except OSError as e:
            self._closed = True
            self._release(self._fail(e))
            raise self._fail(e) from None
        except BaseException:
            self._stream.close()  # e.g. metadata that is not JSON-able: no fd left behind
            raise

    def _write_metadata(self, metadata: Mapping[str, Mapping[str, object] | str],
                        chunk_size: int, compression: str) -> None:
        auto: dict[str, Mapping[str, object] | str] = {
            "sbw_hil_log": {
                "format_version": LOG_FORMAT_VERSION,
                "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "argv": " ".join(sys.argv),
                "chunk_size": str(chunk_size),
                "compression": compression,
                "flush_interval_s": repr(self.flush_interval_s),
                "float_digits": str(self.float_digits),
            },
            "versions": package_versions(),
            "host": host_info(),
        }
        for name, value in {**auto, **metadata}.items():
            self._writer.add_metadata(str(name), _metadata_record(value))

    def _register(self, topic: str, schema: Mapping[str, Any],
                  template: _Template | None = None) -> _Channel:
        sid = self._writer.register_schema(
            name=str(schema.get("title", topic)), encoding="jsonschema",
            data=json.dumps(schema, separators=(",", ":")).encode(),
        )
        channel = _Channel(self._writer.register_channel(topic, "json", sid), template)
        self._channels[topic] = channel
        return channel

    def _numeric_channel(self, topic: str, title: str, sample: Mapping[str, object],
                         description: str = "") -> _Channel:
        keys = tuple(str(k) for k in sample)
        return self._register(topic, schema_for(title, sample, description),
                              _Template(keys, self.float_digits))

    # ------------------------------------------------------------------ writing

    def _refuse(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: log already closed")
        assert self.failure is not None
        raise self.failure

    def _fail(self, e: OSError) -> LogError:
        """The LogError of the first write that failed; the mcap Writer is left half way through
        a record, so nothing is written after it."""
        if self.failure is None:
            self.failure = log_error(self.path, e)
        return self.failure

    def _add(self, channel_id: int, t: float, payload: str, sequence: int = 0) -> None:
        if self._closed or self.failure is not None:
            self._refuse()
        ns = round(t * 1e9)
        if ns < 0:
            raise ValueError(f"log time {t!r} s is negative")
        data = payload.encode()
        self.records_logged += 1
        self._last_t = t
        try:
            self._writer.add_message(channel_id, ns, data, ns, sequence)
        except OSError as e:  # the chunk it finished did not fit on the disk
            raise self._fail(e) from None
        self._pending += len(data) + 31  # + the Message record header
        if self._stream.pos != self._last_pos:  # the Writer wrote a full chunk
            self._written()
        elif not self.defer_chunks:
            if self._clock() >= self._flush_due:
                self.flush()
        elif self._clock() >= self._flush_due + self.flush_interval_s:
            self.flush()  # backstop: the runner has stopped calling idle()

    def _written(self) -> None:
        self._pending = 0
        self._last_pos = self._stream.pos
        self.flush_count += 1
        self.frames_flushed = self.frames_logged
        self.records_flushed = self.records_logged
        self._flush_due = self._clock() + self.flush_interval_s

    def idle(self) -> None:
        """Call where the loop has slack (after the tick's work, before it waits). With
        defer_chunks=True this is where chunks are compressed and written: once the chunk in
        progress holds chunk_size bytes or is flush_interval_s old. A no-op otherwise unless a
        flush is due anyway."""
        if not self._closed and (self._pending >= self.chunk_size
                                 or self._clock() >= self._flush_due):
            self.flush()

    def flush(self) -> None:
        """Write the chunk in progress now (Writer.flush finishes it early)."""
        if self._closed:
            return
        if self.failure is not None:
            raise self.failure
        try:
            self._writer.flush()
        except OSError as e:
            raise self._fail(e) from None
        if self._stream.pos != self._last_pos:
            self._written()
        else:
            self._flush_due = self._clock() + self.flush_interval_s

    def frame(
        self,
        t: float,
        arbitration_id: int,
        data: bytes | bytearray | list[int],
        direction: str = "rx",
        channel: object = "can0",
        *,
        is_extended: bool = False,
        is_fd: bool = False,
        is_error: bool = False,
        is_rtr: bool = False,
        dlc: int | None = None,
    ) -> None:
        """One raw frame on /can/frames. direction "tx" or "rx"; dlc defaults to len(data)."""
        t = float(t)
        head = self._frame_heads.get((channel, direction))
        if head is None:
            head = self._frame_head(channel, direction)
        if is_extended or is_fd or is_error or is_rtr:
            flags = _frame_flags(is_extended, is_fd, is_error, is_rtr)
        else:
            flags = _NO_FLAGS
        payload = _FRAME_FMT % (t, head, arbitration_id, flags,
                                len(data) if dlc is None else dlc, list(data))
        self.frames_logged += 1
        if direction == "tx":
            self.frames_tx += 1
        else:
            self.frames_rx += 1
        self._add(self._frames.id, t, payload, self.frames_logged)

    def _frame_head(self, channel: object, direction: str) -> str:
        if direction not in ("tx", "rx"):
            raise ValueError(f"direction {direction!r}: use 'tx' or 'rx'")
        head = f'"channel":{json.dumps(str(channel))},"direction":"{direction}"'
        self._frame_heads[(channel, direction)] = head
        return head

    def frame_message(self, msg: Any, direction: str | None = None, t: float | None = None) -> None:
        """A python-can Message: direction from msg.is_rx unless given, t from msg.timestamp."""
        self.frame(
            msg.timestamp if t is None else t, msg.arbitration_id, msg.data,
            direction or ("rx" if msg.is_rx else "tx"),
            msg.channel if msg.channel is not None else "can0",
            is_extended=msg.is_extended_id, is_fd=msg.is_fd, is_error=msg.is_error_frame,
            is_rtr=msg.is_remote_frame, dlc=msg.dlc,
        )

    def _decoded_channel(self, message: str, values: Mapping[str, object]) -> _Channel:
        topic = TOPIC_DECODED_PREFIX + message
        spec = None
        if self._contract is not None:
            try:
                spec = self._contract.message(message)
            except KeyError:
                spec = None
        props: dict[str, Any] = {
            "timestamp": {"type": "number", "description": "s"},
            "direction": {"type": "string", "enum": ["tx", "rx"]},
            "e2e": {"type": "string", "description": "E2E (or frame check) status name"},
            "e2e_status": {"type": "integer"},
            "e2e_valid": {"type": "boolean"},
        }
        if spec is not None:
            keys = tuple(s.name for s in spec.signals)
            for s in spec.signals:
                desc = f"{s.unit}, [{s.minimum:g}|{s.maximum:g}]"
                if s.choices:
                    desc += "; " + ", ".join(f"{raw}={label}" for label, raw in s.choices.items())
                props[s.name] = {"type": "number", "description": desc}
            title = f"sbw_hil.{message}"
            description = f"Decoded {message} (0x{spec.frame_id:X}), physical values."
        else:
            keys = tuple(str(k) for k in values)
            props.update(schema_for("", values)["properties"])
            title, description = f"sbw_hil.{message}", f"Decoded {message} (not in the contract)."
        schema = {"title": title, "description": description, "type": "object",
                  "properties": props}
        prefix = '"timestamp":%r,"direction":%s,%s'
        return self._register(topic, schema, _Template(keys, self.float_digits, prefix))

    def _status_fields(self, status: object) -> tuple[str, bool | None]:
        key = (type(status), status)
        cached = self._status_json.get(key)
        if cached is None:
            name = getattr(status, "name", None) or ("" if status is None else str(status))
            code = int(status) if isinstance(status, int) else -1
            valid = getattr(status, "valid", None)
            vtext = "null" if valid is None else ("true" if valid else "false")
            cached = (f'"e2e":{json.dumps(name)},"e2e_status":{code},"e2e_valid":{vtext}', valid)
            self._status_json[key] = cached
        return cached

    def decoded(self, t: float, message: str, values: Mapping[str, object], status: object = None,
                direction: str = "rx") -> None:
        """Decoded signals of one frame (what Codec.decode returned) on /can/decoded/<message>.
        status: the E2EStatus / FrameStatus of that decode."""
        t = float(t)
        channel = self._channels.get(TOPIC_DECODED_PREFIX + message)
        if channel is None:
            channel = self._decoded_channel(message, values)
        fields, _ = self._status_fields(status)
        dq = self._dir_json.get(direction)
        if dq is None:
            raise ValueError(f"direction {direction!r}: use 'tx' or 'rx'")
        assert channel.template is not None
        payload = channel.template.format(values, (t, dq, fields))
        if payload is None:
            payload = "{" + f'"timestamp":{t!r},"direction":{dq},{fields}'
            body = to_json(values)[1:-1]
            payload += ("," + body if body else "") + "}"
        self._add(channel.id, t, payload)

    def write(self, topic: str, t: float, record: Mapping[str, object], *, title: str = "",
              description: str = "") -> None:
        """Any record on any topic; the channel's schema comes from its first record."""
        t = float(t)
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._numeric_channel(topic, title or f"sbw_hil{topic.replace('/', '.')}",
                                            record, description)
        payload = channel.template.format(record) if channel.template is not None else None
        self._add(channel.id, t, payload if payload is not None else to_json(record))

    def truth(self, t: float, values: Mapping[str, object]) -> None:
        """Plant truth (Plant.truth(): values before sensor noise), one record per control
        period on /plant/truth; stage/quadrant/regen changes also go to /plant/labels."""
        self.write(TOPIC_TRUTH, t, values, title="sbw_hil.PlantTruth",
                   description="Plant states and powers before sensor noise (Plant.truth()).")
        labels = (values.get("stage"), values.get("quadrant"), values.get("regen"))
        if labels != self._labels and labels[0] is not None:
            self._labels = labels
            self._write_labels(float(t), labels)

    def _write_labels(self, t: float, labels: tuple) -> None:
        channel = self._channels.get(TOPIC_LABELS) or self._register(TOPIC_LABELS, LABELS_SCHEMA)
        stage, quadrant, regen = labels
        stages, quadrants = self._label_names
        record = {
            "t": t,
            "stage": stage, "stage_name": stages.get(int(stage), str(stage)),
            "quadrant": quadrant,
            "quadrant_name": quadrants.get(int(quadrant), str(quadrant)) if quadrant is not None else "",
            "regen": regen,
        }
        self._add(channel.id, t, to_json(record))

    def ledger(self, t: float, ledger: Any, final: bool = False) -> None:
        """The energy ledger (a plant_rt Ledger or its as_dict()) on /plant/ledger; the runner
        calls it every ~10 ms and once with final=True at the end."""
        values = ledger if isinstance(ledger, Mapping) else ledger.as_dict()
        self.write(TOPIC_LEDGER, t, {**values, "final": 1 if final else 0},
                   title="sbw_hil.Ledger", description="Energy ledger, J (eta, capture in %).")

    def ecu_status(self, t: float, values: Mapping[str, object]) -> None:
        """Controller internals the ECU reports (LESO disturbance, derating, state ...)."""
        self.write(TOPIC_ECU_STATUS, t, values, title="sbw_hil.EcuStatus",
                   description="Controller internals reported by the ECU.")

    def pacing(self, t: float, stats: Any, final: bool = False) -> None:
        """PacingStats (or its as_dict()) on /pacing: periodic, and final=True at the end."""
        values = stats if isinstance(stats, Mapping) else stats.as_dict()
        self.write(TOPIC_PACING, t, {**values, "final": final}, title="sbw_hil.Pacing",
                   description="Pacing statistics (hil.nodes PacingStats).")

    def event(self, t: float, kind: str, detail: str = "", **fields: object) -> None:
        """Fault injected, detection, assertion result, verdict ... on /events."""
        channel = self._channels.get(TOPIC_EVENTS) or self._register(TOPIC_EVENTS, EVENTS_SCHEMA)
        t = float(t)
        self._add(channel.id, t, to_json({"t": t, "kind": kind, "detail": detail, **fields}))

    def add_metadata(self, name: str, data: Mapping[str, object] | str) -> None:
        """One more metadata record (e.g. the verdict summary at the end of the run)."""
        if self._closed or self.failure is not None:
            self._refuse()
        try:
            self._writer.add_metadata(name, _metadata_record(data))
        except OSError as e:
            raise self._fail(e) from None
        self._last_pos = self._stream.pos  # metadata goes outside chunks: no records written

    # ------------------------------------------------------------------ closing

    def close(self, error: BaseException | None = None) -> None:
        """Write the last chunk, a "run_end" metadata record and the summary. Idempotent. A write
        that fails here raises LogError; after an earlier failed write it writes nothing and
        raises nothing (that failure was raised already)."""
        if self._closed:
            return
        failed = self.failure is not None
        try:
            if not failed:
                self._finish(error)
        except OSError as e:
            self._fail(e)
        except LogError:
            pass  # self.failure, from the log_aborted event
        finally:
            self._closed = True
            self._release(self.failure)
        if self.failure is not None and not failed:
            raise self.failure

    def _finish(self, error: BaseException | None) -> None:
        if error is not None:
            self.event(self._last_t, "log_aborted", f"{type(error).__name__}: {error}")
        self._writer.add_metadata("run_end", {
            "frames_logged": str(self.frames_logged),
            "frames_tx": str(self.frames_tx),
            "frames_rx": str(self.frames_rx),
            "records_logged": str(self.records_logged),
            "clean": "false" if error is not None else "true",
            "error": "" if error is None else f"{type(error).__name__}: {error}",
        })
        self._writer.finish()
        self._stream.flush()

    def _release(self, failure: LogError | None) -> None:
        """Close the file; after a failed write, cut it back to its last whole record first."""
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
