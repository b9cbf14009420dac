"""The observers the run loop calls: the trace recorder across its chunks, a recorder that never
started, and the memory of a long run that records nothing."""

from __future__ import annotations

import numpy as np
import pytest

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


class _Probe(observers.Observer):
    """channel_reader's value of each channel after every period."""

    def __init__(self, names, on_bus) -> None:
        self.names, self.on_bus = names, on_bus
        self.got: dict[str, list[float]] = {n: [] for n in names}

    def on_start(self, node, ecu=None) -> None:
        self.read = {n: observers.channel_reader(node, n, self.on_bus) for n in self.names}

    def after_period(self, node) -> None:
        for n, read in self.read.items():
            self.got[n].append(read())


def test_a_channel_read_while_the_run_goes_is_its_trace(contract):
    """What a plan's wait judges is what its assertions would read of the same period."""
    names = ["t", "u_dc", "omega_m", "v", "SteerAngle", "BusVoltage", "SteerAngleCmd", "CommandMode",
             "ControllerState", "hands_off"]
    on_bus = {s.name: s.on_bus for m in contract.messages if m.sender == "PLANT" for s in m.signals}
    rec = TraceRecorder(names, round(SHORT.duration / 1e-3), on_bus=on_bus)
    probe = _Probe(names, on_bus)
    run_closed_loop(SHORT, "ladrc", contract=contract, observers=[rec, probe])
    tr = rec.traces()
    for n in names:
        np.testing.assert_array_equal(np.array(probe.got[n]), tr[n], err_msg=n)


class _Msg:
    def __init__(self, fid: int, n: int, t: float, error: bool = False) -> None:
        self.arbitration_id, self.data, self.timestamp = fid, bytes(n), t
        self.is_error_frame, self.is_remote_frame = error, False


def test_frame_times_of_some_messages_and_their_malformed_frames():
    clock = observers.RunClock(False, 0.0)
    ft = observers.FrameTimes({1: "A", 2: "B"}, clock, names=["A"], lengths={1: 8, 2: 8})
    for m in (_Msg(1, 8, 0.1), _Msg(1, 7, 0.2), _Msg(2, 8, 0.3), _Msg(9, 8, 0.4), _Msg(1, 8, 0.5, error=True)):
        ft.on_frame("rx", m)
    assert ft.frames == {"A": [0.1, 0.2, 0.5]} and ft.malformed == {"A": [0.2, 0.5]}
    assert ft.unexpected == [] and not ft.unexpected_ids  # kept only A: B and 9 are not its business
    every = observers.FrameTimes({1: "A", 2: "B"}, clock)
    for m in (_Msg(1, 7, 0.2), _Msg(9, 8, 0.4)):
        every.on_frame("rx", m)
    assert every.frames == {"A": [0.2]} and every.malformed == {} and every.unexpected == [0.4]


def test_the_per_period_e2e_total_is_errors_and_lost_summed():
    """e2e_errors reads each receiver's running total (every period): it must count what
    errors_and_lost counts."""
    from dataclasses import fields
    from types import SimpleNamespace

    from hil.contract._e2e import E2ECounts

    counts = [E2ECounts(**{f.name: 1 << i for i, f in enumerate(fields(E2ECounts)) if i % 2 == j}) for j in (0, 1)]
    node = SimpleNamespace(rx_counts=lambda: [("PlantFast", counts[0])])
    ecu = SimpleNamespace(rx_counts=lambda: [("EcuCommand", counts[1])])
    total = observers.e2e_errors(node, ecu)
    assert total() == sum(c.errors_and_lost for c in counts) > 0
    counts[1].repeated += 1
    counts[1].running += 1  # as a receiver counts one
    assert total() == sum(c.errors_and_lost for c in counts)


def test_a_kept_and_streamed_recorder_fixes_each_sample_once(monkeypatch, contract):
    """keep with a sink (RunOptions.keep_traces): each chunk's samples are fixed (derived,
    scaled, put on the bus) once, for the sink and the kept traces alike, not again in traces()."""
    monkeypatch.setattr(observers, "TRACE_CHUNK", 97)
    spec = contract.message("PlantFast").signal("BusVoltage")
    seen: list[int] = []

    def on_bus(x: np.ndarray) -> np.ndarray:
        seen.append(len(x))
        return spec.on_bus(x)

    n = round(SHORT.duration / 1e-3)
    streamed: list[dict] = []
    rec = TraceRecorder(["BusVoltage", "u_dc"], n, on_bus={"BusVoltage": on_bus}, sink=streamed.append)
    run_closed_loop(SHORT, "ladrc", contract=contract, record=False, observers=[rec])
    kept = rec.traces()
    assert sum(seen) == n and len(kept["t"]) == n  # every sample once
    plain = TraceRecorder(["BusVoltage", "u_dc"], n, on_bus={"BusVoltage": spec.on_bus})
    run_closed_loop(SHORT, "ladrc", contract=contract, record=False, observers=[plain])
    for k in ("t", "BusVoltage", "u_dc"):
        np.testing.assert_array_equal(kept[k], plain.traces()[k], err_msg=k)
        np.testing.assert_array_equal(np.concatenate([c[k] for c in streamed]), kept[k], err_msg=k)
    assert rec.traces()["t"] is not kept["t"] and sum(seen) == n  # asked again: nothing fixed again


def test_events_watched_alone_have_the_onsets_of_all_watched(contract):
    """A run without a log watches only its asserted flags: each has the onsets it has when
    every flag is watched (corrupted, dropped and repeated commands: E2E errors, missed periods
    into the safe state; the dissipation baseline brakes and regenerates)."""
    from hil.nodes import FaultSet, FrameFault

    faults = FaultSet(frames=[FrameFault("corrupt", "EcuCommand", "rx", start=100, count=2),
                              FrameFault("drop", "EcuCommand", "rx", start=300, stop=330),
                              FrameFault("duplicate", "EcuCommand", "rx", start=500, count=1)])
    hard = Manoeuvre(v_kmh=40.0, delta_deg=9.0, t_start=0.05, t_steer=0.3, t_hold=0.1, t_return=0.15, t_after=0.3)
    every = observers.EventEdges(13.6)
    alone = {k: observers.EventEdges(13.6, names=[k]) for k in observers.EVENTS}
    pair = observers.EventEdges(13.6, names=["regen", "braking"])
    run_closed_loop(hard, "dissipation", contract=contract, record=False, faults=faults,
                    observers=[every, pair, *alone.values()])
    assert set(every.onsets) == set(observers.EVENTS)
    for k in ("e2e_error", "cmd_timeout", "safe_state", "braking", "regen"):
        assert every.onsets[k], k  # the run has them to compare
    for k, edges in alone.items():
        assert edges.onsets == {k: every.onsets[k]}, k
    assert pair.names == ("braking", "regen") and pair.onsets == {k: every.onsets[k] for k in pair.names}
    with pytest.raises(ValueError, match="unknown event"):
        observers.EventEdges(13.6, names=["brakes"])


def test_event_flags_are_python_bools(contract):
    """Every flag of a period's tuple is a Python bool, on a plant in motion and at rest: the
    tuple is compared whole with the last one every period, and a numpy bool against False costs
    numpy's comparison (~1.5 us a flag) where two bools compare by identity."""
    from hil.controllers.registry import make_controller
    from hil.driver._loop import open_nodes, virtual_bus_factory
    from plant_rt.params import PlantParams

    params = PlantParams()
    nodes = open_nodes(virtual_bus_factory(), contract, params, make_controller("ladrc", params, T=1e-3))
    try:
        node, ecu = nodes.plant, nodes.ecu
        state = observers.flag_state(node, ecu, params.bus.U_br)
        node.start()
        for _ in range(50):
            ecu.poll(0.0)
            node.step(0.0, ecu.poll)
            flags = state(node)
            assert len(flags) == len(observers.EVENTS)
            assert all(type(f) is bool for f in flags), [type(f).__name__ for f in flags]
    finally:
        nodes.close()


def test_streamed_frame_times_hold_one_chunk_a_message(monkeypatch):
    """With a sink and keep=False (a plan's bus checks) FrameTimes keeps at most a chunk of
    times per message whatever the run's length; the sink sees every time once, in order."""
    monkeypatch.setattr(observers, "FRAME_CHUNK", 50)
    clock = observers.RunClock(True, 0.0)
    node = type("N", (), {"t": 0.0})()
    clock.on_start(node)
    got: dict[tuple, list] = {}
    ft = observers.FrameTimes({1: "A", 2: "B"}, clock, lengths={1: 8, 2: 8},
                              sink=lambda kind, name, t, now: got.setdefault((kind, name), []).append((t, now)),
                              keep=False)
    for k in range(1, 1001):
        node.t = k * 1e-3
        ft.on_frame("tx", _Msg(1, 8 if k % 7 else 3, 0.0))
        if k % 10 == 0:
            ft.on_frame("rx", _Msg(2, 8, 0.0))
            ft.on_frame("rx", _Msg(5, 8, 0.0))
        assert max(len(v) for v in ft._chunks.values()) < 50
    ft.stop()
    assert ft.frames == {} and ft.malformed == {} and ft.unexpected == [] and ft.unexpected_ids == {5}
    a = np.concatenate([t for t, _ in got[("frames", "A")]])
    np.testing.assert_array_equal(a, np.arange(1, 1001) * 1e-3)
    assert all(now >= t[-1] for t, now in got[("frames", "A")])  # handed over once they happened
    assert len(np.concatenate([t for t, _ in got[("malformed", "A")]])) == 1000 // 7
    assert sum(len(t) for t, _ in got[("frames", "B")]) == 100 == sum(len(t) for t, _ in got[("unexpected", None)])


def test_an_observer_sets_a_hook_none_to_skip_it():
    class Both(observers.Observer):
        def before_period(self, node) -> None: ...

        def after_period(self, node) -> None: ...

    a, b = Both(), Both()
    b.before_period = None  # nothing to do before a period in this run
    assert observers.overridden([a, b], "before_period") == [a.before_period]
    assert observers.overridden([a, b], "after_period") == [a.after_period, b.after_period]
    assert observers.overridden([observers.Observer()], "after_period") == []


class _Above(observers.Observer):
    """The periods whose u_dc maximum is above U_br, counted in Python after each period."""

    def __init__(self, U_br: float) -> None:
        self.U_br, self.n = U_br, 0

    def after_period(self, node) -> None:
        import plant_rt.model as M

        self.n += node.plant.aux[M.A_UDC_MAX] > self.U_br


def test_the_kernels_count_above_U_br_equals_one_taken_every_period(contract):
    from plant_rt.params import PlantParams

    p = PlantParams()
    above = _Above(p.bus.U_br)
    fast = Manoeuvre(v_kmh=60.0, delta_deg=20.0, t_start=0.05, t_steer=0.2, t_hold=0.1, t_return=0.2, t_after=0.1)
    res = run_closed_loop(fast, "dissipation", p, contract=contract, observers=[above])  # the bus goes over U_br
    assert above.n > 10
    assert res.figures["t_above_U_br"] == above.n * 1e-3
