"""Export through python-can's writers, read back with python-can's readers (and cantools'
log parser) and compared frame by frame at each format's resolution."""

from __future__ import annotations

import io
import math
import shutil
from pathlib import Path

import can
import cantools
import pytest

from hil.contract import DEFAULT_DBC, Codec, load_contract
from hil.cli import main as hil_main
from hil.logs._export import FORMATS, SUFFIXES, TeeWriter, export_log, iter_messages
from hil.logs import open_log
from hil.logs import RunLogger

T0 = 100.25  # s: an arbitrary run clock start (monotonic-like, not a Unix date)
READERS = {"candump": can.CanutilsLogReader, "asc": can.ASCReader, "blf": can.BLFReader,
           "csv": can.CSVReader}


def contract_frames(n: int = 400) -> list[dict]:
    """Real contract traffic (PlantFast tx / EcuCommand rx each ms) plus the odd kinds."""
    contract = load_contract()
    tx = Codec(contract)
    frames = []
    for k in range(n):
        t = T0 + k * 1e-3
        fast = tx.encode("PlantFast", {"BusVoltage": 12 + math.sin(k / 50), "CurrentQ": 2.0,
                                       "CurrentD": 0.0, "MotorSpeed": 10.0, "PlantFast_State": 1})
        cmd = tx.encode("EcuCommand", {"SeqEcho": k & 0xFF, "VoltageDRef": 0.1, "VoltageQRef": 1.0,
                                       "CurrentQRef": 2.0, "CommandMode": 2})
        frames.append(dict(t=t, arbitration_id=0x100, data=fast, direction="tx", channel="can0"))
        frames.append(dict(t=t + 0.000123, arbitration_id=0x101, data=cmd, direction="rx",
                           channel="can1" if k % 7 == 0 else "can0"))
    t = T0 + n * 1e-3
    frames.append(dict(t=t, arbitration_id=0x18DAF110, data=b"\x02\x10\x03", direction="rx",
                       channel="can0", is_extended=True))
    frames.append(dict(t=t + 0.001, arbitration_id=0x123, data=b"", direction="tx", channel="can0",
                       is_rtr=True, dlc=3))
    frames.append(dict(t=t + 0.002, arbitration_id=0x321, data=bytes(range(20)), direction="tx",
                       channel="can0", is_fd=True))
    return frames


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict]]:
    path = tmp_path_factory.mktemp("exp") / "run.mcap"
    frames = contract_frames()
    with RunLogger(path, metadata={"plan": "export test"}) as log:
        for f in frames:
            log.frame(**f)
    return path, frames


def read_back(fmt: str, out: Path) -> list[can.Message]:
    with READERS[fmt](str(out)) as reader:
        specific = list(reader)
    generic = list(can.LogReader(str(out)))  # dispatch by suffix reads the same
    assert len(generic) == len(specific)
    return specific


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_export_reads_back_frame_by_frame(run_log: tuple[Path, list[dict]], tmp_path: Path,
                                          fmt: str) -> None:
    path, frames = run_log
    out = tmp_path / f"run{SUFFIXES[fmt]}"
    result = export_log(path, fmt, out)
    assert result.frames == len(frames) and result.backwards == 0
    msgs = read_back(fmt, out)
    assert len(msgs) == len(frames)
    t_first = msgs[0].timestamp
    for f, m in zip(frames, msgs):
        where = f"{fmt} {f}"
        assert m.arbitration_id == f["arbitration_id"], where
        assert m.is_extended_id == f.get("is_extended", False), where
        assert m.is_remote_frame == f.get("is_rtr", False), where
        if f.get("is_rtr"):
            # candump -L writes "123#R" without the DLC digit: python-can reads DLC 0
            assert m.dlc == (0 if fmt == "candump" else f["dlc"]), where
        else:
            assert bytes(m.data) == f["data"] and m.dlc == len(f["data"]), where
        if fmt != "csv":  # CSV has no direction, channel or FD columns
            assert m.is_rx == (f["direction"] == "rx"), where
            assert m.is_fd == f.get("is_fd", False), where
        if fmt == "candump":
            assert m.channel == f["channel"], where
            assert m.timestamp == pytest.approx(f["t"], abs=1e-6)  # "%f": 1 us
        elif fmt in ("asc", "blf"):
            assert m.channel == int(f["channel"][-1]), where  # can0 -> 1 in the file -> 0
            # ASC: relative to the first frame, 1 us; BLF: ns, but a start before 1990 is not
            # kept as a date, so both read back relative: compare intervals
            assert m.timestamp - t_first == pytest.approx(f["t"] - frames[0]["t"], abs=1e-6), where
        else:
            assert m.timestamp == f["t"], where  # CSV: repr(), exact


def test_cantools_reads_and_decodes_the_candump_export(run_log: tuple[Path, list[dict]],
                                                       tmp_path: Path) -> None:
    path, frames = run_log
    out = tmp_path / "run.log"
    export_log(path, "candump", out)
    db = cantools.database.load_file(str(DEFAULT_DBC))
    parsed = list(cantools.logreader.Parser(io.StringIO(out.read_text())))
    assert len(parsed) == len(frames) and all(p is not None for p in parsed)
    n_decoded = 0
    for f, p in zip(frames, parsed):
        assert p.frame_id == f["arbitration_id"]
        assert p.timestamp.timestamp() == pytest.approx(f["t"], abs=1e-6)  # a datetime in cantools
        if not f.get("is_rtr"):
            assert bytes(p.data) == f["data"]
        if f["arbitration_id"] == 0x100:
            values = db.decode_message(p.frame_id, p.data)
            assert values["BusVoltage"] == pytest.approx(12 + math.sin(n_decoded / 50), abs=0.01)
            n_decoded += 1
    assert n_decoded == 400


def test_tee_writer_candump_equals_export(tmp_path: Path) -> None:
    path = tmp_path / "tee.mcap"
    live = tmp_path / "live.log"
    frames = contract_frames(200)
    with TeeWriter(RunLogger(path, metadata={}), {"candump": live}) as log:
        for f in frames:
            log.frame(**f)
        log.truth(T0, {"t": T0, "u_dc": 12.0, "stage": 0, "quadrant": 0, "regen": 0})  # delegated
        assert log.frames_logged == len(frames)
    exported = tmp_path / "exported.log"
    export_log(path, "candump", exported)
    assert live.read_text() == exported.read_text()
    assert len(open_log(path).truth()["u_dc"]) == 1


def test_export_of_a_killed_log(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    log = RunLogger(path, metadata={}, chunk_size=4096, clock=lambda: 0.0)
    frames = contract_frames(300)
    for f in frames:
        log.frame(**f)
    snapshot = tmp_path / "killed.mcap"
    shutil.copy(path, snapshot)  # the file as a SIGKILL would leave it: no summary
    flushed = log.frames_flushed
    log.close()
    result = export_log(snapshot, "asc", tmp_path / "killed.asc")
    assert result.frames == flushed > 0
    msgs = list(can.ASCReader(str(tmp_path / "killed.asc")))
    assert [m.arbitration_id for m in msgs] == [f["arbitration_id"] for f in frames[:flushed]]


def test_iter_messages_and_cli(run_log: tuple[Path, list[dict]], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    path, frames = run_log
    msgs = list(iter_messages(path))
    assert [m.is_rx for m in msgs] == [f["direction"] == "rx" for f in frames]
    out = tmp_path / "cli.blf"
    assert hil_main(["export", str(path), "--format", "blf", "--out", str(out)]) == 0
    assert f"{len(frames)} frames" in capsys.readouterr().out
    assert len(list(can.BLFReader(str(out)))) == len(frames)
    assert hil_main(["export", str(tmp_path / "missing.mcap"), "--format", "csv"]) == 2
