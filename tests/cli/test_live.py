"""--live on `hil run` and `hil plant` (hil.cli._args.live_view): its usage errors, the port in
use, the view handed down to LogObserver(live=) with a lockstep run held to real time (and the
same run as without it), hil plant's session log; and, once LogObserver publishes to it, a client
that watches a `hil run` (tests/logs/test_live.py tests the view itself)."""

from __future__ import annotations

import asyncio
import io
import json
import re
import threading
from contextlib import redirect_stderr, redirect_stdout

import can
import can.interfaces.virtual
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

import hil.logs
import hil.plans._runner as runner
from hil.cli import main as cli_main
from hil.cli import _args
from hil.contract import load_contract
from hil.driver import RunClock
from hil.logs import LIVE_HOST, LIVE_PORT, LIVE_SUBPROTOCOL, LiveView, LogObserver, WallClockHold
from hil.plans import RunOptions, load_plan, run_plan
from tests.logs.test_live import _FakeClock
from tests.plans.test_runner import write_plan



def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            rc = cli_main(argv)
        except SystemExit as e:  # argparse's own errors
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture
def spy(monkeypatch):
    """LogObserver recording the live= it was given (passed on where it takes one); until the
    writer's rewrite it stands in for it, so the wiring is tested without it."""
    seen: list = []

    class Spy(LogObserver):
        def __init__(self, *a, live=None, **kw):
            seen.append(live)
            super().__init__(*a, live=live, **kw)

    monkeypatch.setattr(hil.logs, "LogObserver", Spy)
    monkeypatch.setattr(runner, "LogObserver", Spy)
    return seen


def test_the_cli_defaults_are_the_views():
    assert (_args.LIVE_PORT, _args.LIVE_HOST) == (LIVE_PORT, LIVE_HOST)


@pytest.mark.parametrize("host, loopback", [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True),
                                            ("localhost", True), ("0.0.0.0", False), ("::", False),
                                            ("192.168.1.20", False), ("bench-pc", False)])
def test_only_a_loopback_host_goes_without_the_warning(host, loopback):
    assert _args._loopback(host) is loopback


@pytest.mark.parametrize("argv, needle", [
    (["run", "--live", "plan.yaml"], "found 'plan.yaml' (a plan after --live is taken for its port"),
    (["run", "--live", "70000"], "expected a port 0..65535, found '70000'"),
    (["plant", "--interface", "virtual", "--channel", "c", "--live", "-1"], "expected a port 0..65535"),
])
def test_a_bad_port_is_a_usage_error(argv, needle):
    rc, _, err = _cli(argv)
    assert rc == 2 and needle in err and "Traceback" not in err


@pytest.mark.parametrize("argv, needle", [
    (["run", "--live", "0", "--no-log"], "--live serves the channels the log writes: drop --no-log"),
    (["run", "--live-host", "0.0.0.0"], "--live-host needs --live"),
    (["plant", "--interface", "virtual", "--channel", "c", "--live-host", "::1"], "--live-host needs --live"),
])
def test_live_usage_errors_are_one_line_exit_2(argv, needle):
    rc, _, err = _cli(argv)
    assert rc == 2 and err.count("\n") == 1 and needle in err, err


def test_a_port_in_use_is_one_line_exit_2_and_no_run(spy, tmp_path):
    plan = write_plan(tmp_path, "live_busy")
    with LiveView(port=0) as taken:
        rc, out, err = _cli(["run", str(plan), "--live", str(taken.port), "--log-dir", str(tmp_path / "logs")])
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert f"hil run: error: live view on 127.0.0.1:{taken.port}: the port is in use" in err
    assert spy == [] and not (tmp_path / "logs").exists()  # refused before any run or log


@pytest.mark.slow
def test_the_view_reaches_the_log_and_holds_lockstep_to_the_wall_clock(spy, tmp_path, monkeypatch):
    """RunOptions(live=) goes to LogObserver(live=) and puts a WallClockHold before the other
    observers; the held run is the run without it (lockstep does not depend on the wall clock)."""
    periods = []
    fake = _FakeClock()

    class Counting(WallClockHold):  # on a fake clock: the wait itself is tested in tests/logs/test_live.py
        def __init__(self, period_s):
            super().__init__(period_s, clock=fake.clock, sleep=fake.sleep)

        def before_period(self, node):
            periods.append(node.k)
            super().before_period(node)

    monkeypatch.setattr(runner, "WallClockHold", Counting)
    plan = load_plan(write_plan(tmp_path, "live_wiring"))
    (plain,) = run_plan(plan, RunOptions(log_dir=tmp_path / "plain", keep_traces=True)).runs
    with LiveView(port=0) as view:
        (held,) = run_plan(plan, RunOptions(log_dir=tmp_path / "held", live=view, keep_traces=True)).runs
    assert spy == [None, view]
    assert periods == list(range(plan.n_periods))  # every period held, none skipped
    assert fake.ns >= (plan.n_periods - 1) * round(plan.control_period * 1e9)  # held to the (fake) wall clock
    assert held.verdict == plain.verdict == "pass"
    assert held.metrics == plain.metrics and held.ledger == plain.ledger
    assert held.record.traces.keys() == plain.record.traces.keys() and plain.record.traces
    assert all((held.record.traces[k] == plain.record.traces[k]).all() for k in plain.record.traces)


def test_only_a_lockstep_run_is_held(tmp_path):
    plan = load_plan(write_plan(tmp_path, "live_rt"))
    with LiveView(port=0) as view:
        for lockstep in (True, False):
            obs = runner._observers(plan, "ladrc", RunOptions(log_dir=None, live=view), load_contract(),
                                    runner.effective_params(plan), [], None, RunClock(lockstep, 0.0), plan.compile())
            assert isinstance(obs.hold, WallClockHold) is lockstep and (obs.all()[0] is obs.hold) is lockstep


def test_hil_plant_live_logs_the_session_and_closes_the_view(spy, tmp_path, capsys):
    channel = "sbw-hil-live-plant-test"
    rcs = {}
    worker = threading.Thread(target=lambda: rcs.setdefault("ecu", cli_main(
        ["ecu", "--interface", "virtual", "--channel", channel, "--duration", "0.3"])))
    worker.start()
    while channel not in can.interfaces.virtual.channels and worker.is_alive():
        worker.join(0.001)
    rcs["plant"] = cli_main(["plant", "--interface", "virtual", "--channel", channel, "--duration", "0.3",
                             "--live", "0", "--log-dir", str(tmp_path)])
    worker.join()
    out, err = capsys.readouterr()
    assert rcs == {"ecu": 0, "plant": 0}
    (view,) = spy
    assert isinstance(view, LiveView) and view._closed  # closed on the way out
    assert f"hil plant: live view on ws://127.0.0.1:{view.port}" in err and "warning" not in err
    (log,) = tmp_path.glob("plant-*.mcap")
    assert f"log: {log}" in out
    from hil.logs import open_log

    counts = open_log(log).topic_counts
    assert counts["/plant/truth"] == 30 and counts["/can/frames"] > 600 and counts["/can/decoded/PlantFast"] > 0


@pytest.mark.slow
def test_a_client_watches_a_hil_run(tmp_path):
    """End to end: a client subscribed to the truth, a frame and a decoded channel gets them while
    the run goes, each channel advertised with one schema."""
    plan = load_plan(write_plan(tmp_path, "live_watched"))
    got: dict[str, list[int]] = {}
    ready = threading.Event()
    adv: dict[str, dict] = {}

    async def watch(url: str) -> None:
        try:
            await _watch(url)
        except ConnectionClosed:  # a subscribe sent as the run ended and the server closed
            return

    async def _watch(url: str) -> None:
        async with connect(url, subprotocols=[LIVE_SUBPROTOCOL]) as ws:
            ready.set()
            subs: dict[int, str] = {}
            while True:
                try:
                    msg = await asyncio.wait_for(ws.recv(), 5.0)
                except (asyncio.TimeoutError, ConnectionClosed):
                    return  # the run is over: the server closed, or went quiet
                if isinstance(msg, str):
                    m = json.loads(msg)
                    refused = re.fullmatch(r"Unknown channel ID: (\d+)", m.get("message", ""))
                    if m["op"] == "status" and refused and int(refused[1]) in subs:  # the SDK's race (docs/live.md)
                        c = int(refused[1])
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c, "channelId": c}]}))
                    elif m["op"] == "advertise":
                        want = [c for c in m["channels"]
                                if c["topic"] in ("/plant/truth", "/can/frames", "/can/decoded/PlantFast")]
                        for c in want:
                            adv[c["topic"]] = c
                            subs[c["id"]] = c["topic"]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": c["id"], "channelId": c["id"]} for c in want]}))
                else:
                    sub = int.from_bytes(msg[1:5], "little")
                    got.setdefault(subs[sub], []).append(int.from_bytes(msg[5:13], "little"))

    with LiveView(port=0) as view:
        client = threading.Thread(target=lambda: asyncio.run(watch(view.url)))
        client.start()
        assert ready.wait(10)
        (out,) = run_plan(plan, RunOptions(log_dir=tmp_path, live=view)).runs
    client.join(30)
    assert out.verdict == "pass"
    assert set(got) == {"/plant/truth", "/can/frames", "/can/decoded/PlantFast"}
    assert all(len(ts) > 100 and ts == sorted(ts) for ts in got.values())
