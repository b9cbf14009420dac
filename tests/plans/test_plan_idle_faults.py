"""Faults that would inject nothing, where the plan says so, are plan errors (hil.plans._plan):
shorter than a control period once rounded to periods (hil.plans._scenario.tick_of), starting at
or after the run's last period, or on a frame the plant sends but never in the fault's window
(its DBC cycle and start delay, as the plant node schedules it). Faults on the ECU's frames are
left to the run: an external ECU's frames are not known at load."""

from __future__ import annotations

import textwrap

import pytest

from hil.plans import PlanError, load_plan
from hil.plans._faults import fault_set

IDLE = [
    # (faults and the rest, key, text in the message)
    ("duration: 2 s\nfaults:\n  - {at: 1.0001 s, duration: 0.4 ms, kind: source_loss}\n", "faults[0].duration",
     "at least one control period"),
    ("duration: 2 s\nfaults:\n  - {at: 1.0002 s, duration: 0.5 ms, kind: sensor_offset, signal: BusVoltage, value: 1 V}\n",
     "faults[0].duration", "at least one control period"),
    ("duration: 2 s\nfaults:\n  - {at: 1.9995 s, kind: source_loss}\n", "faults[0].at", "a start before the end of the run"),
    ("duration: 2 s\nfaults:\n  - {at: 2 s, kind: source_loss}\n", "faults[0].at", "a start before the end of the run"),
    # PlantStatus: ticks k = 2 mod 100; PlantSlow: k = 0 mod 10
    ("duration: 2 s\nfaults:\n  - {at: 1.003 s, duration: 50 ms, kind: drop, message: PlantStatus}\n", "faults[0]",
     "a window in which the plant sends PlantStatus"),
    ("duration: 2 s\nfaults:\n  - {at: 1.001 s, duration: 9 ms, kind: corrupt, message: PlantSlow}\n", "faults[0]",
     "every 10 periods"),
    ("duration: 1.05 s\nfaults:\n  - {at: 1.003 s, kind: delay, message: PlantStatus, by: 2 ms}\n", "faults[0]",
     "PlantStatus"),
    ("duration: 4 s\ncontrol_period: 2 ms\nfaults:\n  - {at: 1.004 s, duration: 40 ms, kind: duplicate, message: PlantStatus}\n",
     "faults[0]", "every 50 periods"),
    ("duration: 2 s\nscenario:\n  lv:\n    - {at: 2 s, load: 40 W}\n", "scenario.lv[0].at", "before the end of the run"),
]


@pytest.mark.parametrize("text, key, part", IDLE, ids=[f"{i}:{c[1]}" for i, c in enumerate(IDLE)])
def test_faults_that_inject_nothing(tmp_path, vocab, text, key, part):
    p = tmp_path / "plan.yaml"
    p.write_text(text)
    with pytest.raises(PlanError) as ei:
        load_plan(p, vocab)
    assert ei.value.key == key and part in str(ei.value), str(ei.value)


def test_faults_that_inject_something_load(tmp_path, vocab):
    p = tmp_path / "plan.yaml"
    p.write_text(textwrap.dedent("""
        duration: 2 s
        faults:
          - {at: 1 s, duration: 1 ms, kind: source_loss}                        # one period
          - {at: 1.0005 s, duration: 0.6 ms, kind: load_step, value: 60 W}      # ticks 1001 .. 1002
          - {at: 1.002 s, duration: 1 ms, kind: drop, message: PlantStatus}      # tick 1002
          - {at: 1.0095 s, duration: 1 ms, kind: drop, message: PlantSlow}       # tick 1010
          - {at: 1.999 s, kind: drop, message: PlantFast}                        # the last period
          - {at: 1 s, duration: 1 ms, kind: drop, message: EcuStatus}            # the ECU's: left to the run
          - {at: 1 s, duration: 1 ms, kind: silence_controller}
        scenario:
          lv:
            - {at: 1.999 s, load: 40 W}
        """))
    plan = load_plan(p, vocab)
    node, timed, owners = fault_set(plan)
    assert [(f.start, f.stop) for f in node.frames[:3]] == [(1002, 1003), (1010, 1011), (1999, 2000)]
    assert [(a, b) for a, b, _ in timed] == [(1000, 1001), (1001, 1002)]
