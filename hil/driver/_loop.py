"""The closed loop over CAN, driven from one thread: PlantNode and EcuNode on two python-can bus
instances of one channel (python-can's virtual bus by default).

In-process lockstep: the plant publishes tick k, the ECU polls and answers, the plant collects
and advances; nothing waits on a clock, so a run is deterministic for a given seed and as fast as
the code. ecu="external": only the plant runs here and blocks (bounded) on bus.recv for an ECU in
another thread or process on the same channel.
"""

from __future__ import annotations

import itertools
import math
import os
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

import can
import numpy as np

from hil.contract import Contract, load_contract
from hil.controllers.registry import make_controller
from hil.nodes import EcuNode, EcuStats, FaultSet, PlantNode, PlantStats
from plant_rt import model as M
from plant_rt.params import PlantParams
from plant_rt.plant import Ledger, Plant

from ._simulate import Manoeuvre

BusFactory = Callable[[], can.BusABC]

TRACE_FIELDS = (
    "t", "delta_cmd", "delta_f", "omega_m", "i_q", "i_d", "u_dc", "u_dc_max", "u_dc_meas",
    "P_rec", "P_R", "duty", "P_SAT", "T_e", "u_d", "u_q", "regen", "state",
)
# columns of the per-tick record: plant.x, plant.aux, the measurement vector, then two scalars
_NX, _NA, _NS = M.N_X, M.N_A, 6
_C_AUX, _C_MEAS = _NX, _NX + _NA
_C_CMD, _C_STATE, _C_T = _NX + _NA + _NS, _NX + _NA + _NS + 1, _NX + _NA + _NS + 2
_NCOL = _C_T + 1
_channel_ids = itertools.count()


def virtual_bus_factory(channel: str | None = None) -> BusFactory:
    """Each call opens another python-can virtual bus instance on one channel private to this
    factory (so concurrent runs in one process never hear each other)."""
    name = channel or f"sbw-hil-{os.getpid()}-{next(_channel_ids)}-{uuid.uuid4().hex[:8]}"
    return lambda: can.Bus(interface="virtual", channel=name)


def manoeuvre_demand(man: Manoeuvre, repeat: bool = False) -> Callable[[float], tuple[float, float, bool]]:
    """t -> (road-wheel angle demand [rad], vehicle speed [m/s], hands off); repeat: the
    manoeuvre cycles. return_mode "free": the driver lets go at t_release (hands off)."""
    v = man.v_kmh / 3.6
    period = man.duration
    free = man.return_mode == "free"

    def demand(t: float) -> tuple[float, float, bool]:
        if repeat:
            t = math.fmod(t, period)
        return man.delta_ref(t)[0], v, free and t >= man.t_release

    return demand


@dataclass
class LoopResult:
    controller: str
    pacing: str
    seed: int
    trace: dict[str, np.ndarray]  # 1 kHz, one row per period; see TRACE_FIELDS
    ledger: Ledger
    ledger_return: Ledger | None  # from the manoeuvre's release to the end
    plant_stats: PlantStats
    ecu_stats: EcuStats | None  # None when the ECU was external
    figures: dict[str, float] = field(default_factory=dict)
    fault: str | None = None  # why the plant stopped early (controller silent), else None
    wall_s: float = 0.0  # informative (bench); never part of a comparison

    @property
    def periods(self) -> int:
        return len(self.trace["t"])


class _Recorder:
    """tick_hook that copies plant.x, plant.aux and the measurement into one preallocated array
    (three slice copies per tick; the traces are derived with numpy after the run)."""

    def __init__(self, n: int, node_ref: list, t_release: float | None, period: float) -> None:
        self.rec = np.zeros((n, _NCOL))
        self.period = period
        self.i = 0
        self._node = node_ref
        self.t_release = t_release
        self.snapshot: np.ndarray | None = None

    def __call__(self, k: int, plant: Plant, meas: np.ndarray) -> None:
        i = self.i
        if i >= len(self.rec):
            return
        row = self.rec[i]
        row[:_NX] = plant.x
        row[_C_AUX:_C_MEAS] = plant.aux
        row[_C_MEAS:_C_CMD] = meas
        node = self._node[0]
        row[_C_CMD] = node.delta_cmd
        row[_C_STATE] = node.state
        row[_C_T] = k * self.period
        self.i = i + 1
        if self.snapshot is None and self.t_release is not None and plant.lg[M.L_T] >= self.t_release - 1e-9:
            self.snapshot = plant.snapshot()

    def traces(self, params: PlantParams) -> dict[str, np.ndarray]:
        r = self.rec[: self.i]
        x, a, s = r[:, :_NX], r[:, _C_AUX:_C_MEAS], r[:, _C_MEAS:_C_CMD]
        return {
            "t": r[:, _C_T].copy(),
            "delta_cmd": r[:, _C_CMD].copy(),
            "delta_f": x[:, M.X_DELTA].copy(),
            "omega_m": params.steering.kappa * x[:, M.X_DDELTA],
            "i_q": x[:, M.X_IQ].copy(),
            "i_d": x[:, M.X_ID].copy(),
            "u_dc": x[:, M.X_UDC].copy(),
            "u_dc_max": a[:, M.A_UDC_MAX].copy(),
            "u_dc_meas": s[:, 0].copy(),
            "P_rec": np.maximum(-a[:, M.A_PDC], 0.0),
            "P_R": a[:, M.A_PR].copy(),
            "duty": a[:, M.A_DUTY].copy(),
            "P_SAT": a[:, M.A_PSAT].copy(),
            "T_e": a[:, M.A_TE].copy(),
            "u_d": a[:, M.A_UD].copy(),
            "u_q": a[:, M.A_UQ].copy(),
            "regen": a[:, M.A_REGEN].copy(),
            "state": r[:, _C_STATE].copy(),
        }


def run_closed_loop(
    manoeuvre: Manoeuvre,
    controller_name: str | None = "ladrc",
    params: PlantParams | None = None,
    *,
    bus_factory: BusFactory | None = None,
    pacing: str = "lockstep",
    seed: int = 0,
    duration: float | None = None,
    repeat: bool = False,
    ecu: str = "inprocess",
    faults: FaultSet | None = None,
    controller_overrides: dict[str, Any] | None = None,
    contract: Contract | None = None,
    period: float = 1e-3,
    frame_hook: Callable[[str, can.Message], None] | None = None,
    tick_hook: Callable[..., None] | None = None,
    record: bool = True,
    **plant_kw: Any,
) -> LoopResult:
    """Plant + ECU over CAN for one manoeuvre (or `duration` seconds of it, `repeat` cycling it).

    bus_factory() is called once per node (twice in-process, once with ecu="external"); the
    buses it returns are shut down here. Default: a private python-can virtual channel.
    plant_kw go to PlantNode (cmd_timeout_periods, lockstep_timeout_s, silence_abort_periods...).
    frame_hook sees the plant's frames; tick_hook(k, plant, measurement) runs after recording.
    record=False skips the traces (they are then empty; ledgers and stats are complete).
    """
    if ecu not in ("inprocess", "external"):
        raise ValueError(f"ecu must be 'inprocess' or 'external', got {ecu!r}")
    params = params or PlantParams()
    contract = contract or load_contract()
    factory = bus_factory or virtual_bus_factory()
    duration = manoeuvre.duration if duration is None else duration
    n = round(duration / period)
    if n < 1:
        raise ValueError(f"duration {duration} s is shorter than one period")
    controller = None
    if ecu == "inprocess":
        if controller_name is None:
            raise ValueError("an in-process run needs a controller name")
        controller = make_controller(controller_name, params, T=period, **(controller_overrides or {}))

    node_ref: list = []
    rec = _Recorder(n if record else 0, node_ref, manoeuvre.t_release if not repeat else None, period)
    hook: Callable[..., None] | None = rec if record else tick_hook
    if record and tick_hook is not None:
        def hook(k: int, plant: Plant, meas: np.ndarray) -> None:
            rec(k, plant, meas)
            tick_hook(k, plant, meas)

    buses: list[can.BusABC] = []
    try:
        plant_bus = factory()
        buses.append(plant_bus)
        node = PlantNode(plant_bus, contract, params, period=period, pacing=pacing, seed=seed,
                         demand=manoeuvre_demand(manoeuvre, repeat), tick_hook=hook, faults=faults,
                         frame_hook=frame_hook, **plant_kw)
        node_ref.append(node)
        ecu_node = None
        if controller is not None:
            ecu_bus = factory()
            buses.append(ecu_bus)
            ecu_node = EcuNode(ecu_bus, contract, controller, period=period,
                               max_delta_counter=node.codec.messages["EcuCommand"].receiver.max_delta_counter)
        wall0 = time.perf_counter()
        node.start()
        if ecu_node is None:
            while node.k < n and node.step():
                pass
        elif pacing == "lockstep":
            poll, step = ecu_node.poll, node.step
            while node.k < n:
                poll(0.0)
                if not step(0.0, poll):
                    break
        else:
            poll, step = ecu_node.poll, node.step
            while node.k < n:
                poll(0.0)
                if not step():
                    break
        wall = time.perf_counter() - wall0
    finally:
        for b in buses:
            b.shutdown()

    trace = rec.traces(params)
    plant = node.plant
    ledger = plant.ledger()
    ledger_return = plant.ledger(since=rec.snapshot) if rec.snapshot is not None else None
    res = LoopResult(
        controller=controller.name if controller is not None else "external",
        pacing=pacing, seed=seed, trace=trace, ledger=ledger, ledger_return=ledger_return,
        plant_stats=node.stats(), ecu_stats=ecu_node.stats() if ecu_node is not None else None,
        fault=node.fault, wall_s=wall,
    )
    res.figures = figures(res, params, manoeuvre if not repeat else None, period)
    return res


def figures(res: LoopResult, params: PlantParams, man: Manoeuvre | None, period: float = 1e-3) -> dict[str, float]:
    """Headline numbers: u_dc peaks use the per-period maximum of the truth, not the samples."""
    tr = res.trace
    out: dict[str, float] = {}
    if len(tr["t"]) == 0:
        return out
    after = tr["t"] >= man.t_release if man is not None else np.ones(len(tr["t"]), bool)
    lr = res.ledger_return or res.ledger
    out["u_dc_peak_V"] = float(tr["u_dc_max"].max())
    out["u_dc_peak_return_V"] = float(tr["u_dc_max"][after].max()) if after.any() else float("nan")
    out["t_above_U_br_s"] = float((tr["u_dc_max"] > params.bus.U_br).sum() * period)
    out["P_rec_peak_W"] = float(tr["P_rec"].max())
    out["E_R_J"] = res.ledger.E_R
    out["E_rec_gross_return_J"] = lr.E_rec_gross
    out["E_rec_net_return_J"] = lr.E_rec_net
    out["eta_rec_return_pct"] = lr.eta_rec
    out["delta_err_rms_deg"] = float(np.degrees(np.sqrt(np.mean((tr["delta_f"] - tr["delta_cmd"]) ** 2))))
    return out
