"""Fail closed in the physics: parameters must be finite and of sane magnitude, the sensor
quantiser never wraps, and the kernel flags the first non-finite state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_rt import model as M
from plant_rt.errors import ParamError
from plant_rt.params import MAX_MAGNITUDE, PlantParams
from plant_rt.plant import Plant
from plant_rt.sensors import S_UDC, SensorModel


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 10 * MAX_MAGNITUDE])
def test_a_non_finite_or_huge_parameter_is_refused_by_name(value):
    with pytest.raises(ParamError, match="pmsm.P_n"):
        PlantParams().with_overrides({"pmsm.P_n": value})


@pytest.mark.parametrize("jit", [True, False])
def test_a_huge_sensor_offset_saturates_instead_of_wrapping(jit):
    p = PlantParams()
    plant, sensors = Plant(p, jit=jit), SensorModel(p, 0, jit=jit)
    sensors.offset[S_UDC] = 1e17
    out = plant.period(10, sensors)
    assert out[S_UDC] == pytest.approx(1e17 + plant.x[M.X_UDC], rel=1e-12)  # no sign flip, no wrap
    sensors.offset[S_UDC] = 0.0
    assert plant.period(10, sensors)[S_UDC] == pytest.approx(plant.x[M.X_UDC], abs=0.1)  # noise + quantum


@pytest.mark.parametrize("jit", [True, False])
def test_the_kernel_flags_the_first_non_finite_state(jit):
    p = PlantParams()
    plant, sensors = Plant(p, jit=jit), SensorModel(p, 0, jit=jit)
    plant.period(10, sensors)
    assert plant.aux[M.A_NONFINITE] == 0.0
    plant.x[M.X_IQ] = math.nan
    plant.period(10, sensors)
    bad = int(plant.aux[M.A_NONFINITE])
    assert bad > 0 and not np.isfinite(plant.x[bad - 1]) and M.X_NAMES[bad - 1] in M.X_NAMES
