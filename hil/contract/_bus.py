"""Opening python-can buses with errors a user can act on.

`open_bus` is `can.Bus` with one difference: whatever goes wrong while opening (unknown
interface, driver library missing, device absent or down, no permission, a kernel without
SocketCAN) comes back as one `BusError` whose message names the interface, the channel and the
cause. Interface and channel left as None are taken from python-can's own configuration
(`can.rc`, the CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE environment variables, ~/can.conf ...),
exactly as `can.Bus()` would.

`bus_settings` reads that configuration as `can.util.load_config` does, key by key, and says
where each value came from (`BusSetting`), after the layers a caller puts first (the command
line's flags, a plan's bus): a misspelt interface is one `BusConfigError` naming its source
("CAN_INTERFACE=virtul (environment): unknown interface 'virtul'; did you mean 'virtual'? ...").
"""

from __future__ import annotations

import configparser
import contextlib
import errno
import ipaddress
import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import can
import can.util

from hil.errors import BusConfigError, BusError, did_you_mean

# the variables load_environment_config reads besides CAN_CONFIG (a JSON object of the rest)
_ENV_KEYS = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}


@dataclass(frozen=True)
class BusSetting:
    """One key of a bus's configuration, its value as written, and where it came from: `source`
    is flag, plan, python-can (can.rc), environment, config file or default; `spelled` is the
    setting as that source writes it ("CAN_INTERFACE=virtul", "--interface virtul")."""

    key: str
    value: Any
    source: str
    spelled: str

    @property
    def typed(self) -> Any:
        """The value as python-can passes it on (load_config casts strings: "500000" -> 500000)."""
        return can.util.cast_from_string(self.value) if isinstance(self.value, str) else self.value

    def __str__(self) -> str:
        return f"{self.spelled} ({self.source})"


def bus_settings(*layers: Mapping[str, BusSetting], context: str | None = None,
                 ignore_config: bool = False) -> dict[str, BusSetting]:
    """The bus's configuration key by key, each from the first source that gives it: `layers`
    (highest first), then python-can's own in can.Bus's order (can.util.load_config: can.rc, the
    environment with `context`'s suffix then without, the config files' `context` section then
    [default]) unless `ignore_config`. BusConfigError for an interface python-can does not know,
    a bitrate that is no positive whole number, a CAN_CONFIG or config file python-can cannot read."""
    sources = [*layers, *(() if ignore_config else _python_can(context))]
    out: dict[str, BusSetting] = {}
    for layer in sources:
        for key, setting in _legacy(layer).items():
            out.setdefault(key, setting)
    interface, bitrate = out.get("interface"), out.get("bitrate")
    if interface is not None and (not isinstance(interface.typed, str)
                                  or interface.typed not in can.interfaces.VALID_INTERFACES):
        raise BusConfigError(interface, _unknown_interface(interface.typed))
    if bitrate is not None and (type(bitrate.typed) is not int or bitrate.typed <= 0):
        raise BusConfigError(bitrate, "expected a positive whole number of bit/s")
    return out


def _python_can(context: str | None) -> list[dict[str, BusSetting]]:
    """python-can's configuration sources, highest first, as load_config walks them."""
    rc = {k: BusSetting(k, v, "python-can", f"can.rc[{k!r}]={v!r}") for k, v in can.rc.items()}
    suffixes, sections = ([f"_{context}", ""], [context, "default"]) if context else ([""], ["default"])
    return [rc, *(_environment(x) for x in suffixes), *(_files(x) for x in sections)]


def _environment(suffix: str) -> dict[str, BusSetting]:
    """CAN_CONFIG<suffix> (JSON), overridden by CAN_INTERFACE<suffix> ... (load_environment_config)."""
    name = f"CAN_CONFIG{suffix}"
    out: dict[str, BusSetting] = {}
    text = os.environ.get(name)
    if text is not None:
        try:
            cfg = json.loads(text)
        except ValueError as e:
            raise BusConfigError(f"{name}={text} (environment)",
                                 f"python-can reads it as JSON and cannot: {e}") from None
        if not isinstance(cfg, dict):
            raise BusConfigError(f"{name}={text} (environment)",
                                 'expected a JSON object of can.Bus arguments, e.g. {"port": 43113}')
        out = {k: BusSetting(k, v, "environment", f"{k}={v} in {name}") for k, v in cfg.items()}
    for key, var in _ENV_KEYS.items():
        value = os.environ.get(var + suffix)
        if value:  # python-can skips an empty one
            out[key] = BusSetting(key, value, "environment", f"{var}{suffix}={value}")
    return out


def _files(section: str) -> dict[str, BusSetting]:
    """Section `section` of python-can's config files (can.util.CONFIG_FILES, read together: a
    later file's value replaces an earlier one's), each key named with the file that set it."""
    paths = [os.path.expanduser(p) for p in can.util.CONFIG_FILES]
    origin: dict[str, str] = {}
    for path in paths:
        try:
            origin.update(dict.fromkeys(can.util.load_file_config(path, section), path))
        except (configparser.Error, ValueError) as e:  # ValueError: undecodable bytes
            raise BusConfigError(f"{path} (config file)", f"python-can cannot read it: {' '.join(str(e).split())}") \
                from None
    values = can.util.load_file_config(None, section)  # the values exactly as python-can reads them
    return {k: BusSetting(k, v, "config file", f"{k} = {v} in {origin.get(k, 'a config file')} [{section}]")
            for k, v in values.items()}


def _legacy(layer: Mapping[str, BusSetting]) -> Mapping[str, BusSetting]:
    """python-can's legacy `bustype` names the interface where a source gives none."""
    if "bustype" not in layer:
        return layer
    out = {k: v for k, v in layer.items() if k != "bustype"}
    if not (out.get("interface") and out["interface"].value):
        out["interface"] = replace(layer["bustype"], key="interface")
    return out


def _unknown_interface(interface: object) -> str:
    known = sorted(can.interfaces.VALID_INTERFACES)
    return f"unknown interface {interface!r}{did_you_mean(interface, known)} (python-can knows: {', '.join(known)})"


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
            return _unknown_interface(interface)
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
        if interface is None:  # python-can's configuration named it: a bad setting there is named with its source
            given = {k: BusSetting(k, v, "argument", f"{k}={v!r}") for k, v in {**kw, "channel": channel}.items()
                     if v is not None}
            bus_settings(given, context=kw.get("config_context"), ignore_config=bool(kw.get("ignore_config")))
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
