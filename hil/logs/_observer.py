"""The logging observer: a run's frames, decoded signals, truth, ledger and ECU status into its
MCAP log as the run goes (hil.driver's run loop calls it), and the log's file name."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Any, Mapping

import can

from hil.contract import EXTENDED_KEY, Contract
from hil.driver import Observer, RunClock
from hil.errors import LogError

from ._export import SUFFIXES, TeeWriter
from ._mcap import REALTIME_OPTIONS, RunLogger

LEDGER_EVERY_S = 0.01  # s of run time between /ledger (and /ecu/status) records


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


class LogObserver(Observer):
    """Writes what the run loop shows it into a RunLogger (and, with `also`, the same frames
    through python-can's writers next to it). The caller closes it with close() once the run's
    verdict is logged; `logger.event` takes the events other observers emit."""

    def __init__(self, path: Path, *, metadata: Mapping[str, Any], attachments: Mapping[str, bytes],
                 contract: Contract, clock: RunClock, also: tuple[str, ...] = (), decoded: bool = True) -> None:
        # realtime: smaller chunks, written in idle() in the tick's slack
        self.logger = RunLogger(path, metadata=metadata, attachments=attachments, contract=contract,
                                **({} if clock.lockstep else REALTIME_OPTIONS))
        self.path = path
        try:
            self.tee = TeeWriter(self.logger, {f: path.with_suffix(SUFFIXES[f]) for f in also}) if also else None
        except BaseException:
            self.logger.close()
            raise
        self.clock = clock
        self.decoded = decoded
        self._frames = self.tee or self.logger
        self._decoders = {m.key: (m.name, m.dlc, m.protection.crc_ok) for m in contract.messages}
        self._codecs: dict[str, Any] = {}
        self._node: Any = None
        self._every = 1

    def on_start(self, node: Any, ecu: Any = None) -> None:
        self._node = node
        self._codecs = node.codec.messages
        self._every = max(1, int(round(LEDGER_EVERY_S / node.period)))

    def on_frame(self, direction: str, msg: can.Message) -> None:
        t = self.clock.frame_time(msg)
        self._frames.frame_message(msg, direction=direction, t=t)
        if self.decoded:
            d = self._decoders.get(msg.arbitration_id | EXTENDED_KEY if msg.is_extended_id else msg.arbitration_id)
            if d is not None and len(msg.data) == d[1]:
                self.logger.decoded(t, d[0], self._codecs[d[0]].decode_values(msg.data),
                                    "OK" if d[2](msg.data) else "WRONGCRC", direction)

    def after_period(self, node: Any) -> None:
        t, logger = node.t, self.logger
        logger.truth(t, node.plant.truth())
        if node.k % self._every == 0:
            logger.ledger(t, node.plant.ledger())
            if node.ecu_status:
                logger.ecu_status(t, dict(node.ecu_status))
        if not self.clock.lockstep:
            logger.idle()

    def close(self, error: BaseException | None = None) -> None:
        """Close the MCAP log and the python-can files (error: marks the log not clean). Raises
        LogError only for a write that fails here, never a second time."""
        self._frames.close(error)
