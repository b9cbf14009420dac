"""Execute test plans: for each controller of a plan, plant and ECU over CAN through the one run
loop (hil.driver), faults injected on time, the run recorded by observers (what the assertions
need, the MCAP log), assertions evaluated, a verdict.

In process, the plan's controller runs as an ECU node beside the plant node; `external` runs the
plant alone against an ECU on a real bus.
"""

from __future__ import annotations

import json
import math
import platform
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import can
import numpy as np

from hil.contract import Contract, load_contract, open_bus, packer_kernel
from hil.controllers.registry import make_controller
from hil.driver import (
    EVENTS,
    JSON_METRICS,
    E2EErrorTimes,
    EventEdges,
    FrameTimes,
    Nodes,
    Observer,
    PeakFigures,
    Progress,
    RunClock,
    TraceRecorder,
    open_nodes,
    run_loop,
    run_metrics,
    virtual_bus_factory,
)
from hil.errors import BusError, ControllerError, ControllerSilent, HilError, RunError, RunFault, did_you_mean
from hil.logs import LiveView, LogObserver, WallClockHold, new_log_path
from hil.nodes import make_pacer
from hil.plans import _assertions as A
from plant_rt.params import PlantParams, apply_overrides
from plant_rt.plant import Ledger

from ._faults import FaultSchedule, PlanFaults
from ._plan import ControllerSpec, Plan, default_signal_aliases
from ._pool import Task, TaskResult, Worker, peak_rss_mb, run_tasks
from ._provenance import LOG_ATTACHMENTS, canonical_params, flatten, provenance
from ._scenario import CompiledScenario
from ._waits import WaitSteps

METRIC_KEYS = JSON_METRICS  # the --json "metrics" object (README), defined with the run figures


@dataclass
class RunOptions:
    interface: str | None = None  # override the plan's bus
    channel: str | None = None
    bitrate: int | None = None
    bus_kwargs: dict[str, Any] = field(default_factory=dict)  # more can.Bus arguments (udp_multicast's port, ...)
    controller: str | None = None  # run only this controller label/name
    log_dir: Path | None = Path("logs")  # None: no MCAP log
    also: tuple[str, ...] = ()  # extra log formats written alongside: candump, asc, blf, csv
    progress: Callable[[str, float, float], None] | None = None  # (label, sim t, duration)
    alive_timeout_s: float = 2.0  # external ECU: how long to wait for a first answer
    lockstep_timeout_s: float = 1.0  # external ECU: per-period wait before a command counts as missing
    log_decoded: bool = True  # /can/decoded/<Message> records
    log_level: str = "default"  # frames | default | full (hil.logs LOG_LEVELS, docs/logs.md)
    timeout_s: float | None = None  # wall-clock limit per run: beyond it the run ends with verdict "error"
    # the live view the log also publishes every channel to (needs log_dir); a lockstep run is
    # then held to real time (WallClockHold) so that it can be watched
    live: LiveView | None = None
    # keep the recorded traces in RunOutcome.record.traces (tests, notebooks); without, the trace
    # assertions are folded chunk by chunk as the run goes and memory stays flat in run length
    keep_traces: bool = False


@dataclass
class RunOutcome:
    plan: str
    controller: str
    verdict: str  # "pass" | "fail" | "inconclusive" | "aborted" | "error"
    results: list[A.AssertionResult] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)
    ledger: Ledger | None = None
    record: A.RunRecord | None = None
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    log: str | None = None
    error: str | None = None
    reference: bool = False  # run only for the comparisons of the controller --controller chose
    provenance: dict[str, Any] = field(default_factory=dict)  # hil.plans._provenance: version, revision, hashes
    # MiB, the peak RSS of the process that ran it, at its end (hil.plans._pool.peak_rss_mb): with
    # --jobs 1 the one process of every run so far, in a worker its own (the pages it shares with
    # the parent it was forked from included)
    peak_rss_mb: float | None = None

    def as_json(self) -> dict[str, Any]:
        return {
            "plan": self.plan,
            "controller": self.controller,
            "verdict": self.verdict,
            "assertions": [{"name": r.name, "passed": bool(r.passed), "status": r.status, "value": _num(r.value),
                            "limit": _num(r.limit)} for r in self.results],
            "metrics": {k: _num(self.metrics.get(k)) for k in METRIC_KEYS},
            "sim_time_s": round(self.sim_time_s, 6),
            "wall_time_s": round(self.wall_time_s, 3),
            "log": self.log,
            "error": self.error,
            "provenance": dict(self.provenance),
            "peak_rss_mb": None if self.peak_rss_mb is None else round(self.peak_rss_mb, 1),
            **({"reference": True} if self.reference else {}),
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


# ------------------------------------------------------------------------------------ one run

@dataclass
class ControllerRun:
    """One controller's run of a plan: what the assertions read, what the JSON says, and the log
    (open until the verdict is in it)."""

    record: A.RunRecord
    outcome: RunOutcome
    log: LogObserver | None = None
    stats: Any = None
    idle_faults: list[Any] = field(default_factory=list)  # plan faults that injected nothing

    def finish(self, error: BaseException | None = None) -> None:
        """The final ledger, pacing, assertion results and verdict into the log, then close it
        (error: not clean, a log_aborted event naming it: an interrupted run)."""
        if self.log is None:
            return
        out, logger, t = self.outcome, self.log.logger, self.outcome.sim_time_s
        try:
            if out.ledger is not None:
                logger.ledger(t, out.ledger, final=True)
            if self.stats is not None and self.stats.pacing is not None:
                logger.pacing(t, self.stats.pacing, final=True)
            for r in out.results:
                logger.event(t, "assertion", r.name, passed=bool(r.passed), status=r.status, value=_num(r.value),
                             limit=_num(r.limit), reason=r.detail)
            logger.event(t, "verdict", out.verdict, metrics={k: _num(out.metrics.get(k)) for k in METRIC_KEYS})
        finally:
            self.log.close(error=error)


def effective_params(plan: Plan) -> PlantParams:
    """The plant parameters a run of the plan uses: its set and overrides, sensors off without noise."""
    p = plan.plant.params
    if not plan.noise:
        p = apply_overrides(p, {"sensors.enabled": False})
    return p


def _fd(plan: Plan, opts: RunOptions, contract: Contract) -> bool:
    """The run's bus carries CAN FD frames (its bus factory opens it so)."""
    return bool(opts.bus_kwargs.get("fd", plan.bus.fd or contract.has_fd))


def _bus_factory(plan: Plan, opts: RunOptions, contract: Contract) -> tuple[Callable[[], can.BusABC], str]:
    interface = opts.interface or plan.bus.interface
    channel = opts.channel or plan.bus.channel
    bitrate = opts.bitrate or plan.bus.bitrate
    if interface == "virtual":
        return virtual_bus_factory(channel or None, **opts.bus_kwargs), f"virtual:{channel or 'private'}"
    kw = {**opts.bus_kwargs, "fd": _fd(plan, opts, contract)}  # a contract with CAN FD frames needs an FD bus

    def factory() -> can.BusABC:
        return open_bus(interface, channel or None, bitrate=bitrate, **kw)

    return factory, f"{interface}:{channel}"


@dataclass
class _Observers:
    """What one plan run records, as the run loop's observers (in the order they are called)."""

    hold: WallClockHold | None  # --live on a lockstep plan: first, as a pacer would be
    clock: RunClock
    schedule: FaultSchedule
    traces: TraceRecorder
    folds: A.TraceFolds  # the trace assertions, fed by `traces` a chunk at a time
    bus_folds: A.BusFolds  # the bus and arrival checks, fed by `frames` a chunk at a time
    peaks: PeakFigures
    e2e: E2EErrorTimes | None  # only for `bus: e2e_errors` checks
    events: EventEdges | None  # every flag for a log, else only the asserted ones (None: none asserted)
    frames: FrameTimes | None
    log: LogObserver | None
    progress: Progress | None
    waits: WaitSteps | None = None  # only for a plan with wait_until steps

    def all(self) -> list[Observer]:
        schedule = None if self.schedule.idle else self.schedule  # a plan without LV events or faults
        return [o for o in (self.hold, self.clock, schedule, self.traces, self.peaks, self.e2e, self.events,
                            self.frames, self.waits, self.log, self.progress) if o is not None]


def _observers(plan: Plan, label: str, opts: RunOptions, contract: Contract, params: PlantParams,
               timed: list, log: LogObserver | None, clock: RunClock, comp: CompiledScenario) -> _Observers:
    emit = log.logger.event if log is not None else None
    folds = A.TraceFolds(plan.assertions, label)
    bus_folds = A.BusFolds(plan.assertions, label)
    on_bus, bindings = _on_bus(contract), {**default_signal_aliases(contract), **contract.signal_quantity()}
    return _Observers(
        hold=WallClockHold(plan.control_period) if opts.live is not None and clock.lockstep else None,
        clock=clock,
        schedule=FaultSchedule(comp, timed, emit),
        traces=TraceRecorder(folds.signals, plan.n_periods, on_bus=on_bus, signals=bindings, sink=folds.add,
                             keep=opts.keep_traces),
        folds=folds,
        bus_folds=bus_folds,
        peaks=PeakFigures(),
        e2e=E2EErrorTimes() if any(isinstance(c, A.BusCheck) and c.check == "e2e_errors"
                                   for c in plan.assertions) else None,
        events=_event_edges(plan, params, emit),
        frames=_frame_times(bus_folds, contract, clock, opts.keep_traces),
        log=log,
        progress=Progress(opts.progress, label, plan.duration) if opts.progress is not None else None,
        waits=WaitSteps(comp, str(plan.path), on_bus, emit, bindings) if comp.waits else None,
    )


def _event_edges(plan: Plan, params: PlantParams, emit: Callable[..., None] | None) -> EventEdges | None:
    """Every flag's onsets for a log (its /events); without one, only the flags the plan's
    event checks name (a flag is work every period), and no observer when they name none."""
    if emit is not None:
        return EventEdges(params.bus.U_br, emit)
    names = {c.event for c in plan.assertions if isinstance(c, A.EventCheck) and c.event in EVENTS}
    return EventEdges(params.bus.U_br, names=names) if names else None


def _on_bus(contract: Contract) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """What a receiver decodes of each signal and quantity the plant publishes (its trace)."""
    out: dict[str, Callable[[np.ndarray], np.ndarray]] = {}
    for m in contract.sent_by("plant"):
        for b in m.bindings:
            to_bus = m.signal(b.signal).on_bus
            out[b.signal] = to_bus
            out.setdefault(b.quantity, to_bus if b.factor == 1.0 else
                           (lambda x, to_bus=to_bus, f=b.factor: to_bus(x * f) / f))
    for alias, (q, f) in default_signal_aliases(contract).items():  # SteerAngle on another contract
        if q in out:
            out[alias] = out[q] if f == 1.0 else (lambda x, to_bus=out[q], f=f: to_bus(x / f) * f)
    return out


def _frame_times(folds: A.BusFolds, contract: Contract, clock: RunClock, keep: bool) -> FrameTimes | None:
    """Frame times for the bus and arrival checks, streamed to their folds: every message with an
    unexpected_ids check, else only the messages the checks name (with what makes a frame invalid
    for the `arrives` checks); None when no check reads frames (e2e_errors reads E2E errors).
    keep: the times kept as well (RunOptions.keep_traces), in the record's BusLog."""
    if not folds.messages and not folds.unexpected:
        return None
    ids = {m.frame_id: m.name for m in contract.messages}
    lengths = {m.frame_id: m.dlc for m in contract.messages} if folds.malformed else None
    return FrameTimes(ids, clock, names=None if folds.unexpected else folds.messages, lengths=lengths,
                      sink=folds.add, keep=keep)


def _open_log(plan: Plan, spec: ControllerSpec, opts: RunOptions, contract: Contract, params: PlantParams,
              where: str, clock: RunClock, prov: dict[str, Any]) -> LogObserver | None:
    if opts.log_dir is None:
        return None
    path = new_log_path(opts.log_dir, f"{plan.name}-{spec.label}")
    # what `hil rerun` runs again, each under its provenance hash
    attachments = {LOG_ATTACHMENTS["plan"]: plan.source, LOG_ATTACHMENTS["dbc"]: contract.source,
                   LOG_ATTACHMENTS["map"]: contract.map_source, LOG_ATTACHMENTS["params"]: canonical_params(params)}
    return LogObserver(path, metadata={**_metadata(plan, spec, params, contract, where, opts), "provenance": prov},
                       attachments=attachments, contract=contract, clock=clock, also=opts.also,
                       decoded=opts.log_decoded, level=opts.log_level, bus=opts.channel or plan.bus.channel,
                       live=opts.live, fd=_fd(plan, opts, contract))


class _Stop:
    """The run loop's stop(): Ctrl-C/SIGTERM (the caller's flag), or the per-run wall-clock timeout."""

    def __init__(self, user: Callable[[], bool] | None, timeout_s: float | None) -> None:
        self.user = user
        self.deadline = None if timeout_s is None else time.monotonic() + timeout_s
        self.timed_out = False

    def __call__(self) -> bool:
        if self.user is not None and self.user():
            return True
        if self.deadline is not None and time.monotonic() > self.deadline:
            self.timed_out = True
            return True
        return False


def run_controller(plan: Plan, spec: ControllerSpec, opts: RunOptions, contract: Contract,
                   stop: Callable[[], bool] | None = None) -> ControllerRun:
    """One controller's run of a plan. Raises RunError if it cannot start."""
    params = effective_params(plan)
    external = spec.name == "external"
    controller = None
    if not external:
        try:
            controller = make_controller(spec.name, params, T=plan.control_period, **dict(spec.overrides))
        except ControllerError as e:
            raise RunError(f"{plan.path}: controller {spec.label!r}: {e}") from None
    factory, where = _bus_factory(plan, opts, contract)
    clock = RunClock(plan.pacing.mode == "lockstep", time.time())  # frames carry wall-clock stamps
    prov = provenance(plan.source, contract.source, contract.map_source, params, plan.seed)
    faults = PlanFaults(plan, contract)
    comp = plan.compile()
    log = _open_log(plan, spec, opts, contract, params, where, clock, prov)
    try:
        obs = _observers(plan, spec.label, opts, contract, params, faults.timed, log, clock, comp)
    except BaseException as e:
        if log is not None:
            log.close(error=e)
        raise
    halt = _Stop(stop, opts.timeout_s)
    waits = obs.waits
    # a wait that timed out stops the loop too; nothing that can stop the run: no stop() each period
    loop_stop = (None if stop is None and opts.timeout_s is None else halt) if waits is None else (
        lambda: halt() or waits.failed is not None)
    demand = comp.demand(waits.clock if waits is not None else None)
    wall0 = time.perf_counter()
    nodes, aborted, fault = None, False, None
    try:
        nodes, aborted, fault = _drive(plan, opts, contract, params, controller, factory, where, faults.node, obs,
                                       loop_stop, demand)
    except BaseException as e:
        if log is not None:  # never lose what the log already holds
            log.close(error=e)
        if isinstance(e, BusError):
            raise RunError(str(e)) from None
        if isinstance(e, ControllerSilent):
            raise RunError(f"{plan.path}: controller 'external': no {contract.role('command').name} answered "
                           f"{contract.role('tick').name} on {where} within "
                           f"{opts.alive_timeout_s:g} s; is the ECU powered, on this bus and bitrate, and "
                           f"running?") from None
        raise
    wall = time.perf_counter() - wall0
    if nodes is None:  # interrupted while setting up
        if log is not None:
            log.close()
        rec = A.RunRecord(controller=spec.label)
        return ControllerRun(rec, RunOutcome(plan=plan.name, controller=spec.label, verdict="aborted", record=rec,
                                             log=str(log.path) if log else None, wall_time_s=wall,
                                             provenance=prov))
    node = nodes.plant
    if halt.timed_out:
        aborted, fault = False, f"the run exceeded --timeout {opts.timeout_s:g} s (wall clock) at t = {node.t:.3f} s"
    elif waits is not None and waits.failed is not None:  # the loop stopped for it, not for Ctrl-C
        aborted, fault = False, waits.failed
    elif waits is not None and not aborted and fault is None and node.fault is None:  # it ran to its end
        fault = waits.unfinished(node.t)
    run = _collect(plan, spec, nodes, obs, wall, aborted, log, fault)
    run.outcome.provenance = prov
    run.idle_faults = faults.idle(node.frames_faulted(), node.k)
    return run


def _drive(plan: Plan, opts: RunOptions, contract: Contract, params: PlantParams, controller: Any,
           factory: Callable[[], can.BusABC], where: str, faults: Any, obs: _Observers, halt: Callable[[], bool],
           demand: Callable[[float], tuple[float, float, bool]]) -> tuple[Nodes | None, bool, str | None]:
    """Open the nodes and run the loop: (the nodes or None, aborted, why the run failed or None)."""
    external = controller is None
    nodes, restore = None, (lambda: None)
    try:
        pacer = None
        if plan.pacing.mode != "lockstep":
            pacer = make_pacer(plan.pacing.mode, plan.control_period, spin_tail_s=plan.pacing.spin_tail,
                               catch_up=plan.pacing.catch_up)
            restore = _realtime_setup(plan, obs.log.logger if obs.log is not None else None)
        nodes = open_nodes(factory, contract, params, controller, obs.all(), period=plan.control_period,
                           pacing=plan.pacing.mode, seed=plan.seed, pacer=pacer, demand=demand,
                           faults=faults or None, lockstep_timeout_s=opts.lockstep_timeout_s if external else 0.0,
                           silence_abort_periods=10 if external else None)
        node = nodes.plant
        try:
            # in-process ECU: on python-can's virtual bus its answer is queued when poll() returns; on a
            # kernel bus (SocketCAN) the loop-back to the plant's socket may lag, so wait (bounded)
            pump_wait = 0.0 if where.startswith("virtual:") else opts.lockstep_timeout_s
            end = run_loop(node, nodes.ecu, plan.n_periods, obs.all(), stop=halt, pump_wait_s=pump_wait,
                           alive_timeout_s=opts.alive_timeout_s if external else None)
            return nodes, end.stopped, None
        except RunFault as e:  # the controller's state went non-finite: the run ends here, as an error
            return nodes, False, str(e)
        finally:
            nodes.close()
    except KeyboardInterrupt:
        return nodes, True, None
    finally:
        restore()


def _collect(plan: Plan, spec: ControllerSpec, nodes: Nodes, obs: _Observers, wall: float, aborted: bool,
             log: LogObserver | None, fault: str | None = None) -> ControllerRun:
    """The record the assertions read and the outcome the JSON gives, from the observers."""
    node, ecu = nodes.plant, nodes.ecu
    stats = node.stats()
    ledger = node.plant.ledger()
    saturations = sum(mc.saturation.total for mc in node.codec.messages.values())
    metrics = run_metrics(ledger, obs.peaks, stats, saturations, ecu.stats() if ecu is not None else None)
    pacing = stats.pacing.as_dict() if stats.pacing else {}
    counters = {k: float(v) for k, v in pacing.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    counters.update({k: float(metrics[k]) for k in ("frames_tx", "frames_rx", "e2e_errors", "cmd_timeouts",
                                                    "safe_state_entries", "unexpected_ids", "bad_dlc")})
    fr = obs.frames
    rec = A.RunRecord(
        controller=spec.label,
        traces=obs.traces.traces(),
        folds=obs.folds,
        bus_folds=obs.bus_folds,
        metrics=metrics,
        bus=A.BusLog(frames={k: np.asarray(v) for k, v in (fr.frames if fr else {}).items()},
                     e2e_errors={k: np.asarray(v) for k, v in (obs.e2e.times if obs.e2e else {}).items()},
                     unexpected=np.asarray(fr.unexpected if fr else []),
                     unexpected_ids=tuple(sorted(fr.unexpected_ids)) if fr else (),
                     malformed={k: np.asarray(v) for k, v in (fr.malformed if fr else {}).items()}),
        counters=counters,
        events={**{k: np.asarray(v) for k, v in (obs.events.onsets if obs.events else {}).items()},
                **{f"fault_{k}": np.asarray(v) for k, v in obs.schedule.onsets.items()}},
        t_end=node.t, period=plan.control_period,
    )
    out = RunOutcome(plan=plan.name, controller=spec.label, verdict="aborted" if aborted else "pending",
                     metrics=metrics, ledger=ledger, record=rec, sim_time_s=node.t, wall_time_s=wall,
                     log=str(log.path) if log else None, error=fault or node.fault)
    if out.error and not aborted:
        out.verdict = "error"
    return ControllerRun(rec, out, log, stats)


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


def _metadata(plan: Plan, spec: ControllerSpec, params: PlantParams, contract: Contract, where: str,
              opts: RunOptions) -> dict[str, Any]:
    from dataclasses import asdict

    return {
        "run": {"plan": plan.name, "plan_path": str(plan.path), "controller": spec.label,
                "controller_name": spec.name, "seed": str(plan.seed), "pacing": plan.pacing.mode,
                "control_period_s": repr(plan.control_period), "duration_s": repr(plan.duration), "bus": where,
                "dbc_path": str(contract.path), "map_path": str(contract.map_path)},
        "plan": plan.source.decode("utf-8"),  # the loader checked it is UTF-8
        "dbc": contract.source.decode("cp1252"),
        "params": {k: repr(v) for k, v in flatten(asdict(params)).items()},
        "controller_overrides": {k: repr(v) for k, v in dict(spec.overrides).items()},
        "host": {"node": platform.node(), "python": platform.python_version()},
        "run_options": run_options_record(opts),
    }


def run_options_record(opts: RunOptions) -> dict[str, str]:
    """The options the run was given beside its plan (None: the plan's), each value JSON, so that
    `hil rerun` can give them again (a string stays apart from null)."""
    kept = {"interface": opts.interface, "channel": opts.channel, "bitrate": opts.bitrate,
            "bus_kwargs": dict(opts.bus_kwargs), "controller": opts.controller,
            "alive_timeout_s": opts.alive_timeout_s, "lockstep_timeout_s": opts.lockstep_timeout_s,
            "log_decoded": opts.log_decoded, "timeout_s": opts.timeout_s, "also": list(opts.also)}
    return {k: json.dumps(v, default=str) for k, v in kept.items()}  # a bus argument of another type: its text


# ------------------------------------------------------------------------------------ a plan

@dataclass
class PlanResult:
    plan: Plan
    runs: list[RunOutcome]

    @property
    def passed(self) -> bool:
        return all(r.verdict == "pass" for r in self.runs)


def _select(plan: Plan, name: str | None) -> list[ControllerSpec]:
    """The plan's controllers, or the one named (with the ones its comparisons need, in plan order)."""
    if name is None:
        return list(plan.controllers)
    chosen = [c for c in plan.controllers if name in (c.label, c.name)]
    if not chosen:  # a controller the plan does not list: run the plan's scenario with it
        chosen = [ControllerSpec(name, name)]
    labels = {c.label for c in chosen}
    while True:  # and the ones those need, so that every comparison of every run can be judged
        more = {c.other for c in plan.assertions if isinstance(c, A.CompareCheck)
                and any(A.applies(c, label) for label in labels)} - labels
        if not more:
            break
        labels |= more
    return [c for c in plan.controllers if c.label in labels] + [c for c in chosen if c not in plan.controllers]


def _selection(plan: Plan, opts: RunOptions) -> tuple[list[ControllerSpec], set[str] | None]:
    """The controllers to run and, with --controller, the labels it chose (the rest are references)."""
    specs = _select(plan, opts.controller)
    if opts.controller is not None and not any(opts.controller in (c.label, c.name) for c in plan.controllers):
        from hil.controllers.registry import CONTROLLERS

        if opts.controller not in (*CONTROLLERS, "external"):
            raise RunError(f"--controller {opts.controller!r}: unknown controller"
                           f"{did_you_mean(opts.controller, [*CONTROLLERS, 'external'])}")
    chosen = {c.label for c in specs if opts.controller in (c.label, c.name)} if opts.controller else None
    return specs, chosen


def run_plan(plan: Plan, opts: RunOptions | None = None, contract: Contract | None = None,
             stop: Callable[[], bool] | None = None) -> PlanResult:
    opts = opts or RunOptions()
    contract = contract or load_contract(*plan.contract_files)  # the command line's, the plan's or the default
    specs, chosen = _selection(plan, opts)
    runs: list[ControllerRun] = []
    try:
        for spec in specs:
            run = run_controller(plan, spec, opts, contract, stop)
            run.outcome.peak_rss_mb = peak_rss_mb()
            # a reference: its verdict is shown but the exit status is the chosen controller's,
            # whose comparisons read it (inconclusive there if the reference could not be judged)
            run.outcome.reference = chosen is not None and spec.label not in chosen
            runs.append(run)
            if run.outcome.verdict == "aborted":
                break
        _judge(plan, runs)
    except BaseException as e:  # a later run could not start: the earlier logs say so, closed
        _finish_all(runs, e)
        raise
    _finish_all(runs)
    return PlanResult(plan, [r.outcome for r in runs])


def _judge(plan: Plan, runs: list[ControllerRun]) -> None:
    records = _comparable([(r.outcome.verdict, r.record) for r in runs])
    for run in runs:
        _judge_run(plan, run, records)


def _comparable(runs: list[tuple[str, A.RunRecord]]) -> dict[str, A.RunRecord]:
    """The records the comparisons may read, by controller. A run that stopped early (error,
    aborted) has no whole-run figures to compare with: fail closed."""
    return {rec.controller: rec for verdict, rec in runs if verdict not in ("error", "aborted")}


def _judge_run(plan: Plan, run: ControllerRun, records: dict[str, A.RunRecord]) -> None:
    out = run.outcome
    others = {k: v for k, v in records.items() if k != out.controller}
    out.results = A.evaluate(plan.assertions, run.record, others) + _run_checks(run)
    out.verdict = _verdict(out)


INTERRUPTED = "Ctrl-C or SIGTERM"  # what stopped an aborted run, in its log's log_aborted event


def _finish_all(runs: list[ControllerRun], error: BaseException | None = None, why: str = INTERRUPTED) -> None:
    """Close every run's log, even when one of them failed to close; then raise the first error,
    so no log is left open. error: the plan stopped before its verdicts (logs marked not clean);
    an aborted run's log ends not clean too, with `why` it stopped."""
    first: BaseException | None = None
    for run in runs:
        try:
            if error is None:
                out = run.outcome
                run.finish(KeyboardInterrupt(f"{why}: the run stopped at t = {out.sim_time_s:.3f} s")
                           if out.verdict == "aborted" else None)
            elif run.log is not None:
                run.log.close(error=error)
        except BaseException as e:  # noqa: BLE001 - re-raised below, after the others are closed
            first = first or e
    if first is not None and error is None:
        raise first


# ------------------------------------------------------------------------------------ plans in parallel

def run_plans(plans: Sequence[tuple[Plan, RunOptions]], jobs: int = 1, contract: Contract | None = None,
              stop: Callable[[], bool] | None = None, start: str | None = None) -> Iterator[PlanResult]:
    """run_plan for each (plan, options), in order; none after stop() is true. jobs > 1: every
    controller's run in a process of its own (hil.plans._pool, at most `jobs` at a time, `start`
    its start method) with the results, verdicts and errors a serial run gives, in its order (only
    the progress callbacks interleave). There each RunOutcome.record holds what the comparisons
    read (metrics, counters), not the traces. A plan that cannot run raises when its turn comes.
    A single run stays in this process (a process of its own would buy nothing)."""
    if jobs <= 1 or sum(len(_select(plan, opts.controller)) for plan, opts in plans) <= 1:
        for plan, opts in plans:
            if stop is not None and stop():
                return
            yield run_plan(plan, opts, contract, stop)
        return
    prepared: list[tuple[Plan, list[tuple[ControllerSpec, bool]]]] = []  # each run's spec, and is it a reference
    tasks: list[Task] = []
    progress: list[Callable[..., None] | None] = []
    failure: HilError | None = None  # the first plan that cannot run: raised after those before it
    for plan, opts in plans:
        try:
            c = contract or load_contract(*plan.contract_files)
            specs, chosen = _selection(plan, opts)
        except HilError as e:
            failure = e
            break
        compared = any(isinstance(a, A.CompareCheck) for a in plan.assertions)
        sent = replace(opts, progress=None, live=None)  # what the child can take: its progress goes by pipe
        runs = [(spec, chosen is not None and spec.label not in chosen) for spec in specs]
        for spec, reference in runs:
            # a plan's runs are one group, as a serial run's: one that cannot start stops the plan
            tasks.append(Task(_run_in_worker, (plan, spec, sent, c, reference, compared, opts.progress is not None),
                              group=len(prepared), name=f"{plan.name} / {spec.label}"))
            progress.append(opts.progress)
        prepared.append((plan, runs))

    def on_progress(index: int, *args: Any) -> None:
        call = progress[index]
        if call is not None:
            call(*args)

    _warm(prepared)
    results = run_tasks(tasks, jobs, join=_join, stop=stop, on_progress=on_progress, start=start)
    try:
        for plan, specs in prepared:
            ended = [(spec, reference, next(results)) for spec, reference in specs]
            raised = next((r.error for _, _, r in ended if r.status == "raised" and isinstance(r.error, HilError)),
                          None)
            if raised is not None:
                raise raised
            outcomes = [_outcome(plan, spec, reference, r) for spec, reference, r in ended if r.status != "cancelled"]
            if not outcomes:  # stopped before it began
                return
            yield PlanResult(plan, outcomes)
    finally:
        results.close()
    if failure is not None:
        raise failure


def _warm(plans: list[tuple[Plan, list[tuple[ControllerSpec, bool]]]]) -> None:
    """Load here, once, what each run's process would load for itself: the plant's compiled
    kernel, the frame packer's and the controllers' (LADRC's), from numba's cache; processes
    forked from this one start with them (a child that loads one itself grows by ~10 MB)."""
    from contextlib import suppress

    from plant_rt.model import period_kernel

    period_kernel()
    packer_kernel()
    seen = set()
    for plan, runs in plans:
        for spec, _ in runs:
            if spec.name not in seen and spec.name != "external":
                seen.add(spec.name)
                with suppress(ControllerError):  # its run says so, as in a serial run
                    make_controller(spec.name, effective_params(plan), T=plan.control_period, **dict(spec.overrides))


def _run_in_worker(worker: Worker, plan: Plan, spec: ControllerSpec, opts: RunOptions, contract: Contract,
                   reference: bool, compared: bool, progress: bool) -> RunOutcome:
    """One controller's run in a worker process: run, hand the parent what the comparisons read,
    wait for the plan's other runs (their records, or the error of one that could not start),
    judge, log the verdict, close the log. Without comparisons it is judged before it waits, and
    its traces are let go."""
    run = run_controller(plan, spec, replace(opts, progress=worker.progress if progress else None), contract,
                         worker.stop)
    out = run.outcome
    out.reference = reference
    ran = out.verdict  # before the judging: "pending", or "error" / "aborted" (not to be compared with)
    slim = A.RunRecord(controller=run.record.controller, metrics=dict(run.record.metrics),
                       counters=dict(run.record.counters), t_end=run.record.t_end, period=run.record.period)
    try:
        if not compared:
            _judge_run(plan, run, {})
            run.record = out.record = slim
        records = worker.exchange((ran, slim))
        if compared:
            _judge_run(plan, run, records)
    except BaseException as e:  # the plan stopped (another run could not start), or the pool closed
        _finish_all([run], e)
        raise
    _finish_all([run], why=worker.why or INTERRUPTED)
    out.record = slim
    return out


def _join(group: Any, members: list[TaskResult]) -> list[Any]:
    """The parent's side of a plan's comparisons: every run gets the records of the others (the
    error instead, raised in each, when one of the plan's runs could not start)."""
    raised = next((m.error for m in members if m.status == "raised" and isinstance(m.error, HilError)), None)
    if raised is not None:
        return [raised] * len(members)
    records = _comparable([m.value for m in members if m.status == "partial"])
    return [records] * len(members)


def _outcome(plan: Plan, spec: ControllerSpec, reference: bool, r: TaskResult) -> RunOutcome:
    """A worker's result as the run's outcome; a worker that died or crashed is a run in error."""
    if r.status == "done":
        out: RunOutcome = r.value
        out.peak_rss_mb = r.peak_rss_mb
        return out
    why = f"its process died ({r.detail})" if r.status == "died" else \
        f"its process crashed: {type(r.error).__name__}: {r.error}" + (f" (at {r.detail})" if r.detail else "")
    return RunOutcome(plan=plan.name, controller=spec.label, verdict="error", peak_rss_mb=r.peak_rss_mb,
                      error=f"{plan.path}: controller {spec.label!r}: {why}", reference=reference)


def _run_checks(run: ControllerRun) -> list[A.AssertionResult]:
    """What the plan's assertions do not say but a verdict needs: the run completed, it was
    judged at all, and every fault injected something."""
    out = run.outcome
    label = out.controller

    def result(name: str, status: str, detail: str) -> A.AssertionResult:
        return A.AssertionResult(name=name, passed=False, value=None, limit=None, detail=detail, controller=label,
                                 status=status)

    if out.verdict == "error":
        return [result("run completed", A.FAIL, out.error or "")]
    if out.verdict == "aborted":
        return []
    extra = [result(f"fault {f.label} acted", A.INCONCLUSIVE,
                    f"it injected nothing in the run (t = {f.at:g} .. {f.end:g} s, {run.outcome.sim_time_s:g} s run)")
             for f in run.idle_faults]
    return extra


def _verdict(out: RunOutcome) -> str:
    """pass: every assertion evaluated on finite data and held; fail: one did not hold (or the
    run failed); inconclusive: nothing failed but something could not be judged, or nothing was."""
    if out.verdict in ("error", "aborted"):
        return out.verdict
    statuses = {r.status for r in out.results}
    if A.FAIL in statuses:
        return "fail"
    if A.INCONCLUSIVE in statuses or not out.results:
        return "inconclusive"
    return "pass"
