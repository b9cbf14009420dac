"""A DBC signal the map binds to a quantity the recorder has no channel for (SeqEcho,
FaultFlags) is not a plan signal: refused at its line, where it was accepted
and the run then failed with a KeyError traceback."""

from __future__ import annotations

import re

import pytest

from hil.plans import PlanError, load_plan, vocabulary


@pytest.mark.parametrize("signal", ["SeqEcho", "FaultFlags"])
def test_an_unrecorded_signal_is_refused_at_its_line(tmp_path, signal):
    assert signal not in vocabulary().signals
    p = tmp_path / "plan.yaml"
    p.write_text(f"duration: 0.05 s\ncontrollers: [traditional]\nassertions:\n  - {{max: {signal}, below: 2}}\n")
    with pytest.raises(PlanError) as e:
        load_plan(p)
    assert re.match(rf".*plan\.yaml:4: key 'assertions\[0\]\.max': expected a recorded signal .*found '{signal}'",
                    str(e.value))


def test_the_recorded_dbc_signals_stay():
    sig = vocabulary().signals
    assert {"BusVoltage", "CurrentQ", "SteerAngle", "BrakeDuty", "VoltageQRef", "CommandMode", "LesoDisturbance",
            "BrakeChopperRequest"} <= set(sig)  # the chopper request is recorded (brake_request)
