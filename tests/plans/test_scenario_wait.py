"""wait_until steps in the compiled scenario (hil.plans._scenario) and the observer that judges them
(hil.plans._waits), driven by a stand-in node: the demand holds during a wait, the steering after
it is the layout's shifted by the periods the wait took, speed keeps the plan's time."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

import hil.plans._scenario as scenario
from hil.plans import load_plan
from hil.plans._waits import WaitSteps

T = 1e-3


def _plan(tmp_path, steering: str, extra: str = "duration: 3 s\n"):
    p = tmp_path / "wait.yaml"
    p.write_text(extra + "scenario:\n  speed:\n    - {at: 0 s, ramp_to: 10 km/h, over: 2 s}\n  steering:\n"
                 + textwrap.indent(textwrap.dedent(steering).strip("\n"), "    ") + "\n")
    return load_plan(p)


class _Node:
    """What WaitSteps reads of a plant node for a wait on `t`."""

    def __init__(self) -> None:
        self.k, self.t = 0, 0.0


def _drive(comp, waits: WaitSteps | None, n: int) -> list[tuple[float, float, bool]]:
    """The loop's order: the demand of tick k is taken, then after_period sees node.k = k."""
    demand = comp.demand(waits.clock if waits is not None else None)
    node = _Node()
    if waits is not None:
        waits.on_start(node)
    out = []
    for k in range(n):
        node.k, node.t = k, k * T
        out.append(demand(k * T))
        if waits is not None and k:
            waits.after_period(node)
            if waits.failed:
                break
    return out


def test_a_wait_takes_no_time_in_the_layout_and_holds_the_release(tmp_path):
    plan = _plan(tmp_path, """
        - {ramp_to: 5 deg, over: 0.5 s}
        - {release: true}
        - {wait_until: SteerAngle, abs: true, below: 0.5 deg, timeout: 1 s}
        - {ramp_to: -3 deg, over: 0.5 s}
        """)
    comp = plan.compile()
    (w,) = comp.waits
    assert (w.tick, w.t, w.delta, w.released) == (500, 0.5, 0.0, True)
    assert w.step.condition.text() == "|SteerAngle| < 0.5 deg" and w.step.timeout == 1.0 and w.step.line == 8
    assert scenario.scenario_end(plan.scenario) == pytest.approx(2.0)  # the speed ramp; steering ends at 1 s
    assert comp.delta_cmd[999] == pytest.approx(math.radians(-3.0) * 499 / 500)


def test_every_cycle_of_a_repeat_has_its_own_wait(tmp_path):
    plan = _plan(tmp_path, """
        - repeat: 3
          segments:
            - {ramp_to: 2 deg, over: 0.2 s}
            - {wait_until: t, at_least: 0 s, timeout: 0.1 s}
            - {return_to: 0 deg, over: 0.2 s}
        """)
    assert [w.tick for w in plan.compile().waits] == [200, 600, 1000]


def test_the_demand_holds_during_a_wait_then_the_steering_is_shifted(tmp_path, monkeypatch):
    monkeypatch.setattr(scenario, "CHUNK", 97)  # the shifted steering crosses chunks
    plan = _plan(tmp_path, """
        - {ramp_to: 5 deg, over: 0.4 s}
        - {wait_until: t, at_least: 0.75 s, timeout: 1 s}
        - {sine: {amplitude: 2 deg, frequency: 2 Hz, cycles: 2}}
        - {hold: 0.2 s}
        """)
    comp = plan.compile()
    got = _drive(comp, WaitSteps(comp, "wait.yaml"), comp.n)
    _, d, _, rel, v = comp.window(0, comp.n)
    # judged after period 749 -> 750 on t = 0.75 s: period 751 plays the layout's period 400
    off = 751 - 400
    assert [g[0] for g in got[:400]] == [float(x) for x in d[:400]]
    assert all(g[0] == math.radians(5.0) for g in got[400:751])  # held: the ramp's end
    assert [g[0] for g in got[751:]] == [float(x) for x in d[751 - off:comp.n - off]]
    assert [g[1] for g in got] == [float(x) for x in v]  # the speed keeps the plan's time
    assert not any(g[2] for g in got) and not rel.any()


def test_a_wait_that_holds_at_once_shifts_nothing_and_without_a_clock_the_demand_is_the_layout(tmp_path):
    plan = _plan(tmp_path, """
        - {ramp_to: 5 deg, over: 0.4 s}
        - {wait_until: t, at_least: 0 s, timeout: 1 s}
        - {return_to: 0 deg, over: 0.4 s}
        """)
    comp = plan.compile()
    layout = _drive(comp, None, comp.n)
    assert np.array_equal([g[0] for g in layout], comp.window(0, comp.n)[1])
    assert _drive(comp, WaitSteps(comp, "wait.yaml"), comp.n) == layout


def test_two_waits_in_a_row_are_judged_at_one_instant(tmp_path):
    plan = _plan(tmp_path, """
        - {hold: 0.1 s}
        - {wait_until: t, above: 0.3 s, timeout: 1 s}
        - {wait_until: t, at_least: 0 s, timeout: 1 s}
        - {ramp_to: 5 deg, over: 0.2 s}
        """)
    comp = plan.compile()
    waits = WaitSteps(comp, "wait.yaml")
    got = _drive(comp, waits, comp.n)
    assert waits.clock.pending is None and waits.clock.offset == 302 - 100
    first = next(k for k, g in enumerate(got) if g[0] > 0)
    assert first == 303  # t > 0.3 s first after period 300 -> 301; 302 plays period 100, a ramp of 0 at its start


def test_a_wait_past_its_timeout_fails_with_its_line_and_the_time(tmp_path):
    plan = _plan(tmp_path, """
        - {hold: 0.5 s}
        - {wait_until: t, above: 10 s, timeout: 1.25 s}
        - {ramp_to: 5 deg, over: 0.2 s}
        """)
    comp = plan.compile()
    waits = WaitSteps(comp, "wait.yaml")
    got = _drive(comp, waits, comp.n)
    assert waits.failed == "wait_until t > 10 s at wait.yaml:7 timed out after 1.25 s at t = 1.750 s"
    assert len(got) == 1751 and all(g[0] == 0.0 for g in got)


def test_a_wait_still_pending_at_the_end_of_the_run_is_unfinished(tmp_path):
    plan = _plan(tmp_path, """
        - {hold: 0.5 s}
        - {wait_until: t, above: 10 s, timeout: 2 s}
        """, extra="duration: 2.5 s\n")
    comp = plan.compile()
    waits = WaitSteps(comp, "wait.yaml")
    _drive(comp, waits, 2000)  # a run cut short at 2 s: the wait had 1.5 s of its 2 s
    assert waits.failed is None
    assert waits.unfinished(2.0) == ("wait_until t > 10 s at wait.yaml:7 had not held when the run ended at "
                                     "t = 2.000 s (after 1.5 s of its 2 s timeout)")
    assert waits.unfinished(0.4) is None  # it had not begun
