"""python-can's log plugins for .mcap (hil.logs.McapReader / McapWriter through the entry points
can.io.message_reader and can.io.message_writer): can.LogReader and can.Logger in process,
`python -m can.player` and `python -m can.logger` as their users run them, and a harness run
replayed by can.player in one process and recorded by can.logger in another (udp_multicast in a
network namespace of its own, tests/nodes/_netns.py)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.logs import McapReader, McapWriter, export_log, iter_messages, open_log, validate
from tests.logs.test_export import FORMAT1_RUN
from tests.nodes._netns import GROUP, ROOT, in_netns, port

WAIT_S = 120.0  # bounds a hang; never asserted


def key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.is_fd, m.dlc,
            bytes(m.data), m.is_rx, m.channel)


def test_log_reader_reads_a_run_log_as_the_exports_show_it(tmp_path: Path) -> None:
    with can.LogReader(str(FORMAT1_RUN)) as reader:
        assert isinstance(reader, McapReader)
        msgs = list(reader)
    assert len(msgs) == open_log(FORMAT1_RUN).frame_count
    assert [key(m) for m in msgs] == [key(m) for m in iter_messages(FORMAT1_RUN)]
    assert {m.channel for m in msgs} == {"can0"}  # one bus, not "can0" and "sbw-hil-<12 hex>"
    assert {m.is_rx for m in msgs} == {True, False}
    # what the candump export says, to its 1 us
    export_log(FORMAT1_RUN, "candump", tmp_path / "run.log")
    dumped = list(can.LogReader(str(tmp_path / "run.log")))
    assert [key(m) for m in dumped] == [key(m) for m in msgs]
    assert [m.timestamp for m in dumped] == pytest.approx([m.timestamp for m in msgs], abs=1e-6)


def test_log_reader_of_a_killed_log_reads_its_frames_and_warns(tmp_path: Path, caplog) -> None:
    data = FORMAT1_RUN.read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[:len(data) * 2 // 3])
    with caplog.at_level("WARNING", logger="hil.logs"):
        msgs = list(can.LogReader(str(cut)))
    assert len(msgs) == sum(1 for _ in open_log(cut).iter_frames())
    assert [r.getMessage() for r in caplog.records] == [
        f"{cut}: truncated (not closed by its writer); read the frames before the cut"]


def sample_messages() -> list[can.Message]:
    t = 1_797_509_764.25
    return [
        can.Message(timestamp=t, arbitration_id=0x100, data=b"\x01\x02", channel="vcan0", is_rx=True),
        can.Message(timestamp=t + 0.001, arbitration_id=0x101, data=bytes(8), channel="vcan0", is_rx=False),
        can.Message(timestamp=t + 0.002, arbitration_id=0x18DAF110, is_extended_id=True, data=b"\x02\x10\x03",
                    channel="vcan0", is_rx=True),
        can.Message(timestamp=t + 0.003, arbitration_id=0x123, is_remote_frame=True, dlc=3, channel="vcan0",
                    is_rx=True),
        can.Message(timestamp=t + 0.004, arbitration_id=0x321, is_fd=True, data=bytes(range(20)), channel="vcan0",
                    is_rx=True, check=False),
    ]


def test_logger_writes_a_run_log(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    sent = sample_messages()
    with can.Logger(str(path)) as writer:
        assert isinstance(writer, McapWriter)
        for m in sent:
            writer(m)  # a python-can Listener
    validate(path)
    log = open_log(path)
    assert log.complete and log.metadata["recorder"]["writer"] == "hil.logs.McapWriter"
    recs = list(log.iter_frames())
    assert [(r["id"], bytes(r["data"]), r["direction"], r["timestamp"]) for r in recs] == [
        (m.arbitration_id, bytes(m.data), "rx" if m.is_rx else "tx", m.timestamp) for m in sent]
    assert [key(m) for m in can.LogReader(str(path))] == [key(m) for m in sent]  # and back
    with pytest.raises(ValueError, match="cannot be appended"):
        can.Logger(str(tmp_path / "more.mcap"), append=True)
    with pytest.raises(TypeError, match="file name"):
        McapWriter(open(tmp_path / "f.mcap", "wb"))  # noqa: SIM115 - the refusal is the point


def python_can(tool: str, *args: str) -> list[str]:
    return [sys.executable, "-m", f"can.{tool}", *args]


def _ctrl_c_as_at_a_terminal() -> None:
    """In the child before exec: SIGINT at its default, so that Python turns it into
    KeyboardInterrupt. A shell without job control starts a background job (`cmd &`, nohup)
    with SIGINT ignored; Python then leaves it ignored, and can.logger would never stop."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_logger(args: list[str], path: Path, out: Path) -> subprocess.Popen:
    """`python -m can.logger ARGS -f PATH`, once its writer has opened PATH (it prints that it
    started before it loads its writer plugins: a Ctrl-C then would be a traceback)."""
    with open(out, "w") as o:
        p = subprocess.Popen(python_can("logger", *args, "-f", str(path)), stdout=o, stderr=subprocess.STDOUT,
                             cwd=ROOT, preexec_fn=_ctrl_c_as_at_a_terminal)  # noqa: PLW1509 - one thread here
    end = time.monotonic() + WAIT_S
    while not (path.exists() and path.stat().st_size > 0):
        if p.poll() is not None or time.monotonic() > end:
            p.kill()
            pytest.fail(f"can.logger did not open {path}:\n{out.read_text()}")
        time.sleep(0.05)
    time.sleep(0.5)  # from RunLogger's open to can.logger's receive loop (bounds nothing)
    return p


def stop_logger(p: subprocess.Popen, out: Path) -> None:
    """Ctrl-C, as a user stops it: the writer is closed and the exit status is 0."""
    try:
        p.send_signal(signal.SIGINT)
        assert p.wait(WAIT_S) == 0, out.read_text()
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.slow
def test_can_player_replays_a_run_log(tmp_path: Path) -> None:
    """python -m can.player RUN.mcap: every frame of the run onto the bus, exit 0 (python-can's
    virtual bus: nobody else is on it in that process, it only has to take them)."""
    r = subprocess.run(python_can("player", "-i", "virtual", "-c", "player-test", "-v", str(FORMAT1_RUN)),
                       capture_output=True, text=True, cwd=ROOT, timeout=WAIT_S, check=False)
    assert r.returncode == 0, r.stderr
    played = [ln for ln in r.stdout.splitlines() if ln.startswith("Timestamp:")]
    assert len(played) == open_log(FORMAT1_RUN).frame_count
    first = next(iter_messages(FORMAT1_RUN))
    assert re.search(rf"ID:\s+{first.arbitration_id:03x}\s.*Channel: can0$", played[0]), played[0]


@pytest.mark.slow
def test_can_logger_writes_a_closed_run_log(tmp_path: Path) -> None:
    """python -m can.logger -f x.mcap: a run log, closed properly when the logger is stopped (Ctrl-C)."""
    path = tmp_path / "x.mcap"
    out = tmp_path / "logger.out"
    stop_logger(start_logger(["-i", "virtual", "-c", "logger-test"], path, out), out)
    validate(path)
    log = open_log(path)
    assert log.complete and log.frame_count == 0 and log.metadata["run_end"]["clean"] == "true"


@pytest.mark.slow
@in_netns
def test_a_run_replayed_by_can_player_is_recorded_by_can_logger(tmp_path: Path) -> None:
    """Two processes on one udp_multicast bus: can.player replays the harness run, can.logger
    records it into another run log, which holds the run's frames in their order."""
    # --bus-kwargs first: its values would swallow can.player's file name
    bus = ["--bus-kwargs", f"port={port()}", "hop_limit=0", "-i", "udp_multicast", "-c", GROUP]
    rec = tmp_path / "recorded.mcap"
    out = tmp_path / "logger.out"
    logger = start_logger(bus, rec, out)
    try:
        r = subprocess.run(python_can("player", *bus, str(FORMAT1_RUN)), capture_output=True, text=True,
                           cwd=ROOT, timeout=WAIT_S, check=False)
        assert r.returncode == 0, r.stderr
        time.sleep(1.0)  # the last datagrams reach the logger's loop (bounds nothing: any later Ctrl-C is fine)
    finally:
        stop_logger(logger, out)
    frames = list(open_log(FORMAT1_RUN).iter_frames())
    got = list(open_log(rec).iter_frames())
    assert [(g["id"], g["data"]) for g in got] == [(f["id"], f["data"]) for f in frames]
    # received, all of them; udp_multicast carries the sender's Message.channel: the replayed logical name
    assert {g["direction"] for g in got} == {"rx"} and {g["channel"] for g in got} == {"can0"}
