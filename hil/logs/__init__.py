"""Run logs: the MCAP writer and reader, the logging observer of the run loop, and exports
through python-can's writers (one logical channel per bus)."""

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
    TOPIC_LEDGER,
    TOPIC_PACING,
    TOPIC_TRUTH,
    RunLogger,
    json_safe,
)
from ._observer import LogObserver, new_log_path
from ._read import LogReadError, LogValidationError, RunLog, columns, open_log, validate

__all__ = [
    "Buses", "logical_channel",
    "FORMATS", "SUFFIXES", "AscWriter", "ExportFormat", "SavvyCanWriter", "TeeWriter", "export_frames",
    "export_log", "format_of", "iter_messages", "log_messages",
    "DEFAULT_CHUNK_SIZE", "DEFAULT_COMPRESSION", "REALTIME_OPTIONS", "RunLogger", "json_safe",
    "TOPIC_DECODED_PREFIX", "TOPIC_ECU_STATUS", "TOPIC_EVENTS", "TOPIC_FRAMES", "TOPIC_LEDGER", "TOPIC_PACING",
    "TOPIC_TRUTH", "LogObserver", "new_log_path",
    "LogReadError", "LogValidationError", "RunLog", "columns", "open_log", "validate",
]
