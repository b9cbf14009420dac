"""The discrete LESO of hil.controllers.ladrc on plants whose truth is known exactly.

The reference plant is the extended system (32) itself: a double integrator x1'' = x3 + b0 u
with a known disturbance x3, advanced exactly over each period with the input held (ZOH), so any
estimation error is the observer's, not the plant simulation's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.controllers import make_controller
from hil.controllers.ladrc import (
    Leso,
    bandwidth_gains,
    check_sampling,
    control_action,
    controller_gains,
    discrete_gains,
    input_gain,
    sampling_ratio,
)
from hil.controllers.base import Nominal
from plant_rt.params import PlantParams

T = 1e-3
W_O = 500.0  # Table 3


class DoubleIntegrator:
    """x1' = x2, x2' = d(t) + b0 u with u held over the period; d is a polynomial in t of degree <= 1."""

    def __init__(self, b0: float, x1: float = 144.0, x2: float = 0.0):
        self.b0, self.x1, self.x2, self.t = b0, x1, x2, 0.0

    def advance(self, u: float, d0: float, d1: float, h: float) -> None:
        # d(t) = d0 + d1 (t - t_k) over the period: integrate exactly
        a = d0 + self.b0 * u
        self.x1 += h * self.x2 + 0.5 * h * h * a + d1 * h**3 / 6.0
        self.x2 += h * a + 0.5 * d1 * h * h
        self.t += h


def run_observer(dist, u_of_t, *, b0=2.4e6, n=400, omega_o=W_O, u_sat=math.inf, tell_applied=True):
    """Observer on the exact plant; returns arrays t, d(t), z3(t).

    The actuator saturates at +-u_sat; the LESO is told the applied u or, if not tell_applied,
    the commanded one.
    """
    plant = DoubleIntegrator(b0)
    leso = Leso(omega_o, T)
    leso.reset(plant.x1)
    ts, ds, z3s = [], [], []
    told = 0.0
    for k in range(n):
        t = k * T
        if k > 0:
            leso.update(plant.x1, b0 * told)
        ts.append(t)
        ds.append(dist(t)[0])
        z3s.append(leso.z3)
        u = u_of_t(t)
        u_applied = min(max(u, -u_sat), u_sat)
        d0, d1 = dist(t)
        plant.advance(u_applied, d0, d1, T)
        told = u_applied if tell_applied else u
    return np.array(ts), np.array(ds), np.array(z3s)


def test_gains_follow_eq34_and_the_continuous_poles_are_at_minus_omega_o():
    b1, b2, b3 = bandwidth_gains(W_O)
    assert (b1, b2, b3) == (3 * W_O, 3 * W_O**2, W_O**3)
    leso = Leso(W_O, T)
    assert (leso.beta_1, leso.beta_2, leso.beta_3) == (b1, b2, b3)
    # error dynamics of (33): e' = (A - beta C) e, characteristic polynomial (35) = (s + omega_o)^3
    A_err = np.array([[-b1, 1.0, 0.0], [-b2, 0.0, 1.0], [-b3, 0.0, 0.0]])
    assert np.allclose(np.poly(A_err), np.poly([-W_O] * 3), rtol=1e-9)
    assert controller_gains(100.0, 0.7) == (1e4, 140.0)  # eq (38)


@pytest.mark.parametrize("omega_o, T_s", [(500.0, 1e-3), (300.0, 1e-3), (500.0, 1e-4), (1000.0, 5e-4)])
def test_discrete_error_poles_sit_at_exp_minus_omega_o_T(omega_o, T_s):
    leso = Leso(omega_o, T_s)
    M = leso.error_matrix()
    beta = math.exp(-omega_o * T_s)
    # compare characteristic polynomials: a triple root is ill-conditioned to compute directly
    assert np.allclose(np.poly(M), np.poly([beta] * 3), rtol=0, atol=1e-9)
    assert np.allclose(np.abs(np.linalg.eigvals(M)), beta, atol=2e-4)
    # the gains are the current-observer ones of Miklosovic, Radke and Gao (2006)
    l1, l2, l3 = discrete_gains(omega_o, T_s)
    assert l1 == pytest.approx(1 - beta**3)
    assert l3 == pytest.approx((1 - beta) ** 3 / T_s**2)


def test_z3_converges_to_a_step_disturbance_within_a_few_observer_time_constants():
    step = 3e5  # V^2/s^2, of the order of a 30 W change of the bus power, (2/C_dc) * dP/dt scale
    t0 = 0.1
    ts, ds, z3 = run_observer(lambda t: (step if t >= t0 else 0.0, 0.0), lambda t: 1e-3 * math.sin(40 * t))
    before = ts < t0
    assert np.abs(z3[before] - ds[before]).max() < 1e-6 * step  # exact model, known input: no error
    settled = ts >= t0 + 8 / W_O  # 16 ms
    assert np.abs(z3[settled] - ds[settled]).max() < 0.02 * step
    # and it is not instantaneous: the observer has a real bandwidth
    just_after = (ts >= t0 + T) & (ts < t0 + 2 * T)
    assert np.abs(z3[just_after] - ds[just_after]).max() > 0.3 * step


def test_z3_follows_a_ramp_disturbance_with_the_predicted_lag():
    r = 2e7  # V^2/s^3
    ts, ds, z3 = run_observer(lambda t: (r * t, r), lambda t: 0.0, n=300)
    # (33) under x3' = r has the steady error e3 = 3 r / omega_o (from (A - beta C) e = -E r)
    err = ds[ts > 0.2] - z3[ts > 0.2]
    assert err.mean() == pytest.approx(3 * r / W_O, rel=0.15)
    assert err.std() < 0.01 * err.mean()  # constant: bounded and settled


def test_feeding_the_saturated_input_keeps_the_estimate_right():
    d = 1e5
    u_cmd = 0.5  # V, the law asks for this, the actuator gives only 0.1 V
    ts, ds, z3_sat = run_observer(lambda t: (d, 0.0), lambda t: u_cmd, u_sat=0.1)
    _, _, z3_cmd = run_observer(lambda t: (d, 0.0), lambda t: u_cmd, u_sat=0.1, tell_applied=False)
    late = ts > 0.1
    b0 = 2.4e6
    assert np.abs(z3_sat[late] - d).max() < 1e-3 * d
    # told the command instead, the observer books the missing b0 (u - u_sat) as disturbance
    assert np.abs(z3_cmd[late] - (d - b0 * (u_cmd - 0.1))).max() < 1e-3 * b0 * 0.4


def test_ladrc_law_on_the_double_integrator_gives_the_error_dynamics_of_eq39():
    """Observer + law (36) + known b0 on (32): the step response is that of (s + omega_c)^2."""
    b0, w_c = 2.4e6, 100.0
    k_p, k_d = controller_gains(w_c)
    plant = DoubleIntegrator(b0, x1=144.0)
    leso = Leso(W_O, T)
    leso.reset(plant.x1)
    y_ref = 150.0
    gu, ys = 0.0, []
    for k in range(300):
        if k:
            leso.update(plant.x1, gu)
        u = control_action((leso.z1, leso.z2, leso.z3), y_ref, k_p, k_d) / b0
        gu = b0 * u
        plant.advance(u, 5e4, 0.0, T)  # constant unknown disturbance: removed by z3
        ys.append(plant.x1)
    ys = np.array(ys)
    step = y_ref - 144.0
    assert ys.max() < y_ref + 0.05 * step  # critically damped: (next to) no overshoot
    t_ = np.arange(1, 301) * T
    reached = t_[np.abs(ys - y_ref) < 0.02 * step][0]
    assert 0.04 < reached < 0.1  # (s + 100)^2 reaches 2 % at ~58 ms; a sample or two of lag allowed
    assert abs(ys[-1] - y_ref) < 1e-3 * step  # no steady error despite the disturbance


def test_sampling_limit_omega_o_below_omega_s_over_5():
    assert sampling_ratio(500.0, 1e-3) == pytest.approx(500 / (2 * math.pi * 1000 / 5))
    assert sampling_ratio(500.0, 1e-3) < 1.0  # Table 3 bandwidth at the 1 kHz CAN rate: 0.40
    check_sampling(500.0, 1e-3)
    for bad_wo, bad_T in [(1300.0, 1e-3), (500.0, 3e-3)]:
        with pytest.raises(ValueError, match="omega_s/5"):
            check_sampling(bad_wo, bad_T)
        with pytest.raises(ValueError, match="omega_s/5"):
            Leso(bad_wo, bad_T)
    with pytest.raises(ValueError, match="omega_s/5"):
        make_controller("ladrc", omega_o=1300.0)
    with pytest.raises(ValueError, match="omega_s/5"):
        make_controller("ladrc", T=3e-3)
    Leso(1300.0, 1e-3, check=False)  # an explicit opt-out exists for studies


def test_input_gain_is_minus_3_u_q_over_C_L_q_and_is_floored():
    n = Nominal.from_plant(PlantParams())
    # facts.md: about -3 psi_f omega_r / (C_dc L_q) = -3e6 at 188 rad/s electrical, i = 0
    g = input_gain(n, 188.0, 0.0, 0.0, 0.3)
    assert g == pytest.approx(-3 * n.psi_f * 188.0 / (n.C_dc * n.L_q))
    assert g == pytest.approx(-2.94e6, rel=0.01)
    assert input_gain(n, -188.0, 0.0, 0.0, 0.3) == pytest.approx(-g)  # changes sign with speed
    floor = 3 * 0.3 / (n.C_dc * n.L_q)
    assert abs(input_gain(n, 0.0, 0.0, 0.0, 0.3)) == pytest.approx(floor)  # standstill: floored
    assert abs(input_gain(n, -1.0, 0.0, 0.0, 0.3)) == pytest.approx(floor)
    assert input_gain(n, -1.0, 0.0, 0.0, 0.3) > 0  # sign of the back-EMF kept
