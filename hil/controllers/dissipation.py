"""The "dissipation" baseline (Fig. 8): the steering loop alone, no bus-voltage control.

Same current loop and steering servo as the other controllers, so the comparison isolates the
bus law: in the return-to-center stage the q axis keeps serving the steering demand, whatever
the bus voltage does, and the braking chopper (eq (17)) takes what the source and load cannot.
Its status still reports stage III (state 2) for telemetry; it never derates.
"""

from __future__ import annotations

from dataclasses import dataclass

from .base import EcuParams, Nominal, ReferenceEcu


@dataclass(frozen=True)
class DissipationParams(EcuParams):
    pass


class DissipationController(ReferenceEcu):
    name = "dissipation"
    has_bus_loop = False

    def __init__(self, nominal: Nominal, params: DissipationParams | None = None, T: float = 1e-3):
        super().__init__(nominal, params or DissipationParams(), T)
