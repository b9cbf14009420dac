"""The observers the run loop calls: the trace recorder across its chunks, a recorder that never
started, and the memory of a long run that records nothing."""

from __future__ import annotations

import numpy as np

import hil.driver._observers as observers
from hil.driver import TRACE_FIELDS, Manoeuvre, TraceRecorder, run_closed_loop

SHORT = Manoeuvre(v_kmh=30.0, delta_deg=6.0, t_start=0.05, t_steer=0.2, t_hold=0.1, t_return=0.2, t_after=0.1)


def test_traces_across_chunks_equal_one_chunk(monkeypatch, contract):
    whole = run_closed_loop(SHORT, "ladrc", contract=contract).trace
    monkeypatch.setattr(observers, "TRACE_CHUNK", 97)  # a prime: boundaries fall anywhere
    chunked = run_closed_loop(SHORT, "ladrc", contract=contract).trace
    assert set(chunked) == set(whole) and len(whole["t"]) == round(SHORT.duration / 1e-3)
    for k in whole:
        np.testing.assert_array_equal(chunked[k], whole[k], err_msg=k)


def test_a_recorder_that_never_started_gives_empty_traces():
    rec = TraceRecorder(["u_dc", "BusVoltage"], 1000)
    tr = rec.traces()
    assert set(tr) == {"u_dc", "BusVoltage", "t"} and all(len(v) == 0 for v in tr.values())


def test_the_recorder_allocates_only_what_the_run_reached():
    rec = TraceRecorder(TRACE_FIELDS[1:], 10**12)  # a run that could never be preallocated
    assert rec.t.nbytes == 0 and all(v.nbytes == 0 for v in rec.data.values())
