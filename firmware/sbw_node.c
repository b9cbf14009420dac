#include "sbw_node.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define DEG (SBW_PI / 180.0)
#define E2E_TIMEOUT_CYCLES 3.5 /* as hil ecu: n + 0.5 cycles never sits on a tick boundary */

static int receives(int index)
{
    /* the contract's receivers of ECU: everything the plant and the harness send */
    return index == SBW_MSG_HARNESS_CONTROL || index == SBW_MSG_PLANT_FAST ||
           index == SBW_MSG_PLANT_SLOW || index == SBW_MSG_PLANT_STATUS;
}

static int node_setup(struct sbw_node *n, const struct sbw_params *p, unsigned max_delta_counter)
{
    struct sbw_nominal nom;
    sbw_nominal_default(&nom);
    if (sbw_ctrl_init(&n->ctrl, &nom, p, n->period) != 0)
        return -1;
    for (int i = 0; i < SBW_N_MESSAGES; i++) {
        const struct sbw_message *m = &sbw_messages[i];
        sbw_e2e_rx_init(&n->rx[i], m->data_id_list, max_delta_counter, m->cycle_ms * 1e-3,
                        E2E_TIMEOUT_CYCLES);
    }
    return 0;
}

int sbw_node_init(struct sbw_node *n, int delay, unsigned max_delta_counter)
{
    memset(n, 0, sizeof *n);
    if (max_delta_counter < 1 || max_delta_counter > 15)
        return -1;
    n->period = 1e-3;
    struct sbw_params p;
    sbw_params_default(&p);
    p.delay = delay;
    n->plant_state = 0;
    return node_setup(n, &p, max_delta_counter);
}

int sbw_node_set_param(struct sbw_node *n, const char *name, double value)
{
    struct sbw_params p = n->ctrl.par;
    int found = 0;
#define SBW_MATCH(field, def) \
    if (strcmp(name, #field) == 0) { p.field = value; found = 1; }
    SBW_PARAMS(SBW_MATCH)
#undef SBW_MATCH
    if (!found)
        return -1;
    struct sbw_ctrl trial;
    if (sbw_ctrl_init(&trial, &n->ctrl.nom, &p, n->period) != 0)
        return -1;
    n->ctrl = trial;
    return 0;
}

static void emit(struct sbw_frame *f, int index, const double *values, unsigned *counter)
{
    const struct sbw_message *m = &sbw_messages[index];
    f->id = m->id;
    f->dlc = m->dlc;
    memset(f->data, 0, sizeof f->data);
    sbw_pack(index, values, *counter, f->data);
    *counter = (*counter + 1) & 0x0Fu;
}

static int answer(struct sbw_node *n, unsigned seq, const double *v, struct sbw_frame *out)
{
    struct sbw_node_counters *c = &n->c;
    n->plant_state = (int)v[PF_STATE];
    if (n->plant_state == SBW_PLANT_STATE_SAFE)
        c->plant_safe_state_frames++;
    struct sbw_measurement m = {
        (double)n->ticks * n->period, v[PF_BUS_VOLTAGE], v[PF_CURRENT_Q], v[PF_CURRENT_D],
        v[PF_MOTOR_SPEED], n->delta_f, n->delta_cmd, n->v, n->hands_off,
    };
    struct sbw_command cmd = sbw_ctrl_step(&n->ctrl, &m);
    n->last_command = cmd;
    double cv[EC_N];
    cv[EC_SEQ_ECHO] = seq;
    cv[EC_VOLTAGE_D_REF] = cmd.u_d;
    cv[EC_VOLTAGE_Q_REF] = cmd.u_q;
    cv[EC_CURRENT_Q_REF] = cmd.i_q;
    cv[EC_COMMAND_MODE] = cmd.mode;
    cv[EC_BRAKE_CHOPPER_REQUEST] = 0; /* the LADRC keeps the bus below U_br: never a request */
    emit(&out[0], SBW_MSG_ECU_COMMAND, cv, &n->cmd_counter);
    int k = 1;
    /* the 5th PlantFast after a PlantSlow (its own tick is number 0); without PlantSlow the
     * count keeps the 10 ms rhythm */
    const struct sbw_message *sm = &sbw_messages[SBW_MSG_ECU_STATUS];
    if (n->since_slow % sm->cycle_ms == sm->offset_ms) {
        const struct sbw_ctrl *ct = &n->ctrl;
        double sv[ES_N];
        sv[ES_CONTROLLER_STATE] = ct->state;
        sv[ES_DERATING] = ct->derating ? 1 : 0;
        sv[ES_LESO_DISTURBANCE] = ct->z3;
        sv[ES_LESO_BUS_VOLTAGE] = sbw_ctrl_leso_u_dc(ct);
        sv[ES_CONTROLLER_TYPE] = SBW_CONTROLLER_TYPE_LADRC;
        emit(&out[k++], SBW_MSG_ECU_STATUS, sv, &n->status_counter);
    }
    n->ticks++;
    n->since_slow++;
    c->answered++;
    return k;
}

int sbw_node_rx(struct sbw_node *n, uint32_t id, unsigned flags, const uint8_t *data, unsigned dlc,
                struct sbw_frame *out)
{
    struct sbw_node_counters *c = &n->c;
    int index = (flags & SBW_RX_EXTENDED) ? -1 : sbw_dbc_find(id);
    if (index == SBW_MSG_ECU_COMMAND || index == SBW_MSG_ECU_STATUS) {
        c->own_id_rx++; /* our own ID from somebody else (or an echo): not received */
        return 0;
    }
    c->frames_rx++;
    if (flags & SBW_RX_ERROR) {
        c->error_frames++;
        return 0;
    }
    if (flags & SBW_RX_REMOTE) {
        c->remote_frames++;
        return 0;
    }
    if (index < 0 || !receives(index)) {
        c->unexpected_ids++;
        return 0;
    }
    const struct sbw_message *m = &sbw_messages[index];
    if (dlc != m->dlc) {
        c->bad_dlc++;
        return 0;
    }
    if (!sbw_e2e_valid(sbw_e2e_rx_check(&n->rx[index], data, dlc, (double)n->ticks * n->period)))
        return 0; /* counted by kind in the receiver */
    double v[SBW_MAX_SIGNALS];
    sbw_unpack(index, data, v);
    switch (index) {
    case SBW_MSG_PLANT_FAST:
        return answer(n, data[1] & 0x0Fu, v, out);
    case SBW_MSG_PLANT_SLOW:
        n->delta_f = v[PS_STEER_ANGLE] * DEG;
        n->delta_cmd = v[PS_STEER_ANGLE_CMD] * DEG;
        n->hands_off = v[PS_DRIVER_HANDS_OFF] != 0.0;
        n->v = v[PS_VEHICLE_SPEED] / 3.6;
        n->plant_state = (int)v[PS_PLANT_STATE];
        n->since_slow = 0;
        return 0;
    case SBW_MSG_PLANT_STATUS:
        c->plant_fault_flags |= (uint32_t)v[PT_FAULT_FLAGS];
        return 0;
    default: /* HarnessControl: checked and counted; run control is the harness's business */
        return 0;
    }
}

void sbw_node_tx_done(struct sbw_node *n, int ok)
{
    if (ok)
        n->c.frames_tx++;
    else
        n->c.tx_errors++;
}

struct sbw_e2e_counts sbw_node_e2e_total(const struct sbw_node *n)
{
    struct sbw_e2e_counts t = {0};
    for (int i = 0; i < SBW_N_MESSAGES; i++) {
        const struct sbw_e2e_counts *e = &n->rx[i].counts;
        t.ok += e->ok;
        t.initial += e->initial;
        t.ok_some_lost += e->ok_some_lost;
        t.lost += e->lost;
        t.repeated += e->repeated;
        t.wrong_sequence += e->wrong_sequence;
        t.wrong_crc += e->wrong_crc;
        t.timeouts += e->timeouts;
    }
    return t;
}

int sbw_node_format(const struct sbw_node *n, char *buf, size_t len)
{
    const struct sbw_node_counters *c = &n->c;
    struct sbw_e2e_counts e = sbw_node_e2e_total(n);
    return snprintf(buf, len,
                    "frames_rx=%llu frames_tx=%llu answered=%llu tx_errors=%llu own_id_rx=%llu "
                    "unexpected_ids=%llu bad_dlc=%llu remote_frames=%llu error_frames=%llu "
                    "e2e_wrong_crc=%u e2e_repeated=%u e2e_wrong_sequence=%u e2e_ok_some_lost=%u "
                    "e2e_lost=%u e2e_timeouts=%u plant_safe_state_frames=%llu plant_fault_flags=0x%04x",
                    (unsigned long long)c->frames_rx, (unsigned long long)c->frames_tx,
                    (unsigned long long)c->answered, (unsigned long long)c->tx_errors,
                    (unsigned long long)c->own_id_rx, (unsigned long long)c->unexpected_ids,
                    (unsigned long long)c->bad_dlc, (unsigned long long)c->remote_frames,
                    (unsigned long long)c->error_frames, e.wrong_crc, e.repeated, e.wrong_sequence,
                    e.ok_some_lost, e.lost, e.timeouts, (unsigned long long)c->plant_safe_state_frames,
                    c->plant_fault_flags);
}

struct sbw_node *sbw_node_create(int delay, unsigned max_delta_counter)
{
    struct sbw_node *n = malloc(sizeof *n);
    if (n && sbw_node_init(n, delay, max_delta_counter) != 0) {
        free(n);
        n = NULL;
    }
    return n;
}

void sbw_node_destroy(struct sbw_node *n) { free(n); }

void sbw_node_observer(const struct sbw_node *n, double *out)
{
    const struct sbw_ctrl *c = &n->ctrl;
    out[0] = c->z1;
    out[1] = c->z2;
    out[2] = c->z3;
    out[3] = sbw_ctrl_leso_u_dc(c);
    out[4] = c->state;
    out[5] = c->derating;
    out[6] = c->i_steer;
    out[7] = c->g;
}

double sbw_node_param(const struct sbw_node *n, int i) { return sbw_param_get(&n->ctrl.par, i); }
double sbw_node_nominal(const struct sbw_node *n, int i) { return sbw_nominal_get(&n->ctrl.nom, i); }
