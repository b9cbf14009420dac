"""Plant.truth() (truth_columns of one Plant.record()) and Plant.labels(): the same values, bit
for bit and of the same types, as reading each numpy item; truth_columns of many records (how
the log computes a chunk's truth) the same as truth() of each."""

from __future__ import annotations

import math
import struct

import numpy as np

from plant_rt import model as M
from plant_rt.params import PlantParams
from plant_rt.plant import RECORD, Ledger, Plant, ledger_columns, truth_columns

# truth()'s keys on the state arrays, read item by item as plain floats (ints for the labels)
_AUX = {"T_e": M.A_TE, "tau_a": M.A_TAU_A, "M_zv": M.A_MZV, "M_A": M.A_MA, "tau_f": M.A_TF,
        "alpha_f": M.A_ALPHA_F, "a_y": M.A_AY, "P_SAT": M.A_PSAT, "P_SAT_ava": M.A_PEQ14, "P_ac": M.A_PAC,
        "P_dc": M.A_PDC, "P_inv": M.A_PINV, "P_R": M.A_PR, "duty": M.A_DUTY, "i_src": M.A_ISRC, "u_d": M.A_UD,
        "u_q": M.A_UQ, "i_d_ref": M.A_IDREF, "i_q_ref": M.A_IQREF, "u_dc_max": M.A_UDC_MAX,
        "u_dc_min": M.A_UDC_MIN}
_AUX_INT = {"stage": M.A_STAGE, "quadrant": M.A_QUAD, "regen": M.A_REGEN, "overspeed": M.A_OVERSPEED,
            "diode": M.A_DIODE, "v_sat": M.A_VSAT}
_X = {"u_dc": M.X_UDC, "i_d": M.X_ID, "i_q": M.X_IQ, "delta_f": M.X_DELTA, "ddelta_f": M.X_DDELTA,
      "beta": M.X_BETA, "r": M.X_R}


def _item_by_item(plant: Plant) -> dict:
    a, x, u, p = plant.aux, plant.x, plant.u, plant.p
    out = {"t": float(plant.lg[M.L_T]), "omega_m": float(p[M.P_KAPPA] * x[M.X_DDELTA]),
           "P_rec": float(max(-a[M.A_PDC], 0.0)), "v": float(max(u[M.U_V], p[M.P_VMIN])),
           "brake_request": int(u[M.U_BRREQ] > 0.5)}
    out.update({k: float(a[i]) for k, i in _AUX.items()})
    out.update({k: int(a[i]) for k, i in _AUX_INT.items()})
    out.update({k: float(x[i]) for k, i in _X.items()})
    return out


def _bits(value: float | int) -> bytes | int | str:
    """A float's bits (-0.0 apart from 0.0); any NaN one value (numpy's vector loops may give
    NaN another sign bit than a scalar operation); an int as it is."""
    if not isinstance(value, float):
        return value
    return "nan" if math.isnan(value) else struct.pack("<d", value)


def test_truth_and_labels_equal_the_arrays_read_item_by_item():
    plant = Plant(PlantParams())
    plant.reset(delta0=math.radians(8.0))  # the SAT returns the wheel: the labels change on the way
    plant.set_vehicle_speed(30 / 3.6)
    seen, records, truths = set(), [], []
    for k in range(600):
        plant.command_current(0.0 if k < 300 else -3.0)
        plant.advance(10)
        got, want = plant.truth(), _item_by_item(plant)
        assert set(got) == set(want)
        for key, value in want.items():
            assert type(got[key]) is type(value) and _bits(got[key]) == _bits(value), key
        assert plant.labels() == (got["stage"], got["quadrant"], got["regen"])
        seen.add(plant.labels())
        records.append(plant.record())
        truths.append(got)
    assert len(seen) > 1  # the labels moved
    columns = truth_columns(np.frombuffer(b"".join(records), RECORD))
    assert list(columns) == list(truths[0])  # truth()'s keys, in its order
    for key, col in columns.items():
        assert col.dtype == (np.int64 if type(truths[0][key]) is int else np.float64), key
        assert np.array_equal(col, [t[key] for t in truths], equal_nan=True), key


def _scalar_ledger(lg: np.ndarray, lg0: np.ndarray | None = None) -> dict[str, float]:
    """The Ledger as Ledger.from_arrays computed it before ledger_columns (numpy scalars, one term
    at a time): the reference the vectorized definition is held to, bit for bit."""
    d = lg - lg0 if lg0 is not None else lg.copy()
    if lg0 is None:
        dE_C, dE_kin, dE_mag = lg[M.L_EC] - lg[M.L_EC0], lg[M.L_EK] - lg[M.L_EK0], lg[M.L_EM] - lg[M.L_EM0]
    else:
        dE_C, dE_kin, dE_mag = d[M.L_EC], d[M.L_EK], d[M.L_EM]
    dE_C -= d[M.L_EC_STEP]
    sat, sat_abs = d[M.L_SAT_POS], d[M.L_SAT_NEG]
    rhs = (dE_C + d[M.L_BAT] + d[M.L_LOAD] + d[M.L_CU] + d[M.L_FE] + d[M.L_INV] + d[M.L_MECH]
           + d[M.L_R] + dE_kin + dE_mag + d[M.L_DIST])
    residual = (sat - sat_abs) - rhs
    gross, steer, E_R = d[M.L_GROSS], d[M.L_STEER], d[M.L_R]
    net = gross - E_R
    pct = lambda a, b: 100.0 * a / b if b > 0 else 0.0  # noqa: E731
    return {
        "t": float(d[M.L_T]), "E_SAT_ava": float(sat), "E_SAT_abs": float(sat_abs), "E_SAT_eq14": float(d[M.L_EQ14]),
        "dE_C": float(dE_C), "E_bat": float(d[M.L_BAT]), "E_L": float(d[M.L_LOAD]), "E_cu": float(d[M.L_CU]),
        "E_Fe": float(d[M.L_FE]), "E_inv": float(d[M.L_INV]), "E_mech": float(d[M.L_MECH]), "E_R": float(E_R),
        "dE_kin": float(dE_kin), "dE_mag": float(dE_mag), "E_dist": float(d[M.L_DIST]),
        "E_rec_gross": float(gross), "E_steer": float(steer), "E_rec_net": float(net),
        "eta_rec": float(pct(net, sat)), "eta_steer": float(pct(net, steer)), "capture_gross": float(pct(gross, steer)),
        "residual": float(residual), "residual_rel": float(abs(residual) / sat) if sat > 0 else math.nan,
        "bus_mismatch": float(d[M.L_BUSMISMATCH]), "t_regen": float(d[M.L_REGEN_T]),
    }


def test_the_ledger_equals_its_scalar_definition_bit_for_bit():
    """Ledger.from_arrays (ledger_columns of one array) and ledger_columns of many (the log's
    chunks) against the scalar definition: a moving plant's ledger, whole and in windows since
    snapshots, and arrays with zeros, signs, NaN and infinities."""
    plant = Plant(PlantParams())
    plant.reset(delta0=math.radians(8.0))
    plant.set_vehicle_speed(30 / 3.6)
    rng = np.random.default_rng(7)
    arrays, snaps = [], []
    for k in range(300):
        plant.command_current(0.0 if k < 150 else -3.0)
        plant.advance(10)
        if k % 60 == 0:
            snaps.append(plant.snapshot())
        arrays.append(plant.lg.copy())
    for _ in range(300):
        with np.errstate(over="ignore"):  # some of them infinite on purpose
            lg = rng.normal(size=M.N_L) * rng.choice([0.0, -0.0, 1.0, 1e3, 1e308], size=M.N_L)
        lg[rng.integers(M.N_L, size=2)] = rng.choice([math.nan, math.inf, -math.inf, 0.0], size=2)
        arrays.append(lg)
    for lg0 in (None, *snaps):
        with np.errstate(all="ignore"):
            want = [_scalar_ledger(lg, lg0) for lg in arrays]
            got = [Ledger.from_arrays(lg, lg0).as_dict() for lg in arrays]
            columns = ledger_columns(np.array(arrays), lg0)
        assert list(columns) == list(want[0]) == list(got[0])  # the Ledger's fields, in order
        for w, g, i in zip(want, got, range(len(arrays))):
            for key, value in w.items():
                assert _bits(g[key]) == _bits(value) == _bits(float(columns[key][i])), (key, i)
