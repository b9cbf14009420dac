#include "sbw_dbc.h"

#include <math.h>
#include <stddef.h>

#include "sbw_e2e.h"

static const struct sbw_signal harness_control[HC_N] = {
    {"RunControl", 12, 2, 0, 1, 0, 3},
    {"Pacing", 14, 1, 0, 1, 0, 1},
    {"Seed", 16, 16, 0, 1, 0, 65535},
    {"ProtocolVersion", 32, 8, 0, 1, 0, 255},
};
static const struct sbw_signal plant_fast[PF_N] = {
    {"PlantFast_State", 12, 4, 0, 1, 0, 3},
    {"BusVoltage", 16, 12, 0, 0.01, 0, 40.95},
    {"CurrentQ", 28, 12, 1, 0.02, -40.96, 40.94},
    {"CurrentD", 40, 12, 1, 0.02, -40.96, 40.94},
    {"MotorSpeed", 52, 12, 1, 0.1, -204.8, 204.7},
};
static const struct sbw_signal ecu_command[EC_N] = {
    {"SeqEcho", 12, 4, 0, 1, 0, 15},
    {"VoltageDRef", 16, 12, 1, 0.01, -20.48, 20.47},
    {"VoltageQRef", 28, 12, 1, 0.01, -20.48, 20.47},
    {"CurrentQRef", 40, 12, 1, 0.02, -40.96, 40.94},
    {"CommandMode", 52, 2, 0, 1, 0, 3},
    {"BrakeChopperRequest", 54, 1, 0, 1, 0, 1},
};
static const struct sbw_signal plant_slow[PS_N] = {
    {"PlantState", 12, 4, 0, 1, 0, 3},
    {"SteerAngle", 16, 12, 1, 0.05, -102.4, 102.35},
    {"SteerAngleCmd", 28, 12, 1, 0.05, -102.4, 102.35},
    {"VehicleSpeed", 40, 12, 0, 0.05, 0, 204.75},
    {"BrakeDuty", 52, 8, 0, 0.004, 0, 1},
    {"DriverHandsOff", 60, 1, 0, 1, 0, 1},
};
static const struct sbw_signal ecu_status[ES_N] = {
    {"ControllerState", 12, 3, 0, 1, 0, 4},
    {"Derating", 15, 1, 0, 1, 0, 1},
    {"LesoDisturbance", 16, 16, 1, 10000, -327680000, 327670000},
    {"LesoBusVoltage", 32, 12, 0, 0.01, 0, 40.95},
    {"ControllerType", 44, 3, 0, 1, 0, 5},
};
static const struct sbw_signal plant_status[PT_N] = {
    {"FaultFlags", 16, 16, 0, 1, 0, 65535},
    {"CmdTimeoutCount", 32, 16, 0, 1, 0, 65535},
    {"E2eErrorCount", 48, 16, 0, 1, 0, 65535},
};

/* DataIDList byte k = (7 id + 59 (id >> 8) + 17 k) mod 256 (docs/can.md); spelled out, as the DBC */
const struct sbw_message sbw_messages[SBW_N_MESSAGES] = {
    {"HarnessControl", 0x010, 8, HC_N, 0, 0,
     {0x70, 0x81, 0x92, 0xA3, 0xB4, 0xC5, 0xD6, 0xE7, 0xF8, 0x09, 0x1A, 0x2B, 0x3C, 0x4D, 0x5E, 0x6F},
     harness_control},
    {"PlantFast", 0x100, 8, PF_N, 1, 0,
     {0x3B, 0x4C, 0x5D, 0x6E, 0x7F, 0x90, 0xA1, 0xB2, 0xC3, 0xD4, 0xE5, 0xF6, 0x07, 0x18, 0x29, 0x3A},
     plant_fast},
    {"EcuCommand", 0x101, 7, EC_N, 1, 0,
     {0x42, 0x53, 0x64, 0x75, 0x86, 0x97, 0xA8, 0xB9, 0xCA, 0xDB, 0xEC, 0xFD, 0x0E, 0x1F, 0x30, 0x41},
     ecu_command},
    {"PlantSlow", 0x200, 8, PS_N, 10, 0,
     {0x76, 0x87, 0x98, 0xA9, 0xBA, 0xCB, 0xDC, 0xED, 0xFE, 0x0F, 0x20, 0x31, 0x42, 0x53, 0x64, 0x75},
     plant_slow},
    {"EcuStatus", 0x201, 8, ES_N, 10, 5,
     {0x7D, 0x8E, 0x9F, 0xB0, 0xC1, 0xD2, 0xE3, 0xF4, 0x05, 0x16, 0x27, 0x38, 0x49, 0x5A, 0x6B, 0x7C},
     ecu_status},
    {"PlantStatus", 0x300, 8, PT_N, 100, 2,
     {0xB1, 0xC2, 0xD3, 0xE4, 0xF5, 0x06, 0x17, 0x28, 0x39, 0x4A, 0x5B, 0x6C, 0x7D, 0x8E, 0x9F, 0xB0},
     plant_status},
};

int sbw_dbc_count(void) { return SBW_N_MESSAGES; }

const struct sbw_message *sbw_dbc_message(int index)
{
    return (index >= 0 && index < SBW_N_MESSAGES) ? &sbw_messages[index] : NULL;
}

int sbw_dbc_find(uint32_t id)
{
    for (int i = 0; i < SBW_N_MESSAGES; i++)
        if (sbw_messages[i].id == id)
            return i;
    return -1;
}

static void raw_limits(const struct sbw_signal *s, int64_t *lo, int64_t *hi)
{
    /* [min|max] in raw counts rounded inwards, as SignalSpec.raw_limits (hil/contract/_dbc.py) */
    int64_t rmin = s->is_signed ? -((int64_t)1 << (s->length - 1)) : 0;
    int64_t rmax = s->is_signed ? ((int64_t)1 << (s->length - 1)) - 1 : ((int64_t)1 << s->length) - 1;
    double a = s->minimum / s->scale, b = s->maximum / s->scale;
    int64_t l = (int64_t)ceil(a - 1e-6), h = (int64_t)floor(b + 1e-6);
    *lo = l > rmin ? l : rmin;
    *hi = h < rmax ? h : rmax;
}

void sbw_pack(int index, const double *values, unsigned counter, uint8_t *out)
{
    const struct sbw_message *m = &sbw_messages[index];
    uint64_t raw = 0;
    for (int i = 0; i < m->n_signals; i++) {
        const struct sbw_signal *s = &m->signals[i];
        double x = values[i];
        if (!(s->minimum <= x && x <= s->maximum)) /* clamp; NaN -> 0 clamped into range */
            x = x > s->maximum ? s->maximum : x < s->minimum ? s->minimum
                : (0.0 < s->minimum ? s->minimum : 0.0 > s->maximum ? s->maximum : 0.0);
        /* nearbyint: round half to even in the default mode, like Python's round() */
        int64_t r = (int64_t)nearbyint(s->scale == 1.0 ? x : x / s->scale);
        uint64_t mask = (s->length == 64) ? ~(uint64_t)0 : (((uint64_t)1 << s->length) - 1);
        raw |= ((uint64_t)r & mask) << s->start;
    }
    for (int b = 0; b < m->dlc; b++)
        out[b] = (uint8_t)(raw >> (8 * b));
    sbw_e2e_p02_protect(out, m->dlc, m->data_id_list, counter);
}

void sbw_unpack(int index, const uint8_t *data, double *values)
{
    const struct sbw_message *m = &sbw_messages[index];
    uint64_t v = 0;
    for (int b = 0; b < m->dlc; b++)
        v |= (uint64_t)data[b] << (8 * b);
    for (int i = 0; i < m->n_signals; i++) {
        const struct sbw_signal *s = &m->signals[i];
        uint64_t mask = ((uint64_t)1 << s->length) - 1;
        int64_t r = (int64_t)((v >> s->start) & mask);
        if (s->is_signed && (r & ((int64_t)1 << (s->length - 1))))
            r -= (int64_t)1 << s->length;
        int64_t lo, hi;
        raw_limits(s, &lo, &hi);
        if (r < lo)
            r = lo;
        if (r > hi)
            r = hi;
        values[i] = s->scale == 1.0 ? (double)r : (double)r * s->scale;
    }
}
