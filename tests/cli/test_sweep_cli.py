"""`hil sweep` as a command (hil.cli._sweep) in a process of its own: a pool process killed with
SIGKILL under its point (recorded as worker_died, the point retried once), Ctrl-C (exit 130, a
journal of whole lines and a Parquet file with the same rows, then a resume that runs only what
is left), and bad input (one line, exit 2)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from hil.plans import JOURNAL, PARQUET, read_journal
from tests.plans.test_sweep_engines import SHORT  # the 1 s plan the sweeps run


def hil(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hil.cli", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def children(pid: int) -> list[int]:
    try:
        return [int(k) for t in os.listdir(f"/proc/{pid}/task")
                for k in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
    except OSError:
        return []


def forked(pid: int) -> list[int]:
    """The children that are forks of `pid` (its command line): the pool's, not a git it ran."""
    try:
        me = Path(f"/proc/{pid}/cmdline").read_bytes()
        return [c for c in children(pid) if Path(f"/proc/{c}/cmdline").read_bytes() == me]
    except OSError:
        return []


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_for(cond, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


@pytest.fixture
def plan(tmp_path: Path) -> Path:
    p = tmp_path / "short.yaml"
    p.write_text(SHORT)
    return p


@pytest.mark.slow
def test_a_pool_process_killed_under_its_point_is_recorded_and_retried_once(plan, tmp_path):
    # 6 s simulated (a few s of wall time): the kill lands inside the first point's run
    plan.write_text(SHORT.replace("duration: 1 s", "duration: 6 s").replace("{hold: 0.5 s}", "{hold: 5.5 s}"))
    out = tmp_path / "res"
    p = hil("sweep", str(plan), "--param", "speed=20,30", "km/h", "--jobs", "1", "--out", str(out), cwd=tmp_path)
    victim: list[int] = []

    def settled() -> bool:
        """A fork still hil after 0.3 s: the first point's process (the pool forks one per point),
        not a subprocess (git) between its fork and its exec."""
        first = forked(p.pid)
        if first:
            time.sleep(0.3)
            victim[:] = [c for c in forked(p.pid) if c in first]
        return bool(victim)

    wait_for(settled)
    os.kill(victim[0], signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    rows = read_journal(out / JOURNAL)
    assert [(r["point"], r["status"], r["attempt"]) for r in rows] == [
        (0, "worker_died", 1), (1, "done", 1), (0, "done", 2)]
    assert "killed by SIGKILL" in rows[0]["error"] and rows[0]["verdict"] == "error"
    assert rows[2]["verdict"] == "pass" and rows[2]["key"] == rows[0]["key"]
    assert pq.read_table(out / PARQUET).num_rows == 3


@pytest.mark.slow
def test_ctrl_c_leaves_whole_rows_and_a_resume_runs_only_the_rest(plan, tmp_path):
    out = tmp_path / "res"
    args = ("sweep", str(plan), "--param", "speed=10,20,30,40", "km/h", "--jobs", "1", "--out", str(out))
    p = hil(*args, cwd=tmp_path)
    wait_for(lambda: (out / JOURNAL).exists() and (out / JOURNAL).stat().st_size > 0)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    data = (out / JOURNAL).read_bytes()
    assert data.endswith(b"\n") and all(json.loads(x) for x in data.splitlines())
    first = read_journal(out / JOURNAL)
    assert pq.read_table(out / PARQUET).num_rows == len(first)
    done = {r["point"] for r in first if r["status"] == "done"}
    assert done and len(done) < 4
    assert all(r["status"] in ("done", "cancelled") for r in first)

    p = hil(*args, cwd=tmp_path)
    _, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    assert f"({len(done)} done before)" in stderr
    rows = read_journal(out / JOURNAL)
    finished = [r["point"] for r in rows if r["status"] == "done"]
    assert sorted(finished) == [0, 1, 2, 3]  # each point done once: the first run's are not run again
    assert pq.read_table(out / PARQUET).num_rows == len(rows)


@pytest.mark.slow
def test_bad_input_is_one_line_and_exit_2(plan, tmp_path):
    for args, says in [
        (["--param", "speed=10,20", "km/h", "--address", "tcp://127.0.0.1:1"], "--address needs --engine dask"),
        (["--param", "speed=10,20", "km/h", "--lhs"], "--lhs and --seed go with --samples"),
        (["--param", "speed=10,fast", "km/h"], "scenario.speed"),
        (["--param", "speed=10,20", "km/h", "--jobs", "0"], "--jobs must be >= 1"),
    ]:
        p = subprocess.run([sys.executable, "-m", "hil.cli", "sweep", str(plan), *args, "--out", str(tmp_path / "o")],
                           cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, (args, p.stderr)
        assert says in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_a_sampled_sweep_from_the_command_line(plan, tmp_path):
    """Monte Carlo through hil.plans._sampling (skipped where that module is not in the build)."""
    sampling = pytest.importorskip("hil.plans._sampling")
    from hil.cli import main

    out = tmp_path / "mc"
    args = ["sweep", str(plan), "--param", "plant.overrides.bus.C_dc=uniform:3760,5640", "uF", "--param",
            "speed=uniform:10,60", "km/h", "--samples", "2", "--lhs", "--seed", "5", "--jobs", "1", "--out", str(out)]
    assert main(args) == 0
    rows = read_journal(out / JOURNAL)
    assert [r["seed"] for r in rows] == [sampling.point_seed(5, 0), sampling.point_seed(5, 1)]
    assert all(3.76e-3 <= r["params"]["plant.overrides.bus.C_dc"] <= 5.64e-3 for r in rows)
    assert all(10 / 3.6 <= r["params"]["scenario.speed"] <= 60 / 3.6 for r in rows)
    assert main(args) == 0 and len(read_journal(out / JOURNAL)) == 2  # drawn again, the same points: resumed


@pytest.mark.slow
def test_ctrl_c_on_a_local_dask_cluster_leaves_whole_rows(plan, tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "res"
    p = hil("sweep", str(plan), "--param", "speed=10,20,30,40,50,60", "km/h", "--engine", "dask", "--jobs", "1",
            "--out", str(out), cwd=tmp_path)
    wait_for(lambda: (out / JOURNAL).exists() and (out / JOURNAL).stat().st_size > 0)
    workers = children(p.pid)  # the cluster's worker processes (and what else hil runs)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert workers
    # none outlives the sweep (multiprocessing's resource tracker ends when it sees hil gone)
    wait_for(lambda: not [w for w in workers if running(w)], timeout=15)
    rows = read_journal(out / JOURNAL)
    assert rows and all(r["status"] == "done" for r in rows) and len(rows) < 6
    assert (out / JOURNAL).read_bytes().endswith(b"\n")
    assert pq.read_table(out / PARQUET).num_rows == len(rows)
