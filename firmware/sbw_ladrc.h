/* The reference LADRC bus-voltage controller and steering loop of hil/controllers, in C.
 *
 * A port of hil/controllers/base.py (ReferenceEcu: steering servo, dq current loop, stage III
 * detection, q band, speed limiter, U_warn/P_max, d-axis loss channel) and ladrc.py (ZOH
 * current-observer LESO, law (36) on the delay-predicted state, reconstruction (37)).  Same
 * structure, same parameters, same operation order, so on the same frames it computes the same
 * doubles as the Python reference (docs/controllers.md explains the design; firmware/README.md
 * what differs).  No I/O, no clock, no allocation: one struct per controller.
 */
#ifndef SBW_LADRC_H
#define SBW_LADRC_H

#define SBW_MAX_DELAY 8
#define SBW_PI 3.14159265358979323846 /* math.pi */

enum { SBW_MODE_OFF = 0, SBW_MODE_VOLTAGE = 1, SBW_MODE_CURRENT = 2 };
enum { SBW_STATE_INIT, SBW_STATE_RUN, SBW_STATE_REGEN, SBW_STATE_DERATING, SBW_STATE_FAULT };

/* Datasheet values the ECU may know: hil.controllers.base.Nominal of the "paper" PlantParams. */
#define SBW_NOMINAL(X) \
    X(R_s) X(L_d) X(L_q) X(psi_f) X(P_n) X(C_dc) X(u_dc_ref) X(U_br) X(kappa) X(J) X(K_t) \
    X(I_max) X(m_svpwm) X(R_L)

/* Tuning: hil.controllers.base.EcuParams + ladrc.LadrcParams, with their defaults. */
#define SBW_PARAMS(X) \
    X(delay, 1.0) X(omega_ci, 300.0) X(ci_integral_ratio, 0.1) X(u_margin, 0.98) \
    X(fw_margin, 0.9) X(omega_s, 30.0) X(servo_zeta, 1.0) X(servo_k_i_ratio, 0.3) \
    X(tau_angle, 0.03) X(omega_ref, 40.0) X(return_rate, 0.35) X(omega_regen_on, 5.0) X(omega_regen_off, 3.0) \
    X(i_regen_on, 0.2) X(U_warn, 13.0) X(U_warn_zero, 13.4) X(P_max, 100.0) X(dI_bus, 0.5) \
    X(speed_limit, 0.85) X(omega_w, 60.0) X(U_loss, 12.6) X(P_loss_max, 40.0) \
    X(U_fault_min, 6.0) X(U_fault_max, 20.0) X(I_fault, 30.0) \
    X(omega_c, 100.0) X(omega_o, 500.0) X(zeta, 1.0) X(u_g_floor, 0.3)

struct sbw_nominal {
#define SBW_FIELD(name) double name;
    SBW_NOMINAL(SBW_FIELD)
#undef SBW_FIELD
};

struct sbw_params {
#define SBW_FIELD(name, def) double name;
    SBW_PARAMS(SBW_FIELD)
#undef SBW_FIELD
};

struct sbw_measurement {
    double t, u_dc, i_q, i_d, omega_m; /* 1 ms frame, SI */
    double delta_f, delta_cmd, v;      /* 10 ms frame, held */
    int hands_off;                     /* 10 ms frame: DriverHandsOff, the driver let go */
};

struct sbw_command {
    int mode;
    double u_d, u_q, i_q;
};

struct sbw_ctrl {
    struct sbw_nominal nom;
    struct sbw_params par;
    double T;
    /* derived gains */
    double K_pd, K_pq, K_id, K_iq, k_p, k_d, l_1, l_2, l_3, a_d, u_dc_ref, y_ref, y_loss;
    double servo_kp, servo_kd, servo_ki;
    int delay;
    /* state */
    double servo_integ;
    int started, fault, regen, derating, state, w_active;
    double x_d, x_q, delta_hat, r_f, dr_f, u_dc_last, i_steer, i_d_ref, P_loss, x_w;
    double r_ret;  /* hands off: the active-return reference */
    int hands_off; /* the previous period's measurement hands_off */
    double z1, z2, z3, g, P_hat;
    double pend_gu[SBW_MAX_DELAY + 1], pend_P[SBW_MAX_DELAY + 1]; /* oldest first */
};

void sbw_nominal_default(struct sbw_nominal *n);
void sbw_params_default(struct sbw_params *p);
/* 0 on success, -1 if the parameters make no sense (same checks as the Python dataclasses). */
int sbw_ctrl_init(struct sbw_ctrl *c, const struct sbw_nominal *n, const struct sbw_params *p, double T);
void sbw_ctrl_reset(struct sbw_ctrl *c);
struct sbw_command sbw_ctrl_step(struct sbw_ctrl *c, const struct sbw_measurement *m);
double sbw_ctrl_leso_u_dc(const struct sbw_ctrl *c); /* sqrt(max(z1, 0)) */

/* Parameter tables by name, for the command line and for tests that hold them to the Python. */
int sbw_param_count(void);
const char *sbw_param_name(int i);
double sbw_param_get(const struct sbw_params *p, int i);
int sbw_nominal_count(void);
const char *sbw_nominal_name(int i);
double sbw_nominal_get(const struct sbw_nominal *n, int i);

#endif
