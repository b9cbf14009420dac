"""Test plans: the model, loading and validation, units, the scenario, assertions, the runner
that builds a run from a plan, the local process pool that runs them in parallel, the sweep that runs a plan at several values of its keys, and a plan
as test items (the parts its comparisons join, a run's JUnit properties)."""

from ._assertions import AssertionResult, BusLog, CompareCheck, RunRecord, evaluate, format_table
from ._parts import plan_parts, run_properties
from ._plan import ControllerSpec, Plan, PlanError, load_plan, load_plans, plan_files, vocabulary
from ._pool import Cancelled, Task, TaskResult, Worker, default_jobs, peak_rss_mb, run_tasks
from ._provenance import LOG_ATTACHMENTS, PROVENANCE_KEYS, canonical_params, code_version, provenance
from ._runner import METRIC_KEYS, PlanResult, RunError, RunOptions, RunOutcome, effective_params, run_plan, run_plans
from ._engines import ENGINES as SWEEP_ENGINES
from ._journal import JOURNAL, PARQUET, compact, flatten_row, read_journal
from ._sweep import Param, Sampling, SweepPoint, parse_dist, parse_param, point_key, si_value, sweep
from ._sweep import default_out as default_sweep_out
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
    "SWEEP_ENGINES", "JOURNAL", "PARQUET", "Sampling", "compact", "default_sweep_out", "flatten_row", "parse_dist",
    "point_key", "read_journal", "si_value",
    "UnitError", "format_quantity", "parse_quantity", "to_si",
]
