"""Loading wait_until steps and arrives/absent assertions (hil.plans._plan): what they become, and
every bad one a one-line PlanError at file:line:key (exit 2 in `hil validate`)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.cli import main
from hil.plans import PlanError, load_plan, vocabulary
from hil.plans import _assertions as A
from hil.plans import _scenario as S
from hil.units import Native

ROOT = Path(__file__).resolve().parents[2]
STEER = "duration: 4 s\nscenario:\n  steering:\n    - {hold: 1 s}\n"  # a wait on line 5 starts at 1 s


def _load(tmp_path, text: str, vocab=None):
    p = tmp_path / "plan.yaml"
    p.write_text(text)
    return load_plan(p, vocab)


def _error(tmp_path, text: str, vocab=None) -> PlanError:
    with pytest.raises(PlanError) as ei:
        _load(tmp_path, text, vocab)
    assert "\n" not in str(ei.value)
    return ei.value


def test_a_wait_until_step(tmp_path):
    plan = _load(tmp_path, STEER + "    - {wait_until: SteerAngle, below: 0.5 deg, abs: true, timeout: 2 s}\n"
                 "    - {at: 3.5 s, wait_until: u_dc, equals: 12 V, tol: 0.1 V, timeout: 0.5 s}\n")
    first, second = plan.scenario.steering[1:]
    assert first == S.Wait(A.Condition("SteerAngle", Native("angle", math.pi / 180), A.Limit("below", 0.5), True), 2.0)
    assert (first.line, first.key) == (5, "scenario.steering[1]")
    assert second.condition == A.Condition("u_dc", Native("voltage"), A.Limit("equals", 12.0, 0.1))
    assert second.at == 3.5 and second.timeout == 0.5
    assert second.condition.text() == "u_dc == 12 V \u00b1 0.1 V"


def test_a_wait_inside_a_repeat_is_allowed(tmp_path):
    plan = _load(tmp_path, "duration: 10 s\nscenario:\n  steering:\n    - repeat: 2\n      segments:\n"
                 "        - {ramp_to: 5 deg, over: 1 s}\n        - {release: true}\n"
                 "        - {wait_until: SteerAngle, abs: true, at_most: 0.5 deg, timeout: 2 s}\n")
    assert [w.t for w in plan.compile().waits] == [1.0, 2.0]


def test_wait_signals_come_from_the_vocabulary(tmp_path):
    vocab = vocabulary(signals={"steer_angle": Native("angle", math.pi / 180)})
    plan = _load(tmp_path, STEER + "    - {wait_until: steer_angle, below: 1 deg, timeout: 1 s}\n", vocab)
    assert plan.scenario.steering[1].condition.signal == "steer_angle"
    e = _error(tmp_path, STEER + "    - {wait_until: SteerAngle, below: 1 deg, timeout: 1 s}\n", vocab)
    assert (e.line, e.key) == (5, "scenario.steering[1].wait_until") and "did you mean 'steer_angle'?" in str(e)


WAIT_ERRORS = [
    ("{wait_until: SteerAngel, below: 1 deg, timeout: 1 s}", "wait_until", "did you mean 'SteerAngle'?"),
    ("{wait_until: SteerAngle, timeout: 1 s}", "", "exactly one comparator (below, at_most, above, at_least, "
     "equals), found none"),
    ("{wait_until: SteerAngle, below: 1 deg, above: 0 deg, timeout: 1 s}", "", "found 'below' and 'above'"),
    ("{wait_until: SteerAngle, below: 1, timeout: 1 s}", "below", "with a unit, e.g. '9 deg', found 1 (no unit)"),
    ("{wait_until: SteerAngle, below: 1 V, timeout: 1 s}", "below", "expected an angle"),
    ("{wait_until: SteerAngle, below: 1 deg, tol: 1 deg, timeout: 1 s}", "tol", "'tol' only with 'equals'"),
    ("{wait_until: SteerAngle, below: 0 deg, abs: true, timeout: 1 s}", "below",
     "a limit an absolute value can meet (abs: true), found '0 deg'"),
    ("{wait_until: SteerAngle, equals: -1 deg, tol: 0.5 deg, abs: true, timeout: 1 s}", "equals",
     "a limit an absolute value can meet"),
    ("{wait_until: SteerAngle, below: 1 deg, abs: yes please, timeout: 1 s}", "abs", "true or false"),
    ("{wait_until: SteerAngle, below: 1 deg}", "timeout", "a 'timeout' (the longest the wait may take), found none"),
    ("{wait_until: SteerAngle, below: 1 deg, timeout: 0 s}", "timeout", "a value > 0"),
    ("{wait_until: SteerAngle, below: 1 deg, timeout: 3.5 s}", "timeout", "a timeout that ends within the run (the "
     "wait starts at 1 s, the run lasts 4 s: at most 3 s), found 3.5 s"),
    ("{wait_until: SteerAngle, below: 1 deg, timout: 1 s}", "timout", "did you mean 'timeout'?"),
    ("{wait_until: SteerAngle, below: 1 deg, timeout: 1 s, over: 1 s}", "over", "expected one of wait_until"),
    ("{wait_until: [SteerAngle], below: 1 deg, timeout: 1 s}", "wait_until", "a single value, found a list"),
]


@pytest.mark.parametrize("step, key, part", WAIT_ERRORS, ids=[f"{i}:{c[1]}" for i, c in enumerate(WAIT_ERRORS)])
def test_bad_waits_are_errors_at_their_line_and_key(tmp_path, step, key, part):
    e = _error(tmp_path, STEER + f"    - {step}\n")
    assert (e.line, e.key) == (5, "scenario.steering[1]" + (f".{key}" if key else "")), str(e)
    assert part in str(e), str(e)


def test_a_timeout_past_the_run_in_a_later_cycle_of_a_repeat(tmp_path):
    e = _error(tmp_path, "duration: 3.5 s\nscenario:\n  steering:\n    - repeat: 3\n      segments:\n"
               "        - {hold: 1 s}\n        - {wait_until: t, above: 0 s, timeout: 1 s}\n")
    assert (e.line, e.key) == (7, "scenario.steering[0].segments[1].timeout")
    assert "the wait starts at 3 s, the run lasts 3.5 s: at most 500 ms" in str(e)


ARRIVAL_ERRORS = [
    ("{arrives: EcuStatsu}", "arrives", "did you mean 'EcuStatus'?"),
    ("{absent: EcuComand, window: [1 s, 2 s]}", "absent", "did you mean 'EcuCommand'?"),
    ("{arrives: EcuStatus, at_least: 0}", "at_least", "an integer in 1..1000000000000, found 0"),
    ("{arrives: EcuStatus, at_least: 2.5}", "at_least", "an integer, found 2.5"),
    ("{arrives: EcuStatus, below: 3}", "below", "expected one of arrives, window, at_least"),
    ("{absent: EcuStatus, at_least: 1}", "at_least", "expected one of absent, window"),
    ("{absent: EcuStatus, window: [2 s, 1 s]}", "window[1]", "an end after the start"),
    ("{absent: EcuStatus, window: [1 s, 5 s]}", "window[1]", "an end within the run"),
]


@pytest.mark.parametrize("item, key, part", ARRIVAL_ERRORS, ids=[f"{i}:{c[1]}" for i, c in enumerate(ARRIVAL_ERRORS)])
def test_bad_arrival_checks_are_errors_at_their_line_and_key(tmp_path, item, key, part):
    e = _error(tmp_path, f"duration: 4 s\nassertions:\n  - {item}\n")
    assert (e.line, e.key) == (3, f"assertions[0].{key}"), str(e)
    assert part in str(e), str(e)


def test_arrival_checks_and_their_names(tmp_path):
    plan = _load(tmp_path, "duration: 4 s\nassertions:\n  - {arrives: EcuStatus, window: [1 s, 2 s]}\n"
                 "  - {arrives: EcuStatus, window: [1 s, 2 s], at_least: 10}\n"
                 "  - {absent: EcuCommand, window: [1.0 s, 1.01 s]}\n")
    a, b, c = plan.assertions
    assert a == A.ArrivalCheck("EcuStatus", True, 1, A.Window(1.0, 2.0), a.name) and a.line == 3
    assert [x.name for x in (a, b, c)] == ["arrives(EcuStatus) in [1 s, 2 s] >= 1",
                                           "arrives(EcuStatus) in [1 s, 2 s] >= 10", "absent(EcuCommand) in [1 s, 1.01 s]"]
    assert c.limit == A.Limit("equals", 0.0)


def test_arrival_messages_come_from_the_vocabulary(tmp_path):
    from dataclasses import replace

    from hil.plans._plan import MessageInfo

    vocab = replace(vocabulary(), messages={"command": MessageInfo("ECU", 1e-3)})
    plan = _load(tmp_path, "duration: 4 s\nassertions:\n  - {absent: command, window: [1 s, 2 s]}\n", vocab)
    assert plan.assertions[0].message == "command"
    e = _error(tmp_path, "duration: 4 s\nassertions:\n  - {arrives: EcuCommand}\n", vocab)
    assert e.key == "assertions[0].arrives" and "found 'EcuCommand'" in str(e)


def test_hil_validate_exits_2_on_a_bad_wait(tmp_path, capsys):
    p = tmp_path / "plan.yaml"
    p.write_text(STEER + "    - {wait_until: SteerAngle, below: 1 deg, timeout: 9 s}\n")
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hil validate: error: {p}:5: key 'scenario.steering[1].timeout': expected a timeout that ends within the run")
    assert "\n" not in err



def test_the_shipped_wait_plan_validates():
    assert main(["validate", str(ROOT / "test_plans" / "wait_for_return.yaml")]) == 0
