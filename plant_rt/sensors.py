"""Sensors with Table 3's accuracies: Gaussian noise (accuracy taken as 3 sigma) then quantisation.

Noise comes from a seeded numpy Generator in blocks, so a run is reproducible for a given seed and
the compiled and plain paths see the same numbers.  ``enabled=False`` returns the truth, rounded
only by the ADC step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import model as M
from .params import PlantParams

# measurement vector
S_UDC, S_IQ, S_ID, S_OMEGA, S_DELTA_DEG, S_V_KMH, N_S = range(7)
_BLOCK = 4096


def _quantise(value: float, step: float) -> float:
    return round(value / step) * step if step > 0 else value


@dataclass
class SensorModel:
    params: PlantParams
    seed: int = 0

    def __post_init__(self) -> None:
        s = self.params.sensors
        self._rng = np.random.default_rng(self.seed)
        self._sigma = np.array([s.du_dc, s.di_q, s.di_q, s.domega_m, s.ddelta_deg, s.dv_kmh]) / 3.0
        if not s.enabled:
            self._sigma[:] = 0.0
        self._q = np.array([s.q_u_dc, s.q_i, s.q_i, s.q_omega_m, s.q_delta_deg, 0.01])
        self._block = np.empty((0, N_S))
        self._i = 0
        self.out = np.zeros(N_S)
        self.offset = np.zeros(N_S)  # sensor-offset faults, in measurement units
        self.stuck = np.full(N_S, np.nan)  # stuck-value faults (nan = not stuck)

    def _next_noise(self) -> np.ndarray:
        if self._i >= len(self._block):
            self._block = self._rng.standard_normal((_BLOCK, N_S)) * self._sigma
            self._i = 0
        row = self._block[self._i]
        self._i += 1
        return row

    def sample(self, x: np.ndarray, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Measure the plant state now; returns (and keeps) the measurement vector."""
        n = self._next_noise()
        truth = (
            x[M.X_UDC],
            x[M.X_IQ],
            x[M.X_ID],
            p[M.P_KAPPA] * x[M.X_DDELTA],
            math.degrees(x[M.X_DELTA]),
            max(u[M.U_V], 0.0) * 3.6,
        )
        out = self.out
        for k in range(N_S):
            v = truth[k] + n[k] + self.offset[k]
            if self.stuck[k] == self.stuck[k]:  # not nan
                v = self.stuck[k]
            out[k] = _quantise(v, self._q[k])
        return out
