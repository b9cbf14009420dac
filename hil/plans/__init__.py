"""Test plans: the model, loading and validation, units, the scenario, assertions, the runner
that builds a run from a plan, the local process pool that runs them in parallel, the sweep that runs a plan at several values of its keys, and a plan
as test items (the parts its comparisons join, a run's JUnit properties)."""

from ._assertions import AssertionResult, BusLog, CompareCheck, RunRecord, evaluate, format_table
from ._parts import plan_parts, run_properties
from ._plan import ControllerSpec, Plan, PlanError, load_plan, load_plans, plan_files, vocabulary
from ._pool import Cancelled, Task, TaskResult, Worker, default_jobs, peak_rss_mb, run_tasks
from ._provenance import LOG_ATTACHMENTS, PROVENANCE_KEYS, canonical_params, code_version, provenance
from ._runner import METRIC_KEYS, PlanResult, RunError, RunOptions, RunOutcome, effective_params, run_plan, run_plans
from ._sweep import Param, SweepPoint, parse_param, sweep
from ._sweep import format_table as format_sweep
from hil.units import UnitError, format_quantity, parse_quantity, to_si

__all__ = [
    "AssertionResult", "BusLog", "CompareCheck", "RunRecord", "evaluate", "format_table",
    "plan_parts", "run_properties",
    "ControllerSpec", "Plan", "PlanError", "load_plan", "load_plans", "plan_files", "vocabulary",
    "Cancelled", "Task", "TaskResult", "Worker", "default_jobs", "peak_rss_mb", "run_tasks",
    "LOG_ATTACHMENTS", "PROVENANCE_KEYS", "canonical_params", "code_version", "provenance",
    "METRIC_KEYS", "PlanResult", "RunError", "RunOptions", "RunOutcome", "effective_params", "run_plan", "run_plans",
    "Param", "SweepPoint", "format_sweep", "parse_param", "sweep",
    "UnitError", "format_quantity", "parse_quantity", "to_si",
]
