"""The CAN contract: a DBC and its I/O map (hil.contract._map) loaded and checked, the codec,
the bus schedule. The default is dbc/sbw_hil.dbc with dbc/sbw_hil.map.yaml.

cantools parses and validates the DBC once. Where a message's signals are Intel integers and
not multiplexed (every message of dbc/sbw_hil.dbc), the per-frame path does not use cantools: a
frame is one little-endian integer (classic or FD) and each message gets a generated
shift/mask/scale function; elsewhere (Motorola, float, multiplexed) cantools' codec serves
behind the same interface (CantoolsMessageCodec). See docs/can.md for the measured timings
(python -m hil.contract._dbc --bench).
"""

from __future__ import annotations

import argparse
import copy
import enum
import functools
import math
import sys
import time
import timeit
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
from e2e.crc import calculate_crc8_h2f
from e2e.p02 import e2e_p02_check, e2e_p02_protect

from hil.errors import ContractError

from . import _packing
from ._e2e import DATA_ID_LIST_LEN, E2EReceiver, E2EStatus, e2e_error_count
from ._map import Binding, IoMap, load_map
from ._protect import Protection

DEFAULT_DBC = Path(__file__).resolve().parents[2] / "dbc" / "sbw_hil.dbc"
DEFAULT_MAP = DEFAULT_DBC.with_name("sbw_hil.map.yaml")
EXTENDED_KEY = 1 << 29  # above every 29-bit ID: a node's table key for an extended frame
SIDES = ("plant", "ecu", "harness")
DEFAULT_BITRATE = 500_000
LOAD_LIMIT_PERCENT = 60.0

class PlantState(enum.IntEnum):
    INIT = 0
    RUN = 1
    SAFE_STATE = 2
    FAULT = 3


class CommandMode(enum.IntEnum):
    DISABLED = 0
    VOLTAGE = 1
    CURRENT = 2
    RESERVED = 3


class ControllerState(enum.IntEnum):
    INIT = 0
    RUN = 1
    REGEN = 2
    DERATING = 3
    FAULT = 4


class ControllerType(enum.IntEnum):
    LADRC = 0
    PI = 1
    PID = 2
    DISSIPATION = 3
    EXTERNAL = 4  # any other controller (what an ECU of one's own sends)
    TRADITIONAL = 5  # after EXTERNAL: 4 kept its meaning for the ECUs that send it


class RunControl(enum.IntEnum):
    IDLE = 0
    START = 1
    STOP = 2
    RESET = 3


class Pacing(enum.IntEnum):
    LOCKSTEP = 0
    REALTIME = 1


class FaultFlag(enum.IntFlag):
    """PlantStatus.FaultFlags bits (documented in the DBC signal comment)."""

    CMD_TIMEOUT = 1 << 0
    E2E_ERROR = 1 << 1
    OVERVOLTAGE = 1 << 2
    OVERSPEED = 1 << 3
    SAFE_STATE = 1 << 4
    LOCKSTEP_TIMEOUT = 1 << 5
    DIODE_CONDUCTION = 1 << 6
    SOURCE_LOST = 1 << 7


class FrameStatus(enum.IntEnum):
    """Result of the frame-level check that precedes E2E (not an AUTOSAR state)."""

    OK = 0
    UNKNOWN_ID = 1
    BAD_DLC = 2

    @property
    def valid(self) -> bool:
        return self is FrameStatus.OK


@dataclass(frozen=True)
class SignalSpec:
    name: str
    start: int  # Intel start bit = bit position of the LSB in the little-endian frame
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    choices: Mapping[str, int] = field(default_factory=dict, hash=False)  # label -> raw
    byte_order: str = "little_endian"  # or "big_endian" (Motorola): cantools' codec path
    is_float: bool = False
    multiplexer_ids: tuple[int, ...] = ()  # the multiplexer values whose frames carry it
    is_multiplexer: bool = False

    def bits(self) -> frozenset[int]:
        """The frame bits it occupies (byte * 8 + bit, bit 0 the LSB of byte 0)."""
        if self.byte_order == "little_endian":
            return frozenset(range(self.start, self.start + self.length))
        out, pos = set(), self.start  # Motorola: from the MSB at `start`, down through each byte
        for _ in range(self.length):
            out.add(pos)
            pos = pos + 15 if pos % 8 == 0 else pos - 1
        return frozenset(out)

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    @property
    def is_integer(self) -> bool:
        """Scale 1, offset 0: decoded as int, not float."""
        return self.scale == 1 and self.offset == 0

    def raw_limits(self) -> tuple[int, int]:
        """[min|max] in raw counts, rounded inwards (1e-6 LSB tolerance for float noise)."""
        a = (self.minimum - self.offset) / self.scale
        b = (self.maximum - self.offset) / self.scale
        a, b = min(a, b), max(a, b)
        lo = max(self.raw_min, math.ceil(a - 1e-6))
        hi = min(self.raw_max, math.floor(b + 1e-6))
        return lo, hi

    def on_bus(self, values: np.ndarray) -> np.ndarray:
        """The physical values a receiver decodes from frames encoded from `values`: clamped to
        [minimum, maximum] (NaN: the default), rounded half to even, decoded (the codec's rule)."""
        x = np.asarray(values, dtype=float)
        default = self.to_raw(0.0) * self.scale + self.offset
        x = np.where(np.isnan(x), default, np.clip(x, self.minimum, self.maximum))
        raw = np.clip(np.rint(x if self.is_integer else (x - self.offset) / self.scale), *self.raw_limits())
        return raw if self.is_integer else raw * self.scale + self.offset

    def to_raw(self, value: float) -> int:
        """Physical -> raw with clamping to [minimum, maximum] and round-to-nearest."""
        if not self.minimum <= value <= self.maximum:
            value = self.maximum if value > self.maximum else self.minimum
        return round((value - self.offset) / self.scale)


@dataclass(frozen=True)
class MessageSpec:
    name: str
    frame_id: int
    dlc: int
    sender: str
    receivers: tuple[str, ...]
    cycle_ms: int  # 0 = event-driven
    offset_ms: int  # GenMsgStartDelayTime: sent in ticks k with k % cycle_ms == offset_ms
    data_id_list: bytes
    signals: tuple[SignalSpec, ...]
    comment: str = ""
    side: str = ""  # "plant", "ecu" or "harness": the map's node that sends it
    role: str | None = None  # tick, command, plant_status, ecu_status, control (hil.contract._map)
    protection: Protection = field(default_factory=Protection)
    bindings: tuple[Binding, ...] = ()
    pairing: str | None = None  # command: "echo" or "order"
    is_extended: bool = False
    is_fd: bool = False
    owned: tuple[str, ...] = ()  # signals the protection writes (CRC, counter): the codec's own

    @property
    def key(self) -> int:
        """The frame's key in the nodes' tables: the ID, with EXTENDED_KEY set for 29-bit IDs."""
        return self.frame_id | EXTENDED_KEY if self.is_extended else self.frame_id

    @property
    def fast(self) -> bool:
        """True where the generated codec applies: Intel integer signals, not multiplexed.
        Elsewhere (Motorola, float or multiplexed signals) cantools' codec serves."""
        return all(s.byte_order == "little_endian" and not s.is_float and not s.multiplexer_ids
                   and not s.is_multiplexer for s in self.signals)

    @property
    def multiplexer(self) -> SignalSpec | None:
        return next((s for s in self.signals if s.is_multiplexer), None)

    def binding(self, quantity: str) -> Binding | None:
        return next((b for b in self.bindings if b.quantity == quantity), None)

    def signal_values(self, quantities: Mapping[str, float | int]) -> dict[str, float | int]:
        """{signal: value in its unit} of the bound signals whose quantity is given (native units
        in; a factor of 1 passes the value as it is, bit for bit)."""
        return {b.signal: (v if b.factor == 1.0 else v * b.factor) for b in self.bindings
                if (v := quantities.get(b.quantity)) is not None}

    def quantity_values(self, values: Mapping[str, float | int | None]) -> dict[str, float | int]:
        """{quantity: native value} of the bound signals a decoded frame carries (a multiplexed
        frame carries those of its page only)."""
        return {b.quantity: (v if b.factor == 1.0 else v / b.factor) for b in self.bindings
                if (v := values.get(b.signal)) is not None}

    def signal(self, name: str) -> SignalSpec:
        for sig in self.signals:
            if sig.name == name:
                return sig
        raise KeyError(f"message {self.name} has no signal {name}")


@dataclass(frozen=True)
class Contract:
    """A DBC with the I/O map that binds the harness's quantities to it (hil.contract._map):
    the messages are the mapped ones, in DBC order; the DBC's others are `ignored_keys`."""

    path: Path
    messages: tuple[MessageSpec, ...]
    nodes: tuple[str, ...]
    protocol_version: int
    bitrate: int
    database: cantools.database.can.Database = field(repr=False, compare=False)
    source: bytes = field(default=b"", repr=False, compare=False)  # the DBC's bytes: what a run logs
    map: IoMap | None = field(default=None, repr=False, compare=False)
    node_names: Mapping[str, str] = field(default_factory=dict)  # "plant" | "ecu" | "harness" -> DBC node
    ignored_keys: frozenset[int] = frozenset()  # DBC messages the map leaves out: never sent, ignored
    data_bitrate: int = 0  # CAN FD data phase (the DBC's BaudrateCANFD); 0: not given

    @property
    def has_fd(self) -> bool:
        """True if a mapped message is a CAN FD frame: the bus must be opened for CAN FD."""
        return any(m.is_fd for m in self.messages)

    @property
    def map_path(self) -> Path | None:
        return self.map.path if self.map is not None else None

    @property
    def map_source(self) -> bytes:
        return self.map.source if self.map is not None else b""

    def message(self, name: str) -> MessageSpec:
        for msg in self.messages:
            if msg.name == name:
                return msg
        raise KeyError(f"{self.path}: no message {name}")

    def by_id(self, frame_id: int) -> MessageSpec | None:
        for msg in self.messages:
            if msg.frame_id == frame_id:
                return msg
        return None

    def role(self, role: str) -> MessageSpec | None:
        """The message of a role (tick, command, plant_status, ecu_status, control), or None."""
        return next((m for m in self.messages if m.role == role), None)

    def sent_by(self, side: str) -> tuple[MessageSpec, ...]:
        return tuple(m for m in self.messages if m.side == side)

    def received_by(self, side: str) -> tuple[MessageSpec, ...]:
        """A node receives every mapped message it does not send."""
        return tuple(m for m in self.messages if m.side != side)

    def carrier(self, quantity: str) -> tuple[MessageSpec, Binding] | None:
        """The message and signal that carry a quantity (the first, for plant_state)."""
        for m in self.messages:
            b = m.binding(quantity)
            if b is not None:
                return m, b
        return None

    def signal_quantity(self) -> dict[str, tuple[str, float]]:
        """DBC signal name -> (quantity, factor) for every bound signal."""
        return {b.signal: (b.quantity, b.factor) for m in self.messages for b in m.bindings}


# ---------------------------------------------------------------------------- loading


def _dbc_attr(obj: object, name: str) -> object | None:
    """Explicitly set DBC attribute value (not the BA_DEF_DEF_ default), or None."""
    dbc = getattr(obj, "dbc", None)
    attrs = getattr(dbc, "attributes", None) or {}
    attr = attrs.get(name)
    return None if attr is None else attr.value


def _network_attr(db: cantools.database.can.Database, name: str) -> object | None:
    dbc = db.dbc
    if dbc is None:
        return None
    attr = dbc.attributes.get(name)
    if attr is not None:
        return attr.value
    definition = dbc.attribute_definitions.get(name)
    return None if definition is None else definition.default_value


def _signal_spec(msg_name: str, sig: cantools.database.can.Signal, problems: list[str]) -> SignalSpec:
    where = f"signal {msg_name}.{sig.name}"
    if sig.scale == 0:
        problems.append(f"{where} has factor 0")
    numbers = (sig.scale, sig.offset, sig.minimum or 0.0, sig.maximum or 0.0)
    if not all(math.isfinite(float(v)) for v in numbers):
        problems.append(f"{where} has a non-finite factor, offset or range")
    choices = {str(label): int(raw) for raw, label in (sig.choices or {}).items()}
    scale = float(sig.scale) if sig.scale != 0 else 1.0
    raw_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    raw_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    ends = sorted((raw_lo * scale + sig.offset, raw_hi * scale + sig.offset))
    spec = SignalSpec(
        name=sig.name,
        start=sig.start,
        length=sig.length,
        signed=sig.is_signed,
        scale=scale,
        offset=float(sig.offset),
        # no [min|max] in the DBC: the raw range (what the bits hold)
        minimum=float(sig.minimum if sig.minimum is not None else ends[0]),
        maximum=float(sig.maximum if sig.maximum is not None else ends[1]),
        unit=sig.unit or "",
        choices=choices,
        byte_order=sig.byte_order,
        is_float=bool(sig.is_float),
        multiplexer_ids=tuple(sig.multiplexer_ids or ()),
        is_multiplexer=bool(sig.is_multiplexer),
    )
    if not sig.is_float and sig.scale != 0:
        lo = (spec.minimum - spec.offset) / spec.scale
        hi = (spec.maximum - spec.offset) / spec.scale
        lo, hi = min(lo, hi), max(lo, hi)
        if spec.minimum > spec.maximum:
            problems.append(f"{where} has min {spec.minimum} > max {spec.maximum}")
        elif round(lo) < spec.raw_min or round(hi) > spec.raw_max:
            problems.append(f"{where} range [{spec.minimum}|{spec.maximum}] does not fit {spec.length} bits")
    return spec


def _message_spec(msg: cantools.database.can.Message, mapped: Any, problems: list[str]) -> MessageSpec:
    """The spec of a mapped message (`mapped`: its hil.contract._map.MappedMessage)."""
    where = f"message {msg.name}"
    cycle = _dbc_attr(msg, "GenMsgCycleTime")
    offset = _dbc_attr(msg, "GenMsgStartDelayTime") or 0
    cyclic = isinstance(cycle, int) and cycle > 0
    if cyclic and not (isinstance(offset, int) and 0 <= offset < cycle):
        problems.append(f"{where} GenMsgStartDelayTime {offset} is not within its cycle {cycle} ms")
    if mapped.role not in ("tick", "command", "control") and not cyclic:
        problems.append(f"{where} has no GenMsgCycleTime: the {mapped.sender} sends it cyclically")
    signals = tuple(_signal_spec(msg.name, s, problems) for s in msg.signals)
    prot = mapped.protection
    header = prot.bits()
    owned = tuple(s.name for s in signals if s.bits() & header)
    bound = {b.signal for b in mapped.bindings}
    for name in owned:
        if name in bound:
            problems.append(f"signal {msg.name}.{name} carries a quantity but lies in the {prot.kind} header")
    if max(header, default=-1) >= 8 * msg.length:
        problems.append(f"{where}: its {prot.kind} protection does not fit {msg.length} bytes")
    receivers = sorted({r for s in msg.signals for r in s.receivers})
    return MessageSpec(
        name=msg.name,
        frame_id=msg.frame_id,
        dlc=msg.length,
        sender=msg.senders[0] if msg.senders else "",
        receivers=tuple(receivers),
        cycle_ms=int(cycle) if isinstance(cycle, (int, float)) else 0,
        offset_ms=int(offset) if isinstance(offset, int) else 0,
        data_id_list=prot.data_id_list if prot.kind == "P02" else b"",
        signals=signals,
        comment=msg.comment or "",
        side=mapped.sender,
        role=mapped.role,
        protection=prot,
        bindings=mapped.bindings,
        pairing=mapped.pairing,
        is_extended=bool(msg.is_extended_frame),
        is_fd=bool(msg.is_fd),
        owned=owned,
    )


@functools.cache
def default_contract() -> Contract:
    """The packaged contract (dbc/sbw_hil.dbc with dbc/sbw_hil.map.yaml), loaded once per process:
    what the default names of plans and traces mean. A Contract is not changed once loaded."""
    return load_contract()


def load_contract(path: str | Path | None = None, map_path: str | Path | None = None) -> Contract:
    """Load and check a DBC and its I/O map; raise ContractError naming the file (and for the
    map its line and key). No map: the default one (dbc/sbw_hil.map.yaml), on `path` if given
    (a DBC with the sbw-hil names); no path: the map's own `dbc:`."""
    iomap = load_map(map_path if map_path is not None else DEFAULT_MAP, dbc=path)
    db = iomap.database
    problems: list[str] = []
    mapped = {m.name: m for m in iomap.messages}
    messages = tuple(_message_spec(m, mapped[m.name], problems) for m in db.messages if m.name in mapped)
    # AUTOSAR: a data ID identifies one message (P02: no two share one at the same counter)
    for i, a in enumerate(messages):
        for b in messages[i + 1:]:
            pa, pb = a.protection, b.protection
            if pa.kind == pb.kind == "P02" and any(x == y for x, y in zip(a.data_id_list, b.data_id_list)):
                problems.append(f"messages {a.name} and {b.name} share an E2E data ID")
            elif pa.kind not in ("none", "counter", "P02") and pa.kind == pb.kind and pa.data_id == pb.data_id:
                problems.append(f"messages {a.name} and {b.name} share the {pa.kind} data ID {pa.data_id:#x}")
    keys = {m.key for m in messages}
    if len(keys) != len(messages):
        problems.append("two mapped messages share a frame ID")
    if problems:
        raise ContractError(iomap.dbc, "; ".join(problems))
    version = _network_attr(db, "SbwHilProtocolVersion")
    bitrate = _network_attr(db, "Baudrate")
    data_bitrate = _network_attr(db, "BaudrateCANFD")
    ignored = frozenset(m.frame_id | EXTENDED_KEY if m.is_extended_frame else m.frame_id
                        for m in db.messages if m.name not in mapped)
    return Contract(
        path=iomap.dbc,
        messages=messages,
        nodes=tuple(n.name for n in db.nodes),
        protocol_version=int(version) if isinstance(version, int) else 0,
        bitrate=int(bitrate) if isinstance(bitrate, int) and bitrate > 0 else DEFAULT_BITRATE,
        database=db,
        source=iomap.dbc_source,
        map=iomap,
        node_names=dict(iomap.nodes),
        ignored_keys=ignored - keys,
        data_bitrate=int(data_bitrate) if isinstance(data_bitrate, int) and data_bitrate > 0 else 0,
    )


# ---------------------------------------------------------------------------- codec


@dataclass
class Saturation:
    """Values clamped to the DBC range (NaN counts too: it is replaced by the initial value)."""

    encode: dict[str, int] = field(default_factory=dict)
    decode: dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return sum(self.encode.values()) + sum(self.decode.values())


class _CodecState:
    """What every codec of a message holds: its spec, the E2E receiver, the saturation counts
    and the tx counter (0 .. modulus - 1)."""

    def __init__(self, spec: MessageSpec, max_delta_counter: int, timeout_cycles: float) -> None:
        self.spec = spec
        self.receiver = make_receiver(spec, max_delta_counter, timeout_cycles)
        self.saturation = Saturation()
        self.last_counter = -1
        self._next_counter = 0
        self.modulus = spec.protection.modulus or 1
        self._owned = frozenset(spec.owned)


class MessageCodec(_CodecState):
    """Encode/decode of one message with E2E: a tx counter and an E2EReceiver.

    encode(): physical values in (missing signals -> 0 clamped into range, labels accepted for
    signals with a VAL_ table), clamped to DBC [min|max], rounded to nearest, counter and CRC
    added. The signals of the protection's header (`spec.owned`: <Msg>_CRC and <Msg>_Counter
    in dbc/sbw_hil.dbc) are the codec's own and ignored if given.
    decode(): physical values out (int for factor-1 signals), clamped likewise, E2E checked.

    The per-frame functions are generated once from the SignalSpecs with every shift, mask
    and factor as a literal: measured 1.5 vs 1.8 us encode and 0.8 vs 1.35 us decode against
    the same logic as a loop over signal tuples (docs/can.md). `source` holds the code.
    """

    def __init__(
        self, spec: MessageSpec, max_delta_counter: int = 1, timeout_cycles: float = 3.0
    ) -> None:
        if not spec.fast:
            raise ValueError(f"message {spec.name}: Motorola, float or multiplexed signals (CantoolsMessageCodec)")
        super().__init__(spec, max_delta_counter, timeout_cycles)
        self._names = frozenset(s.name for s in spec.signals) - self._owned
        self.payload = tuple(s.name for s in spec.signals if s.name not in self._owned)
        self.source = _encoder_source(spec, self._owned) + "\n" + _decoder_source(spec)
        p02 = spec.protection.standard_p02
        namespace: dict[str, object] = {
            "_codec": self,
            "_crc8h2f": calculate_crc8_h2f,
            "_did": tuple(b << (8 * (spec.dlc - 1)) for b in spec.data_id_list) if p02 else (),  # after the payload
            "_protect": e2e_p02_protect,
            "_prot": spec.protection.protect,  # any other protection: counter and CRC written in place
            "_mod": self.modulus,
            "_ids": spec.data_id_list,
            "_sat_enc": self._saturated_encode,
            "_sat_dec": self._saturated_decode,
            "_labels": {
                s.name: {k: v * s.scale + s.offset for k, v in s.choices.items()}
                for s in spec.signals
                if s.choices
            },
        }
        exec(compile(self.source, f"<codec {spec.name}>", "exec"), namespace)
        self._namespace = namespace
        self._encode = namespace["encode"]
        self.decode_values = namespace["decode"]
        self._generated: dict[tuple[str, tuple[str, ...]], Callable[..., object]] = {}
        # the per-frame fast path of the nodes: encode / decode_values with the payload signals
        # positional, in DBC order (self.payload); the same frames, counters and saturation counts
        self.pack = self.packer(self.payload)
        self.unpack = self.unpacker(self.payload)

    def packer(self, names: Sequence[str], *, jit: bool = False) -> Callable[..., bytes]:
        """pack(x0, ..., counter=None) -> frame, the signals `names` positional: the frame,
        counter and saturation counts of encode(dict(zip(names, xs)), counter), without the dict,
        the unknown-key check and e2e_p02_protect's bytearray (its CRC computed on the integer).

        jit: where hil.contract._packing applies, the frame of plain floats and ints in range
        comes from its compiled kernel (PlantFast 2.4 against 3.6 us alone on a slow minute,
        docs/can.md); any other value goes to the Python packer, which gives the same frames
        and counts. For one thread, as the codec's counter is."""
        pack = self._generate("pack", names, _packer_source)
        if not jit:
            return pack
        names = tuple(names)
        fn = self._generated.get(("jit", names))
        if fn is None:
            kernels, lay = _packing.kernel(), _packing.layout(self.spec, names)
            if kernels is None or lay is None:
                fn = pack
            else:
                namespace = {**self._namespace, "_slow": pack, "_kernel": kernels[len(names)], "_lay": lay,
                             "_plain": frozenset((float, int))}
                text = _jit_packer_source(self.spec, names)
                exec(compile(text, f"<codec {self.spec.name} jit pack>", "exec"), namespace)
                fn = namespace["pack"]
                self.source += "\n" + text
            self._generated[("jit", names)] = fn
        return fn

    def unpacker(self, names: Sequence[str]) -> Callable[[bytes], tuple]:
        """unpack(data) -> the values of the signals `names`, as decode_values(data) has them.
        A scaled signal of at most TABLE_BITS bits without a clamp is one look-up of its raw
        field in a table of its values (_raw_table), not a sign extension and a multiply."""
        return self._generate("unpack", names, functools.partial(_unpacker_source, tables=self._namespace))

    def _generate(self, kind: str, names: Sequence[str], source: Callable[..., str]) -> Callable[..., Any]:
        names = tuple(names)
        fn = self._generated.get((kind, names))
        if fn is None:
            known = self._names if kind == "pack" else self._names | self._owned
            unknown = [n for n in names if n not in known]
            if unknown or len(set(names)) != len(names):
                raise KeyError(f"message {self.spec.name}: cannot {kind} {', '.join(unknown or names)}")
            text = source(self.spec, names)
            exec(compile(text, f"<codec {self.spec.name} {kind}>", "exec"), self._namespace)
            fn = self._generated[(kind, names)] = self._namespace.pop(kind)
            self.source += "\n" + text
        return fn

    def _saturated_encode(self, name: str, x: float, lo: float, hi: float, default: float) -> float:
        counts = self.saturation.encode
        counts[name] = counts.get(name, 0) + 1
        if x > hi:
            return hi
        if x < lo:
            return lo
        return default  # NaN

    def _saturated_decode(self, name: str, x: int, lo: int, hi: int) -> int:
        counts = self.saturation.decode
        counts[name] = counts.get(name, 0) + 1
        return hi if x > hi else lo

    def encode(self, values: Mapping[str, float | int | str], counter: int | None = None) -> bytes:
        """Physical values -> protected frame. `counter` overrides the tx counter (fault
        injection, resync); the next frame continues from it."""
        c = self._next_counter if counter is None else counter % self.modulus
        data, used = self._encode(values, c)
        if used != len(values):
            self._reject_unknown(values)
        self.last_counter = c
        self._next_counter = (c + 1) % self.modulus
        return data

    def _reject_unknown(self, values: Mapping[str, object]) -> None:
        unknown = sorted(k for k in values if k not in self._names and k not in self._owned)
        if unknown:
            raise KeyError(f"message {self.spec.name} has no signal(s) {', '.join(unknown)}")

    def decode(self, data: bytes, now: float) -> tuple[dict[str, float | int], E2EStatus]:
        """Decode and E2E-check a frame of the right DLC received at `now` [s]."""
        return self.decode_values(data), self.receiver.check(data, now)

    def decode_columns(self, data: np.ndarray) -> list[np.ndarray]:
        """decode_values() of N frames at once, (N, dlc) uint8 in: one array per signal in DBC
        order (int64 for factor-1 signals, else float64), the same values (clamped to the raw
        range the decoder clamps to; saturation is not counted). The log decodes a chunk so."""
        n, width = data.shape
        words = np.zeros((n, 8 * ((width + 7) // 8)), dtype=np.uint8)
        words[:, :width] = data
        parts = words.view("<u8")  # little endian: bit b of the frame is bit b % 64 of word b // 64
        out = []
        for s in self.spec.signals:
            word, bit = divmod(s.start, 64)
            raw = parts[:, word] >> np.uint64(bit)
            if bit + s.length > 64:  # spans two words
                raw = raw | (parts[:, word + 1] << np.uint64(64 - bit))
            raw = (raw & np.uint64((1 << s.length) - 1)).astype(np.int64)
            if s.signed:
                sign = 1 << (s.length - 1)
                raw = (raw ^ sign) - sign
            lo, hi = s.raw_limits()
            if lo > s.raw_min or hi < s.raw_max:
                raw = np.clip(raw, lo, hi)
            out.append(raw if s.is_integer else (raw * s.scale + s.offset if s.offset else raw * s.scale))
        return out


def make_receiver(spec: MessageSpec, max_delta_counter: int = 1, timeout_cycles: float = 3.0) -> E2EReceiver:
    """The receiver state machine for a message's protection (P02 at its standard layout with the
    DataIDList directly; every other protection through its Protection)."""
    cycle_s = spec.cycle_ms / 1000.0 if spec.cycle_ms else None
    if spec.protection.standard_p02:
        return E2EReceiver(spec.data_id_list, max_delta_counter=max_delta_counter, cycle_s=cycle_s,
                           timeout_cycles=timeout_cycles)
    return E2EReceiver(b"", max_delta_counter=max_delta_counter, cycle_s=cycle_s, timeout_cycles=timeout_cycles,
                       protection=spec.protection)


class CantoolsMessageCodec(_CodecState):
    """MessageCodec's interface on cantools' codec: Motorola, float and multiplexed signals.

    The same rules as the generated codec: values clamped to [min|max] (counted in
    `saturation`), NaN -> the signal's default, the protection's counter and CRC written after
    encoding. A multiplexed message sent without its multiplexer's value takes the next of
    `mux_cycle` (the multiplexer values the map binds, in turn): one frame per cycle, each
    carrying its own signals. decode_values() returns only the signals of the frame's mux value.
    """

    def __init__(self, spec: MessageSpec, message: Any, max_delta_counter: int = 1,
                 timeout_cycles: float = 3.0) -> None:
        super().__init__(spec, max_delta_counter, timeout_cycles)
        self._msg = message
        self._signals = {x.name: x for x in spec.signals}
        self.payload = tuple(x.name for x in spec.signals if x.name not in self._owned)
        self._defaults = {x.name: x.to_raw(0.0) * x.scale + x.offset for x in spec.signals}
        mux = spec.multiplexer
        self._mux = mux.name if mux is not None else None
        ids = [b.mux for b in spec.bindings if b.mux is not None]
        self.mux_cycle = tuple(dict.fromkeys(ids)) or tuple(
            dict.fromkeys(i for x in spec.signals for i in x.multiplexer_ids))[:1]
        self._turn = 0
        self.source = f"# cantools codec of {spec.name}"
        self.pack = self.packer(self.payload)
        self.unpack = self.unpacker(self.payload)

    def packer(self, names: Sequence[str], *, jit: bool = False) -> Callable[..., bytes]:
        """MessageCodec.packer's interface on encode(); jit has no compiled path here."""
        names = tuple(names)
        unknown = [n for n in names if n not in self._signals or n in self._owned]
        if unknown:
            raise KeyError(f"message {self.spec.name}: cannot pack {', '.join(unknown)}")
        return lambda *xs, counter=None: self.encode(dict(zip(names, xs)), counter)

    def unpacker(self, names: Sequence[str]) -> Callable[[bytes], tuple]:
        names = tuple(names)
        unknown = [n for n in names if n not in self._signals]
        if unknown:
            raise KeyError(f"message {self.spec.name}: cannot unpack {', '.join(unknown)}")

        def unpack(data: bytes) -> tuple:
            d = self.decode_values(data)
            return tuple(d.get(n) for n in names)

        return unpack

    def encode(self, values: Mapping[str, float | int | str], counter: int | None = None) -> bytes:
        unknown = [k for k in values if k not in self._signals]
        if unknown:
            raise KeyError(f"message {self.spec.name} has no signal(s) {', '.join(sorted(unknown))}")
        full = dict(self._defaults)
        counts = self.saturation.encode
        for name, x in values.items():
            if name in self._owned:
                continue
            sig = self._signals[name]
            if type(x) is str:
                x = sig.choices[x] * sig.scale + sig.offset
            if not sig.minimum <= x <= sig.maximum:
                counts[name] = counts.get(name, 0) + 1
                x = sig.maximum if x > sig.maximum else sig.minimum if x < sig.minimum else self._defaults[name]
            full[name] = x
        if self._mux is not None and self._mux not in values and self.mux_cycle:
            full[self._mux] = self.mux_cycle[self._turn % len(self.mux_cycle)]
            self._turn += 1
        c = self._next_counter if counter is None else counter % self.modulus
        buf = bytearray(self._msg.encode(full, scaling=True, padding=False, strict=False))
        buf.extend(bytes(self.spec.dlc - len(buf)))
        self.spec.protection.protect(buf, c)
        self.last_counter = c
        self._next_counter = (c + 1) % self.modulus
        return bytes(buf)

    def decode_values(self, data: bytes) -> dict[str, float | int]:
        d = self._msg.decode(bytes(data), decode_choices=False, scaling=True)
        counts = self.saturation.decode
        for name, x in d.items():
            sig = self._signals[name]
            if not sig.minimum <= x <= sig.maximum:
                counts[name] = counts.get(name, 0) + 1
                d[name] = sig.maximum if x > sig.maximum else sig.minimum
        return d

    def decode(self, data: bytes, now: float) -> tuple[dict[str, float | int], E2EStatus]:
        return self.decode_values(data), self.receiver.check(data, now)


def make_codec(spec: MessageSpec, database: Any, max_delta_counter: int = 1,
               timeout_cycles: float = 3.0) -> MessageCodec | CantoolsMessageCodec:
    """The generated codec where it applies (MessageSpec.fast), cantools' elsewhere."""
    if spec.fast:
        return MessageCodec(spec, max_delta_counter, timeout_cycles)
    return CantoolsMessageCodec(spec, database.get_message_by_name(spec.name), max_delta_counter, timeout_cycles)


def _encoder_source(spec: MessageSpec, owned: frozenset[str]) -> str:
    """encode(values, counter) -> (frame, number of payload keys used)."""
    p02 = spec.protection.standard_p02
    lines = ["def encode(values, counter):", "    raw = counter << 8" if p02 else "    raw = 0", "    used = 0"]
    for s in spec.signals:
        if s.name in owned:
            continue
        mask = (1 << s.length) - 1
        default_raw = s.to_raw(0.0)
        lines.append(f"    x = values.get({s.name!r})")
        if default_raw:
            lines += ["    if x is None:", f"        raw |= {(default_raw & mask) << s.start}"]
        lines += ["    if x is not None:", "        used += 1"]
        lines += _signal_encode_lines(s, "x", "        ")
    lines += [
        f"    buf = bytearray(raw.to_bytes({spec.dlc}, 'little'))",
        "    _protect(buf, _ids, increment_counter=False)" if p02 else "    _prot(buf, counter)",
        "    return bytes(buf), used",
    ]
    return "\n".join(lines) + "\n"


def _decoder_source(spec: MessageSpec) -> str:
    """decode(data) -> {signal: physical value}; data must have the message's DLC."""
    pre = ["def decode(data):", "    v = int.from_bytes(data, 'little')"]
    items = []
    for i, s in enumerate(spec.signals):
        r = f"((v >> {s.start}) & {(1 << s.length) - 1})"
        if s.signed:
            sign = 1 << (s.length - 1)
            r = f"(({r} ^ {sign}) - {sign})"  # branch-free two's complement sign extension
        lo, hi = s.raw_limits()
        if lo > s.raw_min or hi < s.raw_max:
            # Clamp in raw space, only where the raw range exceeds [min|max] (BrakeDuty 251..255).
            pre += [
                f"    r{i} = {r}",
                f"    if not {lo} <= r{i} <= {hi}:",
                f"        r{i} = _sat_dec({s.name!r}, r{i}, {lo}, {hi})",
            ]
            r = f"r{i}"
        if not s.is_integer:
            r = f"{r} * {s.scale!r}" + (f" + {s.offset!r}" if s.offset else "")
        items.append(f"        {s.name!r}: {r},")
    return "\n".join([*pre, "    return {", *items, "    }"]) + "\n"


def _signal_encode_lines(s: SignalSpec, x: str, indent: str) -> list[str]:
    """Clamp and pack one signal value held in variable `x` (as _encoder_source does)."""
    mask = (1 << s.length) - 1
    default_phys = s.to_raw(0.0) * s.scale + s.offset
    conv = f"{x} / {s.scale!r}" if s.offset == 0 else f"({x} - {s.offset!r}) / {s.scale!r}"
    if s.is_integer:
        conv = x
    lines = []
    if s.choices:
        lines += [f"{indent}if type({x}) is str:", f"{indent}    {x} = _labels[{s.name!r}][{x}]"]
    return lines + [
        f"{indent}if not {s.minimum!r} <= {x} <= {s.maximum!r}:",
        f"{indent}    {x} = _sat_enc({s.name!r}, {x}, {s.minimum!r}, {s.maximum!r}, {default_phys!r})",
        f"{indent}raw |= (round({conv}) & {mask}) << {s.start}",
    ]


def _packer_source(spec: MessageSpec, names: tuple[str, ...]) -> str:
    """pack(x0, x1, ..., counter=None) -> frame: encode() with the signals `names` positional (any
    payload signal not named is missing, as a key left out of encode's dict), counter included."""
    args = [f"x{i}" for i in range(len(names))]
    p02 = spec.protection.standard_p02
    lines = [f"def pack({', '.join(args + ['counter=None'])}):",
             "    c = _codec._next_counter if counter is None else counter % _mod",
             "    raw = c << 8" if p02 else "    raw = 0"]
    for s in spec.signals:  # DBC order, as encode (saturation counts in the same order)
        if s.name in names:
            lines += _signal_encode_lines(s, args[names.index(s.name)], "    ")
        elif s.name not in spec.owned:
            default_raw = s.to_raw(0.0)
            if default_raw:
                lines.append(f"    raw |= {(default_raw & ((1 << s.length) - 1)) << s.start}")
    lines += ["    _codec.last_counter = c", "    _codec._next_counter = (c + 1) % _mod"]
    if p02:
        # E2E Profile 2 CRC as e2e_p02_protect computes it (CRC8H2F over bytes 1..DLC-1, then
        # DataIDList[counter]), on one little-endian integer: no bytearray, no keyword call
        lines += [f"    crc = _crc8h2f(((raw >> 8) | _did[c]).to_bytes({spec.dlc}, 'little'))",
                  f"    return (raw | crc).to_bytes({spec.dlc}, 'little')"]
    else:
        lines += [f"    buf = bytearray(raw.to_bytes({spec.dlc}, 'little'))", "    _prot(buf, c)",
                  "    return bytes(buf)"]
    return "\n".join(lines) + "\n"


def _jit_packer_source(spec: MessageSpec, names: tuple[str, ...]) -> str:
    """pack(x0, x1, ..., counter=None) -> frame through the compiled kernel (hil.contract._packing)
    when every value is a plain float or int and in range; otherwise _slow, the Python packer,
    with the same counter."""
    args = ", ".join(f"x{i}" for i in range(len(names)))
    plain = " and ".join(f"type(x{i}) in _plain" for i in range(len(names)))
    return "\n".join([
        f"def pack({args}, counter=None):",
        "    c = _codec._next_counter if counter is None else counter % _mod",
        f"    if {plain}:",
        "        try:",
        f"            r, bad = _kernel(({args},), _lay, c)",
        "        except (OverflowError, TypeError):  # an int beyond any float: the Python packer saturates it",
        f"            return _slow({args}, counter=c)",
        "        if not bad:",
        "            _codec.last_counter = c",
        "            _codec._next_counter = (c + 1) % _mod",
        f"            return r.to_bytes({spec.dlc}, 'little')",
        f"    return _slow({args}, counter=c)  # a value out of range or not a number: the Python packer counts it",
    ]) + "\n"


TABLE_BITS = 12  # a table of 4096 values (~130 kB), shared by every signal of the same field and scale


@functools.lru_cache(maxsize=None)
def _raw_table(expr: str, length: int) -> tuple:
    """The value of `expr` (Python text of the raw field r) for each r of a `length`-bit field,
    computed by that same text: a look-up gives what the expression gives, bit for bit."""
    f = eval(f"lambda r: {expr}")  # noqa: S307 - our own text
    return tuple(f(r) for r in range(1 << length))


def _unpacker_source(spec: MessageSpec, names: tuple[str, ...], tables: dict | None = None) -> str:
    """unpack(data) -> tuple of the signals `names`: decode() without the dict (the clamps of the
    signals left out are still evaluated, so the saturation counts match decode's). tables: the
    namespace the text runs in, where it finds the look-up tables it names (_ut<i>); None: none used."""
    lines = ["def unpack(data):", "    v = int.from_bytes(data, 'little')"]
    value = {}
    for i, s in enumerate(spec.signals):
        field = f"((v >> {s.start}) & {(1 << s.length) - 1})"
        r = field
        if s.signed:
            sign = 1 << (s.length - 1)
            r = f"(({r} ^ {sign}) - {sign})"
        lo, hi = s.raw_limits()
        clamped = lo > s.raw_min or hi < s.raw_max
        if clamped:
            lines += [
                f"    r{i} = {r}",
                f"    if not {lo} <= r{i} <= {hi}:",
                f"        r{i} = _sat_dec({s.name!r}, r{i}, {lo}, {hi})",
            ]
            r = f"r{i}"
        if not s.is_integer:
            r = f"{r} * {s.scale!r}" + (f" + {s.offset!r}" if s.offset else "")
            if tables is not None and not clamped and s.length <= TABLE_BITS and s.name in names:
                tables[f"_ut{i}"] = _raw_table(r.replace(field, "r"), s.length)
                r = f"_ut{i}[{field}]"
        value[s.name] = r
    return "\n".join([*lines, "    return (", *(f"        {value[n]}," for n in names), "    )"]) + "\n"


class TxFrame(can.Message):
    """A can.Message a node reuses for every send of one frame ID (data always `bytes`).

    python-can's VirtualBus deep-copies each frame it sends; can.Message.__deepcopy__ passes
    12 keywords and deep-copies data and channel. This one builds the same copy (every field,
    data and channel copied where they are mutable) on a bare can.Message, field by field:
    1.5 against 1.95 us a copy built with can.Message(...) and positional arguments, which was
    itself ~1 us under python-can's own. Other interfaces just read the fields.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict | None) -> can.Message:
        if memo is not None:
            # copy.deepcopy keeps the original alive in memo[id(memo)], a list it creates on
            # the first copy through a caught KeyError; having the list spares that exception
            memo.setdefault(id(memo), [])
        data, channel = self.data, self.channel
        if type(data) is not bytes:
            data = copy.deepcopy(data, memo)
        if channel is not None and type(channel) is not str:
            channel = copy.deepcopy(channel, memo)
        if not _MESSAGE_SLOTS:
            return can.Message(timestamp=self.timestamp, arbitration_id=self.arbitration_id,
                               is_extended_id=self.is_extended_id, is_remote_frame=self.is_remote_frame,
                               is_error_frame=self.is_error_frame, channel=channel, dlc=self.dlc,
                               data=data, is_fd=self.is_fd, is_rx=self.is_rx,
                               bitrate_switch=self.bitrate_switch,
                               error_state_indicator=self.error_state_indicator)
        # the fields set one by one on a bare can.Message: what its __init__ stores for these
        # values (already a Message's, data as a bytearray), without its argument handling
        m = _new_message(can.Message)
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = self.is_extended_id
        m.is_remote_frame = self.is_remote_frame
        m.is_error_frame = self.is_error_frame
        m.channel = channel
        m.dlc = self.dlc
        m.data = bytearray(data)  # as can.Message stores any data it is given
        m.is_fd = self.is_fd
        m.is_rx = self.is_rx
        m.bitrate_switch = self.bitrate_switch
        m.error_state_indicator = self.error_state_indicator
        return m


# can.Message's fields, all of which TxFrame.__deepcopy__ sets (else it calls can.Message())
_MESSAGE_SLOTS = set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == {
    "timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
    "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator"}
_new_message = can.Message.__new__


def tx_frame(frame_id: int, dlc: int, extended: bool = False, fd: bool = False) -> TxFrame:
    """A reusable frame of `dlc` zero bytes (a node assigns .data before each send); CAN FD
    frames with bit-rate switching."""
    msg = TxFrame(arbitration_id=frame_id, is_extended_id=extended, dlc=dlc, is_fd=fd, bitrate_switch=fd)
    msg.data = bytes(dlc)  # bytes, not the bytearray can.Message makes: copied for free
    return msg


def spec_frame(spec: MessageSpec) -> TxFrame:
    """The reusable frame of a message (its ID, extended or not, classic or FD)."""
    return tx_frame(spec.frame_id, spec.dlc, spec.is_extended, spec.is_fd)


class Codec:
    """All messages of a contract for one node: encode by name, decode by frame ID.

    One Codec per participant (plant, ECU model, harness sniffer): it owns that node's tx
    counters and rx E2E state. `node` ("plant", "ecu", "harness" or None) only selects which
    receivers `poll_timeouts` watches: those of the messages it does not send.
    """

    def __init__(
        self,
        contract: Contract,
        node: str | None = None,
        max_delta_counter: int = 1,
        timeout_cycles: float = 3.0,
    ) -> None:
        side_of = {v: k for k, v in contract.node_names.items()}
        node = side_of.get(node, node)  # a DBC node name (PLANT) for its side (plant)
        if node is not None and node not in SIDES:
            raise ValueError(f"unknown node {node!r}: one of {', '.join(SIDES)}")
        self.contract = contract
        self.node = node
        self.messages: dict[str, MessageCodec | CantoolsMessageCodec] = {
            m.name: make_codec(m, contract.database, max_delta_counter, timeout_cycles) for m in contract.messages
        }
        self._by_id: dict[int, MessageCodec | CantoolsMessageCodec] = {
            c.spec.key: c for c in self.messages.values()}
        self._watched = tuple(c for c in self.messages.values() if node is None or c.spec.side != node)
        self.frame_errors: dict[FrameStatus, int] = {
            FrameStatus.UNKNOWN_ID: 0,
            FrameStatus.BAD_DLC: 0,
        }

    def encode(
        self, name: str, values: Mapping[str, float | int | str], counter: int | None = None
    ) -> bytes:
        return self.messages[name].encode(values, counter)

    def frame_id(self, name: str) -> int:
        return self.messages[name].spec.frame_id

    def last_counter(self, name: str) -> int:
        """E2E counter used by the last encode of `name` (-1 before the first)."""
        return self.messages[name].last_counter

    def receiver(self, name: str) -> E2EReceiver:
        return self.messages[name].receiver

    def check_frame(self, frame_id: int, dlc: int, is_extended: bool = False) -> FrameStatus:
        """Frame-level check before decoding; never raises."""
        codec = self._by_id.get(frame_id | EXTENDED_KEY if is_extended else frame_id)
        if codec is None:
            return FrameStatus.UNKNOWN_ID
        return FrameStatus.OK if dlc == codec.spec.dlc else FrameStatus.BAD_DLC

    def decode(
        self,
        frame_id: int,
        data: bytes,
        now: float | None = None,
        is_extended: bool = False,
    ) -> tuple[str | None, dict[str, float | int], E2EStatus | FrameStatus]:
        """(name, values, status). Unknown ID -> (None, {}, UNKNOWN_ID); wrong DLC ->
        (name, {}, BAD_DLC); else the E2E status (values are decoded even on an E2E error,
        for logging: use them only if status.valid). `now` defaults to time.monotonic();
        use one clock per Codec (simulated time in lockstep)."""
        codec = self._by_id.get(frame_id | EXTENDED_KEY if is_extended else frame_id)
        if codec is None:
            self.frame_errors[FrameStatus.UNKNOWN_ID] += 1
            return None, {}, FrameStatus.UNKNOWN_ID
        if len(data) != codec.spec.dlc:
            self.frame_errors[FrameStatus.BAD_DLC] += 1
            return codec.spec.name, {}, FrameStatus.BAD_DLC
        values, status = codec.decode(data, time.monotonic() if now is None else now)
        return codec.spec.name, values, status

    def poll_timeouts(self, now: float) -> list[str]:
        """Names of watched cyclic messages currently in NONEWDATA."""
        return [c.spec.name for c in self._watched if c.receiver.poll_timeout(now)]

    def e2e_errors(self) -> int:
        """E2E errors of the watched receivers (hil.contract.e2e_error_count); frame errors are
        in `frame_errors`."""
        return e2e_error_count(c.receiver.counts for c in self._watched)


# ---------------------------------------------------------------------------- schedule


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case classic CAN frame length incl. stuffing and IFS (can-utils canframelen):
    55 + 10 n bits with an 11-bit ID, 80 + 10 n with a 29-bit one."""
    return (80 if extended else 55) + 10 * dlc


def fd_frame_bits(dlc: int, extended: bool = False) -> tuple[int, int]:
    """Worst-case CAN FD frame length (ISO 11898-1:2015) as (bits at the nominal bit rate, bits
    at the data bit rate): SOF to BRS with its stuff bits, then ACK, EOF and IFS at the nominal
    rate; ESI, DLC and data with worst-case stuffing, the stuff count, the CRC (17 bits up to 16
    bytes, 21 above) with its fixed stuff bits and the CRC delimiter at the data rate."""
    head = 36 if extended else 17
    nominal = head + (head - 1) // 4 + 12
    data = 5 + 8 * dlc
    crc = 4 + (17 if dlc <= 16 else 21)
    return nominal, data + data // 4 + crc + -(-crc // 4) + 1


def frame_time_us(spec: MessageSpec, bitrate: int, data_bitrate: int) -> float:
    """A message's worst-case time on the wire: classic at `bitrate`, CAN FD with its data phase
    at `data_bitrate` (bit-rate switching)."""
    if not spec.is_fd:
        return frame_bits(spec.dlc, spec.is_extended) * 1e6 / bitrate
    nominal, data = fd_frame_bits(spec.dlc, spec.is_extended)
    return nominal * 1e6 / bitrate + data * 1e6 / data_bitrate


@dataclass(frozen=True)
class ScheduleRow:
    message: str
    frame_id: int
    sender: str
    receivers: tuple[str, ...]
    dlc: int
    cycle_ms: int  # 0 = event, not part of the cyclic load
    offset_ms: int
    bits_per_frame: int  # CAN FD: nominal + data-phase bits
    load_percent: float
    is_extended: bool = False
    is_fd: bool = False
    wire_us: float = 0.0  # the frame's time on the wire


def _rates(contract: Contract, bitrate: int, data_bitrate: int | None) -> int:
    """The data bit rate of CAN FD frames: given, else the DBC's BaudrateCANFD, else `bitrate`."""
    if bitrate <= 0:
        raise ValueError(f"bitrate must be positive, got {bitrate}")
    data = data_bitrate if data_bitrate is not None else contract.data_bitrate or bitrate
    if data <= 0:
        raise ValueError(f"data bitrate must be positive, got {data}")
    return data


def schedule(contract: Contract, bitrate: int = DEFAULT_BITRATE, data_bitrate: int | None = None) -> list[ScheduleRow]:
    """One row per message in priority order (lowest ID first; an 11-bit ID before the 29-bit
    ones it beats in arbitration)."""
    data = _rates(contract, bitrate, data_bitrate)
    rows = []
    for m in sorted(contract.messages, key=lambda m: (m.frame_id << 18 if not m.is_extended else m.frame_id,
                                                      m.is_extended)):
        wire = frame_time_us(m, bitrate, data)
        if m.is_fd:
            bits = sum(fd_frame_bits(m.dlc, m.is_extended))
            load = 100.0 * wire / (m.cycle_ms * 1000.0) if m.cycle_ms > 0 else 0.0
        else:
            bits = frame_bits(m.dlc, m.is_extended)
            load = 100.0 * bits * 1000.0 / m.cycle_ms / bitrate if m.cycle_ms > 0 else 0.0
        rows.append(
            ScheduleRow(
                m.name, m.frame_id, m.sender, m.receivers, m.dlc,
                m.cycle_ms, m.offset_ms, bits, load, m.is_extended, m.is_fd, wire,
            )
        )
    return rows


def bus_load(contract: Contract, bitrate: int = DEFAULT_BITRATE, data_bitrate: int | None = None) -> float:
    """Worst-case load of the cyclic schedule in percent of the time on the wire."""
    return sum(r.load_percent for r in schedule(contract, bitrate, data_bitrate))


@dataclass(frozen=True)
class BusiestTick:
    tick: int  # first tick index (ms) with the most bits in the hyperperiod
    bits: int
    wire_us: float  # time on the wire at the given bitrate
    messages: tuple[str, ...]


def busiest_tick(contract: Contract, bitrate: int = DEFAULT_BITRATE, data_bitrate: int | None = None) -> BusiestTick:
    """The 1 ms tick carrying the most cyclic frames (the longest time on the wire). The average
    load hides bursts: with all offsets 0, tick 0 would carry every message (1.33 ms of wire time
    at 500 kbit/s)."""
    data = _rates(contract, bitrate, data_bitrate)
    cyclic = [m for m in contract.messages if m.cycle_ms > 0]
    if not cyclic:
        return BusiestTick(0, 0, 0.0, ())
    fd = any(m.is_fd for m in cyclic)
    hyper = math.lcm(*(m.cycle_ms for m in cyclic))
    best = BusiestTick(0, -1, -1.0, ())
    for k in range(hyper):
        sent = [m for m in cyclic if k % m.cycle_ms == m.offset_ms]
        bits = sum(sum(fd_frame_bits(m.dlc, m.is_extended)) if m.is_fd else frame_bits(m.dlc, m.is_extended)
                   for m in sent)
        wire = sum(frame_time_us(m, bitrate, data) for m in sent) if fd else bits * 1e6 / bitrate
        if wire > best.wire_us:
            best = BusiestTick(k, bits, wire, tuple(m.name for m in sent))
    return best


def format_schedule(contract: Contract, bitrate: int = DEFAULT_BITRATE, data_bitrate: int | None = None) -> str:
    data = _rates(contract, bitrate, data_bitrate)
    rows = schedule(contract, bitrate, data)
    names = max([15, *(len(r.message) for r in rows)])
    ids = [f"0x{r.frame_id:08X}" if r.is_extended else f"0x{r.frame_id:03X}" for r in rows]
    width = max([5, *(len(i) for i in ids)])
    header = (
        f"{'message':<{names}} {'id':>{width}}  {'sender':<7} {'receivers':<12} {'dlc':>3} {'cycle':>7} "
        f"{'offset':>6} {'bits':>4} {'load %':>7}"
    )
    lines = [f"CAN schedule of {contract.path} at {bitrate} bit/s", header, "-" * len(header)]
    for r, i in zip(rows, ids):
        cycle = f"{r.cycle_ms} ms" if r.cycle_ms else "event"
        fd = f"  CAN FD, data phase at {data} bit/s: {r.wire_us:.0f} us" if r.is_fd else ""
        lines.append(
            f"{r.message:<{names}} {i:>{width}}  {r.sender:<7} {','.join(r.receivers):<12} "
            f"{r.dlc:>3} {cycle:>7} {r.offset_ms:>6} {r.bits_per_frame:>4} {r.load_percent:>7.2f}{fd}"
        )
    total = sum(r.load_percent for r in rows)
    verdict = "OK" if total <= LOAD_LIMIT_PERCENT else "TOO HIGH"
    lines.append("-" * len(header))
    lines.append(
        f"worst-case cyclic bus load: {total:.2f} % (limit {LOAD_LIMIT_PERCENT:.0f} %): {verdict}"
    )
    tick = busiest_tick(contract, bitrate, data)
    fits = "fits the 1 ms tick" if tick.wire_us <= 1000.0 else "EXCEEDS the 1 ms tick"
    lines.append(
        f"busiest 1 ms tick: k = {tick.tick}, {tick.bits} bits = {tick.wire_us:.0f} us on the wire "
        f"({' + '.join(tick.messages)}): {fits}"
    )
    return "\n".join(lines)


# ---------------------------------------------------------------------------- benchmark


def _sample_values(spec: MessageSpec) -> dict[str, float]:
    """Mid-range physical values (never zero, so every branch does real work)."""
    return {
        s.name: s.minimum + (s.maximum - s.minimum) * 0.37
        for s in spec.signals
        if s.name not in spec.owned
    }


def benchmark(contract: Contract, n: int = 20000) -> dict[str, dict[str, float]]:
    """Per-frame times in microseconds (best of 5 runs of n) through the public Codec API,
    with cantools + autosar-e2e doing the same job as the baseline."""
    tx = Codec(contract)
    rx = Codec(contract)
    result = {}
    for spec in contract.messages:
        values = _sample_values(spec)
        frames = [tx.encode(spec.name, values) for _ in range(16)]
        msg = contract.database.get_message_by_frame_id(spec.frame_id)
        full = {**values, **dict.fromkeys(spec.owned, 0)}
        raw = {s.name: s.to_raw(full[s.name]) for s in spec.signals}
        ids = spec.data_id_list

        def cantools_strict() -> None:
            buf = bytearray(msg.encode(full))
            e2e_p02_protect(buf, ids, increment_counter=True)

        def cantools_raw() -> None:
            buf = bytearray(msg.encode(raw, scaling=False, strict=False))
            e2e_p02_protect(buf, ids, increment_counter=True)

        def cantools_decode() -> None:
            msg.decode(frames[0], decode_choices=False)
            e2e_p02_check(frames[0], ids, length=0)

        mc = tx.messages[spec.name]
        xs = [values[name] for name in mc.payload]
        pack, pack_jit = mc.packer(mc.payload), mc.packer(mc.payload, jit=True)
        jobs = {
            "encode": lambda: tx.encode(spec.name, values),
            "decode": lambda: rx.decode(spec.frame_id, frames[0], 0.0),
            "pack": lambda: pack(*xs),
            "pack_jit": lambda: pack_jit(*xs),
            "cantools_encode": cantools_strict,
            "cantools_encode_raw": cantools_raw,
            "cantools_decode": cantools_decode,
        }
        row = {}
        for key, job in jobs.items():
            row[key] = min(timeit.repeat(job, number=n, repeat=5)) / n * 1e6
        result[spec.name] = row
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.contract._dbc", description=__doc__.splitlines()[0])
    parser.add_argument("--dbc", default=None, help="DBC file (default: the packaged contract)")
    parser.add_argument("--bench", action="store_true", help="measure per-frame codec time")
    args = parser.parse_args(argv)
    if not args.bench:  # the schedule and its verdict are `hil dbc` (hil.cli._dbc)
        parser.error("the schedule is `hil dbc`; this module only measures the codec: --bench")
    try:
        contract = load_contract(args.dbc)
    except ContractError as exc:
        print(f"hil dbc: {exc}", file=sys.stderr)
        return 2
    print("microseconds per frame, E2E included (best of 5 x 20000); pack: the positional packer the "
          "nodes use, jit: compiled (hil.contract._packing)")
    print(
        f"{'message':<15} {'encode':>7} {'decode':>7} {'pack':>7} {'jit':>7} | "
        f"cantools: {'encode':>7} {'raw enc':>7} {'decode':>7}"
    )
    for name, t in benchmark(contract).items():
        print(
            f"{name:<15} {t['encode']:>7.2f} {t['decode']:>7.2f} {t['pack']:>7.2f} {t['pack_jit']:>7.2f} |           "
            f"{t['cantools_encode']:>7.2f} {t['cantools_encode_raw']:>7.2f} "
            f"{t['cantools_decode']:>7.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
