"""The one driver: `run_loop` steps a plant node, and the ECU node when it runs in this thread,
over a bus, and calls its observers (hil.driver._observers). Plans (hil.plans), the tests and
the benchmarks all run through it; what a run records is the observers' business.

In-process lockstep (PX4 SITL style): the plant publishes tick k, the ECU polls and answers, the
plant collects that answer and advances; nothing waits on a clock, so a run is deterministic for
a given seed and as fast as the code. With no ECU node the plant waits (bounded) on bus.recv for
an ECU in another thread, process or box on the same bus.
"""

from __future__ import annotations

import itertools
import math
import os
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import can
import numpy as np

from hil.contract import Contract, load_contract
from hil.controllers.base import Controller
from hil.controllers.registry import make_controller
from hil.errors import ControllerSilent
from hil.nodes import EcuNode, EcuStats, FaultSet, PlantNode, PlantStats
from plant_rt.params import PlantParams
from plant_rt.plant import Ledger

from ._figures import PeakFigures, trace_figures
from ._observers import Observer, TraceRecorder, frame_fanout, overridden
from ._simulate import TRACE_FIELDS, Manoeuvre

BusFactory = Callable[[], can.BusABC]
_channel_ids = itertools.count()


@dataclass
class LoopEnd:
    periods: int  # periods the plant ran
    stopped: bool  # the caller's stop() ended the run
    fault: str | None  # why the plant node stopped early (controller silent), else None
    wall_s: float  # informative (bench); never part of a comparison


def run_loop(node: PlantNode, ecu: EcuNode | None, n_periods: int, observers: Sequence[Observer] = (), *,
             stop: Callable[[], bool] | None = None, pump_wait_s: float = 0.0,
             alive_timeout_s: float | None = None) -> LoopEnd:
    """Run until n_periods, a stopped plant node, or stop() returns True.

    pump_wait_s: how long the plant waits for the in-process ECU's answer to reach its socket
    (0 on python-can's virtual bus, where the answer is queued when poll() returns). With no ECU
    node and alive_timeout_s given, the first answer must come within it (ControllerSilent)."""
    before, after = overridden(observers, "before_period"), overridden(observers, "after_period")
    for o in observers:
        o.on_start(node, ecu)
    wall0 = time.perf_counter()
    stopped = False
    try:
        node.start()
        if ecu is None and alive_timeout_s is not None and not node.wait_for_ecu(alive_timeout_s):
            c = node.contract
            raise ControllerSilent(f"no {c.role('command').name} answered {c.role('tick').name} within "
                                   f"{alive_timeout_s:g} s")
        poll = ecu.poll if ecu is not None else None
        pump = poll if node.lockstep else None
        step = node.step
        while node.k < n_periods:
            for f in before:
                f(node)
            if poll is not None:
                poll(0.0)
            if not (step(pump_wait_s, pump) if pump is not None else step()):
                break
            for f in after:
                f(node)
            if stop is not None and stop():
                stopped = True
                break
    finally:
        try:
            node.finish()  # the run protocol's stop (or reset), seen by the observers' frame hook
        except can.CanError:
            pass  # a bus gone bad: the run's own error says so
        for o in observers:
            o.stop()
    return LoopEnd(node.k, stopped, node.fault, time.perf_counter() - wall0)


# ------------------------------------------------------------------------------------ nodes

def virtual_bus_factory(channel: str | None = None, **kw: Any) -> BusFactory:
    """Each call opens another python-can virtual bus instance on one channel private to this
    factory (so concurrent runs in one process never hear each other); kw go to can.Bus."""
    name = channel or f"sbw-hil-{os.getpid()}-{next(_channel_ids)}-{uuid.uuid4().hex[:8]}"
    return lambda: can.Bus(interface="virtual", channel=name, **kw)


@dataclass
class Nodes:
    """The plant node and, in-process, the ECU node, each on its own bus from one factory."""

    plant: PlantNode
    ecu: EcuNode | None
    buses: list[can.BusABC] = field(default_factory=list)

    def close(self) -> None:
        for b in self.buses:
            try:
                b.shutdown()
            except Exception:  # noqa: BLE001 - a failing shutdown must not hide the run's outcome
                pass


def open_nodes(factory: BusFactory, contract: Contract, params: PlantParams, controller: Controller | None,
               observers: Iterable[Observer] = (), **plant_kw: Any) -> Nodes:
    """Open the buses and build the nodes; the observers' frame hooks go to the plant node.
    plant_kw go to PlantNode (period, pacing, seed, demand, faults, pacer, timeouts...)."""
    buses: list[can.BusABC] = []
    try:
        buses.append(factory())
        plant = PlantNode(buses[0], contract, params, frame_hook=frame_fanout(observers), **plant_kw)
        ecu = None
        if controller is not None:
            buses.append(factory())
            ecu = EcuNode(buses[1], contract, controller, period=plant.period,
                          max_delta_counter=plant.codec.receiver(contract.role("command").name).max_delta_counter)
    except BaseException:
        Nodes(None, None, buses).close()  # type: ignore[arg-type]
        raise
    return Nodes(plant, ecu, buses)


# ------------------------------------------------------------------------------------ a manoeuvre

LOOP_FIELDS = ("u_dc_meas", "state")  # what the plant node adds to a manoeuvre's TRACE_FIELDS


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
    trace: dict[str, np.ndarray]  # one row per period: TRACE_FIELDS + LOOP_FIELDS
    ledger: Ledger
    ledger_return: Ledger | None  # the return window (hil.driver._figures)
    plant_stats: PlantStats
    ecu_stats: EcuStats | None  # None when the ECU was external
    figures: dict[str, float] = field(default_factory=dict)  # hil.driver._figures.FIGURES
    fault: str | None = None  # why the plant stopped early (controller silent), else None
    wall_s: float = 0.0  # informative (bench); never part of a comparison

    @property
    def periods(self) -> int:
        return len(self.trace["t"])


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
    observers: Sequence[Observer] = (),
    record: bool = True,
    **plant_kw: Any,
) -> LoopResult:
    """Plant + ECU over CAN for one manoeuvre (or `duration` seconds of it, `repeat` cycling it),
    through run_loop with a TraceRecorder of TRACE_FIELDS + LOOP_FIELDS (none with record=False),
    and the PeakFigures.

    bus_factory() is called once per node (twice in-process, once with ecu="external"); the
    buses are shut down here. Default: a private python-can virtual channel. plant_kw go to
    PlantNode. record=False records no traces (ledgers, figures and stats are complete).
    """
    if ecu not in ("inprocess", "external"):
        raise ValueError(f"ecu must be 'inprocess' or 'external', got {ecu!r}")
    params = params or PlantParams()
    duration = manoeuvre.duration if duration is None else duration
    n = round(duration / period)
    if n < 1:
        raise ValueError(f"duration {duration} s is shorter than one period")
    controller = None
    if ecu == "inprocess":
        if controller_name is None:
            raise ValueError("an in-process run needs a controller name")
        controller = make_controller(controller_name, params, T=period, **(controller_overrides or {}))
    t_release = None if repeat else manoeuvre.t_release
    rec = TraceRecorder((*TRACE_FIELDS[1:], *LOOP_FIELDS) if record else (), n if record else 0)
    peaks = PeakFigures(t_release)
    obs = [rec, peaks, *observers] if record else [peaks, *observers]  # nothing to record: no rec
    nodes = open_nodes(bus_factory or virtual_bus_factory(), contract or load_contract(), params, controller, obs,
                       period=period, pacing=pacing, seed=seed, demand=manoeuvre_demand(manoeuvre, repeat),
                       faults=faults, **plant_kw)
    try:
        end = run_loop(nodes.plant, nodes.ecu, n, obs)
    finally:
        nodes.close()
    node = nodes.plant
    trace = rec.traces()
    ledger_return = peaks.return_ledger(node.plant)
    res = LoopResult(
        controller=controller.name if controller is not None else "external", pacing=pacing, seed=seed,
        trace=trace, ledger=node.plant.ledger(), ledger_return=ledger_return, plant_stats=node.stats(),
        ecu_stats=nodes.ecu.stats() if nodes.ecu is not None else None, fault=end.fault, wall_s=end.wall_s,
        figures={**peaks.figures(), **trace_figures(trace, t_release, period, ledger_return)},
    )
    return res
