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

from hil.errors import ControllerError
from plant_rt._jit import compiled, entry, options

from .base import (
    Command,
    ControllerStatus,
    EcuParams,
    Measurement,
    Nominal,
    Operating,
    ReferenceEcu,
)
from .steering import SteeringServo, SteeringServoParams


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
    """Raise ControllerError unless omega_o < omega_s / 5."""
    r = sampling_ratio(omega_o, T)
    if not r < 1.0:
        raise ControllerError(
            f"LESO bandwidth omega_o = {omega_o:g} rad/s violates omega_o < omega_s/5 = "
            f"{2 * math.pi / T / 5:.1f} rad/s at T = {T:g} s (ratio {r:.3g})"
        )


class Leso:
    """Third-order linear ESO, eq (33), discretised (ZOH, current-observer form).

    update(y, gu): gu is g*u applied over the period that just ended; y is this period's
    measurement.  predict(gus): the state after the given future inputs (delay compensation).
    """

    def __init__(self, omega_o: float, T: float, *, check: bool = True):
        if not omega_o > 0:
            raise ControllerError(f"omega_o must be > 0, got {omega_o!r}")
        if check:
            check_sampling(omega_o, T)
        self.omega_o = omega_o
        self.T = T
        self.beta_1, self.beta_2, self.beta_3 = bandwidth_gains(omega_o)
        self.l_1, self.l_2, self.l_3 = discrete_gains(omega_o, T)
        self._hTT = 0.5 * T * T  # ZOH weight of x1, as _advance writes it: (0.5 * T) * T
        self.z1 = self.z2 = self.z3 = 0.0

    def reset(self, y0: float = 0.0) -> None:
        self.z1, self.z2, self.z3 = y0, 0.0, 0.0

    def _advance(self, z1: float, z2: float, z3: float, gu: float) -> tuple[float, float, float]:
        T = self.T
        # ZOH of x1' = x2, x2' = x3 + g u, x3' = 0 over one period, eq (32)
        return (z1 + T * z2 + self._hTT * (z3 + gu), z2 + T * (z3 + gu), z3)

    def update(self, y: float, gu: float) -> None:
        z1, z2, z3 = self._advance(self.z1, self.z2, self.z3, gu)  # prediction, eq (32)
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
                raise ControllerError(f"controller parameter {name} must be > 0, got {getattr(self, name)!r}")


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


class LadrcReference(ReferenceEcu):
    """The LADRC in plain Python: the hooks of ReferenceEcu. LadrcController (below) runs the
    same arithmetic compiled, and must agree with this one bit for bit."""

    name = "ladrc"
    has_bus_loop = True

    def __init__(self, nominal: Nominal, params: LadrcParams | None = None, T: float = 1e-3):
        params = params or LadrcParams()
        self.leso = self._make_leso(params.omega_o, T)  # raises for omega_o >= omega_s / 5
        self.k_p, self.k_d = controller_gains(params.omega_c, params.zeta)  # eq (38)
        super().__init__(nominal, params, T)

    def _make_leso(self, omega_o: float, T: float) -> Leso:
        return Leso(omega_o, T)

    def _reset_bus(self) -> None:
        self.leso.reset(0.0)
        # commands not yet observed, oldest first: (g*u on the q axis, d-axis copper loss asked, W)
        self._pending = [(0.0, 0.0)] * (self.par.delay + 1)
        self.g = 0.0
        self.y_ref = self.u_dc_ref**2  # y* = (u_dc*)^2
        self.y_loss = self.par.U_loss**2
        self.P_hat = 0.0  # modelled copper loss of the d axis, W
        self.a_d = 1.0 - math.exp(-self.par.omega_ci * self.T)  # d current loop over one period
        n = self.nom
        self._2_C = 2.0 / n.C_dc  # (27): dy/dt = -(2/C_dc) dP/dt
        self._g_k = (n.psi_f, n.L_d, 2.0 * n.R_s, n.C_dc * n.L_q, self.par.u_g_floor)  # input_gain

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
        # the period just ended: what really acted over it, then g(omega_r) of (30) for this one
        x, self.P_hat = self._period_input(*self._pending[0], self.P_hat)
        self.leso.update(y, x)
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
        self._pending = [*self._pending[1:], (self.g * u, P_loss)]

    def status(self) -> ControllerStatus:
        return ControllerStatus(leso_disturbance=self.leso.z3, leso_u_dc=math.sqrt(max(self.leso.z1, 0.0)),
                                derating=self.derating, state=self.state)


# ---------------------------------------------------------------------------------------------
# LadrcController: LadrcReference with the period compiled by numba.
#
# The controller's state lives in one float64 array (named by _STATE below; the attributes
# LadrcReference uses, including leso.z1..z3, servo.integ and _pending, are properties on it),
# its constants in another (_CONST). _ladrc_period is ReferenceEcu.step with the LADRC hooks
# inlined: the same operations on the same operands in the same order, so IEEE arithmetic gives
# the same bits (x**2 goes to the C library's pow, as CPython's does; no fast-math, no FMA).
# tests/controllers/test_hotpath.py checks the agreement on closed-loop and perturbed streams.

_STATE = ("fault", "started", "x_d", "x_q", "delta_hat", "r_f", "dr_f", "regen", "derating", "state",
          "u_dc_last", "i_steer", "i_d_ref", "P_loss", "x_w", "w_active", "integ", "z1", "z2", "z3",
          "g", "P_hat", "r_ret", "hands_off")  # then _pending: (g*u, P_loss) pairs, oldest first
_BOOL = frozenset(("fault", "started", "regen", "derating", "w_active", "hands_off"))
(S_FAULT, S_STARTED, S_XD, S_XQ, S_DHAT, S_RF, S_DRF, S_REGEN, S_DERATING, S_STATE, S_UDC_LAST,
 S_ISTEER, S_IDREF, S_PLOSS, S_XW, S_WACTIVE, S_INTEG, S_Z1, S_Z2, S_Z3, S_G, S_PHAT, S_RRET,
 S_HANDS) = range(len(_STATE))
S_PENDING = len(_STATE)

_CONST = (
    "T", "kappa", "T_tau", "w_sq", "w_2", "P_n", "ulim_k", "I_max", "R_s", "L_q", "L_d", "psi_f",
    "i_regen_on", "omega_regen_off", "omega_regen_on", "U_warn", "warn_span", "pmax_k", "P_max",
    "dI_bus", "K_pq", "K_pd", "imax_sq", "r15", "P_loss_max", "u_dc_ref", "loss_span", "fw_margin",
    "T_Kid", "T_Kiq", "U_fault_min", "U_fault_max", "I_fault", "T_ret",
    # steering servo
    "sv_kp", "sv_kd", "sv_ki", "sv_kt", "sv_imax", "sv_lim",
    # speed limiter
    "w_lim_num", "w_lim_den", "w_kp", "w_Tki",
    # LESO and law (36)
    "hTT", "l_1", "l_2", "l_3", "a_d", "c_2C", "g_psi", "g_Ld", "g_Rs2", "g_CL", "u_floor",
    "y_ref", "y_loss", "k_p", "k_d", "half_C", "omega_ci", "n_pending",
)
(K_T, K_KAPPA, K_TTAU, K_WSQ, K_W2, K_PN, K_ULIM, K_IMAX, K_RS, K_LQ, K_LD, K_PSI, K_IREGEN,
 K_WOFF, K_WON, K_UWARN, K_WARNSPAN, K_PMAXK, K_PMAX, K_DIBUS, K_KPQ, K_KPD, K_IMAXSQ, K_R15,
 K_PLOSSMAX, K_UDCREF, K_LOSSSPAN, K_FW, K_TKID, K_TKIQ, K_UFMIN, K_UFMAX, K_IFAULT, K_TRET,
 K_SVKP, K_SVKD, K_SVKI, K_SVKT, K_SVIMAX, K_SVLIM, K_WLNUM, K_WLDEN, K_WKP, K_WTKI,
 K_HTT, K_L1, K_L2, K_L3, K_AD, K_2C, K_GPSI, K_GLD, K_GRS2, K_GCL, K_UFLOOR, K_YREF, K_YLOSS,
 K_KP, K_KD, K_HALFC, K_OMCI, K_NPEND) = range(len(_CONST))


def _ladrc_period(s, k, t, u_dc, i_q, i_d, omega_m, delta_f, delta_cmd, v, hands_off):
    """One control period of LadrcReference.step on the arrays (s: _STATE + pending, k: _CONST).
    hands_off: 1.0 while the driver has let go (Measurement.hands_off), else 0.0.
    Returns (mode, u_d, u_q). _pow2(x) is x**2 as CPython computes it."""
    # _faulty: a non-finite value, u_dc out of [U_fault_min, U_fault_max] or |i| > I_fault latches
    if s[S_FAULT] != 0.0 or not (
        math.isfinite(t) and math.isfinite(u_dc) and math.isfinite(i_q) and math.isfinite(i_d)
        and math.isfinite(omega_m) and math.isfinite(delta_f) and math.isfinite(delta_cmd)
        and math.isfinite(v)
    ) or not (k[K_UFMIN] <= u_dc <= k[K_UFMAX]) or abs(i_q) > k[K_IFAULT] or abs(i_d) > k[K_IFAULT]:
        s[S_FAULT] = 1.0
        s[S_STATE] = 4.0  # STATE_FAULT
        s[S_REGEN] = 0.0
        s[S_DERATING] = 0.0
        return 0, 0.0, 0.0  # MODE_OFF
    T = k[K_T]
    if s[S_STARTED] == 0.0:
        s[S_STARTED] = 1.0
        s[S_DHAT] = delta_f
        s[S_RF] = delta_cmd
        s[S_DRF] = 0.0
        s[S_Z1] = u_dc * u_dc  # leso.reset(u_dc^2)
        s[S_Z2] = 0.0
        s[S_Z3] = 0.0
        s[S_PHAT] = k[K_R15] * _pow2(i_d)
    s[S_UDC_LAST] = u_dc
    ddelta = omega_m / k[K_KAPPA]  # road-wheel rate from the 1 ms speed frame
    # complementary filter (10 ms angle corrected by omega_m / kappa) and the tracking filter
    delta_hat = s[S_DHAT]
    delta_hat += T * ddelta + k[K_TTAU] * (delta_f - delta_hat)
    s[S_DHAT] = delta_hat
    if hands_off != 0.0:  # active return from the demand at the release, at return_rate
        if s[S_HANDS] != 0.0:
            r = s[S_RRET]
            step = k[K_TRET]
            r = r - step if r > step else r + step if r < -step else 0.0
        else:
            r = s[S_RF]  # bumpless: from the demand the servo was holding
        s[S_RRET] = r
        delta_cmd = r
    s[S_HANDS] = hands_off
    dr_f = s[S_DRF]
    dr_f += T * (k[K_WSQ] * (delta_cmd - s[S_RF]) - k[K_W2] * dr_f)
    s[S_DRF] = dr_f
    s[S_RF] += T * dr_f
    # steering servo (SteeringServo.step): PID on the road-wheel angle -> i_q,steer*
    e = delta_cmd - delta_hat
    integ = s[S_INTEG]
    i_q_sv = (k[K_SVKP] * e + k[K_SVKD] * (dr_f - ddelta) + integ) / k[K_SVKT]
    sv_imax = k[K_SVIMAX]
    if abs(i_q_sv) < sv_imax:  # conditional integration
        lim = k[K_SVLIM]
        x = integ + k[K_SVKI] * e * T
        if -lim > x:
            x = -lim
        s[S_INTEG] = lim if lim < x else x
    lo = i_q_sv if i_q_sv < sv_imax else sv_imax
    i_steer = lo if lo > -sv_imax else -sv_imax
    s[S_ISTEER] = i_steer

    omega_r = k[K_PN] * omega_m
    wr = abs(omega_r)
    u_lim = k[K_ULIM] * u_dc
    iq_max = k[K_IMAX]
    R_s = k[K_RS]
    ff_d = R_s * i_d - omega_r * k[K_LQ] * i_q  # eq (26), d axis
    ff_q = R_s * i_q + omega_r * k[K_LD] * i_d + k[K_PSI] * omega_r  # eq (26)/(37), q axis

    # stage III: wheel moving towards centre while the steering demand brakes
    a_steer = abs(i_steer)
    braking = i_steer * omega_m < 0.0 and a_steer > k[K_IREGEN]
    towards = delta_hat * omega_m < 0.0
    w_on = k[K_WOFF] if s[S_REGEN] != 0.0 else k[K_WON]
    stage3 = braking and towards and abs(omega_m) > w_on  # = in_stage3 (LADRC has a bus loop)

    # q-current bounds (eq (40), section 2.4) in the braking direction sgn = sign(i_steer)
    sgn = 1.0 if i_steer > 0 else -1.0
    mag_steer = iq_max if iq_max < a_steer else a_steer
    r = (u_dc - k[K_UWARN]) / k[K_WARNSPAN]
    f_warn = 1.0 - (0.0 if r < 0.0 else 1.0 if r > 1.0 else r)  # U_warn derating
    mag_p = k[K_PMAX] / (k[K_PMAXK] * wr) if wr > 1e-6 else math.inf  # P_max
    limited = f_warn < 1.0 or mag_p < mag_steer
    mag_hi = mag_steer * f_warn
    if mag_p < mag_hi:
        mag_hi = mag_p
    # speed limiter (ReferenceEcu._speed_limiter_on): least braking near e_pk = U_dc,available
    if stage3:
        e_w = abs(omega_m) - k[K_WLNUM] * u_dc / k[K_WLDEN]
        mag_w = 0.0
        go = True
        if s[S_WACTIVE] == 0.0:
            if e_w <= 0.0:
                go = False
            else:
                s[S_WACTIVE] = 1.0
                s[S_XW] = abs(i_q)  # bumpless
        if go:
            out = k[K_WKP] * e_w + s[S_XW]
            if out <= 0.0 and e_w < 0.0:
                s[S_WACTIVE] = 0.0
                s[S_XW] = 0.0
            else:
                x = s[S_XW] + k[K_WTKI] * e_w
                s[S_XW] = 0.0 if 0.0 > x else x
                mag_w = 0.0 if 0.0 > out else out
    else:
        s[S_WACTIVE] = 0.0
        s[S_XW] = 0.0
        mag_w = 0.0
    band = mag_steer - k[K_DIBUS]  # the bus loop's band below the steering demand
    if 0.0 > band:
        band = 0.0
    mag_lo = band if band > mag_w else mag_w
    if iq_max < mag_lo:
        mag_lo = iq_max
    if mag_lo > mag_hi:
        mag_hi = mag_lo  # safety before the bus
    K_pq = k[K_KPQ]
    u_less = K_pq * (sgn * mag_lo - i_q) + s[S_XQ]
    u_more = K_pq * (sgn * mag_hi - i_q) + s[S_XQ]
    room = k[K_IMAXSQ] - _pow2(i_q)  # copper-loss authority within the current circle
    P_loss_max = k[K_R15] * (0.0 if 0.0 > room else room)
    if not P_loss_max < k[K_PLOSSMAX]:
        P_loss_max = k[K_PLOSSMAX]
    r = (u_dc - k[K_UDCREF]) / k[K_LOSSSPAN]
    P_loss_max *= 0.0 if r < 0.0 else 1.0 if r > 1.0 else r

    # LESO (LadrcReference._bus_observe): the input of the period just ended, (32) with (27)
    n_pend = int(k[K_NPEND])
    P_hat = s[S_PHAT]
    P_next = P_hat + k[K_AD] * (s[S_PENDING + 1] - P_hat)
    s[S_PHAT] = P_next
    gu = s[S_PENDING] - k[K_2C] * (P_next - P_hat) / T
    z2, z3 = s[S_Z2], s[S_Z3]
    w = z3 + gu  # ZOH prediction over one period, eq (32), then the correction (33)
    z1 = s[S_Z1] + T * z2 + k[K_HTT] * w
    z2 = z2 + T * w
    e = u_dc * u_dc - z1
    s[S_Z1] = z1 + k[K_L1] * e
    s[S_Z2] = z2 + k[K_L2] * e
    s[S_Z3] = z3 + k[K_L3] * e
    # input gain g(omega_r) of (30), floored in magnitude, sign kept
    a = k[K_GPSI] * omega_r + omega_r * k[K_GLD] * i_d + k[K_GRS2] * i_q
    u_floor = k[K_UFLOOR]
    if abs(a) < u_floor:
        a = u_floor if (omega_r if omega_r != 0.0 else a) >= 0.0 else -u_floor
    g = -3.0 * a / k[K_GCL]
    s[S_G] = g

    i_sat = -iq_max if i_steer < -iq_max else iq_max if i_steer > iq_max else i_steer
    if stage3:
        # law (36) on the state the command will meet: one prediction per period of delay
        P_h = s[S_PHAT]
        z1, z2, z3 = s[S_Z1], s[S_Z2], s[S_Z3]
        for j in range(1, n_pend):
            P_n = P_h + k[K_AD] * (s[S_PENDING + 2 * j + 1] - P_h)
            x = s[S_PENDING + 2 * j] - k[K_2C] * (P_n - P_h) / T
            P_h = P_n
            z1, z2 = z1 + T * z2 + k[K_HTT] * (z3 + x), z2 + T * (z3 + x)
        k_p, k_d = k[K_KP], k[K_KD]
        r_q = k_p * (k[K_YREF] - z1) - k_d * z2 - z3  # g u of eq (36)
        gl, gm = g * u_less, g * u_more
        lo = gm if gm < gl else gl
        hi = gm if gm > gl else gl
        r_applied = lo if lo > r_q else r_q
        if hi < r_applied:
            r_applied = hi
        # loss channel: the same law towards U_loss^2 takes what the q axis could not
        r_loss = k_p * (k[K_YLOSS] - z1) - k_d * z2 - z3
        P_req = P_h + k[K_HALFC] * (r_applied - r_loss) / k[K_OMCI]
        if 0.0 > P_req:
            P_req = 0.0
        u = r_applied / g  # u of eq (36)
        lo = u_more if u_more < u_less else u_less
        hi = u_more if u_more > u_less else u_less
        u = lo if u < lo else hi if u > hi else u
        P_req = 0.0 if P_req < 0.0 else P_loss_max if P_req > P_loss_max else P_req
    else:
        u = K_pq * (i_sat - i_q) + s[S_XQ]
        P_req = 0.0
    # d axis: field weakening, or the copper-loss current the bus law asks for
    i_d_ref = 0.0
    if wr > 1.0:
        rad = _pow2(k[K_FW] * u_lim / wr) - _pow2(k[K_LQ] * i_q)
        i_fw = (math.sqrt(rad) - k[K_PSI]) / k[K_LD] if rad > 0 else -iq_max
        i_d_ref = 0.0 if 0.0 < i_fw else i_fw
    if P_req > 0.0:
        i_loss = -math.sqrt(P_req / k[K_R15])
        if i_loss < i_d_ref:
            i_d_ref = i_loss
    if -iq_max > i_d_ref:
        i_d_ref = -iq_max
    s[S_IDREF] = i_d_ref
    P_loss = k[K_R15] * i_d_ref * i_d_ref
    u_d = ff_d + k[K_KPD] * (i_d_ref - i_d) + s[S_XD]
    # voltage limit (40), d axis first
    u_d = -u_lim if u_d < -u_lim else u_lim if u_d > u_lim else u_d
    room = u_lim * u_lim - u_d * u_d
    uq_lim = math.sqrt(0.0 if 0.0 > room else room)
    u_q_raw = ff_q + u
    u_q = -uq_lim if u_q_raw < -uq_lim else uq_lim if u_q_raw > uq_lim else u_q_raw
    # integrators (no windup)
    if abs(u_d) < u_lim:
        s[S_XD] += k[K_TKID] * (i_d_ref - i_d)
    if not stage3 and u_q == u_q_raw:
        s[S_XQ] += k[K_TKIQ] * (i_sat - i_q)
    # LadrcReference._bus_applied: the observer gets what is really commanded
    for j in range(n_pend - 1):
        s[S_PENDING + 2 * j] = s[S_PENDING + 2 * j + 2]
        s[S_PENDING + 2 * j + 1] = s[S_PENDING + 2 * j + 3]
    s[S_PENDING + 2 * n_pend - 2] = g * (u_q - ff_q)
    s[S_PENDING + 2 * n_pend - 1] = P_loss

    s[S_REGEN] = 1.0 if stage3 else 0.0
    s[S_PLOSS] = P_loss
    derating = stage3 and (limited or mag_w > band or P_req > 0.0)
    s[S_DERATING] = 1.0 if derating else 0.0
    s[S_STATE] = 3.0 if derating else 2.0 if stage3 else 1.0
    return 1, u_d, u_q  # MODE_VOLTAGE


def _pow2(x: float) -> float:
    """x**2 as CPython computes it (C library pow); the compiled core gets _pow2_libm instead."""
    return x**2


def _pow2_libm(x: float) -> float:
    return _libm_pow(x, 2.0)


_libm_pow = None  # numba intrinsic: the C library's pow, built with the compiled core


def _compiled_period():
    """_ladrc_period compiled by numba (from its on-disk cache when it can) as its entry point, or
    None where numba is disabled (NUMBA_DISABLE_JIT=1): LadrcController then runs LadrcReference.step."""
    return compiled("hil.controllers.ladrc", _build_period)


def _build_period(numba, cache: bool):
    global _libm_pow, _pow2
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def libm_pow(typingctx, x, y):
        """pow(x, y) of the C library, as CPython's float ** float calls it. LLVM would turn
        pow(x, 2.0) into x * x, which differs in the last bit for ~0.1 % of x: nobuiltin."""
        sig = types.float64(types.float64, types.float64)

        def codegen(context, builder, signature, args):
            fn = builder.module.globals.get("pow")
            if fn is None:
                fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType(), ir.DoubleType()])
                fn = ir.Function(builder.module, fnty, "pow")
                fn.attributes.add("nobuiltin")
            return builder.call(fn, args)

        return sig, codegen

    _libm_pow = libm_pow
    opts = options("[('error_model', 'numpy')]")  # plant_rt._jit.options: this file changes with them
    _pow2 = numba.njit("float64(float64)", cache=cache, **opts)(_pow2_libm)
    sig = "Tuple((int64, float64, float64))(float64[::1], float64[::1], " + ", ".join(["float64"] * 9) + ")"
    # the entry point: LadrcController passes its own two state arrays and nine numbers
    return entry(numba.njit(sig, cache=cache, **opts)(_ladrc_period))


def _state_property(i: int, kind: type) -> property:
    def get(self):
        return kind(self._s[i])

    def set(self, value) -> None:
        self._s[i] = value

    return property(get, set)


class _ArrayLeso(Leso):
    """A Leso whose z1, z2, z3 live in the controller's state array."""

    z1 = _state_property(S_Z1, float)
    z2 = _state_property(S_Z2, float)
    z3 = _state_property(S_Z3, float)

    def __init__(self, omega_o: float, T: float, state: np.ndarray):
        self._s = state
        super().__init__(omega_o, T)


class _ArrayServo(SteeringServo):
    """A SteeringServo whose integrator lives in the controller's state array."""

    integ = _state_property(S_INTEG, float)

    def __init__(self, params: SteeringServoParams, state: np.ndarray):
        self._s = state
        super().__init__(params)


class LadrcController(LadrcReference):
    """The LADRC of section 3 with its period compiled by numba (jit=True, the default), equal
    bit for bit to LadrcReference. The state is one array (`_s`), the attributes LadrcReference
    has are views of it; jit=False, or numba disabled, runs LadrcReference.step on it."""

    def __init__(self, nominal: Nominal, params: LadrcParams | None = None, T: float = 1e-3,
                 *, jit: bool = True):
        params = params or LadrcParams()
        self._s = np.zeros(S_PENDING + 2 * (params.delay + 1))
        super().__init__(nominal, params, T)
        self._k = np.array([self._constant(name) for name in _CONST])
        self._period = _compiled_period() if jit else None

    def _make_leso(self, omega_o: float, T: float) -> Leso:
        return _ArrayLeso(omega_o, T, self._s)

    def _make_servo(self, params: SteeringServoParams) -> SteeringServo:
        return _ArrayServo(params, self._s)

    @property
    def jit(self) -> bool:
        """True when step() runs the compiled period."""
        return self._period is not None

    def _constant(self, name: str) -> float:
        n, p, sv, leso = self.nom, self.par, self.servo, self.leso
        special = {
            "T": self.T, "kappa": n.kappa, "P_n": n.P_n, "I_max": n.I_max, "R_s": n.R_s, "L_q": n.L_q,
            "L_d": n.L_d, "psi_f": n.psi_f, "P_max": p.P_max, "dI_bus": p.dI_bus, "K_pq": self.K_pq,
            "K_pd": self.K_pd, "P_loss_max": p.P_loss_max, "u_dc_ref": self.u_dc_ref,
            "fw_margin": p.fw_margin, "i_regen_on": p.i_regen_on, "omega_regen_off": p.omega_regen_off,
            "omega_regen_on": p.omega_regen_on, "U_warn": p.U_warn, "U_fault_min": p.U_fault_min,
            "U_fault_max": p.U_fault_max, "I_fault": p.I_fault,
            "sv_kp": sv._k_p, "sv_kd": sv._k_d, "sv_ki": sv._k_i, "sv_kt": sv._kt, "sv_imax": sv._i_max,
            "sv_lim": sv._int_limit,
            "hTT": leso._hTT, "l_1": leso.l_1, "l_2": leso.l_2, "l_3": leso.l_3, "a_d": self.a_d,
            "c_2C": self._2_C, "g_psi": self._g_k[0], "g_Ld": self._g_k[1], "g_Rs2": self._g_k[2],
            "g_CL": self._g_k[3], "u_floor": self._g_k[4], "y_ref": self.y_ref, "y_loss": self.y_loss,
            "k_p": self.k_p, "k_d": self.k_d, "half_C": 0.5 * n.C_dc, "omega_ci": p.omega_ci,
            "n_pending": p.delay + 1,
        }
        if name in special:
            return float(special[name])
        return float(getattr(self, "_" + name))  # the constants of ReferenceEcu._precompute

    def step(self, m: Measurement) -> Command:
        period = self._period
        if period is None:
            return LadrcReference.step(self, m)
        mode, u_d, u_q = period(self._s, self._k, m.t, m.u_dc, m.i_q, m.i_d, m.omega_m, m.delta_f,
                                m.delta_cmd, m.v, 1.0 if m.hands_off else 0.0)
        return Command(mode, u_d, u_q)

    def status(self) -> ControllerStatus:
        """LadrcReference.status, its four values read from the state array at once (the
        properties cost ~2 us a call, every EcuStatus frame)."""
        s = self._s
        return ControllerStatus(s.item(S_Z3), math.sqrt(max(s.item(S_Z1), 0.0)), s.item(S_DERATING) != 0.0,
                                int(s.item(S_STATE)))

    @property
    def _pending(self) -> list[tuple[float, float]]:
        s = self._s
        return [(float(s[i]), float(s[i + 1])) for i in range(S_PENDING, len(s), 2)]

    @_pending.setter
    def _pending(self, pending: list[tuple[float, float]]) -> None:
        if 2 * len(pending) != len(self._s) - S_PENDING:
            raise ControllerError(f"LADRC pending commands: {len(pending)} for delay {self.par.delay}")
        for j, (gu, P) in enumerate(pending):
            self._s[S_PENDING + 2 * j] = gu
            self._s[S_PENDING + 2 * j + 1] = P


for _i, _name in enumerate(_STATE):
    if _name not in ("integ", "z1", "z2", "z3"):  # servo.integ, leso.z1..z3
        setattr(LadrcController, _name,
                _state_property(_i, bool if _name in _BOOL else int if _name == "state" else float))
del _i, _name
