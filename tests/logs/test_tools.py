"""A real run's exports read by the tools their users read them with: can-utils (asc2log on the
ASC file, log2asc on the candump file, canplayer replaying it onto vcan0 in the SocketCAN tier),
python-can's readers, and cantools' decoder against dbc/sbw_hil.dbc, compared with what the log
itself recorded. A tool that is not installed skips its test, or fails it under CI
(tests/logs/conftest.py)."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import time
from pathlib import Path

import can
import cantools
import pytest

from hil.cli import main as hil_main
from hil.contract import DEFAULT_DBC
from hil.logs import FORMATS, SUFFIXES, export_log, open_log
from tests.logs.test_export import FORMAT1_RUN

READERS = {"candump": can.CanutilsLogReader, "asc": can.ASCReader, "blf": can.BLFReader, "csv": can.CSVReader}
CANDUMP_LINE = re.compile(r"\((\d+)\.(\d{6})\) (\S+) (\S+)(?: ([RT]))?")
WAIT_S = 120.0  # bounds a hang; never asserted


def short_plan(folder: Path) -> Path:
    """0.3 s of the main manoeuvre's start: all five messages of the contract, steering moving."""
    plan = folder / "plan.yaml"
    plan.write_text("""\
name: tools
duration: 0.3 s
seed: 1
scenario:
  speed: 30 km/h
  steering:
    - {ramp_to: 3 deg, over: 0.3 s}
controllers: ladrc
assertions:
  - {max: u_dc_max, below: 13.6 V}
""")
    return plan


def hil_run(folder: Path, *args: str) -> Path:
    logs = folder / "logs"
    also = [a for fmt in FORMATS for a in ("--also", fmt)]
    assert hil_main(["run", str(short_plan(folder)), "--log-dir", str(logs), "--quiet", *also, *args]) == 0
    (log,) = logs.glob("*.mcap")
    return log


@pytest.fixture(scope="module")
def harness_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run on the default bus (python-can's virtual bus, private channel sbw-hil-<12 hex>)
    with every --also file next to its log."""
    return hil_run(tmp_path_factory.mktemp("tools"))


def also(log: Path, fmt: str) -> Path:
    return log.with_suffix(SUFFIXES[fmt])


def candump_lines(text: str) -> list[tuple[int, str, str, str]]:
    """(time in us, interface, frame, direction) per candump -L line."""
    out = []
    for line in text.splitlines():
        m = CANDUMP_LINE.fullmatch(line.strip())
        assert m, line
        out.append((int(m[1]) * 1_000_000 + int(m[2]), m[3], m[4], m[5] or ""))
    return out


@pytest.mark.slow
def test_a_run_is_one_bus_in_every_also_file_and_equal_to_its_export(harness_run: Path, tmp_path: Path) -> None:
    log = open_log(harness_run)
    frames = list(log.iter_frames())
    for fmt in FORMATS:
        exported = tmp_path / f"x{SUFFIXES[fmt]}"
        export_log(harness_run, fmt, exported)
        if fmt != "blf":  # BLF's header holds the time it was written
            assert also(harness_run, fmt).read_text() == exported.read_text(), fmt
    lines = candump_lines(also(harness_run, "candump").read_text())
    assert {iface for _, iface, _, _ in lines} == {"can0"}  # not "can0" and "sbw-hil-<12 hex>"
    assert [d for *_, d in lines] == ["R" if f["direction"] == "rx" else "T" for f in frames]
    assert {f["direction"] for f in frames} == {"tx", "rx"}


@pytest.mark.slow
@pytest.mark.parametrize("fmt", sorted(READERS))
def test_python_can_reads_every_export(harness_run: Path, fmt: str) -> None:
    frames = list(open_log(harness_run).iter_frames())
    msgs = list(can.LogReader(str(also(harness_run, fmt))))
    assert [(m.arbitration_id, bytes(m.data)) for m in msgs] == [(f["id"], bytes(f["data"])) for f in frames]
    if fmt != "csv":  # python-can's CSV has no direction or channel
        assert [m.is_rx for m in msgs] == [f["direction"] == "rx" for f in frames]
        assert {m.channel for m in msgs} == ({"can0"} if fmt == "candump" else {0})


@pytest.mark.slow
def test_asc2log_reads_the_asc_export_back_into_the_candump_export(harness_run: Path, de_locale, require_tool) -> None:
    """asc2log takes the ASC date (parsed: it does not fall back to the current time), adds the
    frame times to it and names channel 1 can0: the candump export, line for line (to 1 us:
    both round the same float times). One flaw is asc2log's own: its get_date() hands mktime a
    struct tm whose tm_isdst strptime leaves unset, so now and then (stack garbage) every time
    it writes is one hour early; that whole-hour offset is let through, nothing else."""
    (asc2log,) = require_tool("asc2log")
    r = subprocess.run([asc2log, "-I", str(also(harness_run, "asc"))], capture_output=True, text=True,
                       env=de_locale, timeout=WAIT_S, check=False)
    assert r.returncode == 0 and "date" not in r.stderr, r.stderr  # "Not able to determine original log file date"
    got = candump_lines(r.stdout)
    want = candump_lines(also(harness_run, "candump").read_text())
    assert len(got) == len(want) == open_log(harness_run).frame_count
    hour = 3_600_000_000  # us
    offset = got[0][0] - want[0][0]
    assert offset in (0, -hour), (got[0], want[0])
    for g, w in zip(got, want):
        assert g[1:] == w[1:] and abs(g[0] - offset - w[0]) <= 1, (g, w)


@pytest.mark.slow
def test_log2asc_keeps_the_received_frames(harness_run: Path, tmp_path: Path, require_tool) -> None:
    """log2asc converts the interfaces it is given: with one name per bus every frame of the run,
    sent and received, lands on channel 1 with its direction."""
    (log2asc,) = require_tool("log2asc")
    out = tmp_path / "via_log2asc.asc"
    r = subprocess.run([log2asc, "-I", str(also(harness_run, "candump")), "-O", str(out), "can0"],
                       capture_output=True, text=True, timeout=WAIT_S, check=False)
    assert r.returncode == 0, r.stderr
    frames = list(open_log(harness_run).iter_frames())
    msgs = list(can.ASCReader(str(out)))
    assert [(m.arbitration_id, bytes(m.data), m.is_rx, m.channel) for m in msgs] == [
        (f["id"], bytes(f["data"]), f["direction"] == "rx", 0) for f in frames]


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["candump", "blf"])
def test_cantools_decodes_the_exports_as_the_log_did(harness_run: Path, fmt: str) -> None:
    """Every frame of a DBC message in the export, decoded by cantools against dbc/sbw_hil.dbc,
    gives the signal values the run logged on /can/decoded/<Message> for it (12 digits)."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    log = open_log(harness_run)
    msgs = list(can.LogReader(str(also(harness_run, fmt))))
    checked = 0
    for message in db.messages:
        topic = f"/can/decoded/{message.name}"
        if topic not in log.topics:
            continue
        logged = log.decoded(message.name)
        mine = [m for m in msgs if m.arbitration_id == message.frame_id]
        assert len(mine) == len(logged["timestamp"]) > 0, message.name
        for k, m in enumerate(mine):
            values = db.decode_message(m.arbitration_id, m.data, decode_choices=False)
            assert logged["direction"][k] == ("rx" if m.is_rx else "tx")
            for signal, value in values.items():
                assert logged[signal][k] == pytest.approx(value, rel=1e-11, abs=1e-12), (message.name, k, signal)
                checked += 1
    assert {"PlantFast", "EcuCommand", "PlantSlow", "EcuStatus"} <= {
        m.name for m in db.messages if f"/can/decoded/{m.name}" in log.topics}
    assert checked > 1000


@pytest.mark.slow
def test_hil_run_on_a_bus_named_by_digits_writes_its_blf(tmp_path: Path) -> None:
    """`--channel bench107955 --also blf` crashed (struct.error: the BLF channel was 107955): the
    bus is channel 1, and keeps its name where a format has names."""
    log = hil_run(tmp_path, "--channel", "bench107955")
    assert {m.channel for m in can.BLFReader(str(also(log, "blf")))} == {0}
    assert {iface for _, iface, _, _ in candump_lines(also(log, "candump").read_text())} == {"bench107955"}
    assert hil_main(["export", str(log), "--format", "blf", "--out", str(tmp_path / "again.blf")]) == 0


VCAN = os.environ.get("SBW_VCAN", "vcan0")


def _vcan_missing() -> str | None:
    if not hasattr(socket, "PF_CAN") or not (Path("/sys/class/net") / VCAN).exists():
        return f"no SocketCAN interface {VCAN} (run through ../shared/vcan-vm/vcan-vm -- python -m pytest -m socketcan)"
    return None


@pytest.mark.socketcan
@pytest.mark.slow
def test_canplayer_replays_the_candump_export(tmp_path: Path, require_tool) -> None:
    """canplayer takes the export's interface name (<= 15 characters) in an assignment and puts
    every frame, sent and received, on the bus; a python-can SocketCAN bus receives them all."""
    if (why := _vcan_missing()) is not None:
        pytest.skip(why)
    (canplayer,) = require_tool("canplayer")
    out = tmp_path / "run.log"
    export_log(FORMAT1_RUN, "candump", out)
    frames = list(open_log(FORMAT1_RUN).iter_frames())
    got: list[can.Message] = []
    with can.Bus(interface="socketcan", channel=VCAN) as bus:
        r = subprocess.run([canplayer, "-I", str(out), "-t", "-g", "1", f"{VCAN}=can0"],
                           capture_output=True, text=True, timeout=WAIT_S, check=False)
        assert r.returncode == 0, r.stderr
        end = time.monotonic() + WAIT_S
        while len(got) < len(frames) and time.monotonic() < end:
            msg = bus.recv(1.0)
            if msg is not None:
                got.append(msg)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(f["id"], bytes(f["data"])) for f in frames]
