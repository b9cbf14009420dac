"""The chunk-at-a-time twins the run log uses: MessageCodec.decode_columns against decode_values,
E2EReceiver.check_many against check, frame by frame, on the default and the example OEM contract
(another protection, FD and 29-bit frames), random data and sequences with corrupted, repeated,
dropped frames and timeouts."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from hil.contract import Codec, load_contract
from hil.contract._dbc import MessageCodec

ROOT = Path(__file__).resolve().parents[2]
CONTRACTS = {"default": lambda: load_contract(),
             "oem": lambda: load_contract(map_path=ROOT / "dbc" / "examples" / "oem_sbw" / "map.yaml")}


@pytest.mark.parametrize("which", CONTRACTS)
def test_decode_columns_is_decode_values(which: str) -> None:
    codec = Codec(CONTRACTS[which]())
    rng = random.Random(7)
    fast = [m for m in codec.messages.values() if isinstance(m, MessageCodec)]
    assert fast
    for m in fast:
        frames = [bytes(rng.randrange(256) for _ in range(m.spec.dlc)) for _ in range(300)]
        cols = m.decode_columns(np.frombuffer(b"".join(frames), np.uint8).reshape(-1, m.spec.dlc))
        for i, data in enumerate(frames):
            ref = m.decode_values(data)
            for sig, col in zip(m.spec.signals, cols):
                got = col[i].item()
                assert got == ref[sig.name] and type(got) is type(ref[sig.name]), (m.spec.name, sig.name)


@pytest.mark.parametrize("which", CONTRACTS)
@pytest.mark.parametrize("seed", range(3))
def test_check_many_is_check(which: str, seed: int) -> None:
    contract = CONTRACTS[which]()
    rng = random.Random(seed)
    for name in Codec(contract).messages:
        tx = Codec(contract)
        frames: list[bytes] = []
        for _ in range(300):
            data = tx.encode(name, {})
            r = rng.random()
            if r < 0.05:
                data = bytes([data[0] ^ 0x5A]) + data[1:]  # the CRC byte (P02) or a data byte
            elif r < 0.10 and frames:
                frames.append(frames[-1])  # repeated
                continue
            elif r < 0.15:
                continue  # dropped: the counter jumps
            frames.append(data)
        times = np.cumsum([rng.choice((1e-3, 1e-3, 1e-3, 0.2)) for _ in frames])  # some gaps time out
        one, many = Codec(contract).messages[name].receiver, Codec(contract).messages[name].receiver
        ref = [int(one.check(d, t)) for d, t in zip(frames, times)]
        got: list[int] = []
        step = rng.randrange(1, 50)
        for lo in range(0, len(frames), step):  # in pieces, as chunks come: the state carries over
            part = frames[lo:lo + step]
            # a block with the frames, a block alone (what the log passes), the frames alone
            how = (lo // step) % 3
            block = np.frombuffer(b"".join(part), np.uint8).reshape(len(part), -1) if how < 2 else None
            got += many.check_many(None if how == 1 else part, times[lo:lo + step], block).tolist()
        assert got == ref, name
        assert many.counts == one.counts and many.status == one.status, name
        # the running total both keep as they count is the total of the fields
        assert many.counts.running == one.counts.running == one.counts.errors_and_lost, name


@pytest.mark.parametrize("dlc", [2, 3, 8, 12, 64])
def test_crc_ok_many_is_autosar_e2e_check(dlc: int) -> None:
    """The vectorised CRC8H2F against autosar-e2e's Profile 2 check, on protected frames and on
    random ones (about one in 256 of those passes by chance: both must agree on every row)."""
    from hil.contract._e2e import crc_ok, crc_ok_many, protect

    rng = np.random.default_rng(dlc)
    ids = bytes(rng.integers(0, 256, 16, dtype=np.uint8))
    rows = []
    for i in range(3000):
        b = bytearray(rng.integers(0, 256, dlc, dtype=np.uint8).tobytes())
        if i % 2:
            protect(b, ids, i)
        rows.append(bytes(b))
    block = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(-1, dlc)
    want = np.array([crc_ok(r, ids) for r in rows])
    assert want.sum() >= 1500
    assert np.array_equal(crc_ok_many(block, ids), want)
