"""Run logs: the MCAP writer and reader, and exports through python-can's writers."""

from ._export import FORMATS, SUFFIXES, TeeWriter, export_frames, export_log, iter_messages
from ._mcap import DEFAULT_CHUNK_SIZE, DEFAULT_COMPRESSION, REALTIME_OPTIONS, RunLogger
from ._read import LogReadError, LogValidationError, RunLog, columns, open_log, validate

__all__ = [
    "FORMATS", "SUFFIXES", "TeeWriter", "export_frames", "export_log", "iter_messages",
    "DEFAULT_CHUNK_SIZE", "DEFAULT_COMPRESSION", "REALTIME_OPTIONS", "RunLogger",
    "LogReadError", "LogValidationError", "RunLog", "columns", "open_log", "validate",
]
