"""The per-frame fast paths of the contract agree with the plain ones they replace, bit for bit.

* MessageCodec.packer / unpacker against encode / decode_values;
* hil.contract._dbc.TxFrame's deep copy (what python-can's VirtualBus sends) against can.Message's.

(The compiled LADRC against its reference: tests/controllers/test_hotpath.py.)
"""

from __future__ import annotations

import copy
import math
import random

import can
import numpy as np
import pytest

from hil.contract import Codec, TxFrame, tx_frame


def _random_value(rng: random.Random, s):
    r = rng.random()
    if r < 0.05:
        return math.nan
    if r < 0.15:
        return s.maximum + rng.uniform(0, 50)
    if r < 0.25:
        return s.minimum - rng.uniform(0, 50)
    if r < 0.35 and s.choices:
        return rng.choice(list(s.choices))
    if r < 0.45:  # exactly half an LSB: round half to even
        return (rng.randint(int(s.minimum / s.scale), int(s.maximum / s.scale) - 1) + 0.5) * s.scale
    if s.is_integer:
        return rng.randint(int(s.minimum), int(s.maximum))
    return rng.uniform(s.minimum, s.maximum)


def test_packer_and_unpacker_equal_encode_and_decode(contract):
    rng = random.Random(5)
    a, b = Codec(contract), Codec(contract)
    for spec in contract.messages:
        ma, mb = a.messages[spec.name], b.messages[spec.name]
        orders = [ma.payload, tuple(reversed(ma.payload)), ma.payload[1:], ()]
        for i in range(1200):
            names = orders[i % len(orders)]
            values = [_random_value(rng, spec.signal(n)) for n in names]
            counter = rng.choice([None, rng.randrange(40)])
            expected = ma.encode(dict(zip(names, values)), counter)
            assert mb.packer(names)(*values, counter=counter) == expected, (spec.name, names, values)
            assert (ma.last_counter, ma._next_counter) == (mb.last_counter, mb._next_counter)
            data = bytes(rng.randrange(256) for _ in range(spec.dlc))
            decoded = ma.decode_values(data)
            every = tuple(decoded)
            got = mb.unpacker(every)(data)
            assert list(got) == [decoded[n] for n in every]
            assert [type(x) for x in got] == [type(decoded[n]) for n in every]
            assert mb.unpack(data) == tuple(decoded[n] for n in mb.payload)
            mb.decode_values(data)  # three decodes of each frame on both sides
            ma.decode_values(data)
            ma.decode_values(data)
        assert ma.saturation == mb.saturation, spec.name
    with pytest.raises(KeyError):
        b.messages["EcuCommand"].packer(("NoSuchSignal",))


def test_tx_frame_deep_copy_is_a_plain_message_with_every_field():
    msg = tx_frame(0x101, 7)
    assert isinstance(msg, can.Message) and type(msg.data) is bytes and msg.dlc == 7
    msg.data = bytes(range(7))
    msg.timestamp = 12.5
    msg.channel = "vc0"
    for data in (bytes(range(7)), bytearray(range(7))):
        msg.data = data
        dup = copy.deepcopy(msg)
        ref = can.Message.__deepcopy__(msg, {})
        assert type(dup) is can.Message
        assert all(getattr(dup, f) == getattr(ref, f) for f in can.Message.__slots__ if f != "__weakref__")
        assert dup.data == bytearray(range(7)) and dup.data is not msg.data
    msg.channel = ["list", "channel"]  # mutable channels are deep-copied too
    dup = copy.deepcopy(msg)
    assert dup.channel == msg.channel and dup.channel is not msg.channel
    assert isinstance(tx_frame(1, 8), TxFrame)


def test_virtual_bus_delivers_the_same_frames_from_a_tx_frame(virtual_bus):
    a, b = virtual_bus(), virtual_bus()
    msg = tx_frame(0x100, 8)
    for i in range(3):
        msg.data = bytes([i] * 8)
        a.send(msg)
    got = [b.recv(0.0) for _ in range(3)]
    assert [bytes(m.data) for m in got] == [bytes([i] * 8) for i in range(3)]
    assert all(type(m) is can.Message and m.is_rx and m.channel == virtual_bus.channel for m in got)
    assert np.all([m.arbitration_id == 0x100 and not m.is_extended_id for m in got])
