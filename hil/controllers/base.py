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


@dataclass
class Command:
    mode: int  # 0 gates off, 1 voltage (u_d, u_q), 2 current (i_q)
    u_d: float = 0.0
    u_q: float = 0.0
    i_q: float = 0.0


@dataclass
class ControllerStatus:
    leso_disturbance: float = 0.0  # z3, V^2/s^2 (0 for controllers without an observer)
    leso_u_dc: float = 0.0  # sqrt(z1), V (the measured u_dc for controllers without one)
    derating: bool = False
    state: int = STATE_INIT  # 0 init, 1 run, 2 regen, 3 derating, 4 fault


class Controller(Protocol):
    name: str  # "ladrc" | "pi" | "pid" | "dissipation"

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

    @classmethod
    def from_plant(cls, p: PlantParams) -> "Nominal":
        mo, st = p.pmsm, p.steering
        return cls(
            R_s=mo.R_s, L_d=mo.L_d, L_q=mo.L_q, psi_f=mo.psi_f, P_n=mo.P_n, C_dc=p.bus.C_dc,
            u_dc_ref=p.bus.u_dc_ref, U_br=p.bus.U_br, kappa=st.kappa,
            J=st.J_eq + st.kappa**2 * mo.J_m, K_t=mo.K_t, I_max=mo.I_max, m_svpwm=p.inverter.m_svpwm,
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
        for name in ("omega_ci", "omega_s", "tau_angle", "omega_ref", "omega_w", "P_max", "I_fault"):
            if not getattr(self, name) > 0:
                raise ValueError(f"controller parameter {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("ci_integral_ratio", "servo_k_i_ratio", "dI_bus", "P_loss_max", "i_regen_on"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"controller parameter {name} must be >= 0, got {getattr(self, name)!r}")
        if self.delay < 0:
            raise ValueError(f"controller parameter delay must be >= 0 periods, got {self.delay}")
        for name in ("u_margin", "fw_margin", "speed_limit"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"controller parameter {name} must be in (0, 1], got {getattr(self, name)!r}")
        if not self.omega_regen_off <= self.omega_regen_on:
            raise ValueError("controller parameter omega_regen_off must be <= omega_regen_on (hysteresis)")
        if not self.U_warn < self.U_warn_zero:
            raise ValueError(f"controller parameter U_warn ({self.U_warn}) must be below "
                             f"U_warn_zero ({self.U_warn_zero})")
        if self.u_dc_ref is not None and not self.u_dc_ref < self.U_loss <= self.U_warn:
            raise ValueError(f"controller parameters need u_dc_ref < U_loss <= U_warn, got "
                             f"{self.u_dc_ref}, {self.U_loss}, {self.U_warn}")


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _ramp(x: float, x0: float, x1: float) -> float:
    """0 below x0, 1 above x1, linear between."""
    return _clip((x - x0) / (x1 - x0), 0.0, 1.0) if x1 > x0 else (1.0 if x >= x0 else 0.0)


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
            raise ValueError(f"control period T must be > 0, got {T!r}")
        self.nom = nominal
        self.par = params
        self.T = T
        self.u_dc_ref = nominal.u_dc_ref if params.u_dc_ref is None else params.u_dc_ref
        if not self.u_dc_ref < params.U_loss <= params.U_warn < nominal.U_br:
            raise ValueError(f"controller parameters need u_dc_ref < U_loss <= U_warn < U_br, got {self.u_dc_ref}, "
                             f"{params.U_loss}, {params.U_warn}, {nominal.U_br}")
        n = nominal
        self.servo = SteeringServo(SteeringServoParams(
            omega_s=params.omega_s, zeta=params.servo_zeta, k_i_ratio=params.servo_k_i_ratio,
            J=n.J, kappa=n.kappa, K_t=n.K_t, I_max=n.I_max,
        ))
        # current PI: the R_s and back-EMF terms are fed forward, so the P gain alone places the
        # closed-loop pole at omega_ci; the integral only removes what the model gets wrong
        self.K_pd = n.L_d * params.omega_ci
        self.K_pq = n.L_q * params.omega_ci
        self.K_id = self.K_pd * params.ci_integral_ratio * params.omega_ci
        self.K_iq = self.K_pq * params.ci_integral_ratio * params.omega_ci
        self.reset()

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

    def _i_target(self, u: float, op: Operating) -> float:
        """The q current the current law would aim at for this u (inverse of the bound mapping)."""
        return op.i_q + (u - self.x_q) / self.K_pq

    def _speed_limiter(self, w: float, u_dc: float, i_now: float, active: bool) -> float:
        """Least braking magnitude (A) that keeps e_pk at speed_limit * U_dc,available.

        A PI on the motor speed designed on the reflected inertia (poles at -omega_w); it starts
        from the braking applied now (bumpless) and lets go when it is no longer needed.
        """
        n, p = self.nom, self.par
        J_m = n.J / n.kappa**2  # inertia seen at the motor shaft
        k_p = 2.0 * p.omega_w * J_m / n.K_t
        k_i = p.omega_w**2 * J_m / n.K_t
        w_lim = p.speed_limit * n.m_svpwm * u_dc / (n.P_n * n.psi_f)
        e = w - w_lim
        if not active:
            self.w_active = False
            self.x_w = 0.0
            return 0.0
        if not self.w_active:
            if e <= 0.0:
                return 0.0
            self.w_active = True
            self.x_w = i_now  # bumpless: hold the braking applied now, then add
        out = k_p * e + self.x_w
        if out <= 0.0 and e < 0.0:
            self.w_active = False  # well below the limit and no braking needed: release
            self.x_w = 0.0
            return 0.0
        self.x_w = max(self.x_w + self.T * k_i * e, 0.0)
        return max(out, 0.0)

    # ------------------------------------------------------------------ step
    def _faulty(self, m: Measurement) -> bool:
        p = self.par
        vals = (m.t, m.u_dc, m.i_q, m.i_d, m.omega_m, m.delta_f, m.delta_cmd, m.v)
        if not all(math.isfinite(x) for x in vals):
            return True
        return not (p.U_fault_min <= m.u_dc <= p.U_fault_max) or max(abs(m.i_q), abs(m.i_d)) > p.I_fault

    def step(self, m: Measurement) -> Command:
        n, p, T = self.nom, self.par, self.T
        if self.fault or self._faulty(m):
            self.fault = True
            self.state = STATE_FAULT
            self.regen = self.derating = False
            return Command(MODE_OFF)
        if not self.started:
            self.started = True
            self.delta_hat = m.delta_f
            self.r_f = m.delta_cmd
            self.dr_f = 0.0
            self._bus_start(m)
        self.u_dc_last = m.u_dc
        ddelta = m.omega_m / n.kappa  # road-wheel rate from the 1 ms speed frame
        # complementary filter: integrate the fast rate, pull towards the (held, 10 ms) angle
        self.delta_hat += T * ddelta + (T / p.tau_angle) * (m.delta_f - self.delta_hat)
        # critically damped tracking filter: the rate of SteerAngleCmd for the servo's feed-forward
        w = p.omega_ref
        self.dr_f += T * (w * w * (m.delta_cmd - self.r_f) - 2.0 * w * self.dr_f)
        self.r_f += T * self.dr_f
        i_steer = self.servo.step(m.delta_cmd, self.delta_hat, ddelta, T, self.dr_f)
        self.i_steer = i_steer

        omega_r = n.P_n * m.omega_m
        wr = abs(omega_r)
        u_lim = p.u_margin * n.m_svpwm * m.u_dc
        iq_max = n.I_max
        ff_d = n.R_s * m.i_d - omega_r * n.L_q * m.i_q  # eq (26), d axis
        ff_q = n.R_s * m.i_q + omega_r * n.L_d * m.i_d + n.psi_f * omega_r  # eq (26)/(37), q axis

        # stage III: wheel moving towards centre while the steering demand brakes (T_e*omega_m < 0)
        braking = i_steer * m.omega_m < 0.0 and abs(i_steer) > p.i_regen_on
        towards = self.delta_hat * m.omega_m < 0.0
        w_on = p.omega_regen_off if self.regen else p.omega_regen_on
        in_stage3 = braking and towards and abs(m.omega_m) > w_on
        stage3 = self.has_bus_loop and in_stage3  # the bus loop owns the q axis

        # q-current bounds (eq (40) and section 2.4), in the braking direction s = sign(i_steer)
        s = 1.0 if i_steer > 0 else -1.0
        mag_steer = min(abs(i_steer), iq_max)
        f_warn = 1.0 - _ramp(m.u_dc, p.U_warn, p.U_warn_zero)  # U_warn derating
        mag_p = p.P_max / (1.5 * n.psi_f * wr) if wr > 1e-6 else math.inf  # P_max on 1.5 psi_f omega_r i_q
        limited = f_warn < 1.0 or mag_p < mag_steer
        mag_hi = min(mag_steer * f_warn, mag_p)  # never brake harder than the steering loop asks
        # speed boundary e_pk = P_n psi_f |omega_m| < U_dc,available: running faster would take the
        # bridge out of control, so near it a speed limiter sets the least braking (safety first)
        mag_w = self._speed_limiter(abs(m.omega_m), m.u_dc, abs(m.i_q) if stage3 else 0.0, stage3)
        # the bus loop's q authority is a band below the steering demand (never motoring): every amp
        # of braking it takes away accelerates the wheel by kappa K_t / J (~880 rad/s^2 at the
        # motor), so a wider band runs the wheel into the speed boundary within milliseconds
        band = max(mag_steer - p.dI_bus, 0.0)
        mag_lo = min(max(mag_w, band), iq_max)
        if mag_lo > mag_hi:
            mag_hi = mag_lo  # safety before the bus
        u_less = self.K_pq * (s * mag_lo - m.i_q) + self.x_q  # the current law's u at each bound
        u_more = self.K_pq * (s * mag_hi - m.i_q) + self.x_q
        # copper-loss authority: none while the bus is at or below u_dc* (the source is delivering,
        # burning would only draw more from it), all of it from U_loss up; within the current circle
        P_loss_max = min(p.P_loss_max, 1.5 * n.R_s * max(n.I_max**2 - m.i_q**2, 0.0))
        P_loss_max *= _ramp(m.u_dc, self.u_dc_ref, p.U_loss)
        op = Operating(u_dc=m.u_dc, i_q=m.i_q, i_d=m.i_d, omega_r=omega_r, ff_q=ff_q,
                       u_less=u_less, u_more=u_more, i_less=s * mag_lo, i_more=s * mag_hi,
                       P_loss_max=P_loss_max)
        self._bus_observe(m.u_dc * m.u_dc, op)

        if stage3:
            u, P_req = self._bus_law(op)
            u = _clip(u, min(u_less, u_more), max(u_less, u_more))
            P_req = _clip(P_req, 0.0, op.P_loss_max)
        else:
            u = self.K_pq * (_clip(i_steer, -iq_max, iq_max) - m.i_q) + self.x_q
            P_req = 0.0
        # d axis: i_d* = 0, field weakening where the steady-state voltage would exceed the limit,
        # or the copper-loss current the bus law asks for (both negative: the loss also weakens)
        i_d_ref = 0.0
        if wr > 1.0:
            rad = (p.fw_margin * u_lim / wr) ** 2 - (n.L_q * m.i_q) ** 2
            i_fw = (math.sqrt(rad) - n.psi_f) / n.L_d if rad > 0 else -n.I_max
            i_d_ref = min(i_fw, 0.0)
        if P_req > 0.0:
            i_d_ref = min(i_d_ref, -math.sqrt(P_req / (1.5 * n.R_s)))
        i_d_ref = max(i_d_ref, -n.I_max)
        self.i_d_ref = i_d_ref
        # what the d axis really burns (field weakening included) is what the bus laws are told
        P_loss = 1.5 * n.R_s * i_d_ref * i_d_ref
        u_d = ff_d + self.K_pd * (i_d_ref - m.i_d) + self.x_d
        # voltage limit (40): |u_dq| <= u_lim, d axis first (it carries the field weakening)
        u_d = _clip(u_d, -u_lim, u_lim)
        uq_lim = math.sqrt(max(u_lim * u_lim - u_d * u_d, 0.0))
        u_q_raw = ff_q + u
        u_q = _clip(u_q_raw, -uq_lim, uq_lim)
        u_applied = u_q - ff_q
        # integrators: only while the current loop acts and the voltage is not saturated (no windup)
        if abs(u_d) < u_lim:
            self.x_d += T * self.K_id * (i_d_ref - m.i_d)
        if not stage3 and u_q == u_q_raw:
            self.x_q += T * self.K_iq * (_clip(i_steer, -iq_max, iq_max) - m.i_q)
        self._bus_applied(u_applied, P_loss, op, stage3)

        self.regen = in_stage3
        self.P_loss = P_loss
        self.derating = stage3 and (limited or mag_w > band or P_req > 0.0)
        self.state = STATE_DERATING if self.derating else STATE_REGEN if in_stage3 else STATE_RUN
        return Command(MODE_VOLTAGE, u_d=u_d, u_q=u_q)
