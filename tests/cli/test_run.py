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
    suites = ET.parse(junit).getroot()
    assert [s.get("name") for s in suites] == ["good", "bad"]
    assert suites[1].find("testcase/failure") is not None and suites[0].find("testcase/failure") is None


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
