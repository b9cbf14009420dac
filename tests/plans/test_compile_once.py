"""A controller's run compiles its plan's scenario once: the fault schedule takes the run's."""

from __future__ import annotations

from pathlib import Path

from hil.plans import RunOptions, load_plan, run_plan
from hil.plans._plan import Plan

FAULTS = Path(__file__).resolve().parents[2] / "test_plans" / "faults"


def test_each_run_compiles_its_plan_once(monkeypatch) -> None:
    plan = load_plan(FAULTS / "source_loss.yaml")  # LV events and timed faults: the schedule has work
    calls: list[str] = []
    compile_ = Plan.compile

    def counted(self: Plan):
        calls.append(self.name)
        return compile_(self)

    monkeypatch.setattr(Plan, "compile", counted)
    res = run_plan(plan, RunOptions(log_dir=None))
    assert len(calls) == len(res.runs) >= 1
    assert all(r.verdict == "pass" for r in res.runs), [(r.controller, r.verdict) for r in res.runs]
