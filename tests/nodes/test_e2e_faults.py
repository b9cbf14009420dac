"""E2E and timing faults injected through hil.nodes._plant.FaultSet: each kind is detected and counted
by the right receiver under the right name; controller silence leads to the safe state within
the configured number of periods and shows on the bus."""

from __future__ import annotations

import numpy as np
import pytest

from hil.contract import Codec, FaultFlag, PlantState
from hil.driver import run_closed_loop
from hil.nodes import FaultSet, FrameFault, SensorFault
from hil.driver import Manoeuvre

SHORT = Manoeuvre(v_kmh=30.0, delta_deg=12.0, t_start=0.05, t_steer=0.2, t_hold=0.1, t_return=0.2,
                  t_after=0.1)
KINDS = ("wrong_crc", "repeated", "wrong_sequence", "ok_some_lost", "lost", "timeouts")


def _run(contract, *faults, duration=0.3, **kw):
    return run_closed_loop(SHORT, "ladrc", contract=contract, duration=duration,
                           faults=FaultSet(frames=list(faults)), **kw)


def _only(counts, **expected):
    """All E2E kinds zero except the expected ones, which must match exactly."""
    assert {k: counts[k] for k in KINDS} == {k: expected.get(k, 0) for k in KINDS}


# ------------------------------------------------------------------ at the plant (rx faults)


def test_corrupted_command_is_wrong_crc_then_a_gap(contract):
    res = _run(contract, FrameFault("corrupt", "EcuCommand", "rx", start=100, count=1))
    ps = res.plant_stats
    # the CRC error leaves the sequence untouched, so the next command is a jump of 2
    _only(ps.e2e_errors(), wrong_crc=1, wrong_sequence=1)
    assert ps.faults_injected == 1 and ps.cmd_missed == 2
    assert ps.lockstep_timeouts == 0  # the harness corrupted one answer, the next came unusable: no wait
    assert ps.safe_state_entries == 0 and res.fault is None


def test_repeated_command_is_counted_and_harmless(contract):
    res = _run(contract, FrameFault("duplicate", "EcuCommand", "rx", start=100, count=1))
    ps = res.plant_stats
    _only(ps.e2e_errors(), repeated=1)
    assert ps.cmd_missed == 0


def test_dropped_command_is_a_counter_gap(contract):
    res = _run(contract, FrameFault("drop", "EcuCommand", "rx", start=100, count=1))
    ps = res.plant_stats
    _only(ps.e2e_errors(), wrong_sequence=1)  # MaxDeltaCounter 1 in lockstep: any gap is an error
    assert ps.cmd_missed == 2 and ps.safe_state_entries == 0


def test_dropped_command_with_tolerant_receiver_is_some_lost(contract):
    res = _run(contract, FrameFault("drop", "EcuCommand", "rx", start=100, count=1), max_delta_counter=3)
    ps = res.plant_stats
    _only(ps.e2e_errors(), ok_some_lost=1, lost=1)
    assert ps.cmd_missed == 1


def test_delayed_command_is_stale_by_its_seq_echo(contract):
    res = _run(contract, FrameFault("delay", "EcuCommand", "rx", start=100, count=1, periods=1))
    ps = res.plant_stats
    _only(ps.e2e_errors())  # in order and CRC-valid: only the lockstep sequence tells
    assert ps.stale_commands == 1 and ps.cmd_missed == 1
    assert ps.lockstep_timeouts == 0  # the harness held the answer back: nothing to wait for


def test_long_delay_is_out_of_sequence(contract):
    res = _run(contract, FrameFault("delay", "EcuCommand", "rx", start=100, count=1, periods=3))
    ps = res.plant_stats
    # ticks 100 (missing) and 101 (gap of 2) lost; 102 fine; in 103 the late frame jumps the
    # counter back (resync on it), so the current one is a jump of 3: lost too
    _only(ps.e2e_errors(), wrong_sequence=3)
    assert ps.stale_commands == 0
    assert ps.cmd_missed == 3 and ps.safe_state_entries == 0  # never 3 in a row


# ------------------------------------------------------------------ at the ECU (plant tx faults)


@pytest.mark.parametrize("action, expected, missed", [
    ("corrupt", {"wrong_crc": 1, "wrong_sequence": 1}, 2),
    ("duplicate", {"repeated": 1}, 0),
    ("drop", {"wrong_sequence": 1}, 2),
])
def test_plant_fast_faults_are_detected_by_the_ecu(contract, action, expected, missed):
    res = _run(contract, FrameFault(action, "PlantFast", "tx", start=100, count=1))
    _only(res.ecu_stats.e2e_errors(), **expected)
    _only(res.plant_stats.e2e_errors())
    assert res.plant_stats.cmd_missed == missed  # an unusable PlantFast is not answered


def test_delayed_plant_fast_shows_as_stale_answer(contract):
    res = _run(contract, FrameFault("delay", "PlantFast", "tx", start=100, count=1, periods=1))
    _only(res.ecu_stats.e2e_errors())
    assert res.plant_stats.stale_commands == 1 and res.plant_stats.cmd_missed == 1


def test_faults_only_act_in_their_window(contract):
    res = _run(contract, FrameFault("corrupt", "EcuCommand", "rx", start=50, stop=60))
    ps = res.plant_stats
    assert ps.faults_injected == 10
    assert ps.e2e_errors()["wrong_crc"] == 10
    assert ps.safe_state_entries == 1  # 10 periods without a usable command


def test_fault_specs_are_validated(contract):
    with pytest.raises(ValueError, match="action"):
        FrameFault("scramble", "EcuCommand")
    with pytest.raises(ValueError, match="sends"):
        _run(contract, FrameFault("drop", "PlantFast", "rx"))
    with pytest.raises(ValueError, match="unknown message"):
        _run(contract, FrameFault("drop", "Nope", "rx"))
    with pytest.raises(ValueError, match="sensor"):
        SensorFault("torque")


# ------------------------------------------------------------------ silence and the safe state


def _sniff(contract, factory_run, factory):
    """Run on factory's channel with a sniffer on it; return the decoded frames in bus order."""
    sniffer = factory()
    res = factory_run(factory)
    frames = []
    codec = Codec(contract, max_delta_counter=15)
    while (msg := sniffer.recv(0.0)) is not None:
        name, values, _ = codec.decode(msg.arbitration_id, msg.data, now=0.0)
        frames.append((name, values))
    return res, frames


@pytest.mark.parametrize("n_timeout", [3, 5])
def test_controller_silence_enters_safe_state_within_n_periods(contract, virtual_bus, n_timeout):
    silent_from = 100

    def run(factory):
        return _run(contract, FrameFault("drop", "EcuCommand", "rx", start=silent_from), duration=0.25,
                    bus_factory=factory, cmd_timeout_periods=n_timeout, silence_abort_periods=None)

    res, frames = _sniff(contract, run, virtual_bus)
    state = res.trace["state"]
    first_safe = int(np.argmax(state == PlantState.SAFE_STATE)) + 1  # trace row i is tick i + 1
    assert first_safe == silent_from + n_timeout - 1
    assert np.all(state[: first_safe - 1] == PlantState.RUN)
    assert np.all(state[first_safe - 1:] == PlantState.SAFE_STATE)
    ps = res.plant_stats
    assert ps.safe_state_entries == ps.cmd_timeouts == 1
    assert ps.cmd_missed == 250 - silent_from + 1
    # on the bus: PlantFast_State from the first safe tick on, then the fault flags in PlantStatus
    fast = [v for n, v in frames if n == "PlantFast"]
    assert [v["PlantFast_State"] for v in fast[first_safe - 1: first_safe + 1]] == [1, 2]
    status = [v for n, v in frames if n == "PlantStatus"]
    assert len(status) == 3  # ticks 2, 102, 202
    assert status[0]["FaultFlags"] & (FaultFlag.CMD_TIMEOUT | FaultFlag.SAFE_STATE) == 0
    flags = FaultFlag(status[2]["FaultFlags"])
    assert FaultFlag.CMD_TIMEOUT in flags and FaultFlag.SAFE_STATE in flags
    assert FaultFlag.LOCKSTEP_TIMEOUT not in flags  # the harness dropped the answers: no lockstep wait
    assert status[2]["CmdTimeoutCount"] == 202 - silent_from + 1
    slow = [v for n, v in frames if n == "PlantSlow"]
    assert slow[-1]["PlantState"] == PlantState.SAFE_STATE
    assert res.ecu_stats.plant_safe_state_frames > 0  # the ECU saw it within a tick


def test_safe_state_is_left_after_resume_periods_valid_commands(contract):
    res = _run(contract, FrameFault("drop", "EcuCommand", "rx", start=100, stop=130), duration=0.3,
               silence_abort_periods=None, resume_periods=4)
    state = res.trace["state"]
    safe = np.nonzero(state == PlantState.SAFE_STATE)[0] + 1
    # silent in ticks 100..129 (safe from 102), then the command answering PlantFast 129 is
    # received in tick 130; ticks 130..132 still safe, tick 133 runs the 4th valid command
    assert safe[0] == 102 and safe[-1] == 132
    assert state[-1] == PlantState.RUN
    assert res.plant_stats.safe_state_periods == 31


def test_lockstep_abort_after_consecutive_timeouts(contract, virtual_bus):
    """No ECU on the bus: every period's wait is a lockstep timeout, and the 12th aborts."""
    from hil.nodes import PlantNode

    bus, sniffer = virtual_bus(), virtual_bus()
    node = PlantNode(bus, contract, silence_abort_periods=12)
    node.start()
    steps = 0
    while node.step(0.0):
        steps += 1
    assert node.fault is not None and node.fault.startswith("controller silent: no EcuCommand for 12 periods")
    assert node.stats().lockstep_timeouts == 12 and steps == 11
    codec, frames = Codec(contract), []
    while (msg := sniffer.recv(0.0)) is not None:
        name, values, _ = codec.decode(msg.arbitration_id, bytes(msg.data), 0.0)
        frames.append((name, values))
    assert frames[0] == ("HarnessControl", frames[0][1]) and frames[0][1]["RunControl"] == 1  # start
    assert frames[-2][0] == "PlantSlow" and frames[-2][1]["PlantState"] == PlantState.FAULT
    assert frames[-1][0] == "PlantStatus"
    assert FaultFlag.LOCKSTEP_TIMEOUT in FaultFlag(frames[-1][1]["FaultFlags"])
    node.finish()  # the run protocol: a run that ended on a fault is followed by reset
    name, values, _ = codec.decode(*(lambda m: (m.arbitration_id, bytes(m.data), 0.0))(sniffer.recv(1.0)))
    assert name == "HarnessControl" and values["RunControl"] == 3


# ------------------------------------------------------------------ flags and sensor faults


def test_e2e_error_flag_and_count_on_the_bus(contract, virtual_bus):
    def run(factory):
        return _run(contract, FrameFault("corrupt", "EcuCommand", "rx", start=150, count=3), duration=0.21,
                    bus_factory=factory)

    res, frames = _sniff(contract, run, virtual_bus)
    status = [v for n, v in frames if n == "PlantStatus"]
    assert len(status) == 3
    assert not status[1]["FaultFlags"] & FaultFlag.E2E_ERROR
    assert status[2]["FaultFlags"] & FaultFlag.E2E_ERROR
    assert status[2]["E2eErrorCount"] == res.plant_stats.e2e_error_count == 3 + 1  # + the gap after


def test_sensor_offset_and_stuck_reach_the_ecu(contract, virtual_bus):
    sensors = [SensorFault("u_dc", start=60, stop=80, offset=1.5), SensorFault("i_q", start=120, stuck=3.0)]

    def run(factory):
        return run_closed_loop(SHORT, "ladrc", contract=contract, duration=0.15, bus_factory=factory,
                               faults=FaultSet(sensors=sensors))

    res, frames = _sniff(contract, run, virtual_bus)
    fast = [v for n, v in frames if n == "PlantFast"]
    meas = res.trace["u_dc_meas"]  # row i = tick i + 1
    truth = res.trace["u_dc"]
    assert np.all(np.abs(meas[59:79] - truth[59:79] - 1.5) < 0.1)  # ticks 60..79
    assert np.all(np.abs(meas[:59] - truth[:59]) < 0.1) and np.all(np.abs(meas[79:] - truth[79:]) < 0.1)
    assert all(v["CurrentQ"] == pytest.approx(3.0) for v in fast[120:])
    assert not any(v["CurrentQ"] == pytest.approx(3.0) for v in fast[:120])


def test_empty_fault_set_changes_nothing(contract):
    a = run_closed_loop(SHORT, "ladrc", contract=contract, duration=0.2)
    b = run_closed_loop(SHORT, "ladrc", contract=contract, duration=0.2, faults=FaultSet())
    for key in a.trace:
        assert np.array_equal(a.trace[key], b.trace[key])
    assert b.plant_stats.faults_injected == 0
