"""The `hil` command line: one module per command, registered in one place (hil.cli._main)."""

from __future__ import annotations

from typing import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """`hil ...`. The signal handlers come first, before the commands are even imported."""
    from ._interrupt import remember_signals, signalled

    try:
        with remember_signals():
            from ._main import run

            rc = run(argv)
    except KeyboardInterrupt:  # a signal before any command could catch it (e.g. while starting)
        import sys

        print("hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout's reader left (`hil run ... | head`): the logs are closed already
        import os
        import sys

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's advice: no flush error at exit
        return 141  # as a shell reports a process ended by SIGPIPE
    return 130 if signalled() and rc == 0 else rc
