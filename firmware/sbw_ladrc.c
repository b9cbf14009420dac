/* Port of hil/controllers/{base,ladrc,steering}.py.  Expressions keep Python's evaluation order
 * (a * b * c is (a * b) * c, x**2 is pow(x, 2)) so both compute the same doubles; build with
 * -ffp-contract=off so no fused multiply-add changes a rounding. */
#include "sbw_ladrc.h"

#include <math.h>

/* Python's min/max on two floats: the first argument unless the second is strictly beyond */
static double pmin(double a, double b) { return b < a ? b : a; }
static double pmax(double a, double b) { return b > a ? b : a; }
static double clip(double x, double lo, double hi) { return x < lo ? lo : x > hi ? hi : x; }

static double ramp(double x, double x0, double x1)
{
    /* 0 below x0, 1 above x1, linear between */
    if (x1 > x0)
        return clip((x - x0) / (x1 - x0), 0.0, 1.0);
    return x >= x0 ? 1.0 : 0.0;
}

void sbw_nominal_default(struct sbw_nominal *n)
{
    /* plant_rt.params.PlantParams() ("paper" set) through Nominal.from_plant */
    n->R_s = 0.20;
    n->L_d = 1.5e-3;
    n->L_q = 1.5e-3;
    n->psi_f = 0.0367;
    n->P_n = 4;
    n->C_dc = 4700e-6;
    n->u_dc_ref = 12.0;
    n->U_br = 13.6;
    n->kappa = 100.0;
    n->J = 1.5 + pow(100.0, 2) * 1.0e-4; /* J_eq + kappa^2 J_m */
    n->K_t = 1.5 * 4 * 0.0367;           /* 1.5 P_n psi_f */
    n->I_max = 15.0;
    n->m_svpwm = 1.0 / sqrt(3.0);
    n->R_L = 10.0; /* braking resistor (Table 3); the LADRC never requests the chopper */
}

void sbw_params_default(struct sbw_params *p)
{
#define SBW_SET(name, def) p->name = def;
    SBW_PARAMS(SBW_SET)
#undef SBW_SET
}

int sbw_ctrl_init(struct sbw_ctrl *c, const struct sbw_nominal *n, const struct sbw_params *p, double T)
{
    if (!(T > 0))
        return -1;
    double pos[] = {p->omega_ci, p->omega_s, p->tau_angle, p->omega_ref, p->return_rate, p->omega_w, p->P_max,
                    p->I_fault, p->omega_c, p->omega_o, p->zeta, p->u_g_floor};
    for (unsigned i = 0; i < sizeof pos / sizeof pos[0]; i++)
        if (!(pos[i] > 0))
            return -1;
    double nonneg[] = {p->ci_integral_ratio, p->servo_k_i_ratio, p->dI_bus, p->P_loss_max, p->i_regen_on};
    for (unsigned i = 0; i < sizeof nonneg / sizeof nonneg[0]; i++)
        if (!(nonneg[i] >= 0))
            return -1;
    double unit[] = {p->u_margin, p->fw_margin, p->speed_limit};
    for (unsigned i = 0; i < sizeof unit / sizeof unit[0]; i++)
        if (!(unit[i] > 0 && unit[i] <= 1))
            return -1;
    if (!(p->delay >= 0 && p->delay <= SBW_MAX_DELAY && p->delay == floor(p->delay)))
        return -1;
    if (!(p->omega_regen_off <= p->omega_regen_on) || !(p->U_warn < p->U_warn_zero))
        return -1;
    if (!(n->u_dc_ref < p->U_loss && p->U_loss <= p->U_warn && p->U_warn < n->U_br))
        return -1;
    if (!(p->omega_o / (2.0 * SBW_PI / T / 5.0) < 1.0)) /* LESO: omega_o < omega_s / 5 */
        return -1;

    c->nom = *n;
    c->par = *p;
    c->T = T;
    c->delay = (int)p->delay;
    c->u_dc_ref = n->u_dc_ref;
    c->servo_kp = n->J * pow(p->omega_s, 2);
    c->servo_kd = 2.0 * p->servo_zeta * p->omega_s * n->J;
    c->servo_ki = c->servo_kp * p->servo_k_i_ratio * p->omega_s;
    /* current PI: R_s and back-EMF are fed forward, the P gain alone puts the pole at omega_ci */
    c->K_pd = n->L_d * p->omega_ci;
    c->K_pq = n->L_q * p->omega_ci;
    c->K_id = c->K_pd * p->ci_integral_ratio * p->omega_ci;
    c->K_iq = c->K_pq * p->ci_integral_ratio * p->omega_ci;
    /* eq (38) and the ZOH current-observer gains: all error poles at exp(-omega_o T) */
    c->k_p = pow(p->omega_c, 2);
    c->k_d = 2.0 * p->zeta * p->omega_c;
    double b = exp(-p->omega_o * T);
    c->l_1 = 1.0 - pow(b, 3);
    c->l_2 = 1.5 * pow(1.0 - b, 2) * (1.0 + b) / T;
    c->l_3 = pow(1.0 - b, 3) / (T * T);
    sbw_ctrl_reset(c);
    return 0;
}

void sbw_ctrl_reset(struct sbw_ctrl *c)
{
    c->servo_integ = 0.0;
    c->started = c->fault = c->regen = c->derating = c->w_active = 0;
    c->state = SBW_STATE_INIT;
    c->x_d = c->x_q = c->delta_hat = c->r_f = c->dr_f = 0.0;
    c->u_dc_last = c->i_steer = c->i_d_ref = c->P_loss = c->x_w = 0.0;
    c->r_ret = 0.0;
    c->hands_off = 0;
    c->z1 = c->z2 = c->z3 = 0.0;
    for (int i = 0; i <= SBW_MAX_DELAY; i++)
        c->pend_gu[i] = c->pend_P[i] = 0.0;
    c->g = 0.0;
    c->y_ref = pow(c->u_dc_ref, 2);
    c->y_loss = pow(c->par.U_loss, 2);
    c->P_hat = 0.0;
    c->a_d = 1.0 - exp(-c->par.omega_ci * c->T); /* d current loop over one period, first order */
}

double sbw_ctrl_leso_u_dc(const struct sbw_ctrl *c) { return sqrt(pmax(c->z1, 0.0)); }

/* ------------------------------------------------------------------ steering servo (steering.py) */
static double servo_step(struct sbw_ctrl *c, double ref, double delta, double ddelta, double dt,
                         double ddelta_ref)
{
    const double int_limit = 300.0, I_max = c->nom.I_max;
    double e = ref - delta;
    double tau = c->servo_kp * e + c->servo_kd * (ddelta_ref - ddelta) + c->servo_integ;
    double i_q = tau / (c->nom.kappa * c->nom.K_t);
    if (fabs(i_q) < I_max) /* conditional integration: no windup in current saturation */
        c->servo_integ = pmin(pmax(c->servo_integ + c->servo_ki * e * dt, -int_limit), int_limit);
    return pmax(-I_max, pmin(I_max, i_q));
}

/* ------------------------------------------------------------------ speed limiter (base.py) */
static double speed_limiter(struct sbw_ctrl *c, double w, double u_dc, double i_now, int active)
{
    const struct sbw_nominal *n = &c->nom;
    const struct sbw_params *p = &c->par;
    double J_m = n->J / pow(n->kappa, 2); /* inertia at the motor shaft */
    double k_p = 2.0 * p->omega_w * J_m / n->K_t;
    double k_i = pow(p->omega_w, 2) * J_m / n->K_t;
    double w_lim = p->speed_limit * n->m_svpwm * u_dc / (n->P_n * n->psi_f);
    double e = w - w_lim;
    if (!active) {
        c->w_active = 0;
        c->x_w = 0.0;
        return 0.0;
    }
    if (!c->w_active) {
        if (e <= 0.0)
            return 0.0;
        c->w_active = 1;
        c->x_w = i_now; /* bumpless: hold the braking applied now, then add */
    }
    double out = k_p * e + c->x_w;
    if (out <= 0.0 && e < 0.0) {
        c->w_active = 0;
        c->x_w = 0.0;
        return 0.0;
    }
    c->x_w = pmax(c->x_w + c->T * k_i * e, 0.0);
    return pmax(out, 0.0);
}

/* ------------------------------------------------------------------ LESO and law (ladrc.py) */
static void leso_advance(const struct sbw_ctrl *c, double *z1, double *z2, double z3, double gu)
{
    /* ZOH of x1' = x2, x2' = x3 + g u, x3' = 0 over one period, eq (32) */
    double T = c->T;
    double a = *z1 + T * *z2 + 0.5 * T * T * (z3 + gu);
    double b = *z2 + T * (z3 + gu);
    *z1 = a;
    *z2 = b;
}

static double period_input(const struct sbw_ctrl *c, double gu, double P_cmd, double *P_hat)
{
    /* g*u plus the copper-loss change, -(2/C_dc) dP/dt by (27), through the first-order d loop */
    double P_next = *P_hat + c->a_d * (P_cmd - *P_hat);
    double x = gu - (2.0 / c->nom.C_dc) * (P_next - *P_hat) / c->T;
    *P_hat = P_next;
    return x;
}

static double input_gain(const struct sbw_nominal *n, double omega_r, double i_q, double i_d, double floor_)
{
    /* g of (30): -3 dP/di_q / (1.5 C_dc L_q), magnitude floored, sign of the back-EMF kept */
    double a = n->psi_f * omega_r + omega_r * n->L_d * i_d + 2.0 * n->R_s * i_q;
    if (fabs(a) < floor_)
        a = ((omega_r != 0.0 ? omega_r : a) >= 0.0) ? floor_ : -floor_;
    return -3.0 * a / (n->C_dc * n->L_q);
}

static double control_action(double z1, double z2, double z3, double y_ref, double k_p, double k_d)
{
    return k_p * (y_ref - z1) - k_d * z2 - z3; /* g u of eq (36) */
}

/* ------------------------------------------------------------------ one period (base.py step) */
static int faulty(const struct sbw_ctrl *c, const struct sbw_measurement *m)
{
    const double v[] = {m->t, m->u_dc, m->i_q, m->i_d, m->omega_m, m->delta_f, m->delta_cmd, m->v};
    for (unsigned i = 0; i < sizeof v / sizeof v[0]; i++)
        if (!isfinite(v[i]))
            return 1;
    const struct sbw_params *p = &c->par;
    return !(p->U_fault_min <= m->u_dc && m->u_dc <= p->U_fault_max) ||
           pmax(fabs(m->i_q), fabs(m->i_d)) > p->I_fault;
}

struct sbw_command sbw_ctrl_step(struct sbw_ctrl *c, const struct sbw_measurement *m)
{
    const struct sbw_nominal *n = &c->nom;
    const struct sbw_params *p = &c->par;
    const double T = c->T;
    struct sbw_command off = {SBW_MODE_OFF, 0.0, 0.0, 0.0};
    if (c->fault || faulty(c, m)) { /* latched until reset */
        c->fault = 1;
        c->state = SBW_STATE_FAULT;
        c->regen = c->derating = 0;
        return off;
    }
    if (!c->started) {
        c->started = 1;
        c->delta_hat = m->delta_f;
        c->r_f = m->delta_cmd;
        c->dr_f = 0.0;
        c->z1 = m->u_dc * m->u_dc; /* LESO starts on the first measurement */
        c->z2 = c->z3 = 0.0;
        c->P_hat = 1.5 * n->R_s * pow(m->i_d, 2);
    }
    c->u_dc_last = m->u_dc;
    double ddelta = m->omega_m / n->kappa; /* road-wheel rate from the 1 ms speed frame */
    /* complementary filter: integrate the fast rate, pull towards the held 10 ms angle */
    c->delta_hat += T * ddelta + (T / p->tau_angle) * (m->delta_f - c->delta_hat);
    /* hands off: the demand is the active return, from the demand at the release towards 0 */
    double delta_cmd = m->delta_cmd;
    if (m->hands_off) {
        if (c->hands_off) {
            double r = c->r_ret, step = T * p->return_rate;
            c->r_ret = r > step ? r - step : r < -step ? r + step : 0.0;
        } else {
            c->r_ret = c->r_f; /* bumpless: from the demand the servo was holding */
        }
        delta_cmd = c->r_ret;
    }
    c->hands_off = m->hands_off != 0;
    /* critically damped tracking filter: the rate of SteerAngleCmd for the servo feed-forward */
    double w = p->omega_ref;
    c->dr_f += T * (w * w * (delta_cmd - c->r_f) - 2.0 * w * c->dr_f);
    c->r_f += T * c->dr_f;
    double i_steer = servo_step(c, delta_cmd, c->delta_hat, ddelta, T, c->dr_f);
    c->i_steer = i_steer;

    double omega_r = n->P_n * m->omega_m;
    double wr = fabs(omega_r);
    double u_lim = p->u_margin * n->m_svpwm * m->u_dc;
    double iq_max = n->I_max;
    double ff_d = n->R_s * m->i_d - omega_r * n->L_q * m->i_q;                      /* eq (26) */
    double ff_q = n->R_s * m->i_q + omega_r * n->L_d * m->i_d + n->psi_f * omega_r; /* (26)/(37) */

    /* stage III: wheel moving towards centre while the steering demand brakes */
    int braking = i_steer * m->omega_m < 0.0 && fabs(i_steer) > p->i_regen_on;
    int towards = c->delta_hat * m->omega_m < 0.0;
    double w_on = c->regen ? p->omega_regen_off : p->omega_regen_on;
    int stage3 = braking && towards && fabs(m->omega_m) > w_on; /* the LADRC owns the q axis */

    /* q-current bounds (eq (40), section 2.4) in the braking direction s = sign(i_steer) */
    double s = i_steer > 0 ? 1.0 : -1.0;
    double mag_steer = pmin(fabs(i_steer), iq_max);
    double f_warn = 1.0 - ramp(m->u_dc, p->U_warn, p->U_warn_zero);
    double mag_p = wr > 1e-6 ? p->P_max / (1.5 * n->psi_f * wr) : INFINITY;
    int limited = f_warn < 1.0 || mag_p < mag_steer;
    double mag_hi = pmin(mag_steer * f_warn, mag_p);
    double mag_w = speed_limiter(c, fabs(m->omega_m), m->u_dc, stage3 ? fabs(m->i_q) : 0.0, stage3);
    double band = pmax(mag_steer - p->dI_bus, 0.0);
    double mag_lo = pmin(pmax(mag_w, band), iq_max);
    if (mag_lo > mag_hi)
        mag_hi = mag_lo; /* safety before the bus */
    double u_less = c->K_pq * (s * mag_lo - m->i_q) + c->x_q;
    double u_more = c->K_pq * (s * mag_hi - m->i_q) + c->x_q;
    double P_loss_max = pmin(p->P_loss_max, 1.5 * n->R_s * pmax(pow(n->I_max, 2) - pow(m->i_q, 2), 0.0));
    P_loss_max *= ramp(m->u_dc, c->u_dc_ref, p->U_loss);

    /* observer: predict with the input that really acted over the period just ended, correct */
    double gu0 = period_input(c, c->pend_gu[0], c->pend_P[0], &c->P_hat);
    double z1 = c->z1, z2 = c->z2;
    leso_advance(c, &z1, &z2, c->z3, gu0);
    double e = m->u_dc * m->u_dc - z1;
    c->z1 = z1 + c->l_1 * e;
    c->z2 = z2 + c->l_2 * e;
    c->z3 = c->z3 + c->l_3 * e;
    c->g = input_gain(n, omega_r, m->i_q, m->i_d, p->u_g_floor);

    double u, P_req;
    if (stage3) {
        /* law (36) on the state the command will meet: one prediction per period of delay */
        double P_hat = c->P_hat, y1 = c->z1, y2 = c->z2, y3 = c->z3;
        for (int k = 1; k <= c->delay; k++)
            leso_advance(c, &y1, &y2, y3, period_input(c, c->pend_gu[k], c->pend_P[k], &P_hat));
        double g = c->g;
        double r_q = control_action(y1, y2, y3, c->y_ref, c->k_p, c->k_d);
        double lo = pmin(g * u_less, g * u_more), hi = pmax(g * u_less, g * u_more);
        double r_applied = pmin(pmax(r_q, lo), hi);
        /* loss channel: the same law towards U_loss^2 takes what the q axis could not */
        double r_loss = control_action(y1, y2, y3, c->y_loss, c->k_p, c->k_d);
        double P_l = P_hat + 0.5 * n->C_dc * (r_applied - r_loss) / p->omega_ci;
        u = clip(r_applied / g, pmin(u_less, u_more), pmax(u_less, u_more));
        P_req = clip(pmax(P_l, 0.0), 0.0, P_loss_max);
    } else {
        u = c->K_pq * (clip(i_steer, -iq_max, iq_max) - m->i_q) + c->x_q;
        P_req = 0.0;
    }
    /* d axis: field weakening where the steady-state voltage would exceed the limit, or the
     * copper-loss current the bus law asks for (both negative) */
    double i_d_ref = 0.0;
    if (wr > 1.0) {
        double rad = pow(p->fw_margin * u_lim / wr, 2) - pow(n->L_q * m->i_q, 2);
        double i_fw = rad > 0 ? (sqrt(rad) - n->psi_f) / n->L_d : -n->I_max;
        i_d_ref = pmin(i_fw, 0.0);
    }
    if (P_req > 0.0)
        i_d_ref = pmin(i_d_ref, -sqrt(P_req / (1.5 * n->R_s)));
    i_d_ref = pmax(i_d_ref, -n->I_max);
    c->i_d_ref = i_d_ref;
    double P_loss = 1.5 * n->R_s * i_d_ref * i_d_ref; /* what the d axis really burns */
    double u_d = ff_d + c->K_pd * (i_d_ref - m->i_d) + c->x_d;
    /* voltage limit (40): |u_dq| <= u_lim, d axis first (it carries the field weakening) */
    u_d = clip(u_d, -u_lim, u_lim);
    double uq_lim = sqrt(pmax(u_lim * u_lim - u_d * u_d, 0.0));
    double u_q_raw = ff_q + u;
    double u_q = clip(u_q_raw, -uq_lim, uq_lim);
    double u_applied = u_q - ff_q;
    /* integrators only while the current loop acts unsaturated (no windup) */
    if (fabs(u_d) < u_lim)
        c->x_d += T * c->K_id * (i_d_ref - m->i_d);
    if (!stage3 && u_q == u_q_raw)
        c->x_q += T * c->K_iq * (clip(i_steer, -iq_max, iq_max) - m->i_q);
    /* the observer is fed what is really commanded, after (40) and the loss limits: no windup */
    for (int k = 0; k < c->delay; k++) {
        c->pend_gu[k] = c->pend_gu[k + 1];
        c->pend_P[k] = c->pend_P[k + 1];
    }
    c->pend_gu[c->delay] = c->g * u_applied;
    c->pend_P[c->delay] = P_loss;

    c->regen = stage3;
    c->P_loss = P_loss;
    c->derating = stage3 && (limited || mag_w > band || P_req > 0.0);
    c->state = c->derating ? SBW_STATE_DERATING : stage3 ? SBW_STATE_REGEN : SBW_STATE_RUN;
    struct sbw_command cmd = {SBW_MODE_VOLTAGE, u_d, u_q, 0.0};
    return cmd;
}

/* ------------------------------------------------------------------ tables by name */
static const char *const param_names[] = {
#define SBW_NAME(name, def) #name,
    SBW_PARAMS(SBW_NAME)
#undef SBW_NAME
};
static const char *const nominal_names[] = {
#define SBW_NAME(name) #name,
    SBW_NOMINAL(SBW_NAME)
#undef SBW_NAME
};
#define COUNT(a) ((int)(sizeof a / sizeof a[0]))

int sbw_param_count(void) { return COUNT(param_names); }
const char *sbw_param_name(int i) { return i >= 0 && i < COUNT(param_names) ? param_names[i] : 0; }

double sbw_param_get(const struct sbw_params *p, int i)
{
    int k = 0;
#define SBW_GET(name, def) if (k++ == i) return p->name;
    SBW_PARAMS(SBW_GET)
#undef SBW_GET
    return NAN;
}

int sbw_nominal_count(void) { return COUNT(nominal_names); }
const char *sbw_nominal_name(int i) { return i >= 0 && i < COUNT(nominal_names) ? nominal_names[i] : 0; }

double sbw_nominal_get(const struct sbw_nominal *n, int i)
{
    int k = 0;
#define SBW_GET(name) if (k++ == i) return n->name;
    SBW_NOMINAL(SBW_GET)
#undef SBW_GET
    return NAN;
}
