"""Assertion evaluation (hil.plans._assertions) on synthetic recorded runs, assertions written as plans."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from hil.plans._assertions import (AssertionResult, BusLog, Limit, RunRecord, StatCheck, Window, evaluate, format_table,
                            onsets)
from hil.plans import load_plan, vocabulary
from hil.units import Native

T = 1e-3
N = 3000  # 3 s at 1 ms
t = np.arange(N) * T


@pytest.fixture
def checks(tmp_path, vocab):
    """Assertions of a plan with the given assertion lines (duration 3 s, ladrc/pi/dissipation)."""

    def _checks(items: str, extra: str = ""):
        body = textwrap.indent(textwrap.dedent(items).strip("\n"), "  ")
        text = ("duration: 3 s\ncontrollers: [ladrc, pi, dissipation]\n" + textwrap.dedent(extra)
                + "assertions:\n" + body + "\n")
        p = tmp_path / "plan.yaml"
        p.write_text(text, encoding="utf-8")
        return load_plan(p, vocab).assertions

    return _checks


def _u_dc() -> np.ndarray:
    """12 V, a spike to 13.2 V for 30 ms at 0.2 s (before the window), a 12.9 V bump at 0.5 s
    decaying to within 0.2 V by 0.8 s."""
    u = np.full(N, 12.0)
    u[200:230] = 13.2
    bump = (t >= 0.5) & (t < 0.8)
    u[bump] = 12.9 - 0.7 * (t[bump] - 0.5) / 0.3  # 12.9 -> 12.2
    return u


def run(controller: str = "ladrc", **kw) -> RunRecord:
    traces = {"t": t, "u_dc": _u_dc(), "delta_f": np.radians(np.minimum(t, 1.0) * 9.0),
              "SteerAngle": np.minimum(t, 1.0) * 9.0}
    traces.update(kw.pop("traces", {}))
    return RunRecord(controller=controller, traces=traces, **kw)


def one(results: list[AssertionResult]) -> AssertionResult:
    assert len(results) == 1, results
    return results[0]


# --------------------------------------------------------------------------- statistics and windows


def test_max_with_window_excludes_the_earlier_spike(checks):
    c = checks("""
        - {max: u_dc, window: [0.4 s, end], below: 13.0 V}
        - {max: u_dc, below: 13.0 V}
        - {max: u_dc, window: [0.1 s, 0.25 s], at_least: 13.2 V}
        """)
    r = evaluate(c, run())
    assert r[0].name == "max(u_dc) in [0.4 s, end] < 13 V"
    assert r[0].passed and r[0].value == pytest.approx(12.9) and r[0].unit == "V" and r[0].limit == 13.0
    assert not r[1].passed and r[1].value == pytest.approx(13.2) and "at t = 0.2 s" in r[1].detail
    assert r[2].passed


def test_window_edges_are_inclusive(checks):
    x = np.zeros(N)
    x[400] = 5.0  # exactly at 0.4 s
    x[1000] = 7.0  # exactly at 1.0 s
    rec = run(traces={"u_dc": x})
    r = evaluate(checks("""
        - {max: u_dc, window: [0.4 s, 0.9 s], equals: 5 V}
        - {max: u_dc, window: [0.401 s, 1 s], equals: 7 V}
        - {max: u_dc, window: [0.401 s, 0.999 s], equals: 0 V}
        """), rec)
    assert [x.passed for x in r] == [True, True, True]


def test_min_mean_final(checks):
    r = evaluate(checks("""
        - {min: u_dc, above: 11.9 V}
        - {mean: u_dc, window: [1 s, end], equals: 12 V, tol: 1 mV}
        - {final: SteerAngle, equals: 9 deg, tol: 0.01 deg}
        - {final: delta_f, window: [0 s, 0.5 s], below: 4.6 deg}
        """), run())
    assert all(x.passed for x in r), r
    assert r[3].unit == "deg" and r[3].value == pytest.approx(4.5)  # rad recorded, deg reported


def test_failing_stat_and_angle_units(checks):
    r = evaluate(checks("""
        - {max: delta_f, below: 8 deg}
        - {max: SteerAngle, below: 0.1 rad}
        - {min: u_dc, at_least: 12.5 V}
        """), run())
    assert [x.passed for x in r] == [False, False, False]
    assert r[0].value == pytest.approx(9.0) and r[0].limit == pytest.approx(8.0)
    assert r[1].limit == pytest.approx(math.degrees(0.1)) and r[1].value == pytest.approx(9.0)


def test_missing_signal_or_time_fails(checks):
    c = checks("- {max: P_R, below: 1 W}")
    r = one(evaluate(c, run()))
    assert not r.passed and r.status == "inconclusive" and math.isnan(r.value) and "signal 'P_R' not recorded" in r.detail
    rec = RunRecord("ladrc", traces={"P_R": np.zeros(3)})
    assert "no time trace" in one(evaluate(c, rec)).detail
    rec = RunRecord("ladrc", traces={"t": t, "P_R": np.zeros(5)})
    assert "has 5 samples" in one(evaluate(c, rec)).detail


def test_empty_window_fails():
    c = StatCheck("max", "u_dc", Native("voltage"), Limit("below", 13.0), Window(5.0, 6.0), "late")
    r = one(evaluate([c], run()))
    assert not r.passed and r.status == "inconclusive" and "no samples" in r.detail


# --------------------------------------------------------------------------- time above / settling


def test_time_above_total_and_continuous(checks):
    x = np.full(N, 12.0)
    x[100:120] = 13.5  # 20 ms
    x[500:540] = 13.5  # 40 ms
    rec = run(traces={"u_dc": x})
    r = evaluate(checks("""
        - {time_above: u_dc, threshold: 13 V, at_most: 50 ms}
        - {time_above: u_dc, threshold: 13 V, continuous: true, at_most: 50 ms}
        - {time_above: u_dc, threshold: 13 V, window: [0.3 s, end], at_most: 50 ms}
        - {time_below: u_dc, threshold: 12.5 V, at_least: 2.9 s}
        """), rec)
    assert not r[0].passed and r[0].value == pytest.approx(60.0) and r[0].unit == "ms"
    assert r[0].name == "time(u_dc > 13 V) <= 50 ms" and "first at t = 0.1 s" in r[0].detail
    assert r[1].passed and r[1].value == pytest.approx(40.0) and r[1].name.startswith("longest(")
    assert r[2].passed and r[2].value == pytest.approx(40.0)
    assert r[3].passed and r[3].value == pytest.approx(2.94)


def test_settling(checks):
    c = checks("""
        - {settling: u_dc, target: 12 V, band: 0.2 V, after: 0.4 s, at_most: 0.5 s}
        - {settling: u_dc, target: 12 V, band: 0.2 V, after: 0.4 s, at_most: 0.3 s}
        - {settling: u_dc, target: 12 V, band: 0.2 V, after: 1 s, equals: 0 s}
        - {settling: u_dc, target: 13 V, band: 0.2 V, after: 1 s, at_most: 1 s}
        - {settling: u_dc, target: 12 V, band: 0.2 V, after: 0.4 s, until: 0.7 s, at_most: 1 s}
        """)
    r = evaluate(c, run())
    # the bump enters 12 +- 0.2 V at 12.9 - 0.7 (t - 0.5)/0.3 <= 12.2 -> t = 0.8 s (the sample after)
    assert r[0].passed and r[0].unit == "ms" and r[0].value == pytest.approx(400.0)
    assert not r[1].passed
    assert r[2].passed and r[2].value == 0.0
    assert not r[3].passed and math.isinf(r[3].value) and "outside the band" in r[3].detail
    assert not r[4].passed and math.isinf(r[4].value)


# --------------------------------------------------------------------------- metrics and pacing


def test_metric_checks(checks):
    c = checks("""
        - {metric: E_R, equals: 0 J, tol: 1e-6 J}
        - {metric: eta_rec, above: 10 %}
        - {metric: eta_rec, above: 25}
        - {metric: u_dc_max, below: 13.6 V}
        - {metric: E_rec_net, at_least: 1 J}
        """)
    rec = run(metrics={"E_R": 5e-7, "eta_rec": 21.3, "u_dc_max": 12.95})
    r = evaluate(c, rec)
    assert r[0].passed and r[0].name == "E_R == 0 J \u00b1 1e-06 J"
    assert r[1].passed and r[1].unit == "%" and r[1].value == pytest.approx(21.3) and r[1].limit == pytest.approx(10)
    assert not r[2].passed
    assert r[3].passed
    assert not r[4].passed and "'E_rec_net' not recorded" in r[4].detail
    rec.metrics["E_R"] = 2e-6
    assert not evaluate(c, rec)[0].passed


def test_pacing_checks_read_counters(checks):
    c = checks("""
        - {pacing: deadline_misses, at_most: 0}
        - {pacing: lateness_p99_us, below: 500}
        - {pacing: lateness_p99_us, below: 0.4 ms}
        """)
    good = evaluate(c, run(counters={"deadline_misses": 0, "lateness_p99_us": 120.0}))
    assert [x.passed for x in good] == [True, True, True]
    assert good[1].unit == "us" and good[1].value == pytest.approx(120.0)
    bad = evaluate(c, run(counters={"deadline_misses": 3, "lateness_p99_us": 800.0}))
    assert [x.passed for x in bad] == [False, False, False]


# --------------------------------------------------------------------------- bus checks


def _frames(period: float, t0: float = 0.0, t1: float = 3.0) -> np.ndarray:
    return np.arange(t0, t1 - 1e-12, period)


def test_cycle_time_violations(checks):
    c = checks("""
        - {bus: cycle_time_violations, message: PlantFast, tolerance: 10 %, at_most: 0}
        - {bus: cycle_time_violations, message: PlantFast, window: [1.1 s, end], at_most: 0}
        - {bus: cycle_time_violations, message: [PlantSlow, EcuStatus], at_most: 0}
        - {bus: cycle_time_violations, at_most: 0}
        """)
    fast = _frames(1e-3)
    fast = fast[(fast < 1.0) | (fast > 1.0045)]  # 5 frames dropped at 1 s: one 6 ms period
    frames = {"PlantFast": fast, "EcuCommand": _frames(1e-3) + 2e-4, "PlantSlow": _frames(0.01),
              "EcuStatus": _frames(0.01, 0.005), "PlantStatus": _frames(0.1, 0.002)}
    r = evaluate(c, run(bus=BusLog(frames=frames)))
    assert not r[0].passed and r[0].value == 1 and "1 periods 6 ms vs 1 ms" in r[0].detail
    assert r[0].name == "cycle_time_violations(PlantFast, \u00b110 %) <= 0"
    assert r[1].passed and r[1].value == 0
    assert r[2].passed
    assert not r[3].passed and r[3].value == 1 and r[3].name.startswith("cycle_time_violations(all")

    # jitter inside the tolerance passes, outside fails
    rng = np.random.default_rng(1)
    frames["PlantFast"] = _frames(1e-3) + rng.uniform(-4e-5, 4e-5, 3000)
    assert evaluate(c, run(bus=BusLog(frames=frames)))[0].passed
    frames["PlantFast"] = _frames(1e-3) + np.tile([0.0, 1.5e-4], 1500)
    assert not evaluate(c, run(bus=BusLog(frames=frames)))[0].passed

    # a cyclic message never seen is a violation, not a silent pass
    del frames["PlantSlow"]
    r = evaluate(c, run(bus=BusLog(frames=frames)))
    assert not r[2].passed and "PlantSlow: 0 frames" in r[2].detail


def test_timeouts(checks):
    c = checks("""
        - {bus: timeouts, message: EcuCommand, at_most: 0}
        - {bus: timeouts, message: EcuCommand, timeout: 10 ms, at_most: 0}
        - {bus: timeouts, message: EcuCommand, window: [0 s, 1 s], at_most: 0}
        """)
    ecu = _frames(1e-3)
    ecu = ecu[(ecu < 1.5) | (ecu >= 1.505)]  # 6 ms gap
    r = evaluate(c, run(bus=BusLog(frames={"EcuCommand": ecu})))
    assert not r[0].passed and r[0].value == 1 and "longest gap 6 ms" in r[0].detail
    assert r[1].passed and r[2].passed
    # the ECU stops at 2.5 s: the silence to the end of the record is a timeout too
    r = evaluate(c, run(bus=BusLog(frames={"EcuCommand": _frames(1e-3, 0.0, 2.5)})))
    assert r[0].value == 1 and r[1].value == 1


def test_e2e_unexpected_and_frame_counts(checks):
    c = checks("""
        - {bus: e2e_errors, at_most: 0}
        - {bus: e2e_errors, message: EcuCommand, window: [2 s, end], at_most: 0}
        - {bus: unexpected_ids, at_most: 0}
        - {bus: frames, message: EcuCommand, at_least: 2900}
        """)
    bus = BusLog(frames={"EcuCommand": _frames(1e-3)}, e2e_errors={"EcuCommand": np.array([1.2, 1.3])},
                 unexpected=np.array([0.5]), unexpected_ids=(0x7FF,))
    r = evaluate(c, run(bus=bus))
    assert not r[0].passed and r[0].value == 2
    assert r[1].passed
    assert not r[2].passed and r[2].value == 1 and "0x7FF" in r[2].detail
    assert r[3].passed and r[3].value == 3000
    bus = BusLog(frames={"EcuCommand": _frames(1e-3, 0, 1)})
    r = evaluate(c, run(bus=bus))
    assert r[0].passed and r[2].passed and not r[3].passed


def test_arrives_and_absent(checks):
    c = checks("""
        - {arrives: EcuStatus, window: [1 s, 2 s]}
        - {arrives: EcuStatus, window: [1 s, 2 s], at_least: 101}
        - {absent: EcuCommand, window: [1.0 s, 1.01 s]}
        - {absent: EcuCommand, window: [2.5 s, end]}
        - {arrives: EcuStatus, window: [2.5 s, end]}
        """)
    status = _frames(10e-3, 0.005, 2.4)  # every 10 ms, the ECU stops at 2.4 s
    cmd = _frames(1e-3)
    cmd = cmd[(cmd < 1.0) | (cmd > 1.0105)]
    r = evaluate(c, run(bus=BusLog(frames={"EcuStatus": status, "EcuCommand": cmd})))
    assert [(x.status, x.value, x.op, x.limit) for x in r] == [
        ("pass", 100, ">=", 1), ("fail", 100, ">=", 101), ("pass", 0, "==", 0), ("fail", 500, "==", 0),
        ("fail", 0, ">=", 1)]
    assert r[1].detail == "100 valid frames" and r[3].detail == "500 frames, the first at t = 2.5 s"


def test_malformed_frames_do_not_arrive_but_are_not_absent(checks):
    c = checks("""
        - {arrives: EcuStatus, window: [1 s, 1.1 s]}
        - {absent: EcuStatus, window: [1 s, 1.1 s]}
        """)
    bad = np.array([1.005, 1.015])  # the only two frames in the window, of another DLC
    bus = BusLog(frames={"EcuStatus": np.array([0.995, *bad, 1.2])}, malformed={"EcuStatus": bad})
    r = evaluate(c, run(bus=bus))
    assert (r[0].status, r[0].value, r[0].detail) == ("fail", 0, "0 valid frames, 2 malformed")
    assert (r[1].status, r[1].value) == ("fail", 2)


def test_arrival_windows_the_run_did_not_judge_are_inconclusive(checks):
    c = checks("""
        - {arrives: EcuStatus, window: [2 s, 2.5 s]}
        - {absent: EcuCommand, window: [1.0001 s, 1.0009 s]}
        - {absent: EcuCommand, window: [1.0001 s, 1.001 s]}
        """)
    rec = run(bus=BusLog(frames={"EcuCommand": _frames(1e-3, 0.0, 1.5)}))
    rec.t_end, rec.period = 1.5, 1e-3  # the run stopped at 1.5 s (a wait timed out, say)
    r = evaluate(c, rec)
    assert [x.status for x in r] == ["inconclusive", "inconclusive", "fail"]
    assert r[0].detail == "the run ended at t = 1.5 s, before the window [2 s, 2.5 s] did"
    assert r[1].detail == "no control period starts in [1.0001 s, 1.0009 s]"
    assert r[2].value == 1  # the frame of period 1001


# --------------------------------------------------------------------------- comparisons, filters


def test_compare_between_controllers(checks):
    c = checks("""
        - {compare: u_dc_max, controller: ladrc, below: pi}
        - {compare: E_rec_net, above: dissipation}
        - {compare: eta_rec, controller: pi, equals: ladrc, tol: 1 %}
        """)
    ladrc = run("ladrc", metrics={"u_dc_max": 12.95, "E_rec_net": 3.0, "eta_rec": 21.0})
    pi = run("pi", metrics={"u_dc_max": 13.3, "E_rec_net": 2.0, "eta_rec": 21.5})
    diss = run("dissipation", metrics={"u_dc_max": 12.6, "E_rec_net": 0.0, "eta_rec": 0.0})
    others = {"ladrc": ladrc, "pi": pi, "dissipation": diss}
    r = evaluate(c, ladrc, others)
    assert [x.name for x in r] == ["u_dc_max(ladrc) < u_dc_max(pi)", "E_rec_net(each) > E_rec_net(dissipation)"]
    assert r[0].passed and r[0].value == pytest.approx(12.95) and r[0].limit == pytest.approx(13.3)
    assert r[1].passed
    r = evaluate(c, pi, others)
    assert [x.passed for x in r] == [True, True]  # E_rec_net(pi) > 0; eta within 1 %
    assert evaluate(c, diss, others) == []  # the reference is not compared with itself
    pi.metrics["u_dc_max"] = 12.9
    assert not evaluate(c, ladrc, others)[0].passed
    pi.metrics["eta_rec"] = 23.0
    assert not evaluate(c, pi, others)[1].passed
    # a missing run or metric cannot be judged: inconclusive, never a pass
    r = evaluate(c, ladrc, {"ladrc": ladrc})
    assert not r[0].passed and r[0].status == "inconclusive" and "controller 'pi' did not run" in r[0].detail
    pi.metrics["u_dc_max"] = float("nan")
    r = evaluate(c, ladrc, others)[0]
    assert r.status == "inconclusive" and "of 'pi': nan" in r.detail
    del pi.metrics["u_dc_max"]
    r = evaluate(c, ladrc, others)[0]
    assert r.status == "inconclusive" and "of 'pi': not recorded" in r.detail


def test_controller_filter(checks):
    c = checks("""
        - {max: u_dc, below: 14 V, controller: ladrc}
        - {max: u_dc, below: 14 V, controller: [pi, dissipation]}
        - {max: u_dc, below: 14 V}
        """)
    assert [x.name for x in evaluate(c, run("ladrc"))] == ["max(u_dc) < 14 V [ladrc]", "max(u_dc) < 14 V"]
    assert len(evaluate(c, run("pi"))) == 2
    assert all(x.controller == "pi" for x in evaluate(c, run("pi")))


# --------------------------------------------------------------------------- events


FAULTS = """
faults:
  - {at: 1 s, duration: 100 ms, kind: silence_controller, name: ecu_silent}
  - {at: 2 s, kind: drop, message: PlantFast}
"""


def test_event_within_after_fault(checks):
    c = checks("""
        - {event: safe_state, after_fault: ecu_silent, within: 5 ms}
        - {event: safe_state, after_fault: 1, within: 5 periods}
        """, FAULTS)
    assert c[0].name == "safe_state within 5 ms after fault 'ecu_silent' (silence_controller)"
    assert c[1].within == pytest.approx(5e-3) and c[1].t_ref == 2.0
    r = evaluate(c, run(events={"safe_state": np.array([0.2, 1.003, 2.008])}))
    assert r[0].passed and r[0].value == pytest.approx(3.0) and r[0].unit == "ms"
    assert not r[1].passed and r[1].value == pytest.approx(8.0)
    r = evaluate(c, run())
    assert not r[0].passed and math.isinf(r[0].value) and "no safe_state after" in r[0].detail


def test_event_counts(checks):
    c = checks("""
        - {event: cmd_timeout, after_fault: ecu_silent, at_least: 1}
        - {event: safe_state, window: [0 s, 0.99 s], at_most: 0}
        - {event: e2e_error, at_most: 0}
        """, FAULTS)
    assert c[0].window.start == 1.0 and c[0].window.end == pytest.approx(1.1)
    r = evaluate(c, run(events={"cmd_timeout": np.array([1.004]), "safe_state": np.array([1.005])}))
    assert [x.passed for x in r] == [True, True, True]
    r = evaluate(c, run(events={"cmd_timeout": np.array([1.2]), "safe_state": np.array([0.5]),
                                "e2e_error": np.array([2.5])}))
    assert [x.passed for x in r] == [False, False, False]


def test_assertion_errors_point_at_lines(tmp_path, vocab):
    from hil.plans import PlanError

    cases = [
        ("- {max: u_cd, below: 13 V}", "assertions[0].max", "did you mean 'u_dc'?"),
        ("- {max: u_dc, bellow: 13 V}", "assertions[0].bellow", "did you mean 'below'?"),
        ("- {max: u_dc}", "assertions[0]", "exactly one comparator"),
        ("- {max: u_dc, below: 13 V, above: 11 V}", "assertions[0]", "found 'below' and 'above'"),
        ("- {max: u_dc, below: 13 A}", "assertions[0].below", "found '13 A' (a current)"),
        ("- {max: u_dc, below: 13 V, tol: 1 V}", "assertions[0].tol", "'tol' only with 'equals'"),
        ("- {max: u_dc, window: [0.4 s], below: 13 V}", "assertions[0].window", "[start, end]"),
        ("- {max: u_dc, window: [2 s, 1 s], below: 13 V}", "assertions[0].window[1]", "an end after the start"),
        ("- {max: u_dc, window: [0 s, 4 s], below: 13 V}", "assertions[0].window[1]", "within the run"),
        ("- {max: u_dc, window: [3 s, end], below: 13 V}", "assertions[0].window[0]", "a start before the end"),
        ("- {mxa: u_dc, below: 13 V}", "assertions[0].mxa", "did you mean 'max'?"),
        ("- {metric: E_RR, equals: 0 J}", "assertions[0].metric", "did you mean 'E_R'?"),
        ("- {pacing: deadline_miss, at_most: 0}", "assertions[0].pacing", "did you mean 'deadline_misses'?"),
        ("- {bus: cycle_time_violation, at_most: 0}", "assertions[0].bus", "did you mean 'cycle_time_violations'?"),
        ("- {bus: timeouts, message: PlantFsat, at_most: 0}", "assertions[0].message", "did you mean 'PlantFast'?"),
        ("- {bus: timeouts, message: HarnessControl, at_most: 0}", "assertions[0].message", "a cyclic message"),
        ("- {bus: timeouts, tolerance: 10 %, at_most: 0}", "assertions[0].tolerance", "only with cycle_time_violations"),
        ("- {bus: unexpected_ids, message: PlantFast, at_most: 0}", "assertions[0].message", "no 'message'"),
        ("- {compare: u_dc_max, controller: ladrc, below: pii}", "assertions[0].below", "did you mean 'pi'?"),
        ("- {compare: u_dc_max, controller: ladrc, below: ladrc}", "assertions[0].below", "a different controller"),
        ("- {compare: u_dc_mx, below: pi}", "assertions[0].compare", "did you mean 'u_dc_max'?"),
        ("- {max: u_dc, below: 14 V, controller: ladcr}", "assertions[0].controller", "did you mean 'ladrc'?"),
        ("- {event: safe_stat, after_fault: 0, within: 5 ms}", "assertions[0].event", "did you mean 'safe_state'?"),
        ("- {event: safe_state, within: 5 ms}", "assertions[0].after_fault", "'after_fault' with 'within'"),
        ("- {event: safe_state, after_fault: 3, within: 5 ms}", "assertions[0].after_fault", "a fault index 0..0"),
        ("- {event: safe_state, after_fault: ecu, within: 5 ms}", "assertions[0].after_fault", "a fault index or name"),
        ("- {event: safe_state, after_fault: 0, within: 5 ms, at_most: 1}", "assertions[0].at_most", "'within' alone"),
        ("- {event: safe_state, after_fault: 0, within: 5 V}", "assertions[0].within", "a time or a number of control"),
        ("- {time_above: u_dc, at_most: 50 ms}", "assertions[0].threshold", "a 'threshold'"),
        ("- {time_above: u_dc, threshold: 13 V, at_most: 50 V}", "assertions[0].at_most", "expected a time"),
        ("- {settling: u_dc, target: 12 V, band: 0 V, at_most: 1 s}", "assertions[0].band", "a value > 0"),
        ("- {max: u_dc, below: 14 V}\n- {max: u_dc, below: 14 V}", "assertions[1]", "assertion names used once"),
    ]
    for item, key, part in cases:
        text = ("duration: 3 s\ncontrollers: [ladrc, pi]\nfaults:\n  - {at: 1 s, kind: source_loss}\n"
                "assertions:\n" + textwrap.indent(item, "  ") + "\n")
        p = tmp_path / "a.yaml"
        p.write_text(text, encoding="utf-8")
        with pytest.raises(PlanError) as ei:
            load_plan(p, vocab)
        e = ei.value
        line = 6 + (1 if key == "assertions[1]" else 0)
        assert (e.line, e.key) == (line, key), (item, str(e))
        assert part in str(e), (item, str(e))
    p = tmp_path / "b.yaml"
    p.write_text("duration: 3 s\nassertions:\n  - {compare: u_dc_max, below: pi}\n", encoding="utf-8")
    with pytest.raises(PlanError, match="two or more controllers"):
        load_plan(p, vocab)


def test_injected_signal_vocabulary(tmp_path):
    v = vocabulary(signals=["t", "u_dc", "my_probe"])
    p = tmp_path / "c.yaml"
    p.write_text("duration: 1 s\nassertions:\n  - {max: my_probe, below: 3}\n  - {max: u_dc, below: 13 V}\n")
    plan = load_plan(p, v)
    r = evaluate(plan.assertions, RunRecord("ladrc", traces={"t": t[:1000], "my_probe": np.ones(1000),
                                                            "u_dc": np.full(1000, 12.0)}))
    assert [x.passed for x in r] == [True, True]
    p.write_text("duration: 1 s\nassertions:\n  - {max: i_q, below: 3 A}\n")
    from hil.plans import PlanError

    with pytest.raises(PlanError, match="found 'i_q'"):
        load_plan(p, v)


# --------------------------------------------------------------------------- helpers and table


def test_onsets():
    flag = np.array([1, 1, 0, 0, 1, 0, 1, 1], dtype=bool)
    assert list(onsets(np.arange(8) * 0.5, flag)) == [0.0, 2.0, 3.0]


def test_limit_nan_never_holds():
    for op in ("below", "at_most", "above", "at_least", "equals"):
        assert not Limit(op, 1.0, 0.1).holds(math.nan)
        assert not Limit(op, math.nan, 0.1).holds(1.0)
    assert Limit("below", 1.0).holds(-math.inf) and not Limit("at_most", 1.0).holds(math.inf)


def test_format_table(checks):
    c = checks("""
        - {max: u_dc, window: [0.4 s, end], below: 13.6 V}
        - {time_above: u_dc, threshold: 13 V, at_most: 10 ms}
        - {metric: E_R, equals: 0 J, tol: 1e-6 J}
        """)
    table = format_table(evaluate(c, run(metrics={"E_R": 0.0})))
    lines = table.splitlines()
    assert lines[0].split() == ["assertion", "controller", "value", "limit", "verdict"]
    assert "max(u_dc) in [0.4 s, end] < 13.6 V" in lines[2] and "12.9 V" in lines[2] and "< 13.6 V" in lines[2]
    assert lines[2].rstrip().endswith("PASS")
    assert "30 ms" in lines[3] and "<= 10 ms" in lines[3] and lines[3].rstrip().endswith("FAIL")
    assert "30 of 3000 samples" in lines[4]  # the failure's detail
    assert "== 0 J" in lines[5] and lines[5].rstrip().endswith("PASS")
    assert lines[-1] == "2 passed, 1 failed"


def test_evaluate_is_pure(checks):
    c = checks("- {max: u_dc, below: 13.6 V}")
    rec = run()
    before = rec.traces["u_dc"].copy()
    assert evaluate(c, rec) == evaluate(c, rec)
    assert np.array_equal(rec.traces["u_dc"], before)

