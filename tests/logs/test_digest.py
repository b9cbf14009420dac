"""The report digest RunLogger attaches (hil.logs._digest): the same bytes as a digest built from
a scan of the log it describes, whatever the chunk size; what a failing digest costs (nothing but
itself); the envelope of Trace against a direct computation. hil report's use of it:
tests/report/test_digest.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.contract import Codec, load_contract
from hil.logs import (
    DECODED_FIELDS,
    DIGEST_ATTACHMENT,
    DIGEST_TOPICS,
    FRAME_FIELDS,
    Digest,
    RunLogger,
    open_log,
    validate,
)
from hil.logs._mcap import TOPIC_DECODED_PREFIX


@pytest.fixture(scope="module")
def contract():
    return load_contract()


def write(path: Path, contract, chunk_size: int, n_ms: int = 12_000) -> None:
    """A lockstep-like run: PlantFast/EcuCommand frames every ms (decoded by the log, E2E
    checked), EcuStatus every 10 ms, truth every ms (regenerative in 0.6 s of every 4 s), ledger
    and /ecu/status every 10 ms, events, pacing, a final ledger."""
    tx = Codec(contract)
    cycles = 0
    with RunLogger(path, metadata={"run": {"plan": "p"}}, contract=contract, decode_frames=True,
                   chunk_size=chunk_size) as log:
        for k in range(n_ms):
            t = k * 1e-3
            phase = math.fmod(t, 4.0)
            regen = 2.0 <= phase < 2.6
            log.frame(t, 0x100, tx.encode("PlantFast", {"BusVoltage": 12.0 + 0.1 * regen}), "tx", "vcan0")
            if k != 5000:  # one EcuCommand missing: a gap
                log.frame(t + 2e-4, 0x101, tx.encode("EcuCommand", {}), "rx", "vcan0")
            if k % 10 == 3:
                log.frame(t + 3e-4, 0x201, tx.encode("EcuStatus", {"LesoDisturbance": 5.0 * phase}), "rx", "vcan0")
            log.truth(t, {"t": t, "u_dc": 12.0 + phase / 10, "i_q": -phase, "omega_m": -30.0 if regen else 0.5,
                          "P_SAT_ava": 20.0 * regen, "P_rec": 14.0 * regen + (k % 7) * 1e-3 * regen,
                          "regen": int(regen), "stage": 3 if regen else 1, "quadrant": 2, "v": 5.0})
            if k % 10 == 0:
                log.ledger(t, {"E_rec_gross": 0.01 * k, "E_rec_net": 0.01 * k, "E_R": 0.0, "t": t})
                log.ecu_status(t, {"leso_disturbance": phase, "control_action": -phase, "leso_bus_voltage": 12.0})
            if k % 2500 == 0:
                log.event(t, "fault_injected", f"cycle {cycles}", fault="drop")
                log.pacing(t, {"ticks": k, "mode": "lockstep"})
                cycles += 1
        log.ledger(n_ms * 1e-3, {"E_rec_gross": 1.5, "E_rec_net": float("nan"), "E_R": 0.0, "t": 12.0}, final=True)
        log.event(n_ms * 1e-3, "verdict", "pass", metrics={"u_dc_max": 12.4})


def scanned(path: Path) -> Digest:
    """The digest of a log built from a scan of its chunks, as hil report does without one."""
    log = open_log(path)
    written = Digest.from_bytes(log.attachments[DIGEST_ATTACHMENT])
    d = Digest(written.cycles)
    decoded = [t for t in log.topics if t.startswith(TOPIC_DECODED_PREFIX)]
    fields = {"/can/frames": FRAME_FIELDS} | {t: DECODED_FIELDS for t in decoded}
    for topic, block in log.iter_blocks(list(DIGEST_TOPICS) + decoded, records=True, fields=fields):
        d.add(topic, block)
    d.counts = written.counts  # the writer's own count, which the report checks against the log's
    return d


@pytest.mark.parametrize("chunk_size", [16 * 1024, 1024 * 1024])
def test_written_digest_is_the_digest_of_a_scan(tmp_path, contract, chunk_size) -> None:
    path = tmp_path / "run.mcap"
    write(path, contract, chunk_size)
    validate(path)
    log = open_log(path)
    data = log.attachments[DIGEST_ATTACHMENT]
    assert scanned(path).to_bytes() == data  # every array and record, to the bit
    d = Digest.from_bytes(data)
    assert dict(d.counts) == log.topic_counts
    assert d.truth.binned and d.truth.count == 12_000 and not d.ledger.binned
    assert d.window.count == 3 and d.window.best is not None
    assert d.bus[(0x101, "rx")].gaps == 1 and d.bus[(0x100, "tx")].count == 12_000
    assert d.e2e["PlantFast"]["OK"] == 11_999 and d.e2e["EcuStatus"]
    assert d.ledger_final["E_rec_gross"] == 1.5 and math.isnan(d.ledger_final["E_rec_net"])
    assert [e["kind"] for e in d.events][-1] == "verdict" and d.pacing_last["ticks"] == 10_000
    assert d.ecu.count == 1200 and d.ecu_fallback.count == 1200


@pytest.mark.parametrize("where", ["add_chunk", "to_bytes"])
def test_a_digest_that_fails_costs_only_itself(tmp_path, contract, monkeypatch, where) -> None:
    def broken(self, *a, **k):
        raise RuntimeError("a bug")

    monkeypatch.setattr(Digest, where, broken)
    path = tmp_path / "run.mcap"
    write(path, contract, 64 * 1024, n_ms=3000)
    log = open_log(path)
    assert DIGEST_ATTACHMENT not in log.attachments and log.complete
    assert log.topic_counts["/can/frames"] > 6000
    validate(path)


def test_trace_envelope_is_minmax_per_power_of_two_column() -> None:
    from hil.logs import Trace

    rng = np.random.default_rng(1)
    ns = 5_000_000_000 + np.cumsum(rng.integers(1, 3_000_000, 50_000))
    y = rng.normal(size=(len(ns), 1))
    tr = Trace(("y",), 300, 1000)
    for a in np.array_split(np.arange(len(ns)), 37):
        tr.add(ns[a], y[a])
    off = ns - ns[0]
    width = 1
    while off[-1] // width >= 600:
        width *= 2
    col = off // width
    t, ys = tr.series()
    used = np.unique(col)
    assert 300 <= len(used) <= 600 and len(t) == 2 * len(used)
    lo = np.array([y[col == c, 0].min() for c in used])
    hi = np.array([y[col == c, 0].max() for c in used])
    np.testing.assert_array_equal(ys["y"][0::2], lo)
    np.testing.assert_array_equal(ys["y"][1::2], hi)
    np.testing.assert_allclose(t[0::2], (ns[0] + (used + 0.5) * width) * 1e-9)
