"""Plant parameters: plain dataclasses, one named set ("paper"), overridable by dotted name.

Provenance of every value is in docs/model.md (Table 3 of the paper, or assumed and why);
the short tag after each field says which.  Units are SI unless the name says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any, Iterator, Mapping

from plant_rt.errors import ParamError, did_you_mean

G_ACC = 9.81  # m/s^2


@dataclass(frozen=True)
class VehicleParams:
    m: float = 1500.0  # kg, assumed (textbook single-track set, docs/model.md)
    I_z: float = 2500.0  # kg m^2, assumed (same set)
    l_f: float = 1.1  # m, CG to front axle, assumed
    l_r: float = 1.6  # m, CG to rear axle, assumed
    C_f: float = 110e3  # N/rad, front axle cornering stiffness, assumed
    C_r: float = 120e3  # N/rad, rear axle cornering stiffness, assumed
    v_min: float = 0.5  # m/s, guard: eqs (1)-(3) divide by v (paper: v > 0)


@dataclass(frozen=True)
class SatParams:
    """Self-aligning torque, eqs (5)-(9)."""

    t_p: float = 0.03  # m, pneumatic trail xi_1, assumed (brush model, 10-50 mm)
    xi_2: float = 0.005  # m, caster (mechanical) trail xi_2, assumed
    D: float = 0.05  # m, kingpin offset, assumed
    beta_kp: float = math.radians(12.0)  # rad, kingpin inclination beta_1, assumed
    Q: float = 0.0  # N, front axle load; 0 = derive m*g*l_r/L
    F_w: float = 20.0  # N m, tyre friction torque coefficient F_omega of eq (9), assumed
    tau_c: float = 4.0  # N m, Coulomb friction of the steering mechanism, assumed
    rate_eps: float = 0.01  # rad/s, regularisation of sgn() in friction terms, numerical
    dynamic: bool = True  # True: M_zv = (t_p+xi_2) C_f alpha_f (small-slip form); False: eq (5)


@dataclass(frozen=True)
class SteeringParams:
    J_eq: float = 1.5  # kg m^2, road-wheel side inertia (wheels + rack, about kingpin), assumed
    B_eq: float = 15.0  # N m s/rad, road-wheel side damping, assumed
    kappa: float = 100.0  # -, motor-to-road-wheel transmission ratio of eq (4), assumed (see model.md)
    i_s: float = 20.0  # -, steering-wheel to road-wheel ratio, Table 3
    delta_max: float = math.radians(35.0)  # rad, road-wheel end stop, assumed
    K_stop: float = 2e4  # N m/rad, end-stop stiffness, assumed


@dataclass(frozen=True)
class PmsmParams:
    R_s: float = 0.20  # ohm, Table 3
    L_d: float = 1.5e-3  # H, Table 3
    L_q: float = 1.5e-3  # H, Table 3
    psi_f: float = 0.0367  # Wb, Table 3
    P_n: int = 4  # pole pairs: K_t = 1.5 P_n psi_f with Table 3's K_t = 0.22 (derived)
    J_m: float = 1.0e-4  # kg m^2, rotor inertia, assumed (120 W class PMSM)
    B_m: float = 1.0e-4  # N m s/rad, viscous damping, assumed
    f_m: float = 0.005  # N m, Coulomb friction coefficient of eq (11), assumed
    k_h: float = 0.004  # N m, hysteresis iron-loss drag, assumed
    k_e: float = 2.0e-4  # N m s/rad, eddy iron-loss drag, assumed
    I_max: float = 15.0  # A, current limit of the drive (peak torque 3.3 N m), assumed
    P_rated: float = 120.0  # W, Table 3 (informative)

    @property
    def K_t(self) -> float:
        return 1.5 * self.P_n * self.psi_f  # eq (13), amplitude-invariant Park


@dataclass(frozen=True)
class InverterParams:
    f_sw: float = 10e3  # Hz, Table 3
    R_on: float = 0.010  # ohm, MOSFET on-resistance, assumed (12 V class)
    t_sw: float = 100e-9  # s, effective switching time per transition, assumed
    m_svpwm: float = 1.0 / math.sqrt(3.0)  # |u_dq| <= m * u_dc, SVPWM linear range
    m_diode: float = 2.0 / math.pi  # six-step fundamental of an uncontrolled bridge
    # drive-internal current loop (current mode), bandwidth omega_cc
    omega_cc: float = 2000.0  # rad/s, assumed (5 x below the 10 kHz sampling)
    field_weakening: bool = True  # i_d < 0 when the voltage limit is reached (current mode)
    u_margin: float = 0.95  # fraction of the voltage limit the field weakening aims at


@dataclass(frozen=True)
class BusParams:
    C_dc: float = 4700e-6  # F, Table 3
    u_dc_ref: float = 12.0  # V, rated DC-bus voltage, Table 3
    u_dc0: float = 12.0  # V, initial bus voltage
    U_br: float = 13.6  # V, braking threshold, Table 3
    K_br: float = 2.0  # 1/V, chopper gain of eq (17), assumed (full duty at U_br + 0.5 V)
    R_L: float = 10.0  # ohm, braking resistance, Table 3
    # low-voltage source: "bench" (holds U_src, cannot sink: the paper's experiment),
    # "battery" (E_oc behind R_int, charge current limited), "none" (isolated bus)
    source: str = "bench"
    U_src: float = 12.0  # V, bench-supply set point / battery open-circuit voltage
    R_src: float = 0.02  # ohm, supply output resistance or battery internal resistance, assumed
    I_src_max: float = 20.0  # A, supply current limit / battery discharge limit, assumed
    I_chg_max: float = 5.0  # A, battery charge-current limit (charge acceptance), assumed
    P_L: float = 20.0  # W, constant low-voltage load on the bus, assumed (see model.md)


@dataclass(frozen=True)
class SensorParams:
    enabled: bool = True
    du_dc: float = 0.05  # V, Table 3 accuracy (taken as 3 sigma)
    di_q: float = 0.05  # A, Table 3 (also used for i_d)
    ddelta_deg: float = 0.1  # deg, Table 3
    domega_m: float = 0.05  # rad/s, assumed (resolver-derived speed)
    dv_kmh: float = 0.1  # km/h, assumed
    q_u_dc: float = 0.01  # V, ADC quantisation step, assumed
    q_i: float = 0.01  # A, assumed
    q_delta_deg: float = 0.01  # deg, assumed
    q_omega_m: float = 0.01  # rad/s, assumed


@dataclass(frozen=True)
class PlantParams:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    sat: SatParams = field(default_factory=SatParams)
    steering: SteeringParams = field(default_factory=SteeringParams)
    pmsm: PmsmParams = field(default_factory=PmsmParams)
    inverter: InverterParams = field(default_factory=InverterParams)
    bus: BusParams = field(default_factory=BusParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    dt: float = 1e-4  # s, plant internal step = Table 3's T_s

    def with_overrides(self, overrides: Mapping[str, Any]) -> "PlantParams":
        return apply_overrides(self, overrides)


SOURCES = ("bench", "battery", "none")
MAX_MAGNITUDE = 1e12  # |value| of any numeric plant parameter (docs/model.md)

PARAMETER_SETS = {"paper": PlantParams}


def parameter_set(name: str = "paper") -> PlantParams:
    try:
        return PARAMETER_SETS[name]()
    except KeyError:
        raise ParamError(f"unknown parameter set {name!r}; known: {', '.join(PARAMETER_SETS)}") from None


def parameter_names(p: PlantParams | None = None) -> list[str]:
    """Every overridable dotted name, e.g. 'bus.C_dc'."""
    p = p or PlantParams()
    names: list[str] = []
    for f in fields(p):
        v = getattr(p, f.name)
        if is_dataclass(v):
            names += [f"{f.name}.{g.name}" for g in fields(v)]
        else:
            names.append(f.name)
    return names


def _coerce(name: str, old: Any, value: Any) -> Any:
    if isinstance(old, bool):
        if isinstance(value, bool):
            return value
        raise ParamError(f"parameter {name}: expected true/false, got {value!r}")
    if isinstance(old, int) and not isinstance(old, bool):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ParamError(f"parameter {name}: expected an integer, got {value!r}")
    if isinstance(old, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        raise ParamError(f"parameter {name}: expected a finite number, got {value!r}")
    if isinstance(old, str):
        if isinstance(value, str):
            return value
        raise ParamError(f"parameter {name}: expected a string, got {value!r}")
    raise ParamError(f"parameter {name}: cannot override")  # pragma: no cover


def apply_overrides(p: PlantParams, overrides: Mapping[str, Any]) -> PlantParams:
    """Return a copy of p with dotted-name overrides applied, validated."""
    known = parameter_names(p)
    groups: dict[str, dict[str, Any]] = {}
    top: dict[str, Any] = {}
    for name, value in overrides.items():
        if name not in known:
            raise ParamError(f"unknown plant parameter {name!r}{did_you_mean(name, known)}")
        if "." in name:
            g, k = name.split(".", 1)
            old = getattr(getattr(p, g), k)
            groups.setdefault(g, {})[k] = _coerce(name, old, value)
        else:
            top[name] = _coerce(name, getattr(p, name), value)
    new = replace(p, **top, **{g: replace(getattr(p, g), **kv) for g, kv in groups.items()})
    validate(new)
    return new


def _numbers(obj: Any, prefix: str = "") -> Iterator[tuple[str, float]]:
    for f in fields(obj):
        v = getattr(obj, f.name)
        if is_dataclass(v):
            yield from _numbers(v, f"{prefix}{f.name}.")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield f"{prefix}{f.name}", v


def validate(p: PlantParams) -> None:
    """Physical sanity checks; raise ParamError naming the parameter."""
    for name, v in _numbers(p):
        if not (math.isfinite(v) and abs(v) <= MAX_MAGNITUDE):  # fail closed: garbage in, garbage out
            raise ParamError(f"parameter {name} must be a finite number of magnitude <= {MAX_MAGNITUDE:g}, got {v!r}")
    positive = {
        "vehicle.m": p.vehicle.m, "vehicle.I_z": p.vehicle.I_z, "vehicle.l_f": p.vehicle.l_f,
        "vehicle.l_r": p.vehicle.l_r, "vehicle.C_f": p.vehicle.C_f, "vehicle.C_r": p.vehicle.C_r,
        "vehicle.v_min": p.vehicle.v_min, "sat.rate_eps": p.sat.rate_eps,
        "steering.J_eq": p.steering.J_eq, "steering.kappa": p.steering.kappa,
        "steering.i_s": p.steering.i_s, "steering.delta_max": p.steering.delta_max,
        "pmsm.R_s": p.pmsm.R_s, "pmsm.L_d": p.pmsm.L_d, "pmsm.L_q": p.pmsm.L_q,
        "pmsm.psi_f": p.pmsm.psi_f, "pmsm.P_n": p.pmsm.P_n, "pmsm.J_m": p.pmsm.J_m,
        "pmsm.I_max": p.pmsm.I_max, "inverter.f_sw": p.inverter.f_sw,
        "inverter.omega_cc": p.inverter.omega_cc, "bus.C_dc": p.bus.C_dc,
        "bus.u_dc0": p.bus.u_dc0, "bus.R_L": p.bus.R_L, "bus.R_src": p.bus.R_src, "dt": p.dt,
    }
    for name, v in positive.items():
        if not v > 0:
            raise ParamError(f"parameter {name} must be > 0, got {v!r}")
    nonneg = {
        "sat.t_p": p.sat.t_p, "sat.xi_2": p.sat.xi_2, "sat.D": p.sat.D, "sat.Q": p.sat.Q,
        "sat.F_w": p.sat.F_w, "sat.tau_c": p.sat.tau_c, "steering.B_eq": p.steering.B_eq,
        "pmsm.B_m": p.pmsm.B_m, "pmsm.f_m": p.pmsm.f_m, "pmsm.k_h": p.pmsm.k_h,
        "pmsm.k_e": p.pmsm.k_e, "inverter.R_on": p.inverter.R_on, "inverter.t_sw": p.inverter.t_sw,
        "bus.K_br": p.bus.K_br, "bus.I_src_max": p.bus.I_src_max, "bus.I_chg_max": p.bus.I_chg_max,
        "bus.P_L": p.bus.P_L, "bus.U_src": p.bus.U_src,
    }
    for name, v in nonneg.items():
        if not v >= 0:
            raise ParamError(f"parameter {name} must be >= 0, got {v!r}")
    if p.bus.source not in SOURCES:
        raise ParamError(f"parameter bus.source must be one of {', '.join(SOURCES)}, got {p.bus.source!r}"
                         f"{did_you_mean(p.bus.source, SOURCES)}")
    if p.dt > 1e-3:
        raise ParamError(f"parameter dt = {p.dt} s is too coarse for the current dynamics (L_q/R_s = 7.5 ms); use <= 1e-3")
    if not 0 < p.inverter.u_margin <= 1:
        raise ParamError(f"parameter inverter.u_margin must be in (0, 1], got {p.inverter.u_margin}")


def front_axle_load(p: PlantParams) -> float:
    v = p.vehicle
    return p.sat.Q if p.sat.Q > 0 else v.m * G_ACC * v.l_r / (v.l_f + v.l_r)


def base_speed(p: PlantParams, u_dc: float | None = None) -> float:
    """No-load mechanical speed at which the back-EMF reaches the SVPWM limit (rad/s)."""
    u = p.bus.u_dc_ref if u_dc is None else u_dc
    return p.inverter.m_svpwm * u / (p.pmsm.P_n * p.pmsm.psi_f)
