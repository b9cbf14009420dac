"""A plan's wait_until steps in the run: the observer that judges the pending wait after each
period and advances the scenario's SteeringClock (hil.plans._scenario), which the demand reads.

After period k-1 -> k the condition is judged on what the plant published for tick k and what it
received (the values of its trace: hil.driver.channel_reader). If it holds, period k+1 continues
the steering segments after the wait; if not and the wait has lasted its timeout, the run ends
in error. A plan without a wait has no such observer: nothing is done per period.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

from hil.driver import CHANNELS, Observer, channel_reader
from hil.errors import RunError

from ._scenario import CompiledScenario, SteeringClock, WaitPoint
from hil.units import format_quantity

_EPS = 1e-9  # s


class WaitSteps(Observer):
    """Judges a run's waits; `failed` is the one-line reason the run must stop, else None."""

    def __init__(self, comp: CompiledScenario, path: str, on_bus: Mapping[str, Callable[[Any], Any]] | None = None,
                 emit: Callable[..., None] | None = None, signals: Mapping[str, tuple[str, float]] | None = None) -> None:
        """signals: the contract's DBC signal -> (quantity, factor) (Contract.signal_quantity())."""
        self.signals = dict(signals or {})
        for w in comp.waits:
            name = w.step.condition.signal
            if name != "t" and name not in CHANNELS and name not in self.signals:  # known, but not read in the loop
                raise RunError(f"{path}:{w.step.line}: key '{w.step.key}.wait_until': signal {name!r} is not read "
                               "in the loop (hil.driver.CHANNELS)")
        self.clock = SteeringClock(comp.waits)
        self.period = comp.period
        self.path = path
        self.on_bus = on_bus
        self.emit = emit
        self.failed: str | None = None
        self._read: dict[str, Callable[[], float]] = {}

    def on_start(self, node: Any, ecu: Any = None) -> None:
        names = {w.step.condition.signal for w in self.clock.waits}
        self._read = {n: channel_reader(node, n, self.on_bus, self.signals) for n in names}

    def after_period(self, node: Any) -> None:
        clock, k = self.clock, node.k
        while clock.waiting(k + 1) and self.failed is None:  # this decides the next period
            w = clock.pending
            cond = w.step.condition
            waited = (k - clock.start()) * self.period
            if cond.holds(self._read[cond.signal]()):
                if self.emit is not None:  # the segments after it are shifted by this much
                    self.emit(node.t, "wait_held", cond.text(), line=w.step.line,
                              waited_s=(k + 1 - clock.start()) * self.period)
                clock.done(k + 1)
            elif waited >= w.step.timeout - _EPS:
                self.failed = (f"{self._what(w)} timed out after {format_quantity(w.step.timeout, 'time')} at "
                               f"t = {node.t:.3f} s")
            else:
                return

    def unfinished(self, t: float) -> str | None:
        """Why a run that reached its end had not got past a wait it began, else None."""
        w = self.clock.pending
        if w is None or self.failed is not None or self.clock.start() * self.period >= t - _EPS:
            return None  # none left, already failed, or it would begin after the last period
        waited = t - self.clock.start() * self.period
        return (f"{self._what(w)} had not held when the run ended at t = {t:.3f} s (after "
                f"{format_quantity(waited, 'time')} of its {format_quantity(w.step.timeout, 'time')} timeout)")

    def _what(self, w: WaitPoint) -> str:
        return f"wait_until {w.step.condition.text()} at {self.path}:{w.step.line}"
