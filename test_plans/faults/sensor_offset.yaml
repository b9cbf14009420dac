name: fault_sensor_offset
description: The bus-voltage sensor reads 0.5 V high for 0.5 s; the published BusVoltage shows it while the truth stays near 12 V (the bench supply holds it), the controller keeps answering, and the plant never trips.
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
  - {at: 0.8 s, duration: 0.5 s, kind: sensor_offset, signal: bus_voltage, value: 0.5 V, name: offset}
assertions:
  - {mean: bus_voltage, window: [0.9 s, 1.25 s], above: 12.3 V}
  - {mean: u_dc, window: [0.9 s, 1.25 s], below: 12.1 V}
  - {event: safe_state, at_most: 0}
  - {max: u_dc_max, below: 13.6 V}
