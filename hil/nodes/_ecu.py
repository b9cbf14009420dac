"""The reference ECU as a CAN node: a controller from hil.controllers behind the sbw-hil contract.

Every E2E-valid PlantFast is one ECU tick: build a Measurement from it and the latest PlantSlow
(held between its 10 ms updates), step the controller, answer with exactly one EcuCommand whose
SeqEcho is that PlantFast's counter, and after every 10th answer at phase 5 (the DBC's
GenMsgStartDelayTime) send EcuStatus. Bad frames are counted, never raised. docs/nodes.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

import can

from hil.contract import VALID_STATUSES as _VALID
from hil.contract import (
    Codec,
    Contract,
    ControllerType,
    MessageCodec,
    PlantState,
    tx_frame,
)
from hil.controllers.base import Controller, Measurement
from hil.errors import NodeError, RunFault

from ._stats import EcuStats

_DEG = math.pi / 180.0
_SAFE = int(PlantState.SAFE_STATE)
_FAST_SIGNALS = ("PlantFast_State", "BusVoltage", "CurrentQ", "CurrentD", "MotorSpeed")



def controller_type(name: str) -> ControllerType:
    """EcuStatus.ControllerType for a controller name; EXTERNAL for anything not in the table."""
    try:
        return ControllerType[name.upper()]
    except KeyError:
        return ControllerType.EXTERNAL


class EcuNode:
    """The ECU on a python-can bus (the caller owns the bus)."""

    def __init__(
        self,
        bus: can.BusABC,
        contract: Contract,
        controller: Controller,
        *,
        period: float = 1e-3,
        frame_hook: Callable[[str, can.Message], None] | None = None,
        max_delta_counter: int = 1,
        timeout_cycles: float = 3.5,
        status_type: ControllerType | None = None,
    ) -> None:
        if not period > 0:
            raise NodeError(f"period must be > 0, got {period!r}")
        self.bus = bus
        self.contract = contract
        self.controller = controller
        self.period = period
        self.frame_hook = frame_hook
        # ticks are whole periods: a timeout of n + 0.5 cycles never sits on a float boundary
        self.codec = Codec(contract, node="ECU", max_delta_counter=max_delta_counter,
                           timeout_cycles=timeout_cycles)
        self._own_ids = frozenset(m.frame_id for m in contract.messages if m.sender == "ECU")
        self._rx: dict[int, MessageCodec] = {
            m.frame_id: self.codec.messages[m.name] for m in contract.messages
            if "ECU" in m.receivers and m.sender != "ECU"
        }
        self._fast_id = contract.message("PlantFast").frame_id
        # per received ID: (dlc, E2E check, decoder); PlantFast decodes straight to the tuple
        # _answer takes (the values decode_values has, without the dict)
        self._rx_entry = {fid: (mc.spec.dlc, mc.receiver.check,
                                mc.unpacker(_FAST_SIGNALS) if fid == self._fast_id else mc.decode_values)
                          for fid, mc in self._rx.items()}
        self._slow_id = contract.message("PlantSlow").frame_id
        self._status_id = contract.message("PlantStatus").frame_id
        self._cmd = self.codec.messages["EcuCommand"]
        self._stat = self.codec.messages["EcuStatus"]
        spec = self._stat.spec
        ms = round(period * 1e3, 9)
        self._stat_cycle = max(1, round(spec.cycle_ms / ms)) if spec.cycle_ms else 0
        self._stat_offset = round(spec.offset_ms / ms) % self._stat_cycle if self._stat_cycle else 0
        self._type = int(status_type if status_type is not None else controller_type(controller.name))
        self._cmd_msg = tx_frame(self._cmd.spec.frame_id, self._cmd.spec.dlc)
        self._stat_msg = tx_frame(spec.frame_id, spec.dlc)
        # EcuCommand positional: the frame encode({"SeqEcho": ..., ...}) gives
        self._cmd_pack = self._cmd.packer(("SeqEcho", "VoltageDRef", "VoltageQRef", "CurrentQRef",
                                           "CommandMode"))
        self.counters = EcuStats()
        self.ticks = 0
        # slow-frame values, held between PlantSlow frames (SI)
        self.delta_f = 0.0
        self.delta_cmd = 0.0
        self.hands_off = False
        self.v = 0.0
        self.plant_state = PlantState.INIT
        self.last_command = None

    @property
    def t(self) -> float:
        """The ECU's clock: answered PlantFast frames x period (simulated time in lockstep)."""
        return self.ticks * self.period

    def rx_counts(self) -> list:
        """(message name, live E2E receive counts) per received message; the counts update in place."""
        return [(mc.spec.name, mc.receiver.counts) for mc in self._rx.values()]

    def stats(self) -> EcuStats:
        s = replace(self.counters)
        s.e2e = {mc.spec.name: replace(mc.receiver.counts) for mc in self._rx.values()}
        return s

    # ------------------------------------------------------------------ driving
    def poll(self, timeout: float = 0.0) -> int:
        """Handle pending frames, up to and including the next PlantFast it answers (lockstep
        delivers one per tick, so the in-process driver never pays for an empty read). The first
        read waits up to `timeout` s. Returns the number of frames handled."""
        recv = self.bus.recv
        msg = recv(timeout)
        n = 0
        while msg is not None:
            n += 1
            if self.handle(msg):
                break
            msg = recv(0.0)
        return n

    def run(self, stop_event: object = None, duration: float | None = None,
            idle_timeout: float | None = None, recv_timeout: float = 0.05) -> EcuStats:
        """Standalone: loop on bus.recv until stop_event.is_set(), `duration` seconds of ECU time
        (answered PlantFast x period), or `idle_timeout` wall seconds without any frame."""
        is_set = getattr(stop_event, "is_set", None)
        n = None if duration is None else round(duration / self.period)
        recv = self.bus.recv
        last = time.monotonic()
        while not (is_set is not None and is_set()):
            if n is not None and self.ticks >= n:
                break
            msg = recv(recv_timeout)
            if msg is not None:
                self.handle(msg)
                if idle_timeout is not None:
                    last = time.monotonic()
            elif idle_timeout is not None and time.monotonic() - last > idle_timeout:
                break
        return self.stats()

    # ------------------------------------------------------------------ frames
    def handle(self, msg: can.Message) -> bool:
        """One received frame; True if it was a PlantFast that got answered."""
        st = self.counters
        fid = msg.arbitration_id
        if fid in self._own_ids and not msg.is_extended_id:
            st.own_id_rx += 1
            return False
        st.frames_rx += 1
        if self.frame_hook is not None:
            self.frame_hook("rx", msg)
        if msg.is_error_frame or msg.is_remote_frame:
            if msg.is_error_frame:
                st.error_frames += 1
            else:
                st.remote_frames += 1
            return False
        entry = None if msg.is_extended_id else self._rx_entry.get(fid)
        if entry is None:
            st.unexpected_ids += 1
            return False
        dlc, check, decode = entry
        data = msg.data
        if len(data) != dlc:
            st.bad_dlc += 1
            return False
        if check(data, self.ticks * self.period) not in _VALID:
            return False
        v = decode(data)
        if fid == self._fast_id:
            self._answer(data[1] & 0x0F, v)
            return True
        if fid == self._slow_id:
            self.delta_f = v["SteerAngle"] * _DEG
            self.delta_cmd = v["SteerAngleCmd"] * _DEG
            self.hands_off = v["DriverHandsOff"] != 0
            self.v = v["VehicleSpeed"] / 3.6
            self.plant_state = v["PlantState"]
        elif fid == self._status_id:
            st.plant_fault_flags |= v["FaultFlags"]
        return False

    def _answer(self, seq: int, v: tuple) -> None:
        """v: the PlantFast values of _FAST_SIGNALS."""
        st = self.counters
        state, u_dc, i_q, i_d, omega_m = v
        self.plant_state = state
        if state == _SAFE:
            st.plant_safe_state_frames += 1
        tick = self.ticks
        m = Measurement(tick * self.period, u_dc, i_q, i_d, omega_m, self.delta_f, self.delta_cmd, self.v,
                        self.hands_off)
        cmd = self.controller.step(m)
        if not math.isfinite(cmd.u_d + cmd.u_q + cmd.i_q):  # fail closed: never send a clamped NaN
            raise RunFault(f"non-finite controller output (u_d {cmd.u_d}, u_q {cmd.u_q}, i_q {cmd.i_q}) "
                           f"at t = {m.t:.4f} s")
        self.last_command = cmd
        data = self._cmd_pack(seq, cmd.u_d, cmd.u_q, cmd.i_q, cmd.mode)
        if self.frame_hook is None:  # _send, inlined
            msg = self._cmd_msg
            msg.data = data
            try:
                self.bus.send(msg)
            except can.CanError:
                st.tx_errors += 1
            else:
                st.frames_tx += 1
        else:
            self._send(self._cmd_msg, data)
        self.ticks = tick + 1
        st.answered += 1
        if self._stat_cycle and tick % self._stat_cycle == self._stat_offset:
            s = self.controller.status()
            if not math.isfinite(s.leso_disturbance + s.leso_u_dc):
                raise RunFault(f"non-finite controller state (LESO disturbance {s.leso_disturbance}, "
                               f"u_dc estimate {s.leso_u_dc}) at t = {m.t:.4f} s")
            self._send(self._stat_msg, self._stat.encode({
                "LesoDisturbance": s.leso_disturbance, "LesoBusVoltage": s.leso_u_dc,
                "Derating": int(bool(s.derating)), "ControllerState": int(s.state),
                "ControllerType": self._type,
            }))

    def _send(self, msg: can.Message, data: bytes) -> None:
        hook = self.frame_hook
        if hook is None:
            msg.data = data  # reused Message: VirtualBus copies it, SocketCAN packs it at once
        else:
            msg = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                              is_extended_id=False, dlc=len(data), data=data, is_rx=False)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.counters.tx_errors += 1
            return
        self.counters.frames_tx += 1
        if hook is not None:
            hook("tx", msg)
