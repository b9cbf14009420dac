name: fault_silence_controller
description: The controller falls silent for 100 ms; the plant raises cmd_timeout, enters its documented safe state (current mode, i_q* = 0) within 3 periods, and leaves it when commands resume.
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
  - {at: 1.0 s, duration: 100 ms, kind: silence_controller, name: silent}
assertions:
  - {event: cmd_timeout, after_fault: silent, within: 4 periods}
  - {event: safe_state, after_fault: silent, within: 4 periods}
  - {metric: safe_state_entries, equals: 1}
  - {max: plant_state, window: [1.2 s, end], below: 2}
  - {max: u_dc_max, below: 13.6 V}
