"""Export the CAN frames of a run log through python-can's own writers.

    hil export logs/run.mcap --format candump --out logs/run.log    # or asc / blf / csv

Every logged frame becomes a can.Message (timestamp, channel, direction as is_rx, id, flags,
dlc, data) handed to can.CanutilsLogWriter, can.ASCWriter, can.BLFWriter or can.CSVWriter: the
candump -L, Vector ASC/BLF and python-can CSV formats that can-utils, cantools, SavvyCAN and
CANalyzer/CANoe work with. What each format keeps is in docs/logs.md.

TeeWriter feeds the same python-can writers while a run is logging (`--also candump`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import can

from hil.errors import LogError

from ._mcap import RunLogger, log_error
from ._read import open_log

FORMATS: Mapping[str, type[can.io.generic.MessageWriter]] = {
    "candump": can.CanutilsLogWriter,
    "asc": can.ASCWriter,
    "blf": can.BLFWriter,
    "csv": can.CSVWriter,
}
SUFFIXES = {"candump": ".log", "asc": ".asc", "blf": ".blf", "csv": ".csv"}


def make_writer(fmt: str, out: str | Path) -> can.io.generic.MessageWriter:
    """The python-can writer for a format name (candump, asc, blf, csv)."""
    try:
        cls = FORMATS[fmt]
    except KeyError:
        raise ValueError(f"format {fmt!r}: use one of {', '.join(FORMATS)}") from None
    return cls(str(out))


def to_message(frame: Mapping[str, Any]) -> can.Message:
    """A /can/frames record -> can.Message. A channel name that is a number becomes an int
    (python-can's convention for numbered channels)."""
    channel: Any = frame["channel"]
    if isinstance(channel, str) and channel.isdigit():
        channel = int(channel)
    return can.Message(
        timestamp=float(frame["timestamp"]),
        arbitration_id=int(frame["id"]),
        is_extended_id=bool(frame["is_extended"]),
        is_remote_frame=bool(frame["is_rtr"]),
        is_error_frame=bool(frame["is_error"]),
        is_fd=bool(frame["is_fd"]),
        dlc=int(frame["dlc"]),
        data=bytes(frame["data"]),
        channel=channel,
        is_rx=frame["direction"] == "rx",
        check=False,  # write what was logged, even a malformed frame
    )


@dataclass(frozen=True)
class ExportResult:
    frames: int
    out: Path
    backwards: int  # frames whose timestamp is below the previous one: asc/candump/blf writers
    #                 replace such a timestamp by the previous one


def export_frames(frames: Iterable[Mapping[str, Any]], fmt: str, out: str | Path) -> ExportResult:
    """Write frame records (RunLog.iter_frames(), or any such dicts) with a python-can writer."""
    n = backwards = 0
    last = float("-inf")
    writer = make_writer(fmt, out)
    try:
        for rec in frames:
            msg = to_message(rec)
            if msg.timestamp < last:
                backwards += 1
            last = max(last, msg.timestamp)
            writer.on_message_received(msg)
            n += 1
    finally:
        writer.stop()
    return ExportResult(n, Path(out), backwards)


def export_log(path: str | Path, fmt: str, out: str | Path) -> ExportResult:
    """Every frame of the run log at `path` (closed or cut short by a kill) into `out` in
    format fmt: "candump" (candump -L .log), "asc", "blf" or "csv". Streams chunk by chunk."""
    return export_frames(open_log(path).iter_frames(), fmt, out)


class TeeWriter:
    """A RunLogger whose frames also go, as they are logged, to python-can writers:

        with TeeWriter(RunLogger(path, metadata=...), {"candump": path.with_suffix(".log")}) as log:
            log.frame(t, 0x100, data, "tx", "vcan0")   # MCAP and candump
            log.truth(t, plant.truth())                # anything else: the RunLogger's method

    The text files are flushed whenever the RunLogger writes a chunk, so a kill loses about as
    much of them as of the MCAP log (BLF keeps its own 128 KiB container buffer).

    A file that cannot be written raises one LogError naming it, as the RunLogger does; close()
    after that closes everything and raises nothing more."""

    def __init__(self, logger: RunLogger, outputs: Mapping[str, str | Path]) -> None:
        self.logger = logger
        self.outputs = list(outputs.values())
        self.writers: list[can.io.generic.MessageWriter] = []
        self.failure: LogError | None = None  # the first python-can file that failed
        self._flushes = logger.flush_count
        for fmt, out in outputs.items():
            try:
                self.writers.append(make_writer(fmt, out))
            except OSError as e:
                self._stop_writers()
                raise log_error(out, e) from None

    def _fail(self, out: object, e: OSError) -> LogError:
        err = log_error(out, e)
        if self.failure is None:
            self.failure = err
        return err

    def frame(self, t: float, arbitration_id: int, data: bytes | bytearray | list[int],
              direction: str = "rx", channel: object = "can0", *, is_extended: bool = False,
              is_fd: bool = False, is_error: bool = False, is_rtr: bool = False,
              dlc: int | None = None) -> None:
        if self.failure is not None:
            raise self.failure
        self.logger.frame(t, arbitration_id, data, direction, channel, is_extended=is_extended,
                          is_fd=is_fd, is_error=is_error, is_rtr=is_rtr, dlc=dlc)
        msg = can.Message(
            timestamp=float(t), arbitration_id=arbitration_id, is_extended_id=is_extended,
            is_remote_frame=is_rtr, is_error_frame=is_error, is_fd=is_fd,
            dlc=len(data) if dlc is None else dlc, data=bytes(data),
            channel=channel, is_rx=direction == "rx", check=False,
        )
        for out, w in zip(self.outputs, self.writers):
            try:
                w.on_message_received(msg)
            except OSError as e:
                raise self._fail(out, e) from None
        if self.logger.flush_count != self._flushes:
            self._flushes = self.logger.flush_count
            self._flush_files()

    frame_message = RunLogger.frame_message  # the same Message -> frame() mapping

    def _flush_files(self) -> None:
        for out, w in zip(self.outputs, self.writers):
            f = getattr(w, "file", None)
            if f is not None and not f.closed and not isinstance(w, can.BLFWriter):
                try:
                    f.flush()
                except OSError as e:
                    raise self._fail(out, e) from None

    def flush(self) -> None:
        self.logger.flush()
        self._flush_files()

    def close(self, error: BaseException | None = None) -> None:
        """Close the MCAP log and the python-can files: all of them, whatever fails. The first
        failure is raised, unless one was raised before (then the files are closed quietly)."""
        failed = self.failure is not None or self.logger.failure is not None
        first: LogError | None = None
        try:
            self.logger.close(error)
        except LogError as e:
            first = e
        finally:
            stopped = self._stop_writers()
        first = first or stopped
        if first is not None and not failed:
            raise first

    def _stop_writers(self) -> LogError | None:
        first = None
        for out, w in zip(self.outputs, self.writers):
            try:
                w.stop()
            except OSError as e:  # a buffered write that did not fit
                first = first or self._fail(out, e)
        return first

    def __getattr__(self, name: str) -> Any:
        # everything but frames (truth, ledger, event, frames_logged ...) is the RunLogger's
        if name == "logger":  # not set yet (__init__ failed): no recursion
            raise AttributeError(name)
        return getattr(self.logger, name)

    def __enter__(self) -> TeeWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(exc)


def iter_messages(path: str | Path) -> Iterator[can.Message]:
    """The log's frames as can.Message objects (e.g. to replay them on a bus)."""
    for rec in open_log(path).iter_frames():
        yield to_message(rec)
