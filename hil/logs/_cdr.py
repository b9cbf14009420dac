"""Fixed-layout ROS 2 messages (schema encoding "ros2msg", message encoding "cdr"), encoded and
decoded a batch at a time with numpy.

A Layout is a flat struct: a builtin_interfaces/Time `timestamp` (the instant in UTC, which
Foxglove and Lichtblick plot against), then numbers, bools and fixed uint8 arrays. Such a
message has one size, so N of them are one numpy structured array: encoding a batch costs a few
numpy calls however many messages it holds, which is what lets the run log keep up with the loop
(docs/logs.md). The byte layout is XCDR1 little endian (the encapsulation header 00 01 00 00, then
each primitive aligned to its size, counted from after the header), the layout ROS 2 and
Foxglove's CDR readers expect; fields are ordered widest first, so no padding is ever needed but
after the Time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

CDR_HEADER = b"\x00\x01\x00\x00"  # CDR_LE: XCDR1, little endian
TIME_MSG = "builtin_interfaces/Time"
TIME_DEF = "int32 sec\nuint32 nanosec"
_SEPARATOR = "=" * 80

# ros2msg primitive -> numpy type (little endian)
PRIMITIVES: Mapping[str, str] = {
    "float64": "<f8", "int64": "<i8", "uint64": "<u8",
    "float32": "<f4", "int32": "<i4", "uint32": "<u4",
    "int16": "<i2", "uint16": "<u2",
    "int8": "i1", "uint8": "u1", "bool": "?", "byte": "u1",
}


@dataclass(frozen=True)
class Field:
    name: str
    type: str  # a key of PRIMITIVES
    count: int = 0  # > 0: a fixed array type[count] (uint8 data of a frame)
    comment: str = ""

    @property
    def size(self) -> int:
        return np.dtype(PRIMITIVES[self.type]).itemsize


class Layout:
    """A flat message: `timestamp` (Time) then `fields`, reordered widest first."""

    def __init__(self, name: str, fields: Sequence[Field], description: str = "") -> None:
        names = [f.name for f in fields]
        if len(set(names)) != len(names) or "timestamp" in names:
            raise ValueError(f"{name}: field names must be unique and not 'timestamp'")
        for f in fields:
            if f.type not in PRIMITIVES:
                raise ValueError(f"{name}.{f.name}: type {f.type!r} is not a ros2msg primitive")
        self.name = name
        self.description = description
        # stable sort by width: 8-byte fields sit at offset 8, 16 ...; arrays of bytes last
        self.fields = tuple(sorted(fields, key=lambda f: (-(f.size if not f.count else 1))))
        spec: dict[str, list] = {"names": ["_cdr", "sec", "nanosec"], "formats": ["V4", "<i4", "<u4"],
                                 "offsets": [0, 4, 8]}
        off = 12  # 4-byte header + 8-byte Time; the next field is 8-aligned in the CDR body
        for f in self.fields:
            spec["names"].append(f.name)
            spec["formats"].append((PRIMITIVES[f.type], (f.count,)) if f.count else PRIMITIVES[f.type])
            spec["offsets"].append(off)
            off += f.size * (f.count or 1)
        spec["itemsize"] = off
        self.dtype = np.dtype(spec)
        self.size = off
        self.keys = tuple(f.name for f in self.fields)
        self._arrays = {f.name: f.count for f in self.fields if f.count}
        self._integers = {f.name for f in self.fields if not f.count and np.dtype(PRIMITIVES[f.type]).kind in "iu"}
        self._views: dict[tuple[int, int], np.dtype] = {}  # view()'s dtypes by (offset, record size)

    @property
    def text(self) -> str:
        """The ros2msg schema text, with the Time definition it depends on."""
        head = [f"# {line}" for line in self.description.splitlines()]
        lines = [*head, f"{TIME_MSG} timestamp  # UTC: the run's start + its clock"]
        for f in self.fields:
            t = f"{f.type}[{f.count}]" if f.count else f.type
            lines.append(f"{t} {f.name}" + (f"  # {f.comment}" if f.comment else ""))
        return "\n".join(lines) + f"\n{_SEPARATOR}\nMSG: {TIME_MSG}\n{TIME_DEF}\n"

    def encode(self, log_time_ns: np.ndarray, columns: Mapping[str, object]) -> np.ndarray:
        """N messages as a structured array (one message per row, `.tobytes()` their bytes).
        columns: field -> N values (missing fields are 0)."""
        n = len(log_time_ns)
        out = np.zeros(n, dtype=self.dtype)
        out["_cdr"] = np.frombuffer(CDR_HEADER, dtype="V4")[0]
        sec, nsec = np.divmod(np.asarray(log_time_ns, dtype=np.int64), 1_000_000_000)
        out["sec"] = sec
        out["nanosec"] = nsec
        for key, values in columns.items():
            count = self._arrays.get(key)
            if count and len(values) and isinstance(values[0], (bytes, bytearray)):
                # byte strings of up to `count` bytes, zero-padded
                values = np.frombuffer(b"".join(bytes(v).ljust(count, b"\0") for v in values),
                                       dtype=np.uint8).reshape(n, count)
            elif key in self._integers:
                arr = np.asarray(values)
                if arr.dtype.kind in "fO":  # NaN or None where a value was not carried: 0
                    arr = np.nan_to_num(np.asarray(arr, dtype=np.float64), nan=0.0)
                values = arr
            out[key] = values
        return out

    def decode(self, payloads: np.ndarray) -> dict[str, np.ndarray]:
        """(N, size) uint8 rows -> field -> N values (copies, in the field's numpy type)."""
        rows = np.ascontiguousarray(payloads).view(self.dtype).reshape(-1)
        out = {f.name: rows[f.name].copy() for f in self.fields}
        out["timestamp_ns"] = rows["sec"].astype(np.int64) * 1_000_000_000 + rows["nanosec"]
        return out

    def view(self, records: np.ndarray, offset: int) -> dict[str, np.ndarray]:
        """decode() without the copies: each field a view into `records`, C-contiguous (N, record
        size) uint8 rows with the payload at `offset`, so nothing is copied that is not used (a
        frame's data bytes) and the fields live as long as the rows do. No timestamp_ns: a
        message record carries its log time ahead of the payload."""
        key = (offset, records.shape[1])
        dtype = self._views.get(key)
        if dtype is None:  # built once per record size: a dtype costs more than a block's view
            fields = self.dtype.fields
            dtype = self._views[key] = np.dtype({
                "names": list(fields), "formats": [fields[k][0] for k in fields],
                "offsets": [fields[k][1] + offset for k in fields], "itemsize": records.shape[1]})
        rows = records.view(dtype).reshape(-1)
        return {f.name: rows[f.name] for f in self.fields}


def parse_layout(name: str, text: str) -> Layout | None:
    """The Layout of a ros2msg schema text written by Layout.text, or None if the text is
    anything else (a nested type, a string, a sequence: not a layout of ours)."""
    body = text.split(_SEPARATOR, 1)[0]
    fields: list[Field] = []
    seen_time = False
    for raw in body.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2 or "=" in line:
            return None
        typ, fname = parts
        if typ == TIME_MSG and fname == "timestamp" and not seen_time:
            seen_time = True
            continue
        count = 0
        if typ.endswith("]"):
            typ, _, n = typ[:-1].partition("[")
            if not n.isdigit():
                return None
            count = int(n)
        if typ not in PRIMITIVES:
            return None
        fields.append(Field(fname, typ, count))
    if not seen_time:
        return None
    layout = Layout(name, fields)
    if layout.keys != tuple(f.name for f in fields):  # not widest-first: not written by us
        return None
    return layout
