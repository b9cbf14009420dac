"""Opening python-can buses with errors a user can act on.

`open_bus` is `can.Bus` with one difference: whatever goes wrong while opening (unknown
interface, driver library missing, device absent or down, no permission, a kernel without
SocketCAN) comes back as one `BusError` whose message names the interface, the channel and the
cause. Interface and channel left as None are taken from python-can's own configuration
(`can.rc`, the CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE environment variables, ~/can.conf ...),
exactly as `can.Bus()` would.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import logging
from typing import Any

import can
import can.util

from hil.errors import BusError, did_you_mean


def _config(interface: str | None, channel: object, kw: dict[str, Any]) -> dict[str, Any]:
    """What python-can will use once its configuration fills the gaps (for messages only)."""
    given = {k: v for k, v in (("interface", interface), ("channel", channel)) if v is not None}
    try:
        cfg = dict(can.util.load_config(config={**kw, **given}))
    except Exception:  # noqa: BLE001 - naming only; the real error comes from can.Bus
        cfg = {**kw, **given}
    return {"interface": interface, "channel": channel, **{k: v for k, v in cfg.items() if v is not None}}


def _multicast_cause(exc: BaseException, channel: object) -> str | None:
    """udp_multicast: a channel that is no multicast group, or a group the host cannot join."""
    try:
        group = ipaddress.ip_address(str(channel))
    except ValueError:
        group = None
    if group is None or not group.is_multicast:
        return (f"channel {channel!s} is not a multicast group address: udp_multicast takes an IPv4 group in "
                "224.0.0.0/4 (e.g. 239.74.163.2) or an IPv6 one in ff00::/8")
    os_error = exc.__cause__ if isinstance(exc.__cause__, OSError) else None
    if os_error is not None and os_error.errno == errno.ENODEV:
        return (f"cannot join multicast group {channel!s}: no interface routes it (ENODEV); on one machine: "
                f"ip route add {'239.0.0.0/8' if group.version == 4 else 'ff00::/8'} dev lo")
    if os_error is not None:
        return f"cannot open multicast group {channel!s}: {os_error.strerror or os_error}"
    return None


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
        if "msgpack" in text:  # udp_multicast without python-can's [multicast] extra
            return f"interface not available: {text} (pip install 'python-can[multicast]'; sbw-hil installs it)"
        return f"interface not available: {text}"
    if interface == "udp_multicast" and isinstance(exc, (OSError, can.CanInitializationError)):
        cause = _multicast_cause(exc, channel)
        if cause is not None:
            return cause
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


def _shut_half_open(exc: BaseException) -> None:
    """A backend whose __init__ raised leaves a half-built bus (udp_multicast does, after
    BusABC.__init__) that logs "... was not properly shut down" when it is collected: a second
    line after ours. Shut it down now, as BusABC.__del__ would, while its logs are held."""
    tb = exc.__traceback__
    while tb is not None:
        obj = tb.tb_frame.f_locals.get("self")
        if isinstance(obj, can.BusABC) and not getattr(obj, "_is_shutdown", False):
            with contextlib.suppress(Exception):
                obj.shutdown()
        tb = tb.tb_next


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
        _shut_half_open(exc)
        cfg = _config(interface, channel, kw)
        shown_if, shown_ch = cfg["interface"], cfg["channel"]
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
    if bus.channel_info == "unknown":  # udp_multicast and others name nothing: say what was opened
        _name(bus, _config(interface, channel, kw))
    return bus


def _name(bus: can.BusABC, cfg: dict[str, Any]) -> None:
    """bus.channel_info from the configuration it was opened with (interface, channel, port=...)."""
    more = " ".join(f"{k}={v}" for k, v in cfg.items() if k not in ("interface", "channel", "bitrate", "fd"))
    try:
        bus.channel_info = " ".join(str(x) for x in (cfg["interface"], cfg["channel"], more) if x not in (None, ""))
    except AttributeError:  # a backend whose channel_info is a read-only property
        pass
