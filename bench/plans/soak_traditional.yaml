name: soak_traditional
description: >
  bench/plans/soak_cyclic.yaml under the paper's traditional dissipation (the conventional drive,
  whose chopper request sends the returned energy to the braking resistor), with assertions that
  hold at any duration. Its request flaps, so its `braking` flag rises ~25 times a second: with
  a log (bench/soak_memory.py --log), the worst case for the memory a run's events cost.
duration: 4 h
seed: 1
pacing: lockstep
control_period: 1 ms
plant:
  set: paper
scenario:
  speed:
    - {at: 0 s, sine: {amplitude: 1.5 km/h, period: 60 s, cycles: 240, offset: 5 km/h}}
  steering:
    - repeat: 720
      segments:
        - {ramp_to: 25 deg, over: 3 s}
        - {hold: 2 s}
        - {return_to: 0 deg, over: 3 s}
        - {hold: 2 s}
        - {ramp_to: -25 deg, over: 3 s}
        - {hold: 2 s}
        - {return_to: 0 deg, over: 3 s}
        - {hold: 2 s}
controllers: [traditional]
assertions:
  - {max: u_dc_max, below: 12.2 V}
  - {max: P_rec, below: 10 W}
  - {time_above: P_rec, threshold: 0 W, at_least: 0.5 s}
  - {max: steer_angle, below: 26 deg}
  - {min: steer_angle, above: -26 deg}
  - {event: braking, at_least: 1}
  - {metric: E_R, above: 1 J}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
