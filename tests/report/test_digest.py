"""hil report from a log's digest against a forced scan of the same log: report.json and every
figure series equal, for a short run (traces sample by sample) and one with more truth rows than
raw_limit (envelopes); the logs the report must scan: truncated, written without a digest, a
digest that does not parse or disagrees with the log, other options. Synthetic logs of
test_report.write_run; nothing depends on wall time."""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from hil.contract import load_contract
from hil.logs import DIGEST_ATTACHMENT, ONSETS_KEPT, Digest, Trace, open_log, validate
from hil.report._report import ReportOptions, RunData, make_report, read_run
from tests.report.test_report import write_run

SCAN = ReportOptions(use_digest=False)


@pytest.fixture(scope="module")
def contract():
    return load_contract()


def assert_same_run(a: RunData, b: RunData) -> None:
    """Every field the report and its figures use, traces as their plotted series."""
    for f in fields(RunData):
        if f.name in ("source",):
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, Trace):
            assert x.count == y.count and x.binned == y.binned, f.name
            (tx, vx), (ty, vy) = x.series(), y.series()
            np.testing.assert_array_equal(tx, ty, err_msg=f.name)
            assert list(vx) == list(vy)
            for k in vx:
                np.testing.assert_array_equal(vx[k], vy[k], err_msg=f"{f.name}.{k}")
        else:
            assert x == y, f.name


def both_reports(tmp_path: Path, logs: list[Path]) -> tuple[dict, dict]:
    a = make_report(logs, tmp_path / "digest")
    b = make_report(logs, tmp_path / "scan", SCAN)
    assert [r.source for r in a.runs] == ["digest"] * len(logs)
    assert [r.source for r in b.runs] == ["scan"] * len(logs)
    for x, y in zip(a.runs, b.runs):
        assert_same_run(x, y)
    assert sorted(p.name for p in a.files) == sorted(p.name for p in b.files)
    ja, jb = (json.loads((d / "report.json").read_text()) for d in (tmp_path / "digest", tmp_path / "scan"))
    return ja, jb


def test_short_run_report_from_the_digest_equals_the_scan(tmp_path, contract) -> None:
    w1 = write_run(tmp_path / "ladrc.mcap", "ladrc", contract=contract)
    w2 = write_run(tmp_path / "pi.mcap", "pi", gain=1.2, runner_style=True, contract=contract, chunk_size=64 * 1024)
    log = open_log(w1.path)
    assert DIGEST_ATTACHMENT in log.attachments
    validate(w1.path)  # the attachment is indexed and counted like any other
    ja, jb = both_reports(tmp_path, [w1.path, w2.path])
    assert ja == jb
    run = ja["runs"][0]
    assert run["bus"] and run["e2e"]["EcuCommand"]["WRONGCRC"] == 3 and run["regen_window"] is not None
    assert not read_run(w1.path).truth.binned


def test_envelope_run_report_from_the_digest_equals_the_scan(tmp_path, contract) -> None:
    w = write_run(tmp_path / "long.mcap", "ladrc", duration=9.0, frames=False, contract=contract,
                  chunk_size=32 * 1024)
    ja, jb = both_reports(tmp_path, [w.path])
    assert ja == jb
    run = read_run(w.path)
    assert run.truth.binned and run.truth.count == 9000 and run.regen_count == 2
    assert run.zoom_truth.count and not run.zoom_truth.binned


def test_a_flapping_flag_is_counted_past_its_first_onsets(tmp_path, contract) -> None:
    """A kind's onsets past the first ONSETS_KEPT are counted, not kept, in the digest and in a
    scan alike: the writer's memory stays flat in the run's length. Every other event is kept."""
    w = write_run(tmp_path / "traditional.mcap", "traditional", contract=contract, onsets=ONSETS_KEPT + 700)
    d = Digest.from_bytes(open_log(w.path).attachments[DIGEST_ATTACHMENT])
    kinds = [e["kind"] for e in d.events]
    assert kinds.count("braking") == ONSETS_KEPT and d.events_omitted == {"braking": 700}
    assert kinds.count("assertion") == 2 and kinds.count("verdict") == 1 and "fault_injected" in kinds
    assert d.events_total == len(kinds) + 700
    ja, jb = both_reports(tmp_path, [w.path])
    assert ja == jb
    run = ja["runs"][0]
    assert run["events_omitted"] == {"braking": 700} and run["verdict"] == "PASS"
    md = (tmp_path / "digest" / "report.md").read_text()
    assert f"braking: {ONSETS_KEPT + 700}" in md and "only counted: braking 700 more" in md


def test_digest_round_trip_and_damage(tmp_path, contract) -> None:
    w = write_run(tmp_path / "r.mcap", "ladrc", contract=contract)
    data = open_log(w.path).attachments[DIGEST_ATTACHMENT]
    d = Digest.from_bytes(data)
    assert d.to_bytes() == data  # nothing lost or added in the round trip
    with pytest.raises(ValueError, match="does not parse"):
        Digest.from_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="does not parse"):
        Digest.from_bytes(b"not a digest")


def test_truncated_log_scans(tmp_path, contract) -> None:
    w = write_run(tmp_path / "full.mcap", "ladrc", contract=contract, chunk_size=16 * 1024)
    cut = tmp_path / "cut.mcap"
    data = w.path.read_bytes()
    cut.write_bytes(data[: len(data) - 200])  # the footer and summary gone, the digest kept
    log = open_log(cut)
    assert not log.complete and DIGEST_ATTACHMENT in log.attachments
    assert read_run(cut).source == "scan"


def test_log_without_a_digest_scans(tmp_path, contract, monkeypatch) -> None:
    import hil.logs._mcap as M

    real = M.RunLogger.__init__
    monkeypatch.setattr(M.RunLogger, "__init__", lambda self, *a, **k: real(self, *a, **{**k, "digest": False}))
    w = write_run(tmp_path / "r.mcap", "ladrc", contract=contract)
    assert DIGEST_ATTACHMENT not in open_log(w.path).attachments
    assert read_run(w.path).source == "scan"


@pytest.mark.parametrize("how", ["garbage", "counts", "events"])
def test_digest_that_does_not_parse_or_disagrees_scans(tmp_path, contract, monkeypatch, how) -> None:
    real = Digest.to_bytes

    def bad(self: Digest) -> bytes:
        if how == "garbage":
            return b"PK\x03\x04" + bytes(100)
        if how == "counts":
            self.counts["/plant/truth"] += 1
        else:
            self.events = self.events[:-1]
        return real(self)

    monkeypatch.setattr(Digest, "to_bytes", bad)
    w = write_run(tmp_path / "r.mcap", "ladrc", contract=contract)
    monkeypatch.undo()
    assert DIGEST_ATTACHMENT in open_log(w.path).attachments
    run = read_run(w.path)
    assert run.source == "scan" and run.verdict == "PASS" and len(run.events) == 4


def test_other_options_or_another_dbc_scan(tmp_path, contract) -> None:
    w = write_run(tmp_path / "r.mcap", "ladrc", contract=contract)
    assert read_run(w.path).source == "digest"
    assert read_run(w.path, ReportOptions(bins=500)).source == "scan"
    assert read_run(w.path, ReportOptions(raw_limit=100)).source == "scan"
    # no contract in the writer: its cycle statistics know no DBC, the report's do
    plain = write_run(tmp_path / "plain.mcap", "ladrc")
    assert DIGEST_ATTACHMENT in open_log(plain.path).attachments
    assert read_run(plain.path).source == "scan"
