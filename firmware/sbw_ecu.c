/* sbw_ecu: the LADRC ECU stand-in on a raw SocketCAN socket.
 *
 *   sbw_ecu -i vcan0 [-d seconds] [-v] [-m max_delta_counter] [-D delay] [-p name=value]...
 *
 * Answers every E2E-valid PlantFast with one EcuCommand (SeqEcho = its counter) and sends
 * EcuStatus at offset 5 of the 10 ms cycle; event driven, so it takes part in lockstep and in
 * realtime pacing alike.  Stops after -d wall seconds, or on SIGINT/SIGTERM, and prints its
 * counters as one "sbw_ecu: key=value ..." line on stdout.  Exit 0 after a clean stop, 2 for
 * bad arguments or a bus that cannot be opened, 1 for an I/O error on the way.
 */
/* -std=c11 declares only ISO C: _GNU_SOURCE for clock_gettime/CLOCK_MONOTONIC, sigaction and
 * getopt/optarg/optind, with glibc's argument-permuting getopt as before (an explicit
 * _POSIX_C_SOURCE alone would switch to POSIX getopt).  The core (sbw_node and below) needs none. */
#define _GNU_SOURCE
#include <errno.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "sbw_node.h"

static volatile sig_atomic_t stop_signal;

static void on_signal(int sig) { stop_signal = sig; }

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void usage(FILE *f)
{
    fprintf(f, "usage: sbw_ecu -i IFACE [-d SECONDS] [-v] [-m MAX_DELTA_COUNTER] [-D DELAY] "
               "[-p NAME=VALUE]...\n"
               "  -i IFACE   SocketCAN interface (can0, vcan0)\n"
               "  -d S       stop after S wall-clock seconds (default: until SIGINT/SIGTERM)\n"
               "  -v         verbose: start-up, E2E errors as they happen, a status line per 1000 ticks\n"
               "  -m N       E2E MaxDeltaCounter (1 for lockstep, default; 2-3 for realtime pacing)\n"
               "  -D N       controller delay in periods (default 1, as hil ecu)\n"
               "  -p N=V     controller parameter override (names as hil.controllers LadrcParams)\n");
}

static int open_can(const char *ifname)
{
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0) {
        int e = errno;
        fprintf(stderr, "sbw_ecu: socket(PF_CAN, SOCK_RAW, CAN_RAW): %s%s\n", strerror(e),
                e == EAFNOSUPPORT ? " (this kernel has no SocketCAN: modprobe can-raw, or use a host "
                                    "that has it)" : "");
        return -1;
    }
    unsigned idx = if_nametoindex(ifname);
    if (idx == 0) {
        fprintf(stderr, "sbw_ecu: no CAN interface %s (for a virtual one: ip link add dev %s type vcan "
                        "&& ip link set up %s)\n", ifname, ifname, ifname);
        close(fd);
        return -1;
    }
    /* error frames too, so bus trouble shows in the counters */
    can_err_mask_t err_mask = CAN_ERR_MASK;
    setsockopt(fd, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask);
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)idx;
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) < 0) {
        fprintf(stderr, "sbw_ecu: bind to %s: %s\n", ifname, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

int main(int argc, char **argv)
{
    const char *ifname = NULL;
    double duration = -1.0;
    int verbose = 0, delay = 1, opt;
    unsigned max_delta = 1;
    const char *overrides[32];
    int n_over = 0;
    while ((opt = getopt(argc, argv, "i:d:vm:D:p:h")) != -1) {
        char *end = NULL;
        switch (opt) {
        case 'i': ifname = optarg; break;
        case 'd':
            duration = strtod(optarg, &end);
            if (*end || !(duration > 0)) {
                fprintf(stderr, "sbw_ecu: -d wants a positive number of seconds, got %s\n", optarg);
                return 2;
            }
            break;
        case 'v': verbose = 1; break;
        case 'm': max_delta = (unsigned)strtoul(optarg, &end, 10); break;
        case 'D': delay = (int)strtol(optarg, &end, 10); break;
        case 'p':
            if (n_over < 32)
                overrides[n_over++] = optarg;
            break;
        case 'h': usage(stdout); return 0;
        default: usage(stderr); return 2;
        }
    }
    if (!ifname || optind != argc) {
        usage(stderr);
        return 2;
    }
    static struct sbw_node node;
    if (sbw_node_init(&node, delay, max_delta) != 0) {
        fprintf(stderr, "sbw_ecu: bad -D %d or -m %u (delay 0..%d, max delta 1..15)\n", delay, max_delta,
                SBW_MAX_DELAY);
        return 2;
    }
    for (int i = 0; i < n_over; i++) {
        char name[64];
        const char *eq = strchr(overrides[i], '=');
        char *end = NULL;
        double value = eq ? strtod(eq + 1, &end) : 0.0;
        size_t len = eq ? (size_t)(eq - overrides[i]) : 0;
        if (!eq || len == 0 || len >= sizeof name || *end || end == eq + 1) {
            fprintf(stderr, "sbw_ecu: -p wants NAME=VALUE, got %s\n", overrides[i]);
            return 2;
        }
        memcpy(name, overrides[i], len);
        name[len] = 0;
        if (sbw_node_set_param(&node, name, value) != 0) {
            fprintf(stderr, "sbw_ecu: unknown or invalid controller parameter %s\n", overrides[i]);
            return 2;
        }
    }

    int fd = open_can(ifname);
    if (fd < 0)
        return 2;
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal; /* no SA_RESTART: poll() returns EINTR and the loop ends */
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    if (verbose)
        fprintf(stderr, "sbw_ecu: ladrc on %s, delay %d, max delta counter %u%s\n", ifname, delay,
                max_delta, duration > 0 ? "" : ", until SIGINT/SIGTERM");

    const double t_end = duration > 0 ? now_s() + duration : 0.0;
    int status = 0;
    struct sbw_e2e_counts seen = {0};
    while (!stop_signal) {
        int wait_ms = 200;
        if (duration > 0) {
            double left = t_end - now_s();
            if (left <= 0)
                break;
            if (left * 1e3 < wait_ms)
                wait_ms = (int)(left * 1e3) + 1;
        }
        struct pollfd pfd = {fd, POLLIN, 0};
        int r = poll(&pfd, 1, wait_ms);
        if (r < 0) {
            if (errno == EINTR)
                continue;
            fprintf(stderr, "sbw_ecu: poll: %s\n", strerror(errno));
            status = 1;
            break;
        }
        if (r == 0)
            continue;
        struct can_frame f;
        ssize_t got = read(fd, &f, sizeof f);
        if (got < 0) {
            if (errno == EINTR || errno == EAGAIN)
                continue;
            fprintf(stderr, "sbw_ecu: read: %s\n", strerror(errno));
            status = 1;
            break;
        }
        if ((size_t)got < sizeof f)
            continue; /* not a classic frame */
        unsigned flags = 0;
        if (f.can_id & CAN_ERR_FLAG)
            flags |= SBW_RX_ERROR;
        if (f.can_id & CAN_RTR_FLAG)
            flags |= SBW_RX_REMOTE;
        if (f.can_id & CAN_EFF_FLAG)
            flags |= SBW_RX_EXTENDED;
        uint32_t id = f.can_id & ((f.can_id & CAN_EFF_FLAG) ? CAN_EFF_MASK : CAN_SFF_MASK);
        unsigned dlc = f.can_dlc > 8 ? 8 : f.can_dlc;
        struct sbw_frame out[SBW_MAX_TX];
        int n_out = sbw_node_rx(&node, id, flags, f.data, dlc, out);
        for (int i = 0; i < n_out; i++) {
            struct can_frame t;
            memset(&t, 0, sizeof t);
            t.can_id = out[i].id;
            t.can_dlc = out[i].dlc;
            memcpy(t.data, out[i].data, out[i].dlc);
            ssize_t w;
            do
                w = write(fd, &t, sizeof t);
            while (w < 0 && errno == EINTR);
            sbw_node_tx_done(&node, w == (ssize_t)sizeof t); /* ENOBUFS: counted, not fatal */
        }
        if (verbose) {
            struct sbw_e2e_counts e = sbw_node_e2e_total(&node);
            if (e.wrong_crc != seen.wrong_crc || e.repeated != seen.repeated ||
                e.wrong_sequence != seen.wrong_sequence || e.timeouts != seen.timeouts)
                fprintf(stderr, "sbw_ecu: E2E error on 0x%03x: wrong_crc %u repeated %u wrong_sequence %u "
                                "timeouts %u\n", id, e.wrong_crc, e.repeated, e.wrong_sequence, e.timeouts);
            seen = e;
            if (n_out > 0 && node.c.answered % 1000 == 0)
                fprintf(stderr, "sbw_ecu: %llu ticks, u_dc %.2f V (LESO %.2f V), state %d\n",
                        (unsigned long long)node.c.answered, node.ctrl.u_dc_last,
                        sbw_ctrl_leso_u_dc(&node.ctrl), node.ctrl.state);
        }
    }
    close(fd);
    char line[1024];
    sbw_node_format(&node, line, sizeof line);
    printf("sbw_ecu: %s\n", line);
    if (stop_signal && verbose)
        fprintf(stderr, "sbw_ecu: stopped by signal %d\n", (int)stop_signal);
    fflush(stdout);
    return status;
}
