/* The ECU as a CAN node, without I/O: one received frame in, the frames to send out.
 *
 * Mirrors hil.nodes.EcuNode: every E2E-valid PlantFast is one tick; it is answered with
 * exactly one EcuCommand whose SeqEcho is that PlantFast's counter, and EcuStatus follows the
 * answer to the 5th PlantFast after a PlantSlow (docs/can.md, offset 5).  PlantSlow values are
 * held between updates.  Bad frames are counted, never fatal.  The node's clock is its tick
 * count x 1 ms (simulated time in lockstep), which is what the E2E timeouts run on.
 * sbw_ecu.c puts it on a SocketCAN socket; tests load it as a shared library.
 */
#ifndef SBW_NODE_H
#define SBW_NODE_H

#include <stddef.h>
#include <stdint.h>

#include "sbw_dbc.h"
#include "sbw_e2e.h"
#include "sbw_ladrc.h"

#define SBW_RX_EXTENDED 1u
#define SBW_RX_REMOTE 2u
#define SBW_RX_ERROR 4u
#define SBW_MAX_TX 2 /* EcuCommand, then maybe EcuStatus */
#define SBW_CONTROLLER_TYPE_LADRC 0

struct sbw_frame {
    uint32_t id;
    uint8_t dlc;
    uint8_t data[8];
};

struct sbw_node_counters {
    uint64_t frames_rx, frames_tx, tx_errors, answered, own_id_rx, unexpected_ids, bad_dlc;
    uint64_t remote_frames, error_frames, plant_safe_state_frames;
    uint32_t plant_fault_flags; /* OR of every valid PlantStatus.FaultFlags */
};

struct sbw_node {
    struct sbw_ctrl ctrl;
    double period;
    struct sbw_e2e_rx rx[SBW_N_MESSAGES]; /* used for the messages the ECU receives */
    unsigned cmd_counter, status_counter;
    uint64_t ticks;
    uint64_t since_slow; /* PlantFast answered since the last valid PlantSlow */
    double delta_f, delta_cmd, v;
    int hands_off;
    int plant_state;
    struct sbw_command last_command;
    struct sbw_node_counters c;
};

/* delay: controller periods between a frame and the period its command acts in (hil ecu: 1);
 * max_delta_counter: 1 for lockstep, 2-3 to tolerate lost frames under realtime pacing.
 * 0 on success, -1 for bad parameters. */
int sbw_node_init(struct sbw_node *n, int delay, unsigned max_delta_counter);
/* Set a controller parameter by name (SBW_PARAMS) and re-initialise; -1 unknown or invalid. */
int sbw_node_set_param(struct sbw_node *n, const char *name, double value);
/* One received frame; fills out[] with the frames to send and returns how many (0..SBW_MAX_TX). */
int sbw_node_rx(struct sbw_node *n, uint32_t id, unsigned flags, const uint8_t *data, unsigned dlc,
                struct sbw_frame *out);
/* Report the outcome of sending one frame returned by sbw_node_rx. */
void sbw_node_tx_done(struct sbw_node *n, int ok);
/* The counters as one line of key=value pairs (what sbw_ecu prints on exit). */
int sbw_node_format(const struct sbw_node *n, char *buf, size_t len);
struct sbw_e2e_counts sbw_node_e2e_total(const struct sbw_node *n);

/* For ctypes: an opaque heap node. */
struct sbw_node *sbw_node_create(int delay, unsigned max_delta_counter);
void sbw_node_destroy(struct sbw_node *n);
/* z1, z2, z3, leso_u_dc, state, derating, i_steer, g into out[8] */
void sbw_node_observer(const struct sbw_node *n, double *out);
/* the controller's parameter / nominal value i (order of sbw_param_name / sbw_nominal_name) */
double sbw_node_param(const struct sbw_node *n, int i);
double sbw_node_nominal(const struct sbw_node *n, int i);

#endif
