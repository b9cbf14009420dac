"""Run figures: one definition of each, one naming scheme, explicit windows.

A name is `<quantity>_<reduction>`, with `_return` appended when its window is the return: from
the first period boundary at or after the release (hil.driver._simulate.Manoeuvre.t_release) to
the end; without the suffix the window is the whole run. Values are SI (V, W, A, rad/s, s, rad,
J); eta_* and capture_gross are in %. PeakFigures computes the streamed ones as the run goes
(the plant's kernel keeps them); trace_figures the few that need the whole trace; run_metrics
the metrics of a plan run, whose JSON_METRICS are the stable fields of `hil run --json`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant_rt import model as M
from plant_rt.plant import Ledger

from ._observers import Observer

_RELEASE_TOL = 1e-9  # s: a release written in decimal (0.1 + 0.2) falls on its period boundary


@dataclass(frozen=True)
class Figure:
    dimension: str  # as hil.plans' units name it: voltage, power, current, angular_rate, time, ...
    window: str  # "run" or "return"
    doc: str


_PEAKS = {  # streamed by PeakFigures, in both windows
    "u_dc_max": Figure("voltage", "run", "highest bus voltage (per-period extremes of the true u_dc)"),
    "P_SAT_peak": Figure("power", "run", "highest power the SAT delivers to the actuator (eq (15) integrand)"),
    "P_SAT_ava_peak": Figure("power", "run", "highest eq (14) shaft power (Fig. 5c's available power)"),
    "P_rec_peak": Figure("power", "run", "highest power the machine returns to the DC bus (>= 0)"),
    "omega_m_peak": Figure("angular_rate", "run", "highest |omega_m|, motor side"),
}
FIGURES: dict[str, Figure] = {
    **_PEAKS,
    "u_dc_min": Figure("voltage", "run", "lowest bus voltage (per-period extremes of the true u_dc)"),
    "i_q_max": Figure("current", "run", "highest i_q"),
    "i_q_min": Figure("current", "run", "lowest i_q"),
    "t_above_U_br": Figure("time", "run", "time with the period's u_dc maximum above U_br"),
    **{f"{k}_return": Figure(f.dimension, "return", f.doc) for k, f in _PEAKS.items()},
    "t_return_90": Figure("time", "return", "from the release until |delta_f| <= 10 % of its value then"),
    "t_return_0p5deg": Figure("time", "return", "from the release until |delta_f| <= 0.5 deg"),
    "t_regen_return": Figure("time", "return", "time in regeneration (T_e omega_m < 0)"),
    "delta_release": Figure("angle", "return", "|delta_f| at the release"),
    "delta_err_rms": Figure("angle", "run", "RMS of delta_f - delta_cmd"),
    "E_rec_gross_return": Figure("energy", "return", "E_rec_gross of the return window's ledger"),
    "E_rec_net_return": Figure("energy", "return", "E_rec_net of the return window's ledger"),
    "eta_rec_return": Figure("ratio", "return", "eta_rec of the return window's ledger, %"),
}

# the stable `metrics` of `hil run --json` (README): ledger terms, figures, node counters
JSON_METRICS = (
    "u_dc_max", "u_dc_min", "E_SAT_ava", "E_rec_gross", "E_rec_net", "E_R", "E_cu", "E_Fe", "E_inv",
    "E_mech", "E_bat", "dE_C", "eta_rec", "eta_steer", "ledger_residual", "frames_tx", "frames_rx",
    "e2e_errors", "deadline_misses", "lateness_p99_us",
)
# the figures among the metrics of a plan run (whole-run window)
PLAN_FIGURES = ("u_dc_max", "u_dc_min", "P_SAT_peak", "P_SAT_ava_peak", "P_rec_peak", "omega_m_peak", "i_q_max",
                "i_q_min")
# node counters in the metrics of a run (PlantStats fields, plus the totals named here)
COUNTER_METRICS = ("frames_tx", "frames_rx", "e2e_errors", "e2e_errors_plant", "e2e_errors_ecu", "cmd_timeouts",
                   "cmd_missed", "safe_state_entries", "saturations", "lockstep_timeouts", "stale_commands",
                   "unexpected_ids", "bad_dlc")


class PeakFigures(Observer):
    """The peak figures of both windows, and the ledger at the return window's start
    (`return_ledger(plant)`). t_release None: no return window. The plant's kernel streams the
    extrema (plant_rt/model.py, E_*): they start afresh at on_start, the return window's at
    t_release, the count of periods above U_br with them (t_above_U_br); nothing per period in
    Python."""

    def __init__(self, t_release: float | None = None) -> None:
        self.t_release = t_release
        self.plant: Any = None
        self.opened = False  # the return window is open
        self.snapshot: np.ndarray | None = None
        self.period = 0.0
        if t_release is None:
            self.before_period = None  # no return window to open: no call a period (overridden())

    def on_start(self, node: Any, ecu: Any = None) -> None:
        self.plant = node.plant
        self.period = getattr(node, "period", 0.0)
        self.plant.reset_extrema()

    def before_period(self, node: Any) -> None:
        if not self.opened and self.t_release is not None and node.t >= self.t_release - _RELEASE_TOL:
            self.opened = True
            node.plant.open_window()
            self.snapshot = node.plant.snapshot()

    def figures(self) -> dict[str, float]:
        r = self.plant.extrema() if self.plant is not None else M.E_START
        out = {"u_dc_max": _finite_or_nan(r[M.E_UMAX]), "u_dc_min": _finite_or_nan(r[M.E_UMIN]),
               "P_SAT_peak": r[M.E_PSAT], "P_SAT_ava_peak": r[M.E_PAVA], "P_rec_peak": max(r[M.E_PREC], 0.0),
               "omega_m_peak": r[M.E_OMEGA], "i_q_max": r[M.E_IQMAX], "i_q_min": r[M.E_IQMIN],
               "t_above_U_br": r[M.E_ABOVE] * self.period}
        if self.opened:
            q = self.plant.extrema(window=True)
            out.update({"u_dc_max_return": _finite_or_nan(q[M.E_UMAX]), "P_SAT_peak_return": q[M.E_PSAT],
                        "P_SAT_ava_peak_return": q[M.E_PAVA], "P_rec_peak_return": max(q[M.E_PREC], 0.0),
                        "omega_m_peak_return": q[M.E_OMEGA]})
        return out

    def return_ledger(self, plant: Any) -> Ledger | None:
        return plant.ledger(since=self.snapshot) if self.snapshot is not None else None


def _finite_or_nan(v: float) -> float:
    return float(v) if math.isfinite(v) else math.nan


def trace_figures(trace: dict[str, np.ndarray], t_release: float | None, period: float,
                  ledger_return: Ledger | None) -> dict[str, float]:
    """The figures that need whole traces (t, delta_f, delta_cmd; regen where recorded)."""
    t = trace["t"]
    out: dict[str, float] = {}
    if len(t) == 0:
        return out
    if "delta_cmd" in trace:
        out["delta_err_rms"] = float(np.sqrt(np.mean((trace["delta_f"] - trace["delta_cmd"]) ** 2)))
    if t_release is None:
        return out
    after = t >= t_release - _RELEASE_TOL
    d = trace["delta_f"]
    d0 = abs(d[after][0]) if after.any() else 0.0
    ret = after & (np.abs(d) <= 0.1 * d0)
    centred = after & (np.abs(d) <= math.radians(0.5))
    out["t_return_90"] = float(t[ret][0] - t_release) if ret.any() else math.nan
    out["t_return_0p5deg"] = float(t[centred][0] - t_release) if centred.any() else math.nan
    if "regen" in trace:
        out["t_regen_return"] = float((after & (trace["regen"] > 0.5)).sum() * period)
    out["delta_release"] = float(d0)
    if ledger_return is not None:
        out["E_rec_gross_return"] = ledger_return.E_rec_gross
        out["E_rec_net_return"] = ledger_return.E_rec_net
        out["eta_rec_return"] = ledger_return.eta_rec
    return out


def run_metrics(ledger: Ledger, peaks: PeakFigures, stats: Any, saturations: int,
                ecu_stats: Any = None) -> dict[str, float]:
    """The metrics of a plan run (assertions' `metric:` names; JSON_METRICS go to --json).
    e2e_errors counts at every receiver the harness runs: the plant's, and the in-process
    ECU's (ecu_stats; None for an ECU elsewhere, which reports none on the bus)."""
    pacing = stats.pacing.as_dict() if stats.pacing else {}
    f = peaks.figures()
    ecu_e2e = {} if ecu_stats is None else {"e2e_errors_ecu": ecu_stats.e2e_error_count}
    return {
        **{k: v for k, v in ledger.as_dict().items() if isinstance(v, (int, float))},
        "u_dc_max": f["u_dc_max"], "u_dc_min": f["u_dc_min"],
        "ledger_residual": ledger.residual, "ledger_residual_rel": ledger.residual_rel,
        "frames_tx": stats.frames_tx, "frames_rx": stats.frames_rx, "e2e_errors": stats.e2e_error_count + ecu_e2e.get("e2e_errors_ecu", 0),
        "e2e_errors_plant": stats.e2e_error_count, **ecu_e2e,
        "deadline_misses": pacing.get("deadline_misses", 0), "lateness_p99_us": pacing.get("lateness_p99_us", 0.0),
        "cmd_timeouts": stats.cmd_timeouts, "cmd_missed": stats.cmd_missed,
        "safe_state_entries": stats.safe_state_entries, "unexpected_ids": stats.unexpected_ids,
        "bad_dlc": stats.bad_dlc, "lockstep_timeouts": stats.lockstep_timeouts,
        "stale_commands": stats.stale_commands, "saturations": saturations,
        **{k: f[k] for k in PLAN_FIGURES[2:]},
    }
