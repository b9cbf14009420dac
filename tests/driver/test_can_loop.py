"""The closed loop over CAN (hil.driver.run_closed_loop): plant node + ECU node on python-can's
virtual bus, in process or with an external ECU.

Everything runs in lockstep unless a test says otherwise, so results are exact functions of the
seed; no test looks at the wall clock. (The nodes' schedule and garbage on the bus:
tests/nodes/test_can_loop.py; open_bus: tests/contract/test_bus.py; `hil plant` / `hil ecu`:
tests/cli/test_nodes.py.)
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from hil.controllers.registry import make_controller
from hil.nodes import EcuNode
from hil.driver import TRACE_FIELDS, run_closed_loop
from plant_rt.params import PlantParams
from hil.driver import Manoeuvre

U_BR = PlantParams().bus.U_br
# 30 km/h, 12 deg road wheel, returned on a 0.4 s ramp: the regenerative peak (~40 W without bus
# control) is twice what the 20 W load takes, and the bench supply cannot sink. At 9 deg the
# peak (~21 W) barely exceeds the load and no controller has anything to do.
RETURN = Manoeuvre(v_kmh=30.0, delta_deg=12.0, t_return=0.4)
SHORT = Manoeuvre(v_kmh=30.0, delta_deg=12.0, t_start=0.05, t_steer=0.2, t_hold=0.1, t_return=0.2,
                  t_after=0.1)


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
    assert ps.frames_tx == n + slow + status + 2  # and HarnessControl start and stop (the run protocol)
    assert es.frames_tx == ps.frames_rx == es.answered + sum(1 for k in range(es.answered) if k % 10 == 5)
    assert res.ledger.residual_rel == pytest.approx(0.0, abs=1e-4)


def test_traces_are_1khz_and_complete(runs):
    tr = runs["ladrc"].trace
    assert set(TRACE_FIELDS) <= set(tr)
    assert all(len(v) == len(tr["t"]) for v in tr.values())
    assert np.allclose(np.diff(tr["t"]), 1e-3)
    assert tr["t"][0] == pytest.approx(1e-3)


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


def test_external_ecu_in_a_thread_matches_the_in_process_loop(contract, virtual_bus):
    ecu_bus = virtual_bus()
    stop = threading.Event()
    ecu = EcuNode(ecu_bus, contract, make_controller("ladrc", PlantParams()))
    worker = threading.Thread(target=ecu.run, args=(stop,), daemon=True)
    worker.start()
    try:
        ext = run_closed_loop(SHORT, None, ecu="external", bus_factory=virtual_bus, contract=contract,
                              lockstep_timeout_s=30.0)
    finally:
        stop.set()
        worker.join()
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
