"""Ctrl-C as a flag: never lost, a second one forces, handlers restored."""

import os
import signal
import threading

import pytest

from hil.cli._interrupt import stop_on_signals


def test_sigint_and_sigterm_set_the_flag_instead_of_raising():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with stop_on_signals() as stop:
        assert not stop.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(2.0)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    with stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.wait(2.0)


def test_a_second_sigint_raises_keyboardinterrupt():
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with stop_on_signals() as stop:
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(2.0)
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes of the main thread
                threading.Event().wait(0.001)
    assert signal.getsignal(signal.SIGINT) is before


def test_outside_the_main_thread_it_is_a_plain_event():
    seen = {}

    def worker():
        with stop_on_signals() as stop:
            seen["handler"] = signal.getsignal(signal.SIGINT)
            seen["set"] = stop.is_set()

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == {"handler": signal.getsignal(signal.SIGINT), "set": False}


@pytest.mark.slow
def test_hil_plant_ends_on_sigterm_with_its_ledger_and_status_130():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "plant", "--interface", "virtual",
                             "--channel", f"sigterm-{os.getpid()}", "--pacing", "realtime", "--repeat",
                             "--abort-after", "1000000"],
                            cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        banner = proc.stderr.readline()  # printed once the signal handlers are in place
        assert banner.startswith("hil plant:"), banner
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "energy ledger of the run" in out and "Traceback" not in err


def _catches_sigterm(pid: int) -> bool:
    """The process has a handler for SIGTERM (its SigCgt mask in /proc)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    except OSError:
        return False
    return False


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.0, 0.3, 1.0])
def test_sigterm_while_hil_run_starts_exits_130_not_killed(delay):
    """However early the SIGTERM comes once hil's handler is in (it is the first thing main does,
    before the commands are imported, the plan is read or numba loads), the exit status is 130."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "test_plans/return_to_center.yaml", "--no-log"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        while not _catches_sigterm(proc.pid) and proc.poll() is None:
            time.sleep(0.001)
        time.sleep(delay)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
