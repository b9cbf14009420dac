"""Property-based tests of runs (hypothesis): generated plans and fault sets against the runner and
the nodes, holding the invariants of issue 11:

* `hil run` exits with a documented status (0, 1, 2, 3), never with a traceback;
* no run passes on non-finite data, or with nothing evaluated;
* E2E counts equal the faults injected, kind by kind.

The default profile is short (CI derandomizes it); `-m fuzz` runs the long one. deadline=None:
this VM stalls up to 190 ms, no example is judged by its wall time.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import textwrap

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.cli import main
from hil.driver import Manoeuvre, run_closed_loop
from hil.nodes import FaultSet, FrameFault

CI = bool(os.environ.get("CI"))
SHORT = settings(max_examples=12, deadline=None, derandomize=CI, suppress_health_check=list(HealthCheck))
LONG = settings(max_examples=200, deadline=None, derandomize=CI, suppress_health_check=list(HealthCheck))

# plant overrides: sane, extreme, absurd (a model that blows up, a value out of range, garbage)
OVERRIDES = st.sampled_from([
    "", "    bus.C_dc: 1000 uF\n", "    bus.P_L: 0 W\n", "    pmsm.L_q: 1e-9 H\n    pmsm.L_d: 1e-9 H\n",
    "    pmsm.P_n: 1e30\n", "    bus.C_dc: .inf\n", "    bus.C_dc: -1 uF\n", "    sensors.du_dc: 1e17 V\n",
    "    vehicle.m: .nan\n", "    pmsm.R_s: 1e-12 ohm\n",
])
ASSERTIONS = st.lists(st.sampled_from([
    "{max: u_dc_max, below: 13.6 V}", "{min: u_dc, above: 10 V}", "{metric: E_R, at_most: 0.5 J}",
    "{metric: ledger_residual_rel, below: 0.1 %}", "{event: safe_state, at_most: 0}",
    "{bus: e2e_errors, message: EcuCommand, at_most: 0}", "{max: BusVoltage, below: 14 V}",
    "{max: u_dc, below: 13.6 V, window: [0.1 s, end]}", "{final: SteerAngle, below: 1 deg}",
    "{max: LesoDisturbance, below: 1e9 V^2/s^2, controller: ladrc}",
    "{compare: E_R, below: dissipation}", "{max: u_dc, below: 13.6 V, controller: nobody}",
]), max_size=4, unique=True)
FAULTS = st.lists(st.sampled_from([
    "{kind: corrupt, message: EcuCommand, at: 0.1 s, duration: 5 ms}",
    "{kind: drop, message: EcuCommand, at: 0.15 s, duration: 3 ms}",
    "{kind: duplicate, message: EcuCommand, at: 0.05 s, duration: 10 ms}",
    "{kind: sensor_offset, signal: BusVoltage, value: 1e17 V, at: 0.1 s, duration: 50 ms}",
    "{kind: capacitance, value: 500 uF, at: 0.1 s}",
    "{kind: source_loss, at: 0.12 s, duration: 50 ms}",
]), max_size=2, unique=True)
CONTROLLERS = st.sampled_from(["ladrc", "[ladrc, pi]", "[pi, dissipation]", "dissipation"])


def _plan(duration_ms: int, overrides: str, controllers: str, faults: list[str], assertions: list[str]) -> str:
    text = f"""\
        name: fuzz
        duration: {duration_ms} ms
        plant:
          set: paper
        """
    text = textwrap.dedent(text)
    if overrides:
        text += "  overrides:\n" + overrides
    text += textwrap.dedent(f"""\
        scenario:
          speed: 30 km/h
          steering:
            - {{ramp_to: 5 deg, over: 0.1 s}}
            - {{return_to: 0 deg, over: 0.1 s}}
        controllers: {controllers}
        """)
    if faults:
        text += "faults:\n" + "".join(f"  - {f}\n" for f in faults)
    if assertions:
        text += "assertions:\n" + "".join(f"  - {a}\n" for a in assertions)
    return text


def _hil(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(args))
    return rc, out.getvalue(), err.getvalue()


def _check_run(tmp_path, duration_ms, overrides, controllers, faults, assertions) -> None:
    path = tmp_path / "fuzz.yaml"
    path.write_text(_plan(duration_ms, overrides, controllers, faults, assertions))
    rc, out, err = _hil("run", str(path), "--json", "--no-log", "--quiet")
    assert rc in (0, 1, 2, 3), (rc, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    if rc == 2:  # the plan was refused: one line naming it, no run
        assert err.count("\n") == 1 and "fuzz.yaml" in err and not out, err
        return
    runs = [json.loads(line) for line in out.splitlines()]
    assert runs
    verdicts = {r["verdict"] for r in runs}
    assert rc == (1 if verdicts & {"fail", "error"} else 3 if verdicts != {"pass"} else 0), (rc, verdicts)
    for r in runs:
        if r["verdict"] == "pass":  # pass: something was judged, every judgement on finite data held
            assert r["assertions"] and all(a["status"] == "pass" for a in r["assertions"]), r
            assert all(a["value"] is None or math.isfinite(a["value"]) for a in r["assertions"]), r
            assert r["metrics"]["u_dc_max"] is not None and math.isfinite(r["metrics"]["u_dc_max"]), r
        if r["error"] and "non-finite" in r["error"]:
            assert r["verdict"] == "error"


PLANS = dict(duration_ms=st.integers(150, 400), overrides=OVERRIDES, controllers=CONTROLLERS, faults=FAULTS,
             assertions=ASSERTIONS)


@pytest.mark.slow
@SHORT
@given(**PLANS)
def test_generated_plans_exit_as_documented_and_never_pass_on_garbage(tmp_path_factory, **plan):
    _check_run(tmp_path_factory.mktemp("fuzz"), **plan)


@pytest.mark.fuzz
@pytest.mark.slow  # out of the fast loop too (-m "not slow" replaces the default -m)
@LONG
@given(**PLANS)
def test_generated_plans_long(tmp_path_factory, **plan):
    _check_run(tmp_path_factory.mktemp("fuzz"), **plan)


# ------------------------------------------------------------------ E2E counts = faults injected

RUN = Manoeuvre(v_kmh=30.0, delta_deg=6.0, t_start=0.05, t_steer=0.1, t_hold=0.05, t_return=0.1, t_after=0.05)


@SHORT
@given(start=st.integers(20, 250), count=st.integers(1, 6),
       action=st.sampled_from(["corrupt", "duplicate"]), direction=st.sampled_from(["rx", "tx"]))
def test_e2e_counts_equal_the_faults_injected(contract, start, count, action, direction):
    """Every corrupted frame is one WRONGCRC and every duplicate one REPEATED at the receiver it
    reaches (the plant for EcuCommand, the ECU for PlantFast), whatever the burst."""
    message = "EcuCommand" if direction == "rx" else "PlantFast"
    res = run_closed_loop(RUN, "ladrc", contract=contract, duration=0.3,
                          faults=FaultSet(frames=[FrameFault(action, message, direction, start, count=count)]))
    injected = res.plant_stats.faults_injected
    assert injected == count
    receiver = res.plant_stats if direction == "rx" else res.ecu_stats
    kinds = receiver.e2e_errors()
    assert kinds["wrong_crc" if action == "corrupt" else "repeated"] == injected
    other = receiver.e2e_errors()["repeated" if action == "corrupt" else "wrong_crc"]
    assert other == 0
    # the one documented total: every kind that is not usable data, plus the frames lost in gaps
    assert receiver.e2e_error_count == sum(kinds[k] for k in ("wrong_crc", "repeated", "wrong_sequence",
                                                              "timeouts", "lost"))
