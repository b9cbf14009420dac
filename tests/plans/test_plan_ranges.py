"""Every number of a plan finite after unit conversion and inside its documented range
(docs/test_plans.md, "Ranges"; hil.units.MAGNITUDE, hil.plans._plan): a value outside is
a one-line PlanError at its line, so nothing infinite or absurd reaches an assertion."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from hil.plans import PlanError, load_plan
from hil.units import MAGNITUDE, UnitError, to_si

RUN = "duration: 2 s\n"
FAULT = "duration: 2 s\nfaults:\n  - {at: 1 s, duration: 100 ms, kind: silence_controller, name: s}\n"


def _plan(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "plan.yaml"
    p.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return p


OUT_OF_RANGE = [
    # (yaml, key, text in the message)
    (FAULT + "assertions:\n  - {event: safe_state, after_fault: s, within: 1e308 h}\n", "assertions[0].within",
     "at most the run's duration (2 s)"),
    (FAULT + "assertions:\n  - {event: safe_state, after_fault: s, within: 1e999 periods}\n", "assertions[0].within",
     "periods"),
    (FAULT + "assertions:\n  - {event: safe_state, after_fault: s, within: 3 s}\n", "assertions[0].within",
     "at most the run's duration (2 s)"),
    (FAULT + "assertions:\n  - {event: safe_state, after_fault: s, within: 3000 periods}\n", "assertions[0].within",
     "at most the run's duration (2 s)"),
    ("duration: 1e308 h\n", "duration", "within +-1e6 s"),
    ("duration: 1000001 s\n", "duration", "within +-1e6 s"),
    ("scenario:\n  steering:\n    - {hold: 1e308 h}\n", "scenario.steering[0].hold", "within +-1e6 s"),
    ("scenario:\n  steering:\n    - {hold: 0 s}\n", "scenario.steering[0].hold", "a value > 0"),
    ("scenario:\n  steering:\n    - {ramp_to: 5 deg, over: 1e999 s}\n", "scenario.steering[0].over", "a time"),
    ("scenario:\n  steering:\n    - {ramp_to: 5 deg, over: 0 s}\n", "scenario.steering[0].over", "a value > 0"),
    ("scenario:\n  steering:\n    - {ramp_to: 5 deg, rate: 1e-300 deg/s}\n", "scenario.steering[0]",
     "a segment that ends within 1e6 s"),
    ("scenario:\n  steering:\n    - {ramp_to: 5 deg, rate: 1e300 deg/s}\n", "scenario.steering[0].rate", "1e4 rad/s"),
    ("scenario:\n  steering:\n" + "    - {hold: 600000 s}\n" * 2, "scenario.steering[1]",
     "a segment that ends within 1e6 s"),
    ("scenario:\n  steering:\n    - {ramp_to: 1e300 deg, over: 1 s}\n", "scenario.steering[0].ramp_to", "3600 deg"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 1 deg, frequency: 1e-300 Hz}\n", "scenario.steering[0]",
     "a segment that ends within 1e6 s"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 1 deg, frequency: 600 Hz}\n", "scenario.steering[0].sine",
     "at most 500 Hz (half the control rate)"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 1 deg, period: 1e-320 s}\n", "scenario.steering[0].sine",
     "half the control rate"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 1 deg, frequency: 1 Hz, cycles: 1e308}\n",
     "scenario.steering[0].sine.cycles", "within +-1e12"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 1 deg, frequency: 1 Hz, cycles: 1e11}\n", "scenario.steering[0]",
     "a segment that ends within 1e6 s"),
    (RUN + "scenario:\n  speed:\n    - {at: 0 s, sine: {amplitude: 1 km/h, frequency: 1 kHz, cycles: 1}}\n",
     "scenario.speed[0].sine", "half the control rate"),
    (RUN + "scenario:\n  speed: 1000 km/h\n", "scenario.speed", "500 km/h"),
    (RUN + "scenario:\n  speed:\n    - {at: 0 s, sine: {amplitude: 300 km/h, period: 1 s, cycles: 1, offset: 300 km/h}}\n",
     "scenario.speed[0]", "at most 500 km/h"),
    (RUN + "scenario:\n  speed:\n    - {at: 0 s, ramp_to: 10 km/h, over: 0 s}\n", "scenario.speed[0].over", "> 0"),
    ("scenario:\n  speed:\n    - {at: 900000 s, ramp_to: 10 km/h, over: 200000 s}\n", "scenario.speed[0]",
     "an event that ends within 1e6 s"),
    (RUN + "scenario:\n  lv:\n    - {at: 1 s, load: 1e300 W}\n", "scenario.lv[0].load", "1 MW"),
    (RUN + "control_period: 200 ms\n", "control_period", "at most 100 ms"),
    (RUN + "control_period: 20 ms\n", "control_period", "PlantSlow"),
    (RUN + "control_period: 100 ms\nplant: {overrides: {dt: 1 us}}\n", "control_period", "at most 10000 plant steps"),
    (RUN + "pacing: {mode: realtime, spin_tail: 10 s}\n", "pacing.spin_tail", "at most the control period (1 ms)"),
    (RUN + "pacing: {mode: realtime, cpu: 5000}\n", "pacing.cpu", "0..1023"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: delay, message: EcuCommand, by: 10 s}\n", "faults[0].by",
     "at most the run's duration (2 s)"),
    ("faults:\n  - {at: 900000 s, duration: 200000 s, kind: source_loss}\n", "faults[0].duration",
     "a fault that ends within 1e6 s"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: capacitance, value: 1e300 F}\n", "faults[0].value", "100 F"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: sensor_offset, signal: BusVoltage, value: 1e308 kV}\n",
     "faults[0].value", "1 kV"),
    (RUN + "assertions:\n  - {time_above: u_dc, threshold: 13 V, at_most: 1e308 h}\n", "assertions[0].at_most",
     "1e6 s"),
    (RUN + "assertions:\n  - {time_above: u_dc, threshold: 13 V, at_most: 5 s}\n", "assertions[0].at_most",
     "at most the run's duration (2 s)"),
    (RUN + "assertions:\n  - {settling: u_dc, target: 12 V, band: 0.2 V, at_most: 1e308 h}\n", "assertions[0].at_most",
     "1e6 s"),
    (RUN + "assertions:\n  - {time_above: u_dc, threshold: 1e308 kV, at_most: 1 s}\n", "assertions[0].threshold",
     "1 kV"),
    (FAULT + "assertions:\n  - {event: cmd_timeout, after_fault: s, at_least: -1}\n", "assertions[0].at_least",
     "a count >= 0"),
    (RUN + "assertions:\n  - {bus: frames, message: EcuCommand, at_least: -5}\n", "assertions[0].at_least",
     "a count >= 0"),
    (RUN + "assertions:\n  - {metric: E_R, below: 1e308 kJ}\n", "assertions[0].below", "1e9 J"),
    (RUN + "assertions:\n  - {metric: E_R, equals: 0 J, tol: .inf}\n", "assertions[0].tol", "an energy"),
    (RUN + "assertions:\n  - {bus: cycle_time_violations, tolerance: 200 %, at_most: 0}\n", "assertions[0].tolerance",
     "at most 100 %"),
    (RUN + "assertions:\n  - {bus: timeouts, message: EcuCommand, timeout: 10 s, at_most: 0}\n",
     "assertions[0].timeout", "at most the run's duration (2 s)"),
    (RUN + "plant: {overrides: {bus.C_dc: 1e308 F}}\n", "plant.overrides.bus.C_dc", "100 F"),
    (RUN + "controllers: [{name: pi, overrides: {k_p: '1e999'}}]\n", "controllers[0].overrides.k_p", "finite"),
    (RUN + "controllers: [{name: pi, overrides: {k_p: .nan}}]\n", "controllers[0].overrides.k_p", "finite"),
]


@pytest.mark.parametrize("text, key, part", OUT_OF_RANGE, ids=[f"{i}:{c[1]}" for i, c in enumerate(OUT_OF_RANGE)])
def test_values_out_of_range(tmp_path, vocab, text, key, part):
    p = _plan(tmp_path, text)
    with pytest.raises(PlanError) as ei:
        load_plan(p, vocab)
    e = ei.value
    assert e.key == key and part in str(e), str(e)
    assert str(e).startswith(f"{p}:{e.line}: key {key!r}: expected ") and "\n" not in str(e)


def test_a_four_hour_soak_and_the_edges_load(tmp_path, vocab):
    plan = load_plan(_plan(tmp_path, """
        duration: 14400 s
        control_period: 10 ms
        seed: 4294967295
        pacing: {mode: realtime, spin_tail: 10 ms, cpu: 1023}
        scenario:
          speed: 500 km/h
          steering:
            - {repeat: 719, segments: [{ramp_to: 25 deg, over: 3 s}, {hold: 7 s}, {ramp_to: -25 deg, over: 3 s},
                                       {hold: 7 s}]}
            - sine: {amplitude: 1 deg, frequency: 50 Hz}
        faults:
          - {at: 14399.99 s, kind: source_loss}
        assertions:
          - {time_above: u_dc, threshold: 13 V, at_most: 14400 s}
          - {event: safe_state, after_fault: 0, within: 10 ms}
          - {bus: cycle_time_violations, tolerance: 100 %, at_most: 0}
        """), vocab)
    assert plan.duration == 14400.0 and plan.n_periods == 1_440_000 and plan.seed == 2**32 - 1


@pytest.mark.parametrize("dimension", sorted(MAGNITUDE))
def test_units_refuse_what_is_beyond_the_magnitude(dimension):
    most, _ = MAGNITUDE[dimension]
    unit = {"angle": " rad", "angular_rate": " rad/s", "speed": " m/s"}.get(dimension, "")
    assert to_si(f"{most}{unit}", dimension) == pytest.approx(most)
    with pytest.raises(UnitError, match="within"):
        to_si(f"{most * 1.01}{unit}", dimension)
    with pytest.raises(UnitError):
        to_si(f"1e308{unit}", dimension)


def test_docs_list_every_magnitude():
    docs = (Path(__file__).resolve().parents[2] / "docs" / "test_plans.md").read_text(encoding="utf-8")
    ranges = docs.split("## Ranges", 1)[1].split("\n## ", 1)[0]
    for dimension, (_, text) in MAGNITUDE.items():
        assert text in ranges, dimension
