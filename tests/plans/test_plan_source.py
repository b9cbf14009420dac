"""A plan is read once: the bytes validated are the bytes kept on the Plan (plan.source), and
nothing reads the path again, so a plan from a pipe loads (hil.plans._plan)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hil.plans import PlanError, load_plan, load_plans

PLAN = b"name: piped\nduration: 1 s\n"


def _pipe(data: bytes) -> str:
    """A path that reads `data` once, as `hil run <(cat plan.yaml)` gives one."""
    r, w = os.pipe()
    os.write(w, data)
    os.close(w)
    return f"/dev/fd/{r}"


def test_plan_keeps_the_bytes_it_validated(tmp_path, vocab):
    p = tmp_path / "plan.yaml"
    p.write_bytes(PLAN)
    plan = load_plan(p, vocab)
    p.write_bytes(b"name: changed\nduration: 2 s\n")  # later edits do not reach the plan
    assert plan.source == PLAN and plan.duration == 1.0


def test_plan_from_a_pipe(vocab):
    path = _pipe(PLAN)
    try:
        plan = load_plan(path, vocab)
    finally:
        os.close(int(Path(path).name))
    assert plan.name == "piped" and plan.source == PLAN


def test_duplicate_names_from_pipes_name_the_line(tmp_path, vocab):
    first = tmp_path / "a.yaml"
    first.write_bytes(PLAN)
    second = _pipe(b"# the second\nname: piped\nduration: 2 s\n")
    try:
        with pytest.raises(PlanError) as ei:
            load_plans([first, second], vocab)
    finally:
        os.close(int(Path(second).name))
    assert ei.value.line == 2 and ei.value.key == "name" and "'piped' again" in str(ei.value)


def test_default_source_is_empty():
    from hil.plans import Plan

    assert Plan(name="x", path=Path("x.yaml"), duration=1.0).source == b""


def test_plan_from_bytes_kept_elsewhere_is_named_by_its_path(tmp_path, vocab):
    """A log's plan (hil rerun): validated as if read from the path it had, which need not exist."""
    gone = tmp_path / "gone" / "return_demo.yaml"
    plan = load_plan(gone, vocab, source=b"duration: 1 s\n")
    assert plan.path == gone and plan.name == "return_demo" and plan.source == b"duration: 1 s\n"
    with pytest.raises(PlanError, match=rf"{gone}:2: key 'duration'"):
        load_plan(gone, vocab, source=b"name: x\nduration: -1 s\n")
    with pytest.raises(PlanError, match="a plan of at most 1 MiB"):
        load_plan(gone, vocab, source=b"#" * (1 << 20) + b"\nduration: 1 s\n")
