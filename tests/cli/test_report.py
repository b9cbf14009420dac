"""`hil report` and `hil export` (hil.cli._report) on synthetic run logs: the default output folder
and listing, export round trips, the format from the suffix, one-line errors. (The report itself:
tests/report/test_report.py, which writes the logs.)"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.logs import open_log
from tests.report.test_report import Written, write_run


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Written, Written]:
    d = tmp_path_factory.mktemp("runs")
    return write_run(d / "ladrc.mcap", "ladrc"), write_run(d / "pi.mcap", "pi", gain=1.2, runner_style=True)


@pytest.mark.slow
def test_cli_report_default_out_and_listing(two_runs, capsys) -> None:
    rc = main(["report", str(two_runs[0].path), str(two_runs[1].path)])
    lines = capsys.readouterr().out.splitlines()
    out = two_runs[0].path.parent / "ladrc-report"
    assert rc == 0 and lines[0] == str(out / "report.md")
    listed = {Path(ln.strip()) for ln in lines[1:]}
    assert out / "fig5a_u_dc.png" in listed and out / "report.json" in listed
    assert all(p.is_file() for p in listed)


@pytest.mark.parametrize("fmt_name", ["candump", "asc"])
def test_cli_export_round_trip(two_runs, tmp_path, capsys, fmt_name) -> None:
    out = tmp_path / f"run.{fmt_name}"
    rc = main(["export", str(two_runs[0].path), "--format", fmt_name, "--out", str(out)])
    assert rc == 0
    n = two_runs[0].frames_tx + two_runs[0].frames_rx
    assert capsys.readouterr().out.strip() == f"{n} frames -> {out}"
    reader = can.CanutilsLogReader(str(out)) if fmt_name == "candump" else can.ASCReader(str(out))
    back = list(reader)
    logged = open_log(two_runs[0].path).frames()
    assert len(back) == len(logged) == n
    assert [m.arbitration_id for m in back] == logged["id"].tolist()
    assert [m.is_rx for m in back] == (logged["direction"] == "rx").tolist()
    assert bytes(back[5].data) == bytes(logged["data"][5][: logged["dlc"][5]])


def test_cli_export_format_from_suffix(two_runs, tmp_path, capsys) -> None:
    out = tmp_path / "x.csv"
    assert main(["export", str(two_runs[1].path), "--out", str(out)]) == 0
    assert out.read_text().startswith("timestamp,")
    capsys.readouterr()


def _one_error(capsys, argv: list[str]) -> str:
    rc = main(argv)
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2, cap
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    return lines[0]


def test_cli_error_paths(two_runs, tmp_path, capsys) -> None:
    missing = tmp_path / "nope.mcap"
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    for argv in (["report", str(missing)], ["export", str(missing), "--format", "asc"]):
        assert f"{missing}: no such file" in _one_error(capsys, argv)
    for argv in (["report", str(text)], ["export", str(text), "--format", "csv"]):
        assert f"{text}: not an MCAP file" in _one_error(capsys, argv)
    line = _one_error(capsys, ["export", str(two_runs[0].path), "--format", "cnadump"])
    assert "'cnadump'" in line and "did you mean 'candump'?" in line
    line = _one_error(capsys, ["export", str(two_runs[0].path), "--format", "pcap"])
    assert "'pcap'" in line and "candump, asc, blf, csv" in line
    assert "--format is required" in _one_error(capsys, ["export", str(two_runs[0].path)])
    # several logs, one bad: nothing is written
    out = tmp_path / "never"
    assert str(missing) in _one_error(capsys, ["report", str(two_runs[0].path), str(missing), "--out", str(out)])
    assert not out.exists()
