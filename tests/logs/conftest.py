"""Fixtures of the log tests.

* ``require_tool("asc2log", ...)``: the path of each tool, found on PATH. A missing one skips the
  test with the package to install, except under CI (CI=1 or CI=true, as .ci/run sets): there
  the tools are installed before the tests, so a missing one fails the test instead.
* ``de_locale``: an environment for can-utils' asc2log in which it can read an ASC date. asc2log
  parses the `date` line under setlocale(LC_TIME, "de_DE") (or "en_US" for a date with am/pm)
  and uses the current time when that locale is missing, as it is on a minimal Debian; this
  compiles de_DE into a folder of the test session (localedef, LOCPATH) instead of touching the
  system.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

PACKAGES = {"asc2log": "can-utils", "log2asc": "can-utils", "canplayer": "can-utils", "candump": "can-utils",
            "cansend": "can-utils", "localedef": "libc-bin", "unshare": "util-linux"}


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true")


def missing(what: str) -> None:
    """Skip the test for want of `what`, or fail it under CI, where everything is installed."""
    if in_ci():
        pytest.fail(f"needs {what} (CI installs it: .ci/run)", pytrace=False)
    pytest.skip(f"needs {what}")


@pytest.fixture
def require_tool() -> Callable[..., list[str]]:
    def require(*tools: str) -> list[str]:
        paths = []
        for tool in tools:
            path = shutil.which(tool)
            if path is None:
                missing(f"{tool} (apt-get install {PACKAGES.get(tool, tool)})")
            paths.append(path)
        return paths

    return require


@pytest.fixture(scope="session")
def de_locale(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """os.environ plus LOCPATH naming a folder that holds the de_DE locale asc2log asks for."""
    localedef = shutil.which("localedef")
    source = Path("/usr/share/i18n/locales/de_DE")
    if localedef is None or not source.exists():
        missing("localedef and the de_DE locale source (apt-get install locales)")
    folder = tmp_path_factory.mktemp("locale")
    r = subprocess.run([localedef, "-i", "de_DE", "-f", "ISO-8859-1", str(folder / "de_DE")],
                       capture_output=True, text=True, timeout=120, check=False)
    if not (folder / "de_DE" / "LC_TIME").exists():
        pytest.fail(f"localedef could not build de_DE (exit {r.returncode}): {r.stderr}", pytrace=False)
    return {**os.environ, "LOCPATH": str(folder)}
