name: fig8_cyclic_1800s
description: >
  Section 4.3, Figs. 7 and 8: 1800 s of low-speed cyclic steering (vehicle 3.5-6.5 km/h, command
  within +-25 deg, repeated steer / hold / return) under the dissipation baseline, PI, PID and LADRC.
  Not run by CI: ~7 min in lockstep without logs (4 x 1800 s), ~18.5 min and 2.8 GB of MCAP logs
  with them (docs/paper-comparison.md). CI runs fig8_cyclic_60s.yaml, the first minute of this scenario,
  through tests/plans/test_paper_plans.py. Run: hil run test_plans/paper/fig8_cyclic_1800s.yaml
duration: 1800 s
seed: 1
pacing: lockstep
control_period: 1 ms
plant:
  set: paper
scenario:
  # 3.5-6.5 km/h, one speed period per three steering cycles: the 60 s pattern repeats exactly
  speed:
    - {at: 0 s, sine: {amplitude: 1.5 km/h, period: 60 s, cycles: 30, offset: 5 km/h}}
  # repeated steer / hold / return within +-25 deg; returns at the steer-out rate (8.3 deg/s),
  # well inside the actuator's ~27 deg/s base speed (docs/paper-comparison.md, Fig. 7/8)
  steering:
    - repeat: 90
      segments:
        - {ramp_to: 25 deg, over: 3 s}
        - {hold: 2 s}
        - {return_to: 0 deg, over: 3 s}
        - {hold: 2 s}
        - {ramp_to: -25 deg, over: 3 s}
        - {hold: 2 s}
        - {return_to: 0 deg, over: 3 s}
        - {hold: 2 s}
controllers: [dissipation, pi, pid, ladrc, traditional]
assertions:
  # the recovered power never exceeds what the 20 W LV load takes: the bus stays at the supply's
  # 12 V, no bus law has anything to do and the chopper never fires (but for the traditional
  # drive, which fires it on purpose)
  - {max: u_dc_max, below: 12.2 V}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J, controller: [dissipation, pi, pid, ladrc]}
  - {event: braking, at_most: 0, controller: [dissipation, pi, pid, ladrc]}
  # Fig. 8: pulses of gross recovered power, all below the paper's 10 W "secondary" level
  # (model peak ~5 W; the paper's 50 W pulses are out of reach at 5 km/h, see the comparison)
  - {max: P_rec, below: 10 W}
  - {max: P_rec, above: 2 W}
  # pulses, not a continuous flow: DC-side recovery in 270-450 s of the 1800 s (model: 20 % of the time)
  - {time_above: P_rec, threshold: 0 W, at_least: 270 s}
  - {time_above: P_rec, threshold: 0 W, at_most: 450 s}
  - {event: regen, at_least: 180}
  # cumulative gross recovered energy (model: 20.2 J per 60 s), the same for all five strategies:
  # with nothing to regulate, the bus laws, the dissipation baseline and the traditional drive
  # (the same steering) recover alike
  - {metric: E_rec_gross, above: 450 J}
  - {compare: E_rec_gross, equals: dissipation, tol: 10 J}
  # the pulses repeat to the end: recovery in the last minute as in the first
  - {time_above: P_rec, threshold: 1 W, window: [0 s, 60 s], at_least: 5 s}
  - {time_above: P_rec, threshold: 1 W, window: [1740 s, end], at_least: 5 s}
  # Fig. 8's claims. Every recovery strategy retains energy in each return (its E_R is 0 above, so
  # what it recovers it keeps; model: 2.9-3.9 J a return); the traditional drive sends the same
  # returned energy to the braking resistor in each return and retains about 0 J (model: -0.12 J
  # per minute, the chopper control's estimate of the returned power being a little high)
  - {integral: P_rec, each: return, above: 2 J}
  - {integral: P_R, each: return, above: 2 J, controller: traditional}
  - {metric: E_rec_net, above: 450 J, controller: [dissipation, pi, pid, ladrc]}
  - {metric: E_rec_net, equals: 0 J, tol: 10 J, controller: traditional}
  # LADRC against PI as the model finds it: the same retained energy (the bus never leaves 12 V,
  # no bus law acts); the paper's "PI mainly low-amplitude pulses" is not reproduced
  # (docs/paper-comparison.md)
  - {compare: E_rec_net, controller: ladrc, equals: pi, tol: 5 J}
  # the wheel follows the +-25 deg command; the ledger of eq (16) closes
  - {max: steer_angle, below: 26 deg}
  - {min: steer_angle, above: -26 deg}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
