"""A report's figures drawn on two processes where there are two cores.

A figure is ~0.1 s to build and most of a second to save (text, Agg), which threads would take
in turns (the GIL), and importing matplotlib takes about a second before the first. So
`Drawing` forks before the logs are read: the fork imports the figures module (matplotlib)
while this process reads; `start()` hands it what was read (pickled into a temporary file, whose
name goes down a pipe), the caller goes on with its tables, `finish()` imports matplotlib here
too, and then both take the next figure from one pipe of figure
numbers (a byte each, dearest first, written by the fork), so neither waits while the other has
work. The fork sends back what report.md needs of each figure it wrote; any it did not report
(it failed or died) this process makes again, so that an error is raised here. This module
imports no matplotlib: the import is the work it hands over.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ._figures import Saved
    from ._report import ReportOptions, RunData

MAX_FIGURES = 255  # a figure's number is one byte on the pipe


class Drawing:
    """Use as `with Drawing() as d: runs = ...read...; d.start(runs, names, opt, out); ...;
    saved = d.finish()`. Leaving the block without start() (a bad log) lets the fork go with
    nothing drawn."""

    def __init__(self) -> None:
        self._pid: int | None = None
        self._payload: str | None = None  # the file the runs are handed over in
        self._work: tuple[list[RunData], list[str], ReportOptions, Path] | None = None
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        if cores < 2 or not hasattr(os, "fork"):
            return
        runs_r, self._runs_w = os.pipe()
        self._todo_r, todo_w = os.pipe()
        self._done_r, done_w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the fork: never back into the caller, out without the parent's exit handlers
            ok = False
            try:
                os.close(self._runs_w)
                os.close(self._done_r)
                _fork(runs_r, todo_w, self._todo_r, done_w)
                ok = True
            finally:
                os._exit(0 if ok else 1)
        for fd in (runs_r, todo_w, done_w):
            os.close(fd)
        self._pid = pid

    def start(self, runs: Sequence[RunData], names: Sequence[str], opt: ReportOptions, out_dir: Path) -> None:
        """Hand the runs to the fork, which starts drawing; finish() draws the rest here."""
        self._work = (list(runs), list(names), opt, Path(out_dir))
        if self._pid is None:
            return
        # The runs go through a file, the pipe carrying only its name: a pipe holds 64 kB, and
        # ~12 MB written into it in pieces would wait on the fork's import, or on this thread's.
        fd, self._payload = tempfile.mkstemp(prefix="sbw-hil-report-", suffix=".pickle")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(self._work, f, protocol=pickle.HIGHEST_PROTOCOL)
        runs_w, self._runs_w = self._runs_w, None
        try:
            os.write(runs_w, os.fsencode(self._payload))
        except BrokenPipeError:  # the fork is gone: this process draws what it did not
            pass
        finally:
            os.close(runs_w)

    def finish(self) -> list[Saved]:
        """Every figure of the report built and saved into out_dir, in the page's order."""
        from . import _figures

        if self._work is None:
            raise RuntimeError("Drawing.finish() before start()")
        runs, names, opt, out_dir = self._work
        if self._pid is None:
            return [s for s in (_figures.make(r, out_dir, opt.dpi) for r in _figures.recipes(runs, names, opt))
                    if s is not None]
        recipes = _figures.recipes(runs, names, opt)  # the fork makes the same list from the same data
        results: dict[int, Saved | None] = {}
        try:
            for i in _take(self._todo_r):
                results[i] = _figures.make(recipes[i], out_dir, opt.dpi)
        finally:
            lines = self._reap()
        for line in lines:
            try:
                i, saved = json.loads(line)
            except ValueError:  # a line cut short by a fork that died: its figure is made again below
                continue
            if isinstance(i, int) and 0 <= i < len(recipes):
                results[i] = None if saved is None else _figures.Saved(
                    saved["stem"], saved["title"], saved["caption"], tuple(saved["logs"]), Path(saved["path"]))
        for i in range(len(recipes)):
            if i not in results:
                results[i] = _figures.make(recipes[i], out_dir, opt.dpi)
        return [s for s in (results[i] for i in range(len(recipes))) if s is not None]

    def _reap(self) -> list[str]:
        """The fork's report lines, once it is gone."""
        if self._pid is None:
            return []
        if self._runs_w is not None:  # never drawn: the fork reads nothing and leaves
            os.close(self._runs_w)
            self._runs_w = None
        os.close(self._todo_r)
        with os.fdopen(self._done_r) as theirs:
            lines = theirs.read().splitlines()
        os.waitpid(self._pid, 0)
        self._pid = None
        if self._payload is not None:  # the fork removes it once read; not if it died first
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._payload)
            self._payload = None
        return lines

    def __enter__(self) -> Drawing:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self._reap()


def _take(fd: int) -> Iterator[int]:
    while True:
        b = os.read(fd, 1)  # one byte: a read from a pipe is atomic, so two readers never share one
        if not b:
            return
        yield b[0]


def _fork(runs_r: int, todo_w: int, todo_r: int, done_w: int) -> None:
    from . import _figures  # matplotlib: the second this process takes while the parent reads logs

    with os.fdopen(runs_r, "rb") as f:
        name = os.fsdecode(f.read())
    if not name:  # the parent gave up before drawing (a bad log): nothing to do
        os.close(todo_w)
        return
    with open(name, "rb") as f:
        runs, names, opt, out_dir = pickle.load(f)
    os.unlink(name)
    recipes = _figures.recipes(runs, names, opt)
    if len(recipes) <= MAX_FIGURES:
        os.write(todo_w, bytes(sorted(range(len(recipes)), key=lambda i: -recipes[i].cost)))  # < a pipe's buffer
    os.close(todo_w)  # reading past the last number: EOF, for both
    with os.fdopen(done_w, "w") as out:
        for i in _take(todo_r):
            saved = _figures.make(recipes[i], out_dir, opt.dpi)
            out.write(json.dumps([i, None if saved is None else _as_json(saved)]) + "\n")
            out.flush()


def _as_json(s: Saved) -> dict[str, Any]:
    return {"stem": s.stem, "title": s.title, "caption": s.caption, "logs": list(s.logs), "path": str(s.path)}
