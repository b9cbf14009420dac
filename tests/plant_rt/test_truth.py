"""Plant.truth() (truth_columns of one Plant.record()) and Plant.labels(): the same values, bit
for bit and of the same types, as reading each numpy item; truth_columns of many records (how
the log computes a chunk's truth) the same as truth() of each."""

from __future__ import annotations

import math

import numpy as np

from plant_rt import model as M
from plant_rt.params import PlantParams
from plant_rt.plant import RECORD, Plant, truth_columns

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
            assert type(got[key]) is type(value) and (got[key] == value or math.isnan(value) and math.isnan(got[key])), key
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
