"""The live view: a run's channels served over the Foxglove WebSocket protocol while it runs
(foxglove-sdk's server), and the hold that keeps a lockstep run at the wall clock so that someone
can watch it (docs/live.md).

Each LiveView is one server on a foxglove Context of its own: nothing goes through the SDK's
global default context, so two views in one process (a test beside a run) never see each other's
channels. The log writer advertises each of its channels here, with the topic, schema and bytes
it writes to the MCAP file, and publishes every message it writes; the server sends a client only
the channels it subscribed to, and a channel nobody watches costs one call into the SDK.
"""

from __future__ import annotations

import json
import socket
import time
from typing import Any, Callable

import foxglove

from hil.driver import Observer
from hil.errors import LiveError
from hil.nodes import make_pacer

LIVE_PORT = 8765  # the port Foxglove and Lichtblick offer for a Foxglove WebSocket connection
LIVE_HOST = "127.0.0.1"  # loopback: the run leaves the machine only where --live-host says so
# the WebSocket subprotocol foxglove-sdk 0.30's server accepts; it refuses the older
# "foxglove.websocket.v1" (the same protocol under its old name) with HTTP 400
LIVE_SUBPROTOCOL = "foxglove.sdk.v1"
# the message encodings the log writes and the schema encodings each is read with (MCAP's
# well-known pairs, as Foxglove and Lichtblick decode them)
LIVE_ENCODINGS = {"cdr": ("ros2msg", "ros2idl", "omgidl"), "json": ("jsonschema",)}

__all__ = ["LIVE_HOST", "LIVE_PORT", "LIVE_ENCODINGS", "LIVE_SUBPROTOCOL", "LiveChannel", "LiveView",
           "WallClockHold"]


class LiveChannel:
    """One advertised channel. log(data, log_time_ns) publishes a message: the encoded bytes as
    the log writes them, stamped with their log time in ns since the epoch."""

    __slots__ = ("topic", "spec", "_channel", "_log")

    def __init__(self, topic: str, spec: tuple[str, str, bytes, str], channel: foxglove.Channel) -> None:
        self.topic = topic
        self.spec = spec  # (schema name, schema encoding, schema, message encoding)
        self._channel = channel
        # the SDK's own channel call: Channel.log dispatches on the encoding first (~0.8 us a
        # call); this one checks bytes and an unsigned 64-bit time itself (TypeError, OverflowError)
        self._log: Callable[[bytes, int], None] = channel.base.log

    def log(self, data: bytes, log_time_ns: int) -> None:
        self._log(data, log_time_ns)

    @property
    def watched(self) -> bool:
        """A client is subscribed to this channel."""
        return self._log is not _discard and self._channel.has_sinks()

    def close(self) -> None:
        """Unadvertise it; log() does nothing from then on."""
        if self._log is not _discard:
            self._log = _discard
            self._channel.close()


def _discard(data: bytes, log_time_ns: int) -> None:
    """log() of a closed channel (a later run advertised its topic again with another schema)."""


class LiveView:
    """One foxglove-sdk WebSocket server on its own Context, on host:port (port 0: one the OS
    picks; `port` is then the bound one). close() stops it; also a context manager.

    LiveError (exit status 2) when it cannot listen: the port in use, a host that does not
    resolve or is not this machine's."""

    def __init__(self, port: int = LIVE_PORT, host: str = LIVE_HOST, name: str = "sbw-hil") -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise LiveError(f"live view port {port!r}: expected 0..65535 (0: any free port)")
        self.host = host
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except RuntimeError as e:  # the SDK's one error type; its text says why
            raise LiveError(_bind_error(host, port, str(e))) from None
        self.port: int = self._server.port
        self._channels: dict[str, LiveChannel] = {}
        self._closed = False

    @property
    def url(self) -> str:
        """What a viewer opens (a host of "0.0.0.0" stands for any of this machine's addresses)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def channel(self, topic: str, *, schema_name: str, schema_encoding: str, schema: bytes,
                message_encoding: str) -> LiveChannel:
        """Advertise `topic` to every client, now and as they connect. The same topic with the same
        schema again gives the channel already advertised; with another schema (the next run of a
        `hil run` on another contract) it replaces it: viewers see it unadvertised, then the new one.
        ValueError for a pair of encodings Foxglove cannot decode or a schema that does not parse."""
        spec = _checked(topic, schema_name, schema_encoding, schema, message_encoding)
        old = self._channels.get(topic)
        if old is not None:
            if old.spec == spec:
                return old
            old.close()
        ch = foxglove.Channel(topic, schema=foxglove.Schema(name=schema_name, encoding=schema_encoding, data=spec[2]),
                              message_encoding=message_encoding, context=self._context)
        live = self._channels[topic] = LiveChannel(topic, spec, ch)
        return live

    def close(self) -> None:
        """Stop the server (its clients are disconnected) and close every channel; idempotent. On
        return the port is free again (the next `hil run --live` on it starts)."""
        if self._closed:
            return
        self._closed = True
        for ch in self._channels.values():
            ch.close()
        self._server.stop()
        _wait_released(self.host, self.port)

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _checked(topic: str, schema_name: str, schema_encoding: str, schema: bytes,
             message_encoding: str) -> tuple[str, str, bytes, str]:
    """The channel's spec, or ValueError naming the topic and what a viewer could not decode."""
    if not topic.startswith("/"):
        raise ValueError(f"live channel {topic!r}: a topic starts with '/'")
    if not schema_name:
        raise ValueError(f"live channel {topic}: no schema name (Foxglove keys datatypes by it)")
    allowed = LIVE_ENCODINGS.get(message_encoding)
    if allowed is None:
        raise ValueError(f"live channel {topic}: message encoding {message_encoding!r}: expected one of "
                         f"{', '.join(LIVE_ENCODINGS)}")
    if schema_encoding not in allowed:
        raise ValueError(f"live channel {topic}: {message_encoding} messages need a schema in "
                         f"{' or '.join(allowed)}, not {schema_encoding!r}")
    if not isinstance(schema, bytes):
        raise ValueError(f"live channel {topic}: the schema is bytes, not {type(schema).__name__}")
    try:
        text = schema.decode("utf-8")  # every schema encoding allowed here is text
        if schema_encoding == "jsonschema" and not isinstance(json.loads(text), dict):
            raise ValueError("not a JSON object")
    except ValueError as e:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise ValueError(f"live channel {topic}: schema {schema_name} is not valid {schema_encoding}: {e}") from None
    return schema_name, schema_encoding, schema, message_encoding


def _bind_error(host: str, port: int, sdk: str) -> str:
    where = f"live view on {host}:{port}"
    if "Address already in use" in sdk:
        return (f"{where}: the port is in use (another hil --live, or a Foxglove bridge?); "
                f"give another with --live PORT, or --live 0 for any free one")
    return f"{where}: {sdk.removeprefix('FoxgloveError: ')}"


def _wait_released(host: str, port: int, timeout_s: float = 2.0) -> None:
    """Wait until nothing listens on host:port: the SDK's stop() returns before its listener has
    closed (for ~10-20 ms, about one stop in seven here). Probed by binding the address, as the
    server did (SO_REUSEADDR, so connections in TIME_WAIT do not count); never by connecting."""
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except OSError:
        return
    deadline = time.monotonic() + timeout_s
    while True:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(addr)
                return
            except OSError:
                if time.monotonic() > deadline:
                    return  # still closing: the server is stopped either way
        time.sleep(0.001)


class WallClockHold(Observer):
    """Holds the run loop to the wall clock: period k starts no earlier than k periods after the
    first, so a lockstep run streams at the speed it simulates instead of many times faster. What
    a lockstep run computes does not depend on when its periods run, so the held run is the same
    run (its wall-clock stamps aside), only no faster than real time. Behind (a slow period), it runs the periods
    it owes back to back until it is on time again; it never skips one. `clock`/`sleep`: for tests."""

    def __init__(self, period_s: float, **clock: Any) -> None:
        self.period_s = period_s
        self._clock = clock  # RealtimePacer's clock= (ns) and sleep= (s)
        self._wait: Callable[[], Any] | None = None

    def on_start(self, node: Any, ecu: Any = None) -> None:
        # the realtime pacer's absolute deadlines: a late wake never shifts the later ones
        self._wait = make_pacer("realtime", self.period_s, catch_up="burst", **self._clock).wait_next

    def before_period(self, node: Any) -> None:
        self._wait()  # type: ignore[misc]
