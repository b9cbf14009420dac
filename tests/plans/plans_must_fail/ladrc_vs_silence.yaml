name: must_fail_silence_unnoticed
description: >
  Must FAIL: asserts that a 50 ms controller silence goes unnoticed, which the plant's command
  timeout must contradict (cmd_timeouts >= 1, safe state entered).
duration: 1.5 s
scenario:
  speed: 20 km/h
  steering:
    - {ramp_to: 4 deg, over: 0.5 s}
    - {hold: 1 s}
controllers: ladrc
faults:
  - {at: 0.8 s, duration: 50 ms, kind: silence_controller}
assertions:
  - {metric: cmd_timeouts, equals: 0}
  - {event: safe_state, at_most: 0}
