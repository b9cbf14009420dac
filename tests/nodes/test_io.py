"""hil.nodes._io.quantity_decoder: the generated decoder of an unmultiplexed message gives what
decode_values and quantity_values give, on any frame: the same quantities, in the same order,
of the same types, and the same saturation counts."""

from __future__ import annotations

import dataclasses
import random

from hil.contract import MessageCodec
from hil.nodes._io import quantity_decoder


def _scaled(spec):
    """spec with its first binding given a factor (the quantity in another unit than the signal)."""
    b = spec.bindings[0]
    return dataclasses.replace(spec, bindings=(dataclasses.replace(b, factor=2.5), *spec.bindings[1:]))


def test_the_generated_decoder_equals_decode_values_and_quantity_values(contract):
    rng = random.Random(7)
    specs = [*contract.messages, *(_scaled(m) for m in contract.messages if m.bindings)]
    generated = 0
    for spec in specs:
        a, b = MessageCodec(spec), MessageCodec(spec)
        decode = quantity_decoder(a)
        generated += "unpack" in getattr(decode, "__globals__", {})
        for _ in range(2000):
            data = bytes(rng.randrange(256) for _ in range(spec.dlc))
            got, expected = decode(data), spec.quantity_values(b.decode_values(data))
            assert got == expected and list(got) == list(expected), (spec.name, got, expected)
            assert [type(v) for v in got.values()] == [type(v) for v in expected.values()], spec.name
        assert a.saturation == b.saturation, spec.name
    assert generated >= len(contract.messages)  # the generated path, not the fallback, was tested
