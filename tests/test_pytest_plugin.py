"""The pytest plugin (hil/pytest_plugin.py) under pytest-xdist, and JUnit: `pytest --junitxml` and
`hil run --junit` agree on the same plans. (Collecting a plans folder: tests/plans/test_runner.py.)"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import pytest

from hil.logs import open_log
from hil.plans import AssertionResult, RunOutcome, load_plan, plan_parts, run_properties

# 0.4 s of the return manoeuvre: short runs, so a test of many runs stays cheap
TINY = """\
name: {name}
duration: 0.4 s
seed: 3
{bus}
scenario:
  speed: 30 km/h
  steering:
    - {{ramp_to: 4 deg, over: 0.15 s}}
    - {{return_to: 0 deg, over: 0.15 s}}
    - {{hold: 0.1 s}}
controllers: {controllers}
assertions:
  - {{max: u_dc_max, below: 13.6 V}}
{more}"""

COMPARED = "  - {compare: E_SAT_ava, controller: ladrc, equals: pi, tol: 1 J}\n"


def tiny(folder: Path, name: str, controllers: str, more: str = "", bus: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{name}.yaml"
    p.write_text(TINY.format(name=name, controllers=controllers, more=more, bus=bus))
    return p


def pytest_run(cwd: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-o", "addopts=", *args],
                          cwd=cwd, capture_output=True, text=True, timeout=timeout)


def cases(junit: Path) -> dict[tuple[str, str], ET.Element]:
    return {(c.get("classname"), c.get("name")): c for c in ET.parse(junit).getroot().iter("testcase")}


def properties(case: ET.Element) -> list[tuple[str, str]]:
    return [(p.get("name"), p.get("value")) for p in case.iter("property")]


# ------------------------------------------------------------------------------ parts, properties

def test_comparisons_decide_which_controllers_run_together(tmp_path):
    def parts(controllers: str, more: str = "") -> list[list[str]]:
        plan = load_plan(tiny(tmp_path, "p", controllers, more))
        return [[c.label for c in part.controllers] for part in plan_parts(plan)]

    assert parts("[ladrc, pi, pid]") == [["ladrc"], ["pi"], ["pid"]]  # independent: each alone
    assert parts("[ladrc, pid, pi]", COMPARED) == [["ladrc", "pi"], ["pid"]]  # plan order within a part
    # a comparison without `controller:` reads `other` from every run: all of them together
    assert parts("[ladrc, pi, pid]", "  - {compare: E_R, at_most: pi}\n") == [["ladrc", "pi", "pid"]]
    assert parts("[ladrc, pi, pid, dissipation]", COMPARED + "  - {compare: E_R, controller: dissipation, "
                 "at_most: pid}\n") == [["ladrc", "pi"], ["pid", "dissipation"]]


def test_run_properties_are_the_json_line_flat_with_every_provenance_key(monkeypatch):
    ok = AssertionResult(name="max(u_dc_max) < 13.6 V", passed=True, value=12.0, limit=13.6, status="pass")
    unjudged = AssertionResult(name="E_R == 0", passed=False, value=None, limit=0.0, status="inconclusive")
    out = RunOutcome(plan="p", controller="pi", verdict="inconclusive", results=[ok, unjudged],
                     metrics={"u_dc_max": 12.25, "E_R": math.nan, "frames_tx": 40}, log="logs/p-pi.mcap")
    as_json = RunOutcome.as_json
    monkeypatch.setattr(RunOutcome, "as_json", lambda self: {
        **as_json(self), "provenance": {"version": "0.1.0", "git": "abc123-dirty", "sha256": {"plan": "5e", "dbc": "d1"}}})
    props = run_properties(out)
    d = dict(props)
    assert len(d) == len(props)  # no name twice
    assert props[0] == ("verdict", "inconclusive") and props[-1] == ("log", "logs/p-pi.mcap")
    assert d["assertion.max(u_dc_max) < 13.6 V"] == "pass" and d["assertion.E_R == 0"] == "inconclusive"
    # every metric of the JSON line, as the JSON writes it: a value that is not finite is null
    assert d["metrics.u_dc_max"] == "12.25" and d["metrics.E_R"] == "null" and d["metrics.frames_tx"] == "40"
    assert {k.removeprefix("metrics.") for k in d if k.startswith("metrics.")} == set(out.as_json()["metrics"])
    assert [(k, v) for k, v in props if k.startswith("provenance.")] == [
        ("provenance.version", "0.1.0"), ("provenance.git", "abc123-dirty"), ("provenance.sha256.plan", "5e"),
        ("provenance.sha256.dbc", "d1")]
    assert all(isinstance(v, str) for _, v in props)


# ------------------------------------------------------------------------------ pytest-xdist

RECORD = textwrap.dedent("""\
    import json, sys
    import pytest

    class Record:  # per item: its xdist_group marks; once it ran, its call's duration and its run's wall time
        seen = {}

        def pytest_collection_modifyitems(self, items):
            for i in items:
                self.seen[i.nodeid] = {"groups": [m.args[0] for m in i.iter_markers("xdist_group")]}

        def pytest_runtest_logreport(self, report):
            if report.when == "call":
                self.seen[report.nodeid]["duration"] = report.duration

        def pytest_runtest_teardown(self, item):
            self.seen[item.nodeid]["wall_time_s"] = item.outcome.wall_time_s

    rc = pytest.main(["-p", "no:cacheprovider", "-o", "addopts=", *sys.argv[1:]], plugins=[Record()])
    print("RECORD " + json.dumps(Record.seen))
    sys.exit(rc)
    """)


def record(cwd: Path, *args: str) -> tuple[subprocess.CompletedProcess, dict]:
    """pytest in a subprocess with RECORD's plugin: the result and what RECORD saw of each item."""
    (cwd / "record.py").write_text(RECORD)
    r = subprocess.run([sys.executable, "record.py", *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    line = next((x for x in r.stdout.splitlines() if x.startswith("RECORD ")), None)
    assert line is not None, r.stdout + r.stderr
    return r, json.loads(line.removeprefix("RECORD "))


def test_items_carry_one_xdist_group_per_part_that_must_stay_together_and_per_shared_bus(tmp_path):
    plans = tmp_path / "test_plans"
    tiny(plans, "cmp", "[ladrc, pid, pi]", COMPARED)
    tiny(plans, "solo", "[ladrc, pid]")
    tiny(plans, "bench_a", "[ladrc, pi]", bus="bus: {interface: socketcan, channel: vcan7}")
    tiny(plans, "bench_b", "ladrc", bus="bus: {interface: socketcan, channel: vcan7}")
    r, seen = record(tmp_path, "-q", "--collect-only", "test_plans")
    assert r.returncode == 0, r.stdout + r.stderr
    assert {k: v["groups"] for k, v in seen.items()} == {
        "test_plans/bench_a.yaml::ladrc": ["bus socketcan:vcan7"],
        "test_plans/bench_a.yaml::pi": ["bus socketcan:vcan7"],
        "test_plans/bench_b.yaml::ladrc": ["bus socketcan:vcan7"],
        "test_plans/cmp.yaml::ladrc": ["test_plans/cmp.yaml::ladrc+pi"],
        "test_plans/cmp.yaml::pid": [],  # nothing compares it: it may run on any worker
        "test_plans/cmp.yaml::pi": ["test_plans/cmp.yaml::ladrc+pi"],
        "test_plans/solo.yaml::ladrc": [],
        "test_plans/solo.yaml::pid": [],
    }


@pytest.mark.slow
def test_under_xdist_each_item_runs_exactly_once_and_compared_controllers_together(tmp_path):
    """`pytest -n 2` (no --dist: the plugin picks loadgroup): one log per item, the comparison
    judged (its two runs in one worker), each item's JUnit time its own run."""
    plans = tmp_path / "test_plans"
    tiny(plans, "cmp", "[ladrc, pid, pi]", COMPARED)
    tiny(plans, "solo", "[ladrc, pid]")
    r = pytest_run(tmp_path, "test_plans", "-n", "2", "--hil-log-dir", "logs", "--junitxml", "j.xml")
    assert r.returncode == 0 and "5 passed" in r.stdout, r.stdout + r.stderr
    ran = Counter((m["plan"], m["controller"]) for m in
                  (open_log(p).metadata["run"] for p in (tmp_path / "logs").glob("*.mcap")))
    items = {("cmp", "ladrc"), ("cmp", "pid"), ("cmp", "pi"), ("solo", "ladrc"), ("solo", "pid")}
    assert set(ran) == items and set(ran.values()) == {1}, ran
    by = cases(tmp_path / "j.xml")
    assert set(by) == {(f"test_plans.{p}.yaml", c) for p, c in items}
    for case in by.values():
        assert float(case.get("time")) > 0, case.attrib
        props = dict(properties(case))
        assert props["verdict"] == "pass" and (tmp_path / props["log"]).is_file()
    assert dict(properties(by["test_plans.cmp.yaml", "ladrc"]))["assertion.E_SAT_ava(ladrc) == E_SAT_ava(pi) ± 1 J"] \
        == "pass"


@pytest.mark.slow
def test_a_dist_that_would_split_compared_controllers_is_refused_in_one_line(tmp_path):
    plans = tmp_path / "test_plans"
    cmp = tiny(plans, "cmp", "[ladrc, pi]", COMPARED)
    r = pytest_run(tmp_path, "test_plans", "-n", "2", "--dist", "load", "--hil-no-log")
    assert r.returncode != 0
    assert (f"{cmp}: its comparisons join ladrc, pi, and --dist load would split them over workers, each running "
            f"them all: use --dist loadgroup (what -n gives without --dist), loadfile or loadscope") in r.stdout, r.stdout
    assert "Traceback" not in r.stdout + r.stderr and "passed" not in r.stdout


# ------------------------------------------------------------------------------ JUnit

@pytest.mark.slow
def test_hil_run_junit_agrees_with_pytest_junitxml_on_the_same_plans(tmp_path):
    """Same suite, testcase names and classnames, a nonzero time for every run (the second
    controller of a plan too), the same properties; lockstep runs are deterministic, so the
    metrics agree to the digit."""
    plans = tmp_path / "test_plans"
    tiny(plans, "cmp", "[ladrc, pi]", COMPARED)
    tiny(plans, "failing", "pid", "  - {max: u_dc_max, below: 11 V}\n")
    r, seen = record(tmp_path, "test_plans", "--hil-no-log", "--junitxml", "pytest.xml")
    assert "1 failed, 2 passed" in r.stdout, r.stdout + r.stderr
    # pi's run happened in ladrc's item (one part); pi's item still lasts pi's run, not ~0
    for nodeid, item in seen.items():
        assert item["wall_time_s"] > 0 and item["duration"] == item["wall_time_s"], nodeid
    r = subprocess.run([sys.executable, "-m", "hil.cli", "run", "test_plans", "--no-log", "--quiet", "--junit",
                        "hil.xml"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 1, r.stdout + r.stderr
    ours, theirs = ET.parse(tmp_path / "hil.xml").getroot(), ET.parse(tmp_path / "pytest.xml").getroot()
    assert ours.tag == theirs.tag == "testsuites" and ours.get("name") == theirs.get("name")
    assert [s.get("name") for s in ours] == [s.get("name") for s in theirs] == ["pytest"]
    assert {k: ours[0].get(k) for k in ("tests", "failures")} == {k: theirs[0].get(k) for k in ("tests", "failures")}
    h, p = cases(tmp_path / "hil.xml"), cases(tmp_path / "pytest.xml")
    assert set(h) == set(p) == {("test_plans.cmp.yaml", "ladrc"), ("test_plans.cmp.yaml", "pi"),
                                ("test_plans.failing.yaml", "pid")}
    for nodeid, item in seen.items():  # pytest's JUnit time: setup + that call + teardown
        path, label = nodeid.split("::")
        assert float(p[path.replace("/", "."), label].get("time")) >= round(item["wall_time_s"], 3) - 0.001, nodeid
    for key in h:
        assert float(h[key].get("time")) > 0, key
        assert properties(h[key]) == properties(p[key]), key
        assert (h[key].find("failure") is None) == (p[key].find("failure") is None), key
    props = dict(properties(h["test_plans.failing.yaml", "pid"]))
    assert props["verdict"] == "fail" and props["assertion.max(u_dc_max) < 11 V"] == "fail"
    assert float(props["metrics.u_dc_max"]) > 11


def test_a_run_that_cannot_start_fails_its_items_in_one_line(tmp_path):
    """A bus that does not open (RunError): each item of the part fails with the error's line, no traceback."""
    tiny(tmp_path / "test_plans", "nobus", "[ladrc, pi]", COMPARED, bus="bus: {interface: socketcan, channel: nocan9}")
    r = pytest_run(tmp_path, "test_plans", "--hil-no-log", "--junitxml", "j.xml", timeout=120)
    assert r.returncode == 1 and "2 failed" in r.stdout, r.stdout + r.stderr
    assert "Traceback" not in r.stdout and r.stdout.count("cannot open CAN bus interface=socketcan channel=nocan9") >= 2
    for case in cases(tmp_path / "j.xml").values():
        assert case.find("failure").text.startswith("cannot open CAN bus interface=socketcan channel=nocan9")
