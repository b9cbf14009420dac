"""Sweep throughput per engine (hil sweep --engine, docs/sweeps.md): bench/plans/sweep_point.yaml
(~1 s of wall time a run) at N points (--param seed=1..N), with 1 and 2 workers, on the local
process pool and on a local Dask cluster, each into a fresh results folder (journal, Parquet).

    python bench/sweep_engines.py [--points 8]

runs/s counts the whole sweep's wall time, the cluster's start included. The per-task overhead
is what a point costs beyond its run with 1 worker: (wall - the cluster's start - the points'
own wall times) / N, where the start is the time to a ready 1-worker LocalCluster measured on
its own (0 for the pool).
Last line: local_1=.. local_2=.. dask_1=.. dask_2=.. (runs/s) overhead_ms_local=.. overhead_ms_dask=..
dask_start_s=..
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from hil.plans import parse_param, sweep

PLAN = Path(__file__).resolve().parent / "plans" / "sweep_point.yaml"


def run(engine: str, jobs: int, points: int) -> tuple[float, float]:
    """(wall s, the sum of the points' own wall times) of one sweep."""
    with tempfile.TemporaryDirectory(prefix="hil-bench-sweep-") as tmp:
        t0 = time.perf_counter()
        done = sweep(PLAN, [parse_param(f"seed={','.join(str(i) for i in range(1, points + 1))}")], jobs=jobs,
                     engine=engine, out=Path(tmp) / "out")
        wall = time.perf_counter() - t0
    bad = [pt.plan for pt in done if not pt.passed]
    if bad:
        sys.exit(f"sweep_engines: {engine} x{jobs}: not passed: {', '.join(bad)}")
    return wall, sum(pt.wall_time_s for pt in done)


def dask_start() -> float:
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        client.wait_for_workers(1)
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=8)
    n = ap.parse_args().points
    run("local", 1, 2)  # numba's cache warm, the plan's imports made
    figures: dict[str, float] = {}
    overhead: dict[str, float] = {}
    start = {"local": 0.0, "dask": dask_start()}
    for engine in ("local", "dask"):
        for jobs in (1, 2):
            wall, own = run(engine, jobs, n)
            figures[f"{engine}_{jobs}"] = n / wall
            if jobs == 1:
                overhead[f"overhead_ms_{engine}"] = (wall - start[engine] - own) / n * 1e3
            print(f"{engine} x{jobs}: {n} points in {wall:.1f} s (their runs {own:.1f} s)", file=sys.stderr)
    out = {**figures, **overhead, "dask_start_s": start["dask"]}
    print(" ".join(f"{k}={v:.3g}" for k, v in out.items()))


if __name__ == "__main__":
    main()
