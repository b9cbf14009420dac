"""The closed loop over CAN: plant node + ECU node on python-can's virtual bus.

Everything runs in lockstep unless a test says otherwise, so results are exact functions of the
seed; no test looks at the wall clock.
"""

from __future__ import annotations

import io
import math
import threading
from contextlib import redirect_stderr, redirect_stdout

import can
import can.interfaces.virtual
import numpy as np
import pytest

from hil.cli import main as cli_main
from hil.contract import BusError, crc_ok, load_contract, open_bus
from hil.controllers.base import Command, ControllerStatus
from hil.controllers.registry import make_controller
from hil.driver import TRACE_FIELDS, Manoeuvre, Observer, run_closed_loop, virtual_bus_factory
from hil.nodes import EcuNode, PlantNode
from plant_rt.params import PlantParams

U_BR = PlantParams().bus.U_br
# 30 km/h, 12 deg road wheel, returned on a 0.4 s ramp: the regenerative peak (~40 W without bus
# control) is twice what the 20 W load takes, and the bench supply cannot sink. At 9 deg the
# peak (~21 W) barely exceeds the load and no controller has anything to do.
RETURN = Manoeuvre(v_kmh=30.0, delta_deg=12.0, t_return=0.4)
SHORT = Manoeuvre(v_kmh=30.0, delta_deg=12.0, t_start=0.05, t_steer=0.2, t_hold=0.1, t_return=0.2,
                  t_after=0.1)


@pytest.fixture(scope="module")
def contract():
    return load_contract()


@pytest.fixture(scope="module")
def runs(contract):
    return {name: run_closed_loop(RETURN, name, contract=contract) for name in ("ladrc", "pi", "dissipation")}


# ------------------------------------------------------------------ closed loop


def test_return_to_center_regenerates_more_than_the_load_absorbs(runs):
    diss = runs["dissipation"]
    after = diss.trace["t"] >= RETURN.t_release
    assert diss.trace["P_rec"][after].max() > PlantParams().bus.P_L + 10.0
    for res in runs.values():
        assert res.fault is None
        assert res.periods == round(RETURN.duration / 1e-3)
        assert abs(math.degrees(res.trace["delta_f"][-1])) < 0.5  # back at the centre
        assert math.degrees(res.figures["delta_err_rms"]) < 1.5


def test_ladrc_keeps_the_bus_below_the_braking_threshold(runs):
    tr = runs["ladrc"].trace
    # the per-period maximum of the truth, not only the 1 kHz samples
    assert tr["u_dc_max"].max() < U_BR
    assert np.all(tr["u_dc_max"] >= tr["u_dc"])
    assert tr["duty"].max() == 0.0
    assert runs["ladrc"].ledger.E_R == 0.0
    assert runs["ladrc"].ledger_return.E_rec_net > 0.0


def test_dissipation_engages_the_chopper(runs):
    res = runs["dissipation"]
    assert res.trace["u_dc_max"].max() > U_BR
    assert res.trace["duty"].max() > 0.0
    assert res.ledger.E_R > 0.0
    assert res.ledger_return.E_R == pytest.approx(res.ledger.E_R)


def test_ladrc_peak_below_pi_peak(runs):
    assert runs["ladrc"].trace["u_dc_max"].max() < runs["pi"].trace["u_dc_max"].max()


def test_clean_run_has_no_errors_and_consistent_frame_counts(runs):
    res = runs["ladrc"]
    ps, es = res.plant_stats, res.ecu_stats
    assert ps.periods == res.periods
    assert ps.cmd_missed == ps.lockstep_timeouts == ps.stale_commands == 0
    assert ps.safe_state_entries == 0
    assert ps.e2e_error_count == 0 and sum(es.e2e_errors().values()) == 0
    assert es.answered == res.periods  # PlantFast 0..n-1 answered; the last one is not waited for
    n = res.periods + 1  # PlantFast frames sent: ticks 0..n-1
    slow = sum(1 for k in range(n) if k % 10 == 0)
    status = sum(1 for k in range(n) if k % 100 == 2)
    assert ps.frames_tx == n + slow + status
    assert es.frames_tx == ps.frames_rx == es.answered + sum(1 for k in range(es.answered) if k % 10 == 5)
    assert res.ledger.residual_rel == pytest.approx(0.0, abs=1e-4)


def test_traces_are_1khz_and_complete(runs):
    tr = runs["ladrc"].trace
    assert set(TRACE_FIELDS) <= set(tr)
    assert all(len(v) == len(tr["t"]) for v in tr.values())
    assert np.allclose(np.diff(tr["t"]), 1e-3)
    assert tr["t"][0] == pytest.approx(1e-3)


def test_phase_offsets_on_the_bus(contract):
    """Slow frames precede PlantFast in their tick; EcuStatus follows the answer to PlantFast k=5
    mod 10; PlantStatus goes in k = 2 mod 100 (DBC GenMsgStartDelayTime)."""
    factory = virtual_bus_factory()
    sniffer = factory()
    try:
        run_closed_loop(SHORT, "ladrc", bus_factory=factory, duration=0.25, contract=contract)
        frames = []
        while (msg := sniffer.recv(0.0)) is not None:
            frames.append(msg)
    finally:
        sniffer.shutdown()
    ids = [m.arbitration_id for m in frames]
    fast = [i for i, x in enumerate(ids) if x == 0x100]
    assert len(fast) == 251
    for k, pos in enumerate(fast):
        before = ids[fast[k - 1] + 1: pos] if k else ids[:pos]
        plant_slow = [x for x in before if x in (0x200, 0x300)]
        expect = ([0x200] if k % 10 == 0 else []) + ([0x300] if k % 100 == 2 else [])
        assert plant_slow == expect, k
        ecu = [x for x in before if x in (0x101, 0x201)]
        if k:
            assert ecu == [0x101] + ([0x201] if (k - 1) % 10 == 5 else []), k


# ------------------------------------------------------------------ determinism


def _assert_same(a, b):
    assert set(a.trace) == set(b.trace)
    for key in a.trace:
        assert np.array_equal(a.trace[key], b.trace[key]), key
    assert a.ledger == b.ledger
    assert a.ledger_return == b.ledger_return


def test_lockstep_runs_are_bit_for_bit_repeatable(contract):
    a = run_closed_loop(SHORT, "ladrc", seed=7, contract=contract)
    b = run_closed_loop(SHORT, "ladrc", seed=7, contract=contract)
    _assert_same(a, b)
    c = run_closed_loop(SHORT, "ladrc", seed=8, contract=contract)
    assert not np.array_equal(a.trace["u_dc_meas"], c.trace["u_dc_meas"])
    assert not np.array_equal(a.trace["u_dc"], c.trace["u_dc"])  # the controller saw other noise
    assert a.ledger != c.ledger


# ------------------------------------------------------------------ external ECU


def test_external_ecu_in_a_thread_matches_the_in_process_loop(contract):
    factory = virtual_bus_factory()
    ecu_bus = factory()
    stop = threading.Event()
    ecu = EcuNode(ecu_bus, contract, make_controller("ladrc", PlantParams()))
    worker = threading.Thread(target=ecu.run, args=(stop,), daemon=True)
    worker.start()
    try:
        ext = run_closed_loop(SHORT, None, ecu="external", bus_factory=factory, contract=contract,
                              lockstep_timeout_s=30.0)
    finally:
        stop.set()
        worker.join()
        ecu_bus.shutdown()
    assert ext.fault is None and ext.ecu_stats is None
    assert ext.periods == round(SHORT.duration / 1e-3)
    assert ext.plant_stats.lockstep_timeouts == 0
    assert ecu.stats().answered >= ext.periods
    _assert_same(ext, run_closed_loop(SHORT, "ladrc", contract=contract))


def test_realtime_pacing_runs_the_same_simulated_time(contract):
    res = run_closed_loop(SHORT, "ladrc", pacing="realtime", duration=0.2, contract=contract)
    ps = res.plant_stats
    assert res.fault is None
    # ticks the pacer skipped are simulated in one go, so simulated time follows the tick index
    assert ps.periods >= 200 and ps.periods == round(res.trace["t"][-1] / 1e-3)
    assert ps.pacing.mode == "realtime" and ps.pacing.ticks == len(res.trace["t"]) + 1  # + tick 0
    assert 0 < sum(ps.cmd_latency) <= res.ecu_stats.answered


# ------------------------------------------------------------------ garbage


class _Hold:
    """A trivial controller: current mode, i_q* = 0 (no dependence on the real controllers)."""

    name = "hold"

    def reset(self) -> None:
        pass

    def step(self, m):
        return Command(2, i_q=0.0)

    def status(self):
        return ControllerStatus()


def test_plant_never_crashes_on_garbage(contract):
    """Random frames, unknown IDs, wrong DLC, remote/error/extended frames and bad CRCs from a
    third bus instance: all counted by kind, none disturbs the loop."""
    rng = np.random.default_rng(1)
    known = {m.frame_id for m in contract.messages}

    def bad_crc(name):
        spec = contract.message(name)
        data = bytearray(rng.bytes(spec.dlc))
        if crc_ok(bytes(data), spec.data_id_list):
            data[0] ^= 0xFF
        return bytes(data)

    sent = {"unknown": 0, "bad_dlc": 0, "own": 0, "wrong_crc": 0, "remote": 0, "error": 0}
    factory = virtual_bus_factory()
    injector = factory()

    class Garbage(Observer):
        def after_period(self, node):
            if node.k % 7 == 0:
                inject()

    def inject():
        fid = int(rng.integers(0, 0x800))
        while fid in known:
            fid = int(rng.integers(0, 0x800))
        n = int(rng.integers(0, 9))
        frames = [
            (can.Message(arbitration_id=fid, is_extended_id=False, data=rng.bytes(n)), "unknown"),
            (can.Message(arbitration_id=0x101, is_extended_id=True, data=rng.bytes(7)), "unknown"),
            (can.Message(arbitration_id=0x101, is_extended_id=False, data=rng.bytes(8)), "bad_dlc"),
            (can.Message(arbitration_id=0x101, is_extended_id=False, data=rng.bytes(2)), "bad_dlc"),
            (can.Message(arbitration_id=0x100, is_extended_id=False, data=bad_crc("PlantFast")), "own"),
            (can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True, dlc=7), "remote"),
            (can.Message(arbitration_id=0x0, is_error_frame=True, is_extended_id=False), "error"),
        ]
        frames.append((can.Message(arbitration_id=0x101, is_extended_id=False, data=bad_crc("EcuCommand")),
                       "wrong_crc"))
        for msg, kind in frames:
            injector.send(msg)
            sent[kind] += 1

    try:
        res = run_closed_loop(SHORT, "ladrc", bus_factory=factory, contract=contract, observers=[Garbage()],
                              duration=0.3)
    finally:
        injector.shutdown()
    ps = res.plant_stats
    assert res.fault is None and res.periods == 300
    assert sent["unknown"] > 40
    # injected in ticks 7, 14, ... 294, each batch read in the next tick
    assert ps.unexpected_ids == sent["unknown"]
    assert ps.bad_dlc == sent["bad_dlc"]
    assert ps.own_id_rx == sent["own"]
    assert ps.remote_frames == sent["remote"]
    assert ps.error_frames == sent["error"]
    assert ps.e2e_errors()["wrong_crc"] == sent["wrong_crc"]
    assert ps.cmd_missed == 0 and ps.e2e_errors()["wrong_sequence"] == 0
    # the garbage changed nothing in the physics
    _assert_same(res, run_closed_loop(SHORT, "ladrc", contract=contract, duration=0.3))


def test_ecu_never_crashes_on_garbage(contract):
    factory = virtual_bus_factory()
    ecu_bus, injector = factory(), factory()
    try:
        ecu = EcuNode(ecu_bus, contract, _Hold())
        rng = np.random.default_rng(2)
        for _ in range(500):
            fid = int(rng.integers(0, 0x800))
            injector.send(can.Message(arbitration_id=fid, is_extended_id=bool(rng.integers(0, 2)),
                                      data=rng.bytes(int(rng.integers(0, 9)))))
        while ecu.poll(0.0):
            pass
    finally:
        ecu_bus.shutdown()
        injector.shutdown()
    st = ecu.stats()
    assert st.frames_rx + st.own_id_rx == 500
    assert st.answered <= st.e2e["PlantFast"].initial + st.e2e["PlantFast"].ok


# ------------------------------------------------------------------ nodes directly


def test_plant_node_counts_its_own_echo_as_not_received(contract):
    bus = can.Bus(interface="virtual", channel="sbw-hil-echo", receive_own_messages=True)
    try:
        node = PlantNode(bus, contract, silence_abort_periods=None)
        node.start()  # tick 0: PlantSlow + PlantFast, both echoed into our own queue
        node.step(0.0)  # reads the two echoes, no command: a lockstep timeout; sends PlantFast 1
        st = node.stats()
    finally:
        bus.shutdown()
    assert st.frames_tx == 3
    assert st.frames_rx == 0 and st.own_id_rx == 2
    assert st.lockstep_timeouts == 1 and st.cmd_missed == 1


def test_plant_node_validates_arguments(contract):
    bus = can.Bus(interface="virtual", channel="sbw-hil-args")
    try:
        with pytest.raises(ValueError, match="pacing"):
            PlantNode(bus, contract, pacing="fast")
        with pytest.raises(ValueError, match="whole number"):
            PlantNode(bus, contract, period=1.5e-4)
    finally:
        bus.shutdown()


# ------------------------------------------------------------------ bus opening and CLI


def test_open_bus_errors_are_one_line(monkeypatch):
    with pytest.raises(BusError, match="did you mean 'socketcan'") as exc:
        open_bus("socketcn", "vcan0")
    assert "\n" not in str(exc.value) and "socketcn" in str(exc.value) and "vcan0" in str(exc.value)
    with pytest.raises(BusError, match="bitrate"):
        open_bus("virtual", "x", bitrate=-5)
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    monkeypatch.setattr(can, "rc", {})
    with pytest.raises(BusError, match="no interface configured"):
        open_bus()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "sbw-hil-env")
    bus = open_bus()  # python-can's own configuration: environment variables
    try:
        assert "sbw-hil-env" in bus.channel_info
    finally:
        bus.shutdown()


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = cli_main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("argv, needle", [
    (["ecu", "--controller", "lardc", "--interface", "virtual", "--channel", "c"], "did you mean 'ladrc'"),
    (["plant", "--interface", "socketcn", "--channel", "vcan0"], "did you mean 'socketcan'"),
    (["plant", "--interface", "virtual", "--channel", "c", "--set", "bus.C_dcc=1"], "did you mean 'bus.C_dc'"),
    (["plant", "--interface", "virtual", "--channel", "c", "--set", "bus.C_dc"], "NAME=VALUE"),
    (["ecu", "--interface", "virtual", "--channel", "c", "--set", "nosuch=1"], "nosuch"),
])
def test_cli_usage_errors_are_one_line_exit_2(argv, needle):
    rc, out, err = _cli(argv)
    assert rc == 2
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_cli_plant_and_ecu_close_the_loop(capsys):
    channel = "sbw-hil-cli-test"
    rcs = {}
    worker = threading.Thread(target=lambda: rcs.setdefault("ecu", cli_main(
        ["ecu", "--interface", "virtual", "--channel", channel, "--duration", "0.3"])))
    worker.start()
    # the ECU's bus must exist before the plant sends tick 0 (a virtual bus keeps no history)
    while channel not in can.interfaces.virtual.channels and worker.is_alive():
        worker.join(0.001)
    rcs["plant"] = cli_main(["plant", "--interface", "virtual", "--channel", channel, "--duration", "0.3"])
    worker.join()
    out = capsys.readouterr().out  # both nodes print to the same stdout
    assert rcs == {"ecu": 0, "plant": 0}
    assert "plant: 300 periods" in out and "missed periods 0" in out and "E_SAT_ava" in out
    assert "ecu: answered 300 PlantFast" in out
