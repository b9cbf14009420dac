"""python-can's log I/O for .mcap run logs: a reader and a writer that python-can finds through
its entry points (pyproject.toml: can.io.message_reader / can.io.message_writer, ".mcap"), so

    python -m can.logger -i socketcan -c can0 -f bench.mcap     # record any bus into a run log
    python -m can.player logs/run.mcap -i socketcan -c can0      # replay a harness run onto a bus
    for msg in can.LogReader("logs/run.mcap"): ...

work like python-can's own formats. The reader yields a log's frames as every export shows them
(hil.logs.log_messages: one logical channel per bus, Unix times, is_rx from the direction); the
writer records received messages into a RunLogger, frames only.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
from can.io.generic import MessageReader, MessageWriter

from ._export import log_messages
from ._mcap import RunLogger
from ._read import open_log

_log = logging.getLogger("hil.logs")


def _path(file: Any, what: str) -> Path:
    if not isinstance(file, (str, os.PathLike)):
        raise TypeError(f"{what} takes a file name, not {type(file).__name__}: MCAP is written and read by path")
    return Path(file)


class McapReader(MessageReader):
    """The CAN frames of a harness run log (.mcap), closed or cut short by a kill, as
    can.Message; a log that ends early is read up to its last complete chunk and said so in
    one warning on the "hil.logs" logger once the frames are read."""

    def __init__(self, file: Any, **kwargs: Any) -> None:
        self.log = open_log(_path(file, "McapReader"))

    def __iter__(self) -> Iterator[can.Message]:
        yield from log_messages(self.log)
        if self.log.damaged:
            _log.warning("%s: damaged (%s); read the frames before it", self.log.path, self.log.damaged)
        elif not self.log.complete:
            _log.warning("%s: truncated (not closed by its writer); read the frames before the cut",
                         self.log.path)

    def stop(self) -> None:
        """Nothing held open: RunLog opens the file for each pass over it."""


class McapWriter(MessageWriter):
    """Records the messages it is given (a python-can Listener) into a new run log: /can/frames
    only, each message's channel, direction (is_rx) and timestamp as they come, and the
    metadata every RunLogger writes (versions, host, creation time, argv) plus a `recorder`
    record naming this writer. No appending: an MCAP file is written in one go."""

    def __init__(self, file: Any, append: bool = False, **kwargs: Any) -> None:
        if append:
            raise ValueError("an MCAP run log cannot be appended to: write a new file")
        self.logger = RunLogger(_path(file, "McapWriter"),
                                metadata={"recorder": {"writer": "hil.logs.McapWriter", "python-can": can.__version__}})

    def on_message_received(self, msg: can.Message) -> None:
        self.logger.frame_message(msg)

    def stop(self) -> None:
        self.logger.close()

    def file_size(self) -> int:
        """Bytes on disk so far (python-can's SizedMessageWriter protocol)."""
        return self.logger.path.stat().st_size
