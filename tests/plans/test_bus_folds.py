"""Bus and arrival checks folded as the run goes (BusFolds): the results are bit for bit those
of the checks judged on every frame time kept (the code before the folds, kept here as the
reference), on a plan with a dropped-command fault and every kind of bus check; the run keeps no
frame history; and frames out of time order make a check inconclusive, not wrong."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import hil.driver._observers as observers
from hil.plans import RunOptions, RunRecord, evaluate, load_plan, run_plan
from hil.plans import _assertions as A

ROOT = Path(__file__).resolve().parents[2]

CHECKS = """\
  - {bus: cycle_time_violations, message: command, tolerance: 10 %, at_most: 0}
  - {bus: cycle_time_violations, message: [PlantFast, PlantSlow], window: [0.5 s, 1.5 s], at_most: 20}
  - {bus: cycle_time_violations, message: PlantStatus, window: [2.45 s, end], at_most: 0}
  - {bus: timeouts, message: command, at_most: 0}
  - {bus: timeouts, message: [EcuStatus, PlantSlow], timeout: 5 ms, window: [0.9 s, 1.2 s], at_most: 0}
  - {bus: frames, message: command, at_least: 2000}
  - {bus: frames, message: PlantFast, window: [1 s, end], at_least: 1}
  - {bus: unexpected_ids, at_most: 0}
  - {arrives: ecu_status, window: [0.99 s, 1.02 s], at_least: 4}
  - {absent: command, window: [1.0005 s, 1.0085 s]}
  - {absent: command, window: [0.5 s, 0.6 s]}
"""


def _plan(tmp_path: Path):
    src = (ROOT / "test_plans" / "faults" / "drop_command.yaml").read_text()
    path = tmp_path / "bus_checks.yaml"
    path.write_text(src.rstrip("\n") + "\n" + CHECKS)
    return load_plan(path)


def _old_bus(c: A.BusCheck, run: RunRecord) -> A.AssertionResult:
    """The bus checks on every frame time (hil/plans/_assertions.py before BusFolds)."""
    end = run.end if c.window.end is None else c.window.end
    lo = c.window.start
    unseen = A._unobserved(c.window, run)
    if unseen:
        return A._inconclusive(c, run, A._COUNT, c.limit, unseen)
    notes: list[str] = []
    n = 0
    if c.check == "unexpected_ids":
        n = len(A._in(run.bus.unexpected, c.window, end))
        if n and run.bus.unexpected_ids:
            notes.append("ids " + ", ".join(f"0x{i:X}" for i in run.bus.unexpected_ids[:5]))
    for msg, period in c.messages if c.check != "unexpected_ids" else ():
        if c.check == "e2e_errors":
            k = len(A._in(run.bus.e2e_errors.get(msg, np.zeros(0)), c.window, end))
        elif c.check == "frames":
            k = len(A._in(run.bus.frames.get(msg, np.zeros(0)), c.window, end))
        elif c.check == "cycle_time_violations":
            s = A._in(run.bus.frames.get(msg, np.zeros(0)), c.window, end)
            d = np.diff(s)
            k = int(np.sum(np.abs(d - period) > c.tolerance * period + A._EPS))
            if len(s) < 2 and end - lo >= 2 * period:
                k += 1
                notes.append(f"{msg}: {len(s)} frames")
            elif k:
                bad = d[np.abs(d - period) > c.tolerance * period + A._EPS] * 1e3
                span = f"{bad.min():.3g}" if f"{bad.min():.3g}" == f"{bad.max():.3g}" else f"{bad.min():.3g}..{bad.max():.3g}"
                notes.append(f"{msg}: {k} periods {span} ms vs {period * 1e3:g} ms")
        else:
            s = A._in(run.bus.frames.get(msg, np.zeros(0)), c.window, end)
            gaps = np.diff(np.concatenate(([lo], s, [end])))
            limit = c.timeout if c.timeout is not None else A.TIMEOUT_CYCLES * period
            k = int(np.sum(gaps > limit + A._EPS))
            if k:
                notes.append(f"{msg}: longest gap {gaps.max() * 1e3:.4g} ms")
        n += k
    v = float(n)
    return A._result(c, run, c.limit.holds(v), A._COUNT, v, c.limit.value, c.limit.op, "; ".join(notes))


def _old_arrival(c: A.ArrivalCheck, run: RunRecord) -> A.AssertionResult:
    unseen = A._unobserved(c.window, run) or A._no_period(c.window, run)
    if unseen:
        return A._inconclusive(c, run, A._COUNT, c.limit, unseen)
    frames = A._in(run.bus.frames.get(c.message, np.zeros(0)), c.window, run.end)
    n = len(frames)
    if c.present:
        bad = len(A._in(run.bus.malformed.get(c.message, np.zeros(0)), c.window, run.end))
        n -= bad
        detail = f"{n} valid frames" + (f", {bad} malformed" if bad else "")
    else:
        detail = f"{n} frames, the first at t = {frames[0]:.6g} s" if n else ""
    return A._result(c, run, c.limit.holds(float(n)), A._COUNT, float(n), c.limit.value, c.limit.op, detail)


def _key(r: A.AssertionResult) -> tuple:
    return r.name, r.status, r.passed, r.value, r.limit, r.detail


@pytest.mark.parametrize("chunk", [97, observers.FRAME_CHUNK])
def test_folded_bus_checks_are_the_checks_on_every_frame(tmp_path, monkeypatch, chunk) -> None:
    monkeypatch.setattr(observers, "FRAME_CHUNK", chunk)  # a prime: pieces end anywhere
    plan = _plan(tmp_path)
    checks = [c for c in plan.assertions if isinstance(c, (A.BusCheck, A.ArrivalCheck))]
    assert {c.check for c in checks if isinstance(c, A.BusCheck)} >= {
        "cycle_time_violations", "timeouts", "frames", "unexpected_ids", "e2e_errors"}
    (kept,) = run_plan(plan, RunOptions(log_dir=None, keep_traces=True)).runs
    rec = kept.record
    assert rec.bus_folds is not None and rec.bus.frames  # folded, and the times kept beside
    want = [_old_bus(c, rec) if isinstance(c, A.BusCheck) else _old_arrival(c, rec) for c in checks]
    got = {r.name: r for r in kept.results}
    assert [_key(got[w.name]) for w in want] == [_key(w) for w in want]
    assert {w.status for w in want} == {"pass", "fail"} and any(w.detail for w in want)  # they judge something
    # the same record without its folds: folded afresh from the kept times
    bare = RunRecord(rec.controller, bus=rec.bus, t_end=rec.t_end, period=rec.period)
    assert [_key(r) for r in evaluate(checks, bare)] == [_key(w) for w in want]
    (folded,) = run_plan(plan, RunOptions(log_dir=None)).runs
    assert folded.record.bus.frames == {} and folded.record.bus.malformed == {}  # no history kept
    assert [_key(r) for r in folded.results] == [_key(r) for r in kept.results]


def test_frames_out_of_time_order_are_inconclusive() -> None:
    c = A.BusCheck("frames", (("PlantFast", 1e-3),), A.Limit("at_least", 1.0), name="frames")
    folds = A.BusFolds([c], "ladrc")
    folds.add(A.FRAMES, "PlantFast", np.array([0.001, 0.002, 0.003]), math.inf)
    folds.add(A.FRAMES, "PlantFast", np.array([0.0025, 0.004]), math.inf)
    (r,) = evaluate([c], RunRecord("ladrc", bus_folds=folds, t_end=0.01, period=1e-3))
    assert r.status == "inconclusive" and "out of time order" in r.detail, r.detail
