"""The plant emulator as a CAN node: plant_rt's 10 kHz model behind the sbw-hil contract.

Tick k (control period T, 10 internal steps): take the command answering PlantFast k-1, advance
the plant one period, publish the frames due in tick k (slow ones first, then PlantFast with
E2E counter k mod 16). Lockstep (PX4 SITL style): the plant only advances once that command is
there, waiting at most `lockstep_timeout_s`; realtime: the pacer sets the deadlines and whatever
arrived since the last tick is drained without blocking. Behaviour, safe-state policy and fault
hooks: docs/nodes.md.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import replace
from typing import Callable

import can

from hil.contract import VALID_STATUSES as _VALID
from hil.contract import (
    EXTENDED_KEY,
    Codec,
    Contract,
    E2EStatus,
    FaultFlag,
    MessageCodec,
    PlantState,
    RunControl,
    e2e_error_count,
    spec_frame,
)
from hil.errors import NodeError
from plant_rt import model as M
from plant_rt.params import PlantParams
from plant_rt.plant import Plant
from plant_rt.sensors import (
    S_DELTA_DEG,
    S_ID,
    S_IQ,
    S_OMEGA,
    S_UDC,
    S_V_KMH,
    SensorModel,
)

from ._faults import SENSOR_INDEX, ArmedFault, FaultSet, corrupt
from ._io import binding_exprs, quantity_decoder, quantity_unpacker
from ._pacing import LockstepPacer, Pacer, make_pacer
from ._stats import PlantStats

PACING_MODES = ("lockstep", "realtime")
# what a command decodes to, in this order, and the value of a quantity the map leaves out
_CMD_QUANTITIES = (("seq_echo", -1), ("command_mode", 0), ("voltage_d_ref", 0.0), ("voltage_q_ref", 0.0),
                   ("current_q_ref", 0.0), ("brake_request", 0))
_STATUS_QUANTITIES = frozenset(("fault_flags", "cmd_timeout_count", "e2e_error_count"))
# a tick quantity as an expression of the node n and its measurement m (_tick_frame)
_TICK_EXPR = {"plant_state": "int(n.state)", "bus_voltage": f"m[{S_UDC}]", "current_q": f"m[{S_IQ}]",
              "current_d": f"m[{S_ID}]", "motor_speed": f"m[{S_OMEGA}]", "steer_angle": f"m[{S_DELTA_DEG}]",
              "vehicle_speed": f"m[{S_V_KMH}]", "steer_angle_cmd": "_deg(n.delta_cmd)",
              "brake_duty": f"float(n.plant.aux[{M.A_DUTY}])", "hands_off": "int(n.hands_off)"}
_U16 = 0xFFFF
_NEVER = 1 << 62
_UNUSABLE = frozenset((E2EStatus.WRONGCRC, E2EStatus.WRONGSEQUENCE))  # an answer that came unusable
_INIT, _RUN, _SAFE, _FAULT = PlantState.INIT, PlantState.RUN, PlantState.SAFE_STATE, PlantState.FAULT
_A_UDC_MAX, _A_OVERSPEED, _A_DIODE, _A_DUTY, _A_NONFINITE = (M.A_UDC_MAX, M.A_OVERSPEED, M.A_DIODE, M.A_DUTY,
                                                         M.A_NONFINITE)
# FaultFlags bits as plain ints: IntFlag arithmetic costs a microsecond per operation
F_CMD_TIMEOUT, F_E2E, F_OVERVOLTAGE, F_OVERSPEED, F_SAFE, F_LOCKSTEP, F_DIODE, F_SOURCE = (
    int(FaultFlag.CMD_TIMEOUT), int(FaultFlag.E2E_ERROR), int(FaultFlag.OVERVOLTAGE),
    int(FaultFlag.OVERSPEED), int(FaultFlag.SAFE_STATE), int(FaultFlag.LOCKSTEP_TIMEOUT),
    int(FaultFlag.DIODE_CONDUCTION), int(FaultFlag.SOURCE_LOST))


# ------------------------------------------------------------------------------------ map glue


def _tick_frame(spec, pack: Callable[..., bytes]) -> Callable:
    """frame(n, m, counter) -> the tick: pack() of its quantities (as its bindings order them, in
    the signals' units) in one generated call, no tuple of them in between."""
    parts = binding_exprs(spec.bindings, lambda q: _TICK_EXPR.get(q, f"n._quantities(True)[{q!r}]"))
    env = {"_deg": math.degrees, "pack": pack}
    return eval(f"lambda n, m, c: pack({', '.join(parts)}, counter=c)", env)  # noqa: S307 - our own text


def _frame_builder(node: "PlantNode", mc: MessageCodec, jit: bool) -> Callable[[], bytes]:
    """frame() -> one of the plant's cyclic frames, encoded from the quantities now. Positional
    (packer and values like the tick's; the status quantities, which read and reset the
    FaultFlags window, taken once a frame) where every binding is a plant quantity, unmultiplexed
    and bound once on a generated codec; else through the quantities' dict and encode()."""
    spec = mc.spec
    status = any(b.quantity in _STATUS_QUANTITIES for b in spec.bindings)
    names = [b.signal for b in spec.bindings]
    positional = (isinstance(mc, MessageCodec) and len(set(names)) == len(names)
                  and all(b.mux is None and (b.quantity in _TICK_EXPR or b.quantity in _STATUS_QUANTITIES)
                          for b in spec.bindings))
    if not positional:
        return lambda: mc.encode(spec.signal_values(node._quantities(status)))
    parts = binding_exprs(spec.bindings, lambda q: f"s[{q!r}]" if q in _STATUS_QUANTITIES else _TICK_EXPR[q])
    env = {"_deg": math.degrees, "pack": mc.packer(names, jit=jit), "n": node}
    s_expr = "n._status_quantities()" if status else "None"
    return eval(f"lambda: (lambda m, s: pack({', '.join(parts)}))(n.measurement, {s_expr})", env)  # noqa: S307


# ------------------------------------------------------------------------------------ node

# t [s] -> (delta_cmd [rad road wheel], v [m/s], hands_off: the driver has let go of the wheel)
Demand = Callable[[float], "tuple[float, float, bool]"]
FrameHook = Callable[[str, can.Message], None]


def _check_config(pacing: str, cmd_timeout_periods: int, resume_periods: int, lockstep_timeout_s: float,
                  silence_abort_periods: int | None) -> None:
    if pacing not in PACING_MODES:
        raise NodeError(f"pacing must be one of {', '.join(PACING_MODES)}, got {pacing!r}")
    if cmd_timeout_periods < 1 or resume_periods < 1:
        raise NodeError("cmd_timeout_periods and resume_periods must be >= 1")
    if not lockstep_timeout_s >= 0:
        raise NodeError(f"lockstep_timeout_s must be >= 0, got {lockstep_timeout_s!r}")
    if silence_abort_periods is not None and silence_abort_periods < 1:
        raise NodeError("silence_abort_periods must be >= 1 or None")


class PlantNode:
    """The plant on a python-can bus. The caller owns the bus (opens and shuts it down).

    Use start() once, then step() per tick (hil.driver.run_loop does). step(wait_s) in lockstep waits at most
    wait_s (default lockstep_timeout_s) for the answering command; the in-process driver passes
    0 because its ECU has already answered when the plant collects.
    """

    def __init__(
        self,
        bus: can.BusABC,
        contract: Contract,
        params: PlantParams | None = None,
        *,
        period: float = 1e-3,
        pacing: str = "lockstep",
        cmd_timeout_periods: int = 3,
        resume_periods: int = 3,
        lockstep_timeout_s: float = 1.0,
        silence_abort_periods: int | None = 10,
        seed: int = 0,
        demand: Demand | None = None,
        frame_hook: FrameHook | None = None,
        faults: FaultSet | None = None,
        pacer: Pacer | None = None,
        max_delta_counter: int | None = None,
        jit: bool = True,
    ) -> None:
        _check_config(pacing, cmd_timeout_periods, resume_periods, lockstep_timeout_s, silence_abort_periods)
        self.params = params or PlantParams()
        n_sub = round(period / self.params.dt)
        if n_sub < 1 or abs(n_sub * self.params.dt - period) > 1e-12:
            raise NodeError(f"period {period} s is not a whole number of plant steps ({self.params.dt} s)")
        self.bus = bus
        self.contract = contract
        self.period = period
        self.pacing = pacing
        self.lockstep = pacing == "lockstep"
        self.cmd_timeout_periods = cmd_timeout_periods
        self.resume_periods = resume_periods
        self.lockstep_timeout_s = float(lockstep_timeout_s)
        self.silence_abort_periods = silence_abort_periods
        self.demand = demand
        self.seed = seed
        self.frame_hook = frame_hook
        self._n_sub = n_sub
        self.plant = Plant(self.params, jit=jit)
        # the plant's outputs a period's checks read, through a memoryview: a Python float each,
        # ~60 ns a read, where a numpy item read and compared costs ~0.4 us in the loop
        self._aux = memoryview(self.plant.aux)
        self.sensors = SensorModel(self.params, seed, jit=jit)
        self.pacer: Pacer = pacer if pacer is not None else make_pacer(pacing, period)
        if self.pacer.mode != pacing:
            raise NodeError(f"pacer mode {self.pacer.mode!r} does not match pacing {pacing!r}")
        if max_delta_counter is None:
            max_delta_counter = 1 if self.lockstep else 3  # docs/can.md: gaps are errors in lockstep
        self._bind_codecs(contract, max_delta_counter, jit)
        self._build_schedule(jit)
        self._tx_faults: dict[int, list[ArmedFault]] | None = None
        self._armed: list[ArmedFault] = []
        self._rx_faults: dict[int, list[ArmedFault]] | None = None
        self._delayed: list[tuple[int, int, str, int, bytes]] = []  # (tick, seq, dir, id, data)
        self._delay_seq = 0
        self._sensor_events: list[tuple[int, int, float, float]] = []  # (tick, index, offset, stuck)
        self._next_sensor_tick = _NEVER
        if faults:
            self._arm(faults)
        self._reset_run_state()

    # ------------------------------------------------------------------ set-up helpers
    def _bind_codecs(self, contract: Contract, max_delta_counter: int, jit: bool) -> None:
        """One codec per message, its hot-path methods bound once (the Codec's per-frame fast
        path, without the dict lookups). The map's roles say which message is which: tick (sent
        every period), command (the answer), and the plant's other messages on their DBC cycle."""
        # E2E NONEWDATA after more than cmd_timeout_periods + 0.5 cycles: the same instant as the
        # command timeout, and never on the float boundary of a whole number of ticks
        self.codec = Codec(contract, node="plant", max_delta_counter=max_delta_counter,
                           timeout_cycles=self.cmd_timeout_periods + 0.5)
        tx = contract.sent_by("plant")
        self._own_ids = frozenset(m.key for m in tx)
        self._rx: dict[int, MessageCodec] = {m.key: self.codec.messages[m.name] for m in contract.received_by("plant")}
        self._ignored = contract.ignored_keys
        tick, cmd = contract.role("tick"), contract.role("command")
        self._fast = self.codec.messages[tick.name]
        self._tick_mod = tick.protection.modulus or 1  # the tick's counter: k mod this
        self._slow_codecs = [self.codec.messages[m.name] for m in tx if m.role != "tick"]
        self._cmd_codec = self.codec.messages[cmd.name]
        self._cmd_id = cmd.key
        self._cmd_rx = self._cmd_codec.receiver
        self._echo = cmd.pairing == "echo"
        # per received key: (dlc, E2E check, decoder, is the command); the command decodes
        # straight to the tuple (seq, mode, u_d, u_q, i_q) (decode_values without the dict)
        self._rx_entry = {fid: (mc.spec.dlc, mc.receiver.check,
                                quantity_unpacker(mc, _CMD_QUANTITIES) if fid == self._cmd_id else quantity_decoder(mc),
                                fid == self._cmd_id)
                          for fid, mc in self._rx.items()}
        # reused frames: VirtualBus.send copies, SocketCAN packs at once; with a frame_hook every
        # send gets a fresh Message, because a hook may keep it
        self._tx_msg = {m.key: spec_frame(m) for m in tx}
        self._tx_spec = {m.key: m for m in tx}
        # the tick positional: the frame encode({signal: quantity value, ...}, counter) gives
        self._fast_frame = _tick_frame(tick, self._fast.packer(tuple(b.signal for b in tick.bindings), jit=jit))
        self._fast_id = tick.key
        self._fast_msg = self._tx_msg[self._fast_id]
        # the driver's demand is sampled with the frame that carries it (PlantSlow by default)
        carrier = contract.carrier("steer_angle_cmd") or contract.carrier("steer_angle")
        self._demand_codec = self.codec.messages[carrier[0].name] if carrier and carrier[0].role != "tick" else None
        control = contract.role("control")
        self._control = self.codec.messages[control.name] if control is not None else None
        self._control_id = control.key if control is not None else -1
        if control is not None:  # the harness's frame: this node puts it on the bus for the harness
            self._tx_msg[control.key] = spec_frame(control)
            self._tx_spec[control.key] = control
            self._own_ids |= {control.key}

    def _build_schedule(self, jit: bool) -> None:
        """The plant's cyclic frames due in tick k: k % cycle == offset (DBC cycle time and
        GenMsgStartDelayTime), in DBC order, each with its frame builder."""
        self._slow: list[tuple[int, int, MessageCodec, Callable[[], bytes]]] = []
        for mc in self._slow_codecs:
            cyc, off = self._ticks(mc.spec.cycle_ms), self._ticks(mc.spec.offset_ms)
            if cyc < 1:
                raise NodeError(f"{mc.spec.name}: cycle {mc.spec.cycle_ms} ms shorter than the period")
            self._slow.append((cyc, off % cyc, mc, _frame_builder(self, mc, jit)))

    def _reset_run_state(self) -> None:
        self.counters = PlantStats()
        self._latency = [0] * 16
        self.k = 0
        self.t = 0.0
        self.state = PlantState.INIT
        self.fault: str | None = None
        self.started = False
        self.stopped = False
        self._finished = False
        self.delta_cmd = 0.0
        self.hands_off = False
        self._next_slow = 0
        self.measurement: list[float] = [0.0] * 6
        self.ecu_status: dict[str, float | int] = {}
        self.harness_control: dict[str, float | int] = {}
        self._cmd = (0, 0.0, 0.0, 0.0, 0)  # mode, u_d, u_q, i_q, brake request of the last valid command
        self._fresh = False
        self._expect = 0
        self._answer_gone = False
        self._missed = 0
        self._valid_run = 0
        self._silent = 0
        self._window = 0  # FaultFlags bits seen since the last PlantStatus (plain int: hot path)
        self._e2e_reported = 0
        self._U_br = self.params.bus.U_br

    def _ticks(self, ms: int) -> int:
        return round(ms * 1e-3 / self.period)

    def _arm(self, faults: FaultSet) -> None:
        by_name = {m.name: m for m in self.contract.messages}
        tx: dict[int, list[ArmedFault]] = {}
        rx: dict[int, list[ArmedFault]] = {}
        self._armed = [ArmedFault(f) for f in faults.frames]
        for f, armed in zip(faults.frames, self._armed):
            spec = by_name.get(f.message)
            if spec is None:
                raise NodeError(f"fault on unknown message {f.message!r}; known: {', '.join(by_name)}")
            mine = spec.key in self._own_ids
            if (f.direction == "tx") != mine:
                raise NodeError(f"fault {f.direction} {f.message}: the plant {'sends' if mine else 'receives'} it")
            (tx if f.direction == "tx" else rx).setdefault(spec.key, []).append(armed)
        self._tx_faults = tx or None
        self._rx_faults = rx or None
        events = []  # (tick, order, index, offset, stuck): in one tick, ends before starts
        for s in faults.sensors:
            idx = SENSOR_INDEX[s.sensor]
            events.append((s.start, 1, idx, s.offset, math.nan if s.stuck is None else float(s.stuck)))
            if s.stop is not None:
                events.append((s.stop, 0, idx, 0.0, math.nan))
        events.sort(key=lambda e: e[:2])
        self._sensor_events = [(e[0], e[2], e[3], e[4]) for e in events]
        self._next_sensor_tick = self._sensor_events[0][0] if events else _NEVER

    # ------------------------------------------------------------------ public
    @property
    def command(self) -> tuple:
        """(CommandMode, VoltageDRef, VoltageQRef, CurrentQRef, BrakeChopperRequest) of the last
        valid EcuCommand, the one the plant applies (held over missed periods)."""
        return self._cmd

    @property
    def missed_periods(self) -> int:
        """Consecutive periods run without a valid command for them (0 after a valid one)."""
        return self._missed

    def frames_faulted(self) -> list[int]:
        """For each FrameFault of the node's FaultSet, in its order: the frames it acted on."""
        return [a.acted for a in self._armed]

    def rx_counts(self) -> list:
        """(message name, live E2E receive counts) per received message; the counts update in place."""
        return [(mc.spec.name, mc.receiver.counts) for mc in self._rx.values()]

    def stats(self) -> PlantStats:
        """A snapshot of the counters, with E2E counts per received message and pacing stats."""
        s = replace(self.counters)
        s.e2e = {mc.spec.name: replace(mc.receiver.counts) for mc in self._rx.values()}
        s.cmd_latency = tuple(self._latency) if not self.lockstep else ()
        p = self.pacer.stats()
        s.pacing = replace(p, ticks=s.periods) if isinstance(self.pacer, LockstepPacer) else p
        return s

    def announce(self, control: RunControl) -> None:
        """The run protocol (docs/ecu-integration.md): the harness's control frame (HarnessControl
        by default) with run_control = start before tick 0, stop after the last period, reset
        after a run that ended early; the pacing mode, the seed and the protocol version with it.
        Nothing where the map has no control message."""
        mc = self._control
        if mc is None:
            return
        now = {"run_control": int(control), "pacing_mode": 0 if self.lockstep else 1, "seed": self.seed & _U16,
               "protocol_version": self.contract.protocol_version}
        self._send_raw(mc.spec.key, mc.encode(mc.spec.signal_values(now)))

    def finish(self) -> None:
        """After the last period: announce stop (reset if the node stopped on a fault)."""
        if self.started and not self._finished:
            self._finished = True
            self.announce(RunControl.RESET if self.fault is not None else RunControl.STOP)

    def start(self) -> None:
        """Announce the run, sample the initial state and publish tick 0. The first kernel call
        (numba may compile or load it, ~1 s) happens before the pacer's clock starts."""
        if self.started:
            raise RuntimeError("plant node already started")
        self.started = True
        self.announce(RunControl.START)
        self._set_demand(0)
        self._apply_sensor_events(0)
        meas = self.plant.period(0, self.sensors)
        self.pacer.start()
        if not self.lockstep:
            self.pacer.wait_next()
        self._publish(0, meas.tolist())

    def step(self, wait_s: float | None = None, pump: Callable[[float], int] | None = None) -> bool:
        """One tick. False once the node has stopped (see `fault`).

        Lockstep: wait at most wait_s (default lockstep_timeout_s) for the answering command.
        pump: for a driver running the ECU in this thread, called whenever the plant's queue is
        empty (the in-process "wait": let the ECU handle what it has); it returns the number of
        frames it handled, 0 meaning the ECU has nothing left, so the command is missing."""
        if self.stopped:
            return False
        st = self.counters
        k_prev = self.k
        if self.lockstep:
            if self._collect(k_prev % self._tick_mod, self.lockstep_timeout_s if wait_s is None else wait_s, pump):
                self._silent = 0
            elif self._answer_gone:  # the answer came and was unusable, or a fault of ours took it: no wait
                self._silent = 0
            else:
                st.lockstep_timeouts += 1
                self._window |= F_LOCKSTEP
                self._silent += 1
                if self.silence_abort_periods is not None and self._silent >= self.silence_abort_periods:
                    self._abort(
                        f"controller silent: no {self._cmd_codec.spec.name} for {self._silent} periods "
                        f"(lockstep timeout {self.lockstep_timeout_s:g} s each)"
                    )
                    return False
            k = k_prev + 1
        else:
            k = self.pacer.wait_next().index
            self._drain()
        n = k - k_prev
        self._apply_command()
        if k >= self._next_sensor_tick:
            self._apply_sensor_events(k)
        plant = self.plant
        meas = plant.period(n * self._n_sub, self.sensors)
        self.k = k
        self.t = k * self.period
        st.periods += n
        a = self._aux
        if a[_A_NONFINITE]:  # fail closed: the model blew up (a parameter far outside its range)
            i = int(a[_A_NONFINITE]) - 1
            self._abort(f"non-finite plant state {M.X_NAMES[i]} = {plant.x[i]} at t = {self.t:.4f} s")
            return False
        if a[_A_UDC_MAX] > self._U_br:
            self._window |= F_OVERVOLTAGE
        if a[_A_OVERSPEED] > 0.5:
            self._window |= F_OVERSPEED
        if a[_A_DIODE] > 0.5:
            self._window |= F_DIODE
        self._publish(k, meas.tolist())
        if not self.lockstep:
            self.pacer.tick_done()
        return True

    def wait_for_ecu(self, timeout_s: float) -> bool:
        """After start(): True once an ECU has answered (lockstep: the command answering tick 0,
        kept for tick 0's period; realtime: any EcuCommand), False after timeout_s of silence."""
        if self.lockstep:
            if self._collect(0, timeout_s):
                self._fresh = True
                return True
            return False
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.05)
            if msg is not None and (msg.arbitration_id | EXTENDED_KEY if msg.is_extended_id
                                    else msg.arbitration_id) == self._cmd_id:
                self._receive(msg)
                return True
        return False

    # ------------------------------------------------------------------ receive
    def _collect(self, expect: int, wait_s: float, pump: Callable[[float], int] | None = None) -> bool:
        """Lockstep: handle frames until the command answering tick `expect` (its echo, or the
        first after the tick), at most wait_s. An answer that came unusable (WRONGCRC,
        WRONGSEQUENCE) or that a fault of the harness dropped, delayed or corrupted ends the
        wait at once (`_answer_gone`): nothing else will answer this tick."""
        self._expect = expect
        self._answer_gone = False
        if self._delayed and self._delayed[0][0] <= self.k + 1:
            self._release_delayed(self.k + 1, "rx")
        if self._fresh:  # a delayed frame released just now answered this period
            return True
        recv = self.bus.recv
        while True:
            msg = recv(0.0)
            while msg is not None:
                if self._receive(msg):
                    return True
                msg = recv(0.0)
            if pump is None or not pump(0.0):
                break
        if wait_s <= 0.0 or self._answer_gone:
            return False
        deadline = time.monotonic() + wait_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            msg = recv(left)
            if msg is not None and self._receive(msg):
                return True
            if self._answer_gone:
                return False

    def _drain(self) -> None:
        """Realtime: everything that arrived since the last tick, without blocking."""
        self._expect = -1
        if self._delayed and self._delayed[0][0] <= self.k + 1:
            self._release_delayed(self.k + 1, "rx")
        recv = self.bus.recv
        msg = recv(0.0)
        while msg is not None:
            self._receive(msg)
            msg = recv(0.0)

    def _receive(self, msg: can.Message) -> bool:
        """One frame off the bus. True if it is the valid command this period waits for."""
        fid = msg.arbitration_id | EXTENDED_KEY if msg.is_extended_id else msg.arbitration_id
        if fid in self._own_ids:
            self.counters.own_id_rx += 1  # our own frame echoed (receive_own_messages) or a second plant
            return False
        self.counters.frames_rx += 1
        if self.frame_hook is not None:
            self.frame_hook("rx", msg)
        if msg.is_error_frame or msg.is_remote_frame:
            if msg.is_error_frame:
                self.counters.error_frames += 1
            else:
                self.counters.remote_frames += 1
            return False
        if self._rx_faults is not None and fid in self._rx_faults:
            return self._fault_rx(fid, bytes(msg.data))
        return self._process(fid, msg.data)

    def _process(self, fid: int, data: bytes | bytearray) -> bool:
        """fid: the frame's key (its ID, EXTENDED_KEY set for a 29-bit one)."""
        entry = self._rx_entry.get(fid)
        if entry is None:
            if fid in self._ignored:
                self.counters.ignored_rx += 1  # a DBC message the map leaves out
            else:
                self.counters.unexpected_ids += 1
            return False
        dlc, check, decode, is_cmd = entry
        if len(data) != dlc:
            self.counters.bad_dlc += 1
            return False
        status = check(data, self.t)
        if status not in _VALID:
            if is_cmd and status in _UNUSABLE:
                self._answer_gone = True  # an answer, but not one to use
            return False  # counted by kind in the receiver
        v = decode(data)
        if not is_cmd:
            if fid == self._control_id:
                self.harness_control = v
            else:  # the ECU's status (a multiplexed one carries part of it per frame)
                self.ecu_status = {**self.ecu_status, **v}
            return False
        seq = v[0]  # v: (seq, mode, u_d, u_q, i_q, brake request), _CMD_QUANTITIES
        if self.lockstep:
            if self._echo and seq != self._expect:
                self.counters.stale_commands += 1
                return False
        elif self._echo:
            self._latency[min((self.k - seq) % self._tick_mod, 15)] += 1
        self._cmd = v[1:]  # (mode, u_d, u_q, i_q, brake request)
        self._fresh = True
        return True

    def _fault_rx(self, fid: int, data: bytes) -> bool:
        k = self.k + 1  # the tick this frame is collected for
        for af in self._rx_faults[fid]:  # type: ignore[index]
            if af.hits(k):
                self.counters.faults_injected += 1
                f = af.f
                if fid == self._cmd_id and f.action != "duplicate" and self._answers(data):
                    self._answer_gone = True  # the harness took this tick's answer: do not wait for it
                if f.action == "drop":
                    return False
                if f.action == "delay":
                    self._hold(k + f.periods, "rx", fid, data)
                    return False
                if f.action == "duplicate":
                    first = self._process(fid, data)
                    return self._process(fid, data) or first
                data = corrupt(data, f)
        return self._process(fid, data)

    def _answers(self, data: bytes) -> bool:
        """Lockstep: the command frame answers the tick collected now (its echo, or any by order)."""
        if self._expect < 0:
            return False
        if not self._echo:
            return True
        entry = self._rx_entry[self._cmd_id]
        return len(data) == entry[0] and entry[2](data)[0] == self._expect

    def _hold(self, tick: int, direction: str, fid: int, data: bytes) -> None:
        self._delay_seq += 1
        bisect.insort(self._delayed, (tick, self._delay_seq, direction, fid, data))

    def _release_delayed(self, k: int, direction: str) -> None:
        keep = []
        for item in self._delayed:
            if item[0] <= k and item[2] == direction:
                if direction == "rx":
                    self._process(item[3], item[4])
                else:
                    self._send_raw(item[3], item[4])
            else:
                keep.append(item)
        self._delayed = keep

    # ------------------------------------------------------------------ command and safe state
    def _apply_command(self) -> None:
        st = self.counters
        if self._fresh:
            self._fresh = False
            self._missed = 0
            if self.state is _SAFE:
                self._valid_run += 1
                if self._valid_run >= self.resume_periods:
                    self.state = _RUN  # policy: resume_periods valid commands in a row
            elif self.state is _INIT:
                self.state = _RUN
        else:
            st.cmd_missed += 1
            self._missed += 1
            self._valid_run = 0
            self._cmd_rx.poll_timeout(self.t)
            if self._missed >= self.cmd_timeout_periods:
                self._window |= F_CMD_TIMEOUT
                if self.state is not _SAFE:
                    self.state = _SAFE
                    st.cmd_timeouts += 1
                    st.safe_state_entries += 1
        plant = self.plant
        if self.state is _RUN:
            mode, u_d, u_q, i_q, brake = self._cmd  # held over missed periods (zero-order hold)
            plant.set_brake_request(brake)  # the chopper request (docs/model.md)
            if mode == 1:
                plant.command_voltage(u_d, u_q)
            elif mode == 2:
                plant.command_current(i_q)
            else:
                plant.gates_off()  # 0 disabled, 3 reserved (DBC: treated as disabled)
        elif self.state is _SAFE:
            # SAFE_STATE: active short circuit (zero voltage vector). The SAT cannot fling the
            # wheel (the short-circuited machine damps it: ~7 rad/s peak instead of ~70 with
            # i_q* = 0 from 6 deg at 30 km/h), and no energy is pumped into the bus; the chopper
            # still guards it. See docs/nodes.md.
            plant.command_voltage(0.0, 0.0)
            plant.set_brake_request(False)  # no request: eq (17) alone guards the bus
            st.safe_state_periods += 1
            self._window |= F_SAFE
        else:
            # INIT (wheel at rest, nothing commanded yet): current mode, i_q* = 0
            plant.command_current(0.0)

    def _abort(self, reason: str) -> None:
        """Stop: gates off, PlantState fault, and one last PlantSlow + PlantStatus saying why."""
        self.fault = reason
        self.state = PlantState.FAULT
        self.stopped = True
        self.plant.gates_off()
        for _, _, mc, frame in self._slow:
            self._transmit(mc.spec.key, frame())

    # ------------------------------------------------------------------ transmit
    def _set_demand(self, k: int) -> None:
        if self.demand is not None:
            d, v, off = self.demand(k * self.period)
            self.delta_cmd = d
            self.hands_off = bool(off)
            self.plant.set_vehicle_speed(v)

    def _apply_sensor_events(self, k: int) -> None:
        ev = self._sensor_events
        s = self.sensors
        while ev and ev[0][0] <= k:
            _, idx, off, stuck = ev.pop(0)
            s.offset[idx] = off
            s.stuck[idx] = stuck
        self._next_sensor_tick = ev[0][0] if ev else _NEVER

    def _quantities(self, status: bool) -> dict:
        """The plant's quantities now, in their native units (hil.contract's QUANTITIES); with
        status, also the status ones, which read and reset the FaultFlags window."""
        m = self.measurement
        q = {"plant_state": int(self.state), "steer_angle": m[S_DELTA_DEG],
             "steer_angle_cmd": math.degrees(self.delta_cmd), "vehicle_speed": m[S_V_KMH],
             "brake_duty": float(self.plant.aux[_A_DUTY]), "hands_off": int(self.hands_off),
             "bus_voltage": m[S_UDC], "current_q": m[S_IQ], "current_d": m[S_ID], "motor_speed": m[S_OMEGA]}
        if status:
            q.update(self._status_quantities())
        return q

    def _status_quantities(self) -> dict:
        flags = self._window
        if self.state is _SAFE:
            flags |= F_SAFE
        if self.plant.u[M.U_SRCON] < 0.5:
            flags |= F_SOURCE
        st = self.counters
        e2e = e2e_error_count(mc.receiver.counts for mc in self._rx.values())
        if e2e > self._e2e_reported:
            flags |= F_E2E
        self._e2e_reported = e2e
        self._window = 0
        return {"fault_flags": int(flags), "cmd_timeout_count": min(st.cmd_missed, _U16),
                "e2e_error_count": min(e2e, _U16)}

    def _publish(self, k: int, m: list[float]) -> None:
        self.measurement = m
        if self._delayed and self._delayed[0][0] <= k:
            self._release_delayed(k, "tx")
        if k >= self._next_slow:
            self._publish_slow(k)
        if self._demand_codec is None:
            self._set_demand(k)  # no cyclic frame carries the demand: sampled every period
        data = self._fast_frame(self, m, k % self._tick_mod)
        if self._tx_faults is None:  # _transmit and _send_raw, inlined
            msg, hook = self._fast_msg, self.frame_hook
            msg.data = data
            if hook is not None:
                msg.timestamp = time.time()
            try:
                self.bus.send(msg)
            except can.CanError:
                self.counters.tx_errors += 1
            else:
                self.counters.frames_tx += 1
                if hook is not None:
                    hook("tx", msg)
        else:
            self._transmit(self._fast_id, data)

    def _publish_slow(self, k: int) -> None:
        """The slow frames due in tick k, in DBC order (PlantSlow, PlantStatus), before PlantFast.
        The driver's demand is sampled with PlantSlow, the frame that carries it."""
        nxt = _NEVER
        for cyc, off, mc, frame in self._slow:
            if k % cyc == off:
                if mc is self._demand_codec:
                    self._set_demand(k)
                self._transmit(mc.spec.key, frame())
            due = k + ((off - k) % cyc or cyc)
            if due < nxt:
                nxt = due
        self._next_slow = nxt

    def _transmit(self, fid: int, data: bytes) -> None:
        """One encoded frame: tx faults, then the bus."""
        if self._tx_faults is not None and fid in self._tx_faults:
            for af in self._tx_faults[fid]:
                if af.hits(self.k):
                    self.counters.faults_injected += 1
                    f = af.f
                    if f.action == "drop":
                        return
                    if f.action == "delay":
                        self._hold(self.k + f.periods, "tx", fid, data)
                        return
                    if f.action == "duplicate":
                        self._send_raw(fid, data)
                    else:
                        data = corrupt(data, f)
        self._send_raw(fid, data)

    def _send_raw(self, fid: int, data: bytes) -> None:
        hook = self.frame_hook
        msg = self._tx_msg[fid]
        msg.data = data  # bytes: VirtualBus's deepcopy of bytes is free, of a bytearray not
        if hook is not None:
            # the same reused TxFrame (its fast deepcopy), stamped: the observers read it at once
            # and keep nothing of it (a fresh can.Message here cost ~8 us a frame in deepcopy)
            msg.timestamp = time.time()
        try:
            self.bus.send(msg)
        except can.CanError:
            self.counters.tx_errors += 1
            return
        self.counters.frames_tx += 1
        if hook is not None:
            hook("tx", msg)
