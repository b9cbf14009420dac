name: return_to_center
description: >
  The paper's return-to-center regenerative manoeuvre (section 4.2) at 30 km/h: steer the road wheel
  to 9 deg (180 deg at the steering wheel, i_s = 20), hold, then the driver returns it on a 0.35 s
  ramp, faster than the bench supply + 20 W LV load can absorb the recovered power. The LADRC must
  hold the bus below the 13.6 V braking-chopper threshold, so the chopper never fires (E_R = 0),
  and the energy ledger of eq (16) must close.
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
  - {metric: E_R, equals: 0 J, tol: 1e-9 J}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: E_rec_gross, above: 0.5 J}
  - {max: steer_angle, below: 9.5 deg}
  - {bus: e2e_errors, at_most: 0}
  - {metric: cmd_timeouts, equals: 0}
