"""The compiled scenario streams: the demand a run samples, chunk by chunk, equals the whole-run
arrays bit for bit, also across chunk boundaries; nothing of the run's length is allocated."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import hil.plans._scenario as scenario
from hil.plans import load_plan

ROOT = Path(__file__).resolve().parents[2]


def test_streamed_demand_equals_the_arrays(monkeypatch):
    monkeypatch.setattr(scenario, "CHUNK", 113)
    comp = load_plan(ROOT / "test_plans" / "paper" / "fig8_cyclic_60s.yaml").compile()
    t, d, _, rel, v = comp.window(0, comp.n)
    demand = comp.demand()
    for k in list(range(0, comp.n, 997)) + [112, 113, 114, comp.n - 1, comp.n + 50]:
        i = min(k, comp.n - 1)
        assert demand(k * comp.period) == (float(d[i]), float(v[i]), bool(rel[i]))


def test_a_long_plan_compiles_without_its_arrays():
    plan = load_plan(ROOT / "test_plans" / "paper" / "fig8_cyclic_1800s.yaml")
    comp = plan.compile()
    assert comp.n == 1_800_000
    # the pieces of the scenario are kept, not 1.8 M samples per array
    assert not any(isinstance(v, np.ndarray) and v.size >= comp.n for v in vars(comp).values())
    t, d, _, _, _ = comp.window(comp.n - 5, comp.n + 5)
    assert len(t) == 5 and t[-1] == (comp.n - 1) * comp.period
