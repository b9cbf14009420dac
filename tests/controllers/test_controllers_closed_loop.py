"""Reference controllers closed around plant_rt.Plant in process: no CAN, but what CAN imposes.

The harness gives the controller only what the DBC carries (scaled as dbc/sbw_hil.dbc scales it:
u_dc 0.01 V, i 0.02 A, omega_m 0.1 rad/s every 1 ms; angles 0.05 deg and speed every 10 ms, held
in between), with Table 3's sensor accuracies as seeded Gaussian noise (accuracy = 3 sigma), and
applies each command one period after the frame it answers, quantised to the EcuCommand scale.

Scenario: the return-to-center of the paper's manoeuvre (9 deg road wheel, 180 deg at the
steering wheel) at 30 km/h on the bench supply that cannot sink, with the 20 W LV load.  The
return ramp is 0.35 s: with kappa = 100 the 0.4 s ramp of the brief recovers at most ~23 W, and
under the steering loop alone the bus then peaks at 13.35 V, below the chopper; at 0.35 s it does
not (test_scenario_overloads_the_bus checks that the scenario is what it is meant to be).

Run as a script to print the table quoted in docs/controllers.md:
    python tests/controllers/test_controllers_closed_loop.py
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from hil.controllers import Command, Measurement, make_controller, parameter_names
from hil.controllers.base import STATE_DERATING, STATE_FAULT, STATE_INIT, STATE_REGEN, STATE_RUN
from hil.contract import load_contract
from plant_rt.params import PlantParams
from plant_rt.plant import Plant
from hil.driver import Manoeuvre

T = 1e-3
N_SLOW = 10  # PlantSlow every 10 ms
SCENARIO = Manoeuvre(v_kmh=30.0, delta_deg=9.0, t_return=0.35, t_after=0.6)
HARSH = Manoeuvre(v_kmh=40.0, delta_deg=9.0, t_return=0.4, t_after=0.6)


@functools.lru_cache(maxsize=1)
def _scales() -> dict[str, float]:
    c = load_contract()
    f, s, cmd = c.message("PlantFast"), c.message("PlantSlow"), c.message("EcuCommand")
    return {
        "u_dc": f.signal("BusVoltage").scale, "i": f.signal("CurrentQ").scale,
        "omega": f.signal("MotorSpeed").scale, "deg": s.signal("SteerAngle").scale,
        "kmh": s.signal("VehicleSpeed").scale, "u_cmd": cmd.signal("VoltageQRef").scale,
    }


def _q(x: float, step: float) -> float:
    return round(x / step) * step


@dataclass
class Run:
    trace: dict[str, np.ndarray]
    ledger: object  # plant_rt.plant.Ledger of the window from release to the end
    man: Manoeuvre

    def after(self) -> np.ndarray:
        return self.trace["t"] >= self.man.t_release

    @property
    def u_dc_peak(self) -> float:
        return float(self.trace["u_dc_max"].max())

    @property
    def t_return(self) -> float:
        """Release to |delta_f| <= 10 % of its value at release."""
        tr, a = self.trace, self.after()
        d0 = abs(tr["delta_f"][a][0])
        hit = a & (np.abs(tr["delta_f"]) <= 0.1 * d0)
        return float(tr["t"][hit][0] - self.man.t_release)


FIELDS = ("t", "u_dc", "u_dc_max", "i_q", "i_d", "omega_m", "delta_f", "delta_cmd", "P_rec", "duty",
          "i_steer", "state", "derating", "z3", "z_u", "u_q", "u_d")


def simulate(name: str, man: Manoeuvre = SCENARIO, *, seed: int = 1, delay: int = 1, noise: bool = True,
             params: PlantParams | None = None, **overrides) -> Run:
    p = params or PlantParams()
    q = _scales()
    plant = Plant(p)
    ctrl = make_controller(name, p, T, **overrides)
    rng = np.random.default_rng(seed)
    s = p.sensors
    sigma = np.array([s.du_dc, s.di_q, s.di_q, s.domega_m, s.ddelta_deg]) / 3.0 * (1.0 if noise else 0.0)
    n_sub = round(T / p.dt)
    plant.set_vehicle_speed(man.v_kmh / 3.6)
    n = round(man.duration / T)
    pending = [Command(1)] * delay  # lockstep: a command acts one period after its frame
    tr = {k: np.zeros(n) for k in FIELDS}
    snap = None
    slow = (0.0, 0.0, 0.0)
    for k in range(n):
        t = k * T
        if t >= man.t_release and snap is None:
            snap = plant.snapshot()
        ref, _ = man.delta_ref(t)
        e = rng.standard_normal(5) * sigma
        if k % N_SLOW == 0:
            slow = (math.radians(_q(math.degrees(plant.delta_f) + e[4], q["deg"])),
                    math.radians(_q(math.degrees(ref), q["deg"])), _q(man.v_kmh, q["kmh"]) / 3.6)
        m = Measurement(t=t, u_dc=_q(plant.u_dc + e[0], q["u_dc"]), i_q=_q(plant.i_q + e[1], q["i"]),
                        i_d=_q(plant.i_d + e[2], q["i"]), omega_m=_q(plant.omega_m + e[3], q["omega"]),
                        delta_f=slow[0], delta_cmd=slow[1], v=slow[2])
        c = ctrl.step(m)
        pending.append(Command(c.mode, _q(c.u_d, q["u_cmd"]), _q(c.u_q, q["u_cmd"]), _q(c.i_q, q["i"])))
        a = pending.pop(0)
        if a.mode == 1:
            plant.command_voltage(a.u_d, a.u_q)
        elif a.mode == 2:
            plant.command_current(a.i_q)
        else:
            plant.gates_off()
        plant.reset_period_extrema()
        plant.advance(n_sub)
        x, st = plant.truth(), ctrl.status()
        for key, val in (("t", x["t"]), ("u_dc", x["u_dc"]), ("u_dc_max", x["u_dc_max"]), ("i_q", x["i_q"]),
                         ("i_d", x["i_d"]), ("omega_m", x["omega_m"]), ("delta_f", x["delta_f"]),
                         ("delta_cmd", ref), ("P_rec", x["P_rec"]), ("duty", x["duty"]),
                         ("i_steer", ctrl.i_steer), ("state", st.state), ("derating", st.derating),
                         ("z3", st.leso_disturbance), ("z_u", st.leso_u_dc), ("u_q", a.u_q), ("u_d", a.u_d)):
            tr[key][k] = val
    return Run(tr, plant.ledger(since=snap), man)


@functools.lru_cache(maxsize=None)
def run(name: str, man: Manoeuvre = SCENARIO, seed: int = 1, delay: int = 1) -> Run:
    return simulate(name, man, seed=seed, delay=delay)


NAMES = ("ladrc", "pi", "pid", "dissipation")


# ---------------------------------------------------------------------------------- scenario
def test_scenario_overloads_the_bus():
    """The steering loop alone recovers more than source and load absorb: the chopper engages."""
    r = run("dissipation")
    p = PlantParams()
    assert r.trace["P_rec"][r.after()].max() > p.bus.P_L + 2.0  # > 20 W LV load, bench cannot sink
    assert r.u_dc_peak > p.bus.U_br
    assert r.ledger.E_R > 0.0
    assert r.trace["duty"].max() > 0.0


def test_ladrc_keeps_the_bus_below_the_chopper():
    r = run("ladrc")
    assert r.u_dc_peak < PlantParams().bus.U_br - 0.5  # 13.6 V, with margin
    assert r.ledger.E_R == 0.0
    assert r.trace["duty"].max() == 0.0


def test_ladrc_peak_is_below_pi_and_pid():
    assert run("ladrc").u_dc_peak < run("pi").u_dc_peak - 0.1
    assert run("ladrc").u_dc_peak < run("pid").u_dc_peak - 0.1


@pytest.mark.parametrize("seed", [2, 3])
def test_ladrc_result_does_not_hang_on_one_noise_draw(seed):
    lad, pi_ = run("ladrc", seed=seed), run("pi", seed=seed)
    assert lad.ledger.E_R == 0.0 and lad.u_dc_peak < 13.1
    assert lad.u_dc_peak < pi_.u_dc_peak


def test_harsher_return_40_kmh():
    """Four times the dissipated energy under the steering loop alone; the LADRC still avoids the chopper."""
    assert run("dissipation", HARSH).ledger.E_R > 1.0
    r = run("ladrc", HARSH)
    assert r.ledger.E_R == 0.0 and r.u_dc_peak < 13.3
    assert r.u_dc_peak < run("pi", HARSH).u_dc_peak


@pytest.mark.parametrize("name", NAMES)
def test_ledger_closes(name):
    L = run(name).ledger
    assert L.E_SAT_ava > 1.0
    assert abs(L.residual) < 1e-3 * L.E_SAT_ava


@pytest.mark.parametrize("name", NAMES)
def test_return_follows_the_command(name):
    """The bus loop does not let the wheel run away: return time and speed as under the steering loop."""
    r, ref = run(name), run("dissipation")
    assert abs(r.t_return - ref.t_return) < 0.01
    assert r.t_return == pytest.approx(SCENARIO.t_return, abs=0.05)
    w = np.abs(r.trace["omega_m"][r.after()]).max()
    assert w < 1.15 * np.abs(ref.trace["omega_m"][ref.after()]).max()


def test_recovered_energy_is_kept_not_burnt():
    """E_rec_gross under the LADRC is within 10 % of the steering loop alone, and it keeps all of it."""
    lad, dis = run("ladrc").ledger, run("dissipation").ledger
    assert lad.E_rec_gross > 0.9 * dis.E_rec_gross
    assert lad.E_rec_net == lad.E_rec_gross  # nothing in the resistor
    assert dis.E_rec_net < dis.E_rec_gross


# ---------------------------------------------------------------------------------- steering
@pytest.mark.parametrize("name", NAMES)
def test_steering_loop_tracks_the_angle_outside_regeneration(name):
    r = run(name)
    t, e = r.trace["t"], np.degrees(r.trace["delta_f"] - r.trace["delta_cmd"])
    m = r.man
    steer = (t > m.t_start) & (t < m.t_start + m.t_steer)
    hold = (t > m.t_start + m.t_steer + 0.3) & (t < m.t_release)
    assert np.abs(e[steer]).max() < 0.8  # a ramp of 9 deg/s against a SAT rising to ~130 N m
    assert np.abs(e[hold]).max() < 0.25  # Table 3 angle accuracy +-0.1 deg, 0.05 deg DBC step
    assert abs(e[hold].mean()) < 0.1
    assert (r.trace["state"][t < m.t_release] < STATE_REGEN).all()


def test_bus_loop_leaves_the_q_axis_alone_outside_stage_III():
    """Until the first regenerative period the LADRC's commands are the steering loop's, bit for bit."""
    lad, dis = run("ladrc"), run("dissipation")
    first = np.argmax(lad.trace["state"] >= STATE_REGEN)
    assert first > 0 and lad.trace["t"][first] > SCENARIO.t_release
    assert np.array_equal(lad.trace["u_q"][:first], dis.trace["u_q"][:first])
    assert np.array_equal(lad.trace["u_d"][:first], dis.trace["u_d"][:first])


# ---------------------------------------------------------------------------------- status
def test_status_reports_stage_and_observer():
    r = run("ladrc")
    st, a = r.trace["state"], r.after()
    assert set(np.unique(st)) <= {STATE_RUN, STATE_REGEN, STATE_DERATING}
    assert (st[a] >= STATE_REGEN).sum() * T > 0.1  # regeneration is seen and owned
    assert (st[~a] == STATE_RUN).all()
    assert (st == STATE_DERATING).any()  # else the next line checks nothing
    assert (r.trace["derating"][st == STATE_DERATING] == 1).all()
    # sqrt(z1) follows the bus within a few sensor steps; z3 is finite and moves in regeneration
    assert np.abs(r.trace["z_u"] - r.trace["u_dc"]).max() < 0.15
    assert np.isfinite(r.trace["z3"]).all()
    rms = lambda x: float(np.sqrt(np.mean(x * x)))  # noqa: E731
    # sensor noise alone (+-0.05 V through beta_3) gives ~3e4 V^2/s^2 rms at rest
    assert rms(r.trace["z3"][st >= STATE_REGEN]) > 4 * rms(r.trace["z3"][r.trace["t"] < 0.15])


def test_fault_on_implausible_measurement_latches_gates_off():
    c = make_controller("ladrc")
    assert c.status().state == STATE_INIT
    ok = Measurement(0.0, 12.0, 0.0, 0.0, 0.0, 0.0, 0.0, 8.0)
    assert c.step(ok).mode == 1 and c.status().state == STATE_RUN
    bad = Measurement(0.001, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0, 8.0)
    assert c.step(bad).mode == 0 and c.status().state == STATE_FAULT
    assert c.step(ok).mode == 0  # latched
    c.reset()
    assert c.status().state == STATE_INIT and c.step(ok).mode == 1
    assert make_controller("pi").step(Measurement(0.0, 25.0, 0.0, 0.0, 0.0, 0.0, 0.0, 8.0)).mode == 0


# ---------------------------------------------------------------------------------- current loop
def _current_step(delay: int, **overrides) -> tuple[np.ndarray, np.ndarray]:
    """A 1 deg angle step at walking pace: the servo's i_q* jumps, the dq loop follows it."""
    p = PlantParams()
    plant = Plant(p)
    plant.set_vehicle_speed(0.5)
    c = make_controller("dissipation", p, T, delay=delay, **overrides)
    q = _scales()
    pending = [Command(1)] * delay
    i_ref, i_q = [], []
    for k in range(100):
        t = k * T
        cmd = math.radians(1.0) if t >= 0.02 else 0.0
        m = Measurement(t, _q(plant.u_dc, q["u_dc"]), _q(plant.i_q, q["i"]), _q(plant.i_d, q["i"]),
                        _q(plant.omega_m, q["omega"]), plant.delta_f, cmd, 0.5)
        pending.append(c.step(m))
        a = pending.pop(0)
        plant.command_voltage(a.u_d, a.u_q)
        plant.advance(round(T / p.dt))
        i_ref.append(c.i_steer)
        i_q.append(plant.i_q)
    return np.array(i_ref), np.array(i_q)


def _well_damped(i_ref: np.ndarray, i_q: np.ndarray) -> bool:
    after = slice(30, 100)  # 10 ms after the step on
    err = i_q[after] - i_ref[after]
    big = np.abs(i_ref).max()
    no_ringing = np.abs(np.diff(i_q[after])).max() < 0.1 * big
    return bool(np.abs(err).max() < 0.25 * big and i_q.max() < 1.2 * big and no_ringing)


@pytest.mark.parametrize("delay", [0, 1])
def test_current_loop_is_well_damped_with_the_lockstep_delay(delay):
    i_ref, i_q = _current_step(delay)
    assert np.abs(i_ref).max() > 1.0  # the step really asks for current
    assert _well_damped(i_ref, i_q)
    assert np.abs(i_q[25] - i_ref[25]) < 0.3 * np.abs(i_ref[25])  # there within ~5 ms


def test_current_loop_check_can_fail():
    """The same criterion rejects a current loop tuned too fast for the delay (omega_ci T = 1.2)."""
    assert not _well_damped(*_current_step(1, omega_ci=1200.0))


def test_controller_assuming_a_delay_the_bus_does_not_have_still_holds_the_bus():
    r = simulate("ladrc", delay=0)  # lockstep without the extra period; controller assumes 1
    assert r.ledger.E_R == 0.0 and r.u_dc_peak < 13.0


# ---------------------------------------------------------------------------------- registry
def test_registry_names_and_errors():
    for name in NAMES:
        assert make_controller(name).name == name
    with pytest.raises(ValueError, match="did you mean 'ladrc'"):
        make_controller("ladcr")
    with pytest.raises(ValueError, match="'omega_oo'.*did you mean 'omega_o'"):
        make_controller("ladrc", omega_oo=400.0)
    with pytest.raises(ValueError, match="omega_c"):
        make_controller("ladrc", omega_c="fast")
    with pytest.raises(ValueError, match="U_loss"):
        make_controller("pi", U_loss=13.2)
    c = make_controller("ladrc", omega_o=300.0, omega_c=60.0)
    assert c.leso.omega_o == 300.0 and c.k_p == 3600.0
    assert "omega_o" in parameter_names("ladrc") and "omega_o" not in parameter_names("pi")
    assert make_controller("ladrc", PlantParams().with_overrides({"bus.C_dc": 2350e-6})).nom.C_dc == 2350e-6


def table() -> str:
    rows = [f"{'controller':<12} {'u_dc peak V':>11} {'E_R J':>8} {'E_rec_gross J':>13} {'E_rec_net J':>11} "
            f"{'t_return s':>10} {'E_SAT_ava J':>11} {'residual':>9}"]
    for man, label in ((SCENARIO, "30 km/h, 0.35 s return"), (HARSH, "40 km/h, 0.4 s return")):
        rows.append(f"-- {label}, 9 deg, bench supply, P_L 20 W, seed 1, one period of delay")
        for name in NAMES:
            r = run(name, man)
            L = r.ledger
            rows.append(f"{name:<12} {r.u_dc_peak:>11.3f} {L.E_R:>8.4f} {L.E_rec_gross:>13.3f} {L.E_rec_net:>11.3f} "
                        f"{r.t_return:>10.3f} {L.E_SAT_ava:>11.3f} {L.residual_rel:>9.1e}")
    return "\n".join(rows)


if __name__ == "__main__":
    print(table())


# ---------------------------------------------------------------------------------- hands off
@pytest.mark.parametrize("name", ["ladrc", "pi", "dissipation"])
def test_hands_off_returns_from_the_held_demand_at_return_rate(name):
    """DriverHandsOff: SteerAngleCmd (0 while released) is ignored; the reference starts at the
    demand the servo was holding and steps towards 0 by return_rate * T, then stays at 0."""
    rate = 0.4
    c = make_controller(name, return_rate=rate)
    d0 = math.radians(10.0)
    for k in range(300):  # hold 10 deg until the tracking filter has settled on it
        c.step(Measurement(k * T, 12.0, 0.0, 0.0, 0.0, d0, d0, 8.0))
    r_f = c.r_f
    refs = []
    for k in range(300, 800):
        c.step(Measurement(k * T, 12.0, 0.0, 0.0, 0.0, d0, 0.0, 8.0, True))
        refs.append(c.r_ret)
    refs = np.array(refs)
    assert refs[0] == r_f and abs(r_f - d0) < 1e-9  # bumpless: from the held demand
    n_ramp = int(d0 / (rate * T))  # periods to reach 0
    assert np.allclose(np.diff(refs[: n_ramp]), -rate * T, rtol=0, atol=1e-12)
    assert refs[n_ramp + 1 :].max() == 0.0 and refs.min() == 0.0
    # the servo acts on the return reference, not on the 0 rad step: 10 ms after the release the
    # reference is still 9.8 deg, so the steering current stays far below the hands-on one's
    c2 = make_controller(name, return_rate=rate)
    for k in range(300):
        c2.step(Measurement(k * T, 12.0, 0.0, 0.0, 0.0, d0, d0, 8.0))
    c3 = make_controller(name, return_rate=rate)
    for k in range(300):
        c3.step(Measurement(k * T, 12.0, 0.0, 0.0, 0.0, d0, d0, 8.0))
    for k in range(300, 310):
        c2.step(Measurement(k * T, 12.0, 0.0, 0.0, 0.0, d0, 0.0, 8.0, True))
        c3.step(Measurement(k * T, 12.0, 0.0, 0.0, 0.0, d0, 0.0, 8.0, False))
    assert abs(c2.i_steer) < 0.5 * abs(c3.i_steer)  # hands on: the 0 rad step is tracked hard
    # hands on again: SteerAngleCmd is the reference again
    c.step(Measurement(0.8, 12.0, 0.0, 0.0, 0.0, 0.0, d0, 8.0, False))
    assert not c.hands_off
    assert c.dr_f > 0  # the demand's rate filter now sees 10 deg again (hands off it would fall)


def test_return_rate_must_be_positive():
    with pytest.raises(ValueError, match="return_rate"):
        make_controller("ladrc", return_rate=0.0)
