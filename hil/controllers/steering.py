"""Road-wheel angle servo: SteerAngle follows SteerAngleCmd, producing a q-axis current command.

A PID on the road-wheel angle with rate feedback, designed on the reflected inertia
J = J_eq + kappa^2 J_m (bandwidth omega_s, damping zeta), output as motor torque / K_t.  The SAT
is left to the integrator and the loop's stiffness: the ECU has no SAT model.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SteeringServoParams:
    omega_s: float = 30.0  # rad/s, position-loop bandwidth (stiffer than the SAT: ~800 N m/rad at 30 km/h)
    zeta: float = 1.0
    k_i_ratio: float = 0.3  # integral zero at k_i_ratio * omega_s
    J: float = 2.5  # kg m^2, reflected steering inertia (J_eq + kappa^2 J_m with the paper set)
    kappa: float = 100.0  # motor-to-road-wheel ratio
    K_t: float = 0.2202  # N m/A
    I_max: float = 15.0  # A
    int_limit: float = 300.0  # N m at the road wheel, integrator clamp


class SteeringServo:
    def __init__(self, params: SteeringServoParams | None = None):
        self.p = params or SteeringServoParams()
        self.integ = 0.0

    def reset(self) -> None:
        self.integ = 0.0

    def step(self, delta_ref: float, delta: float, ddelta: float, dt: float, ddelta_ref: float = 0.0) -> float:
        """One control period. Angles in rad, rates in rad/s at the road wheel; returns i_q* in A."""
        p = self.p
        k_p = p.J * p.omega_s**2
        k_d = 2.0 * p.zeta * p.omega_s * p.J
        k_i = k_p * p.k_i_ratio * p.omega_s
        e = delta_ref - delta
        tau = k_p * e + k_d * (ddelta_ref - ddelta) + self.integ
        i_q = tau / (p.kappa * p.K_t)
        if abs(i_q) < p.I_max:  # conditional integration: no windup in current saturation
            self.integ = min(max(self.integ + k_i * e * dt, -p.int_limit), p.int_limit)
        return max(-p.I_max, min(p.I_max, i_q))
