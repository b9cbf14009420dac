name: wait_for_return
description: >
  Plans for a free-running ECU wait for what it does instead of assuming when it is done. At
  30 km/h the driver steers the road wheel to 10 deg, holds, and lets go; the ECU returns the wheel
  itself at its own rate. The scenario waits until the measured angle is back within 0.5 deg
  (at most 2 s), whenever that is, then runs a second manoeuvre to -8 deg and back; the segments
  after the wait are shifted by the time it took. Every reference controller passes.
duration: 6 s
seed: 1
scenario:
  speed: 30 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 10 deg, over: 0.8 s}
    - {hold: 0.5 s}
    - {release: true}
    # the return takes the ECU's time (model: about 0.5 s); the wait began at 1.5 s
    - {wait_until: steer_angle, abs: true, below: 0.5 deg, timeout: 2 s}
    - {hold: 0.3 s}
    - {ramp_to: -8 deg, over: 0.8 s}
    - {hold: 0.5 s}
    - {return_to: 0 deg, over: 0.8 s}
    - {hold: 0.5 s}
controllers: [ladrc, pi, pid, dissipation]
assertions:
  # the ECU keeps reporting while the scenario waits, and its commands never stop
  - {arrives: ecu_status, window: [1.5 s, 2 s], at_least: 40}
  - {bus: timeouts, message: command, at_most: 0}
  # the second manoeuvre waited for the return (without the wait it would be at -4.5 deg by 2.25 s),
  # then ran: to -8 deg, and back to centre by the end
  - {min: steer_angle, window: [1.5 s, 2.25 s], above: -1 deg}
  - {min: steer_angle, below: -7.5 deg}
  - {max: steer_angle, window: [5.5 s, end], below: 0.5 deg}
  - {min: steer_angle, window: [5.5 s, end], above: -0.5 deg}
  - {max: u_dc_max, below: 13.6 V, controller: [ladrc, pi, pid]}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
