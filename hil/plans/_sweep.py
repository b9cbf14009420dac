"""The sweep behind `hil sweep` (hil.cli._sweep): one test plan run at many points, each a set of
values of its keys: a grid (every combination of the values given) or a Monte Carlo / Latin
hypercube sample (hil.plans._sampling), the points run on an engine (hil.plans._engines: the
local process pool, or Dask) and kept in a results folder (hil.plans._journal). docs/sweeps.md.

A parameter is a key path into the plan's YAML, dotted: `scenario.speed` (alias `speed`),
`seed`, `scenario.steering.3.over` (a number indexes a list), `plant.overrides.bus.C_dc` (below
`plant.overrides` the rest is one parameter name, as `--set` takes it). Grid values are a comma
list; a unit written after the last value applies to the bare numbers before it (`10,20 km/h`).
Each variant is the plan's YAML with those keys replaced, validated by hil.plans._plan like any
plan (all variants before anything runs), so a bad value is the same one-line error a plan would
give. A variant runs all the plan's controllers in one process, so `compare:` assertions keep
working. Each point carries its plan seed: the plan's (or a `seed` parameter's) in a grid, one
derived from the sweep seed and the point's index in a sample.

Runs on a real CAN bus would hear each other, so a plan on a non-virtual bus runs with --jobs 1 only.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import shlex
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hil import units
from hil.errors import SweepError

from ._engines import PointEnd, PointTask, run_points
from ._pool import default_jobs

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

    values: dict[str, Any]  # as given (a grid's "30 km/h", a draw's "37.2 km/h")
    plan: str  # the variant's plan name
    # RunOutcome.as_json() + every metric; a point resumed from the journal, or one without runs
    # (its worker died twice, it crashed), has its journal rows
    runs: list[dict[str, Any]] = field(default_factory=list)
    wall_time_s: float = 0.0  # the worker's time for the variant (all its controllers)
    index: int = 0
    key: str = ""  # hil.plans._sweep.point_key
    seed: int = 0  # its plan seed
    status: str = ""  # the last attempt's: "done" | "worker_died" | "cancelled"; "" not run (stopped)
    attempt: int = 0
    resumed: bool = False  # done in an earlier sweep into the same folder: not run again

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


def variant_text(plan_text: str, values: dict[str, Any], name: str, plan_dir: Path | None = None) -> str:
    """The plan's YAML with `values` set and `name`; with plan_dir, its contract files made absolute
    (relative to plan_dir), so that the variant runs from any folder (a worker's, DIR/plans/)."""
    doc = yaml.safe_load(plan_text)
    if not isinstance(doc, dict):
        raise SweepError("the plan is not a YAML mapping")
    for k, v in values.items():
        _set(doc, k, v)
    doc["name"] = name
    contract = doc.get("contract")
    if plan_dir is not None and isinstance(contract, dict):
        for k in ("dbc", "map"):
            if isinstance(contract.get(k), str) and not Path(contract[k]).is_absolute():
                contract[k] = str((plan_dir / contract[k]).resolve())
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120)


# --------------------------------------------------------------------------- running

@dataclass(frozen=True)
class Sampling:
    """A Monte Carlo or Latin-hypercube sweep: a distribution per key (hil.plans._sampling's
    Dist), `samples` points drawn from `seed`, which also gives each point its plan seed."""

    dists: dict[str, Any]
    samples: int
    seed: int = 0
    method: str = "mc"  # "mc" | "lhs"


def si_param(v: Any) -> tuple[Any, str | None]:
    """A parameter's value for the results table and the SI unit it is now in: a number with a
    unit in SI ('30 km/h' -> (8.33, 'm/s')), a plain number, a word or a bool as it is (unit None;
    also a unit hil.units does not know, which the plan loader took: its text is kept)."""
    if isinstance(v, (bool, int)):
        return v, None  # a bool, or an integer (a seed, a count) that a float would only blur
    parts = units.split(v)
    if parts is None:
        return (v if isinstance(v, str) else str(v)), None
    x, unit = parts
    dim = units.dimension_of(unit)
    if dim is None:
        return v, None
    return _finite(x * dim[1]), units.SI_UNITS[dim[0]] or None


def si_value(v: Any) -> Any:
    """si_param's value alone."""
    return si_param(v)[0]


def point_key(plan_text: str, values: dict[str, Any], seed: int, controller: str | None) -> str:
    """What a finished point is known by on resume: plan text, parameters as given, seed,
    project version (and revision), and the --controller chosen (another choice runs other runs)."""
    from ._provenance import code_version

    material = json.dumps([plan_text, values, seed, list(code_version()), controller], sort_keys=True, default=str)
    return hashlib.sha256(material.encode("utf-8")).hexdigest()[:16]


@dataclass(frozen=True)
class _Prepared:
    task: PointTask
    values: dict[str, Any]
    key: str
    seed: int
    labels: tuple[str, ...]  # the controllers its runs are (a row each when a point has no runs)


def _points(path: Path, text: str, base: Any, combos: list[dict[str, Any]], seeds: list[int | None],
            controller: str | None, log_dir: str | None) -> list[_Prepared]:
    """Each point's variant, validated as a plan (all before anything runs)."""
    from ._plan import PlanError, load_plan
    from ._runner import _select

    out: list[_Prepared] = []
    names: set[str] = set()
    for i, (values, seed) in enumerate(zip(combos, seeds)):
        if seed is None:
            name = base.name + "-" + "-".join(f"{k.split('.')[-1]}{_slug(v)}" for k, v in values.items())
        else:  # a drawn value has all its digits: the point's index names it
            name = f"{base.name}-p{i}"
        if len(name) > 64:  # the plan name rule (docs/test_plans.md, "Input bounds"): a readable prefix + hash
            name = f"{name[:53]}-{hashlib.sha1(name.encode()).hexdigest()[:10]}"
        while name in names:
            name = name[:-1] + "_" if len(name) >= 64 else name + "_"
        names.add(name)
        set_values = dict(values) if seed is None else {**values, "seed": seed}
        vt = variant_text(text, set_values, name, plan_dir=path.parent)
        try:
            plan = load_plan(path, source=vt.encode("utf-8"))
        except PlanError as e:
            desc = ", ".join(f"{k}={v}" for k, v in set_values.items())
            raise SweepError(f"{path} with {desc}: key {e.key!r}: expected {e.expected}, found {e.found}") from None
        labels = tuple(c.label for c in _select(plan, controller))
        task = PointTask(index=i, name=name, text=vt, path=str(path), controller=controller, log_dir=log_dir)
        out.append(_Prepared(task, dict(values), point_key(text, values, plan.seed, controller), plan.seed, labels))
    return out


def default_out(plan_path: str | Path, spec: Sequence[str]) -> Path:
    """The results folder when --out is not given: logs/sweeps/<plan file's stem>-<hash of the
    plan's path and the sweep's arguments>, so the same command run again resumes in it."""
    digest = hashlib.sha256(json.dumps([str(Path(plan_path).resolve()), list(spec)]).encode()).hexdigest()[:10]
    return Path("logs") / "sweeps" / f"{Path(plan_path).stem}-{digest}"


def sweep(plan_path: str | Path, params: Sequence[Param] = (), *, sampling: Sampling | None = None,
          jobs: int | None = None, log_dir: str | Path | None = None, controller: str | None = None,
          engine: str = "local", address: str | None = None, out: str | Path | None = None,
          stop: Callable[[], bool] | None = None, on_point: Callable[[SweepPoint], None] | None = None
          ) -> list[SweepPoint]:
    """Run the plan at every point: each combination of the grid's values, or `sampling`'s draws.
    Every variant is validated first (SweepError naming the variant on the first bad one). `out`:
    the results folder (journal.jsonl per point, results.parquet at the end and when stopped);
    points whose key has a done row there are not run again. stop(): no new point starts once it
    is true. Returns the points in their order, those not run (stopped) without runs."""
    from ._plan import PlanError, load_plan
    from ._runner import _select, _warm

    path = Path(plan_path)
    try:
        base = load_plan(path)
    except PlanError as e:
        raise SweepError(str(e)) from None
    text = base.source.decode("utf-8")  # the bytes validated, read once (the loader checked UTF-8)
    combos, seeds = _combos(params, sampling)
    jobs = max(1, jobs or default_jobs())
    if jobs > 1 and address is None and base.bus.interface != "virtual":
        raise SweepError(f"{path}: the plan runs on bus {base.bus.interface!r}; parallel runs would share it "
                         f"(use --jobs 1)")
    prepared = _points(path, text, base, combos, seeds, controller, str(log_dir) if log_dir is not None else None)
    points = [SweepPoint(values=p.values, plan=p.task.name, index=p.task.index, key=p.key, seed=p.seed)
              for p in prepared]
    folder = Path(out) if out is not None else None
    journal = None
    if folder is not None:
        from ._journal import JOURNAL, Journal, read_journal

        done: dict[str, list[dict[str, Any]]] = {}
        for row in read_journal(folder / JOURNAL):
            if row.get("status") == "done":
                done.setdefault(row["key"], []).append(row)
        for p, pt in zip(prepared, points):
            # done only with a row for each of its controllers: a sweep stopped between the rows
            # of one point (a second Ctrl-C) runs that point again
            if set(p.labels) <= {r["controller"] for r in done.get(pt.key, ())}:
                pt.runs = list({r["controller"]: r for r in done[pt.key]}.values())  # the last of each
                pt.status, pt.resumed = "done", True
                if on_point is not None:
                    on_point(pt)
        _save_variants(folder, prepared)
        journal = Journal(folder)
    todo = [p for p, pt in zip(prepared, points) if not pt.resumed]
    try:
        if todo and engine == "local":
            _warm([(base, [(spec, False) for spec in _select(base, controller)])])  # before the pool forks
        ends = run_points(engine, [p.task for p in todo], min(jobs, max(1, len(todo))), address=address, stop=stop)
        by_index = {p.task.index: p for p in todo}
        for end in ends:
            p, pt = by_index[end.task.index], points[end.task.index]
            rows = _rows(p, end, folder)
            if journal is not None:
                journal.append(rows)
            pt.attempt, pt.status, pt.wall_time_s = end.task.attempt, end.status, end.wall_time_s
            pt.runs = end.runs if end.status != "worker_died" else []
            if not end.runs:
                pt.runs = rows  # no runs (a crash, a death): the rows say why
            if on_point is not None:
                on_point(pt)
    finally:
        if journal is not None:
            journal.close()
            from ._journal import compact

            compact(folder)
    return points


def _combos(params: Sequence[Param], sampling: Sampling | None) -> tuple[list[dict[str, Any]], list[int | None]]:
    """The points' values and, for a sampled sweep, their plan seeds (None: the plan's own, or a
    `seed` parameter's)."""
    if sampling is None:
        if not params:
            raise SweepError("nothing to sweep: give at least one --param KEY=V1,V2,...")
        combos = variants(params)
        return combos, [None] * len(combos)
    if params:
        raise SweepError("--samples draws every --param from a distribution (KEY=uniform:LO,HI UNIT, ...); "
                         "a grid's value list cannot be mixed in")
    if not sampling.dists:
        raise SweepError("nothing to sweep: give at least one --param KEY=uniform:LO,HI UNIT (or normal, "
                         "loguniform, choice)")
    if sampling.samples < 1:
        raise SweepError(f"--samples must be >= 1, got {sampling.samples}")
    try:
        from ._sampling import draw, point_seed
    except ImportError:  # pragma: no cover - hil/plans/_sampling.py is not in this build
        raise SweepError("--samples needs hil/plans/_sampling.py, not in this build") from None

    combos = draw(sampling.dists, sampling.samples, sampling.seed, sampling.method)
    seeds: list[int | None] = [None if "seed" in sampling.dists else point_seed(sampling.seed, i)
                               for i in range(len(combos))]
    return combos, seeds


def parse_dist(key: str, text: str) -> Any:
    """`--param KEY=uniform:LO,HI UNIT` (normal, loguniform, choice) as hil.plans._sampling reads it."""
    try:
        from ._sampling import parse_dist as parse
    except ImportError:  # pragma: no cover - hil/plans/_sampling.py is not in this build
        raise SweepError("--samples needs hil/plans/_sampling.py, not in this build") from None
    return parse(key, text)


def _save_variants(folder: Path, prepared: Sequence[_Prepared]) -> None:
    """DIR/plans/<variant>.yaml: what each row's reproduce command runs."""
    plans = folder / "plans"
    plans.mkdir(parents=True, exist_ok=True)
    for p in prepared:
        f = plans / f"{p.task.name}.yaml"
        if not f.exists() or f.read_text(encoding="utf-8") != p.task.text:
            f.write_text(p.task.text, encoding="utf-8")


def _rows(p: _Prepared, end: PointEnd, folder: Path | None) -> list[dict[str, Any]]:
    """The journal rows of one attempt at a point: one per controller run, or one per controller
    it would have run when there are no runs (its worker died, it crashed)."""
    converted = {k: si_param(v) for k, v in p.values.items()}
    params = {k: x for k, (x, _) in converted.items()}
    si_units = {k: u for k, (_, u) in converted.items() if u is not None}
    runs = end.runs or [{"controller": c, "plan": p.task.name, "verdict": "error", "metrics": {}, "provenance": {},
                         "wall_time_s": end.wall_time_s, "error": end.error} for c in p.labels]
    variant = (folder / "plans" / f"{p.task.name}.yaml") if folder is not None else Path(p.task.name + ".yaml")
    rows = []
    for r in runs:
        verdict = r["verdict"] if r["verdict"] in ("pass", "fail", "inconclusive", "error") else "error"
        error = r.get("error") or end.error
        if end.status == "cancelled" and not error:
            error = "cancelled (Ctrl-C or SIGTERM) before its verdict"
        rows.append({
            "key": p.key, "point": p.task.index, "params": params, "units": si_units, "seed": p.seed, "plan": r["plan"],
            "controller": r["controller"], "verdict": verdict, "metrics": dict(r.get("metrics") or {}),
            "provenance": dict(r.get("provenance") or {}),
            "reproduce": f"hil run {shlex.quote(str(variant))} --controller {shlex.quote(r['controller'])}",
            "wall_time_s": float(r.get("wall_time_s") or 0.0), "attempt": end.task.attempt, "status": end.status,
            "error": _one_line(error),
        })
    return rows


def _one_line(text: str | None) -> str | None:
    return None if text is None else " ".join(str(text).split())


def _finite(v: Any) -> Any:
    f = float(v)
    return f if math.isfinite(f) else None


# --------------------------------------------------------------------------- output

def _shown(value: Any) -> str:
    """A point's value for the table: a sampled number to 5 significant digits, in its unit."""
    num = None if isinstance(value, int) else units.split(value)
    if num is None or not math.isfinite(num[0]):
        return str(value)
    return f"{num[0]:.5g} {num[1]}".strip()


def format_table(points: Sequence[SweepPoint]) -> str:
    keys = list(points[0].values) if points else []
    head = [k.split(".")[-1] for k in keys] + ["controller", "verdict"] + [h for _, h, _ in COLUMNS]
    rows = []
    for pt in points:
        for r in pt.runs:
            m = r["metrics"]
            cells = [_shown(pt.values[k]) for k in keys] + [r["controller"], r["verdict"]]
            cells += [fmt.format(m[k]) if m.get(k) is not None else "-" for k, _, fmt in COLUMNS]
            rows.append(cells)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)
