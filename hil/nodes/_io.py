"""Glue between a node and the I/O map: frames decoded to the quantities they carry."""

from __future__ import annotations

from typing import Callable


def quantity_decoder(mc) -> Callable[[bytes], dict]:
    """decode(data) -> {quantity: value in its native unit} of the bound signals the frame
    carries (a multiplexed frame carries those of its multiplexer value only)."""
    binds = tuple((b.signal, b.quantity, b.factor) for b in mc.spec.bindings)
    dec = mc.decode_values

    def decode(data: bytes) -> dict:
        d = dec(data)
        return {q: (d[s] if f == 1.0 else d[s] / f) for s, q, f in binds if d.get(s) is not None}

    return decode
