"""The "traditional dissipation" of the paper's Fig. 8: the conventional drive, which burns in the
braking resistor what the self-aligning torque returns (the paper's introduction).

It steers as every reference controller does (the same servo and current loop as "dissipation",
no bus law), and its chopper control requests the braking chopper (EcuCommand.
BrakeChopperRequest) so that the resistor takes the energy the machine returns to the DC link:
each period it estimates the inverter's DC power from the voltages it commands and the currents
it measures, P_dc = 1.5 (u_d i_d + u_q i_q) (eq (27)), adds the regenerated part (-P_dc > 0) to
an account, and closes the chopper for the period whenever the account holds at least half of
what a closed period burns (u_dc^2 / R_L T); that period's energy is then taken off. A
first-order sigma-delta modulation of the one-bit request: over any stretch the resistor's
energy follows the returned energy within half a period's burn (7 mJ at 12 V), so the retained
energy E_rec_net = E_rec_gross - E_R is about 0 J, as the paper's "essentially 0 W".

Why on the machine's regeneration and not on the bus voltage: on the paper's bus (a 12 V
supply with its LV load) the returned energy never lifts u_dc measurably at parking speed
(docs/paper-comparison.md), so a chopper on a lower voltage threshold would never fire, or fire
on the supply's own voltage; a conventional drive's DC link does not feed the LV net back, and
its chopper takes the returned power as it comes. docs/controllers.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.errors import ControllerError

from .base import MODE_VOLTAGE, Command, EcuParams, Measurement, Nominal, ReferenceEcu


@dataclass(frozen=True)
class TraditionalParams(EcuParams):
    burn_share: float = 1.0  # fraction of the estimated returned energy the chopper burns

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.burn_share <= 1.0:
            raise ControllerError(f"controller parameter burn_share must be in [0, 1], got {self.burn_share!r}")


class TraditionalController(ReferenceEcu):
    name = "traditional"
    has_bus_loop = False

    def __init__(self, nominal: Nominal, params: TraditionalParams | None = None, T: float = 1e-3):
        params = params or TraditionalParams()
        if not nominal.R_L > 0:
            raise ControllerError(f"traditional: the braking resistor R_L must be > 0 ohm, got {nominal.R_L!r}")
        self._T_RL = T / nominal.R_L  # a closed period burns u_dc^2 T / R_L
        super().__init__(nominal, params, T)

    def _reset_bus(self) -> None:
        self.account = 0.0  # J: returned energy not yet burnt (within +-half a period's burn)
        self.requests = 0  # periods requested since reset

    def step(self, m: Measurement) -> Command:
        cmd = super().step(m)
        cmd.brake_request = self.chopper(cmd, m)
        return cmd

    def chopper(self, cmd: Command, m: Measurement) -> bool:
        """The chopper control of one period: book what `cmd` returns to the DC link at the
        measured currents, and request the chopper when the account holds half its burn."""
        if cmd.mode == MODE_VOLTAGE:
            P_dc = 1.5 * (cmd.u_d * m.i_d + cmd.u_q * m.i_q)  # eq (27) at the commanded voltages
            if P_dc < 0.0:
                self.account -= self.par.burn_share * P_dc * self.T
        burn = m.u_dc * m.u_dc * self._T_RL
        if burn > 0.0 and self.account >= 0.5 * burn:
            self.account -= burn
            self.requests += 1
            return True
        return False
