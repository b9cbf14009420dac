"""Exports (hil.logs.export_log, `hil export`, TeeWriter), read back with python-can's readers and
SavvyCAN's loading rules and compared frame by frame at each format's resolution: one channel per
bus (its logical name, or its number in ASC/BLF/SavvyCAN), the direction, Unix times, the ASC
dates. The other tools (can-utils, cantools) on a real run's exports: tests/logs/test_tools.py."""

from __future__ import annotations

import datetime as dt
import io
import math
import shutil
from pathlib import Path

import can
import cantools
import pytest

from hil.cli import main as hil_main
from hil.contract import DEFAULT_DBC, Codec, load_contract
from hil.logs import FORMATS, SUFFIXES, RunLogger, TeeWriter, export_log, format_of, iter_messages, open_log
from hil.logs._export import time_origin

DATA = Path(__file__).parent / "data"
# Logs of format 1 made by `hil run` (commit b3c1aad) of a 30 ms plan: sent frames on "can0",
# received ones under the bus's python-can channel, frame times from 0
FORMAT1_RUN = DATA / "format1_run.mcap"  # the private virtual bus "sbw-hil-<12 hex>"
FORMAT1_BENCH = DATA / "format1_bench107955.mcap"  # --channel bench107955: BLF crashed on it

T0 = 100.25  # s: an arbitrary run clock start (monotonic-like, not a Unix date)
READERS = {"candump": can.CanutilsLogReader, "asc": can.ASCReader, "blf": can.BLFReader,
           "csv": can.CSVReader}
TEXT = ("candump", "asc", "csv", "savvycan")


def contract_frames(n: int = 400) -> list[dict]:
    """Real contract traffic (PlantFast tx / EcuCommand rx each ms, some on a second bus "can1")
    plus the odd kinds."""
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


def created(path: Path) -> float:
    """The log's creation time, which format-1 frame times (from 0) are placed at."""
    return dt.datetime.fromisoformat(open_log(path).metadata["sbw_hil_log"]["created_utc"]).timestamp()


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


def savvycan_load(text: str) -> list[dict]:
    """A SavvyCAN CSV read as SavvyCAN reads it (FrameFileIO::isNativeCSVFile and
    loadNativeCSVFile, "GVRET" version 2): the header must hold TIME STAMP, EXTENDED and D1 and
    have its Dir column at character 23; then per line ts (us), ID (hex), extended, R.../T...,
    bus, LEN (at most 8), the bytes after it."""
    lines = text.splitlines(keepends=True)
    header = lines[0].upper()
    assert all(word in header for word in ("TIME STAMP", "EXTENDED", "D1")) and header[23] == "D", header
    frames = []
    for line in lines[1:]:
        tokens = " ".join(line.split()).split(",")  # QByteArray::simplified, split(',')
        assert len(tokens) >= 5, line
        n = int(tokens[5])
        assert 0 <= n <= 8 and n + 6 <= len(tokens), line
        frames.append(dict(t=int(tokens[0]) / 1e6, id=int(tokens[1], 16), extended="TRUE" in tokens[2].upper(),
                           rx=tokens[3][0] == "R", bus=int(tokens[4]), data=bytes(int(b, 16) for b in tokens[6:6 + n])))
    return frames


@pytest.mark.parametrize("fmt", sorted(READERS))
def test_export_reads_back_frame_by_frame(run_log: tuple[Path, list[dict]], tmp_path: Path,
                                          fmt: str) -> None:
    path, frames = run_log
    origin = created(path)  # the frames count from T0, not from 1970: placed at the log's creation
    out = tmp_path / f"run{SUFFIXES[fmt]}"
    result = export_log(path, fmt, out)
    assert result.frames == len(frames) and result.backwards == 0 and result.left_out == 0
    msgs = read_back(fmt, out)
    assert len(msgs) == len(frames)
    for f, m in zip(frames, msgs):
        where = f"{fmt} {f}"
        bus = 0 if f["channel"] == "can0" else 1  # by first appearance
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
            assert m.channel == f["channel"], where  # the logical names: can0, can1
            assert m.timestamp == pytest.approx(origin + f["t"], abs=1e-6), where  # "%f": 1 us
        elif fmt == "asc":
            assert m.channel == bus, where  # channel bus + 1 in the file, read back as bus
            # relative to the first frame's ms (ASCReader's default): the intervals, to the us
            assert m.timestamp - msgs[0].timestamp == pytest.approx(f["t"] - frames[0]["t"], abs=1e-6), where
        elif fmt == "blf":
            assert m.channel == bus, where
            assert m.timestamp == pytest.approx(origin + f["t"], abs=1e-6), where  # a Unix time: kept
        else:
            assert m.timestamp == origin + f["t"], where  # CSV: repr(), exact


def test_asc_is_dated_by_the_run(run_log: tuple[Path, list[dict]], tmp_path: Path) -> None:
    """Both dates are the first frame's time to the ms (python-can's writer dates the header by
    the export's clock and wrote the trigger block of a run-clock log in 1970), and a reader that
    adds the frame times to the date gets each frame's own time."""
    path, frames = run_log
    first = created(path) + frames[0]["t"]
    out = tmp_path / "run.asc"
    export_log(path, "asc", out)
    lines = out.read_text().splitlines()
    assert lines[0].startswith("date ") and lines[3].startswith("Begin Triggerblock ")
    date = lines[0][len("date "):]
    assert lines[3] == f"Begin Triggerblock {date}"
    ms = math.floor(first * 1000)
    assert date == dt.datetime.fromtimestamp(ms // 1000).strftime(f"%a %b %d %H:%M:%S.{ms % 1000:03d} %Y")
    msgs = list(can.ASCReader(str(out), relative_timestamp=False))  # the date + the frame times
    assert [m.timestamp for m in msgs] == pytest.approx([created(path) + f["t"] for f in frames], abs=1e-6)


def test_asc_dates_keep_three_digits_of_ms(tmp_path: Path) -> None:
    """python-can writes 5 ms as ".5", which its reader takes for 500 ms: the export writes ".005"."""
    t = dt.datetime(2026, 3, 5, 7, 8, 9, 5000).timestamp() + 0.0004  # a March date: asc2log's de_DE month names differ
    path = tmp_path / "ms.mcap"
    with RunLogger(path, metadata={}) as log:
        log.frame(t, 0x100, b"\x01", "tx", "vcan0")
        log.frame(t + 0.25, 0x101, b"\x02", "rx", "vcan0")
    export_log(path, "asc", tmp_path / "ms.asc")
    text = (tmp_path / "ms.asc").read_text()
    assert "date Thu Mar 05 07:08:09.005 2026\n" in text
    msgs = list(can.ASCReader(str(tmp_path / "ms.asc"), relative_timestamp=False))
    assert [m.timestamp for m in msgs] == pytest.approx([t, t + 0.25], abs=1e-6)


def test_times_already_unix_are_kept() -> None:
    meta = {"sbw_hil_log": {"created_utc": "2026-12-17T12:16:04+00:00"}}
    assert time_origin(meta, 1.8e9) == 0.0
    assert time_origin(meta, 0.0) == dt.datetime(2026, 12, 17, 12, 16, 4, tzinfo=dt.timezone.utc).timestamp()
    assert time_origin({}, 0.0) == 0.0  # nothing to place it at: as logged


@pytest.mark.parametrize("log_path, name", [(FORMAT1_RUN, "can0"), (FORMAT1_BENCH, "bench107955")])
@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_a_format_1_run_log_exports_as_one_bus(tmp_path: Path, log_path: Path, name: str, fmt: str) -> None:
    """Format 1 logged a run's sent frames as "can0" and its received ones under the bus's name:
    every export now shows one bus, named as logical_channel names the run's bus, channel 1 in
    ASC and BLF (the BLF writer crashed on the digits of "bench107955")."""
    log = open_log(log_path)
    frames = list(log.iter_frames())
    assert {f["channel"] for f in frames if f["direction"] == "tx"} == {"can0"}
    assert {f["channel"] for f in frames if f["direction"] == "rx"} == {log.metadata["run"]["bus"].split(":")[1]}
    out = tmp_path / f"run{SUFFIXES[fmt]}"
    assert export_log(log_path, fmt, out).frames == len(frames)
    if fmt == "savvycan":
        back = savvycan_load(out.read_text())
        assert {r["bus"] for r in back} == {0}
        assert [r["rx"] for r in back] == [f["direction"] == "rx" for f in frames]
        return
    msgs = read_back(fmt, out)
    assert len(msgs) == len(frames)
    if fmt == "candump":
        assert {m.channel for m in msgs} == {name}
    elif fmt in ("asc", "blf"):
        assert {m.channel for m in msgs} == {0}  # channel 1 in the file
    if fmt != "csv":
        assert [m.is_rx for m in msgs] == [f["direction"] == "rx" for f in frames]
    if fmt != "asc":  # Unix times from the log's creation (ASC: relative to its date)
        assert msgs[0].timestamp == pytest.approx(created(log_path) + frames[0]["timestamp"], abs=1e-6)


def test_savvycan_export_reads_as_savvycan_reads_it(run_log: tuple[Path, list[dict]], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path, frames = run_log
    origin = created(path)
    out = tmp_path / "run.savvycan.csv"
    result = export_log(path, "savvycan", out)
    kept = [f for f in frames if not f.get("is_rtr") and len(f["data"]) <= 8]
    assert (result.frames, result.left_out) == (len(kept), 2)  # the remote frame, the 20-byte FD frame
    back = savvycan_load(out.read_text())
    assert len(back) == len(kept)
    for f, r in zip(kept, back):
        assert (r["id"], r["data"], r["extended"], r["rx"]) == (
            f["arbitration_id"], f["data"], f.get("is_extended", False), f["direction"] == "rx"), f
        assert r["bus"] == (0 if f["channel"] == "can0" else 1), f
        assert r["t"] == pytest.approx(origin + f["t"], abs=1e-6), f  # integer us
    assert out.read_text().splitlines()[1].endswith(",")  # SavvyCAN's own lines end with a comma
    # `hil export` takes the format from the double suffix and says what it left out
    assert format_of(out) == "savvycan" and format_of(tmp_path / "x.csv") == "csv"
    assert hil_main(["export", str(path), "--out", str(tmp_path / "cli.savvycan.csv")]) == 0
    assert capsys.readouterr().out.strip() == (
        f"{len(kept)} frames -> {tmp_path / 'cli.savvycan.csv'} (2 remote, error or CAN FD frames left out: "
        f"savvycan has no room for them)")
    assert (tmp_path / "cli.savvycan.csv").read_text() == out.read_text()


def test_cantools_reads_and_decodes_the_candump_export(run_log: tuple[Path, list[dict]],
                                                       tmp_path: Path) -> None:
    path, frames = run_log
    origin = created(path)
    out = tmp_path / "run.log"
    export_log(path, "candump", out)
    db = cantools.database.load_file(str(DEFAULT_DBC))
    parsed = list(cantools.logreader.Parser(io.StringIO(out.read_text())))
    assert len(parsed) == len(frames) and all(p is not None for p in parsed)
    n_decoded = 0
    for f, p in zip(frames, parsed):
        assert p.frame_id == f["arbitration_id"]
        assert p.timestamp.timestamp() == pytest.approx(origin + f["t"], abs=1e-6)  # a datetime in cantools
        if not f.get("is_rtr"):
            assert bytes(p.data) == f["data"]
        if f["arbitration_id"] == 0x100:
            values = db.decode_message(p.frame_id, p.data)
            assert values["BusVoltage"] == pytest.approx(12 + math.sin(n_decoded / 50), abs=0.01)
            n_decoded += 1
    assert n_decoded == 400


@pytest.mark.parametrize("log_path", [None, FORMAT1_RUN], ids=["run_clock", "format1_run"])
def test_tee_writer_files_equal_the_export(tmp_path: Path, log_path: Path | None) -> None:
    """--also files are what `hil export` makes of the finished log: the same bus names, numbers
    and times, byte for byte (BLF: frame for frame, its header holds the write time)."""
    path = tmp_path / "tee.mcap"
    if log_path is None:
        meta: dict = {}
        frames = contract_frames(200)
    else:  # replay a format-1 run log's frames with its metadata: one bus under two names
        src = open_log(log_path)
        meta = {name: dict(rec) for name, rec in src.metadata.items() if name != "run_end"}
        frames = [dict(t=r["timestamp"], arbitration_id=r["id"], data=bytes(r["data"]), direction=r["direction"],
                       channel=r["channel"]) for r in src.iter_frames()]
    live = {fmt: tmp_path / f"live{SUFFIXES[fmt]}" for fmt in FORMATS}
    with TeeWriter(RunLogger(path, metadata=meta), live) as log:
        for f in frames:
            log.frame(**f)
        log.truth(T0, {"t": T0, "u_dc": 12.0, "stage": 0, "quadrant": 0, "regen": 0})  # delegated
        assert log.frames_logged == len(frames)
    for fmt in FORMATS:
        exported = tmp_path / f"exported{SUFFIXES[fmt]}"
        export_log(path, fmt, exported)
        if fmt in TEXT:
            assert live[fmt].read_text() == exported.read_text(), fmt
        else:
            assert [(m.timestamp, m.channel, m.arbitration_id, bytes(m.data), m.is_rx)
                    for m in can.BLFReader(str(live[fmt]))] == [
                (m.timestamp, m.channel, m.arbitration_id, bytes(m.data), m.is_rx)
                for m in can.BLFReader(str(exported))]
    assert len(open_log(path).truth()["u_dc"]) == 1
    if log_path is not None:
        assert {ln.split()[1] for ln in live["candump"].read_text().splitlines()} == {"can0"}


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
    assert [m.channel for m in msgs] == [f["channel"] for f in frames]  # logical names
    assert msgs[0].timestamp == pytest.approx(created(path) + T0)
    out = tmp_path / "cli.blf"
    assert hil_main(["export", str(path), "--format", "blf", "--out", str(out)]) == 0
    assert f"{len(frames)} frames" in capsys.readouterr().out
    assert len(list(can.BLFReader(str(out)))) == len(frames)
    assert hil_main(["export", str(tmp_path / "missing.mcap"), "--format", "csv"]) == 2
