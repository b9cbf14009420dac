"""The paper's results as test plans (test_plans/paper/, docs/paper-comparison.md) and `hil sweep`.

The plans must load; the short ones run here and must pass (fig5, chopper_stress, fig9 single,
the 60 s cyclic variant); the 1800 s cyclic plan is only validated here (about 7 min in lockstep without logs:
`hil run test_plans/paper/fig8_cyclic_1800s.yaml`), and its first minute must be the 60 s plan.
The sweep runs fig9 at two speeds on two worker processes and must return per-speed results.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from hil.plans import format_table
from hil.plans import load_plan, load_plans
from hil.plans import RunOptions, run_plan
from hil.plans._sweep import Param, SweepError, parse_param, sweep, variant_text

PAPER = Path(__file__).resolve().parents[2] / "test_plans" / "paper"
SHORT = ["fig5_return_to_center", "chopper_stress", "fig9_self_alignment_30kmh", "fig8_cyclic_60s"]
SLOW = {"fig5_return_to_center", "chopper_stress", "fig8_cyclic_60s"}  # > 3 s each (fig8: ~45 s)


def test_paper_plans_load_and_validate():
    plans = {p.name: p for p in load_plans([PAPER])}
    assert set(SHORT) | {"fig8_cyclic_1800s"} <= set(plans)
    assert plans["fig8_cyclic_1800s"].duration == 1800.0
    for name in ("fig5_return_to_center", "chopper_stress", "fig8_cyclic_1800s", "fig8_cyclic_60s"):
        # Fig. 5 and Fig. 8 compare the paper's traditional dissipation too (issue 14)
        extra = set() if name == "chopper_stress" else {"traditional"}
        assert [c.name for c in plans[name].controllers] and {c.name for c in plans[name].controllers} == {
            "ladrc", "pi", "pid", "dissipation"} | extra
    for p in plans.values():
        assert p.assertions, p.name


def test_short_cyclic_plan_is_the_first_minute_of_the_1800s_one():
    long, short = load_plan(PAPER / "fig8_cyclic_1800s.yaml"), load_plan(PAPER / "fig8_cyclic_60s.yaml")
    a, b = long.compile(), short.compile()
    n = len(b.t)
    assert n == 60_000
    np.testing.assert_array_equal(a.t[:n], b.t)
    np.testing.assert_allclose(a.delta_cmd[:n], b.delta_cmd, atol=1e-12)
    np.testing.assert_allclose(a.v[:n], b.v, atol=1e-12)
    # and the long one is that minute 30 times
    np.testing.assert_allclose(a.delta_cmd[n:2 * n], b.delta_cmd, atol=1e-9)
    np.testing.assert_allclose(a.v[29 * n:], b.v, atol=1e-9)
    assert long.plant == short.plant and long.controllers == short.controllers and long.seed == short.seed


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in SHORT])
def test_short_paper_plan_passes(name):
    res = run_plan(load_plan(PAPER / f"{name}.yaml"), RunOptions(log_dir=None))
    assert res.runs
    for out in res.runs:
        assert out.verdict == "pass", f"{name}/{out.controller}: {out.verdict} {out.error or ''}\n" + format_table(out.results)


@pytest.mark.slow
def test_sweep_two_speeds_on_two_workers():
    points = sweep(PAPER / "fig9_self_alignment_30kmh.yaml",
                   [parse_param("speed=20,30 km/h"), Param("plant.overrides.steering.kappa", (100, 200))], jobs=2)
    assert [p.values for p in points] == [
        {"scenario.speed": "20 km/h", "plant.overrides.steering.kappa": 100},
        {"scenario.speed": "20 km/h", "plant.overrides.steering.kappa": 200},
        {"scenario.speed": "30 km/h", "plant.overrides.steering.kappa": 100},
        {"scenario.speed": "30 km/h", "plant.overrides.steering.kappa": 200},
    ]
    cap = {}
    for p in points:
        run = p.run("ladrc")
        assert run["sim_time_s"] == pytest.approx(9.2)
        assert run["error"] is None and run["assertions"]
        m = run["metrics"]
        assert m["E_R"] == 0.0 and m["E_steer"] > 0.0
        cap[p.values["scenario.speed"], p.values["plant.overrides.steering.kappa"]] = m["capture_gross"]
    # docs/paper-comparison.md, Fig. 9b: with kappa = 100 the share falls with speed (copper loss of
    # the holding current grows as i^2, the SAT power as i); kappa = 200 gives the paper's ~20 %
    assert cap["20 km/h", 100] > cap["30 km/h", 100]
    assert cap["30 km/h", 100] < 3.0
    assert cap["20 km/h", 200] > 15.0 and cap["30 km/h", 200] > 15.0
    # the variant at the plan's own values is the plan: it passes
    assert points[2].passed


# ------------------------------------------------------------------ sweep input, no runs

def test_parse_param_units_aliases_and_scalars():
    assert parse_param("speed=10,20,30,40 km/h") == Param("scenario.speed", ("10 km/h", "20 km/h", "30 km/h", "40 km/h"))
    assert parse_param("plant.overrides.bus.C_dc = 2200 uF, 4700 uF").values == ("2200 uF", "4700 uF")
    assert parse_param("seed=1,2").values == (1, 2)
    assert parse_param("plant.overrides.bus.source=bench,battery").values == ("bench", "battery")
    for bad in ("speed", "speed=", "speed=10,,20 km/h", "=1,2", "a..b=1", "x={a: 1}"):
        with pytest.raises(SweepError):
            parse_param(bad)


def test_variant_text_sets_plan_keys():
    import yaml

    text = (PAPER / "chopper_stress.yaml").read_text()
    doc = yaml.safe_load(variant_text(text, {"scenario.speed": "30 km/h", "plant.overrides.bus.P_L": "20 W",
                                             "plant.overrides.pmsm.R_s": 0.1,
                                             "scenario.steering.3.over": "0.5 s", "seed": 7}, "v1"))
    assert doc["name"] == "v1" and doc["seed"] == 7
    assert doc["scenario"]["speed"] == "30 km/h"
    assert doc["scenario"]["steering"][3] == {"return_to": "0 deg", "over": "0.5 s"}
    assert doc["plant"]["overrides"] == {"bus.P_L": "20 W", "bus.C_dc": "1000 uF", "pmsm.R_s": 0.1}
    nested = "duration: 1 s\nplant:\n  overrides:\n    bus: {C_dc: 1000 uF}\n"
    doc = yaml.safe_load(variant_text(nested, {"plant.overrides.bus.C_dc": "2200 uF"}, "v2"))
    assert doc["plant"]["overrides"] == {"bus": {"C_dc": "2200 uF"}}
    with pytest.raises(SweepError):
        variant_text(text, {"scenario.steering.99.over": "1 s"}, "v3")
    with pytest.raises(SweepError):
        variant_text(text, {"seed.x": 1}, "v4")


def test_sweep_rejects_a_bad_variant_before_running():
    with pytest.raises(SweepError, match=r"with scenario.speed=fast.*scenario.speed"):
        sweep(PAPER / "fig9_self_alignment_30kmh.yaml", [Param("scenario.speed", ("30 km/h", "fast"))], jobs=2)
    with pytest.raises(SweepError, match="nothing to sweep"):
        sweep(PAPER / "fig9_self_alignment_30kmh.yaml", [])


def test_register_adds_the_sweep_subcommand():
    from hil.cli import _sweep as sweep_mod

    ap = argparse.ArgumentParser(prog="hil")
    sweep_mod.add_subparser(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["sweep", "plan.yaml", "--param", "speed=10,20", "km/h", "--param", "seed=1,2", "--jobs", "2"])
    assert args.func is sweep_mod.cmd_sweep and args.jobs == 2
    assert [parse_param(" ".join(p)).values for p in args.param] == [("10 km/h", "20 km/h"), (1, 2)]


def test_sweep_reports_a_run_that_cannot_start(tmp_path):
    plan = tmp_path / "p.yaml"
    plan.write_text("duration: 0.1 s\ncontrollers:\n  - {name: ladrc, overrides: {omega_o: 400.0}}\n")
    with pytest.raises(SweepError, match=r"variant p-omega_o1000000000.0: .*/p.yaml: controller 'ladrc': .*omega_o"):
        sweep(plan, [Param("controllers.0.overrides.omega_o", (1e9,))], jobs=1)


def test_hil_sweep_command_json_and_exit_status(tmp_path, capsys):
    import json

    from hil.cli import main

    plan = tmp_path / "tiny.yaml"
    plan.write_text("duration: 0.3 s\nscenario: {speed: 30 km/h}\ncontrollers: [dissipation]\n"
                    "assertions:\n  - {max: u_dc_max, below: 13.6 V}\n")
    assert main(["sweep", str(plan), "--param", "seed=1,2", "--jobs", "1", "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [(d["params"], d["controller"], d["verdict"]) for d in lines] == [
        ({"seed": 1}, "dissipation", "pass"), ({"seed": 2}, "dissipation", "pass")]
    assert main(["sweep", str(plan), "--param", "plant.overrides.bus.U_src=12,14", "V", "--jobs", "1"]) == 1
    out = capsys.readouterr()
    assert "U_src" in out.out and "1 of 2 runs passed" in out.err
    assert main(["sweep", str(plan), "--param", "speed=fast"]) == 2
    assert "with scenario.speed=fast" in capsys.readouterr().err


def test_sweep_names_long_variants_within_the_plan_name_bound(tmp_path):
    """A 60-character plan swept over a long key: each variant's name stays <= 64 characters and unique."""
    plan = tmp_path / "p.yaml"
    plan.write_text(f"name: {'n' * 60}\nduration: 0.05 s\ncontrollers: [dissipation]\n"
                    "assertions:\n  - {max: u_dc_max, below: 13.6 V}\n")
    points = sweep(plan, [Param("plant.overrides.bus.C_dc", (0.0047, 0.0048))], jobs=1)
    names = [p.plan for p in points]
    assert len(set(names)) == 2 and all(len(n) <= 64 for n in names) and all(n.startswith("n" * 53) for n in names)
