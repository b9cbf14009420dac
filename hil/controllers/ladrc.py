"""LADRC bus-voltage control of section 3: x1 = u_dc^2, third-order LESO, law (36), reconstruction (37).

The LESO is the discrete "current observer" form of Miklosovic, Radke and Gao (2006): the
integrator chain of (32) discretised with a zero-order hold, predicted one period, then corrected
with this period's y.  Its error poles sit at z = exp(-omega_o T), the discrete image of the
triple pole -omega_o that the bandwidth gains (34) give the continuous observer (33).  The input
gain g(omega_r) of (30) changes with the operating point, so the observer takes the product g*u
of each period rather than a fixed b0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import ControllerStatus, EcuParams, Measurement, Nominal, Operating, ReferenceEcu


def bandwidth_gains(omega_o: float) -> tuple[float, float, float]:
    """Continuous LESO gains (beta_1, beta_2, beta_3), eq (34): (s + omega_o)^3, eq (35)."""
    return 3.0 * omega_o, 3.0 * omega_o**2, omega_o**3


def discrete_gains(omega_o: float, T: float) -> tuple[float, float, float]:
    """Current-observer gains (l_1, l_2, l_3) placing all three error poles at z = exp(-omega_o T)."""
    b = math.exp(-omega_o * T)
    return 1.0 - b**3, 1.5 * (1.0 - b) ** 2 * (1.0 + b) / T, (1.0 - b) ** 3 / (T * T)


def sampling_ratio(omega_o: float, T: float) -> float:
    """omega_o / (omega_s / 5) with omega_s = 2 pi / T: must be < 1 (section 3)."""
    return omega_o / (2.0 * math.pi / T / 5.0)


def check_sampling(omega_o: float, T: float) -> None:
    """Raise ValueError unless omega_o < omega_s / 5."""
    r = sampling_ratio(omega_o, T)
    if not r < 1.0:
        raise ValueError(
            f"LESO bandwidth omega_o = {omega_o:g} rad/s violates omega_o < omega_s/5 = "
            f"{2 * math.pi / T / 5:.1f} rad/s at T = {T:g} s (ratio {r:.2f})"
        )


class Leso:
    """Third-order linear ESO, eq (33), discretised (ZOH, current-observer form).

    update(y, gu): gu is g*u applied over the period that just ended; y is this period's
    measurement.  predict(gus): the state after the given future inputs (delay compensation).
    """

    def __init__(self, omega_o: float, T: float, *, check: bool = True):
        if not omega_o > 0:
            raise ValueError(f"omega_o must be > 0, got {omega_o!r}")
        if check:
            check_sampling(omega_o, T)
        self.omega_o = omega_o
        self.T = T
        self.beta_1, self.beta_2, self.beta_3 = bandwidth_gains(omega_o)
        self.l_1, self.l_2, self.l_3 = discrete_gains(omega_o, T)
        self.z1 = self.z2 = self.z3 = 0.0

    def reset(self, y0: float = 0.0) -> None:
        self.z1, self.z2, self.z3 = y0, 0.0, 0.0

    def _advance(self, z1: float, z2: float, z3: float, gu: float) -> tuple[float, float, float]:
        T = self.T
        # ZOH of x1' = x2, x2' = x3 + g u, x3' = 0 over one period, eq (32)
        return (z1 + T * z2 + 0.5 * T * T * (z3 + gu), z2 + T * (z3 + gu), z3)

    def update(self, y: float, gu: float) -> None:
        z1, z2, z3 = self._advance(self.z1, self.z2, self.z3, gu)
        e = y - z1  # eq (33) with e = z1 - y, here the innovation of the corrector
        self.z1 = z1 + self.l_1 * e
        self.z2 = z2 + self.l_2 * e
        self.z3 = z3 + self.l_3 * e

    def predict(self, gus) -> tuple[float, float, float]:
        z = (self.z1, self.z2, self.z3)
        for gu in gus:
            z = self._advance(*z, gu)
        return z

    def error_matrix(self) -> np.ndarray:
        """(I - L C) Phi: the estimation error's one-period map (eigenvalues = observer poles)."""
        T = self.T
        phi = np.array([[1.0, T, 0.5 * T * T], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
        L = np.array([[self.l_1], [self.l_2], [self.l_3]])
        return (np.eye(3) - L @ np.array([[1.0, 0.0, 0.0]])) @ phi


def controller_gains(omega_c: float, zeta: float = 1.0) -> tuple[float, float]:
    """(k_p, k_d) of eq (38): k_p = omega_c^2, k_d = 2 zeta omega_c."""
    return omega_c**2, 2.0 * zeta * omega_c


def control_action(z: tuple[float, float, float], y_ref: float, k_p: float, k_d: float) -> float:
    """g*u of eq (36): k_p (y* - z1) - k_d z2 - z3 (divide by g for u)."""
    return k_p * (y_ref - z[0]) - k_d * z[1] - z[2]


@dataclass(frozen=True)
class LadrcParams(EcuParams):
    omega_c: float = 100.0  # rad/s, voltage-loop bandwidth, Table 3
    omega_o: float = 500.0  # rad/s, LESO bandwidth, Table 3
    zeta: float = 1.0  # damping of (38)
    u_g_floor: float = 0.3  # V: |g| floored at 3 u_g_floor / (C_dc L_q) where (36) divides by it

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("omega_c", "omega_o", "zeta", "u_g_floor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"controller parameter {name} must be > 0, got {getattr(self, name)!r}")


def input_gain(n: Nominal, omega_r: float, i_q: float, i_d: float, u_floor: float) -> float:
    """g(omega_r) of (30): from (27) with (26) and (31), g = -3 dP/di_q / (1.5 C_dc L_q).

    dP/di_q = 1.5 (psi_f omega_r + omega_r L_d i_d + 2 R_s i_q) is the steady-state u_q of (26)
    plus R_s i_q (facts.md: g ~ -3 u_q / (C_dc L_q)).  Floored in magnitude, sign kept (the
    back-EMF's sign decides it near zero).
    """
    a = n.psi_f * omega_r + omega_r * n.L_d * i_d + 2.0 * n.R_s * i_q
    if abs(a) < u_floor:
        a = u_floor if (omega_r if omega_r != 0.0 else a) >= 0.0 else -u_floor
    return -3.0 * a / (n.C_dc * n.L_q)


class LadrcController(ReferenceEcu):
    name = "ladrc"
    has_bus_loop = True

    def __init__(self, nominal: Nominal, params: LadrcParams | None = None, T: float = 1e-3):
        params = params or LadrcParams()
        self.leso = Leso(params.omega_o, T)  # raises for omega_o >= omega_s / 5
        self.k_p, self.k_d = controller_gains(params.omega_c, params.zeta)  # eq (38)
        super().__init__(nominal, params, T)

    def _reset_bus(self) -> None:
        self.leso.reset(0.0)
        # commands not yet observed, oldest first: (g*u on the q axis, d-axis copper loss asked, W)
        self._pending = [(0.0, 0.0)] * (self.par.delay + 1)
        self.g = 0.0
        self.y_ref = self.u_dc_ref**2  # y* = (u_dc*)^2
        self.y_loss = self.par.U_loss**2
        self.P_hat = 0.0  # modelled copper loss of the d axis, W
        self.a_d = 1.0 - math.exp(-self.par.omega_ci * self.T)  # d current loop over one period

    def _bus_start(self, m: Measurement) -> None:
        self.leso.reset(m.u_dc * m.u_dc)
        self.P_hat = 1.5 * self.nom.R_s * m.i_d**2

    def _period_input(self, gu: float, P_cmd: float, P_hat: float) -> tuple[float, float]:
        """Input of one period to (32): g*u plus the copper-loss change, -(2/C_dc) dP/dt by (27).

        The d axis reaches its loss through the current loop, modelled as first order at omega_ci.
        """
        P_next = P_hat + self.a_d * (P_cmd - P_hat)
        return gu - (2.0 / self.nom.C_dc) * (P_next - P_hat) / self.T, P_next

    def _bus_observe(self, y: float, op: Operating) -> None:
        gu, self.P_hat = self._period_input(*self._pending[0], self.P_hat)  # the period just ended
        self.leso.update(y, gu)
        self.g = input_gain(self.nom, op.omega_r, op.i_q, op.i_d, self.par.u_g_floor)

    def _bus_law(self, op: Operating) -> tuple[float, float]:
        g = self.g
        # act on the state the command will meet: one prediction per period of delay
        P_hat, inputs = self.P_hat, []
        for gu, P_cmd in self._pending[1:]:
            x, P_hat = self._period_input(gu, P_cmd, P_hat)
            inputs.append(x)
        z = self.leso.predict(inputs)
        r_q = control_action(z, self.y_ref, self.k_p, self.k_d)  # g u of eq (36)
        lo, hi = min(g * op.u_less, g * op.u_more), max(g * op.u_less, g * op.u_more)
        r_applied = min(max(r_q, lo), hi)
        # loss channel: the same law towards U_loss^2 takes what the q axis could not; the loss
        # must change at dP/dt = (C_dc/2)(r_applied - r_loss), through the first-order d loop
        r_loss = control_action(z, self.y_loss, self.k_p, self.k_d)
        P_loss = P_hat + 0.5 * self.nom.C_dc * (r_applied - r_loss) / self.par.omega_ci
        return r_applied / g, max(P_loss, 0.0)  # u of eq (36), within the current bounds

    def _bus_applied(self, u: float, P_loss: float, op: Operating, owned: bool) -> None:
        # the observer gets what is really commanded, after (40) and the loss limits (field
        # weakening included): no windup
        self._pending.pop(0)
        self._pending.append((self.g * u, P_loss))

    def status(self) -> ControllerStatus:
        return ControllerStatus(leso_disturbance=self.leso.z3, leso_u_dc=math.sqrt(max(self.leso.z1, 0.0)),
                                derating=self.derating, state=self.state)
