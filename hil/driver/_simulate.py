"""Plant-only simulation loop: a scripted steer / hold / return manoeuvre, no bus-voltage control.

The loop is apart from the model: it samples the plant every control period, asks a steering servo
for i_q*, and records traces.  This is the open-loop baseline the closed-loop runs are compared with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from hil.controllers.base import Nominal
from hil.controllers.steering import SteeringServo, SteeringServoParams
from plant_rt.params import PlantParams
from plant_rt.plant import Ledger, Plant

from ._figures import PeakFigures, trace_figures
from ._observers import Observer, TraceRecorder, overridden

# the traces of a manoeuvre, plant-only or closed loop (the closed loop adds LOOP_FIELDS)
TRACE_FIELDS = (
    "t", "delta_cmd", "delta_f", "omega_m", "i_q", "i_d", "u_dc", "u_dc_max", "P_SAT", "P_SAT_ava",
    "P_rec", "P_dc", "P_R", "duty", "T_e", "tau_a", "u_d", "u_q", "stage", "quadrant", "regen",
)


@dataclass(frozen=True)
class Manoeuvre:
    """Steer to delta_deg (road wheel) in t_steer, hold t_hold, then return.

    return_mode "free": the servo lets go (i_q* = 0) and the SAT returns the wheel;
    "rate": the servo brings the wheel back on a ramp of t_return seconds (the driver's return
    command slower than the natural path: the regenerative case of Fig. 3b, C to D).
    """

    v_kmh: float = 30.0
    delta_deg: float = 9.0  # 180 deg at the steering wheel / i_s = 20
    t_start: float = 0.2
    t_steer: float = 1.0
    t_hold: float = 1.0
    return_mode: str = "rate"
    t_return: float = 1.5
    t_after: float = 1.5

    @property
    def t_release(self) -> float:
        return self.t_start + self.t_steer + self.t_hold

    @property
    def duration(self) -> float:
        return self.t_release + (self.t_return if self.return_mode == "rate" else 0.0) + self.t_after

    def delta_ref(self, t: float) -> tuple[float, float]:
        """(angle, rate) of the demand at time t, road wheel, rad and rad/s."""
        d = math.radians(self.delta_deg)
        if t < self.t_start:
            return 0.0, 0.0
        if t < self.t_start + self.t_steer:
            return d * (t - self.t_start) / self.t_steer, d / self.t_steer
        if t < self.t_release:
            return d, 0.0
        if self.return_mode == "rate" and t < self.t_release + self.t_return:
            return d * (1.0 - (t - self.t_release) / self.t_return), -d / self.t_return
        return 0.0, 0.0


@dataclass
class SimResult:
    manoeuvre: Manoeuvre
    trace: dict[str, np.ndarray]
    ledger_run: Ledger
    ledger_return: Ledger  # the return window (hil.driver._figures)
    figures: dict[str, float] = field(default_factory=dict)  # hil.driver._figures.FIGURES


class PlantOnly:
    """What observers read of a node, for the plant without CAN: the plant, the period, the
    tick and its time, the demand (no sensors, no commands, always running)."""

    state = 1  # PlantState.RUN

    def __init__(self, plant: Plant, period: float) -> None:
        self.plant = plant
        self.period = period
        self.k = 0
        self.t = 0.0
        self.delta_cmd = 0.0
        self.hands_off = False


def run_manoeuvre(
    man: Manoeuvre,
    params: PlantParams | None = None,
    *,
    control_period: float = 1e-3,
    jit: bool = True,
    servo: SteeringServoParams | None = None,
    observers: Sequence[Observer] = (),
) -> SimResult:
    """The plant-only sibling of hil.driver.run_loop: the same observers, called the same way,
    around a scripted servo instead of a plant node and an ECU on a bus."""
    params = params or PlantParams()
    if man.return_mode not in ("free", "rate"):
        raise ValueError(f"return_mode must be 'free' or 'rate', got {man.return_mode!r}")
    plant = Plant(params, jit=jit)
    n_sub = int(round(control_period / params.dt))
    if n_sub < 1 or abs(n_sub * params.dt - control_period) > 1e-12:
        raise ValueError(f"control period {control_period} s is not a whole number of plant steps ({params.dt} s)")
    if servo is None:
        nom = Nominal.from_plant(params)  # what an ECU knows of this plant
        servo = SteeringServoParams(J=nom.J, kappa=nom.kappa, K_t=nom.K_t, I_max=nom.I_max)
    srv = SteeringServo(servo)
    plant.set_vehicle_speed(man.v_kmh / 3.6)
    n = int(round(man.duration / control_period))
    rec = TraceRecorder(TRACE_FIELDS[1:], n)
    peaks = PeakFigures(man.t_release)
    obs = [rec, peaks, *observers]
    before, after = overridden(obs, "before_period"), overridden(obs, "after_period")
    view = PlantOnly(plant, control_period)
    kappa = params.steering.kappa
    for o in obs:
        o.on_start(view, None)
    for k in range(n):
        for f in before:
            f(view)
        ref, dref = man.delta_ref(view.t)
        view.delta_cmd = ref
        if man.return_mode == "free" and view.t >= man.t_release:
            plant.command_current(0.0)  # the servo lets go
        else:
            plant.command_current(srv.step(ref, plant.delta_f, plant.omega_m / kappa, control_period, dref))
        plant.reset_period_extrema()
        plant.advance(n_sub)
        view.k = k + 1
        view.t = view.k * control_period
        for f in after:
            f(view)
    for o in obs:
        o.stop()
    trace = rec.traces()
    ledger_return = peaks.return_ledger(plant) or plant.ledger()
    res = SimResult(man, trace, plant.ledger(), ledger_return)
    res.figures = {**peaks.figures(),
                   **trace_figures(trace, man.t_release, control_period, ledger_return)}
    return res


def format_result(res: SimResult) -> str:
    m, f = res.manoeuvre, res.figures
    lines = [
        f"manoeuvre: {m.v_kmh:g} km/h, steer {m.delta_deg:g} deg (road wheel) in {m.t_steer:g} s, hold {m.t_hold:g} s, "
        + (f"return on a {m.t_return:g} s ramp" if m.return_mode == "rate" else "free return (i_q* = 0)"),
        f"  angle at release       {math.degrees(f['delta_release']):8.3f} deg",
        f"  peak SAT power         {f['P_SAT_peak_return']:8.2f} W   (eq (14) shaft power "
        f"{f['P_SAT_ava_peak_return']:.2f} W)",
        f"  peak recovered power   {f['P_rec_peak_return']:8.2f} W",
        f"  peak motor speed       {f['omega_m_peak_return']:8.2f} rad/s",
        f"  i_q range              {f['i_q_min']:8.2f} .. {f['i_q_max']:.2f} A",
        f"  u_dc max               {f['u_dc_max']:8.3f} V",
        f"  return time (90 %)     {f['t_return_90']:8.3f} s;  to 0.5 deg {f['t_return_0p5deg']:.3f} s",
        f"  regenerative time      {f['t_regen_return']:8.3f} s",
        "",
        "energy ledger, release to end (eq (14)-(19), closed form of (16)):",
        res.ledger_return.table(),
    ]
    return "\n".join(lines)
