"""Sweep reports (hil.report._sweep) from results tables built by hand: a journal of JSON lines and
the same rows as Parquet; what counts (retries, worker deaths, cancelled points), pass rates, the
worst cases, the plots, and one-line errors that write nothing. (`hil sweep-report` on the command
line: tests/cli/test_sweep_report.py.)"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from hil.errors import ReportError
from hil.report import SweepReportOptions, make_sweep_report
from hil.report._sweep import (
    GRID_MAX,
    axis,
    choose_axes,
    counted,
    heatmap,
    histograms,
    outcome,
    pass_rates,
    read_results,
    scatter,
    worst_cases,
)


def row(point: int, controller: str = "ladrc", verdict: str = "pass", status: str = "done", u: Any = 12.5,
        attempt: int = 1, error: str | None = None, **params: Any) -> dict[str, Any]:
    """One results row as the engine writes it (docs/sweeps.md, "Sweep report")."""
    p = params or {"scenario.speed": f"{10 + point} km/h", "plant.overrides.bus.C_dc": "4700 uF"}
    return {"key": f"{point:016x}", "point": point, "params": p, "seed": 1000 + point, "plan": "fig5",
            "controller": controller, "verdict": verdict, "metrics": {"u_dc_max": u, "E_R": 0.0},
            "provenance": {"version": "0.1.0", "git_revision": "abc"}, "reproduce": f"hil run p{point}.yaml "
            f"--controller {controller}", "wall_time_s": 1.25, "attempt": attempt, "status": status, "error": error}


def journal(path: Path, rows: list[dict[str, Any]], tail: str = "") -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + tail, encoding="utf-8")
    return path


def parquet(path: Path, rows: list[dict[str, Any]], drop: tuple[str, ...] = ()) -> Path:
    """The rows flattened: param.<key>, metric.<name>, prov.<field> beside the plain columns."""
    pa = pytest.importorskip("pyarrow", reason="pyarrow: the sweep engine's dependency (results.parquet)")
    import pyarrow.parquet as pq

    flat = []
    for r in rows:
        f = {k: v for k, v in r.items() if k not in ("params", "metrics", "provenance") and k not in drop}
        f.update({f"param.{k}": v for k, v in r["params"].items()})
        f.update({f"metric.{k}": v for k, v in r["metrics"].items()})
        f.update({f"prov.{k}": v for k, v in r["provenance"].items()})
        flat.append(f)
    pq.write_table(pa.Table.from_pylist(flat), path)
    return path


FAST = SweepReportOptions(dpi=30)  # where the test reads no pixels

# a sweep of 6 points x 2 controllers with every outcome, a retry and a cancelled point
MIXED = [
    row(0, "ladrc"), row(0, "pi", verdict="fail", u=13.9),
    row(1, "ladrc", u=12.9), row(1, "pi", verdict="inconclusive", u=None),
    row(2, "ladrc", verdict="error", u=math.nan, error="non-finite controller output at t=1.2 s"),
    row(2, "pi", u=13.1),
    # point 3: the worker died, the retry finished (only the retry counts)
    row(3, "ladrc", verdict="error", status="worker_died", u=None, error="worker died (signal 9)"),
    row(3, "pi", verdict="error", status="worker_died", u=None, error="worker died (signal 9)"),
    row(3, "ladrc", u=13.5, attempt=2), row(3, "pi", u=12.0, attempt=2),
    # point 4: died twice
    row(4, "ladrc", verdict="error", status="worker_died", u=None, error="worker died (signal 9)"),
    row(4, "ladrc", verdict="error", status="worker_died", u=None, attempt=2, error="worker died (signal 9)"),
    # point 5: cancelled before it ran
    row(5, "pi", verdict="error", status="cancelled", u=None, error="cancelled"),
]


def test_what_counts_last_done_row_per_key_and_controller(tmp_path):
    rows = counted(read_results(journal(tmp_path / "journal.jsonl", MIXED)).rows)
    got = [(r.point, r.controller, outcome(r)) for r in rows]
    assert got == [(0, "ladrc", "pass"), (0, "pi", "fail"), (1, "ladrc", "pass"), (1, "pi", "inconclusive"),
                   (2, "ladrc", "error"), (2, "pi", "pass"), (3, "ladrc", "pass"), (3, "pi", "pass"),
                   (4, "ladrc", "worker_died"), (5, "pi", "cancelled")]
    assert [r.attempt for r in rows if r.point in (3, 4)] == [2, 2, 2]


def test_a_worker_death_does_not_supersede_a_done_row_for_a_point(tmp_path):
    """The engine may record a dead worker as one row for the point (no controller of its own)."""
    died = row(7, "", verdict="error", status="worker_died", u=None)
    rows = counted(read_results(journal(tmp_path / "j.jsonl", [died, row(7, "ladrc"), row(7, "pi")])).rows)
    assert [(r.controller, outcome(r)) for r in rows] == [("ladrc", "pass"), ("pi", "pass")]


def test_pass_rate_counts_only_done_pass_as_pass(tmp_path):
    rates = pass_rates(counted(read_results(journal(tmp_path / "journal.jsonl", MIXED)).rows))
    assert rates["overall"] == {"runs": 10, "passed": 5, "rate": 0.5, "outcomes": {
        "cancelled": 1, "error": 1, "fail": 1, "inconclusive": 1, "pass": 5, "worker_died": 1}}
    assert rates["per_controller"]["ladrc"] == {"runs": 5, "passed": 3, "rate": 0.6,
                                                "outcomes": {"error": 1, "pass": 3, "worker_died": 1}}
    assert rates["per_controller"]["pi"] == {"runs": 5, "passed": 2, "rate": 0.4,
                                             "outcomes": {"cancelled": 1, "fail": 1, "inconclusive": 1, "pass": 2}}


def test_a_pass_verdict_on_a_run_that_did_not_finish_is_not_a_pass(tmp_path):
    rows = counted(read_results(journal(tmp_path / "j.jsonl", [row(0, status="cancelled")])).rows)
    assert pass_rates(rows)["overall"]["passed"] == 0 and outcome(rows[0]) == "cancelled"


def test_worst_cases_no_value_first_then_highest(tmp_path):
    rows = counted(read_results(journal(tmp_path / "journal.jsonl", MIXED)).rows)
    worst = worst_cases(rows, "u_dc_max", 7)
    assert [(r.point, r.controller) for r in worst] == [
        (1, "pi"), (2, "ladrc"), (4, "ladrc"), (5, "pi"),  # null, NaN, none, none: in table order
        (0, "pi"), (3, "ladrc"), (2, "pi")]  # 13.9, 13.5, 13.1
    assert len(worst_cases(rows, "u_dc_max", 100)) == len(rows)  # nothing dropped
    no_metric = [r for r in rows if r.point == 0][:1]
    assert worst_cases(no_metric, "E_steer", 1) == no_metric  # a metric a row lacks: no value


def test_parquet_reads_as_the_journal(tmp_path):
    j = read_results(journal(tmp_path / "journal.jsonl", MIXED))
    q = read_results(parquet(tmp_path / "results.parquet", MIXED))
    def same(r):  # NaN != NaN: compare it as text
        return {**vars(r), "where": "", "metrics": {k: repr(v) for k, v in r.metrics.items()}}

    assert [same(r) for r in q.rows] == [same(r) for r in j.rows]
    assert pass_rates(counted(q.rows)) == pass_rates(counted(j.rows))
    assert [r.reproduce for r in worst_cases(counted(q.rows), "u_dc_max", 20)] == [
        r.reproduce for r in worst_cases(counted(j.rows), "u_dc_max", 20)]
    assert q.rows[0].params == MIXED[0]["params"] and q.rows[0].provenance == MIXED[0]["provenance"]
    assert q.rows[0].where == f"{tmp_path / 'results.parquet'}: row 1"


@pytest.mark.slow
def test_a_report_from_parquet(tmp_path):
    res = make_sweep_report(parquet(tmp_path / "results.parquet", MIXED), tmp_path / "rq", FAST)
    assert res.summary["source"] == str(tmp_path / "results.parquet") and res.summary["pass_rate"]["overall"][
        "passed"] == 5


def test_a_folder_reads_its_parquet_first_then_its_journal(tmp_path):
    journal(tmp_path / "journal.jsonl", MIXED)
    assert read_results(tmp_path).source == tmp_path / "journal.jsonl"
    parquet(tmp_path / "results.parquet", MIXED[:4])
    t = read_results(tmp_path)
    assert t.source == tmp_path / "results.parquet" and len(t.rows) == 4
    assert t.rows[0].params == MIXED[0]["params"] and t.rows[0].provenance == MIXED[0]["provenance"]


def test_a_torn_last_line_is_skipped_and_said(tmp_path):
    t = read_results(journal(tmp_path / "journal.jsonl", MIXED, tail='{"key": "00000000000000'))
    assert len(t.rows) == len(MIXED)
    assert t.notes == [f"{tmp_path / 'journal.jsonl'}:{len(MIXED) + 1}: the last line is cut short "
                       "(its writer was stopped mid-line); skipped"]
    res = make_sweep_report(tmp_path / "journal.jsonl", tmp_path / "r", FAST)
    assert "the last line is cut short" in res.markdown_path.read_text()
    # a last line without its newline that parses is a row
    t = read_results(journal(tmp_path / "j2.jsonl", MIXED[:1], tail=json.dumps(MIXED[1])))
    assert len(t.rows) == 2 and not t.notes


def test_report_files_and_contents(tmp_path):
    res = make_sweep_report(journal(tmp_path / "journal.jsonl", MIXED), tmp_path / "out",
                            SweepReportOptions(worst=3))
    names = sorted(p.name for p in res.files)
    assert names == ["report.json", "report.md", "sweep_heatmap.png", "sweep_histogram.png", "sweep_pass_fail.png"]
    for p in res.files:
        assert p.is_file() and p.stat().st_size > 0
        if p.suffix == ".png":
            with Image.open(p) as im:
                assert im.format == "PNG" and im.size[0] > 500
    s = json.loads((tmp_path / "out" / "report.json").read_text())
    assert s["pass_rate"]["overall"]["passed"] == 5 and s["runs"] == 10 and s["rows_read"] == len(MIXED)
    assert [w["point"] for w in s["worst"]] == [1, 2, 4]
    assert s["worst"][0]["u_dc_max"] is None and s["worst"][0]["reproduce"] == "hil run p1.yaml --controller pi"
    assert (s["x"], s["y"]) == ("scenario.speed", "plant.overrides.bus.C_dc")
    md = res.markdown_path.read_text()
    assert "| ladrc | 5 | 3 | 60.0 % |" in md and "| **all** | 10 | 5 | 50.0 % |" in md
    for w in s["worst"]:
        assert f"`{w['reproduce']}`" in md
    assert "| 1 | pi | inconclusive | no value | 11 km/h | 4700 uF | 1001 |" in md
    for name in ("sweep_heatmap", "sweep_pass_fail", "sweep_histogram"):
        assert f"![{name}]({name}.png)" in md


def test_default_axes_are_the_parameters_that_vary(tmp_path):
    rows = counted(read_results(journal(tmp_path / "j.jsonl", [
        row(i, mode="a", speed=f"{10 * i} km/h", c=f"{4700 + i} uF") for i in range(4)])).rows)
    keys = ["mode", "speed", "c"]
    assert choose_axes(keys, rows, SweepReportOptions()) == ("speed", "c")  # `mode` does not vary
    assert choose_axes(keys, rows, SweepReportOptions(y="speed")) == ("c", "speed")
    assert choose_axes(keys, rows, SweepReportOptions(x="mode")) == ("mode", "speed")
    assert choose_axes(["speed"], rows, SweepReportOptions(y="speed")) == ("speed", None)


def test_axes_in_display_units_and_categories(tmp_path):
    rows = counted(read_results(journal(tmp_path / "j.jsonl", [
        row(0, v="2.5 m/s", cap="0.0047 F", mode="b", d=0.3),
        row(1, v="36 km/h", cap="4700 uF", mode="a", d=0.5)])).rows)
    v = axis(rows, "v")
    assert v.label == "v / km/h" and v.values == pytest.approx([9.0, 36.0]) and not v.categories
    assert axis(rows, "cap").values == pytest.approx([4700.0, 4700.0])
    m = axis(rows, "mode")
    assert m.categories == ("a", "b") and m.values.tolist() == [1.0, 0.0]
    assert axis(rows, "d").label == "d" and axis(rows, "d").values.tolist() == [0.3, 0.5]


def test_si_numbers_the_engine_wrote_show_in_display_units(tmp_path):
    """The engine writes a converted parameter as an SI number with its unit in `units`
    (hil.plans._sweep): axes and the worst-case table show it in km/h and uF, from the journal
    and from the Parquet file the engine compacts it to."""
    from hil.plans._journal import compact
    from hil.plans._sweep import si_param

    given = [{"speed": "36 km/h", "C_dc": "4700 uF", "n": 3}, {"speed": "54 km/h", "C_dc": "3760 uF", "n": 4}]
    rows = [{**row(i, u=12.0 + i), "params": {k: si_param(v)[0] for k, v in g.items()},
             "units": {k: si_param(v)[1] for k, v in g.items() if si_param(v)[1] is not None}}
            for i, g in enumerate(given)]
    assert rows[0]["params"]["speed"] == pytest.approx(10.0) and rows[0]["units"] == {"speed": "m/s", "C_dc": "F"}
    folder = tmp_path / "sweep"
    folder.mkdir()
    journal(folder / "journal.jsonl", rows)
    sources = [folder / "journal.jsonl"]
    if importlib.util.find_spec("pyarrow"):
        sources.append(compact(folder, rows))
    for src in sources:
        counted_rows = counted(read_results(src).rows)
        speed = axis(counted_rows, "speed")
        assert speed.label == "speed / km/h" and speed.values == pytest.approx([36.0, 54.0])
        assert axis(counted_rows, "C_dc").values == pytest.approx([4700.0, 3760.0])
        assert axis(counted_rows, "n").values.tolist() == [3.0, 4.0]
        res = make_sweep_report(src, tmp_path / f"out_{src.suffix[1:]}", SweepReportOptions(x="speed", y="C_dc", dpi=30))
        md = res.markdown_path.read_text()
        assert "| 54 km/h | 3760 uF |" in md and "| 36 km/h | 4700 uF |" in md


def _grid_rows() -> list[dict[str, Any]]:
    """A 3 x 2 grid, 2 seeds a cell; the metric is speed + C/1000, one run without a value."""
    out, p = [], 0
    for speed in (10, 20, 30):
        for c in (4000, 5000):
            for _ in range(2):
                u = None if (speed, c, p % 2) == (20, 5000, 1) else speed + c / 1000 + (p % 2)
                out.append(row(p, u=u, speed=f"{speed} km/h", C_dc=f"{c} uF"))
                p += 1
    return out


def test_heatmap_of_a_grid_has_a_cell_per_value_with_the_mean(tmp_path):
    rows = counted(read_results(journal(tmp_path / "j.jsonl", _grid_rows())).rows)
    plot = heatmap(rows, axis(rows, "speed"), axis(rows, "C_dc"), "u_dc_max", Path("j.jsonl"))
    ax = plot.figure.axes[0]
    mesh = ax.collections[0].get_array()
    assert mesh.shape == (2, 3)  # rows: C_dc, columns: speed
    expected = np.array([[14.5, 24.5, 34.5], [15.5, 25.0, 35.5]])  # the cell with a missing run: the other's
    assert np.allclose(mesh, expected)
    assert [t.get_text() for t in ax.get_xticklabels()] == ["10", "20", "30"]
    marks = [ln for ln in ax.lines if ln.get_gid() == "no_value"]
    assert len(marks) == 1 and marks[0].get_xdata()[0] == 1 and marks[0].get_ydata()[0] == 1
    assert "1 cell(s) with a run without a value" in ax.get_title()


def test_heatmap_of_scattered_points_is_binned(tmp_path):
    rng = np.random.default_rng(3)
    rows_in = [row(i, u=float(s), speed=f"{s} km/h", C_dc=f"{c} uF")
               for i, (s, c) in enumerate(zip(rng.uniform(10, 60, 200), rng.uniform(3760, 5640, 200)))]
    rows = counted(read_results(journal(tmp_path / "j.jsonl", rows_in)).rows)
    x, y = axis(rows, "speed"), axis(rows, "C_dc")
    mesh = heatmap(rows, x, y, "u_dc_max", Path("j.jsonl")).figure.axes[0].collections[0]
    cells = mesh.get_array()
    assert 3 <= cells.shape[1] <= GRID_MAX and cells.shape[1] < 200
    # the metric is the speed: each column's mean lies within its bin's speeds
    edges = mesh.get_coordinates()[0, :, 0]
    for j in range(cells.shape[1]):
        col = cells[:, j].compressed()
        assert np.all((col >= edges[j] - 1e-9) & (col <= edges[j + 1] + 1e-9))


def test_scatter_and_histogram_show_every_run(tmp_path):
    rows = counted(read_results(journal(tmp_path / "journal.jsonl", MIXED)).rows)
    plot = scatter(rows, axis(rows, "scenario.speed"), axis(rows, "plant.overrides.bus.C_dc"), "u_dc_max",
                   Path("journal.jsonl"))
    shown = {}
    for ax in plot.figure.axes:
        for c in ax.collections:
            shown[(ax.get_title().split(":")[0], c.get_gid())] = len(c.get_offsets())
    assert sum(shown.values()) == len(rows)
    assert shown[("pi", "outcome_cancelled")] == 1 and shown[("ladrc", "outcome_worker_died")] == 1
    h = histograms(rows, "u_dc_max", Path("journal.jsonl"))
    labels = [t.get_text() for t in h.figure.axes[0].get_legend().get_texts()]
    assert labels == ["ladrc: 5 runs, 2 without a value", "pi: 5 runs, 2 without a value"]


def test_one_parameter_plots_over_the_metric(tmp_path):
    rows = [row(i, u=12.0 + i, speed=f"{10 * i} km/h") for i in range(5)]
    res = make_sweep_report(journal(tmp_path / "j.jsonl", rows), tmp_path / "o", FAST)
    assert (res.summary["x"], res.summary["y"]) == ("speed", None)
    assert all(p.is_file() for p in res.files)


# ---------------------------------------------------------------------------- errors


@pytest.mark.parametrize("content, message", [
    ("", "no rows (an empty results table)"),
    ("\n\n", "no rows (an empty results table)"),
    ("time,speed\n0,1\n", ":1: neither a results journal (JSON lines) nor a Parquet table"),
    ('[1, 2]\n', ":1: expected a JSON object (one results row), found list"),
    (json.dumps(row(0)) + "\nnot json\n" + json.dumps(row(1)) + "\n", ":2: not a JSON object (a damaged journal line)"),
    (json.dumps({k: v for k, v in row(0).items() if k != "verdict"}) + "\n", ":1: a results row without 'verdict'"),
    (json.dumps({**row(0), "metrics": [1]}) + "\n", ":1: 'metrics': expected a mapping, found list"),
    (json.dumps({**row(0), "verdict": None}) + "\n", ":1: 'verdict': expected a string, found None"),
])
def test_bad_journals_are_one_line_and_write_nothing(tmp_path, content, message):
    f = tmp_path / "journal.jsonl"
    f.write_text(content, encoding="utf-8")
    with pytest.raises(ReportError) as e:
        make_sweep_report(f, tmp_path / "out")
    assert message in str(e.value) and str(e.value).startswith(str(f)) and "\n" not in str(e.value)
    assert not (tmp_path / "out").exists()


def test_a_binary_file_is_neither(tmp_path):
    f = tmp_path / "x.bin"
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    with pytest.raises(ReportError, match="neither a results journal"):
        read_results(f)


def test_parquet_without_a_column(tmp_path):
    f = parquet(tmp_path / "results.parquet", MIXED, drop=("status",))
    with pytest.raises(ReportError) as e:
        read_results(f)
    assert str(e.value) == f"{f}: no column 'status' (docs/sweeps.md, \"Sweep report\": the row schema)"


def test_damaged_parquet(tmp_path):
    f = parquet(tmp_path / "results.parquet", MIXED)
    f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])  # PAR1 at the start, the footer gone
    with pytest.raises(ReportError, match="not a Parquet table pyarrow can read"):
        read_results(f)


def test_folder_with_neither(tmp_path):
    with pytest.raises(ReportError, match="a folder with neither results.parquet nor journal.jsonl"):
        read_results(tmp_path)


@pytest.mark.parametrize("opt, message", [
    (SweepReportOptions(metric="u_dc_mx"), "no metric 'u_dc_mx'; did you mean 'u_dc_max'? (metrics: E_R, u_dc_max)"),
    (SweepReportOptions(x="sped"), "--x sped: no such parameter; did you mean 'speed'?"),
    (SweepReportOptions(x="speed", y="scenario.speed"), "--x and --y name the same parameter, scenario.speed"),
    (SweepReportOptions(worst=0), "--worst 0: expected an integer >= 1"),
])
def test_bad_options_write_nothing(tmp_path, opt, message):
    f = journal(tmp_path / "journal.jsonl", MIXED)
    with pytest.raises(ReportError) as e:
        make_sweep_report(f, tmp_path / "out", opt)
    assert message in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "out").exists()


def test_ambiguous_parameter(tmp_path):
    f = journal(tmp_path / "j.jsonl", [row(0, **{"a.speed": 1, "b.speed": 2})])
    with pytest.raises(ReportError, match="--x speed: ambiguous, one of a.speed, b.speed"):
        make_sweep_report(f, tmp_path / "out", SweepReportOptions(x="speed"))


@pytest.mark.parametrize("outcomes", [("pass",), ("pass", "fail", "error")])
def test_report_tables_have_as_many_cells_as_headers(tmp_path, outcomes):
    rows = [row(i, verdict=v) for i, v in enumerate(outcomes)]
    md = make_sweep_report(journal(tmp_path / "j.jsonl", rows), tmp_path / "r", FAST).markdown_path.read_text()
    tables = [[ln for ln in block.splitlines() if ln.startswith("|")] for block in md.split("\n\n")]
    for lines in (t for t in tables if t):
        assert len({ln.strip().count("|") for ln in lines}) == 1, lines
