"""Run-log overhead: what logging adds to a run, and the writer options it was chosen from.

    python bench/log_overhead.py [--plan test_plans/paper/fig8_cyclic_60s.yaml] [--controller ladrc]
                                 [--rounds 2] [--seconds 20] [--jobs N]

1. Writer options on one synthetic load, the runner's at the default level per simulated ms:
   2.2 frames (PlantFast tx and EcuCommand rx every ms, PlantSlow and EcuStatus every 10 ms),
   a decoded record per frame, the plant truth (38 keys) every 10 ms, the ledger every 50 ms.
   Each option writes the same ros2msg/CDR messages; only the writer differs:
   - mcap-writer: mcap's pure-Python Writer, one add_message per record (struct-packed CDR);
   - foxglove-sdk: foxglove-sdk's Rust MCAP writer, one Channel.log per record (if installed);
   - batched: hil.logs.RunLogger, records appended to a batch and a chunk built with numpy.
   Thread CPU time per simulated ms (VM deschedules do not count) and bytes per simulated s.
2. The real thing: `hil run PLAN --controller C --json` with and without its log, `--rounds`
   times interleaved in this sitting; the runs' own wall_time_s summed (start-up excluded; the
   runs a comparison of C needs are run and logged too); the size is per log. --jobs N goes to
   `hil run` (default: its own, the usable cores): with the three runs of the default on two
   cores, two run side by side, and a logged run's extra work then has no free core to use;
   --jobs 1 gives the log's cost alone.

Last line: log_overhead=<logged/unlogged wall - 1> log_bytes_per_sim_s=<n> (the real run).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.contract import Codec, load_contract  # noqa: E402
from hil.logs import RunLogger  # noqa: E402
from plant_rt.plant import Plant  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def load(seconds: int) -> list[tuple]:
    """Per simulated ms: (t, frames [(id, data, direction)], truth or None, ledger or None)."""
    contract = load_contract()
    tx = Codec(contract)
    plant = Plant(jit=False)
    truth0 = plant.truth()
    ledger0 = plant.ledger().as_dict()
    out = []
    for k in range(seconds * 1000):
        t = k * 1e-3
        w = 2 * math.pi * t
        frames = [(0x100, tx.encode("PlantFast", {"BusVoltage": 12.5 + 0.8 * math.sin(w * 0.7),
                                                  "CurrentQ": 20 * math.sin(w * 1.3), "MotorSpeed": 150 * math.sin(w)}), "tx"),
                  (0x101, tx.encode("EcuCommand", {"SeqEcho": k & 0xFF, "VoltageQRef": 6 * math.sin(w),
                                                   "CurrentQRef": 18 * math.sin(w * 1.3), "CommandMode": 2}), "rx")]
        if k % 10 == 0:
            frames.append((0x200, tx.encode("PlantSlow", {"SteerAngle": 0.1 * math.sin(w * 0.2)}), "tx"))
            frames.append((0x201, tx.encode("EcuStatus", {"LesoDisturbance": math.sin(w)}), "rx"))
        truth = {key: (v if isinstance(v, int) else v + math.sin(w * (1 + i % 7)) * 1e-3)
                 for i, (key, v) in enumerate(truth0.items())} if k % 10 == 0 else None
        if truth is not None:
            truth["t"] = t
        ledger = {key: v + t for key, v in ledger0.items()} if k % 50 == 0 else None
        out.append((t, frames, truth, ledger))
    return out


def batched(calls: list[tuple], path: Path) -> None:
    with RunLogger(path, metadata={}, contract=load_contract(), decode_frames=True) as log:
        for t, frames, truth, ledger in calls:
            for fid, data, direction in frames:
                log.frame(t, fid, data, direction, "vcan0")
            if truth is not None:
                log.truth(t, truth)
            if ledger is not None:
                log.ledger(t, ledger)


def _per_record(calls: list[tuple], emit) -> None:
    """The same messages one at a time: frames, a decoded record per frame (cantools-free
    generated decode, as the batched writer does), truth and ledger, each struct-packed CDR."""
    contract = load_contract()
    codec = Codec(contract)
    frame_fmt = struct.Struct("<4xiIdIBBBBBBB64s")
    decoders = {m.frame_id: (codec.messages[m.name], struct.Struct(f"<4xiId{len(m.signals)}d")) for m in contract.messages}
    truth_fmt = ledger_fmt = None
    for t, frames, truth, ledger in calls:
        ns = round(t * 1e9)
        sec, nsec = divmod(ns, 1_000_000_000)
        for fid, data, direction in frames:
            emit("/can/frames", ns, frame_fmt.pack(sec, nsec, t, fid, 0, direction == "rx", 0, 0, 0, 0, len(data), data))
            c, fmt = decoders[fid]
            status = c.receiver.check(data, t)
            emit(f"/can/decoded/{c.spec.name}", ns, fmt.pack(sec, nsec, t, *map(float, c.decode_values(data).values()))
                 + bytes((int(status), status.valid)))
        if truth is not None:
            truth_fmt = truth_fmt or struct.Struct(f"<4xiI{len(truth)}d")
            emit("/plant/truth", ns, truth_fmt.pack(sec, nsec, *map(float, truth.values())))
        if ledger is not None:
            ledger_fmt = ledger_fmt or struct.Struct(f"<4xiI{len(ledger) + 1}d")
            emit("/plant/ledger", ns, ledger_fmt.pack(sec, nsec, t, *map(float, ledger.values())))


def mcap_writer(calls: list[tuple], path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("bench", "ros2msg", b"")
        ids: dict[str, int] = {}

        def emit(topic: str, ns: int, data: bytes) -> None:
            cid = ids.get(topic) or ids.setdefault(topic, w.register_channel(topic, "cdr", sid))
            w.add_message(cid, ns, data, ns)

        _per_record(calls, emit)
        w.finish()


def foxglove_sdk(calls: list[tuple], path: Path) -> None:
    import foxglove

    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(path), context=ctx)
    chans: dict[str, object] = {}

    def emit(topic: str, ns: int, data: bytes) -> None:
        ch = chans.get(topic)
        if ch is None:
            ch = chans[topic] = foxglove.Channel(topic, message_encoding="cdr", context=ctx,
                                                 schema=foxglove.Schema(name="bench", encoding="ros2msg", data=b""))
        ch.log(data, log_time=ns)

    _per_record(calls, emit)
    writer.close()


def options(seconds: int) -> None:
    calls = load(seconds)
    writers = {"mcap-writer": mcap_writer, "batched": batched}
    try:
        import foxglove  # noqa: F401

        writers = {"mcap-writer": mcap_writer, "foxglove-sdk": foxglove_sdk, "batched": batched}
    except ImportError:
        print("foxglove-sdk not installed: its option is skipped")
    print(f"writer options, {seconds} simulated s of the default level's load (CPU per simulated ms):")
    with tempfile.TemporaryDirectory() as tmp:
        for name, fn in writers.items():
            path = Path(tmp) / f"{name}.mcap"
            cpu0 = time.thread_time_ns()
            fn(calls, path)
            cpu = (time.thread_time_ns() - cpu0) / (seconds * 1000) / 1e3
            print(f"  {name:>12}: {cpu:6.1f} us per simulated ms, {path.stat().st_size / seconds / 1e3:6.1f} kB per simulated s")


def real_run(plan: str, controller: str, rounds: int, jobs: int | None = None) -> tuple[float, float]:
    def once(log: bool) -> tuple[float, int, float]:
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "hil.cli", "run", plan, "--controller", controller, "--json", "--quiet"]
            cmd += ["--log-dir", tmp] if log else ["--no-log"]
            cmd += ["--jobs", str(jobs)] if jobs is not None else []
            out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            if out.returncode not in (0, 1):
                raise SystemExit(f"hil run failed: {out.stderr.strip()}")
            recs = [json.loads(line) for line in out.stdout.strip().splitlines()]
            logs = list(Path(tmp).glob("*.mcap"))
            size = sum(p.stat().st_size for p in logs) / max(1, len(logs))  # per run (a comparison's reference runs too)
            return sum(r["wall_time_s"] for r in recs), size, _duration(plan)

    ratios, sizes = [], []
    for r in range(rounds):
        bare, _, _ = once(False)
        logged, size, duration = once(True)
        ratios.append(logged / bare)
        sizes.append(size / duration)
        print(f"  round {r + 1}: unlogged {bare:.2f} s, logged {logged:.2f} s (x{logged / bare:.3f}), "
              f"{size / duration / 1e3:.1f} kB per simulated s")
    return statistics.mean(ratios) - 1.0, statistics.mean(sizes)


def _duration(plan: str) -> float:
    from hil.plans import load_plan

    return load_plan(plan).duration


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="test_plans/paper/fig8_cyclic_60s.yaml")
    ap.add_argument("--controller", default="ladrc")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seconds", type=int, default=20, help="simulated s of the writer-options load")
    ap.add_argument("--jobs", type=int, default=None, help="hil run's --jobs (default: its own)")
    args = ap.parse_args()
    options(args.seconds)
    jobs = "" if args.jobs is None else f" --jobs {args.jobs}"
    print(f"{args.plan} --controller {args.controller}{jobs}, logged against unlogged:")
    overhead, size = real_run(args.plan, args.controller, args.rounds, args.jobs)
    print(f"log_overhead={overhead:.3f} log_bytes_per_sim_s={size:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
