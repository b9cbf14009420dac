"""Peak memory of a run against its length: bench/plans/soak_cyclic.yaml (Fig. 8's cyclic
steering under the LADRC, whole-run assertions) for a short and a long duration, each in a
process of its own, unlogged (the log's memory is its chunk, whatever the length:
docs/logs.md), as `hil run --no-log` runs it.

    python bench/soak_memory.py [--short 60] [--long 14400] [--plan PLAN] [--log]

--plan: another soak plan (bench/plans/soak_traditional.yaml: the traditional drive, whose
flapping chopper request starts ~25 `braking` events a second); --log: each run with its MCAP
log, as `hil run` writes it (into a temporary folder, removed after), the log's digest included.

The peak is the process's maximum resident set (getrusage ru_maxrss) at the end of its run:
imports, the plant's compiled kernel and the run. The target is a long run within 20 % of the
short one. The long run takes its length / the loop's real-time factor (4 h: ~30 min here).
The last line is exactly `soak_peak_mb_short=<MiB> soak_peak_mb_long=<MiB> soak_ratio=<long/short>`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PLAN = Path(__file__).resolve().parent / "plans" / "soak_cyclic.yaml"

CHILD = """
import dataclasses, json, resource, sys, time
from pathlib import Path
from hil.plans import RunOptions, load_plan, run_plan
plan = dataclasses.replace(load_plan(Path(sys.argv[1])), duration=float(sys.argv[2]))
t0 = time.perf_counter()
(run,) = run_plan(plan, RunOptions(log_dir=Path(sys.argv[3]) if len(sys.argv) > 3 else None)).runs
print(json.dumps({"verdict": run.verdict, "sim_s": run.sim_time_s, "wall_s": time.perf_counter() - t0,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "failed": [r.name for r in run.results if r.status != "pass"]}))
"""


def measure(plan: Path, duration: float, log: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="soak-") as logs:
        out = subprocess.run([sys.executable, "-c", CHILD, str(plan), str(duration), *([logs] if log else [])],
                             capture_output=True, text=True)
    if out.returncode:
        sys.exit(f"soak run of {duration:g} s failed: {out.stderr.strip().splitlines()[-1:]}")
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if got["verdict"] != "pass":  # a run that went wrong measures nothing
        sys.exit(f"soak run of {duration:g} s: verdict {got['verdict']} ({', '.join(got['failed'])})")
    return got


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", type=float, default=60.0, help="simulated s of the short run (default 60)")
    ap.add_argument("--long", type=float, default=4 * 3600.0, help="simulated s of the long run (default 4 h)")
    ap.add_argument("--plan", type=Path, default=PLAN, help="the soak plan (default bench/plans/soak_cyclic.yaml)")
    ap.add_argument("--log", action="store_true", help="log each run (MCAP, into a temporary folder)")
    args = ap.parse_args(argv)
    if not 0 < args.short < args.long:
        ap.error("need 0 < --short < --long")
    t0 = time.perf_counter()
    short, long = measure(args.plan, args.short, args.log), measure(args.plan, args.long, args.log)
    for name, r in (("short", short), ("long", long)):
        print(f"{name}: {r['sim_s']:g} s simulated in {r['wall_s']:.1f} s wall, peak {r['peak_mb']:.1f} MiB")
    print(f"({time.perf_counter() - t0:.0f} s in all)")
    print(f"soak_peak_mb_short={short['peak_mb']:.1f} soak_peak_mb_long={long['peak_mb']:.1f} "
          f"soak_ratio={long['peak_mb'] / short['peak_mb']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
