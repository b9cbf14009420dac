"""Plans for a free-running ECU, run end to end (hil.plans._runner): wait_until steps that hold,
time out or are still pending when the run ends, and arrives/absent checks on the frames."""

from __future__ import annotations

import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.contract import load_contract
from hil.driver import RunClock
from hil.logs import open_log
from hil.plans import RunOptions, load_plan, run_plan
from hil.plans import _runner

ROOT = Path(__file__).resolve().parents[2]
T = 1e-3


def _plan(tmp_path, body: str, name: str = "wait"):
    p = tmp_path / f"{name}.yaml"
    p.write_text(f"name: {name}\nseed: 2\ncontrollers: ladrc\n" + textwrap.dedent(body).lstrip("\n"))
    return load_plan(p)


def _events(log: str, kind: str) -> list[dict]:
    return [e for e in open_log(log).events() if e["kind"] == kind]


RETURN = """\
duration: 3 s
scenario:
  speed: 30 km/h
  steering:
    - {hold: 0.1 s}
    - {ramp_to: 8 deg, over: 0.5 s}
    - {release: true}
    - {wait_until: SteerAngle, abs: true, below: 0.5 deg, timeout: 1.5 s}
    - {hold: 0.2 s}
    - {ramp_to: -4 deg, over: 0.4 s}
    - {hold: 0.5 s}
assertions:
  - {max: delta_cmd, below: 10 deg}
  - {max: hands_off, below: 2}
  - {max: v, below: 40 km/h}
"""


def test_a_wait_holds_then_the_steering_continues_shifted(tmp_path):
    plan = _plan(tmp_path, RETURN)
    (out,) = run_plan(plan, RunOptions(log_dir=tmp_path, keep_traces=True)).runs
    assert out.verdict == "pass", out.results
    (held,) = _events(out.log, "wait_held")
    assert held["detail"] == "|SteerAngle| < 0.5 deg" and held["line"] == 11
    assert 0.2 < held["waited_s"] < 1.0  # the ECU's own return from 8 deg at 20 deg/s, whatever it took
    off = round(held["waited_s"] / T)
    tr = out.record.traces
    k = np.round(tr["t"] / T).astype(int)  # trace sample i is tick i + 1
    nominal = plan.compile()
    slow = (k % 10 == 0) & (k < nominal.n)  # the demand goes out with PlantSlow
    before, after = slow & (k < 600), slow & (k >= 600 + off + 10)
    assert np.array_equal(tr["delta_cmd"][before], nominal.delta_cmd[k[before]])
    assert np.array_equal(tr["delta_cmd"][after], nominal.delta_cmd[k[after] - off])  # the layout, shifted
    waiting = (k >= 600) & (k < 600 + off)
    assert np.all(tr["delta_cmd"][waiting] == 0.0) and np.all(tr["hands_off"][waiting] == 1.0)
    assert np.array_equal(tr["v"][slow], nominal.v[k[slow]])  # the speed keeps the plan's time


def test_a_wait_that_times_out_ends_the_run_in_error_with_a_closed_log(tmp_path):
    plan = _plan(tmp_path, RETURN.replace("abs: true, below: 0.5 deg, timeout: 1.5 s", "above: 20 deg, timeout: 1.2 s"))
    (out,) = run_plan(plan, RunOptions(log_dir=tmp_path)).runs
    msg = f"wait_until SteerAngle > 20 deg at {plan.path}:11 timed out after 1.2 s at t = 1.800 s"
    assert (out.verdict, out.error, out.sim_time_s) == ("error", msg, pytest.approx(1.8))
    assert [(r.name, r.status, r.detail) for r in out.results if r.name == "run completed"] == [
        ("run completed", "fail", msg)]
    log = open_log(out.log)
    assert log.complete and [e["detail"] for e in log.events() if e["kind"] == "verdict"] == ["error"]


def test_hil_run_exits_1_on_a_wait_that_timed_out(tmp_path, capsys):
    plan = _plan(tmp_path, RETURN.replace("abs: true, below: 0.5 deg", "above: 20 deg"))
    assert main(["run", str(plan.path), "--quiet", "--log-dir", str(tmp_path)]) == 1
    assert "timed out after 1.5 s at t = 2.100 s" in capsys.readouterr().out


def test_a_wait_still_pending_when_the_run_ends_is_an_error(tmp_path):
    # the first wait takes 0.4 s, so the second begins at 0.9 s, not 0.5 s: the run ends 1.6 s into it
    plan = _plan(tmp_path, """\
        duration: 2.5 s
        scenario:
          steering:
            - {hold: 0.2 s}
            - {wait_until: t, at_least: 0.6 s, timeout: 1 s}
            - {hold: 0.3 s}
            - {wait_until: t, above: 100 s, timeout: 2 s}
        assertions:
          - {max: u_dc_max, below: 13.6 V}
        """)
    (out,) = run_plan(plan, RunOptions(log_dir=None)).runs
    assert out.verdict == "error"
    assert out.error == (f"wait_until t > 100 s at {plan.path}:10 had not held when the run ended at t = 2.500 s "
                         "(after 1.599 s of its 2 s timeout)")


def test_a_wait_for_the_ecu_and_one_on_the_plant_truth(tmp_path):
    plan = _plan(tmp_path, """\
        duration: 1.5 s
        scenario:
          steering:
            - {wait_until: ControllerState, equals: 1, timeout: 0.1 s}
            - {ramp_to: 3 deg, over: 0.3 s}
            - {wait_until: delta_f, at_least: 2.9 deg, timeout: 0.5 s}
            - {return_to: 0 deg, over: 0.3 s}
            - {hold: 0.2 s}
        assertions:
          - {max: SteerAngle, below: 3.5 deg}
        """)
    (out,) = run_plan(plan, RunOptions(log_dir=tmp_path)).runs
    assert out.verdict == "pass", out.results
    ready, angle = _events(out.log, "wait_held")
    assert ready["detail"] == "ControllerState == 1 \u00b1 1e-09" and ready["waited_s"] < 0.02  # its first status
    assert angle["detail"] == "delta_f >= 2.9 deg" and angle["t"] > 0.3


def test_a_plan_without_a_wait_has_no_wait_observer(tmp_path):
    plan = load_plan(ROOT / "test_plans" / "return_to_center.yaml")
    contract = load_contract()
    obs = _runner._observers(plan, "ladrc", RunOptions(log_dir=None), contract, plan.plant.params, [], None,
                             RunClock(True, time.time()), plan.compile())
    assert obs.waits is None and obs.e2e is not None  # its bus check reads E2E errors
    assert obs.frames is None  # ... and no frame times
    assert not any(type(o).__name__ == "WaitSteps" for o in obs.all())


ARRIVALS = """\
duration: 1.2 s
scenario:
  steering:
    - {ramp_to: 5 deg, over: 0.4 s}
    - {hold: 0.8 s}
faults:
  # the plant sends no PlantFast for 30 ms: the ECU, answering each, sends no EcuCommand either
  - {at: 0.5 s, duration: 30 ms, kind: drop, message: PlantFast}
assertions:
  - {arrives: EcuStatus, window: [0.2 s, 0.4 s]}
  - {arrives: EcuStatus, window: [0.2 s, 0.4 s], at_least: 25}
  - {arrives: HarnessControl}
  - {absent: EcuCommand, window: [0.505 s, 0.525 s]}
  - {absent: EcuCommand, window: [0.4 s, 0.52 s]}
  - {absent: PlantFast, window: [0.5 s, 0.529 s]}
  - {arrives: PlantFast, window: [0.1001 s, 0.1005 s]}
"""


def test_arrives_and_absent_on_the_frames_of_a_run(tmp_path):
    (out,) = run_plan(_plan(tmp_path, ARRIVALS, "arrivals"), RunOptions(log_dir=None)).runs
    got = [(r.name, r.status, r.value) for r in out.results]
    assert got == [
        ("arrives(EcuStatus) in [0.2 s, 0.4 s] >= 1", "pass", 20),
        ("arrives(EcuStatus) in [0.2 s, 0.4 s] >= 25", "fail", 20),
        ("arrives(HarnessControl) >= 1", "pass", 2),  # the run protocol: start and stop
        ("absent(EcuCommand) in [0.505 s, 0.525 s]", "pass", 0),
        ("absent(EcuCommand) in [0.4 s, 0.52 s]", "fail", 100),
        ("absent(PlantFast) in [0.5 s, 0.529 s]", "pass", 0),
        ("arrives(PlantFast) in [0.1001 s, 0.1005 s] >= 1", "inconclusive", pytest.approx(np.nan, nan_ok=True)),
    ]
    assert out.verdict == "fail"
    assert out.results[-1].detail == "no control period starts in [0.1001 s, 0.1005 s]"
