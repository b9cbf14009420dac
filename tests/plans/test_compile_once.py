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


def test_the_fault_schedule_is_asked_only_with_something_to_do() -> None:
    import time

    from hil.contract import load_contract
    from hil.driver import RunClock
    from hil.plans import _runner

    root = FAULTS.parent
    for path, busy in ((root / "return_to_center.yaml", False), (FAULTS / "source_loss.yaml", True)):
        plan = load_plan(path)
        obs = _runner._observers(plan, "ladrc", RunOptions(log_dir=None), load_contract(), plan.plant.params, [],
                                 None, RunClock(True, time.time()), plan.compile())
        assert (obs.schedule in obs.all()) is busy and obs.schedule.idle is not busy, path.name
