"""Reports from run logs: the energy table of eq (16), run metrics, assertions, paper-style plots."""

from ._report import ReportError, ReportOptions, make_report

__all__ = ["ReportError", "ReportOptions", "make_report"]
