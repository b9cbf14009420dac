"""One logical channel name per bus: what the logs and every export call a bus.

A python-can channel is whatever the interface takes: "vcan0", "sbw-hil-1933d7774b54" (the
private virtual bus of a run, 20 characters), 0, ("can0", "can1"), None. The tools that read our
exports take much less: candump files and canplayer an interface name of at most 15 characters
(IFNAMSIZ with its NUL), ASC and BLF a channel number. So each bus gets one short logical name,
`logical_channel(channel, index)`; the real python-can channel is kept in the log's metadata.

`Buses` names the buses of one log by their first appearance (bus index 0, 1, ... in the order
their first frame was logged): the exports' candump interface is the logical name, the ASC/BLF
channel the index + 1. Logs of format 1 written by a plan run (`hil run`) recorded one bus under
two names, sent frames as "can0" and received ones as the python-can channel; `legacy_bus` reads
the run's bus from their metadata so that they export as the one bus they were.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field

NAME_MAX = 15  # characters in a Linux interface name (IFNAMSIZ 16, NUL included)
_NAME = re.compile(rf"[A-Za-z0-9_.-]{{1,{NAME_MAX}}}")
LEGACY_FORMAT = "1"  # sbw_hil_log.format_version of the logs that named one bus twice


def logical_channel(channel: object, index: int = 0) -> str:
    """The name a bus goes by in logs and exports: the python-can channel itself when it is a str
    of 1 to 15 characters from [A-Za-z0-9_.-] (vcan0, can1, PCAN_USBBUS1 ...), otherwise
    "can<index>" (index: the bus's number in the log, 0 for the first)."""
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ValueError(f"bus index {index!r}: a whole number >= 0")
    if isinstance(channel, str) and _NAME.fullmatch(channel):
        return channel
    return f"can{index}"


def legacy_bus(metadata: Mapping[str, Mapping[str, str]]) -> str | None:
    """The python-can channel of the one bus of a format-1 plan-run log ("run" record, bus
    "interface:channel"), whose frames carry two names for it; None for any other log."""
    if metadata.get("sbw_hil_log", {}).get("format_version") != LEGACY_FORMAT:
        return None
    bus = metadata.get("run", {}).get("bus")
    if not bus or ":" not in bus:
        return None
    return bus.split(":", 1)[1]


@dataclass
class Buses:
    """The buses of one log in order of first appearance: a frame's recorded channel -> (bus
    index, logical name). Two channels never share a name: one whose logical name is taken
    gets "can<index>" (or the next free "can<n>"). `single`: every channel is that one bus (a
    format-1 plan-run log, legacy_bus)."""

    single: str | None = None
    _seen: dict[object, tuple[int, str]] = field(default_factory=dict)

    def bus(self, channel: object) -> tuple[int, str]:
        if self.single is not None:
            channel = self.single
        key = channel if isinstance(channel, (str, int, type(None))) else repr(channel)
        found = self._seen.get(key)
        if found is None:
            index = len(self._seen)
            taken = {name for _, name in self._seen.values()}
            name = logical_channel(channel, index)
            n = index
            while name in taken:
                name, n = f"can{n}", n + 1
            found = self._seen[key] = (index, name)
        return found

    @property
    def names(self) -> dict[object, tuple[int, str]]:
        """Every channel seen so far -> (index, logical name)."""
        return dict(self._seen)


def log_buses(metadata: Mapping[str, Mapping[str, str]]) -> Buses:
    """The Buses of a log with this metadata (RunLog.metadata)."""
    return Buses(single=legacy_bus(metadata))
