"""Ctrl-C / SIGTERM as a flag the run loops poll, not an exception thrown at a random bytecode.

A KeyboardInterrupt raised inside a C callback (numba/llvmlite writing its cache, a ctypes
callback of a bus backend) is printed as "Exception ignored" and dropped, so a run interrupted
at that moment would carry on to its end and exit 0. A handler that only sets an Event cannot be
lost; the loops check it once per period and end the run as "aborted" with the log closed.
A second Ctrl-C raises KeyboardInterrupt at once, for a loop that is stuck somewhere else.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

_SIGNALS = tuple(n for n in ("SIGINT", "SIGTERM") if hasattr(signal, n))
_signalled = threading.Event()  # a SIGINT or SIGTERM arrived while `hil` ran (main returns 130)
_in_main = threading.Event()  # within interrupt_on_signals(): `hil`'s main is running


def signalled() -> bool:
    return _signalled.is_set()


@contextmanager
def _handlers(on_signal: Any) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # signals can only be handled in the main thread
        return
    previous = {n: signal.signal(getattr(signal, n), on_signal) for n in _SIGNALS}
    try:
        yield
    finally:
        for n, h in previous.items():
            signal.signal(getattr(signal, n), h)


@contextmanager
def remember_signals() -> Iterator[None]:
    """From the first line of `hil`'s main: SIGINT and SIGTERM are remembered (main returns 130),
    never lost and never a bare kill by SIGTERM while the command is still starting; a run loop
    that starts later (stop_on_signals) sees them. A second SIGINT raises KeyboardInterrupt."""
    _signalled.clear()

    def on_signal(signum: int, frame: Any) -> None:
        if _signalled.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        _signalled.set()

    _in_main.set()
    try:
        with _handlers(on_signal):
            yield
    finally:
        _in_main.clear()


@contextmanager
def interrupt_on_signals() -> Iterator[None]:
    """For a command that polls no flag (validate, report, ...): SIGINT and SIGTERM raise
    KeyboardInterrupt at once (main returns 130); one that came before raises on entry."""

    def on_signal(signum: int, frame: Any) -> None:
        _signalled.set()
        raise KeyboardInterrupt

    with _handlers(on_signal):
        if _signalled.is_set():
            raise KeyboardInterrupt
        yield


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """Within the block SIGINT and SIGTERM set the yielded Event (a second SIGINT raises
    KeyboardInterrupt); it starts set if a signal came before the block. The previous handlers
    come back on exit. Outside the main thread signals cannot be handled, so the Event is
    returned untouched and Ctrl-C behaves as before."""
    stop = threading.Event()
    if _in_main.is_set() and _signalled.is_set():
        stop.set()

    def on_signal(signum: int, frame: Any) -> None:
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        _signalled.set()
        stop.set()

    with _handlers(on_signal):
        yield stop
