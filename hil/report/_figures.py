"""The report's figures (docs/reports.md, "Figures and the paper"): pure functions from the runs'
data to matplotlib Figures, each titled with the runs it shows (plan, controller, verdict, when
or which log), and `save`, which writes a PNG with that title in its metadata.

`build(runs, names, options)` gives every figure of a report as a `Plot`, so a test can look at
the figure itself (its titles, lines, notes, limits) instead of its pixels; `recipes()` gives them
unbuilt, for hil.report._drawing to build and save over two processes. No pyplot: nothing
goes into a global figure registry, nothing stays open.
"""

from __future__ import annotations

import math
import re
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")  # headless; before anything imports pyplot
import numpy as np
from matplotlib.figure import Figure  # no pyplot: no global figure registry
from matplotlib.lines import Line2D

if TYPE_CHECKING:
    from ._report import ReportOptions, RunData, Trace

WIDTH_IN = 9.0
PNG_COMPRESSION = 1  # zlib level: 1 encodes in half the time of PIL's 6 for ~20 % larger files
TITLE_CHARS = 120  # a run line longer than this wraps
ZOOM_MARGIN_MIN_S = 0.1  # the zoom shows at least this much either side of the regenerative window
ZOOM_MARGIN_REL = 0.25  # ... or this share of its length, whichever is more,
ZOOM_MARGIN_MAX_S = 0.5  # ... but not more than the reader keeps around it (_report.WINDOW_MARGIN_S)
SMALL_BAR = 0.02  # a bar lower than this share of its panel's tallest gets an annotation
ZERO_NOTE = "zero_note"  # gid of the text that says a panel's signal is identically zero
BAR_VALUE = "bar_value"  # gid of a bar's value label
RATIO = "ratio"  # gid of a ratio caption under a group of bars


@dataclass(frozen=True)
class Plot:
    """One figure of the report, before it is saved."""

    stem: str  # file name without .png
    figure: Figure
    title: str  # as on the figure: what it shows, then the runs
    caption: str  # for report.md
    logs: tuple[str, ...]  # the log files it shows


def save(plot: Plot, out_dir: Path, dpi: int) -> Path:
    """The PNG, with the figure's title and its logs in the PNG's text metadata."""
    path = Path(out_dir) / f"{plot.stem}.png"
    plot.figure.savefig(path, dpi=dpi, metadata={"Title": " | ".join(plot.title.splitlines()),
                                                 "Description": "logs: " + ", ".join(plot.logs)},
                        pil_kwargs={"compress_level": PNG_COMPRESSION})
    return path


@dataclass(frozen=True)
class Saved:
    """A figure as written: what report.md says of it."""

    stem: str
    title: str
    caption: str
    logs: tuple[str, ...]
    path: Path


@dataclass(frozen=True)
class Recipe:
    """One figure, not yet built: `make()` builds it (None: nothing to show). `cost` orders the
    work so that the dearest figures start first (relative, from measured save times)."""

    make: Callable[[], Plot | None]
    cost: float = 1.0


def make(recipe: Recipe, out_dir: Path, dpi: int) -> Saved | None:
    """Build the figure and save it (None: nothing to show)."""
    plot = recipe.make()
    if plot is None:
        return None
    return Saved(plot.stem, plot.title, plot.caption, plot.logs, save(plot, out_dir, dpi))


# ---------------------------------------------------------------------------- titles


def run_line(runs: Sequence[RunData], names: Sequence[str]) -> str:
    """The runs a figure shows: per plan, each run's label (and controller, if the label is not
    it) with its verdict; then when the logs were written, and the log's name for a single run
    or a run whose log has no creation time."""
    by_plan: dict[str, list[str]] = {}
    for r, n in zip(runs, names):
        who = n if r.controller in (r.label, "?") else f"{n} ({r.controller})"
        verdict = r.verdict if r.verdict not in ("", "-") else "no verdict"
        by_plan.setdefault(r.plan or "no plan", []).append(f"{who} {verdict}")
    parts = [f"{plan}: {', '.join(rs)}" for plan, rs in by_plan.items()]
    dates = sorted({r.created for r in runs if r.created})
    if dates:
        parts.append(dates[0] if len(dates) == 1 else f"{dates[0]} to {dates[-1]}")
    parts += [f"log {r.path.name}" for r in runs if len(runs) == 1 or not r.created]
    return "\n".join(textwrap.wrap(" · ".join(parts), TITLE_CHARS))


def _figure(n: int, what: str, runs: Sequence[RunData], names: Sequence[str], height: float = 2.4,
            ncols: int = 1, sharex: bool = True) -> tuple[Figure, list[Any], str]:
    title = f"{what}\n{run_line(runs, names)}"
    # Fixed margins (in inches), not constrained layout: that measures every text of the figure
    # and draws it twice, ~30 % of a PNG's cost. Panels not sharing x set their own (Fig. 9b).
    fig = Figure(figsize=(WIDTH_IN, 1.2 + height * n))
    axs = fig.subplots(n, ncols, sharex=sharex, squeeze=False)
    if sharex:
        _fixed_margins(fig, n, title.count("\n") + 1)
    fig.suptitle(title, fontsize=10)
    for ax in axs.ravel():
        ax.grid(True, alpha=0.3)
    if sharex:
        for ax in axs[-1]:
            ax.set_xlabel("t / s")
    return fig, list(axs.ravel()), title


MARGIN_IN = {"left": 0.8, "right": 0.15, "bottom": 0.5, "gap": 0.32, "title_line": 0.19, "title_pad": 0.22,
             "heading": 0.15}


def _fixed_margins(fig: Figure, rows: int, title_lines: int) -> None:
    """Margins in inches (MARGIN_IN) for panels sharing one x axis: the y labels and ticks on
    the left, the x label at the bottom, room above each panel for its own title, the figure's
    title lines at the top."""
    w, h = fig.get_size_inches()
    m = MARGIN_IN
    top = m["title_pad"] + m["title_line"] * title_lines
    panel = (h - top - m["bottom"] - m["gap"] * (rows - 1)) / rows
    fig.subplots_adjust(left=m["left"] / w, right=1 - m["right"] / w, bottom=m["bottom"] / h, top=1 - top / h,
                        hspace=m["gap"] / panel)


def _margins_below(fig: Figure, rows: int, title_lines: int, below_in: float) -> None:
    """Fixed margins for panels with their own x ticks and below_in inches of text under each
    (Fig. 9b's captions), and a heading above each."""
    w, h = fig.get_size_inches()
    m = MARGIN_IN
    top = m["title_pad"] + m["title_line"] * title_lines + m["heading"]
    gap = below_in + m["gap"]
    panel = (h - top - below_in - gap * (rows - 1)) / rows
    fig.subplots_adjust(left=m["left"] / w, right=1 - m["right"] / w, bottom=below_in / h, top=1 - top / h,
                        hspace=gap / panel)


def _plot(stem: str, fig: Figure, title: str, caption: str, runs: Sequence[RunData]) -> Plot:
    return Plot(stem, fig, title, caption, tuple(str(r.path) for r in runs))


# ---------------------------------------------------------------------------- data and notes


# An envelope drawn with at most this many columns: about one per pixel of an axis at the default
# dpi (9 in x 100 dpi); more draw the same band at several times the cost (Agg, per vertex).
PLOT_COLUMNS = 1000


def _series(trace: Trace, offset: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    t, ys = trace.series(PLOT_COLUMNS)
    return t - offset, ys


def _draw(ax: Any, t: np.ndarray, y: np.ndarray, binned: bool, steps: bool, **kw: Any) -> None:
    """A held signal (the ECU's 10 ms samples) as the steps it is, at its own sample times; an
    envelope (min then max per column) as the band it draws."""
    ax.plot(t, y, drawstyle="steps-post" if steps and not binned else "default", **kw)


def zero_note(ax: Any, symbol: str, items: Sequence[tuple[str, np.ndarray]], where: str = "throughout",
              energy: tuple[str, dict[str, float]] | None = None) -> str:
    """Say on the panel whose `symbol` is identically zero (or has no finite sample at all): a
    line along the axis looks like no line. energy (ledger key, {name: final value}) adds the
    energy it integrates to, which for a zero trace must be 0 too; a ledger that says otherwise
    (a pulse between two logged samples) is named. Returns the note ("" if none)."""
    zeros, empty = [], []
    for name, y in items:
        finite = y[np.isfinite(y)]
        if not finite.size:
            empty.append(name)
        elif not finite.any():
            zeros.append(name)
    several = len(items) > 1
    lines = []
    key, values = energy if energy is not None else ("", {})
    agree = [n for n in zeros if values.get(n) == 0.0]
    other = [n for n in zeros if n not in agree]
    if agree:
        lines.append(f"{symbol} = 0 {where} ({key} = 0 J)" + (f": {', '.join(agree)}" if several else ""))
    plain = [n for n in other if not math.isfinite(values.get(n, math.nan))]
    if plain:
        lines.append(f"{symbol} = 0 {where}" + (f": {', '.join(plain)}" if several else ""))
    for n in other:
        if n not in plain:
            lines.append(f"{symbol} = 0 in every logged sample{': ' + n if several else ''} "
                         f"(but the ledger's {key} = {values[n]:.3g} J)")
    if empty:
        lines.append(f"{symbol}: no finite sample" + (f": {', '.join(empty)}" if several else ""))
    note = "\n".join(lines)
    if note:
        ax.text(0.01, 0.96, note, transform=ax.transAxes, va="top", ha="left", fontsize=8, gid=ZERO_NOTE,
                bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.6", "alpha": 0.9})
    return note


def _ledger(runs: Sequence[RunData], names: Sequence[str], key: str) -> tuple[str, dict[str, float]]:
    return key, {n: _float((r.ledger_final or {}).get(key)) for r, n in zip(runs, names)}


def _float(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _period_ms(t: np.ndarray) -> float:
    d = np.diff(t[np.isfinite(t)])
    return 1e3 * float(np.median(d)) if d.size else math.nan


# ---------------------------------------------------------------------------- the regenerative window


def regen_window(runs: Sequence[RunData]) -> tuple[float, float] | None:
    """The regenerative window the zoom shows (plant time): the one that recovered the most energy
    (regen flag set and P_rec > 0, as read_run found them), joined with the other runs' windows
    that overlap it (the same return); None if no run has one."""
    with_window = [r for r in runs if r.regen is not None]
    if not with_window:
        return None
    a, b = max(with_window, key=lambda r: r.regen_energy).regen
    for r in with_window:
        lo, hi = r.regen
        if lo <= b and hi >= a:
            a, b = min(a, lo), max(b, hi)
    return a, b


def zoom_range(runs: Sequence[RunData]) -> tuple[float, float] | None:
    """The x range of the zoom: regen_window with a margin either side."""
    window = regen_window(runs)
    if window is None:
        return None
    a, b = window
    m = min(max(ZOOM_MARGIN_REL * (b - a), ZOOM_MARGIN_MIN_S), ZOOM_MARGIN_MAX_S)
    return max(a - m, 0.0), min(b + m, max(r.t_end for r in runs))


def _zoom_series(r: RunData, whole: Trace, window: Trace, lo: float, hi: float
                 ) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """Samples in [lo, hi] (and the one before, so a step starts at the edge): the whole trace if it
    is kept sample by sample, else the raw rows read_run kept around the window."""
    src = whole if not whole.binned else window
    if not src.count:
        return None
    t, ys = _series(src, r.t_offset)
    idx = np.nonzero((t >= lo) & (t <= hi))[0]
    if not idx.size:
        return None
    sl = slice(max(idx[0] - 1, 0), idx[-1] + 1)
    return t[sl], {k: v[sl] for k, v in ys.items()}


def _fig_zoom(runs, names):
    rng = zoom_range(runs)
    if rng is None:
        return None
    lo, hi = rng
    shown = []  # (colour, run, name, truth samples, ECU samples or None)
    for i, (r, n) in enumerate(zip(runs, names)):
        truth = _zoom_series(r, r.truth, r.zoom_truth, lo, hi)
        if truth is not None:
            shown.append((f"C{i}", r, n, truth, _zoom_series(r, r.ecu, r.zoom_ecu, lo, hi)))
    if not shown:
        return None
    have_ecu = any(e is not None for *_, e in shown)
    shown_runs, shown_names = [s[1] for s in shown], [s[2] for s in shown]
    a, b = regen_window(runs)
    fig, axs, title = _figure(4 if have_ecu else 3, f"Regenerative window, zoomed: t = {a:.3f} to {b:.3f} s "
                              "(regen flag set and P_rec > 0)", shown_runs, shown_names, 1.9)
    ax_u, ax_i, ax_p = axs[:3]
    zeros_pr, zeros_z3, period = [], [], math.nan
    for c, r, n, (t, y), e in shown:
        ax_u.plot(t, y["u_dc"], color=c, **TRUE_STYLE, label=n, gid=f"u_dc:{n}")
        ax_i.plot(t, y["i_q"], color=c, lw=1.0, label=n)
        ax_p.plot(t, y["P_SAT_ava"], color=c, ls="--", lw=0.9)
        ax_p.plot(t, y["P_rec"], color=c, lw=1.2, label=n)
        ax_p.plot(t, y["P_R"], color=c, ls="-.", lw=1.0)
        zeros_pr.append((n, y["P_R"]))
        if e is not None:
            te, ye = e
            if np.isfinite(ye["leso_bus_voltage"]).any():
                ax_u.plot(te, ye["leso_bus_voltage"], color=c, lw=1.0, drawstyle="steps-post", gid=f"estimate:{n}")
                period = _period_ms(te)
            axs[3].plot(te, ye["leso_disturbance"], color=c, lw=1.0, drawstyle="steps-post", label=n, gid=f"z3:{n}")
            zeros_z3.append((n, ye["leso_disturbance"]))
    u_br = shown[0][1].U_br
    y_lo, y_hi = ax_u.get_ylim()
    if u_br <= y_hi + 0.25 * (y_hi - y_lo):
        ax_u.axhline(u_br, color="red", ls="--", lw=1.0, label=f"braking threshold {u_br:g} V")
    else:  # far above: drawing it would flatten the window's voltage into a line
        ax_u.plot([], [], color="red", ls="--", lw=1.0, label=f"braking threshold {u_br:g} V: above this axis")
    ax_u.set_ylabel("u_dc / V")
    _estimate_legend(ax_u, period if have_ecu else None)
    ax_i.set_ylabel("i_q / A")
    ax_p.set_ylabel("P / W")
    ax_p.legend(handles=_style_handles([("--", "available P_SAT_ava, eq (14)"), ("-", "recovered P_rec"),
                                        ("-.", "braking resistor P_R")])
                + ax_p.get_legend_handles_labels()[0], loc="upper right", fontsize=7)
    zero_note(ax_p, "P_R", zeros_pr, "in this window")
    if have_ecu:
        axs[3].set_ylabel("LESO z3 / V²/s²")
        axs[3].ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
        zero_note(axs[3], "z3", zeros_z3, "in this window")
        axs[3].legend(loc="lower right", fontsize=7)
    for ax in axs:
        ax.axvspan(a, b, color="0.85", alpha=0.5, lw=0)
        ax.set_xlim(lo, hi)
    ax_i.legend(loc="best", fontsize=7)
    counts = ", ".join(f"{n} {r.regen_count}" for r, n in zip(runs, names))
    left_out = [n for n in names if n not in shown_names]
    return _plot("zoom_regen", fig, title,
                 f"the regenerative window (regen flag set and P_rec > 0, shaded) that recovered the most energy, "
                 f"t = {a:.3f} to {b:.3f} s, zoomed to {lo:.3f} to {hi:.3f} s; windows per run: {counts}"
                 + (f"; not shown (no samples kept there): {', '.join(left_out)}" if left_out else ""),
                 shown_runs)


def _style_handles(styles: Sequence[tuple[str, str]]) -> list[Line2D]:
    return [Line2D([], [], color="0.3", ls=ls, lw=1.1, label=label) for ls, label in styles]


TRUE_STYLE = {"lw": 2.4, "alpha": 0.35, "solid_capstyle": "butt"}  # the plant's u_dc under the ECU's estimate


def _estimate_legend(ax: Any, period_ms: float | None) -> None:
    """Legend of a panel with each run's true u_dc (wide, faint) and the ECU's estimate (steps;
    period_ms None: there is none)."""
    styles = [Line2D([], [], color="0.3", label="true u_dc (plant)", **TRUE_STYLE)]
    if period_ms is not None:
        samples = f"{period_ms:.0f} ms samples" if math.isfinite(period_ms) else "envelope"
        styles.append(Line2D([], [], color="0.3", lw=1.0, label=f"ECU's estimate, LESO √z1 ({samples}, held)"))
    ax.legend(handles=styles + ax.get_legend_handles_labels()[0], loc="best", fontsize=7)


# ---------------------------------------------------------------------------- Fig. 5, 6


def _truth_lines(ax: Any, runs: Sequence[RunData], names: Sequence[str], key: str, label: str = "{}"
                 ) -> list[tuple[str, np.ndarray]]:
    """One truth key of every run on one panel, a colour per run; (name, samples) for zero_note."""
    items = []
    for i, (r, n) in enumerate(zip(runs, names)):
        t, y = _series(r.truth, r.t_offset)
        ax.plot(t, y[key], color=f"C{i}", lw=1.0, label=label.format(n))
        items.append((n, y[key]))
    return items


def _fig5a(runs, names):
    fig, (ax,), title = _figure(1, "Fig. 5a: DC-bus voltage", runs, names, 3.6)
    _truth_lines(ax, runs, names, "u_dc")
    ax.axhline(runs[0].U_br, color="red", ls="--", lw=1.0, label=f"braking threshold {runs[0].U_br:g} V")
    ax.axhline(runs[0].u_dc_ref, color="0.4", ls=":", lw=1.0, label=f"rated {runs[0].u_dc_ref:g} V")
    rng = zoom_range(runs)
    if rng is not None:
        ax.axvspan(*rng, color="0.85", alpha=0.5, lw=0, label="zoomed in zoom_regen.png")
    ax.set_ylabel("u_dc / V")
    ax.legend(loc="best", fontsize=8)
    return _plot("fig5a_u_dc", fig, title, "DC-bus voltage u_dc with the braking threshold (paper Fig. 5a)", runs)


def _fig5b(runs, names):
    fig, (ax,), title = _figure(1, "Fig. 5b: PMSM q-axis current", runs, names, 3.6)
    items = _truth_lines(ax, runs, names, "i_q")
    ax.set_ylabel("i_q / A")
    ax.legend(loc="best", fontsize=8)
    zero_note(ax, "i_q", items)
    return _plot("fig5b_i_q", fig, title, "q-axis current i_q (Fig. 5b)", runs)


def _fig5c(runs, names):
    fig, (ax,), title = _figure(1, "Fig. 5c: available SAT power and recovered power", runs, names, 3.6)
    items = []
    for i, (r, n) in enumerate(zip(runs, names)):
        t, y = _series(r.truth, r.t_offset)
        ax.plot(t, y["P_SAT_ava"], color=f"C{i}", ls="--", lw=0.9)
        ax.plot(t, np.maximum(y["P_SAT"], 0.0), color=f"C{i}", ls=":", lw=0.8)
        ax.plot(t, y["P_rec"], color=f"C{i}", lw=1.2, label=n)
        items.append((n, y["P_rec"]))
    ax.set_ylabel("P / W")
    ax.legend(handles=_style_handles([("--", "available, eq (14) P_SAT_ava"), (":", "SAT power P_SAT > 0"),
                                      ("-", "recovered P_rec")]) + ax.get_legend_handles_labels()[0],
              loc="upper right", fontsize=7)
    zero_note(ax, "P_rec", items, energy=_ledger(runs, names, "E_rec_gross"))
    return _plot("fig5c_power", fig, title, "available SAT power (eq (14) P_SAT_ava, and P_SAT) against recovered "
                 "power P_rec (Fig. 5c)", runs)


def _fig5d(runs, names):
    if not any(r.ecu.count for r in runs):
        return None
    fig, (ax1, ax2, ax3), title = _figure(3, "Fig. 5d: control action and LESO estimates", runs, names, 2.3)
    z3, period = [], math.nan
    for i, (r, n) in enumerate(zip(runs, names)):
        c = f"C{i}"
        t, y = _series(r.truth, r.t_offset)
        te, ye = _series(r.ecu, r.t_offset)
        binned = r.ecu.binned
        if r.ecu.count and np.isfinite(ye["control_action"]).any():
            _draw(ax1, te, ye["control_action"], binned, True, color=c, lw=1.0, label=f"{n} (ECU control action)")
        else:
            ax1.plot(t, y["u_q"], color=c, lw=1.0, label=f"{n} (u_q applied)")
        if not r.ecu.count:
            continue
        period = _period_ms(te) if not binned else period
        ax2.plot(t, y["u_dc"], color=c, **TRUE_STYLE, label=n, gid=f"u_dc:{n}")
        if np.isfinite(ye["leso_bus_voltage"]).any():
            _draw(ax2, te, ye["leso_bus_voltage"], binned, True, color=c, lw=1.0, gid=f"estimate:{n}")
        _draw(ax3, te, ye["leso_disturbance"], binned, True, color=c, lw=1.0, label=n, gid=f"z3:{n}")
        z3.append((n, ye["leso_disturbance"]))
    ax1.set_ylabel("control action / V")
    ax2.set_ylabel("u_dc / V")
    _estimate_legend(ax2, period)
    ax3.set_ylabel("LESO z3 / V²/s²")
    ax3.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
    ax3.axhline(0.0, color="0.5", lw=0.6)
    rng = zoom_range(runs)
    if rng is not None:
        for ax in (ax2, ax3):
            ax.axvspan(*rng, color="0.85", alpha=0.5, lw=0)
    ax1.legend(loc="best", fontsize=8)
    ax3.legend(loc="lower left", fontsize=8)
    zero_note(ax3, "z3", z3)
    return _plot("fig5d_leso", fig, title, "control action, the ECU's bus-voltage estimate against the true u_dc, "
                 "and the LESO disturbance estimate z3, each at its own /ecu/status sample times (Fig. 5d)", runs)


def _fig6(runs, names):
    fig, (ax1, ax2, ax3), title = _figure(3, "Fig. 6: regenerative operating profile and braking-resistor loss",
                                          runs, names)
    _truth_lines(ax1, runs, names, "omega_m")
    _truth_lines(ax2, runs, names, "T_exc", "excess SAT torque: {}")
    p_r = _truth_lines(ax3, runs, names, "P_R")
    ax1.set_ylabel("ω_m / rad/s")
    ax2.set_ylabel("T / N·m")
    ax3.set_ylabel("P_R / W")
    ax3.set_ylim(bottom=min(-0.05, ax3.get_ylim()[0]), top=max(1.0, ax3.get_ylim()[1]))
    for ax in (ax1, ax2, ax3):
        ax.legend(loc="upper right", fontsize=8)
    zero_note(ax3, "P_R", p_r, energy=_ledger(runs, names, "E_R"))
    return _plot("fig6_profile", fig, title, "motor speed, excess SAT torque P_SAT_ava/|ω_m| and braking-resistor "
                 "power P_R (Fig. 6)", runs)


# ---------------------------------------------------------------------------- long runs: Fig. 7, 8


def _fig7(runs, names):
    """The long runs on one figure, a colour per run (their scenario is mostly the same, and one
    figure a run was a third of a five-run report's drawing): speed, steering command and
    front-wheel angles, each run's regeneration flag on a row of its own, regenerative power."""
    fig, (ax1, ax2, ax3, ax4), title = _figure(4, "Fig. 7: long-duration cyclic steering", runs, names, 2.0)
    command = False
    pulses = []
    for i, (r, n) in enumerate(zip(runs, names)):
        c = f"C{i}"
        t, y = _series(r.truth, r.t_offset)
        ax1.plot(t, 3.6 * y["v"], color=c, lw=1.0, label=n)
        if not command and np.isfinite(y["delta_cmd"]).any():  # the command, once: the runs' own differ little
            ax2.plot(t, np.degrees(y["delta_cmd"]), color="0.35", lw=1.0, ls="--", label=f"command ({n})")
            command = True
        ax2.plot(t, np.degrees(y["delta_f"]), color=c, lw=1.0, label=f"front wheel δ_f, {n}")
        ax3.plot(t, y["regen"] + 1.5 * i, color=c, lw=0.8, drawstyle="steps-post")
        ax4.plot(t, y["P_rec"], color=c, lw=0.8, label=n)
        pulses.append((n, y["P_rec"]))
    ax1.set_ylabel("v / km/h")
    ax2.set_ylabel("angle / deg")
    ax2.legend(loc="best", fontsize=7)
    ax3.set_ylabel("regen flag" if len(runs) == 1 else "regen flag,\na row a run", fontsize=9 if len(runs) > 1 else None)
    ax3.set_yticks([0, 1] if len(runs) == 1 else [])  # the rows: the runs' colours, bottom up as listed
    ax3.set_ylim(-0.1 if len(runs) == 1 else -0.2, 1.5 * (len(runs) - 1) + (1.1 if len(runs) == 1 else 1.2))
    ax4.set_ylabel("P_rec / W")
    if len(runs) > 1:
        ax4.legend(loc="upper right", fontsize=7)
    zero_note(ax4, "P_rec", pulses, energy=_ledger(runs, names, "E_rec_gross"))
    return _plot("fig7_cyclic", fig, title, "long-duration cyclic steering: speed, steering command and front-wheel "
                 "angle, each run's regeneration flag (a row each, 0 to 1) and regenerative power P_rec (Fig. 7)",
                 runs)


RETAINED = "retained_power"  # gid of Fig. 8's retained-power line


def retained_power(ledger: Trace, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(t, P): the retained (net) recovered power, the slope of the ledger's cumulative
    E_rec_net = E_rec_gross - E_R between its records (an envelope: between its columns'
    midpoints), at the middle of each interval. Why the ledger and not P_rec - P_R from the
    truth: a chopper switched per period (the traditional drive) burns 14 W pulses whose mean is
    what it retains, and a binned truth trace keeps only each column's extremes."""
    t, y = _series(ledger, offset)
    e = y.get("E_rec_net")
    if e is None or len(t) < 2:
        return np.zeros(0), np.zeros(0)
    if ledger.binned:  # (min, max) per column: its midpoint; the last column may be partial
        t, e = t[:-2:2], 0.5 * (e[:-2:2] + e[1:-2:2])  # (its midpoint is not at its centre): left out
    dt = np.diff(t)
    ok = dt > 0
    return (0.5 * (t[1:] + t[:-1]))[ok], (np.diff(e)[ok] / dt[ok])


def _fig8_power(runs, names):
    fig, axs, title = _figure(len(runs), "Fig. 8: retained (net) recovered power", runs, names, 1.8)
    for i, (ax, r, n) in enumerate(zip(axs, runs, names)):
        t, y = _series(r.truth, r.t_offset)
        ax.plot(t, y["P_rec"], color="0.75", lw=0.6, label="gross P_rec")
        tp, p = retained_power(r.ledger, r.t_offset)
        ax.plot(tp, p, color=f"C{i}", lw=0.9, label="retained, d(E_rec_net)/dt", gid=RETAINED)
        ax.set_ylabel("P / W")
        ax.set_title(n, fontsize=9, loc="left")
        key, net = _ledger([r], [n], "E_rec_net")
        if math.isfinite(net[n]):
            span = r.t_end if r.t_end > 0 else math.nan
            ax.text(0.99, 0.96, f"retained E_rec_net = {net[n]:.3g} J (mean {net[n] / span:.3g} W)",
                    transform=ax.transAxes, va="top", ha="right", fontsize=8, gid=RETAINED,
                    bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.6", "alpha": 0.9})
        if i == 0:
            ax.legend(loc="upper left", fontsize=7)
    return _plot("fig8_recovered_power", fig, title, "retained (net) recovered power per controller, the slope of the "
                 "ledger's E_rec_net = E_rec_gross - E_R, over the gross recovered power P_rec (grey) (Fig. 8)", runs)


def _fig8_energy(runs, names):
    fig, (ax,), title = _figure(1, "Cumulative recovered energy (ledger)", runs, names, 3.6)
    for i, (r, n) in enumerate(zip(runs, names)):
        t, y = _series(r.ledger, r.t_offset)
        ax.plot(t, y["E_rec_gross"], color=f"C{i}", lw=1.2, label=f"gross: {n}")
        ax.plot(t, y["E_rec_net"], color=f"C{i}", lw=1.0, ls="--", label=f"net: {n}")
    ax.set_ylabel("E / J")
    ax.legend(loc="best", fontsize=8)
    return _plot("fig8_cumulative_energy", fig, title, "cumulative gross and net recovered energy per controller, "
                 "from the ledger (Fig. 7/8)", runs)


# ---------------------------------------------------------------------------- Fig. 9b


# (ledger key, bar label) per panel, and the ratios captioned under each group: (numerator,
# denominator, the ledger's own name for it or ""), each term named by the first word of its
# bar's label. Both terms of a ratio are bars of its panel.
RECOVERY_BARS = (("E_SAT_ava", "available E_SAT_ava"), ("E_rec_gross", "gross recovered E_rec_gross"),
                 ("E_rec_net", "net recovered E_rec_net"), ("E_R", "lost in the resistor E_R"))
RECOVERY_RATIOS = (("E_rec_gross", "E_SAT_ava", ""), ("E_rec_net", "E_SAT_ava", "eta_rec"))
STEERING_BARS = (("E_steer", "consumed E_steer"), ("E_rec_gross", "captured E_rec_gross"))
STEERING_RATIOS = (("E_rec_gross", "E_steer", "capture_gross"),)
CAPTION_OFFSET_PT = 16  # the ratios' first line below the axis
TICKS_IN = 0.1  # the tick labels' room above the captions (inside the caption offset)
CHAR_PT = 4.4  # width of a character at the captions' 7 pt, a little generous
BAR_COLORS = {"E_SAT_ava": "C0", "E_rec_gross": "C1", "E_rec_net": "C2", "E_R": "C3", "E_steer": "C4"}


def _fig9b(runs, names):
    fig, (ax1, ax2), title = _figure(2, "Fig. 9b-style: energy recovered and consumed (final ledger)", runs, names,
                                     3.3, sharex=False)
    ledgers = [r.ledger_final or {} for r in runs]
    lines = max(_bars(ax1, "recovered from the SAT (E_rec_net = E_rec_gross - E_R)", RECOVERY_BARS, RECOVERY_RATIOS,
                      ledgers, names),
                _bars(ax2, "consumed by the steering, and the share of it captured", STEERING_BARS, STEERING_RATIOS,
                      ledgers, names))
    # under each panel: its tick labels, the captions' offset, their lines at 7 pt
    _margins_below(fig, 2, title.count("\n") + 1, TICKS_IN + (CAPTION_OFFSET_PT + 1.25 * 7 * lines + 4) / 72)
    return _plot("fig9b_energy", fig, title, "energy recovered from the SAT (available, gross, net, lost in the "
                 "resistor) and consumed by the steering against the energy captured, final ledger; under each "
                 "group the ratios of its own bars (Fig. 9b)", runs)


def _bars(ax: Any, heading: str, bars: Sequence[tuple[str, str]], ratios: Sequence[tuple[str, str, str]],
          ledgers: Sequence[dict[str, Any]], names: Sequence[str]) -> int:
    """Grouped bars of ledger terms (one group per run), each labelled with its value; a bar too
    low to see gets a heavy line at its height and an arrow with its name and value; under each
    group the ratios of its bars. Returns the most lines a group's ratios took."""
    x = np.arange(len(ledgers))
    w = 0.8 / len(bars)
    values = {k: [_float(led.get(k)) for led in ledgers] for k, _ in bars}
    top = max([abs(v) for vs in values.values() for v in vs if math.isfinite(v)], default=0.0)
    for j, (k, label) in enumerate(bars):
        xs = x + (j - (len(bars) - 1) / 2) * w
        color = BAR_COLORS[k]
        cont = ax.bar(xs, np.nan_to_num(values[k]), w, label=label, color=color)
        for xi, v, patch in zip(xs, values[k], cont.patches):
            patch.set_gid(k)
            if math.isfinite(v) and abs(v) >= SMALL_BAR * top:
                ax.annotate(f"{v:.3g}", (xi, v), xytext=(0, 2), textcoords="offset points", ha="center",
                            va="bottom" if v >= 0 else "top", fontsize=7, gid=BAR_VALUE)
                continue
            at = v if math.isfinite(v) else 0.0
            ax.hlines(at, xi - w / 2, xi + w / 2, color=color, lw=3)
            # neighbouring small bars' labels stand at different heights, so they do not overlap
            ax.annotate(f"{v:.3g} J" if math.isfinite(v) else "not logged", (xi, at), xytext=(0, 16 + 12 * (j % 3)),
                        textcoords="offset points", ha="center", fontsize=7, gid=BAR_VALUE,
                        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": color, "lw": 0.6},
                        arrowprops={"arrowstyle": "->", "color": color, "lw": 1.0})
    word = {k: label.split()[0] for k, label in bars}
    chars = max(int(0.8 * 72 * WIDTH_IN / len(ledgers) / CHAR_PT), 16)  # a group's width
    most = 0
    for i in range(len(ledgers)):
        lines = []
        for num, den, logged in ratios:
            a, b = values[num][i], values[den][i]
            share = 100 * a / b if math.isfinite(a) and math.isfinite(b) and b else math.nan
            # no-break spaces: a wrapped caption keeps "= 46.6 %" on one line
            text = f"{word[num]} / {word[den]} =\u00a0" + (f"{share:.1f}\u00a0%" if math.isfinite(share) else "—")
            own = _float(ledgers[i].get(logged)) if logged else math.nan
            if math.isfinite(own):  # the ledger's own name for it; one that disagrees with its terms is shown
                agree = math.isfinite(share) and abs(own - share) <= 1e-6 * max(abs(own), 1.0)
                text += f" ({logged})" if agree else f" (but the ledger's {logged} = {own:.3g} %)"
            lines += textwrap.wrap(text, chars)
        most = max(most, len(lines))
        ax.annotate("\n".join(lines), (x[i], 0), xycoords=("data", "axes fraction"),
                    xytext=(0, -CAPTION_OFFSET_PT), textcoords="offset points", ha="center", va="top", fontsize=7,
                    gid=RATIO)
    ax.set_xticks(x, names)
    ax.set_ylabel("E / J")
    ax.set_title(heading, fontsize=9, loc="left")
    ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]), top=max(top * 1.35, 1e-3))
    ax.legend(loc="upper center", ncol=len(bars), fontsize=7)
    ax.grid(False, axis="x")
    return most


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"


# ---------------------------------------------------------------------------- all of them


def recipes(runs: Sequence[RunData], names: Sequence[str], options: ReportOptions) -> list[Recipe]:
    """Every figure of a report, in the page's order, not yet built (hil.report._drawing builds
    them in two processes). A figure with nothing to show is left out or builds None (no truth: no time
    plots; runs up to options.long_run_s: no Fig. 7/8)."""
    with_truth = [(r, n) for r, n in zip(runs, names) if r.truth.count]
    tr, tn = [r for r, _ in with_truth], [n for _, n in with_truth]
    long = [(r, n) for r, n in with_truth if r.t_end > options.long_run_s]
    k = len(tr)
    out: list[Recipe] = []
    if tr:  # costs: seconds to save, measured, per run shown
        out += [Recipe(lambda: _fig5a(tr, tn), 0.14 * k), Recipe(lambda: _fig_zoom(tr, tn), 0.36 * k),
                Recipe(lambda: _fig5b(tr, tn), 0.18 * k), Recipe(lambda: _fig5c(tr, tn), 0.32 * k),
                Recipe(lambda: _fig5d(tr, tn), 0.36 * k), Recipe(lambda: _fig6(tr, tn), 0.25 * k)]
    if long:
        lr, ln = [r for r, _ in long], [n for _, n in long]
        out.append(Recipe(lambda: _fig7(lr, ln), 0.25 * len(lr)))
        out.append(Recipe(lambda: _fig8_power(lr, ln), 0.2 * len(lr)))
        led = [(r, n) for r, n in long if r.ledger.count]
        if led:
            out.append(Recipe(lambda: _fig8_energy([r for r, _ in led], [n for _, n in led]), 0.07 * len(led)))
    if any(r.ledger_final for r in runs):
        out.append(Recipe(lambda: _fig9b(runs, names), 0.3 * len(runs)))
    return out


def build(runs: Sequence[RunData], names: Sequence[str], options: ReportOptions) -> list[Plot]:
    """Every figure of a report as a `Plot`, built here, in the page's order."""
    return [p for p in (r.make() for r in recipes(runs, names, options)) if p is not None]
