"""`integral:` (a power's energy over a window) and `each: return` (one window per return_to
segment of the scenario, the worst one counts): parsing, errors at file:line, and evaluation on
recorded traces (docs/test_plans.md)."""

from __future__ import annotations

import re
import textwrap

import numpy as np
import pytest

from hil.plans import PlanError, RunRecord, evaluate, load_plan

T = 1e-3
N = 10000  # 10 s at 1 ms
t = np.arange(N) * T
# steer out 0-2 s, hold to 3 s, return 3-4 s, steer out 4-6 s, hold to 7 s, return 7-8 s, hold to 10 s
SCENARIO = """\
scenario:
  steering:
    - repeat: 2
      segments:
        - {ramp_to: 10 deg, over: 2 s}
        - {hold: 1 s}
        - {return_to: 0 deg, over: 1 s}
    - {hold: 2 s}
"""


@pytest.fixture
def plan(tmp_path, vocab):
    def _plan(items: str, scenario: str = SCENARIO):
        body = textwrap.indent(textwrap.dedent(items).strip("\n"), "  ")
        p = tmp_path / "plan.yaml"
        p.write_text("duration: 10 s\ncontrollers: [ladrc, traditional]\n" + scenario + "assertions:\n" + body + "\n",
                     encoding="utf-8")
        return load_plan(p, vocab)

    return _plan


def _power(first: float, second: float) -> np.ndarray:
    """A 1 s pulse of `first` W in the first return, `second` W in the second, 0 elsewhere."""
    p = np.zeros(N)
    p[(t >= 3.0) & (t < 4.0)] = first
    p[(t >= 7.0) & (t < 8.0)] = second
    return p


def _run(**traces) -> RunRecord:
    return RunRecord("ladrc", {"t": t, **traces}, period=T)


def test_each_return_makes_one_window_per_return_to_segment(plan):
    (c,) = plan("- {integral: P_rec, each: return, above: 1 J}").assertions
    assert c.each == "return" and [(w.start, w.end) for w in c.windows] == [(3.0, 4.0), (7.0, 8.0)]
    assert c.native.dimension == "energy"


def test_integral_is_the_energy_of_a_power(plan):
    checks = plan("""
        - {integral: P_rec, window: [0 s, end], equals: 5 J, tol: 1e-9 J}
        - {integral: P_rec, window: [3 s, 4 s], equals: 3 J, tol: 1e-9 J}
    """).assertions
    res = evaluate(checks, _run(P_rec=_power(3.0, 2.0)))
    assert [r.status for r in res] == ["pass", "pass"], res
    assert res[0].value == pytest.approx(5.0) and res[0].unit == "J"


def test_each_return_holds_only_if_every_return_holds_and_names_the_worst(plan):
    """3 J in the first return, 0.2 J in the second: 'above 1 J' fails on the second, and the
    value is the second's; 'below 4 J' holds in both, the worst being the first."""
    checks = plan("""
        - {integral: P_rec, each: return, above: 1 J}
        - {integral: P_rec, each: return, below: 4 J}
        - {integral: P_rec, each: return, equals: 3 J, tol: 0.5 J}
    """).assertions
    above, below, equal = evaluate(checks, _run(P_rec=_power(3.0, 0.2)))
    assert above.status == "fail" and above.value == pytest.approx(0.2)
    assert "worst: return 2 of 2 [7 s, 8 s]; holds in 1 of 2" in above.detail
    assert above.name == "integral(P_rec) in each return > 1 J"
    assert below.status == "pass" and below.value == pytest.approx(3.0) and "return 1 of 2" in below.detail
    assert equal.status == "fail" and equal.value == pytest.approx(0.2)
    ok = evaluate(checks[:1], _run(P_rec=_power(3.0, 2.0)))[0]
    assert ok.status == "pass" and ok.value == pytest.approx(2.0)


def test_each_return_is_inconclusive_when_a_return_cannot_be_judged(plan):
    """A run that ended at 7.5 s did not see the second return end: not a pass on the first
    alone. A non-finite sample in one return: inconclusive, naming it."""
    (c,) = plan("- {max: P_rec, each: return, below: 10 W}").assertions
    cut = RunRecord("ladrc", {"t": t[:7500], "P_rec": _power(3.0, 2.0)[:7500]}, period=T)
    r = evaluate([c], cut)[0]
    assert r.status == "inconclusive" and r.detail.startswith("return 2 of 2 [7 s, 8 s]: the run ended")
    p = _power(3.0, 2.0)
    p[3500] = np.nan
    r = evaluate([c], _run(P_rec=p))[0]
    assert r.status == "inconclusive" and "return 1 of 2" in r.detail and "not finite" in r.detail


@pytest.mark.parametrize("item, scenario, key, expected", [
    ("{integral: u_dc, each: return, above: 1 J}", SCENARIO, "integral",
     "expected a power signal (its integral over the window is an energy), found 'u_dc' (voltage)"),
    ("{integral: P_rec, each: retrun, above: 1 J}", SCENARIO, "each",
     "expected a kind of window: return, found 'retrun'; did you mean 'return'?"),
    ("{max: P_rec, each: return, window: [0 s, 5 s], above: 1 W}", SCENARIO, "each",
     "expected 'each' or 'window', not both, found both"),
    ("{max: P_rec, each: return, above: 1 W}", "scenario:\n  steering:\n    - {ramp_to: 10 deg, over: 2 s}\n",
     "each", "expected a scenario with return_to segments, found none"),
    ("{max: P_rec, each: return, above: 1 W}",
     SCENARIO.replace("    - {hold: 2 s}\n", "    - {wait_until: steer_angle, abs: true, below: 1 deg, timeout: 1 s}\n"),
     "each", "expected a scenario without wait_until steps"),
])
def test_bad_each_and_integral_name_file_line_and_key(plan, tmp_path, item, scenario, key, expected):
    with pytest.raises(PlanError) as e:
        plan("- " + item, scenario)
    lines = (tmp_path / "plan.yaml").read_text().splitlines()
    line = next(i for i, ln in enumerate(lines, 1) if ln.startswith("  - {"))
    assert re.match(rf".*plan\.yaml:{line}: key 'assertions\[0\]\.{key}': {re.escape(expected)}", str(e.value)), str(e.value)
