"""`hil ecu --controller`: its help lists the registry's controllers, whatever it holds."""

from __future__ import annotations

import re

import pytest

from hil.cli import main
from hil.controllers.registry import CONTROLLERS


def test_ecu_help_lists_every_registered_controller(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["ecu", "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help
    listed = re.search(r"a reference controller: ([a-z_, ]+) \(default ladrc\)", text)
    assert listed is not None, text
    assert listed.group(1).split(", ") == list(CONTROLLERS)
