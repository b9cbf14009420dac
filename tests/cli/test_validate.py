"""`hil validate` and `hil list` (hil.cli._validate, hil.cli._list, hil.cli._args.load_plans_from),
run in process through hil.cli.main: plans from pipes, folders that are unreadable or hold no plans."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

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


def _unreadable(monkeypatch, folder: Path) -> None:
    """`folder` cannot be listed (as chmod 000 makes it, but also for root)."""
    real = os.scandir

    def scandir(path="."):
        if Path(path) == folder:
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)


def _one_error_line(capsys, *parts: str) -> str:
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for part in parts:
        assert part in err, err
    return err


@pytest.mark.parametrize("command", ["validate", "run", "list"])
def test_an_unreadable_folder_is_named(tmp_path, monkeypatch, capsys, command):
    (tmp_path / "a.yaml").write_text("duration: 1 s\n")
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "b.yaml").write_text("duration: 1 s\n")
    _unreadable(monkeypatch, sub)
    args = [command, str(tmp_path)] + (["--no-log"] if command == "run" else [])
    assert main(args) == 2
    _one_error_line(capsys, str(sub), "a readable folder", "Permission denied")


@pytest.mark.parametrize("command", ["validate", "run"])
def test_a_folder_without_plans(tmp_path, capsys, command):
    (tmp_path / "notes.txt").write_text("not a plan\n")
    (tmp_path / "empty").mkdir()
    assert main([command, str(tmp_path)]) == 2
    _one_error_line(capsys, f"no test plans in {tmp_path}")


def test_folders_take_yaml_and_yml_in_sub_folders(tmp_path, capsys):
    (tmp_path / "a.yaml").write_text("duration: 1 s\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.yml").write_text("duration: 2 s\n")
    assert main(["validate", str(tmp_path)]) == 0
    assert capsys.readouterr().out.count("ok ") == 2
    assert main(["list", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "a.yaml" in out and "b.yml" in out
