"""The SocketCAN tier: nodes as separate processes on a real (virtual) CAN interface.

    python -m pytest -m socketcan                         # a Linux host with vcan0 up
    ../shared/vcan-vm/vcan-vm --fd --vcan vcan0 -- /work/.venv/bin/python -m pytest -m socketcan -q

Every test is marked `socketcan`; the module skips (with the reason) where no vcan interface is
up. What runs here: `hil plant` with `hil ecu` in lockstep; the C firmware (firmware/sbw_ecu) as the
ECU, its frames compared one by one with a candump capture; frames injected with cansend and the
plant's detection of them; the ECU killed mid-run and the plant's safe state and verdict; `hil
doctor` against the firmware; the example OEM contract (dbc/examples/oem_sbw, a CAN FD tick: vcan0
with MTU 72, vcan-vm --fd) with `hil ecu` and `hil run` in two processes. Runs are short and in lockstep: in vcan-vm the CPU is emulated, so
nothing here measures time, and every wait only bounds a hang.

The plant runs its pure-Python kernel here (PlantNode(jit=False); NUMBA_DISABLE_JIT=1 for `hil
plant`): the same numbers as the compiled one (tests/plant_rt/test_plant_physics.py), and no numba compile,
which in vcan-vm takes about a minute per process (its closures miss numba's cache). Nothing on
the bus depends on how fast the plant computes, only on what it sends.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

CHANNEL = os.environ.get("SBW_VCAN", "vcan0")
WAIT_S = 300.0  # upper bound for anything to happen (a guest compiling numba); never asserted


def _no_vcan_reason() -> str | None:
    if not sys.platform.startswith("linux"):
        return "SocketCAN is Linux only"
    if not hasattr(socket, "PF_CAN"):
        return "this Python has no PF_CAN support"
    hint = (f"(ip link add dev {CHANNEL} type vcan && ip link set up {CHANNEL}, or run through "
            f"../shared/vcan-vm/vcan-vm --vcan {CHANNEL} -- python -m pytest -m socketcan)")
    dev = Path("/sys/class/net") / CHANNEL
    if not dev.exists():
        return f"no CAN interface {CHANNEL} on this host {hint}"
    try:
        if not int((dev / "flags").read_text(), 16) & 0x1:  # IFF_UP
            return f"{CHANNEL} is down (ip link set up {CHANNEL})"
    except (OSError, ValueError):
        pass
    try:
        with socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((CHANNEL,))
    except OSError as e:
        return f"cannot open a raw CAN socket on {CHANNEL}: {e} {hint}"
    return None


_reason = _no_vcan_reason()
if _reason:
    pytest.skip(_reason, allow_module_level=True)

pytestmark = [pytest.mark.socketcan, pytest.mark.slow]  # slow: out of the fast loop (-m "not slow") where vcan is up

# after the skip: these need the project (and the firmware build of tests/nodes/test_firmware_host.py)
import can  # noqa: E402

from hil.contract import Codec, FaultFlag, PlantState  # noqa: E402
from hil.driver import run_loop  # noqa: E402
from tests.nodes.test_firmware_host import build_firmware, parse_counters  # noqa: E402

PLANT_IDS = {0x010, 0x100, 0x200, 0x300}  # 0x010: HarnessControl, the run protocol's start/stop the plant node sends
ECU_IDS = {0x101, 0x201}
PROBE = "7FF#5A"  # candump readiness probe, on an ID nobody uses


def _need(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        pytest.skip(f"{tool} not installed (apt-get install can-utils)")
    return path


def _hil(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil.cli", *args]


def _wait(pred, what: str, timeout: float = WAIT_S, procs: tuple = ()) -> None:
    """Poll pred() until true; fail naming `what` if a process in procs died or time ran out."""
    end = time.monotonic() + timeout
    while not pred():
        for p in procs:
            if p.poll() is not None:
                pytest.fail(f"waiting for {what}: {p.args[0]} exited with {p.returncode}:\n{p.read_all()}")
        if time.monotonic() > end:
            pytest.fail(f"gave up waiting for {what} after {timeout:g} s")
        time.sleep(0.05)


class Proc:
    """A child process with stdout/stderr in files (no pipe can fill up and block it)."""

    def __init__(self, args: list[str], tmp: Path, name: str) -> None:
        self.out, self.err = tmp / f"{name}.out", tmp / f"{name}.err"
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "NUMBA_DISABLE_JIT": "1"}
        with open(self.out, "w") as o, open(self.err, "w") as e:
            self.p = subprocess.Popen(args, stdout=o, stderr=e, env=env, cwd=tmp)
        self.args = args

    def poll(self) -> int | None:
        return self.p.poll()

    @property
    def returncode(self) -> int | None:
        return self.p.returncode

    def stdout(self) -> str:
        return self.out.read_text()

    def stderr(self) -> str:
        return self.err.read_text()

    def read_all(self) -> str:
        return f"--- stdout\n{self.stdout()}--- stderr\n{self.stderr()}"

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def wait(self, timeout: float = WAIT_S) -> int:
        return self.p.wait(timeout)


@pytest.fixture
def procs():
    """Processes a test started; whatever still runs at the end is killed (by its own pid)."""
    started: list[Proc] = []
    yield started
    for p in started:
        if p.poll() is None:
            p.p.kill()
            p.p.wait(10)


@pytest.fixture(scope="module")
def firmware(tmp_path_factory) -> Path:
    return build_firmware(tmp_path_factory.mktemp("fw"), shared=False).exe


class Candump:
    """`candump -L CHANNEL` into a file; ready once it has logged a probe frame sent with cansend.
    frames() are the frames after the probe: (id, data bytes), in bus order."""

    LINE = re.compile(r"^\(\d+\.\d+\) (\S+) ([0-9A-Fa-f]{3,8})#(R?)([0-9A-Fa-f]*)")

    def __init__(self, tmp: Path, procs: list) -> None:
        self.cansend = _need("cansend")
        self.proc = Proc([_need("candump"), "-L", CHANNEL], tmp, "candump")
        procs.append(self.proc)
        deadline = time.monotonic() + 60
        while PROBE not in self.proc.stdout():  # the probe may go out before candump listens: repeat
            if self.proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"candump does not log on {CHANNEL}: {self.proc.read_all()}")
            subprocess.run([self.cansend, CHANNEL, PROBE], check=True, timeout=30, capture_output=True)
            time.sleep(0.2)

    def frames(self) -> list[tuple[int, bytes]]:
        lines = self.proc.stdout().splitlines()
        start = max(i for i, line in enumerate(lines) if PROBE in line) + 1  # after the last probe
        out = []
        for line in lines[start:]:
            m = self.LINE.match(line)
            if m and m.group(1) == CHANNEL and not m.group(3):
                out.append((float(line[1:line.index(")")]), int(m.group(2), 16), bytes.fromhex(m.group(4))))
        # On a multi-core host the kernel may hand candump a reply before the frame it answers
        # (per-CPU receive queues), but the timestamps are taken when each frame was sent: sort.
        out.sort(key=lambda x: x[0])
        return [(fid, data) for _, fid, data in out]

    def count(self, fid: int) -> int:
        return sum(1 for f, _ in self.frames() if f == fid)

    def send(self, frame: str) -> None:
        subprocess.run([self.cansend, CHANNEL, frame], check=True, timeout=30, capture_output=True)

    def stop(self) -> list[tuple[int, bytes]]:
        self.proc.signal(signal.SIGINT)
        self.proc.wait(30)
        return self.frames()


def _start_firmware(exe: Path, tmp: Path, procs: list, name: str = "sbw_ecu") -> Proc:
    p = Proc([str(exe), "-i", CHANNEL, "-v"], tmp, name)
    procs.append(p)
    _wait(lambda: f"sbw_ecu: ladrc on {CHANNEL}" in p.stderr(), "sbw_ecu to open its socket", procs=(p,))
    return p


def _stop_firmware(p: Proc, sig: int = signal.SIGTERM) -> dict[str, int]:
    p.signal(sig)
    assert p.wait(30) == 0, p.read_all()  # a clean exit on SIGINT and SIGTERM
    line = next(x for x in p.stdout().splitlines() if x.startswith("sbw_ecu: "))
    return parse_counters(line.removeprefix("sbw_ecu: "))


def _plant_node(contract, bus, **kw):
    from hil.driver import manoeuvre_demand
    from hil.nodes import PlantNode
    from plant_rt.params import PlantParams
    from hil.driver import Manoeuvre

    man = Manoeuvre(v_kmh=30.0, delta_deg=9.0, t_start=0.05, t_steer=0.2, t_hold=0.1, t_return=0.1, t_after=0.1)
    return PlantNode(bus, contract, PlantParams(), pacing="lockstep", seed=3,
                     demand=manoeuvre_demand(man, repeat=True), lockstep_timeout_s=10.0, jit=False, **kw)


def _socketcan_bus():
    from hil.contract import open_bus

    return open_bus("socketcan", CHANNEL)


# ------------------------------------------------------------------------------------ summaries


def plant_summary(text: str) -> dict[str, int | str]:
    """The counters `hil plant` prints (PlantStats.summary() and the state line)."""
    pats = {
        ("periods", "frames_tx", "frames_rx"): r"plant: (\d+) periods, frames tx (\d+) rx (\d+)",
        ("unexpected_ids", "bad_dlc"): r"unexpected id (\d+), bad dlc (\d+)",
        ("wrong_crc", "repeated", "wrong_sequence"): r"wrong crc (\d+), repeated (\d+), wrong sequence (\d+)",
        ("cmd_missed", "stale", "cmd_timeouts", "lockstep_timeouts", "safe_state_entries"):
            r"missed periods (\d+), stale (\d+), timeouts (\d+), lockstep timeouts (\d+); safe state entries (\d+)",
    }
    out: dict[str, int | str] = {}
    for keys, pat in pats.items():
        m = re.search(pat, text)
        assert m, f"no {pat!r} in the plant's summary:\n{text}"
        out.update(zip(keys, map(int, m.groups())))
    m = re.search(r"plant state (\w+) at t = ", text)
    assert m, text
    out["state"] = m.group(1)
    return out


def ecu_summary(text: str) -> dict[str, int]:
    m = re.search(r"ecu: answered (\d+) PlantFast, frames rx (\d+) tx (\d+)", text)
    e = re.search(r"E2E: wrong crc (\d+), repeated (\d+), wrong sequence (\d+)", text)
    assert m and e, f"unexpected hil ecu summary:\n{text}"
    return dict(zip(("answered", "frames_rx", "frames_tx", "wrong_crc", "repeated", "wrong_sequence"),
                    map(int, m.groups() + e.groups())))


def _decode(contract, frames):
    """Each frame decoded by a fresh receiver per message: (id, values, E2E valid)."""
    codec = Codec(contract)
    out = []
    for fid, data in frames:
        name, values, status = codec.decode(fid, data, 0.0)
        out.append((fid, values, name is not None and status.valid))
    return out


def _lockstep_pairs_ok(contract, frames) -> int:
    """Every PlantFast is followed by the ECU's EcuCommand echoing its counter, before the next
    PlantFast. Returns the number of pairs checked."""
    pairs, pending = 0, None
    for fid, data in frames:
        if fid == 0x100:
            assert pending is None, "a PlantFast went unanswered"
            pending = data[1] & 0x0F
        elif fid == 0x101:
            assert pending is not None and data[1] >> 4 == pending, "EcuCommand without its PlantFast"
            pending, pairs = None, pairs + 1
    return pairs


# ------------------------------------------------------------------------------------ tests


def test_hil_plant_and_hil_ecu_in_lockstep(tmp_path, procs, contract):
    """Two processes, one vcan: every PlantFast answered, no E2E error, counts as on the wire."""
    dump = Candump(tmp_path, procs)
    ecu = Proc(_hil("ecu", "--interface", "socketcan", "--channel", CHANNEL, "--controller", "ladrc",
                    "--duration", "0.3"), tmp_path, "ecu")
    procs.append(ecu)
    _wait(lambda: "hil ecu: ladrc on" in ecu.stderr(), "hil ecu to open the bus", procs=(ecu,))
    plant = Proc(_hil("plant", "--interface", "socketcan", "--channel", CHANNEL, "--duration", "0.3",
                      "--lockstep-timeout", "10"), tmp_path, "plant")
    procs.append(plant)
    assert plant.wait() == 0, plant.read_all()
    assert ecu.wait() == 0, ecu.read_all()  # --duration 0.3: it stops after 300 answers
    frames = dump.stop()
    ps, es = plant_summary(plant.stdout()), ecu_summary(ecu.stdout())
    assert ps["periods"] == 300 and ps["state"] == "run"
    assert (ps["cmd_missed"], ps["stale"], ps["lockstep_timeouts"], ps["wrong_crc"], ps["repeated"],
            ps["wrong_sequence"]) == (0,) * 6
    assert es["answered"] == 300 and (es["wrong_crc"], es["repeated"], es["wrong_sequence"]) == (0, 0, 0)
    # counters against the capture: the plant sent what candump saw, the ECU too, and the plant
    # read the ECU's frames up to the answer of its last period (the 301st PlantFast is not awaited)
    plant_frames = [f for f in frames if f[0] in PLANT_IDS]
    ecu_frames = [f for f in frames if f[0] in ECU_IDS]
    last_cmd = max(i for i, f in enumerate(frames) if f[0] == 0x101)
    assert len(plant_frames) == ps["frames_tx"] and sum(1 for f, _ in frames if f == 0x100) == 301
    assert len(ecu_frames) == es["frames_tx"] == ps["frames_rx"]
    # the ECU stopped after its 300th answer: it read every plant frame sent before it
    assert es["frames_rx"] == sum(1 for f, _ in frames[:last_cmd] if f in PLANT_IDS)
    assert _lockstep_pairs_ok(contract, frames[: last_cmd + 1]) == 300
    assert all(ok for _, _, ok in _decode(contract, frames))


def test_firmware_ecu_frames_match_candump_one_by_one(tmp_path, procs, contract, firmware):
    """PlantNode (this process, frame hook) with the C firmware as the ECU: the plant's record of
    what it sent and received equals the candump capture frame by frame."""
    dump = Candump(tmp_path, procs)
    fw = _start_firmware(firmware, tmp_path, procs)
    log: list[tuple[str, int, bytes]] = []
    bus = _socketcan_bus()
    try:
        node = _plant_node(contract, bus, frame_hook=lambda d, m: log.append((d, m.arbitration_id, bytes(m.data))))
        n = 300
        run_loop(node, None, n)
    finally:
        bus.shutdown()
    assert node.fault is None and node.k == n
    _wait(lambda: dump.count(0x101) == n + 1, "the firmware's answer to the last PlantFast", procs=(fw,))
    c = _stop_firmware(fw, signal.SIGTERM)
    frames = dump.stop()
    st = node.stats()
    tx = [(f, d) for way, f, d in log if way == "tx"]
    rx = [(f, d) for way, f, d in log if way == "rx"]
    on_bus_plant = [x for x in frames if x[0] in PLANT_IDS]
    on_bus_ecu = [x for x in frames if x[0] in ECU_IDS]
    assert tx == on_bus_plant and len(tx) == st.frames_tx  # ids and data identical, same order
    assert rx == on_bus_ecu[: len(rx)] and len(rx) == st.frames_rx
    rest = on_bus_ecu[len(rx):]  # after the plant stopped: its last PlantFast's answer (+ EcuStatus)
    assert 1 <= len(rest) <= 2 and rest[0][0] == 0x101 and rest[0][1][1] >> 4 == n & 15
    assert _lockstep_pairs_ok(contract, frames) == n + 1
    assert (st.cmd_missed, st.stale_commands, st.lockstep_timeouts, st.e2e_error_count) == (0, 0, 0, 0)
    # the firmware's own counters agree with the capture, and it saw no error
    assert c["answered"] == n + 1 and c["frames_rx"] == len(on_bus_plant) and c["frames_tx"] == len(on_bus_ecu)
    assert all(v == 0 for k, v in c.items() if k.startswith("e2e_") or k in ("unexpected_ids", "bad_dlc", "tx_errors"))
    status = [v for f, v, ok in _decode(contract, frames) if f == 0x201 and ok]
    assert len(status) == sum(1 for f, _ in on_bus_ecu if f == 0x201) == len(range(5, n + 1, 10))


def test_injected_frames_are_detected(tmp_path, procs, contract, firmware):
    """cansend as a foreign sender: an unknown ID, a wrong DLC on 0x101 and a bad CRC on 0x101,
    into a running lockstep pair. The plant counts each by kind and reports them on the bus
    (unexpected_ids, bad_dlc; PlantStatus.E2eErrorCount for the CRC, FaultFlags.e2e_error); the run
    itself is not disturbed."""
    dump = Candump(tmp_path, procs)
    fw = _start_firmware(firmware, tmp_path, procs)
    bus = _socketcan_bus()
    stop = threading.Event()
    try:
        node = _plant_node(contract, bus)
        runner = threading.Thread(target=run_loop, args=(node, None, sys.maxsize), kwargs={"stop": stop.is_set},
                                  daemon=True)
        runner.start()
        _wait(lambda: dump.count(0x101) >= 20, "the loop to run", procs=(fw,))
        bad = bytearray(Codec(contract).encode("EcuCommand", {"SeqEcho": 3, "CommandMode": 1}, counter=3))
        bad[0] ^= 0xFF
        injected = ["123#DEADBEEF", "101#0011", f"101#{bytes(bad).hex().upper()}"]
        for frame in injected:
            dump.send(frame)

        def reported() -> bool:  # a PlantStatus after the last injected frame, then one more PlantFast
            fr = dump.frames()
            last = max((i for i, (f, d) in enumerate(fr) if f == 0x101 and len(d) == 7 and d == bytes(bad)),
                       default=None)
            if last is None:
                return False
            after = [f for f, _ in fr[last:]]
            return 0x300 in after and 0x100 in after[after.index(0x300):]

        _wait(reported, "a PlantStatus after the injected frames", procs=(fw,))
    finally:
        stop.set()
        runner.join(60)
        bus.shutdown()
    c = _stop_firmware(fw, signal.SIGINT)
    frames = dump.stop()
    st = node.stats()
    assert (st.unexpected_ids, st.bad_dlc, st.e2e["EcuCommand"].wrong_crc) == (1, 1, 1)
    # the loop went on. A command with a bad CRC ends the lockstep wait of the period it arrives in
    # at once (an unusable answer, hil.nodes._plant): if the injection beat the real answer, that
    # period ran without its command and the real one came stale; no timeout either way
    assert st.lockstep_timeouts == 0 and st.cmd_missed == st.stale_commands <= 1
    i = next(i for i, (f, d) in enumerate(frames) if (f, d) == (0x101, bytes(bad)))
    ps = next(v for f, v, ok in _decode(contract, frames[i:]) if f == 0x300 and ok)
    # the bad CRC is the one E2E error (hil.contract.e2e_error_count); the unknown ID and the wrong
    # DLC are frame errors, counted apart
    assert ps["E2eErrorCount"] == 1 and ps["FaultFlags"] & FaultFlag.E2E_ERROR
    # the firmware heard the same: a foreign ID, and two frames on its own ID from someone else
    assert (c["unexpected_ids"], c["own_id_rx"], c["e2e_wrong_crc"]) == (1, 2, 0)


def test_killed_ecu_puts_the_plant_in_safe_state(tmp_path, procs, contract, firmware):
    """`hil plant` with the firmware, SIGKILL to the firmware mid-run: PlantFast reports the safe
    state, then the plant gives up (PlantState fault, FaultFlags on the bus) and exits 1."""
    dump = Candump(tmp_path, procs)
    fw = _start_firmware(firmware, tmp_path, procs)
    plant = Proc(_hil("plant", "--interface", "socketcan", "--channel", CHANNEL, "--repeat",
                      "--lockstep-timeout", "1", "--cmd-timeout", "3", "--abort-after", "4"), tmp_path, "plant")
    procs.append(plant)
    _wait(lambda: dump.count(0x101) >= 150, "the loop to run", procs=(fw, plant))
    fw.p.kill()  # SIGKILL: no goodbye frame, no counters
    assert fw.wait(30) == -signal.SIGKILL
    assert plant.wait() == 1, plant.read_all()
    frames = dump.stop()
    out = plant.stdout()
    assert "stopped: controller silent" in out and "plant state fault" in out
    ps = plant_summary(out)
    assert ps["lockstep_timeouts"] == 4 and ps["safe_state_entries"] == 1 and ps["stale"] == 0
    last_ecu = max(i for i, (f, _) in enumerate(frames) if f in ECU_IDS)
    assert _lockstep_pairs_ok(contract, frames[: last_ecu + 1]) >= 150  # healthy until the kill
    after = _decode(contract, frames[last_ecu + 1:])  # the plant alone
    assert after and all(ok for _, _, ok in after)
    fast_states = [v["PlantFast_State"] for f, v, _ in after if f == 0x100]
    assert PlantState.SAFE_STATE in fast_states  # safe within cmd_timeout periods, on the 1 ms frame
    assert [v["PlantState"] for f, v, _ in after if f == 0x200][-1] == PlantState.FAULT
    flags = 0
    for f, v, _ in after:
        if f == 0x300:
            flags |= v["FaultFlags"]
    need = FaultFlag.CMD_TIMEOUT | FaultFlag.SAFE_STATE | FaultFlag.LOCKSTEP_TIMEOUT
    assert flags & need == need
    # the abort's last word, PlantSlow and PlantStatus, then the run protocol's reset
    assert [f for f, _, _ in after[-3:]] == [0x200, 0x300, 0x010] and after[-1][1]["RunControl"] == 3


def _doctor(*args: str) -> tuple[int, str]:
    """`hil doctor` in this process, its report in a string. Not capsys: in vcan-vm any output
    that reaches pytest's capture breaks it (its temp files live on 9p, where an unlinked file
    cannot be truncated), so nothing in this module prints."""
    from hil.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["doctor", *args])
    return rc, buf.getvalue()


def test_doctor_measures_the_round_trip_to_the_firmware(tmp_path, procs, firmware):
    from hil.cli._doctor import N_PROBES

    fw = _start_firmware(firmware, tmp_path, procs)
    rc, out = _doctor("--interface", "socketcan", "--channel", CHANNEL, "--seconds", "0.3", "--probe-timeout", "10")
    (tmp_path / "doctor.out").write_text(out)
    c = _stop_firmware(fw)
    assert rc in (0, 1), out  # the verdict is this machine's timing: kept in doctor.out, not asserted
    assert "bus       ok:" in out and f"over {N_PROBES}/{N_PROBES} probes" in out, out
    assert c["answered"] == N_PROBES and all(v == 0 for k, v in c.items() if k.startswith("e2e_"))


def test_doctor_names_a_missing_channel():
    rc, out = _doctor("--interface", "socketcan", "--channel", "sbwnone9", "--seconds", "0.05")
    assert rc == 1
    assert "bus       FAILED: cannot open CAN bus interface=socketcan channel=sbwnone9: no such device sbwnone9" in out


# ------------------------------------------------------------------------------ hil run on SocketCAN

ROOT = Path(__file__).resolve().parents[2]
MAIN_PLAN = ROOT / "test_plans" / "return_to_center.yaml"


def _run_json(tmp: Path, procs: list, *args: str, log_dir: Path | None = None) -> dict:
    import json

    log = ["--log-dir", str(log_dir)] if log_dir is not None else ["--no-log"]
    run = Proc(_hil("run", *args, "--interface", "socketcan", "--channel", CHANNEL, *log, "--json"),
               tmp, "hil-run")
    procs.append(run)
    rc = run.wait()
    lines = [line for line in run.stdout().splitlines() if line.startswith("{")]
    assert rc == 0 and len(lines) == 1, run.read_all()
    return json.loads(lines[0])


def test_hil_run_main_plan_over_socketcan(tmp_path, procs):
    """The README's main job with --interface socketcan: plant and the Python LADRC as two
    SocketCAN sockets on vcan0 (the kernel loops each node's frames to the other); a candump
    capture of the run equals the frames in the MCAP log, message by message and in order."""
    from hil.logs import open_log

    dump = Candump(tmp_path, procs)
    out = _run_json(tmp_path, procs, str(MAIN_PLAN), log_dir=tmp_path / "logs")
    wire = dump.stop()
    assert out["verdict"] == "pass" and out["controller"] == "ladrc", out
    assert out["metrics"]["u_dc_max"] < 13.6 and out["metrics"]["E_R"] == 0.0
    assert out["metrics"]["e2e_errors"] == 0
    logged = open_log(out["log"]).frames()
    # the plant's log holds what it sent and what it received: every frame on the wire once
    assert len(logged) == out["metrics"]["frames_tx"] + out["metrics"]["frames_rx"] == len(wire)
    for fid in PLANT_IDS | ECU_IDS:
        on_wire = [data for f, data in wire if f == fid]
        in_log = [bytes(r["data"][: r["dlc"]]) for r in logged if r["id"] == fid]
        assert on_wire == in_log, hex(fid)


def test_hil_run_external_firmware_meets_the_main_plan(tmp_path, procs, firmware):
    """`controller: external` against the C firmware: the same return-to-center assertions as the
    Python LADRC (their traces agree bit for bit: tests/nodes/test_firmware_host.py)."""
    plan = tmp_path / "return_to_center_external.yaml"
    text = MAIN_PLAN.read_text().replace("name: return_to_center", "name: return_to_center_external")
    plan.write_text(text.replace("controllers: ladrc", "controllers: external"))
    _start_firmware(firmware, tmp_path, procs)
    out = _run_json(tmp_path, procs, str(plan))
    assert out["verdict"] == "pass" and out["controller"] == "external", out
    assert out["metrics"]["u_dc_max"] < 13.6 and out["metrics"]["E_R"] == 0.0


OEM_MAP = ROOT / "dbc" / "examples" / "oem_sbw" / "map.yaml"


def test_oem_contract_hil_ecu_serves_hil_run_across_processes(tmp_path, procs):
    """The example OEM matrix (dbc/examples/oem_sbw: a 16-byte CAN FD tick with E2E P05, a
    Motorola command with P01 echoing the tick's counter, a multiplexed Motorola status, a 29-bit
    ID) across processes: `hil ecu --map` in one, `hil run --controller external --map` in
    another, on vcan0 opened for CAN FD; the main plan passes and neither side saw an E2E error."""
    mtu = int((Path("/sys/class/net") / CHANNEL / "mtu").read_text())
    if mtu < 72:
        pytest.skip(f"{CHANNEL} is not CAN FD (mtu {mtu}): ip link set {CHANNEL} mtu 72, or vcan-vm --fd")
    ecu = Proc(_hil("ecu", "--interface", "socketcan", "--channel", CHANNEL, "--map", str(OEM_MAP)),
               tmp_path, "ecu")
    procs.append(ecu)
    _wait(lambda: "hil ecu: ladrc on" in ecu.stderr(), "hil ecu to open the bus", procs=(ecu,))
    out = _run_json(tmp_path, procs, str(MAIN_PLAN), "--controller", "external", "--map", str(OEM_MAP))
    assert out["verdict"] == "pass" and out["controller"] == "external", out
    m = out["metrics"]
    assert m["u_dc_max"] < 13.6 and m["E_R"] == 0.0 and m["e2e_errors"] == 0, m
    ecu.signal(signal.SIGINT)
    assert ecu.wait(60) == 130, ecu.read_all()
    es = ecu_summary(ecu.stdout())
    # ticks 0..4000: the plant awaits the answers to 0..3999; the last one's may still be in flight
    assert 4000 <= es["answered"] <= 4001 and (es["wrong_crc"], es["repeated"], es["wrong_sequence"]) == (0, 0, 0), es
