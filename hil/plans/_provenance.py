"""What a run was made of (docs/logs.md, "Provenance"): the sbw-hil version and git revision, the
SHA-256 of the plan's source, the DBC, the I/O map and the effective plant parameters (their
canonical JSON), and the seed. One flat mapping, the same in the log's `provenance` metadata
record, `hil run --json`, the JUnit properties and sweep rows.

The git revision is read once per process: from the checkout the package is imported from
(`git rev-parse HEAD`, "-dirty" when a tracked file has local changes), else the commit pip
recorded when it installed from a git URL (PEP 610's direct_url.json), else "unknown". Lacking
git never fails a run.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import subprocess
from dataclasses import asdict
from pathlib import Path
from typing import Any

from plant_rt.params import PlantParams

DISTRIBUTION = "sbw-hil"
UNKNOWN = "unknown"
# a log's attachments by role: the bytes `hil rerun` runs again, each under its "<role>_sha256"
LOG_ATTACHMENTS = {"plan": "plan.yaml", "dbc": "sbw_hil.dbc", "map": "sbw_hil.map.yaml", "params": "params.json"}
PROVENANCE_KEYS = ("version", "git_revision", "plan_sha256", "dbc_sha256", "map_sha256", "params_sha256", "seed")
_ROOT = Path(__file__).resolve().parents[2]  # the checkout's top, when imported from one
_GIT_TIMEOUT_S = 5.0


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one level of dotted names ('bus.C_dc'), as plans and --set write them."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def canonical_params(params: PlantParams) -> bytes:
    """The effective parameter set as canonical JSON: dotted names sorted, no spaces, floats as
    repr (exact). What params_sha256 hashes and what a log attaches as params.json."""
    return json.dumps(flatten(asdict(params)), sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def provenance(plan_source: bytes, dbc_source: bytes, map_source: bytes, params: PlantParams,
               seed: int) -> dict[str, Any]:
    """The provenance of one run, keys in PROVENANCE_KEYS order; every value a string but the seed."""
    version, revision = code_version()
    return {"version": version, "git_revision": revision, "plan_sha256": sha256(plan_source),
            "dbc_sha256": sha256(dbc_source), "map_sha256": sha256(map_source),
            "params_sha256": sha256(canonical_params(params)), "seed": int(seed)}


@functools.cache
def code_version() -> tuple[str, str]:
    """(the installed sbw-hil version, the git revision of this code), once per process."""
    from importlib import metadata

    try:
        dist = metadata.distribution(DISTRIBUTION)
    except metadata.PackageNotFoundError:  # imported from a checkout that was never installed
        dist = None
    version = dist.version if dist is not None else UNKNOWN
    revision = git_revision(_ROOT)
    if revision is None and dist is not None:
        revision = installed_revision(dist.read_text("direct_url.json"))
    return version, revision or UNKNOWN


def git_revision(root: Path) -> str | None:
    """HEAD of the git checkout whose top is `root` (with "-dirty" if a tracked file differs from
    it), or None: `root` is no checkout's top (an installed copy: git must not find a repository
    around site-packages), or git is missing or fails."""
    if not (root / ".git").exists():  # a directory, or a file in a worktree
        return None
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}  # a hook's GIT_DIR is not ours
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--verify", "HEAD"], capture_output=True,
                              text=True, timeout=_GIT_TIMEOUT_S, env=env)
        if head.returncode != 0:
            return None
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=_GIT_TIMEOUT_S, env=env)
    except (OSError, subprocess.SubprocessError):
        return None
    rev = head.stdout.strip()
    if status.returncode != 0:  # HEAD is known, whether the tree is clean is not: say neither
        return None
    return rev + ("-dirty" if status.stdout.strip() else "")


def installed_revision(direct_url: str | None) -> str | None:
    """The commit pip recorded for an install from a git URL (direct_url.json's vcs_info), else None."""
    if not direct_url:
        return None
    try:
        info = json.loads(direct_url)
    except ValueError:
        return None
    vcs = info.get("vcs_info") if isinstance(info, dict) else None
    if isinstance(vcs, dict) and vcs.get("vcs") == "git" and isinstance(vcs.get("commit_id"), str):
        return vcs["commit_id"]
    return None
