"""The refactoring guard (tests/guard/guard.py): every shipped plan of 60 s or less, for every
reference controller, gives bit for bit the `hil run --json` and the frame stream recorded in
tests/guard/golden.json. A deliberate change of behaviour re-records it
(`python tests/guard/guard.py record`) in the commit that makes the change, saying why."""

from __future__ import annotations

import json

import pytest

from tests.guard import guard

GOLDEN = json.loads(guard.GOLDEN.read_text())


def _param(plan: str, controller: str | None):
    return pytest.param(plan, controller, id=guard.key(plan, controller))


# every case is a whole plan run (1.5 to 3 s each, the 60 s cyclic plan minutes; 5 min in all):
# left out of the fast loop (-m "not slow"); CI, `python -m pytest tests/guard` and
# `python tests/guard/guard.py check` run them
@pytest.mark.slow
@pytest.mark.parametrize("plan,controller", [_param(p, c) for p, c in guard.cases()])
def test_run_is_bit_identical_to_the_recorded_one(plan: str, controller: str | None) -> None:
    want = GOLDEN[guard.key(plan, controller)]
    got = guard.run_case(plan, controller)
    assert [r["controller"] for r in got] == [r["controller"] for r in want]
    for g, w in zip(got, want):
        assert g["frames"] == w["frames"], f"{g['controller']}: frame stream differs"
        assert g == w


def test_every_case_is_recorded() -> None:
    assert sorted(GOLDEN) == sorted(guard.key(p, c) for p, c in guard.cases())
