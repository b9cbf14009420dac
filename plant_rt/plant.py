"""The plant as an object: parameters packed once, state advanced by the kernel, ledger read out.

The simulation loop lives elsewhere (hil.driver._simulate, hil.nodes._plant); this class only owns the
arrays and knows how to translate between the dataclasses and the kernel's flat vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from . import model as M
from .params import PlantParams, front_axle_load, validate

if TYPE_CHECKING:
    from .sensors import SensorModel

_SRC_CODE = {"none": M.SRC_NONE, "bench": M.SRC_BENCH, "battery": M.SRC_BATTERY}


def pack_params(p: PlantParams) -> np.ndarray:
    validate(p)
    a = np.zeros(M.N_P)
    v, s, st, mo, inv, b = p.vehicle, p.sat, p.steering, p.pmsm, p.inverter, p.bus
    a[M.P_M], a[M.P_IZ], a[M.P_LF], a[M.P_LR], a[M.P_CF], a[M.P_CR], a[M.P_VMIN] = (
        v.m, v.I_z, v.l_f, v.l_r, v.C_f, v.C_r, v.v_min)
    a[M.P_TP], a[M.P_XI2], a[M.P_D], a[M.P_BKP], a[M.P_Q] = s.t_p, s.xi_2, s.D, s.beta_kp, front_axle_load(p)
    a[M.P_FW], a[M.P_TAUC], a[M.P_EPS], a[M.P_SATDYN] = s.F_w, s.tau_c, s.rate_eps, float(s.dynamic)
    a[M.P_JEQ], a[M.P_BEQ], a[M.P_KAPPA], a[M.P_DMAX], a[M.P_KSTOP] = (
        st.J_eq, st.B_eq, st.kappa, st.delta_max, st.K_stop)
    a[M.P_RS], a[M.P_LD], a[M.P_LQ], a[M.P_PSI], a[M.P_PN] = mo.R_s, mo.L_d, mo.L_q, mo.psi_f, mo.P_n
    a[M.P_JM], a[M.P_BM], a[M.P_FM], a[M.P_KH], a[M.P_KE], a[M.P_IMAX] = (
        mo.J_m, mo.B_m, mo.f_m, mo.k_h, mo.k_e, mo.I_max)
    a[M.P_FSW], a[M.P_RON], a[M.P_TSW], a[M.P_MSV], a[M.P_MDI] = inv.f_sw, inv.R_on, inv.t_sw, inv.m_svpwm, inv.m_diode
    a[M.P_WCC], a[M.P_FWK], a[M.P_UMARG] = inv.omega_cc, float(inv.field_weakening), inv.u_margin
    a[M.P_CDC], a[M.P_UBR], a[M.P_KBR], a[M.P_RL] = b.C_dc, b.U_br, b.K_br, b.R_L
    a[M.P_SRC], a[M.P_USRC], a[M.P_RSRC], a[M.P_ISRC], a[M.P_ICHG] = (
        _SRC_CODE[b.source], b.U_src, b.R_src, b.I_src_max, b.I_chg_max)
    a[M.P_DT] = p.dt
    return a


@dataclass(frozen=True)
class Ledger:
    """Energy accounting of eqs (14)-(19) and the definitions after (16), in J (eta in %).

    Eq (16) as printed omits the kinetic and magnetic storage and the LV load, and counts the
    source only as a sink; here every term is signed and present, so the balance closes:
      E_SAT_ava - E_SAT_abs = dE_C + E_bat + E_L + E_cu + E_Fe + E_inv + E_mech + E_R
                              + dE_kin + dE_mag + E_dist + residual
    E_bat < 0 means the low-voltage source delivered energy.  See docs/model.md.
    """

    t: float
    E_SAT_ava: float  # SAT work done on the actuator (positive part of P_SAT), eq (15)
    E_SAT_abs: float  # actuator work done against the SAT (steering out)
    E_SAT_eq14: float  # integral of eq (14)'s clipped shaft power (what Fig. 5c plots as available)
    dE_C: float
    E_bat: float
    E_L: float
    E_cu: float
    E_Fe: float
    E_inv: float
    E_mech: float
    E_R: float
    dE_kin: float
    dE_mag: float
    E_dist: float
    E_rec_gross: float  # integral of u_dc*i_dc,rec (regenerative DC current)
    E_steer: float  # electrical energy the actuator drew from the bus
    E_rec_net: float  # E_rec_gross - E_R: what the LV system kept
    eta_rec: float  # E_rec_net / E_SAT_ava, %
    eta_steer: float  # E_rec_net / E_steer, %
    capture_gross: float  # E_rec_gross / E_steer, % (Fig. 9b's "captured share")
    residual: float  # of the closed eq (16)
    residual_rel: float  # |residual| / E_SAT_ava: the closure's magnitude (nan when E_SAT_ava == 0)
    bus_mismatch: float  # inverter energy seen by the bus minus seen by the machine (numerical)
    t_regen: float  # time with T_e*omega_m < 0

    @staticmethod
    def from_arrays(lg: np.ndarray, lg0: np.ndarray | None = None) -> "Ledger":
        """Ledger of the run so far, or of the window since the snapshot lg0."""
        return Ledger(**{k: v.item() for k, v in ledger_columns(lg[None, :], lg0).items()})

    def as_dict(self) -> dict[str, float]:
        # flat floats: a shallow dict (dataclasses.asdict deep-copies, ~15x slower; the run log
        # takes one every 50 ms)
        return {name: getattr(self, name) for name in _LEDGER_FIELDS}

    def table(self) -> str:
        rows = [
            ("E_SAT_ava", self.E_SAT_ava, "SAT work on the actuator, eq (15)"),
            ("E_SAT_abs", self.E_SAT_abs, "actuator work against the SAT (steer-out)"),
            ("E_SAT_eq14", self.E_SAT_eq14, "eq (14) shaft power, integrated"),
            ("dE_C", self.dE_C, "DC-link capacitor"),
            ("E_bat", self.E_bat, "into the LV source (< 0: source delivered)"),
            ("E_L", self.E_L, "LV load"),
            ("E_cu", self.E_cu, "PMSM copper loss"),
            ("E_Fe", self.E_Fe, "PMSM iron loss"),
            ("E_inv", self.E_inv, "inverter conduction + switching"),
            ("E_mech", self.E_mech, "friction and damping"),
            ("E_R", self.E_R, "braking resistor, eq (19)"),
            ("dE_kin", self.dE_kin, "kinetic (steering + rotor)"),
            ("dE_mag", self.dE_mag, "magnetic (stator inductance)"),
            ("E_dist", self.E_dist, "work against tau_d"),
            ("E_rec_gross", self.E_rec_gross, "regenerative DC energy"),
            ("E_steer", self.E_steer, "actuator electrical consumption"),
            ("E_rec_net", self.E_rec_net, "gross minus E_R"),
            ("residual", self.residual, "eq (16) closure error"),
        ]
        out = [f"{'term':<12} {'J':>12}  meaning"]
        out += [f"{n:<12} {v:>12.5f}  {m}" for n, v, m in rows]
        out.append(f"{'eta_rec':<12} {self.eta_rec:>11.2f}%  E_rec_net / E_SAT_ava")
        out.append(f"{'eta_steer':<12} {self.eta_steer:>11.2f}%  E_rec_net / E_steer")
        out.append(f"{'residual_rel':<12} {100 * self.residual_rel:>11.5f}%  |residual| / E_SAT_ava")
        return "\n".join(out)


def ledger_columns(lg: np.ndarray, lg0: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The Ledger of N ledger arrays at once, (N, N_L) in (a log's records, RECORD's "lg"), or
    of each since the snapshot lg0: field -> N values, in the Ledger's order. The one
    definition of its terms (Ledger.from_arrays is this for one array)."""
    d = lg - lg0 if lg0 is not None else lg
    if lg0 is None:
        dE_C, dE_kin, dE_mag = lg[:, M.L_EC] - lg[:, M.L_EC0], lg[:, M.L_EK] - lg[:, M.L_EK0], lg[:, M.L_EM] - lg[:, M.L_EM0]
    else:
        dE_C, dE_kin, dE_mag = d[:, M.L_EC], d[:, M.L_EK], d[:, M.L_EM]
    dE_C = dE_C - d[:, M.L_EC_STEP]  # a capacitance change is not an energy flow
    sat, sat_abs = d[:, M.L_SAT_POS], d[:, M.L_SAT_NEG]
    rhs = (dE_C + d[:, M.L_BAT] + d[:, M.L_LOAD] + d[:, M.L_CU] + d[:, M.L_FE] + d[:, M.L_INV] + d[:, M.L_MECH]
           + d[:, M.L_R] + dE_kin + dE_mag + d[:, M.L_DIST])
    residual = (sat - sat_abs) - rhs
    gross, steer, E_R = d[:, M.L_GROSS], d[:, M.L_STEER], d[:, M.L_R]
    net = gross - E_R
    with np.errstate(divide="ignore", invalid="ignore"):  # the quotients are taken where b > 0 only
        def pct(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.where(b > 0, 100.0 * a / b, 0.0)

        residual_rel = np.where(sat > 0, np.abs(residual) / sat, math.nan)
        return {
            "t": d[:, M.L_T], "E_SAT_ava": sat, "E_SAT_abs": sat_abs, "E_SAT_eq14": d[:, M.L_EQ14],
            "dE_C": dE_C, "E_bat": d[:, M.L_BAT], "E_L": d[:, M.L_LOAD], "E_cu": d[:, M.L_CU],
            "E_Fe": d[:, M.L_FE], "E_inv": d[:, M.L_INV], "E_mech": d[:, M.L_MECH], "E_R": E_R,
            "dE_kin": dE_kin, "dE_mag": dE_mag, "E_dist": d[:, M.L_DIST],
            "E_rec_gross": gross, "E_steer": steer, "E_rec_net": net,
            "eta_rec": pct(net, sat), "eta_steer": pct(net, steer), "capture_gross": pct(gross, steer),
            "residual": residual, "residual_rel": residual_rel,
            "bus_mismatch": d[:, M.L_BUSMISMATCH], "t_regen": d[:, M.L_REGEN_T],
        }


STAGE_NAMES = {0: "centred", 1: "I", 2: "II", 3: "III", 4: "IV"}
QUADRANT_NAMES = {0: "-", 1: "QI", 2: "QII", 3: "QIII", 4: "QIV"}


class Plant:
    """Owns the plant arrays. ``advance`` runs the kernel; inputs are set through ``command``."""

    def __init__(self, params: PlantParams | None = None, *, jit: bool = True):
        self.params = params or PlantParams()
        self._step = M.kernel(jit)
        self._period = M.period_kernel(jit)
        self._state = np.zeros(M.N_STATE)  # the five arrays are views of it (RECORD's layout)
        self.x, self.aux, self.u, self.p, self.lg = M.state_views(self._state)
        self.p[:] = pack_params(self.params)
        self._labels = self.aux[M.A_STAGE:M.A_STAGE + 3]  # A_STAGE, A_QUAD, A_REGEN in a row (a view)
        # the inputs the node sets every period, written through a memoryview of u: ~50 against
        # ~100 ns a write for numpy's item assignment (the same conversion of a number to double)
        self._uv = memoryview(self.u)
        self.reset()

    def reset(self, delta0: float = 0.0) -> None:
        self.x[:] = 0.0
        self.x[M.X_UDC] = self.params.bus.u_dc0
        self.x[M.X_DELTA] = delta0
        self.u[:] = 0.0
        self.u[M.U_PL] = self.params.bus.P_L
        self.u[M.U_SRCON] = 1.0
        self.u[M.U_V] = self.params.vehicle.v_min
        self.lg[:] = 0.0
        self.aux[:] = 0.0
        self._restart_storage()
        self.reset_period_extrema()
        self.reset_extrema()

    def _restart_storage(self) -> None:
        # the kernel's own storage terms (end-stop spring included), so the ledger starts closed
        E_C, E_K, E_M = M._storage(self.x, self.p)
        self.lg[M.L_EC0] = self.lg[M.L_EC] = E_C
        self.lg[M.L_EK0] = self.lg[M.L_EK] = E_K
        self.lg[M.L_EM0] = self.lg[M.L_EM] = E_M

    def set_capacitance(self, C_dc: float) -> None:
        """Change C_dc (a fault). Capacitor energy is re-based so the ledger stays closed."""
        old = 0.5 * self.p[M.P_CDC] * self.x[M.X_UDC] ** 2
        self.p[M.P_CDC] = C_dc
        new = 0.5 * C_dc * self.x[M.X_UDC] ** 2
        self.lg[M.L_EC_STEP] += new - old
        self.lg[M.L_EC] = new

    def reset_period_extrema(self) -> None:
        self.aux[M.A_UDC_MAX] = self.x[M.X_UDC]
        self.aux[M.A_UDC_MIN] = self.x[M.X_UDC]

    def reset_extrema(self) -> None:
        """Start the run's extrema afresh (model.py, E_*); the window's closed."""
        self.aux[M.A_EXT_RUN:M.A_EXT_RUN + M.N_E] = M.E_START
        self.aux[M.A_EXT_WIN:M.A_EXT_WIN + M.N_E] = M.E_START
        self.aux[M.A_WIN_ON] = 0.0

    def open_window(self) -> None:
        """Start the window's extrema afresh; the periods from now on go into them too."""
        self.aux[M.A_EXT_WIN:M.A_EXT_WIN + M.N_E] = M.E_START
        self.aux[M.A_WIN_ON] = 1.0

    def extrema(self, window: bool = False) -> tuple[float, ...]:
        """The run's (or the window's) extrema, in the order of model.py's E_* (floats)."""
        o = M.A_EXT_WIN if window else M.A_EXT_RUN
        return tuple(self.aux[o:o + M.N_E].tolist())

    # ---- inputs
    def command_voltage(self, u_d: float, u_q: float) -> None:
        uv = self._uv
        uv[M.U_MODE] = M.MODE_VOLTAGE
        uv[M.U_UD] = u_d
        uv[M.U_UQ] = u_q

    def command_current(self, i_q: float, i_d: float = 0.0) -> None:
        if self.u[M.U_MODE] != M.MODE_CURRENT:
            # fresh integrators: the loop's decoupling feed-forward already carries the back-EMF
            self.x[M.X_INTD] = 0.0
            self.x[M.X_INTQ] = 0.0
        uv = self._uv
        uv[M.U_MODE] = M.MODE_CURRENT
        uv[M.U_IQ] = i_q
        uv[M.U_ID] = i_d

    def gates_off(self) -> None:
        self._uv[M.U_MODE] = M.MODE_OFF

    def set_vehicle_speed(self, v: float) -> None:
        self.u[M.U_V] = v

    def set_load(self, P_L: float) -> None:
        self.u[M.U_PL] = P_L

    def set_source(self, on: bool) -> None:
        self.u[M.U_SRCON] = 1.0 if on else 0.0

    def set_source_kind(self, kind: str) -> None:
        """Switch the LV source model ("bench" | "battery" | "none") during a run."""
        self.p[M.P_SRC] = _SRC_CODE[kind]
        self.set_source(kind != "none")

    def set_brake_request(self, on: bool) -> None:
        """The ECU's chopper request: closed (100 % duty) while on, eq (17) alone while off."""
        self._uv[M.U_BRREQ] = 1.0 if on else 0.0

    def set_disturbance(self, tau_d: float) -> None:
        self.u[M.U_TAUD] = tau_d

    # ---- time
    def advance(self, n: int) -> None:
        self._step(self.x, self.u, self.p, n, self.lg, self.aux)

    def period(self, n: int, sensors: "SensorModel") -> np.ndarray:
        """One control period in one compiled call: n internal steps, then the sensor sample."""
        row = sensors.next_row()
        self._period(self._state, n, sensors.noise, row, sensors.cfg)
        return sensors.out

    @property
    def t(self) -> float:
        return float(self.lg[M.L_T])

    # ---- read-out (truth, before sensors)
    @property
    def u_dc(self) -> float:
        return float(self.x[M.X_UDC])

    @property
    def i_q(self) -> float:
        return float(self.x[M.X_IQ])

    @property
    def i_d(self) -> float:
        return float(self.x[M.X_ID])

    @property
    def delta_f(self) -> float:
        return float(self.x[M.X_DELTA])

    @property
    def omega_m(self) -> float:
        return float(self.p[M.P_KAPPA] * self.x[M.X_DDELTA])

    def truth(self) -> dict[str, float]:
        """The plant's truth now (before sensor noise): truth_columns of one record, as Python
        floats (ints for the labels and flags)."""
        return {k: v.item() for k, v in truth_columns(np.frombuffer(self.record(), RECORD)).items()}

    def record(self) -> bytes:
        """The state arrays as one RECORD: what truth() is computed from. A log keeps one every
        10 ms and computes the truth of a chunk's records at once (truth_columns)."""
        return self._state.tobytes()  # x, aux, u, p, lg one after the other, as RECORD has them

    def labels(self) -> tuple[int, int, int]:
        """(stage, quadrant, regen) of truth(), without building it."""
        s, q, r = self._labels.tolist()
        return int(s), int(q), int(r)

    def labels_key(self) -> bytes:
        """The labels' raw bytes: equal while labels() is (the log tests it every period)."""
        return self._labels.tobytes()

    def ledger(self, since: np.ndarray | None = None) -> Ledger:
        return Ledger.from_arrays(self.lg, since)

    def snapshot(self) -> np.ndarray:
        """Ledger state to open a window: ``plant.ledger(since=snap)``."""
        return self.lg.copy()


_LEDGER_FIELDS = tuple(f.name for f in fields(Ledger))

# Plant.record(): the state arrays one after the other, N of them one structured array
RECORD = np.dtype([("x", "<f8", (M.N_X,)), ("aux", "<f8", (M.N_AUX,)), ("u", "<f8", (M.N_U,)),
                   ("p", "<f8", (M.N_P,)), ("lg", "<f8", (M.N_L,))])
_TRUTH_X = {"u_dc": M.X_UDC, "i_d": M.X_ID, "i_q": M.X_IQ, "delta_f": M.X_DELTA, "ddelta_f": M.X_DDELTA}
_TRUTH_AUX = {
    "T_e": M.A_TE, "tau_a": M.A_TAU_A, "M_zv": M.A_MZV, "M_A": M.A_MA, "tau_f": M.A_TF, "alpha_f": M.A_ALPHA_F,
    "a_y": M.A_AY, "P_SAT": M.A_PSAT, "P_SAT_ava": M.A_PEQ14, "P_ac": M.A_PAC, "P_dc": M.A_PDC,
}
_TRUTH_AUX2 = {"P_inv": M.A_PINV, "P_R": M.A_PR, "duty": M.A_DUTY, "i_src": M.A_ISRC, "u_d": M.A_UD,
               "u_q": M.A_UQ, "i_d_ref": M.A_IDREF, "i_q_ref": M.A_IQREF}
_TRUTH_INT = {"stage": M.A_STAGE, "quadrant": M.A_QUAD, "regen": M.A_REGEN, "overspeed": M.A_OVERSPEED,
              "diode": M.A_DIODE, "v_sat": M.A_VSAT}


def truth_columns(r: np.ndarray) -> dict[str, np.ndarray]:
    """Plant.truth() of N records (RECORD) at once, the one definition of its keys: N values a
    key, float64 (int64 for the labels and flags), in truth()'s order."""
    x, a, u, p = r["x"], r["aux"], r["u"], r["p"]
    out: dict[str, np.ndarray] = {"t": r["lg"][:, M.L_T]}
    out.update({k: x[:, i] for k, i in _TRUTH_X.items()})
    out["omega_m"] = p[:, M.P_KAPPA] * x[:, M.X_DDELTA]
    out["beta"], out["r"] = x[:, M.X_BETA], x[:, M.X_R]
    out.update({k: a[:, i] for k, i in _TRUTH_AUX.items()})
    back = -a[:, M.A_PDC]
    out["P_rec"] = np.where(0.0 > back, 0.0, back)  # max(-P_dc, 0.0), -0.0 and NaN as max keeps them
    out.update({k: a[:, i] for k, i in _TRUTH_AUX2.items()})
    out.update({k: a[:, i].astype(np.int64) for k, i in _TRUTH_INT.items()})
    out["u_dc_max"], out["u_dc_min"] = a[:, M.A_UDC_MAX], a[:, M.A_UDC_MIN]
    v, v_min = u[:, M.U_V], p[:, M.P_VMIN]
    out["v"] = np.where(v_min > v, v_min, v)  # max(v, v_min)
    out["brake_request"] = (u[:, M.U_BRREQ] > 0.5).astype(np.int64)  # the ECU's chopper request the plant applies
    return out
