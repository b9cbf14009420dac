"""Closed-loop speed in lockstep: plant node + LADRC ECU node over python-can's virtual bus.

Two nodes on two python-can virtual bus instances of one channel, driven from one thread
(hil.driver.run_closed_loop, through hil.driver.run_loop): 1 kHz over CAN, the 10 kHz plant inside, E2E on every frame, the
30 km/h return-to-center manoeuvre cycled for --duration simulated seconds (default 20).

    python bench/lockstep_speed.py [--duration 20] [--repeat 5] [--median] [--controller ladrc] [--record] [--profile]

Each speed printed is the best of --repeat rounds: the machine is shared, and the best run is
the one least disturbed by other load (--median: the median run instead). Each ratio is the
median of the rounds' own ratios: a round runs its parts back to back, so the shared machine's
slow spells (its speed drifts by a third within minutes) hit both sides of a ratio alike.

--profile adds a cProfile run and groups its own time by component (python-can, codec and E2E,
controller, plant kernel, nodes, driver). cProfile inflates call-heavy code, so read the shares,
not the absolute microseconds.

The same sitting also runs a naive tick (naive_tick): the same frames a period, 1 kHz PlantFast
and EcuCommand, PlantSlow and EcuStatus every 10 ms, PlantStatus every 100 ms, written as one
would with the default libraries: cantools encode (strict) and decode, python-can's virtual
bus, no physics, no E2E, a proportional law. Absolute speeds on a shared VM drift 2x between
days; the ratio of the two, measured side by side, does not.

The bus floor (bus_floor): the naive tick's frames over the same virtual bus, nothing else, each
sent as the nodes send theirs (one reusable hil.contract TxFrame per ID, its bytes made once:
python-can's VirtualBus deep-copies every frame, and a TxFrame is the cheapest can.Message to
copy): what moving the frames alone costs. No loop over that bus can beat naive_factor x
naive/floor (the ceiling printed), however cheap its physics, codec and controller.

And the runner (hil.plans.run_plan, what `hil run --no-log` does): test_plans/paper/fig8_cyclic_60s.yaml
(its own 60 s, whatever --duration) with the same controller alone (its `compare` assertions, which need the reference
run, left out), with everything else a plan run does: the scenario, the recording of what its
assertions need, events, bus checks, the assertions and the verdict. The last line is exactly
`realtime_factor=<loop> naive_factor=<naive tick> vs_naive=<loop / naive tick>
runner_factor=<runner> runner_vs_loop=<runner / loop> ceiling_vs_naive=<naive tick / bus floor>`
(on one line).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import platform
import pstats
import statistics
import sys
import time
import uuid
from collections import Counter
from pathlib import Path

import can
import cantools

from hil.contract import load_contract, tx_frame
from hil.driver import run_closed_loop
from hil.driver import Manoeuvre
from hil.plans import CompareCheck, RunOptions, load_plan, run_plan

MANOEUVRE = Manoeuvre(v_kmh=30.0, delta_deg=12.0, t_return=0.4)

# (component, substrings of a profiled function's file name), first match wins
COMPONENTS = (
    ("python-can virtual bus", ("site-packages/can/", "/copy.py", "/queue.py", "/threading.py",
                                "logging/__init__.py")),
    ("codec + E2E (hil/contract)", ("<codec ", "hil/contract/", "e2e_p02")),
    ("controller (hil/controllers)", ("hil/controllers/",)),
    ("plant kernel (plant_rt)", ("plant_rt/",)),
    ("nodes (hil/nodes)", ("hil/nodes/",)),
    ("driver + observers (hil/driver)", ("hil/driver/",)),
)


def _component(filename: str, name: str) -> str:
    text = f"{filename}:{name}"
    for comp, keys in COMPONENTS:
        if any(k in text for k in keys):
            return comp
    if filename == "~" and ("math." in name or "builtins" in name or "isfinite" in name):
        return "builtins (min/max/round/math, mostly the controller)"
    return "other"


def profile_breakdown(duration: float, controller: str, record: bool) -> list[tuple[str, float]]:
    prof = cProfile.Profile()
    contract = load_contract()
    prof.enable()
    run_closed_loop(MANOEUVRE, controller, duration=duration, repeat=True, contract=contract, record=record)
    prof.disable()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    agg: Counter[str] = Counter()
    for (filename, _line, name), (_cc, _nc, tottime, _ct, _callers) in stats.items():
        agg[_component(filename, name)] += tottime
    total = sum(agg.values())
    return [(k, v / total) for k, v in agg.most_common()]


def naive_tick(duration: float, dbc_path: str) -> float:
    """Wall seconds of `duration` simulated seconds of the naive tick (see the module docstring)."""
    db = cantools.database.load_file(dbc_path)
    msg = {m.name: m for m in db.messages}
    channel = f"naive-{uuid.uuid4().hex[:8]}"
    plant = can.Bus(interface="virtual", channel=channel)
    ecu = can.Bus(interface="virtual", channel=channel)

    def send(bus: can.BusABC, name: str, values: dict) -> None:
        m = msg[name]
        bus.send(can.Message(arbitration_id=m.frame_id, data=m.encode(values, strict=True), is_extended_id=False))

    def receive(bus: can.BusABC) -> dict:
        got = {}
        while (frame := bus.recv(0.0)) is not None:
            got[frame.arbitration_id] = db.decode_message(frame.arbitration_id, frame.data)
        return got

    fast = {s.name: 0 for s in msg["PlantFast"].signals}
    slow = {s.name: 0 for s in msg["PlantSlow"].signals}
    status = {s.name: 0 for s in msg["PlantStatus"].signals}
    cmd = {s.name: 0 for s in msg["EcuCommand"].signals}
    ecu_status = {s.name: 0 for s in msg["EcuStatus"].signals}
    n = round(duration * 1000)
    t0 = time.perf_counter()
    try:
        for k in range(n):
            fast["PlantFast_Counter"] = k % 16
            send(plant, "PlantFast", fast)
            if k % 10 == 0:
                send(plant, "PlantSlow", slow)
            if k % 100 == 0:
                send(plant, "PlantStatus", status)
            seen = receive(ecu)
            sample = seen.get(msg["PlantFast"].frame_id, {})
            cmd["SeqEcho"] = k % 16  # the answer to this period's sample
            cmd["CurrentQRef"] = -0.5 * sample.get("CurrentQ", 0.0)  # a proportional law
            send(ecu, "EcuCommand", cmd)
            if k % 10 == 0:
                send(ecu, "EcuStatus", ecu_status)
            receive(plant)
    finally:
        plant.shutdown()
        ecu.shutdown()
    return time.perf_counter() - t0


def bus_floor(duration: float) -> float:
    """Wall seconds of the naive tick's frames alone: the same IDs and rates over python-can's
    virtual bus, each frame a reused TxFrame, each node reading up to the frame it answers (as
    the nodes read in lockstep: an empty read is a raised queue.Empty inside python-can)."""
    channel = f"floor-{uuid.uuid4().hex[:8]}"
    plant = can.Bus(interface="virtual", channel=channel)
    ecu = can.Bus(interface="virtual", channel=channel)
    frames = {i: tx_frame(i, 8) for i in (0x100, 0x101, 0x102, 0x200, 0x201)}

    def send(bus: can.BusABC, frame_id: int) -> None:
        bus.send(frames[frame_id])

    t0 = time.perf_counter()
    try:
        for k in range(round(duration * 1000)):
            if k % 10 == 0:
                send(plant, 0x101)
            if k % 100 == 0:
                send(plant, 0x102)
            send(plant, 0x100)  # the tick last, as the plant node sends it
            while ecu.recv(0.0).arbitration_id != 0x100:  # up to the tick, as EcuNode.poll reads
                pass
            send(ecu, 0x200)
            if k % 10 == 0:
                send(ecu, 0x201)
            while plant.recv(0.0).arbitration_id != 0x200:  # up to the command, as the plant collects
                pass
    finally:
        plant.shutdown()
        ecu.shutdown()
    return time.perf_counter() - t0


RUNNER_PLAN = Path(__file__).resolve().parent.parent / "test_plans" / "paper" / "fig8_cyclic_60s.yaml"


def runner_plan(controller: str):
    """RUNNER_PLAN with `controller` alone and without its comparisons."""
    plan = load_plan(RUNNER_PLAN)
    spec = next((c for c in plan.controllers if controller in (c.label, c.name)), None)
    if spec is None:
        spec = dataclasses.replace(plan.controllers[0], label=controller, name=controller)
    return dataclasses.replace(plan, controllers=(spec,),
                               assertions=tuple(a for a in plan.assertions if not isinstance(a, CompareCheck)))


def runner(plan) -> float:
    """Wall seconds of one unlogged run_plan of the plan; its verdict must be pass (a run that
    went wrong is no speed)."""
    t0 = time.perf_counter()
    result = run_plan(plan, RunOptions(log_dir=None))
    wall = time.perf_counter() - t0
    verdicts = [r.verdict for r in result.runs]
    assert verdicts == ["pass"], f"{RUNNER_PLAN.name}: {verdicts}"
    return wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of loop, naive tick and floor a round (default 20)")
    ap.add_argument("--controller", default="ladrc")
    ap.add_argument("--repeat", type=int, default=5, help="rounds (default 5)")
    ap.add_argument("--median", action="store_true", help="report the median run, not the best")
    ap.add_argument("--record", action="store_true", help="also record the 1 kHz traces (the tests do)")
    ap.add_argument("--profile", action="store_true", help="cProfile breakdown by component (10 s run)")
    args = ap.parse_args(argv)
    if args.duration < 1.0 or args.repeat < 1:
        ap.error("--duration must be >= 1 s and --repeat >= 1")
    contract = load_contract()
    run_closed_loop(MANOEUVRE, args.controller, duration=0.5, contract=contract)  # numba load, imports
    plan = runner_plan(args.controller)
    walls, runs, naives, floors = [], [], [], []
    for _ in range(args.repeat):  # in turns, the loop beside each of the others: naive, loop, runner, floor
        naives.append(naive_tick(args.duration, str(contract.path)))
        t0 = time.perf_counter()
        res = run_closed_loop(MANOEUVRE, args.controller, duration=args.duration, repeat=True,
                              contract=contract, record=args.record)
        walls.append(time.perf_counter() - t0)
        runs.append(runner(plan))
        floors.append(bus_floor(args.duration))
    wall = statistics.median(walls) if args.median else min(walls)
    ps, es = res.plant_stats, res.ecu_stats
    assert res.fault is None and ps.cmd_missed == 0 and ps.e2e_error_count == 0
    print(f"python {platform.python_version()} on {platform.machine()}, {platform.processor() or 'cpu ?'}")
    print(f"{args.controller}, lockstep, virtual bus, E2E on, {'traces recorded' if args.record else 'no traces'}")
    print(f"simulated {ps.periods * 1e-3:.1f} s = {ps.periods} periods x 10 plant steps in {wall:.2f} s wall "
          f"({'median' if args.median else 'best'} of {len(walls)}: {', '.join(f'{w:.2f}' for w in walls)} s)")
    print(f"frames: plant tx {ps.frames_tx} rx {ps.frames_rx}, ecu tx {es.frames_tx} rx {es.frames_rx}")
    print(f"per period: {wall / ps.periods * 1e6:.1f} us")
    if args.profile:
        print("cProfile own time by component (10 s run; shares, profiling inflates small calls):")
        for comp, share in profile_breakdown(10.0, args.controller, args.record):
            print(f"  {comp:<48} {100 * share:5.1f} %")
    pick = statistics.median if args.median else min
    factor = ps.periods * 1e-3 / wall
    naive = args.duration / pick(naives)
    run_factor = plan.duration / pick(runs)
    # each ratio: the median of the rounds' own ratios (a round's parts run back to back)
    vs_naive = statistics.median(n / w for n, w in zip(naives, walls))
    runner_vs_loop = statistics.median((plan.duration / r) / (args.duration / w) for r, w in zip(runs, walls))
    ceiling = statistics.median(n / f for n, f in zip(naives, floors))
    print(f"runner ({RUNNER_PLAN.name}, {plan.duration:g} s, {args.controller} alone, no log): "
          f"{run_factor:.1f}x real time ({', '.join(f'{w:.2f}' for w in runs)} s)")
    print(f"naive tick (cantools, virtual bus, no physics, no E2E): {naive:.1f}x real time "
          f"({', '.join(f'{w:.2f}' for w in naives)} s)")
    print(f"bus floor (the naive tick's frames alone): {args.duration / pick(floors):.1f}x real time "
          f"({', '.join(f'{w:.2f}' for w in floors)} s): no loop over this bus beats {ceiling:.2f}x the naive tick")
    print(f"per round: vs_naive {', '.join(f'{n / w:.2f}' for n, w in zip(naives, walls))}; runner_vs_loop "
          f"{', '.join(f'{(plan.duration / r) / (args.duration / w):.2f}' for r, w in zip(runs, walls))}")
    print(f"realtime_factor={factor:.1f} naive_factor={naive:.1f} vs_naive={vs_naive:.2f} "
          f"runner_factor={run_factor:.1f} runner_vs_loop={runner_vs_loop:.2f} ceiling_vs_naive={ceiling:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
