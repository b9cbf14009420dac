"""Provenance (hil.plans._provenance): the git revision of the code, read once per process from
the checkout the package is imported from; the canonical parameters and their hash; what a run
puts in its log, its JSON and sweep rows."""

from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path

import pytest

from hil.plans import (LOG_ATTACHMENTS, PROVENANCE_KEYS, RunOptions, canonical_params, effective_params, load_plan,
                       provenance, run_plan)
from hil.plans import _provenance as P
from plant_rt.params import PlantParams, apply_overrides
from tests.plans.test_runner import ROOT, write_plan


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout.strip()


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    r = tmp_path / "checkout"
    r.mkdir()
    _git(r, "init", "-q")
    (r / "tracked.txt").write_text("one\n")
    _git(r, "add", "tracked.txt")
    _git(r, "-c", "user.name=t", "-c", "user.email=t@t.invalid", "commit", "-q", "-m", "one")
    return r


def test_git_revision_is_head_and_dirty_only_for_tracked_changes(repo: Path) -> None:
    head = _git(repo, "rev-parse", "HEAD")
    assert P.git_revision(repo) == head
    (repo / "untracked.txt").write_text("new\n")  # not a change to a tracked file
    assert P.git_revision(repo) == head
    (repo / "tracked.txt").write_text("two\n")
    assert P.git_revision(repo) == head + "-dirty"
    _git(repo, "add", "tracked.txt")  # staged is still not HEAD
    assert P.git_revision(repo) == head + "-dirty"


def test_no_revision_outside_a_checkout_top_or_without_git(repo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    inner = repo / "site-packages"  # an installed copy inside some repository: not that repository's code
    inner.mkdir()
    assert P.git_revision(inner) is None
    monkeypatch.setenv("PATH", str(repo / "no-bin"))  # no git at all: no revision, no error
    assert P.git_revision(repo) is None


def test_installed_revision_is_pips_vcs_commit() -> None:
    commit = "0123456789abcdef0123456789abcdef01234567"
    vcs = {"url": "https://example.invalid/sbw-hil.git", "vcs_info": {"vcs": "git", "commit_id": commit}}
    assert P.installed_revision(json.dumps(vcs)) == commit
    assert P.installed_revision(json.dumps({"url": "file:///src", "dir_info": {"editable": True}})) is None
    assert P.installed_revision("{not json") is None and P.installed_revision(None) is None


def test_this_checkout_gives_its_head() -> None:
    if not (ROOT / ".git").exists():
        pytest.skip("not run from a git checkout")
    version, revision = P.code_version()
    assert revision.removesuffix("-dirty") == _git(ROOT, "rev-parse", "HEAD")
    assert version != P.UNKNOWN  # the test environment installs the package


def test_code_version_is_read_once_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    monkeypatch.setattr(P, "git_revision", lambda root: calls.append(root) or "f" * 40)
    P.code_version.cache_clear()
    try:
        p = PlantParams()
        first = provenance(b"plan", b"dbc", b"map", p, 1)
        second = provenance(b"other", b"dbc", b"map", p, 2)
    finally:
        P.code_version.cache_clear()  # the next caller reads the real one
    assert len(calls) == 1 and first["git_revision"] == second["git_revision"] == "f" * 40


def test_provenance_hashes_its_inputs() -> None:
    p = PlantParams()
    prov = provenance(b"plan text", b"dbc text", b"map text", p, 7)
    assert tuple(prov) == PROVENANCE_KEYS and prov["seed"] == 7
    assert prov["plan_sha256"] == hashlib.sha256(b"plan text").hexdigest()
    assert prov["dbc_sha256"] == hashlib.sha256(b"dbc text").hexdigest()
    assert prov["map_sha256"] == hashlib.sha256(b"map text").hexdigest()
    assert prov["params_sha256"] == hashlib.sha256(canonical_params(p)).hexdigest()


def test_canonical_params_are_exact_and_sorted() -> None:
    p = apply_overrides(PlantParams(), {"bus.C_dc": 2200e-6 / 3, "bus.source": "battery", "sensors.enabled": False})
    text = canonical_params(p)
    flat = json.loads(text)
    assert list(flat) == sorted(flat) and b" " not in text
    assert apply_overrides(PlantParams(), flat) == p  # every value back exactly (floats as repr)
    assert canonical_params(apply_overrides(p, {"bus.C_dc": 2200e-6})) != text


def test_a_run_carries_its_provenance_in_json_log_and_attachments(tmp_path: Path) -> None:
    from hil.logs import open_log

    plan = load_plan(write_plan(tmp_path, "prov"))
    (out,) = run_plan(plan, RunOptions(log_dir=tmp_path / "logs")).runs
    prov = out.provenance
    assert tuple(prov) == PROVENANCE_KEYS and out.as_json()["provenance"] == prov
    assert prov["plan_sha256"] == hashlib.sha256(plan.source).hexdigest() and prov["seed"] == plan.seed == 2
    assert prov["params_sha256"] == hashlib.sha256(canonical_params(effective_params(plan))).hexdigest()
    log = open_log(out.log)
    assert log.metadata["provenance"] == {k: str(v) for k, v in prov.items()}
    for role, name in LOG_ATTACHMENTS.items():  # each attachment under its hash
        assert hashlib.sha256(log.attachments[name]).hexdigest() == prov[f"{role}_sha256"], name
    dbc, iomap = ROOT / "dbc" / "sbw_hil.dbc", ROOT / "dbc" / "sbw_hil.map.yaml"
    assert log.attachments[LOG_ATTACHMENTS["map"]] == iomap.read_bytes()
    assert log.metadata["run"]["dbc_path"] == str(dbc) and log.metadata["run"]["map_path"] == str(iomap)
    assert json.loads(log.metadata["run_options"]["lockstep_timeout_s"]) == 1.0


def test_sweep_rows_carry_each_variants_provenance(tmp_path: Path) -> None:
    from hil.plans import parse_param, sweep

    points = sweep(write_plan(tmp_path, "swept"), [parse_param("seed=4,5")], jobs=1)
    (a,), (b,) = (pt.runs for pt in points)
    assert (a["provenance"]["seed"], b["provenance"]["seed"]) == (4, 5)
    assert a["provenance"]["plan_sha256"] != b["provenance"]["plan_sha256"]  # each variant's own text
    same = ("version", "git_revision", "dbc_sha256", "map_sha256", "params_sha256")
    assert [a["provenance"][k] for k in same] == [b["provenance"][k] for k in same]
