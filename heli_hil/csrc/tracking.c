/* The flight's tracking indices in C (tracking.h): AxisAccumulator.add's operations, in its order. */
#include "tracking.h"

#include <math.h>
#include <stddef.h>

static void hh_integrals_add(hh_integrals *s, double h, double t_prev, double t, double e, double ae)
{
    const double e0 = s->e;
    s->ise += 0.5 * h * (e0 * e0 + e * e);
    s->iae += 0.5 * h * (s->ae + ae);
    s->itae += 0.5 * h * (t_prev * s->ae + t * ae);
}

void hh_axis_add(hh_axis *a, double t, double e, double u, double e_shaped)
{
    double t_prev, h, ae, a_s;
    if (!a->started) {
        a->t0 = t;
    }
    a->t_abs = t;
    t -= a->t0;
    t_prev = a->t;
    h = t - t_prev;
    ae = fabs(e);
    a_s = fabs(e_shaped);
    if (a->started) {
        const double u0 = a->u;
        hh_integrals_add(&a->paper, h, t_prev, t, e, ae);
        hh_integrals_add(&a->shaped, h, t_prev, t, e_shaped, a_s);
        a->effort_u2 += 0.5 * h * (u0 * u0 + u * u);
        a->total_variation += fabs(u - u0);
    } else {
        a->started = 1;
    }
    a->paper.e = e;
    a->paper.ae = ae;
    a->paper.sum_e2 += e * e;
    a->shaped.e = e_shaped;
    a->shaped.ae = a_s;
    a->shaped.sum_e2 += e_shaped * e_shaped;
    a->t = t;
    a->u = u;
    if (a->window > 0u && a->recent != NULL && a->n >= 0) {
        a->recent[(uint64_t)a->n % a->window] = ae;
    }
    a->n += 1;
}

void hh_tracking_add(hh_tracking *tr, double t, double e0, double u0, double s0, double e1, double u1, double s1,
                     double e2, double u2, double s2, int32_t with_third)
{
    hh_axis_add(&tr->axis[0], t, e0, u0, s0);
    hh_axis_add(&tr->axis[1], t, e1, u1, s1);
    if (with_third) {
        hh_axis_add(&tr->axis[2], t, e2, u2, s2);
    }
}
