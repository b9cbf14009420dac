"""Errors the command line turns into one line on stderr and exit status 2 (no traceback).

In its own module so that `python -m hil.cli._main` (where hil.cli._main runs as __main__) and the
subcommand modules raise and catch the same class.
"""


class UsageError(Exception):
    """Bad input the user can fix: a plan, a parameter, a DBC, a bus, a file."""
