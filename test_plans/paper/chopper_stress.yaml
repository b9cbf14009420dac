name: chopper_stress
description: >
  Section 4.2's protection case: the Fig. 5 manoeuvre (180 deg at the steering wheel, 0.4 s return
  at 40 km/h) on a bus that can absorb almost nothing: the bench supply alone (it cannot sink, no
  LV load: P_L = 0 W) and an aged 1000 uF DC link (0.02 J between 12 and 13.6 V). Every strategy
  must now use the braking chopper; the harness must report it (braking and overvoltage events,
  E_R > 0), the chopper must hold the bus for the bus laws, and nothing may trip (no ECU fault, no
  safe state). Limits from docs/paper-comparison.md.
duration: 4 s
seed: 1
pacing: lockstep
control_period: 1 ms
plant:
  set: paper
  overrides:
    bus.P_L: 0 W
    bus.C_dc: 1000 uF
scenario:
  steering_wheel: true
  speed: 40 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 180 deg, over: 1 s}
    - {hold: 1 s}
    - {return_to: 0 deg, over: 0.4 s}
    - {hold: 1.4 s}
controllers:
  - ladrc
  - pi
  - pid
  - dissipation
  # the LADRC with a wider voltage loop, still within the paper's 3 omega_c <= omega_o (section 3):
  # Table 3's omega_c = 100 rad/s was chosen for 4700 uF; on 1000 uF it leaves more to the chopper
  # than PI and PID, this does not (docs/paper-comparison.md)
  - {name: ladrc, label: ladrc_wide, overrides: {omega_c: 200, omega_o: 600}}
assertions:
  # the chopper engages for every strategy and the harness says so
  - {event: braking, at_least: 1}
  - {event: overvoltage, at_least: 1}
  - {metric: E_R, above: 0.01 J}
  - {time_above: u_dc, threshold: 13.6 V, above: 0 s}
  # with a bus law the chopper is a short last resort (model: E_R 0.13-0.58 J, <= 65 ms above
  # 13.6 V, peak <= 14.1 V: the chopper reaches full duty 0.5 V above U_br)
  - {metric: E_R, below: 1.5 J, controller: [ladrc, pi, pid]}
  - {time_above: u_dc, threshold: 13.6 V, at_most: 150 ms, controller: [ladrc, pi, pid]}
  - {max: u_dc_max, below: 14.5 V, controller: [ladrc, pi, pid]}
  - {compare: E_R, below: dissipation}
  # the ranking is a matter of the voltage-loop bandwidth: Table 3's LADRC lets ~4x more into the
  # resistor than PI (model: 0.58 J vs 0.15 J), the wider one less than PI and PID (model: 0.04 J)
  - {compare: E_R, controller: ladrc, above: pi}
  - {compare: E_R, controller: ladrc_wide, below: pi}
  - {compare: E_R, controller: ladrc_wide, below: pid}
  - {metric: E_R, below: 0.1 J, controller: ladrc_wide}
  # without one, the 10 ohm resistor takes everything recovered (model: E_R 6.6 J of 6.6 J gross,
  # net ~0 J) and the bus rises until u_dc^2 / R_L matches the ~38 W recovered (model: 19.2 V),
  # still under the ECU's 20 V fault limit
  - {metric: E_R, above: 4 J, controller: dissipation}
  - {metric: E_rec_net, below: 0.2 J, controller: dissipation}
  - {max: u_dc_max, above: 16 V, controller: dissipation}
  - {max: u_dc_max, below: 20 V, controller: dissipation}
  # nothing trips, the wheel still returns on the command, the ledger (E_R included) closes
  - {event: controller_fault, at_most: 0}
  - {event: safe_state, at_most: 0}
  - {event: diode_conduction, at_most: 0}
  - {max: steer_angle, below: 9.5 deg}
  - {final: steer_angle, window: [3.5 s, end], below: 0.5 deg}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
