"""Sampled sweeps (hil.plans._sampling): distributions, Monte Carlo and Latin-hypercube draws, point seeds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.errors import SweepError
from hil.plans import load_plan
from hil.plans._sampling import SEED_MAX, draw, is_dist, parse_dist, point_seed
from hil.plans._sweep import variant_text
from hil.units import KMH, to_si

ROOT = Path(__file__).resolve().parents[2]


def _dists(*specs: tuple[str, str]) -> dict:
    ds = [parse_dist(k, t) for k, t in specs]
    return {d.key: d for d in ds}


def _si(values: list, dimension: str) -> np.ndarray:
    return np.array([to_si(v, dimension, unit_required=False) for v in values])


# --------------------------------------------------------------------------- parsing

def test_uniform_in_si_with_the_unit_written():
    d = parse_dist("speed", "uniform:10,60 km/h")
    assert d.key == "scenario.speed"  # parse_param's alias
    assert (d.kind, d.dimension, d.unit) == ("uniform", "speed", "km/h")
    assert d.a == pytest.approx(10 * KMH) and d.b == pytest.approx(60 * KMH)


def test_units_on_each_value_and_prefixes():
    d = parse_dist("plant.overrides.bus.C_dc", "normal:4.7 mF,470 uF")
    assert d.a == pytest.approx(4.7e-3) and d.b == pytest.approx(470e-6)
    assert d.unit == "uF" and d.scale == pytest.approx(1e-6)  # written back in the last value's unit
    d = parse_dist("x", "loguniform:1e-3,1")  # an exponent YAML reads as text is still a number
    assert (d.a, d.b, d.unit) == (1e-3, 1.0, "")


def test_choice_keeps_values_as_the_plan_takes_them():
    d = parse_dist("speed", "choice:10,20,30 km/h")
    assert d.values == ("10 km/h", "20 km/h", "30 km/h")
    d = parse_dist("controller", "choice:ladrc,pi,true")
    assert d.values == ("ladrc", "pi", True)


@pytest.mark.parametrize("text, message", [
    ("uniform:60,10 km/h", "--param speed=uniform:60,10 km/h: expected HI > LO, found LO='60 km/h', HI='10 km/h'"),
    ("uniform:5,5", "expected HI > LO, found LO=5, HI=5"),
    ("loguniform:0,10", "expected LO > 0 for a log-uniform distribution, found LO=0"),
    ("loguniform:-1,10", "expected LO > 0 for a log-uniform distribution, found LO=-1"),
    ("normal:30,0 km/h", "expected SIGMA > 0, found '0 km/h'"),
    ("normal:30,-5", "expected SIGMA > 0, found -5"),
    ("unifrom:1,2", "unknown distribution 'unifrom'; did you mean 'uniform'? (one of uniform, normal, loguniform,"),
    ("gauss:1,2", "unknown distribution 'gauss' (one of"),
    ("uniform:1", "expected uniform:LO,HI [UNIT] (two values), found 1 value(s)"),
    ("normal:1,2,3", "expected normal:MU,SIGMA [UNIT] (two values), found 3 value(s)"),
    ("uniform:", "expected uniform:LO,HI [UNIT], e.g. uniform:10,60 km/h"),
    ("choice:", "expected choice:A,B,C [UNIT], e.g. choice:ladrc,pi"),
    ("uniform:a,b", "expected LO to be a number with an optional unit, found 'a'"),
    ("uniform:10 km/h,60", "LO and HI have different dimensions ('10 km/h', 60)"),
    ("uniform:10 km/h,60 V", "LO and HI have different dimensions ('10 km/h', '60 V')"),
    ("uniform:1,2 kmph", "unknown unit 'kmph' in '1 kmph'"),
    ("choice:1,2 xyz", "unknown unit 'xyz' in '1 xyz'"),
    ("uniform:1,2e300 V", "expected a voltage (V, mV, kV) within +-1 kV, found '2e300 V'"),
    ("uniform:1e400,2", "expected a finite number, found '1e400'"),
    ("10,20,30", "expected a distribution, one of uniform:LO,HI [UNIT], normal:MU,SIGMA [UNIT]"),
])
def test_bad_distributions_are_one_line_naming_the_key(text, message):
    with pytest.raises(SweepError) as e:
        parse_dist("speed", text)
    assert message in str(e.value)
    assert str(e.value).startswith(f"--param speed={text}: ")
    assert "\n" not in str(e.value)


def test_is_dist_tells_a_distribution_from_a_grid():
    assert is_dist("uniform:10,60 km/h") and is_dist("unifrom:1,2") and is_dist(" choice:a,b")
    assert not is_dist("10,20,30 km/h") and not is_dist("battery,supply")


# --------------------------------------------------------------------------- drawing

SPECS = (("speed", "uniform:10,60 km/h"), ("plant.overrides.bus.C_dc", "normal:4700,470 uF"),
         ("plant.overrides.pmsm.R_s", "loguniform:20,120 mohm"), ("controller_set", "choice:a,b,c"))


@pytest.mark.parametrize("method", ["mc", "lhs"])
def test_same_seed_same_points_other_seed_other_points(method):
    a = draw(_dists(*SPECS), 50, seed=7, method=method)
    assert a == draw(_dists(*SPECS), 50, seed=7, method=method)
    b = draw(_dists(*SPECS), 50, seed=8, method=method)
    assert [p["scenario.speed"] for p in a] != [p["scenario.speed"] for p in b]


def test_the_stream_is_pinned():
    """The same points on every machine: PCG64's doubles are numpy's stable stream; a change here
    changes every sampled sweep that was ever run."""
    pts = draw(_dists(("x", "uniform:0,1")), 2, seed=1)
    assert [p["x"] for p in pts] == _PINNED_X
    assert point_seed(1, 0) == 1641411168 and point_seed(1, 1) == 1454127163


_PINNED_X = [float.fromhex(h) for h in ("0x1.d0d5932b8acc4p-3", "0x1.cb55d1073d866p-1")]


@pytest.mark.parametrize("method", ["mc", "lhs"])
def test_key_order_and_other_keys_do_not_change_a_key(method):
    full = draw(_dists(*SPECS), 30, seed=3, method=method)
    rev = draw(_dists(*reversed(SPECS)), 30, seed=3, method=method)
    alone = draw(_dists(SPECS[0]), 30, seed=3, method=method)
    assert full == rev
    assert [p["scenario.speed"] for p in full] == [p["scenario.speed"] for p in alone]


def test_monte_carlo_prefix():
    d = _dists(*SPECS)
    assert draw(d, 10, seed=5) == draw(d, 40, seed=5)[:10]


@pytest.mark.parametrize("method", ["mc", "lhs"])
def test_ranges(method):
    pts = draw(_dists(*SPECS), 400, seed=11, method=method)
    speed = _si([p["scenario.speed"] for p in pts], "speed")
    assert speed.min() >= 10 * KMH and speed.max() < 60 * KMH * (1 + 1e-12)
    r_s = _si([p["plant.overrides.pmsm.R_s"] for p in pts], "resistance")
    assert r_s.min() >= 20e-3 * (1 - 1e-12) and r_s.max() < 120e-3
    c = _si([p["plant.overrides.bus.C_dc"] for p in pts], "capacitance")
    assert abs(c.mean() - 4700e-6) < 4 * 470e-6 / math.sqrt(400)
    assert abs(c.std() - 470e-6) < 0.15 * 470e-6
    assert {p["controller_set"] for p in pts} == {"a", "b", "c"}
    assert all(isinstance(p["scenario.speed"], str) and p["scenario.speed"].endswith(" km/h") for p in pts)


def test_loguniform_is_uniform_in_the_log():
    pts = draw(_dists(("r", "loguniform:1,10000")), 4000, seed=2)
    logs = np.log10([p["r"] for p in pts])
    counts, _ = np.histogram(logs, bins=4, range=(0, 4))
    assert counts.min() > 850 and counts.max() < 1150  # 1000 each; a uniform in R would put ~all in the last


def test_plain_values_are_floats():
    pts = draw(_dists(("duration", "uniform:2,4")), 5, seed=1, method="lhs")
    assert all(type(p["duration"]) is float for p in pts)


@pytest.mark.parametrize("n", [1, 2, 7, 100])
def test_lhs_one_point_per_stratum_in_every_dimension(n):
    pts = draw(_dists(("a", "uniform:0,1"), ("b", "uniform:-5,5"), ("c", "uniform:10,20 V")), n, seed=4,
               method="lhs")
    for key, lo, hi in (("a", 0.0, 1.0), ("b", -5.0, 5.0), ("c", 10.0, 20.0)):
        x = _si([p[key] for p in pts], "voltage")
        strata = np.floor((x - lo) / (hi - lo) * n).astype(int)
        assert sorted(strata.tolist()) == list(range(n)), key


def test_lhs_choice_is_balanced():
    pts = draw(_dists(("k", "choice:x,y,z")), 30, seed=9, method="lhs")
    assert [p["k"] for p in pts].count("x") == 10 and [p["k"] for p in pts].count("y") == 10


def test_monte_carlo_is_not_stratified():
    """The contrast that shows the LHS test can fail: 100 independent draws miss some of 100 strata."""
    pts = draw(_dists(("a", "uniform:0,1")), 100, seed=4)
    assert len({int(p["a"] * 100) for p in pts}) < 100


def test_a_drawn_point_loads_as_the_plan_converts_it(tmp_path):
    """The values go into a plan as it is written and load to their SI values: the speed keeps the
    unit the loader requires, the capacitance is read in uF."""
    path = ROOT / "test_plans" / "return_to_center.yaml"
    dists = _dists(("speed", "uniform:10,60 km/h"), ("plant.overrides.bus.C_dc", "uniform:3760,5640 uF"))
    pt = draw(dists, 1, seed=21, method="lhs")[0]
    f = tmp_path / "v.yaml"
    f.write_text(variant_text(path.read_text(encoding="utf-8"), pt, "v"), encoding="utf-8")
    plan = load_plan(f)
    assert plan.scenario.speed[0].value == pytest.approx(to_si(pt["scenario.speed"], "speed"), rel=1e-15)
    assert plan.plant.params.bus.C_dc == pytest.approx(to_si(pt["plant.overrides.bus.C_dc"], "capacitance"),
                                                       rel=1e-15)
    assert 10 * KMH <= plan.scenario.speed[0].value < 60 * KMH
    assert 3760e-6 <= plan.plant.params.bus.C_dc < 5640e-6


@pytest.mark.parametrize("kwargs, message", [
    ({"method": "sobol"}, "sampling method 'sobol': expected one of mc, lhs"),
    ({"method": "LHS"}, "did you mean 'lhs'?"),
    ({"n": 0}, "--samples 0: expected an integer >= 1"),
    ({"n": 2.5}, "--samples 2.5: expected an integer >= 1"),
    ({"seed": -1}, f"sweep seed -1: expected an integer 0 .. {SEED_MAX}"),
    ({"seed": 2**32}, f"sweep seed {2**32}: expected an integer 0 .. {SEED_MAX}"),
    ({"dists": {}}, "nothing to sample"),
])
def test_bad_draws(kwargs, message):
    args = {"dists": _dists(("a", "uniform:0,1")), "n": 3, "seed": 1, "method": "mc", **kwargs}
    with pytest.raises(SweepError) as e:
        draw(**args)
    assert message in str(e.value) and "\n" not in str(e.value)


# --------------------------------------------------------------------------- point seeds

def test_point_seeds_fit_a_plan_and_do_not_depend_on_other_points():
    seeds = [point_seed(42, i) for i in range(2000)]
    assert all(0 <= s <= SEED_MAX for s in seeds)
    assert len(set(seeds)) == len(seeds)  # 2000 of 2**32: a collision would be a 1-in-2000 event
    assert point_seed(42, 1999) == seeds[1999] and point_seed(43, 0) != seeds[0]
    assert point_seed(0, 0) != point_seed(0, 1)
    children = np.random.SeedSequence(42).spawn(5)  # what the docstring says it is
    assert [int(c.generate_state(1, np.uint32)[0]) for c in children] == seeds[:5]


@pytest.mark.parametrize("args, message", [
    ((-1, 0), "sweep seed -1: expected an integer 0 .."),
    ((True, 0), "sweep seed True"),
    ((1, -1), "point index -1: expected an integer >= 0"),
    ((1, 1.0), "point index 1.0: expected an integer >= 0"),
])
def test_bad_point_seeds(args, message):
    with pytest.raises(SweepError) as e:
        point_seed(*args)
    assert message in str(e.value)
