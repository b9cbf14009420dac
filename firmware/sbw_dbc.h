/* The sbw-hil CAN contract (dbc/sbw_hil.dbc) as C tables, and a generic pack/unpack.
 *
 * Hand-written from the DBC like a firmware's generated COM tables;
 * tests/nodes/test_firmware_host.py checks every ID, DLC, cycle, DataIDList and signal against
 * hil.contract.load_contract, so a DBC change that is not carried over here fails there.  CRC
 * and counter signals are not in the tables: byte 0 and the low nibble of byte 1 belong to E2E
 * (sbw_e2e.h).
 */
#ifndef SBW_DBC_H
#define SBW_DBC_H

#include <stdint.h>

struct sbw_signal {
    const char *name;
    uint8_t start;  /* Intel start bit = LSB position in the little-endian frame */
    uint8_t length;
    uint8_t is_signed;
    double scale;   /* all offsets are 0 in this contract */
    double minimum;
    double maximum;
};

struct sbw_message {
    const char *name;
    uint32_t id;
    uint8_t dlc;
    uint8_t n_signals;
    uint16_t cycle_ms;  /* 0 = event */
    uint16_t offset_ms; /* GenMsgStartDelayTime */
    uint8_t data_id_list[16];
    const struct sbw_signal *signals;
};

enum sbw_msg_index {
    SBW_MSG_HARNESS_CONTROL,
    SBW_MSG_PLANT_FAST,
    SBW_MSG_ECU_COMMAND,
    SBW_MSG_PLANT_SLOW,
    SBW_MSG_ECU_STATUS,
    SBW_MSG_PLANT_STATUS,
    SBW_N_MESSAGES
};

/* signal indices within each message, in DBC order */
enum { HC_RUN_CONTROL, HC_PACING, HC_SEED, HC_PROTOCOL_VERSION, HC_N };
enum { PF_STATE, PF_BUS_VOLTAGE, PF_CURRENT_Q, PF_CURRENT_D, PF_MOTOR_SPEED, PF_N };
enum { EC_SEQ_ECHO, EC_VOLTAGE_D_REF, EC_VOLTAGE_Q_REF, EC_CURRENT_Q_REF, EC_COMMAND_MODE, EC_BRAKE_CHOPPER_REQUEST, EC_N };
enum { PS_PLANT_STATE, PS_STEER_ANGLE, PS_STEER_ANGLE_CMD, PS_VEHICLE_SPEED, PS_BRAKE_DUTY, PS_DRIVER_HANDS_OFF, PS_N };
enum { ES_CONTROLLER_STATE, ES_DERATING, ES_LESO_DISTURBANCE, ES_LESO_BUS_VOLTAGE, ES_CONTROLLER_TYPE, ES_N };
enum { PT_FAULT_FLAGS, PT_CMD_TIMEOUT_COUNT, PT_E2E_ERROR_COUNT, PT_N };
#define SBW_MAX_SIGNALS 6

#define SBW_PROTOCOL_VERSION 2
#define SBW_PLANT_STATE_SAFE 2

extern const struct sbw_message sbw_messages[SBW_N_MESSAGES];

int sbw_dbc_count(void);
const struct sbw_message *sbw_dbc_message(int index);
int sbw_dbc_find(uint32_t id); /* message index for a standard ID, or -1 */

/* Physical values in (DBC order, without CRC/counter): clamped to [min|max] (NaN -> 0),
 * rounded half to even, then counter and CRC.  out gets dlc bytes. */
void sbw_pack(int index, const double *values, unsigned counter, uint8_t *out);
/* dlc bytes in, physical values out (raw clamped to [min|max] where the raw range is wider). */
void sbw_unpack(int index, const uint8_t *data, double *values);

#endif
