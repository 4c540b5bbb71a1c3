/* The flight's tracking indices, accumulated a tick at a time: heli_hil.metrics.AxisAccumulator in C.
 *
 * The seed paper's ISE, IAE, ITAE and RMSE (the sum of e^2) of two errors an axis, its input's effort and
 * total variation, and |e| of the last ``window`` ticks, by the trapezoid rule over the ticks' times.  The
 * same operations in the same order as AxisAccumulator.add (no contraction into fused multiply-adds:
 * -ffp-contract=off), so the sums are its sums to the bit (tests/test_tracking_c.py).  One call a tick for the
 * three axes: in a lockstep flight the Python version's three calls cost ~2 us a tick.
 *
 * Purely reactive: no heap, no globals; the last ticks' |e| are the caller's memory (``recent``).
 */
#ifndef HH_TRACKING_H
#define HH_TRACKING_H

#include <stdint.h>

#define HH_AXES 3

/* ISE, IAE, ITAE and the sum of e^2 of one error signal, and its last sample */
typedef struct {
    double ise, iae, itae, sum_e2;
    double e, ae;                  /* the last sample's error and its magnitude */
} hh_integrals;

typedef struct {
    hh_integrals paper, shaped;    /* against the reference input; against the shaped reference */
    double effort_u2, total_variation;
    double t, u;                   /* the last sample's time (from t0) and input */
    double t0, t_abs;              /* the window's start; the last sample's time as given */
    int64_t n;                     /* samples so far */
    int32_t started;
    uint32_t window;               /* >= 1: the ticks ``recent`` holds */
    double *recent;                /* window doubles: |e| of sample k at k % window */
} hh_axis;

typedef struct {
    hh_axis axis[HH_AXES];         /* elevation, pitch, travel */
} hh_tracking;

/* One sample of one axis at time ``t``: its error ``e`` (paper's), input ``u``, error against the shaped
 * reference ``e_shaped`` (AxisAccumulator.add). */
void hh_axis_add(hh_axis *a, double t, double e, double u, double e_shaped);

/* One tick: the first two axes' samples, and the third's when ``with_third`` (its loop flies). */
void hh_tracking_add(hh_tracking *tr, double t, double e0, double u0, double s0, double e1, double u1, double s1,
                     double e2, double u2, double s2, int32_t with_third);

#endif
