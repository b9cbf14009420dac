"""Run-log overhead: file size and write time per simulated second of a 1 kHz run.

    python bench/log_overhead.py [--seconds 60] [--decoded] [--defer] [--chunk-kib N]
                                 [--compression lz4|zstd|none|all]

Load per simulated ms, as the runner logs it: PlantFast (tx) and EcuCommand (rx) frames every
ms, PlantSlow (tx) and EcuStatus (rx) every 10 ms, one plant truth record (the 38 keys of
Plant.truth()) every ms, the ledger every 10 ms. --decoded adds a /can/decoded record per frame.
Frames are real contract frames (hil.contract._dbc Codec); truth and ledger values are smooth synthetic
signals with noise in every digit, so they compress like plant output, not like constants.
Only the RunLogger calls are timed, in batches of one simulated second prepared beforehand:
thread CPU time per batch gives write_us_per_sim_ms (a VM deschedule is not the logger's
cost), perf_counter_ns around each simulated ms gives the wall p50/p99/max. The median run of
--repeat is reported.

Last line: log_bytes_per_sim_s=<n> write_us_per_sim_ms=<x> (CPU) for the default compression.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.contract import Codec, load_contract  # noqa: E402
from hil.logs import DEFAULT_CHUNK_SIZE, DEFAULT_COMPRESSION, RunLogger  # noqa: E402
from plant_rt.plant import Ledger, Plant  # noqa: E402

TRUTH_KEYS = tuple(Plant(jit=False).truth())
LEDGER_KEYS = tuple(f.name for f in Ledger.__dataclass_fields__.values())
INT_KEYS = {"stage", "quadrant", "regen", "overspeed", "diode", "v_sat"}


def one_second(sec: int, tx: Codec, rng: random.Random) -> list[tuple]:
    """The logger calls of simulated second `sec`, one entry per ms."""
    ms_calls = []
    for k in range(sec * 1000, (sec + 1) * 1000):
        t = k * 1e-3
        w = 2 * math.pi * t
        fast = tx.encode("PlantFast", {"BusVoltage": 12.5 + 0.8 * math.sin(w * 0.7),
                                       "CurrentQ": 20 * math.sin(w * 1.3), "CurrentD": -1.0,
                                       "MotorSpeed": 150 * math.sin(w * 0.5), "PlantFast_State": 1})
        cmd = tx.encode("EcuCommand", {"SeqEcho": k & 0xFF, "VoltageDRef": math.cos(w),
                                       "VoltageQRef": 6 * math.sin(w), "CurrentQRef": 18 * math.sin(w * 1.3),
                                       "CommandMode": 2})
        frames = [(t, 0x100, fast, "tx"), (t, 0x101, cmd, "rx")]
        if k % 10 == 0:
            slow = tx.encode("PlantSlow", {"SteerAngle": 0.1 * math.sin(w * 0.2), "VehicleSpeed": 8.3,
                                           "SteerAngleCmd": 0.1 * math.sin(w * 0.2), "BrakeDuty": 0.0,
                                           "PlantState": 1})
            status = tx.encode("EcuStatus", {"LesoDisturbance": math.sin(w), "LesoBusVoltage": 12.4,
                                             "Derating": 0.0, "ControllerState": 1, "ControllerType": 0})
            frames += [(t, 0x200, slow, "tx"), (t, 0x201, status, "rx")]
        truth = {key: (int((k // (300 + 37 * i)) % 5) if key in INT_KEYS else
                       (i + 1) * math.sin(w * (0.05 + 0.01 * i)) + rng.gauss(0.0, 1e-4))
                 for i, key in enumerate(TRUTH_KEYS)}
        truth["t"] = t
        ledger = ({key: t * (i + 1) + rng.gauss(0.0, 1e-6) for i, key in enumerate(LEDGER_KEYS)}
                  if k % 10 == 0 else None)
        ms_calls.append((t, frames, truth, ledger))
    return ms_calls


def run(seconds: int, compression: str, decoded: bool, defer: bool,
        chunk_size: int = DEFAULT_CHUNK_SIZE) -> dict[str, float]:
    contract = load_contract()
    tx, rx = Codec(contract), Codec(contract)
    rng = random.Random(1)
    costs: list[int] = []
    chunk_costs: list[int] = []  # the ms in which a chunk was compressed and written
    idle_costs: list[int] = []
    cpu_ns = 0  # thread CPU time of the timed loops: VM deschedules do not count
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        logger = RunLogger(path, metadata={"bench": {"seconds": seconds}}, contract=contract,
                           compression=compression, defer_chunks=defer, chunk_size=chunk_size)
        with logger as log:
            for sec in range(seconds):
                batch = one_second(sec, tx, rng)
                dec = ([[rx.decode(i, d, t) for t, i, d, _ in frames] for _, frames, _, _ in batch]
                       if decoded else None)
                clock = time.perf_counter_ns
                cpu0 = time.thread_time_ns()
                for j, (t, frames, truth, ledger) in enumerate(batch):
                    chunks = log.flush_count
                    t0 = clock()
                    for ft, fid, data, direction in frames:
                        log.frame(ft, fid, data, direction, "vcan0")
                    if dec is not None:
                        for (ft, _, _, direction), (name, values, status) in zip(frames, dec[j]):
                            log.decoded(ft, name, values, status, direction)
                    log.truth(t, truth)
                    if ledger is not None:
                        log.ledger(t, ledger)
                    cost = clock() - t0
                    if defer:  # chunk writes happen here, in the tick's slack
                        t1 = clock()
                        log.idle()
                        idle_costs.append(clock() - t1)
                    costs.append(cost)
                    if log.flush_count != chunks:
                        chunk_costs.append(cost if not defer else idle_costs[-1])
                cpu_ns += time.thread_time_ns() - cpu0
            t0 = time.perf_counter_ns()
        close_ns = time.perf_counter_ns() - t0
        size = path.stat().st_size
    costs.sort()
    n = len(costs)
    return {
        "bytes_per_s": size / seconds,
        # CPU per ms, idle() included (and the few ns of this loop's own clock reads)
        "mean_us": cpu_ns / n / 1e3,
        "wall_mean_us": (sum(costs) + sum(idle_costs)) / n / 1e3,
        "p50_us": costs[n // 2] / 1e3,
        "p99_us": costs[int(n * 0.99)] / 1e3,
        "max_us": costs[-1] / 1e3,
        "close_ms": close_ns / 1e6,
        "frames": logger.frames_logged,
        "chunks": logger.flush_count,
        "chunk_ms_p50_us": sorted(chunk_costs)[len(chunk_costs) // 2] / 1e3 if chunk_costs else 0.0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--decoded", action="store_true", help="also log a decoded record per frame")
    ap.add_argument("--compression", default="all", choices=["all", "none", "lz4", "zstd"])
    ap.add_argument("--defer", action="store_true",
                    help="defer_chunks=True with idle() after each ms (p50/p99/max then exclude idle)")
    ap.add_argument("--chunk-kib", type=int, default=DEFAULT_CHUNK_SIZE // 1024)
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per compression; the run with the median mean is reported "
                    "(this shared VM stalls for tens of ms at random)")
    args = ap.parse_args()
    names = ["none", "lz4", "zstd"] if args.compression == "all" else [args.compression]
    # the default goes last so the last line is its figure
    names.sort(key=lambda c: c == DEFAULT_COMPRESSION)
    print(f"{args.seconds} simulated s at 1 kHz, chunk_size {args.chunk_kib} KiB"
          f"{', decoded records on' if args.decoded else ''}"
          f"{', chunks written in idle()' if args.defer else ''}; per simulated ms:")
    result = {}
    for name in names:
        runs = sorted((run(args.seconds, name, args.decoded, args.defer, args.chunk_kib * 1024) for _ in range(max(1, args.repeat))),
                      key=lambda r: r["mean_us"])
        result = runs[len(runs) // 2]
        print(f"{name:>5}: {result['bytes_per_s'] / 1e3:8.1f} kB per simulated s, write "
              f"CPU mean {result['mean_us']:.1f} us; wall mean {result['wall_mean_us']:.1f} "
              f"p50 {result['p50_us']:.1f} p99 {result['p99_us']:.1f} "
              f"max {result['max_us']:.0f} us per ms; {result['chunks']} chunks, a ms that writes one "
              f"{result['chunk_ms_p50_us']:.0f} us (p50); close "
              f"{result['close_ms']:.1f} ms, {result['frames']} frames")
    print(f"log_bytes_per_sim_s={result['bytes_per_s']:.0f} write_us_per_sim_ms={result['mean_us']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
