"""Plan loading and validation (hil.plans._plan), units (hil.units), scenario compilation (hil.plans._scenario)."""

from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hil.plans import _scenario as S
from hil.plans import PlanError, load_plan, load_plans
from hil.units import DEG, KMH, Native, UnitError, format_quantity, parse_quantity, to_si

DOCS = Path(__file__).resolve().parents[2] / "docs" / "test_plans.md"


def _write(tmp_path: Path, text: str, name: str = "plan.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return p


@pytest.fixture
def load(tmp_path, vocab):
    def _load(text: str, name: str = "plan.yaml"):
        return load_plan(_write(tmp_path, text, name), vocab)

    return _load


@pytest.fixture
def error(tmp_path, vocab):
    def _error(text: str) -> PlanError:
        path = _write(tmp_path, text)
        with pytest.raises(PlanError) as ei:
            load_plan(path, vocab)
        e = ei.value
        msg = str(e)
        assert "\n" not in msg
        assert msg.startswith(f"{path}:{e.line}: key {e.key!r}: expected "), msg
        assert ", found " in msg
        return e

    return _error


# --------------------------------------------------------------------------- units


@pytest.mark.parametrize("text, dim, si", [
    ("13.6 V", "voltage", 13.6), ("4700 uF", "capacitance", 4.7e-3), ("4700 µF", "capacitance", 4.7e-3),
    ("1 ms", "time", 1e-3), ("30 km/h", "speed", 30 / 3.6), ("9 deg", "angle", math.radians(9)),
    ("9°", "angle", math.radians(9)), ("15 deg/s", "angular_rate", math.radians(15)), ("20 W", "power", 20.0),
    ("0.5 A", "current", 0.5), ("1e-6 J", "energy", 1e-6), ("10 %", "ratio", 0.1), ("0.1", "ratio", 0.1),
    ("500 kbit/s", "bitrate", 500e3), ("10 kohm", "resistance", 1e4), ("2 Ω", "resistance", 2.0),
    ("10 kHz", "frequency", 1e4), ("1.5 mH", "inductance", 1.5e-3), ("3", "dimensionless", 3.0),
    (3, "dimensionless", 3.0), (2.5, "voltage", 2.5), ("-2.5e1 mV", "voltage", -0.025), ("1 Wh", "energy", 3600.0),
    ("0 deg", "angle", 0.0), (0, "angle", 0.0), ("600 rpm", "angular_rate", 20 * math.pi), ("1 min", "time", 60.0),
])
def test_units_parse_to_si(text, dim, si):
    assert to_si(text, dim) == pytest.approx(si, rel=1e-12)


def test_units_native_scale_and_plain_number_rule():
    # a slot stored in deg (a DBC signal) gets deg whatever was written
    assert parse_quantity("0.5 rad", Native("angle", DEG)) == pytest.approx(math.degrees(0.5))
    assert parse_quantity("36 km/h", Native("speed", KMH)) == pytest.approx(36.0)
    assert parse_quantity("500", Native("time", 1e-6)) == 500.0  # plain = native unit (us)
    assert parse_quantity("1 ms", Native("time", 1e-6)) == pytest.approx(1000.0)
    assert parse_quantity(9, Native("angle"), unit_required=False) == 9.0  # plant overrides
    with pytest.raises(UnitError, match=r"expected an angle .* with a unit, e.g. '9 deg', found 9 \(no unit\)"):
        parse_quantity(9, "angle")
    with pytest.raises(UnitError, match="with a unit, e.g. '30 km/h'"):
        parse_quantity("30", "speed")


@pytest.mark.parametrize("text, dim, message", [
    ("13.6 A", "voltage", "expected a voltage (V, mV, kV), found '13.6 A' (a current)"),
    ("9 deg", "time", "expected a time (s, ms, us, ns, min, h), found '9 deg' (an angle)"),
    ("30 km/h", "angular_rate", "found '30 km/h' (a speed)"),
    ("2 V", "dimensionless", "expected a plain number, found '2 V' (a voltage)"),
    ("4700 uf", "capacitance", "(unknown unit 'uf'; did you mean 'uF'?)"),
    (True, "voltage", "found True (a boolean)"),
    ("fast", "time", "expected a time (s, ms, us, ns, min, h), found 'fast'"),
    ("nan V", "voltage", "expected a voltage"),
])
def test_units_wrong_dimension_names_the_expected_one(text, dim, message):
    with pytest.raises(UnitError) as ei:
        to_si(text, dim)
    assert message in str(ei.value)


def test_units_format_in_display_units():
    assert format_quantity(13.6, "voltage") == "13.6 V"
    assert format_quantity(0.05, "time") == "50 ms"
    assert format_quantity(2.0, "time") == "2 s"
    assert format_quantity(math.radians(9), "angle") == "9 deg"
    assert format_quantity(30 / 3.6, "speed") == "30 km/h"
    assert format_quantity(0.1, "ratio") == "10 %"
    assert format_quantity(4.7e-3, "capacitance") == "4700 uF"


# --------------------------------------------------------------------------- a full plan


def test_full_plan_loads_with_defaults_and_units(load):
    plan = load("""
        duration: 3 s
        plant:
          overrides:
            bus.C_dc: 2200 uF
            bus: {U_br: 14 V}
            sensors.ddelta_deg: 0.0034906585 rad
            steering.kappa: 80
            pmsm.P_n: 4
            bus.source: battery
        scenario:
          steering:
            - {ramp_to: 9 deg, over: 1 s}
        controllers:
          - ladrc
          - {name: pi, overrides: {k_p: 0.5, k_i: "1e3", mode: fast}}
          - {name: ladrc, label: ladrc_fast, overrides: {omega_o: 400}}
        """)
    assert plan.name == "plan" and plan.duration == 3.0 and plan.seed == 0
    assert plan.control_period == pytest.approx(1e-3) and plan.steps_per_period == 10 and plan.n_periods == 3000
    assert plan.bus.interface == "virtual" and plan.bus.bitrate == 500_000 and not plan.bus.fd
    assert plan.bus.channel.startswith("sbw-hil-")
    assert plan.pacing.mode == "lockstep" and plan.noise is True
    p = plan.plant.params
    assert p.bus.C_dc == pytest.approx(2.2e-3) and p.bus.U_br == 14.0 and p.bus.source == "battery"
    assert p.sensors.ddelta_deg == pytest.approx(0.2)  # stored in deg by params.py
    assert p.steering.kappa == 80.0 and p.pmsm.P_n == 4
    assert [c.label for c in plan.controllers] == ["ladrc", "pi", "ladrc_fast"]
    assert plan.controllers[1].overrides == {"k_p": 0.5, "k_i": 1000.0, "mode": "fast"}
    assert plan.controllers[2].name == "ladrc" and plan.controllers[2].overrides == {"omega_o": 400}


def test_two_loads_get_distinct_virtual_channels(load):
    a = load("duration: 1 s\n")
    b = load("duration: 1 s\n")
    assert a.bus.channel != b.bus.channel


def test_bus_pacing_forms(load):
    plan = load("""
        duration: 1 s
        bus: {interface: socketcan, channel: vcan0, bitrate: 250 kbit/s, fd: true}
        pacing: {mode: realtime, spin_tail: 100 us, catch_up: burst, fifo: true, cpu: 1}
        control_period: 2 ms
        seed: 42
        sensors: {noise: false}
        """)
    assert (plan.bus.interface, plan.bus.channel, plan.bus.bitrate, plan.bus.fd) == ("socketcan", "vcan0", 250_000, True)
    assert plan.pacing.mode == "realtime" and plan.pacing.spin_tail == pytest.approx(1e-4)
    assert plan.pacing.catch_up == "burst" and plan.pacing.fifo and plan.pacing.cpu == 1
    assert plan.control_period == pytest.approx(2e-3) and plan.seed == 42 and plan.noise is False
    assert load("duration: 1 s\npacing: realtime\n").pacing.mode == "realtime"


def test_duration_derived_from_scenario_end(load):
    plan = load("""
        scenario:
          steering:
            - {ramp_to: 9 deg, over: 1 s}
            - {hold: 0.5 s}
          lv:
            - {at: 2 s, load: 40 W}
        faults:
          - {at: 1.8 s, duration: 0.4 s, kind: source_loss}
        """)
    assert plan.duration == pytest.approx(2.2)
    assert plan.faults[0].end == pytest.approx(2.2)


def test_faults_resolved(load):
    plan = load("""
        duration: 5 s
        faults:
          - {at: 1 s, kind: drop, message: PlantFast}
          - {at: 1 s, duration: 10 ms, kind: delay, message: EcuCommand, by: 2 ms, name: late}
          - {at: 2 s, kind: corrupt, message: HarnessControl}
          - {at: 2 s, kind: sensor_offset, signal: SteerAngle, value: 0.5 deg}
          - {at: 2 s, kind: sensor_offset, signal: VehicleSpeed, value: 1 m/s}
          - {at: 2 s, kind: sensor_stuck, signal: BusVoltage}
          - {at: 3 s, kind: capacitance, value: 2200 uF}
          - {at: 3 s, kind: load_step, value: 60 W}
          - {at: 4 s, kind: silence_controller, duration: 100 ms}
        """)
    f = plan.faults
    assert [x.kind for x in f] == ["drop", "delay", "corrupt", "sensor_offset", "sensor_offset", "sensor_stuck",
                                   "capacitance", "load_step", "silence_controller"]
    assert f[0].direction == "plant_to_ecu" and f[0].end == 5.0
    assert f[1].direction == "ecu_to_plant" and f[1].by == pytest.approx(2e-3) and f[1].end == pytest.approx(1.01)
    assert f[1].name == "late" and f[1].label == "fault 'late' (delay EcuCommand)"
    assert f[2].direction == "harness" and f[2].what == "crc"
    assert f[3].value == pytest.approx(0.5)  # DBC unit deg
    assert f[4].value == pytest.approx(3.6)  # DBC unit km/h
    assert f[5].value is None
    assert f[6].value == pytest.approx(2.2e-3) and f[7].value == 60.0
    assert f[8].end == pytest.approx(4.1) and f[8].index == 8


# --------------------------------------------------------------------------- error paths

ERRORS = [
    # (yaml, line, key, text in message)
    ("duration: 1 s\ndurration: 2 s\n", 2, "durration", "did you mean 'duration'?"),
    ("duration: 1 s\nbus:\n  bitrate: 500 kbit/s\n  fd: false\n  bitrate: 250 kbit/s\n", 5, "bus.bitrate",
     "expected each key once, found a second 'bitrate' (first on line 3)"),
    ("duration: 1 s\nbus: {interface: virtaul}\n", 2, "bus.interface", "did you mean 'virtual'?"),
    ("duration: 1 s\nbus:\n  interface: socketcan\n", 3, "bus.channel", "a channel for interface 'socketcan'"),
    ("duration: 1 s\nbus:\n  channel: .inf\n", 3, "bus.channel", "a channel name or number, found inf"),
    ("duration: 1 s\nbus:\n  bitrate: 5 Mbit/s\n", 3, "bus.bitrate", "a CAN bitrate from 10 kbit/s to 1 Mbit/s"),
    ("duration: 1 s\nbus:\n  bitrate: 500 kHz\n", 3, "bus.bitrate", "expected a bitrate"),
    ("duration: 1 s\nbus:\n  fd: yes please\n", 3, "bus.fd", "expected true or false, found 'yes please'"),
    ("duration: 1 s\npacing: {mode: realtim}\n", 2, "pacing.mode", "did you mean 'realtime'?"),
    ("duration: 1 s\npacing:\n  catch_up: skipp\n", 3, "pacing.catch_up", "did you mean 'skip'?"),
    ("duration: 1 s\npacing:\n  cpu: -1\n", 3, "pacing.cpu", "an integer in 0..1023"),
    ("duration: 1 s\ncontrol_period: 1.05 ms\n", 2, "control_period", "whole number of plant steps of 100 us"),
    ("duration: 1 s\ncontrol_period: 1 A\n", 2, "control_period", "expected a time"),
    ("duration: 1 s\nseed: 1.5\n", 2, "seed", "an integer"),
    ("seed: 3\n", 1, "duration", "a 'duration' (or a scenario whose end gives one)"),
    ("duration: 0 s\n", 1, "duration", "a value > 0"),
    ("name: my plan\nduration: 1 s\n", 1, "name", "a plan name of at most 64 letters"),
    ("- 1\n- 2\n", 1, "(document)", "found a list"),
    ("duration: 1 s\nbus: [1, 2\n", 3, "(document)", "expected valid YAML"),
    ("", 1, "(document)", "found an empty file"),
    # plant
    ("duration: 1 s\nplant:\n  set: papper\n", 3, "plant.set", "did you mean 'paper'?"),
    ("duration: 1 s\nplant:\n  overrides:\n    bus.C_cd: 2200 uF\n", 4, "plant.overrides.bus.C_cd",
     "did you mean 'bus.C_dc'?"),
    ("duration: 1 s\nplant:\n  overrides:\n    bus:\n      U_bt: 14 V\n", 5, "plant.overrides.bus.U_bt",
     "did you mean 'bus.U_br'?"),
    ("duration: 1 s\nplant:\n  overrides:\n    bus.U_br: 13.6 A\n", 4, "plant.overrides.bus.U_br",
     "expected a voltage (V, mV, kV), found '13.6 A' (a current)"),
    ("duration: 1 s\nplant:\n  overrides:\n    bus.C_dc: -1 uF\n", 4, "plant.overrides.bus.C_dc",
     "parameter bus.C_dc must be > 0"),
    ("duration: 1 s\nplant:\n  overrides:\n    bus.source: batery\n", 4, "plant.overrides.bus.source",
     "did you mean 'battery'?"),
    ("duration: 1 s\nplant:\n  overrides:\n    steering.kappa: 100 V\n", 4, "plant.overrides.steering.kappa",
     "a plain number in params.py's unit"),
    ("duration: 1 s\nplant:\n  overrides:\n    pmsm.P_n: 4.5\n", 4, "plant.overrides.pmsm.P_n", "expected an integer"),
    ("duration: 1 s\nplant:\n  overrides:\n    bus.C_dc: 1 mF\n    bus.C_dc: 2 mF\n", 5, "plant.overrides.bus.C_dc",
     "each parameter once"),
    ("duration: 1 s\nsensors:\n  noise: 1\n", 3, "sensors.noise", "true or false"),
    ("duration: 1 s\nsensors:\n  noize: false\n", 3, "sensors.noize", "did you mean 'noise'?"),
    # controllers
    ("duration: 1 s\ncontrollers: [ladrc, pii]\n", 2, "controllers[1]", "did you mean 'pi'?"),
    ("duration: 1 s\ncontrollers: ladcr\n", 2, "controllers", "did you mean 'ladrc'?"),
    ("duration: 1 s\ncontrollers:\n  - ladrc\n  - ladrc\n", 4, "controllers[1]", "give a 'label'"),
    ("duration: 1 s\ncontrollers:\n  - {name: ladrc, overrides: {omega_o: [1, 2]}}\n", 3,
     "controllers[0].overrides.omega_o", "expected a scalar (number, true/false or text), found a list"),
    ("duration: 1 s\ncontrollers:\n  - {name: ladrc, overrides: {omega_o: }}\n", 3,
     "controllers[0].overrides.omega_o", "found nothing"),
    ("duration: 1 s\ncontrollers:\n  - {name: external, overrides: {a: 1}}\n", 3, "controllers[0].overrides",
     "no overrides for 'external'"),
    ("duration: 1 s\ncontrollers:\n  - {label: x}\n", 3, "controllers[0].name", "an entry 'name'"),
    ("duration: 1 s\ncontrollers: []\n", 2, "controllers", "at least one controller"),
    ("duration: 1 s\ncontrollers:\n  - {name: pi, overrides: {? [a, b] : 1}}\n", 3, "controllers[0].overrides",
     "expected a parameter name, found a list"),
    # scenario
    ("scenario:\n  steerign: []\n", 2, "scenario.steerign", "did you mean 'steering'?"),
    ("scenario:\n  steering:\n    - {rmap_to: 9 deg, over: 1 s}\n", 3, "scenario.steering[0].rmap_to",
     "did you mean 'ramp_to'?"),
    ("scenario:\n  steering:\n    - {? [a] : 1}\n", 3, "scenario.steering[0]", "expected a text key, found a list"),
    ("scenario:\n  steering:\n    - {ramp_to: 9 deg, hold: 1 s}\n", 3, "scenario.steering[0]",
     "exactly one of ramp_to"),
    ("scenario:\n  steering:\n    - {ramp_to: 9 deg, over: 1 s, rate: 5 deg/s}\n", 3, "scenario.steering[0]",
     "exactly one of 'over' (a time) or 'rate'"),
    ("scenario:\n  steering:\n    - {ramp_to: 9 deg}\n", 3, "scenario.steering[0]", "found neither"),
    ("scenario:\n  steering:\n    - hold: 1 s\n    - ramp_to: 9\n      over: 1 s\n", 4,
     "scenario.steering[1].ramp_to", "with a unit, e.g. '9 deg', found 9 (no unit)"),
    ("scenario:\n  steering:\n    - {ramp_to: 9 V, over: 1 s}\n", 3, "scenario.steering[0].ramp_to",
     "found '9 V' (a voltage)"),
    ("scenario:\n  steering:\n    - {return_to: 0 deg, rate: 0 deg/s}\n", 3, "scenario.steering[0].rate",
     "a value > 0"),
    ("scenario:\n  steering:\n    - {hold: 2 s}\n    - {at: 1 s, hold: 1 s}\n", 4, "scenario.steering[1].at",
     "a start at or after 2 s"),
    ("scenario:\n  steering:\n    - repeat: 2\n      segments:\n        - {hold: 1 s}\n        - {at: 5 s, hold: 1 s}\n",
     6, "scenario.steering[0].segments[1].at", "no 'at' inside a repeat"),
    ("scenario:\n  steering:\n    - {repeat: 0, segments: [{hold: 1 s}]}\n", 3, "scenario.steering[0].repeat",
     "an integer in 1..100000"),
    ("scenario:\n  steering:\n    - {repeat: 2}\n", 3, "scenario.steering[0].segments", "a 'segments' list"),
    ("scenario:\n  steering:\n    - {release: false}\n", 3, "scenario.steering[0].release", "true (the driver lets go)"),
    ("scenario:\n  steering:\n    - {hold: 1 s}\n    - {ramp_to: 40 deg, over: 1 s}\n", 4,
     "scenario.steering[1].ramp_to", "within +-35 deg (steering.delta_max)"),
    ("scenario:\n  steering_wheel: true\n  steering:\n    - {ramp_to: 800 deg, over: 1 s}\n", 4,
     "scenario.steering[0].ramp_to", "(steering-wheel angle / steering.i_s), found 40 deg"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 30 deg, frequency: 1 Hz, offset: 10 deg}\n", 3,
     "scenario.steering[0].sine", "found 40 deg"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 3 deg, frequency: 0 Hz}\n", 3,
     "scenario.steering[0].sine.frequency", "a value > 0"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 3 deg}\n", 3, "scenario.steering[0].sine",
     "exactly one of 'frequency' or 'period'"),
    ("scenario:\n  steering:\n    - sine: {amplitude: 3 deg, period: 1 s, phase: 1}\n", 3,
     "scenario.steering[0].sine.phase", "expected one of amplitude"),
    ("scenario:\n  steering: {hold: 1 s}\n", 2, "scenario.steering", "a list of steering segments"),
    ("duration: 9 s\nscenario:\n  speed:\n    - {at: 2 s, set: 20 km/h}\n    - {at: 1 s, set: 10 km/h}\n", 5,
     "scenario.speed[1].at", "speed events in time order"),
    ("duration: 9 s\nscenario:\n  speed:\n    - {at: 0 s, ramp_to: -10 km/h, over: 1 s}\n", 4, "scenario.speed[0]",
     "stays >= 0 km/h and at most 500 km/h, found -10 km/h"),
    ("duration: 9 s\nscenario:\n  speed:\n    - {at: 0 s, ramp_to: 10 km/h}\n", 4, "scenario.speed[0].over",
     "an 'over' time"),
    ("duration: 9 s\nscenario:\n  speed:\n    - {set: 10 km/h}\n", 4, "scenario.speed[0].at", "an entry 'at'"),
    ("duration: 9 s\nscenario:\n  speed: 30\n", 3, "scenario.speed", "with a unit, e.g. '30 km/h'"),
    ("duration: 9 s\nscenario:\n  lv:\n    - {at: 1 s, source: maybe}\n", 4, "scenario.lv[0].source", "on or off"),
    ("duration: 9 s\nscenario:\n  lv:\n    - {at: 1 s, source_kind: batery}\n", 4, "scenario.lv[0].source_kind",
     "did you mean 'battery'?"),
    ("duration: 9 s\nscenario:\n  lv:\n    - {at: 1 s, load: 40 V}\n", 4, "scenario.lv[0].load", "expected a power"),
    ("duration: 9 s\nscenario:\n  lv:\n    - {at: 1 s, lode: 40 W}\n", 4, "scenario.lv[0].lode", "did you mean 'load'?"),
    # faults
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: dorp, message: PlantFast}\n", 3, "faults[0].kind",
     "did you mean 'drop'?"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, message: PlantFast}\n", 3, "faults[0].kind", "a fault 'kind'"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: drop, message: EcuComand}\n", 3, "faults[0].message",
     "did you mean 'EcuCommand'?"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: drop}\n", 3, "faults[0].message", "the DBC message to drop"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: drop, message: PlantFast, by: 1 ms}\n", 3, "faults[0].by",
     "expected one of at, duration, kind, name, message"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: delay, message: PlantFast}\n", 3, "faults[0].by", "a delay time 'by'"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: corrupt, message: PlantFast, what: payload}\n", 3,
     "faults[0].what", "one of crc, counter, data"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: sensor_offset, signal: BusVoltag, value: 1 V}\n", 3,
     "faults[0].signal", "did you mean 'BusVoltage'?"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: sensor_offset, signal: BusVoltage, value: 1 A}\n", 3,
     "faults[0].value", "expected a voltage"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: sensor_offset, signal: SteerAngle, value: 0.5}\n", 3,
     "faults[0].value", "with a unit"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: sensor_offset, signal: SteerAngle}\n", 3, "faults[0].value",
     "the offset 'value'"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: capacitance, value: 0 uF}\n", 3, "faults[0].value", "a value > 0"),
    ("duration: 2 s\nfaults:\n  - {at: 3 s, kind: source_loss}\n", 3, "faults[0].at",
     "a start before the end of the run (2 s)"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: source_loss, duration: 0 s}\n", 3, "faults[0].duration", "a value > 0"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: source_loss, name: a}\n  - {at: 1 s, kind: source_loss, name: a}\n",
     4, "faults[1].name", "a fault name used once"),
    ("duration: 2 s\nfaults:\n  - {at: 1 s, kind: source_loss, duration: 2 s}\n", 1, "duration",
     "a duration covering the scenario (>= 3 s)"),
]


@pytest.mark.parametrize("text, line, key, part", ERRORS, ids=[f"{i}:{c[2]}" for i, c in enumerate(ERRORS)])
def test_validation_errors_name_line_and_key(error, text, line, key, part):
    e = error(text)
    assert (e.line, e.key) == (line, key), str(e)
    assert part in str(e), str(e)


def test_missing_file_is_a_plan_error(tmp_path, vocab):
    with pytest.raises(PlanError, match=r"nope.yaml:0: key '\(file\)': expected a readable UTF-8 YAML file"):
        load_plan(tmp_path / "nope.yaml", vocab)


def test_yaml_tags_are_not_constructed(error):
    e = error("duration: !!python/name:os.system\n")
    assert e.line == 1 and e.key == "duration" and "a plain YAML value" in str(e)
    e = error("duration: 1 s\nseed: !!python/object/apply:os.system ['true']\n")
    assert e.line == 2 and e.key == "seed" and "found a list" in str(e)


def test_load_plans_directory_and_duplicate_names(tmp_path, vocab):
    d = tmp_path / "plans"
    d.mkdir()
    _write(d, "duration: 1 s\n", "b.yaml")
    _write(d, "duration: 2 s\n", "a.yaml")
    plans = load_plans([d], vocab)
    assert [p.name for p in plans] == ["a", "b"]
    _write(d, "name: a\nduration: 3 s\n", "c.yaml")
    with pytest.raises(PlanError) as ei:
        load_plans([d], vocab)
    assert ei.value.line == 1 and ei.value.key == "name" and "'a' again" in str(ei.value)


def test_docs_examples_load(tmp_path, vocab):
    text = DOCS.read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```yaml\n(.*?)```", text, re.S) if b.startswith("name:")]
    assert len(blocks) >= 3
    for i, b in enumerate(blocks):
        plan = load_plan(_write(tmp_path, b, f"doc{i}.yaml"), vocab)
        assert plan.assertions and plan.duration > 0
        plan.compile()


# --------------------------------------------------------------------------- scenario compilation


def _compiled(load, text: str) -> S.CompiledScenario:
    return load(text).compile()


def test_ramp_hold_return_timing(load):
    c = _compiled(load, """
        duration: 4 s
        scenario:
          steering:
            - {hold: 0.5 s}
            - {ramp_to: 9 deg, over: 1 s}
            - {hold: 1 s}
            - {return_to: 0 deg, rate: 6 deg/s}
        """)
    d = np.degrees(c.delta_cmd)
    k = lambda t: int(round(t / c.period))  # noqa: E731
    assert c.n == 4000 and c.t[1] == pytest.approx(1e-3)
    assert d[k(0.5)] == pytest.approx(0.0, abs=1e-12)
    assert d[k(1.0)] == pytest.approx(4.5)
    assert d[k(1.5)] == pytest.approx(9.0) and d[k(2.4)] == pytest.approx(9.0)
    # return at 6 deg/s takes 1.5 s: 2.5 s .. 4.0 s
    assert d[k(3.25)] == pytest.approx(4.5)
    assert d[k(3.999)] == pytest.approx(0.006, abs=1e-9)
    assert np.degrees(c.delta_rate[k(1.0)]) == pytest.approx(9.0)
    assert np.degrees(c.delta_rate[k(3.0)]) == pytest.approx(-6.0)
    assert not c.released.any()
    assert c.end == pytest.approx(4.0)
    for t in (0.25, 1.234, 3.1):  # the scalar twin agrees with the arrays
        assert math.degrees(c.delta_cmd_at(t)) == pytest.approx(d[k(t)], abs=1e-9)


def test_release_snaps_to_zero_and_flags_until_next_motion(load):
    c = _compiled(load, """
        scenario:
          steering:
            - {ramp_to: 9 deg, over: 1 s}
            - {hold: 1 s}
            - {release: true}
            - {hold: 1 s}
            - {ramp_to: -5 deg, over: 1 s}
        """)
    k = lambda t: int(round(t / c.period))  # noqa: E731
    d = np.degrees(c.delta_cmd)
    assert d[k(2.0) - 1] == pytest.approx(9.0)
    assert d[k(2.0)] == 0.0 and c.released[k(2.0)]  # a step, no ramp
    assert c.released[k(2.999)] and not c.released[k(1.999)]
    assert not c.released[k(3.0)] and d[k(3.5)] == pytest.approx(-2.5)
    assert c.released_at(2.5) and not c.released_at(3.5)
    assert c.delta_cmd_at(2.0) == 0.0


def test_sine_and_repeat_timing(load):
    c = _compiled(load, """
        scenario:
          steering:
            - {sine: {amplitude: 5 deg, frequency: 0.5 Hz, cycles: 2}}
            - repeat: 3
              segments:
                - {ramp_to: 10 deg, over: 0.5 s}
                - {hold: 0.25 s}
                - {release: true}
                - {hold: 0.25 s}
        """)
    k = lambda t: int(round(t / c.period))  # noqa: E731
    d = np.degrees(c.delta_cmd)
    assert d[k(0.5)] == pytest.approx(5.0) and d[k(1.5)] == pytest.approx(-5.0)
    assert d[k(2.0)] == pytest.approx(0.0, abs=1e-9)  # 2 cycles at 0.5 Hz: 4 s
    assert c.end == pytest.approx(4.0 + 3 * 1.0)
    for i in range(3):
        t0 = 4.0 + i
        assert d[k(t0 + 0.25)] == pytest.approx(5.0)
        assert d[k(t0 + 0.6)] == pytest.approx(10.0) and not c.released[k(t0 + 0.6)]
        assert d[k(t0 + 0.8)] == 0.0 and c.released[k(t0 + 0.8)]


def test_sine_offset_defaults_to_current_demand(load):
    c = _compiled(load, """
        scenario:
          steering:
            - {ramp_to: 4 deg, over: 1 s}
            - {sine: {amplitude: 2 deg, period: 2 s, cycles: 0.25}}
        """)
    d = np.degrees(c.delta_cmd)
    assert d[1000] == pytest.approx(4.0)
    assert d[-1] == pytest.approx(4.0 + 2.0 * math.sin(2 * math.pi * 0.5 * 0.499), abs=1e-9)
    assert c.end == pytest.approx(1.5)


def test_at_gap_holds_previous_demand_and_steering_wheel_ratio(load):
    c = _compiled(load, """
        scenario:
          steering_wheel: true
          steering:
            - {ramp_to: 180 deg, over: 1 s}
            - {at: 3 s, return_to: 0 deg, rate: 90 deg/s}
        """)
    d = np.degrees(c.delta_cmd)
    assert d[1000] == pytest.approx(9.0) and d[2999] == pytest.approx(9.0)  # 180 / i_s = 20
    assert d[4000] == pytest.approx(4.5)  # 90 deg/s at the wheel = 4.5 deg/s at the road wheel: 2 s
    assert c.end == pytest.approx(5.0)


def test_speed_profile(load):
    c = _compiled(load, """
        duration: 10 s
        scenario:
          speed:
            - {at: 1 s, set: 20 km/h}
            - {at: 2 s, ramp_to: 10 km/h, over: 2 s}
            - {at: 3 s, ramp_to: 40 km/h, over: 1 s}
            - {at: 5 s, sine: {amplitude: 2 km/h, frequency: 0.5 Hz, cycles: 1, offset: 5 km/h}}
        """)
    kmh = c.v * 3.6
    assert kmh[0] == pytest.approx(30.0) and kmh[999] == pytest.approx(30.0)
    assert kmh[1000] == pytest.approx(20.0)
    assert kmh[2500] == pytest.approx(17.5)
    assert kmh[3000] == pytest.approx(15.0)  # the second ramp takes over from 15 km/h
    assert kmh[3500] == pytest.approx(27.5) and kmh[4500] == pytest.approx(40.0)
    assert kmh[5500] == pytest.approx(7.0) and kmh[6500] == pytest.approx(3.0)
    assert kmh[9000] == pytest.approx(5.0, abs=1e-9)
    assert c.v_at(2.5) * 3.6 == pytest.approx(17.5)
    assert _compiled(load, "duration: 1 s\n").v[0] == pytest.approx(30 / 3.6)


def test_events_sorted_with_ticks(load):
    c = _compiled(load, """
        duration: 3 s
        control_period: 1 ms
        scenario:
          lv:
            - {at: 2 s, load: 40 W}
            - {at: 0.5 s, source: off}
            - {at: 0.0005 s, source_kind: battery}
        faults:
          - {at: 1 s, duration: 0.5 s, kind: load_step, value: 60 W}
          - {at: 0.5 s, kind: source_loss}
        """)
    kinds = [(e.kind, e.t, e.tick) for e in c.events]
    assert kinds == [("lv", 0.0005, 1), ("lv", 0.5, 500), ("fault_start", 0.5, 500), ("fault_start", 1.0, 1000),
                     ("fault_end", 1.5, 1500), ("lv", 2.0, 2000)]
    assert c.events[0].lv.text == "battery" and c.events[1].lv.value == 0.0
    assert [e.kind for e in c.events_at(500)] == ["lv", "fault_start"]
    assert c.events_at(501) == []
    assert c.end == pytest.approx(2.0)


def test_layout_rejects_overlap_directly():
    with pytest.raises(S.ScenarioError) as ei:
        S.layout((S.Hold(1.0, line=3, key="s[0]"), S.Hold(1.0, at=0.5, line=4, key="s[1]")))
    assert ei.value.line == 4 and ei.value.key == "s[1].at"
