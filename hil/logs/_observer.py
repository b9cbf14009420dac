"""The logging observer: a run's frames, decoded signals, truth, ledger and ECU status into its
MCAP log as the run goes (hil.driver's run loop calls it), and the log's file name."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Any, Mapping

import can

from hil.contract import Contract
from hil.driver import Observer, RunClock
from hil.errors import LogError
from plant_rt.plant import RECORD, ledger_columns, truth_columns

from ._export import SUFFIXES, TeeWriter
from ._mcap import REALTIME_OPTIONS, RunLogger

TRUTH_EVERY_S = 0.01  # s of run time between /plant/truth (and /ecu/status) records, level default
LEDGER_EVERY_S = 0.05  # s between /plant/ledger records (cumulative energies: smooth; the final one exact)


NAME_MAX = 255  # bytes in a file name (ext4, xfs, btrfs, tmpfs)
PATH_MAX = 4096  # bytes in a path, its terminating NUL included (Linux)
# What follows the stem in a log's name or a name made from it: "-YYYYmmdd-HHMMSS", "-N" for a
# second log in the same second, and the longest suffix (`hil report`'s "<name>-report/"; ".mcap"
# is shorter)
_TAIL = len("-20260101-120000-99999-report")
_HASH = 10  # hex digits of the full stem's sha256 that end a shortened stem


def new_log_path(log_dir: Path, stem: str) -> Path:
    """log_dir/stem-<local time>.mcap, with -1, -2 ... when that exists; creates log_dir. A stem too
    long for a file name (or for PATH_MAX under log_dir) keeps a readable prefix and ends with a
    hash of the whole stem: the same stem gives the same name, two stems never share one."""
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise LogError(f"log folder {log_dir}: {e.strerror or e}") from None
    room = min(NAME_MAX, PATH_MAX - 2 - len(os.fsencode(os.path.abspath(log_dir)))) - _TAIL
    stem = _fit(stem, room, log_dir)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = log_dir / f"{stem}-{stamp}.mcap"
    i = 1
    while path.exists():
        path = log_dir / f"{stem}-{stamp}-{i}.mcap"
        i += 1
    return path


def _fit(stem: str, room: int, log_dir: Path) -> str:
    """stem if it fits in `room` bytes, else its first bytes, "-" and the hash of all of it."""
    raw = os.fsencode(stem)
    if len(raw) <= room:
        return stem
    if room < _HASH + 2:
        raise LogError(f"log folder {log_dir}: too deep for a log file name (a path has at most "
                       f"{PATH_MAX - 1} bytes)")
    digest = hashlib.sha256(raw).hexdigest()[:_HASH]
    return f"{raw[:room - _HASH - 1].decode(errors='ignore')}-{digest}"


def _ledger_of_records(records: Any) -> dict[str, Any]:
    return ledger_columns(records["lg"])


LOG_LEVELS = ("frames", "default", "full")  # what a run logs besides frames and events: docs/logs.md


class LogObserver(Observer):
    """Writes what the run loop shows it into a RunLogger (and, with `also`, the same frames
    through python-can's writers next to it). The caller closes it with close() once the run's
    verdict is logged; `logger.event` takes the events other observers emit.

    level: "frames" (frames, ledger, events), "default" (and the decoded signals of every frame,
    the plant truth every TRUTH_EVERY_S, the ECU's internals, the labels at every change) or
    "full" (the truth every period). bus: the python-can channel the frames travel on (the log
    names it by logical_channel); fd: it may carry CAN FD frames (else the log's frame records
    hold 8 data bytes, not 64). path None: no file (a live view only)."""

    def __init__(self, path: Path | None, *, metadata: Mapping[str, Any], attachments: Mapping[str, bytes],
                 contract: Contract, clock: RunClock, also: tuple[str, ...] = (), decoded: bool = True,
                 level: str = "default", bus: object = None, live: Any = None, fd: bool = True) -> None:
        if level not in LOG_LEVELS:
            raise ValueError(f"log level {level!r}: use one of {', '.join(LOG_LEVELS)}")
        # the UTC instant of t = 0: the run's start (lockstep), the realtime clock's origin
        epoch = round(clock.clock0 * 1e9) if not clock.lockstep else time.time_ns()
        # realtime: smaller chunks, built in idle() in the tick's slack
        # lockstep: the chunks compressed and written on a thread beside the loop
        self.logger = RunLogger(path, metadata=metadata, attachments=attachments, contract=contract,
                                epoch_ns=epoch, decode_frames=decoded and level != "frames", live=live,
                                frame_width=64 if fd else 8,
                                **({"write_thread": True} if clock.lockstep else REALTIME_OPTIONS))
        self.path = path
        try:
            self.tee = TeeWriter(self.logger, {f: path.with_suffix(SUFFIXES[f]) for f in also}) \
                if also and path is not None else None
        except BaseException:
            self.logger.close()
            raise
        self.clock = clock
        self.level = level
        self.bus = bus
        self._frames = self.tee or self.logger
        if self.tee is None:  # no python-can files alongside: the frame hook packs into the batch
            self.on_frame = self.logger.frame_appender(bus, clock.frame_time)  # type: ignore[method-assign]
        self._node: Any = None
        self._every = 1
        self._truth_every = 1
        self._labels = b""  # the plant's labels_key() at the last /plant/labels record
        self._truth: Any = None
        self._idle = not clock.lockstep or live is not None

    def on_start(self, node: Any, ecu: Any = None) -> None:
        self._node = node
        self._every = max(1, int(round(TRUTH_EVERY_S / node.period)))
        self._ledger_every = max(1, int(round(LEDGER_EVERY_S / node.period)))
        self._truth_every = 1 if self.level == "full" else self._every
        # the truth and the ledger as the plant's raw records, computed a chunk at a time
        plant = node.plant
        self._record, self._labels_key = plant.record, plant.labels_key
        first = plant.record()
        self._ledger = self.logger.ledger_recorder(first, _ledger_of_records, RECORD)
        if self.level != "frames":
            self._truth = self.logger.truth_recorder(first, truth_columns, RECORD)

    def on_frame(self, direction: str, msg: can.Message) -> None:
        m = msg  # with python-can files alongside (without: the logger's appender, bound in __init__)
        self._frames.frame(self.clock.frame_time(m), m.arbitration_id, m.data, direction, self.bus,
                           is_extended=m.is_extended_id, is_fd=m.is_fd, is_error=m.is_error_frame,
                           is_rtr=m.is_remote_frame, dlc=m.dlc)

    def after_period(self, node: Any) -> None:
        t, logger, k = node.t, self.logger, node.k
        record = None  # the plant's record of this period, taken once for the truth and the ledger
        if self.level != "frames":
            key = self._labels_key()
            if key != self._labels:  # a change: the logger's /plant/labels record
                self._labels = key
                logger.labels(t, *node.plant.labels())
            if k % self._truth_every == 0:
                record = self._record()
                self._truth(t, record)
        if k % self._ledger_every == 0:
            self._ledger(t, record or self._record())
        if k % self._every == 0 and node.ecu_status and self.level != "frames":
            logger.ecu_status(t, dict(node.ecu_status))
        if self._idle:  # realtime: chunks in the slack; a live view: its messages every ~50 ms
            logger.idle()

    def close(self, error: BaseException | None = None) -> None:
        """Close the MCAP log and the python-can files (error: marks the log not clean). Raises
        LogError only for a write that fails here, never a second time."""
        self._frames.close(error)
