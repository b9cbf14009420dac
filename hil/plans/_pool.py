"""The local process pool behind `hil run --jobs N` (and, next, `hil sweep --engine local`):
tasks in, results out in task order, at most `jobs` of them computing at once.

Each task runs in a process of its own, started for it and ended with it, so that a run's memory
goes with its process and its peak RSS is its own. A task may hand a partial result to its group
and wait for the reply (Worker.exchange): a plan's controllers keep their logs open while the
parent, holding what their comparisons read, joins them (hil.plans._runner). A process that waits
does not count against `jobs`, so a group larger than `jobs` cannot deadlock.

Start method "fork" (docs/test_plans.md, "Parallel runs", has the figures): a child is ready in
~10-20 ms with the parent's modules and compiled plant kernel, against ~0.7 s per child with
"forkserver" (imports shared, the kernel loaded from numba's cache in each child) and ~2.5 s with
"spawn". Fork is safe here because the parent forks while it runs a single thread: it opens no bus
(a real bus or a live view runs with --jobs 1), the plant kernel uses no numba threading layer,
and OpenBLAS's idle worker is handled by its own atfork handlers. When the caller runs other
Python threads (a live view, a python-can notifier, pytest plugins), fork could copy a lock in
use, so the pool takes "forkserver" instead: the server forks from a clean single-threaded
process.

Signals: SIGINT and SIGTERM are blocked while a child is started, and the child unblocks them once
its own handler is in, so a Ctrl-C never lands in a half-started child. In the child they set the
flag Worker.stop() returns (the run loop polls it every period); the parent sends SIGTERM to every
child on its own stop() and when it is closed early. A child that still runs STOP_GRACE_S after
that is killed. The parent sends SIGTERM only once the child has said "ready" (its handler in):
a forkserver child does not inherit the parent's blocked mask, and SIGTERM's default would kill
it before its task began.
"""

from __future__ import annotations

import os
import pickle
import resource
import signal
import threading
import time
import traceback
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing import connection, get_context
from typing import Any

from hil.errors import HilError

__all__ = ["Cancelled", "Task", "TaskResult", "Worker", "default_jobs", "peak_rss_mb", "run_tasks"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)
CANCELLED = "the run was stopped before its plan's verdicts"  # what a run waiting for its group is told
STOP_GRACE_S = 30.0  # s a stopped child has to close its log before it is killed
_POLL_S = 0.1  # s between two looks at stop() while the children run
# what a forkserver imports once for all its children
PRELOAD = ["numpy", "can", "cantools", "hil.plans", "plant_rt.model"]


class Cancelled(Exception):
    """What Worker.exchange raises when the pool closes before the task's group was joined."""


@dataclass(frozen=True)
class Task:
    fn: Callable[..., Any]  # fn(worker, *args) in the child; module-level, as it may be pickled
    args: tuple[Any, ...] = ()
    group: Hashable | None = None  # tasks joined together (a plan's controllers); None: alone
    name: str = ""  # what a line about the task names ("fig8_cyclic_60s / pi")


@dataclass
class TaskResult:
    """One task's end, or (status "partial", only in a join) what it handed Worker.exchange."""

    status: str  # "done" | "raised" | "died" | "cancelled" (never started: stop, or its group failed) | "partial"
    value: Any = None  # done: what fn returned; partial: what it handed exchange()
    error: BaseException | None = None  # raised: the exception (a stand-in when it does not pickle)
    detail: str = ""  # raised: where it was raised ("file:line"); died: how ("killed by SIGKILL")
    peak_rss_mb: float | None = None  # done, raised: the child's peak RSS (peak_rss_mb) at its end


def peak_rss_mb() -> float:
    """This process's peak resident set size so far, in MiB (getrusage's ru_maxrss, KiB on Linux);
    a forked process counts the pages it shares with its parent from the start."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def default_jobs() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


# ------------------------------------------------------------------------------------ the child

class Worker:
    """What a task sees of the pool in its process: the stop flag, progress sent to the parent,
    the exchange with its group."""

    def __init__(self, conn: Any) -> None:
        self._conn = conn
        self._flag = threading.Event()
        self.why = ""  # what set the flag: "SIGINT", "SIGTERM", "the parent process ended"
        self._ppid = os.getppid()
        self._calls = 0

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.why = self.why or signal.Signals(signum).name
        self._flag.set()

    def stop(self) -> bool:
        """True once SIGINT or SIGTERM came, or the parent ended (looked at every 1024 calls:
        a syscall per control period is not free)."""
        if not self._flag.is_set():
            self._calls += 1
            if self._calls % 1024 == 0 and os.getppid() != self._ppid:
                self.why = "the parent process ended"
                self._flag.set()
        return self._flag.is_set()

    def progress(self, *args: Any) -> None:
        """Hand args to the parent's on_progress (with this task's index first)."""
        self._conn.send(("progress", args))

    def exchange(self, partial: Any) -> Any:
        """Hand `partial` to the group and wait for the join's reply. A reply that is an exception is
        raised here; Cancelled when the pool closed first, EOFError when the parent is gone."""
        self._conn.send(("partial", partial))
        while not self._conn.poll(_POLL_S):
            if os.getppid() != self._ppid:
                raise EOFError("the parent process ended before the group's reply")
            if self._flag.is_set():  # stopped before the parent read the partial: no reply will come
                raise Cancelled(CANCELLED)
        kind, value = self._conn.recv()
        if kind == "abort" or isinstance(value, BaseException):
            raise value
        return value


def _child(conn: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    """A child's life: handlers in, signals unblocked, the task, its end sent to the parent."""
    worker = Worker(conn)
    for s in SIGNALS:
        signal.signal(s, worker._on_signal)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)
    try:
        conn.send(("ready",))  # from now on a SIGTERM sets the flag
    except OSError:
        return  # the parent is gone
    try:
        msg: tuple[Any, ...] = ("done", fn(worker, *args), "")
    except BaseException as e:  # noqa: BLE001 - the parent decides what it means
        msg = ("raised", _portable(e), _where(e))
    try:
        try:
            conn.send((*msg, peak_rss_mb()))
        except (pickle.PicklingError, TypeError, AttributeError) as e:  # a value that does not pickle
            conn.send(("raised", RuntimeError(f"its result does not pickle: {e}"), "", peak_rss_mb()))
    except OSError:  # the parent is gone: nobody to tell
        pass
    finally:
        conn.close()


def _portable(e: BaseException) -> BaseException:
    """e if it survives pickling (an exception whose __init__ takes other arguments than its
    message does not), else a stand-in with its message: a HilError keeps its exit status."""
    try:
        pickle.loads(pickle.dumps(e))
    except Exception:  # noqa: BLE001 - any failure means: send the stand-in
        return _stand_in(e)
    return e


def _stand_in(e: BaseException) -> BaseException:
    if isinstance(e, HilError):
        out = HilError(str(e))
        out.exit_status = e.exit_status
        return out
    return RuntimeError(f"{type(e).__name__}: {e}")


def _where(e: BaseException) -> str:
    frames = traceback.extract_tb(e.__traceback__)
    return f"{frames[-1].filename}:{frames[-1].lineno}" if frames else ""


# ------------------------------------------------------------------------------------ the parent

@dataclass(eq=False)  # one slot per task: compared by identity
class _Slot:
    index: int
    task: Task
    proc: Any = None
    conn: Any = None
    partial: TaskResult | None = None  # what it handed exchange(), until the join
    replied: bool = False
    result: TaskResult | None = None
    ready: bool = False  # the child's handlers are in: a SIGTERM sets its flag
    stop_due: bool = False  # asked to stop before it was ready: SIGTERM once it is

    @property
    def running(self) -> bool:
        """Started and computing: neither waiting for the join nor ended."""
        return self.proc is not None and self.partial is None and self.result is None


def _start_method(start: str | None) -> str:
    if start is not None:
        return start
    # fork copies every lock; with another thread running one may be held (see the module's doc)
    return "fork" if threading.active_count() == 1 else "forkserver"


def run_tasks(tasks: Sequence[Task], jobs: int, *,
              join: Callable[[Hashable, list[TaskResult]], list[Any]] | None = None,
              stop: Callable[[], bool] | None = None, on_progress: Callable[..., None] | None = None,
              start: str | None = None) -> Iterator[TaskResult]:
    """Run every task in a process of its own, at most `jobs` computing at once, and yield their
    results in task order, each as soon as it and those before it are in.

    join(group, members) is called once per group whose tasks hand partials, when every member
    has handed one (status "partial") or ended; it returns one reply per member, sent to those
    waiting. A task that raises a HilError fails its group (its running tasks get SIGTERM, the rest
    is cancelled). stop(): looked at while the tasks run; once true no task starts (the rest are
    "cancelled") and the running ones get SIGTERM. on_progress(index, *args): a Worker.progress
    call. start: the multiprocessing start method (default: see the module's doc).

    Closing the iterator early (a break, an exception) stops the children (SIGTERM; Cancelled in
    those waiting) and waits for them to end."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    pool = _Pool(list(tasks), jobs, join, stop, on_progress, get_context(_start_method(start)))
    try:
        yield from pool.results()
    finally:
        pool.close()


class _Pool:
    def __init__(self, tasks: list[Task], jobs: int, join: Any, stop: Any, on_progress: Any, ctx: Any) -> None:
        self.slots = [_Slot(i, t) for i, t in enumerate(tasks)]
        self.jobs, self.join, self.stop, self.on_progress, self.ctx = jobs, join, stop, on_progress, ctx
        self.next = 0  # the first task not yet started
        self.stopping = False
        self.failed: set[Hashable] = set()  # groups one of whose tasks raised: the rest is cancelled
        self.joined: set[Hashable] = set()
        if ctx.get_start_method() == "forkserver":
            ctx.set_forkserver_preload(PRELOAD)

    def results(self) -> Iterator[TaskResult]:
        out = 0
        while out < len(self.slots):
            if not self.stopping and self.stop is not None and self.stop():
                self._stop_all()
            self._start_more()
            while out < len(self.slots) and self.slots[out].result is not None:
                yield self.slots[out].result
                out += 1
            live = [s for s in self.slots if s.proc is not None and s.result is None]
            if live:
                ready = set(connection.wait([s.conn for s in live] + [s.proc.sentinel for s in live], _POLL_S))
                for s in live:
                    if s.conn in ready or s.proc.sentinel in ready:
                        self._read(s)
            self._join_ready()

    def _start_more(self) -> None:
        """Start tasks in order while fewer than `jobs` compute; after stop, or in a failed group,
        a task is cancelled instead (that needs no slot)."""
        while self.next < len(self.slots):
            s = self.slots[self.next]
            if self.stopping or s.task.group is not None and s.task.group in self.failed:
                s.result = TaskResult("cancelled")
            elif sum(x.running for x in self.slots) < self.jobs:
                self._start(s)
            else:
                return
            self.next += 1

    def _start(self, s: _Slot) -> None:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=_child, args=(child, s.task.fn, s.task.args), daemon=True,
                                name=f"hil-{s.task.name or 'task'}")
        main = threading.current_thread() is threading.main_thread()
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS) if main else None
        try:
            proc.start()
        except BaseException:
            parent.close()
            raise
        finally:
            if mask is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            child.close()
        s.proc, s.conn = proc, parent  # only a started process is the pool's to stop and reap

    def _read(self, s: _Slot) -> None:
        """Take what the child sent; a child that ended without its result died."""
        try:
            while s.result is None and s.conn.poll():
                kind, *rest = s.conn.recv()
                if kind == "ready":
                    s.ready = True
                    if s.stop_due:
                        _terminate(s)
                elif kind == "progress":
                    if self.on_progress is not None:
                        self.on_progress(s.index, *rest[0])
                elif kind == "partial":
                    s.partial = TaskResult("partial", value=rest[0])
                elif kind == "done":
                    s.result = TaskResult("done", value=rest[0], peak_rss_mb=rest[2])
                else:
                    s.result = TaskResult("raised", error=rest[0], detail=rest[1], peak_rss_mb=rest[2])
                    if isinstance(rest[0], HilError):
                        self._fail(s.task.group)
        except (EOFError, OSError):
            pass  # the pipe closed: the process is gone, told below
        if s.result is not None:
            s.proc.join(1.0)  # it sent its end and exits now (one that lingers is reaped by close())
        elif s.proc.exitcode is not None or not s.proc.is_alive():
            code = s.proc.exitcode
            how = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit status {code}"
            s.result = TaskResult("died", detail=how)

    def _fail(self, group: Hashable | None) -> None:
        """A task of `group` raised a HilError (bad input, a run that cannot start): the group
        cannot be judged, so its running tasks are stopped and the others cancelled. Another
        exception (a crash) is its task's alone."""
        if group is None:
            return
        self.failed.add(group)
        for s in self.slots:
            if s.task.group == group and s.running:
                _terminate(s)

    def _stop_all(self) -> None:
        self.stopping = True
        for s in self.slots:
            if s.running:
                _terminate(s)

    def _join_ready(self) -> None:
        groups: dict[Hashable, list[_Slot]] = {}
        for s in self.slots:
            if s.task.group is not None:
                groups.setdefault(s.task.group, []).append(s)
        for g, members in groups.items():
            waiting = [s for s in members if s.partial is not None and not s.replied]
            if g in self.joined or not waiting:
                continue
            if not all(s.partial is not None or s.result is not None for s in members):
                continue
            self.joined.add(g)
            entries = [s.partial if s.partial is not None and s.result is None else s.result for s in members]
            replies = self.join(g, entries) if self.join is not None else [None] * len(members)
            for s, reply in zip(members, replies):
                if s in waiting and s.result is None:
                    _send(s, "reply", reply)
                s.replied = True

    def close(self) -> None:
        """Stop what still runs, let it close its logs, and reap every child."""
        alive = [s for s in self.slots if s.proc is not None and s.proc.exitcode is None]
        for s in alive:
            if s.partial is not None and not s.replied:
                _send(s, "abort", Cancelled(CANCELLED))
                s.replied = True
            elif s.result is None:
                _terminate(s)
        deadline = time.monotonic() + STOP_GRACE_S
        try:
            for s in alive:
                while s.stop_due and not s.ready and s.proc.exitcode is None and time.monotonic() < deadline:
                    if s.conn.poll(min(_POLL_S, max(0.0, deadline - time.monotonic()))):
                        self._read(s)  # its "ready" sends the SIGTERM
                s.proc.join(max(0.0, deadline - time.monotonic()))
        finally:  # a second Ctrl-C, or the grace is over: nothing is left running
            for s in alive:
                if s.proc.exitcode is None:
                    s.proc.kill()
                    s.proc.join()
            for s in self.slots:
                if s.conn is not None:
                    s.conn.close()


def _terminate(s: _Slot) -> None:
    if not s.ready:
        s.stop_due = True  # SIGTERM when it says ready (_read)
        return
    try:
        s.proc.terminate()  # SIGTERM: the child's flag, its run ends at the next period
    except (OSError, AttributeError):
        pass  # it has just ended


def _send(s: _Slot, kind: str, value: Any) -> None:
    try:
        s.conn.send((kind, value))
    except OSError:
        pass  # it died meanwhile: _read tells
