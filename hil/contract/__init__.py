"""The CAN contract: a DBC and the I/O map that binds the harness's named quantities to it, the
codec (generated where it applies, cantools' elsewhere) and schedule, AUTOSAR E2E (P01, P02,
P04, P05, P06, P07, P11 through autosar-e2e, a plain counter or nothing) with our receiver
state machine, and opening a python-can bus. Knows nothing of the plant or the controllers."""

from ._bus import BusConfigError, BusError, BusSetting, bus_settings, open_bus
from ._dbc import (
    DEFAULT_DBC,
    DEFAULT_MAP,
    EXTENDED_KEY,
    LOAD_LIMIT_PERCENT,
    SIDES,
    CantoolsMessageCodec,
    Codec,
    Contract,
    ContractError,
    ControllerType,
    FaultFlag,
    FrameStatus,
    MessageCodec,
    MessageSpec,
    PlantState,
    RunControl,
    SignalSpec,
    TxFrame,
    bus_load,
    busiest_tick,
    default_contract,
    format_schedule,
    load_contract,
    make_codec,
    spec_frame,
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
from ._map import PAIRINGS, ROLES, Binding, IoMap, MappedMessage, load_map
from ._packing import kernel as packer_kernel
from ._protect import PROFILES, Protection
from ._quantities import QUANTITIES, Quantity

__all__ = [
    "BusConfigError", "BusError", "BusSetting", "bus_settings", "open_bus",
    "DEFAULT_DBC", "DEFAULT_MAP", "EXTENDED_KEY", "LOAD_LIMIT_PERCENT", "SIDES", "CantoolsMessageCodec", "Codec",
    "Contract", "ContractError", "ControllerType", "FaultFlag", "FrameStatus", "MessageCodec", "MessageSpec",
    "PlantState", "RunControl", "SignalSpec", "TxFrame", "bus_load", "busiest_tick", "default_contract", "format_schedule",
    "load_contract", "make_codec", "spec_frame", "tx_frame",
    "DATA_ID_LIST_LEN", "VALID_STATUSES", "E2ECounts", "E2EReceiver", "E2EStatus", "crc_ok",
    "protect", "e2e_error_count", "total",
    "PAIRINGS", "ROLES", "Binding", "IoMap", "MappedMessage", "load_map",
    "packer_kernel",
    "PROFILES", "Protection",
    "QUANTITIES", "Quantity",
]
