"""The C ECU stand-in (firmware/) on the host, without SocketCAN.

The firmware's core (E2E, DBC tables, LADRC, node logic) is compiled into a shared library by
firmware/Makefile (make, with $CC or cc, into a temp dir; `make -C firmware test` runs this file) and
driven with ctypes: its CRC against cantools and hil.contract._e2e, its tables against
the DBC, its pack/unpack against hil.contract._dbc.Codec, its node against hil.nodes._ecu.EcuNode on one frame
stream, and the closed loop against plant_rt's PlantNode in lockstep over the real frame bytes on a
python-can virtual bus, compared with the Python LADRC on the same return-to-center manoeuvre.

Agreement criterion (docs/bench.md, firmware/README.md): over the whole manoeuvre, the true u_dc
of the two runs differs by at most U_TOL = 0.03 V (three BusVoltage LSB, below the +-0.05 V sensor
accuracy) and the peaks by at most PEAK_TOL = 0.02 V. A faithful port in IEEE double with the
same operation order gives 0 on x86-64; the margin is for another libm or FMA contraction. A
20 % error in the observer bandwidth already exceeds it (test_comparison_catches_a_mistuned_port).
"""

from __future__ import annotations

import ctypes
import functools
import math
import os
import random
import shutil
import subprocess
import threading
from dataclasses import dataclass, fields
from pathlib import Path

import can
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from hil.controllers import make_controller
from hil.controllers.base import Nominal
from hil.controllers.ladrc import LadrcParams
from hil.contract import Codec, load_contract
from hil.contract import protect
from hil.nodes import EcuNode
from hil.driver import Observer, manoeuvre_demand, run_loop, virtual_bus_factory
from plant_rt import model as M
from hil.nodes import PlantNode
from plant_rt.params import PlantParams
from hil.driver import Manoeuvre

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"  # built by its Makefile, with its flags
SCENARIO = Manoeuvre(v_kmh=30.0, delta_deg=9.0, t_return=0.35, t_after=0.6)  # as test_controllers_closed_loop
U_TOL = 0.03  # V, max |u_dc(C) - u_dc(Python)| over the run
PEAK_TOL = 0.02  # V, |peak(C) - peak(Python)|
U_BR = PlantParams().bus.U_br  # 13.6 V: the chopper


# ------------------------------------------------------------------------------------ build


def compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


@dataclass(frozen=True)
class Build:
    exe: Path
    lib: Path
    warnings: str  # make's stderr (the compiler's warnings, make's own)


def build_firmware(out: Path, shared: bool = True) -> Build:
    """`make -C firmware BUILD=out CC=...`: the SocketCAN executable (target ecu) and the host-test
    shared library (target lib), with the Makefile's flags, into `out`, never the repo."""
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler (cc/gcc) on PATH: cannot build firmware/")
    make = shutil.which("make")
    if make is None:
        pytest.skip("no make on PATH: cannot build firmware/ (firmware/Makefile)")
    out.mkdir(parents=True, exist_ok=True)
    cmd = [make, "-C", str(FIRMWARE_DIR), f"BUILD={out}", f"CC={cc}", "all" if shared else "ecu"]
    # not the options of a make that runs these tests (make -C firmware test): the build is the same
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout}{r.stderr}"
    return Build(out / "sbw_ecu", out / "libsbw_ecu.so", r.stderr)


class Frame(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint32), ("dlc", ctypes.c_uint8), ("data", ctypes.c_uint8 * 8)]


class CSignal(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("start", ctypes.c_uint8), ("length", ctypes.c_uint8),
                ("is_signed", ctypes.c_uint8), ("scale", ctypes.c_double), ("minimum", ctypes.c_double),
                ("maximum", ctypes.c_double)]


class CMessage(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("id", ctypes.c_uint32), ("dlc", ctypes.c_uint8),
                ("n_signals", ctypes.c_uint8), ("cycle_ms", ctypes.c_uint16), ("offset_ms", ctypes.c_uint16),
                ("data_id_list", ctypes.c_uint8 * 16), ("signals", ctypes.POINTER(CSignal))]


def load_library(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    vp, u8p = ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8)
    sig = {
        "sbw_crc8h2f_update": (ctypes.c_uint8, [ctypes.c_uint8, ctypes.c_char_p, ctypes.c_size_t]),
        "sbw_e2e_p02_crc": (ctypes.c_uint8, [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint8]),
        "sbw_e2e_p02_protect": (None, [u8p, ctypes.c_size_t, ctypes.c_char_p, ctypes.c_uint]),
        "sbw_dbc_count": (ctypes.c_int, []),
        "sbw_dbc_message": (ctypes.POINTER(CMessage), [ctypes.c_int]),
        "sbw_pack": (None, [ctypes.c_int, ctypes.POINTER(ctypes.c_double), ctypes.c_uint, u8p]),
        "sbw_unpack": (None, [ctypes.c_int, ctypes.c_char_p, ctypes.POINTER(ctypes.c_double)]),
        "sbw_node_create": (vp, [ctypes.c_int, ctypes.c_uint]),
        "sbw_node_destroy": (None, [vp]),
        "sbw_node_set_param": (ctypes.c_int, [vp, ctypes.c_char_p, ctypes.c_double]),
        "sbw_node_rx": (ctypes.c_int, [vp, ctypes.c_uint32, ctypes.c_uint, ctypes.c_char_p, ctypes.c_uint,
                                       ctypes.POINTER(Frame)]),
        "sbw_node_tx_done": (None, [vp, ctypes.c_int]),
        "sbw_node_format": (ctypes.c_int, [vp, ctypes.c_char_p, ctypes.c_size_t]),
        "sbw_node_observer": (None, [vp, ctypes.POINTER(ctypes.c_double)]),
        "sbw_node_param": (ctypes.c_double, [vp, ctypes.c_int]),
        "sbw_node_nominal": (ctypes.c_double, [vp, ctypes.c_int]),
        "sbw_param_count": (ctypes.c_int, []),
        "sbw_param_name": (ctypes.c_char_p, [ctypes.c_int]),
        "sbw_nominal_count": (ctypes.c_int, []),
        "sbw_nominal_name": (ctypes.c_char_p, [ctypes.c_int]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


def parse_counters(line: str) -> dict[str, int]:
    """'k=v k=v ...' as printed by sbw_ecu (and sbw_node_format) -> {k: int}."""
    return {k: int(v, 0) for k, v in (item.split("=", 1) for item in line.split())}


class CEcu:
    """The C node on a python-can bus, with hil.nodes._ecu.EcuNode's poll()/handle() contract, so the
    in-process lockstep driver runs it exactly as it runs the Python ECU."""

    def __init__(self, lib: ctypes.CDLL, bus: can.BusABC | None = None, delay: int = 1,
                 max_delta_counter: int = 1, **params: float) -> None:
        self.lib, self.bus = lib, bus
        self.node = lib.sbw_node_create(delay, max_delta_counter)
        assert self.node, "sbw_node_create rejected its arguments"
        for k, v in params.items():
            assert lib.sbw_node_set_param(self.node, k.encode(), float(v)) == 0, f"parameter {k}={v}"
        self._out = (Frame * 2)()
        self.sent: list[tuple[int, int, bytes]] = []  # (ECU tick, id, data) of every frame out
        self.ticks = 0

    def __del__(self) -> None:
        if getattr(self, "node", None):
            self.lib.sbw_node_destroy(self.node)

    def feed(self, fid: int, data: bytes, flags: int = 0) -> list[tuple[int, bytes]]:
        n = self.lib.sbw_node_rx(self.node, fid, flags, bytes(data), len(data), self._out)
        out = [(f.id, bytes(f.data[: f.dlc])) for f in self._out[:n]]
        for fid_out, data_out in out:
            self.sent.append((self.ticks, fid_out, data_out))
            ok = True
            if self.bus is not None:
                try:
                    self.bus.send(can.Message(arbitration_id=fid_out, is_extended_id=False, data=data_out))
                except can.CanError:
                    ok = False
            self.lib.sbw_node_tx_done(self.node, int(ok))
        if any(f == 0x101 for f, _ in out):
            self.ticks += 1
        return out

    def handle(self, msg: can.Message) -> bool:
        flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0) | (4 if msg.is_error_frame else 0)
        return any(f == 0x101 for f, _ in self.feed(msg.arbitration_id, bytes(msg.data), flags))

    def poll(self, timeout: float = 0.0) -> int:
        assert self.bus is not None
        msg = self.bus.recv(timeout)
        n = 0
        while msg is not None:
            n += 1
            if self.handle(msg):
                break
            msg = self.bus.recv(0.0)
        return n

    def counters(self) -> dict[str, int]:
        buf = ctypes.create_string_buffer(1024)
        self.lib.sbw_node_format(self.node, buf, len(buf))
        return parse_counters(buf.value.decode())

    def observer(self) -> list[float]:
        out = (ctypes.c_double * 8)()
        self.lib.sbw_node_observer(self.node, out)
        return list(out)


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> Build:
    return build_firmware(tmp_path_factory.mktemp("firmware"))


@pytest.fixture(scope="module")
def lib(build) -> ctypes.CDLL:
    return load_library(build.lib)


# ------------------------------------------------------------------------------------ build, tables


def test_firmware_builds_without_warnings(build):
    assert build.exe.is_file() and build.lib.is_file()
    assert "warning" not in build.warnings, build.warnings


def test_contract_tables_match_the_dbc(lib, contract):
    """Every ID, DLC, cycle, offset, DataIDList and signal of the C tables equals the DBC's."""
    c_msgs = [lib.sbw_dbc_message(i).contents for i in range(lib.sbw_dbc_count())]
    assert sorted(m.name.decode() for m in c_msgs) == sorted(m.name for m in contract.messages)
    for cm in c_msgs:
        spec = contract.message(cm.name.decode())
        assert (cm.id, cm.dlc, cm.cycle_ms, cm.offset_ms) == (spec.frame_id, spec.dlc, spec.cycle_ms, spec.offset_ms)
        assert bytes(cm.data_id_list) == spec.data_id_list
        payload = [s for s in spec.signals if s.name not in spec.owned]
        assert cm.n_signals == len(payload)
        for i, s in enumerate(payload):
            c = cm.signals[i]
            assert c.name.decode() == s.name
            assert (c.start, c.length, bool(c.is_signed)) == (s.start, s.length, s.signed), s.name
            assert (c.scale, c.minimum, c.maximum) == (s.scale, s.minimum, s.maximum), s.name
            assert s.offset == 0, "the C tables assume offset 0"


def test_controller_parameters_match_the_python_defaults(lib):
    """C defaults = LadrcParams() and Nominal.from_plant(PlantParams()), name by name."""
    node = CEcu(lib)
    c_params = {lib.sbw_param_name(i).decode(): lib.sbw_node_param(node.node, i) for i in range(lib.sbw_param_count())}
    py = {f.name: getattr(LadrcParams(), f.name) for f in fields(LadrcParams)}
    assert set(c_params) == set(py) - {"u_dc_ref"}  # None in Python: the nominal value, compared below
    for k, v in c_params.items():
        assert v == py[k], k
    nom = Nominal.from_plant(PlantParams())
    c_nom = {lib.sbw_nominal_name(i).decode(): lib.sbw_node_nominal(node.node, i) for i in range(lib.sbw_nominal_count())}
    assert set(c_nom) == {f.name for f in fields(Nominal)}
    for k, v in c_nom.items():
        assert v == getattr(nom, k), k  # exact: same expressions, same doubles
    assert lib.sbw_node_set_param(node.node, b"omega_o", 1300.0) == -1  # omega_o >= omega_s/5 rejected
    assert lib.sbw_node_set_param(node.node, b"no_such", 1.0) == -1


# ------------------------------------------------------------------------------------ E2E


def test_crc8h2f_known_answers(lib):
    """AUTOSAR SWS CRC Library check values for CRC-8H2F (start 0xFF, xor 0xFF)."""
    vectors = {"00000000": 0x12, "F20183": 0xC2, "0FAA0055": 0xC6, "00FF5511": 0x77,
               "332255AABBCCDDEEFF": 0x11, "926B55": 0x33, "FFFFFFFF": 0x6C, b"123456789".hex(): 0xDF}
    for hexdata, crc in vectors.items():
        data = bytes.fromhex(hexdata)
        assert lib.sbw_crc8h2f_update(0xFF, data, len(data)) ^ 0xFF == crc, hexdata


def test_profile2_crc_matches_cantools_and_hil_e2e(lib, contract):
    rng = random.Random(7)
    for spec in contract.messages:
        ids = spec.data_id_list
        for dlc in range(2, 9):
            for counter in range(16):
                raw = bytes(rng.randrange(256) for _ in range(dlc))
                py = bytearray(raw)
                protect(py, ids, counter)  # hil.contract._e2e (autosar-e2e C extension)
                c = (ctypes.c_uint8 * dlc)(*raw)
                lib.sbw_e2e_p02_protect(c, dlc, ids, counter)
                assert bytes(c) == bytes(py), (spec.name, dlc, counter)
                assert lib.sbw_e2e_p02_crc(bytes(py), dlc, ids[counter]) == compute_profile2_crc(bytes(py), ids[counter])


def _random_value(rng: random.Random, s) -> float:
    pick = rng.random()
    if pick < 0.08:
        return float("nan")
    if pick < 0.2:  # beyond the range: clamped
        return s.maximum + rng.uniform(0, 100) if rng.random() < 0.5 else s.minimum - rng.uniform(0, 100)
    if pick < 0.35:  # exact half LSB: round half to even in both
        return (rng.randint(int(s.minimum / s.scale), int(s.maximum / s.scale) - 1) + 0.5) * s.scale
    return rng.uniform(s.minimum, s.maximum)


def test_pack_matches_codec_encode(lib, contract):
    rng = random.Random(11)
    for idx in range(lib.sbw_dbc_count()):
        cm = lib.sbw_dbc_message(idx).contents
        name = cm.name.decode()
        codec = Codec(contract)
        names = [cm.signals[i].name.decode() for i in range(cm.n_signals)]
        specs = {s.name: s for s in contract.message(name).signals}
        for trial in range(400):
            values = [_random_value(rng, specs[n]) for n in names]
            counter = trial % 16
            out = (ctypes.c_uint8 * cm.dlc)()
            lib.sbw_pack(idx, (ctypes.c_double * len(values))(*values), counter, out)
            expected = codec.encode(name, dict(zip(names, values)), counter=counter)
            assert bytes(out) == expected, (name, values)


def test_unpack_matches_codec_decode(lib, contract):
    rng = random.Random(12)
    codec = Codec(contract)
    for idx in range(lib.sbw_dbc_count()):
        cm = lib.sbw_dbc_message(idx).contents
        mc = codec.messages[cm.name.decode()]
        names = [cm.signals[i].name.decode() for i in range(cm.n_signals)]
        for _ in range(400):
            data = bytes(rng.randrange(256) for _ in range(cm.dlc))  # any raw pattern, out-of-range enums too
            out = (ctypes.c_double * 8)()
            lib.sbw_unpack(idx, data, out)
            py = mc.decode_values(data)
            assert [out[i] for i in range(len(names))] == [float(py[n]) for n in names], (cm.name, data.hex())


# ------------------------------------------------------------------------------------ node vs EcuNode


class _SinkBus:
    """Enough of a python-can bus for EcuNode.handle(): keeps what it sends."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((msg.arbitration_id, bytes(msg.data)))


def _frame_stream(contract, n_ticks: int, seed: int) -> list[tuple[int, bytes, int]]:
    """A plant's frame stream with faults: (id, data, flags). Counters skip, repeat and jump,
    CRCs break, DLCs are wrong, foreign and own IDs appear, PlantSlow pauses (timeout)."""
    rng = random.Random(seed)
    tx = Codec(contract)
    out: list[tuple[int, bytes, int]] = []
    fast = tx.messages["PlantFast"]
    c_fast = 0
    for k in range(n_ticks):
        if k % 10 == 0 and not 200 <= k < 260:  # PlantSlow pauses: NONEWDATA, then INITIAL
            out.append((0x200, tx.encode("PlantSlow", {"PlantState": 1, "SteerAngle": rng.uniform(-9, 9),
                                                       "SteerAngleCmd": rng.uniform(-9, 9), "VehicleSpeed": 30.0,
                                                       "BrakeDuty": 0.0, "DriverHandsOff": int(k % 800 >= 500)}), 0))
        if k % 100 == 2:
            out.append((0x300, tx.encode("PlantStatus", {"FaultFlags": rng.choice([0, 0, 0x10, 0x21])}), 0))
        u = 12.0 + rng.uniform(-0.3, 0.6)
        values = {"PlantFast_State": rng.choice([1] * 9 + [2]), "BusVoltage": u, "CurrentQ": rng.uniform(-5, 5),
                  "CurrentD": rng.uniform(-1, 1), "MotorSpeed": rng.uniform(-40, 40)}
        event = rng.random()
        if event < 0.03:
            c_fast = (c_fast + rng.randint(2, 3)) & 15  # lost frames: OKSOMELOST with max delta 3
        elif event < 0.05:
            c_fast = (c_fast + rng.randint(5, 12)) & 15  # WRONGSEQUENCE
        elif event < 0.07:
            c_fast = (c_fast - 1) & 15  # REPEATED
        data = fast.encode(values, counter=c_fast)
        c_fast = (c_fast + 1) & 15
        if rng.random() < 0.03:
            data = bytes([data[0] ^ 0x40]) + data[1:]  # WRONGCRC
        out.append((0x100, data, 0))
        extra = rng.random()
        if extra < 0.02:
            out.append((0x7A5, b"\x01\x02", 0))  # foreign ID
        elif extra < 0.03:
            out.append((0x100, data[:5], 0))  # wrong DLC
        elif extra < 0.04:
            out.append((0x101, bytes(7), 0))  # our own ID from somebody else
        elif extra < 0.045:
            out.append((0x100, bytes(8), 2))  # remote frame
    return out


@pytest.mark.parametrize("max_delta", [1, 3])
def test_node_matches_ecu_node_on_a_faulty_stream(lib, contract, max_delta):
    """Same frames into the C node and hil.nodes._ecu.EcuNode: same answers, same counters by kind."""
    stream = _frame_stream(contract, 1500, seed=max_delta)
    c = CEcu(lib, max_delta_counter=max_delta)
    sink = _SinkBus()
    py = EcuNode(sink, contract, make_controller("ladrc"), max_delta_counter=max_delta)
    c_out: list[tuple[int, bytes]] = []
    for fid, data, flags in stream:
        c_out += c.feed(fid, data, flags)
        py.handle(can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                              is_remote_frame=bool(flags & 2), dlc=len(data)))
    st, cc = py.stats(), c.counters()
    e = st.e2e_errors()
    assert cc["answered"] == st.answered > 1000
    for key in ("frames_rx", "own_id_rx", "unexpected_ids", "bad_dlc", "remote_frames", "plant_safe_state_frames"):
        assert cc[key] == getattr(st, key), key
    for key in ("wrong_crc", "repeated", "wrong_sequence", "ok_some_lost", "lost", "timeouts"):
        assert cc["e2e_" + key] == e[key], key
    assert e["wrong_crc"] > 10 and e["repeated"] > 5 and e["wrong_sequence"] > 5 and e["timeouts"] >= 1
    assert cc["plant_fault_flags"] == st.plant_fault_flags == 0x31
    # EcuStatus is phased differently on purpose: EcuNode counts answers since its start, the
    # firmware re-phases on every valid PlantSlow (firmware/README.md); in a clean lockstep run
    # both send it in ticks 5, 15, ... (test_closed_loop_lockstep_protocol_and_e2e_both_ways)
    c_cmd = [d for f, d in c_out if f == 0x101]
    py_cmd = [d for f, d in sink.sent if f == 0x101]
    assert len(c_cmd) == len(py_cmd) == st.answered
    dec_c, dec_py = Codec(contract), Codec(contract)
    for a, b in zip(c_cmd, py_cmd):
        fid = 0x101
        _, va, sa = dec_c.decode(fid, a, 0.0)
        _, vb, _ = dec_py.decode(fid, b, 0.0)
        assert sa.valid  # the C frames pass hil's E2E check
        assert (va["SeqEcho"], va["CommandMode"]) == (vb["SeqEcho"], vb["CommandMode"])
        for k in ("VoltageDRef", "VoltageQRef"):
            assert abs(va[k] - vb[k]) <= 0.0101, k  # at most one command LSB apart


def test_implausible_measurement_latches_gates_off(lib, contract):
    tx = Codec(contract)
    c = CEcu(lib)
    dec = Codec(contract)
    modes = []
    for u in (12.0, 25.0, 12.0, 12.0):
        for fid, data in c.feed(0x100, tx.encode("PlantFast", {"PlantFast_State": 1, "BusVoltage": u})):
            if fid == 0x101:
                modes.append(dec.decode(fid, data, 0.0)[1]["CommandMode"])
    assert modes == [1, 0, 0, 0]  # as ReferenceEcu: a fault latches until reset
    assert c.observer()[4] == 4  # ControllerState fault


# ------------------------------------------------------------------------------------ closed loop


@dataclass
class LoopRun:
    u_dc: np.ndarray  # true bus voltage after each tick
    u_dc_max: np.ndarray  # per-period maximum of the truth
    plant: object  # PlantStats
    ecu: object  # CEcu or EcuNode
    rx: list  # (plant tick, id, data) of every frame the plant received

    @property
    def peak(self) -> float:
        return float(self.u_dc_max.max())


def closed_loop(make_ecu, man: Manoeuvre = SCENARIO, seed: int = 1) -> LoopRun:
    """PlantNode and an ECU on two instances of a private virtual channel, in-process lockstep,
    through the harness's run loop (hil.driver.run_loop), recording the true u_dc per tick."""
    contract = load_contract()
    factory = virtual_bus_factory()
    plant_bus, ecu_bus = factory(), factory()
    n = round(man.duration / 1e-3)

    class Record(Observer):
        def __init__(self):
            self.u, self.u_max, self.rx = np.zeros(n), np.zeros(n), []

        def on_start(self, node, ecu=None):
            self.node = node

        def after_period(self, node):
            self.u[node.k - 1], self.u_max[node.k - 1] = node.plant.u_dc, node.plant.aux[M.A_UDC_MAX]

        def on_frame(self, direction, msg):
            if direction == "rx":
                self.rx.append((self.node.k, msg.arbitration_id, bytes(msg.data)))

    rec = Record()
    try:
        node = PlantNode(plant_bus, contract, PlantParams(), pacing="lockstep", seed=seed,
                         demand=manoeuvre_demand(man), frame_hook=rec.on_frame)
        ecu = make_ecu(ecu_bus, contract)
        run_loop(node, ecu, n, [rec])
    finally:
        plant_bus.shutdown()
        ecu_bus.shutdown()
    assert node.k == n and node.fault is None
    return LoopRun(rec.u, rec.u_max, node.stats(), ecu, rec.rx)


@functools.lru_cache(maxsize=None)
def python_run(controller: str = "ladrc") -> LoopRun:
    return closed_loop(lambda bus, c: EcuNode(bus, c, make_controller(controller, PlantParams())))


@pytest.fixture(scope="module")
def c_run(lib) -> LoopRun:
    return closed_loop(lambda bus, c: CEcu(lib, bus))


def test_closed_loop_u_dc_agrees_with_the_python_ladrc(c_run):
    py = python_run()
    diff = float(np.abs(c_run.u_dc - py.u_dc).max())
    print(f"\nC vs Python LADRC, {SCENARIO}: max |u_dc diff| {diff:.4f} V, peaks C {c_run.peak:.3f} V "
          f"Python {py.peak:.3f} V, identical ticks {np.mean(c_run.u_dc == py.u_dc):.1%}")
    assert diff <= U_TOL
    assert abs(c_run.peak - py.peak) <= PEAK_TOL
    assert c_run.peak < U_BR and py.peak < U_BR  # the C stand-in keeps the bus below the chopper


def test_scenario_needs_the_bus_law():
    """Without a bus law (steering loop alone) the same run crosses 13.6 V: the bound above bites."""
    assert python_run("dissipation").peak > U_BR


def test_comparison_catches_a_mistuned_port(lib):
    """The tolerance is tight enough to see a 20 % observer-bandwidth error (omega_o 400 for 500)."""
    bad = closed_loop(lambda bus, c: CEcu(lib, bus, omega_o=400.0))
    assert float(np.abs(bad.u_dc - python_run().u_dc).max()) > U_TOL


def test_closed_loop_lockstep_protocol_and_e2e_both_ways(c_run, contract):
    """One EcuCommand per PlantFast with SeqEcho = its counter, EcuStatus at offset 5 of every 10,
    and no E2E or frame error on either side."""
    st, cc = c_run.plant, c_run.ecu.counters()
    n = st.periods
    assert (st.cmd_missed, st.stale_commands, st.lockstep_timeouts, st.unexpected_ids, st.bad_dlc) == (0, 0, 0, 0, 0)
    assert st.e2e_error_count == 0 and sum(st.e2e_errors().values()) == 0
    assert st.e2e["EcuCommand"].ok + st.e2e["EcuCommand"].initial == n  # PlantFast 0 .. n-1 answered
    assert cc["answered"] == n and cc["frames_tx"] == len(c_run.ecu.sent)
    assert all(cc[k] == 0 for k in cc if k.startswith("e2e_") or k in ("unexpected_ids", "bad_dlc", "tx_errors"))
    cmds = [(k, d) for k, fid, d in c_run.ecu.sent if fid == 0x101]
    assert [d[1] >> 4 for _, d in cmds] == [k & 15 for k in range(n)]  # SeqEcho = PlantFast counter
    assert [k for k, fid, _ in c_run.ecu.sent if fid == 0x201] == list(range(5, n, 10))
    status = [d for _, fid, d in c_run.rx if fid == 0x201]
    dec = Codec(contract)
    vals = [dec.decode(0x201, d, 0.0)[1] for d in status]
    assert {v["ControllerType"] for v in vals} == {0}  # ladrc
    assert {v["ControllerState"] for v in vals} >= {1, 2}  # run, and regeneration seen in the return
    assert all(abs(v["LesoBusVoltage"] - 12.2) < 1.5 for v in vals)


def test_c_frames_are_bit_for_bit_the_python_ecus(c_run):
    """Not a requirement (the criterion is the u_dc tolerance), but on a platform where it holds
    it proves the port exact; reported, and asserted to be at least mostly true."""
    py = python_run()
    c_frames = [(fid, d) for _, fid, d in c_run.rx]
    py_frames = [(fid, d) for _, fid, d in py.rx]
    same = sum(a == b for a, b in zip(c_frames, py_frames)) / max(len(py_frames), 1)
    print(f"\nplant-received frames identical C vs Python: {same:.2%} of {len(py_frames)}")
    assert len(c_frames) == len(py_frames)
    assert same > 0.9


# ------------------------------------------------------------------------------------ the executable


def test_executable_refuses_bad_arguments_and_a_missing_bus(build):
    r = subprocess.run([str(build.exe)], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2 and "usage: sbw_ecu -i IFACE" in r.stderr
    for bad in (["-i", "vcan0", "-d", "-1"], ["-i", "vcan0", "-p", "omega_x=1"], ["-i", "vcan0", "-m", "0"]):
        r = subprocess.run([str(build.exe), *bad], capture_output=True, text=True, timeout=10)
        assert r.returncode == 2 and r.stderr.startswith("sbw_ecu: "), (bad, r.stderr)
    # no SocketCAN in this kernel, or no such interface: exit 2 and a line that says which
    r = subprocess.run([str(build.exe), "-i", "sbwnosuch0", "-d", "0.2"], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2
    assert "no SocketCAN" in r.stderr or "no CAN interface sbwnosuch0" in r.stderr, r.stderr
    assert r.stdout == ""


# ------------------------------------------------------------------------------------ hil doctor, host side


def _ecu_thread(lib, bus: can.BusABC, stop: threading.Event) -> tuple[threading.Thread, "CEcu"]:
    ecu = CEcu(lib, bus)

    def loop():
        while not stop.is_set():
            ecu.poll(0.02)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t, ecu


def test_doctor_round_trip_to_the_c_ecu(lib, contract, virtual_bus):
    from hil.cli._doctor import N_PROBES, measure_rtt

    stop = threading.Event()
    t, ecu = _ecu_thread(lib, virtual_bus(), stop)
    bus = virtual_bus()
    try:
        rtt = measure_rtt(bus, contract, timeout_s=10.0, listen_s=0.05)  # a loaded CI host may be slow
    finally:
        stop.set()
        t.join(5)
    assert rtt.skipped is None and rtt.sent == rtt.answered == N_PROBES == len(rtt.samples_ms)
    c = ecu.counters()
    assert c["answered"] == N_PROBES and all(v == 0 for k, v in c.items() if k.startswith("e2e_"))
    # a multiple of 16 probes: an ECU in lockstep takes a plant's tick 0 next as in sequence
    nxt = Codec(contract).encode("PlantFast", {"BusVoltage": 12.0}, counter=0)
    assert [f for f, _ in ecu.feed(0x100, nxt)][:1] == [0x101] and ecu.counters()["e2e_wrong_sequence"] == 0
