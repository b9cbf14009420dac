"""Property-based tests of the plan loader (hil.plans.load_plan) and `hil validate`: plans made
from a small grammar of the plan format, and the shipped test_plans/*.yaml mutated (keys deleted,
values replaced by odd scalars, lists, deep nesting, aliases, bytes cut or inserted). Whatever
the text, load_plan returns a Plan whose every number is finite and inside the documented ranges
(docs/test_plans.md, "Ranges") or raises a one-line PlanError, and `hil validate` exits 0 or 2
with no traceback.

The tests here run on the hypothesis profile of tests/conftest.py ("default", or "ci" when CI is
set); the `_long` twins, marked fuzz (python -m pytest -m fuzz), on the "fuzz" profile.
`--hypothesis-show-statistics` shows what the examples came to (a Plan, a PlanError at which key).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, currently_in_test_context, event, given, reject, settings
from hypothesis import strategies as st

from hil.cli import main
from hil.plans import Plan, PlanError, load_plan
from hil.plans import _assertions as A
from hil.plans import _scenario as S
from hil.plans._plan import MAX_CONTROL_PERIOD, MAX_DURATION, MAX_STEPS_PER_PERIOD, n_periods
from hil.units import _TABLE, MAGNITUDE

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # numpy on an inf or a nan: a bug

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "test_plans").rglob("*.yaml"))
FUZZ = settings(settings.get_profile("fuzz"), suppress_health_check=[HealthCheck.too_slow])
QUICK = settings(suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------- odd values

UNITS = sorted({u for _, units in _TABLE.values() for u in units if u} | {"periods", "parsec", "deg/h", ""})
NUMBERS = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False),
    st.sampled_from([0, 1, -1, 0.5, 1e-3, 1e-9, 1e-300, 5e-324, 1e6, 1e12, 1e300, 1.7e308]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**30), 10**30),
    st.integers(min_value=10**300, max_value=10**400),
)
TEXT = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12)


def _number_text(x: float | int) -> str:
    return repr(x) if isinstance(x, float) else str(x)


QUANTITY = st.builds(lambda x, u: f"{_number_text(x)} {u}".strip(), NUMBERS, st.sampled_from(UNITS))
EDGES = st.sampled_from([f"{x!r} {_TABLE[d][1] and next(iter(_TABLE[d][1]))}".strip()
                         for d, (most, _) in MAGNITUDE.items() for x in (most, most * 1.01, -most)])
SCALAR = st.one_of(NUMBERS, QUANTITY, EDGES, TEXT, st.booleans(), st.none(),
                   st.sampled_from(["end", "start", ".inf", "-.nan", "1e999 s", "1e308 h", "1e999 periods",
                                    "2001-13-45", "9" * 5000, "x" * 4097, "on", "~", "0x1F", "1:30"]))
VALUE = st.recursive(SCALAR, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                     st.dictionaries(TEXT, inner, max_size=3)), max_leaves=6)

# --------------------------------------------------------------------------- a grammar of sane plans


def _q(dimension: str, lo: float, hi: float) -> st.SearchStrategy[str]:
    """A quantity of the dimension between lo and hi (SI), in any of its units."""
    units = {u: size for u, size in _TABLE[dimension][1].items() if u} or {"": 1.0}
    return st.builds(lambda x, u: f"{x / units[u]:.6g} {u}".strip(), st.floats(lo, hi), st.sampled_from(sorted(units)))


ANGLE, RATE, TIME, SHORT = _q("angle", -0.3, 0.3), _q("angular_rate", 0.05, 2.0), _q("time", 0.01, 2.0), _q("time", 0, 0.5)
SEGMENT = st.deferred(lambda: st.one_of(
    st.fixed_dictionaries({"ramp_to": ANGLE, "over": TIME}),
    st.fixed_dictionaries({"return_to": ANGLE, "rate": RATE}),
    st.fixed_dictionaries({"hold": TIME}),
    st.just({"release": True}),
    st.fixed_dictionaries({"sine": st.fixed_dictionaries({"amplitude": _q("angle", 0, 0.1), "frequency": _q(
        "frequency", 0.2, 5)}, optional={"cycles": st.floats(0.25, 3), "offset": _q("angle", -0.1, 0.1)})}),
    st.fixed_dictionaries({"repeat": st.integers(1, 3), "segments": st.lists(SEGMENT, min_size=1, max_size=2)}),
    st.builds(lambda op, v, a, t: {"wait_until": "SteerAngle", op: v, "abs": a, "timeout": t},
              st.sampled_from(["below", "at_most", "above", "at_least"]), _q("angle", -0.1, 0.1), st.booleans(), TIME),
))
SPEED = st.one_of(_q("speed", 0, 25), st.lists(st.one_of(
    st.fixed_dictionaries({"at": SHORT, "set": _q("speed", 0, 25)}),
    st.fixed_dictionaries({"at": SHORT, "ramp_to": _q("speed", 0, 25), "over": TIME}),
), max_size=2).map(lambda evs: sorted(evs, key=lambda e: float(e["at"].split()[0]) * _TABLE["time"][1][e["at"].split()[1]])))
MESSAGES = st.sampled_from(["PlantFast", "PlantSlow", "PlantStatus", "EcuCommand", "EcuStatus", "HarnessControl"])
FAULT = st.one_of(
    st.fixed_dictionaries({"at": SHORT, "kind": st.sampled_from(["drop", "duplicate", "corrupt"]), "message": MESSAGES},
                          optional={"duration": TIME}),
    st.fixed_dictionaries({"at": SHORT, "kind": st.just("delay"), "message": MESSAGES, "by": _q("time", 1e-3, 5e-3)}),
    st.fixed_dictionaries({"at": SHORT, "kind": st.sampled_from(["silence_controller", "source_loss"])},
                          optional={"duration": TIME}),
    st.fixed_dictionaries({"at": SHORT, "kind": st.just("sensor_offset"), "signal": st.just("BusVoltage"),
                           "value": _q("voltage", -1, 1)}, optional={"duration": TIME}),
    st.fixed_dictionaries({"at": SHORT, "kind": st.just("capacitance"), "value": _q("capacitance", 1e-3, 1e-2)}),
)
OPS = st.sampled_from(["below", "at_most", "above", "at_least", "equals"])
WINDOW = st.tuples(_q("time", 0, 0.2), st.one_of(st.just("end"), _q("time", 0.3, 0.5))).map(list)
ASSERTION = st.one_of(
    st.builds(lambda op, v, w: {"max": "u_dc", op: v, "window": w}, OPS, _q("voltage", 10, 16), WINDOW),
    st.builds(lambda op, v: {"time_above": "u_dc", "threshold": "13 V", op: v}, OPS, _q("time", 0, 0.5)),
    st.builds(lambda op, v, a: {"settling": "u_dc", "target": "12 V", "band": "0.2 V", "after": a, op: v},
              OPS, _q("time", 0, 0.5), _q("time", 0, 0.3)),
    st.builds(lambda op, v: {"metric": "E_R", op: v}, OPS, _q("energy", 0, 10)),
    st.builds(lambda op, v, m: {"bus": "frames", "message": m, op: v}, OPS, st.integers(0, 1000), MESSAGES),
    st.builds(lambda v: {"bus": "cycle_time_violations", "tolerance": v, "at_most": 0}, _q("ratio", 0.01, 0.5)),
    st.builds(lambda m, w: {"absent": m, "window": w}, MESSAGES, WINDOW),
    st.builds(lambda m, n: {"arrives": m, "at_least": n}, MESSAGES, st.integers(1, 100)),
    st.builds(lambda v: {"event": "safe_state", "after_fault": 0, "within": v},
              st.one_of(_q("time", 0, 0.01), st.builds("{} periods".format, st.integers(0, 10)))),
)
PLAN = st.fixed_dictionaries({}, optional={
    "duration": _q("time", 0.5, 30),
    "control_period": st.sampled_from(["1 ms", "2 ms", "0.5 ms", "10 ms", "100 us"]),
    "seed": st.integers(0, 2**32 - 1),
    "pacing": st.fixed_dictionaries({"mode": st.just("realtime")}, optional={
        "spin_tail": _q("time", 0, 1e-4), "cpu": st.integers(0, 1023)}),
    "plant": st.fixed_dictionaries({"overrides": st.fixed_dictionaries({}, optional={
        "bus.C_dc": _q("capacitance", 1e-3, 1e-2), "bus.U_br": _q("voltage", 13, 16), "pmsm.P_n": st.integers(1, 8)})}),
    "scenario": st.fixed_dictionaries({}, optional={"steering": st.lists(SEGMENT, max_size=4), "speed": SPEED,
                                                    "lv": st.lists(st.fixed_dictionaries({"at": SHORT, "load": _q(
                                                        "power", 0, 100)}), max_size=2),
                                                    "steering_wheel": st.booleans()}),
    "controllers": st.lists(st.sampled_from(["ladrc", "pi", "dissipation", "external"]), min_size=1, max_size=2,
                            unique=True),
    "faults": st.lists(FAULT, max_size=2),
    "assertions": st.lists(ASSERTION, max_size=3),
})

# --------------------------------------------------------------------------- mutations


def _paths(doc: object, path: tuple = (), seen: set[int] | None = None) -> list[tuple]:
    """Every place in a loaded YAML document, as a key path; a container met again (an alias,
    a loop) is not entered twice."""
    seen = set() if seen is None else seen
    out = [path]
    if isinstance(doc, (dict, list)) and id(doc) not in seen:
        seen.add(id(doc))
        items = doc.items() if isinstance(doc, dict) else enumerate(doc)
        for k, v in items:
            out += _paths(v, path + (k,), seen)
    return out


def _at(doc: object, path: tuple) -> object:
    for p in path:
        doc = doc[p]  # type: ignore[index]
    return doc


def _nest(depth: int) -> object:
    v: object = "x"
    for _ in range(depth):
        v = [v]
    return v


def _mutate(draw: st.DrawFn, doc: object) -> None:
    """Delete a key, or put an odd scalar, a value, a deep nest, an alias or a loop in its place."""
    paths = _paths(doc)[1:]
    if not paths:
        return
    path = draw(st.sampled_from(paths))
    parent, key = _at(doc, path[:-1]), path[-1]
    how = draw(st.sampled_from(["delete", "scalar", "scalar", "value", "nest", "alias", "loop"]))
    if how == "delete":
        del parent[key]  # type: ignore[union-attr]
    elif how == "scalar":
        parent[key] = draw(SCALAR)  # type: ignore[index]
    elif how == "value":
        parent[key] = draw(VALUE)  # type: ignore[index]
    elif how == "nest":
        parent[key] = _nest(draw(st.integers(1, 90)))  # type: ignore[index]
    elif how == "alias":  # the same object twice: safe_dump writes an anchor and an alias
        parent[key] = _at(doc, draw(st.sampled_from(paths)))  # type: ignore[index]
    else:
        loop: list = []
        loop.append(loop)
        parent[key] = loop  # type: ignore[index]


def _dump(doc: object) -> str:
    try:
        return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=120)
    except (yaml.YAMLError, RecursionError):  # an object safe_dump cannot write: another example
        reject()


@st.composite
def mutant(draw: st.DrawFn) -> str:
    """A shipped plan or a grammar plan with a few places mutated, then perhaps its text cut."""
    if draw(st.booleans()):
        doc = yaml.safe_load(draw(st.sampled_from(SHIPPED)).read_text(encoding="utf-8"))
    else:  # a copy: the strategy's own objects (st.just's dict) must not be mutated
        doc = copy.deepcopy(draw(PLAN))
    for _ in range(draw(st.integers(1, 3))):
        _mutate(draw, doc)
    text = _dump(doc)
    if draw(st.integers(0, 3)):
        return text
    cut = draw(st.integers(0, len(text)))
    return text[:cut] + draw(st.sampled_from(["", "[" * 300, "\x00", "\t", "\ufeff", ": : :", "&a *a", "*b"])) \
        + text[cut + draw(st.integers(0, 20)):]


GRAMMAR = PLAN.map(_dump)

# --------------------------------------------------------------------------- what holds


def _numbers(obj: object, where: str = "plan") -> list[tuple[str, float]]:
    """Every number in a loaded plan (dataclasses, tuples, mappings), with where it sits."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, (str, bytes, Path)):
        return []
    if isinstance(obj, (int, float)):
        return [(where, obj)]
    if dataclasses.is_dataclass(obj):
        return [x for f in dataclasses.fields(obj) for x in _numbers(getattr(obj, f.name), f"{where}.{f.name}")]
    if isinstance(obj, dict):
        return [x for k, v in obj.items() for x in _numbers(v, f"{where}[{k!r}]")]
    if isinstance(obj, (tuple, list)):
        return [x for i, v in enumerate(obj) for x in _numbers(v, f"{where}[{i}]")]
    return []


def _check_limit(chk: object, d: float) -> None:
    lim = chk.limit  # type: ignore[attr-defined]
    if isinstance(chk, (A.TimeCheck, A.SettlingCheck)) or getattr(chk, "within", None) is not None:
        assert 0 <= lim.value <= d + 1e-9, chk
    elif isinstance(chk, (A.BusCheck, A.EventCheck)):
        assert lim.value >= 0, chk
    elif isinstance(chk, A.ArrivalCheck):
        assert 1 <= chk.count <= 1e12 if chk.present else lim.value == 0, chk
    else:
        nat = chk.native  # type: ignore[attr-defined]
        assert abs(lim.value * nat.scale) <= MAGNITUDE[nat.dimension][0], chk


def _check_ranges(plan: Plan) -> None:
    """docs/test_plans.md, "Ranges", on a plan the loader returned."""
    for where, x in _numbers(plan):
        assert abs(x) <= 1e12, (where, x)  # finite too
    d, T = plan.duration, plan.control_period
    assert 0 < d <= MAX_DURATION and 0 < T <= MAX_CONTROL_PERIOD and 1 <= plan.steps_per_period <= MAX_STEPS_PER_PERIOD
    assert 0 <= plan.seed < 2**32
    n = n_periods(d, T)
    for f in plan.faults:
        assert S.tick_of(f.at, T) < S.tick_of(f.end, T) <= n and f.end <= d + 1e-9 and f.by <= d + 1e-9, f
    for e in plan.scenario.lv:
        assert S.tick_of(e.at, T) < n, e
    for p in S.layout(plan.scenario.steering):
        assert 0 <= p.t0 <= p.t1 <= d + 1e-9, p
        if p.wait is not None:  # a timeout that ends within the run, on a limit |x| can meet
            assert 0 < p.wait.timeout and p.t0 + p.wait.timeout <= d + 1e-9, p
            lim = p.wait.condition.limit
            if p.wait.condition.abs:
                assert lim.value > 0 if lim.op == "below" else lim.op in ("above", "at_least") or lim.value + lim.tol >= 0, p
    for lo, hi, e in S.speed_extremes(plan.scenario.speed):
        assert -1e-9 <= lo <= hi <= MAGNITUDE["speed"][0] * (1 + 1e-12), e
    for chk in plan.assertions:
        win = getattr(chk, "window", A.Window())
        assert 0 <= win.start < d and (win.end is None or win.start < win.end <= d + 1e-9), chk
        if isinstance(chk, A.SettlingCheck):
            assert 0 <= chk.after < d and (chk.end is None or chk.after < chk.end <= d + 1e-9), chk
        if isinstance(chk, A.CompareCheck):
            assert abs(chk.tol * chk.native.scale) <= MAGNITUDE[chk.native.dimension][0], chk
        else:
            _check_limit(chk, d)


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz") / "fuzz.yaml"


def _loads_or_plan_error(text: str, path: Path, vocab) -> Plan | None:
    path.write_text(text, encoding="utf-8")
    try:
        plan = load_plan(path, vocab)
    except PlanError as e:
        msg = str(e)
        start = " ".join(f"{path}:{e.line}: key {e.key!r}: expected ".split())  # PlanError folds whitespace
        assert "\n" not in msg and msg.startswith(start), msg
        _event(f"PlanError at {e.key.split('[')[0].split('.')[0]}")
        return None
    _check_ranges(plan)
    _event("a Plan")
    return plan


def _event(what: str) -> None:
    """What the examples came to: python -m pytest --hypothesis-show-statistics shows it."""
    if currently_in_test_context():
        event(what)


def _validate_exits_0_or_2(text: str, path: Path) -> None:
    path.write_text(text, encoding="utf-8")
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["validate", str(path)])
    assert rc in (0, 2) and "Traceback" not in err.getvalue(), err.getvalue()
    assert (rc == 0) == (err.getvalue() == ""), err.getvalue()
    if rc == 2:
        assert len(err.getvalue().strip().splitlines()) == 1, err.getvalue()


def _loads(text: str, plan_file: Path, vocab) -> None:
    _loads_or_plan_error(text, plan_file, vocab)


def _validates(text: str, plan_file: Path) -> None:
    _validate_exits_0_or_2(text, plan_file)


def _long(test):  # the fuzz profile's twin of a test, out of the default and the fast runs
    return pytest.mark.fuzz(pytest.mark.slow(test))


ANY = st.one_of(GRAMMAR, mutant())
test_grammar_plans = QUICK(given(text=GRAMMAR)(_loads))
test_mutated_plans = QUICK(given(text=mutant())(_loads))
test_validate_cli = settings(QUICK, max_examples=25)(given(text=ANY)(_validates))
test_grammar_plans_long = _long(FUZZ(given(text=GRAMMAR)(_loads)))
test_mutated_plans_long = _long(FUZZ(given(text=mutant())(_loads)))
test_validate_cli_long = _long(settings(FUZZ, max_examples=FUZZ.max_examples // 10)(given(text=ANY)(_validates)))


def test_some_generated_plans_load(plan_file, vocab):
    """The grammar is not all garbage: its sane corner loads (so the properties test the Plan too)."""
    text = yaml.safe_dump({"duration": "2 s", "scenario": {"steering": [{"ramp_to": "5 deg", "over": "1 s"}]},
                           "faults": [{"at": "1 s", "kind": "source_loss", "duration": "10 ms"}],
                           "assertions": [{"max": "u_dc", "below": "13.6 V", "window": ["start", "end"]}]})
    assert _loads_or_plan_error(text, plan_file, vocab) is not None


def test_every_shipped_plan_holds_the_ranges(vocab):
    for f in SHIPPED:
        _check_ranges(load_plan(f, vocab))
    assert len(SHIPPED) >= 10
