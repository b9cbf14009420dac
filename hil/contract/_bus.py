"""Opening python-can buses with errors a user can act on.

`open_bus` is `can.Bus` with one difference: whatever goes wrong while opening (unknown
interface, driver library missing, device absent or down, no permission, a kernel without
SocketCAN) comes back as one `BusError` whose message names the interface, the channel and the
cause. Interface and channel left as None are taken from python-can's own configuration
(`can.rc`, the CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE environment variables, ~/can.conf ...),
exactly as `can.Bus()` would.
"""

from __future__ import annotations

import errno
import logging
from typing import Any

import can
import can.util

from hil.errors import BusError, did_you_mean


def _configured(interface: str | None, channel: object, kw: dict[str, Any]) -> tuple[object, object]:
    """What python-can will use once its configuration fills the gaps (for the message only)."""
    given = {k: v for k, v in (("interface", interface), ("channel", channel)) if v is not None}
    try:
        cfg = can.util.load_config(config={**kw, **given})
    except Exception:  # noqa: BLE001 - naming only; the real error comes from can.Bus
        return interface, channel
    return cfg.get("interface", interface), cfg.get("channel", channel)


def _cause(exc: BaseException, interface: object, channel: object) -> str:
    """A short, actionable description of why can.Bus failed."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, can.CanInterfaceNotImplementedError):
        if interface is None:
            return ("no interface configured: pass --interface/--channel or set CAN_INTERFACE and "
                    "CAN_CHANNEL (or a python-can config file)")
        if "Unknown interface" in text:
            known = sorted(can.interfaces.VALID_INTERFACES)
            hint = did_you_mean(interface, known)
            return f"unknown interface {interface!r}{hint} (python-can knows: {', '.join(known)})"
        return f"interface not available: {text}"
    if isinstance(exc, OSError):
        code = exc.errno
        if code == errno.EAFNOSUPPORT:
            return "this kernel has no SocketCAN (EAFNOSUPPORT): load can/vcan or use a host that has it"
        if code == errno.ENODEV:
            return (f"no such device {channel!s} (for a virtual one: ip link add dev {channel!s} type vcan && "
                    f"ip link set up {channel!s})")
        if code == errno.ENETDOWN:
            return f"device {channel!s} is down (ip link set up {channel!s})"
        if code in (errno.EPERM, errno.EACCES):
            return f"permission denied ({errno.errorcode.get(code, code)}): run as a user allowed to open it"
        if code == errno.ENOENT:
            return f"device not found: {text}"
        if code is None and ("library" in text.lower() or "not found" in text.lower()):
            return f"driver library missing: {text}"
    if isinstance(exc, can.CanInitializationError):
        return f"device could not be initialised: {text}"
    return f"{type(exc).__name__}: {text}"


class _Capture(logging.Handler):
    """Holds python-can's import-time warnings ("Kvaser canlib is unavailable", ...) while a bus
    opens, so a failure is one line; on success they are passed on unchanged."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def open_bus(
    interface: str | None = None,
    channel: object = None,
    bitrate: int | None = None,
    fd: bool = False,
    **kw: Any,
) -> can.BusABC:
    """can.Bus(interface, channel, bitrate=..., fd=..., **kw); raises BusError on any failure."""
    if bitrate is not None:
        if not isinstance(bitrate, int) or bitrate <= 0:
            raise BusError(interface, channel, f"bitrate must be a positive integer, got {bitrate!r}")
        kw["bitrate"] = bitrate
    if fd:
        kw["fd"] = True
    log = logging.getLogger("can")
    capture = _Capture()
    propagate = log.propagate
    log.addHandler(capture)
    log.propagate = False
    try:
        bus = can.Bus(interface=interface, channel=channel, **kw)
    except Exception as exc:  # noqa: BLE001 - every backend raises its own types (even NameError)
        shown_if, shown_ch = _configured(interface, channel, kw)
        cause = _cause(exc, shown_if, shown_ch)
        warned = [r.getMessage() for r in capture.records if r.levelno >= logging.WARNING]
        if warned and cause.startswith(type(exc).__name__):
            cause += f" (python-can: {' '.join(warned[0].split())})"  # e.g. the driver it could not load
        raise BusError(shown_if, shown_ch, cause) from exc
    finally:
        log.removeHandler(capture)
        log.propagate = propagate
    for record in capture.records:
        log.handle(record)
    return bus
