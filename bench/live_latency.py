"""Measure the live view's latency: from LiveChannel.log() to a Foxglove WebSocket client's receipt.

    python bench/live_latency.py [--messages 2000] [--rate 1000] [--channels 1]

A LiveView on a free loopback port; a client in another process (the `websockets` library, as
Foxglove or Lichtblick would be, another program) subscribes to every channel. The sender logs
`--messages` messages per channel at `--rate` Hz on realtime pacing, each a CDR message the size of
a /plant/truth record (20 float64) carrying the CLOCK_MONOTONIC ns of its log() call; the client
takes its own CLOCK_MONOTONIC on receipt (one clock for both processes on one machine). Also
printed: what log() costs the sender per call with the client subscribed, in wall time and in the
calling thread's CPU time (the SDK hands the frame to its server threads inside the call).

Last line, exactly:
    live_latency_p50_us=<v> live_latency_p99_us=<v> live_latency_max_us=<v> messages=<n> lost=<n>
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from hil.logs import LIVE_SUBPROTOCOL, LiveView  # noqa: E402
from hil.nodes import make_pacer  # noqa: E402

FIELDS = 20  # float64 fields of a message: about a /plant/truth record
SCHEMA = ("int64 t_mono_ns\n" + "".join(f"float64 x{i}\n" for i in range(FIELDS - 1))).encode()
CDR_LE = b"\x00\x01\x00\x00"
MSG = struct.Struct(f"<q{FIELDS - 1}d")


def client(url: str, n: int, conn) -> None:
    """Subscribe to every channel, take the receipt time of n messages, send back the latencies (ns)."""

    async def run() -> list[int]:
        from websockets.asyncio.client import connect

        async with connect(url, subprotocols=[LIVE_SUBPROTOCOL], max_queue=None) as ws:
            while True:
                m = json.loads(await ws.recv())
                if m["op"] == "advertise":
                    break
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": c["id"], "channelId": c["id"]} for c in m["channels"]]}))
            conn.send("subscribed")
            lat = []
            try:
                while len(lat) < n:
                    frame = await asyncio.wait_for(ws.recv(), 5.0)
                    now = time.monotonic_ns()
                    lat.append(now - struct.unpack_from("<q", frame, 13 + len(CDR_LE))[0])
            except asyncio.TimeoutError:
                pass  # the rest was lost: reported as such
            return lat

    conn.send(asyncio.run(run()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=2000, help="messages per channel (default 2000)")
    ap.add_argument("--rate", type=float, default=1000.0, help="messages per second per channel (default 1000)")
    ap.add_argument("--channels", type=int, default=1, help="channels logged each tick (default 1)")
    args = ap.parse_args(argv)
    if args.messages < 1 or args.rate <= 0 or args.channels < 1:
        ap.error("--messages, --rate and --channels must be > 0")
    total = args.messages * args.channels
    with LiveView(port=0, name="bench-live-latency") as view:
        chans = [view.channel(f"/bench/{i}", schema_name="sbw_hil_bench/msg/Truth", schema_encoding="ros2msg",
                              schema=SCHEMA, message_encoding="cdr") for i in range(args.channels)]
        values = [0.1 * i for i in range(FIELDS - 1)]
        data = CDR_LE + MSG.pack(0, *values)
        t0 = time.thread_time_ns()
        for _ in range(total):
            chans[0].log(data, time.time_ns())
        unwatched_us = (time.thread_time_ns() - t0) / total / 1e3  # nobody subscribed yet
        here, there = mp.get_context("spawn").Pipe()
        proc = mp.get_context("spawn").Process(target=client, args=(view.url, total, there), daemon=True)
        proc.start()
        if not here.poll(60) or here.recv() != "subscribed":
            print("the client did not subscribe", file=sys.stderr)
            return 1
        deadline = time.monotonic() + 10
        while not all(c.watched for c in chans):
            if time.monotonic() > deadline:
                print("the server never registered the subscription", file=sys.stderr)
                return 1
            time.sleep(0.001)
        pacer = make_pacer("realtime", 1.0 / args.rate)
        cost = np.zeros((2, total), dtype=np.int64)  # wall and thread CPU ns of each log() call
        i = 0
        for _ in range(args.messages):
            pacer.wait_next()
            for c in chans:
                data = CDR_LE + MSG.pack(time.monotonic_ns(), *values)
                w0, c0 = time.monotonic_ns(), time.thread_time_ns()
                c.log(data, time.time_ns())
                cost[1, i] = time.thread_time_ns() - c0
                cost[0, i] = time.monotonic_ns() - w0
                i += 1
        if not here.poll(60):
            print("the client sent no result", file=sys.stderr)
            return 1
        lat = np.array(here.recv(), dtype=np.int64) / 1e3
        proc.join(10)
    pacing = pacer.stats()
    print(f"sender: {args.messages} ticks at {args.rate:g} Hz x {args.channels} channel(s), "
          f"{CDR_LE.__len__() + MSG.size} B a message; pacing lateness p99 {pacing.lateness_p99_us:.0f} us, "
          f"misses {pacing.deadline_misses}")
    print(f"log() with no client subscribed: {unwatched_us:.2f} us of CPU a call")
    (w50, w99), (c50, c99) = np.percentile(cost / 1e3, [50, 99], axis=1).T
    print(f"log() with a subscriber, a call: wall p50 {w50:.1f} us, p99 {w99:.1f} us; "
          f"CPU of the calling thread p50 {c50:.1f} us, p99 {c99:.1f} us")
    if len(lat) == 0:
        print(f"live_latency_p50_us=nan live_latency_p99_us=nan live_latency_max_us=nan messages=0 lost={total}")
        return 1
    p50, p99 = np.percentile(lat, [50, 99])
    print(f"latency (log() to the client's receipt): p50 {p50:.0f} us, p99 {p99:.0f} us, max {lat.max():.0f} us, "
          f"min {lat.min():.0f} us")
    print(f"live_latency_p50_us={p50:.0f} live_latency_p99_us={p99:.0f} live_latency_max_us={lat.max():.0f} "
          f"messages={len(lat)} lost={total - len(lat)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
