"""The per-frame fast paths of the contract agree with the plain ones they replace, bit for bit.

* MessageCodec.packer / unpacker against encode / decode_values;
* the compiled packer (packer(names, jit=True), hil.contract._packing) against the Python one;
* hil.contract._dbc.TxFrame's deep copy (what python-can's VirtualBus sends) against can.Message's.

(The compiled LADRC against its reference: tests/controllers/test_hotpath.py.)
"""

from __future__ import annotations

import copy
import dataclasses
import math
import random

import can
import numpy as np
import pytest

from hil.contract import Codec, MessageCodec, TxFrame, _packing, tx_frame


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


def _odd_values(rng: random.Random, s):
    """Values the compiled path must hand to the Python packer, or convert as it would."""
    return rng.choice([math.inf, -math.inf, True, np.float64(s.minimum), np.int64(0), 10 ** 400, -(10 ** 400),
                       float(s.maximum), float(s.minimum), 1, 0])


def _offset_spec(spec):
    """spec with its second payload signal given an offset (and its range moved with it)."""
    payload = [s for s in spec.signals if s.name not in spec.owned]
    s = payload[1]
    moved = dataclasses.replace(s, offset=-7.25, minimum=s.minimum - 7.25, maximum=s.maximum - 7.25)
    return dataclasses.replace(spec, signals=tuple(moved if x is s else x for x in spec.signals))


@pytest.mark.skipif(_packing.kernel() is None, reason="numba disabled: no compiled packer")
def test_compiled_packer_equals_the_python_packer(contract):
    rng = random.Random(11)
    specs = [*contract.messages, *(_offset_spec(m) for m in contract.messages)]
    for spec in specs:
        a, b = MessageCodec(spec), MessageCodec(spec)
        orders = [a.payload, tuple(reversed(a.payload)), a.payload[1:]]
        for names in orders:
            fast = b.packer(names, jit=True)
            assert fast is not b.packer(names), f"{spec.name}: no compiled packer"
            assert fast is b.packer(names, jit=True)  # generated once
            fallback = fast.__globals__["_slow"]  # the Python packer it hands what it does not take
            handed = []
            fast.__globals__["_slow"] = lambda *xs, counter=None: handed.append(1) or fallback(*xs, counter=counter)
            slow = a.packer(names)
            for i in range(3000):
                pick = _odd_values if i % 7 == 0 else _random_value
                values = [pick(rng, spec.signal(n)) for n in names]
                counter = rng.choice([None, rng.randrange(40)])
                expected = slow(*values, counter=counter)
                assert fast(*values, counter=counter) == expected, (spec.name, names, values, counter)
                assert (a.last_counter, a._next_counter) == (b.last_counter, b._next_counter)
            kernel = 3000 - len(handed)  # frames the compiled kernel made: both paths tested
            assert handed and kernel >= 100, f"{spec.name}: {kernel} of 3000 frames from the kernel"
        assert a.saturation == b.saturation, spec.name
        assert a.saturation.encode, f"{spec.name}: the test saturated nothing"


def test_compiled_packer_stays_python_where_it_does_not_apply(contract):
    spec = contract.role("tick")
    names = tuple(s.name for s in spec.signals if s.name not in spec.owned)
    assert _packing.layout(spec, ()) is None
    wide = dataclasses.replace(spec, signals=tuple(dataclasses.replace(s, length=53) if s.name == names[1] else s
                                                   for s in spec.signals))
    assert _packing.layout(wide, names) is None  # a raw value past 2**52: not exact as a float
    huge = dataclasses.replace(spec, signals=tuple(dataclasses.replace(s, maximum=1e300) if s.name == names[1] else s
                                                   for s in spec.signals))
    assert _packing.layout(huge, names) is None
    wide_range = dataclasses.replace(spec, signals=tuple(
        dataclasses.replace(s, scale=2.0 ** 40, minimum=-(2.0 ** 60), maximum=2.0 ** 60) if s.name == names[1] else s
        for s in spec.signals))
    assert _packing.layout(wide_range, names) is None  # an int past 2**53 could convert onto the range's edge
    fd = dataclasses.replace(spec, dlc=16)
    assert _packing.layout(fd, names) is None
    codec = Codec(contract)
    plain = contract.role("tick").protection
    counter_only = dataclasses.replace(spec, protection=dataclasses.replace(plain, kind="counter"))
    assert _packing.layout(counter_only, names) is None
    mc = codec.messages[spec.name]
    assert mc.packer(names) is mc.packer(names)  # jit=False: the Python packer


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
