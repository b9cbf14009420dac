name: must_fail_dissipation_bus
description: >
  Must FAIL: the dissipation baseline (steering loop only, no bus control) on the return-to-center
  manoeuvre of test_plans/return_to_center.yaml cannot keep the bus below 13.6 V: the chopper fires.
  Kept under tests/plans/ to prove that verdicts can fail (tests/plans/test_runner.py).
duration: 4 s
seed: 1
scenario:
  speed: 30 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 9 deg, over: 1 s}
    - {hold: 1 s}
    - {return_to: 0 deg, over: 0.35 s}
    - {hold: 1.45 s}
controllers: dissipation
assertions:
  - {max: u_dc_max, below: 13.6 V}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J}
  - {metric: ledger_residual_rel, below: 0.1 %}
