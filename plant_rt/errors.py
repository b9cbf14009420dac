"""The root of sbw-hil's error tree, and the did-you-mean hint every error message uses.

They live in the bottom layer because plant_rt imports nothing from hil, yet its ParamError
belongs to the same tree as every other error. The whole tree is drawn in hil/errors.py.
"""

from __future__ import annotations

import difflib
from typing import Iterable


class HilError(Exception):
    """Bad input the user can fix, or a run that could not start; the message names what and
    where. The command line prints it as one line and exits with `exit_status`."""

    exit_status = 2


class ParamError(HilError, ValueError):
    """A plant parameter name or value is wrong; the message says which and what was expected."""


def did_you_mean(word: object, choices: Iterable[str], cutoff: float = 0.6) -> str:
    """'; did you mean 'x'?' for the closest choice (a case slip first), else ''."""
    names = [c for c in choices if c]
    text = str(word)
    close = [c for c in names if c.lower() == text.lower()] or difflib.get_close_matches(text, names, n=1,
                                                                                          cutoff=cutoff)
    return f"; did you mean {close[0]!r}?" if close else ""
