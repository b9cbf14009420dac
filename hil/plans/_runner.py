"""Execute test plans: for each controller of a plan, plant and ECU over CAN, faults injected on
time, the run recorded (MCAP log + what the assertions need), assertions evaluated, a verdict.

The loop is the in-process lockstep driver of hil.driver._loop made plan-aware (scenario arrays, LV
events, faults, recording), or the plant alone against an external ECU on a real bus.
"""

from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can
import numpy as np

from hil.contract import BusError, Contract, load_contract, open_bus
from hil.controllers.registry import make_controller
from hil.driver import virtual_bus_factory
from hil.errors import RunError, did_you_mean
from hil.nodes import EcuNode, FaultSet, FrameFault, PlantNode, SensorFault, make_pacer
from hil.plans import _assertions as A
from plant_rt import model as M
from plant_rt.params import PlantParams, apply_overrides
from plant_rt.plant import Ledger
from plant_rt.sensors import S_DELTA_DEG, S_ID, S_IQ, S_OMEGA, S_UDC, S_V_KMH

from ._plan import ControllerSpec, Plan
from ._scenario import tick_of

# metrics every run reports (the --json "metrics" object; documented in the README)
METRIC_KEYS = (
    "u_dc_max", "u_dc_min", "E_SAT_ava", "E_rec_gross", "E_rec_net", "E_R", "E_cu", "E_Fe", "E_inv",
    "E_mech", "E_bat", "dE_C", "eta_rec", "eta_steer", "ledger_residual", "frames_tx", "frames_rx",
    "e2e_errors", "deadline_misses", "lateness_p99_us",
)

_SENSOR_OF_SIGNAL = {"BusVoltage": "u_dc", "CurrentQ": "i_q", "CurrentD": "i_d", "MotorSpeed": "omega_m",
                     "SteerAngle": "delta_deg", "VehicleSpeed": "v_kmh"}
_CORRUPT_BYTE = {"crc": 0, "counter": 1, "data": -1, "": 0}
_SAFE = 2  # PlantState.SAFE_STATE


@dataclass
class RunOptions:
    interface: str | None = None  # override the plan's bus
    channel: str | None = None
    bitrate: int | None = None
    controller: str | None = None  # run only this controller label/name
    log_dir: Path | None = Path("logs")  # None: no MCAP log
    also: tuple[str, ...] = ()  # extra log formats written alongside: candump, asc, blf, csv
    progress: Callable[[str, float, float], None] | None = None  # (label, sim t, duration)
    alive_timeout_s: float = 2.0  # external ECU: how long to wait for a first answer
    lockstep_timeout_s: float = 1.0  # external ECU: per-period wait before a command counts as missing
    log_decoded: bool = True  # /can/decoded/<Message> records (about half the logging cost)


@dataclass
class RunOutcome:
    plan: str
    controller: str
    verdict: str  # "pass" | "fail" | "aborted" | "error"
    results: list[A.AssertionResult] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)
    ledger: Ledger | None = None
    record: A.RunRecord | None = None
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    log: str | None = None
    error: str | None = None

    def as_json(self) -> dict[str, Any]:
        return {
            "plan": self.plan,
            "controller": self.controller,
            "verdict": self.verdict,
            "assertions": [{"name": r.name, "passed": bool(r.passed), "value": _num(r.value), "limit": _num(r.limit)}
                           for r in self.results],
            "metrics": {k: _num(self.metrics.get(k)) for k in METRIC_KEYS},
            "sim_time_s": round(self.sim_time_s, 6),
            "wall_time_s": round(self.wall_time_s, 3),
            "log": self.log,
            "error": self.error,
        }


def _num(v: Any) -> Any:
    if v is None:
        return None
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return int(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return f if math.isfinite(f) else None


# ------------------------------------------------------------------------------------ recording

class _Channels:
    """Per-tick recording of only what the plan's assertions read (memory stays small on long runs)."""

    def __init__(self, names: set[str], n: int) -> None:
        known = set(_TRUTH_GET) | set(_DBC_GET)
        self.names = sorted(n_ for n_ in names if n_ in known)
        self.data = {k: np.zeros(n) for k in self.names}
        self.t = np.zeros(n)
        self.i = 0
        self._get = [(self.data[k], _TRUTH_GET.get(k) or _DBC_GET[k]) for k in self.names]

    def record(self, t: float, node: PlantNode, meas: np.ndarray) -> None:
        i = self.i
        if i >= len(self.t):
            return
        self.t[i] = t
        for arr, get in self._get:
            arr[i] = get(node, meas)
        self.i = i + 1

    def traces(self) -> dict[str, np.ndarray]:
        out = {k: v[: self.i] for k, v in self.data.items()}
        out["t"] = self.t[: self.i]
        return out


def _aux(i: int) -> Callable[[PlantNode, np.ndarray], float]:
    return lambda node, meas: node.plant.aux[i]


def _x(i: int) -> Callable[[PlantNode, np.ndarray], float]:
    return lambda node, meas: node.plant.x[i]


_TRUTH_GET: dict[str, Callable[[PlantNode, np.ndarray], float]] = {
    "u_dc": _x(M.X_UDC), "u_dc_max": _aux(M.A_UDC_MAX), "i_q": _x(M.X_IQ), "i_d": _x(M.X_ID),
    "delta_f": _x(M.X_DELTA), "omega_m": lambda n, m: n.plant.p[M.P_KAPPA] * n.plant.x[M.X_DDELTA],
    "delta_cmd": lambda n, m: n.delta_cmd, "hands_off": lambda n, m: float(n.hands_off), "P_SAT": _aux(M.A_PSAT), "P_SAT_ava": _aux(M.A_PEQ14),
    "P_rec": lambda n, m: max(-n.plant.aux[M.A_PDC], 0.0), "P_R": _aux(M.A_PR), "duty": _aux(M.A_DUTY),
    "T_e": _aux(M.A_TE), "stage": _aux(M.A_STAGE), "quadrant": _aux(M.A_QUAD), "regen": _aux(M.A_REGEN),
    "v": lambda n, m: max(n.plant.u[M.U_V], n.plant.p[M.P_VMIN]), "tau_a": _aux(M.A_TAU_A),
    "i_src": _aux(M.A_ISRC), "u_d": _aux(M.A_UD), "u_q": _aux(M.A_UQ),
}
# DBC signals as the plant published / last received them (DBC units)
_DBC_GET: dict[str, Callable[[PlantNode, np.ndarray], float]] = {
    "BusVoltage": lambda n, m: m[S_UDC], "CurrentQ": lambda n, m: m[S_IQ], "CurrentD": lambda n, m: m[S_ID],
    "MotorSpeed": lambda n, m: m[S_OMEGA], "SteerAngle": lambda n, m: m[S_DELTA_DEG],
    "VehicleSpeed": lambda n, m: m[S_V_KMH], "SteerAngleCmd": lambda n, m: math.degrees(n.delta_cmd),
    "BrakeDuty": _aux(M.A_DUTY), "DriverHandsOff": lambda n, m: float(n.hands_off), "PlantState": lambda n, m: float(n.state),
    "PlantFast_State": lambda n, m: float(n.state),
    "VoltageDRef": lambda n, m: n.command[1], "VoltageQRef": lambda n, m: n.command[2],
    "CurrentQRef": lambda n, m: n.command[3], "CommandMode": lambda n, m: float(n.command[0]),
    **{k: (lambda key: (lambda n, m: float(n.ecu_status.get(key, math.nan))))(k)
       for k in ("LesoDisturbance", "LesoBusVoltage", "Derating", "ControllerState", "ControllerType")},
}


def _referenced_signals(plan: Plan) -> set[str]:
    return {c.signal for c in plan.assertions if isinstance(c, (A.StatCheck, A.TimeCheck, A.SettlingCheck))}


def _needs_bus_log(plan: Plan) -> bool:
    return any(isinstance(c, A.BusCheck) for c in plan.assertions)


# ------------------------------------------------------------------------------------ faults

def _fault_set(plan: Plan) -> tuple[FaultSet, list[tuple[int, int, Any]]]:
    """Frame and sensor faults for the node; the rest (timed plant changes) for the loop."""
    T = plan.control_period
    tick = lambda t: tick_of(t, T)  # noqa: E731 (the scenario's rule, as the logged fault edges)
    frames: list[FrameFault] = []
    sensors: list[SensorFault] = []
    timed: list[tuple[int, int, Any]] = []  # (start tick, stop tick, fault)
    for f in plan.faults:
        start, stop = tick(f.at), tick(f.end)
        if f.kind in ("drop", "delay", "duplicate", "corrupt"):
            direction = "tx" if f.direction == "plant_to_ecu" else "rx"
            kw: dict[str, Any] = {}
            if f.kind == "delay":
                kw["periods"] = max(1, int(round(f.by / T)))
            if f.kind == "corrupt":
                kw["byte"] = _CORRUPT_BYTE.get(f.what, 0)
            frames.append(FrameFault(f.kind, f.message, direction, start, stop, **kw))
        elif f.kind == "silence_controller":
            # the plant hears nothing from the ECU: same as every ECU frame lost, for any ECU
            frames.append(FrameFault("drop", "EcuCommand", "rx", start, stop))
            frames.append(FrameFault("drop", "EcuStatus", "rx", start, stop))
        elif f.kind in ("sensor_offset", "sensor_stuck"):
            sensor = _SENSOR_OF_SIGNAL.get(f.signal)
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
    return FaultSet(frames=frames, sensors=sensors), timed


# ------------------------------------------------------------------------------------ one run

def _plant_params(plan: Plan) -> PlantParams:
    p = plan.plant.params
    if not plan.noise:
        p = apply_overrides(p, {"sensors.enabled": False})
    return p


def _open_buses(plan: Plan, opts: RunOptions, external: bool) -> tuple[Callable[[], can.BusABC], str]:
    interface = opts.interface or plan.bus.interface
    channel = opts.channel or plan.bus.channel
    bitrate = opts.bitrate or plan.bus.bitrate
    if interface == "virtual":
        return virtual_bus_factory(channel or None), f"virtual:{channel or 'private'}"

    def factory() -> can.BusABC:
        return open_bus(interface, channel or None, bitrate=bitrate, fd=plan.bus.fd)

    return factory, f"{interface}:{channel}"


class _Aborted(Exception):
    pass


def run_controller(plan: Plan, spec: ControllerSpec, opts: RunOptions, contract: Contract,
                   stop: Callable[[], bool] | None = None) -> tuple[A.RunRecord, RunOutcome]:
    """One controller's run of a plan. Raises RunError if it cannot start."""
    from hil.logs import REALTIME_OPTIONS, RunLogger

    params = _plant_params(plan)
    T = plan.control_period
    n = plan.n_periods
    comp = plan.compile()
    external = spec.name == "external"
    faults, timed = _fault_set(plan)
    dc, vv, rel = comp.delta_cmd, comp.v, comp.released
    n_demand = len(dc)

    def demand(t: float) -> tuple[float, float, bool]:
        k = min(int(round(t / T)), n_demand - 1)
        return float(dc[k]), float(vv[k]), bool(rel[k])

    controller = None
    if not external:
        try:
            controller = make_controller(spec.name, params, T=T, **dict(spec.overrides))
        except ValueError as e:
            raise RunError(f"{plan.path}: controller {spec.label!r}: {e}") from None

    factory, where = _open_buses(plan, opts, external)
    chans = _Channels(_referenced_signals(plan), n)  # u_dc_max the metric is tracked apart
    bus_log = _needs_bus_log(plan)
    rx_times: dict[str, list[float]] = {}
    unexpected: list[float] = []
    unexpected_ids: set[int] = set()
    id_name = {m.frame_id: m.name for m in contract.messages}
    e2e_times: dict[str, list[float]] = {}
    onsets: dict[str, list[float]] = {}
    fault_onsets: dict[str, list[float]] = {}

    log_path = None
    logger = None
    tee = None
    label = spec.label
    if opts.log_dir is not None:
        try:
            opts.log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RunError(f"log folder {opts.log_dir}: {e.strerror or e}") from None
        stamp = time.strftime("%Y%m%d-%H%M%S")
        log_path = opts.log_dir / f"{plan.name}-{label}-{stamp}.mcap"
        i = 1
        while log_path.exists():
            log_path = opts.log_dir / f"{plan.name}-{label}-{stamp}-{i}.mcap"
            i += 1
        try:
            logger = RunLogger(log_path, metadata=_metadata(plan, spec, params, contract, where),
                               attachments={"plan.yaml": plan.path.read_bytes(),
                                            "sbw_hil.dbc": contract.path.read_bytes()},
                               contract=contract,
                               # realtime: smaller chunks, written in idle() in the tick's slack
                               **({} if plan.pacing.mode == "lockstep" else REALTIME_OPTIONS))
        except OSError as e:
            raise RunError(f"log {log_path}: {e.strerror or e}") from None
        if opts.also:
            from hil.logs import SUFFIXES, TeeWriter

            tee = TeeWriter(logger, {fmt: log_path.with_suffix(SUFFIXES[fmt]) for fmt in opts.also})

    clock0 = time.time()  # frame timestamps (python-can, SocketCAN) are wall-clock seconds
    lockstep = plan.pacing.mode == "lockstep"
    node_holder: list[PlantNode] = []

    decoders = {m.frame_id: (m.name, m.dlc, m.data_id_list) for m in contract.messages}
    from hil.contract import crc_ok

    def frame_hook(direction: str, msg: can.Message) -> None:
        node = node_holder[0]
        t = node.t if lockstep else msg.timestamp - clock0 if msg.timestamp else time.time() - clock0
        if logger is not None:
            (tee or logger).frame_message(msg, direction=direction, t=t)
            if opts.log_decoded:
                d = decoders.get(msg.arbitration_id)
                if d is not None and len(msg.data) == d[1]:
                    mc = node.codec.messages[d[0]]
                    logger.decoded(t, d[0], mc.decode_values(msg.data),
                                   "OK" if crc_ok(msg.data, d[2]) else "WRONGCRC", direction)
        if bus_log:
            name = id_name.get(msg.arbitration_id)
            if name is None:
                unexpected.append(t)
                unexpected_ids.add(msg.arbitration_id)
            else:
                rx_times.setdefault(name, []).append(t)

    u_max, u_min = -math.inf, math.inf
    peaks = [0.0, 0.0, 0.0, 0.0, -math.inf, math.inf]  # P_SAT, P_SAT_ava, P_rec, |omega_m|, i_q max, i_q min
    timed_sorted = sorted(timed, key=lambda x: x[0])
    ends: list[tuple[int, Any, Any]] = []  # (stop tick, fault, restore)
    lv = [(ev.tick, ev.lv) for ev in comp.events if ev.kind == "lv" and ev.lv is not None]
    edges = [ev for ev in comp.events if ev.kind in ("fault_start", "fault_end") and ev.fault is not None]
    k_edge = 0
    wall0 = time.perf_counter()
    verdict_abort = None
    buses: list[can.BusABC] = []
    restore_sched: Callable[[], None] = lambda: None  # noqa: E731
    node = None
    ecu_node = None
    try:
        try:
            plant_bus = factory()
        except BusError as e:
            raise RunError(str(e)) from None
        buses.append(plant_bus)
        pacer = None
        if plan.pacing.mode != "lockstep":
            pacer = make_pacer(plan.pacing.mode, T, spin_tail_s=plan.pacing.spin_tail,
                               catch_up=plan.pacing.catch_up)
            restore_sched = _realtime_setup(plan, logger)
        node = PlantNode(plant_bus, contract, params, period=T, pacing=plan.pacing.mode, seed=plan.seed,
                         pacer=pacer,
                         demand=demand,
                         # without a log or a bus check the hook would only cost the fast send path
                         frame_hook=frame_hook if logger is not None or bus_log else None, faults=faults or None,
                         lockstep_timeout_s=opts.lockstep_timeout_s if external else 0.0,
                         silence_abort_periods=10 if external else None)
        node_holder.append(node)
        if controller is not None:
            try:
                ecu_bus = factory()
            except BusError as e:
                raise RunError(str(e)) from None
            buses.append(ecu_bus)
            ecu_node = EcuNode(ecu_bus, contract, controller, period=T,
                               max_delta_counter=node.codec.messages["EcuCommand"].receiver.max_delta_counter)
        e2e_up = [False]
        ev_names, ev_fns = zip(*_event_flags(node, params, e2e_up))
        n_ev = len(ev_names)
        ev_prev = [False] * n_ev
        onsets: dict[str, list[float]] = {k: [] for k in ev_names}
        rx_counts = node.rx_counts()
        e2e_prev = {name: 0 for name, _ in rx_counts}
        node.start()
        if external:
            _wait_alive(node, opts, where, plan)
        plant = node.plant
        poll = ecu_node.poll if ecu_node is not None else None
        # in-process ECU: on python-can's virtual bus its answer is queued when poll() returns; on a
        # kernel bus (SocketCAN) the loop-back to the plant's socket may lag, so wait (bounded)
        pump_wait = 0.0 if where.startswith("virtual:") else opts.lockstep_timeout_s
        ledger_every = max(1, int(round(0.01 / T)))
        k_lv = 0
        k_timed = 0
        progress = opts.progress
        next_progress = 0.0
        while node.k < n:
            k = node.k  # the period about to run: t_k .. t_k+1 (events "at t" start the period t_k >= t)
            while k_lv < len(lv) and lv[k_lv][0] <= k:
                _apply_lv(node, lv[k_lv][1])
                k_lv += 1
            if ends:  # ends before starts: a fault that follows another restores what it found
                for item in [e for e in ends if e[0] <= k]:
                    item[2]()
                    ends.remove(item)
            while k_timed < len(timed_sorted) and timed_sorted[k_timed][0] <= k:
                _, stop_tick, f = timed_sorted[k_timed]
                restore = _apply_fault(node, f)
                ends.append((stop_tick, f, restore))
                k_timed += 1
            while k_edge < len(edges) and edges[k_edge].tick <= k:  # every fault's edges, for the log
                ev = edges[k_edge]
                if ev.kind == "fault_start":
                    fault_onsets.setdefault(ev.fault.kind, []).append(node.t)
                if logger is not None:
                    logger.event(node.t, ev.kind, ev.fault.label, fault_kind=ev.fault.kind, index=ev.fault.index)
                k_edge += 1
            if poll is not None:
                poll(0.0)
                ok = node.step(pump_wait, poll) if lockstep else node.step()
            else:
                ok = node.step()
            if not ok:
                break
            t = node.t
            meas = node.sensors.out
            chans.record(t, node, meas)
            a = plant.aux
            if a[M.A_UDC_MAX] > u_max:
                u_max = a[M.A_UDC_MAX]
            if a[M.A_UDC_MIN] < u_min:
                u_min = a[M.A_UDC_MIN]
            for j, v in ((0, a[M.A_PSAT]), (1, a[M.A_PEQ14]), (2, -a[M.A_PDC]), (3, abs(a[M.A_OMEGA_M])),
                         (4, plant.x[M.X_IQ])):
                if v > peaks[j]:
                    peaks[j] = v
            if plant.x[M.X_IQ] < peaks[5]:
                peaks[5] = plant.x[M.X_IQ]
            e2e_up[0] = False
            for name, counts in rx_counts:
                errs = counts.errors
                if errs > e2e_prev[name]:
                    e2e_times.setdefault(name, []).extend([t] * (errs - e2e_prev[name]))
                    e2e_prev[name] = errs
                    e2e_up[0] = True
            for j in range(n_ev):
                on = ev_fns[j](node)
                if on and not ev_prev[j]:
                    onsets[ev_names[j]].append(t)
                    if logger is not None:
                        logger.event(t, ev_names[j], "onset")
                ev_prev[j] = on
            if logger is not None:
                logger.truth(t, plant.truth())
                if node.k % ledger_every == 0:
                    logger.ledger(t, plant.ledger())
                    if node.ecu_status:
                        logger.ecu_status(t, dict(node.ecu_status))
            if progress is not None and t >= next_progress:
                progress(label, t, plan.duration)
                next_progress = t + 0.05 * plan.duration
            if logger is not None and not lockstep:
                logger.idle()
            if stop is not None and stop():
                raise _Aborted()
    except KeyboardInterrupt:
        verdict_abort = "aborted"
    except _Aborted:
        verdict_abort = "aborted"
    except BaseException as e:
        if logger is not None:  # never lose what the log already holds
            logger.close(error=e)
        raise
    finally:
        restore_sched()
        for b in buses:
            try:
                b.shutdown()
            except Exception:  # noqa: BLE001 - a failing shutdown must not hide the run's outcome
                pass
    wall = time.perf_counter() - wall0
    if node is None:
        if logger is not None:
            logger.close()
        if verdict_abort is not None:  # interrupted while setting up
            rec = A.RunRecord(controller=label)
            return rec, RunOutcome(plan=plan.name, controller=label, verdict="aborted", record=rec,
                                   log=str(log_path) if log_path else None, wall_time_s=wall)
        raise RunError(f"{plan.path}: could not start the plant node on {where}")

    stats = node.stats()
    ledger = node.plant.ledger()
    pacing = stats.pacing.as_dict() if stats.pacing else {}
    e2e_total = sum(stats.e2e_errors().get(k, 0) for k in ("wrong_crc", "repeated", "wrong_sequence", "lost", "timeouts"))
    metrics: dict[str, float] = {
        **{k: v for k, v in ledger.as_dict().items() if isinstance(v, (int, float))},
        "u_dc_max": float(u_max) if math.isfinite(u_max) else math.nan,
        "u_dc_min": float(u_min) if math.isfinite(u_min) else math.nan,
        "ledger_residual": ledger.residual,
        "ledger_residual_rel": ledger.residual_rel,
        "frames_tx": stats.frames_tx, "frames_rx": stats.frames_rx, "e2e_errors": e2e_total,
        "deadline_misses": pacing.get("deadline_misses", 0), "lateness_p99_us": pacing.get("lateness_p99_us", 0.0),
        "cmd_timeouts": stats.cmd_timeouts, "cmd_missed": stats.cmd_missed,
        "safe_state_entries": stats.safe_state_entries, "unexpected_ids": stats.unexpected_ids,
        "bad_dlc": stats.bad_dlc, "lockstep_timeouts": stats.lockstep_timeouts,
        "stale_commands": stats.stale_commands,
        "saturations": sum(mc.saturation.total for mc in node.codec.messages.values()),
        "P_SAT_peak": peaks[0], "P_SAT_ava_peak": peaks[1], "P_rec_peak": max(peaks[2], 0.0),
        "omega_m_peak": peaks[3], "i_q_max": peaks[4], "i_q_min": peaks[5],
    }
    counters = {k: float(v) for k, v in pacing.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    counters.update({k: float(metrics[k]) for k in ("frames_tx", "frames_rx", "e2e_errors", "cmd_timeouts",
                                                    "safe_state_entries", "unexpected_ids", "bad_dlc")})
    rec = A.RunRecord(
        controller=label,
        traces=chans.traces(),
        metrics=metrics,
        bus=A.BusLog(frames={k: np.asarray(v) for k, v in rx_times.items()},
                     e2e_errors={k: np.asarray(v) for k, v in e2e_times.items()},
                     unexpected=np.asarray(unexpected), unexpected_ids=tuple(sorted(unexpected_ids))),
        counters=counters,
        events={**{k: np.asarray(v) for k, v in onsets.items()},
                **{f"fault_{k}": np.asarray(v) for k, v in fault_onsets.items()}},
    )
    out = RunOutcome(plan=plan.name, controller=label, verdict=verdict_abort or "pending", metrics=metrics,
                     ledger=ledger, record=rec, sim_time_s=node.t, wall_time_s=wall,
                     log=str(log_path) if log_path else None, error=node.fault)
    if node.fault and verdict_abort is None:
        out.verdict = "error"
    out._logger = logger  # type: ignore[attr-defined]  (closed by finish_run after the verdict)
    out._tee = tee  # type: ignore[attr-defined]
    out._stats = stats  # type: ignore[attr-defined]
    return rec, out


def _event_flags(node: PlantNode, params: PlantParams, e2e_up: list[bool]
                 ) -> list[tuple[str, Callable[[PlantNode], bool]]]:
    """RunRecord.events: each flag's rising edges are recorded as onset times. e2e_up[0] is set by
    the run loop when an E2E error count rose this tick (it counts them per message anyway)."""
    aux, u, counters = node.plant.aux, node.plant.u, node.counters
    U_br, n_to = params.bus.U_br, node.cmd_timeout_periods
    last = {"lockstep": 0}

    def lockstep_timeout(_n: PlantNode) -> bool:
        tot = counters.lockstep_timeouts
        up, last["lockstep"] = tot > last["lockstep"], tot
        return up

    return [
        ("safe_state", lambda n: n.state == _SAFE),
        ("cmd_timeout", lambda n: n.missed_periods >= n_to),
        ("e2e_error", lambda n: e2e_up[0]),
        ("overvoltage", lambda n: aux[M.A_UDC_MAX] > U_br),
        ("overspeed", lambda n: aux[M.A_OVERSPEED] > 0.5),
        ("lockstep_timeout", lockstep_timeout),
        ("diode_conduction", lambda n: aux[M.A_DIODE] > 0.5),
        ("source_lost", lambda n: u[M.U_SRCON] < 0.5),
        ("braking", lambda n: aux[M.A_DUTY] > 0.0),
        ("regen", lambda n: aux[M.A_REGEN] > 0.5),
        ("derating", lambda n: bool(n.ecu_status.get("Derating", 0))),
        ("controller_fault", lambda n: n.ecu_status.get("ControllerState", 0) == 4),
    ]


def _apply_lv(node: PlantNode, ev: Any) -> None:
    plant = node.plant
    if ev.kind == "load":
        plant.set_load(float(ev.value))
    elif ev.kind == "source":
        plant.set_source(ev.value > 0.5)
    elif ev.kind == "source_kind":
        plant.set_source_kind(ev.text)


def _apply_fault(node: PlantNode, f: Any) -> Callable[[], None]:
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
        from hil.nodes import SENSOR_INDEX

        idx = SENSOR_INDEX[_SENSOR_OF_SIGNAL[f.signal]]
        s = node.sensors
        s.stuck[idx] = float(s.out[idx])  # a stuck fault with a value is the node's SensorFault

        def end() -> None:
            s.stuck[idx] = math.nan

        return end
    raise RunError(f"fault kind {f.kind!r} is not handled by the runner")  # pragma: no cover


FIFO_PRIORITY = 80  # a plan's `pacing.fifo: true` (docs/pacing.md: the priority hil doctor suggests)


def _realtime_setup(plan: Plan, logger: Any) -> Callable[[], None]:
    """A realtime plan's fifo / cpu: best effort (hil.nodes._pacing.configure_realtime); what was and was
    not granted goes into the log, since a verdict under refused SCHED_FIFO reads differently.
    Returns what puts the process's scheduling and affinity back as they were (run_plan may be
    called from a longer-lived process, pytest for one)."""
    import os

    pc = plan.pacing
    if not pc.fifo and pc.cpu is None:
        return lambda: None
    from hil.nodes import configure_realtime

    saved = []
    if hasattr(os, "sched_getaffinity"):
        saved = [os.sched_getaffinity(0), os.sched_getscheduler(0), os.sched_getparam(0)]
    report = configure_realtime(priority=FIFO_PRIORITY if pc.fifo else None,
                                cpus=None if pc.cpu is None else {pc.cpu})
    if logger is not None:
        logger.event(0.0, "realtime_setup", "; ".join(report.lines()))

    def restore() -> None:
        if saved:
            try:
                os.sched_setscheduler(0, saved[1], saved[2])
                os.sched_setaffinity(0, saved[0])
            except OSError:  # leaving the realtime settings in place is not worth failing a run
                pass

    return restore


def _wait_alive(node: PlantNode, opts: RunOptions, where: str, plan: Plan) -> None:
    """External ECU: the first command must arrive within alive_timeout_s, else the run cannot start."""
    if not node.wait_for_ecu(opts.alive_timeout_s):
        raise RunError(
            f"{plan.path}: controller 'external': no EcuCommand answered PlantFast on {where} within "
            f"{opts.alive_timeout_s:g} s; is the ECU powered, on this bus and bitrate, and running?"
        )


def _metadata(plan: Plan, spec: ControllerSpec, params: PlantParams, contract: Contract, where: str) -> dict[str, Any]:
    from dataclasses import asdict

    return {
        "run": {"plan": plan.name, "plan_path": str(plan.path), "controller": spec.label,
                "controller_name": spec.name, "seed": str(plan.seed), "pacing": plan.pacing.mode,
                "control_period_s": repr(plan.control_period), "duration_s": repr(plan.duration), "bus": where},
        "plan": plan.path.read_text(),
        "dbc": contract.path.read_text(),
        "params": {k: repr(v) for k, v in _flatten(asdict(params)).items()},
        "controller_overrides": {k: repr(v) for k, v in dict(spec.overrides).items()},
        "host": {"node": platform.node(), "python": platform.python_version()},
    }


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# ------------------------------------------------------------------------------------ a plan

@dataclass
class PlanResult:
    plan: Plan
    runs: list[RunOutcome]

    @property
    def passed(self) -> bool:
        return all(r.verdict == "pass" for r in self.runs)


def _select(plan: Plan, name: str | None) -> list[ControllerSpec]:
    if name is None:
        return list(plan.controllers)
    chosen = [c for c in plan.controllers if name in (c.label, c.name)]
    if chosen:
        return chosen
    # a controller the plan does not list: run the plan's scenario with it
    return [ControllerSpec(name, name)]


def run_plan(plan: Plan, opts: RunOptions | None = None, contract: Contract | None = None,
             stop: Callable[[], bool] | None = None) -> PlanResult:
    opts = opts or RunOptions()
    contract = contract or load_contract()
    specs = _select(plan, opts.controller)
    if opts.controller is not None and not any(opts.controller in (c.label, c.name) for c in plan.controllers):
        from hil.controllers.registry import CONTROLLERS

        if opts.controller not in (*CONTROLLERS, "external"):
            raise RunError(f"--controller {opts.controller!r}: unknown controller"
                           f"{did_you_mean(opts.controller, [*CONTROLLERS, 'external'])}")
    outcomes: list[RunOutcome] = []
    records: dict[str, A.RunRecord] = {}
    aborted = False
    for spec in specs:
        if aborted:
            break
        rec, out = run_controller(plan, spec, opts, contract, stop)
        outcomes.append(out)
        records[spec.label] = rec
        aborted = out.verdict == "aborted"
    for out in outcomes:
        rec = records[out.controller]
        others = {k: v for k, v in records.items() if k != out.controller}
        out.results = A.evaluate(plan.assertions, rec, others)
        if out.verdict == "pending":
            out.verdict = "pass" if all(r.passed for r in out.results) else "fail"
        elif out.verdict == "error":
            out.results.append(A.AssertionResult(name="run completed", passed=False, value=None, limit=None,
                                                 detail=out.error or "", unit="", op="", controller=out.controller))
        _finish_log(out)
    return PlanResult(plan, outcomes)


def _finish_log(out: RunOutcome) -> None:
    logger = getattr(out, "_logger", None)
    tee = getattr(out, "_tee", None)
    stats = getattr(out, "_stats", None)
    if logger is None:
        return
    t = out.sim_time_s
    try:
        if out.ledger is not None:
            logger.ledger(t, out.ledger, final=True)
        if stats is not None and stats.pacing is not None:
            logger.pacing(t, stats.pacing, final=True)
        for r in out.results:
            logger.event(t, "assertion", r.name, passed=bool(r.passed), value=_num(r.value), limit=_num(r.limit))
        logger.event(t, "verdict", out.verdict, metrics={k: _num(out.metrics.get(k)) for k in METRIC_KEYS})
    finally:
        if tee is not None:
            tee.close()
        logger.close()
