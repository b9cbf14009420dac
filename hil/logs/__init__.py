"""Run logs: the MCAP writer and reader, the logging observer of the run loop, exports through
python-can's writers, and the live view (the run's channels over the Foxglove WebSocket protocol)."""

from ._export import FORMATS, SUFFIXES, TeeWriter, export_frames, export_log, iter_messages
from ._live import LIVE_ENCODINGS, LIVE_HOST, LIVE_PORT, LIVE_SUBPROTOCOL, LiveChannel, LiveView, WallClockHold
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
    logical_bus_name,
)
from ._cdr import Field, Layout, parse_layout
from ._observer import LOG_LEVELS, LogObserver, new_log_path
from ._read import LogReadError, LogValidationError, RunLog, columns, open_log, validate

__all__ = [
    "FORMATS", "SUFFIXES", "TeeWriter", "export_frames", "export_log", "iter_messages",
    "DEFAULT_CHUNK_SIZE", "DEFAULT_COMPRESSION", "REALTIME_OPTIONS", "RunLogger", "json_safe",
    "TOPIC_DECODED_PREFIX", "TOPIC_ECU_STATUS", "TOPIC_EVENTS", "TOPIC_FRAMES", "TOPIC_LEDGER", "TOPIC_PACING",
    "TOPIC_TRUTH", "TOPIC_LABELS", "TOPIC_LOG", "LogObserver", "LOG_LEVELS", "new_log_path", "logical_bus_name",
    "Field", "Layout", "parse_layout",
    "LogReadError", "LogValidationError", "RunLog", "columns", "open_log", "validate",
    "LIVE_ENCODINGS", "LIVE_HOST", "LIVE_PORT", "LIVE_SUBPROTOCOL", "LiveChannel", "LiveView", "WallClockHold",
]
