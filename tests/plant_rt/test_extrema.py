"""The kernel's extrema of a run and of a window (plant_rt/model.py, E_*), which hil's peak
figures read: against the same extrema taken in Python from the state after every period, with
the compiled kernel and the plain-Python one; a sample (n = 0) is no period."""

from __future__ import annotations

import math

import pytest

from plant_rt import model as M
from plant_rt.params import PlantParams
from plant_rt.plant import Plant


def _period_values(plant: Plant) -> tuple[float, ...]:
    a, x = plant.aux, plant.x
    omega = abs(plant.p[M.P_KAPPA] * x[M.X_DDELTA])
    return (a[M.A_UDC_MAX], a[M.A_UDC_MIN], a[M.A_PSAT], a[M.A_PEQ14], -a[M.A_PDC], omega, x[M.X_IQ], x[M.X_IQ],
            float(a[M.A_UDC_MAX] > plant.p[M.P_UBR]))


def _fold(ext: list[float], v: tuple[float, ...]) -> None:
    for i in (M.E_UMAX, M.E_PSAT, M.E_PAVA, M.E_PREC, M.E_OMEGA, M.E_IQMAX):
        ext[i] = max(ext[i], v[i])
    for i in (M.E_UMIN, M.E_IQMIN):
        ext[i] = min(ext[i], v[i])
    ext[M.E_ABOVE] += v[M.E_ABOVE]  # a count of the periods above U_br


@pytest.mark.parametrize("jit", [True, False])
def test_the_kernel_keeps_the_extrema_of_the_run_and_of_a_window(jit):
    plant = Plant(PlantParams(), jit=jit)
    plant.reset(delta0=math.radians(8.0))  # off-centre: the SAT returns the wheel, the PMSM generates
    plant.set_vehicle_speed(30 / 3.6)
    run, win = list(M.E_START), list(M.E_START)
    assert plant.extrema() == M.E_START and plant.extrema(window=True) == M.E_START
    for k in range(400):
        if k == 150:
            plant.open_window()
        plant.command_current(0.0 if k < 200 else -2.0)
        if k in (60, 170):
            plant.x[M.X_UDC] = 14.5  # a bus above U_br for a few periods (the chopper brings it down)
        plant.reset_period_extrema()
        plant.advance(10)
        v = _period_values(plant)
        _fold(run, v)
        if k >= 150:
            _fold(win, v)
    assert plant.extrema() == tuple(run)
    assert plant.extrema(window=True) == tuple(win)
    assert run[M.E_OMEGA] > 1.0 and run[M.E_PREC] > 0.0 and run[M.E_IQMIN] < -1.0  # it moved and generated
    assert 0 < win[M.E_ABOVE] < run[M.E_ABOVE]  # the bus went above U_br, before the window and in it
    assert win != run  # the window started later
    plant.reset_period_extrema()
    plant.advance(0)  # a sample, no period
    assert plant.extrema() == tuple(run)
    plant.reset_extrema()
    assert plant.extrema() == M.E_START and plant.aux[M.A_WIN_ON] == 0.0
