"""SignalSpec.on_bus: the values a receiver decodes, computed on arrays, equal the codec's own
encode -> decode for every signal (in range, out of range, NaN, ties at half an LSB)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.contract import Codec, load_contract

CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
SIGNALS = [(m.name, s) for m in CONTRACT.messages for s in m.signals
           if s.name not in m.owned and not s.choices]


def _decoded(message: str, name: str, x: float) -> float:
    mc = CODEC.messages[message]
    return mc.decode_values(mc.encode({name: x}))[name]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.sampled_from(SIGNALS), st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                                           st.integers(-10**6, 10**6).map(float)))
def test_on_bus_equals_the_codec(sig, x):
    message, s = sig
    got = float(s.on_bus(np.array([x]))[0])
    want = float(_decoded(message, s.name, x))
    assert got == want or (math.isnan(got) and math.isnan(want)), (message, s.name, x, got, want)


def test_half_an_lsb_rounds_to_even_as_the_codec():
    s = next(s for m, s in SIGNALS if s.name == "BusVoltage")
    xs = np.array([12.005, 12.015, 12.025, 0.005, 40.945])
    assert list(s.on_bus(xs)) == [_decoded("PlantFast", "BusVoltage", float(x)) for x in xs]
