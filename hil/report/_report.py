"""Run reports: tables and paper-style plots from one or more MCAP run logs.

    from hil.report import make_report
    res = make_report([Path("logs/ret/ladrc.mcap"), Path("logs/ret/pi.mcap")], Path("logs/ret-report"))
    res.markdown_path, res.files, res.tables["energy"]

What the report reads of a log is its digest (hil.logs.Digest): RunLogger gathers it as it
writes and attaches it at close, so a closed log is not scanned; an older, truncated or damaged
log, or a digest that does not parse, disagrees with the log or was built with other options, is
read in one streaming pass over the topics the report uses into a digest built by the same
classes, so both give the same report. Traces are decimated while they stream in: up to
`raw_limit` samples a trace is kept as is, beyond that it becomes a min/max envelope over
`bins` to 2 x `bins` time columns, so a 1800 s run at 1 kHz costs a few hundred kB of memory and
plots as fast as a 2 s one, and no pulse or peak is lost to the decimation. Table values are the logged records themselves (the final ledger record,
the final pacing record, the assertion and verdict events), never recomputed. The figures are
built in _figures.py. What the report contains and how its figures map to the paper:
docs/reports.md.
"""

from __future__ import annotations

import functools
import json
import math
import tempfile
from collections import Counter
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.contract import VALID_STATUSES
from hil.errors import ReportError
from hil.logs import (
    BINS,
    DECODED_FIELDS,
    DIGEST_ATTACHMENT,
    DIGEST_TOPICS,
    ECU_KEYS,
    FRAME_FIELDS,
    LEDGER_KEYS,
    ONSETS_KEPT,
    RAW_LIMIT,
    TOPIC_DECODED_PREFIX,
    TOPIC_ECU_STATUS,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_TRUTH,
    TRUTH_KEYS,
    TRUTH_TRACE,
    CycleStats,
    Digest,
    DigestError,
    LogReadError,
    RunLog,
    Trace,
    Window,
    columns_of,
    ecu_frame_rows,
    ecu_rows,
    json_safe,
    open_log,
    regen,
    truth_rows,
)

from ._drawing import Drawing

if TYPE_CHECKING:
    from ._figures import Saved

U_BR_DEFAULT = 13.6  # V, braking threshold of Table 3 (plant_rt.params BusParams.U_br)
U_DC_REF_DEFAULT = 12.0  # V, rated bus voltage
__all__ = [
    "ECU_KEYS",
    "LEDGER_KEYS",
    "TRUTH_KEYS",
    "CycleStats",
    "ReportOptions",
    "ReportResult",
    "RunData",
    "Table",
    "Trace",
    "Window",
    "WindowRows",
    "make_report",
    "read_run",
]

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
WINDOW_MARGIN_S = 0.5  # raw rows kept either side of the zoomed regenerative window (RegenWindow)


@dataclass(frozen=True)
class ReportOptions:
    bins: int = BINS  # envelope columns, at least (at most twice): more than the ~1000 px of an axis
    raw_limit: int = RAW_LIMIT  # a trace with at most this many samples is plotted sample by sample
    long_run_s: float = 60.0  # longer runs also get the Fig. 7/8 plots
    dpi: int = 100  # 900 px wide; 110 cost 12 % more to draw
    max_events: int = 50  # events listed per run in the Markdown (report.json: all the digest keeps)
    use_digest: bool = True  # False: scan every log even where its digest would do (tests, checks)



class WindowRows:
    """The raw rows of some streams around one window, read in a second look at that stretch of
    the log: from `margin_ns` before its start to `margin_ns` after its end, and the row before
    (so a held signal's step starts at the edge), at most `limit` rows a stream; a stream with
    more is cut where its kept rows stop. So the zoom plots samples even where the whole-run
    traces became envelopes."""

    def __init__(self, window: Window, streams: dict[str, tuple[str, ...]], margin_ns: int, limit: int) -> None:
        self.lo, self.hi = window.start - margin_ns, window.end + margin_ns
        self._keys, self._limit = streams, limit
        self._before: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._rows: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {name: [] for name in streams}
        self._kept = dict.fromkeys(streams, 0)
        self.dropped: dict[str, int] = {}  # the cut streams: log time (ns) of their first row not kept

    def add(self, stream: str, ns: np.ndarray, vals: np.ndarray) -> None:
        """A block of the stream's rows (log times ns, values), in time order."""
        if not self._kept[stream]:
            before = np.flatnonzero(ns < self.lo)
            if before.size:
                self._before[stream] = (ns[before[-1:]], vals[before[-1:]])
        inside = (ns >= self.lo) & (ns <= self.hi)
        ns, vals = ns[inside], vals[inside]
        room = self._limit - self._kept[stream] - (stream in self._before)
        if len(ns) > room:
            room = max(room, 0)
            self.dropped.setdefault(stream, int(ns[room]))
            ns, vals = ns[:room], vals[:room]
        self._rows[stream].append((ns, vals))
        self._kept[stream] += len(ns)

    def traces(self, ns0: int) -> dict[str, Trace]:
        """A Trace of the rows kept per stream, t = 0 at log time ns0."""
        out = {}
        for name, keys in self._keys.items():
            tr = Trace(keys, 1, self._limit)
            tr.ns0 = ns0
            if name in self._before:
                tr.add(*self._before[name])
            for ns, vals in self._rows[name]:
                tr.add(ns, vals)
            out[name] = tr
        return out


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
    source: str  # what was read: "digest" (the log's own) or "scan" (every chunk)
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
    # kind -> flag onsets logged past the digest's first ONSETS_KEPT of their kind: counted, not in `events`
    events_omitted: dict[str, int] = field(default_factory=dict)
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


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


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
    text, source = None, "packaged dbc/sbw_hil.dbc"
    for name, data in log.attachments.items():
        if name.lower().endswith(".dbc"):
            text, source = data.decode("utf-8", "replace"), f"attachment {name}"
            break
    if text is None:
        v = _meta(log, "dbc", "text")
        if isinstance(v, str):
            text, source = v, "metadata dbc"
    cycles, loaded = _dbc_cycles(text)
    if not loaded:
        source = f"packaged dbc/sbw_hil.dbc ({source} does not load)"
    return dict(cycles), source


@functools.lru_cache(maxsize=8)
def _dbc_cycles(text: str | None) -> tuple[tuple[tuple[int, tuple[str, int]], ...], bool]:
    """(frame id, (name, cycle ms)) of a DBC's messages, and whether this DBC loaded (else the
    packaged one's). A pure function of the text, kept: a plan's logs share one DBC, and
    parsing it (with its map) is most of the time to read a log that has a digest."""
    from hil.contract import ContractError, load_contract

    contract = None
    if text is not None:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "run.dbc"
            p.write_text(text)
            try:
                contract = load_contract(p)
            except ContractError:
                pass
    loaded = contract is not None or text is None
    if contract is None:
        contract = load_contract()
    return tuple((m.frame_id, (m.name, m.cycle_ms)) for m in contract.messages), loaded


def read_run(path: Path, options: ReportOptions | None = None) -> RunData:
    """Read what the report needs from one log: its digest if it has a usable one, else in one
    pass over its chunks. Raises ReportError for a file that is missing or not MCAP; a truncated
    or damaged log reads up to its last good chunk."""
    opt = options or ReportOptions()
    path = Path(path)
    log = _open(path)
    cycles, dbc_source = _cycle_table(log)
    digest = stored_digest(log, cycles, opt) if opt.use_digest else None
    source = "digest" if digest is not None else "scan"
    if digest is None:
        digest = scan_digest(log, cycles, opt)
    # times relative to the log's first message, in integer ns first: a UTC log time in float64 s
    # keeps only ~0.2 us
    ns0 = min((c.message_start_time for c in log.chunks), default=0)
    t_hi = (max(c.message_end_time for c in log.chunks) - ns0) * 1e-9 if log.chunks else 0.0
    best = digest.finish(ns0)
    use_status = bool(digest.ecu.count or not digest.ecu_fallback.count)
    label, name = _controller(log)
    ecu_type = digest.ecu_type if use_status else digest.ecu_type_decoded
    if not name and ecu_type is not None:
        from hil.contract import ControllerType

        try:
            name = ControllerType(ecu_type).name.lower()
        except ValueError:
            pass
    offset = 0.0  # log time (s) of plant time 0 (realtime logs run on CLOCK_MONOTONIC)
    if digest.truth_first is not None:
        first_ns, plant_t = digest.truth_first
        offset = (first_ns - ns0) * 1e-9 - plant_t if math.isfinite(plant_t) else (first_ns - ns0) * 1e-9
    end = ((digest.truth_last_ns - ns0) * 1e-9 if digest.truth_last_ns is not None else t_hi) - offset
    zoom = _zoom(log, best, use_status, ns0, opt)
    run = RunData(
        path=path, label=label or name or path.stem, controller=name or label or "?",
        plan=_plan_name(log), complete=log.complete, truncated_bytes=log.truncated_bytes,
        damaged=log.damaged, source=source, ledger_final=digest.ledger_final or digest.ledger_last,
        ledger_is_final=digest.ledger_final is not None,
        pacing_final=digest.pacing_final or digest.pacing_last, events=digest.events,
        bus=sorted(digest.bus.values(), key=lambda s: (s.frame_id, s.direction)), e2e=digest.e2e_counts(),
        frames_tx=digest.frames["tx"], frames_rx=digest.frames["rx"], error_frames=digest.error_frames,
        run_end=dict(log.metadata.get("run_end", {})), truth=digest.truth, ledger=digest.ledger,
        ecu=digest.ecu if use_status else digest.ecu_fallback, t_offset=offset, t_end=end,
        U_br=_param(log, "bus.U_br", U_BR_DEFAULT), u_dc_ref=_param(log, "bus.u_dc_ref", U_DC_REF_DEFAULT),
        dbc=dbc_source, zoom_truth=zoom["truth"], zoom_ecu=zoom["ecu"],
        regen=((best.start - ns0) * 1e-9 - offset, (best.end - ns0) * 1e-9 - offset) if best is not None else None,
        regen_energy=best.energy if best is not None else 0.0, regen_count=digest.window.count,
        created=_created(log), events_omitted=dict(digest.events_omitted),
    )
    run.assertions = [_assertion(e) for e in digest.events if e.get("kind") in ASSERTION_KINDS]
    run.verdict = _verdict(run)
    for a in run.assertions:
        a["result"] = INCOMPLETE if run.verdict == INCOMPLETE else _result(a)
    for e in reversed(digest.events):
        if e.get("kind") == "verdict" and isinstance(e.get("metrics"), dict):
            run.metrics = e["metrics"]
            break
    return run


def stored_digest(log: RunLog, cycles: dict[int, tuple[str, int]], opt: ReportOptions) -> Digest | None:
    """The log's own digest, if the report may use it: the log closed by its writer and whole,
    the digest of a known version, built with these options and this DBC's cycle times, and its
    message counts those of the log's Statistics record. Else None: scan."""
    data = log.attachments.get(DIGEST_ATTACHMENT)
    if data is None or not log.complete or log.damaged or log.statistics is None:
        return None
    try:
        d = Digest.from_bytes(data)
    except DigestError:
        return None
    if (d.bins, d.raw_limit) != (opt.bins, opt.raw_limit):
        return None
    if {k: v for k, v in d.counts.items() if v} != {k: v for k, v in log.topic_counts.items() if v}:
        return None
    if d.events_total != d.counts.get(TOPIC_EVENTS, 0):
        return None
    if any(cycles.get(s.frame_id, ("", 0)) != (s.name, s.cycle_ms) for s in d.bus.values()):
        return None  # the writer's contract is not the DBC the report reads: gaps counted on other cycles
    return d


def scan_digest(log: RunLog, cycles: dict[int, tuple[str, int]], opt: ReportOptions) -> Digest:
    """The digest of a log from all of its chunks, in one pass (RunLog.iter_blocks), a block at
    a time with numpy; events and pacing as logged."""
    d = Digest(cycles, opt.bins, opt.raw_limit)
    decoded = [t for t in log.topics if t.startswith(TOPIC_DECODED_PREFIX)]
    fields = {TOPIC_FRAMES: FRAME_FIELDS} | {t: DECODED_FIELDS for t in decoded}  # not a frame's data
    for topic, block in log.iter_blocks(list(DIGEST_TOPICS) + decoded, records=True, fields=fields):
        d.add(topic, block)
    return d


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


def _zoom(log: RunLog, best: Window | None, use_status: bool, ns0: int, opt: ReportOptions) -> dict[str, Trace]:
    """The raw truth and ECU rows around the most energetic regenerative window, read again from
    the chunks that hold them (WindowRows); a window longer than the rows kept ends where they
    stop (best.end, best.cut)."""
    streams = {"truth": TRUTH_TRACE, "ecu": ECU_KEYS}
    if best is None:
        out = {name: Trace(keys, 1, opt.raw_limit) for name, keys in streams.items()}
        for tr in out.values():
            tr.ns0 = ns0
        return out
    rows = WindowRows(best, streams, round(WINDOW_MARGIN_S * 1e9), opt.raw_limit)
    ecu_topic = TOPIC_ECU_STATUS if use_status else TOPIC_DECODED_PREFIX + "EcuStatus"
    for topic, block in log.iter_blocks([TOPIC_TRUTH, ecu_topic], records=True, start_ns=rows.lo, end_ns=rows.hi):
        cols = columns_of(block)
        if topic == TOPIC_TRUTH:
            rows.add("truth", *truth_rows(cols))
        else:
            rows.add("ecu", *(ecu_rows(cols) if use_status else ecu_frame_rows(cols)))
    traces = rows.traces(ns0)
    if rows.dropped:  # the zoom ends where the kept rows stop: at the last regenerative sample before
        ns, vals = traces["truth"].samples()
        _, on = regen(vals)
        ns_on = ns[on & (ns < min(rows.dropped.values()))]
        best.end, best.cut = (int(ns_on[-1]) if ns_on.size else best.start), True
    return traces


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
    with Drawing() as drawing:  # a second process that imports matplotlib while this one reads
        runs = [read_run(Path(p), opt) for p in logs]
        names = _names(runs)
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        drawing.start(runs, names, opt, out_dir)  # it draws while this one makes the tables
        tables = {
            "runs": _runs_table(runs, names),
            "assertions": _assertion_table(runs, names),
            "energy": _energy_table(runs, names),
            "metrics": _metrics_table(runs, names),
            "pacing": _pacing_table(runs, names),
            "bus": _bus_table(runs, names),
        }
        json_text = _json_text(_json(runs, names))
        figs = drawing.finish()

    warnings = [f"{r.path}: {r.problem()}" for r in runs if r.truncated]  # one line each, for the CLI
    md = _markdown(runs, names, tables, figs, opt)
    md_path = out_dir / "report.md"
    md_path.write_text(md)
    json_path = out_dir / "report.json"
    json_path.write_text(json_text + "\n")
    files = [md_path, json_path] + [p.path for p in figs]
    return ReportResult(files, md_path, tables, runs, warnings)


def _json_text(doc: dict[str, Any]) -> str:
    """report.json's text, compact: json's C encoder, which indentation would turn off (an 1800 s
    run's events took ~0.5 s a run in the pure-Python one). NaN and inf, which JSON has not, are
    written as null (json_safe) where the report holds any."""
    try:
        return json.dumps(doc, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:  # a non-finite number somewhere
        return json.dumps(json_safe(doc), separators=(",", ":"), allow_nan=False, default=str)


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
            "events": r.events, "events_omitted": r.events_omitted,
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


def _markdown(runs, names, tables, figs: list[Saved], opt: ReportOptions) -> str:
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
    stems = {plot.stem for plot in figs}
    if not figs:
        md += ["No `/plant/truth` records and no ledger: nothing to plot.", ""]
    elif "fig5a_u_dc" not in stems:
        md += ["No `/plant/truth` records: no time plots.", ""]
    for plot in figs:
        md += [f"**{plot.caption[:1].upper()}{plot.caption[1:]}**", "", f"![{plot.stem}]({plot.path.name})", ""]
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
        kinds = Counter(str(ev.get("kind")) for ev in evs) + Counter(r.events_omitted)
        md += [", ".join(f"{k}: {c}" for k, c in sorted(kinds.items())), ""]
        shown = Table("events", ["t s", "kind", "detail"],
                      [[_number(ev.get("t")) - r.t_offset, ev.get("kind"), ev.get("detail", "")]
                       for ev in evs[: opt.max_events]])
        md += [shown.markdown(), ""]
        if len(evs) > opt.max_events:
            md += [f"*{len(evs) - opt.max_events} more in report.json.*", ""]
        if r.events_omitted:
            md += [f"*Past the first {ONSETS_KEPT} onsets of a kind, only counted: "
                   + ", ".join(f"{k} {n}" for k, n in sorted(r.events_omitted.items()))
                   + " more (every one is in the log's `/events`).*", ""]
    return "\n".join(md)
