"""The named quantities the plant, the ECU and the harness exchange, whatever the CAN matrix.

An I/O map (hil.contract._map) binds each to a message and signal of a DBC. A quantity has one
native unit, the unit the nodes hand it over in (the plant's sensors publish the steering angle
in deg and the vehicle speed in km/h, so those are native here); the map converts to the unit of
the DBC signal. `sender` is the node that puts it on the bus.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Quantity:
    name: str
    sender: str  # "plant", "ecu" or "harness"
    unit: str  # native unit ("-" for counts, flags and states)
    dimension: str  # as hil.plans' units name it (voltage, current, angle, ...)
    low: float  # the range a signal carrying it must hold, native unit
    high: float
    doc: str
    integer: bool = False


def _q(name: str, sender: str, unit: str, dimension: str, low: float, high: float, doc: str,
       integer: bool = False) -> Quantity:
    return Quantity(name, sender, unit, dimension, low, high, doc, integer)


QUANTITIES: dict[str, Quantity] = {q.name: q for q in (
    # the plant's sensors and state (plant -> ECU)
    _q("bus_voltage", "plant", "V", "voltage", 0.0, 20.0, "DC-link voltage u_dc, measured"),
    _q("current_q", "plant", "A", "current", -40.0, 40.0, "q-axis current i_q, measured"),
    _q("current_d", "plant", "A", "current", -40.0, 40.0, "d-axis current i_d, measured"),
    _q("motor_speed", "plant", "rad/s", "angular_rate", -200.0, 200.0, "mechanical rotor speed omega_m"),
    _q("steer_angle", "plant", "deg", "angle", -90.0, 90.0, "road-wheel steering angle delta_f, measured"),
    _q("steer_angle_cmd", "plant", "deg", "angle", -90.0, 90.0,
       "the driver's demand as a road-wheel angle"),
    _q("vehicle_speed", "plant", "km/h", "speed", 0.0, 200.0, "vehicle speed"),
    _q("brake_duty", "plant", "-", "ratio", 0.0, 1.0, "braking-chopper duty cycle"),
    _q("hands_off", "plant", "-", "dimensionless", 0, 1, "1 while the driver has let go of the wheel", True),
    _q("plant_state", "plant", "-", "dimensionless", 0, 3, "0 init, 1 run, 2 safe state, 3 fault", True),
    _q("fault_flags", "plant", "-", "dimensionless", 0, 255,
       "bit 0 cmd_timeout, 1 e2e_error, 2 overvoltage, 3 overspeed, 4 safe_state, 5 lockstep_timeout, "
       "6 diode_conduction, 7 source_lost", True),
    _q("cmd_timeout_count", "plant", "-", "dimensionless", 0, 255, "periods without a valid command", True),
    _q("e2e_error_count", "plant", "-", "dimensionless", 0, 255, "E2E errors of the plant's receivers", True),
    # the ECU's command (ECU -> plant)
    _q("command_mode", "ecu", "-", "dimensionless", 0, 2, "0 gates off, 1 voltage mode, 2 current mode", True),
    _q("voltage_d_ref", "ecu", "V", "voltage", -12.0, 12.0, "d-axis voltage reference u_d* (voltage mode)"),
    _q("voltage_q_ref", "ecu", "V", "voltage", -12.0, 12.0, "q-axis voltage reference u_q* (voltage mode)"),
    _q("current_q_ref", "ecu", "A", "current", -40.0, 40.0, "q-axis current reference i_q* (current mode)"),
    _q("brake_request", "ecu", "-", "dimensionless", 0, 1,
       "1: the plant closes the braking chopper for the period (100 % duty, besides eq (17) above U_br); "
       "optional, a matrix without it never requests", True),
    _q("seq_echo", "ecu", "-", "dimensionless", 0, 15,
       "the counter of the tick message this command answers (lockstep pairing by echo)", True),
    # the ECU's status (ECU -> plant, harness)
    _q("leso_disturbance", "ecu", "V^2/s^2", "dimensionless", -3e8, 3e8,
       "LADRC observer's total disturbance z3 (0 for controllers without one)"),
    _q("leso_bus_voltage", "ecu", "V", "voltage", 0.0, 20.0, "the observer's estimate of u_dc"),
    _q("derating", "ecu", "-", "dimensionless", 0, 1, "1 while a protection overrides the bus law", True),
    _q("controller_state", "ecu", "-", "dimensionless", 0, 4, "0 init, 1 run, 2 regen, 3 derating, 4 fault",
       True),
    _q("controller_type", "ecu", "-", "dimensionless", 0, 5,
       "0 ladrc, 1 pi, 2 pid, 3 dissipation, 4 other, 5 traditional", True),
    # the harness's run control (harness -> plant and ECU)
    _q("run_control", "harness", "-", "dimensionless", 0, 3, "0 idle, 1 start, 2 stop, 3 reset", True),
    _q("pacing_mode", "harness", "-", "dimensionless", 0, 1, "0 lockstep, 1 realtime", True),
    _q("seed", "harness", "-", "dimensionless", 0, 65535, "the run's noise seed", True),
    _q("protocol_version", "harness", "-", "dimensionless", 0, 255, "the run protocol's version", True),
)}

# what a node needs on its matrix: the plant must be able to send these and receive those
PLANT_SENDS = ("bus_voltage", "current_q", "current_d", "motor_speed", "steer_angle", "plant_state")
ECU_COMMAND = ("command_mode",)  # plus voltage_d_ref and voltage_q_ref, or current_q_ref
