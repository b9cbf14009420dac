"""The live view (hil.logs.LiveView): a Foxglove WebSocket client (the `websockets` library, the
protocol's subprotocol) connects, reads serverInfo and the advertised channels, subscribes, and
receives binary message-data frames whose topic, schema, bytes and timestamps are those logged;
the server's errors; and WallClockHold on an injected clock."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import time

import pytest
from websockets.asyncio.client import connect

from hil.errors import LiveError
from hil.logs import LIVE_SUBPROTOCOL, LiveView, WallClockHold

TRUTH_MSG = b"float64 t\nfloat64 u_dc\nfloat64 i_q\n"  # a ROS 2 .msg, as the writer's CDR channels carry
LOG_SCHEMA = json.dumps({"title": "foxglove.Log", "type": "object",
                         "properties": {"message": {"type": "string"}, "level": {"type": "integer"}}}).encode()
CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header, little-endian
T0_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z: a run's start in UTC


def _cdr(t: float, u_dc: float, i_q: float) -> bytes:
    return CDR_LE + struct.pack("<3d", t, u_dc, i_q)


def _channels(view: LiveView):
    truth = view.channel("/plant/truth", schema_name="sbw_hil/msg/PlantTruth", schema_encoding="ros2msg",
                         schema=TRUTH_MSG, message_encoding="cdr")
    log = view.channel("/log", schema_name="foxglove.Log", schema_encoding="jsonschema", schema=LOG_SCHEMA,
                       message_encoding="json")
    return truth, log


async def _recv_json(ws, op: str, timeout: float = 10.0) -> dict:
    """The next text message with this op (skipping others, e.g. status)."""
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        if msg["op"] == op:
            return msg


async def _advertised(ws, topics: set[str]) -> dict[str, dict]:
    """Read advertise messages until every topic in `topics` has been advertised."""
    seen: dict[str, dict] = {}
    while not topics <= seen.keys():
        for ch in (await _recv_json(ws, "advertise"))["channels"]:
            seen[ch["topic"]] = ch
    return seen


async def _subscribe(ws, ids: dict[int, int], *watched) -> None:
    """Subscribe (subscription id -> channel id) and wait until the server has it on every channel.
    Sent again while it has not: foxglove-sdk 0.30 sends a channel's advertise before it records
    the channel for the client, so a subscription right after an advertise made while the client
    was connected is refused now and then ("Unknown channel ID", about 2 % here; docs/live.md)."""
    request = json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c} for s, c in ids.items()]})
    deadline = time.monotonic() + 10.0
    while not all(ch.watched for ch in watched):
        assert time.monotonic() < deadline, "the server never registered the subscription"
        await ws.send(request)  # again: "already subscribed" is only a warning
        for _ in range(50):
            if all(ch.watched for ch in watched):
                return
            await asyncio.sleep(0.002)


async def _next_data(ws) -> tuple[int, int, bytes]:
    """The next binary Message Data frame (opcode 1, u32 subscription id, u64 log time in ns,
    payload), past any status text message."""
    while True:
        frame = await asyncio.wait_for(ws.recv(), 10.0)
        if isinstance(frame, bytes):
            assert frame[0] == 0x01
            sub, ts = struct.unpack_from("<IQ", frame, 1)
            return sub, ts, frame[13:]
        assert json.loads(frame)["op"] == "status", frame


def test_a_client_receives_both_kinds_of_channel_as_logged():
    n = 200
    truth_sent = [(T0_NS + k * 1_000_000, _cdr(k * 1e-3, 12.0 + k * 1e-3, -0.5 * k)) for k in range(n)]
    log_sent = [(T0_NS + k * 10_000_000, json.dumps({"message": f"event {k}", "level": 2}).encode())
                for k in range(n // 10)]

    async def client(view: LiveView, truth, log) -> tuple[dict, dict, dict[int, list]]:
        async with connect(view.url, subprotocols=[LIVE_SUBPROTOCOL]) as ws:
            assert ws.subprotocol == LIVE_SUBPROTOCOL
            info = await _recv_json(ws, "serverInfo")
            adv = await _advertised(ws, {"/plant/truth", "/log"})
            await _subscribe(ws, {7: adv["/plant/truth"]["id"], 8: adv["/log"]["id"]}, truth, log)
            for i, (t, data) in enumerate(truth_sent):
                truth.log(data, t)
                if i % 10 == 0:
                    log.log(*log_sent[i // 10][::-1])
            got: dict[int, list] = {7: [], 8: []}
            while len(got[7]) < len(truth_sent) or len(got[8]) < len(log_sent):
                sub, ts, payload = await _next_data(ws)
                got[sub].append((ts, payload))
            return info, adv, got

    with LiveView(port=0, name="sbw-hil-test") as view:
        assert view.port > 0 and view.url == f"ws://127.0.0.1:{view.port}"
        truth, log = _channels(view)
        info, adv, got = asyncio.run(client(view, truth, log))
    assert info["name"] == "sbw-hil-test"
    assert {k: adv["/plant/truth"][k] for k in ("encoding", "schemaName", "schemaEncoding", "schema")} == {
        "encoding": "cdr", "schemaName": "sbw_hil/msg/PlantTruth", "schemaEncoding": "ros2msg",
        "schema": TRUTH_MSG.decode()}
    assert {k: adv["/log"][k] for k in ("encoding", "schemaName", "schemaEncoding")} == {
        "encoding": "json", "schemaName": "foxglove.Log", "schemaEncoding": "jsonschema"}
    assert json.loads(adv["/log"]["schema"]) == json.loads(LOG_SCHEMA)
    assert got[7] == truth_sent  # every message, in order, its bytes and its log time as logged
    assert got[8] == log_sent


def test_each_view_has_its_own_context():
    """Two views in one process: a client of one sees only that one's channels (no SDK default context)."""
    async def first_advertise(view: LiveView) -> set[str]:
        async with connect(view.url, subprotocols=[LIVE_SUBPROTOCOL]) as ws:
            return {c["topic"] for c in (await _recv_json(ws, "advertise"))["channels"]}

    with LiveView(port=0) as a, LiveView(port=0) as b:
        _channels(a)
        b.channel("/ecu/status", schema_name="sbw_hil.EcuStatusRecord", schema_encoding="jsonschema",
                  schema=b'{"type": "object"}', message_encoding="json")
        assert asyncio.run(first_advertise(a)) == {"/plant/truth", "/log"}
        assert asyncio.run(first_advertise(b)) == {"/ecu/status"}


def test_the_same_topic_again_reuses_or_replaces_its_channel():
    async def client(view: LiveView) -> None:
        async with connect(view.url, subprotocols=[LIVE_SUBPROTOCOL]) as ws:
            old_id = (await _advertised(ws, {"/log"}))["/log"]["id"]
            again = view.channel("/log", schema_name="foxglove.Log", schema_encoding="jsonschema", schema=LOG_SCHEMA,
                                 message_encoding="json")
            assert again is log  # same spec: the channel already advertised
            new = view.channel("/log", schema_name="foxglove.Log", schema_encoding="jsonschema",
                               schema=b'{"type": "object", "title": "foxglove.Log"}', message_encoding="json")
            assert new is not log
            assert (await _recv_json(ws, "unadvertise"))["channelIds"] == [old_id]
            adv = (await _recv_json(ws, "advertise"))["channels"]
            assert [(c["topic"], json.loads(c["schema"])) for c in adv] == [
                ("/log", {"type": "object", "title": "foxglove.Log"})]
            await _subscribe(ws, {1: adv[0]["id"]}, new)
            log.log(b'{"message": "stale"}', T0_NS)  # the replaced channel: nothing goes out
            new.log(b'{"message": "fresh"}', T0_NS + 1)
            assert await _next_data(ws) == (1, T0_NS + 1, b'{"message": "fresh"}')
            assert not log.watched

    with LiveView(port=0) as view:
        _, log = _channels(view)
        asyncio.run(client(view))


def test_a_port_in_use_is_one_line_naming_it():
    with LiveView(port=0) as first:
        with pytest.raises(LiveError) as e:
            LiveView(port=first.port)
    msg = str(e.value)
    assert f"127.0.0.1:{first.port}" in msg and "in use" in msg and "--live PORT" in msg and "\n" not in msg
    assert e.value.exit_status == 2


@pytest.mark.parametrize("port", [-1, 65536, "8765", True])
def test_a_port_out_of_range_is_refused(port):
    with pytest.raises(LiveError, match="expected 0..65535"):
        LiveView(port=port)


def test_a_host_that_does_not_resolve_is_refused():
    with pytest.raises(LiveError, match="live view on no-such-host.invalid:0"):
        LiveView(port=0, host="no-such-host.invalid")


def test_close_stops_the_server_and_is_idempotent():
    with LiveView(port=0) as view:
        truth, _ = _channels(view)
        port = view.port
        socket.create_connection(("127.0.0.1", port), timeout=5).close()  # listening
    view.close()
    truth.log(_cdr(0, 0, 0), T0_NS)  # a writer still holding a channel: nothing happens
    assert not truth.watched
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", port), timeout=5)


@pytest.mark.parametrize("kw, needle", [
    ({"message_encoding": "protobuf"}, "message encoding 'protobuf'"),
    ({"schema_encoding": "jsonschema"}, "cdr messages need a schema in ros2msg or ros2idl or omgidl"),
    ({"schema_name": ""}, "no schema name"),
    ({"schema": "float64 t"}, "the schema is bytes, not str"),
    ({"schema": b"\xff\xfe"}, "not valid ros2msg"),
    ({"topic": "plant/truth"}, "a topic starts with '/'"),
    ({"message_encoding": "json", "schema_encoding": "jsonschema", "schema": b"[1]"}, "not a JSON object"),
    ({"message_encoding": "json", "schema_encoding": "jsonschema", "schema": b"{"}, "not valid jsonschema"),
])
def test_a_channel_a_viewer_could_not_decode_is_refused(kw, needle):
    args = {"topic": "/plant/truth", "schema_name": "sbw_hil/msg/PlantTruth", "schema_encoding": "ros2msg",
            "schema": TRUTH_MSG, "message_encoding": "cdr", **kw}
    with LiveView(port=0) as view:
        with pytest.raises(ValueError, match="live channel") as e:
            view.channel(args.pop("topic"), **args)
    assert needle in str(e.value)


class _FakeClock:
    """RealtimePacer's clock (ns) and sleep (s): a sleep moves the clock exactly."""

    def __init__(self) -> None:
        self.ns = 5_000_000_000

    def clock(self) -> int:
        return self.ns

    def sleep(self, s: float) -> None:
        self.ns += round(s * 1e9)


def test_wall_clock_hold_starts_period_k_at_k_periods_and_owes_none():
    fake = _FakeClock()
    hold = WallClockHold(1e-3, clock=fake.clock, sleep=fake.sleep)
    hold.on_start(None)
    starts = []
    for k in range(9):
        hold.before_period(None)
        starts.append(fake.ns - 5_000_000_000)
        fake.ns += 3_500_000 if k == 2 else 300_000  # the work of the period: one of them 3.5 ms
    # on time; after the slow one, periods 3..6 (due at 3..6 ms) back to back; on time from 7 on
    assert starts == [0, 1_000_000, 2_000_000, 5_500_000, 5_800_000, 6_100_000, 6_400_000, 7_000_000, 8_000_000]
