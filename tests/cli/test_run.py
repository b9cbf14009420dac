"""`hil run` (hil.cli._run): exit codes, JSON, JUnit, one-line errors, list and validate, Ctrl-C,
the export formats it offers. (The runner itself: tests/plans/test_runner.py.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest

from hil.plans import METRIC_KEYS
from tests.plans.test_runner import ROOT, SHORT, hil, write_plan


@pytest.mark.slow
def test_cli_exit_codes_json_and_junit(tmp_path):
    good = write_plan(tmp_path, "good")
    bad = write_plan(tmp_path, "bad", assertions="  - {max: u_dc_max, below: 11 V}")
    r = hil("run", str(good), "--json", "--no-log")
    assert r.returncode == 0, r.stderr
    (line,) = r.stdout.strip().splitlines()
    obj = json.loads(line)
    assert obj["plan"] == "good" and obj["controller"] == "ladrc" and obj["verdict"] == "pass"
    assert set(METRIC_KEYS) <= set(obj["metrics"]) and obj["sim_time_s"] == pytest.approx(1.2)
    assert {"name", "passed", "value", "limit"} <= set(obj["assertions"][0])
    junit = tmp_path / "out.xml"
    r = hil("run", str(good), str(bad), "--no-log", "--junit", str(junit))
    assert r.returncode == 1
    assert "FAIL" in r.stdout and "max(u_dc_max) < 11 V" in r.stdout
    (suite,) = ET.parse(junit).getroot()  # one suite, as pytest writes (tests/test_pytest_plugin.py)
    good_case, bad_case = suite.iter("testcase")
    # the classname: the plan's path from the working directory, "/" as "." (pytest's from its rootdir)
    assert [c.get("classname") for c in (good_case, bad_case)] == [os.path.relpath(p, ROOT).replace(os.sep, ".")
                                                                    for p in (good, bad)]
    assert bad_case.find("failure") is not None and good_case.find("failure") is None


@pytest.mark.slow
def test_cli_bad_input_exit_2_without_traceback(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: x\nduration: 1 s\nscenario:\n  speed: 30 km/h\ncontrolers: ladrc\n")
    for args in (["run", str(broken)], ["validate", str(broken)], ["run", str(tmp_path / "missing.yaml")],
                 ["run", str(write_plan(tmp_path, "ok")), "--controller", "ladcr"],
                 ["run", str(write_plan(tmp_path, "ok2")), "--interface", "socketcan"]):
        r = hil(*args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = hil("validate", str(broken))
    assert "broken.yaml:5" in r.stderr and "did you mean 'controllers'" in r.stderr


@pytest.mark.slow
def test_cli_list_and_validate():
    r = hil("list")
    assert r.returncode == 0 and "return_to_center" in r.stdout
    r = hil("validate", "test_plans")
    assert r.returncode == 0 and r.stdout.count("ok ") >= 2


@pytest.mark.slow
def test_ctrl_c_finalises_the_log_and_says_aborted(tmp_path):
    long = tmp_path / "long.yaml"
    long.write_text(SHORT.format(name="long", controllers="ladrc", channel=f"long-{os.getpid()}",
                                 assertions="  - {max: u_dc_max, below: 13.6 V}").replace("duration: 1.2 s", "duration: 600 s"))
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(long), "--json", "--log-dir", str(tmp_path)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # interrupt once the run is under way: the log grows past its header (it flushes every second)
    deadline = time.monotonic() + 240
    size0 = None
    while time.monotonic() < deadline:
        logs = list(tmp_path.glob("*.mcap"))
        if logs:
            size = logs[0].stat().st_size
            size0 = size if size0 is None else size0
            if size > size0 + 4096:
                break
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    obj = json.loads(out.strip().splitlines()[-1])
    assert obj["verdict"] == "aborted" and 0 < obj["sim_time_s"] < 600
    from hil.logs import open_log

    log = open_log(obj["log"])
    assert log.complete and log.frame_count > 0


def test_hil_run_also_offers_exactly_the_export_formats():
    from hil.logs import FORMATS, SUFFIXES
    from hil.cli._run import EXPORT_FORMATS

    assert EXPORT_FORMATS == tuple(FORMATS) == tuple(SUFFIXES)


def test_a_run_with_no_assertion_that_applies_is_inconclusive_exit_3_and_a_junit_error(tmp_path, capsys):
    """Nothing judged is not a pass (docs/test_plans.md, "Verdicts and exit statuses")."""
    from hil.cli import main

    plan = write_plan(tmp_path, "unjudged", assertions="  []")  # a plan without assertions
    junit = tmp_path / "out.xml"
    assert main(["run", str(plan), "--no-log", "--json", "--junit", str(junit)]) == 3
    (line,) = capsys.readouterr().out.strip().splitlines()
    assert json.loads(line)["verdict"] == "inconclusive"
    case = ET.parse(junit).getroot().find("testsuite/testcase")
    assert case.find("error") is not None and "inconclusive" in case.find("error").get("message")


def test_controller_runs_the_references_its_comparisons_need_without_their_verdict(tmp_path, capsys):
    """--controller ladrc pulls in pi for the comparison; pi, with no assertion of its own, is a
    reference: shown, not in the exit status. The comparison is judged (not None)."""
    from hil.cli import main

    plan = write_plan(tmp_path, "compared", controllers="[ladrc, pi]",
                      assertions="  - {max: u_dc_max, below: 13.6 V, controller: ladrc}\n"
                                 "  - {compare: E_SAT_ava, equals: pi, tol: 1 J, controller: ladrc}")
    junit = tmp_path / "out.xml"
    assert main(["run", str(plan), "--no-log", "--json", "--controller", "ladrc", "--junit", str(junit)]) == 0
    runs = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert [(r["controller"], r.get("reference", False)) for r in runs] == [("ladrc", False), ("pi", True)]
    # the JUnit holds what was chosen, as `pytest -k ladrc` would
    assert [c.get("name") for c in ET.parse(junit).getroot().iter("testcase")] == ["ladrc"]
    ladrc = runs[0]
    assert ladrc["verdict"] == "pass" and all(a["status"] == "pass" for a in ladrc["assertions"])
    assert runs[1]["verdict"] == "inconclusive"  # its own verdict, shown as it is


def test_a_plan_names_its_contract_and_the_command_line_overrides_it(tmp_path, capsys):
    """`contract: {map: ...}` in a plan (relative to it); a broken map is one line at file:line:key."""
    import shutil

    from hil.cli import main
    from hil.contract import DEFAULT_DBC, DEFAULT_MAP

    shutil.copy(DEFAULT_DBC, tmp_path / "copy.dbc")
    (tmp_path / "my.map.yaml").write_text(DEFAULT_MAP.read_text().replace("dbc: sbw_hil.dbc", "dbc: copy.dbc"))
    plan = write_plan(tmp_path, "own_contract")
    plan.write_text(plan.read_text().replace("duration:", "contract: {map: my.map.yaml}\nduration:", 1))
    assert main(["run", str(plan), "--no-log", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "pass"
    broken = tmp_path / "broken.map.yaml"
    broken.write_text((tmp_path / "my.map.yaml").read_text().replace("      BusVoltage: bus_voltage", "      BusVolts: bus_voltage"))
    assert main(["run", str(plan), "--no-log", "--map", str(broken)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{broken}:" in err and "messages.PlantFast.signals.BusVolts" in err
    assert "did you mean 'BusVoltage'" in err
    plan.write_text(plan.read_text().replace("my.map.yaml", "missing.yaml"))
    assert main(["validate", str(plan)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "key 'contract'" in err and "missing.yaml" in err


def test_output_into_a_closed_pipe_is_no_traceback():
    """`hil validate test_plans | head -1`: the reader has left; hil exits 141, without a traceback."""
    code = ("import os, sys; r, w = os.pipe(); os.close(r); os.dup2(w, 1); from hil.cli import main; "
            f"sys.exit(main(['validate', {str(ROOT / 'test_plans')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 141 and "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
