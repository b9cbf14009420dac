"""`hil validate` and `hil list` (hil.cli._validate, hil.cli._list, hil.cli._args.load_plans_from),
run in process through hil.cli.main: plans from pipes, folders that are unreadable or hold no plans."""

from __future__ import annotations

import os

from hil.cli import main


def _pipe(data: bytes) -> int:
    r, w = os.pipe()
    os.write(w, data)
    os.close(w)
    return r


def test_validate_reads_a_plan_from_a_pipe(capsys):
    r = _pipe(b"name: piped\nduration: 1 s\n")  # hil validate /dev/stdin < plan.yaml
    try:
        assert main(["validate", f"/dev/fd/{r}"]) == 0
    finally:
        os.close(r)
    assert "piped (1 s" in capsys.readouterr().out
