name: fault_delay_command
description: Every EcuCommand delayed by 2 ms for 20 ms; in lockstep each late answer is stale (its SeqEcho answers an older PlantFast), so the plant runs without a valid command and enters its safe state.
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
  - {at: 1.0 s, duration: 20 ms, kind: delay, message: command, by: 2 ms, name: late}
assertions:
  - {metric: stale_commands, at_least: 1}
  - {event: safe_state, after_fault: late, within: 5 periods}
  - {event: safe_state, window: [0 s, 0.99 s], at_most: 0}
  - {max: u_dc_max, below: 13.6 V}
