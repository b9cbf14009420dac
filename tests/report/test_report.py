"""hil report: reports from synthetic run logs written with RunLogger (one run, two runs overlaid,
a long run, a truncated log), the min/max decimation, and a report of real runner logs. No
assertion depends on wall time. (`hil report` / `hil export` on the command line:
tests/cli/test_report.py.)"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
import tracemalloc
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hil.cli import main
from hil.contract import E2EStatus
from hil.logs import RunLogger, open_log
from hil.report._report import (
    ENERGY_ROWS,
    ReportError,
    ReportOptions,
    Trace,
    _result,
    _verdict,
    fmt,
    ledger_mismatches,
    make_report,
    read_run,
)
from plant_rt.plant import Ledger, Plant

TRUTH_KEYS = tuple(Plant(jit=False).truth())
LEDGER_KEYS = tuple(Ledger.__dataclass_fields__)
PNG = b"\x89PNG\r\n\x1a\n"
CYCLE_MS = {0x100: 1, 0x101: 1, 0x200: 10, 0x201: 10, 0x300: 100}  # dbc/sbw_hil.dbc


@dataclass
class Written:
    """What a synthetic run wrote, to compare the report against."""

    path: Path
    final: dict[str, float] = field(default_factory=dict)
    frames_tx: int = 0
    frames_rx: int = 0
    e2e_errors: int = 0
    assertions: list[dict] = field(default_factory=list)
    logger: RunLogger | None = None  # still open (close=False): the test closes it
    metrics: dict[str, float] = field(default_factory=dict)  # of the verdict event


def write_run(path: Path, controller: str, *, duration: float = 3.0, dt: float = 1e-3, gain: float = 1.0,
              frames: bool = True, drop_fast_at: int | None = 1200, wrongcrc_at: tuple[int, ...] = (700, 701, 1900),
              chunk_size: int = 256 * 1024, close: bool = True, runner_style: bool = False, p_r: float = 0.0,
              contract: object = None, onsets: int = 0) -> Written:
    """A return-to-centre-like run: steer out, hold, return (cyclic every 6 s: the regen flag is set
    and P_rec > 0 for 2.2 <= t mod 6 < 2.8). Truth each dt, the DBC schedule on /can/frames each
    1 ms (when frames), ledger and /ecu/status each 10 ms. p_r: the braking resistor's peak power
    in the return (0: P_R = 0 throughout, and the final E_R is 0). contract: RunLogger's (with the
    packaged DBC's, the digest's cycle times are those the report reads: it uses the digest).
    onsets: "braking" onset events spread over the run (a flag that flaps, as the traditional
    drive's chopper request does)."""
    meta = {"run": {"plan": "synthetic_return", "controller": controller, "controller_name": controller.split("_")[0]},
            "parameters": {"bus.U_br": 13.6, "bus.u_dc_ref": 12.0}}
    w = Written(path)
    log = RunLogger(path, metadata=meta, chunk_size=chunk_size, contract=contract)
    n = round(duration / dt)
    per_ms = round(dt / 1e-3)
    E = dict.fromkeys(LEDGER_KEYS, 0.0)
    for k in range(n):
        t = (k + 1) * dt
        phase = math.fmod(t, 6.0)
        ret = 2.2 <= phase < 2.8  # the return-to-centre interval: SAT drives the PMSM
        delta = math.radians(9.0) * (min(max((phase - 0.2) / 1.0, 0.0), 1.0) if phase < 2.2
                                     else max(1.0 - (phase - 2.2) / 0.6, 0.0))
        p_ava = 25.0 * (1.0 - (phase - 2.2) / 0.6) if ret else 0.0
        p_rec = 0.7 * gain * p_ava
        rec = dict.fromkeys(TRUTH_KEYS, 0.0)
        rec.update(t=t, u_dc=12.0 + 0.8 * gain * p_ava / 25.0, i_q=-4.0 * p_ava / 25.0 if ret else 1.5,
                   omega_m=-25.0 if ret else 0.0, delta_f=delta, P_SAT_ava=p_ava, P_SAT=1.1 * p_ava,
                   P_rec=p_rec, P_R=p_r * p_ava / 25.0, v=30 / 3.6, stage=3 if ret else 1, quadrant=2 if ret else 1,
                   regen=int(ret), u_q=-3.0 if ret else 2.0, T_e=0.3 if ret else 0.2)
        rec["delta_cmd"] = delta
        log.truth(t, rec)
        E["E_rec_gross"] += p_rec * dt
        E["E_SAT_ava"] += p_ava * dt
        E["E_steer"] += 5.0 * dt
        E["E_rec_net"] = E["E_rec_gross"]
        E["t"] = t
        if frames:
            for j in range(per_ms):
                ms = k * per_ms + j
                ts = ms * 1e-3
                if ms % 10 == 0:
                    log.frame(ts, 0x200, bytes(8), "tx", "vcan0")
                    w.frames_tx += 1
                if ms != drop_fast_at:
                    log.frame(ts, 0x100, bytes([ms & 0xFF] * 8), "tx", "vcan0")
                    w.frames_tx += 1
                if ms % 100 == 2:
                    log.frame(ts, 0x300, bytes(8), "tx", "vcan0")
                    w.frames_tx += 1
                log.frame(ts + 2e-4, 0x101, bytes(7), "rx", "vcan0")
                w.frames_rx += 1
                status = E2EStatus.WRONGCRC if ms in wrongcrc_at else E2EStatus.OK
                w.e2e_errors += status is E2EStatus.WRONGCRC
                log.decoded(ts + 2e-4, "EcuCommand", {"VoltageQRef": rec["u_q"]}, status)
                if ms % 10 == 5:
                    log.frame(ts + 2e-4, 0x201, bytes(8), "rx", "vcan0")
                    w.frames_rx += 1
        if k % max(1, round(0.01 / dt)) == 0:
            log.ledger(t, {**E, "eta_rec": 100 * E["E_rec_net"] / E["E_SAT_ava"] if E["E_SAT_ava"] else 0.0})
            log.ecu_status(t, {"leso_disturbance": 1e4 * gain * p_ava, "leso_bus_voltage": rec["u_dc"] - 0.01,
                               "derating": 0, "state": "RUN"})
        if k == n // 3:
            log.event(t, "fault_injected", "PlantFast dropped for 1 ms", fault="drop")
    for i in range(onsets):
        log.event(duration * i / onsets, "braking", "onset")
    if not close:
        log.flush()  # what a killed writer leaves: chunks on disk, no summary
        w.logger = log
        return w
    # Final ledger: values unrelated to the traces, with all 12 logged digits significant, so a
    # report that integrates the traces itself (or rounds) cannot match.
    w.final = {key: (i + 1) * math.pi * 1.1 * gain + 1e-9 * i for i, key in enumerate(LEDGER_KEYS)}
    w.final["E_R"] = 0.0 if not p_r else 0.3 * p_r
    log.ledger(duration, w.final, final=True)
    log.ledger(duration, {**w.final, "E_rec_gross": -1.0})  # a periodic record after the final one
    log.pacing(duration, {"ticks": n, "deadline_misses": 0, "lateness_p99_us": 0.0, "mode": "lockstep",
                          "catch_up": "none"}, final=True)
    w.assertions = [
        dict(name="max(u_dc) < 13.6 V", passed=True, value=12.0 + 0.8 * gain, limit=13.6, unit="V", op="<",
             controller=controller, detail=""),
        dict(name="E_R = 0 J", passed=gain < 1.1, value=0.0, limit=0.0, unit="J", op="=",
             controller=controller, detail="" if gain < 1.1 else "E_R too high"),
    ]
    for a in w.assertions:
        if runner_style:  # as hil/runner.py logs them: the name as detail, no unit/op/controller
            log.event(duration, "assertion", a["name"], passed=a["passed"], value=a["value"], limit=a["limit"])
        else:
            log.event(duration, "assertion", a["detail"], **{k: v for k, v in a.items() if k != "detail"})
    ok = all(a["passed"] for a in w.assertions)
    w.metrics = {k: w.final[k] for k in ("E_SAT_ava", "E_rec_gross", "E_rec_net", "E_R", "eta_rec")}
    w.metrics.update(ledger_residual=w.final["residual"], u_dc_max=12.0 + 0.8 * gain, e2e_errors=5)
    if runner_style:
        log.event(duration, "verdict", "pass" if ok else "fail", metrics=w.metrics)
    else:
        log.event(duration, "verdict", "PASS" if ok else "FAIL", passed=ok, metrics=w.metrics)
    log.close()
    return w


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Written, Written]:
    d = tmp_path_factory.mktemp("runs")
    return write_run(d / "ladrc.mcap", "ladrc"), write_run(d / "pi.mcap", "pi", gain=1.2, runner_style=True)


@pytest.fixture(scope="module")
def report2(two_runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return make_report([w.path for w in two_runs], out)


def md_table(md: str, first_header: str) -> list[list[str]]:
    """Rows (cells as text) of the Markdown table whose header starts with first_header."""
    lines = md.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"| {first_header} |"))
    rows = []
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip().strip("|").split(" | ")])
    return rows


# ---------------------------------------------------------------------------- files and Markdown


def test_report_files_exist_and_markdown_links_every_image(report2) -> None:
    pngs = [f for f in report2.files if f.suffix == ".png"]
    stems = {p.stem for p in pngs}
    assert {"fig5a_u_dc", "zoom_regen", "fig5b_i_q", "fig5c_power", "fig5d_leso", "fig6_profile",
            "fig9b_energy"} <= stems
    assert not any(s.startswith(("fig7", "fig8")) for s in stems)  # 3 s runs are not long
    for p in pngs:
        data = p.read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, p
        assert "| synthetic_return: ladrc PASS, pi FAIL · " in Image.open(p).text["Title"], p  # its runs
    md = report2.markdown_path.read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(links) == sorted(p.name for p in pngs)  # every image, relative, nothing dangling
    assert all((report2.markdown_path.parent / link).is_file() for link in links)
    assert report2.markdown_path in report2.files and all(f.is_file() for f in report2.files)


def test_energy_table_is_the_logged_final_ledger(two_runs, report2) -> None:
    table = report2.tables["energy"]
    assert table.columns[3:] == ["ladrc", "pi"]
    md_rows = {r[0]: r for r in md_table(report2.markdown_path.read_text(), "term")}
    for col, w in enumerate(two_runs):
        logged = open_log(w.path).ledger_final()
        assert logged["final"] == 1
        for key, _, _ in ENERGY_ROWS:
            value = table.row(key)[3 + col]
            assert value == logged[key]  # exact, as logged
            assert value == pytest.approx(w.final[key], rel=1e-11)  # and it is the final record
            assert md_rows[key][3 + col] == fmt(value)
    assert table.row("E_rec_gross")[3:] != [-1.0, -1.0]  # not the periodic record after it
    exact = json.loads((report2.markdown_path.parent / "report.json").read_text())
    for run, w in zip(exact["runs"], two_runs):
        assert run["ledger"] == open_log(w.path).ledger_final()


def test_bus_statistics_against_the_dbc(two_runs, report2) -> None:
    bus = report2.tables["bus"]
    rows = {(r[0], r[1], r[3]): r for r in bus.rows}
    cols = {c: i for i, c in enumerate(bus.columns)}
    fast = rows[("ladrc", "PlantFast", "tx")]
    assert fast[cols["DBC cycle ms"]] == 1
    assert fast[cols["frames"]] == 2999  # one dropped
    assert fast[cols["min ms"]] == pytest.approx(1.0, abs=1e-9)
    assert fast[cols["max ms"]] == pytest.approx(2.0, abs=1e-9)
    assert fast[cols["gaps > 1.5 cycles"]] == 1
    assert fast[cols["period mean ms"]] == pytest.approx(2999 / 2998, abs=1e-9)  # 0..2999 ms, one frame missing
    for name, direction, cycle in (("EcuStatus", "rx", 10), ("PlantSlow", "tx", 10), ("PlantStatus", "tx", 100)):
        r = rows[("pi", name, direction)]
        assert r[cols["DBC cycle ms"]] == cycle
        assert r[cols["period mean ms"]] == pytest.approx(cycle, abs=1e-9)
        assert r[cols["max ms"]] == pytest.approx(cycle, abs=1e-9) and r[cols["gaps > 1.5 cycles"]] == 0
    cmd = rows[("ladrc", "EcuCommand", "rx")]
    assert cmd[cols["E2E errors"]] == two_runs[0].e2e_errors == 3
    assert cmd[cols["E2E statuses"]] == "WRONGCRC 3"
    pacing = report2.tables["pacing"]
    assert pacing.row("frames tx")[1:] == [w.frames_tx for w in two_runs]
    assert pacing.row("frames rx")[1:] == [w.frames_rx for w in two_runs]
    assert pacing.row("E2E errors on the bus (decoded frames)")[1:] == [3, 3]
    assert pacing.row("E2E errors at the receiver (metric e2e_errors)")[1:] == [5, 5]
    assert pacing.row("ticks")[1:] == [3000, 3000]


def test_assertions_and_verdict_from_events(two_runs, report2) -> None:
    runs = {r[0]: r for r in report2.tables["runs"].rows}
    assert runs["ladrc"][6] == "PASS" and runs["pi"][6] == "FAIL"
    assert runs["ladrc"][7:] == [2, 0, 0] and runs["pi"][7:] == [1, 1, 0]  # pass, fail, inconclusive
    table = report2.tables["assertions"]
    # ladrc's events carry unit, op and controller, so those columns are there
    assert table.columns == ["run", "assertion", "controller", "status", "value", "op", "limit", "unit", "reason"]
    rows = [dict(zip(table.columns, r)) for r in table.rows]
    assert [(r["run"], r["assertion"], r["status"]) for r in rows] == [
        ("ladrc", "max(u_dc) < 13.6 V", "PASS"), ("ladrc", "E_R = 0 J", "PASS"),
        ("pi", "max(u_dc) < 13.6 V", "PASS"), ("pi", "E_R = 0 J", "FAIL")]
    assert [rows[0][k] for k in ("value", "op", "limit", "unit")] == [pytest.approx(12.8), "<", 13.6, "V"]
    assert [rows[2][k] for k in ("value", "op", "limit", "unit")] == [pytest.approx(12.96), "", 13.6, ""]  # runner
    assert rows[2]["reason"] == ""  # and its detail (the name) is not repeated
    md = report2.markdown_path.read_text()
    assert "fault_injected" in md and "PlantFast dropped for 1 ms" in md


def test_metrics_table_is_the_verdict_event(two_runs, report2) -> None:
    m = report2.tables["metrics"]
    for col, w in enumerate(two_runs, start=1):
        logged = next(e for e in open_log(w.path).events() if e["kind"] == "verdict")["metrics"]
        assert {r[0]: r[col] for r in m.rows} == logged == w.metrics  # exact: events keep 17 digits
    run = report2.runs[0]
    assert ledger_mismatches(run) == []  # 17-digit metrics agree with the 12-digit ledger
    bad = replace(run, metrics={**run.metrics, "E_rec_gross": run.metrics["E_rec_gross"] * (1 + 1e-9)})
    assert [s.split()[0] for s in ledger_mismatches(bad)] == ["E_rec_gross"]


@pytest.mark.slow
def test_overlay_names_repeat_labels_with_the_log(tmp_path) -> None:
    a = write_run(tmp_path / "a.mcap", "ladrc", duration=0.5, frames=False)
    b = write_run(tmp_path / "b.mcap", "ladrc", duration=0.5, frames=False)
    res = make_report([a.path, b.path], tmp_path / "out")
    assert res.tables["energy"].columns[3:] == ["ladrc (a)", "ladrc (b)"]


# ---------------------------------------------------------------------------- long runs, decimation


@pytest.mark.slow
def test_trace_envelope_keeps_extremes_and_stays_small() -> None:
    n, bins = 400_000, 1000
    ns = np.arange(n, dtype=np.int64) * 1_000_000  # 1 ms samples
    y = np.sin(ns * 1e-9)
    y[234_567] = 50.0  # a one-sample pulse must survive decimation
    y[777] = -7.0
    tr = Trace(("y",), bins, 8000)
    tracemalloc.start()
    for a in range(0, n, 1000):
        tr.add(ns[a:a + 1000], y[a:a + 1000, None])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 1_000_000  # the samples themselves are 6.4 MB
    ts, ys = tr.series()
    # columns of a power-of-two width in ns, anchored at the first sample, between bins and 2 bins
    width = 1 << 19  # 0.52 ms x 2000 < 400 s <= 0.52 ms x 2 x 2000... the smallest that fits
    while (ns[-1] - ns[0]) // width >= 2 * bins:
        width *= 2
    col = ns // width
    assert tr.binned and len(ts) == 2 * (col[-1] + 1) and bins <= col[-1] + 1 < 2 * bins
    assert ys["y"].max() == 50.0 and ys["y"].min() == -7.0
    j = 345  # each column's min/max is that of its samples
    assert ys["y"][2 * j] == y[col == j].min() and ys["y"][2 * j + 1] == y[col == j].max()
    assert ts[2 * j] == pytest.approx((j + 0.5) * width * 1e-9)


def test_trace_drawn_with_fewer_columns_merges_aligned_groups_exactly() -> None:
    """series(columns): a plot with fewer pixels than columns gets groups of 2, 4, ... merged, each
    group's min and max those of its samples, its time the group's centre; a raw trace is as is."""
    rng = np.random.default_rng(5)
    ns = np.arange(300_000, dtype=np.int64) * 1_000_000 + 12_345
    y = rng.normal(size=(len(ns), 1))
    y[y[:, 0] > 3.5] = np.nan  # NaN samples do not erase a group
    tr = Trace(("y",), 1000, 8000)
    tr.add(ns, y)
    t_all, y_all = tr.series()
    assert tr.series(None)[0].tolist() == t_all.tolist() and tr.series(10**6)[0].tolist() == t_all.tolist()
    cols = len(t_all) // 2
    width = round((t_all[2] - t_all[0]) * 1e9)
    for limit in (cols - 1, cols // 3, 100):
        group = 1
        while cols > group * limit:
            group *= 2
        t, ys = tr.series(limit)
        assert 0 < len(t) // 2 <= limit and len(t) // 2 == -(-cols // group)
        col = (ns - ns[0]) // (width * group)
        for j in (0, 7, len(t) // 2 - 1):
            inside = y[col == j, 0]
            assert ys["y"][2 * j] == np.nanmin(inside) and ys["y"][2 * j + 1] == np.nanmax(inside)
            assert t[2 * j] == pytest.approx((ns[0] + (j + 0.5) * width * group) * 1e-9, abs=1e-9)
    raw = Trace(("y",), 1000, 8000)
    raw.add(ns[:5000], y[:5000])
    assert raw.series(10)[0].tolist() == raw.series()[0].tolist()  # samples are never merged


def test_trace_envelope_does_not_depend_on_blocks_or_the_end() -> None:
    rng = np.random.default_rng(3)
    ns = np.cumsum(rng.integers(500_000, 1_500_000, 30_000)).astype(np.int64)
    y = rng.normal(size=(len(ns), 2))
    y[rng.integers(0, len(ns), 50), 1] = np.nan
    whole = Trace(("a", "b"), 100, 500)
    whole.add(ns, y)
    for cuts in (7, 113, 2999):
        parts = Trace(("a", "b"), 100, 500)
        for a in np.array_split(np.arange(len(ns)), cuts):
            parts.add(ns[a], y[a])
        t1, y1 = whole.series()
        t2, y2 = parts.series()
        np.testing.assert_array_equal(t1, t2)
        for k in ("a", "b"):
            np.testing.assert_array_equal(y1[k], y2[k])
    # a prefix of the stream bins its columns as the whole does, until the width doubles
    head = Trace(("a", "b"), 100, 500)
    head.add(ns[:20_000], y[:20_000])
    assert head.binned and head.series()[0][0] == whole.series()[0][0] or head.series()[0][0] < whole.series()[0][0]


def test_short_trace_is_kept_sample_by_sample() -> None:
    tr = Trace(("a", "b"), 100, 500)
    ns = np.arange(400, dtype=np.int64) * 2_500_000
    vals = np.column_stack((np.arange(400.0), 2.0 * np.arange(400)))
    vals[3, 1] = np.nan
    tr.add(ns[:200], vals[:200])
    tr.add(ns[200:], vals[200:])
    tr.ns0 = -1_000_000_000
    ts, ys = tr.series()
    assert not tr.binned and len(ts) == 400 and ts[0] == 1.0
    np.testing.assert_array_equal(ys["a"], np.arange(400))
    assert math.isnan(ys["b"][3]) and ys["b"][5] == 10


@pytest.mark.slow
def test_long_run_gets_fig7_and_fig8(tmp_path) -> None:
    long_ladrc = write_run(tmp_path / "long_ladrc.mcap", "ladrc", duration=70.0, dt=0.01, frames=False)
    long_pi = write_run(tmp_path / "long_pi.mcap", "pi", duration=70.0, dt=0.01, frames=False, gain=0.5)
    opt = ReportOptions(bins=400, raw_limit=1000)
    res = make_report([long_ladrc.path, long_pi.path], tmp_path / "out", opt)
    stems = {p.stem for p in res.files if p.suffix == ".png"}
    assert {"fig7_cyclic", "fig8_recovered_power", "fig8_cumulative_energy"} <= stems
    assert all(r.truth.binned and r.t_end == pytest.approx(70.0) for r in res.runs)
    _, ys = res.runs[0].truth.series()
    assert np.nanmax(ys["P_rec"]) == pytest.approx(0.7 * 25.0)  # the pulse peaks survive
    _, led = res.runs[0].ledger.series()
    assert np.nanmax(led["E_rec_gross"]) == pytest.approx(open_log(long_ladrc.path).ledger()["E_rec_gross"][-3])
    md = res.markdown_path.read_text()
    assert "fig7_cyclic.png" in md and "fig8_cumulative_energy.png" in md and "min/max envelopes" in md


# ---------------------------------------------------------------------------- truncated logs


@pytest.mark.slow
def test_truncated_log_still_reports(tmp_path, capsys) -> None:
    w = write_run(tmp_path / "killed_full.mcap", "ladrc", chunk_size=16 * 1024, close=False)
    cut = tmp_path / "killed.mcap"
    data = w.path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])  # mid-record, like a SIGKILL
    w.logger.close()
    log = open_log(cut)
    assert not log.complete and log.chunks
    run = read_run(cut)
    assert run.truncated and "truncated" in run.problem()
    assert 0.5 < run.t_end < 3.0
    out = tmp_path / "rep"
    res = make_report([cut], out)
    assert res.warnings and str(cut) in res.warnings[0]
    energy = res.tables["energy"]
    logged = log.ledger_final()  # no final record: the last periodic one
    assert not logged["final"] and energy.row("E_rec_gross")[3] == logged["E_rec_gross"]
    md = res.markdown_path.read_text()
    assert "Truncated log" in md and "no final one" in md and "fig5a_u_dc.png" in md
    assert md_table(md, "run")[0][5] == "NO (truncated)"

    rc = main(["report", str(cut), "--out", str(tmp_path / "rep_cli")])
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(cut) in err[0] and "truncated" in err[0]
    assert cap.out.splitlines()[0] == str(tmp_path / "rep_cli" / "report.md")



def test_make_report_raises_report_error(tmp_path) -> None:
    with pytest.raises(ReportError, match="no such file"):
        make_report([tmp_path / "gone.mcap"], tmp_path / "out")
    with pytest.raises(ReportError, match="no logs"):
        make_report([], tmp_path / "out")
    shutil.rmtree(tmp_path / "out", ignore_errors=True)


# ---------------------------------------------------------------------------- a real run


REAL_PLAN = """\
name: report_check
duration: 1.2 s
seed: 3
scenario:
  speed: 30 km/h
  steering:
    - {ramp_to: 5 deg, over: 0.4 s}
    - {hold: 0.3 s}
    - {return_to: 0 deg, over: 0.3 s}
    - {hold: 0.2 s}
controllers: [ladrc, {name: pi, label: pi_slow, overrides: {}}]
assertions:
  - {max: u_dc_max, below: 13.6 V}
"""


@pytest.mark.slow
def test_report_of_real_runner_logs_matches_its_json(tmp_path) -> None:
    """hil run writes the logs; the report's tables are what it logged and what --json printed."""
    plan = tmp_path / "report_check.yaml"
    plan.write_text(REAL_PLAN)
    logs = tmp_path / "logs"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(plan), "--json", "--log-dir", str(logs)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr
    runs = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert [r["controller"] for r in runs] == ["ladrc", "pi_slow"]
    res = make_report([Path(r["log"]) for r in runs], tmp_path / "rep")
    assert res.tables["energy"].columns[3:] == ["ladrc", "pi_slow"]
    assert [r.plan for r in res.runs] == ["report_check"] * 2
    assert [r.controller for r in res.runs] == ["ladrc", "pi"]
    metrics = res.tables["metrics"]
    for col, (r, run) in enumerate(zip(runs, res.runs), start=1):
        assert {row[0]: row[col] for row in metrics.rows} == r["metrics"]  # exactly what --json printed
        assert res.tables["energy"].row("E_rec_gross")[2 + col] == open_log(r["log"]).ledger_final()["E_rec_gross"]
        assert ledger_mismatches(run) == []
        assert run.verdict == r["verdict"].upper()
    pacing = res.tables["pacing"]
    assert pacing.row("frames tx")[1:] == [r["metrics"]["frames_tx"] for r in runs]
    assert pacing.row("frames rx")[1:] == [r["metrics"]["frames_rx"] for r in runs]
    bus = {(row[0], row[1], row[3]): row for row in res.tables["bus"].rows}
    assert bus[("ladrc", "PlantFast", "tx")][6] == pytest.approx(1.0, abs=1e-9)  # lockstep: exactly 1 ms
    assert {p.stem for p in res.files} >= {"fig5a_u_dc", "zoom_regen", "fig5d_leso", "fig6_profile"}
    for png in (p for p in res.files if p.suffix == ".png"):
        title = Image.open(png).text["Title"]
        assert f"report_check: ladrc {runs[0]['verdict'].upper()}, pi_slow (pi) {runs[1]['verdict'].upper()}" in title
    table = res.tables["assertions"]  # the runner's events: every column they carry, each filled
    assert table.columns == ["run", "assertion", "status", "value", "limit", "reason"]
    for i, col in enumerate(table.columns):
        assert any(r[i] not in ("", None) for r in table.rows), col
    assert all(r[2] in ("PASS", "FAIL", "INCONCLUSIVE") and r[3] is not None and r[4] is not None for r in table.rows)


# ---------------------------------------------------------------------------- verdicts you can trust


def end_run(w: Written, results: list[tuple[str, str, str]], verdict: str | None, t: float,
            flush_after: int | None = None) -> Path:
    """The runner's end of a run on write_run(close=False)'s open log: one assertion event per
    (name, status, reason) as hil.plans logs them, then the verdict event (None: none), then
    close. flush_after: the chunk is written after that many assertions (a flush fell due)."""
    log = w.logger
    assert log is not None
    for i, (name, status, reason) in enumerate(results, start=1):
        log.event(t, "assertion", name, passed=status == "pass", status=status,
                  value=None if status == "inconclusive" else 1.0, limit=2.0, reason=reason)
        if i == flush_after:
            log.flush()
    if verdict is not None:
        log.event(t, "verdict", verdict, metrics={"u_dc_max": 12.5})
    log.close()
    return w.path


def cut_in_last_chunk(path: Path, out: Path, at: float) -> Path:
    """A copy of a closed log cut inside its last chunk (at 0: at its first byte), as a kill or a
    full disk during the final flush leaves it."""
    last = open_log(path).chunks[-1]
    out.write_bytes(path.read_bytes()[: last.offset + int(at * last.length)])
    return out


def assertion_rows(md: str) -> list[dict[str, str]]:
    """The page's assertion table, each row by column name."""
    section = md.split("## Verdict and assertions")[1]
    header = next(ln for ln in section.splitlines() if ln.startswith("| run |"))
    columns = [c.strip() for c in header.strip().strip("|").split(" | ")]
    return [dict(zip(columns, r)) for r in md_table(section, "run")]


def results(md: str) -> list[str]:
    """The page's verdict cells (Runs table), then its assertion status cells."""
    return [r[6] for r in md_table(md, "run")] + [r["status"] for r in assertion_rows(md)]


@pytest.mark.parametrize("at", [0.0, 0.5])
def test_failing_run_cut_in_its_final_flush_is_incomplete_not_pass(tmp_path: Path, at: float) -> None:
    """The first assertion (a pass) reached the disk in a chunk of its own; the failing one and
    the verdict were in the last chunk, which the kill cut: no verdict event, so no PASS."""
    w = write_run(tmp_path / "pi.mcap", "pi", duration=0.5, frames=False, close=False)
    end_run(w, [("max(u_dc) < 13.6 V", "pass", ""), ("E_R = 0 J", "fail", "E_R 0.3 J")], "fail", 0.5,
            flush_after=1)
    cut = cut_in_last_chunk(w.path, tmp_path / "cut.mcap", at)
    logged = open_log(cut).events()
    assert [e["kind"] for e in logged][-1] == "assertion" and logged[-1]["passed"]  # the test's premise
    res = make_report([cut], tmp_path / "rep")
    run = res.runs[0]
    assert run.verdict == "INCOMPLETE"
    assert [a["result"] for a in run.assertions] == ["INCOMPLETE"]
    md = res.markdown_path.read_text()
    assert results(md) == ["INCOMPLETE", "INCOMPLETE"]
    assert "no verdict event" in md
    exact = json.loads((tmp_path / "rep" / "report.json").read_text())["runs"][0]
    assert exact["verdict"] == "INCOMPLETE" and exact["assertions"][0]["result"] == "INCOMPLETE"
    assert exact["assertions"][0]["passed"] is True  # the event itself, as logged
    assert exact["assertion_counts"] == {"pass": 0, "fail": 0, "inconclusive": 0, "incomplete": 1}


def test_run_without_a_verdict_event_is_incomplete(tmp_path: Path) -> None:
    """A closed log whose run ended without a verdict (the runner died after its assertions)."""
    w = write_run(tmp_path / "ladrc.mcap", "ladrc", duration=0.5, frames=False, close=False)
    end_run(w, [("max(u_dc) < 13.6 V", "pass", "")], None, 0.5)
    run = read_run(w.path)
    assert not run.truncated and run.verdict == "INCOMPLETE"
    assert [a["result"] for a in run.assertions] == ["INCOMPLETE"]


def test_inconclusive_assertions_and_verdict_are_not_pass(tmp_path: Path) -> None:
    w = write_run(tmp_path / "ladrc.mcap", "ladrc", duration=0.5, frames=False, close=False)
    end_run(w, [("max(u_dc) < 13.6 V", "pass", ""), ("settling(delta_f) < 0.3 s", "inconclusive",
                                                    "no sample in its window"),
                ("fault drop acted", "inconclusive", "it injected nothing in the run")], "inconclusive", 0.5)
    res = make_report([w.path], tmp_path / "rep")
    run = res.runs[0]
    assert run.verdict == "INCONCLUSIVE"
    assert [a["result"] for a in run.assertions] == ["PASS", "INCONCLUSIVE", "INCONCLUSIVE"]
    runs = res.tables["runs"]
    row = runs.rows[0]
    counts = {c: row[runs.columns.index(c)] for c in ("pass", "fail", "inconclusive")}
    assert counts == {"pass": 1, "fail": 0, "inconclusive": 2}
    md = res.markdown_path.read_text()
    table = assertion_rows(md)
    assert list(table[0]) == ["run", "assertion", "status", "value", "limit", "reason"]  # the events' fields
    assert [(r["assertion"], r["status"], r["reason"]) for r in table] == [
        ("max(u_dc) < 13.6 V", "PASS", ""), ("settling(delta_f) < 0.3 s", "INCONCLUSIVE", "no sample in its window"),
        ("fault drop acted", "INCONCLUSIVE", "it injected nothing in the run")]
    assert md_table(md, "run")[0][6] == "INCONCLUSIVE"
    exact = json.loads((tmp_path / "rep" / "report.json").read_text())["runs"][0]
    assert exact["verdict"] == "INCONCLUSIVE"
    assert exact["assertion_counts"] == {"pass": 1, "fail": 0, "inconclusive": 2, "incomplete": 0}
    assert [a["result"] for a in exact["assertions"]] == ["PASS", "INCONCLUSIVE", "INCONCLUSIVE"]


@pytest.mark.parametrize("events, verdict", [
    ([{"kind": "verdict", "detail": "pass"}], "PASS"),
    ([{"kind": "verdict", "detail": "PASS", "passed": True}], "PASS"),  # an older log
    ([{"kind": "verdict", "detail": "", "passed": False}], "FAIL"),
    ([{"kind": "verdict", "detail": "pass", "passed": False}], "UNKNOWN"),  # contradicts itself
    ([{"kind": "verdict", "detail": "passed"}], "UNKNOWN (passed)"),
    ([{"kind": "verdict", "detail": "fail"}, {"kind": "verdict", "detail": "pass"}], "PASS"),  # the last one
    ([{"kind": "log_aborted", "detail": "RuntimeError: boom"}], "INCOMPLETE"),
])
def test_verdict_is_the_logged_event(report2, events, verdict) -> None:
    assert _verdict(replace(report2.runs[0], events=events)) == verdict


@pytest.mark.parametrize("event, result", [
    ({"status": "pass", "passed": True}, "PASS"), ({"status": "inconclusive", "passed": False}, "INCONCLUSIVE"),
    ({"passed": True}, "PASS"), ({"passed": False}, "FAIL"), ({"status": "pass", "passed": False}, "UNKNOWN"),
    ({"status": "skipped"}, "UNKNOWN"), ({}, "UNKNOWN"),
])
def test_assertion_result_is_its_status(event, result) -> None:
    assert _result(event) == result


def test_importing_the_report_does_not_import_matplotlib() -> None:
    """hil/report/_drawing.py forks a process that imports matplotlib while this one reads the
    logs: an import of it here, before the fork, would put that second back on the path."""
    import subprocess
    import sys

    code = "import sys, hil.report, hil.cli._main; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
