"""The runner: plans executed end to end, verdicts that can fail, the pytest plugin, an external
ECU, timed faults, realtime pacing. (`hil run`'s exit codes, JSON, JUnit, Ctrl-C: tests/cli/test_run.py.)"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil.controllers.registry import make_controller
from hil.nodes import EcuNode
from hil.plans import load_plan
from hil.plans import RunError, RunOptions, run_plan

ROOT = Path(__file__).resolve().parents[2]
MUST_FAIL = Path(__file__).resolve().parent / "plans_must_fail"


def hil(*args: str, cwd: Path = ROOT, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


SHORT = """\
name: {name}
duration: 1.2 s
seed: 2
bus: {{interface: virtual, channel: {channel}}}
scenario:
  speed: 30 km/h
  steering:
    - {{ramp_to: 5 deg, over: 0.4 s}}
    - {{hold: 0.3 s}}
    - {{return_to: 0 deg, over: 0.3 s}}
    - {{hold: 0.2 s}}
controllers: {controllers}
assertions:
{assertions}
"""


def write_plan(folder: Path, name: str, controllers: str = "ladrc", assertions: str = "  - {max: u_dc_max, below: 13.6 V}",
               channel: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{name}.yaml"
    p.write_text(SHORT.format(name=name, controllers=controllers, assertions=assertions,
                              channel=channel or f"runner-test-{name}-{os.getpid()}"))
    return p


def test_main_plan_passes_and_writes_a_log(tmp_path):
    plan = load_plan(ROOT / "test_plans" / "return_to_center.yaml")
    res = run_plan(plan, RunOptions(log_dir=tmp_path))
    (out,) = res.runs
    assert out.verdict == "pass", [r for r in out.results if not r.passed]
    assert out.metrics["u_dc_max"] < 13.6 and out.metrics["E_R"] == 0.0
    from hil.logs import open_log

    log = open_log(out.log)
    assert log.complete
    assert log.frame_count == out.metrics["frames_tx"] + out.metrics["frames_rx"]


OEM_MAP = ROOT / "dbc" / "examples" / "oem_sbw" / "map.yaml"


@pytest.mark.parametrize("controller", ["ladrc", pytest.param("pi", marks=pytest.mark.slow),
                                        pytest.param("pid", marks=pytest.mark.slow)])
def test_main_plan_passes_on_the_example_oem_contract(tmp_path, controller):
    """The main plan as shipped on dbc/examples/oem_sbw (a CAN FD tick, Motorola and multiplexed
    messages, a 29-bit ID; P05, P01, a counter, none): its steer_angle is the OEM's VDM_SteerAngle.
    The log holds the FD and 29-bit frames as they went."""
    from hil.contract import load_contract
    from hil.logs import open_log
    from hil.plans import vocabulary

    oem = load_contract(map_path=OEM_MAP)
    plan = load_plan(ROOT / "test_plans" / "return_to_center.yaml", vocabulary(oem))
    (out,) = run_plan(plan, RunOptions(log_dir=tmp_path, controller=controller), contract=oem).runs
    assert out.verdict == "pass", [r for r in out.results if not r.passed]
    assert out.metrics["e2e_errors"] == 0 and out.metrics["u_dc_max"] < 13.6
    peak = next(r.value for r in out.results if r.name.startswith("max(steer_angle)"))
    assert abs(peak * 10 - round(peak * 10)) < 1e-6  # as VDM_SteerAngle has it on the bus: 0.1 deg steps
    frames = open_log(out.log).frames()
    assert len(frames) == out.metrics["frames_tx"] + out.metrics["frames_rx"]
    flags = {(r["id"], r["is_extended"], r["is_fd"], r["dlc"]) for r in frames}
    assert (0x1A0, False, True, 16) in flags and (0x18FF1A10, True, False, 8) in flags
    assert {r["id"] for r in frames} == {0x1A0, 0x1A4, 0x1B2, 0x1C6, 0x1F0, 0x18FF1A10}  # not 0x3E0


def test_default_signal_names_stand_for_their_quantity_on_another_contract():
    """SteerAngle (dbc/sbw_hil.dbc) is the steering angle on any contract: the main plan's
    `{max: SteerAngle}` runs on the OEM matrix, whose angle signal is VDM_SteerAngle."""
    from hil.contract import load_contract
    from hil.plans import vocabulary
    from hil.plans._plan import default_signal_aliases

    oem = load_contract(map_path=OEM_MAP)
    vocab = vocabulary(oem)
    aliases = default_signal_aliases(oem)
    assert aliases["SteerAngle"] == ("steer_angle", 1.0) and "VDM_SteerAngle" in vocab.signals
    assert vocab.signals["SteerAngle"] == vocab.signals["steer_angle"]
    assert vocab.sensors["SteerAngle"] == "steer_angle" and vocab.roles["EcuCommand"] == "SBW_ActuatorCmd"
    assert default_signal_aliases(load_contract()) == {}  # the default contract has its own names


def test_hands_off_plan_passes_for_every_controller():
    """A release raises DriverHandsOff; the ECU's active return regenerates (test_plans/hands_off_return.yaml)."""
    res = run_plan(load_plan(ROOT / "test_plans" / "hands_off_return.yaml"), RunOptions(log_dir=None))
    assert [o.controller for o in res.runs] == ["ladrc", "pi", "dissipation"]
    for out in res.runs:
        assert out.verdict == "pass", (out.controller, [r for r in out.results if not r.passed])


def test_plans_that_must_fail_do_fail():
    for f in sorted(MUST_FAIL.glob("*.yaml")):
        res = run_plan(load_plan(f), RunOptions(log_dir=None))
        assert res.runs and all(o.verdict == "fail" for o in res.runs), f
        assert any(not r.passed for o in res.runs for r in o.results)


def test_comparisons_between_controllers_of_one_plan(tmp_path):
    p = write_plan(tmp_path, "cmp", controllers="[ladrc, dissipation]", assertions=textwrap.indent(textwrap.dedent("""\
        - {compare: u_dc_max, controller: ladrc, at_most: dissipation}
        - {compare: E_R, controller: ladrc, at_most: dissipation}
        - {compare: u_dc_max, controller: dissipation, below: ladrc}
        """), "  "))
    res = run_plan(load_plan(p), RunOptions(log_dir=None))
    by = {o.controller: o for o in res.runs}
    assert by["ladrc"].verdict == "pass"
    assert by["dissipation"].verdict == "fail"  # its own comparison claims the impossible


@pytest.mark.slow
def test_pytest_plugin_collects_a_plans_folder(tmp_path):
    plans = tmp_path / "test_plans"
    write_plan(plans, "twin", controllers="[ladrc, pi]")
    write_plan(plans, "broken_limit", assertions="  - {max: u_dc_max, below: 11 V}")
    r = subprocess.run([sys.executable, "-m", "pytest", str(plans), "-p", "no:cacheprovider", "--hil-no-log",
                        "-o", "addopts=", "--junitxml", str(tmp_path / "j.xml")],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert "1 failed, 2 passed" in r.stdout, r.stdout + r.stderr
    assert "max(u_dc_max) < 11 V" in r.stdout  # the failure shows the verdict table
    cases = ET.parse(tmp_path / "j.xml").getroot().iter("testcase")
    assert sorted(c.get("name") for c in cases) == ["ladrc", "ladrc", "pi"]


def test_external_controller_on_the_bus(tmp_path, contract, virtual_bus):
    p = write_plan(tmp_path, "ext", controllers="external", channel=virtual_bus.channel)
    plan = load_plan(p)
    stop = threading.Event()
    bus = virtual_bus()
    ecu = EcuNode(bus, contract, make_controller("ladrc", plan.plant.params, T=plan.control_period))
    th = threading.Thread(target=ecu.run, kwargs={"stop_event": stop}, daemon=True)
    th.start()
    try:
        res = run_plan(plan, RunOptions(log_dir=None))
    finally:
        stop.set()
        th.join(5)
    (out,) = res.runs
    assert out.controller == "external" and out.verdict == "pass", out.results
    assert out.metrics["cmd_timeouts"] == 0


@pytest.mark.slow
def test_external_controller_absent_is_a_clear_error(tmp_path):
    p = write_plan(tmp_path, "nobody", controllers="external", channel=f"empty-{os.getpid()}")
    with pytest.raises(RunError, match="no EcuCommand answered PlantFast on virtual"):
        run_plan(load_plan(p), RunOptions(log_dir=None, alive_timeout_s=0.3))
    r = hil("run", str(p), "--no-log")
    assert r.returncode == 2 and "external" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_fault_plans_pass_and_log_their_faults(tmp_path):
    from hil.logs import open_log

    for f in sorted((ROOT / "test_plans" / "faults").glob("*.yaml")):
        res = run_plan(load_plan(f), RunOptions(log_dir=tmp_path))
        (out,) = res.runs
        assert out.verdict == "pass", (f.name, [r for r in out.results if not r.passed])
        kinds = [e["kind"] for e in open_log(out.log).events()]
        assert "fault_start" in kinds and "verdict" in kinds, f.name


def test_back_to_back_timed_faults_restore_in_order(tmp_path, monkeypatch):
    """A fault that starts as another ends sees the value the first one restored, and puts that
    back at its own end (ends are applied before starts within a period)."""
    from plant_rt.plant import Plant

    calls = []
    orig = Plant.set_load

    def set_load(self, P_L):
        calls.append((round(self.t, 4), P_L))
        return orig(self, P_L)

    monkeypatch.setattr(Plant, "set_load", set_load)
    p = tmp_path / "loads.yaml"
    p.write_text(SHORT.format(name="loads", controllers="ladrc", channel=f"loads-{os.getpid()}",
                              assertions="  - {max: u_dc_max, below: 13.6 V}")
                 + "faults:\n"
                   "  - {at: 0.1 s, duration: 0.1 s, kind: load_step, value: 50 W}\n"
                   "  - {at: 0.2 s, duration: 0.1 s, kind: load_step, value: 80 W}\n")
    run_plan(load_plan(p), RunOptions(log_dir=None))
    assert calls == [(0.1, 50.0), (0.2, 20.0), (0.2, 80.0), (0.3, 20.0)]


def test_realtime_plan_uses_its_pacing_options_and_logs_frames_on_the_run_clock(tmp_path):
    """pacing: {mode: realtime, catch_up, spin_tail, cpu} reaches the plant's pacer and the
    realtime setup (reported in the log, granted or not); frame times are seconds since the start."""
    from hil.logs import open_log

    p = tmp_path / "rt.yaml"
    text = SHORT.format(name="rt", controllers="ladrc", channel=f"rt-{os.getpid()}",
                        assertions="  - {metric: ledger_residual_rel, below: 0.1 %}")
    text = text.replace("duration: 1.2 s", "duration: 1.2 s\npacing: {mode: realtime, catch_up: burst, "
                                           "spin_tail: 50 us, cpu: 0}")
    p.write_text(text)
    before = os.sched_getaffinity(0)
    res = run_plan(load_plan(p), RunOptions(log_dir=tmp_path))
    assert os.sched_getaffinity(0) == before  # the pinning lasts for the run only
    (out,) = res.runs
    assert out.error is None and out.sim_time_s == pytest.approx(1.2, abs=0.01)
    log = open_log(out.log)
    setup = [e for e in log.events() if e["kind"] == "realtime_setup"]
    assert len(setup) == 1 and "affinity" in setup[0]["detail"]
    ts = log.frames()["timestamp"]
    # wall-clock run time, not an epoch offset: within the run (generous for a loaded host)
    assert len(ts) > 1000 and ts.min() >= -0.01 and ts.max() < 120.0
    assert log.pacing()[-1]["catch_up"] == "burst"
