"""Time `hil report` of the given logs, as the CLI runs it, in a fresh process per round.

    python bench/report_speed.py LOG... [--rounds 3]

Make the logs with `hil run test_plans/paper/fig8_cyclic_1800s.yaml --jobs 2 --log-dir DIR`
(all five controllers, ~150 MB each; the target is their report within 10 s on this 2-core
machine). Each round runs `hil report LOG... --out TMP` in a new interpreter, so imports count.

Besides the wall time, each round gives the CPU seconds of the report's critical path, which a
machine busy with other work inflates much less than the wall time: the larger of the main
process's CPU (imports, reading the logs, matplotlib, its share of the figures) and the fork's
(matplotlib, its share), the fork's counted from the main process's CPU when it forked. On an
idle 2-core machine the wall time is about that figure.
The last line is exactly `report_wall_s=<median> report_critical_cpu_s=<median> report_cpu_s=<median>`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time

CHILD = """
import json, os, resource, sys, time
from pathlib import Path
c0 = time.process_time()
from hil.report import _drawing as D, _report as R
marks = {}
real_init = D.Drawing.__init__
def init(self):
    marks["before_fork"] = time.process_time() - c0
    real_init(self)
D.Drawing.__init__ = init
R.make_report([Path(p) for p in sys.argv[2:]], Path(sys.argv[1]))
marks["main"] = time.process_time() - c0
kids = resource.getrusage(resource.RUSAGE_CHILDREN)
marks["fork"] = kids.ru_utime + kids.ru_stime
print(json.dumps(marks))
"""


def round_(logs: list[str]) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", CHILD, out, *logs], capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if done.returncode:
        sys.exit(f"report_speed: the report failed: {done.stderr.strip().splitlines()[-1:]}")
    m = json.loads(done.stdout.strip().splitlines()[-1])
    return {"wall": wall, "critical": max(m["main"], m["before_fork"] + m["fork"]), "cpu": m["main"] + m["fork"], **m}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    rows = []
    for i in range(args.rounds):
        r = round_(args.logs)
        rows.append(r)
        print(f"round {i + 1}: wall {r['wall']:.2f} s, critical path {r['critical']:.2f} s CPU (main process "
              f"{r['main']:.2f}, the fork {r['fork']:.2f} from {r['before_fork']:.2f}), {r['cpu']:.2f} s CPU in all",
              flush=True)
    med = {k: statistics.median(r[k] for r in rows) for k in ("wall", "critical", "cpu")}
    print(f"report_wall_s={med['wall']:.2f} report_critical_cpu_s={med['critical']:.2f} report_cpu_s={med['cpu']:.2f}")


if __name__ == "__main__":
    main()
