"""The local process pool (hil.plans._pool): results in task order, at most `jobs` computing,
groups joined (larger than `jobs` without a deadlock), a child that dies or raises, stop and an
early close, the start method, peak RSS. The plan runs on it: tests/cli/test_run_jobs.py."""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hil.errors import HilError, UnitError
from hil.plans import Cancelled, Task, run_tasks
from hil.plans._pool import _portable, _start_method

# ------------------------------------------------------------------ tasks (module level: they may be pickled)


def _echo(worker, value):
    return value


def _wait_for(worker, folder, me, other):
    """Return once `other` has begun too (a file each): only two tasks at once can both end."""
    Path(folder, me).touch()
    deadline = time.monotonic() + 120
    while not Path(folder, other).exists():
        assert time.monotonic() < deadline, f"{other} never ran beside {me}"
        time.sleep(0.01)
    return me


def _count_running(worker, folder, me):
    """The most tasks seen running at once, from marker files (a task holds one while it runs)."""
    mark = Path(folder, f"running-{me}")
    mark.touch()
    most = 0
    for _ in range(20):
        most = max(most, len(list(Path(folder).glob("running-*"))))
        time.sleep(0.005)
    mark.unlink()
    return most


def _exchange(worker, value):
    reply = worker.exchange(value * 10)
    return (value, reply)


def _die(worker):
    os.kill(os.getpid(), signal.SIGKILL)


def _raise(worker, error):
    raise error


def _until_stopped(worker, folder=None, me=""):
    if folder is not None:
        Path(folder, me).touch()
    deadline = time.monotonic() + 120
    while not worker.stop():
        assert time.monotonic() < deadline, "never stopped"
        time.sleep(0.01)
    return worker.why


def _waits_for_reply(worker, folder):
    Path(folder, "waiting").touch()
    try:
        worker.exchange(1)
    except Cancelled as e:
        Path(folder, "cancelled").write_text(str(e))
        raise
    return "replied"


def _allocate(worker, mib):
    a = np.ones(mib * 2**20 // 8)
    return float(a.sum())


def _progress(worker, n):
    for i in range(n):
        worker.progress("tick", i)
    return n


def _unpicklable(worker):
    return lambda: None


# ------------------------------------------------------------------ tests


def test_results_come_in_task_order_and_two_run_at_once(tmp_path):
    """Task 0 can end only once task 1 runs beside it; 2 and 3 are quick: the order is the tasks'."""
    tasks = [Task(_wait_for, (str(tmp_path), "a", "b")), Task(_wait_for, (str(tmp_path), "b", "a")),
             Task(_echo, (2,)), Task(_echo, (3,))]
    out = list(run_tasks(tasks, 2))
    assert [r.status for r in out] == ["done"] * 4
    assert [r.value for r in out] == ["a", "b", 2, 3]
    assert all(r.peak_rss_mb > 0 for r in out)


def test_no_more_than_jobs_compute_at_once(tmp_path):
    out = list(run_tasks([Task(_count_running, (str(tmp_path), i)) for i in range(6)], 2))
    assert [r.status for r in out] == ["done"] * 6
    assert max(r.value for r in out) <= 2


def test_a_group_larger_than_jobs_is_joined_once_and_every_member_gets_its_reply():
    seen = []

    def join(group, members):
        seen.append((group, [(m.status, m.value) for m in members]))
        return [sum(m.value for m in members) + i for i in range(len(members))]

    tasks = [Task(_exchange, (v,), group="g") for v in (1, 2, 3)] + [Task(_echo, ("alone",))]
    out = list(run_tasks(tasks, 2, join=join))
    assert seen == [("g", [("partial", 10), ("partial", 20), ("partial", 30)])]
    assert [r.value for r in out] == [(1, 60), (2, 61), (3, 62), "alone"]


def test_a_child_that_dies_is_named_and_the_others_go_on():
    joined = []

    def join(group, members):
        joined.append([m.status for m in members])
        return [None] * len(members)

    tasks = [Task(_exchange, (1,), group="g"), Task(_die, group="g"), Task(_echo, ("after",))]
    out = list(run_tasks(tasks, 2, join=join))
    assert [r.status for r in out] == ["done", "died", "done"]
    assert out[1].detail == "killed by SIGKILL" and out[0].value == (1, None) and out[2].value == "after"
    assert joined == [["partial", "died"]]


def test_an_exception_is_sent_back_with_where_it_was_raised():
    (r,) = run_tasks([Task(_raise, (ValueError("bad value"),))], 1)
    assert r.status == "raised" and isinstance(r.error, ValueError) and str(r.error) == "bad value"
    assert r.detail.endswith(f"{Path(__file__).name}:{_raise.__code__.co_firstlineno + 1}")


def test_an_exception_that_does_not_pickle_comes_back_as_a_stand_in():
    e = UnitError("a voltage", "'3 A'")  # its __init__ takes two arguments, its args hold one
    stand_in = _portable(e)
    assert isinstance(stand_in, HilError) and str(stand_in) == str(e) and stand_in.exit_status == e.exit_status
    assert type(_portable(KeyError("k"))) is KeyError
    (r,) = run_tasks([Task(_unpicklable)], 1)
    assert r.status == "raised" and "does not pickle" in str(r.error)


def test_a_hil_error_fails_its_group_the_others_are_stopped_and_cancelled(tmp_path):
    """A run that cannot start: its plan cannot be judged (the running member gets SIGTERM, the
    one not started is cancelled); a task of another group goes on."""
    tasks = [Task(_until_stopped, (str(tmp_path), "a"), group="g"), Task(_raise, (HilError("no bus"),), group="g"),
             Task(_echo, (1,), group="g"), Task(_echo, (2,))]
    out = list(run_tasks(tasks, 2))
    assert [r.status for r in out] == ["done", "raised", "cancelled", "done"]
    assert out[0].value == "SIGTERM" and str(out[1].error) == "no bus"


def test_a_crash_is_its_tasks_alone(tmp_path):
    tasks = [Task(_wait_for, (str(tmp_path), "a", "b"), group="g"), Task(_raise, (KeyError("bug"),), group="g"),
             Task(_wait_for, (str(tmp_path), "b", "a"), group="g")]
    assert [r.status for r in run_tasks(tasks, 2)] == ["done", "raised", "done"]


def test_stop_sends_sigterm_to_the_running_and_cancels_the_rest(tmp_path):
    stop = threading.Event()

    def progress(index, *args):
        stop.set()  # as soon as the first task says it runs

    tasks = [Task(_progress, (1,)), Task(_until_stopped), Task(_until_stopped), Task(_echo, (3,))]
    # jobs 2: the first ends, the second runs when stop() comes, so the third may or may not start
    out = list(run_tasks(tasks, 2, stop=stop.is_set, on_progress=progress))
    assert out[0].status == "done" and out[1].value == "SIGTERM" and out[-1].status == "cancelled"
    assert out[2].status == "cancelled" or out[2].value == "SIGTERM"
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize("start", ["fork", "forkserver"])
def test_a_stop_before_the_child_is_ready_still_stops_it_and_does_not_kill_it(start):
    """stop() true at the pool's second look, when a forkserver child (~0.7 s to start) has not
    put its handler in yet: its SIGTERM waits for its "ready", so the task ends by its flag
    (value "SIGTERM"), not by SIGTERM's default ("died")."""
    looks = iter([False])
    out = list(run_tasks([Task(_until_stopped)], 1, stop=lambda: next(looks, True), start=start))
    assert [(r.status, r.value) for r in out] == [("done", "SIGTERM")]
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize("start", ["fork", "forkserver"])
def test_closing_early_cancels_the_waiting_and_stops_the_running(tmp_path, start):
    """Also when the pool closes before it read the waiting run's partial (forkserver's slower
    start makes that the usual case): SIGTERM then cancels the wait."""
    tasks = [Task(_echo, (0,)), Task(_waits_for_reply, (str(tmp_path),), group="g"),
             Task(_until_stopped, (str(tmp_path), "running"), group="g")]
    it = run_tasks(tasks, 3, start=start)
    assert next(it).value == 0
    deadline = time.monotonic() + 120
    # the third runs, so the second waits for the group (a child that has not started yet dies of
    # the SIGTERM: that is no run stopped before its verdicts)
    while not ((tmp_path / "running").exists() and (tmp_path / "waiting").exists()):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    it.close()
    assert (tmp_path / "cancelled").read_text() == "the run was stopped before its plan's verdicts"
    assert multiprocessing.active_children() == []


def test_progress_reaches_the_parent_with_the_tasks_index():
    calls = []
    out = list(run_tasks([Task(_progress, (2,)), Task(_progress, (1,))], 2,
                         on_progress=lambda i, *a: calls.append((i, *a))))
    assert [r.value for r in out] == [2, 1]
    assert sorted(calls) == [(0, "tick", 0), (0, "tick", 1), (1, "tick", 0)]


def test_peak_rss_is_the_childs_own():
    small, big = run_tasks([Task(_allocate, (1,)), Task(_allocate, (256,))], 1)
    assert big.peak_rss_mb >= 256 and big.peak_rss_mb - small.peak_rss_mb >= 200


def test_fork_only_from_a_single_thread_and_forkserver_works():
    # another test of this process may have left a thread (pytest's workers run many): then
    # forkserver already
    alone = threading.active_count() == 1
    assert _start_method(None) == ("fork" if alone else "forkserver") and _start_method("spawn") == "spawn"
    ready, done = threading.Event(), threading.Event()
    t = threading.Thread(target=lambda: (ready.set(), done.wait(60)))
    t.start()
    try:
        ready.wait(60)
        assert _start_method(None) == "forkserver"
    finally:
        done.set()
        t.join()
    out = list(run_tasks([Task(_echo, ("served",)), Task(_exchange, (4,), group="g")], 2, start="forkserver"))
    assert [r.value for r in out] == ["served", (4, None)]


def test_jobs_below_one_is_refused():
    with pytest.raises(ValueError):
        list(run_tasks([Task(_echo, (1,))], 0))
