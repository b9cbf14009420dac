"""The one driver: the run loop that steps a plant node and an ECU node over a bus and calls its
observers; the plant-only sibling for `hil simulate`."""

from ._loop import TRACE_FIELDS, manoeuvre_demand, run_closed_loop, virtual_bus_factory
from ._simulate import Manoeuvre, format_result, run_manoeuvre

__all__ = ["TRACE_FIELDS", "manoeuvre_demand", "run_closed_loop", "virtual_bus_factory",
           "Manoeuvre", "format_result", "run_manoeuvre"]
