name: fig5_return_to_center
description: >
  Section 4.2, Figs. 5 and 6: the return-to-center regenerative manoeuvre, LADRC against PI (the
  paper's pair), PID and the dissipation baseline (no bus law) on the same scenario. 180 deg at the
  steering wheel (9 deg road wheel), held 1 s, returned on a 0.4 s ramp at 40 km/h on the paper's
  bus (bench supply that cannot sink + 20 W LV load, 4700 uF). The paper gives neither speed nor
  return time for Fig. 5; this is the scenario in which the recovered power exceeds what the LV side
  absorbs, so that without a bus law the chopper fires (docs/paper-comparison.md). Limits come from
  that comparison: the model's values with a margin, the paper's where it and the model agree.
duration: 4 s
seed: 1
pacing: lockstep
control_period: 1 ms
plant:
  set: paper
scenario:
  steering_wheel: true
  speed: 40 km/h
  steering:
    - {hold: 0.2 s}
    - {ramp_to: 180 deg, over: 1 s}
    - {hold: 1 s}
    - {return_to: 0 deg, over: 0.4 s}   # 2.2 s .. 2.6 s: the regenerative interval
    - {hold: 1.4 s}
controllers: [ladrc, pi, pid, dissipation, traditional]
assertions:
  # Fig. 5a: every bus law stays below the 13.6 V braking threshold; the chopper never fires
  - {max: u_dc_max, below: 13.6 V, controller: [ladrc, pi, pid]}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J, controller: [ladrc, pi, pid]}
  - {event: braking, at_most: 0, controller: [ladrc, pi, pid]}
  # the LADRC peak stays below the paper's 12.9-13.0 V (model: 12.80 V)
  - {max: u_dc_max, below: 13.0 V, controller: ladrc}
  # "PI worse": the LADRC peaks lower than PI (model: 0.30 V lower) and PID (0.16 V)
  - {compare: u_dc_max, controller: ladrc, below: pi}
  - {compare: u_dc_max, controller: ladrc, below: pid}
  # the bus does not sag during the return, and is back in 12 V +- 0.2 V within 0.5 s of the
  # return's start (model: 0.35 s; the LADRC holds 12.6 V while it burns the excess in the stator)
  - {min: u_dc, window: [2.2 s, end], above: 11.8 V}
  - {settling: u_dc, target: 12 V, band: 0.2 V, after: 2.2 s, at_most: 0.5 s, controller: [ladrc, pi, pid]}
  # without a bus law the recovered power the LV side cannot absorb goes to the chopper
  - {max: u_dc_max, above: 13.6 V, controller: dissipation}
  - {metric: E_R, above: 0.5 J, controller: dissipation}
  # Fig. 5b: i_q within the holding current (the bus law never brakes harder than the steering asks)
  - {max: i_q, window: [2.2 s, end], below: 10 A}
  - {min: i_q, window: [2.2 s, end], above: -2.5 A}
  # Fig. 5c: available SAT power (eq (14)) above the recovered power; the bus laws recover less
  # peak power than the dissipation baseline because they refuse what the bus cannot absorb
  - {metric: P_SAT_ava_peak, above: 45 W}
  - {metric: P_rec_peak, below: 32 W, controller: [ladrc, pi, pid]}
  - {metric: P_rec_peak, above: 32 W, controller: [dissipation, traditional]}
  # Fig. 5d: the LESO's total disturbance z3 changes sign in the regenerative interval only
  - {min: leso_disturbance, window: [0.5 s, 2.15 s], above: 0, controller: ladrc}
  - {min: leso_disturbance, window: [2.2 s, 2.8 s], below: -100000, controller: ladrc}
  # the net recovered energy is the same with or without the bus law (within 0.3 J of 5 J):
  # what the LADRC buys is an idle chopper, not more energy (docs/controllers.md)
  - {metric: E_rec_net, above: 4 J, controller: [ladrc, pi, pid, dissipation]}
  - {compare: E_rec_net, controller: ladrc, equals: dissipation, tol: 0.3 J}
  # ... and LADRC against PI as the model finds it: the same net energy, a lower peak (above)
  - {compare: E_rec_net, controller: ladrc, equals: pi, tol: 0.3 J}
  # the paper's traditional dissipation (Fig. 8, introduction): the same return, its returned
  # energy burnt in the braking resistor below U_br, so it retains about 0 J; the chopper keeps
  # the bus lower than any bus law does (model: 12.65 V, 6.6 J into the resistor, net -0.06 J)
  - {metric: E_rec_net, equals: 0 J, tol: 0.3 J, controller: traditional}
  - {integral: P_R, each: return, above: 4 J, controller: traditional}
  - {max: u_dc_max, below: 13.0 V, controller: traditional}
  # every strategy regenerates in the return window (gross: what the recovery strategies retain
  # is E_rec_net above, one return here; the traditional drive burns it)
  - {integral: P_rec, each: return, above: 4 J}
  # Fig. 6 / housekeeping: the wheel follows the command, the ledger of eq (16) closes, the bus is clean
  - {max: steer_angle, below: 9.5 deg}
  - {final: steer_angle, window: [3.5 s, end], below: 0.5 deg}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {metric: e2e_errors, equals: 0}
  - {metric: cmd_timeouts, equals: 0}
