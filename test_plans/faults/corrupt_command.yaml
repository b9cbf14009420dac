name: fault_corrupt_command
description: The CRC byte of every EcuCommand corrupted for 10 ms; each frame fails its E2E check (WRONGCRC), the command is missing, the plant enters its safe state after 3 periods.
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
  - {at: 1.0 s, duration: 10 ms, kind: corrupt, message: command, what: crc, name: bad_crc}
assertions:
  - {bus: e2e_errors, message: command, at_least: 10}
  - {event: e2e_error, after_fault: bad_crc, within: 1 periods}
  - {event: safe_state, after_fault: bad_crc, within: 4 periods}
  - {event: safe_state, window: [0 s, 0.99 s], at_most: 0}
