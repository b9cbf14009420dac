"""The reference ECU as a CAN node: a controller from hil.controllers behind a contract (a DBC
and its I/O map; by default dbc/sbw_hil.dbc).

Every E2E-valid tick frame (PlantFast) is one ECU tick: build a Measurement from it and the
latest values of the plant's other frames (PlantSlow, held between its 10 ms updates), step the
controller, answer with exactly one command frame (EcuCommand; its echo signal, where the map
has one, is the tick's counter), and send the ECU's other messages (EcuStatus) on their DBC
cycle and phase (GenMsgStartDelayTime) in answered ticks. Bad frames are counted, never raised.

The run protocol (docs/ecu-integration.md): a control frame (HarnessControl) with run_control
start, stop or reset, or a tick with counter 0 and plant state init after the ECU has answered
ticks, starts the ECU afresh: controller reset, E2E receivers resynchronised, its clock at 0.
So one ECU process serves any number of runs. docs/nodes.md.
"""

from __future__ import annotations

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
    ControllerType,
    MessageCodec,
    PlantState,
    RunControl,
    spec_frame,
)
from hil.controllers.base import Controller, ControllerStatus, Measurement
from hil.errors import NodeError, RunFault

from ._io import binding_exprs, quantity_decoder, quantity_unpacker
from ._stats import EcuStats

_DEG = math.pi / 180.0
_NEVER = 1 << 62
_SAFE, _INIT = int(PlantState.SAFE_STATE), int(PlantState.INIT)
_TICK_QUANTITIES = ("plant_state", "bus_voltage", "current_q", "current_d", "motor_speed")
_TICK_DEFAULTS = (0, math.nan, 0.0, 0.0, 0.0)
_CMD_ARGS = ("seq_echo", "voltage_d_ref", "voltage_q_ref", "current_q_ref", "command_mode",
             "brake_request")  # _answer's order


def _command_packer(mc, jit: bool) -> Callable[..., bytes]:
    """pack(seq, u_d, u_q, i_q, mode, brake_request) -> the command frame, each in its signal's
    unit; a quantity the map leaves out is not sent (a map without brake_request: no request).
    jit: the codec's compiled packer where it applies (MessageCodec.packer)."""
    names: list[str] = []
    args: list[str] = []
    for i, q in enumerate(_CMD_ARGS):
        b = mc.spec.binding(q)
        if b is not None:
            names.append(b.signal)
            args.append(f"a{i}" if b.factor == 1.0 else f"a{i} * {b.factor!r}")
    pack = mc.packer(names, jit=jit)
    if args == [f"a{i}" for i in range(len(_CMD_ARGS))]:
        return pack
    return eval(f"lambda a0, a1, a2, a3, a4, a5: pack({', '.join(args)})", {"pack": pack})  # noqa: S307


# a status quantity as an expression of the ControllerStatus s (_status_encoder)
_STATUS_EXPR = {"leso_disturbance": "s.leso_disturbance", "leso_bus_voltage": "s.leso_u_dc",
                "derating": "int(bool(s.derating))", "controller_state": "int(s.state)",
                "controller_type": "controller_type"}


def _status_encoder(mc, controller_type: int, jit: bool) -> Callable[[ControllerStatus], bytes]:
    """encode(status) -> one of the ECU's cyclic frames from the controller's status. Positional
    (the codec's packer, compiled where it applies) where every binding is a status quantity,
    unmultiplexed and bound once on a generated codec; else the quantities' dict and encode()."""
    spec = mc.spec
    names = [b.signal for b in spec.bindings]
    if (isinstance(mc, MessageCodec) and len(set(names)) == len(names)
            and all(b.mux is None and b.quantity in _STATUS_EXPR for b in spec.bindings)):
        parts = binding_exprs(spec.bindings, _STATUS_EXPR.__getitem__)
        env = {"pack": mc.packer(names, jit=jit), "controller_type": controller_type}
        return eval(f"lambda s: pack({', '.join(parts)})", env)  # noqa: S307 - our own text

    env = {"controller_type": controller_type}
    quantities = eval(f"lambda s: {{{', '.join(f'{q!r}: {e}' for q, e in _STATUS_EXPR.items())}}}", env)  # noqa: S307
    return lambda s: mc.encode(spec.signal_values(quantities(s)))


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
        jit: bool = True,
    ) -> None:
        if not period > 0:
            raise NodeError(f"period must be > 0, got {period!r}")
        self.bus = bus
        self.contract = contract
        self.controller = controller
        self.period = period
        self.frame_hook = frame_hook
        # ticks are whole periods: a timeout of n + 0.5 cycles never sits on a float boundary
        self.codec = Codec(contract, node="ecu", max_delta_counter=max_delta_counter,
                           timeout_cycles=timeout_cycles)
        self._own_ids = frozenset(m.key for m in contract.sent_by("ecu"))
        self._rx: dict[int, MessageCodec] = {m.key: self.codec.messages[m.name] for m in contract.received_by("ecu")}
        self._ignored = contract.ignored_keys
        tick, cmd = contract.role("tick"), contract.role("command")
        self._fast_id = tick.key
        p = tick.protection
        # the tick's counter, echoed in the answer (P02 at its standard layout: byte 1's low nibble)
        self._tick_counter = (lambda d: d[1] & 0x0F) if p.standard_p02 else (p.counter if p.modulus else (lambda d: 0))
        self._tick_crc = p.crc_ok
        # the fresh-tick-0 rule reads the plant state from the tick: without it, no such rule
        self._fresh_rule = tick.binding("plant_state") is not None
        control = contract.role("control")
        self._control_id = control.key if control is not None else -1
        # per received key: (dlc, E2E check, decoder); the tick decodes straight to the tuple
        # _answer takes (the values decode_values has, without the dict), the others to quantities
        self._rx_entry = {fid: (mc.spec.dlc, mc.receiver.check,
                                quantity_unpacker(mc, tuple(zip(_TICK_QUANTITIES, _TICK_DEFAULTS))) if fid == self._fast_id
                                else quantity_decoder(mc))
                          for fid, mc in self._rx.items()}
        self._cmd = self.codec.messages[cmd.name]
        self._cmd_msg = spec_frame(cmd)
        self._cmd_pack = _command_packer(self._cmd, jit)
        ms = round(period * 1e3, 9)
        self._type = int(status_type if status_type is not None else controller_type(controller.name))
        # the ECU's other messages (EcuStatus): (cycle in ticks, phase, encoder, frame)
        self._cyclic = []
        for m in contract.sent_by("ecu"):
            if m.role == "command" or not m.cycle_ms:
                continue
            cyc = max(1, round(m.cycle_ms / ms))
            encode = _status_encoder(self.codec.messages[m.name], self._type, jit)
            self._cyclic.append((cyc, round(m.offset_ms / ms) % cyc, encode, spec_frame(m)))
        self.counters = EcuStats()
        self.ticks = 0
        self._next_cyclic = 0  # the tick the next cyclic frame is due in (_send_cyclic)
        # slow-frame values, held between PlantSlow frames (SI)
        self.delta_f = 0.0
        self.delta_cmd = 0.0
        self.hands_off = False
        self.v = 0.0
        self.plant_state = PlantState.INIT
        self.last_command = None
        self.runs = 0  # runs served: ticks answered after a start (the run protocol), counted at the first
        self._fresh = True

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
        """One received frame; True if it was a tick that got answered."""
        st = self.counters
        fid = msg.arbitration_id | EXTENDED_KEY if msg.is_extended_id else msg.arbitration_id
        if fid in self._own_ids:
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
        entry = self._rx_entry.get(fid)
        if entry is None:
            if fid in self._ignored:
                st.ignored_rx += 1
            else:
                st.unexpected_ids += 1
            return False
        dlc, check, decode = entry
        data = msg.data
        if len(data) != dlc:
            st.bad_dlc += 1
            return False
        if fid == self._fast_id:
            seq = self._tick_counter(data)
            if (not self._fresh and self._fresh_rule and seq == 0 and self._tick_crc(data)
                    and decode(data)[0] == _INIT):
                self.new_run()  # a plant starting afresh without the run protocol (docs/ecu-integration.md)
            if check(data, self.ticks * self.period) not in _VALID:
                return False
            self._answer(seq, decode(data))
            return True
        if check(data, self.ticks * self.period) not in _VALID:
            return False
        v = decode(data)
        if fid == self._control_id:
            if v.get("run_control") in (RunControl.START, RunControl.STOP, RunControl.RESET):
                self.new_run()
            return False
        q = v.get
        if "steer_angle" in v:
            self.delta_f = v["steer_angle"] * _DEG
        if "steer_angle_cmd" in v:
            self.delta_cmd = v["steer_angle_cmd"] * _DEG
        if "hands_off" in v:
            self.hands_off = v["hands_off"] != 0
        if "vehicle_speed" in v:
            self.v = v["vehicle_speed"] / 3.6
        if "plant_state" in v:
            self.plant_state = v["plant_state"]
        if q("fault_flags") is not None:
            st.plant_fault_flags |= int(v["fault_flags"])
        return False

    def new_run(self) -> None:
        """Forget the run: controller, E2E receivers, the clock and the held plant values. The
        counters and statistics go on (they describe the ECU process)."""
        if self._fresh:
            return  # no tick answered since the last start: nothing to forget
        self._fresh = True
        self.controller.reset()
        for mc in self.codec.messages.values():
            mc.receiver.reset()
        self.ticks = self._next_cyclic = 0
        self.delta_f = self.delta_cmd = self.v = 0.0
        self.hands_off = False
        self.plant_state = PlantState.INIT
        self.last_command = None

    def _answer(self, seq: int, v: tuple) -> None:
        """v: the tick's (state, u_dc, i_q, i_d, omega_m), _TICK_QUANTITIES."""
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
        data = self._cmd_pack(seq, cmd.u_d, cmd.u_q, cmd.i_q, cmd.mode, 1 if cmd.brake_request else 0)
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
        if self._fresh:
            self._fresh = False
            self.runs += 1
        st.answered += 1
        if tick >= self._next_cyclic:
            self._send_cyclic(tick, m.t)

    def _send_cyclic(self, tick: int, t: float) -> None:
        """The cyclic frames due in `tick` (EcuStatus), and the tick the next is due in."""
        nxt = _NEVER
        for cyc, off, encode, frame in self._cyclic:
            if tick % cyc == off:
                self._send(frame, encode(self._status(t)))
            due = tick + ((off - tick) % cyc or cyc)
            if due < nxt:
                nxt = due
        self._next_cyclic = nxt

    def _status(self, t: float) -> ControllerStatus:
        s = self.controller.status()
        if not math.isfinite(s.leso_disturbance + s.leso_u_dc):
            raise RunFault(f"non-finite controller state (LESO disturbance {s.leso_disturbance}, "
                           f"u_dc estimate {s.leso_u_dc}) at t = {t:.4f} s")
        return s

    def _send(self, msg: can.Message, data: bytes) -> None:
        hook = self.frame_hook
        if hook is None:
            msg.data = data  # reused Message: VirtualBus copies it, SocketCAN packs it at once
        else:
            msg = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                              is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, dlc=len(data), data=data, is_rx=False)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.counters.tx_errors += 1
            return
        self.counters.frames_tx += 1
        if hook is not None:
            hook("tx", msg)
