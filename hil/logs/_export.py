"""Export the CAN frames of a run log through python-can's writers (and SavvyCAN's CSV).

    hil export logs/run.mcap --format candump --out logs/run.log    # asc, blf, csv, savvycan

Every logged frame becomes a can.Message handed to a writer: can.CanutilsLogWriter (candump -L,
for can-utils and cantools), an ASC writer (python-can's, dated by the run: AscWriter),
can.BLFWriter (Vector), can.CSVWriter (python-can's own CSV) or SavvyCanWriter (SavvyCAN's
"GVRET" CSV). What each format keeps is in docs/logs.md.

Each bus is one channel in every export: its logical name (hil.logs.logical_channel) where the
format names interfaces (candump), its number where it numbers them (ASC and BLF channel
index + 1, SavvyCAN's Bus column the index). Frame times are Unix times; a log whose frames
count from 0 (format 1: the run's clock) is placed at its creation time (FrameNamer).

TeeWriter feeds the same writers while a run is logging (`--also candump`).
"""

from __future__ import annotations

import datetime as _dt
import math
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import can
from can.io.generic import TextIOMessageWriter

from hil.errors import LogError, LogReadError

from ._channels import Buses, log_buses
from ._mcap import RunLogger, log_error
from ._read import RunLog, open_log

EPOCH_MIN = 1e9  # s (2001-09-09): a frame time below it counts from the run's start, not 1970


def time_origin(metadata: Mapping[str, Mapping[str, str]], first_timestamp: float) -> float:
    """What to add to a log's frame times to make them Unix times: 0 when they are already
    (the first is >= 1e9 s), else the log's creation time (its sbw_hil_log record; format-1
    logs count from the run's start, within a second of it). 0 for a log without that record."""
    if first_timestamp >= EPOCH_MIN:
        return 0.0
    created = metadata.get("sbw_hil_log", {}).get("created_utc")
    if not created:
        return 0.0
    try:
        return _dt.datetime.fromisoformat(created).timestamp()
    except ValueError:
        raise LogReadError(f"sbw_hil_log.created_utc {created!r}: not an ISO 8601 time") from None


class FrameNamer:
    """A log's frames as its exports show them: (Unix time, bus index, logical name) of a frame
    from its logged time and channel. The same for `hil export` and for TeeWriter's live files."""

    def __init__(self, metadata: Mapping[str, Mapping[str, str]]) -> None:
        self.metadata = metadata
        self.buses: Buses = log_buses(metadata)
        self.origin: float | None = None

    def __call__(self, t: float, channel: object) -> tuple[float, int, str]:
        if self.origin is None:
            self.origin = time_origin(self.metadata, t)
        index, name = self.buses.bus(channel)
        return t + self.origin, index, name


class AscWriter(can.ASCWriter):
    """python-can's ASCWriter, dated by the frames instead of the export's wall clock: the
    header's `date` and the `Begin Triggerblock` line both carry the first frame's time to the
    ms (local time, python-can's English 24-hour form with 3 ms digits, which asc2log and
    python-can's reader parse), and frame times count from that ms, so a reader that adds them
    to the date (asc2log, ASCReader(relative_timestamp=False)) gets each frame's own time to the
    us. The header is written with the first frame (or at stop(): then dated by the wall clock)."""

    def __init__(self, file: Any, channel: int = 1, **kwargs: Any) -> None:
        if kwargs.get("append", False):
            raise ValueError("ASC files cannot be appended to")
        TextIOMessageWriter.__init__(self, file, mode="w")  # not ASCWriter's: it writes a dated header
        self.channel = channel
        self.header_written = False
        self.last_timestamp = self.started = 0.0

    def _write_header(self, t: float) -> None:
        ms = math.floor(t * 1000)
        # the ms in 3 digits: python-can writes 5 ms as ".5", which its own reader takes for 500 ms
        date = _dt.datetime.fromtimestamp(ms // 1000).strftime(f"%a %b %d %H:%M:%S.{ms % 1000:03d} %Y")
        self.file.write(f"date {date}\nbase hex  timestamps absolute\ninternal events logged\n"
                        f"Begin Triggerblock {date}\n")
        self.header_written = True
        self.started = self.last_timestamp = ms / 1000
        super().log_event("Start of measurement", self.started)

    def log_event(self, message: str, timestamp: float | None = None) -> None:
        if not self.header_written:
            self._write_header(timestamp or 0.0)
        super().log_event(message, timestamp)

    def stop(self) -> None:
        if not self.file.closed and not self.header_written:
            self._write_header(time.time())
        super().stop()


class SavvyCanWriter(TextIOMessageWriter):
    """SavvyCAN's own CSV ("GVRET Logs", version 2, as SavvyCAN's FrameFileIO saves it):

        Time Stamp,ID,Extended,Dir,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8
        1797509764000123,00000100,false,Tx,0,8,22,00,B1,04,00,00,00,00,

    time in integer us, the ID as 8 hex digits, Bus the message's channel when it is an int
    (the bus index) else 0, the data bytes in hex padded with 00 to 8, every field followed by a
    comma. The format has no remote, error or CAN FD frames (SavvyCAN reads at most 8 bytes):
    such frames are left out and counted in `left_out` (an FD frame of <= 8 bytes is written,
    without its FD flag)."""

    HEADER = "Time Stamp,ID,Extended,Dir,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8\n"

    def __init__(self, file: Any, **kwargs: Any) -> None:
        if kwargs.get("append", False):
            raise ValueError("SavvyCAN files cannot be appended to")
        super().__init__(file, mode="w")
        self.left_out = 0
        self.file.write(self.HEADER)

    def on_message_received(self, msg: can.Message) -> None:
        n = len(msg.data)
        if msg.is_remote_frame or msg.is_error_frame or n > 8:
            self.left_out += 1
            return
        bus = msg.channel if isinstance(msg.channel, int) else 0
        data = "".join(f"{b:02X}," for b in msg.data) + "00," * (8 - n)
        self.file.write(f"{round(msg.timestamp * 1e6)},{msg.arbitration_id:08X},"
                        f"{'true' if msg.is_extended_id else 'false'},{'Rx' if msg.is_rx else 'Tx'},"
                        f"{bus},{n},{data}\n")


@dataclass(frozen=True)
class ExportFormat:
    writer: type[can.io.generic.MessageWriter]
    suffix: str
    numbered: bool  # the format numbers its channels: a message's channel is the bus index


FORMATS: Mapping[str, ExportFormat] = {
    "candump": ExportFormat(can.CanutilsLogWriter, ".log", False),
    "asc": ExportFormat(AscWriter, ".asc", True),
    "blf": ExportFormat(can.BLFWriter, ".blf", True),
    "csv": ExportFormat(can.CSVWriter, ".csv", False),  # python-can's CSV: no channel column
    "savvycan": ExportFormat(SavvyCanWriter, ".savvycan.csv", True),
}
SUFFIXES = {name: f.suffix for name, f in FORMATS.items()}


def format_of(path: str | Path) -> str | None:
    """The format a file name asks for by its suffix (the longest that fits), else None."""
    name = Path(path).name.lower()
    fits = [(len(f.suffix), n) for n, f in FORMATS.items() if name.endswith(f.suffix)]
    return max(fits)[1] if fits else None


def _format(fmt: str) -> ExportFormat:
    try:
        return FORMATS[fmt]
    except KeyError:
        raise ValueError(f"format {fmt!r}: use one of {', '.join(FORMATS)}") from None


def to_message(frame: Mapping[str, Any], channel: object, timestamp: float) -> can.Message:
    """A /can/frames record -> can.Message on `channel` at `timestamp` (FrameNamer's)."""
    return can.Message(
        timestamp=timestamp,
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


def named_messages(frames: Iterable[Mapping[str, Any]], metadata: Mapping[str, Mapping[str, str]]
                   ) -> Iterator[tuple[can.Message, int]]:
    """(message, bus index) per frame record: the message's channel is its bus's logical name,
    its timestamp a Unix time (FrameNamer)."""
    namer = FrameNamer(metadata)
    for rec in frames:
        t, index, name = namer(float(rec["timestamp"]), rec["channel"])
        yield to_message(rec, name, t), index


def log_messages(log: RunLog) -> Iterator[can.Message]:
    """The frames of an open run log as can.Message, as every export sees them: one logical
    channel name per bus, Unix times, is_rx from the logged direction."""
    for msg, _ in named_messages(log.iter_frames(), log.metadata):
        yield msg


def iter_messages(path: str | Path) -> Iterator[can.Message]:
    """The frames of the run log at `path` as can.Message objects (log_messages)."""
    yield from log_messages(open_log(path))


@dataclass(frozen=True)
class ExportResult:
    frames: int  # written
    out: Path
    backwards: int  # frames whose timestamp is below the previous one: asc/candump/blf writers
    #                 replace such a timestamp by the previous one
    left_out: int = 0  # frames the format cannot hold (savvycan: remote, error, FD > 8 bytes)


def export_frames(frames: Iterable[Mapping[str, Any]], fmt: str, out: str | Path,
                  metadata: Mapping[str, Mapping[str, str]] | None = None) -> ExportResult:
    """Write frame records (RunLog.iter_frames(), or any such dicts) in format fmt; metadata:
    the log's (RunLog.metadata), which names its buses and dates its frames (FrameNamer)."""
    spec = _format(fmt)
    n = backwards = 0
    last = float("-inf")
    writer = spec.writer(str(out))
    try:
        for msg, index in named_messages(frames, metadata or {}):
            if msg.timestamp < last:
                backwards += 1
            last = max(last, msg.timestamp)
            if spec.numbered:
                msg.channel = index
            writer.on_message_received(msg)
            n += 1
    finally:
        writer.stop()
    left_out = getattr(writer, "left_out", 0)
    return ExportResult(n - left_out, Path(out), backwards, left_out)


def export_log(path: str | Path, fmt: str, out: str | Path) -> ExportResult:
    """Every frame of the run log at `path` (closed or cut short by a kill) into `out` in
    format fmt (FORMATS). Streams chunk by chunk."""
    log = open_log(path)
    return export_frames(log.iter_frames(), fmt, out, log.metadata)


@dataclass(frozen=True)
class _Output:
    path: Path
    writer: can.io.generic.MessageWriter
    numbered: bool


class TeeWriter:
    """A RunLogger whose frames also go, as they are logged, to export writers:

        with TeeWriter(RunLogger(path, metadata=...), {"candump": path.with_suffix(".log")}) as log:
            log.frame(t, 0x100, data, "tx", "vcan0")   # MCAP and candump
            log.truth(t, plant.truth())                # anything else: the RunLogger's method

    Each file is what `export_log` makes of the finished log: the same bus names and times (the
    log's metadata, read back from its file at the start, names and dates them: FrameNamer).
    The text files are flushed whenever the RunLogger writes a chunk, so a kill loses about as
    much of them as of the MCAP log (BLF keeps its own 128 KiB container buffer).

    A file that cannot be written raises one LogError naming it, as the RunLogger does; close()
    after that closes everything and raises nothing more."""

    def __init__(self, logger: RunLogger, outputs: Mapping[str, str | Path]) -> None:
        self.logger = logger
        self.outputs: list[_Output] = []
        self.failure: LogError | None = None  # the first file that failed
        self._flushes = logger.flush_count
        # the metadata is on disk before the first record (RunLogger); it names the buses
        self._namer = FrameNamer(open_log(logger.path).metadata)
        for fmt, out in outputs.items():
            spec = _format(fmt)
            try:
                self.outputs.append(_Output(Path(out), spec.writer(str(out)), spec.numbered))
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
        # the channel as the logger records it (RunLogger.frame_message's default for None)
        ts, index, name = self._namer(float(t), str(channel))
        msg = can.Message(
            timestamp=ts, arbitration_id=arbitration_id, is_extended_id=is_extended,
            is_remote_frame=is_rtr, is_error_frame=is_error, is_fd=is_fd,
            dlc=len(data) if dlc is None else dlc, data=bytes(data),
            channel=name, is_rx=direction == "rx", check=False,
        )
        for out in self.outputs:
            msg.channel = index if out.numbered else name
            try:
                out.writer.on_message_received(msg)
            except OSError as e:
                raise self._fail(out.path, e) from None
        if self.logger.flush_count != self._flushes:
            self._flushes = self.logger.flush_count
            self._flush_files()

    frame_message = RunLogger.frame_message  # the same Message -> frame() mapping

    def _flush_files(self) -> None:
        for out in self.outputs:
            f = getattr(out.writer, "file", None)
            if f is not None and not f.closed and not isinstance(out.writer, can.BLFWriter):
                try:
                    f.flush()
                except OSError as e:
                    raise self._fail(out.path, e) from None

    def flush(self) -> None:
        self.logger.flush()
        self._flush_files()

    def close(self, error: BaseException | None = None) -> None:
        """Close the MCAP log and the export files: all of them, whatever fails. The first
        failure is raised, unless one was raised before (then the files are closed quietly)."""
        failed = self.failure is not None or self.logger.failure_raised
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
        for out in self.outputs:
            try:
                out.writer.stop()
            except OSError as e:  # a buffered write that did not fit
                first = first or self._fail(out.path, e)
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
