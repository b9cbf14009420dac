"""A plan's faults and LV events, as the node arms them and as an observer schedules them.

Frame and sensor faults become the plant node's FaultSet (it acts on them at the frame); the
rest (timed plant changes, LV events) are applied by FaultSchedule before the period they start
in, and every fault's start and end is emitted as an event (the log) and kept as onset times.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from hil.driver import Observer
from hil.errors import RunError
from hil.contract import Contract, default_contract
from hil.nodes import SENSOR_INDEX, FaultSet, FrameFault, SensorFault
from plant_rt import model as M

from ._plan import Plan
from ._scenario import CompiledScenario, tick_of

SENSOR_OF_QUANTITY = {"bus_voltage": "u_dc", "current_q": "i_q", "current_d": "i_d", "motor_speed": "omega_m",
                      "steer_angle": "delta_deg", "vehicle_speed": "v_kmh"}

Timed = tuple[int, int, Any]  # (start tick, stop tick, plan fault)


class PlanFaults:
    """A plan's faults as the run injects them: the node's FaultSet (frame and sensor faults),
    the timed plant changes for FaultSchedule, and which plan fault each piece came from."""

    def __init__(self, plan: Plan, contract: Contract | None = None) -> None:
        self.node, self.timed, self.frame_owner = fault_set(plan, contract)
        self.plan_faults = plan.faults
        self.T = plan.control_period

    def idle(self, frames_faulted: list[int], periods: int) -> list[Any]:
        """The plan faults that injected nothing in a run of `periods` periods: a frame fault
        that met no frame, a sensor or plant fault whose start the run never reached."""
        acted: dict[int, bool] = {}
        for owner, n in zip(self.frame_owner, frames_faulted):
            acted[id(owner)] = acted.get(id(owner), False) or n > 0
        out = []
        for f in self.plan_faults:
            if id(f) in acted:
                if not acted[id(f)]:
                    out.append(f)
            elif tick_of(f.at, self.T) >= periods:
                out.append(f)
        return out


def fault_set(plan: Plan, contract: Contract | None = None) -> tuple[FaultSet, list[Timed], list[Any]]:
    """Frame and sensor faults for the node; the rest (timed plant changes) for FaultSchedule;
    the plan fault behind each FrameFault. `contract` (default: the default one) names the ECU's
    messages a silenced controller's frames are."""
    T = plan.control_period
    if any(f.kind in ("silence_controller", "corrupt") for f in plan.faults):
        contract = contract or default_contract()
    frames: list[FrameFault] = []
    owners: list[Any] = []
    sensors: list[SensorFault] = []
    timed: list[Timed] = []
    for f in plan.faults:
        start, stop = tick_of(f.at, T), tick_of(f.end, T)  # the scenario's rule, as the logged edges
        n_frames = len(frames)
        if f.kind in ("drop", "delay", "duplicate", "corrupt"):
            direction = "tx" if f.direction == "plant_to_ecu" else "rx"
            kw: dict[str, Any] = {}
            if f.kind == "delay":
                kw["periods"] = max(1, int(round(f.by / T)))
            if f.kind == "corrupt":
                kw["byte"], kw["mask"] = _corrupt_at(plan, f, contract)
            frames.append(FrameFault(f.kind, f.message, direction, start, stop, **kw))
        elif f.kind == "silence_controller":
            # the plant hears nothing from the ECU: same as every ECU frame lost, for any ECU
            for m in (m.name for m in contract.sent_by("ecu")):
                frames.append(FrameFault("drop", m, "rx", start, stop))
        elif f.kind in ("sensor_offset", "sensor_stuck"):
            sensor = SENSOR_OF_QUANTITY.get(f.sensor)
            if sensor is None:
                raise RunError(f"{plan.path}:{f.line}: {f.label}: signal {f.signal!r} has no sensor")
            if f.kind == "sensor_offset":
                sensors.append(SensorFault(sensor, start, stop, offset=float(f.value or 0.0)))
            elif f.value is not None:
                sensors.append(SensorFault(sensor, start, stop, stuck=float(f.value)))
            else:
                timed.append((start, stop, f))  # stuck at the last sample needs the value at start
        else:
            timed.append((start, stop, f))
        owners.extend([f] * (len(frames) - n_frames))
    return FaultSet(frames=frames, sensors=sensors), sorted(timed, key=lambda x: x[0]), owners


def _corrupt_at(plan: Plan, f: Any, contract: Contract) -> tuple[int, int]:
    """The byte and bit a corrupt fault flips: the lowest bit of the message's CRC or counter where
    its protection puts them (P02: byte 0, the low nibble of byte 1), the last byte for data."""
    if f.what == "data":
        return -1, 0x01
    spec = contract.message(f.message)
    at = spec.protection.field_bit(f.what or "crc")
    if at is None:
        raise RunError(f"{plan.path}:{f.line}: {f.label}: {f.message} has no {f.what or 'crc'} to corrupt "
                       f"(its protection: {spec.protection.kind}); corrupt its data instead")
    return at


class FaultSchedule(Observer):
    """Before each period: the LV events due, the ends of timed faults, then their starts (a
    fault that follows another restores what it found), then every fault edge for the log."""

    def __init__(self, comp: CompiledScenario, timed: list[Timed], emit: Callable[..., None] | None = None) -> None:
        """comp: the plan's compiled scenario (the run's one: compiling is not free on a long plan)."""
        self.lv = [(ev.tick, ev.lv) for ev in comp.events if ev.kind == "lv" and ev.lv is not None]
        self.edges = [ev for ev in comp.events if ev.kind in ("fault_start", "fault_end") and ev.fault is not None]
        self.timed = timed
        self.emit = emit
        self.onsets: dict[str, list[float]] = {}  # fault kind -> start times
        self._ends: list[tuple[int, Callable[[], None]]] = []
        self._k_lv = self._k_timed = self._k_edge = 0
        self._due = self._next_due()

    def _next_due(self) -> float:
        """The first period at which anything is due (inf: nothing more): the periods before it
        cost one comparison."""
        ticks = [e[0] for e in self._ends]
        if self._k_lv < len(self.lv):
            ticks.append(self.lv[self._k_lv][0])
        if self._k_timed < len(self.timed):
            ticks.append(self.timed[self._k_timed][0])
        if self._k_edge < len(self.edges):
            ticks.append(self.edges[self._k_edge].tick)
        return min(ticks, default=math.inf)

    @property
    def idle(self) -> bool:
        """Nothing is or will be due: the run loop need not ask every period."""
        return self._due == math.inf

    def before_period(self, node: Any) -> None:
        k = node.k  # the period about to run: t_k .. t_k+1 (events "at t" start the period t_k >= t)
        if k < self._due:
            return
        while self._k_lv < len(self.lv) and self.lv[self._k_lv][0] <= k:
            _apply_lv(node, self.lv[self._k_lv][1])
            self._k_lv += 1
        if self._ends:
            for item in [e for e in self._ends if e[0] <= k]:
                item[1]()
                self._ends.remove(item)
        while self._k_timed < len(self.timed) and self.timed[self._k_timed][0] <= k:
            _, stop_tick, f = self.timed[self._k_timed]
            self._ends.append((stop_tick, _apply_fault(node, f)))
            self._k_timed += 1
        while self._k_edge < len(self.edges) and self.edges[self._k_edge].tick <= k:
            ev = self.edges[self._k_edge]
            if ev.kind == "fault_start":
                self.onsets.setdefault(ev.fault.kind, []).append(node.t)
            if self.emit is not None:
                self.emit(node.t, ev.kind, ev.fault.label, fault_kind=ev.fault.kind, index=ev.fault.index)
            self._k_edge += 1
        self._due = self._next_due()


def _apply_lv(node: Any, ev: Any) -> None:
    plant = node.plant
    if ev.kind == "load":
        plant.set_load(float(ev.value))
    elif ev.kind == "source":
        plant.set_source(ev.value > 0.5)
    elif ev.kind == "source_kind":
        plant.set_source_kind(ev.text)


def _apply_fault(node: Any, f: Any) -> Callable[[], None]:
    """Start a timed plant fault; return what ends it."""
    plant = node.plant
    if f.kind == "source_loss":
        plant.set_source(False)
        return lambda: plant.set_source(True)
    if f.kind == "capacitance":
        old = float(plant.p[M.P_CDC])
        plant.set_capacitance(float(f.value))
        return lambda: plant.set_capacitance(old)
    if f.kind == "load_step":
        old = float(plant.u[M.U_PL])
        plant.set_load(float(f.value))
        return lambda: plant.set_load(old)
    if f.kind == "sensor_stuck":
        idx = SENSOR_INDEX[SENSOR_OF_QUANTITY[f.sensor]]
        s = node.sensors
        s.stuck[idx] = float(s.out[idx])  # a stuck fault with a value is the node's SensorFault

        def end() -> None:
            s.stuck[idx] = math.nan

        return end
    raise RunError(f"fault kind {f.kind!r} is not handled by the runner")  # pragma: no cover
