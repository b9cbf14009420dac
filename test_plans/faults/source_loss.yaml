name: fault_source_loss
description: The bench supply is disconnected during the regenerative return; with no source the recovered energy and the 20 W load are all the bus has. The harness sees source_lost; the LADRC keeps the bus below the chopper threshold.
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
  - {at: 1.7 s, duration: 0.2 s, kind: source_loss, name: no_supply}
assertions:
  - {event: source_lost, after_fault: no_supply, within: 2 periods}
  - {max: u_dc_max, below: 13.6 V}
  - {metric: E_R, equals: 0 J, tol: 1e-9 J}
