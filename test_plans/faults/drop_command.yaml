name: fault_drop_command
description: EcuCommand frames lost for 10 ms during the hold; the plant must count the missing commands, enter its safe state after 3 periods and resume.
duration: 2.5 s
seed: 3
scenario:
  speed: 30 km/h
  steering:
    - {hold: 0.1 s}
    - {ramp_to: 6 deg, over: 0.6 s}
    - {hold: 1.0 s}
    - {return_to: 0 deg, over: 0.5 s}
    - {hold: 0.3 s}
controllers: ladrc
faults:
  - {at: 1.0 s, duration: 10 ms, kind: drop, message: command, name: lost}
assertions:
  - {event: cmd_timeout, after_fault: lost, within: 4 periods}
  - {event: safe_state, after_fault: lost, within: 4 periods}
  - {event: safe_state, window: [0 s, 0.99 s], at_most: 0}
  - {metric: cmd_timeouts, equals: 1}
  - {bus: e2e_errors, message: command, at_least: 1}
  - {max: u_dc_max, below: 13.6 V}
