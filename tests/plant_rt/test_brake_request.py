"""The ECU's brake-chopper request (U_BRREQ): the chopper of eq (17) closed at 100 % duty while
requested, whatever u_dc, booked as E_R like any other chopper energy (docs/model.md)."""

from __future__ import annotations

import math

import pytest

from plant_rt import model as M
from plant_rt.params import PlantParams
from plant_rt.plant import Plant
from tests.plant_rt.test_plant_physics import _chopper_only as _isolated  # C_dc and the chopper only


@pytest.mark.parametrize("u0", [12.0, 13.0, 13.75, 14.5])
def test_a_request_closes_the_chopper_at_any_voltage(u0):
    """Requested: duty 1 below U_br as above it (where eq (17) alone gives less than 1 up to
    U_br + 1/K_br); not requested: eq (17) alone, as before."""
    plant = _isolated(u0)
    b = plant.params.bus
    plant.advance(1)
    eq17 = 0.0 if u0 <= b.U_br else min(b.K_br * (u0 - b.U_br), 1.0)
    assert plant.aux[M.A_DUTY] == pytest.approx(eq17, abs=1e-12)
    plant = _isolated(u0)
    plant.set_brake_request(True)
    plant.advance(1)
    assert plant.aux[M.A_DUTY] == 1.0
    plant.set_brake_request(False)
    u = plant.u_dc
    plant.advance(1)
    assert plant.aux[M.A_DUTY] == pytest.approx(0.0 if u <= b.U_br else min(b.K_br * (u - b.U_br), 1.0), abs=1e-12)


@pytest.mark.parametrize("jit", [True, False])
def test_requested_energy_is_the_rc_discharge_and_booked_as_E_R(jit):
    """Closed on the isolated 4700 uF link at 12 V, the 10 ohm resistor discharges it:
    u(t) = u0 exp(-t / (R_L C_dc)) and E_R = C_dc / 2 (u0^2 - u(t)^2), in closed form; the ledger
    books all of it as E_R and still closes."""
    u0, t = 12.0, 0.05
    plant = Plant(_isolated(u0).params, jit=jit)
    plant.gates_off()
    plant.set_load(0.0)
    plant.set_source(False)
    plant.set_brake_request(True)
    plant.advance(round(t / plant.params.dt))
    b = plant.params.bus
    u_t = u0 * math.exp(-t / (b.R_L * b.C_dc))
    assert plant.u_dc == pytest.approx(u_t, rel=1e-9)
    led = plant.ledger()
    assert led.E_R == pytest.approx(0.5 * b.C_dc * (u0**2 - u_t**2), rel=1e-9)
    assert led.dE_C == pytest.approx(-led.E_R, rel=1e-9)
    assert led.E_rec_gross == 0.0 and led.E_rec_net == pytest.approx(-led.E_R)
    assert abs(led.residual) < 1e-9


def test_a_request_draws_from_the_bench_supply_at_u_squared_over_R():
    """On the paper's bus (bench supply holding 12 V, 20 W load) a request burns u_dc^2 / R_L:
    the supply delivers it; nothing else changes."""
    plant = Plant(PlantParams())
    plant.gates_off()
    plant.advance(1000)  # settle
    plant.set_brake_request(True)
    snap = plant.snapshot()
    plant.advance(1000)  # 0.1 s
    led = plant.ledger(since=snap)
    u = plant.u_dc
    assert u == pytest.approx(12.0, abs=0.1)  # R_src drops ~0.06 V at ~2.9 A
    assert led.E_R == pytest.approx(u * u / plant.params.bus.R_L * 0.1, rel=1e-3)
    assert led.E_bat == pytest.approx(-(led.E_R + led.E_L), rel=1e-3)
