#!/usr/bin/env python3
"""Third-party steer-by-wire ECU for the sbw-hil bench, written from docs/ecu-integration.md and
dbc/sbw_hil.dbc only.

    python ecu.py INTERFACE CHANNEL [NAME=VALUE ...] [--trace CSV]
    python ecu.py udp_multicast 239.74.163.9 port=43190 hop_limit=0   (inside a network namespace)

Lockstep: one EcuCommand (0x101, DLC 7) per E2E-valid PlantFast (0x100), SeqEcho = its counter;
EcuStatus (0x201) after the answer to tick k, k mod 10 = 5. AUTOSAR E2E Profile 2 on every frame.
New run on HarnessControl start/stop/reset, or on a fresh PlantFast tick 0 in state init.

Control (voltage mode, CommandMode 1):
  * reference: the 10 ms SteerAngleCmd interpolated at 1 ms between its last two samples, its rate
    from the last three steps;
  * angle: omega_m / kappa integrated every 1 ms, pulled towards the 10 ms SteerAngle;
  * servo: PD on the road-wheel angle plus a load-torque observer (SAT and the rest, from the
    1 ms motor speed) and a damping feedforward -> road-wheel torque -> i_q*;
  * bus: power budget. The power the machine would return to the bus with i_q* at this speed is
    predicted; whatever exceeds a budget (which shrinks as u_dc rises above 12.2 V) is burnt in
    the stator copper with i_d* < 0 (no torque). Above 13.1 V everything is burnt (derating);
  * field weakening: i_d* is at most the least negative i_d whose steady-state voltage fits in
    90 % of u_dc / sqrt(3) (the return runs at about the base speed);
  * current: dq PI per axis with the back-EMF / cross-coupling feedforward, vector limited to
    u_dc / sqrt(3).
SIGTERM or Ctrl-C: prints its counters to stderr and exits 0.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
from collections import Counter

import can

# ---------------------------------------------------------------- contract (dbc/sbw_hil.dbc)

ID_HARNESS, ID_FAST, ID_CMD, ID_SLOW, ID_ECUSTAT, ID_PSTAT = 0x010, 0x100, 0x101, 0x200, 0x201, 0x300
DLC = {ID_HARNESS: 8, ID_FAST: 8, ID_CMD: 7, ID_SLOW: 8, ID_ECUSTAT: 8, ID_PSTAT: 8}
DATA_ID_LIST = {  # BA_ "E2E_DataIDList" BO_ <id>
    ID_HARNESS: "708192A3B4C5D6E7F8091A2B3C4D5E6F",
    ID_FAST: "3B4C5D6E7F90A1B2C3D4E5F60718293A",
    ID_CMD: "425364758697A8B9CADBECFD0E1F3041",
    ID_SLOW: "768798A9BACBDCEDFE0F203142536475",
    ID_ECUSTAT: "7D8E9FB0C1D2E3F405162738495A6B7C",
    ID_PSTAT: "B1C2D3E4F5061728394A5B6C7D8E9FB0",
}
DATA_ID_LIST = {k: bytes.fromhex(v) for k, v in DATA_ID_LIST.items()}
CYCLE_MS = {ID_SLOW: 10, ID_PSTAT: 100}  # GenMsgCycleTime; NONEWDATA after 3.5 cycles
PROTOCOL_VERSION = 2

# signal: (start bit, length, signed, factor), Intel
SIG = {
    "RunControl": (12, 2, False, 1), "Pacing": (14, 1, False, 1), "ProtocolVersion": (32, 8, False, 1),
    "PlantFast_State": (12, 4, False, 1), "BusVoltage": (16, 12, False, 0.01),
    "CurrentQ": (28, 12, True, 0.02), "CurrentD": (40, 12, True, 0.02), "MotorSpeed": (52, 12, True, 0.1),
    "PlantState": (12, 4, False, 1), "SteerAngle": (16, 12, True, 0.05), "SteerAngleCmd": (28, 12, True, 0.05),
    "VehicleSpeed": (40, 12, False, 0.05), "BrakeDuty": (52, 8, False, 0.004), "DriverHandsOff": (60, 1, False, 1),
    "SeqEcho": (12, 4, False, 1), "VoltageDRef": (16, 12, True, 0.01), "VoltageQRef": (28, 12, True, 0.01),
    "CurrentQRef": (40, 12, True, 0.02), "CommandMode": (52, 2, False, 1),
    "ControllerState": (12, 3, False, 1), "Derating": (15, 1, False, 1),
    "LesoDisturbance": (16, 16, True, 10000), "LesoBusVoltage": (32, 12, False, 0.01),
    "ControllerType": (44, 3, False, 1),
}


def decode(word: int, name: str) -> float:
    start, length, signed, factor = SIG[name]
    raw = (word >> start) & ((1 << length) - 1)
    if signed and raw & (1 << (length - 1)):
        raw -= 1 << length
    return raw * factor


def encode(name: str, value: float) -> int:
    start, length, signed, factor = SIG[name]
    raw = round(value / factor)
    lo, hi = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)
    raw = min(hi, max(lo, raw))
    return (raw & ((1 << length) - 1)) << start


# ---------------------------------------------------------------- E2E Profile 2

def _crc8h2f_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_CRC_TABLE = _crc8h2f_table()


def crc8h2f(data: bytes) -> int:
    """CRC-8 polynomial 0x2F, start 0xFF, final XOR 0xFF (check value 0xDF over b'123456789')."""
    crc = 0xFF
    for b in data:
        crc = _CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def p02_crc(fid: int, data: bytes) -> int:
    counter = data[1] & 0x0F
    return crc8h2f(bytes(data[1:]) + DATA_ID_LIST[fid][counter:counter + 1])


class P02Sender:
    """One transmit counter per message, +1 per frame sent, 15 -> 0."""

    def __init__(self, fid: int):
        self.fid, self.counter = fid, 0

    def message(self, word: int) -> can.Message:
        data = bytearray(word.to_bytes(DLC[self.fid], "little"))
        data[1] = (data[1] & 0xF0) | self.counter
        data[0] = p02_crc(self.fid, data)
        self.counter = (self.counter + 1) & 0x0F
        return can.Message(arbitration_id=self.fid, is_extended_id=False, data=data)


class P02Receiver:
    """The page's receiver state machine; its clock is the ECU's tick count (simulated ms)."""

    def __init__(self, fid: int, max_delta: int = 1):
        self.fid, self.max_delta = fid, max_delta
        self.timeout = CYCLE_MS.get(fid, 0) * 3.5  # 0: no NONEWDATA supervision
        self.counts: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        self.last: int | None = None
        self.last_ok_time = 0.0
        self.timed_out = False

    def _count(self, status: str, n: int = 1) -> str:
        self.counts[status] = self.counts.get(status, 0) + n
        return status

    def poll(self, now: float) -> None:
        """NONEWDATA: one per episode, the next valid frame is INITIAL."""
        if self.timeout and self.last is not None and not self.timed_out and now - self.last_ok_time > self.timeout:
            self.timed_out = True
            self.last = None
            self._count("NONEWDATA")

    def check(self, data: bytes, now: float) -> str:
        self.poll(now)
        if data[0] != p02_crc(self.fid, data):
            return self._count("WRONGCRC")
        counter = data[1] & 0x0F
        self.last_ok_time, self.timed_out = now, False
        if self.last is None:
            self.last = counter
            return self._count("INITIAL")
        delta = (counter - self.last) & 0x0F
        self.last = counter
        if delta == 0:
            return self._count("REPEATED")
        if delta == 1:
            return self._count("OK")
        if delta <= self.max_delta:
            self._count("LOST", delta - 1)
            return self._count("OKSOMELOST")
        return self._count("WRONGSEQUENCE")


USABLE = ("INITIAL", "OK", "OKSOMELOST")

# ---------------------------------------------------------------- plant data (the page's table)

P_N, PSI_F, R_S, R_ON, L_S = 4, 0.0367, 0.20, 0.01, 1.5e-3
K_T = 1.5 * P_N * PSI_F  # 0.2202 N m/A
KAPPA, J_RW, B_RW = 100.0, 2.5, 15.0  # road-wheel side (SAT: the observer finds it)
TORQUE_PER_AMP = KAPPA * K_T  # road-wheel N m per A of i_q
T = 1e-3  # control period
I_MAX = 15.0

# ---------------------------------------------------------------- control law


class Controller:
    # servo: with the load torque compensated, error dynamics s^2 + 2 zeta w s + w^2, w 40 rad/s
    W_SERVO = 40.0
    KP = J_RW * W_SERVO ** 2                # 4000 N m/rad
    KD = 2 * J_RW * W_SERVO                 # 200 N m s/rad
    # load-torque observer on the road-wheel speed (SAT and whatever the model misses), poles 150 rad/s
    W_OBS = 150.0
    LOAD_LIM = 400.0                        # N m
    # reference: SteerAngleCmd interpolated between its last two 10 ms samples (10 ms late, never
    # beyond a sample); its rate is the mean slope over RATE_WINDOW samples (quantisation 0.05 deg)
    RATE_WINDOW = 3
    # angle estimate: gain of the 10 ms SteerAngle correction
    ANGLE_GAIN = 0.25
    # bus power budget
    P_BUDGET = 14.0          # W the machine may return at <= U_SET (the 20 W load takes it)
    U_SET = 12.2             # V
    G_BUS = 50.0             # W/V budget reduction above U_SET (stable below 2 C_dc u / T ~ 117 W/V)
    U_DERATE = 13.1          # V: burn the maximum
    ID_MAX = 20.0            # A
    R_BURN = R_S + R_ON      # ohm, both dissipate: neither returns to the bus
    # current loop, bandwidth 500 rad/s
    W_CC = 500.0
    KP_I = L_S * W_CC
    KI_I = (R_S + R_ON) * W_CC
    X_LIM = 3.0              # V, integrator clamp
    FW_MARGIN = 0.9          # steady-state voltage vector kept below 90 % of u_dc / sqrt(3)
    # hands off: active return towards 0
    RETURN_RATE = 0.35       # rad/s road wheel

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.started = False
        self.delta = 0.0          # road-wheel angle estimate (rad)
        self.w_prev = 0.0
        self.r = self.r_dot = 0.0  # reference (rad, rad/s)
        self.cmd_prev = self.cmd_now = None  # the last two SteerAngleCmd samples (rad)
        self.cmd_age = 0                     # ms since cmd_now arrived
        self.cmd_steps: list[float] = []     # the last RATE_WINDOW sample-to-sample steps
        self.slow_angle = self.slow_cmd = None  # new 10 ms samples waiting for the next tick
        self.hands_off = False
        self.w_hat = 0.0          # observed road-wheel speed (rad/s)
        self.load = 0.0           # observed load torque at the road wheel (N m), > 0 pulls towards -delta
        self.iq_prev = 0.0
        self.x_d = self.x_q = 0.0
        self.regen = False
        self.derating = False
        self.u_max = 0.0
        self.id_min = 0.0

    def slow(self, angle_deg: float, cmd_deg: float, hands_off: bool) -> None:
        self.slow_angle, self.slow_cmd, self.hands_off = math.radians(angle_deg), math.radians(cmd_deg), hands_off

    def field_weakening(self, iq: float, w_r: float, u_max: float) -> float:
        """The least negative i_d whose steady-state voltage (eq (26)) fits in u_max at (iq, w_r)."""
        r = self.R_BURN
        a, b = w_r * L_S * iq, r * iq + w_r * PSI_F  # u_d = r i_d - a, u_q = w_r L i_d + b
        qa = r * r + (w_r * L_S) ** 2
        qb = 2.0 * (-r * a + w_r * L_S * b)
        qc = a * a + b * b - u_max * u_max
        if qc <= 0.0:
            return 0.0  # i_d = 0 fits
        disc = qb * qb - 4.0 * qa * qc
        root = (-qb + math.sqrt(disc)) / (2.0 * qa) if disc >= 0.0 else -qb / (2.0 * qa)
        return max(-self.ID_MAX, min(0.0, root))

    def step(self, u_dc: float, i_q: float, i_d: float, w_m: float, apply: bool) -> tuple[float, float]:
        """One 1 ms period: the measurement of tick k in, u_d*, u_q* for [k, k+1) out.
        apply=False (plant in safe state): integrators hold."""
        self.u_max = max(self.u_max, u_dc)
        w_rw = w_m / KAPPA
        # --- angle: integrate the 1 ms speed, correct with the 10 ms angle
        if not self.started:
            self.delta = self.slow_angle if self.slow_angle is not None else 0.0
            self.started = True
        else:
            self.delta += 0.5 * T * (w_rw + self.w_prev / KAPPA)
        self.w_prev = w_m
        if self.slow_angle is not None:
            self.delta += self.ANGLE_GAIN * (self.slow_angle - self.delta)
            self.slow_angle = None
        # --- reference
        if self.hands_off:  # stop tracking the driver: bring the wheel back at a limited rate
            self.slow_cmd = self.cmd_now = None
            step = self.RETURN_RATE * T
            target = 0.0 if abs(self.r) <= step else self.r - math.copysign(step, self.r)
            self.r_dot, self.r = (target - self.r) / T, target
        else:
            if self.slow_cmd is not None:
                if self.cmd_now is None:  # first sample (of the run, or after hands off)
                    self.cmd_now, self.cmd_steps = self.slow_cmd, []
                self.cmd_prev, self.cmd_now, self.cmd_age = self.cmd_now, self.slow_cmd, 0
                self.cmd_steps = (self.cmd_steps + [self.cmd_now - self.cmd_prev])[-self.RATE_WINDOW:]
                self.slow_cmd = None
            if self.cmd_now is None:
                self.r, self.r_dot = self.delta, 0.0  # nothing to follow yet: hold where it is
            else:
                frac = min(self.cmd_age, 10) / 10.0
                self.r = self.cmd_prev + frac * (self.cmd_now - self.cmd_prev)
                self.r_dot = sum(self.cmd_steps) / (len(self.cmd_steps) * 0.01) if self.cmd_age < 20 else 0.0
                self.cmd_age += 1
        # --- load-torque observer: J dw/dt = tau_m - B w - load, driven by the measured speed
        tau_m = TORQUE_PER_AMP * 0.5 * (i_q + self.iq_prev) if apply else 0.0  # safe state: shorted, unknown
        self.iq_prev = i_q
        self.w_hat += T * (tau_m - B_RW * self.w_hat - self.load) / J_RW
        innov = w_rw - self.w_hat
        self.w_hat += T * 2.0 * self.W_OBS * innov
        if apply:
            self.load = max(-self.LOAD_LIM, min(self.LOAD_LIM, self.load - T * J_RW * self.W_OBS ** 2 * innov))
        # --- servo: road-wheel torque -> i_q*
        e = self.r - self.delta
        tau = self.load + B_RW * self.r_dot + self.KP * e + self.KD * (self.r_dot - w_rw)
        iq_ref = max(-I_MAX, min(I_MAX, tau / TORQUE_PER_AMP))
        # --- bus: predicted power back to the bus with iq_ref, over budget -> i_d* < 0
        p_back = -K_T * iq_ref * w_m - 1.5 * self.R_BURN * iq_ref ** 2
        budget = self.P_BUDGET - self.G_BUS * max(0.0, u_dc - self.U_SET)
        self.regen = p_back > 0.0
        self.derating = u_dc > self.U_DERATE
        if self.derating:
            id_ref = -self.ID_MAX
        else:
            surplus = p_back - budget
            id_ref = -min(self.ID_MAX, math.sqrt(surplus / (1.5 * self.R_BURN))) if surplus > 0 else 0.0
        id_ref = min(id_ref, self.field_weakening(iq_ref, P_N * w_m, self.FW_MARGIN * u_dc / math.sqrt(3.0)))
        self.id_min = min(self.id_min, id_ref)
        self.last = (self.r, self.delta, iq_ref, id_ref, i_q, i_d, u_dc, w_m, p_back, self.load, self.r_dot)
        # --- dq current loop, voltage mode
        w_r = P_N * w_m
        e_d, e_q = id_ref - i_d, iq_ref - i_q
        u_d = self.R_BURN * id_ref - w_r * L_S * i_q + self.KP_I * e_d + self.x_d
        u_q = self.R_BURN * iq_ref + w_r * (L_S * i_d + PSI_F) + self.KP_I * e_q + self.x_q
        lim = 0.97 * u_dc / math.sqrt(3.0)
        mag = math.hypot(u_d, u_q)
        saturated = mag > lim
        if saturated:
            u_d, u_q = u_d * lim / mag, u_q * lim / mag
        if apply and not saturated:
            self.x_d = max(-self.X_LIM, min(self.X_LIM, self.x_d + self.KI_I * T * e_d))
            self.x_q = max(-self.X_LIM, min(self.X_LIM, self.x_q + self.KI_I * T * e_q))
        return u_d, u_q


# ---------------------------------------------------------------- the ECU node


class Ecu:
    def __init__(self, bus: can.BusABC, log=sys.stderr, trace=None):
        self.bus, self.log, self.trace = bus, log, trace
        self.rx = {fid: P02Receiver(fid) for fid in (ID_HARNESS, ID_FAST, ID_SLOW, ID_PSTAT)}
        self.rx[ID_HARNESS].max_delta = 15  # counters restart each run: check the CRC only
        self.tx_cmd, self.tx_status = P02Sender(ID_CMD), P02Sender(ID_ECUSTAT)
        self.ctrl = Controller()
        self.runs = 0
        self.stats: Counter[str] = Counter()  # ignored, bad_dlc, version_mismatch, safe_state, answered
        self.slow_this_tick: bytes | None = None  # the PlantSlow since the last PlantFast
        self.u_dc = 0.0
        self.new_run("process start")

    def new_run(self, why: str) -> None:
        if getattr(self, "ticks", 0):
            self.report(why)
        for r in self.rx.values():
            r.reset()
        self.ctrl.reset()
        self.ticks = 0          # PlantFasts of this run: the plant's k, as far as this ECU saw
        self.answered = 0
        self.active = True      # False after stop/reset until the next run

    def report(self, why: str) -> None:
        c = self.ctrl
        errs = {f"{fid:#05x}": r.counts for fid, r in self.rx.items() if r.counts}
        print(f"ecu: run {self.runs} ended ({why}): answered {self.answered} ticks, u_dc max {c.u_max:.2f} V, "
              f"i_d* min {c.id_min:.1f} A, rx {errs}",
              file=self.log, flush=True)

    def now(self) -> float:
        return float(self.ticks)  # simulated ms

    def handle(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or fid not in self.rx:
            self.stats["ignored"] += 1  # our own echoed frames, unknown IDs
            return
        data = bytes(msg.data)
        if len(data) != DLC[fid]:
            self.stats["bad_dlc"] += 1
            return
        word = int.from_bytes(data, "little")
        if fid == ID_HARNESS:
            if data[0] != p02_crc(fid, data):
                self.rx[fid].check(data, self.now())  # counts the WRONGCRC
                return
            if decode(word, "ProtocolVersion") != PROTOCOL_VERSION:
                self.stats["version_mismatch"] += 1
            rc = decode(word, "RunControl")
            if rc == 1:
                self.new_run("start")
                self.runs += 1
            elif rc in (2, 3):
                self.new_run("stop" if rc == 2 else "reset")
                self.active = False
            return
        if fid == ID_FAST and self.answered and data[1] & 0x0F == 0 and decode(word, "PlantFast_State") == 0 \
                and data[0] == p02_crc(fid, data):
            self.new_run("fresh tick 0")  # a new run without HarnessControl
            self.runs += 1
            # the PlantSlow of tick 0 came just before this PlantFast and was judged by the old
            # run's receiver (WRONGSEQUENCE): judge it again as the new run's first
            if self.slow_this_tick is not None and self.slow_this_tick[1] & 0x0F == 0:
                self.on_slow(self.slow_this_tick)
        if fid == ID_FAST:
            self.slow_this_tick = None
            self.on_fast(data, word)
        elif fid == ID_SLOW:
            self.slow_this_tick = data
            self.on_slow(data)
        else:  # PlantStatus: supervised, informative only
            self.rx[fid].check(data, self.now())

    def on_slow(self, data: bytes) -> None:
        if self.rx[ID_SLOW].check(data, self.now()) in USABLE:
            word = int.from_bytes(data, "little")
            self.ctrl.slow(decode(word, "SteerAngle"), decode(word, "SteerAngleCmd"),
                           bool(decode(word, "DriverHandsOff")))

    def on_fast(self, data: bytes, word: int) -> None:
        rx = self.rx[ID_FAST]
        last = rx.last
        status = rx.check(data, self.now())
        if status == "WRONGCRC":
            return
        if not self.active and status != "INITIAL":
            return
        self.active = True
        # tick number of this run: counter steps since the previous PlantFast (lost ones included)
        if last is not None and status != "INITIAL":
            self.ticks += ((data[1] & 0x0F) - last) & 0x0F
        for fid in (ID_SLOW, ID_PSTAT):
            self.rx[fid].poll(self.now())
        if status not in USABLE:
            return  # REPEATED / WRONGSEQUENCE: unanswered, the plant's timeout shows the loss
        state = decode(word, "PlantFast_State")
        self.u_dc = decode(word, "BusVoltage")
        apply = state in (0, 1)
        if state == 2:
            self.stats["safe_state"] += 1
        u_d, u_q = self.ctrl.step(self.u_dc, decode(word, "CurrentQ"), decode(word, "CurrentD"),
                                  decode(word, "MotorSpeed"), apply)
        cmd = (encode("SeqEcho", data[1] & 0x0F) | encode("VoltageDRef", u_d) | encode("VoltageQRef", u_q)
               | encode("CommandMode", 1))
        self.bus.send(self.tx_cmd.message(cmd))
        if self.trace:
            self.trace.write(f"{self.runs},{self.ticks}," + ",".join(f"{x:.5g}" for x in self.ctrl.last)
                             + f",{u_d:.4g},{u_q:.4g}\n")
        self.answered += 1
        self.stats["answered"] += 1
        if self.ticks % 10 == 5:
            c = self.ctrl
            cs = 3 if c.derating else (2 if c.regen else 1)
            st = (encode("ControllerState", cs) | encode("Derating", int(c.derating))
                  | encode("LesoDisturbance", 0.0) | encode("LesoBusVoltage", self.u_dc)
                  | encode("ControllerType", 4))
            self.bus.send(self.tx_status.message(st))


def bus_kwargs(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"ecu.py: error: bus keyword argument {item!r} is not NAME=VALUE")
        name, text = item.split("=", 1)
        value: object = text
        for conv in (int, float):
            try:
                value = conv(text)
                break
            except ValueError:
                pass
        else:
            if text.lower() in ("true", "false"):
                value = text.lower() == "true"
        out[name] = value
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("interface", help="python-can interface, e.g. udp_multicast, socketcan")
    ap.add_argument("channel", help="python-can channel, e.g. 239.74.163.9, vcan0")
    ap.add_argument("kwargs", nargs="*", metavar="NAME=VALUE", help="more can.Bus keyword arguments")
    ap.add_argument("--trace", metavar="CSV", help="write one line per answered tick (for tuning)")
    args = ap.parse_args(argv)
    with contextlib.ExitStack() as stack:
        trace = stack.enter_context(open(args.trace, "w")) if args.trace else None
        if trace:
            trace.write("run,k,r,delta,iq_ref,id_ref,i_q,i_d,u_dc,w_m,p_back,load,r_dot,u_d,u_q\n")
        bus = can.Bus(interface=args.interface, channel=args.channel, **bus_kwargs(args.kwargs))
        stack.callback(bus.shutdown)
        ecu = Ecu(bus, trace=trace)
        stop = []
        signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
        print(f"ecu: listening on {args.interface}:{args.channel}", file=sys.stderr, flush=True)
        try:
            while not stop:
                msg = bus.recv(timeout=0.2)
                if msg is not None:
                    ecu.handle(msg)
        except KeyboardInterrupt:
            pass
        if ecu.ticks:
            ecu.report("exit")
        st = ecu.stats
        print(f"ecu: {ecu.runs} runs, {st['answered']} commands, ignored {st['ignored']}, bad DLC {st['bad_dlc']}, "
              f"protocol-version mismatches {st['version_mismatch']}, safe-state ticks {st['safe_state']}",
              file=sys.stderr, flush=True)
    return 0

if __name__ == "__main__":
    sys.exit(main())
