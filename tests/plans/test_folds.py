"""Trace assertions folded piece by piece (hil.plans._assertions.TraceFolds): the same results
whatever the pieces, equal to plain numpy on the whole trace, and a run that keeps no traces
judges as one that keeps them."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

import hil.driver._observers as observers
from hil.plans import RunOptions, load_plan, run_plan
from hil.plans._assertions import FOLD_PIECE, RunRecord, TraceFolds, evaluate

T = 1e-3
N = 5000
t = np.arange(N) * T


def _signal(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(0.0, 0.05, N))
    x[1200:1300] = 3.0  # a plateau: ties for the maximum, the first one counts
    x[3500 + 7 * seed:] = 3.0 + 0.1 * np.sin(np.arange(N - 3500 - 7 * seed))  # settles, at a piece edge or not
    return x


ASSERTIONS = """\
- {max: u_dc, below: 100 V}
- {min: u_dc, above: -100 V}
- {mean: u_dc, window: [0.5 s, 4 s], below: 100 V}
- {final: u_dc, below: 100 V}
- {time_above: u_dc, threshold: 0.2 V, at_least: 0 s}
- {time_below: u_dc, threshold: 0 V, continuous: true, at_least: 0 s}
- {time_above: u_dc, threshold: 0.1 V, window: [1 s, 2.5 s], at_most: 1.5 s}
- {settling: u_dc, target: 3 V, band: 0.5 V, after: 1.2 s, below: 3 s}
- {max: u_dc, window: [4.9 s, 5 s], below: 100 V}
"""


@pytest.fixture
def checks(tmp_path, vocab):
    text = ("duration: 5 s\nassertions:\n"
            + textwrap.indent(ASSERTIONS, "  "))
    p = tmp_path / "plan.yaml"
    p.write_text(text, encoding="utf-8")
    return load_plan(p, vocab).assertions


def _folded(checks, x, piece: int) -> list:
    folds = TraceFolds(checks, "ladrc")
    for i in range(0, N, piece):
        folds.add({"t": t[i:i + piece], "u_dc": x[i:i + piece]})
    return evaluate(checks, RunRecord("ladrc", folds=folds, t_end=float(t[-1]), period=T))


def test_the_fold_piece_is_the_recorders_chunk():
    assert FOLD_PIECE == observers.TRACE_CHUNK  # a run's folds and evaluate()'s agree to the bit


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_pieces_of_any_size_judge_as_numpy_on_the_whole_trace(checks, seed):
    x = _signal(seed)
    whole = evaluate(checks, RunRecord("ladrc", traces={"t": t, "u_dc": x}, t_end=float(t[-1]), period=T))
    by = {r.name: r for r in whole}
    for piece in (1, 97, 1000, N):
        got = _folded(checks, x, piece)
        assert [(r.name, r.status, r.detail) for r in got] == [(r.name, r.status, r.detail) for r in whole]
        for r in got:  # sums may differ in their last bits with other pieces, nothing else may
            assert r.value == pytest.approx(by[r.name].value, rel=1e-12, abs=1e-12), r.name
    # against plain numpy, written out here
    v = {r.name.split(" ")[0]: r for r in reversed(whole)}  # the first of a name: the whole-run one
    assert v["max(u_dc)"].value == np.max(x) and f"at t = {t[np.argmax(x)]:.4g} s" in v["max(u_dc)"].detail
    assert v["min(u_dc)"].value == np.min(x)
    in_w = (t >= 0.5 - 1e-9) & (t <= 4 + 1e-9)
    assert v["mean(u_dc)"].value == pytest.approx(np.mean(x[in_w]), rel=1e-12)
    assert v["final(u_dc)"].value == x[-1]
    flag = x < 0.0
    longest, run = 0, 0
    for f in flag:
        run = run + 1 if f else 0
        longest = max(longest, run)
    below = [r for r in whole if r.name.startswith("longest(")][0]
    assert below.value == pytest.approx(longest * T * 1e3 if below.unit == "ms" else longest * T)
    settle = [r for r in whole if r.name.startswith("settling")][0]
    after = t >= 1.2 - 1e-9
    out = np.flatnonzero(np.abs(x[after] - 3.0) > 0.5)
    assert settle.status == "pass" and settle.detail == f"enters the band for good at t = {t[after][out[-1] + 1]:.4g} s"


def test_a_run_that_stopped_early_and_a_missing_signal_are_inconclusive(checks):
    x = _signal(1)
    folds = TraceFolds(checks, "ladrc")
    for i in range(0, 3000, 97):  # the run stopped at 3 s
        j = min(i + 97, 3000)
        folds.add({"t": t[i:j], "u_dc": x[i:j]})
    got = evaluate(checks, RunRecord("ladrc", folds=folds, t_end=float(t[2999]), period=T))
    assert got[2].status == "inconclusive" and got[2].detail == \
        "the run ended at t = 2.999 s, before the window [0.5 s, 4 s] did"
    assert got[8].status == "inconclusive" and got[8].detail == "no samples in [4.9 s, 5 s] (the run ended at t = 2.999 s)"
    assert got[0].status == "pass"
    folds = TraceFolds(checks, "ladrc")
    folds.add({"t": t})
    r = evaluate(checks[:1], RunRecord("ladrc", folds=folds, t_end=float(t[-1]), period=T))[0]
    assert r.status == "inconclusive" and r.detail == "signal 'u_dc' not recorded"
    r = evaluate(checks[:1], RunRecord("ladrc", folds=TraceFolds(checks, "ladrc"), period=T))[0]
    assert r.status == "inconclusive" and r.detail == "no time trace 't' recorded"


def test_a_non_finite_sample_in_a_later_piece_is_inconclusive(checks):
    x = _signal(2)
    x[4321] = np.nan
    got = _folded(checks, x, 1000)
    assert got[0].status == "inconclusive" and got[0].detail == "1 of 5000 samples of 'u_dc' in [0 s, end] are not finite"


PLAN = """\
name: folds
duration: 0.3 s
seed: 3
scenario:
  speed: 30 km/h
  steering:
    - {ramp_to: 6 deg, over: 0.1 s}
    - {return_to: 0 deg, over: 0.1 s}
assertions:
  - {max: u_dc, below: 13.6 V}
  - {mean: i_q, window: [0.05 s, 0.25 s], below: 100 A}
  - {time_above: P_rec, threshold: 0 W, at_least: 0 s}
  - {settling: delta_f, target: 0 deg, band: 0.5 deg, after: 0.2 s, below: 0.1 s}
"""


def test_a_run_that_keeps_no_traces_judges_as_one_that_keeps_them(tmp_path, monkeypatch):
    p = tmp_path / "folds.yaml"
    p.write_text(PLAN)
    plan = load_plan(p)
    monkeypatch.setattr(observers, "TRACE_CHUNK", 37)  # many chunks, boundaries anywhere
    (kept,) = run_plan(plan, RunOptions(log_dir=None, keep_traces=True)).runs
    (folded,) = run_plan(plan, RunOptions(log_dir=None)).runs
    assert folded.record.traces == {} and set(kept.record.traces) >= {"t", "u_dc", "i_q", "P_rec", "delta_f"}
    assert kept.verdict == folded.verdict and {r.status for r in kept.results} <= {"pass", "fail"}
    assert [(r.name, r.status, r.value, r.detail) for r in folded.results] == \
        [(r.name, r.status, r.value, r.detail) for r in kept.results]
    # the record's folds against the kept traces judged afresh (folded in FOLD_PIECE pieces)
    again = evaluate(plan.assertions, RunRecord("ladrc", traces=kept.record.traces, t_end=kept.record.t_end,
                                                period=kept.record.period))
    for a, b in zip(again, kept.results[:len(again)]):
        assert (a.name, a.status, a.detail) == (b.name, b.status, b.detail)
        assert a.value == pytest.approx(b.value, rel=1e-12)


def test_a_recorder_that_keeps_nothing_holds_one_chunk(monkeypatch, contract):
    from hil.driver import Manoeuvre, run_closed_loop

    monkeypatch.setattr(observers, "TRACE_CHUNK", 50)
    got: list[dict] = []
    rec = observers.TraceRecorder(["u_dc", "i_q"], 10**9, sink=got.append, keep=False)
    run_closed_loop(Manoeuvre(v_kmh=30.0, delta_deg=6.0, t_start=0.05, t_steer=0.1, t_hold=0.0, t_return=0.1,
                              t_after=0.0), "ladrc", contract=contract, record=False, observers=[rec])
    assert rec._chunks == [] and rec.traces() == {}
    assert all(len(c["t"]) == 50 for c in got[:-1]) and sum(len(c["t"]) for c in got) == 250
    t_all = np.concatenate([c["t"] for c in got])
    assert np.all(np.diff(t_all) > 0)
