"""A run's digest: what a report reads of a log, gathered as the log is written.

    d = Digest(cycles)                       # frame id -> (DBC name, cycle ms)
    d.add(TOPIC_TRUTH, cols)                 # columns of a block of messages (log_time_ns first)
    blob = d.to_bytes()                      # the "sbw_hil_digest.npz" attachment
    d2 = Digest.from_bytes(blob)             # raises DigestError if it does not parse

RunLogger feeds one from the columns it holds when it writes a chunk and attaches it at close;
hil report gathers one the same way from a full scan of an older or damaged log. The SAME classes
build it both ways, so a report from the digest equals one from the scan: min/max envelopes
(Trace), the regenerative windows (RegenWindow), cycle statistics per message (CycleStats), E2E
status counts, the events and the last/final ledger and pacing records as logged. Times are
integer log-time ns until the reader turns them into seconds from the log's first message
(`ns0`, which the writer does not know before the end). docs/logs.md, "The report digest".
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ._cdr import Layout
from ._mcap import (
    TOPIC_DECODED_PREFIX,
    TOPIC_ECU_STATUS,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_LEDGER,
    TOPIC_PACING,
    TOPIC_TRUTH,
)
from ._read import LOG_TIME_COLUMN, columns, status_names

DIGEST_ATTACHMENT = "sbw_hil_digest.npz"
DIGEST_VERSION = 3  # bump when what a digest holds, or how it is computed, changes
# A flag's onset events (detail "onset": hil.driver's EventEdges) kept per kind; the rest are
# counted (Digest.events_omitted). A flag that flaps (the traditional drive's chopper request
# rises ~25 times a second) would otherwise grow the digest, and the writer's memory, with the
# run's length; every other event (faults, assertions, the verdict ...) is kept.
ONSETS_KEPT = 1000
ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the members' date in the .npz: none
BINS = 2000  # envelope columns at least (at most twice that): more than the ~1000 px of an axis
RAW_LIMIT = 8000  # a trace with at most this many samples is kept sample by sample
OMEGA_MIN = 1.0  # rad/s: below it the excess SAT torque P_SAT_ava / |omega_m| is not defined
WINDOW_GAP_NS = 100_000_000  # regenerative samples closer than this belong to one window

# Truth keys the plots use, in the layout of the truth trace's values (T_exc derived, last).
TRUTH_KEYS = ("u_dc", "i_q", "i_d", "P_SAT_ava", "P_SAT", "P_rec", "P_R", "duty", "omega_m",
              "T_e", "u_q", "v", "delta_f", "delta_cmd", "regen")
TRUTH_TRACE = TRUTH_KEYS + ("T_exc",)
LEDGER_KEYS = ("E_rec_gross", "E_rec_net", "E_R", "E_SAT_ava", "E_steer")
ECU_KEYS = ("leso_disturbance", "control_action", "leso_bus_voltage")
DIRECTIONS = np.array(["tx", "rx"])  # a CDR frame's is_rx as the direction's name
# what is read of frames and decoded records: CDR fields, or a JSON log's keys
FRAME_FIELDS = ("t", "timestamp", "id", "is_rx", "direction", "is_error")
DECODED_FIELDS = ("e2e_status", "e2e", "LesoDisturbance", "LesoBusVoltage", "ControllerType")
TOPICS = (TOPIC_TRUTH, TOPIC_LEDGER, TOPIC_ECU_STATUS, TOPIC_PACING, TOPIC_EVENTS, TOPIC_FRAMES)  # and decoded


class DigestError(ValueError):
    """A digest that does not parse (damaged, or of another version)."""


# ---------------------------------------------------------------------------- decimation


class Trace:
    """Samples (log time ns, values) of one stream as they come, block by block. Up to raw_limit
    samples are kept; past that every sample is folded into per-column min/max over time
    columns anchored at the stream's first sample, `width` ns each (a power of two), the width
    doubling (pairs of columns merged, which is exact for min/max) whenever the stream outgrows
    2 * bins columns. So memory is O(bins), every extreme survives, and the result depends
    neither on where the log ends nor on how the samples were split into blocks."""

    def __init__(self, keys: tuple[str, ...], bins: int = BINS, raw_limit: int = RAW_LIMIT) -> None:
        self.keys = keys
        self.bins = bins
        self.raw_limit = raw_limit
        self.ns0 = 0  # log time of t = 0 in series(): the reader sets it (the log's first message)
        self.count = 0
        self._ns: list[np.ndarray] = []
        self._vals: list[np.ndarray] = []
        self._first: int | None = None  # log time of the first sample: the columns' anchor
        self._width = 1  # ns per column, once binned
        self._lo: np.ndarray | None = None
        self._hi: np.ndarray | None = None
        self._n: np.ndarray | None = None

    @property
    def binned(self) -> bool:
        return self._lo is not None

    def add(self, ns: np.ndarray, vals: np.ndarray) -> None:
        """A block: log times (int64 ns) and an (n, len(keys)) float64 array, in order."""
        if not len(ns):
            return
        if self._first is None:
            self._first = int(ns[0])
        self.count += len(ns)
        if self._lo is not None:
            self._fold(ns, vals)
            return
        self._ns.append(np.array(ns, dtype=np.int64))  # copies: the caller's may be views of a chunk
        self._vals.append(np.array(vals, dtype=np.float64))
        if self.count <= self.raw_limit:
            return
        all_ns, all_vals = np.concatenate(self._ns), np.concatenate(self._vals)
        self._ns, self._vals = [], []
        k = len(self.keys)
        self._lo = np.full((2 * self.bins, k), np.inf)
        self._hi = np.full((2 * self.bins, k), -np.inf)
        self._n = np.zeros(2 * self.bins, dtype=np.int64)
        self._fold(all_ns, all_vals)

    def _fold(self, ns: np.ndarray, vals: np.ndarray) -> None:
        assert self._lo is not None and self._hi is not None and self._n is not None and self._first is not None
        off = np.maximum(np.asarray(ns, dtype=np.int64) - self._first, 0)  # out of order before the anchor: column 0
        while int(off.max()) // self._width >= 2 * self.bins:
            self._double()
        idx = off // self._width
        if (idx[1:] >= idx[:-1]).all():  # in time order: a column's samples are one slice
            starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
            col = idx[starts]
            self._lo[col] = np.fmin(self._lo[col], np.fmin.reduceat(vals, starts))
            self._hi[col] = np.fmax(self._hi[col], np.fmax.reduceat(vals, starts))
            self._n[col] += np.diff(np.r_[starts, len(idx)])
            return
        np.fmin.at(self._lo, idx, vals)  # fmin/fmax: NaN samples do not erase a column
        np.fmax.at(self._hi, idx, vals)
        self._n += np.bincount(idx, minlength=len(self._n))

    def _double(self) -> None:
        assert self._lo is not None and self._hi is not None and self._n is not None
        half = self.bins
        self._lo = np.concatenate((np.fmin(self._lo[0::2], self._lo[1::2]), np.full((half, len(self.keys)), np.inf)))
        self._hi = np.concatenate((np.fmax(self._hi[0::2], self._hi[1::2]),
                                   np.full((half, len(self.keys)), -np.inf)))
        self._n = np.concatenate((self._n[0::2] + self._n[1::2], np.zeros(half, dtype=np.int64)))
        self._width *= 2

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(log time ns, values) of the samples kept (none once binned)."""
        k = len(self.keys)
        if not self._ns:
            return np.zeros(0, dtype=np.int64), np.zeros((0, k))
        if len(self._ns) > 1:
            self._ns, self._vals = [np.concatenate(self._ns)], [np.concatenate(self._vals)]
        return self._ns[0], self._vals[0]

    def series(self, columns: int | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(t, {key: y}), t in s from ns0: the samples, or for an envelope each column's min then
        max at the column's centre (a line through them draws the band an undecimated plot would).
        `columns`: an envelope spanning more columns than that has groups of 2, 4, ... of its
        columns merged (exact for min/max), for a plot that has no more pixels than that."""
        if self._lo is None:
            ns, vals = self.samples()
            return (ns - self.ns0) * 1e-9, {k: vals[:, i] for i, k in enumerate(self.keys)}
        assert self._hi is not None and self._n is not None and self._first is not None
        lo, hi, n, width = self._lo, self._hi, self._n, self._width
        span = int(np.flatnonzero(n)[-1]) + 1 if n.any() else 0
        group = 1
        while columns and span > group * columns:
            group *= 2
        if group > 1:  # aligned groups: the anchor and power-of-two widths are kept
            pad = -span % group
            k = len(self.keys)
            lo = np.fmin.reduce(np.vstack((lo[:span], np.full((pad, k), np.inf))).reshape(-1, group, k), axis=1)
            hi = np.fmax.reduce(np.vstack((hi[:span], np.full((pad, k), -np.inf))).reshape(-1, group, k), axis=1)
            n = np.add.reduce(np.r_[n[:span], np.zeros(pad, dtype=np.int64)].reshape(-1, group), axis=1)
            width *= group
        used = np.nonzero(n > 0)[0]
        t = np.repeat(((self._first - self.ns0) + (used + 0.5) * width) * 1e-9, 2)
        out = {}
        for i, k in enumerate(self.keys):
            y = np.column_stack((lo[used, i], hi[used, i])).ravel()
            y[~np.isfinite(y)] = np.nan
            out[k] = y
        return t, out

    # state for the digest
    def _state(self, name: str, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        if self._lo is None:
            arrays[f"{name}.ns"], arrays[f"{name}.vals"] = self.samples()
        else:
            assert self._hi is not None and self._n is not None
            arrays[f"{name}.lo"], arrays[f"{name}.hi"], arrays[f"{name}.n"] = self._lo, self._hi, self._n
        return {"keys": list(self.keys), "count": self.count, "first": self._first, "width": self._width,
                "binned": self._lo is not None}

    @classmethod
    def _from_state(cls, name: str, meta: dict[str, Any], arrays: Any, bins: int, raw_limit: int) -> Trace:
        tr = cls(tuple(meta["keys"]), bins, raw_limit)
        tr.count, tr._first, tr._width = int(meta["count"]), meta["first"], int(meta["width"])
        k = len(tr.keys)
        if meta["binned"]:
            lo, hi, n = (arrays[f"{name}.{x}"] for x in ("lo", "hi", "n"))
            if lo.shape != (2 * bins, k) or hi.shape != lo.shape or n.shape != (2 * bins,) or int(n.sum()) != tr.count:
                raise DigestError(f"trace {name}: envelope of the wrong shape")
            tr._lo, tr._hi, tr._n = lo.astype(np.float64), hi.astype(np.float64), n.astype(np.int64)
        else:
            ns, vals = arrays[f"{name}.ns"], arrays[f"{name}.vals"]
            if ns.shape != (tr.count,) or vals.shape != (tr.count, k):
                raise DigestError(f"trace {name}: samples of the wrong shape")
            if tr.count:
                tr._ns, tr._vals = [ns.astype(np.int64)], [vals.astype(np.float64)]
        return tr


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def floats(cols: dict[str, np.ndarray], key: str, n: int) -> np.ndarray:
    """A column as float64: NaN where the key is missing, null or not a number."""
    v = cols.get(key)
    if v is None:
        return np.full(n, np.nan)
    if v.dtype.kind in "biuf":
        return v.astype(np.float64)
    return np.array([_number(x) for x in v.tolist()], dtype=np.float64)


# ---------------------------------------------------------------------------- rows


def truth_rows(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(log time ns, values): TRUTH_KEYS then T_exc = P_SAT_ava / |omega_m| (0 below OMEGA_MIN,
    where it is not defined)."""
    ns = cols[LOG_TIME_COLUMN]
    n = len(ns)
    vals = [floats(cols, k, n) for k in TRUTH_KEYS]
    om = np.abs(vals[TRUTH_KEYS.index("omega_m")])
    with np.errstate(invalid="ignore", divide="ignore"):
        t_exc = np.where(om >= OMEGA_MIN, vals[TRUTH_KEYS.index("P_SAT_ava")] / om, 0.0)
    return ns, np.column_stack([*vals, t_exc])


def ecu_rows(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """/ecu/status: ECU_KEYS (older logs: the DBC's names)."""
    ns = cols[LOG_TIME_COLUMN]
    n = len(ns)
    dist = "leso_disturbance" if "leso_disturbance" in cols else "LesoDisturbance"
    volt = "leso_bus_voltage" if "leso_bus_voltage" in cols else "LesoBusVoltage"
    return ns, np.column_stack((floats(cols, dist, n), floats(cols, "control_action", n), floats(cols, volt, n)))


def ecu_frame_rows(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Decoded EcuStatus frames in the layout of ecu_rows (the frame carries no control action)."""
    ns = cols[LOG_TIME_COLUMN]
    n = len(ns)
    return ns, np.column_stack((floats(cols, "LesoDisturbance", n), np.full(n, np.nan),
                                floats(cols, "LesoBusVoltage", n)))


def ledger_rows(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    ns = cols[LOG_TIME_COLUMN]
    return ns, np.column_stack([floats(cols, k, len(ns)) for k in LEDGER_KEYS])


def regen(vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P_rec, regenerative) of truth values: the regen flag set and P_rec > 0."""
    p_rec, flag = vals[:, TRUTH_KEYS.index("P_rec")], vals[:, TRUTH_KEYS.index("regen")]
    return p_rec, (np.nan_to_num(flag) != 0) & (p_rec > 0)


def columns_of(block: Any) -> dict[str, np.ndarray]:
    """A block of RunLog.iter_blocks(records=True) as columns (a JSON channel's records too)."""
    if not isinstance(block, list):
        return block
    cols = columns([rec for _, rec in block])
    cols[LOG_TIME_COLUMN] = np.array([ns for ns, _ in block], dtype=np.int64)
    return cols


def records_of(block: Any) -> list[dict[str, Any]]:
    """A block's records as logged (a CDR channel's: a dict of Python values per row)."""
    if isinstance(block, list):
        return [rec for _, rec in block]
    return [_row(block, i) for i in range(len(block[LOG_TIME_COLUMN]))]


def _row(cols: dict[str, np.ndarray], i: int) -> dict[str, Any]:
    return {k: v[i].tolist() for k, v in cols.items() if k != LOG_TIME_COLUMN}


def _last_and_final(block: Any, last: Any, final: Any) -> tuple[Any, Any]:
    """(last record, last record with `final` set) as logged, after the block."""
    if isinstance(block, list):
        return block[-1][1], next((rec for _, rec in reversed(block) if rec.get("final")), final)
    finals = np.flatnonzero(block["final"].astype(bool)) if "final" in block else []
    return _row(block, len(block[LOG_TIME_COLUMN]) - 1), _row(block, int(finals[-1])) if len(finals) else final


def _last_int(v: np.ndarray, before: int | None) -> int | None:
    """The last finite value of v as an int, else `before`."""
    finite = v[np.isfinite(v)]
    return int(finite[-1]) if finite.size else before


# ---------------------------------------------------------------------------- windows


@dataclass
class Window:
    """One regenerative window (log times, ns)."""

    start: int
    end: int  # its last regenerative sample; with cut, the last of the rows kept around it
    energy: float = 0.0  # J: P_rec integrated over its samples
    cut: bool = False  # longer than the rows kept: `end` is where they stop


def _running_sum(acc: float, values: np.ndarray) -> float:
    """acc + values[0] + values[1] + ... left to right (np.add.accumulate is sequential, sum is
    pairwise): the same total however the samples were split into blocks."""
    return float(np.add.accumulate(np.r_[acc, values])[-1]) if len(values) else acc


class RegenWindow:
    """The regenerative windows of a run, found as the truth streams in a block at a time: runs of
    regenerative samples (see regen()), gaps up to `gap_ns` bridged, each with its energy (P_rec
    times the time since the sample before, over its samples). Keeps how many there were and the
    one that recovered the most energy (the first of equals); the window still open at a block's
    end carries over."""

    def __init__(self, gap_ns: int = WINDOW_GAP_NS) -> None:
        self.count = 0
        self.best: Window | None = None
        self._gap = int(gap_ns)
        self._open: Window | None = None
        self._prev: int | None = None

    def add(self, ns: np.ndarray, p_rec: np.ndarray, on: np.ndarray) -> None:
        """A block of truth samples in order: log times (ns), P_rec, regenerative or not."""
        if not len(ns):
            return
        ns = np.asarray(ns, dtype=np.int64)
        dt = np.diff(ns, prepend=ns[0] if self._prev is None else self._prev) * 1e-9
        self._prev = int(ns[-1])
        idx = np.flatnonzero(on)
        if not idx.size:
            return
        ns_on, energy = ns[idx], p_rec[idx] * dt[idx]
        new = np.empty(len(ns_on), dtype=bool)  # True: starts a window
        new[0] = self._open is None or int(ns_on[0]) - self._open.end > self._gap
        new[1:] = np.diff(ns_on) > self._gap
        starts = np.flatnonzero(new)
        ends = np.r_[starts[1:] - 1, len(ns_on) - 1]  # each new window's last sample
        if self._open is not None and not new[0]:
            last = int(starts[0]) if starts.size else len(ns_on)
            self._open.energy = _running_sum(self._open.energy, energy[:last])
            self._open.end = int(ns_on[last - 1])
        for a, b in zip(starts.tolist(), ends.tolist()):
            self._close()
            self.count += 1
            self._open = Window(int(ns_on[a]), int(ns_on[b]), _running_sum(0.0, energy[a:b + 1]))

    def finish(self) -> Window | None:
        """At the end of the log: the most energetic window, None if there was none."""
        self._close()
        return self.best

    def _close(self) -> None:
        if self._open is not None and (self.best is None or self._open.energy > self.best.energy):
            self.best = self._open
        self._open = None


# ---------------------------------------------------------------------------- bus statistics


@dataclass
class CycleStats:
    """Observed period of one message in one direction, from the frame log, against the DBC."""

    frame_id: int
    direction: str
    name: str  # DBC name, "" if the ID is not in the DBC
    cycle_ms: int  # DBC GenMsgCycleTime, 0 = event-driven or unknown
    count: int = 0
    first: float = math.nan
    last: float = math.nan
    dt_min: float = math.inf
    dt_max: float = -math.inf
    gaps: int = 0  # periods longer than 1.5 cycles: a frame missing or late

    def add_many(self, ts: np.ndarray) -> None:
        """The next frames' times, in order."""
        if not len(ts):
            return
        dt = np.diff(ts, prepend=self.last) if self.count else np.diff(ts)
        if len(dt):
            self.dt_min = min(self.dt_min, float(dt.min()))
            self.dt_max = max(self.dt_max, float(dt.max()))
            if self.cycle_ms:
                self.gaps += int(np.count_nonzero(dt > 1.5e-3 * self.cycle_ms))
        if not self.count:
            self.first = float(ts[0])
        self.last = float(ts[-1])
        self.count += len(ts)

    @property
    def mean_ms(self) -> float:
        return 1e3 * (self.last - self.first) / (self.count - 1) if self.count > 1 else math.nan

    @property
    def min_ms(self) -> float:
        return 1e3 * self.dt_min if self.count > 1 else math.nan

    @property
    def max_ms(self) -> float:
        return 1e3 * self.dt_max if self.count > 1 else math.nan


# ---------------------------------------------------------------------------- the digest


class Digest:
    """What a report reads of one log, block by block (add), in one pass. cycles: frame id ->
    (DBC name, cycle ms), for the cycle statistics; bins and raw_limit: the traces' (Trace)."""

    def __init__(self, cycles: dict[int, tuple[str, int]], bins: int = BINS, raw_limit: int = RAW_LIMIT) -> None:
        self.cycles = dict(cycles)
        self.bins, self.raw_limit = bins, raw_limit
        self.truth = Trace(TRUTH_TRACE, bins, raw_limit)
        self.ledger = Trace(LEDGER_KEYS, bins, raw_limit)
        self.ecu = Trace(ECU_KEYS, bins, raw_limit)
        self.ecu_fallback = Trace(ECU_KEYS, bins, raw_limit)  # from /can/decoded/EcuStatus if no /ecu/status
        self.window = RegenWindow()
        self.bus: dict[tuple[int, str], CycleStats] = {}
        self.e2e: dict[str, Counter] = {}  # message -> e2e status name -> frames
        self.events: list[dict[str, Any]] = []
        self.onsets: Counter = Counter()  # kind -> onset events seen (the first ONSETS_KEPT are in `events`)
        self.ledger_last: dict[str, Any] | None = None
        self.ledger_final: dict[str, Any] | None = None
        self.pacing_last: dict[str, Any] | None = None
        self.pacing_final: dict[str, Any] | None = None
        self.frames: Counter = Counter()  # direction -> frames
        self.error_frames = 0
        self.truth_first: tuple[int, float] | None = None  # (log time ns, plant t) of the first truth record
        self.truth_last_ns: int | None = None
        self.ecu_type: int | None = None  # the last controller type of /ecu/status
        self.ecu_type_decoded: int | None = None  # ... of the decoded EcuStatus frames
        self.counts: Counter = Counter()  # topic -> messages (the writer's: checked against the log's)

    def add(self, topic: str, block: Any) -> None:
        """A block of one topic's messages: columns with log_time_ns (RunLog.iter_blocks), or
        for a JSON channel a list of (log_time_ns, record)."""
        if topic == TOPIC_TRUTH:
            self._truth(columns_of(block))
        elif topic == TOPIC_FRAMES:
            self._frames(columns_of(block))
        elif topic.startswith(TOPIC_DECODED_PREFIX):
            self._decoded(topic[len(TOPIC_DECODED_PREFIX):], columns_of(block))
        elif topic == TOPIC_LEDGER:
            self.ledger.add(*ledger_rows(columns_of(block)))
            self.ledger_last, self.ledger_final = _last_and_final(block, self.ledger_last, self.ledger_final)
        elif topic == TOPIC_ECU_STATUS:
            cols = columns_of(block)
            self.ecu.add(*ecu_rows(cols))
            self.ecu_type = _last_int(floats(cols, "controller_type", len(cols[LOG_TIME_COLUMN])), self.ecu_type)
        elif topic == TOPIC_PACING:
            self.pacing_last, self.pacing_final = _last_and_final(block, self.pacing_last, self.pacing_final)
        elif topic == TOPIC_EVENTS:
            self._events(records_of(block))

    def add_chunk(self, topic: str, ns: np.ndarray, payloads: Any, layout: Layout | None) -> None:
        """What RunLogger writes of one channel in a chunk, as a reader of the log will see it:
        log times and the CDR payloads just encoded (a structured array of `layout`), or JSON
        payloads (bytes), parsed back."""
        self.counts[topic] += len(ns)
        decoded = topic.startswith(TOPIC_DECODED_PREFIX)
        if topic not in TOPICS and not decoded:
            return
        if layout is None:
            self.add(topic, list(zip(ns.tolist(), map(json.loads, payloads))))
            return
        if topic == TOPIC_FRAMES or decoded:  # only the fields a reader asks for (RunLog.iter_blocks fields=)
            wanted = FRAME_FIELDS if topic == TOPIC_FRAMES else DECODED_FIELDS
            cols = {k: payloads[k] for k in layout.keys if k in wanted}
        else:
            cols = {k: payloads[k] for k in layout.keys}
        cols[LOG_TIME_COLUMN] = ns
        self.add(topic, cols)

    def _events(self, records: list[dict[str, Any]]) -> None:
        """Every event but a kind's onsets past the first ONSETS_KEPT, which are counted."""
        seen = self.onsets
        for rec in records:
            if rec.get("detail") == "onset":
                kind = str(rec.get("kind"))
                seen[kind] += 1
                if seen[kind] > ONSETS_KEPT:
                    continue
            self.events.append(rec)

    @property
    def events_omitted(self) -> dict[str, int]:
        """kind -> its onset events past the first ONSETS_KEPT: counted, not in `events`."""
        return {k: n - ONSETS_KEPT for k, n in sorted(self.onsets.items()) if n > ONSETS_KEPT}

    @property
    def events_total(self) -> int:
        """The /events records this digest has seen: those kept and those counted."""
        return len(self.events) + sum(self.events_omitted.values())

    def _truth(self, cols: dict[str, np.ndarray]) -> None:
        ns, vals = truth_rows(cols)
        if not len(ns):
            return
        if self.truth_first is None:
            self.truth_first = (int(ns[0]), _number(cols["t"][0]) if "t" in cols else math.nan)
        self.truth.add(ns, vals)
        self.window.add(ns, *regen(vals))
        self.truth_last_ns = int(ns[-1])

    def _frames(self, cols: dict[str, np.ndarray]) -> None:
        """Frame counts and each message's cycle statistics."""
        if "is_rx" in cols:  # CDR frames: the direction as a flag, no strings to sort
            names, code = DIRECTIONS, cols["is_rx"].astype(np.int64)
        else:
            names, code = np.unique(cols["direction"], return_inverse=True)
        for d, n in zip(names.tolist(), np.bincount(code, minlength=len(names)).tolist()):
            if n:
                self.frames[str(d)] += n
        ok = ~cols["is_error"].astype(bool)
        self.error_frames += int(len(ok) - np.count_nonzero(ok))
        # each (id, direction)'s frames in order, grouped by one stable sort
        key = cols["id"][ok].astype(np.int64) * len(names) + code[ok]
        small = len(key) and 0 <= key.min() and key.max() < 1 << 16  # 11-bit IDs: a 16-bit key sorts by radix
        order = np.argsort(key.astype(np.uint16) if small else key, kind="stable")
        ts = cols["timestamp"] if "timestamp" in cols else cols["t"]  # a JSON frame's time, a CDR one's
        key, ts = key[order], ts[ok][order].astype(float)
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else key
        for a, b in zip(starts.tolist(), np.r_[starts[1:], len(key)].tolist()):
            fid, d = divmod(int(key[a]), len(names))
            st = self.bus.get((fid, str(names[d])))
            if st is None:
                name, cycle = self.cycles.get(fid, ("", 0))
                st = self.bus[(fid, str(names[d]))] = CycleStats(fid, str(names[d]), name, cycle)
            st.add_many(ts[a:b])

    def _decoded(self, name: str, cols: dict[str, np.ndarray]) -> None:
        """E2E status counts; EcuStatus also the ECU trace's fallback (older logs: no /ecu/status)."""
        counts = self.e2e.setdefault(name, Counter())
        if "e2e" not in cols and "e2e_status" in cols:  # CDR: count the codes, then name them
            codes, n = np.unique(cols["e2e_status"], return_counts=True)
            found = zip(status_names(codes).tolist(), n.tolist())
        else:
            status = cols.get("e2e", np.full(len(cols[LOG_TIME_COLUMN]), "", dtype=str))
            found = zip(*np.unique(status, return_counts=True))
        for s, n in found:
            counts[str(s)] += int(n)
        if name == "EcuStatus":
            self.ecu_fallback.add(*ecu_frame_rows(cols))
            n = len(cols[LOG_TIME_COLUMN])
            self.ecu_type_decoded = _last_int(floats(cols, "ControllerType", n), self.ecu_type_decoded)

    def e2e_counts(self) -> dict[str, Counter]:
        """The E2E counts by message, each by status name (sorted: the same however the blocks fell)."""
        return {m: Counter(dict(sorted(c.items()))) for m, c in sorted(self.e2e.items())}

    def finish(self, ns0: int) -> Window | None:
        """At the end: t = 0 of every trace at log time ns0; the most energetic window."""
        for tr in (self.truth, self.ledger, self.ecu, self.ecu_fallback):
            tr.ns0 = ns0
        return self.window.finish()

    # ------------------------------------------------------------------ as bytes

    def to_bytes(self) -> bytes:
        """The digest as one .npz: the traces' arrays and a JSON part ("digest.json")."""
        self.window.finish()
        arrays: dict[str, np.ndarray] = {}
        best = self.window.best
        meta = {
            "version": DIGEST_VERSION, "bins": self.bins, "raw_limit": self.raw_limit, "gap_ns": WINDOW_GAP_NS,
            "omega_min": OMEGA_MIN, "cycles": [[k, *v] for k, v in sorted(self.cycles.items())],
            "traces": {name: getattr(self, name)._state(name, arrays)
                       for name in ("truth", "ledger", "ecu", "ecu_fallback")},
            "window": {"count": self.window.count, "best": asdict(best) if best is not None else None},
            "bus": [asdict(s) for s in self.bus.values()], "e2e": self.e2e, "events": self.events,
            "onsets": dict(sorted(self.onsets.items())),
            "ledger_last": self.ledger_last, "ledger_final": self.ledger_final,
            "pacing_last": self.pacing_last, "pacing_final": self.pacing_final,
            "frames": self.frames, "error_frames": self.error_frames,
            "truth_first": self.truth_first, "truth_last_ns": self.truth_last_ns,
            "ecu_type": self.ecu_type, "ecu_type_decoded": self.ecu_type_decoded, "counts": self.counts,
        }
        # Python's JSON keeps NaN and inf (a CDR ledger record may hold them) and every float exactly
        arrays["digest.json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:  # np.savez_compressed's format, undated:
            for name, a in arrays.items():  # the same digest gives the same bytes
                info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                with z.open(info, "w") as f:
                    np.lib.format.write_array(f, np.asarray(a), allow_pickle=False)
        return out.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Digest:
        """The digest to_bytes() wrote; DigestError if it does not parse or is of another version."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(arrays.pop("digest.json").tobytes())
            if meta.get("version") != DIGEST_VERSION or meta.get("gap_ns") != WINDOW_GAP_NS \
                    or meta.get("omega_min") != OMEGA_MIN:
                raise DigestError(f"digest version {meta.get('version')!r}, this reader knows {DIGEST_VERSION}")
            d = cls({int(k): (str(n), int(c)) for k, n, c in meta["cycles"]}, int(meta["bins"]),
                    int(meta["raw_limit"]))
            for name, state in meta["traces"].items():
                setattr(d, name, Trace._from_state(name, state, arrays, d.bins, d.raw_limit))
            d.window.count = int(meta["window"]["count"])
            best = meta["window"]["best"]
            d.window.best = Window(**best) if best is not None else None
            d.bus = {(s["frame_id"], s["direction"]): CycleStats(**s) for s in meta["bus"]}
            d.e2e = {m: Counter(c) for m, c in meta["e2e"].items()}
            d.events = meta["events"]
            d.onsets = Counter(meta["onsets"])
            d.ledger_last, d.ledger_final = meta["ledger_last"], meta["ledger_final"]
            d.pacing_last, d.pacing_final = meta["pacing_last"], meta["pacing_final"]
            d.frames, d.error_frames = Counter(meta["frames"]), int(meta["error_frames"])
            d.truth_first = tuple(meta["truth_first"]) if meta["truth_first"] is not None else None
            d.truth_last_ns, d.ecu_type, d.ecu_type_decoded = meta["truth_last_ns"], meta["ecu_type"], \
                meta["ecu_type_decoded"]
            d.counts = Counter(meta["counts"])
        except DigestError:
            raise
        except Exception as exc:  # noqa: BLE001 - zip, npy, JSON or a missing key: all mean "do not use it"
            raise DigestError(f"digest does not parse: {type(exc).__name__}: {exc}") from None
        return d
