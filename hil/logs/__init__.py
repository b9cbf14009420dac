"""Run logs: the MCAP writer and reader, the report digest the writer attaches, the logging observer of the run loop, exports through
python-can's writers, python-can's reader and writer for .mcap (its log plugins), and the live
view (the run's channels over the Foxglove WebSocket protocol)."""

from ._canio import McapReader, McapWriter
from ._channels import Buses, logical_channel
from ._export import (
    FORMATS,
    SUFFIXES,
    AscWriter,
    ExportFormat,
    SavvyCanWriter,
    TeeWriter,
    export_frames,
    export_log,
    format_of,
    iter_messages,
    log_messages,
)
from ._mcap import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_COMPRESSION,
    REALTIME_OPTIONS,
    TOPIC_DECODED_PREFIX,
    TOPIC_ECU_STATUS,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_LABELS,
    TOPIC_LOG,
    TOPIC_LEDGER,
    TOPIC_PACING,
    TOPIC_TRUTH,
    RunLogger,
    json_safe,
)
from ._cdr import Field, Layout, parse_layout
from ._digest import (
    BINS,
    DECODED_FIELDS,
    DIGEST_ATTACHMENT,
    DIGEST_VERSION,
    ECU_KEYS,
    FRAME_FIELDS,
    LEDGER_KEYS,
    ONSETS_KEPT,
    RAW_LIMIT,
    TRUTH_KEYS,
    TRUTH_TRACE,
    CycleStats,
    Digest,
    DigestError,
    RegenWindow,
    Trace,
    Window,
    columns_of,
    ecu_frame_rows,
    ecu_rows,
    regen,
    truth_rows,
)
from ._digest import TOPICS as DIGEST_TOPICS
from ._read import LogReadError, LogValidationError, RunLog, columns, open_log, validate

__all__ = [
    "McapReader", "McapWriter", "Buses", "logical_channel",
    "FORMATS", "SUFFIXES", "AscWriter", "ExportFormat", "SavvyCanWriter", "TeeWriter", "export_frames",
    "export_log", "format_of", "iter_messages", "log_messages",
    "DEFAULT_CHUNK_SIZE", "DEFAULT_COMPRESSION", "REALTIME_OPTIONS", "RunLogger", "json_safe",
    "TOPIC_DECODED_PREFIX", "TOPIC_ECU_STATUS", "TOPIC_EVENTS", "TOPIC_FRAMES", "TOPIC_LEDGER", "TOPIC_PACING",
    "TOPIC_TRUTH", "TOPIC_LABELS", "TOPIC_LOG", "LogObserver", "LOG_LEVELS", "new_log_path",
    "Field", "Layout", "parse_layout",
    "BINS", "DECODED_FIELDS", "DIGEST_ATTACHMENT", "DIGEST_TOPICS", "DIGEST_VERSION", "ECU_KEYS", "FRAME_FIELDS",
    "LEDGER_KEYS", "ONSETS_KEPT", "RAW_LIMIT", "TRUTH_KEYS", "TRUTH_TRACE", "CycleStats", "Digest", "DigestError", "RegenWindow",
    "Trace", "Window", "columns_of", "ecu_frame_rows", "ecu_rows", "regen", "truth_rows",
    "LogReadError", "LogValidationError", "RunLog", "columns", "open_log", "validate",
    "LIVE_ENCODINGS", "LIVE_HOST", "LIVE_PORT", "LIVE_SUBPROTOCOL", "LiveChannel", "LiveView", "WallClockHold",
]

_OBSERVER = ("LogObserver", "LOG_LEVELS", "new_log_path")
_LIVE = ("LIVE_ENCODINGS", "LIVE_HOST", "LIVE_PORT", "LIVE_SUBPROTOCOL", "LiveChannel", "LiveView", "WallClockHold")


def __getattr__(name: str) -> object:
    # The observer and the live view are imported on first use: python-can imports this package
    # for its .mcap plugin whenever a program opens any log, and the live view brings in
    # hil.driver (numba, the plant) and foxglove, half a second that a reader does not need.
    if name in _OBSERVER:
        from . import _observer

        return getattr(_observer, name)
    if name in _LIVE:
        from . import _live

        return getattr(_live, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
