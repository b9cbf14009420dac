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
    Codec,
    Contract,
    FaultFlag,
    MessageCodec,
    PlantState,
    e2e_error_count,
    tx_frame,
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
from ._pacing import LockstepPacer, Pacer, make_pacer
from ._stats import PlantStats

PACING_MODES = ("lockstep", "realtime")
_CMD_SIGNALS = ("SeqEcho", "CommandMode", "VoltageDRef", "VoltageQRef", "CurrentQRef")
_U16 = 0xFFFF
_NEVER = 1 << 62
_INIT, _RUN, _SAFE, _FAULT = PlantState.INIT, PlantState.RUN, PlantState.SAFE_STATE, PlantState.FAULT
_A_UDC_MAX, _A_OVERSPEED, _A_DIODE, _A_DUTY, _A_NONFINITE = (M.A_UDC_MAX, M.A_OVERSPEED, M.A_DIODE, M.A_DUTY,
                                                         M.A_NONFINITE)
# FaultFlags bits as plain ints: IntFlag arithmetic costs a microsecond per operation
F_CMD_TIMEOUT, F_E2E, F_OVERVOLTAGE, F_OVERSPEED, F_SAFE, F_LOCKSTEP, F_DIODE, F_SOURCE = (
    int(FaultFlag.CMD_TIMEOUT), int(FaultFlag.E2E_ERROR), int(FaultFlag.OVERVOLTAGE),
    int(FaultFlag.OVERSPEED), int(FaultFlag.SAFE_STATE), int(FaultFlag.LOCKSTEP_TIMEOUT),
    int(FaultFlag.DIODE_CONDUCTION), int(FaultFlag.SOURCE_LOST))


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
        self.frame_hook = frame_hook
        self._n_sub = n_sub
        self.plant = Plant(self.params, jit=jit)
        self.sensors = SensorModel(self.params, seed, jit=jit)
        self.pacer: Pacer = pacer if pacer is not None else make_pacer(pacing, period)
        if self.pacer.mode != pacing:
            raise NodeError(f"pacer mode {self.pacer.mode!r} does not match pacing {pacing!r}")
        if max_delta_counter is None:
            max_delta_counter = 1 if self.lockstep else 3  # docs/can.md: gaps are errors in lockstep
        self._bind_codecs(contract, max_delta_counter)
        self._build_schedule()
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
    def _bind_codecs(self, contract: Contract, max_delta_counter: int) -> None:
        """One MessageCodec per message, its hot-path methods bound once (the Codec's per-frame
        fast path, without the dict lookups)."""
        # E2E NONEWDATA after more than cmd_timeout_periods + 0.5 cycles: the same instant as the
        # command timeout, and never on the float boundary of a whole number of ticks
        self.codec = Codec(contract, node="PLANT", max_delta_counter=max_delta_counter,
                           timeout_cycles=self.cmd_timeout_periods + 0.5)
        tx = [m for m in contract.messages if m.sender == "PLANT"]
        self._own_ids = frozenset(m.frame_id for m in tx)
        self._rx: dict[int, MessageCodec] = {
            m.frame_id: self.codec.messages[m.name] for m in contract.messages
            if "PLANT" in m.receivers and m.sender != "PLANT"
        }
        self._fast = self.codec.messages["PlantFast"]
        self._slow_codec = self.codec.messages["PlantSlow"]
        self._status_codec = self.codec.messages["PlantStatus"]
        self._cmd_codec = self.codec.messages["EcuCommand"]
        self._cmd_id = self._cmd_codec.spec.frame_id
        self._cmd_rx = self._cmd_codec.receiver
        self._ecu_status_id = contract.message("EcuStatus").frame_id
        # per received ID: (dlc, E2E check, decoder, is EcuCommand); EcuCommand decodes straight
        # to the tuple of _CMD_SIGNALS (decode_values without the dict)
        self._rx_entry = {fid: (mc.spec.dlc, mc.receiver.check,
                                mc.unpacker(_CMD_SIGNALS) if fid == self._cmd_id else mc.decode_values,
                                fid == self._cmd_id)
                          for fid, mc in self._rx.items()}
        # reused frames: VirtualBus.send copies, SocketCAN packs at once; with a frame_hook every
        # send gets a fresh Message, because a hook may keep it
        self._tx_msg = {m.frame_id: tx_frame(m.frame_id, m.dlc) for m in tx}
        # PlantFast positional: the frame encode({"PlantFast_State": ..., ...}, counter) gives
        self._fast_pack = self._fast.packer(("PlantFast_State", "BusVoltage", "CurrentQ", "CurrentD",
                                             "MotorSpeed"))
        self._fast_id = self._fast.spec.frame_id
        self._fast_msg = self._tx_msg[self._fast_id]

    def _build_schedule(self) -> None:
        """Slow frames due in tick k: k % cycle == offset (DBC cycle time and GenMsgStartDelayTime)."""
        self._slow: list[tuple[int, int, MessageCodec, Callable[[], dict]]] = []
        for mc, build in ((self._slow_codec, self._slow_values), (self._status_codec, self._status_values)):
            cyc, off = self._ticks(mc.spec.cycle_ms), self._ticks(mc.spec.offset_ms)
            if cyc < 1:
                raise NodeError(f"{mc.spec.name}: cycle {mc.spec.cycle_ms} ms shorter than the period")
            self._slow.append((cyc, off % cyc, mc, build))

    def _reset_run_state(self) -> None:
        self.counters = PlantStats()
        self._latency = [0] * 16
        self.k = 0
        self.t = 0.0
        self.state = PlantState.INIT
        self.fault: str | None = None
        self.started = False
        self.stopped = False
        self.delta_cmd = 0.0
        self.hands_off = False
        self._next_slow = 0
        self.measurement: list[float] = [0.0] * 6
        self.ecu_status: dict[str, float | int] = {}
        self.harness_control: dict[str, float | int] = {}
        self._cmd = (0, 0.0, 0.0, 0.0)  # mode, u_d, u_q, i_q of the last valid command
        self._fresh = False
        self._expect = 0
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
            mine = spec.frame_id in self._own_ids
            if (f.direction == "tx") != mine:
                raise NodeError(f"fault {f.direction} {f.message}: the plant {'sends' if mine else 'receives'} it")
            (tx if f.direction == "tx" else rx).setdefault(spec.frame_id, []).append(armed)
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
        """(CommandMode, VoltageDRef, VoltageQRef, CurrentQRef) of the last valid EcuCommand,
        the one the plant applies (held over missed periods)."""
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

    def start(self) -> None:
        """Sample the initial state and publish tick 0. The first kernel call (numba may compile
        or load it, ~1 s) happens before the pacer's clock starts."""
        if self.started:
            raise RuntimeError("plant node already started")
        self.started = True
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
            if self._collect(k_prev & 0x0F, self.lockstep_timeout_s if wait_s is None else wait_s, pump):
                self._silent = 0
            else:
                st.lockstep_timeouts += 1
                self._window |= F_LOCKSTEP
                self._silent += 1
                if self.silence_abort_periods is not None and self._silent >= self.silence_abort_periods:
                    self._abort(
                        f"controller silent: no EcuCommand for {self._silent} periods "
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
        aux = plant.aux
        if aux[_A_NONFINITE]:  # fail closed: the model blew up (a parameter far outside its range)
            name = M.X_NAMES[int(aux[_A_NONFINITE]) - 1]
            self._abort(f"non-finite plant state {name} = {plant.x[int(aux[_A_NONFINITE]) - 1]} "
                        f"at t = {self.t:.4f} s")
            return False
        if aux[_A_UDC_MAX] > self._U_br:
            self._window |= F_OVERVOLTAGE
        if aux[_A_OVERSPEED] > 0.5:
            self._window |= F_OVERSPEED
        if aux[_A_DIODE] > 0.5:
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
            if msg is not None and msg.arbitration_id == self._cmd_id:
                self._receive(msg)
                return True
        return False

    # ------------------------------------------------------------------ receive
    def _collect(self, expect: int, wait_s: float, pump: Callable[[float], int] | None = None) -> bool:
        """Lockstep: handle frames until the command with SeqEcho == expect, at most wait_s."""
        self._expect = expect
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
        if wait_s <= 0.0:
            return False
        deadline = time.monotonic() + wait_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            msg = recv(left)
            if msg is not None and self._receive(msg):
                return True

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
        fid = msg.arbitration_id
        if fid in self._own_ids and not msg.is_extended_id:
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
            return self._fault_rx(fid, bytes(msg.data), msg.is_extended_id)
        return self._process(fid, msg.data, msg.is_extended_id)

    def _process(self, fid: int, data: bytes | bytearray, extended: bool) -> bool:
        entry = None if extended else self._rx_entry.get(fid)
        if entry is None:
            self.counters.unexpected_ids += 1
            return False
        dlc, check, decode, is_cmd = entry
        if len(data) != dlc:
            self.counters.bad_dlc += 1
            return False
        if check(data, self.t) not in _VALID:
            return False  # counted by kind in the receiver
        v = decode(data)
        if not is_cmd:
            if fid == self._ecu_status_id:
                self.ecu_status = v
            else:
                self.harness_control = v
            return False
        seq = v[0]  # v: the values of _CMD_SIGNALS
        if self.lockstep:
            if seq != self._expect:
                self.counters.stale_commands += 1
                return False
        else:
            self._latency[(self.k - seq) & 0x0F] += 1
        self._cmd = v[1:]  # (CommandMode, VoltageDRef, VoltageQRef, CurrentQRef)
        self._fresh = True
        return True

    def _fault_rx(self, fid: int, data: bytes, extended: bool) -> bool:
        k = self.k + 1  # the tick this frame is collected for
        for af in self._rx_faults[fid]:  # type: ignore[index]
            if af.hits(k):
                self.counters.faults_injected += 1
                f = af.f
                if f.action == "drop":
                    return False
                if f.action == "delay":
                    self._hold(k + f.periods, "rx", fid, data)
                    return False
                if f.action == "duplicate":
                    first = self._process(fid, data, extended)
                    return self._process(fid, data, extended) or first
                data = corrupt(data, f)
        return self._process(fid, data, extended)

    def _hold(self, tick: int, direction: str, fid: int, data: bytes) -> None:
        self._delay_seq += 1
        bisect.insort(self._delayed, (tick, self._delay_seq, direction, fid, data))

    def _release_delayed(self, k: int, direction: str) -> None:
        keep = []
        for item in self._delayed:
            if item[0] <= k and item[2] == direction:
                if direction == "rx":
                    self._process(item[3], item[4], False)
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
            mode, u_d, u_q, i_q = self._cmd  # held over missed periods (zero-order hold)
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
        self._send(self._slow_codec, self._slow_values())
        self._send(self._status_codec, self._status_values())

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

    def _slow_values(self) -> dict:
        m = self.measurement
        return {"PlantState": int(self.state), "SteerAngle": m[S_DELTA_DEG],
                "SteerAngleCmd": math.degrees(self.delta_cmd), "VehicleSpeed": m[S_V_KMH],
                "BrakeDuty": float(self.plant.aux[_A_DUTY]), "DriverHandsOff": int(self.hands_off)}

    def _status_values(self) -> dict:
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
        return {"FaultFlags": int(flags), "CmdTimeoutCount": min(st.cmd_missed, _U16),
                "E2eErrorCount": min(e2e, _U16)}

    def _publish(self, k: int, m: list[float]) -> None:
        self.measurement = m
        if self._delayed and self._delayed[0][0] <= k:
            self._release_delayed(k, "tx")
        if k >= self._next_slow:
            self._publish_slow(k)
        data = self._fast_pack(self.state, m[S_UDC], m[S_IQ], m[S_ID], m[S_OMEGA], counter=k & 0x0F)
        if self._tx_faults is None and self.frame_hook is None:  # _transmit and _send_raw, inlined
            msg = self._fast_msg
            msg.data = data
            try:
                self.bus.send(msg)
            except can.CanError:
                self.counters.tx_errors += 1
            else:
                self.counters.frames_tx += 1
        else:
            self._transmit(self._fast_id, data)

    def _publish_slow(self, k: int) -> None:
        """The slow frames due in tick k, in DBC order (PlantSlow, PlantStatus), before PlantFast.
        The driver's demand is sampled with PlantSlow, the frame that carries it."""
        nxt = _NEVER
        for cyc, off, mc, build in self._slow:
            if k % cyc == off:
                if mc is self._slow_codec:
                    self._set_demand(k)
                self._send(mc, build())
            due = k + ((off - k) % cyc or cyc)
            if due < nxt:
                nxt = due
        self._next_slow = nxt

    def _send(self, mc: MessageCodec, values: dict, counter: int | None = None) -> None:
        self._transmit(mc.spec.frame_id, mc.encode(values, counter))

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
        if hook is None:
            msg = self._tx_msg[fid]
            msg.data = data  # bytes: VirtualBus's deepcopy of bytes is free, of a bytearray not
        else:
            msg = can.Message(timestamp=time.time(), arbitration_id=fid, is_extended_id=False,
                              dlc=len(data), data=data, is_rx=False)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.counters.tx_errors += 1
            return
        self.counters.frames_tx += 1
        if hook is not None:
            hook("tx", msg)
