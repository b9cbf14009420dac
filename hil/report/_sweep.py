"""Sweep reports (`hil sweep-report`, issue 15): pass rates, the worst cases with the command that
reproduces each, and plots, from a sweep's results table.

    from hil.report import SweepReportOptions, make_sweep_report
    res = make_sweep_report(Path("sweeps/fig5"), Path("sweeps/fig5/report"), SweepReportOptions(metric="u_dc_max"))

The table is a results folder (its results.parquet, read through pyarrow, else its journal.jsonl)
or either file. One row per controller run per point (docs/sweeps.md, "Sweep report"): a journal
line is that row as a JSON object; a Parquet row is the same row flattened, `param.<key>`,
`metric.<name>` and `prov.<field>` columns beside the plain ones. A journal's last line cut short
(its writer was stopped mid-line) is skipped and said; any other line that is not a row is an
error naming the file and line.

What counts: per point key and controller, the last row whose status is `done`; a key with no
`done` row (its worker died twice, or the sweep was cancelled before it ran) counts with its last
row. A run passes only when its status is `done` and its verdict `pass`; every other outcome
(fail, inconclusive, error, worker_died, cancelled) is counted as what it is and is not a pass.
A run whose metric is null or not finite ranks first among the worst cases, as a failure would:
nothing is dropped for want of a value.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from hil.errors import ReportError, did_you_mean
from hil.logs import json_safe
from hil.units import dimension_of, display_scale, display_unit, format_quantity, split

from ._figures import WIDTH_IN, Plot, save
from ._report import fmt

__all__ = ["DEFAULT_METRIC", "DEFAULT_WORST", "Axis", "SweepReportOptions", "SweepReportResult", "SweepRow",
           "SweepTable", "axis", "choose_axes", "counted", "make_sweep_report", "outcome", "pass_rates", "read_results",
           "worst_cases"]

DEFAULT_METRIC = "u_dc_max"
DEFAULT_WORST = 10
RESULTS_PARQUET, JOURNAL = "results.parquet", "journal.jsonl"
# the fields the report reads; a row without one is an error (the rest of the schema is kept as read)
REQUIRED = ("key", "point", "params", "seed", "plan", "controller", "verdict", "metrics", "reproduce", "status")
FLAT = {"param.": "params", "unit.": "units", "metric.": "metrics", "prov.": "provenance"}  # Parquet's prefixed columns
GRID_MAX = 24  # up to this many distinct values on both axes the heat map has a cell per value pair
OUTCOME_STYLE = {  # marker, colour, in the pass/fail scatter; other outcomes grey
    "pass": ("o", "tab:green"), "fail": ("X", "tab:red"), "inconclusive": ("D", "tab:orange"),
    "error": ("s", "tab:purple"), "worker_died": ("^", "black"), "cancelled": ("v", "0.55"),
}


@dataclass(frozen=True)
class SweepRow:
    """One controller run of one point, as the table holds it."""

    key: str
    point: int
    params: dict[str, Any]
    seed: Any
    plan: str
    controller: str
    verdict: str
    metrics: dict[str, Any]
    reproduce: str
    status: str
    error: str | None = None
    attempt: Any = None
    wall_time_s: Any = None
    provenance: dict[str, Any] = field(default_factory=dict)
    where: str = ""  # file:line (journal) or file:row (Parquet), for messages
    units: dict[str, str] = field(default_factory=dict)  # the SI unit of a param the sweep converted

    def metric(self, name: str) -> float:
        """The metric as a float; NaN when absent, null, not a number or not finite."""
        v = self.metrics.get(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return math.nan
        f = float(v)
        return f if math.isfinite(f) else math.nan


@dataclass
class SweepTable:
    rows: list[SweepRow]  # every row read, in the table's order
    source: Path  # the file read
    notes: list[str] = field(default_factory=list)  # what was skipped, for the report


# ---------------------------------------------------------------------------- reading


def read_results(path: Path) -> SweepTable:
    """The rows of a results folder or file; ReportError, one line, for anything else."""
    path = Path(path)
    if path.is_dir():
        for name in (RESULTS_PARQUET, JOURNAL):
            if (path / name).is_file():
                return read_results(path / name)
        raise ReportError(f"{path}: a folder with neither {RESULTS_PARQUET} nor {JOURNAL}")
    try:
        with path.open("rb") as f:
            head = f.read(4)
    except OSError as e:
        raise ReportError(f"{path}: {e.strerror or e}") from None
    table = _read_parquet(path) if head == b"PAR1" else _read_journal(path)
    if not table.rows:
        raise ReportError(f"{path}: no rows (an empty results table)")
    return table


def _read_journal(path: Path) -> SweepTable:
    data = path.read_bytes()
    lines = data.split(b"\n")
    torn = bool(lines) and lines[-1] != b""  # the last line has no newline: its writer may have been stopped
    rows, notes = [], []
    for i, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        where = f"{path}:{i}"
        try:
            obj = json.loads(raw)
        except ValueError:  # UnicodeDecodeError too
            if not rows:
                raise ReportError(f"{where}: neither a results journal (JSON lines) nor a Parquet table") from None
            if torn and i == len(lines):
                notes.append(f"{where}: the last line is cut short (its writer was stopped mid-line); skipped")
                continue
            raise ReportError(f"{where}: not a JSON object (a damaged journal line)") from None
        rows.append(_row(obj, where))
    return SweepTable(rows, path, notes)


def _read_parquet(path: Path) -> SweepTable:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ReportError(f"{path}: reading a Parquet table needs pyarrow (pip install pyarrow)") from None
    try:
        arrow = pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as e:  # a file it cannot read is bad input
        raise ReportError(f"{path}: not a Parquet table pyarrow can read ({type(e).__name__}: "
                          f"{str(e).splitlines()[0] if str(e) else ''})") from None
    for name in REQUIRED:
        if name not in ("params", "metrics") and name not in arrow.column_names:
            raise ReportError(f"{path}: no column {name!r} (docs/sweeps.md, \"Sweep report\": the row schema)")
    records = arrow.to_pylist()
    rows = []
    for i, rec in enumerate(records, start=1):
        obj: dict[str, Any] = {"params": {}, "units": {}, "metrics": {}, "provenance": {}}
        for col, v in rec.items():
            prefix = next((p for p in FLAT if col.startswith(p)), None)
            if prefix is None:
                obj[col] = v
            elif v is not None or prefix == "metric.":  # a null param or unit: the point has no such key
                obj[FLAT[prefix]][col[len(prefix):]] = v
        rows.append(_row(obj, f"{path}: row {i}"))
    return SweepTable(rows, path, [])


def _row(obj: Any, where: str) -> SweepRow:
    if not isinstance(obj, dict):
        raise ReportError(f"{where}: expected a JSON object (one results row), found {type(obj).__name__}")
    missing = [k for k in REQUIRED if k not in obj]
    if missing:
        raise ReportError(f"{where}: a results row without {', '.join(repr(k) for k in missing)}")
    for k in ("params", "metrics"):
        if not isinstance(obj[k], dict):
            raise ReportError(f"{where}: {k!r}: expected a mapping, found {type(obj[k]).__name__}")
    for k in ("key", "controller", "verdict", "status", "reproduce"):
        if not isinstance(obj[k], str):
            raise ReportError(f"{where}: {k!r}: expected a string, found {obj[k]!r}")
    prov, units = obj.get("provenance"), obj.get("units")
    units = {k: u for k, u in units.items() if isinstance(u, str)} if isinstance(units, dict) else {}
    return SweepRow(obj["key"], obj["point"], dict(obj["params"]), obj["seed"], str(obj["plan"]), obj["controller"],
                    obj["verdict"], dict(obj["metrics"]), obj["reproduce"], obj["status"], obj.get("error"),
                    obj.get("attempt"), obj.get("wall_time_s"), dict(prov) if isinstance(prov, dict) else {}, where,
                    units)


# ---------------------------------------------------------------------------- counting


def counted(rows: Sequence[SweepRow]) -> list[SweepRow]:
    """The rows that count, one per point key and controller, in the order each first appeared:
    the last `done` one, or for a key with none, its last row."""
    done_keys = {r.key for r in rows if r.status == "done"}
    last: dict[tuple[str, str], SweepRow] = {}
    for r in rows:
        if r.status == "done" or r.key not in done_keys:
            last[(r.key, r.controller)] = r  # a re-insert keeps the first position (dict order)
    return list(last.values())


def outcome(r: SweepRow) -> str:
    """pass only for a done run whose verdict is pass; a done run's verdict; else its status."""
    return r.verdict if r.status == "done" else r.status


def _rate(rs: Sequence[SweepRow]) -> dict[str, Any]:
    counts = Counter(outcome(r) for r in rs)
    passed = counts.get("pass", 0)
    return {"runs": len(rs), "passed": passed, "rate": passed / len(rs) if rs else math.nan,
            "outcomes": dict(sorted(counts.items()))}


def pass_rates(rows: Sequence[SweepRow]) -> dict[str, Any]:
    """{"overall": {...}, "per_controller": {name: {...}}}: runs, passed, rate, outcomes."""
    by: dict[str, list[SweepRow]] = {}
    for r in rows:
        by.setdefault(r.controller, []).append(r)
    return {"overall": _rate(rows), "per_controller": {c: _rate(rs) for c, rs in by.items()}}


def worst_cases(rows: Sequence[SweepRow], metric: str, n: int) -> list[SweepRow]:
    """The n worst runs by `metric`, highest first; a run without a finite value first of all."""
    def rank(ir: tuple[int, SweepRow]) -> tuple[int, float, int]:
        i, r = ir
        v = r.metric(metric)
        return (0, 0.0, i) if math.isnan(v) else (1, -v, i)

    return [r for _, r in sorted(enumerate(rows), key=rank)[:n]]


# ---------------------------------------------------------------------------- parameters as axes


@dataclass(frozen=True)
class Axis:
    """A parameter as a plot axis: a number per row (NaN where a row lacks it), its label, and
    for a parameter of texts the category each number stands for."""

    key: str
    label: str
    values: np.ndarray
    categories: tuple[str, ...] = ()


def param_keys(rows: Sequence[SweepRow]) -> list[str]:
    keys: dict[str, None] = {}
    for r in rows:
        keys.update(dict.fromkeys(r.params))
    return list(keys)


def resolve_key(keys: Sequence[str], name: str, flag: str) -> str:
    """A parameter as given on the command line: its key, or the unique key it ends ('speed',
    'C_dc')."""
    if name in keys:
        return name
    ends = [k for k in keys if k.split(".")[-1] == name or k.endswith("." + name)]
    if len(ends) == 1:
        return ends[0]
    if len(ends) > 1:
        raise ReportError(f"{flag} {name}: ambiguous, one of {', '.join(ends)}")
    hint = did_you_mean(name, [*keys, *(k.split(".")[-1] for k in keys)])
    raise ReportError(f"{flag} {name}: no such parameter{hint} (parameters: {', '.join(keys)})")


def axis(rows: Sequence[SweepRow], key: str) -> Axis:
    """Numbers with units in the dimension's display unit (speeds in km/h, capacitances in uF);
    plain numbers as they are; anything else (texts, booleans, mixed dimensions) as categories."""
    raw = [r.params.get(key) for r in rows]
    # a number the sweep put in SI carries its unit beside it (the row's units)
    parts = [(float(v), r.units[key]) if key in r.units and split(v) is not None else split(v) for v, r in zip(raw, rows)]
    present = [p for v, p in zip(raw, parts) if v is not None]
    dims = {dimension_of(p[1]) if p is not None else None for p in present}
    dim_names = {d[0] if d is not None else None for d in dims}
    if present and None not in dim_names and len(dim_names) == 1:
        dim = dim_names.pop()
        xs_si = [p[0] * dimension_of(p[1])[1] if p is not None else math.nan for p in parts]
        finite = [abs(v) for v in xs_si if math.isfinite(v)]
        scale = display_scale(dim, max(finite, default=1.0)) if dim == "time" else display_scale(dim)
        unit = display_unit(dim, scale) if dim != "dimensionless" else ""
        label = f"{key} / {unit}" if unit else key
        return Axis(key, label, np.array(xs_si, dtype=float) / scale)
    cats = tuple(sorted({str(v) for v in raw if v is not None}))
    index = {c: i for i, c in enumerate(cats)}
    return Axis(key, key, np.array([index[str(v)] if v is not None else math.nan for v in raw], dtype=float), cats)


def _by_preference(rows: Sequence[SweepRow], keys: Sequence[str]) -> list[str]:
    """The parameters that take more than one value first, each group in the table's order."""
    varying = [k for k in keys if len({json.dumps(r.params.get(k), sort_keys=True, default=str) for r in rows}) > 1]
    return varying + [k for k in keys if k not in varying]


# ---------------------------------------------------------------------------- figures


def _cells(a: Axis, n_points: int, one_axis: bool) -> tuple[np.ndarray, np.ndarray, list[str] | None]:
    """Cell edges and each row's cell index: a cell per distinct value where values repeat (a
    grid, categories) or on a one-parameter strip, else equal bins (scattered points: Monte
    Carlo, Latin hypercube)."""
    finite = a.values[np.isfinite(a.values)]
    distinct = np.unique(finite)
    if not distinct.size:  # no row has a number here: one empty cell
        return np.array([-0.5, 0.5]), np.full(a.values.shape, -1), ["no value"]
    if a.categories or len(distinct) == 1 or len(distinct) <= GRID_MAX and (one_axis or 2 * len(distinct) <= n_points):
        idx = np.searchsorted(distinct, a.values)
        idx = np.where(np.isfinite(a.values), idx, -1)
        labels = list(a.categories) if a.categories else [f"{v:.4g}" for v in distinct]
        return np.arange(len(distinct) + 1) - 0.5, idx, labels
    bins = int(min(GRID_MAX, max(3, round(math.sqrt(n_points / 2)))))
    edges = np.linspace(distinct[0], distinct[-1], bins + 1)
    idx = np.clip(np.searchsorted(edges, a.values, side="right") - 1, 0, bins - 1)
    return edges, np.where(np.isfinite(a.values), idx, -1), None


COLORBAR_IN = 1.2  # the heat map's right margin: its colour bar and label
MARGIN_IN = {"left": 0.85, "right": 0.25, "bottom": 0.65, "top": 0.7, "wgap": 0.95, "hgap": 0.75}


def _margins(fig: Figure, rows: int, cols: int, right: float = MARGIN_IN["right"]) -> None:
    """Fixed margins in inches (MARGIN_IN): constrained layout would double a PNG's cost, as in
    hil.report's figures."""
    w, h = fig.get_size_inches()
    m = MARGIN_IN
    panel_w = (w - m["left"] - right - m["wgap"] * (cols - 1)) / cols
    panel_h = (h - m["top"] - m["bottom"] - m["hgap"] * (rows - 1)) / rows
    fig.subplots_adjust(left=m["left"] / w, right=1 - right / w, bottom=m["bottom"] / h, top=1 - m["top"] / h,
                        wspace=m["wgap"] / panel_w, hspace=m["hgap"] / panel_h)


def _panels(n: int, what: str, source: Path, right: float = MARGIN_IN["right"]) -> tuple[Figure, list[Any], str]:
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(WIDTH_IN, MARGIN_IN["top"] + MARGIN_IN["bottom"] + 3.6 * rows))
    axs = fig.subplots(rows, cols, squeeze=False).ravel()
    _margins(fig, rows, cols, right)
    for ax in axs[n:]:
        ax.set_visible(False)
    title = f"{what}\nsweep results {source}"
    fig.suptitle(title, fontsize=10)
    return fig, list(axs[:n]), title


def _by_controller(rows: Sequence[SweepRow]) -> dict[str, list[int]]:
    by: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        by.setdefault(r.controller, []).append(i)
    return by


def heatmap(rows: Sequence[SweepRow], x: Axis, y: Axis | None, metric: str, source: Path) -> Plot:
    """The metric's mean per cell over x and y, a panel per controller; a cell with a run that
    has no finite value is marked with x (its mean is of the others)."""
    by = _by_controller(rows)
    fig, axs, title = _panels(len(by), f"{metric} over {x.key}" + (f" and {y.key}" if y else ""), source,
                              right=COLORBAR_IN)
    values = np.array([r.metric(metric) for r in rows])
    points = len({r.key for r in rows})
    xe, xi, xl = _cells(x, points, y is None)
    ye, yi, yl = _cells(y, points, False) if y else (np.array([-0.5, 0.5]), np.zeros(len(rows), int), None)
    finite_all = values[np.isfinite(values)]
    vmin, vmax = (float(finite_all.min()), float(finite_all.max())) if finite_all.size else (0.0, 1.0)
    mesh = None
    for ax, (ctrl, idx) in zip(axs, by.items()):
        total = np.zeros((len(ye) - 1, len(xe) - 1))
        count = np.zeros_like(total)
        bad = np.zeros_like(total, dtype=bool)
        for i in idx:
            if xi[i] < 0 or yi[i] < 0:
                continue  # the row lacks one of the parameters
            if np.isfinite(values[i]):
                total[yi[i], xi[i]] += values[i]
                count[yi[i], xi[i]] += 1
            else:
                bad[yi[i], xi[i]] = True
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(count > 0, total / count, np.nan)
        xs, ys = xe, ye
        mesh = ax.pcolormesh(xs, ys, np.ma.masked_invalid(mean), cmap="viridis", vmin=vmin, vmax=vmax, shading="flat")
        cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
        for j, k in zip(*np.nonzero(bad)):
            ax.plot(cx[k], cy[j], marker="x", color="tab:red", ms=9, mew=2, gid="no_value")
        _ticks(ax, x, xl, "x")
        if y:
            _ticks(ax, y, yl, "y")
        else:
            ax.set_yticks([])
        ax.set_title(f"{ctrl}: {len(idx)} runs" + (f", {int(bad.sum())} cell(s) with a run without a value (x)"
                                                   if bad.any() else ""), fontsize=9)
    if mesh is not None:
        bar = fig.add_axes((1 - (COLORBAR_IN - 0.2) / WIDTH_IN, axs[-1].get_position().y0, 0.15 / WIDTH_IN,
                            axs[0].get_position().y1 - axs[-1].get_position().y0))
        fig.colorbar(mesh, cax=bar, label=f"{metric} (mean per cell)")
    caption = (f"heat map of {metric} over {x.key}" + (f" and {y.key}" if y else "")
               + ": mean per cell" + (" (a cell per grid value)" if xl is not None and (y is None or yl is not None)
                                      else " (binned: the points are scattered)")
               + ", a panel per controller; x marks a cell holding a run with no finite value")
    return Plot("sweep_heatmap", fig, title, caption, (str(source),))


def _ticks(ax: Any, a: Axis, labels: list[str] | None, which: str) -> None:
    set_label = ax.set_xlabel if which == "x" else ax.set_ylabel
    set_label(a.label)
    if labels is not None:
        (ax.set_xticks if which == "x" else ax.set_yticks)(range(len(labels)), labels, fontsize=7,
                                                           rotation=45 if which == "x" and len(labels) > 8 else 0)


def scatter(rows: Sequence[SweepRow], x: Axis, y: Axis | None, metric: str, source: Path) -> Plot:
    """Each run at its parameters (or over x against the metric with one parameter), marked by
    its outcome, a panel per controller."""
    by = _by_controller(rows)
    fig, axs, title = _panels(len(by), f"pass/fail over {x.key} and {y.key if y else metric}", source)
    ys_all = y.values if y else np.array([r.metric(metric) for r in rows])
    for ax, (ctrl, idx) in zip(axs, by.items()):
        groups: dict[str, list[int]] = {}
        for i in idx:
            groups.setdefault(outcome(rows[i]), []).append(i)
        for name in sorted(groups, key=lambda o: (list(OUTCOME_STYLE).index(o) if o in OUTCOME_STYLE else 99, o)):
            ii = groups[name]
            marker, colour = OUTCOME_STYLE.get(name, ("P", "0.3"))
            yy = ys_all[ii] if y else np.where(np.isfinite(ys_all[ii]), ys_all[ii], np.nanmax(ys_all)
                                                if np.isfinite(ys_all).any() else 0.0)
            ax.scatter(x.values[ii], yy, marker=marker, c=colour, s=22, alpha=0.8, label=f"{name} ({len(ii)})",
                       gid=f"outcome_{name}")
        _ticks(ax, x, list(x.categories) or None, "x")
        if y:
            _ticks(ax, y, list(y.categories) or None, "y")
        else:
            ax.set_ylabel(f"{metric} (no value: at the top)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")  # "best" searches every point: slow on thousands
        ax.set_title(f"{ctrl}: {len(idx)} runs", fontsize=9)
    caption = (f"pass/fail of each run over {x.key} and {y.key if y else metric}, a panel per controller; "
               "only a done run with verdict pass is a pass")
    return Plot("sweep_pass_fail", fig, title, caption, (str(source),))


def histograms(rows: Sequence[SweepRow], metric: str, source: Path) -> Plot:
    """The metric's distribution per controller on common bins; the runs without a value are
    counted in the legend."""
    by = _by_controller(rows)
    fig = Figure(figsize=(WIDTH_IN, 4.2))
    ax = fig.subplots()
    _margins(fig, 1, 1)
    title = f"{metric} per controller\nsweep results {source}"
    fig.suptitle(title, fontsize=10)
    values = np.array([r.metric(metric) for r in rows])
    finite = values[np.isfinite(values)]
    edges = np.histogram_bin_edges(finite, bins=min(40, max(5, int(math.sqrt(finite.size))))) if finite.size else None
    for ctrl, idx in by.items():
        v = values[idx]
        ok = v[np.isfinite(v)]
        missing = int(v.size - ok.size)
        label = f"{ctrl}: {v.size} runs" + (f", {missing} without a value" if missing else "")
        if edges is not None and ok.size:
            ax.hist(ok, bins=edges, histtype="step", lw=1.6, label=label)
        else:
            ax.plot([], [], label=label)
    ax.set_xlabel(metric)
    ax.set_ylabel("runs")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if edges is None:
        ax.text(0.5, 0.5, f"no run has a finite {metric}", transform=ax.transAxes, ha="center", gid="no_value")
    caption = f"histogram of {metric} per controller (common bins); runs without a finite value counted in the legend"
    return Plot("sweep_histogram", fig, title, caption, (str(source),))


# ---------------------------------------------------------------------------- the report


@dataclass(frozen=True)
class SweepReportOptions:
    x: str | None = None  # parameter keys (or their last part); default the first two that vary
    y: str | None = None
    metric: str = DEFAULT_METRIC
    worst: int = DEFAULT_WORST
    dpi: int = 110


@dataclass
class SweepReportResult:
    files: list[Path]  # report.md, report.json, the PNGs
    markdown_path: Path
    summary: dict[str, Any]  # report.json's content
    rows: list[SweepRow]  # the rows that count


def make_sweep_report(results: Path, out_dir: Path, options: SweepReportOptions | None = None) -> SweepReportResult:
    """report.md, report.json and the PNGs in out_dir. Everything is read and checked before
    anything is written, so bad input (ReportError) leaves out_dir untouched."""
    opt = options or SweepReportOptions()
    if opt.worst < 1:
        raise ReportError(f"--worst {opt.worst}: expected an integer >= 1")
    table = read_results(results)
    rows = counted(table.rows)
    names = sorted({k for r in rows for k in r.metrics})
    if opt.metric not in names:
        raise ReportError(f"{table.source}: no metric {opt.metric!r}{did_you_mean(opt.metric, names)} "
                          f"(metrics: {', '.join(names) or 'none'})")
    keys = param_keys(rows)
    if not keys:
        raise ReportError(f"{table.source}: the rows have no parameters (params is empty): nothing to plot over")
    x_key, y_key = choose_axes(keys, rows, opt)
    x = axis(rows, x_key)
    y = axis(rows, y_key) if y_key else None
    rates = pass_rates(rows)
    worst = worst_cases(rows, opt.metric, opt.worst)
    plots = [heatmap(rows, x, y, opt.metric, table.source), scatter(rows, x, y, opt.metric, table.source),
             histograms(rows, opt.metric, table.source)]

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = [(p, save(p, out_dir, opt.dpi)) for p in plots]
    summary = {
        "source": str(table.source), "rows_read": len(table.rows), "runs": len(rows),
        "points": len({r.key for r in rows}),
        "notes": table.notes, "metric": opt.metric, "x": x_key, "y": y_key, "parameters": keys,
        "pass_rate": rates,
        "worst": [_case(r, opt.metric) for r in worst],
        "plots": [p.name for _, p in figs],
    }
    json_path = out_dir / "report.json"
    json_path.write_text(json.dumps(json_safe(summary), indent=1, default=str) + "\n")
    md_path = out_dir / "report.md"
    md_path.write_text(_markdown(summary, worst, keys, figs))
    return SweepReportResult([md_path, json_path] + [p for _, p in figs], md_path, summary, rows)


def choose_axes(keys: list[str], rows: Sequence[SweepRow], opt: SweepReportOptions) -> tuple[str, str | None]:
    """--x and --y as given, the rest from the parameters that vary; y is None with one parameter."""
    x = resolve_key(keys, opt.x, "--x") if opt.x else None
    y = resolve_key(keys, opt.y, "--y") if opt.y else None
    if x is not None and x == y:
        raise ReportError(f"--x and --y name the same parameter, {x}")
    free = [k for k in _by_preference(rows, keys) if k not in (x, y)]
    if x is None:
        x, y = (free.pop(0), y) if free else (y, None)
    if y is None and free:
        y = free[0]
    return x, y


def _case(r: SweepRow, metric: str) -> dict[str, Any]:
    return {"key": r.key, "point": r.point, "controller": r.controller, "outcome": outcome(r),
            "verdict": r.verdict, "status": r.status, metric: r.metric(metric), "params": r.params, "seed": r.seed,
            "plan": r.plan, "error": r.error, "reproduce": r.reproduce}


def _markdown(s: dict[str, Any], worst: list[SweepRow], keys: list[str], figs: list[tuple[Plot, Path]]) -> str:
    metric = s["metric"]
    md = [f"# Sweep report: {s['source']}", "",
          f"`{s['source']}`: {s['rows_read']} rows read, {s['runs']} runs counted ({s['points']} points); "
          f"parameters {', '.join(f'`{k}`' for k in keys)}. Exact values are in [report.json](report.json).", ""]
    for note in s["notes"]:
        md += [f"> {note}.", ""]
    md += ["## Pass rate", "",
           "A run passes only when it finished (`status` done) with verdict `pass`. Fail, inconclusive "
           "(nothing failed, something could not be judged), error, worker_died (its worker died on the retry "
           "too) and cancelled (the sweep stopped before it ran) are counted as what they are: none is a pass. "
           "Per point and controller the last finished row counts (a retried point once).", ""]
    outcomes = sorted({o for rate in [s["pass_rate"]["overall"], *s["pass_rate"]["per_controller"].values()]
                       for o in rate["outcomes"] if o != "pass"}, key=lambda o: (list(OUTCOME_STYLE).index(o)
                                                                  if o in OUTCOME_STYLE else 99, o))
    md += ["| " + " | ".join(["controller", "runs", "passed", "pass rate", *outcomes]) + " |",
           "|---|---:|---:|---:|" + "---:|" * len(outcomes)]
    for name, rate in [*s["pass_rate"]["per_controller"].items(), ("**all**", s["pass_rate"]["overall"])]:
        cells = [name, str(rate["runs"]), str(rate["passed"]), f"{100 * rate['rate']:.1f} %",
                 *(str(rate["outcomes"].get(o, 0)) for o in outcomes)]
        md.append("| " + " | ".join(cells) + " |")
    md += ["", f"## The {len(worst)} worst runs by {metric}", "",
           f"Highest {metric} first; a run without a finite {metric} (an error, a worker that died) ranks "
           "above every value.", "",
           f"| # | controller | outcome | {metric} | " + " | ".join(f"`{k}`" for k in keys) + " | seed |",
           "|---:|---|---|---:|" + "---|" * len(keys) + "---:|"]
    for i, r in enumerate(worst, start=1):
        v = r.metric(metric)
        md.append(f"| {i} | {r.controller} | {outcome(r)} | {'no value' if math.isnan(v) else fmt(v)} | "
                  + " | ".join(_md(_param_text(r.params.get(k), r.units.get(k))) for k in keys) + f" | {_md(r.seed)} |")
    md += ["", "To reproduce each:", ""]
    for i, r in enumerate(worst, start=1):
        why = f" ({r.error})" if r.error else ""
        md.append(f"{i}. {r.controller}, point {r.point}{_md(why)}: `{r.reproduce}`")
    md.append("")
    md += ["## Figures", ""]
    for plot, path in figs:
        md += [f"**{plot.caption[:1].upper()}{plot.caption[1:]}.**", "", f"![{plot.stem}]({path.name})", ""]
    return "\n".join(md)


def _param_text(v: Any, si_unit: str | None = None) -> str:
    """A parameter in its dimension's display unit to 4 digits ('51.79 km/h'), else as it is;
    si_unit: the unit of a number the sweep put in SI."""
    parts = (float(v), si_unit) if si_unit and split(v) is not None else split(v)
    dim = dimension_of(parts[1]) if parts is not None and parts[1] else None
    if dim is None:
        return fmt(v)
    return format_quantity(parts[0] * dim[1], dim[0])


def _md(v: Any) -> str:
    return fmt(v).replace("|", "\\|").replace("\n", " ")
