"""The nodes on the bus: the plant emulator behind the contract (PlantNode, its faults and
counters), the reference ECU (EcuNode), and the pacing both run under."""

from ._ecu import EcuNode
from ._faults import SENSOR_INDEX, FaultSet, FrameFault, SensorFault
from ._pacing import (
    CATCH_UP_POLICIES,
    LockstepPacer,
    Pacer,
    PacingStats,
    RealtimePacer,
    configure_realtime,
    make_pacer,
)
from ._plant import PlantNode
from ._stats import EcuStats, PlantStats

__all__ = [
    "EcuNode", "EcuStats",
    "CATCH_UP_POLICIES", "LockstepPacer", "Pacer", "PacingStats", "RealtimePacer", "configure_realtime", "make_pacer",
    "SENSOR_INDEX", "FaultSet", "FrameFault", "PlantNode", "PlantStats", "SensorFault",
]
