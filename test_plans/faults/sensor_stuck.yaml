name: fault_sensor_stuck
description: The motor-speed sensor sticks at 0 rad/s for 0.3 s during the hold; the published MotorSpeed is frozen while the truth moves, and the bus stays below the chopper threshold.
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
  - {at: 0.9 s, duration: 0.3 s, kind: sensor_stuck, signal: motor_speed, value: 0 rad/s, name: stuck}
assertions:
  - {max: motor_speed, window: [0.91 s, 1.19 s], at_most: 0 rad/s}
  - {min: motor_speed, window: [0.91 s, 1.19 s], at_least: 0 rad/s}
  - {event: safe_state, at_most: 0}
  - {max: u_dc_max, below: 13.6 V}
