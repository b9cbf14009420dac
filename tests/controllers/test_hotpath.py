"""The per-frame fast paths agree with the plain ones they replace, bit for bit: LadrcController
(the period compiled by numba) against LadrcReference (plain Python).

(The codec's packer / unpacker and TxFrame: tests/contract/test_hotpath.py.)
"""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

import hil.driver._loop as loop
from hil.controllers.base import Measurement, Nominal
from hil.controllers.ladrc import LadrcController, LadrcParams, LadrcReference
from plant_rt.params import PlantParams
from hil.driver import Manoeuvre

SHORT = Manoeuvre(v_kmh=30.0, delta_deg=12.0, t_start=0.05, t_steer=0.2, t_hold=0.1, t_return=0.25,
                  t_after=0.1)
STATE = ("fault", "started", "x_d", "x_q", "delta_hat", "r_f", "dr_f", "regen", "derating", "state",
         "u_dc_last", "i_steer", "i_d_ref", "P_loss", "x_w", "w_active", "g", "P_hat", "r_ret", "hands_off",
         "_pending")


@pytest.fixture(scope="module")
def stream(contract) -> list[tuple]:
    """The Measurements the ECU saw in a closed-loop return-to-center (stage III included)."""
    seen: list[tuple] = []
    orig = loop.make_controller

    def recording(*a, **k):
        c = orig(*a, **k)
        step = c.step

        def wrapped(m):
            seen.append(dataclasses.astuple(m))
            return step(m)

        c.step = wrapped
        return c

    loop.make_controller = recording
    try:
        loop.run_closed_loop(SHORT, "ladrc", contract=contract, record=False)
    finally:
        loop.make_controller = orig
    return seen


def _perturbed(stream: list[tuple], seed: int) -> list[tuple]:
    """The stream with branches forced: bus voltages near the protections, odd speeds and
    currents, non-finite and out-of-range values (faults), stretches with the hands off."""
    rng = random.Random(seed)
    out = []
    off = False
    for m in stream:
        m = list(m)
        if rng.random() < 0.01:  # the driver lets go / takes the wheel again, in stretches
            off = not off
        m[8] = off
        r = rng.random()
        if r < 0.05:
            m[rng.randrange(2, 8)] *= rng.uniform(-1.5, 1.5)
        elif r < 0.08:
            m[1] = rng.uniform(11.5, 13.8)
        elif r < 0.083:
            m[rng.randrange(1, 8)] = rng.choice([math.nan, math.inf, -math.inf, 25.0, -40.0, 1e308])
        elif r < 0.09:
            m[4] = rng.uniform(-400, 400)
            m[2] = rng.uniform(-16, 16)
        out.append(tuple(m))
    return out


def _bits(x) -> tuple:
    """Equality that is bit-exact for floats (-0.0 is not 0.0) and takes every NaN as one value."""
    if isinstance(x, (list, tuple)):
        return tuple(_bits(v) for v in x)
    return (type(x).__name__, repr(x))


def _snapshot(c) -> tuple:
    st = c.status()
    return (tuple(getattr(c, k) for k in STATE), c.servo.integ, c.leso.z1, c.leso.z2, c.leso.z3,
            st.leso_disturbance, st.leso_u_dc, st.derating, st.state)


def _run_pair(stream, overrides: dict, seed: int) -> int:
    nom = Nominal.from_plant(PlantParams())
    par = dataclasses.replace(LadrcParams(), **overrides)
    ref, fast = LadrcReference(nom, par), LadrcController(nom, par)
    assert fast.jit
    rng = random.Random(seed)
    regen = 0
    for i, values in enumerate(stream):
        m = Measurement(*values)
        a, b = ref.step(m), fast.step(m)
        assert _bits((a.mode, a.u_d, a.u_q, a.i_q)) == _bits((b.mode, b.u_d, b.u_q, b.i_q)), (i, values)
        assert _bits(_snapshot(ref)) == _bits(_snapshot(fast)), (i, values)
        regen += ref.state in (2, 3)
        if ref.fault and rng.random() < 0.3:
            ref.reset()
            fast.reset()
    return regen


@pytest.mark.parametrize("overrides", [{}, {"delay": 0}, {"delay": 2, "omega_c": 60.0}, {"P_max": 20.0}])
def test_compiled_ladrc_equals_the_reference_bit_for_bit(stream, overrides):
    assert _run_pair(stream, overrides, 1) > 20  # stage III was exercised
    _run_pair(_perturbed(stream, 7), overrides, 2)


def test_compiled_ladrc_jit_off_runs_the_reference_on_its_state(stream):
    nom = Nominal.from_plant(PlantParams())
    ref, slow = LadrcReference(nom), LadrcController(nom, jit=False)
    assert not slow.jit
    for values in _perturbed(stream, 3):
        a, b = ref.step(Measurement(*values)), slow.step(Measurement(*values))
        assert _bits((a.mode, a.u_d, a.u_q)) == _bits((b.mode, b.u_d, b.u_q))
        assert _bits(_snapshot(ref)) == _bits(_snapshot(slow))
