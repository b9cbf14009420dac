name: fault_capacitance_drop
description: The DC-link capacitance falls to 1000 uF (aged capacitor) before the return; the bus is five times stiffer to disturb, the LADRC must still hold it below 13.6 V and the ledger must stay closed.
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
  - {at: 1.0 s, kind: capacitance, value: 1000 uF, name: aged}
assertions:
  - {max: u_dc_max, below: 13.6 V}
  - {metric: ledger_residual_rel, below: 0.1 %}
  - {event: safe_state, at_most: 0}
