"""Sensors with Table 3's accuracies: Gaussian noise (accuracy taken as 3 sigma) then quantisation.

Noise comes from a seeded numpy Generator in blocks, so a run is reproducible for a given seed and
the compiled and plain paths see the same numbers.  ``enabled=False`` leaves the truth, rounded
only by the ADC step.  Offsets and stuck values are the sensor faults a test plan can inject.
"""

from __future__ import annotations

import numpy as np

from . import model as M
from .model import N_S, S_DELTA_DEG, S_ID, S_IQ, S_OMEGA, S_UDC, S_V_KMH  # noqa: F401 (re-export)
from .params import PlantParams

_BLOCK = 4096


class SensorModel:
    def __init__(self, params: PlantParams, seed: int = 0, *, jit: bool = True):
        s = params.sensors
        self._rng = np.random.default_rng(seed)
        self._sigma = np.array([s.du_dc, s.di_q, s.di_q, s.domega_m, s.ddelta_deg, s.dv_kmh]) / 3.0
        if not s.enabled:
            self._sigma[:] = 0.0
        # one array, four rows, so the compiled period takes a single argument for them
        self.cfg = np.zeros((4, N_S))
        self.q, self.offset, self.stuck, self.out = self.cfg  # views
        self.q[:] = [s.q_u_dc, s.q_i, s.q_i, s.q_omega_m, s.q_delta_deg, 0.01]
        self.stuck[:] = np.nan  # stuck-value faults (nan = not stuck); offset: sensor-offset faults
        self._noise = np.zeros((0, N_S))
        self._row = 0
        self._sample = M.sampler(jit)

    def next_row(self) -> int:
        """Index of the noise row for the next sample (refills the block when used up)."""
        if self._row >= len(self._noise):
            self._noise = self._rng.standard_normal((_BLOCK, N_S)) * self._sigma
            self._row = 0
        r = self._row
        self._row += 1
        return r

    @property
    def noise(self) -> np.ndarray:
        return self._noise

    def sample(self, x: np.ndarray, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Measure the plant state now; returns (and keeps) the measurement vector."""
        r = self.next_row()
        self._sample(x, p, u, self._noise, r, self.q, self.offset, self.stuck, self.out)
        return self.out
