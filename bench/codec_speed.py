"""Codec cost per frame on both paths of hil.contract: the generated codec (Intel integer signals,
not multiplexed: every message of dbc/sbw_hil.dbc) and cantools' codec (Motorola, float or
multiplexed signals: the Motorola and multiplexed messages of the example OEM contract
dbc/examples/oem_sbw), each with its message's protection.

    python bench/codec_speed.py [-n 5000] [--repeat 7]

Per message: encode (physical values -> protected frame, MessageCodec / CantoolsMessageCodec
.encode) and decode (frame -> values plus the E2E receiver's check, .decode) through the codec
the contract picks, the frames consecutive so every check is OK. Each figure is the best of
--repeat runs of n frames (the least disturbed one), in microseconds per frame.

Last line: cantools_path_over_generated=<ratio>: the mean encode + decode cost of the cantools
path rows over that of PlantFast on the generated path. A ratio, so it holds on a noisy machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.contract import load_contract  # noqa: E402
from hil.contract._dbc import make_codec  # noqa: E402

OEM_MAP = ROOT / "dbc" / "examples" / "oem_sbw" / "map.yaml"
# (contract, message): the generated path's reference first, then the cantools path
ROWS = (("sbw_hil", "PlantFast"), ("oem_sbw", "VDM_SteerActuatorState"),
        ("oem_sbw", "SBW_ActuatorCmd"), ("oem_sbw", "SBW_ActuatorStatus"))


def _values(spec) -> dict[str, float]:
    """Mid-range physical values of every payload signal (never 0, so each does real work)."""
    return {s.name: s.minimum + (s.maximum - s.minimum) * 0.37 for s in spec.signals
            if s.name not in spec.owned and not s.is_multiplexer}


def _best(fn, n: int, repeat: int) -> float:
    """Best of `repeat` runs of fn(n), in microseconds per call."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def measure(contract, name: str, n: int, repeat: int) -> dict[str, object]:
    spec = contract.message(name)
    tx = make_codec(spec, contract.database)
    rx = make_codec(spec, contract.database)
    values = _values(spec)
    encode, decode = tx.encode, rx.decode
    period = max(spec.cycle_ms, 1) / 1000.0
    frames: list[bytes] = []
    clock = [0.0]

    def enc(k: int) -> None:
        frames[:] = [encode(values) for _ in range(k)]  # consecutive counters, for dec

    def dec(k: int) -> None:
        t = clock[0]
        for f in frames[:k]:
            t += period
            _, status = decode(f, t)
        clock[0] = t + 10.0  # past the timeout: the next run starts afresh (INITIAL), not REPEATED
        assert status.valid, status

    e = _best(enc, n, repeat)  # leaves n fresh frames for the decode runs
    d = float("inf")
    for _ in range(repeat):
        enc(n)
        d = min(d, _best(dec, n, 1))
    return {"message": name, "path": "generated" if spec.fast else "cantools", "fd": spec.is_fd,
            "protection": spec.protection.kind, "signals": len(values), "encode": e, "decode": d}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=5000, help="frames per run (default 5000)")
    ap.add_argument("--repeat", type=int, default=7, help="runs per figure, the best is kept (default 7)")
    args = ap.parse_args(argv)
    contracts = {"sbw_hil": load_contract(), "oem_sbw": load_contract(map_path=OEM_MAP)}
    rows = [measure(contracts[c], m, args.n, args.repeat) for c, m in ROWS]
    print(f"microseconds per frame, E2E included (best of {args.repeat} x {args.n})")
    print(f"{'message':<28} {'path':<10} {'prot':<5} {'sigs':>4} {'encode':>7} {'decode':>7} {'total':>7}")
    for r in rows:
        name = f"{r['message']}{' (FD)' if r['fd'] else ''}"
        print(f"{name:<28} {r['path']:<10} {r['protection']:<5} {r['signals']:>4} {r['encode']:>7.2f} "
              f"{r['decode']:>7.2f} {r['encode'] + r['decode']:>7.2f}")
    generated = rows[0]["encode"] + rows[0]["decode"]
    slow = [r["encode"] + r["decode"] for r in rows if r["path"] == "cantools"]
    print(f"cantools_path_over_generated={sum(slow) / len(slow) / generated:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
