name: soak_cyclic
description: >
  A soak: Fig. 8's low-speed cyclic steering (test_plans/paper/fig8_cyclic_1800s.yaml) repeated
  without end under the LADRC, with assertions over the whole run only, so that any duration is
  valid. bench/soak_memory.py runs it for 60 s and for 4 h (duration replaced) and compares the
  peak memory of the two runs.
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
controllers: [ladrc]
assertions:
  - {max: u_dc_max, below: 12.2 V}
  - {max: P_rec, below: 10 W}
  - {mean: u_dc, below: 12.2 V}
  - {time_above: P_rec, threshold: 0 W, at_least: 0.5 s}
  - {time_above: P_rec, threshold: 1 W, continuous: true, at_least: 0.1 s}
  - {max: steer_angle, below: 26 deg}
  - {min: steer_angle, above: -26 deg}
  - {final: delta_f, below: 26 deg}
  - {event: braking, at_most: 0}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
