"""python-can's configuration in the commands that open a bus (hil.cli._args.open_bus_from): a
misspelt interface named with its source. The autouse fixture no_python_can_config
(tests/conftest.py) leaves every test without a configuration; these set one on purpose:
environment variables, a config file put where python-can 4.6 looks (can.util.CONFIG_FILES)."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import can
import can.util
import pytest

from hil.cli import main


def _conf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, text: str) -> Path:
    """A python-can config file where python-can looks for one."""
    path = tmp_path / "can.conf"
    path.write_text(text)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(path)])
    return path


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("command", [["plant", "--duration", "0.1"], ["ecu", "--duration", "0.1"],
                                     ["doctor", "--seconds", "0.05"]])
def test_the_node_commands_name_a_misspelt_interface_with_its_source(tmp_path, monkeypatch, command):
    """hil plant/ecu (an error) and hil doctor (a finding) read python-can's configuration as can.Bus does."""
    conf = _conf(tmp_path, monkeypatch, "[default]\ninterface = socketcn\nchannel = vcan0\n")
    rc, out, err = _cli(command)
    needle = f"interface = socketcn in {conf} [default] (config file): unknown interface 'socketcn'; " \
             "did you mean 'socketcan'?"
    if command[0] == "doctor":
        assert rc == 1 and f"bus       FAILED: {needle}" in out
    else:
        assert rc == 2 and err.count("\n") == 1 and f"hil {command[0]}: error: {needle}" in err
    if command[0] == "doctor":  # the environment's interface over the file's, the file's channel kept
        monkeypatch.setenv("CAN_INTERFACE", "virtual")
        rc, out, err = _cli(command)
        assert "bus       ok: Virtual bus channel vcan0" in out
