"""sbw-hil's errors: one tree, so that the command line maps them in one place.

    HilError (plant_rt.errors)     exit status 2: bad input the user can fix, or a run that could not start
     +-- ParamError                a plant parameter name or value (plant_rt.params)
     +-- ControllerError           an unknown controller or a bad controller parameter (hil.controllers)
     +-- ContractError             a DBC that does not load or lacks what the contract needs (hil.contract)
     +-- BusError                  a python-can bus that does not open (hil.contract)
     |    +-- BusConfigError       a bus setting that cannot be used, named with its source (flag,
     |                             plan, environment, config file): a misspelt interface ...
     +-- NodeError                 a node configured wrongly: period, pacing, faults (hil.nodes)
     +-- ControllerSilent          an external ECU stopped answering (hil.nodes)
     +-- RunFault                  exit status 1: the run itself went wrong (a non-finite controller
     |                             state): its verdict is "error" (hil.nodes)
     +-- LogError                  a run log that cannot be written or read (hil.logs)
     |    +-- LogReadError         not an MCAP log, or cut short
     |    +-- LogValidationError   a log whose records break its own schema or index
 +-- LiveError                 the live view cannot serve: its port in use, its host (hil.logs)
     +-- UnitError                 a quantity with a wrong or missing unit (hil.plans)
     +-- PlanError                 a test plan, with its file, line and key (hil.plans)
     +-- ScenarioError             a scenario timing conflict (turned into a PlanError by the loader)
     +-- RunError                  a plan that cannot run: its bus, controller or log (hil.plans)
     +-- SweepError                a sweep parameter (hil.plans)
     +-- ReportError               a report that cannot be made (hil.report)
     +-- UsageError                a command-line argument (hil.cli)

The errors that describe a wrong value also derive from ValueError. Verdicts are not errors: a
run that fails an assertion exits 1 (docs/test_plans.md).
"""

from __future__ import annotations

from pathlib import Path

from plant_rt.errors import HilError, ParamError, did_you_mean

__all__ = [
    "HilError", "ParamError", "ControllerError", "ContractError", "BusError", "BusConfigError", "NodeError",
    "ControllerSilent", "RunFault",
    "LogError", "LogReadError", "LogValidationError", "LiveError", "UnitError", "PlanError", "ScenarioError", "RunError",
    "SweepError", "ReportError", "UsageError", "did_you_mean",
]


class ControllerError(HilError, ValueError):
    """An unknown controller name or a bad controller parameter."""


class ContractError(HilError, ValueError):
    """The DBC is missing, unparsable or lacks what the harness needs; str() names the file."""

    def __init__(self, path: object, problem: str) -> None:
        self.path = Path(str(path))
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class BusError(HilError):
    """A python-can bus could not be opened; str() names interface, channel and cause."""

    def __init__(self, interface: object, channel: object, cause: str) -> None:
        self.interface = interface
        self.channel = channel
        self.cause = cause
        super().__init__(f"cannot open CAN bus interface={interface!s} channel={channel!s}: {cause}")


class BusConfigError(BusError, ValueError):
    """A bus setting that cannot be used; str() names it as its source spells it, and the source
    ("CAN_INTERFACE=virtul (environment): unknown interface ...")."""

    def __init__(self, setting: object, problem: str) -> None:
        self.interface = self.channel = None  # BusError's fields: nothing was opened
        self.setting = setting
        self.cause = problem
        HilError.__init__(self, f"{setting}: {problem}")


class NodeError(HilError, ValueError):
    """A node configured wrongly (period, pacing, timeouts, a fault on a message it does not have)."""


class ControllerSilent(HilError):
    """An external ECU stopped answering in lockstep (the plant node's silence limit)."""


class RunFault(HilError):
    """The run went wrong on its own (a controller output or observer state that is not finite):
    the runner ends it with verdict "error", naming the quantity and the time."""

    exit_status = 1


class LogError(HilError):
    """A run log cannot be written or read."""


class LogReadError(LogError):
    """Not an MCAP log, or one that cannot be read."""


class LogValidationError(LogError):
    """A log whose summary or indices are inconsistent; .problems lists each finding."""

    def __init__(self, path: object, problems: list[str]) -> None:
        self.path = path
        self.problems = problems
        super().__init__(f"{path}: " + "; ".join(problems))


class LiveError(HilError):
    """The live view's server cannot start: str() names host, port and cause (a port in use)."""


class UnitError(HilError, ValueError):
    """A value does not fit the expected dimension. `expected` and `found` are phrases for a
    one-line message ("expected a voltage (V, mV, kV), found '13.6 A' (a current)")."""

    def __init__(self, expected: str, found: str) -> None:
        self.expected = expected
        self.found = found
        super().__init__(f"expected {expected}, found {found}")


class PlanError(HilError, ValueError):
    """One line: FILE:LINE: key 'a.b.c': expected ..., found ..."""

    def __init__(self, file: str, line: int, key: str, expected: str, found: str) -> None:
        self.file, self.line, self.key, self.expected, self.found = file, line, key, expected, found
        super().__init__(" ".join(f"{file}:{line}: key {key!r}: expected {expected}, found {found}".split()))


class ScenarioError(HilError, ValueError):
    """A timing conflict in the scenario; `line` and `key` locate the segment (the plan loader
    turns it into a PlanError with the file)."""

    def __init__(self, line: int, key: str, expected: str, found: str) -> None:
        self.line, self.key, self.expected, self.found = line, key, expected, found
        super().__init__(f"line {line}: key {key!r}: expected {expected}, found {found}")


class RunError(HilError):
    """A run could not start or went wrong in a way that is the user's to fix."""


class SweepError(HilError, ValueError):
    """A sweep parameter that does not parse or does not apply to the plan."""


class ReportError(HilError):
    """A report that cannot be made from the given logs."""


class UsageError(HilError):
    """A command-line argument the user can fix."""
