name: fault_duplicate_command
description: Every EcuCommand sent twice for 50 ms; the second copy is an E2E REPEATED frame, counted and ignored; the commands stay valid, so no safe state.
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
  - {at: 1.0 s, duration: 50 ms, kind: duplicate, message: command, name: dup}
assertions:
  - {bus: e2e_errors, message: command, at_least: 40}
  - {event: safe_state, at_most: 0}
  - {metric: cmd_timeouts, equals: 0}
