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


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """Within the block SIGINT and SIGTERM set the yielded Event (a second SIGINT raises
    KeyboardInterrupt). The previous handlers come back on exit. Outside the main thread
    signals cannot be handled, so the Event is returned untouched and Ctrl-C behaves as before."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def on_signal(signum: int, frame: Any) -> None:
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set()

    names = [n for n in ("SIGINT", "SIGTERM") if hasattr(signal, n)]
    previous = {n: signal.signal(getattr(signal, n), on_signal) for n in names}
    try:
        yield stop
    finally:
        for n, h in previous.items():
            signal.signal(getattr(signal, n), h)
