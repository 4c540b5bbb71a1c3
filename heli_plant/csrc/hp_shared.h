/* What the plant's single path (heli_plant.c) and its lanes (hp_lanes.c) share: the full model's
 * equations and the end stops, written once, and the checks and bookkeeping around a step.
 *
 * The equations are static inline so that each includer compiles them with its own libm calls:
 * HP_SIN, HP_COS and HP_TANH are libm's sin, cos and tanh unless the includer defines them first
 * (hp_lanes.c names them so the compiler may call libmvec's vector variants).  Private to the
 * plant's sources; callers use heli_plant.h.
 */
#ifndef HP_SHARED_H
#define HP_SHARED_H

#include <float.h>
#include <math.h>

#include "heli_plant.h"

#ifndef HP_SIN
#define HP_SIN sin
#define HP_COS cos
#define HP_TANH tanh
#endif

#if defined(__GNUC__)
#define HP_ALWAYS_INLINE __attribute__((always_inline))
#else
#define HP_ALWAYS_INLINE
#endif

/* the model's constants in pl->k, by model */
enum { K_KE, K_KP, K_KT, K_GE, K_IJE, K_IJP, K_IJT };          /* quanser-nonlinear, brentari (K_IJ*) */
enum { K_JR, K_A, K_TG, K_KH, K_KA, K_ITAU };                   /* full */

/* One full plant's numbers for a step: its constants, its thrust factors and the friction totals of
 * the step's sub-step length (hp_full_consts_of fills it after hp_prepare). */
typedef struct {
    double jr, a, tg, kh, ka, itau;
    double tf, tb;
    double mu0, mu1, mu2, cc0, cc1, cc2, iw0, iw1, iw2;
    int lag, fric_on;
    int coulomb;    /* 0: cc0..cc2 are all zero, and the Coulomb terms (then +-0.0) are left out */
} hp_full_consts;

/* The full model's rates (the derivation is models.Full's docstring): the accelerations of
 * elevation, pitch and travel and, with rotor lag, the rotor voltages' rates, at the state
 * (eps, rho, de, dr, dl, and the rotor voltages xf, xb when lagged) with v_front and v_back held
 * (after saturation).  Scalars in and out, so that a loop over lanes vectorises. */
static inline HP_ALWAYS_INLINE void hp_full_rates(const hp_full_consts *c, double eps, double rho, double de,
                                                  double dr, double dl, double xf, double xb, double v_front,
                                                  double v_back, double d_eps, double d_rho, double *o_dde,
                                                  double *o_ddr, double *o_ddl, double *o_duf, double *o_dub)
{
    double uf, ub, duf = 0.0, dub = 0.0;
    double vs, se, ce, sr, cr, jr, a, sr2, src, ce2, sce, dl2, je, jl, q_r, q_e, q_l;
    if (c->lag) {
        uf = xf;
        ub = xb;
        duf = (v_front - uf) * c->itau;
        dub = (v_back - ub) * c->itau;
    } else {
        uf = v_front;
        ub = v_back;
    }
    uf *= c->tf;
    ub *= c->tb;
    vs = uf + ub;
    se = HP_SIN(eps);
    ce = HP_COS(eps);
    sr = HP_SIN(rho);
    cr = HP_COS(rho);
    jr = c->jr;
    a = c->a;
    sr2 = sr * sr;
    src = sr * cr;
    ce2 = ce * ce;
    sce = se * ce;
    dl2 = dl * dl;
    je = a + jr * sr2;
    jl = a * ce2 + jr * (sr2 * se * se + cr * cr);
    q_r = c->kh * (uf - ub);
    q_e = c->ka * vs * cr - c->tg * ce;
    q_l = -c->ka * vs * ce * sr;
    if (c->fric_on && c->coulomb) {
        q_e -= c->mu0 * de + c->cc0 * HP_TANH(de * c->iw0);
        q_r -= c->mu1 * dr + c->cc1 * HP_TANH(dr * c->iw1);
        q_l -= c->mu2 * dl + c->cc2 * HP_TANH(dl * c->iw2);
    } else if (c->fric_on) {
        /* the same sums to the bit but for a zero's sign, without the three tanh */
        q_e -= c->mu0 * de;
        q_r -= c->mu1 * dr;
        q_l -= c->mu2 * dl;
    }
    *o_ddr = q_r / jr + src * (de * de - ce2 * dl2) + d_rho;
    *o_dde = (q_e - 2.0 * jr * src * dr * de - sce * (a - jr * sr2) * dl2) / je + d_eps;
    *o_ddl = (q_l + 2.0 * (sce * (a - jr * sr2) * de + jr * src * ce2 * dr) * dl) / jl;
    *o_duf = duf;
    *o_dub = dub;
}

/* The Coulomb term's smoothing width for sub-step h on an axis of inertia j: c tanh(v / w) has the
 * slope c / w at v = 0, a stiff damping term that RK4 keeps stable for h c / (w j) below about 2.7,
 * so w is at least c h / j (and never below friction_smoothing, w0). */
static inline HP_ALWAYS_INLINE double hp_coulomb_width(double c, double h, double j, double w0)
{
    double wc = c * h / j;
    return wc > w0 ? wc : w0;
}

/* An inelastic end stop on one axis: the angle clamped to [lo, hi], the rate into the stop zeroed
 * (it may leave freely). */
static inline HP_ALWAYS_INLINE void hp_stop_axis(double *angle, double *rate, double lo, double hi)
{
    if (*angle < lo) {
        *angle = lo;
        if (*rate < 0.0) {
            *rate = 0.0;
        }
    } else if (*angle > hi) {
        *angle = hi;
        if (*rate > 0.0) {
            *rate = 0.0;
        }
    }
}

/* A motor voltage saturated at +-vm. */
static inline HP_ALWAYS_INLINE double hp_saturate(double v, double vm)
{
    return v > vm ? vm : (v < -vm ? -vm : v);
}

/* The friction totals and smoothing widths of ``pl`` for sub-step h (what hp_prepare refreshes). */
void hp_refresh_friction(hp_plant *pl, double h);

/* Whether the friction totals are not those for sub-step h and the fault hooks as they are now. */
static inline int hp_friction_stale(const hp_plant *pl, double h)
{
    int i;
    if (h != pl->fric_h) {
        return 1;
    }
    for (i = 0; i < 3; i++) {
        if (pl->fric_xv[i] != pl->extra_viscous[i] || pl->fric_xc[i] != pl->extra_coulomb[i]) {
            return 1;
        }
    }
    return 0;
}

/* Not finite anywhere, the reference's test: the sum of the state minus itself is not zero (so a sum
 * that overflows counts too).  When every value is below DBL_MAX / HP_MAX_STATES no sum of them can
 * overflow, and the answer is no without the sum's chain of dependent additions. */
static inline int hp_not_finite(const double *x, int n)
{
    int i;
    int small = 1;
    double s = 0.0;
    for (i = 0; i < n; i++) {
        small &= fabs(x[i]) < DBL_MAX / HP_MAX_STATES;
    }
    if (small) {
        return 0;
    }
    for (i = 0; i < n; i++) {
        s += x[i];
    }
    return s - s != 0.0;
}

/* The checks hp_step makes before it steps, in its order (HP_OK or the code it returns), then the
 * friction totals for the sub-step length refreshed if stale and the voltages saturated into *vf_sat,
 * *vb_sat. */
static inline int hp_prepare(hp_plant *pl, double v_front, double v_back, double dt, double d_eps, double d_rho,
                             double *vf_sat, double *vb_sat)
{
    double h;
    if (!(isfinite(v_front) && isfinite(v_back))) {
        return HP_BAD_VOLTAGE;
    }
    if (!(isfinite(d_eps) && isfinite(d_rho))) {
        return HP_BAD_DISTURBANCE;
    }
    if (!(dt > 0.0)) {
        return HP_BAD_STEP;
    }
    if (hp_not_finite(pl->x, pl->n_states)) {
        return HP_BAD_STATE;
    }
    h = dt / (double)pl->p.substeps;
    if (hp_friction_stale(pl, h)) {
        hp_refresh_friction(pl, h);
    }
    if (pl->saturates) {
        v_front = hp_saturate(v_front, pl->p.v_max);
        v_back = hp_saturate(v_back, pl->p.v_max);
    }
    *vf_sat = v_front;
    *vb_sat = v_back;
    return HP_OK;
}

/* A full plant's numbers for its next step (after hp_prepare). */
static inline void hp_full_consts_of(const hp_plant *pl, hp_full_consts *c)
{
    const double *k = pl->k;
    c->jr = k[K_JR];
    c->a = k[K_A];
    c->tg = k[K_TG];
    c->kh = k[K_KH];
    c->ka = k[K_KA];
    c->itau = k[K_ITAU];
    c->tf = pl->thrust_front;
    c->tb = pl->thrust_back;
    c->mu0 = pl->mu[0];
    c->mu1 = pl->mu[1];
    c->mu2 = pl->mu[2];
    c->cc0 = pl->cc[0];
    c->cc1 = pl->cc[1];
    c->cc2 = pl->cc[2];
    c->iw0 = pl->iw[0];
    c->iw1 = pl->iw[1];
    c->iw2 = pl->iw[2];
    c->lag = pl->lag;
    c->fric_on = pl->fric_on;
    c->coulomb = 1;    /* the single path: the reference's sums, to the bit */
}

/* The end of a step that reached state x: HP_DIVERGED when ``diverged`` (x kept in x_bad, the plant
 * unchanged: hp_not_finite's answer for x), else the state taken and the time advanced by dt (HP_OK). */
int hp_commit(hp_plant *pl, const double *x, double dt, int diverged);

#endif
