name: fig9_self_alignment_30kmh
description: >
  Section 4.3, Fig. 9: a single self-alignment at 30 km/h: 180 deg at the steering wheel (9 deg
  road wheel) over 1 s, held 1 s, returned over 6 s (the paper's return time), under the LADRC on
  the paper's bus. Fig. 9b's figure is the gross captured share of the actuator's energy,
  capture_gross = E_rec_gross / E_steer (the paper: about 20 % above 20 km/h). With the model's
  kappa = 100 a 6 s return recovers almost nothing: the holding current's copper loss exceeds the
  shaft power until the last ~2 s; the limits below are the model's (docs/paper-comparison.md,
  which also shows kappa = 200 giving the paper's 20 % and 4.9 s). Per speed:
  hil sweep test_plans/paper/fig9_self_alignment_30kmh.yaml --param speed=10,20,30,40 km/h
duration: 9.2 s
seed: 1
pacing: lockstep
control_period: 1 ms
plant:
  set: paper
scenario:
  steering_wheel: true
  speed: 30 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 180 deg, over: 1 s}
    - {hold: 1 s}
    - {return_to: 0 deg, over: 6 s}    # 2.2 s .. 8.2 s
    - {hold: 1 s}
controllers: [ladrc]
assertions:
  # the SAT delivers its ~10 J (docs/model.md, energy scale) ...
  - {metric: E_SAT_ava, above: 7 J}
  # ... the machine brakes it (mechanical regeneration, T_e omega_m < 0) over the whole return ...
  - {time_above: regen, threshold: 0.5, window: [2.2 s, 8.2 s], at_least: 5 s}
  # ... but the DC side gains only while the back-EMF exceeds the resistive drop: the last ~1.8 s
  # of the 6 s (the paper: 4.8 s)
  - {time_above: P_rec, threshold: 0 W, window: [2.2 s, 8.2 s], at_least: 1 s}
  - {time_above: P_rec, threshold: 0 W, window: [2.2 s, 8.2 s], at_most: 3 s}
  # gross captured share of the actuator energy (model 0.72 %; the paper ~20 %)
  - {metric: capture_gross, above: 0.3 %}
  - {metric: capture_gross, below: 3 %}
  # net = gross: nothing for the chopper, the bus stays at the supply
  - {max: u_dc_max, below: 12.2 V}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J}
  # the wheel returns on the command; the ledger of eq (16) closes
  - {max: steer_angle, below: 9.5 deg}
  - {final: steer_angle, window: [9 s, end], below: 0.5 deg}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
