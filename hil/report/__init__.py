"""Reports from run logs: the energy table of eq (16), run metrics, assertions, paper-style plots;
and from a sweep's results table: pass rates, worst cases, heat map, pass/fail scatter, histograms."""

from ._report import ReportError, ReportOptions, make_report

__all__ = ["ReportError", "ReportOptions", "make_report",
           "DEFAULT_METRIC", "DEFAULT_WORST", "SweepReportOptions", "SweepReportResult", "make_sweep_report"]

_SWEEP = ("DEFAULT_METRIC", "DEFAULT_WORST", "SweepReportOptions", "SweepReportResult", "make_sweep_report")


def __getattr__(name: str) -> object:
    # The sweep report is imported on first use: it imports matplotlib, which `hil report`
    # imports in a second process while the first reads the logs (hil/report/_drawing.py).
    if name in _SWEEP:
        from . import _sweep

        return getattr(_sweep, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
