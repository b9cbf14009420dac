"""The one driver: run_loop steps a plant node and an ECU node over a bus and calls its
observers (trace recording, run figures, event edges, bus timing; the log and a plan's fault
schedule are observers of the layers above). run_manoeuvre is its plant-only sibling for
`hil simulate`. Run figures are defined once, in FIGURES."""

from ._figures import (
    COUNTER_METRICS,
    FIGURES,
    JSON_METRICS,
    PLAN_FIGURES,
    Figure,
    PeakFigures,
    run_metrics,
    trace_figures,
)
from ._loop import (
    LOOP_FIELDS,
    LoopEnd,
    LoopResult,
    Nodes,
    manoeuvre_demand,
    open_nodes,
    run_closed_loop,
    run_loop,
    virtual_bus_factory,
)
from ._observers import (
    CHANNELS,
    EVENTS,
    QUANTITY_CHANNELS,
    TRUTH_CHANNELS,
    E2EErrorTimes,
    EventEdges,
    FrameTimes,
    Observer,
    Progress,
    RunClock,
    TraceRecorder,
    channel_reader,
)
from ._simulate import TRACE_FIELDS, Manoeuvre, PlantOnly, SimResult, format_result, run_manoeuvre

__all__ = [
    "COUNTER_METRICS", "FIGURES", "JSON_METRICS", "PLAN_FIGURES", "Figure", "PeakFigures", "run_metrics",
    "trace_figures",
    "LOOP_FIELDS", "LoopEnd", "LoopResult", "Nodes", "manoeuvre_demand", "open_nodes", "run_closed_loop", "run_loop",
    "virtual_bus_factory",
    "CHANNELS", "EVENTS", "QUANTITY_CHANNELS", "TRUTH_CHANNELS", "E2EErrorTimes", "EventEdges", "FrameTimes", "Observer", "Progress", "RunClock",
    "TraceRecorder", "channel_reader",
    "TRACE_FIELDS", "Manoeuvre", "PlantOnly", "SimResult", "format_result", "run_manoeuvre",
]
