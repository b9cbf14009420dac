"""The ECU's brake-chopper request as a recorded channel: a plan asserts on the quantity
(brake_request) and on its DBC signal (BrakeChopperRequest), and the log's /plant/truth carries
the request the plant applied."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.logs import open_log
from hil.plans import RunOptions, load_plan, run_plan

PLAN = """\
name: brake_request_channel
duration: 3 s
seed: 1
pacing: lockstep
control_period: 1 ms
plant:
  set: paper
scenario:
  steering_wheel: true
  speed: 40 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 180 deg, over: 1 s}
    - {hold: 0.6 s}
    - {return_to: 0 deg, over: 0.4 s}
    - {hold: 0.8 s}
controllers: [traditional, ladrc]
assertions:
  - {max: brake_request, equals: 1, controller: traditional}
  - {max: BrakeChopperRequest, window: [0 s, 1.8 s], equals: 0, controller: traditional}
  - {time_above: BrakeChopperRequest, threshold: 0.5, window: [1.8 s, end], above: 20 ms, controller: traditional}
  - {max: brake_request, equals: 0, controller: ladrc}
"""


def test_a_plan_asserts_on_the_request_and_the_log_shows_it(tmp_path: Path) -> None:
    path = tmp_path / "brake_request_channel.yaml"
    path.write_text(PLAN)
    res = run_plan(load_plan(path), RunOptions(log_dir=tmp_path / "logs"))
    by = {r.controller: r for r in res.runs}
    for r in res.runs:
        assert r.verdict == "pass", [(a.name, a.status, a.value, a.detail) for a in r.results]
    assert len(by["traditional"].results) == 3 and len(by["ladrc"].results) == 1
    truth = open_log(by["traditional"].log).truth()
    assert set(np.unique(truth["brake_request"]).tolist()) == {0, 1}  # the request as the plant applied it
    assert not np.any(open_log(by["ladrc"].log).truth()["brake_request"])
