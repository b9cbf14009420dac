"""The layers of docs/architecture.md, held by import-linter's layers contract in pyproject.toml:
each package imports only the ones below it, plant_rt nothing from hil."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_imports_only_downward(capsys: pytest.CaptureFixture[str]) -> None:
    from importlinter.cli import lint_imports

    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        rc = lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True, no_logo=True)
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "1 kept, 0 broken" in out
