"""The plant's physics: one pure step function over flat float64 arrays.

Every state equation lives here, once, with the paper's equation number beside it.  The same
source is used twice: as plain Python (``kernel(jit=False)``, the reference the tests compare
with) and compiled by numba (``kernel(jit=True)``, the fast path).  Arrays instead of objects
so that numba can compile it and one call can advance many internal steps.

Sign conventions (docs/model.md): delta_f > 0 is a left steer; the self-aligning torque tau_a is
restoring (same sign as delta_f) and, like every term on the left of eq (4), opposes kappa*T_e.
omega_m = kappa * d(delta_f)/dt.  Electrical powers are positive when the motor draws from the bus
(motoring); P_SAT = -tau_a * d(delta_f)/dt is positive when the SAT does work on the actuator.

Integration: explicit midpoint (RK2) for the mechanical, vehicle and current states with the
inverter voltage held over the PWM period (zero-order hold, as an average-model inverter does);
the DC bus is advanced exactly (exponential of the linear RC part), because the source can be far
stiffer than the 1e-4 s step (R_src*C_dc = 94 us with the defaults).  Ledger powers are taken at
the midpoint state, storage terms from the states themselves, so eq (16) closes to O(h^2).
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

from . import _jit

# ---------------------------------------------------------------- parameter vector
(P_M, P_IZ, P_LF, P_LR, P_CF, P_CR, P_VMIN,
 P_TP, P_XI2, P_D, P_BKP, P_Q, P_FW, P_TAUC, P_EPS, P_SATDYN,
 P_JEQ, P_BEQ, P_KAPPA, P_DMAX, P_KSTOP,
 P_RS, P_LD, P_LQ, P_PSI, P_PN, P_JM, P_BM, P_FM, P_KH, P_KE, P_IMAX,
 P_FSW, P_RON, P_TSW, P_MSV, P_MDI, P_WCC, P_FWK, P_UMARG,
 P_CDC, P_UBR, P_KBR, P_RL, P_SRC, P_USRC, P_RSRC, P_ISRC, P_ICHG, P_DT,
 N_P) = range(51)

# ---------------------------------------------------------------- state vector
X_BETA, X_R, X_DELTA, X_DDELTA, X_ID, X_IQ, X_UDC, X_INTD, X_INTQ, N_X = range(10)

# ---------------------------------------------------------------- input vector (held per call)
# U_MODE: 0 gates off (diode bridge), 1 voltage mode (u_d*, u_q*), 2 current mode (i_d*, i_q*)
# U_BRREQ: 1 while the ECU requests the braking chopper (closed, 100 % duty, besides eq (17))
U_MODE, U_UD, U_UQ, U_ID, U_IQ, U_V, U_TAUD, U_PL, U_SRCON, U_BRREQ, N_U = range(11)

SRC_NONE, SRC_BENCH, SRC_BATTERY = 0, 1, 2
MODE_OFF, MODE_VOLTAGE, MODE_CURRENT = 0, 1, 2

# ---------------------------------------------------------------- ledger accumulators [J, s]
# L_EC_STEP: capacitor energy added by capacitance changes (a fault), not by any power flow
(L_T, L_SAT_POS, L_SAT_NEG, L_MECH, L_FE, L_CU, L_INV, L_DIST, L_R, L_BAT, L_LOAD,
 L_GROSS, L_STEER, L_EQ14, L_REGEN_T, L_BUSMISMATCH,
 L_EC0, L_EK0, L_EM0, L_EC, L_EK, L_EM, L_EC_STEP, N_L) = range(24)

# ---------------------------------------------------------------- auxiliary outputs (last step)
(A_TE, A_OMEGA_M, A_TAU_A, A_MZV, A_MA, A_TF, A_ALPHA_F, A_AY, A_PSAT, A_PEQ14, A_PAC, A_PDC,
 A_PINV, A_DUTY, A_ISRC, A_UD, A_UQ, A_IDREF, A_IQREF, A_STAGE, A_QUAD, A_REGEN, A_OVERSPEED,
 A_DIODE, A_VSAT, A_UDC_MAX, A_UDC_MIN, A_DDDELTA, A_PR, A_NONFINITE, N_A) = range(31)
# A_NONFINITE: 0 while the state is finite, else 1 + the index (X_*) of the first non-finite state

# Extrema over the control periods (each call of step_n with n > 0 is one): u_dc's max and min
# over every step, and at each period's end P_SAT, eq (14)'s P_SAT_ava, the recovered -P_dc,
# |omega_m| and i_q's max and min; and E_ABOVE, the count of periods whose u_dc max is above
# U_br. Two sets in aux after N_A: the run's (A_EXT_RUN, from
# reset_extrema) and a window's (A_EXT_WIN, from open_window; tracked while A_WIN_ON is 1).
# hil's peak figures read them: kept here, the figures cost nothing per period in Python.
E_UMAX, E_UMIN, E_PSAT, E_PAVA, E_PREC, E_OMEGA, E_IQMAX, E_IQMIN, E_ABOVE, N_E = range(10)
E_START = (-math.inf, math.inf, 0.0, 0.0, 0.0, 0.0, -math.inf, math.inf, 0.0)  # what an empty set holds
A_EXT_RUN = N_A
A_EXT_WIN = N_A + N_E
A_WIN_ON = N_A + 2 * N_E
N_AUX = N_A + 2 * N_E + 1  # aux's length
X_NAMES = ("beta", "r", "delta_f", "ddelta_f", "i_d", "i_q", "u_dc", "int_d", "int_q")

# thresholds for the Table 1 labels
EPS_RATE = 0.005  # rad/s road wheel: below this the wheel is "still"
EPS_DELTA = math.radians(0.2)  # rad: below this the wheel is "centred"
EPS_TORQUE = 1e-3  # N m at the motor
EPS_POWER = 0.01  # W: |T_e*omega_m| below this is neither motoring nor regenerating


@register_jitable
def _deriv(beta, r, delta, ddelta, i_d, i_q, u_d, u_q, v, tau_d, p):
    """Time derivatives of (beta, r, delta, ddelta, i_d, i_q) and the powers of the ledger."""
    m = p[P_M]; l_f = p[P_LF]; l_r = p[P_LR]; C_f = p[P_CF]; C_r = p[P_CR]; I_z = p[P_IZ]
    L = l_f + l_r
    # vehicle, 2-DOF bicycle, eqs (1)-(3)
    a11 = -(C_f + C_r) / (m * v)
    a12 = -1.0 - (C_f * l_f - C_r * l_r) / (m * v * v)
    a21 = -(C_f * l_f - C_r * l_r) / I_z
    a22 = -(C_f * l_f * l_f + C_r * l_r * l_r) / (I_z * v)
    b1 = C_f / (m * v)
    b2 = C_f * l_f / I_z
    dbeta = a11 * beta + a12 * r + b1 * delta  # eq (3)
    dr = a21 * beta + a22 * r + b2 * delta  # eq (3)
    alpha_f = delta - beta - l_f * r / v  # front slip angle (small-angle form)
    # self-aligning torque
    trail = p[P_TP] + p[P_XI2]  # pneumatic + caster trail (xi_1 + xi_2)
    if p[P_SATDYN] > 0.5:
        M_zv = trail * C_f * alpha_f  # small-slip form of eq (5): t_p*C_f*alpha_f
    else:
        M_zv = m * v * v * l_r / (L * L + m * (C_r * l_r - C_f * l_f) / (C_f * C_r) * v * v) * trail * delta  # eq (5)
    M_A = 0.5 * p[P_Q] * p[P_D] * math.sin(2.0 * p[P_BKP]) * math.sin(delta)  # eq (6)
    tau_a = M_zv + M_A  # eq (8)
    sgn = min(1.0, max(-1.0, ddelta / p[P_EPS]))  # regularised sgn(): linear inside +-rate_eps
    tau_f = (p[P_FW] * abs(math.sin(delta)) + p[P_TAUC]) * sgn  # eq (9) magnitude + Coulomb, opposing motion
    # road-wheel end stop: a stiff spring beyond delta_max (its energy counts as stored mechanical energy)
    over = abs(delta) - p[P_DMAX]
    tau_stop = p[P_KSTOP] * over * (1.0 if delta > 0 else -1.0) if over > 0 else 0.0
    # PMSM, amplitude-invariant dq frame
    kappa = p[P_KAPPA]; P_n = p[P_PN]; psi = p[P_PSI]; L_d = p[P_LD]; L_q = p[P_LQ]; R_s = p[P_RS]
    omega_m = kappa * ddelta
    omega_e = P_n * omega_m
    T_e = 1.5 * P_n * (psi * i_q + (L_d - L_q) * i_d * i_q)  # eq (13) (+ reluctance term, 0 for L_d = L_q)
    sgn_m = min(1.0, max(-1.0, omega_m / (kappa * p[P_EPS])))
    T_mf = p[P_BM] * omega_m + p[P_FM] * sgn_m  # eq (11): B_m*omega_m + f_m*sgn(omega_m)
    T_fe = p[P_KH] * sgn_m + p[P_KE] * omega_m  # iron loss as a shaft drag torque
    # steering dynamics, eq (4)/(12), with the motor mechanics (10)/(11) reflected through kappa
    J = p[P_JEQ] + kappa * kappa * p[P_JM]
    dd_net = kappa * (T_e - T_mf - T_fe) - tau_a - tau_f - p[P_BEQ] * ddelta - tau_d - tau_stop
    dddelta = dd_net / J  # eq (4)
    # currents, eq (26) (eq (22) has the sign of the omega_r*L_d*i_d term flipped; see model.md);
    # u_d, u_q are the inverter's leg voltages: the switches' on-resistance drops in series
    R = R_s + p[P_RON]
    di_d = (u_d - R * i_d + omega_e * L_q * i_q) / L_d
    di_q = (u_q - R * i_q - omega_e * (L_d * i_d + psi)) / L_q
    # powers
    P_sat = -tau_a * ddelta
    P_mech = (tau_f + p[P_BEQ] * ddelta) * ddelta + T_mf * omega_m
    P_fe = T_fe * omega_m
    P_cu = 1.5 * R_s * (i_d * i_d + i_q * i_q)
    P_dist = tau_d * ddelta
    P_ac = 1.5 * (u_d * i_d + u_q * i_q)  # eq (27): power the inverter legs deliver (machine + conduction)
    # eq (14): power the road-wheel side delivers to the motor shaft, clipped at 0
    P_eq14 = -(tau_a + tau_f + p[P_JEQ] * dddelta + p[P_BEQ] * ddelta) * ddelta
    if P_eq14 < 0.0:
        P_eq14 = 0.0
    a_y = v * (dbeta + r)
    return (dbeta, dr, ddelta, dddelta, di_d, di_q, P_sat, P_mech, P_fe, P_cu, P_dist, P_ac,
            T_e, omega_m, tau_a, M_zv, M_A, tau_f, alpha_f, a_y, P_eq14)


@register_jitable
def _diode_voltage(i_d, i_q, omega_e, psi, L_d, L_q, mag):
    """Average terminal voltage of an uncontrolled bridge: opposes the current at six-step amplitude."""
    i_abs = math.sqrt(i_d * i_d + i_q * i_q)
    if i_abs > 1e-9:
        return -mag * i_d / i_abs, -mag * i_q / i_abs, 1.0
    e_d = -omega_e * L_q * i_q
    e_q = omega_e * (L_d * i_d + psi)
    e_abs = math.sqrt(e_d * e_d + e_q * e_q)
    if e_abs > mag:  # back-EMF above what the bridge blocks: conduction starts
        return mag * e_d / e_abs, mag * e_q / e_abs, 1.0
    return e_d, e_q, 0.0  # blocking: terminal voltage equals the back-EMF, no current


@register_jitable
def _storage(x, p):
    C = p[P_CDC]
    kappa = p[P_KAPPA]
    J = p[P_JEQ] + kappa * kappa * p[P_JM]
    over = abs(x[X_DELTA]) - p[P_DMAX]
    E_stop = 0.5 * p[P_KSTOP] * over * over if over > 0 else 0.0
    E_C = 0.5 * C * x[X_UDC] * x[X_UDC]
    E_K = 0.5 * J * x[X_DDELTA] * x[X_DDELTA] + E_stop
    E_M = 0.75 * (p[P_LD] * x[X_ID] * x[X_ID] + p[P_LQ] * x[X_IQ] * x[X_IQ])
    return E_C, E_K, E_M


@register_jitable
def _labels(delta, ddelta, T_e, omega_m):
    """Table 1 steering stage (0 = centred/idle, 1..4) and PMSM quadrant (0 = none, 1..4)."""
    P_m = T_e * omega_m
    regen = 1.0 if P_m < -EPS_POWER else 0.0  # regenerative: T_e*omega_m < 0
    quad = 0.0
    if abs(omega_m) > EPS_RATE and abs(T_e) > EPS_TORQUE:
        if omega_m > 0:
            quad = 1.0 if T_e > 0 else 2.0
        else:
            quad = 3.0 if T_e < 0 else 4.0
    stage = 0.0
    moving = abs(ddelta) > EPS_RATE
    if moving and delta * ddelta > 0:  # moving away from centre
        stage = 2.0 if P_m < -EPS_POWER else 1.0
    elif moving and delta * ddelta < 0:  # returning towards centre
        stage = 3.0 if P_m < -EPS_POWER else 4.0
    elif abs(delta) > EPS_DELTA:  # holding off-centre
        stage = 4.0
    return stage, quad, regen


@register_jitable
def _step_n(x, u, p, n, lg, aux):
    """Advance the plant n internal steps with inputs u held; accumulate the ledger."""
    h = p[P_DT]
    mode = int(u[U_MODE])
    v = u[U_V] if u[U_V] > p[P_VMIN] else p[P_VMIN]  # eqs (1)-(3) need v > 0
    tau_d = u[U_TAUD]
    P_L = u[U_PL]
    src = int(p[P_SRC]) if u[U_SRCON] > 0.5 else SRC_NONE
    R_s = p[P_RS]; L_d = p[P_LD]; L_q = p[P_LQ]; psi = p[P_PSI]; P_n = p[P_PN]; kappa = p[P_KAPPA]
    C = p[P_CDC]
    I_max = p[P_IMAX]
    udc_max = aux[A_UDC_MAX]
    udc_min = aux[A_UDC_MIN]
    for _k in range(n):
        u_dc = x[X_UDC]
        if u_dc < 1e-3:
            u_dc = 1e-3  # guard divisions; a collapsed bus simply delivers nothing
        i_d = x[X_ID]; i_q = x[X_IQ]
        omega_e = P_n * kappa * x[X_DDELTA]
        u_lim = p[P_MSV] * u_dc  # SVPWM linear range |u_dq| <= u_dc/sqrt(3)
        vsat = 0.0
        diode = 0.0
        id_ref = 0.0
        iq_ref = 0.0
        # ---- inverter voltage for this PWM period (zero-order hold)
        if mode == MODE_VOLTAGE:
            u_d = u[U_UD]; u_q = u[U_UQ]
        elif mode == MODE_CURRENT:
            iq_ref = u[U_IQ]
            id_ref = u[U_ID]
            w = abs(omega_e)
            if p[P_FWK] > 0.5 and w > 1.0:
                # field weakening: the i_d that keeps the steady-state voltage on u_margin*u_lim
                rad = (p[P_UMARG] * u_lim / w) ** 2 - (L_q * iq_ref) ** 2
                id_fw = (math.sqrt(rad) - psi) / L_d if rad > 0 else -psi / L_d
                if id_fw < id_ref:
                    id_ref = id_fw
            if id_ref < -I_max:
                id_ref = -I_max
            iq_lim = math.sqrt(max(I_max * I_max - id_ref * id_ref, 0.0))
            if iq_ref > iq_lim:
                iq_ref = iq_lim
            elif iq_ref < -iq_lim:
                iq_ref = -iq_lim
            K_p_d = L_d * p[P_WCC]; K_p_q = L_q * p[P_WCC]; K_i = R_s * p[P_WCC]
            e_d = id_ref - i_d; e_q = iq_ref - i_q
            u_d = K_p_d * e_d + x[X_INTD] - omega_e * L_q * i_q  # PI + decoupling of eq (26)
            u_q = K_p_q * e_q + x[X_INTQ] + omega_e * (L_d * i_d + psi)
            mag = math.sqrt(u_d * u_d + u_q * u_q)
            if mag <= u_lim:
                x[X_INTD] += K_i * e_d * h  # integrate only when not saturated (no windup)
                x[X_INTQ] += K_i * e_q * h
        else:
            u_d, u_q, diode = _diode_voltage(i_d, i_q, omega_e, psi, L_d, L_q, p[P_MDI] * u_dc)
        if mode != MODE_OFF:
            mag = math.sqrt(u_d * u_d + u_q * u_q)
            if mag > u_lim:  # voltage limit: scale, keeping the vector's angle
                u_d *= u_lim / mag
                u_q *= u_lim / mag
                vsat = 1.0
        # ---- explicit midpoint step of the mechanical, vehicle and current states
        beta = x[X_BETA]; r = x[X_R]; delta = x[X_DELTA]; dd = x[X_DDELTA]
        k1 = _deriv(beta, r, delta, dd, i_d, i_q, u_d, u_q, v, tau_d, p)
        hh = 0.5 * h
        bm = beta + hh * k1[0]; rm = r + hh * k1[1]; dm = delta + hh * k1[2]; ddm = dd + hh * k1[3]
        idm = i_d + hh * k1[4]; iqm = i_q + hh * k1[5]
        u_dm = u_d; u_qm = u_q
        if mode == MODE_OFF:
            u_dm, u_qm, diode = _diode_voltage(idm, iqm, P_n * kappa * ddm, psi, L_d, L_q, p[P_MDI] * u_dc)
        k2 = _deriv(bm, rm, dm, ddm, idm, iqm, u_dm, u_qm, v, tau_d, p)
        x[X_BETA] = beta + h * k2[0]
        x[X_R] = r + h * k2[1]
        x[X_DELTA] = delta + h * k2[2]
        x[X_DDELTA] = dd + h * k2[3]
        x[X_ID] = i_d + h * k2[4]
        x[X_IQ] = i_q + h * k2[5]
        P_sat = k2[6]; P_mech = k2[7]; P_fe = k2[8]; P_cu = k2[9]; P_dist = k2[10]; P_ac = k2[11]
        # ---- inverter losses (average model): conduction 3*R_on*I_rms^2, switching f_sw*t_sw*u_dc*|i|
        i_abs_m = math.sqrt(idm * idm + iqm * iqm)
        P_cond = 1.5 * p[P_RON] * i_abs_m * i_abs_m
        P_sw = 0.0 if mode == MODE_OFF else 3.0 * p[P_FSW] * p[P_TSW] * u_dc * (2.0 / math.pi) * i_abs_m
        P_inv = P_cond + P_sw
        P_dc = P_ac + P_sw  # power the inverter takes from the bus (P_ac already carries P_cond)
        if mode == MODE_OFF and x[X_ID] * i_d + x[X_IQ] * i_q < 0.0:
            # a diode stops conducting at current zero: clamp a current that would reverse and
            # book the magnetic energy it still held as diode loss, so the ledger stays closed
            lg[L_INV] += 0.75 * (L_d * x[X_ID] * x[X_ID] + L_q * x[X_IQ] * x[X_IQ])
            x[X_ID] = 0.0
            x[X_IQ] = 0.0
        # ---- DC bus, eq (27), advanced exactly: C du/dt = I_c - G u over the step
        duty = p[P_KBR] * (u_dc - p[P_UBR])  # eq (17)
        if u[U_BRREQ] > 0.5:
            duty = 1.0  # requested: the switch closed the whole step (eq (18) books it as E_R)
        elif x[X_UDC] <= p[P_UBR] or duty < 0.0:
            duty = 0.0
        elif duty > 1.0:
            duty = 1.0
        u0 = x[X_UDC]
        i_inv = P_dc / u_dc
        i_L = P_L / u_dc
        G = duty / p[P_RL]
        I_c = -i_inv - i_L
        g_src = 0.0  # linear source conductance used this step
        E_s = 0.0  # source EMF behind g_src
        i_src_const = 0.0  # constant source current into the bus (current-limited regimes)
        if src == SRC_BENCH:
            i_src = (p[P_USRC] - u0) / p[P_RSRC]
            if i_src > p[P_ISRC]:
                i_src_const = p[P_ISRC]
            elif i_src > 0.0:
                # conducting unless the bus would be driven above the set point this step
                u_inf = (I_c + p[P_USRC] / p[P_RSRC]) / (G + 1.0 / p[P_RSRC])
                if u_inf < p[P_USRC]:
                    g_src = 1.0 / p[P_RSRC]
                    E_s = p[P_USRC]
        elif src == SRC_BATTERY:
            i_b = (u0 - p[P_USRC]) / p[P_RSRC]  # current into the battery
            if i_b > p[P_ICHG]:
                i_src_const = -p[P_ICHG]
            elif i_b < -p[P_ISRC]:
                i_src_const = p[P_ISRC]
            else:
                g_src = 1.0 / p[P_RSRC]
                E_s = p[P_USRC]
        G_t = G + g_src
        I_t = I_c + g_src * E_s + i_src_const
        a = G_t / C
        if a * h > 1e-12:
            u_inf = I_t / G_t
            ex = math.exp(-a * h)
            du0 = u0 - u_inf
            u1 = u_inf + du0 * ex
            int_u = u_inf * h + du0 * (1.0 - ex) / a
            int_u2 = u_inf * u_inf * h + 2.0 * u_inf * du0 * (1.0 - ex) / a + du0 * du0 * (1.0 - ex * ex) / (2.0 * a)
        else:
            s = I_t / C
            u1 = u0 + s * h
            int_u = u0 * h + 0.5 * s * h * h
            int_u2 = u0 * u0 * h + u0 * s * h * h + s * s * h * h * h / 3.0
        if u1 < 0.0:
            u1 = 0.0  # an emptied capacitor: the bus cannot reverse (undervoltage; the ledger flags it)
        x[X_UDC] = u1
        E_R = G * int_u2  # eq (19) over the step, with D held
        E_bat = g_src * (int_u2 - E_s * int_u) - i_src_const * int_u  # energy into the source
        E_load = i_L * int_u
        E_inv_bus = i_inv * int_u  # what the bus gave the inverter (vs h*P_dc: numerical mismatch)
        # ---- ledger
        lg[L_T] += h
        if P_sat > 0.0:
            lg[L_SAT_POS] += h * P_sat
        else:
            lg[L_SAT_NEG] -= h * P_sat
        lg[L_MECH] += h * P_mech
        lg[L_FE] += h * P_fe
        lg[L_CU] += h * P_cu
        lg[L_INV] += h * P_inv
        lg[L_DIST] += h * P_dist
        lg[L_R] += E_R
        lg[L_BAT] += E_bat
        lg[L_LOAD] += E_load
        if P_dc < 0.0:
            lg[L_GROSS] -= h * P_dc  # eq. after (16): u_dc * i_dc,rec
        else:
            lg[L_STEER] += h * P_dc
        lg[L_EQ14] += h * k2[20]
        lg[L_BUSMISMATCH] += E_inv_bus - h * P_dc
        stage, quad, regen = _labels(x[X_DELTA], x[X_DDELTA], k2[12], k2[13])
        if regen > 0.5:
            lg[L_REGEN_T] += h
        if u1 > udc_max:
            udc_max = u1
        if u1 < udc_min:
            udc_min = u1
        # ---- auxiliary outputs of this step
        aux[A_TE] = k2[12]; aux[A_OMEGA_M] = k2[13]; aux[A_TAU_A] = k2[14]; aux[A_MZV] = k2[15]
        aux[A_MA] = k2[16]; aux[A_TF] = k2[17]; aux[A_ALPHA_F] = k2[18]; aux[A_AY] = k2[19]
        aux[A_PSAT] = P_sat; aux[A_PEQ14] = k2[20]; aux[A_PAC] = P_ac; aux[A_PDC] = P_dc
        aux[A_PINV] = P_inv; aux[A_DUTY] = duty; aux[A_PR] = E_R / h
        aux[A_ISRC] = -(E_bat / int_u) if int_u > 0 else 0.0
        aux[A_UD] = u_d; aux[A_UQ] = u_q; aux[A_IDREF] = id_ref; aux[A_IQREF] = iq_ref
        aux[A_STAGE] = stage; aux[A_QUAD] = quad; aux[A_REGEN] = regen
        aux[A_OVERSPEED] = 1.0 if abs(omega_e) * psi > u_lim else 0.0
        aux[A_DIODE] = diode; aux[A_VSAT] = vsat; aux[A_DDDELTA] = k2[3]
    aux[A_UDC_MAX] = udc_max
    aux[A_UDC_MIN] = udc_min
    E_C, E_K, E_M = _storage(x, p)
    lg[L_EC] = E_C; lg[L_EK] = E_K; lg[L_EM] = E_M
    if n > 0:  # a period (n = 0 is a sample of the state, no period)
        omega = abs(kappa * x[X_DDELTA])
        _extrema(aux, A_EXT_RUN, omega, x[X_IQ], p[P_UBR])
        if aux[A_WIN_ON] > 0.5:
            _extrema(aux, A_EXT_WIN, omega, x[X_IQ], p[P_UBR])


@register_jitable
def _extrema(aux, o, omega, i_q, U_br):
    """The period just stepped into the set of extrema at aux[o:o + N_E]."""
    if aux[A_UDC_MAX] > U_br:
        aux[o + E_ABOVE] += 1.0
    if aux[A_UDC_MAX] > aux[o + E_UMAX]:
        aux[o + E_UMAX] = aux[A_UDC_MAX]
    if aux[A_UDC_MIN] < aux[o + E_UMIN]:
        aux[o + E_UMIN] = aux[A_UDC_MIN]
    if aux[A_PSAT] > aux[o + E_PSAT]:
        aux[o + E_PSAT] = aux[A_PSAT]
    if aux[A_PEQ14] > aux[o + E_PAVA]:
        aux[o + E_PAVA] = aux[A_PEQ14]
    if -aux[A_PDC] > aux[o + E_PREC]:
        aux[o + E_PREC] = -aux[A_PDC]
    if omega > aux[o + E_OMEGA]:
        aux[o + E_OMEGA] = omega
    if i_q > aux[o + E_IQMAX]:
        aux[o + E_IQMAX] = i_q
    if i_q < aux[o + E_IQMIN]:
        aux[o + E_IQMIN] = i_q


# ---------------------------------------------------------------- sensors (sampled per control period)
S_UDC, S_IQ, S_ID, S_OMEGA, S_DELTA_DEG, S_V_KMH, N_S = range(7)


@register_jitable
def _sample(x, p, u, noise, row, q, offset, stuck, out):
    """Measure the state: truth + noise[row] + offset, replaced by stuck (if not nan), quantised by q."""
    out[S_UDC] = x[X_UDC]
    out[S_IQ] = x[X_IQ]
    out[S_ID] = x[X_ID]
    out[S_OMEGA] = p[P_KAPPA] * x[X_DDELTA]
    out[S_DELTA_DEG] = x[X_DELTA] * (180.0 / math.pi)
    out[S_V_KMH] = (u[U_V] if u[U_V] > 0.0 else 0.0) * 3.6
    for k in range(N_S):
        v = out[k] + noise[row, k] + offset[k]
        if stuck[k] == stuck[k]:  # not nan: a stuck-value fault
            v = stuck[k]
        if q[k] > 0.0:
            w = v / q[k] + 0.5
            if abs(w) < 4.5e15:  # beyond 2**52 a double is already whole (and floor's int would wrap)
                w = math.floor(w)
            v = w * q[k]
        out[k] = v


@register_jitable
def _period(x, u, p, n, lg, aux, noise, row, cfg):
    """One control period: reset the period extrema, n internal steps, then sample the sensors."""
    aux[A_UDC_MAX] = x[X_UDC]
    aux[A_UDC_MIN] = x[X_UDC]
    _step_n(x, u, p, n, lg, aux)
    _sample(x, p, u, noise, row, cfg[0], cfg[1], cfg[2], cfg[3])  # q, offset, stuck, out
    aux[A_NONFINITE] = 0.0
    for i in range(N_X):
        if not math.isfinite(x[i]):  # a model that blew up: the node stops the run here
            aux[A_NONFINITE] = i + 1.0
            break


# The state arrays one after the other in one buffer, in the order of plant.py's RECORD (x, aux,
# u, p, lg): the period kernel takes the buffer (one array to unbox instead of five, ~1 us a
# period) and a log record is its bytes.
O_AUX = N_X
O_U = O_AUX + N_AUX
O_P = O_U + N_U
O_L = O_P + N_P
N_STATE = O_L + N_L


def state_views(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, aux, u, p, lg): the views of a state buffer of N_STATE floats."""
    return s[:O_AUX], s[O_AUX:O_U], s[O_U:O_P], s[O_P:O_L], s[O_L:N_STATE]


def _period_state(s, n, noise, row, cfg):
    """_period on the arrays of one state buffer."""
    _period(s[:O_AUX], s[O_U:O_P], s[O_P:O_L], n, s[O_L:N_STATE], s[O_AUX:O_U], noise, row, cfg)


def _build(numba, cache: bool) -> tuple[object, object, object]:
    """(step_n, sample, period) compiled by numba; period as its entry point (plant_rt._jit)."""
    # module-level functions (no closures), so numba's on-disk cache finds them again in the
    # next process; the helpers they call are register_jitable, i.e. plain Python for jit=False
    nj = numba.njit(cache=cache, **_jit.options("[('error_model', 'numpy')]"))  # this file changes with them
    step_n, sample, period = nj(_step_n), nj(_sample), nj(_period_state)
    # compile (or load from numba's on-disk cache) now, on dummy arrays with n = 0
    state = np.zeros(N_STATE)
    x, aux, u, p, lg = state_views(state)
    p[P_DT] = 1e-4
    noise = np.zeros((1, N_S))
    cfg = np.zeros((4, N_S))
    step_n(x, u, p, 0, lg, aux)
    sample(x, p, u, noise, 0, cfg[0], cfg[1], cfg[2], cfg[3])
    period(state, 0, noise, 0, cfg)
    return step_n, sample, _jit.entry(period)  # Plant calls period on its own buffers only


def _kernels(jit: bool) -> tuple[object, object, object]:
    """(step_n, sample, period): compiled by numba (jit, where numba runs), else the plain Python."""
    fns = _jit.compiled("plant_rt.model", _build) if jit else None
    return fns or (_step_n, _sample, _period_state)


def kernel(jit: bool = True):
    """The step function: numba-compiled (jit=True) or the plain-Python reference (jit=False)."""
    return _kernels(jit)[0]


def sampler(jit: bool = True):
    return _kernels(jit)[1]


def period_kernel(jit: bool = True):
    """step_n + sensor sampling in one call (one dispatch per control period on the hot path), on
    a state buffer: period(state, n, noise, row, cfg)."""
    return _kernels(jit)[2]


def new_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(N_X), np.zeros(N_U), np.zeros(N_L), np.zeros(N_AUX)
