"""Run reports: tables and paper-style plots from one or more MCAP run logs.

    from hil.report import make_report
    res = make_report([Path("logs/ret/ladrc.mcap"), Path("logs/ret/pi.mcap")], Path("logs/ret-report"))
    res.markdown_path, res.files, res.tables["energy"]

Each log is read in one streaming pass over only the topics the report uses. Traces are
decimated while they stream in: up to `raw_limit` samples a trace is kept as is, beyond that it
becomes a min/max envelope over `bins` time columns (a pixel column each), so a 1800 s run at
1 kHz costs a few hundred kB of memory and plots as fast as a 2 s one, and no pulse or peak is
lost to the decimation. Table values are the logged records themselves (the final ledger record,
the final pacing record, the assertion and verdict events), never recomputed. The figures are
built in _figures.py. What the report contains and how its figures map to the paper:
docs/reports.md.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections import Counter
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from hil.contract import VALID_STATUSES
from hil.errors import ReportError
from hil.logs import (
    TOPIC_DECODED_PREFIX,
    TOPIC_ECU_STATUS,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_LEDGER,
    TOPIC_PACING,
    TOPIC_TRUTH,
    LogReadError,
    RunLog,
    columns,
    json_safe,
    open_log,
)
from hil.logs._read import LOG_TIME_COLUMN, status_names

from . import _figures

U_BR_DEFAULT = 13.6  # V, braking threshold of Table 3 (plant_rt.params BusParams.U_br)
U_DC_REF_DEFAULT = 12.0  # V, rated bus voltage
OMEGA_MIN = 1.0  # rad/s: below it the excess SAT torque P_SAT_ava / |omega_m| is not defined

# Truth keys the plots use, in the row layout of the truth trace (t first, T_exc derived last).
TRUTH_KEYS = ("u_dc", "i_q", "i_d", "P_SAT_ava", "P_SAT", "P_rec", "P_R", "duty", "omega_m",
              "T_e", "u_q", "v", "delta_f", "delta_cmd", "regen")
LEDGER_KEYS = ("E_rec_gross", "E_rec_net", "E_R", "E_SAT_ava", "E_steer")
ECU_KEYS = ("leso_disturbance", "control_action", "leso_bus_voltage")

# Eq (16) and the definitions after it, in the order of the balance (docs/model.md):
#   E_SAT_ava - E_SAT_abs = dE_C + E_bat + E_L + E_cu + E_Fe + E_inv + E_mech + E_R
#                           + dE_kin + dE_mag + E_dist + residual
ENERGY_ROWS: tuple[tuple[str, str, str], ...] = (
    ("E_SAT_ava", "J", "SAT work on the actuator, eq (15)"),
    ("E_SAT_abs", "J", "actuator work against the SAT (steer-out)"),
    ("dE_C", "J", "DC-link capacitor, eq (16)"),
    ("E_bat", "J", "into the LV source (< 0: the source delivered)"),
    ("E_L", "J", "LV load"),
    ("E_cu", "J", "PMSM copper loss"),
    ("E_Fe", "J", "PMSM iron loss"),
    ("E_inv", "J", "inverter conduction + switching"),
    ("E_mech", "J", "friction and damping"),
    ("E_R", "J", "braking resistor, eq (19)"),
    ("dE_kin", "J", "kinetic (steering + rotor)"),
    ("dE_mag", "J", "magnetic (stator inductance)"),
    ("E_dist", "J", "work against the disturbance torque"),
    ("residual", "J", "closure error of eq (16)"),
    ("residual_rel", "-", "residual / E_SAT_ava"),
    ("E_SAT_eq14", "J", "eq (14) shaft power, integrated (Fig. 5c's available)"),
    ("E_rec_gross", "J", "gross recovered: integral of u_dc i_dc,rec"),
    ("E_rec_net", "J", "net recovered: E_rec_gross - E_R"),
    ("E_steer", "J", "actuator electrical consumption"),
    ("eta_rec", "%", "E_rec_net / E_SAT_ava"),
    ("eta_steer", "%", "E_rec_net / E_steer"),
    ("capture_gross", "%", "E_rec_gross / E_steer (Fig. 9b's captured share)"),
    ("t_regen", "s", "time with T_e omega_m < 0"),
    ("bus_mismatch", "J", "inverter energy, bus side minus machine side (numerical)"),
    ("t", "s", "end of the ledger window"),
)
PACING_KEYS = ("mode", "catch_up", "ticks", "lateness_p50_us", "lateness_p99_us", "lateness_max_us",
               "deadline_misses", "overruns", "skipped_ticks", "behind_ticks", "longest_stall_ms")
ASSERTION_KINDS = ("assertion", "assertion_result")
# The runner's verdicts and assertion statuses (docs/test_plans.md). The report adds INCOMPLETE:
# a log without its verdict event (cut short, or the run died) and, with it, its assertions.
VERDICTS = ("pass", "fail", "inconclusive", "error", "aborted")
ASSERTION_RESULTS = ("pass", "fail", "inconclusive")
INCOMPLETE = "INCOMPLETE"
E2E_OK = frozenset(s.name for s in VALID_STATUSES)  # AUTOSAR: data usable, by name
BATCH = 8192  # rows converted to numpy at a time
WINDOW_MARGIN_S = 0.5  # raw rows kept either side of the zoomed regenerative window (RegenWindow)
WINDOW_GAP_S = 0.1  # regenerative samples closer than this belong to one window
DIRECTIONS = np.array(["tx", "rx"])  # a CDR frame's is_rx as the direction's name
# what the report reads of frames and decoded records: CDR fields, or a JSON log's keys
FRAME_FIELDS = ("t", "timestamp", "id", "is_rx", "direction", "is_error")
DECODED_FIELDS = ("e2e_status", "e2e", "LesoDisturbance", "LesoBusVoltage", "ControllerType")


@dataclass(frozen=True)
class ReportOptions:
    bins: int = 2000  # envelope columns: more than the ~1000 px of a plot's axis
    raw_limit: int = 8000  # a trace with at most this many samples is plotted sample by sample
    long_run_s: float = 60.0  # longer runs also get the Fig. 7/8 plots
    dpi: int = 110
    max_events: int = 50  # events listed per run in the Markdown (all go to report.json)


# ---------------------------------------------------------------------------- decimation


class Trace:
    """Rows (t, v1, v2, ...) of one topic as they stream in. Up to raw_limit rows are kept; past
    that every row is folded into per-column min/max over `bins` equal time columns of
    [t_lo, t_hi], so memory is O(bins) whatever the length and every extreme survives."""

    def __init__(self, keys: tuple[str, ...], t_lo: float, t_hi: float, bins: int, raw_limit: int) -> None:
        self.keys = keys
        self.t_lo = t_lo
        self.scale = bins / (t_hi - t_lo) if t_hi > t_lo else 0.0
        self.bins = bins
        self.raw_limit = raw_limit
        self._count = 0  # rows converted so far
        self._rows: list[Any] = []
        self._raw: list[np.ndarray] = []
        self._lo: np.ndarray | None = None
        self._hi: np.ndarray | None = None
        self._n: np.ndarray | None = None

    @property
    def count(self) -> int:
        return self._count + len(self._rows)

    @property
    def binned(self) -> bool:
        self._flush()
        return self._lo is not None

    def add(self, row: Any) -> None:
        self._rows.append(row)
        if len(self._rows) >= BATCH:
            self._flush()

    def add_rows(self, a: np.ndarray) -> None:
        """add() for each row of an (n, 1 + len(keys)) float64 array, in order (a block)."""
        self._flush()
        if len(a):
            self._take(a)

    def _flush(self) -> None:
        if not self._rows:
            return
        try:
            a = np.array(self._rows, dtype=np.float64)  # None (JSON null) becomes NaN
        except (TypeError, ValueError):  # a string where a number was expected
            a = np.array([[_number(v) for v in r] for r in self._rows], dtype=np.float64)
        self._rows = []
        self._take(a)

    def _take(self, a: np.ndarray) -> None:
        self._count += len(a)
        if self._lo is None:
            if self._count <= self.raw_limit:
                self._raw.append(a)
                return
            k = len(self.keys)
            self._lo = np.full((self.bins, k), np.inf)
            self._hi = np.full((self.bins, k), -np.inf)
            self._n = np.zeros(self.bins, dtype=np.int64)
            for r in self._raw:
                self._fold(r)
            self._raw = []
        self._fold(a)

    def _fold(self, a: np.ndarray) -> None:
        assert self._lo is not None and self._hi is not None and self._n is not None
        a = a[np.isfinite(a[:, 0])]
        idx = np.clip(((a[:, 0] - self.t_lo) * self.scale).astype(np.int64), 0, self.bins - 1)
        if len(idx) and (idx[1:] >= idx[:-1]).all():  # rows in time order: a column's rows are one slice
            starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
            col = idx[starts]
            self._lo[col] = np.fmin(self._lo[col], np.fmin.reduceat(a[:, 1:], starts))
            self._hi[col] = np.fmax(self._hi[col], np.fmax.reduceat(a[:, 1:], starts))
            self._n[col] += np.diff(np.r_[starts, len(idx)])
            return
        np.fmin.at(self._lo, idx, a[:, 1:])  # fmin/fmax: NaN samples do not erase a column
        np.fmax.at(self._hi, idx, a[:, 1:])
        self._n += np.bincount(idx, minlength=self.bins)

    def series(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(t, {key: y}): the samples, or for an envelope each column's min then max at the
        column's centre (a line through them draws the band an undecimated plot would)."""
        self._flush()
        if self._lo is None:
            a = np.concatenate(self._raw) if self._raw else np.zeros((0, len(self.keys) + 1))
            return a[:, 0], {k: a[:, i + 1] for i, k in enumerate(self.keys)}
        assert self._hi is not None and self._n is not None
        used = self._n > 0
        centres = self.t_lo + (np.nonzero(used)[0] + 0.5) / self.scale if self.scale else np.zeros(int(used.sum()))
        t = np.repeat(centres, 2)
        out = {}
        for i, k in enumerate(self.keys):
            y = np.column_stack((self._lo[used, i], self._hi[used, i])).ravel()
            y[~np.isfinite(y)] = np.nan
            out[k] = y
        return t, out


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _floats(cols: dict[str, np.ndarray], key: str, n: int) -> np.ndarray:
    """A column as float64, as Trace takes values: NaN where the key is missing, null or not a
    number."""
    v = cols.get(key)
    if v is None:
        return np.full(n, np.nan)
    if v.dtype.kind in "biuf":
        return v.astype(np.float64)
    return np.array([_number(x) for x in v.tolist()], dtype=np.float64)


@dataclass
class Window:
    """One regenerative window (log times, s)."""

    start: float
    end: float  # its last regenerative sample; with cut, the last of the rows kept around it
    energy: float = 0.0  # J: P_rec integrated over its samples
    cut: bool = False  # longer than the rows kept: `end` is where they stop


class RegenWindow:
    """The regenerative windows of a run, found as the truth streams in a block at a time: runs of
    samples with the regen flag set and P_rec > 0 (the machine regenerates and the bus gains),
    gaps up to `gap_s` bridged, each with its energy (P_rec times the time since the sample
    before, over its samples). Keeps how many there were and the one that recovered the most
    energy (the first of equals); the window still open at a block's end carries over."""

    def __init__(self, gap_s: float) -> None:
        self.count = 0
        self.best: Window | None = None
        self._gap = gap_s
        self._open: Window | None = None
        self._t_prev: float | None = None

    def add(self, t: np.ndarray, p_rec: np.ndarray, on: np.ndarray) -> None:
        """A block of truth samples in order: log times, P_rec, regenerative or not."""
        if not len(t):
            return
        dt = np.diff(t, prepend=t[0] if self._t_prev is None else self._t_prev)
        self._t_prev = float(t[-1])
        idx = np.flatnonzero(on)
        if not idx.size:
            return
        t_on, energy = t[idx], p_rec[idx] * dt[idx]
        last = self._open.end if self._open is not None else -math.inf
        new = np.diff(t_on, prepend=last) > self._gap  # True: starts a window
        group = np.cumsum(new)  # 0: the samples that continue the open window
        sums = np.bincount(group, weights=energy)
        ends = np.r_[np.flatnonzero(new)[1:] - 1, len(t_on) - 1]  # each new window's last sample
        if self._open is not None and not new[0]:
            self._open.energy += float(sums[0])
            self._open.end = float(t_on[np.flatnonzero(new)[0] - 1] if new.any() else t_on[-1])
        for g, (a, b) in enumerate(zip(np.flatnonzero(new), ends), start=1):
            self._close()
            self.count += 1
            self._open = Window(float(t_on[a]), float(t_on[b]), float(sums[g]))

    def finish(self) -> Window | None:
        """At the end of the log: the most energetic window, None if there was none."""
        self._close()
        return self.best

    def _close(self) -> None:
        if self._open is not None and (self.best is None or self._open.energy > self.best.energy):
            self.best = self._open
        self._open = None


class WindowRows:
    """The raw rows of some streams around one window, read in a second look at that stretch of
    the log: from `margin_s` before its start to `margin_s` after its end, and the row before
    (so a held signal's step starts at the edge), at most `limit` rows a stream; a stream with
    more is cut where its kept rows stop. So the zoom plots samples even where the whole-run
    traces became envelopes."""

    def __init__(self, window: Window, streams: dict[str, tuple[str, ...]], margin_s: float, limit: int) -> None:
        self.lo, self.hi = window.start - margin_s, window.end + margin_s
        self._keys, self._limit = streams, limit
        self._before: dict[str, np.ndarray] = {}
        self._rows: dict[str, list[np.ndarray]] = {name: [] for name in streams}
        self._kept = dict.fromkeys(streams, 0)
        self.dropped: dict[str, float] = {}  # the cut streams: time of their first row not kept

    def add(self, stream: str, a: np.ndarray) -> None:
        """A block of the stream's rows (t first), in time order."""
        t = a[:, 0]
        if not self._kept[stream]:
            before = np.flatnonzero(t < self.lo)
            if before.size:
                self._before[stream] = a[before[-1]]
        inside = a[(t >= self.lo) & (t <= self.hi)]
        room = self._limit - self._kept[stream] - (stream in self._before)
        if len(inside) > room:
            room = max(room, 0)
            self.dropped.setdefault(stream, float(inside[room, 0]))
            inside = inside[:room]
        self._rows[stream].append(inside)
        self._kept[stream] += len(inside)

    def traces(self) -> dict[str, Trace]:
        out = {}
        for name, keys in self._keys.items():
            tr = Trace(keys, 0.0, 0.0, 1, self._limit)
            if name in self._before:
                tr.add_rows(self._before[name][None, :])
            for rows in self._rows[name]:
                tr.add_rows(rows)
            out[name] = tr
        return out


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


# ---------------------------------------------------------------------------- one run


@dataclass
class RunData:
    """What the report takes from one log."""

    path: Path
    label: str  # controller label: legends and columns
    controller: str  # controller name (ladrc, pi, ...)
    plan: str
    complete: bool
    truncated_bytes: int
    damaged: str
    ledger_final: dict[str, Any] | None  # the final=1 record exactly as logged, else the last
    ledger_is_final: bool
    pacing_final: dict[str, Any] | None
    events: list[dict[str, Any]]
    bus: list[CycleStats]
    e2e: dict[str, Counter]  # message -> e2e status name -> frames (from /can/decoded)
    frames_tx: int
    frames_rx: int
    error_frames: int
    run_end: dict[str, str]
    truth: Trace
    ledger: Trace
    ecu: Trace
    t_offset: float  # log time (s) of plant time 0: plots use log time - t_offset
    t_end: float  # plant time of the last truth record (or the log's span)
    U_br: float
    u_dc_ref: float
    dbc: str  # where the cycle times came from
    zoom_truth: Trace  # raw rows around its most energetic regenerative window (RegenWindow)
    zoom_ecu: Trace
    regen: tuple[float, float] | None  # plant times of its most energetic regenerative window, None if none
    regen_energy: float  # J recovered in that window (P_rec over its samples)
    regen_count: int  # regenerative windows in the run
    created: str  # when the log was opened, "YYYY-MM-DD HH:MM UTC" ("" if it does not say)
    assertions: list[dict[str, Any]] = field(default_factory=list)
    verdict: str = ""
    metrics: dict[str, Any] = field(default_factory=dict)  # of the verdict event (= hil run --json)

    @property
    def truncated(self) -> bool:
        return not self.complete or bool(self.damaged)

    def problem(self) -> str:
        """One phrase for a truncated or damaged log ("" if it is whole)."""
        if self.damaged:
            return f"damaged ({self.damaged}); reported up to the last good chunk"
        if not self.complete:
            return (f"truncated: not closed by its writer, {self.truncated_bytes} bytes after the last "
                    f"complete record dropped; reported up to t = {self.t_end:.3f} s")
        return ""


def _meta(log: RunLog, record: str, key: str) -> Any:
    """A metadata value: RunLogger JSON-encodes non-strings, so decode what parses."""
    raw = log.metadata.get(record, {}).get(key)
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except (TypeError, ValueError):
        return raw


def _plan_name(log: RunLog) -> str:
    for rec, key in (("run", "plan"), ("run", "plan_name"), ("plan", "name")):
        v = _meta(log, rec, key)
        if isinstance(v, str) and v:
            return v
    text = _meta(log, "plan", "text")
    if isinstance(text, str):  # the plan YAML itself
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError:
            doc = None
        if isinstance(doc, dict) and isinstance(doc.get("name"), str):
            return doc["name"]
    return ""


def _controller(log: RunLog) -> tuple[str, str]:
    """(label, name) from the metadata; ("", "") if the runner did not write them."""
    label = name = ""
    for rec, key in (("run", "controller"), ("run", "controller_label"), ("controller", "label"),
                     ("run", "label")):
        v = _meta(log, rec, key)
        if isinstance(v, str) and v:
            label = v
            break
    for rec, key in (("run", "controller_name"), ("controller", "name")):
        v = _meta(log, rec, key)
        if isinstance(v, str) and v:
            name = v
            break
    return label or name, name or label


def _created(log: RunLog) -> str:
    """The log's creation time (the logger's `sbw_hil_log.created_utc`) to the minute, UTC."""
    raw = _meta(log, "sbw_hil_log", "created_utc")
    if not isinstance(raw, str) or not raw:
        return ""
    try:
        when = datetime.fromisoformat(raw)
    except ValueError:
        return raw
    if when.tzinfo is not None:
        when = when.astimezone(timezone.utc)
    return when.strftime("%Y-%m-%d %H:%M UTC")


def _param(log: RunLog, name: str, default: float) -> float:
    for record in ("params", "parameters"):  # the runner's name, then docs/logs.md's example
        v = _number(_meta(log, record, name))
        if math.isfinite(v):
            return v
    return default


def _cycle_table(log: RunLog) -> tuple[dict[int, tuple[str, int]], str]:
    """frame id -> (name, cycle ms) from the DBC the run used (attachment, then metadata),
    else the packaged one."""
    from hil.contract import ContractError, load_contract

    text, source = None, "packaged dbc/sbw_hil.dbc"
    for name, data in log.attachments.items():
        if name.lower().endswith(".dbc"):
            text, source = data.decode("utf-8", "replace"), f"attachment {name}"
            break
    if text is None:
        v = _meta(log, "dbc", "text")
        if isinstance(v, str):
            text, source = v, "metadata dbc"
    contract = None
    if text is not None:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "run.dbc"
            p.write_text(text)
            try:
                contract = load_contract(p)
            except ContractError:
                source = f"packaged dbc/sbw_hil.dbc ({source} does not load)"
    if contract is None:
        contract = load_contract()
    return {m.frame_id: (m.name, m.cycle_ms) for m in contract.messages}, source


def read_run(path: Path, options: ReportOptions | None = None) -> RunData:
    """Read what the report needs from one log in one pass. Raises ReportError for a file that
    is missing or not MCAP; a truncated or damaged log reads up to its last good chunk."""
    opt = options or ReportOptions()
    path = Path(path)
    log = _open(path)
    cycles, dbc_source = _cycle_table(log)
    scan = _Scan(log, cycles, opt)
    # every topic in one pass, a block at a time with numpy; events and pacing as logged
    handlers = {TOPIC_TRUTH: scan.truth_block, TOPIC_LEDGER: scan.ledger_block, TOPIC_ECU_STATUS: scan.ecu_block,
                TOPIC_PACING: scan.pacing_block, TOPIC_EVENTS: scan.event_block, TOPIC_FRAMES: scan.frame_block}
    decoded = [t for t in log.topics if t.startswith(TOPIC_DECODED_PREFIX)]
    fields = {TOPIC_FRAMES: FRAME_FIELDS} | {t: DECODED_FIELDS for t in decoded}  # not a frame's data, nor names
    for topic, block in log.iter_blocks(list(handlers) + decoded, records=True, fields=fields):
        if topic in handlers:
            handlers[topic](block)
        else:
            scan.decoded_block(topic[len(TOPIC_DECODED_PREFIX):], _columns_of(block))
    use_status = bool(scan.ecu.count or not scan.ecu_fallback.count)
    label, name = _controller(log)
    ecu_type = scan.ecu_type if use_status else scan.ecu_type_decoded
    if not name and ecu_type is not None:
        from hil.contract import ControllerType

        try:
            name = ControllerType(ecu_type).name.lower()
        except ValueError:
            pass
    offset = scan.t_offset if scan.t_offset is not None else scan.t_lo
    end = (scan.t_plant_last if math.isfinite(scan.t_plant_last) else scan.t_hi) - offset
    best = scan.window.finish()
    zoom = scan.zoom(log, best, use_status)
    run = RunData(
        path=path, label=label or name or path.stem, controller=name or label or "?",
        plan=_plan_name(log), complete=log.complete, truncated_bytes=log.truncated_bytes,
        damaged=log.damaged, ledger_final=scan.ledger_final or scan.ledger_last,
        ledger_is_final=scan.ledger_final is not None, pacing_final=scan.pacing_final or scan.pacing_last,
        events=scan.events, bus=sorted(scan.bus.values(), key=lambda s: (s.frame_id, s.direction)), e2e=scan.e2e,
        frames_tx=scan.frames["tx"], frames_rx=scan.frames["rx"], error_frames=scan.error_frames,
        run_end=dict(log.metadata.get("run_end", {})), truth=scan.truth, ledger=scan.ledger,
        ecu=scan.ecu if use_status else scan.ecu_fallback, t_offset=offset, t_end=end,
        U_br=_param(log, "bus.U_br", U_BR_DEFAULT), u_dc_ref=_param(log, "bus.u_dc_ref", U_DC_REF_DEFAULT),
        dbc=dbc_source, zoom_truth=zoom["truth"], zoom_ecu=zoom["ecu"],
        regen=(best.start - offset, best.end - offset) if best is not None else None,
        regen_energy=best.energy if best is not None else 0.0, regen_count=scan.window.count, created=_created(log),
    )
    run.assertions = [_assertion(e) for e in scan.events if e.get("kind") in ASSERTION_KINDS]
    run.verdict = _verdict(run)
    for a in run.assertions:
        a["result"] = INCOMPLETE if run.verdict == INCOMPLETE else _result(a)
    for e in reversed(scan.events):
        if e.get("kind") == "verdict" and isinstance(e.get("metrics"), dict):
            run.metrics = e["metrics"]
            break
    return run


def _open(path: Path) -> RunLog:
    if not path.exists():
        raise ReportError(f"{path}: no such file")
    if path.is_dir():
        raise ReportError(f"{path}: is a directory, not a log")
    try:
        return open_log(path)
    except LogReadError as exc:
        raise ReportError(str(exc)) from None
    except OSError as exc:
        raise ReportError(f"{path}: {exc.strerror or exc}") from None


class _Scan:
    """What read_run gathers from the blocks of one log (RunLog.iter_blocks), topic by topic."""

    def __init__(self, log: RunLog, cycles: dict[int, tuple[str, int]], opt: ReportOptions) -> None:
        if log.chunks:
            # times relative to the log's first message, in integer ns first: a UTC log time in
            # float64 s keeps only ~0.2 us
            self.ns0 = min(c.message_start_time for c in log.chunks)
            self.t_lo = 0.0
            self.t_hi = (max(c.message_end_time for c in log.chunks) - self.ns0) * 1e-9
        else:
            self.ns0 = 0
            self.t_lo = self.t_hi = 0.0
        self.opt = opt
        self.cycles = cycles
        self.truth = self._trace(TRUTH_KEYS + ("T_exc",))
        self.ledger = self._trace(LEDGER_KEYS)
        self.ecu = self._trace(ECU_KEYS)
        self.ecu_fallback = self._trace(ECU_KEYS)  # from /can/decoded/EcuStatus if no /ecu/status
        self.window = RegenWindow(WINDOW_GAP_S)
        self.bus: dict[tuple[int, str], CycleStats] = {}
        self.e2e: dict[str, Counter] = {}
        self.events: list[dict[str, Any]] = []
        self.ledger_last = self.ledger_final = self.pacing_last = self.pacing_final = None
        self.frames: Counter = Counter()
        self.error_frames = 0
        self.t_offset: float | None = None
        self.t_plant_last = math.nan
        self.ecu_type: int | None = None  # the last controller type of /ecu/status
        self.ecu_type_decoded: int | None = None  # ... of the decoded EcuStatus frames

    def _trace(self, keys: tuple[str, ...]) -> Trace:
        return Trace(keys, self.t_lo, self.t_hi, self.opt.bins, self.opt.raw_limit)

    def _t(self, cols: dict[str, np.ndarray]) -> np.ndarray:
        return (cols[LOG_TIME_COLUMN] - self.ns0) * 1e-9

    def frame_block(self, block: Any) -> None:
        """Frame counts and each message's cycle statistics, a block of frames at a time."""
        cols = _columns_of(block)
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

    def decoded_block(self, name: str, cols: dict[str, np.ndarray]) -> None:
        """E2E status counts; EcuStatus also the ECU trace's fallback (older logs: no /ecu/status)."""
        counts = self.e2e.get(name)
        if counts is None:
            counts = self.e2e[name] = Counter()
        if "e2e" not in cols and "e2e_status" in cols:  # CDR: count the codes, then name them
            codes, n = np.unique(cols["e2e_status"], return_counts=True)
            found = sorted(zip(status_names(codes).tolist(), n.tolist()))  # by name, as np.unique of names
        else:
            status = cols.get("e2e", np.full(len(cols[LOG_TIME_COLUMN]), "", dtype=str))
            found = zip(*np.unique(status, return_counts=True))
        for s, n in found:
            counts[str(s)] += int(n)
        if name == "EcuStatus":
            self.ecu_fallback.add_rows(self.ecu_frame_rows(cols))
            n = len(cols[LOG_TIME_COLUMN])
            self.ecu_type_decoded = _last_int(_floats(cols, "ControllerType", n), self.ecu_type_decoded)

    def truth_block(self, block: Any) -> None:
        cols = _columns_of(block)
        t, rows = self.truth_rows(cols)
        if not len(t):
            return
        if self.t_offset is None:  # log time of plant time 0 (realtime logs run on CLOCK_MONOTONIC)
            plant_t = _number(cols["t"][0]) if "t" in cols else math.nan
            self.t_offset = float(t[0]) - plant_t if math.isfinite(plant_t) else float(t[0])
        self.truth.add_rows(rows)
        self.window.add(t, *_regen(rows))
        self.t_plant_last = float(t[-1])

    def truth_rows(self, cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(t, rows): the truth trace's rows, t then TRUTH_KEYS then T_exc = P_SAT_ava / |omega_m|
        (0 below OMEGA_MIN, where it is not defined)."""
        t = self._t(cols)
        n = len(t)
        vals = {k: _floats(cols, k, n) for k in TRUTH_KEYS}
        om = np.abs(vals["omega_m"])
        with np.errstate(invalid="ignore", divide="ignore"):
            t_exc = np.where(om >= OMEGA_MIN, vals["P_SAT_ava"] / om, 0.0)
        return t, np.column_stack([t, *vals.values(), t_exc])

    def ecu_rows(self, cols: dict[str, np.ndarray]) -> np.ndarray:
        """/ecu/status rows: t, then ECU_KEYS (older logs: the DBC's names)."""
        t = self._t(cols)
        n = len(t)
        dist = "leso_disturbance" if "leso_disturbance" in cols else "LesoDisturbance"
        volt = "leso_bus_voltage" if "leso_bus_voltage" in cols else "LesoBusVoltage"
        return np.column_stack((t, _floats(cols, dist, n), _floats(cols, "control_action", n), _floats(cols, volt, n)))

    def ecu_frame_rows(self, cols: dict[str, np.ndarray]) -> np.ndarray:
        """Decoded EcuStatus rows in the layout of ecu_rows (the frame carries no control action)."""
        t = self._t(cols)
        n = len(t)
        return np.column_stack((t, _floats(cols, "LesoDisturbance", n), np.full(n, np.nan),
                                _floats(cols, "LesoBusVoltage", n)))

    def ecu_block(self, block: Any) -> None:
        """/ecu/status: the ECU's quantities (leso_disturbance, controller_type, ...)."""
        cols = _columns_of(block)
        self.ecu.add_rows(self.ecu_rows(cols))
        self.ecu_type = _last_int(_floats(cols, "controller_type", len(cols[LOG_TIME_COLUMN])), self.ecu_type)

    def ledger_block(self, block: Any) -> None:
        cols = _columns_of(block)
        t = self._t(cols)
        self.ledger.add_rows(np.column_stack([t] + [_floats(cols, k, len(t)) for k in LEDGER_KEYS]))
        self.ledger_last, self.ledger_final = _last_and_final(block, self.ledger_last, self.ledger_final)

    def pacing_block(self, block: Any) -> None:
        self.pacing_last, self.pacing_final = _last_and_final(block, self.pacing_last, self.pacing_final)

    def event_block(self, block: Any) -> None:
        self.events += _records_of(block)

    def zoom(self, log: RunLog, best: Window | None, use_status: bool) -> dict[str, Trace]:
        """The raw truth and ECU rows around the most energetic regenerative window, read again
        from the chunks that hold them (WindowRows); a window longer than the rows kept ends
        where they stop (best.end, best.cut)."""
        streams = {"truth": TRUTH_KEYS + ("T_exc",), "ecu": ECU_KEYS}
        if best is None:
            return {name: Trace(keys, 0.0, 0.0, 1, self.opt.raw_limit) for name, keys in streams.items()}
        rows = WindowRows(best, streams, WINDOW_MARGIN_S, self.opt.raw_limit)
        ecu_topic = TOPIC_ECU_STATUS if use_status else TOPIC_DECODED_PREFIX + "EcuStatus"
        span = [self.ns0 + round(x * 1e9) for x in (rows.lo, rows.hi)]
        for topic, block in log.iter_blocks([TOPIC_TRUTH, ecu_topic], records=True, start_ns=span[0], end_ns=span[1]):
            cols = _columns_of(block)
            if topic == TOPIC_TRUTH:
                rows.add("truth", self.truth_rows(cols)[1])
            else:
                rows.add("ecu", self.ecu_rows(cols) if use_status else self.ecu_frame_rows(cols))
        traces = rows.traces()
        if rows.dropped:  # the zoom ends where the kept rows stop: at the last regenerative sample before
            t, ys = traces["truth"].series()
            _, on = _regen(np.column_stack([t] + [ys[k] for k in TRUTH_KEYS]))
            t_on = t[on & (t < min(rows.dropped.values()))]
            best.end, best.cut = (float(t_on[-1]) if t_on.size else best.start), True
        return traces


def _regen(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P_rec, regenerative) of truth rows: the regen flag set and P_rec > 0."""
    p_rec, flag = rows[:, 1 + TRUTH_KEYS.index("P_rec")], rows[:, 1 + TRUTH_KEYS.index("regen")]
    return p_rec, (np.nan_to_num(flag) != 0) & (p_rec > 0)


def _last_int(v: np.ndarray, before: int | None) -> int | None:
    """The last finite value of v as an int, else `before`."""
    finite = v[np.isfinite(v)]
    return int(finite[-1]) if finite.size else before


def _columns_of(block: Any) -> dict[str, np.ndarray]:
    """A block of RunLog.iter_blocks(records=True) as columns (a JSON channel's records too)."""
    if not isinstance(block, list):
        return block
    cols = columns([rec for _, rec in block])
    cols[LOG_TIME_COLUMN] = np.array([ns for ns, _ in block], dtype=np.int64)
    return cols


def _records_of(block: Any) -> list[dict[str, Any]]:
    """A block's records as logged (a CDR channel's: a dict of Python values per row)."""
    if isinstance(block, list):
        return [rec for _, rec in block]
    return [_row(block, i) for i in range(len(block[LOG_TIME_COLUMN]))]


def _row(cols: dict[str, np.ndarray], i: int) -> dict[str, Any]:
    return {k: v[i].tolist() for k, v in cols.items() if k != LOG_TIME_COLUMN}


def _last_and_final(block: Any, last: Any, final: Any) -> tuple[Any, Any]:
    """(last record, last record with `final` set) as logged, after the block (`last`, `final`:
    so far)."""
    if isinstance(block, list):
        return block[-1][1], next((rec for _, rec in reversed(block) if rec.get("final")), final)
    finals = np.flatnonzero(block["final"].astype(bool)) if "final" in block else []
    return _row(block, len(block[LOG_TIME_COLUMN]) - 1), _row(block, int(finals[-1])) if len(finals) else final


def _assertion(e: dict[str, Any]) -> dict[str, Any]:
    """An assertion event; the runner puts the check's name in `detail` and no `name` field."""
    if "name" in e:
        return e
    return {**e, "name": e.get("detail", ""), "detail": ""}


def _verdict(run: RunData) -> str:
    """The run's verdict event (the last one), as logged; INCOMPLETE for a plan run's log that
    has none: whatever its assertions say, the run did not finish writing its verdict. "-" for
    a log that is not a plan run's (no plan, no assertions, whole)."""
    for e in reversed(run.events):
        if e.get("kind") == "verdict":
            text = str(e.get("verdict") or e.get("detail") or "").strip().lower()
            word = text.split()[0] if text else ""
            passed = e.get("passed")
            if word not in VERDICTS and isinstance(passed, bool):  # an older log: only `passed`
                word = "pass" if passed else "fail"
            if word == "pass" and passed is False:  # an event that contradicts itself
                return "UNKNOWN"
            return word.upper() if word in VERDICTS else f"UNKNOWN ({text})" if text else "UNKNOWN"
    if run.plan or run.assertions or run.truncated or _aborted(run):
        return INCOMPLETE
    return "-"


def _result(a: dict[str, Any]) -> str:
    """An assertion event's result: its `status`; an older event's `passed`. PASS only when the
    event says pass and nothing in it says otherwise."""
    passed = a.get("passed")
    status = str(a.get("status") or "").lower()
    if not status and isinstance(passed, bool):
        status = "pass" if passed else "fail"
    if status not in ASSERTION_RESULTS or (status == "pass" and passed is False):
        return "UNKNOWN"
    return status.upper()


def _aborted(run: RunData) -> str:
    """The log_aborted event's detail (the exception that ended the run), "" without one."""
    return next((str(e.get("detail", "")) for e in run.events if e.get("kind") == "log_aborted"), "")


def assertion_counts(run: RunData) -> dict[str, int]:
    """Assertion results by kind: pass, fail, inconclusive, incomplete (and unknown, if any)."""
    counts = Counter(str(a.get("result", "")).lower() for a in run.assertions)
    return {k: counts.pop(k, 0) for k in (*ASSERTION_RESULTS, "incomplete")} | dict(counts)


def incomplete_reason(run: RunData) -> str:
    """Why a run's verdict is INCOMPLETE, as a phrase."""
    why = _aborted(run)
    if why:
        return f"the run ended by {why}"
    if run.truncated:
        return "the log was cut short"
    return "the run did not log one"


# ---------------------------------------------------------------------------- tables


@dataclass
class Table:
    """A report table: raw values (as logged) in rows; markdown() formats them."""

    title: str
    columns: list[str]
    rows: list[list[Any]]
    note: str = ""

    def markdown(self) -> str:
        # numbers right-aligned, text left (GitHub renders the alignment row)
        numeric = [bool(self.rows) and all(isinstance(r[i], (int, float)) or r[i] is None for r in self.rows)
                   for i in range(len(self.columns))]
        out = ["| " + " | ".join(_cell(c) for c in self.columns) + " |",
               "|" + "|".join("---:" if num else "---" for num in numeric) + "|"]
        out += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in self.rows]
        return "\n".join(out)

    def column(self, name: str) -> list[Any]:
        i = self.columns.index(name)
        return [r[i] for r in self.rows]

    def row(self, first: Any) -> list[Any]:
        """The row whose first cell is `first`."""
        for r in self.rows:
            if r[0] == first:
                return r
        raise KeyError(first)


def fmt(v: Any) -> str:
    """How a value appears in the Markdown: floats to 6 significant digits (report.json and
    ReportResult.tables keep them exact)."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def _cell(v: Any) -> str:
    return fmt(v).replace("|", "\\|").replace("\n", " ")


def _energy_table(runs: list[RunData], names: list[str]) -> Table:
    keys = [k for k, _, _ in ENERGY_ROWS]
    extra: list[str] = []  # keys a newer ledger has and this table does not know yet
    for r in runs:
        for k in r.ledger_final or {}:
            if k not in keys and k not in extra and k != "final":
                extra.append(k)
    rows = []
    for k, unit, meaning in ENERGY_ROWS + tuple((k, "", "") for k in extra):
        rows.append([k, unit, meaning] + [(r.ledger_final or {}).get(k) for r in runs])
    notes = [f"{n}: the last periodic ledger record (the log has no final one)"
             for n, r in zip(names, runs) if r.ledger_final is not None and not r.ledger_is_final]
    notes += [f"{n}: no ledger logged" for n, r in zip(names, runs) if r.ledger_final is None]
    return Table("Energy accounting, eq (16) and after", ["term", "unit", "meaning"] + names, rows,
                 "; ".join(notes))


def _runs_table(runs: list[RunData], names: list[str]) -> Table:
    rows = []
    for n, r in zip(names, runs):
        counts = assertion_counts(r)
        judged = r.verdict != INCOMPLETE
        rows.append([n, r.path.name, r.plan or "—", r.controller, r.t_end,
                     "yes" if not r.truncated else "NO (truncated)", r.verdict]
                    + [counts[k] if judged else None for k in ASSERTION_RESULTS])
    return Table("Runs", ["run", "log", "plan", "controller", "duration s", "complete", "verdict",
                          *ASSERTION_RESULTS], rows)


# The assertion table: what an assertion event carries (docs/logs.md, "Verdict and assertion
# events"), then the fields only some writers add (shown when an event has them).
ASSERTION_COLUMNS = ("run", "assertion", "controller", "status", "value", "op", "limit", "unit", "reason")
ASSERTION_OPTIONAL = ("controller", "op", "unit")


def _assertion_table(runs: list[RunData], names: list[str]) -> Table:
    rows = []
    for n, r in zip(names, runs):
        for a in r.assertions:
            cells = {"run": n, "assertion": a.get("name", a.get("detail", "")), "controller": a.get("controller") or "",
                     "status": a["result"], "value": a.get("value"), "op": a.get("op") or "", "limit": a.get("limit"),
                     "unit": a.get("unit") or "", "reason": a.get("reason") or a.get("detail", "")}
            rows.append(cells)
    columns = [c for c in ASSERTION_COLUMNS if c not in ASSERTION_OPTIONAL or any(row[c] for row in rows)]
    return Table("Assertions", columns, [[row[c] for c in columns] for row in rows])


# Verdict metrics that are ledger terms under another name.
METRIC_LEDGER = {"ledger_residual": "residual", "ledger_residual_rel": "residual_rel"}
LEDGER_REL = 1e-11  # the ledger record has 12 significant digits, the verdict's metrics all 17


def _metrics_table(runs: list[RunData], names: list[str]) -> Table:
    keys: list[str] = []
    for r in runs:
        keys += [k for k in r.metrics if k not in keys]
    return Table("Run metrics (verdict event, as `hil run --json` prints them)", ["metric"] + names,
                 [[k] + [r.metrics.get(k) for r in runs] for k in keys])


def ledger_mismatches(run: RunData) -> list[str]:
    """Verdict metrics that differ from the final ledger record by more than its rounding."""
    out = []
    led = run.ledger_final or {}
    for k, v in run.metrics.items():
        lk = METRIC_LEDGER.get(k, k)
        w = led.get(lk)
        if not isinstance(v, (int, float)) or not isinstance(w, (int, float)) or isinstance(v, bool):
            continue
        if abs(v - w) > LEDGER_REL * max(abs(v), abs(w)) + 1e-15:
            out.append(f"{k} {v!r} (metrics) vs {w!r} (ledger)")
    return out


def _pacing_table(runs: list[RunData], names: list[str]) -> Table:
    keys = list(PACING_KEYS)
    for r in runs:
        for k in r.pacing_final or {}:
            if k not in keys and k != "final":
                keys.append(k)
    rows = [[k] + [(r.pacing_final or {}).get(k) for r in runs] for k in keys]
    rows = [row for row in rows if any(v is not None for v in row[1:])]  # keys no run logged
    rows += [["frames tx"] + [r.frames_tx for r in runs], ["frames rx"] + [r.frames_rx for r in runs],
             ["frames logged (run_end)"] + [_int(r.run_end.get("frames_logged")) for r in runs],
             ["error frames"] + [r.error_frames for r in runs],
             ["E2E errors on the bus (decoded frames)"] + [_e2e_errors(r) if r.e2e else None for r in runs],
             ["E2E errors at the receiver (metric e2e_errors)"] + [r.metrics.get("e2e_errors") for r in runs]]
    return Table("Pacing and bus totals", ["statistic"] + names, rows)


def _int(v: Any) -> int | None:
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def _e2e_errors(r: RunData) -> int:
    return sum(n for counts in r.e2e.values() for status, n in counts.items() if status not in E2E_OK)


def _bus_table(runs: list[RunData], names: list[str]) -> Table:
    rows = []
    for n, r in zip(names, runs):
        for s in r.bus:
            counts = r.e2e.get(s.name, Counter()) if s.name else Counter()
            bad = {k: v for k, v in counts.items() if k not in E2E_OK}
            rows.append([n, s.name or "(not in DBC)", f"0x{s.frame_id:03X}", s.direction,
                         s.cycle_ms or "event", s.count, s.mean_ms, s.min_ms, s.max_ms, s.gaps,
                         sum(bad.values()), ", ".join(f"{k} {v}" for k, v in sorted(bad.items()))])
    return Table("Cycle times per message (frame log) against the DBC",
                 ["run", "message", "id", "dir", "DBC cycle ms", "frames", "period mean ms",
                  "min ms", "max ms", "gaps > 1.5 cycles", "E2E errors", "E2E statuses"], rows)


def _names(runs: list[RunData]) -> list[str]:
    """Legend names: the controller label, with the log's name where labels repeat."""
    seen = Counter(r.label for r in runs)
    return [r.label if seen[r.label] == 1 else f"{r.label} ({r.path.stem})" for r in runs]


# ---------------------------------------------------------------------------- the report


@dataclass
class ReportResult:
    files: list[Path]  # every file written: report.md, report.json, the PNGs
    markdown_path: Path
    tables: dict[str, Table]  # runs, assertions, energy, metrics, pacing, bus; values exactly as logged
    runs: list[RunData] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # one per truncated or damaged log


def make_report(logs: list[Path], out_dir: Path, options: ReportOptions | None = None) -> ReportResult:
    """Tables, PNG plots and report.md (+ report.json) for the logs in out_dir. Every log is
    read before anything is written, so a bad one (ReportError) leaves out_dir untouched."""
    opt = options or ReportOptions()
    if not logs:
        raise ReportError("no logs given")
    runs = [read_run(Path(p), opt) for p in logs]
    names = _names(runs)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    tables = {
        "runs": _runs_table(runs, names),
        "assertions": _assertion_table(runs, names),
        "energy": _energy_table(runs, names),
        "metrics": _metrics_table(runs, names),
        "pacing": _pacing_table(runs, names),
        "bus": _bus_table(runs, names),
    }
    plots = _figures.build(runs, names, opt)
    figs = list(zip(plots, _figures.save_all(plots, out_dir, opt.dpi)))

    warnings = [f"{r.path}: {r.problem()}" for r in runs if r.truncated]  # one line each, for the CLI
    md = _markdown(runs, names, tables, figs, opt)
    md_path = out_dir / "report.md"
    md_path.write_text(md)
    json_path = out_dir / "report.json"
    json_path.write_text(json.dumps(json_safe(_json(runs, names)), indent=1, default=str) + "\n")
    files = [md_path, json_path] + [p for _, p in figs]
    return ReportResult(files, md_path, tables, runs, warnings)


def _json(runs: list[RunData], names: list[str]) -> dict[str, Any]:
    """Exact values (as logged) for machines: compare with `hil run --json`."""
    out = []
    for n, r in zip(names, runs):
        out.append({
            "name": n, "log": str(r.path), "plan": r.plan, "controller": r.controller, "label": r.label,
            "complete": not r.truncated, "problem": r.problem(), "verdict": r.verdict,
            "duration_s": r.t_end, "created": r.created, "regen_window": r.regen, "regen_windows": r.regen_count,
            "ledger": r.ledger_final, "ledger_is_final": r.ledger_is_final,
            "pacing": r.pacing_final, "assertions": r.assertions,
            "assertion_counts": assertion_counts(r), "metrics": r.metrics,
            "ledger_mismatches": ledger_mismatches(r),
            "frames": {"tx": r.frames_tx, "rx": r.frames_rx, "error": r.error_frames},
            "run_end": r.run_end, "dbc": r.dbc,
            "bus": [{**asdict(s), "mean_ms": s.mean_ms, "min_ms": s.min_ms, "max_ms": s.max_ms}
                    for s in r.bus],
            "e2e": {m: dict(c) for m, c in r.e2e.items()},
            "events": r.events,
        })
    return {"runs": out}


def _verdict_section(runs: list[RunData], names: list[str], table: Table) -> list[str]:
    md = ["## Verdict and assertions", "",
          "Each verdict is the run's `verdict` event as logged (docs/reports.md); a log without one "
          "is INCOMPLETE, and so are its assertions. INCONCLUSIVE: nothing failed, but something "
          "could not be judged.", ""]
    for n, r in zip(names, runs):
        if r.verdict == INCOMPLETE:
            md += [f"> **{n}: incomplete.** The log has no verdict event: {incomplete_reason(r)}. Its "
                   f"{len(r.assertions)} logged assertion result(s) are in report.json as logged.", ""]
    md += [table.markdown(), ""] if table.rows else ["No assertion results in the logs (/events).", ""]
    return md


def _markdown(runs, names, tables, figs: list[tuple[_figures.Plot, Path]], opt: ReportOptions) -> str:
    plans = sorted({r.plan for r in runs if r.plan})
    title = f"Run report: {', '.join(plans)}" if plans else "Run report"
    md = [f"# {title}", "",
          f"{len(runs)} run{'s' if len(runs) != 1 else ''}: " + ", ".join(f"`{r.path.name}`" for r in runs)
          + ". Figures follow section 4 of the paper; tables give the values as logged. Exact values "
          "are in [report.json](report.json).", ""]
    for r in runs:
        if r.truncated:
            md += [f"> **Truncated log.** `{r.path.name}`: {r.problem()}.", ""]
    md += ["## Runs", "", tables["runs"].markdown(), ""]
    md += _verdict_section(runs, names, tables["assertions"])
    e = tables["energy"]
    md += ["## Energy accounting", "",
           "Final `/plant/ledger` record of each run (J; eta and capture in %). The balance closes as "
           "`E_SAT_ava - E_SAT_abs = dE_C + E_bat + E_L + E_cu + E_Fe + E_inv + E_mech + E_R + dE_kin "
           "+ dE_mag + E_dist + residual` (eq (16) with the terms it omits; docs/model.md).", ""]
    if e.note:
        md += [f"*{e.note}.*", ""]
    md += [e.markdown(), ""]
    m = tables["metrics"]
    if m.rows:
        md += ["### Run metrics", "",
               "The `metrics` of each run's `verdict` event: what `hil run --json` printed.", ""]
        for n, r in zip(names, runs):
            bad = ledger_mismatches(r)
            if bad:
                md += [f"> **{n}: metrics and final ledger disagree:** " + "; ".join(bad) + ".", ""]
        md += [m.markdown(), ""]
    md += ["## Figures", ""]
    stems = {plot.stem for plot, _ in figs}
    if not figs:
        md += ["No `/plant/truth` records and no ledger: nothing to plot.", ""]
    elif "fig5a_u_dc" not in stems:
        md += ["No `/plant/truth` records: no time plots.", ""]
    for plot, path in figs:
        md += [f"**{plot.caption[:1].upper()}{plot.caption[1:]}**", "", f"![{plot.stem}]({path.name})", ""]
        if plot.stem == "fig5a_u_dc" and "zoom_regen" not in stems:
            md += ["*No regenerative window (regen flag set and P_rec > 0) in the logs: no zoom.*", ""]
        if plot.stem == "fig5c_power" and "fig5d_leso" not in stems:
            md += ["*Fig. 5d: no `/ecu/status` or decoded EcuStatus records in the logs.*", ""]
    decimated = [n for r, n in zip(runs, names) if r.truth.binned]
    if decimated:
        md += [f"*Traces of {', '.join(decimated)} are drawn as min/max envelopes over {opt.bins} time "
               f"columns (more than {opt.raw_limit} samples); the zoom draws the samples around its window.*", ""]
    md += ["## Bus", "", tables["bus"].markdown(), "",
           "Cycle times: from the `/can/frames` timestamps against the DBC's GenMsgCycleTime ("
           + "; ".join(sorted({r.dbc for r in runs})) + "). E2E errors: decoded frames whose E2E "
           "status is not OK, INITIAL or OKSOMELOST, i.e. as they crossed the bus; faults injected at "
           "a receiver show only in its count (Pacing: metric e2e_errors).", ""]
    md += ["## Pacing", "", tables["pacing"].markdown(), ""]
    md += ["## Events", ""]
    for n, r in zip(names, runs):
        evs = [ev for ev in r.events if ev.get("kind") not in ASSERTION_KINDS]
        md += [f"### {n}", ""]
        if not evs:
            md += ["No events.", ""]
            continue
        kinds = Counter(str(ev.get("kind")) for ev in evs)
        md += [", ".join(f"{k}: {c}" for k, c in sorted(kinds.items())), ""]
        shown = Table("events", ["t s", "kind", "detail"],
                      [[_number(ev.get("t")) - r.t_offset, ev.get("kind"), ev.get("detail", "")]
                       for ev in evs[: opt.max_events]])
        md += [shown.markdown(), ""]
        if len(evs) > opt.max_events:
            md += [f"*{len(evs) - opt.max_events} more in report.json.*", ""]
    return "\n".join(md)
