#include "sbw_e2e.h"

uint8_t sbw_crc8h2f_update(uint8_t crc, const uint8_t *data, size_t n)
{
    /* bitwise: 8 bytes per frame do not justify a 256-byte table on a small MCU */
    for (size_t i = 0; i < n; i++) {
        crc ^= data[i];
        for (int b = 0; b < 8; b++)
            crc = (crc & 0x80u) ? (uint8_t)((crc << 1) ^ 0x2Fu) : (uint8_t)(crc << 1);
    }
    return crc;
}

uint8_t sbw_e2e_p02_crc(const uint8_t *frame, size_t dlc, uint8_t data_id)
{
    uint8_t crc = sbw_crc8h2f_update(0xFFu, frame + 1, dlc - 1);
    crc = sbw_crc8h2f_update(crc, &data_id, 1);
    return (uint8_t)(crc ^ 0xFFu);
}

void sbw_e2e_p02_protect(uint8_t *frame, size_t dlc, const uint8_t *data_id_list, unsigned counter)
{
    counter &= 0x0Fu;
    frame[1] = (uint8_t)((frame[1] & 0xF0u) | counter);
    frame[0] = sbw_e2e_p02_crc(frame, dlc, data_id_list[counter]);
}

int sbw_e2e_p02_crc_ok(const uint8_t *frame, size_t dlc, const uint8_t *data_id_list)
{
    if (dlc < 2)
        return 0;
    return frame[0] == sbw_e2e_p02_crc(frame, dlc, data_id_list[frame[1] & 0x0Fu]);
}

void sbw_e2e_rx_init(struct sbw_e2e_rx *rx, const uint8_t *data_id_list, unsigned max_delta_counter,
                     double cycle_s, double timeout_cycles)
{
    struct sbw_e2e_rx z = {0};
    *rx = z;
    rx->data_id_list = data_id_list;
    rx->max_delta_counter = max_delta_counter < 1 ? 1 : max_delta_counter > 15 ? 15 : max_delta_counter;
    rx->timeout_s = (cycle_s > 0 && timeout_cycles > 0) ? cycle_s * timeout_cycles : 0.0;
    rx->last_counter = -1;
    rx->status = SBW_E2E_NONEWDATA;
}

int sbw_e2e_rx_check(struct sbw_e2e_rx *rx, const uint8_t *frame, size_t dlc, double now)
{
    struct sbw_e2e_counts *c = &rx->counts;
    if (!sbw_e2e_p02_crc_ok(frame, dlc, rx->data_id_list)) {
        c->wrong_crc++; /* sequence state untouched */
        rx->status = SBW_E2E_WRONGCRC;
        return rx->status;
    }
    /* a gap nobody polled for still counts as one timeout episode */
    if (rx->timeout_s > 0 && rx->have_rx && !rx->timed_out && now - rx->last_rx > rx->timeout_s) {
        rx->timed_out = 1;
        c->timeouts++;
    }
    rx->have_rx = 1;
    rx->last_rx = now;
    int counter = frame[1] & 0x0F;
    int last = rx->last_counter;
    rx->last_counter = counter;
    int status;
    if (last < 0 || rx->timed_out) {
        rx->timed_out = 0;
        c->initial++;
        status = SBW_E2E_INITIAL;
    } else {
        unsigned delta = (unsigned)(counter - last) & 0x0Fu;
        if (delta == 1) {
            c->ok++;
            status = SBW_E2E_OK;
        } else if (delta == 0) {
            c->repeated++;
            status = SBW_E2E_REPEATED;
        } else if (delta <= rx->max_delta_counter) {
            c->ok_some_lost++;
            c->lost += delta - 1;
            status = SBW_E2E_OKSOMELOST;
        } else {
            c->wrong_sequence++; /* resynchronised on this counter already */
            status = SBW_E2E_WRONGSEQUENCE;
        }
    }
    rx->status = status;
    return status;
}

int sbw_e2e_rx_poll_timeout(struct sbw_e2e_rx *rx, double now)
{
    if (rx->timeout_s <= 0)
        return 0;
    if (!rx->have_rx) { /* the first poll starts the timer */
        rx->have_rx = 1;
        rx->last_rx = now;
        return 0;
    }
    if (now - rx->last_rx <= rx->timeout_s)
        return 0;
    if (!rx->timed_out) {
        rx->timed_out = 1;
        rx->counts.timeouts++;
    }
    rx->status = SBW_E2E_NONEWDATA;
    return 1;
}
