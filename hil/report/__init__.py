"""Reports from run logs: the energy table of eq (16), run metrics, assertions, paper-style plots;
and from a sweep's results table: pass rates, worst cases, heat map, pass/fail scatter, histograms."""

from ._report import ReportError, ReportOptions, make_report
from ._sweep import DEFAULT_METRIC, DEFAULT_WORST, SweepReportOptions, SweepReportResult, make_sweep_report

__all__ = ["ReportError", "ReportOptions", "make_report",
           "DEFAULT_METRIC", "DEFAULT_WORST", "SweepReportOptions", "SweepReportResult", "make_sweep_report"]
