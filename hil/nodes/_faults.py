"""Faults a plant node injects: on frames it sends or receives (drop, delay, duplicate, corrupt)
and on its sensors (offset, stuck). Plain data; the node arms them (hil.nodes._plant)."""

from __future__ import annotations

from dataclasses import dataclass, field

from hil.errors import NodeError
from plant_rt.sensors import S_DELTA_DEG, S_ID, S_IQ, S_OMEGA, S_UDC, S_V_KMH

FAULT_ACTIONS = ("drop", "delay", "duplicate", "corrupt")
SENSOR_INDEX = {"u_dc": S_UDC, "i_q": S_IQ, "i_d": S_ID, "omega_m": S_OMEGA,
                "delta_deg": S_DELTA_DEG, "v_kmh": S_V_KMH}


@dataclass(frozen=True)
class FrameFault:
    """Act on frames of one message, as the plant sends ("tx") or receives ("rx") them.

    Applies to frames in ticks start <= k < stop (stop None: for ever), at most `count` frames
    (None: all of them). drop: the frame vanishes; delay: it is held `periods` ticks and then
    sent / processed ahead of that tick's own frames; duplicate: it goes twice; corrupt: byte
    `byte` (negative counts from the end) is XORed with `mask`, which breaks the CRC.
    An rx frame still crossed the bus: it is counted in frames_rx and seen by frame_hook
    before the fault acts; a tx fault acts before the bus, so the log shows what was sent.
    """

    action: str
    message: str
    direction: str = "rx"
    start: int = 0
    stop: int | None = None
    count: int | None = None
    periods: int = 1
    byte: int = -1
    mask: int = 0x01

    def __post_init__(self) -> None:
        if self.action not in FAULT_ACTIONS:
            raise NodeError(f"fault action must be one of {', '.join(FAULT_ACTIONS)}, got {self.action!r}")
        if self.direction not in ("rx", "tx"):
            raise NodeError(f"fault direction must be 'rx' or 'tx', got {self.direction!r}")
        if self.action == "delay" and self.periods < 1:
            raise NodeError(f"delay needs periods >= 1, got {self.periods}")
        if self.action == "corrupt" and not 0 < self.mask <= 0xFF:
            raise NodeError(f"corrupt mask must be 1..255, got {self.mask}")
        if self.count is not None and self.count < 1:
            raise NodeError(f"count must be >= 1 or None, got {self.count}")


@dataclass(frozen=True)
class SensorFault:
    """Offset and/or stuck value on one sensor channel (plant_rt.sensors), ticks start..stop-1.
    Units of the channel: V, A, rad/s (mechanical), deg, km/h."""

    sensor: str
    start: int = 0
    stop: int | None = None
    offset: float = 0.0
    stuck: float | None = None

    def __post_init__(self) -> None:
        if self.sensor not in SENSOR_INDEX:
            raise NodeError(f"unknown sensor {self.sensor!r}; known: {', '.join(SENSOR_INDEX)}")


@dataclass
class FaultSet:
    """What a run injects. Empty (the default) costs the node one `is None` test per frame."""

    frames: list[FrameFault] = field(default_factory=list)
    sensors: list[SensorFault] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.frames or self.sensors)


class ArmedFault:
    """A FrameFault with its remaining budget and the frames it acted on (the FaultSet itself
    stays immutable and reusable)."""

    __slots__ = ("f", "left", "acted")

    def __init__(self, f: FrameFault) -> None:
        self.f = f
        self.left = f.count
        self.acted = 0

    def hits(self, k: int) -> bool:
        f = self.f
        if k < f.start or (f.stop is not None and k >= f.stop) or self.left == 0:
            return False
        if self.left is not None:
            self.left -= 1
        self.acted += 1
        return True


def corrupt(data: bytes, f: FrameFault) -> bytes:
    buf = bytearray(data)
    buf[f.byte if -len(buf) <= f.byte < len(buf) else -1] ^= f.mask
    return bytes(buf)
