"""Physics of plant_rt checked against independent results (closed forms, fine integrations)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.controllers.steering import SteeringServo, SteeringServoParams
from hil.driver import Manoeuvre, run_manoeuvre
from plant_rt import model as M
from plant_rt.params import ParamError, PlantParams, apply_overrides, base_speed, parameter_names
from plant_rt.plant import Plant
from plant_rt.sensors import SensorModel


def servo_for(p: PlantParams) -> SteeringServo:
    return SteeringServo(SteeringServoParams(
        J=p.steering.J_eq + p.steering.kappa**2 * p.pmsm.J_m, kappa=p.steering.kappa,
        K_t=p.pmsm.K_t, I_max=p.pmsm.I_max))


def hold_angle(plant: Plant, delta: float, seconds: float) -> None:
    s = servo_for(plant.params)
    kappa = plant.params.steering.kappa
    for _ in range(int(seconds * 1000)):
        plant.command_current(s.step(delta, plant.delta_f, plant.omega_m / kappa, 1e-3))
        plant.advance(10)


@pytest.mark.parametrize("v_kmh", [20.0, 40.0, 60.0])
def test_bicycle_steady_state_yaw_gain(v_kmh):
    p = PlantParams()
    v = v_kmh / 3.6
    veh = p.vehicle
    L = veh.l_f + veh.l_r
    K = veh.m / L**2 * (veh.l_r / veh.C_f - veh.l_f / veh.C_r)  # understeer gradient, s^2/m^2
    expected = v / (L * (1.0 + K * v * v))
    plant = Plant(p)
    plant.set_vehicle_speed(v)
    hold_angle(plant, math.radians(2.0), 6.0)
    gain = plant.x[M.X_R] / plant.x[M.X_DELTA]
    assert gain == pytest.approx(expected, rel=2e-3)


def test_eq5_is_the_steady_state_of_the_small_slip_form():
    base = PlantParams()
    v = 30 / 3.6
    out = {}
    for dyn in (True, False):
        p = apply_overrides(base, {"sat.dynamic": dyn})
        plant = Plant(p)
        plant.set_vehicle_speed(v)
        hold_angle(plant, math.radians(3.0), 6.0)
        out[dyn] = plant.aux[M.A_MZV] / plant.x[M.X_DELTA]
    assert out[True] == pytest.approx(out[False], rel=2e-3)


def test_locked_rotor_q_current_step_time_constant_and_torque():
    # R_on = 0: the inverter's on-resistance is in series with R_s and would shorten the constant
    p = apply_overrides(PlantParams(), {"steering.J_eq": 1e12, "sensors.enabled": False, "inverter.R_on": 0.0})
    plant = Plant(p)
    u_q = 1.0
    plant.command_voltage(0.0, u_q)
    tau = p.pmsm.L_q / p.pmsm.R_s
    assert tau == pytest.approx(7.5e-3)
    n = int(round(tau / p.dt))
    plant.advance(n)
    i_final = u_q / p.pmsm.R_s
    assert plant.i_q == pytest.approx(i_final * (1 - math.exp(-1.0)), rel=2e-3)
    plant.advance(20 * n)
    assert plant.i_q == pytest.approx(i_final, rel=1e-4)
    assert plant.aux[M.A_TE] == pytest.approx(p.pmsm.K_t * plant.i_q, rel=1e-9)
    assert p.pmsm.K_t == pytest.approx(0.22, abs=0.001)  # Table 3 from 1.5*P_n*psi_f with P_n = 4


def _chopper_only(u0: float) -> Plant:
    p = apply_overrides(PlantParams(), {"bus.source": "none", "bus.u_dc0": u0, "bus.P_L": 0.0})
    plant = Plant(p)
    plant.gates_off()
    plant.set_load(0.0)
    return plant


@pytest.mark.parametrize("u0", [13.0, 13.6, 13.75, 14.5])
def test_chopper_duty_matches_eq17(u0):
    plant = _chopper_only(u0)
    plant.advance(1)
    b = plant.params.bus
    expected = 0.0 if u0 <= b.U_br else min(max(b.K_br * (u0 - b.U_br), 0.0), 1.0)
    assert plant.aux[M.A_DUTY] == pytest.approx(expected, abs=1e-12)


@pytest.mark.slow
def test_braking_energy_matches_eq19_integrated_independently():
    u0 = 15.0
    plant = _chopper_only(u0)
    b = plant.params.bus
    plant.advance(2000)  # 0.2 s
    # independent: fine explicit integration of C du/dt = -D(u) u / R_L and E_R = int u^2 D / R_L
    u, E, h = u0, 0.0, 1e-7
    for _ in range(int(0.2 / h)):
        D = 0.0 if u <= b.U_br else min(max(b.K_br * (u - b.U_br), 0.0), 1.0)
        P = u * u * D / b.R_L
        E += P * h
        u -= P / (b.C_dc * u) * h
    L = plant.ledger()
    assert L.E_R == pytest.approx(E, rel=2e-3)
    assert L.E_R == pytest.approx(-L.dE_C, rel=1e-6)  # everything left the capacitor through R_L
    assert plant.u_dc == pytest.approx(u, abs=0.01)


@pytest.mark.parametrize("v_kmh", [10.0, 20.0, 30.0])
@pytest.mark.parametrize("mode", ["rate", "free"])
def test_ledger_closes_over_release_and_return(v_kmh, mode):
    res = run_manoeuvre(Manoeuvre(v_kmh=v_kmh, return_mode=mode, t_return=0.6))
    L = res.ledger_return
    assert L.E_SAT_ava > 0.1  # a real manoeuvre, not an empty window
    assert abs(L.residual) < 1e-3 * L.E_SAT_ava
    R = res.ledger_run
    assert abs(R.residual) < 1e-3 * R.E_SAT_ava


def test_table1_stages_and_quadrants_on_a_scripted_manoeuvre():
    # steer left, hold, return braking on a ramp at 30 km/h, then an assisted return at 5 km/h
    res = run_manoeuvre(Manoeuvre(v_kmh=30.0, delta_deg=8.0, t_start=0.2, t_steer=0.8, t_hold=2.5,
                                  return_mode="rate", t_return=0.6, t_after=0.5))
    tr, man = res.trace, res.manoeuvre
    t = tr["t"]

    def dominant(lo, hi, key):
        sel = (t > lo) & (t < hi)
        vals, counts = np.unique(tr[key][sel], return_counts=True)
        return int(vals[np.argmax(counts)])

    steer = (man.t_start + 0.2, man.t_start + man.t_steer - 0.1)
    hold = (man.t_release - 0.5, man.t_release - 0.05)
    ret = (man.t_release + 0.15, man.t_release + man.t_return - 0.1)
    assert dominant(*steer, "stage") == 1 and dominant(*steer, "quadrant") == 1  # I, motoring QI
    assert dominant(*hold, "stage") == 4  # holding against the SAT
    assert dominant(*ret, "stage") == 3  # return-to-center regeneration
    assert dominant(*ret, "quadrant") == 4 and dominant(*ret, "regen") == 1  # omega < 0, T_e > 0: QIV
    sel = (t > ret[0]) & (t < ret[1])
    assert np.all((tr["T_e"][sel] * tr["omega_m"][sel] < 0) == (tr["regen"][sel] > 0.5))

    low = run_manoeuvre(Manoeuvre(v_kmh=5.0, delta_deg=8.0, t_steer=0.8, t_hold=0.5, return_mode="rate",
                                  t_return=0.5, t_after=0.3))
    tr = low.trace
    sel = (tr["t"] > low.manoeuvre.t_release + 0.1) & (tr["t"] < low.manoeuvre.t_release + 0.4)
    vals, counts = np.unique(tr["stage"][sel], return_counts=True)
    assert int(vals[np.argmax(counts)]) == 4  # SAT too weak at 5 km/h: assisted return, motoring
    q = tr["quadrant"][sel]
    assert np.mean(q == 3) > 0.5  # omega < 0 and T_e < 0: QIII motoring


def test_compiled_kernel_matches_plain_python():
    p = PlantParams()
    plants = [Plant(p, jit=True), Plant(p, jit=False)]
    for pl in plants:
        pl.reset(math.radians(6.0))
        pl.set_vehicle_speed(8.0)
    schedule = [("current", 4.0), ("voltage", 2.5), ("off", 0.0), ("current", -3.0)]
    for mode, val in schedule:
        for pl in plants:
            if mode == "current":
                pl.command_current(val)
            elif mode == "voltage":
                pl.command_voltage(-0.3, val)
            else:
                pl.gates_off()
            pl.advance(150)
    a, b = plants
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.lg, b.lg, rtol=1e-9, atol=1e-12)


def test_stiff_battery_stays_stable_and_absorbs():
    # R_int*C_dc = 4.7 us, twenty times below the step: an explicit update would blow up
    p = apply_overrides(PlantParams(), {"bus.source": "battery", "bus.R_src": 1e-3, "bus.I_chg_max": 1e3,
                                        "bus.u_dc0": 13.0, "bus.P_L": 0.0})
    plant = Plant(p)
    plant.set_load(0.0)
    plant.gates_off()
    plant.advance(100)
    assert abs(plant.u_dc - p.bus.U_src) < 1e-6
    L = plant.ledger()
    assert L.E_bat == pytest.approx(-L.dE_C, rel=1e-9)
    assert abs(L.residual) < 1e-9


def test_bench_supply_cannot_sink():
    p = apply_overrides(PlantParams(), {"bus.u_dc0": 13.0, "bus.P_L": 0.0})
    plant = Plant(p)
    plant.set_load(0.0)
    plant.gates_off()
    plant.advance(1000)
    assert plant.u_dc == pytest.approx(13.0, abs=1e-9)  # nothing drains the bus: the supply only sources
    assert plant.ledger().E_bat == 0.0


def test_beyond_base_speed_field_weakening_and_diode_conduction():
    p = PlantParams()
    assert base_speed(p) == pytest.approx(47.2, abs=0.1)
    # free return at 30 km/h overspeeds: the drive weakens the field (i_d < 0) to keep control
    res = run_manoeuvre(Manoeuvre(v_kmh=30.0, return_mode="free"))
    assert res.figures["omega_m_peak_return"] > base_speed(p)
    assert res.trace["i_d"].min() < -1.0
    # with the gates off instead, the bridge rectifies: the bus is pumped above U_br, the chopper engages
    p0 = apply_overrides(p, {"bus.P_L": 0.0})
    plant = Plant(p0)
    plant.set_load(0.0)
    plant.set_vehicle_speed(30 / 3.6)
    hold_angle(plant, math.radians(9.0), 2.5)
    snap = plant.snapshot()
    plant.gates_off()
    diode = 0
    u_max = 0.0
    for _ in range(1000):
        plant.reset_period_extrema()
        plant.advance(10)
        diode += int(plant.aux[M.A_DIODE])
        u_max = max(u_max, plant.aux[M.A_UDC_MAX])
    L = plant.ledger(since=snap)
    assert diode > 0 and u_max > p.bus.U_br and L.E_R > 0
    assert abs(L.residual) < 1e-3 * L.E_SAT_ava


def test_sensors_seeded_noise_and_switch():
    p = PlantParams()
    plant = Plant(p)
    a = [SensorModel(p, seed=7).sample(plant.x, plant.p, plant.u).copy() for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])
    s = SensorModel(p, seed=7)
    xs = np.array([s.sample(plant.x, plant.p, plant.u)[0] for _ in range(3000)])
    assert 0.005 < xs.std() < 0.03  # 0.05 V taken as 3 sigma, then 0.01 V quantisation
    assert np.all(np.abs(xs - 12.0) <= 0.06)
    off = SensorModel(apply_overrides(p, {"sensors.enabled": False}), seed=7)
    assert off.sample(plant.x, plant.p, plant.u)[0] == pytest.approx(12.0)


def test_parameter_overrides_validate_by_name():
    p = PlantParams()
    assert "bus.C_dc" in parameter_names(p)
    q = apply_overrides(p, {"bus.C_dc": 2200e-6, "pmsm.P_n": 4})
    assert q.bus.C_dc == 2200e-6 and p.bus.C_dc == 4700e-6
    with pytest.raises(ParamError, match="did you mean 'bus.C_dc'"):
        apply_overrides(p, {"bus.C_cd": 1e-3})
    with pytest.raises(ParamError, match="bus.C_dc must be > 0"):
        apply_overrides(p, {"bus.C_dc": -1.0})
    with pytest.raises(ParamError, match="expected a finite number"):
        apply_overrides(p, {"bus.R_L": "ten"})
    with pytest.raises(ParamError, match="did you mean 'battery'"):
        apply_overrides(p, {"bus.source": "batery"})


def test_capacitance_change_keeps_the_ledger_closed_in_any_window():
    p = PlantParams()
    plant = Plant(p)
    plant.set_vehicle_speed(30 / 3.6)
    hold_angle(plant, math.radians(6.0), 1.0)
    snap = plant.snapshot()
    plant.set_capacitance(1000e-6)
    plant.gates_off()
    plant.advance(5000)
    for L in (plant.ledger(), plant.ledger(since=snap)):
        assert abs(L.residual) < 1e-3 * L.E_SAT_ava


def test_ledger_closes_when_the_plant_starts_beyond_the_end_stop():
    """reset() books the end-stop spring's energy like the kernel does (it once left it out:
    a plant started at 40 deg showed a residual of the whole spring energy after one step)."""
    pl = Plant(PlantParams())
    pl.reset(math.radians(40.0))
    pl.set_vehicle_speed(8.0)
    pl.command_current(0.0)
    pl.advance(200)
    led = pl.ledger()
    # what is left is integration error of the stiff end-stop spring (0.013 %); without the
    # spring's energy in reset() it was 17 % (76 J of 444 J)
    assert abs(led.residual_rel) < 1e-3
