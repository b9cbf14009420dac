"""A full disk while a log is written or closed: one LogError naming the log ("log PATH: No space
left on device"), a close after it that raises nothing more, and a log that open_log reads up to
its last complete chunk. The disk fills through a stand-in for _DirectFile.write (it writes what
fits, then raises ENOSPC), through /dev/full, and once for real on a 1 MiB tmpfs (slow, root)."""

from __future__ import annotations

import errno
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.errors import LogError
from hil.logs import RunLogger, TeeWriter, open_log
from hil.logs import _mcap
from tests.logs.test_mcaplog import FakeClock, frame_at, truth_at
from tests.logs.test_observer import write_plan

ENOSPC = os.strerror(errno.ENOSPC)  # "No space left on device"


class Disk:
    """A disk of `capacity` bytes per log file, or none left at all once `full` is set."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, capacity: int | None = None) -> None:
        self.capacity = capacity
        self.full = False
        self.failures = 0
        real = _mcap._DirectFile.write

        def write(f: _mcap._DirectFile, data: bytes) -> int:
            room = 0 if self.full else None if self.capacity is None else self.capacity - f.pos
            if room is not None and len(data) > room:
                os.write(f.fd, bytes(data[:room]))  # what fits lands, as on a real disk
                self.failures += 1
                raise OSError(errno.ENOSPC, ENOSPC)
            return real(f, data)

        monkeypatch.setattr(_mcap._DirectFile, "write", write)

    def fill_at_close(self, monkeypatch: pytest.MonkeyPatch) -> None:
        close = RunLogger.close

        def full_then_close(log: RunLogger, error: BaseException | None = None) -> None:
            self.full = True
            close(log, error)

        monkeypatch.setattr(RunLogger, "close", full_then_close)


def log_frames(log: RunLogger | TeeWriter, n: int) -> int:
    """Frames and truth records until n frames or the first LogError; the frames logged."""
    for k in range(n):
        log.frame(*frame_at(k))
        log.truth(k * 1e-3, truth_at(k))
    return n


def assert_prefix(path: Path, at_least: int) -> None:
    """open_log reads the frames in order, at least `at_least` of them, and none after a gap."""
    log = open_log(path)
    assert not log.complete and not log.damaged and log.metadata_text("plan") == "full disk"
    fr = log.frames()
    assert len(fr) >= at_least
    k = np.arange(len(fr))
    np.testing.assert_array_equal(fr["id"], 0x100 + k % 3)
    assert len(log.truth()["t"]) >= at_least


def test_full_disk_in_a_record_is_one_log_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = Disk(monkeypatch, capacity=120_000)
    path = tmp_path / "full.mcap"
    log = RunLogger(path, metadata={"plan": "full disk"}, chunk_size=16 * 1024, clock=FakeClock())
    with pytest.raises(LogError) as caught:
        log_frames(log, 20_000)
    assert str(caught.value) == f"log {path}: {ENOSPC}" and caught.value.exit_status == 2
    flushed = log.frames_flushed
    assert flushed > 0
    with pytest.raises(LogError):  # nothing more is written after a failed write
        log.event(1.0, "late", "")
    log.close(error=caught.value)  # what the runner does next: no second exception
    log.close()
    assert disk.failures == 1 and log.closed
    assert_prefix(path, flushed)
    assert open_log(path).truncated_bytes == 0  # the half-written chunk was cut off


def test_full_disk_on_the_write_thread_is_one_log_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same with the chunks written on the writer thread (write_thread=True, the runner's
    lockstep logs): the failed write is raised by a later record call, once, and the log is cut
    back to its last whole chunk; the counters say what reached the disk."""
    disk = Disk(monkeypatch, capacity=120_000)
    path = tmp_path / "full.mcap"
    log = RunLogger(path, metadata={"plan": "full disk"}, chunk_size=16 * 1024, clock=FakeClock(), write_thread=True)
    with pytest.raises(LogError) as caught:
        log_frames(log, 20_000)
    assert str(caught.value) == f"log {path}: {ENOSPC}"
    with pytest.raises(LogError):
        log.flush()
    log.close(error=caught.value)
    log.close()
    assert disk.failures == 1 and log.closed and log.frames_flushed > 0
    assert_prefix(path, log.frames_flushed)
    assert open_log(path).truncated_bytes == 0


def test_a_last_chunk_that_fails_on_the_write_thread_is_raised_by_close(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The record call that built the last chunk has returned when the writer thread's write of
    it fails: close() raises that failure, once, and the log is cut back to its last chunk."""
    import threading

    disk = Disk(monkeypatch)
    gate = threading.Event()  # the thread writes the chunk only once the record calls are done
    built = RunLogger._write_built
    monkeypatch.setattr(RunLogger, "_write_built", lambda log, *a: (gate.wait(10), built(log, *a)))
    path = tmp_path / "full.mcap"
    log = RunLogger(path, metadata={"plan": "full disk"}, chunk_size=16 * 1024, clock=FakeClock(), write_thread=True)
    for k in range(2):  # both buses named (their metadata records written) while there is room
        log.frame(*frame_at(k))
    gate.set()
    log.flush()
    gate.clear()
    disk.full = True
    k, chunks = 2, log._chunks_built  # noqa: SLF001
    while log._chunks_built == chunks:  # noqa: SLF001 - until a record call hands a chunk to the thread
        log.frame(*frame_at(k))
        k += 1
    gate.set()
    with pytest.raises(LogError, match=f"^log {path}: {ENOSPC}$"):
        log.close()
    log.close()  # closed: a no-op, no second exception
    assert disk.failures == 1 and log.closed and log.frames_flushed == 2
    assert open_log(path).frame_count == 2 and open_log(path).truncated_bytes == 0


def test_full_disk_at_close_is_one_log_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = Disk(monkeypatch)
    disk.fill_at_close(monkeypatch)
    path = tmp_path / "full.mcap"
    log = RunLogger(path, metadata={"plan": "full disk"}, chunk_size=16 * 1024, clock=FakeClock())
    log_frames(log, 3000)
    flushed = log.frames_flushed
    with pytest.raises(LogError, match=f"^log {path}: {ENOSPC}$"):
        log.close()
    log.close()  # closed: a no-op
    assert disk.failures == 1 and log.closed
    assert_prefix(path, flushed)


def test_full_disk_at_close_after_an_exception(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The context manager's close on a KeyboardInterrupt: the disk is full, so that close fails
    too, with one LogError (the interrupt is its context)."""
    Disk(monkeypatch).fill_at_close(monkeypatch)
    path = tmp_path / "full.mcap"
    with pytest.raises(LogError, match=ENOSPC) as caught:
        with RunLogger(path, metadata={"plan": "full disk"}, chunk_size=16 * 1024, clock=FakeClock()) as log:
            log_frames(log, 3000)
            raise KeyboardInterrupt
    assert isinstance(caught.value.__context__, KeyboardInterrupt)
    assert_prefix(path, log.frames_flushed)


def test_no_space_for_the_header(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=f"^log /dev/full: {ENOSPC}$"):
        RunLogger("/dev/full", metadata={"plan": "full disk"})


@pytest.mark.parametrize("when", ["frames", "close"])
def test_tee_writer_full_disk_is_one_log_error(tmp_path: Path, when: str) -> None:
    path = tmp_path / "tee.mcap"
    logger = RunLogger(path, metadata={"plan": "full disk"}, chunk_size=16 * 1024, clock=FakeClock())
    tee = TeeWriter(logger, {"candump": "/dev/full"})  # a disk that is always full
    n = 20_000 if when == "frames" else 10  # many frames: the candump file is flushed at a chunk
    with pytest.raises(LogError, match=f"^log /dev/full: {ENOSPC}$") as caught:
        log_frames(tee, n)
        tee.close()
    tee.close(error=caught.value)  # no second exception
    assert logger.closed
    log = open_log(path)
    assert log.complete and log.frame_count >= (1 if when == "frames" else n)


# ---------------------------------------------------------------------------- hil run, end to end


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = [line for line in capsys.readouterr().err.strip().splitlines()
           if not re.match(r"hil run: [^:]+: bus ", line)]  # where the bus came from: not an error
    assert len(err) == 1, err  # no traceback, no second error
    return err[0]


@pytest.mark.parametrize("when", ["run", "close"])
def test_hil_run_on_a_full_disk_exits_2_with_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str], when: str) -> None:
    # room for the header and the first 1 MiB chunk (~2.9 s at the default level, classic CAN
    # frame records), not the second
    disk = Disk(monkeypatch, capacity=400_000 if when == "run" else None)
    if when == "close":
        disk.fill_at_close(monkeypatch)
    logs = tmp_path / "logs"
    rc = main(["run", str(write_plan(tmp_path, "full_disk", duration="6 s")), "--log-dir", str(logs)])
    (path,) = logs.iterdir()
    assert (rc, one_line_error(capsys)) == (2, f"hil run: error: log {path}: {ENOSPC}")
    assert disk.failures == 1
    log = open_log(path)
    assert not log.complete and log.metadata["run"]["plan"] == "full_disk"
    assert not any(e["kind"] == "verdict" for e in log.events())
    t = log.truth()["t"]
    assert len(t) > 10 and np.all(np.diff(t) > 0)  # the truth every 10 ms (level default)
    if when == "run":
        assert t[-1] < 5.9  # cut while running, not at the end


@pytest.fixture
def tiny_disk(tmp_path: Path):
    """A 1 MiB tmpfs; skipped where mounting is not permitted (not root, no CAP_SYS_ADMIN)."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a 1 MiB tmpfs: {r.stderr.strip() or r.returncode}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


@pytest.mark.slow
def test_hil_run_on_a_real_full_disk(tmp_path: Path, tiny_disk: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # ~85 kB per simulated s: 20 s do not fit in 1 MiB
    rc = main(["run", str(write_plan(tmp_path, "full_disk", duration="20 s")), "--log-dir", str(tiny_disk)])
    (path,) = tiny_disk.iterdir()
    assert (rc, one_line_error(capsys)) == (2, f"hil run: error: log {path}: {ENOSPC}")
    log = open_log(path)
    assert not log.complete and not log.damaged and log.metadata["run"]["plan"] == "full_disk"
    assert 0.5 < log.truth()["t"][-1] < 20.0
