"""PI and PID bus-voltage baselines (Fig. 8): the conventional outer voltage / inner current cascade.

Same structure as the LADRC controller (voltage mode, same current loop, same stage III
arbitration and protections); only the bus law differs: a PI (or PID) on the u_dc error gives a
q-current demand, which the current loop tracks inside the same bounds.  Both are gain-scheduled
on the nominal current-to-voltage gain so that, like the LADRC, they keep their bandwidth omega_c
at every speed; without that a fixed-gain PI would change sign with the motor speed.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.errors import ControllerError

from .base import EcuParams, Measurement, Nominal, Operating, ReferenceEcu


@dataclass(frozen=True)
class PiParams(EcuParams):
    omega_c: float = 100.0  # rad/s, closed-loop bandwidth (same as the LADRC's, Table 3)
    zeta: float = 1.0
    u_b_floor: float = 0.3  # V, floor of the gain's voltage term (as the LADRC's u_g_floor)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("omega_c", "zeta", "u_b_floor"):
            if not getattr(self, name) > 0:
                raise ControllerError(f"controller parameter {name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class PidParams(PiParams):
    # the derivative's lead cancels the current loop's lag 1/omega_ci (series form), filtered
    derivative_n: float = 5.0  # derivative filter pole at derivative_n / T_d

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.derivative_n > 0:
            raise ControllerError(f"controller parameter derivative_n must be > 0, got {self.derivative_n!r}")


def voltage_gain(n: Nominal, omega_r: float, i_q: float, i_d: float, u_dc: float, u_floor: float) -> float:
    """b = d(du_dc/dt)/di_q from (27): -1.5 (psi_f omega_r + omega_r L_d i_d + 2 R_s i_q)/(C_dc u_dc)."""
    a = n.psi_f * omega_r + omega_r * n.L_d * i_d + 2.0 * n.R_s * i_q
    if abs(a) < u_floor:
        a = u_floor if (omega_r if omega_r != 0.0 else a) >= 0.0 else -u_floor
    return -1.5 * a / (n.C_dc * max(u_dc, 1.0))


class PiController(ReferenceEcu):
    name = "pi"
    has_bus_loop = True

    def __init__(self, nominal: Nominal, params: PiParams | None = None, T: float = 1e-3):
        params = params or PiParams()
        self.k_p = 2.0 * params.zeta * params.omega_c  # e' = -k_p e - s: poles of s^2 + k_p s + k_i
        self.k_i = params.omega_c**2
        self.k_d = 0.0
        self.tau_f = 0.0
        super().__init__(nominal, params, T)

    def _reset_bus(self) -> None:
        self.s = 0.0  # integral part of the q channel, in V/s of u_dc rate
        self.s_loss = 0.0  # ... and of the loss channel
        self.b = 1.0
        self.e = 0.0
        self.e_loss = 0.0
        self.d_f = 0.0  # filtered derivative of the measured u_dc
        self.u_prev = 0.0

    def _bus_start(self, m: Measurement) -> None:
        self.u_prev = m.u_dc

    def _bus_observe(self, y: float, op: Operating) -> None:
        u_dc = op.u_dc
        self.e = self.u_dc_ref - u_dc
        self.e_loss = self.par.U_loss - u_dc
        self.b = voltage_gain(self.nom, op.omega_r, op.i_q, op.i_d, u_dc, self.par.u_b_floor)
        if self.tau_f > 0:  # derivative on the measurement (no kick from the reference)
            T = self.T
            self.d_f += (T / (self.tau_f + T)) * ((u_dc - self.u_prev) / T - self.d_f)
        self.u_prev = u_dc

    def _v(self, e: float, s: float) -> float:
        return self.k_p * e + s - self.k_d * self.d_f

    def _bus_law(self, op: Operating) -> tuple[float, float]:
        # v: the u_dc rate asked for; the q axis gives b i_q within its bounds
        b = self.b
        i_lo, i_hi = min(op.i_less, op.i_more), max(op.i_less, op.i_more)
        i_ref = min(max(self._v(self.e, self.s) / b, i_lo), i_hi)
        # loss channel: a rate still above what the U_loss loop asks for is burnt in the stator
        # copper, P = C_dc u_dc dv (from (27))
        P_loss = self.nom.C_dc * op.u_dc * (b * i_ref - self._v(self.e_loss, self.s_loss))
        return self.K_pq * (i_ref - op.i_q) + self.x_q, max(P_loss, 0.0)

    def _bus_applied(self, u: float, P_loss: float, op: Operating, owned: bool) -> None:
        b, e, e_loss, k_p, k_d, d_f = self.b, self.e, self.e_loss, self.k_p, self.k_d, self.d_f
        v_q = b * (op.i_q + (u - self.x_q) / self.K_pq)  # b * the q current this u aims at
        v_total = v_q - P_loss / (self.nom.C_dc * op.u_dc)
        tol = 1e-6 * (1.0 + abs(v_q))
        # integrate only what is applied; otherwise track it (bumpless entry, no windup);
        # k_p * e + s - k_d * d_f is self._v(e, s)
        if owned and abs(k_p * e + self.s - k_d * d_f - v_q) < tol:
            self.s += self.T * self.k_i * e
        else:
            self.s = v_q - k_p * e + k_d * d_f
        if owned and P_loss > 0.0 and abs(k_p * e_loss + self.s_loss - k_d * d_f - v_total) < tol:
            self.s_loss += self.T * self.k_i * e_loss
        else:
            self.s_loss = v_total - k_p * e_loss + k_d * d_f


class PidController(PiController):
    name = "pid"

    def __init__(self, nominal: Nominal, params: PidParams | None = None, T: float = 1e-3):
        params = params or PidParams()
        super().__init__(nominal, params, T)
        # series PI x (1 + T_d s) with T_d = 1/omega_ci, in parallel form
        T_d = 1.0 / params.omega_ci
        k_p, k_i = 2.0 * params.zeta * params.omega_c, params.omega_c**2
        self.k_p = k_p + k_i * T_d
        self.k_i = k_i
        self.k_d = k_p * T_d
        self.tau_f = T_d / params.derivative_n
