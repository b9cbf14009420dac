"""`hil run --jobs N` (hil.plans.run_plans on the pool): what a serial run gives, in its order; a
run whose process dies; a plan that cannot start; Ctrl-C and SIGTERM; where --jobs is 1 or refused."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.cli._args import plan_bus, plan_jobs
from hil.cli._run import exit_status
from hil.plans import RunOptions, default_jobs, load_plans, run_plans
from tests.plans.test_runner import ROOT, SHORT, write_plan

COMPARED = ("  - {max: u_dc_max, below: 13.6 V}\n"
            "  - {compare: E_SAT_ava, equals: pi, tol: 1 J}\n"
            "  - {compare: E_rec_gross, above: pi, controller: ladrc}")  # fails: they recover alike


def _plans(folder: Path) -> list[Path]:
    return [write_plan(folder, "jobs_a", controllers="[ladrc, pi, pid]", assertions=COMPARED),
            write_plan(folder, "jobs_b", controllers="[pi, ladrc]")]


_STAMP = re.compile(r"-\d{8}-\d{6}(-\d+)?\.mcap$")


def _comparable(line: str) -> dict:
    """A --json object without what a run measures of the machine (its wall time, its peak
    memory) and its log's folder and time stamp."""
    obj = json.loads(line)
    del obj["wall_time_s"], obj["peak_rss_mb"]
    obj["log"] = _STAMP.sub("", Path(obj["log"]).name)
    return obj


def _log_truth(path: str) -> dict:
    from hil.logs import open_log

    log = open_log(path)
    assert log.complete
    truth = {k: v for k, v in log.truth().items() if k != "log_time_ns"}  # the run's start in UTC + t
    decoded = {k: v for k, v in log.decoded("PlantFast").items() if k != "log_time_ns"}
    frames = log.frames()
    events = [{k: v for k, v in e.items() if k != "timestamp"} for e in log.events()]
    return {"truth": truth, "decoded": decoded, "frames": {n: frames[n] for n in frames.dtype.names
                                                             if n != "log_time_ns"}, "events": events}


@pytest.mark.slow
def test_jobs_2_gives_what_jobs_1_gives(tmp_path):
    """Bit-identical results: the --json objects (but wall time, peak memory, log time stamps),
    in the same order, the same exit status, and the logs' truth, decoded signals, frames and
    events (assertions and verdicts among them)."""
    plans = [str(p) for p in _plans(tmp_path / "plans")]
    out = {}
    for jobs in (1, 2):
        r = subprocess.run([sys.executable, "-m", "hil.cli", "run", *plans, "--json", "--jobs", str(jobs),
                            "--log-dir", str(tmp_path / f"logs{jobs}")], cwd=ROOT, capture_output=True, text=True,
                           timeout=600, check=False)
        assert r.returncode == 1, r.stderr  # ladrc's E_rec_gross is not above pi's
        assert "Traceback" not in r.stderr
        out[jobs] = r.stdout.strip().splitlines()
    serial, parallel = ([_comparable(x) for x in out[j]] for j in (1, 2))
    assert [(o["plan"], o["controller"]) for o in serial] == [
        ("jobs_a", "ladrc"), ("jobs_a", "pi"), ("jobs_a", "pid"), ("jobs_b", "pi"), ("jobs_b", "ladrc")]
    assert parallel == serial
    assert [o["verdict"] for o in serial] == ["fail", "pass", "pass", "pass", "pass"]
    for a, b in zip(out[1], out[2]):
        ta, tb = _log_truth(json.loads(a)["log"]), _log_truth(json.loads(b)["log"])
        assert ta["events"] == tb["events"]
        for part in ("truth", "decoded", "frames"):
            assert ta[part].keys() == tb[part].keys()
            for k in ta[part]:
                assert np.array_equal(ta[part][k], tb[part][k]), (part, k)
    assert all(json.loads(x)["peak_rss_mb"] > 0 for x in out[2])


def _kill_when(name: str):
    """A progress callback that SIGKILLs the worker of the run `name` ("plan / label")."""

    def progress(run: str, t: float, duration: float) -> None:
        for p in multiprocessing.active_children():
            if p.name == f"hil-{name}":
                os.kill(p.pid, signal.SIGKILL)

    return progress


def test_a_run_whose_process_dies_is_an_error_naming_plan_and_controller_the_others_go_on(tmp_path):
    a, b = _plans(tmp_path)
    items = [(plan, RunOptions(log_dir=None, progress=_kill_when("jobs_a / pi") if plan.name == "jobs_a" else None))
             for plan in load_plans([a, b])]
    res_a, res_b = run_plans(items, 2)
    ladrc, pi, pid = res_a.runs
    assert pi.verdict == "error" and pi.error == f"{a}: controller 'pi': its process died (killed by SIGKILL)"
    # the comparisons with it cannot be judged; what does not read it is
    assert ladrc.verdict == "inconclusive" and pid.verdict == "inconclusive"
    assert [r.status for r in ladrc.results] == ["pass", "inconclusive", "inconclusive"]
    assert "controller 'pi' did not run to its end" in ladrc.results[1].detail
    assert [o.verdict for o in res_b.runs] == ["pass", "pass"]
    assert exit_status([o.verdict for r in (res_a, res_b) for o in r.runs]) == 1


def test_a_plan_that_cannot_start_is_the_serial_runs_one_line_and_the_logs_end_closed(tmp_path, capsys):
    """A controller override that does not exist: exit 2 with the line --jobs 1 gives; the
    plan's other run's log is closed, marked not clean; the plan before it is printed."""
    from hil.logs import open_log

    good = write_plan(tmp_path, "first")
    bad = write_plan(tmp_path, "second", controllers="[ladrc, {name: pi, label: pi_bad, overrides: {nonsense: 1}}]")
    lines = {}
    for jobs in (1, 2):
        logs = tmp_path / f"logs{jobs}"
        assert main(["run", str(good), str(bad), "--json", "--jobs", str(jobs), "--log-dir", str(logs)]) == 2
        cap = capsys.readouterr()
        (lines[jobs],) = cap.err.strip().splitlines()[-1:]
        assert "Traceback" not in cap.err
        assert [json.loads(x)["plan"] for x in cap.out.strip().splitlines()] == ["first"]
        second = [open_log(p) for p in logs.glob("second-*.mcap")]
        assert second and all(log.complete and log.metadata["run_end"]["clean"] == "false" for log in second)
    assert lines[1] == lines[2] and "pi_bad" in lines[2]


def _wait_for_growing_logs(folder: Path, n: int, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 300
    sizes: dict[Path, int] = {}
    while time.monotonic() < deadline and proc.poll() is None:
        logs = list(folder.glob("*.mcap"))
        grown = [p for p in logs if p in sizes and p.stat().st_size > sizes[p] + 4096]
        if len(logs) >= n and len(grown) >= n:
            return
        for p in logs:
            sizes.setdefault(p, p.stat().st_size)
        time.sleep(0.2)
    raise AssertionError(f"{n} logs never grew in {folder}: {list(folder.glob('*'))}")


@pytest.mark.slow
@pytest.mark.parametrize("how", ["sigterm to hil", "sigint to the process group"])
def test_an_interrupt_stops_every_child_and_every_log_ends_closed_with_log_aborted(tmp_path, how):
    """Ctrl-C reaches the whole process group; SIGTERM only hil, which passes it on. Either way
    each run ends "aborted", exit 130, and every log is complete, its last event log_aborted."""
    from hil.logs import open_log

    plan = tmp_path / "long.yaml"
    plan.write_text(SHORT.format(name="long", controllers="[ladrc, pi]", channel="long",
                                 assertions="  - {max: u_dc_max, below: 13.6 V}")
                    .replace("duration: 1.2 s", "duration: 600 s"))
    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(plan), "--json", "--jobs", "2",
                             "--log-dir", str(logs)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        _wait_for_growing_logs(logs, 2, proc)
        if how == "sigterm to hil":
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    runs = [json.loads(x) for x in out.strip().splitlines()]
    assert [(r["controller"], r["verdict"]) for r in runs] == [("ladrc", "aborted"), ("pi", "aborted")]
    for r in runs:
        log = open_log(r["log"])
        assert log.complete and log.frame_count > 0 and 0 < r["sim_time_s"] < 600
        events = log.events()
        assert events[-1]["kind"] == "log_aborted" and "the run stopped at t =" in events[-1]["detail"]
        assert any(e["kind"] == "verdict" and e["detail"] == "aborted" for e in events)
        assert log.metadata["run_end"]["clean"] == "false"


def _args(**kw) -> argparse.Namespace:
    base = {"jobs": None, "live": None, "interface": None, "channel": None, "bitrate": None}
    return argparse.Namespace(**{**base, **kw})


def test_jobs_default_the_cores_on_a_virtual_bus_one_on_another_or_live(tmp_path):
    (plan,) = load_plans([write_plan(tmp_path, "where")])
    for args, jobs in ((_args(), default_jobs()), (_args(jobs=3), 3), (_args(live=8765), 1),
                       (_args(interface="socketcan", channel="vcan0"), 1)):
        assert plan_jobs(args, [plan], [plan_bus(args, {}, plan)]) == jobs, args


def test_jobs_above_one_on_a_shared_bus_or_with_live_is_one_line_exit_2(tmp_path, capsys):
    plan = write_plan(tmp_path, "shared")
    assert main(["run", str(plan), "--interface", "socketcan", "--channel", "vcan0", "--jobs", "2"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == ("hil run: error: --jobs 2: " f"{plan} runs on --interface socketcan (flag) channel vcan0, "
                    "where runs in parallel would hear each other; use --jobs 1")
    assert main(["run", str(plan), "--live", "0", "--jobs", "2"]) == 2
    assert "--live shows one run at a time" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", str(plan), "--jobs", "0"])
    assert "expected a whole number >= 1, found '0'" in capsys.readouterr().err


def test_the_json_and_the_summary_give_the_peak_memory(tmp_path, capsys):
    plan = write_plan(tmp_path, "memory", controllers="[ladrc, pi]")
    assert main(["run", str(plan), "--no-log", "--json", "--jobs", "2"]) == 0
    runs = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert [r["controller"] for r in runs] == ["ladrc", "pi"] and all(r["peak_rss_mb"] > 0 for r in runs)
    assert main(["run", str(plan), "--no-log", "--jobs", "1"]) == 0
    summary = capsys.readouterr().out.strip().splitlines()[-1]
    assert re.fullmatch(r"2 of 2 runs passed; peak memory \d+ MiB in one process", summary), summary
