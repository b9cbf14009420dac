"""The report's figures, built by hil.report._figures.build and looked at as matplotlib objects
(titles, lines, notes, limits) and as saved PNGs (their text metadata): every figure names its
runs; a zero trace says so; the zoom covers the regenerative window; the LESO is drawn as the
held samples it is; Fig. 9b's captions are ratios of its own bars, and every bar carries its value.
Synthetic logs of tests/report/test_report.py (write_run); nothing depends on wall time."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from hil.logs import open_log
from hil.report import _drawing
from hil.report import _figures as F
from hil.report._drawing import Drawing
from hil.logs import RegenWindow, Window
from hil.report._report import (
    ReportOptions,
    WindowRows,
    _assertion_table,
    _names,
    read_run,
)
from tests.report.test_report import write_run

DT = 1e-3  # write_run's default truth period
RETURN = (2.2, 2.8)  # write_run: regen flag set and P_rec > 0 for 2.2 <= t mod 6 < 2.8


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """ladrc: P_R = 0 throughout, E_R = 0 (passes); pi: the resistor takes up to 5 W (fails)."""
    d = tmp_path_factory.mktemp("figruns")
    paths = [write_run(d / "ladrc.mcap", "ladrc", frames=False).path,
             write_run(d / "pi.mcap", "pi", gain=1.2, frames=False, runner_style=True, p_r=5.0).path]
    return [read_run(p) for p in paths]


@pytest.fixture(scope="module")
def plots(runs):
    return {p.stem: p for p in F.build(runs, _names(runs), ReportOptions())}


def texts(ax, gid: str) -> list[str]:
    return [t.get_text() for t in ax.texts if t.get_gid() == gid]


def line(ax, gid: str):
    (found,) = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    return found


# ---------------------------------------------------------------------------- titles


def test_every_figure_is_titled_with_its_runs(runs, plots, tmp_path) -> None:
    assert {"fig5a_u_dc", "zoom_regen", "fig5b_i_q", "fig5c_power", "fig5d_leso", "fig6_profile",
            "fig9b_energy"} <= set(plots)
    created = {r.created for r in runs}
    assert len(created) == 1 and re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", created.pop())
    for plot in plots.values():
        assert plot.figure.get_suptitle() == plot.title
        what, who = plot.title.split("\n", 1)
        assert what and who.startswith("synthetic_return: ladrc PASS, pi FAIL · ")
        assert runs[0].created in who
        assert plot.logs == tuple(str(r.path) for r in runs)
    png = F.save(plots["fig6_profile"], tmp_path, 40)  # make_report saves every plot so
    meta = Image.open(png).text
    assert meta["Title"] == " | ".join(plots["fig6_profile"].title.splitlines())
    assert meta["Description"] == "logs: " + ", ".join(str(r.path) for r in runs)


def test_drawing_writes_what_save_writes_and_redoes_what_the_fork_did_not_report(runs, plots, tmp_path,
                                                                                monkeypatch) -> None:
    names, opt = _names(runs), ReportOptions(dpi=40)
    built = F.build(runs, names, opt)
    (tmp_path / "alone").mkdir()
    alone = [F.save(p, tmp_path / "alone", 40) for p in built]
    (tmp_path / "all").mkdir()
    with Drawing() as drawing:  # two processes here (2 cores), one elsewhere
        drawing.start(runs, names, opt, tmp_path / "all")
        saved = drawing.finish()
    assert [s.stem for s in saved] == [p.stem for p in built]  # the page's order, whoever made it
    assert [(s.title, s.caption, s.logs) for s in saved] == [(p.title, p.caption, p.logs) for p in built]
    assert [s.path.read_bytes() for s in saved] == [p.read_bytes() for p in alone]
    # the fork dies before it takes anything: this process makes every figure
    made, real_make, real_fork = [], F.make, _drawing.os.fork
    monkeypatch.setattr(F, "make", lambda r, d, dpi: made.append(F.__name__) or real_make(r, d, dpi))

    def fork_that_dies() -> int:
        pid = real_fork()
        if pid == 0:
            _drawing.os._exit(3)
        return pid

    monkeypatch.setattr(_drawing.os, "fork", fork_that_dies)
    (tmp_path / "redo").mkdir()
    with Drawing() as drawing:
        drawing.start(runs, names, opt, tmp_path / "redo")
        again = drawing.finish()
    assert [s.stem for s in again] == [p.stem for p in built]
    assert len(made) == len(F.recipes(runs, names, opt))
    assert all((tmp_path / "redo" / p.name).read_bytes() == p.read_bytes() for p in alone)


def test_drawing_left_without_drawing_lets_the_fork_go(tmp_path) -> None:
    """A bad log raises between Drawing() and start(): the fork leaves, nothing is written."""
    drawing = Drawing()
    with pytest.raises(RuntimeError), drawing:
        raise RuntimeError("a bad log")
    assert drawing._pid is None  # waited for
    assert not list(tmp_path.iterdir())


def test_run_line_names_plan_controller_verdict_and_when(runs) -> None:
    one = F.run_line([runs[0]], ["ladrc"])
    assert one == f"synthetic_return: ladrc PASS · {runs[0].created} · log ladrc.mcap"  # a single run: its log
    slow = replace(runs[1], label="pi_slow", created="", plan="other_plan", verdict="INCOMPLETE")
    two = F.run_line([runs[0], slow], ["ladrc", "pi_slow"])
    assert two == (f"synthetic_return: ladrc PASS · other_plan: pi_slow (pi) INCOMPLETE · {runs[0].created} · "
                   "log pi.mcap")  # no creation time: its log's name instead
    later = replace(runs[1], created="2031-01-02 03:04 UTC")
    assert F.run_line(runs[:1] + [later], ["a", "b"]).endswith(f"{runs[0].created} to 2031-01-02 03:04 UTC")
    assert F.run_line([replace(runs[0], verdict="-", plan="")], ["x"]).startswith("no plan: x no verdict")
    many = [replace(runs[0], label=f"controller_number_{i}") for i in range(12)]
    lines = F.run_line(many, [r.label for r in many]).splitlines()
    assert len(lines) > 1 and all(len(ln) <= F.TITLE_CHARS for ln in lines)


# ---------------------------------------------------------------------------- a trace of zeros


def test_zero_panel_says_so_with_its_energy(runs, plots) -> None:
    ax_pr = plots["fig6_profile"].figure.axes[2]
    assert texts(ax_pr, F.ZERO_NOTE) == ["P_R = 0 throughout (E_R = 0 J): ladrc"]  # pi's P_R is not zero
    single = {p.stem: p for p in F.build(runs[:1], ["ladrc"], ReportOptions())}
    assert texts(single["fig6_profile"].figure.axes[2], F.ZERO_NOTE) == ["P_R = 0 throughout (E_R = 0 J)"]
    for stem in ("fig5a_u_dc", "fig5b_i_q", "fig5c_power"):  # nothing there is zero
        assert not any(texts(ax, F.ZERO_NOTE) for ax in plots[stem].figure.axes), stem
    # a ledger that integrated a pulse the logged samples missed is named, not hidden
    odd = replace(runs[0], ledger_final={**runs[0].ledger_final, "E_R": 0.25})
    fig6 = {p.stem: p for p in F.build([odd], ["ladrc"], ReportOptions())}["fig6_profile"]
    assert texts(fig6.figure.axes[2], F.ZERO_NOTE) == ["P_R = 0 in every logged sample (but the ledger's E_R = 0.25 J)"]


def test_zero_note_cases() -> None:
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    z, nz, nan = np.zeros(5), np.array([0.0, 1.0]), np.full(3, np.nan)
    assert F.zero_note(ax, "P", [("a", nz)]) == ""
    assert F.zero_note(ax, "P", [("a", z), ("b", nz), ("c", np.array([np.nan, 0.0]))]) == "P = 0 throughout: a, c"
    assert F.zero_note(ax, "P", [("a", nan), ("b", nz)]) == "P: no finite sample: a"
    assert F.zero_note(ax, "P", [("a", z), ("b", z)], energy=("E", {"a": 0.0, "b": math.nan})) == \
        "P = 0 throughout (E = 0 J): a\nP = 0 throughout: b"
    assert texts(ax, F.ZERO_NOTE)[-1] == "P = 0 throughout (E = 0 J): a\nP = 0 throughout: b"


# ---------------------------------------------------------------------------- the zoom


def test_zoom_covers_the_regenerative_window(runs, plots) -> None:
    for r in runs:
        a, b = r.regen
        assert a == pytest.approx(RETURN[0], abs=DT) and b == pytest.approx(RETURN[1] - DT, abs=DT)
        assert r.regen_count == 1
    a, b = F.regen_window(runs)
    lo, hi = F.zoom_range(runs)
    margin = max(F.ZOOM_MARGIN_REL * (b - a), F.ZOOM_MARGIN_MIN_S)
    assert (lo, hi) == pytest.approx((a - margin, b + margin))
    zoom = plots["zoom_regen"].figure
    for ax in zoom.axes:
        x0, x1 = ax.get_xlim()
        assert (x0, x1) == pytest.approx((lo, hi))
        assert RETURN[0] - 0.2 < x0 < RETURN[0] and RETURN[1] < x1 < RETURN[1] + 0.2  # the return, not 3 s
    t = line(zoom.axes[0], "u_dc:ladrc").get_xdata()
    assert t[0] <= lo and t[-1] <= hi and len(t) == pytest.approx((hi - lo) / DT, abs=3)  # its samples only
    assert texts(zoom.axes[2], F.ZERO_NOTE) == ["P_R = 0 in this window: ladrc"]
    assert "regenerative window" in plots["zoom_regen"].caption


def test_zoom_of_a_long_run_plots_samples_not_the_envelope(tmp_path) -> None:
    """A run decimated to an envelope: the zoom still draws the samples around its window."""
    dt = 0.01
    w = write_run(tmp_path / "long.mcap", "ladrc", duration=20.0, dt=dt, frames=False)
    opt = ReportOptions(bins=100, raw_limit=500)
    run = read_run(w.path, opt)
    assert run.truth.binned and run.regen_count == 3  # returns at 2.2, 8.2 and 14.2 s
    a, b = run.regen
    assert math.fmod(a, 6.0) == pytest.approx(RETURN[0], abs=dt) and b - a == pytest.approx(0.59, abs=dt)
    zoom = {p.stem: p for p in F.build([run], ["ladrc"], opt)}["zoom_regen"].figure
    t = line(zoom.axes[0], "u_dc:ladrc").get_xdata()
    np.testing.assert_allclose(np.diff(t), dt, atol=1e-9)  # sample by sample, no min/max pairs
    truth = open_log(w.path).truth()
    lo, hi = zoom.axes[0].get_xlim()
    inside = truth["t"][(truth["t"] >= lo) & (truth["t"] <= hi)]
    assert len(t) >= len(inside) and set(np.round(inside, 6)) <= set(np.round(t, 6))
    z3 = line(zoom.axes[3], "z3:ladrc")
    assert z3.get_drawstyle() == "steps-post" and np.diff(z3.get_xdata()).max() < 0.011


def test_regen_window_bridges_gaps_keeps_margins_and_picks_the_most_energy() -> None:
    ns = np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)  # 10 ms samples, log time ns
    t = ns * 1e-9
    p = np.where((t >= 0.3 - 1e-9) & (t < 0.5 - 1e-9), 1.0, 0.0)  # a small window with a 10 ms hole
    p[ns == 400_000_000] = 0.0
    p = np.where((t >= 1.0 - 1e-9) & (t < 1.4 - 1e-9), 2.0, p)  # the big one
    p = np.where((t >= 1.45 - 1e-9) & (t < 1.5 - 1e-9), 2.0, p)  # 50 ms later: a window of its own
    found = []
    for blocks in (1, 7, len(t)):  # however the truth is split into blocks, windows span them
        win = RegenWindow(gap_ns=20_000_000)
        for a in np.array_split(np.arange(len(t)), blocks):
            win.add(ns[a], p[a], p[a] > 0)
        best = win.finish()
        assert win.count == 3
        assert (best.start, best.end) == (1_000_000_000, 1_390_000_000)
        assert best.energy == pytest.approx(2.0 * 0.4, rel=0.03)
        found.append(best)
    assert found[0].energy == found[1].energy == found[2].energy  # exact: integer times, the same sums
    vals = p[:, None]
    around = WindowRows(found[0], {"truth": ("p",)}, margin_ns=50_000_000, limit=1000)
    for a in np.array_split(np.arange(len(t)), 5):
        around.add("truth", ns[a], vals[a])
    kept = around.traces(0)["truth"].samples()[0]
    # margin either side, and the row before (a held signal's step starts at the zoom's edge)
    assert kept[0] == 940_000_000 and kept[1] == 950_000_000 and kept[-1] == 1_440_000_000
    assert not around.dropped
    cut = WindowRows(Window(1_000_000_000, 1_390_000_000), {"truth": ("p",)}, margin_ns=50_000_000, limit=20)
    for a in np.array_split(np.arange(len(t)), 5):
        cut.add("truth", ns[a], vals[a])
    kept = cut.traces(0)["truth"].samples()[0]
    assert len(kept) == 20 and cut.dropped["truth"] == kept[-1] + 10_000_000  # at most `limit` rows


def test_zoom_of_a_window_longer_than_the_rows_kept_ends_where_they_stop(tmp_path) -> None:
    w = write_run(tmp_path / "cut.mcap", "ladrc", duration=4.0, dt=0.01, frames=False)
    run = read_run(w.path, ReportOptions(bins=50, raw_limit=60))  # 0.6 s window + margins: 160 rows
    t = run.zoom_truth.series()[0] - run.t_offset
    assert len(t) == 60 and run.zoom_ecu.count <= 60
    a, b = run.regen
    assert a == pytest.approx(RETURN[0], abs=0.011) and b < RETURN[1] - 0.1 and b <= t[-1]


# ---------------------------------------------------------------------------- the LESO


def test_leso_is_drawn_as_its_held_samples_against_the_true_voltage(runs, plots) -> None:
    fig = plots["fig5d_leso"].figure
    ax_u, ax_z = fig.axes[1], fig.axes[2]
    for r, n in zip(runs, ("ladrc", "pi")):
        ecu = open_log(r.path).ecu_status()
        t_ecu = ecu["t"]  # the run's clock: what the report's time axis is
        for ax, key, gid in ((ax_z, "leso_disturbance", f"z3:{n}"), (ax_u, "leso_bus_voltage", f"estimate:{n}")):
            ln = line(ax, gid)
            assert ln.get_drawstyle() == "steps-post"
            np.testing.assert_allclose(ln.get_xdata(), t_ecu, rtol=0, atol=1e-9)  # its own sample times
            np.testing.assert_array_equal(ln.get_ydata(), ecu[key])
        truth = line(ax_u, f"u_dc:{n}")  # the truth it estimates, on the same axes
        assert len(truth.get_xdata()) == r.truth.count and truth.get_drawstyle() == "default"
    assert not texts(ax_z, F.ZERO_NOTE)  # both runs have an observer here


# ---------------------------------------------------------------------------- Fig. 9b


def bars(ax) -> dict[str, list[float]]:
    """Bar heights per ledger key (the patches' gid), in group order."""
    out: dict[str, list[float]] = {}
    for patch in ax.patches:
        if patch.get_gid():
            out.setdefault(patch.get_gid(), []).append(patch.get_height())
    return out


def test_fig9b_captions_are_ratios_of_its_own_bars_and_every_bar_has_its_value(runs, plots) -> None:
    fig = plots["fig9b_energy"].figure
    ax_rec, ax_steer = fig.axes
    for ax, keys in ((ax_rec, ["E_SAT_ava", "E_rec_gross", "E_rec_net", "E_R"]), (ax_steer, ["E_steer", "E_rec_gross"])):
        heights = bars(ax)
        assert list(heights) == keys
        for k in keys:
            assert heights[k] == pytest.approx([r.ledger_final[k] for r in runs])
        values = texts(ax, F.BAR_VALUE)
        assert len(values) == len(keys) * len(runs)  # every bar labelled
        assert texts(ax, F.RATIO) and len(texts(ax, F.RATIO)) == len(runs)
    # the E_R bar of ladrc (0 J) is invisible as a bar: an arrow points at it with its value
    (patch,) = [p for p in ax_rec.patches if p.get_gid() == "E_R" and p.get_height() == 0.0]
    (zero,) = [t for t in ax_rec.texts if t.get_gid() == F.BAR_VALUE and t.xy[0] == pytest.approx(patch.get_center()[0])]
    assert zero.get_text() == "0 J" and zero.arrow_patch is not None and zero.xy[1] == 0.0
    word = {"available": "E_SAT_ava", "gross": "E_rec_gross", "net": "E_rec_net", "consumed": "E_steer",
            "captured": "E_rec_gross"}
    for ax in (ax_rec, ax_steer):
        heights = bars(ax)
        for i, caption in enumerate(texts(ax, F.RATIO)):
            found = re.findall(r"(\w+) / (\w+)\s=\s([\d.]+)\s%", caption.replace("\n", " "))
            assert found, caption
            for num, den, share in found:
                assert float(share) == pytest.approx(100 * heights[word[num]][i] / heights[word[den]][i], abs=0.05)
    # write_run's final ledger is made up: its own eta_rec and capture_gross disagree with its
    # terms, and the caption says so instead of printing one under bars showing the other
    caption = texts(ax_steer, F.RATIO)[0].replace("\n", " ")
    assert f"(but the ledger's capture_gross = {runs[0].ledger_final['capture_gross']:.3g} %)" in caption
    led = runs[0].ledger_final
    fixed = replace(runs[0], ledger_final={**led, "capture_gross": 100 * led["E_rec_gross"] / led["E_steer"],
                                           "eta_rec": 100 * led["E_rec_net"] / led["E_SAT_ava"]})
    fig9b = {p.stem: p for p in F.build([fixed], ["ladrc"], ReportOptions())}["fig9b_energy"].figure
    assert texts(fig9b.axes[1], F.RATIO)[0].replace("\n", " ").endswith("% (capture_gross)")
    assert texts(fig9b.axes[0], F.RATIO)[0].replace("\n", " ").endswith("% (eta_rec)")


# ---------------------------------------------------------------------------- the assertion table


def test_assertion_table_shows_what_the_events_carry(runs) -> None:
    """pi's events are the runner's (name, status/passed, value, limit, reason): no empty columns."""
    table = _assertion_table(runs[1:], ["pi"])
    assert table.columns == ["run", "assertion", "status", "value", "limit", "reason"]
    assert [r[2] for r in table.rows] == ["PASS", "FAIL"]
    for i, col in enumerate(table.columns):
        if col != "reason":  # write_run's runner-style events give no reason
            assert all(r[i] not in ("", None) for r in table.rows), col

