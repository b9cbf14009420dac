"""The CAN contract: the DBC loaded and checked, its fast codec and schedule, AUTOSAR E2E
Profile 2, and opening a python-can bus. Knows nothing of the plant or the controllers."""

from ._bus import BusError, open_bus
from ._dbc import (
    DEFAULT_DBC,
    LOAD_LIMIT_PERCENT,
    Codec,
    Contract,
    ContractError,
    ControllerType,
    FaultFlag,
    FrameStatus,
    MessageCodec,
    PlantState,
    TxFrame,
    bus_load,
    busiest_tick,
    format_schedule,
    load_contract,
    tx_frame,
)
from ._e2e import (
    DATA_ID_LIST_LEN,
    VALID_STATUSES,
    E2ECounts,
    E2EReceiver,
    E2EStatus,
    crc_ok,
    e2e_error_count,
    protect,
    total,
)

__all__ = [
    "BusError", "open_bus",
    "DEFAULT_DBC", "LOAD_LIMIT_PERCENT", "Codec", "Contract", "ContractError", "ControllerType", "FaultFlag", "FrameStatus", "MessageCodec",
    "PlantState", "TxFrame", "bus_load", "busiest_tick", "format_schedule", "load_contract", "tx_frame",
    "DATA_ID_LIST_LEN", "VALID_STATUSES", "E2ECounts", "E2EReceiver", "E2EStatus", "crc_ok", "protect",
    "e2e_error_count", "total",
]
