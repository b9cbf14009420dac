"""Where a sweep's points run (`hil sweep --engine`): "local", the process pool of `hil run --jobs`
(hil.plans._pool: a process per point, fork or forkserver as the pool chooses), or "dask", Dask's
distributed scheduler: a local cluster bound to 127.0.0.1 (no dashboard) or a running one at
--address. docs/sweeps.md has the figures Dask was chosen over Ray on.

A task is a PointTask: the variant's plan YAML as text and the options of its run, nothing that
names a file on the client's disk but the plan's path, which only names it in messages (its
contract files, if any, are absolute in the text). A worker needs only the installed project.

What comes back is a PointEnd per attempt, as it arrives: "done" (the runs, whatever their
verdicts: a run that fails or errors on its own is a result), "worker_died" (its process died
under it: retried once, as attempt 2), "cancelled" (stopped by stop(): its runs were aborted).
A run that cannot start (a HilError: bad input) is raised as a SweepError naming the variant.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hil.errors import HilError, SweepError

from ._pool import Task, Worker, run_tasks

__all__ = ["ENGINES", "PointEnd", "PointTask", "run_point", "run_points"]

ENGINES = ("local", "dask")
_POLL_S = 0.1  # s between two looks at stop() and the futures


@dataclass(frozen=True)
class PointTask:
    index: int  # the point's index in the sweep
    name: str  # the variant's plan name
    text: str  # the variant's plan YAML
    path: str  # the plan it came from: what messages name
    controller: str | None = None  # run only this controller (and the ones its comparisons need)
    log_dir: str | None = None  # MCAP logs here, on the worker's filesystem; None: no logs
    attempt: int = 1


@dataclass
class PointEnd:
    task: PointTask
    status: str  # "done" | "worker_died" | "cancelled"
    runs: list[dict[str, Any]] = field(default_factory=list)  # one per controller run (run_point's)
    wall_time_s: float = 0.0
    error: str | None = None  # one line: why there are no runs (a crash, a death)


def run_point(task: PointTask, stop: Callable[[], bool] | None = None) -> tuple[list[dict[str, Any]], float]:
    """Load and run one variant; its runs as `hil run --json` objects with every numeric metric
    and each assertion's detail. Module level: it is pickled to the workers."""
    from ._plan import load_plan
    from ._runner import RunOptions, run_plan

    t0 = time.perf_counter()
    plan = load_plan(task.path, source=task.text.encode("utf-8"))
    opts = RunOptions(log_dir=Path(task.log_dir) if task.log_dir else None, controller=task.controller)
    res = run_plan(plan, opts, stop=stop)
    runs = []
    for out in res.runs:
        d = out.as_json()
        d["metrics"] = {k: _finite(v) for k, v in out.metrics.items() if isinstance(v, (int, float))}
        d["assertions"] = [{**a, "detail": r.detail} for a, r in zip(d["assertions"], out.results)]
        runs.append(d)
    return runs, time.perf_counter() - t0


def _finite(v: Any) -> Any:
    f = float(v)
    return f if math.isfinite(f) else None


def _ended(task: PointTask, runs: list[dict[str, Any]], wall: float) -> PointEnd:
    aborted = any(r["verdict"] == "aborted" for r in runs)
    return PointEnd(task, "cancelled" if aborted else "done", runs, wall)


def run_points(engine: str, tasks: Sequence[PointTask], jobs: int, *, address: str | None = None,
               stop: Callable[[], bool] | None = None) -> Iterator[PointEnd]:
    """Run every task on `engine` with `jobs` workers (a local cluster's size; ignored with an
    address); yield each attempt's end as it arrives. A point whose worker died is run once more."""
    if engine == "local":
        if address is not None:
            raise SweepError("--address needs a distributed engine (--engine dask)")
        return _local(tasks, jobs, stop)
    if engine == "dask":
        return _dask(tasks, jobs, address, stop)
    raise SweepError(f"--engine {engine!r}: expected one of {', '.join(ENGINES)}")


# ------------------------------------------------------------------------------------ local

def _in_pool(worker: Worker, task: PointTask) -> tuple[list[dict[str, Any]], float]:
    return run_point(task, worker.stop)


def _local(tasks: Sequence[PointTask], jobs: int, stop: Callable[[], bool] | None) -> Iterator[PointEnd]:
    todo = list(tasks)
    while todo:
        died: list[PointTask] = []
        results = run_tasks([Task(_in_pool, (t,), name=t.name) for t in todo], jobs, stop=stop)
        try:
            for t, r in zip(todo, results):
                if r.status == "done":
                    yield _ended(t, *r.value)
                elif r.status == "died":
                    end = PointEnd(t, "worker_died", error=f"its worker process died ({r.detail})")
                    yield end
                    if t.attempt == 1 and not (stop is not None and stop()):
                        died.append(replace(t, attempt=2))
                elif r.status == "raised":
                    if isinstance(r.error, HilError):
                        raise _bad(t, r.error)
                    yield PointEnd(t, "done", error=_crash(r.error, r.detail))
                # "cancelled": stopped before it started, nothing to record
        finally:
            results.close()
        todo = died


def _bad(task: PointTask, error: HilError) -> SweepError:
    """A run that cannot start: the user's to fix, one line naming the variant."""
    return SweepError(f"variant {task.name}: {error}")


def _crash(error: BaseException | None, where: str = "") -> str:
    return f"the run crashed: {type(error).__name__}: {error}" + (f" (at {where})" if where else "")


# ------------------------------------------------------------------------------------ dask

def _dask(tasks: Sequence[PointTask], jobs: int, address: str | None,
          stop: Callable[[], bool] | None) -> Iterator[PointEnd]:
    try:
        import dask
        from distributed import Client, KilledWorker, LocalCluster
    except ImportError as e:  # pragma: no cover - the [sweep] extra is not installed
        raise SweepError(f"--engine dask needs dask's distributed ({e}): pip install 'sbw-hil[sweep]'") from None

    # a worker that dies fails its task at once (KilledWorker), so that the death is recorded
    # and the point retried once here, not silently up to 3 times by the scheduler; the workers'
    # statistical profiler (a stack sample every 10 ms) is off: a run is a Python loop it would slow
    with dask.config.set({"distributed.scheduler.allowed-failures": 0, "distributed.worker.profile.enabled": False}):
        cluster = None
        try:
            if address is None:
                cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, worker_dashboard_address=None, silence_logs=50)
                client = Client(cluster)
            else:
                client = Client(address, timeout=10)
        except OSError as e:
            if cluster is not None:
                cluster.close()
            raise SweepError(f"--address {address}: cannot reach a Dask scheduler ({e})") from None
        try:
            pending = {client.submit(run_point, t, pure=False): t for t in tasks}
            while pending:
                if stop is not None and stop():
                    client.cancel(list(pending))  # runs in flight end with their worker: no rows
                    return
                ready = [f for f in pending if f.done()]
                if not ready:
                    time.sleep(_POLL_S)
                    continue
                for f in ready:
                    t = pending.pop(f)
                    if f.status == "finished":
                        yield _ended(t, *f.result())
                        continue
                    if f.status == "cancelled":  # the cluster went away under it
                        yield PointEnd(t, "cancelled", error="cancelled by the cluster")
                        continue
                    err = f.exception()
                    if isinstance(err, KilledWorker):
                        yield PointEnd(t, "worker_died", error="its worker process died (dask: KilledWorker)")
                        if t.attempt == 1:
                            again = replace(t, attempt=2)
                            pending[client.submit(run_point, again, pure=False)] = again
                    elif isinstance(err, HilError):
                        raise _bad(t, err)
                    else:
                        yield PointEnd(t, "done", error=_crash(err))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
