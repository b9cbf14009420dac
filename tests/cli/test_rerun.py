"""`hil rerun LOG` (hil.cli._rerun): a lockstep run again from its log alone gives the same
`hil run --json` line (less wall time and log path) and the same frame stream; a realtime log
reruns in realtime on the bus given and says it cannot be bit-identical; a log it cannot rerun
(not an sbw-hil log, a missing or altered attachment, a plan or parameters this sbw-hil reads
otherwise) is one line and exit status 2."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest

from hil.cli import main
from hil.cli._run import exit_status
from hil.logs import RunLogger, open_log
from hil.plans import LOG_ATTACHMENTS
from tests.guard.guard import frame_digest
from tests.plans.test_runner import ROOT, write_plan

# two controllers, a comparison between them (the rerun of one runs the other as its reference)
# and a timed fault (after the assertions: the template's last key)
ASSERTIONS = """\
  - {max: u_dc_max, below: 13.6 V}
  - {compare: E_rec_gross, controller: ladrc, above: pi}
  - {metric: cmd_timeouts, equals: 1}
faults:
  - {at: 0.5 s, duration: 10 ms, kind: drop, message: command, name: lost}"""


def _plan(folder: Path, first_line: str = "") -> Path:
    p = write_plan(folder, "rerun_me", controllers="[ladrc, pi]", assertions=ASSERTIONS)
    p.write_text(first_line + p.read_text())
    return p


def _json_lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.strip().splitlines()]


def _result(line: dict) -> dict:
    """A --json line less what differs between two runs of the same run: wall time, peak memory,
    log path, and the reference flag (set where the comparison's other controller ran for it alone)."""
    return {k: v for k, v in line.items() if k not in ("wall_time_s", "peak_rss_mb", "log", "reference")}


def _run_and_rerun(plan: Path, tmp: Path, capsys: pytest.CaptureFixture[str]) -> tuple[list[dict], list[dict], int,
                                                                                        str, str]:
    main(["run", str(plan), "--json", "--quiet", "--log-dir", str(tmp / "first")])
    first = _json_lines(capsys.readouterr().out)
    log = first[0]["log"]
    before = Path(log).read_bytes()
    rc = main(["rerun", log, "--json", "--quiet", "--log-dir", str(tmp / "again")])
    captured = capsys.readouterr()
    assert Path(log).read_bytes() == before  # the log rerun is not touched
    return first, _json_lines(captured.out), rc, captured.err, log


@pytest.mark.slow
def test_a_lockstep_rerun_is_bit_identical(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _plan(tmp_path)
    first, again, rc, err, log = _run_and_rerun(plan, tmp_path, capsys)
    assert [r["controller"] for r in first] == [r["controller"] for r in again] == ["ladrc", "pi"]
    assert again[1]["reference"] and "reference" not in again[0]  # pi ran for ladrc's comparison
    for a, b in zip(first, again):
        assert _result(b) == _result(a)  # provenance included: same code, same inputs
        assert frame_digest(b["log"]) == frame_digest(a["log"])
    assert first[0]["verdict"] in ("pass", "fail") and len(first[0]["assertions"]) == 3
    assert rc == exit_status([first[0]["verdict"]])
    assert err.splitlines()[-1].startswith(f"hil rerun: identical to {log}: ")


@pytest.mark.slow
def test_a_rerun_needs_nothing_but_the_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The plan and the example OEM contract (CAN FD, 29-bit, P05) copied, run, deleted: the rerun
    takes plan, DBC and map from the log."""
    work = tmp_path / "gone"
    shutil.copytree(ROOT / "dbc" / "examples" / "oem_sbw", work)
    plan = _plan(work, "contract: {dbc: oem_sbw.dbc, map: map.yaml}\n")
    main(["run", str(plan), "--json", "--quiet", "--controller", "ladrc", "--log-dir", str(tmp_path / "first")])
    first = _json_lines(capsys.readouterr().out)
    shutil.rmtree(work)
    rc = main(["rerun", first[0]["log"], "--json", "--quiet", "--log-dir", str(tmp_path / "again")])
    captured = capsys.readouterr()
    again = _json_lines(captured.out)
    assert [_result(r) for r in again] == [_result(r) for r in first]
    assert [frame_digest(r["log"]) for r in again] == [frame_digest(r["log"]) for r in first]
    assert open_log(again[0]["log"]).attachments[LOG_ATTACHMENTS["map"]] == \
        (ROOT / "dbc" / "examples" / "oem_sbw" / "map.yaml").read_bytes()
    assert "identical to" in captured.err and rc == exit_status([first[0]["verdict"]])


def test_a_realtime_log_reruns_in_realtime_on_the_bus_given(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = "scenario:\n  speed: 30 km/h\n  steering:\n    - {ramp_to: 2 deg, over: 0.2 s}\n"
    plan = tmp_path / "rt.yaml"
    plan.write_text(f"name: rt\nduration: 0.2 s\npacing: {{mode: realtime}}\n{scenario}"
                    "assertions:\n  - {max: u_dc_max, below: 13.6 V}\n")
    assert main(["run", str(plan), "--json", "--quiet", "--log-dir", str(tmp_path / "first")]) == 0
    (first,) = _json_lines(capsys.readouterr().out)
    channel = f"rerun-rt-{os.getpid()}"
    rc = main(["rerun", first["log"], "--json", "--quiet", "--log-dir", str(tmp_path / "again"),
               "--interface", "virtual", "--channel", channel])
    captured = capsys.readouterr()
    (again,) = _json_lines(captured.out)
    assert rc == 0 and again["verdict"] == "pass"
    run = open_log(again["log"]).metadata["run"]
    assert run["pacing"] == "realtime" and run["bus"] == f"virtual:{channel}"
    assert "cannot be bit-identical: it ran with realtime pacing" in captured.err
    assert "verdict pass then, pass now" in captured.err


# ------------------------------------------------------------------------------ bad logs

@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hil.plans import RunOptions, load_plan, run_plan

    d = tmp_path_factory.mktemp("good")
    (out,) = run_plan(load_plan(write_plan(d, "good")), RunOptions(log_dir=d)).runs
    return Path(out.log)


def _rewrite(good: Path, path: Path, *, metadata: dict | None = None, attachments: dict | None = None,
             drop: tuple[str, ...] = (), verdict: bool = True) -> Path:
    """A log with the good one's run, provenance and run_options records and attachments (changed
    as given, `drop` left out), one frame and, with `verdict`, a verdict event."""
    log = open_log(good)
    meta = {k: log.metadata[k] for k in ("run", "provenance", "run_options") if k not in drop}
    meta.update(metadata or {})
    att = {k: v for k, v in {**log.attachments, **(attachments or {})}.items() if k not in drop}
    with RunLogger(path, metadata=meta, attachments=att) as w:
        w.frame(0.0, 0x100, bytes(8), "tx", "vcan0")
        if verdict:
            w.event(0.0, "verdict", "pass")
    return path


def _with_hash(good: Path, role: str, data: bytes) -> dict:
    """The attachment of `role` replaced by `data`, its provenance hash updated to match."""
    prov = dict(open_log(good).metadata["provenance"])
    prov[f"{role}_sha256"] = hashlib.sha256(data).hexdigest()
    return {"metadata": {"provenance": prov}, "attachments": {LOG_ATTACHMENTS[role]: data}}


def _flip_in_attachment(good: Path, path: Path) -> Path:
    data = bytearray(good.read_bytes())
    plan = open_log(good).attachments[LOG_ATTACHMENTS["plan"]]
    i = data.rfind(plan)  # the attachment: after the metadata record that repeats the text
    data[i + 10] ^= 0x01
    path.write_bytes(bytes(data))
    return path


def _foreign_mcap(path: Path) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        w.add_metadata("robot", {"name": "not a harness"})
        w.finish()
    return path


def _bad_params(good: Path) -> dict:
    flat = json.loads(open_log(good).attachments[LOG_ATTACHMENTS["params"]])
    flat["bus.C_dc"] = 2200e-6
    return _with_hash(good, "params", json.dumps(flat, sort_keys=True, separators=(",", ":")).encode())


BAD = {
    "missing file": (lambda good, p: p, "No such file or directory"),
    "not mcap": (lambda good, p: (p.write_text("hello\n"), p)[1], "not an MCAP file"),
    "not an sbw-hil log": (lambda good, p: _foreign_mcap(p), "not an sbw-hil run log"),
    "not a plan run": (lambda good, p: _rewrite(good, p, drop=("run",)), "not the log of a plan run"),
    "no provenance": (lambda good, p: _rewrite(good, p, drop=("provenance",)), "no provenance metadata"),
    "no plan": (lambda good, p: _rewrite(good, p, drop=(LOG_ATTACHMENTS["plan"],)),
                "no plan in the log (attachment plan.yaml)"),
    "no map": (lambda good, p: _rewrite(good, p, drop=(LOG_ATTACHMENTS["map"],)), "no map in the log"),
    "corrupt attachment": (lambda good, p: _flip_in_attachment(good, p),
                           "attachment plan.yaml does not match its provenance hash"),
    "hash altered": (lambda good, p: _rewrite(good, p, metadata={"provenance": {
        **open_log(good).metadata["provenance"], "dbc_sha256": "0" * 64}}),
        "attachment sbw_hil.dbc does not match its provenance hash"),
    "plan does not load": (lambda good, p: _rewrite(good, p, **_with_hash(good, "plan", b"duration: -1 s\n")),
                           "its plan does not load in this sbw-hil"),
    "map does not load": (lambda good, p: _rewrite(good, p, **_with_hash(good, "map", b"nodes: {}\n")),
                          "its contract does not load in this sbw-hil: sbw_hil.map.yaml"),
    "other parameters": (lambda good, p: _rewrite(good, p, **_bad_params(good)),
                         "the plan gives other plant parameters in this sbw-hil than the logged run had "
                         "(bus.C_dc: 0.0022 logged, 0.0047 now)"),
    "options not json": (lambda good, p: _rewrite(good, p, metadata={"run_options": {"channel": "vcan0"}}),
                         "run_options metadata: channel is not JSON"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_log_it_cannot_rerun_is_one_line_and_exit_2(good: Path, tmp_path: Path, case: str,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    make, expected = BAD[case]
    path = make(good, tmp_path / "bad.mcap")
    rc = main(["rerun", str(path), "--log-dir", str(tmp_path / "again")])
    captured = capsys.readouterr()
    (line,) = captured.err.splitlines()
    assert rc == 2 and line.startswith(f"hil rerun: error: {path}: ") and expected in line, line
    assert captured.out == "" and not (tmp_path / "again").exists()


def test_a_rerun_that_differs_from_its_log_says_what_and_exits_1(good: Path, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    path = _rewrite(good, tmp_path / "other.mcap")  # the good run's inputs, one frame and a bare verdict
    rc = main(["rerun", str(path), "--quiet", "--log-dir", str(tmp_path / "again")])
    last = capsys.readouterr().err.splitlines()[-1]
    n, _ = frame_digest(good).values()
    assert rc == 1 and last.startswith(f"hil rerun: differs from {path}: frames: 1 (sha256 ")
    assert f"logged, {n} (sha256" in last and "events:" in last


def test_a_rerun_of_a_log_that_did_not_finish_compares_nothing(good: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = _rewrite(good, tmp_path / "cut.mcap", verdict=False)
    rc = main(["rerun", str(path), "--quiet", "--log-dir", str(tmp_path / "again")])
    assert rc == 0 and capsys.readouterr().err.splitlines()[-1] == \
        f"hil rerun: not compared with {path}: it did not finish (no verdict in it)"


def test_each_bus_option_given_replaces_the_logged_one(tmp_path: Path) -> None:
    from hil.cli._main import build_parser
    from hil.cli._rerun import LoggedRun, rerun_options

    logged = LoggedRun(tmp_path / "x.mcap", "p.yaml", "ladrc", "ladrc", "realtime", {}, {}, {}, {
        "interface": "socketcan", "channel": "vcan0", "bitrate": 250000, "bus_kwargs": {"fd": True},
        "lockstep_timeout_s": 0.5, "also": ["candump"], "timeout_s": 9.0})
    opts = rerun_options(logged, build_parser().parse_args(["rerun", "x.mcap", "--channel", "vcan1"]))
    assert (opts.interface, opts.channel, opts.bitrate, opts.bus_kwargs) == ("socketcan", "vcan1", 250000, {"fd": True})
    assert opts.controller == "ladrc" and opts.lockstep_timeout_s == 0.5 and opts.also == ("candump",)
    assert opts.timeout_s is None  # a wall-clock limit is the command line's only
    opts = rerun_options(logged, build_parser().parse_args(["rerun", "x.mcap", "--bus-kwargs", "fd=false"]))
    assert opts.bus_kwargs == {"fd": False} and opts.channel == "vcan0"
