name: ladrc_bus_hold
description: >
  The question a sweep answers (docs/sweeps.md): does the LADRC hold the DC bus below the 13.6 V
  braking threshold on the return-to-center manoeuvre of Fig. 5, whatever the capacitance, speed,
  stator temperature, return time and sensor noise? The manoeuvre of
  test_plans/paper/fig5_return_to_center.yaml (180 deg at the steering wheel, held 1 s, returned
  on a 0.4 s ramp, the paper's bus) under the LADRC alone, with only the claims that should hold
  at every point: the bus below U_br, the chopper idle, the ledger closed, the bus clean. Sweep it
  over plant.overrides.bus.C_dc, speed, plant.overrides.pmsm.R_s, scenario.steering.3.over and seed.
duration: 4 s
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
    - {hold: 1 s}
    - {return_to: 0 deg, over: 0.4 s}   # scenario.steering.3.over: the return time
    - {hold: 1.4 s}
controllers: [ladrc]
assertions:
  - {max: u_dc_max, below: 13.6 V}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J}
  - {event: braking, at_most: 0}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
