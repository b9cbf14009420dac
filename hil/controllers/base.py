"""Reference ECU controllers: the interface the CAN node depends on, and the structure they share.

Every controller runs in voltage mode (Command.mode 1) at one control period T: its own dq current
loop with the decoupling feed-forward of eq (26), the road-wheel angle servo on the q axis, and,
in the return-to-center regenerative stage (stage III of Table 1), a bus-voltage law that takes
the q axis within a narrow band below the steering demand (the protections of section 2.4 on
top) and burns what the bus cannot absorb in the stator copper through a negative d-axis current.
The bus law is the only thing the subclasses change (LADRC, PI, PID; none for "dissipation").
Design reasoning and the measurements behind it: docs/controllers.md.

A controller sees only a Measurement (what the DBC carries, in SI) and the nominal datasheet
values in Nominal, never the plant's state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from hil.errors import ControllerError
from plant_rt.params import PlantParams

from .steering import SteeringServo, SteeringServoParams

MODE_OFF, MODE_VOLTAGE, MODE_CURRENT = 0, 1, 2
STATE_INIT, STATE_RUN, STATE_REGEN, STATE_DERATING, STATE_FAULT = range(5)


@dataclass
class Measurement:
    """What crosses the DBC, already in SI: rad, rad/s, V, A, m/s."""

    t: float
    u_dc: float
    i_q: float
    i_d: float
    omega_m: float  # 1 ms frame
    delta_f: float
    delta_cmd: float
    v: float  # 10 ms frame (held between updates)
    hands_off: bool = False  # 10 ms frame: the driver has let go of the wheel (DriverHandsOff)


@dataclass
class Command:
    mode: int  # 0 gates off, 1 voltage (u_d, u_q), 2 current (i_q)
    u_d: float = 0.0
    u_q: float = 0.0
    i_q: float = 0.0
    brake_request: bool = False  # close the braking chopper this period (EcuCommand.BrakeChopperRequest)


@dataclass
class ControllerStatus:
    leso_disturbance: float = 0.0  # z3, V^2/s^2 (0 for controllers without an observer)
    leso_u_dc: float = 0.0  # sqrt(z1), V (the measured u_dc for controllers without one)
    derating: bool = False
    state: int = STATE_INIT  # 0 init, 1 run, 2 regen, 3 derating, 4 fault


class Controller(Protocol):
    name: str  # its name in hil.controllers.registry.CONTROLLERS

    def reset(self) -> None: ...

    def step(self, m: Measurement) -> Command: ...  # once per control period T

    def status(self) -> ControllerStatus: ...


@dataclass(frozen=True)
class Nominal:
    """Datasheet values the ECU is allowed to know (Table 3 motor and bus values, kappa, J)."""

    R_s: float
    L_d: float
    L_q: float
    psi_f: float
    P_n: int
    C_dc: float
    u_dc_ref: float  # rated DC-bus voltage u_dc*
    U_br: float
    kappa: float
    J: float  # reflected steering inertia J_eq + kappa^2 J_m
    K_t: float
    I_max: float
    m_svpwm: float  # modulator's linear range |u_dq| <= m_svpwm * u_dc
    R_L: float  # braking resistor, ohm (Table 3): what a requested chopper period burns

    @classmethod
    def from_plant(cls, p: PlantParams) -> "Nominal":
        mo, st = p.pmsm, p.steering
        return cls(
            R_s=mo.R_s, L_d=mo.L_d, L_q=mo.L_q, psi_f=mo.psi_f, P_n=mo.P_n, C_dc=p.bus.C_dc,
            u_dc_ref=p.bus.u_dc_ref, U_br=p.bus.U_br, kappa=st.kappa,
            J=st.J_eq + st.kappa**2 * mo.J_m, K_t=mo.K_t, I_max=mo.I_max, m_svpwm=p.inverter.m_svpwm,
            R_L=p.bus.R_L,
        )


@dataclass(frozen=True)
class EcuParams:
    """Tuning shared by every controller; the bus-law parameters live in the subclasses."""

    u_dc_ref: float | None = None  # V, bus reference u_dc*; None = the rated value (Table 3, 12 V)
    delay: int = 1  # control periods between the sensor frame and the period its command acts in
    # dq current loop
    omega_ci: float = 300.0  # rad/s, current-loop bandwidth (1 kHz with one period of delay)
    ci_integral_ratio: float = 0.1  # integral corner at this fraction of omega_ci (model mismatch only)
    u_margin: float = 0.98  # fraction of m_svpwm*u_dc the modulator commands
    fw_margin: float = 0.9  # field weakening keeps the steady-state voltage at this fraction
    # steering servo and its inputs
    omega_s: float = 30.0  # rad/s, angle-loop bandwidth (SteeringServo)
    servo_zeta: float = 1.0
    servo_k_i_ratio: float = 0.3
    tau_angle: float = 0.03  # s, complementary filter: 10 ms angle frame corrected by omega_m/kappa
    omega_ref: float = 40.0  # rad/s, tracking filter that differentiates SteerAngleCmd
    # hands off (the driver let go): the ECU returns the wheel itself, from where it is, towards
    # centre at this road-wheel rate (active return); 0.35 rad/s = 20 deg/s, 400 deg/s at the
    # steering wheel (i_s = 20): assumed, an active-return speed of production EPS/SbW systems
    return_rate: float = 0.35  # rad/s
    # stage III (return-to-center regeneration) detection, motor side
    omega_regen_on: float = 5.0  # rad/s: below it |g| is too small, the steering loop keeps the q axis
    omega_regen_off: float = 3.0  # rad/s, hysteresis
    i_regen_on: float = 0.2  # A, smallest braking demand that counts as regeneration
    # protections of section 2.4
    U_warn: float = 13.0  # V, derating starts
    U_warn_zero: float = 13.4  # V, regenerative current derated to zero (below U_br = 13.6 V)
    P_max: float = 100.0  # W, recovered-power limit (P_rec* = min(P_rec, P_max))
    dI_bus: float = 0.5  # A, how much less than the steering demand the bus loop may brake
    speed_limit: float = 0.85  # e_pk / U_dc,available the speed limiter holds (section 2.4 boundary)
    omega_w: float = 60.0  # rad/s, bandwidth of the speed limiter (a PI on the motor speed)
    # second actuator: stator copper loss from a (negative, also field-weakening) d-axis current,
    # regulating the bus at U_loss when the q axis cannot brake less (speed boundary, zero braking)
    U_loss: float = 12.6  # V, reference of the loss channel: between u_dc* and U_warn
    P_loss_max: float = 40.0  # W (about 11.5 A of i_d)
    # fault detection (latched until reset)
    U_fault_min: float = 6.0  # V
    U_fault_max: float = 20.0  # V
    I_fault: float = 30.0  # A

    def __post_init__(self) -> None:
        for name in ("omega_ci", "omega_s", "tau_angle", "omega_ref", "return_rate", "omega_w", "P_max",
                     "I_fault"):
            if not getattr(self, name) > 0:
                raise ControllerError(f"controller parameter {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("ci_integral_ratio", "servo_k_i_ratio", "dI_bus", "P_loss_max", "i_regen_on"):
            if not getattr(self, name) >= 0:
                raise ControllerError(f"controller parameter {name} must be >= 0, got {getattr(self, name)!r}")
        if self.delay < 0:
            raise ControllerError(f"controller parameter delay must be >= 0 periods, got {self.delay}")
        for name in ("u_margin", "fw_margin", "speed_limit"):
            if not 0 < getattr(self, name) <= 1:
                raise ControllerError(f"controller parameter {name} must be in (0, 1], got {getattr(self, name)!r}")
        if not self.omega_regen_off <= self.omega_regen_on:
            raise ControllerError("controller parameter omega_regen_off must be <= omega_regen_on (hysteresis)")
        if not self.U_warn < self.U_warn_zero:
            raise ControllerError(f"controller parameter U_warn ({self.U_warn}) must be below "
                             f"U_warn_zero ({self.U_warn_zero})")
        if self.u_dc_ref is not None and not self.u_dc_ref < self.U_loss <= self.U_warn:
            raise ControllerError(f"controller parameters need u_dc_ref < U_loss <= U_warn, got "
                             f"{self.u_dc_ref}, {self.U_loss}, {self.U_warn}")


@dataclass
class Operating:
    """This period's operating point and bounds, as the bus laws see them."""

    u_dc: float
    i_q: float
    i_d: float
    omega_r: float  # electrical speed P_n * omega_m
    ff_q: float  # R_s i_q + omega_r L_d i_d + psi_f omega_r: eq (37) without u
    u_less: float  # equivalent input u at the bound with the least braking allowed
    u_more: float  # ... and at the bound with the most
    i_less: float  # the q-current bounds themselves (signed, braking direction)
    i_more: float
    P_loss_max: float  # W, copper loss the d axis can burn this period


class ReferenceEcu:
    """Steering servo + dq current loop + stage III arbitration; subclasses add the bus law."""

    name = "base"
    has_bus_loop = False

    def __init__(self, nominal: Nominal, params: EcuParams, T: float = 1e-3):
        if not T > 0:
            raise ControllerError(f"control period T must be > 0, got {T!r}")
        self.nom = nominal
        self.par = params
        self.T = T
        self.u_dc_ref = nominal.u_dc_ref if params.u_dc_ref is None else params.u_dc_ref
        if not self.u_dc_ref < params.U_loss <= params.U_warn < nominal.U_br:
            raise ControllerError(f"controller parameters need u_dc_ref < U_loss <= U_warn < U_br, got {self.u_dc_ref}, "
                             f"{params.U_loss}, {params.U_warn}, {nominal.U_br}")
        n = nominal
        self.servo = self._make_servo(SteeringServoParams(
            omega_s=params.omega_s, zeta=params.servo_zeta, k_i_ratio=params.servo_k_i_ratio,
            J=n.J, kappa=n.kappa, K_t=n.K_t, I_max=n.I_max,
        ))
        # current PI: the R_s and back-EMF terms are fed forward, so the P gain alone places the
        # closed-loop pole at omega_ci; the integral only removes what the model gets wrong
        self.K_pd = n.L_d * params.omega_ci
        self.K_pq = n.L_q * params.omega_ci
        self.K_id = self.K_pd * params.ci_integral_ratio * params.omega_ci
        self.K_iq = self.K_pq * params.ci_integral_ratio * params.omega_ci
        self._precompute()
        self.reset()

    def _make_servo(self, params: SteeringServoParams) -> SteeringServo:
        return SteeringServo(params)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.servo.reset()
        self.started = False
        self.fault = False
        self.x_d = 0.0  # current-loop integrators, V
        self.x_q = 0.0
        self.delta_hat = 0.0  # road-wheel angle estimate, rad
        self.r_f = 0.0  # tracking filter of SteerAngleCmd: value, rate
        self.dr_f = 0.0
        self.r_ret = 0.0  # hands off: the active-return reference, rad
        self.hands_off = False  # the previous period's Measurement.hands_off
        self.regen = False  # stage III detected (the bus loop, if any, owns the q axis)
        self.derating = False
        self.state = STATE_INIT
        self.u_dc_last = 0.0
        self.i_steer = 0.0
        self.i_d_ref = 0.0
        self.P_loss = 0.0
        self.x_w = 0.0  # speed-limiter integrator, A
        self.w_active = False
        self._reset_bus()

    def status(self) -> ControllerStatus:
        return ControllerStatus(leso_disturbance=0.0, leso_u_dc=self.u_dc_last,
                                derating=self.derating, state=self.state)

    # ------------------------------------------------------------------ bus-law hooks
    def _reset_bus(self) -> None:
        pass

    def _bus_start(self, m: Measurement) -> None:
        """First period: initialise observers from the first measurement."""

    def _bus_observe(self, y: float, op: Operating) -> None:
        """Every period, before the law: observers and filters see this period's y = u_dc^2."""

    def _bus_law(self, op: Operating) -> tuple[float, float]:
        """While the bus loop owns the q axis: (equivalent input u of eq (31), d-axis loss power)."""
        return 0.0, 0.0

    def _bus_applied(self, u: float, P_loss: float, op: Operating, owned: bool) -> None:
        """Every period, after the limits: what is really commanded (feeds observers, anti-windup)."""

    # ------------------------------------------------------------------ step
    def _faulty(self, m: Measurement) -> bool:
        p = self.par
        vals = (m.t, m.u_dc, m.i_q, m.i_d, m.omega_m, m.delta_f, m.delta_cmd, m.v)
        if not all(math.isfinite(x) for x in vals):
            return True
        return not (p.U_fault_min <= m.u_dc <= p.U_fault_max) or max(abs(m.i_q), abs(m.i_d)) > p.I_fault

    def _precompute(self) -> None:
        """Per-period constants of step(), each computed exactly as step() used to (same operands,
        same association), so the results are bit-for-bit those of the unfolded expressions."""
        n, p, T = self.nom, self.par, self.T
        self._T_tau = T / p.tau_angle  # complementary-filter gain
        self._T_ret = T * p.return_rate  # active-return step per period
        w = p.omega_ref
        self._w_sq, self._w_2 = w * w, 2.0 * w  # tracking filter: w*w*(...) - 2.0*w*dr_f
        self._ulim_k = p.u_margin * n.m_svpwm  # u_lim = u_margin * m_svpwm * u_dc, eq (40)
        self._pmax_k = 1.5 * n.psi_f  # P_max on 1.5 psi_f omega_r i_q
        self._r15 = 1.5 * n.R_s  # copper loss 1.5 R_s i^2
        self._imax_sq = n.I_max**2
        self._T_Kid = T * self.K_id
        self._T_Kiq = T * self.K_iq
        # both ramps have x1 > x0 (checked in __init__ / EcuParams): (x - x0) / (x1 - x0)
        self._warn_span = p.U_warn_zero - p.U_warn
        self._loss_span = p.U_loss - self.u_dc_ref
        # speed limiter: a PI on the motor speed designed on the inertia at the motor shaft
        J_m = n.J / n.kappa**2
        self._w_kp = 2.0 * p.omega_w * J_m / n.K_t
        self._w_Tki = T * (p.omega_w**2 * J_m / n.K_t)
        self._w_lim_num = p.speed_limit * n.m_svpwm  # w_lim = speed_limit m_svpwm u_dc / (P_n psi_f)
        self._w_lim_den = n.P_n * n.psi_f
        # step() skips the bus-law hooks a controller leaves as ReferenceEcu's no-ops
        cls = type(self)
        self._has_observe = cls._bus_observe is not ReferenceEcu._bus_observe
        self._has_applied = cls._bus_applied is not ReferenceEcu._bus_applied

    def _speed_limiter_on(self, w: float, u_dc: float, i_now: float) -> float:
        """Least braking magnitude (A) that keeps e_pk at speed_limit * U_dc,available, while
        stage III is on (step() resets it otherwise). A PI on the motor speed designed on the
        reflected inertia (poles at -omega_w), on the gains of _precompute: J_m = J / kappa^2,
        k_p = 2 omega_w J_m / K_t, k_i = omega_w^2 J_m / K_t, w_lim = speed_limit m_svpwm u_dc
        / (P_n psi_f). It starts from the braking applied now (bumpless) and lets go when it is
        no longer needed."""
        e = w - self._w_lim_num * u_dc / self._w_lim_den
        if not self.w_active:
            if e <= 0.0:
                return 0.0
            self.w_active = True
            self.x_w = i_now  # bumpless: hold the braking applied now, then add
        out = self._w_kp * e + self.x_w
        if out <= 0.0 and e < 0.0:
            self.w_active = False  # well below the limit and no braking needed: release
            self.x_w = 0.0
            return 0.0
        x = self.x_w + self._w_Tki * e
        self.x_w = 0.0 if 0.0 > x else x  # max(x, 0.0)
        return 0.0 if 0.0 > out else out  # max(out, 0.0)

    def step(self, m: Measurement) -> Command:
        # Hot path (once per period): locals instead of attribute chains, the constants of
        # _precompute, and `b if b < a else a` for builtins min(a, b) / max(a, b) (`b if b > a
        # else a`): the same operand chosen in every case, NaN and signed zeros included.
        t, u_dc, i_q, i_d, omega_m = m.t, m.u_dc, m.i_q, m.i_d, m.omega_m
        delta_f, delta_cmd = m.delta_f, m.delta_cmd
        p = self.par
        # _faulty, faster: a finite sum means every value is finite (otherwise the per-value test)
        if self.fault:
            faulty = True
        elif math.isfinite(t + u_dc + i_q + i_d + omega_m + delta_f + delta_cmd + m.v):
            faulty = (not (p.U_fault_min <= u_dc <= p.U_fault_max) or abs(i_q) > p.I_fault
                      or abs(i_d) > p.I_fault)  # max(|i_q|, |i_d|) > I_fault for finite values
        else:
            faulty = self._faulty(m)
        if faulty:
            self.fault = True
            self.state = STATE_FAULT
            self.regen = self.derating = False
            return Command(MODE_OFF)
        if not self.started:
            self.started = True
            self.delta_hat = delta_f
            self.r_f = delta_cmd
            self.dr_f = 0.0
            self._bus_start(m)
        n, T = self.nom, self.T
        self.u_dc_last = u_dc
        ddelta = omega_m / n.kappa  # road-wheel rate from the 1 ms speed frame
        # complementary filter: integrate the fast rate, pull towards the (held, 10 ms) angle
        delta_hat = self.delta_hat
        delta_hat += T * ddelta + self._T_tau * (delta_f - delta_hat)
        self.delta_hat = delta_hat
        # hands off: the steering demand is the active return, from the (filtered) demand at the
        # release towards 0 at return_rate (stage III then regenerates exactly as on a driver's return)
        if m.hands_off:
            if self.hands_off:
                r, step = self.r_ret, self._T_ret
                r = r - step if r > step else r + step if r < -step else 0.0
            else:
                r = self.r_f  # bumpless: from the demand the servo was holding, not the angle
            self.r_ret = r
            delta_cmd = r
        self.hands_off = m.hands_off
        # critically damped tracking filter: the rate of SteerAngleCmd for the servo's feed-forward
        dr_f = self.dr_f
        dr_f += T * (self._w_sq * (delta_cmd - self.r_f) - self._w_2 * dr_f)
        self.dr_f = dr_f
        self.r_f += T * dr_f
        i_steer = self.servo.step(delta_cmd, delta_hat, ddelta, T, dr_f)
        self.i_steer = i_steer

        omega_r = n.P_n * omega_m
        wr = abs(omega_r)
        u_lim = self._ulim_k * u_dc
        iq_max = n.I_max
        R_s = n.R_s
        ff_d = R_s * i_d - omega_r * n.L_q * i_q  # eq (26), d axis
        ff_q = R_s * i_q + omega_r * n.L_d * i_d + n.psi_f * omega_r  # eq (26)/(37), q axis

        # stage III: wheel moving towards centre while the steering demand brakes (T_e*omega_m < 0)
        a_steer = abs(i_steer)
        braking = i_steer * omega_m < 0.0 and a_steer > p.i_regen_on
        towards = delta_hat * omega_m < 0.0
        w_on = p.omega_regen_off if self.regen else p.omega_regen_on
        in_stage3 = braking and towards and abs(omega_m) > w_on
        stage3 = self.has_bus_loop and in_stage3  # the bus loop owns the q axis

        # q-current bounds (eq (40) and section 2.4), in the braking direction s = sign(i_steer)
        s = 1.0 if i_steer > 0 else -1.0
        mag_steer = iq_max if iq_max < a_steer else a_steer  # min(|i_steer|, I_max)
        r = (u_dc - p.U_warn) / self._warn_span  # U_warn derating: 1 - ramp(u_dc, U_warn, U_warn_zero)
        f_warn = 1.0 - (0.0 if r < 0.0 else 1.0 if r > 1.0 else r)
        mag_p = p.P_max / (self._pmax_k * wr) if wr > 1e-6 else math.inf  # P_max on 1.5 psi_f omega_r i_q
        limited = f_warn < 1.0 or mag_p < mag_steer
        mag_hi = mag_steer * f_warn
        if mag_p < mag_hi:  # never brake harder than the steering loop asks
            mag_hi = mag_p
        # speed boundary e_pk = P_n psi_f |omega_m| < U_dc,available: running faster would take the
        # bridge out of control, so near it a speed limiter sets the least braking (safety first)
        if stage3:
            mag_w = self._speed_limiter_on(abs(omega_m), u_dc, abs(i_q))
        else:
            self.w_active = False
            self.x_w = 0.0
            mag_w = 0.0
        # the bus loop's q authority is a band below the steering demand (never motoring): every amp
        # of braking it takes away accelerates the wheel by kappa K_t / J (~880 rad/s^2 at the
        # motor), so a wider band runs the wheel into the speed boundary within milliseconds
        band = mag_steer - p.dI_bus
        if 0.0 > band:
            band = 0.0
        mag_lo = band if band > mag_w else mag_w  # min(max(mag_w, band), I_max)
        if iq_max < mag_lo:
            mag_lo = iq_max
        if mag_lo > mag_hi:
            mag_hi = mag_lo  # safety before the bus
        K_pq, x_q = self.K_pq, self.x_q
        u_less = K_pq * (s * mag_lo - i_q) + x_q  # the current law's u at each bound
        u_more = K_pq * (s * mag_hi - i_q) + x_q
        # copper-loss authority: none while the bus is at or below u_dc* (the source is delivering,
        # burning would only draw more from it), all of it from U_loss up; within the current circle
        room = self._imax_sq - i_q**2
        P_loss_max = self._r15 * (0.0 if 0.0 > room else room)
        if not P_loss_max < p.P_loss_max:  # min(p.P_loss_max, ...)
            P_loss_max = p.P_loss_max
        r = (u_dc - self.u_dc_ref) / self._loss_span  # ramp(u_dc, u_dc*, U_loss)
        P_loss_max *= 0.0 if r < 0.0 else 1.0 if r > 1.0 else r
        op = None
        if self._has_observe or stage3 or self._has_applied:
            op = Operating(u_dc, i_q, i_d, omega_r, ff_q, u_less, u_more, s * mag_lo, s * mag_hi, P_loss_max)
            if self._has_observe:
                self._bus_observe(u_dc * u_dc, op)

        i_sat = -iq_max if i_steer < -iq_max else iq_max if i_steer > iq_max else i_steer
        if stage3:
            u, P_req = self._bus_law(op)
            lo = u_more if u_more < u_less else u_less  # min(u_less, u_more)
            hi = u_more if u_more > u_less else u_less  # max(u_less, u_more)
            u = lo if u < lo else hi if u > hi else u
            P_req = 0.0 if P_req < 0.0 else P_loss_max if P_req > P_loss_max else P_req
        else:
            u = K_pq * (i_sat - i_q) + self.x_q
            P_req = 0.0
        # d axis: i_d* = 0, field weakening where the steady-state voltage would exceed the limit,
        # or the copper-loss current the bus law asks for (both negative: the loss also weakens)
        i_d_ref = 0.0
        if wr > 1.0:
            rad = (p.fw_margin * u_lim / wr) ** 2 - (n.L_q * i_q) ** 2
            i_fw = (math.sqrt(rad) - n.psi_f) / n.L_d if rad > 0 else -iq_max
            i_d_ref = 0.0 if 0.0 < i_fw else i_fw  # min(i_fw, 0.0)
        if P_req > 0.0:
            i_loss = -math.sqrt(P_req / self._r15)
            if i_loss < i_d_ref:
                i_d_ref = i_loss
        if -iq_max > i_d_ref:
            i_d_ref = -iq_max
        self.i_d_ref = i_d_ref
        # what the d axis really burns (field weakening included) is what the bus laws are told
        P_loss = self._r15 * i_d_ref * i_d_ref
        u_d = ff_d + self.K_pd * (i_d_ref - i_d) + self.x_d
        # voltage limit (40): |u_dq| <= u_lim, d axis first (it carries the field weakening)
        u_d = -u_lim if u_d < -u_lim else u_lim if u_d > u_lim else u_d
        room = u_lim * u_lim - u_d * u_d
        uq_lim = math.sqrt(0.0 if 0.0 > room else room)
        u_q_raw = ff_q + u
        u_q = -uq_lim if u_q_raw < -uq_lim else uq_lim if u_q_raw > uq_lim else u_q_raw
        # integrators: only while the current loop acts and the voltage is not saturated (no windup)
        if abs(u_d) < u_lim:
            self.x_d += self._T_Kid * (i_d_ref - i_d)
        if not stage3 and u_q == u_q_raw:
            self.x_q += self._T_Kiq * (i_sat - i_q)
        if self._has_applied:
            self._bus_applied(u_q - ff_q, P_loss, op, stage3)

        self.regen = in_stage3
        self.P_loss = P_loss
        derating = self.derating = stage3 and (limited or mag_w > band or P_req > 0.0)
        self.state = STATE_DERATING if derating else STATE_REGEN if in_stage3 else STATE_RUN
        return Command(MODE_VOLTAGE, u_d, u_q)
