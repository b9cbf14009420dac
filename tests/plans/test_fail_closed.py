"""Runs that must not pass on garbage: a plant that blows up, a controller whose output is not
finite, a run over its wall-clock budget. Each ends with verdict "error", naming what and when,
and its log is closed."""

from __future__ import annotations

import math

import pytest

from hil.controllers.base import Command, ControllerStatus
from hil.logs import open_log
from hil.plans import RunOptions, load_plan, run_plan
from tests.plans.test_runner import write_plan


def _plan(tmp_path, name, overrides=""):
    p = write_plan(tmp_path, name)
    if overrides:
        text = p.read_text().replace("scenario:", f"plant:\n  overrides:\n{overrides}scenario:", 1)
        p.write_text(text)
    return load_plan(p)


def test_a_plant_that_blows_up_ends_the_run_as_an_error(tmp_path):
    plan = _plan(tmp_path, "blowup", "    pmsm.L_q: 1e-9 H\n    pmsm.L_d: 1e-9 H\n")
    (out,) = run_plan(plan, RunOptions(log_dir=tmp_path)).runs
    assert out.verdict == "error"
    assert "non-finite plant state" in out.error and "at t = " in out.error
    assert all(math.isfinite(v) or v is None for v in (out.metrics["u_dc_max"],))  # the data before it
    log = open_log(out.log)
    assert log.complete and any(e["kind"] == "verdict" and e["detail"] == "error" for e in log.events())


class _NanController:
    name = "ladrc"

    def __init__(self, after: int) -> None:
        self.k, self.after = 0, after

    def reset(self) -> None:
        self.k = 0

    def step(self, m):
        self.k += 1
        return Command(1, 0.0, math.nan if self.k > self.after else 0.0, 0.0)

    def status(self):
        return ControllerStatus()


def test_a_non_finite_controller_output_ends_the_run_as_an_error(tmp_path, monkeypatch):
    import hil.plans._runner as runner

    monkeypatch.setattr(runner, "make_controller", lambda *a, **k: _NanController(after=200))
    (out,) = run_plan(_plan(tmp_path, "nanctl"), RunOptions(log_dir=tmp_path)).runs
    assert out.verdict == "error" and "non-finite controller output" in out.error
    assert "at t = 0.2000 s" in out.error
    assert open_log(out.log).complete


def test_a_run_over_its_timeout_is_an_error_with_its_log_closed(tmp_path):
    (out,) = run_plan(_plan(tmp_path, "slow"), RunOptions(log_dir=tmp_path, timeout_s=0.0)).runs
    assert out.verdict == "error" and "--timeout" in out.error
    assert out.sim_time_s < 1.2 and open_log(out.log).complete


@pytest.mark.parametrize("timeout", [None, 600.0])
def test_a_run_within_its_timeout_is_judged_as_usual(tmp_path, timeout):
    (out,) = run_plan(_plan(tmp_path, f"fast{timeout}"), RunOptions(log_dir=None, timeout_s=timeout)).runs
    assert out.verdict == "pass" and out.error is None


def test_a_run_that_cannot_start_closes_the_logs_of_the_runs_before_it(tmp_path, monkeypatch):
    """Two controllers; the second cannot start: the first's log is closed (marked not clean)."""
    import hil.plans._runner as runner
    from hil.errors import RunError

    plan = load_plan(write_plan(tmp_path, "two", controllers="[ladrc, pi]"))
    real = runner.run_controller
    calls = []

    def second_fails(plan, spec, *a, **k):
        calls.append(spec.label)
        if spec.label == "pi":
            raise RunError("pi: cannot start")
        return real(plan, spec, *a, **k)

    monkeypatch.setattr(runner, "run_controller", second_fails)
    with pytest.raises(RunError):
        run_plan(plan, RunOptions(log_dir=tmp_path / "logs"))
    (log,) = (tmp_path / "logs").glob("*.mcap")
    meta = open_log(log)
    assert calls == ["ladrc", "pi"] and meta.complete and meta.metadata["run_end"]["clean"] == "false"


def test_a_run_logs_the_bytes_it_ran_even_when_the_files_change(tmp_path):
    """The plan and the DBC are read once: the log attaches those bytes, not the file as it is later."""
    import shutil

    from hil.contract import DEFAULT_DBC, load_contract

    dbc = tmp_path / "copy.dbc"
    shutil.copy(DEFAULT_DBC, dbc)
    plan_path = write_plan(tmp_path, "edited")
    plan, contract = load_plan(plan_path), load_contract(dbc)
    ran_plan, ran_dbc = plan_path.read_bytes(), dbc.read_bytes()
    plan_path.write_text("# edited after loading\n")
    dbc.write_text("VERSION \"\"\n")
    (out,) = run_plan(plan, RunOptions(log_dir=tmp_path), contract=contract).runs
    log = open_log(out.log)
    assert log.attachments["plan.yaml"] == ran_plan and log.attachments["sbw_hil.dbc"] == ran_dbc
    assert log.metadata["plan"]["text"] == ran_plan.decode()


def test_a_comparison_with_a_run_that_stopped_early_is_inconclusive_not_judged(tmp_path, monkeypatch):
    """pi's run ends in error at 0.2 s: its partial figures are not compared with ladrc's whole run."""
    import hil.plans._runner as runner

    real = runner.make_controller
    monkeypatch.setattr(runner, "make_controller",
                        lambda name, *a, **k: _NanController(after=200) if name == "pi" else real(name, *a, **k))
    plan = load_plan(write_plan(tmp_path, "cmp_err", controllers="[ladrc, pi]",
                                assertions="  - {compare: E_SAT_ava, controller: ladrc, at_least: pi}"))
    ladrc, pi = run_plan(plan, RunOptions(log_dir=None)).runs
    assert pi.verdict == "error"
    (r,) = ladrc.results
    assert r.status == "inconclusive" and "did not run to its end" in r.detail and ladrc.verdict == "inconclusive"
