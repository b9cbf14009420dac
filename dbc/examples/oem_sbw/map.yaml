# The sbw-hil quantities on an example OEM matrix (README.md here): other IDs and names, CAN FD,
# Motorola and multiplexed signals, a 29-bit ID, E2E P05 and P01, a rolling counter, no E2E.
dbc: oem_sbw.dbc
nodes: {plant: VDM, ecu: SBW_ECU, harness: HIL_MASTER}
messages:
  HIL_RunControl:
    role: control
    protection: {profile: P05, data_id: 0x01F0}
    signals:
      HIL_RunCmd: run_control
      HIL_PacingMode: pacing_mode
      HIL_Seed: seed
      HIL_ProtocolVer: protocol_version
  VDM_SteerActuatorState:
    role: tick
    protection: {profile: P05, data_id: 0x01A0}   # CRC16 bytes 0-1, counter 0..255 byte 2
    signals:
      VDM_ActuatorState: plant_state
      VDM_DcLinkVoltage: bus_voltage             # mV (the DBC's unit)
      VDM_PhaseCurrentQ: current_q
      VDM_PhaseCurrentD: current_d
      VDM_RotorSpeed: motor_speed                # rpm
  SBW_ActuatorCmd:
    role: command
    pairing: echo                                # SBW_TickEcho = the tick's P05 counter
    protection: {profile: P01, data_id: 0x01A4}   # CRC8 byte 0, counter 0..14 low nibble of byte 1
    signals:
      SBW_TickEcho: seq_echo
      SBW_CmdMode: command_mode
      SBW_VoltDRef: voltage_d_ref                # mV
      SBW_VoltQRef: voltage_q_ref                # mV
      SBW_CurrQRef: current_q_ref
  VDM_SteerAngleState:
    protection: {counter: VDM_SteerAngleState_Cnt}
    signals:
      VDM_SteerAngle: steer_angle
      VDM_SteerAngleReq: steer_angle_cmd
      VDM_VehicleSpeed: vehicle_speed
      VDM_ChopperDuty: {quantity: brake_duty, unit: "%"}
      VDM_HandsOff: hands_off
      VDM_SysState: plant_state
  SBW_ActuatorStatus:
    role: ecu_status
    protection: none
    signals:
      SBW_CtrlState: controller_state            # page 0 (SBW_StatusPage = 0)
      SBW_Derating: derating
      SBW_CtrlType: controller_type
      SBW_DcLinkVoltEst: leso_bus_voltage
      SBW_LesoDisturbance: leso_disturbance      # page 1
  VDM_DiagState:
    role: plant_status
    protection: none
    signals:
      VDM_FaultFlags: fault_flags
      VDM_CmdTimeoutCnt: cmd_timeout_count
      VDM_E2eErrorCnt: e2e_error_count
