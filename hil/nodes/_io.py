"""Glue between a node and the I/O map: frames decoded to the quantities they carry."""

from __future__ import annotations

import math
from typing import Callable, Sequence

from hil.contract import MessageCodec


def binding_exprs(bindings, expr_of: Callable[[str], str]) -> list[str]:
    """Each binding's value as Python text: its quantity's expression (expr_of), times the
    binding's factor where it has one (the signal's unit against the quantity's)."""
    return [expr_of(b.quantity) + ("" if b.factor == 1.0 else f" * {b.factor!r}") for b in bindings]


def quantity_decoder(mc) -> Callable[[bytes], dict]:
    """decode(data) -> {quantity: value in its native unit} of the bound signals the frame
    carries (a multiplexed frame carries those of its multiplexer value only). Unmultiplexed on
    a generated codec: the dict built from the codec's unpacker of the bound signals, in one
    generated call (the same values and saturation counts as decode_values, without its dict of
    every signal and quantity_values' pass over it)."""
    spec = mc.spec
    if not isinstance(mc, MessageCodec) or any(b.mux is not None for b in spec.bindings):
        dec, to_quantities = mc.decode_values, spec.quantity_values
        return lambda data: to_quantities(dec(data))
    names = list(dict.fromkeys(b.signal for b in spec.bindings))
    items = [f"{b.quantity!r}: v[{names.index(b.signal)}]" + ("" if b.factor == 1.0 else f" / {b.factor!r}")
             for b in spec.bindings]
    env = {"unpack": mc.unpacker(names)}
    return eval(f"lambda data: (lambda v: {{{', '.join(items)}}})(unpack(data))", env)  # noqa: S307 - our own text


def quantity_unpacker(mc, wanted: Sequence[tuple[str, object]]) -> Callable[[bytes], tuple]:
    """unpack(data) -> the values of the `wanted` (quantity, default) in that order and in the
    quantities' units; a quantity the map leaves out has its default. Where the message binds
    exactly those quantities in their units (dbc/sbw_hil.dbc) it is the generated unpacker itself."""
    names: list[str] = []
    post: list[str] = []
    for q, default in wanted:
        b = mc.spec.binding(q)
        if b is None:
            post.append(f"_default[{len(post)}]")
        else:
            post.append(f"v[{len(names)}]" + ("" if b.factor == 1.0 else f" / {b.factor!r}"))
            names.append(b.signal)
    unpack = mc.unpacker(names)
    if post == [f"v[{i}]" for i in range(len(wanted))]:
        return unpack
    env = {"unpack": unpack, "_default": tuple(d for _, d in wanted), "nan": math.nan}
    return eval(f"lambda data: (lambda v: ({', '.join(post)},))(unpack(data))", env)  # noqa: S307 - our own text
