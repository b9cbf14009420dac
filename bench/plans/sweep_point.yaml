name: sweep_point
description: >
  A sweep point's size for bench/sweep_engines.py: the 4 s return to center at 30 km/h of
  test_plans/return_to_center.yaml under the LADRC (about a second of wall time here), one assertion.
duration: 4 s
seed: 1
pacing: lockstep
control_period: 1 ms
plant:
  set: paper
scenario:
  speed: 30 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 9 deg, over: 1 s}
    - {hold: 1 s}
    - {return_to: 0 deg, over: 0.35 s}
    - {hold: 1.45 s}
controllers: ladrc
assertions:
  - {max: u_dc_max, below: 13.6 V}
