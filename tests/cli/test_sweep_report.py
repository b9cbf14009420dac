"""`hil sweep-report` (hil.cli._sweep_report) on results tables built by hand: the default output
folder, the files it lists, --x/--y/--metric/--worst, and bad input as one line on stderr with
exit 2 and nothing written. (The report itself: tests/report/test_sweep_report.py.)"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from tests.report.test_sweep_report import MIXED, journal, row


def test_default_out_is_report_in_the_results_folder(tmp_path, capsys):
    journal(tmp_path / "journal.jsonl", MIXED)
    rc = main(["sweep-report", str(tmp_path), "--worst", "2", "--x", "C_dc", "--y", "speed"])
    lines = capsys.readouterr().out.splitlines()
    out = tmp_path / "report"
    assert rc == 0 and lines[0] == str(out / "report.md")
    listed = {Path(ln.strip()) for ln in lines[1:]}
    assert listed == {out / "report.json", out / "sweep_heatmap.png", out / "sweep_pass_fail.png",
                      out / "sweep_histogram.png"}
    s = json.loads((out / "report.json").read_text())
    assert (s["x"], s["y"], s["metric"]) == ("plant.overrides.bus.C_dc", "scenario.speed", "u_dc_max")
    assert len(s["worst"]) == 2


@pytest.mark.slow
def test_a_file_and_out_and_metric(tmp_path, capsys):
    f = journal(tmp_path / "j.jsonl", [row(i, u=12.0 + i) for i in range(3)])
    rc = main(["sweep-report", str(f), "--out", str(tmp_path / "o"), "--metric", "E_R"])
    assert rc == 0 and capsys.readouterr().out.splitlines()[0] == str(tmp_path / "o" / "report.md")
    assert json.loads((tmp_path / "o" / "report.json").read_text())["metric"] == "E_R"


@pytest.mark.parametrize("args, message", [
    (["{d}/nothing.jsonl"], "{d}/nothing.jsonl: No such file or directory"),
    (["{d}/empty.jsonl"], "{d}/empty.jsonl: no rows (an empty results table)"),
    (["{d}"], "{d}: a folder with neither results.parquet nor journal.jsonl"),
    (["{d}/good.jsonl", "--metric", "u_dc"], "no metric 'u_dc'; did you mean 'u_dc_max'?"),
    (["{d}/good.jsonl", "--x", "sped"], "--x sped: no such parameter; did you mean 'speed'?"),
    (["{d}/good.jsonl", "--worst", "0"], "--worst 0: expected an integer >= 1"),
    (["{d}/bad.jsonl"], "{d}/bad.jsonl:1: a results row without 'status'"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    d = tmp_path / "in"
    d.mkdir()
    (d / "empty.jsonl").write_text("")
    journal(d / "good.jsonl", MIXED)
    journal(d / "bad.jsonl", [{k: v for k, v in row(0).items() if k != "status"}])
    rc = main(["sweep-report", *[a.format(d=d) for a in args], "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("hil sweep-report: error: ") and message.format(d=d) in err and err.count("\n") == 1
    assert "Traceback" not in err and not (tmp_path / "out").exists()
