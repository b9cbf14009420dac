/* AUTOSAR E2E Profile 2 for the sbw-hil contract (docs/can.md): CRC-8H2F and the receiver check.
 *
 * Frame layout: byte 0 = CRC-8H2F (poly 0x2F, start 0xFF, final xor 0xFF) over bytes 1..dlc-1
 * followed by DataIDList[counter]; low nibble of byte 1 = counter 0..15.
 * The receiver mirrors hil.contract.E2EReceiver, including its documented simplifications
 * (time-based NONEWDATA, immediate resync on WRONGSEQUENCE, fixed MaxDeltaCounter).
 */
#ifndef SBW_E2E_H
#define SBW_E2E_H

#include <stddef.h>
#include <stdint.h>

/* Status codes as AUTOSAR E2E_P02CheckStatusType (same numbers as hil.contract.E2EStatus). */
enum sbw_e2e_status {
    SBW_E2E_OK = 0,
    SBW_E2E_NONEWDATA = 1,
    SBW_E2E_WRONGCRC = 2,
    SBW_E2E_INITIAL = 4,
    SBW_E2E_REPEATED = 8,
    SBW_E2E_OKSOMELOST = 32,
    SBW_E2E_WRONGSEQUENCE = 64,
};

struct sbw_e2e_counts {
    uint32_t ok, initial, ok_some_lost, lost, repeated, wrong_sequence, wrong_crc, timeouts;
};

struct sbw_e2e_rx {
    const uint8_t *data_id_list; /* 16 bytes */
    unsigned max_delta_counter;  /* 1..15 */
    double timeout_s;            /* <= 0: event message, no timeout supervision */
    int last_counter;            /* -1: waiting for the first CRC-valid frame */
    int have_rx;
    double last_rx;
    int timed_out;
    int status;
    struct sbw_e2e_counts counts;
};

/* CRC-8H2F register update over n bytes (no init, no final xor). */
uint8_t sbw_crc8h2f_update(uint8_t crc, const uint8_t *data, size_t n);
/* Profile 2 CRC of a frame of dlc bytes with the given data ID. */
uint8_t sbw_e2e_p02_crc(const uint8_t *frame, size_t dlc, uint8_t data_id);
/* Write counter (mod 16) into the low nibble of byte 1, then the CRC into byte 0. */
void sbw_e2e_p02_protect(uint8_t *frame, size_t dlc, const uint8_t *data_id_list, unsigned counter);
int sbw_e2e_p02_crc_ok(const uint8_t *frame, size_t dlc, const uint8_t *data_id_list);

void sbw_e2e_rx_init(struct sbw_e2e_rx *rx, const uint8_t *data_id_list, unsigned max_delta_counter,
                     double cycle_s, double timeout_cycles);
int sbw_e2e_rx_check(struct sbw_e2e_rx *rx, const uint8_t *frame, size_t dlc, double now);
int sbw_e2e_rx_poll_timeout(struct sbw_e2e_rx *rx, double now);
static inline int sbw_e2e_valid(int status)
{
    return status == SBW_E2E_OK || status == SBW_E2E_OKSOMELOST || status == SBW_E2E_INITIAL;
}

#endif
