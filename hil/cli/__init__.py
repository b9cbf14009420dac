"""The `hil` command line: one module per command, registered in one place."""

from ._main import main

__all__ = ["main"]
