name: hands_off_return
description: >
  The driver steers the road wheel to 15 deg at 30 km/h, holds, and lets go of the steering wheel
  (release). The plant raises PlantSlow.DriverHandsOff; the ECU stops tracking SteerAngleCmd and
  returns the wheel itself at its active-return rate (20 deg/s road wheel), from the demand it was
  holding, and the return regenerates as on a driver's return. Bus laws hold the bus below the
  13.6 V chopper threshold; without one (dissipation) the chopper takes the excess.
duration: 4.2 s
seed: 1
scenario:
  speed: 30 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 15 deg, over: 1 s}
    - {hold: 1 s}
    - {release: true}
    - {hold: 2 s}
controllers: [ladrc, pi, dissipation]
assertions:
  # the plant tells the ECU the driver let go, from the release to the end
  - {max: hands_off, window: [0 s, 2.19 s], below: 0.5}
  - {min: hands_off, window: [2.2 s, end], above: 0.5}
  # the ECU returns the wheel on its own ramp, not as a step to 0: 0.3 s in, still above 7 deg
  # (model: ~9.5 deg), centred by the end
  - {min: steer_angle, window: [2.2 s, 2.5 s], above: 7 deg}
  - {final: steer_angle, window: [3.5 s, end], below: 0.5 deg}
  # the bus laws hold the bus below the chopper threshold (model: LADRC 12.72 V, PI 13.14 V)
  - {max: u_dc_max, below: 13.6 V, controller: [ladrc, pi]}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J, controller: [ladrc, pi]}
  - {compare: u_dc_max, controller: ladrc, below: pi}
  # without a bus law the chopper fires (model: 13.95 V, E_R 2.2 J)
  - {max: u_dc_max, above: 13.6 V, controller: dissipation}
  - {metric: E_R, above: 0.5 J, controller: dissipation}
  # the return regenerates: gross recovered energy (model: ~8 J of ~17.6 J available)
  - {metric: E_rec_gross, above: 5 J}
  - {event: controller_fault, at_most: 0}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
