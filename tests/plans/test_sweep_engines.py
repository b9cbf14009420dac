"""Sweeps on their engines (hil.plans._sweep, hil.plans._engines): a small grid on the local pool
and on a local Dask cluster (bound to 127.0.0.1 only) with the same results, the journal's rows,
resume, a worker killed under its point (recorded, retried once), and the sampling call site."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from hil.plans import JOURNAL, PARQUET, Sampling, parse_param, read_journal, sweep

SHORT = """\
name: sweep_short
duration: 1 s
seed: 11
pacing: lockstep
control_period: 1 ms
plant: {set: paper}
scenario:
  speed: 30 km/h
  steering:
    - {ramp_to: 3 deg, over: 0.3 s}
    - {return_to: 0 deg, over: 0.2 s}
    - {hold: 0.5 s}
controllers: ladrc
assertions:
  - {max: u_dc_max, below: 13.6 V}
"""

ROW_KEYS = {"key", "point", "params", "units", "seed", "plan", "controller", "verdict", "metrics", "provenance",
            "reproduce", "wall_time_s", "attempt", "status", "error"}


@pytest.fixture
def plan(tmp_path: Path) -> Path:
    p = tmp_path / "short.yaml"
    p.write_text(SHORT)
    return p


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            kids = [int(k) for t in os.listdir(f"/proc/{p}/task")
                    for k in Path(f"/proc/{p}/task/{t}/children").read_text().split()]
        except OSError:
            continue
        out += kids
        todo += kids
    return out


def listening(pids: set[int]) -> list[str]:
    """The local addresses our processes listen on (ss -ltnp)."""
    p = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True)
    return [line.split()[3] for line in p.stdout.splitlines() if any(f"pid={x}," in line for x in pids)]


def test_grid_on_the_local_pool_journals_every_run_and_resumes(plan, tmp_path):
    out = tmp_path / "res"
    params = [parse_param("speed=20,30 km/h"), parse_param("seed=1,2")]
    points = sweep(plan, params, jobs=2, out=out)
    rows = read_journal(out / JOURNAL)
    assert len(rows) == 4 and all(set(r) == ROW_KEYS for r in rows)
    assert sorted(r["point"] for r in rows) == [0, 1, 2, 3]
    assert all(r["status"] == "done" and r["attempt"] == 1 and r["error"] is None for r in rows)
    by_point = {r["point"]: r for r in rows}
    assert by_point[0]["params"] == {"scenario.speed": pytest.approx(20 / 3.6), "seed": 1}
    assert by_point[0]["units"] == {"scenario.speed": "m/s"}  # the SI unit of what was converted
    assert [by_point[i]["seed"] for i in range(4)] == [1, 2, 1, 2]  # `seed` swept: the point's own
    assert by_point[3]["provenance"]["seed"] == 2 and by_point[3]["metrics"]["u_dc_max"] > 11.0
    assert len({r["key"] for r in rows}) == 4 and all(len(r["key"]) == 16 for r in rows)
    # the reproduce command runs the variant's saved text
    cmd = by_point[2]["reproduce"].split()
    assert cmd[:2] == ["hil", "run"] and Path(cmd[2]).read_text() and cmd[3:] == ["--controller", "ladrc"]
    t = pq.read_table(out / PARQUET).to_pydict()
    assert sorted(t["point"]) == [0, 1, 2, 3] and "param.scenario.speed" in t and "metric.u_dc_max" in t
    assert "prov.plan_sha256" in t
    assert [pt.passed for pt in points] == [True] * 4

    again = sweep(plan, params, jobs=2, out=out)  # the same sweep: nothing runs again
    assert all(pt.resumed for pt in again) and len(read_journal(out / JOURNAL)) == 4
    assert [pt.runs[0]["metrics"]["u_dc_max"] for pt in again] == [pt.runs[0]["metrics"]["u_dc_max"] for pt in points]
    more = sweep(plan, [parse_param("speed=20,30,40 km/h"), parse_param("seed=1,2")], jobs=2, out=out)
    assert [pt.resumed for pt in more] == [True] * 4 + [False] * 2
    assert len(read_journal(out / JOURNAL)) == 6


def test_a_grid_without_seed_takes_the_plans_seed(plan, tmp_path):
    points = sweep(plan, [parse_param("speed=20,30 km/h")], jobs=1, out=tmp_path / "r")
    assert [pt.seed for pt in points] == [11, 11]
    assert [r["seed"] for r in read_journal(tmp_path / "r" / JOURNAL)] == [11, 11]


def test_sampled_points_carry_the_seed_point_seed_gives(plan, tmp_path, monkeypatch):
    """The call site of hil.plans._sampling (draw, point_seed), held with a stand-in of its API."""
    calls = []

    def draw(dists, n, seed, method):
        calls.append((sorted(dists), n, seed, method))
        return [{"scenario.speed": f"{10 + 10 * i} km/h"} for i in range(n)]

    fake = types.SimpleNamespace(draw=draw, point_seed=lambda s, i: 1000 * s + i)
    monkeypatch.setitem(sys.modules, "hil.plans._sampling", fake)
    points = sweep(plan, sampling=Sampling({"scenario.speed": object()}, 2, seed=7, method="lhs"), jobs=1,
                   out=tmp_path / "r")
    assert calls == [(["scenario.speed"], 2, 7, "lhs")]
    assert [pt.seed for pt in points] == [7000, 7001]
    rows = read_journal(tmp_path / "r" / JOURNAL)
    assert [(r["seed"], r["provenance"]["seed"]) for r in rows] == [(7000, 7000), (7001, 7001)]
    assert rows[1]["params"] == {"scenario.speed": pytest.approx(20 / 3.6)}


def test_a_small_sweep_on_a_local_dask_cluster_bound_to_loopback(plan, tmp_path):
    pytest.importorskip("distributed")
    me = os.getpid()
    seen: list[str] = []

    def on_point(pt):  # the cluster is up while points arrive: what do its processes listen on
        seen.extend(listening({me, *descendants(me)}))

    params = [parse_param("speed=20,30 km/h")]
    points = sweep(plan, params, jobs=2, engine="dask", out=tmp_path / "d", on_point=on_point)
    # scheduler, nannies, workers and the scheduler's HTTP endpoint (health, no dashboard): loopback only
    assert seen and all(a.startswith("127.0.0.1:") for a in seen), seen
    local = sweep(plan, params, jobs=2, out=tmp_path / "l")
    rows = read_journal(tmp_path / "d" / JOURNAL)
    assert len(rows) == 2 and all(r["status"] == "done" for r in rows)
    # the same points, bit for bit, whichever engine ran them
    assert [pt.runs[0]["metrics"] for pt in points] == [pt.runs[0]["metrics"] for pt in local]
    assert [pt.key for pt in points] == [pt.key for pt in local]


@pytest.mark.slow
def test_a_killed_dask_worker_is_recorded_and_its_point_retried_once(plan, tmp_path):
    pytest.importorskip("distributed")
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=50)
    killed: list[int] = []

    def killer():
        with Client(cluster.scheduler_address) as c:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not any(c.processing().values()):
                time.sleep(0.05)
            time.sleep(0.3)  # inside the run
            (pid,) = c.run(os.getpid).values()
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    try:
        t = threading.Thread(target=killer)
        t.start()
        points = sweep(plan, [parse_param("speed=20,30 km/h")], engine="dask", address=cluster.scheduler_address,
                       out=tmp_path / "k")
        t.join()
    finally:
        cluster.close()
    assert killed
    rows = read_journal(tmp_path / "k" / JOURNAL)
    died = [r for r in rows if r["status"] == "worker_died"]
    assert died and all(r["attempt"] == 1 and r["verdict"] == "error" and "died" in r["error"] for r in died)
    for r in died:  # each point that lost its worker ran again, once, to its end
        assert [x["attempt"] for x in rows if x["point"] == r["point"] and x["status"] == "done"] == [2]
    assert all(pt.status == "done" and pt.passed for pt in points)


def test_a_point_journaled_for_only_some_of_its_controllers_runs_again(plan, tmp_path):
    plan.write_text(SHORT.replace("controllers: ladrc", "controllers: [ladrc, pi]"))
    out = tmp_path / "r"
    params = [parse_param("speed=20,30 km/h")]
    sweep(plan, params, jobs=2, out=out)
    journal = out / JOURNAL
    lines = journal.read_bytes().splitlines(keepends=True)
    assert len(lines) == 4
    journal.write_bytes(b"".join(lines[:3]))  # stopped between the two rows of the second point
    again = sweep(plan, params, jobs=2, out=out)
    assert [pt.resumed for pt in again] == [True, False]
    rows = read_journal(journal)
    assert [(r["point"], r["controller"]) for r in rows[3:]] == [(1, "ladrc"), (1, "pi")]
    assert [len(pt.runs) for pt in sweep(plan, params, jobs=2, out=out)] == [2, 2]  # one run per controller
