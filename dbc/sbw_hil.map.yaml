# The default I/O map: the sbw-hil quantities on dbc/sbw_hil.dbc (docs/ecu-integration.md).
# Every message carries AUTOSAR E2E Profile 2 at its standard layout (CRC byte 0, counter in the
# low nibble of byte 1) with the DataIDList of the DBC attribute E2E_DataIDList.
dbc: sbw_hil.dbc
nodes: {plant: PLANT, ecu: ECU, harness: HARNESS}
messages:
  HarnessControl:
    role: control
    protection: {profile: P02}
    signals:
      RunControl: run_control
      Pacing: pacing_mode
      Seed: seed
      ProtocolVersion: protocol_version
  PlantFast:
    role: tick
    protection: {profile: P02}
    signals:
      PlantFast_State: plant_state
      BusVoltage: bus_voltage
      CurrentQ: current_q
      CurrentD: current_d
      MotorSpeed: motor_speed
  EcuCommand:
    role: command
    pairing: echo
    protection: {profile: P02}
    signals:
      SeqEcho: seq_echo
      VoltageDRef: voltage_d_ref
      VoltageQRef: voltage_q_ref
      CurrentQRef: current_q_ref
      CommandMode: command_mode
      BrakeChopperRequest: brake_request
  PlantSlow:
    protection: {profile: P02}
    signals:
      PlantState: plant_state
      SteerAngle: steer_angle
      SteerAngleCmd: steer_angle_cmd
      VehicleSpeed: vehicle_speed
      BrakeDuty: brake_duty
      DriverHandsOff: hands_off
  EcuStatus:
    role: ecu_status
    protection: {profile: P02}
    signals:
      ControllerState: controller_state
      Derating: derating
      LesoDisturbance: leso_disturbance
      LesoBusVoltage: leso_bus_voltage
      ControllerType: controller_type
  PlantStatus:
    role: plant_status
    protection: {profile: P02}
    signals:
      FaultFlags: fault_flags
      CmdTimeoutCount: cmd_timeout_count
      E2eErrorCount: e2e_error_count
