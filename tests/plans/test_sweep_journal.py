"""A sweep's results folder without runs (hil.plans._journal) and the values its rows carry
(hil.plans._sweep): one write per line, a torn last line skipped and cut off, Parquet columns of
one type each, parameters in SI, the point key."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from hil.errors import SweepError
from hil.plans import JOURNAL, PARQUET, compact, flatten_row, point_key, read_journal, si_value
from hil.plans._journal import Journal


def row(key: str, controller: str = "ladrc", **kw) -> dict:
    base = {"key": key, "point": 0, "params": {"scenario.speed": 8.3}, "seed": 1, "plan": "p", "controller": controller,
            "verdict": "pass", "metrics": {"u_dc_max": 12.5}, "provenance": {"version": "0.1.0", "seed": 1},
            "reproduce": "hil run x.yaml --controller ladrc", "wall_time_s": 1.0, "attempt": 1, "status": "done",
            "error": None}
    return {**base, **kw}


def test_a_torn_last_line_is_skipped_and_cut_off_before_appending(tmp_path):
    with Journal(tmp_path) as j:
        j.append([row("a"), row("a", "pi")])
    path = tmp_path / JOURNAL
    with open(path, "ab") as f:  # a kill in the middle of a write: half a line, no newline
        f.write(json.dumps(row("b"))[:40].encode())
    assert [r["controller"] for r in read_journal(path)] == ["ladrc", "pi"]
    with Journal(tmp_path) as j:  # a resumed sweep: the half line goes before anything is appended
        j.append([row("c")])
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b"" and all(json.loads(x) for x in lines[:-1])
    assert [r["key"] for r in read_journal(path)] == ["a", "a", "c"]


def test_a_bad_line_inside_the_journal_is_named(tmp_path):
    path = tmp_path / JOURNAL
    path.write_text(json.dumps(row("a")) + "\n{not json\n" + json.dumps(row("b")) + "\n")
    with pytest.raises(SweepError, match=r"journal.jsonl:2: not a journal row"):
        read_journal(path)
    path.write_text("[1, 2]\n")
    with pytest.raises(SweepError, match=r"journal.jsonl:1: .*key, controller, status"):
        read_journal(path)
    assert read_journal(tmp_path / "none.jsonl") == []


def test_compact_flattens_rows_into_one_type_per_column(tmp_path):
    rows = [row("a", params={"scenario.speed": 8.3, "plant.overrides.bus.source": "bench", "seed": 1}),
            row("b", verdict="error", status="worker_died", error="its worker process died", metrics={}, provenance={},
                params={"scenario.speed": 2.0, "plant.overrides.bus.source": "battery", "seed": 2}, attempt=1),
            row("c", params={"scenario.speed": 5, "plant.overrides.bus.source": 3, "seed": 3})]
    with Journal(tmp_path) as j:
        j.append(rows)
    out = compact(tmp_path)
    assert out == tmp_path / PARQUET and not (tmp_path / (PARQUET + ".tmp")).exists()
    t = pq.read_table(out)
    assert t.column_names[:11] == ["key", "point", "seed", "plan", "controller", "verdict", "reproduce",
                                   "wall_time_s", "attempt", "status", "error"]
    d = t.to_pydict()
    assert d["param.scenario.speed"] == [8.3, 2.0, 5.0]  # an int among floats: float64
    assert d["param.plant.overrides.bus.source"] == ["bench", "battery", "3"]  # a word among them: text
    assert d["param.seed"] == [1, 2, 3] and str(t.schema.field("param.seed").type) == "int64"
    assert d["metric.u_dc_max"] == [12.5, None, 12.5]
    assert d["prov.version"] == ["0.1.0", None, "0.1.0"]
    assert d["status"] == ["done", "worker_died", "done"] and d["error"][1] == "its worker process died"
    assert flatten_row(rows[0])["param.plant.overrides.bus.source"] == "bench"


def test_an_empty_journal_compacts_to_an_empty_table_with_the_row_columns(tmp_path):
    t = pq.read_table(compact(tmp_path, []))
    assert t.num_rows == 0 and "key" in t.column_names and "reproduce" in t.column_names


def test_parameters_in_si_and_the_point_key():
    assert si_value("30 km/h") == pytest.approx(30 / 3.6)
    assert si_value("4700 uF") == pytest.approx(4.7e-3)
    assert si_value("2.5") == 2.5 and si_value(0.4) == 0.4 and si_value(7) == 7
    assert si_value("bench") == "bench" and si_value(True) is True
    k = point_key("duration: 1 s\n", {"scenario.speed": "30 km/h"}, 1, None)
    assert len(k) == 16 and int(k, 16) >= 0
    assert k == point_key("duration: 1 s\n", {"scenario.speed": "30 km/h"}, 1, None)
    others = {point_key("duration: 2 s\n", {"scenario.speed": "30 km/h"}, 1, None),
              point_key("duration: 1 s\n", {"scenario.speed": "31 km/h"}, 1, None),
              point_key("duration: 1 s\n", {"scenario.speed": "30 km/h"}, 2, None),
              point_key("duration: 1 s\n", {"scenario.speed": "30 km/h"}, 1, "pi")}
    assert k not in others and len(others) == 4
