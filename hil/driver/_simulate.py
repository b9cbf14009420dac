"""Plant-only simulation loop: a scripted steer / hold / return manoeuvre, no bus-voltage control.

The loop is apart from the model: it samples the plant every control period, asks a steering servo
for i_q*, and records traces.  This is the open-loop baseline the closed-loop runs are compared with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.controllers.base import Nominal
from hil.controllers.steering import SteeringServo, SteeringServoParams
from plant_rt.params import PlantParams
from plant_rt.plant import Ledger, Plant

TRACE_FIELDS = (
    "t", "delta_cmd", "delta_f", "omega_m", "i_q", "i_d", "u_dc", "u_dc_max", "P_SAT", "P_SAT_ava",
    "P_rec", "P_dc", "T_e", "tau_a", "stage", "quadrant", "regen", "duty", "P_R",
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
    ledger_return: Ledger  # window from release to the end
    figures: dict[str, float] = field(default_factory=dict)


def run_manoeuvre(
    man: Manoeuvre,
    params: PlantParams | None = None,
    *,
    control_period: float = 1e-3,
    jit: bool = True,
    servo: SteeringServoParams | None = None,
) -> SimResult:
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
    sp = servo
    srv = SteeringServo(sp)
    plant.set_vehicle_speed(man.v_kmh / 3.6)
    n = int(round(man.duration / control_period))
    tr = {k: np.zeros(n) for k in TRACE_FIELDS}
    snap = None
    kappa = params.steering.kappa
    for k in range(n):
        t = k * control_period
        ref, dref = man.delta_ref(t)
        released = t >= man.t_release
        if released and snap is None:
            snap = plant.snapshot()
        if released and man.return_mode == "free":
            plant.command_current(0.0)
        else:
            i_q = srv.step(ref, plant.delta_f, plant.omega_m / kappa, control_period, dref)
            plant.command_current(i_q)
        plant.reset_period_extrema()
        plant.advance(n_sub)
        s = plant.truth()
        tr["t"][k] = s["t"]
        tr["delta_cmd"][k] = ref
        for f in TRACE_FIELDS[2:]:
            tr[f][k] = s[f]
    res = SimResult(man, tr, plant.ledger(), plant.ledger(since=snap))
    res.figures = figures(res, control_period)
    return res


def figures(res: SimResult, control_period: float) -> dict[str, float]:
    tr, man = res.trace, res.manoeuvre
    t = tr["t"]
    after = t >= man.t_release
    d0 = abs(tr["delta_f"][after][0]) if after.any() else 0.0
    ret = after & (np.abs(tr["delta_f"]) <= 0.1 * d0)
    t_ret90 = float(t[ret][0] - man.t_release) if ret.any() else float("nan")
    centred = after & (np.abs(tr["delta_f"]) <= math.radians(0.5))
    t_centre = float(t[centred][0] - man.t_release) if centred.any() else float("nan")
    regen = after & (tr["regen"] > 0.5)
    return {
        "P_SAT_peak_W": float(tr["P_SAT"][after].max()) if after.any() else 0.0,
        "P_SAT_ava_peak_W": float(tr["P_SAT_ava"][after].max()) if after.any() else 0.0,
        "P_rec_peak_W": float(tr["P_rec"][after].max()) if after.any() else 0.0,
        "omega_m_peak_rad_s": float(np.abs(tr["omega_m"][after]).max()) if after.any() else 0.0,
        "i_q_min_A": float(tr["i_q"].min()),
        "i_q_max_A": float(tr["i_q"].max()),
        "u_dc_max_V": float(tr["u_dc_max"].max()),
        "t_return_90_s": t_ret90,
        "t_return_0p5deg_s": t_centre,
        "t_regen_s": float(regen.sum() * control_period),
        "delta_release_deg": math.degrees(d0),
    }


def format_result(res: SimResult) -> str:
    m, f = res.manoeuvre, res.figures
    lines = [
        f"manoeuvre: {m.v_kmh:g} km/h, steer {m.delta_deg:g} deg (road wheel) in {m.t_steer:g} s, hold {m.t_hold:g} s, "
        + (f"return on a {m.t_return:g} s ramp" if m.return_mode == "rate" else "free return (i_q* = 0)"),
        f"  angle at release       {f['delta_release_deg']:8.3f} deg",
        f"  peak SAT power         {f['P_SAT_peak_W']:8.2f} W   (eq (14) shaft power {f['P_SAT_ava_peak_W']:.2f} W)",
        f"  peak recovered power   {f['P_rec_peak_W']:8.2f} W",
        f"  peak motor speed       {f['omega_m_peak_rad_s']:8.2f} rad/s",
        f"  i_q range              {f['i_q_min_A']:8.2f} .. {f['i_q_max_A']:.2f} A",
        f"  u_dc max               {f['u_dc_max_V']:8.3f} V",
        f"  return time (90 %)     {f['t_return_90_s']:8.3f} s;  to 0.5 deg {f['t_return_0p5deg_s']:.3f} s",
        f"  regenerative time      {f['t_regen_s']:8.3f} s",
        "",
        "energy ledger, release to end (eq (14)-(19), closed form of (16)):",
        res.ledger_return.table(),
    ]
    return "\n".join(lines)
