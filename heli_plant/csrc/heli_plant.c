/* The plant models of heli_plant.h, one step at a time (the batch paths are hp_lanes.c).  Every
 * expression, here and in hp_shared.h (the full model's equations, which the lanes compile too), keeps
 * the grouping and order of the reference (heli_plant/models.py), so that both round alike. */
#include "heli_plant.h"

#include <math.h>

#include "hp_shared.h"

static double sq(double v) { return pow(v, 2.0); }   /* as Python's v ** 2 (libm's pow: see the build) */

int hp_init(hp_plant *pl, const hp_params *p)
{
    int i;
    double *k = pl->k;
    if (p->substeps < 1 || p->substeps > 100) {
        return -1;
    }
    pl->p = *p;
    pl->n_states = 6;
    pl->has_stops = 0;
    pl->saturates = 0;
    pl->lag = 0;
    for (i = 0; i < 12; i++) {
        k[i] = 0.0;
    }
    for (i = 0; i < 3; i++) {
        pl->base_mu[i] = 0.0;
        pl->base_cc[i] = 0.0;
    }
    pl->inertia[0] = p->j_e;
    pl->inertia[1] = p->j_p;
    pl->inertia[2] = p->j_t;
    switch (p->model) {
    case HP_MODEL_PAPER_LINEAR:
        pl->inertia[0] = p->m_w * sq(p->l_w) + 2.0 * p->m_f * sq(p->l_a);
        pl->inertia[1] = 2.0 * p->m_f * sq(p->l_h);
        pl->inertia[2] = p->m_w * sq(p->l_w) + 2.0 * p->m_f * sq(p->l_h) + 2.0 * p->m_f * sq(p->l_a);
        break;
    case HP_MODEL_QUANSER_NONLINEAR:
        pl->has_stops = 1;
        pl->saturates = 1;
        k[K_KE] = p->kf * p->l_a / p->j_e;
        k[K_KP] = p->kf * p->l_h / p->j_p;
        k[K_KT] = p->kf * p->l_a / p->j_t;
        k[K_GE] = p->g * (p->l_w * p->m_w - p->l_a * p->m_f - p->l_a * p->m_b) / p->j_e;
        k[K_IJE] = 1.0 / p->j_e;
        k[K_IJP] = 1.0 / p->j_p;
        k[K_IJT] = 1.0 / p->j_t;
        break;
    case HP_MODEL_FULL: {
        double m = p->m_f + p->m_b;
        pl->has_stops = 1;
        pl->saturates = 1;
        k[K_JR] = m * sq(p->l_h);
        k[K_A] = p->m_w * sq(p->l_w) + m * sq(p->l_a);
        k[K_TG] = p->g * (p->l_w * p->m_w - p->l_a * m);
        k[K_KH] = p->kf * p->l_h;
        k[K_KA] = p->kf * p->l_a;
        pl->lag = p->rotor_tau > 0.0;
        k[K_ITAU] = pl->lag ? 1.0 / p->rotor_tau : 0.0;
        pl->n_states = pl->lag ? 8 : 6;
        pl->inertia[0] = k[K_A];
        pl->inertia[1] = k[K_JR];
        pl->inertia[2] = k[K_A] + k[K_JR];
        pl->base_mu[0] = p->mu_e;
        pl->base_mu[1] = p->mu_p;
        pl->base_mu[2] = p->mu_t;
        pl->base_cc[0] = p->coulomb_e;
        pl->base_cc[1] = p->coulomb_p;
        pl->base_cc[2] = p->coulomb_t;
        break;
    }
    case HP_MODEL_BRENTARI:
        pl->saturates = 1;
        k[K_IJE] = 1.0 / p->j_e;
        k[K_IJP] = 1.0 / p->j_p;
        k[K_IJT] = 1.0 / p->j_t;
        break;
    default:
        return -1;
    }
    pl->thrust_front = 1.0;
    pl->thrust_back = 1.0;
    for (i = 0; i < 3; i++) {
        pl->extra_viscous[i] = 0.0;
        pl->extra_coulomb[i] = 0.0;
        pl->fric_xv[i] = 0.0;
        pl->fric_xc[i] = 0.0;
        pl->mu[i] = 0.0;
        pl->cc[i] = 0.0;
        pl->iw[i] = 0.0;
    }
    pl->fric_h = -1.0;
    pl->fric_on = 0;
    for (i = 0; i < HP_MAX_STATES; i++) {
        pl->x[i] = 0.0;
        pl->x_bad[i] = 0.0;
    }
    pl->t = 0.0;
    return 0;
}

/* Totals of model and fault friction, and the Coulomb smoothing width for sub-step h
 * (hp_coulomb_width). */
void hp_refresh_friction(hp_plant *pl, double h)
{
    int i;
    int on = 0;
    double w0 = pl->p.friction_smoothing;
    for (i = 0; i < 3; i++) {
        double m = pl->base_mu[i] + pl->extra_viscous[i];
        double c = pl->base_cc[i] + pl->extra_coulomb[i];
        pl->mu[i] = m;
        pl->cc[i] = c;
        pl->iw[i] = 1.0 / hp_coulomb_width(c, h, pl->inertia[i], w0);
        if (m != 0.0 || c != 0.0) {
            on = 1;
        }
        pl->fric_xv[i] = pl->extra_viscous[i];
        pl->fric_xc[i] = pl->extra_coulomb[i];
    }
    pl->fric_on = on;
    pl->fric_h = h;
}

/* friction torque on axis i at rate v: -mu v - c tanh(v / w) */
static double friction(const hp_plant *pl, int i, double v)
{
    return -pl->mu[i] * v - pl->cc[i] * tanh(v * pl->iw[i]);
}

static double brentari_force(double v)
{
    if (v >= 0.0) {
        return v <= 2.0 ? 0.0278 * v * v : 0.111 * v - 0.111;
    }
    if (v >= -1.0) {
        return -0.0121 * v * v;
    }
    return -0.0121 + 0.0242 * (v + 1.0);
}

static void deriv_paper_linear(const hp_plant *pl, const double *x, double v_front, double v_back,
                               double d_eps, double d_rho, double *dx)
{
    const hp_params *p = &pl->p;
    double vf = pl->thrust_front * v_front;
    double vb = pl->thrust_back * v_back;
    double dde = p->b1 * (vf + vb - 2.0 * p->v_op) + d_eps;
    double ddr = p->b2 * (vf - vb) + d_rho;
    double ddl = p->b3 * x[1];
    if (pl->fric_on) {
        dde += friction(pl, 0, x[3]) / pl->inertia[0];
        ddr += friction(pl, 1, x[4]) / pl->inertia[1];
        ddl += friction(pl, 2, x[5]) / pl->inertia[2];
    }
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    dx[3] = dde;
    dx[4] = ddr;
    dx[5] = ddl;
}

static void deriv_quanser(const hp_plant *pl, const double *x, double v_front, double v_back,
                          double d_eps, double d_rho, double *dx)
{
    const double *k = pl->k;
    double vf = pl->thrust_front * v_front;
    double vb = pl->thrust_back * v_back;
    double vs = vf + vb;
    double r = x[1];
    double dde = k[K_KE] * vs * cos(r) - k[K_GE] + d_eps;
    double ddr = k[K_KP] * (vf - vb) + d_rho;
    double ddl = -k[K_KT] * vs * sin(r);
    if (pl->fric_on) {
        dde += friction(pl, 0, x[3]) * k[K_IJE];
        ddr += friction(pl, 1, x[4]) * k[K_IJP];
        ddl += friction(pl, 2, x[5]) * k[K_IJT];
    }
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    dx[3] = dde;
    dx[4] = ddr;
    dx[5] = ddl;
}

/* The Lagrangian model: its rates are hp_shared.h's hp_full_rates. */
static void deriv_full(const hp_plant *pl, const hp_full_consts *c, const double *x, double v_front,
                       double v_back, double d_eps, double d_rho, double *dx)
{
    double duf, dub;
    hp_full_rates(c, x[0], x[1], x[3], x[4], x[5], pl->lag ? x[6] : 0.0, pl->lag ? x[7] : 0.0, v_front, v_back,
                  d_eps, d_rho, &dx[3], &dx[4], &dx[5], &duf, &dub);
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    if (pl->lag) {
        dx[6] = duf;
        dx[7] = dub;
    }
}

static void deriv_brentari(const hp_plant *pl, const double *x, double v_front, double v_back,
                           double d_eps, double d_rho, double *dx)
{
    const hp_params *b = &pl->p;
    const double *k = pl->k;
    double ff = pl->thrust_front * brentari_force(v_front);
    double fb = pl->thrust_back * brentari_force(v_back);
    double fs = ff + fb;
    double fd = ff - fb;
    double eps = x[0];
    double th = x[1];
    double se = sin(eps);
    double ce = cos(eps);
    double st = sin(th);
    double ct = cos(th);
    double ddl = -b->c_lambda * x[5] - b->b_lambda * ce * st * fs;
    double dde = -(b->a_eps1 + b->a_eps2 * ct) * se - b->c_eps * x[3] + b->b_eps * ct * fs + d_eps;
    double ddt = -b->a_theta * ce * st - b->c_theta * x[4] + b->b_theta * fd + d_rho;
    if (pl->fric_on) {
        dde += friction(pl, 0, x[3]) * k[K_IJE];
        ddt += friction(pl, 1, x[4]) * k[K_IJP];
        ddl += friction(pl, 2, x[5]) * k[K_IJT];
    }
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    dx[3] = dde;
    dx[4] = ddt;
    dx[5] = ddl;
}

/* ``fc``: the full model's numbers (hp_full_consts_of), read by that model only */
static void derivatives(const hp_plant *pl, const hp_full_consts *fc, const double *x, double v_front,
                        double v_back, double d_eps, double d_rho, double *dx)
{
    switch (pl->p.model) {
    case HP_MODEL_PAPER_LINEAR:
        deriv_paper_linear(pl, x, v_front, v_back, d_eps, d_rho, dx);
        break;
    case HP_MODEL_QUANSER_NONLINEAR:
        deriv_quanser(pl, x, v_front, v_back, d_eps, d_rho, dx);
        break;
    case HP_MODEL_FULL:
        deriv_full(pl, fc, x, v_front, v_back, d_eps, d_rho, dx);
        break;
    default:
        deriv_brentari(pl, x, v_front, v_back, d_eps, d_rho, dx);
        break;
    }
}

void hp_derivatives(const hp_plant *pl, const double *x, double v_front, double v_back,
                    double d_eps, double d_rho, double *dx)
{
    hp_full_consts fc;
    hp_full_consts_of(pl, &fc);
    derivatives(pl, &fc, x, v_front, v_back, d_eps, d_rho, dx);
}

/* Inelastic end stops (hp_stop_axis) on elevation and pitch. */
static void apply_stops(const hp_plant *pl, double *x)
{
    const hp_params *p = &pl->p;
    hp_stop_axis(&x[0], &x[3], p->elevation_min, p->elevation_max);
    hp_stop_axis(&x[1], &x[4], -p->pitch_limit, p->pitch_limit);
}

int hp_commit(hp_plant *pl, const double *x, double dt, int diverged)
{
    int i;
    int n = pl->n_states;
    if (diverged) {
        for (i = 0; i < n; i++) {
            pl->x_bad[i] = x[i];
        }
        return HP_DIVERGED;
    }
    for (i = 0; i < n; i++) {
        pl->x[i] = x[i];
    }
    pl->t += dt;
    return HP_OK;
}

int hp_step(hp_plant *pl, double v_front, double v_back, double dt, double d_eps, double d_rho)
{
    double x[HP_MAX_STATES], k1[HP_MAX_STATES], k2[HP_MAX_STATES], k3[HP_MAX_STATES], k4[HP_MAX_STATES];
    double tmp[HP_MAX_STATES];
    double h, hh, h6;
    hp_full_consts fc;
    int n = pl->n_states;
    int s, i;
    int r = hp_prepare(pl, v_front, v_back, dt, d_eps, d_rho, &v_front, &v_back);
    if (r != HP_OK) {
        return r;
    }
    hp_full_consts_of(pl, &fc);
    h = dt / (double)pl->p.substeps;
    hh = 0.5 * h;
    h6 = h / 6.0;
    for (i = 0; i < n; i++) {
        x[i] = pl->x[i];
    }
    for (s = 0; s < pl->p.substeps; s++) {
        derivatives(pl, &fc, x, v_front, v_back, d_eps, d_rho, k1);
        for (i = 0; i < n; i++) {
            tmp[i] = x[i] + hh * k1[i];
        }
        derivatives(pl, &fc, tmp, v_front, v_back, d_eps, d_rho, k2);
        for (i = 0; i < n; i++) {
            tmp[i] = x[i] + hh * k2[i];
        }
        derivatives(pl, &fc, tmp, v_front, v_back, d_eps, d_rho, k3);
        for (i = 0; i < n; i++) {
            tmp[i] = x[i] + h * k3[i];
        }
        derivatives(pl, &fc, tmp, v_front, v_back, d_eps, d_rho, k4);
        for (i = 0; i < n; i++) {
            x[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
        }
        if (pl->has_stops) {
            apply_stops(pl, x);
        }
    }
    return hp_commit(pl, x, dt, hp_not_finite(x, n));
}

int hp_run(hp_plant *pl, int n, const double *v_front, const double *v_back, const double *dt,
           double *angles, int *code)
{
    int i;
    *code = HP_OK;
    for (i = 0; i < n; i++) {
        int r = hp_step(pl, v_front[i], v_back[i], dt[i], 0.0, 0.0);
        if (r != HP_OK) {
            *code = r;
            return i;
        }
        angles[3 * i] = pl->x[0];
        angles[3 * i + 1] = pl->x[1];
        angles[3 * i + 2] = pl->x[2];
    }
    return n;
}

int hp_set_full_lumped(hp_plant *pl, double j_p, double j_e, double t_g, double kf_front, double kf_back,
                       const double *mu, const double *coulomb, double rotor_tau)
{
    int i;
    double *k = pl->k;
    if (pl->p.model != HP_MODEL_FULL) {
        return -1;
    }
    k[K_JR] = j_p;
    k[K_A] = j_e;
    k[K_TG] = t_g;
    k[K_KH] = pl->p.l_h;
    k[K_KA] = pl->p.l_a;
    pl->thrust_front = kf_front;
    pl->thrust_back = kf_back;
    pl->lag = rotor_tau > 0.0;
    k[K_ITAU] = pl->lag ? 1.0 / rotor_tau : 0.0;
    pl->n_states = pl->lag ? 8 : 6;
    pl->inertia[0] = j_e;
    pl->inertia[1] = j_p;
    pl->inertia[2] = j_e + j_p;
    for (i = 0; i < 3; i++) {
        pl->base_mu[i] = mu[i];
        pl->base_cc[i] = coulomb[i];
    }
    pl->fric_h = -1.0;   /* the friction totals are refreshed at the next step */
    return 0;
}

