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
    """The servo; its gains are derived from `p` when it is set (assign a new params object to
    retune, the dataclass fields are not watched)."""

    def __init__(self, params: SteeringServoParams | None = None):
        self.p = params or SteeringServoParams()
        self.integ = 0.0

    @property
    def p(self) -> SteeringServoParams:
        return self._p

    @p.setter
    def p(self, p: SteeringServoParams) -> None:
        self._p = p
        k_p = p.J * p.omega_s**2
        self._k_p = k_p
        self._k_d = 2.0 * p.zeta * p.omega_s * p.J
        self._k_i = k_p * p.k_i_ratio * p.omega_s
        self._kt = p.kappa * p.K_t  # road-wheel torque per amp
        self._i_max = p.I_max
        self._int_limit = p.int_limit

    def reset(self) -> None:
        self.integ = 0.0

    def step(self, delta_ref: float, delta: float, ddelta: float, dt: float, ddelta_ref: float = 0.0) -> float:
        """One control period. Angles in rad, rates in rad/s at the road wheel; returns i_q* in A."""
        e = delta_ref - delta
        integ = self.integ
        tau = self._k_p * e + self._k_d * (ddelta_ref - ddelta) + integ
        i_q = tau / self._kt
        i_max = self._i_max
        if abs(i_q) < i_max:  # conditional integration: no windup in current saturation
            lim = self._int_limit
            x = integ + self._k_i * e * dt
            if -lim > x:  # min(max(x, -lim), lim)
                x = -lim
            self.integ = lim if lim < x else x
        # max(-I_max, min(I_max, i_q))
        lo = i_q if i_q < i_max else i_max
        return lo if lo > -i_max else -i_max
