"""The refactoring guard: `hil run --json` (less wall time, log path and provenance) and the frame stream of
every shipped plan of 60 s or less, for every reference controller, recorded once and compared
bit for bit afterwards (tests/guard/test_guard.py).

    python tests/guard/guard.py record     # rewrite tests/guard/golden.json (a deliberate change)
    python tests/guard/guard.py check      # compare, print which cases differ
    python tests/guard/guard.py diff       # compare, print every field that differs (old -> new)

Each plan runs as shipped (its own controllers) and once more with `--controller X` for every
reference controller the plan does not list. The frame stream is hashed from the MCAP log as
(simulated time, direction, id, flags, dlc, data) in logged order.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).with_name("golden.json")
MAX_DURATION_S = 60.0


def shipped_plans() -> list[Path]:
    import yaml

    out = []
    for f in sorted((ROOT / "test_plans").rglob("*.yaml")):
        doc = yaml.safe_load(f.read_text())
        dur = str(doc.get("duration", "")).split()
        if dur and float(dur[0]) * {"s": 1.0, "ms": 1e-3, "min": 60.0}.get(dur[1] if len(dur) > 1 else "s", 1.0) <= MAX_DURATION_S:
            out.append(f)
    return out


def _names(plan: Path) -> set[str]:
    import yaml

    doc = yaml.safe_load(plan.read_text())
    ctrl = doc.get("controllers", ["ladrc"])
    ctrl = [ctrl] if isinstance(ctrl, str) else ctrl
    return {c if isinstance(c, str) else c["name"] for c in ctrl}


def cases() -> list[tuple[str, str | None]]:
    """(plan path relative to the repo, --controller or None for the plan as shipped)."""
    from hil.controllers.registry import CONTROLLERS  # every reference controller, traditional too

    out: list[tuple[str, str | None]] = []
    for p in shipped_plans():
        rel = str(p.relative_to(ROOT))
        out.append((rel, None))
        out.extend((rel, c) for c in CONTROLLERS if c not in _names(p))
    return out


def frame_digest(log: str) -> dict[str, object]:
    from hil.cli._rerun import log_stream  # the digest `hil rerun` compares a rerun by
    from hil.logs import open_log

    s = log_stream(open_log(log))
    return {"count": s.frames, "sha256": s.sha256}


def run_case(plan: str, controller: str | None) -> list[dict[str, object]]:
    from hil.cli import main

    with tempfile.TemporaryDirectory() as d:
        argv = ["run", str(ROOT / plan), "--json", "--quiet", "--log-dir", d]
        if controller:
            argv += ["--controller", controller]
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            main(argv)
        runs = []
        for line in buf.getvalue().splitlines():
            j = json.loads(line)
            log = j.pop("log")
            j.pop("wall_time_s")
            j.pop("peak_rss_mb")  # a measurement of the machine, as the wall time
            j.pop("provenance")  # the code's git revision and version: not the result
            j["frames"] = frame_digest(log)
            runs.append(j)
        return runs


def key(plan: str, controller: str | None) -> str:
    return f"{plan} --controller {controller}" if controller else plan


def record() -> None:
    golden = {key(p, c): run_case(p, c) for p, c in cases()}
    GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"recorded {len(golden)} cases in {GOLDEN}")


def _paths(a: object, b: object, where: str = "") -> list[str]:
    """Every JSON path where a and b differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _paths(a.get(k), b.get(k), f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _paths(x, y, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r} -> {b!r}"]


def check(verbose: bool = False) -> int:
    golden = json.loads(GOLDEN.read_text())
    bad = 0
    for p, c in cases():
        k = key(p, c)
        got = run_case(p, c)
        if got != golden.get(k):
            bad += 1
            print(f"DIFFERS: {k}")
            if verbose:
                for d in _paths(golden.get(k), got):
                    print(f"    {d}")
    print(f"{len(golden)} cases, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    if sys.argv[1:] == ["record"]:
        record()
    elif sys.argv[1:] == ["check"]:
        raise SystemExit(check())
    elif sys.argv[1:] == ["diff"]:
        raise SystemExit(check(verbose=True))
    else:
        raise SystemExit(__doc__)
