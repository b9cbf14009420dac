"""The sweep behind `hil sweep` (hil.cli._sweep): one test plan run at several values of one or
more of its keys, the runs spread over the local cores (concurrent.futures.ProcessPoolExecutor,
one plan variant per task).

A parameter is a key path into the plan's YAML, dotted: `scenario.speed` (alias `speed`),
`seed`, `scenario.steering.3.over` (a number indexes a list), `plant.overrides.bus.C_dc` (below
`plant.overrides` the rest is one parameter name, as `--set` takes it). Values are a comma list;
a unit written after the last value applies to the bare numbers before it (`10,20 km/h`). Several
--param give every combination. Each variant is the plan's YAML with those keys replaced, written
to a temporary file and validated by hil.plans._plan like any plan (all variants before anything runs),
so a bad value is the same one-line error a plan would give. A variant runs all the plan's
controllers in one process, so `compare:` assertions keep working.

Workers are started with "spawn" (a clean interpreter each): numba loads the compiled plant
kernel from its on-disk cache once per worker (~1 s), not once per run. Runs on a real CAN bus
would hear each other, so a plan on a non-virtual bus runs with --jobs 1 only.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import os
import re
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Sequence

import yaml

from hil.errors import SweepError

ALIASES = {"speed": "scenario.speed"}

# columns of the text table: (metric, header, format)
COLUMNS = (
    ("u_dc_max", "u_dc_max V", "{:.3f}"),
    ("E_R", "E_R J", "{:.4f}"),
    ("E_steer", "E_steer J", "{:.3f}"),
    ("E_rec_gross", "E_rec_gross J", "{:.3f}"),
    ("E_rec_net", "E_rec_net J", "{:.3f}"),
    ("capture_gross", "capture %", "{:.2f}"),
    ("eta_rec", "eta_rec %", "{:.1f}"),
    ("P_rec_peak", "P_rec pk W", "{:.2f}"),
)


@dataclass(frozen=True)
class Param:
    key: str  # as given (an alias resolved)
    values: tuple[Any, ...]  # YAML scalars: 10, 0.4, "30 km/h", True


@dataclass
class SweepPoint:
    """One variant: the values it was run with and one dict per controller run."""

    values: dict[str, Any]
    plan: str  # the variant's plan name
    runs: list[dict[str, Any]] = field(default_factory=list)  # RunOutcome.as_json() + every metric
    wall_time_s: float = 0.0  # the worker's time for the variant (all its controllers)

    @property
    def passed(self) -> bool:
        return bool(self.runs) and all(r["verdict"] == "pass" for r in self.runs)

    def run(self, controller: str) -> dict[str, Any]:
        for r in self.runs:
            if r["controller"] == controller:
                return r
        raise KeyError(f"no run of controller {controller!r} at {self.values}")


# --------------------------------------------------------------------------- parameters

_NUM = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def parse_param(text: str) -> Param:
    """'speed=10,20,30 km/h' -> Param('scenario.speed', ('10 km/h', '20 km/h', '30 km/h'))."""
    if "=" not in text:
        raise SweepError(f"--param {text!r}: expected KEY=V1,V2,..., e.g. --param speed=10,20,30 km/h")
    key, rhs = (s.strip() for s in text.split("=", 1))
    if not key or not re.match(r"^[A-Za-z0-9_.]+$", key) or ".." in key or key.startswith(".") or key.endswith("."):
        raise SweepError(f"--param {text!r}: expected a dotted key such as scenario.speed or plant.overrides.bus.C_dc")
    items = [s.strip() for s in rhs.split(",")]
    if not rhs or any(not s for s in items):
        raise SweepError(f"--param {text!r}: expected a comma list of values, e.g. 10,20,30 km/h")
    last = items[-1].split(None, 1)
    if len(last) == 2 and _NUM.match(last[0]):  # a unit after the last value: give it to bare numbers
        unit = last[1]
        items = [f"{s} {unit}" if _NUM.match(s) else s for s in items]
    values = []
    for s in items:
        try:
            v = yaml.safe_load(s)
        except yaml.YAMLError:
            v = s
        if isinstance(v, (dict, list)) or v is None:
            raise SweepError(f"--param {text!r}: value {s!r} is not a scalar")
        values.append(v)
    return Param(ALIASES.get(key, key), tuple(values))


def _set(doc: dict[str, Any], key: str, value: Any) -> None:
    """Set `key` (dotted path) in the plan document; missing mappings are created."""
    parts = key.split(".")
    if parts[:2] == ["plant", "overrides"] and len(parts) > 2:
        plant = doc.setdefault("plant", {}) or {}
        doc["plant"] = plant
        ov = plant.setdefault("overrides", {}) or {}
        plant["overrides"] = ov
        _set_override(ov, parts[2:], value)
        return
    node: Any = doc
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        where = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise SweepError(f"--param {key}: {where}: expected a list index below {len(node)}")
            idx: Any = int(part)
        elif isinstance(node, dict):
            idx = part
        else:
            raise SweepError(f"--param {key}: {'.'.join(parts[:i])} is a value ({node!r}), not a mapping or list")
        if last:
            node[idx] = value
        else:
            if isinstance(node, dict) and node.get(idx) is None:
                node[idx] = {}
            node = node[idx]


def _set_override(ov: dict[str, Any], parts: list[str], value: Any) -> None:
    """Overrides may be nested ('bus: {C_dc: x}') or dotted ('bus.C_dc: x'): follow the nesting
    the plan already has, then set the dotted remainder."""
    node, depth = ov, 0
    while depth < len(parts) - 1 and isinstance(node.get(parts[depth]), dict):
        node = node[parts[depth]]
        depth += 1
    node[".".join(parts[depth:])] = value


def _slug(value: Any) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]", "", str(value))
    return s or "x"


def variants(params: Sequence[Param]) -> list[dict[str, Any]]:
    """Every combination of the parameters' values, in order (the last parameter varies fastest)."""
    return [dict(zip([p.key for p in params], combo)) for combo in itertools.product(*[p.values for p in params])]


def variant_text(plan_text: str, values: dict[str, Any], name: str) -> str:
    doc = yaml.safe_load(plan_text)
    if not isinstance(doc, dict):
        raise SweepError("the plan is not a YAML mapping")
    for k, v in values.items():
        _set(doc, k, v)
    doc["name"] = name
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120)


# --------------------------------------------------------------------------- running

def _run_variant(path: str, log_dir: str | None, controller: str | None) -> tuple[list[dict[str, Any]], float]:
    """Worker: load and run one variant (a top-level function, so it pickles)."""
    from ._plan import load_plan
    from ._runner import RunOptions, run_plan

    t0 = time.perf_counter()
    plan = load_plan(path)
    res = run_plan(plan, RunOptions(log_dir=Path(log_dir) if log_dir else None, controller=controller))
    runs = []
    for out in res.runs:
        d = out.as_json()
        d["metrics"] = {k: _finite(v) for k, v in out.metrics.items() if isinstance(v, (int, float))}
        d["assertions"] = [{**a, "detail": r.detail} for a, r in zip(d["assertions"], out.results)]
        runs.append(d)
    return runs, time.perf_counter() - t0


def _finite(v: Any) -> Any:
    f = float(v)
    return f if math.isfinite(f) else None


def default_jobs() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def sweep(plan_path: str | Path, params: Sequence[Param], *, jobs: int | None = None,
          log_dir: str | Path | None = None, controller: str | None = None) -> list[SweepPoint]:
    """Run the plan once per combination of the parameters' values, `jobs` variants at a time.
    Every variant is validated first (SweepError naming the variant on the first bad one).
    Returns the points in the order of `variants(params)`."""
    from ._plan import PlanError, load_plan

    path = Path(plan_path)
    try:
        base = load_plan(path)
    except PlanError as e:
        raise SweepError(str(e)) from None
    text = base.source.decode("utf-8")  # the bytes validated, read once (the loader checked UTF-8)
    if not params:
        raise SweepError("nothing to sweep: give at least one --param KEY=V1,V2,...")
    combos = variants(params)
    jobs = max(1, min(jobs or default_jobs(), len(combos)))
    if jobs > 1 and base.bus.interface != "virtual":
        raise SweepError(f"{path}: the plan runs on bus {base.bus.interface!r}; parallel runs would share it "
                         f"(use --jobs 1)")
    with tempfile.TemporaryDirectory(prefix="hil-sweep-") as tmp:
        files: list[tuple[dict[str, Any], str, Path]] = []
        names: set[str] = set()
        for values in combos:
            name = base.name + "-" + "-".join(f"{k.split('.')[-1]}{_slug(v)}" for k, v in values.items())
            if len(name) > 64:  # the plan name rule (docs/test_plans.md, "Input bounds"): a readable prefix + hash
                name = f"{name[:53]}-{hashlib.sha1(name.encode()).hexdigest()[:10]}"
            while name in names:
                name = name[:-1] + "_" if len(name) >= 64 else name + "_"
            names.add(name)
            desc = ", ".join(f"{k}={v}" for k, v in values.items())
            f = Path(tmp) / f"{name}.yaml"
            f.write_text(variant_text(text, values, name), encoding="utf-8")
            try:
                load_plan(f)
            except PlanError as e:
                raise SweepError(f"{path} with {desc}: key {e.key!r}: expected {e.expected}, found {e.found}") from None
            files.append((values, name, f))
        points = [SweepPoint(values=v, plan=n) for v, n, _ in files]
        logs = str(log_dir) if log_dir is not None else None
        if jobs == 1:
            for pt, (_, _, f) in zip(points, files):
                pt.runs, pt.wall_time_s = _checked(lambda: _run_variant(str(f), logs, controller), pt, f, path)
        else:
            pool = ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"))
            try:
                futs = [pool.submit(_run_variant, str(f), logs, controller) for _, _, f in files]
                for pt, fut, (_, _, f) in zip(points, futs, files):
                    pt.runs, pt.wall_time_s = _checked(fut.result, pt, f, path)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    return points


def _checked(get: Any, pt: SweepPoint, variant: Path, plan: Path) -> tuple[list[dict[str, Any]], float]:
    """A run that cannot start (hil.plans._runner.RunError) is the user's to fix: one line naming the
    variant and the plan it came from (not the temporary file)."""
    from ._runner import RunError

    try:
        return get()
    except RunError as e:
        raise SweepError(f"variant {pt.plan}: {str(e).replace(str(variant), str(plan))}") from None
    except BrokenProcessPool:
        raise SweepError("a sweep worker process died; from a script, call sweep() under "
                         "`if __name__ == \"__main__\":` (workers are spawned and import the main module)") from None


# --------------------------------------------------------------------------- output

def format_table(points: Sequence[SweepPoint]) -> str:
    keys = list(points[0].values) if points else []
    head = [k.split(".")[-1] for k in keys] + ["controller", "verdict"] + [h for _, h, _ in COLUMNS]
    rows = []
    for pt in points:
        for r in pt.runs:
            m = r["metrics"]
            cells = [str(pt.values[k]) for k in keys] + [r["controller"], r["verdict"]]
            cells += [fmt.format(m[k]) if m.get(k) is not None else "-" for k, _, fmt in COLUMNS]
            rows.append(cells)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)
