"""What `hil sweep`'s distributed engine was chosen on (docs/sweeps.md): for Dask (distributed) and Ray,
each when importable, a local cluster of 2 single-threaded worker processes bound to 127.0.0.1:
its start-up time, the per-task overhead of a no-op task and of a ~1 s CPU-bound task (a sweep
point's size), and the resident memory of the cluster's processes (this driver, which holds Dask's
scheduler and nannies, and its descendants: Dask's workers, Ray's GCS, raylet and workers) while it is idle.

    python bench/engine_choice.py [dask] [ray]

Last line: dask_start_s=.. dask_noop_ms=.. dask_point_overhead_ms=.. dask_rss_mb=.. and the same for ray.
Each engine runs in a process of its own, so one's memory does not count against the other's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

WORKERS = 2
NOOPS = 200
POINTS = 6  # ~1 s tasks: 3 rounds on 2 workers
POINT_S = 1.0


def busy(seconds: float) -> float:
    """A sweep point's stand-in: `seconds` of spinning in the worker (not a sleep: it holds its core;
    wall time, so that another user's load on the machine does not stretch it)."""
    end = time.perf_counter() + seconds
    x = 0.0
    while time.perf_counter() < end:
        x += 1.0
    return x


def noop(i: int) -> int:
    return i


def tree_rss_mb(root: int) -> float:
    """RSS of `root` and every descendant of it, from /proc."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    total, todo = 0, [root]
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
        except OSError:
            pass
    return total / 1024.0


def measure_dask() -> dict[str, float]:
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=WORKERS, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None)
    client = Client(cluster)
    client.wait_for_workers(WORKERS)
    start = time.perf_counter() - t0
    client.gather(client.map(noop, range(10)))  # warm
    time.sleep(2.0)
    rss = tree_rss_mb(os.getpid())
    t0 = time.perf_counter()
    client.gather(client.map(noop, range(NOOPS), pure=False))
    noop_ms = (time.perf_counter() - t0) / NOOPS * 1e3
    client.gather(client.map(busy, [0.05] * WORKERS, pure=False))
    t0 = time.perf_counter()
    client.gather(client.map(busy, [POINT_S] * POINTS, pure=False))
    point = (time.perf_counter() - t0 - POINTS / WORKERS * POINT_S) / (POINTS / WORKERS) * 1e3
    client.close()
    cluster.close()
    return {"start_s": start, "noop_ms": noop_ms, "point_overhead_ms": point, "rss_mb": rss}


def measure_ray() -> dict[str, float]:
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=WORKERS, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False,
             configure_logging=False)
    rnoop = ray.remote(num_cpus=1)(noop)
    rbusy = ray.remote(num_cpus=1)(busy)
    ray.get([rnoop.remote(i) for i in range(WORKERS)])  # the first task waits for the workers to start
    start = time.perf_counter() - t0
    ray.get([rnoop.remote(i) for i in range(10)])
    time.sleep(2.0)
    rss = tree_rss_mb(os.getpid())
    t0 = time.perf_counter()
    ray.get([rnoop.remote(i) for i in range(NOOPS)])
    noop_ms = (time.perf_counter() - t0) / NOOPS * 1e3
    ray.get([rbusy.remote(0.05) for _ in range(WORKERS)])
    t0 = time.perf_counter()
    ray.get([rbusy.remote(POINT_S) for _ in range(POINTS)])
    point = (time.perf_counter() - t0 - POINTS / WORKERS * POINT_S) / (POINTS / WORKERS) * 1e3
    ray.shutdown()
    return {"start_s": start, "noop_ms": noop_ms, "point_overhead_ms": point, "rss_mb": rss}


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--one":  # a child: one engine, its figures as JSON
        print(json.dumps({"dask": measure_dask, "ray": measure_ray}[sys.argv[2]]()))
        return
    figures: dict[str, float] = {}
    for engine in sys.argv[1:] or ["dask", "ray"]:
        p = subprocess.run([sys.executable, __file__, "--one", engine], capture_output=True, text=True, check=False)
        if p.returncode != 0:
            print(f"{engine}: not measured: {(p.stderr.strip().splitlines() or ['?'])[-1]}", file=sys.stderr)
            continue
        got = json.loads(p.stdout.strip().splitlines()[-1])
        print(f"{engine}: {got}", file=sys.stderr)
        figures.update({f"{engine}_{k}": v for k, v in got.items()})
    print(" ".join(f"{k}={v:.3g}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
