/* The plant's batch paths (hp_step_batch, hp_simulate): full plants stepped HP_LANES at a time.
 *
 * A lane block holds up to HP_LANES full plants' states and numbers side by side (structure of
 * arrays), and one RK4 sub-step of all of them is one loop over the lanes, which the compiler turns
 * into vector instructions.  The equations are hp_shared.h's, the ones the single path runs, so a
 * lane does the single path's arithmetic operation for operation; only its sin, cos and tanh may
 * differ: where the build defines HP_LIBMVEC (heli_plant.compiled.vector_math says when: GCC on
 * x86-64 with glibc 2.35 or later, which this file checks again), they are glibc's libmvec vector
 * variants (within 4 ulp, where libm's are within 1), on the widest vectors the CPU has, chosen at
 * run time (AVX-512, AVX2, else SSE2; hp_lanes_width says which; each rounds its own way, so a
 * batch's last bits depend on the CPU).  So the batch equals the single path to rounding
 * (tests/test_compiled_plant.py: 1e-12 relative a step), not to the bit; built without HP_LIBMVEC,
 * to the bit.  Flights step the single path, whose bits are the reference's.
 *
 * Other models take the single path plant by plant; a full plant the single path would refuse (a
 * voltage, disturbance, step or state it checks) is refused by the same checks (hp_prepare) and
 * never enters a lane, so every code and message is the single path's.
 */
#include "heli_plant.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

#if defined(HP_LIBMVEC) && defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && \
    defined(__GLIBC_PREREQ)
#if __GLIBC_PREREQ(2, 35)
#define HP_VECTOR_MATH 1
#endif
#endif

#ifdef HP_VECTOR_MATH
/* libm's functions under names the compiler does not take for its builtins (so it neither merges a
 * sin and a cos into sincos nor assumes errno), declared with the vector variants glibc's libmvec
 * provides (the x86-64 vector function ABI: _ZGV<isa>N<lanes>v_sin and so on) */
double hp_lane_sin(double v) __asm__("sin") __attribute__((simd("notinbranch"), const));
double hp_lane_cos(double v) __asm__("cos") __attribute__((simd("notinbranch"), const));
double hp_lane_tanh(double v) __asm__("tanh") __attribute__((simd("notinbranch"), const));
#define HP_SIN hp_lane_sin
#define HP_COS hp_lane_cos
#define HP_TANH hp_lane_tanh
/* the lanes' loops, vectorised (-fopenmp-simd: OpenMP's simd pragma, no OpenMP runtime); without the
 * vector math a loop of calls to libm would not be, and a compiler may warn that it was asked to */
#define HP_SIMD _Pragma("omp simd")
#else
#define HP_SIMD
#endif

#include "hp_shared.h"

#define HP_LANES 8

/* up to HP_LANES full plants of one sub-step count, side by side */
typedef struct {
    double x[HP_MAX_STATES][HP_LANES];
    double jr[HP_LANES], a[HP_LANES], tg[HP_LANES], kh[HP_LANES], ka[HP_LANES], itau[HP_LANES];
    double tf[HP_LANES], tb[HP_LANES];
    double mu[3][HP_LANES], cc[3][HP_LANES], iw[3][HP_LANES], inertia[3][HP_LANES], w0[HP_LANES];
    double lag[HP_LANES];       /* 1.0: rotor lag (8 states); 0.0: the rotors see the voltages (6) */
    double vf[HP_LANES], vb[HP_LANES], d_eps[HP_LANES], d_rho[HP_LANES];
    double e_min[HP_LANES], e_max[HP_LANES], p_lim[HP_LANES], v_max[HP_LANES];
    double finite[HP_LANES];    /* block_step's answer: 1.0 where the lane's state is finite */
    hp_plant *pl[HP_LANES];     /* hp_step_batch's plant of each lane */
    int n;                      /* lanes in use */
    int substeps;
    int coulomb;                /* 1 when a lane has Coulomb friction (block_step_body) */
    int width;                  /* the vector width its steps run at (lanes_width) */
    double h_widths;            /* the sub-step the friction widths iw are for */
} hp_block;

/* an empty block of plants of ``substeps`` sub-steps stepped at vector width ``width`` (all of it
 * zero, so no lane reads what was not written) */
static void block_init(hp_block *b, int substeps, int width)
{
    memset(b, 0, sizeof *b);
    b->substeps = substeps;
    b->h_widths = -1.0;
    b->width = width;
}

/* The next lane: a full plant's state and its numbers (its friction refreshed for the sub-step, as
 * hp_prepare does).
 *
 * Every lane is stepped as a plant with rotor lag and friction (a loop whose lanes branch apart does
 * not vectorise), to the same numbers: a plant without lag has rotor states equal to its voltages and
 * a zero rate constant (so they stay what its rotors see: block_substep_body), one without friction
 * has zero friction totals (so each friction term adds +0.0, which changes no sum but a zero's sign). */
static int block_put(hp_block *b, hp_plant *pl)
{
    hp_full_consts c;
    int j = b->n++;
    int i;
    hp_full_consts_of(pl, &c);
    for (i = 0; i < HP_MAX_STATES; i++) {
        b->x[i][j] = i < pl->n_states ? pl->x[i] : 0.0;
    }
    b->jr[j] = c.jr;
    b->a[j] = c.a;
    b->tg[j] = c.tg;
    b->kh[j] = c.kh;
    b->ka[j] = c.ka;
    b->itau[j] = c.itau;
    b->tf[j] = c.tf;
    b->tb[j] = c.tb;
    b->mu[0][j] = c.mu0;
    b->mu[1][j] = c.mu1;
    b->mu[2][j] = c.mu2;
    b->cc[0][j] = c.cc0;
    b->cc[1][j] = c.cc1;
    b->cc[2][j] = c.cc2;
    b->iw[0][j] = c.iw0;
    b->iw[1][j] = c.iw1;
    b->iw[2][j] = c.iw2;
    for (i = 0; i < 3; i++) {
        b->inertia[i][j] = pl->inertia[i];
    }
    b->w0[j] = pl->p.friction_smoothing;
    if (j == 0) {
        b->coulomb = 0;
    }
    if (c.cc0 != 0.0 || c.cc1 != 0.0 || c.cc2 != 0.0) {
        b->coulomb = 1;
    }
    b->lag[j] = c.lag ? 1.0 : 0.0;
    b->e_min[j] = pl->p.elevation_min;
    b->e_max[j] = pl->p.elevation_max;
    b->p_lim[j] = pl->p.pitch_limit;
    b->v_max[j] = pl->p.v_max;
    b->d_eps[j] = 0.0;
    b->d_rho[j] = 0.0;
    b->pl[j] = pl;
    return j;
}

/* the lanes past b->n copies of lane 0 (their results are not taken), so that they compute what lane
 * 0 does */
static void block_pad(hp_block *b)
{
    int j, i;
    for (j = b->n; j < HP_LANES; j++) {
        for (i = 0; i < HP_MAX_STATES; i++) {
            b->x[i][j] = b->x[i][0];
        }
        b->jr[j] = b->jr[0];
        b->a[j] = b->a[0];
        b->tg[j] = b->tg[0];
        b->kh[j] = b->kh[0];
        b->ka[j] = b->ka[0];
        b->itau[j] = b->itau[0];
        b->tf[j] = b->tf[0];
        b->tb[j] = b->tb[0];
        for (i = 0; i < 3; i++) {
            b->mu[i][j] = b->mu[i][0];
            b->cc[i][j] = b->cc[i][0];
            b->iw[i][j] = b->iw[i][0];
            b->inertia[i][j] = b->inertia[i][0];
        }
        b->w0[j] = b->w0[0];
        b->lag[j] = b->lag[0];
        b->vf[j] = b->vf[0];
        b->vb[j] = b->vb[0];
        b->d_eps[j] = b->d_eps[0];
        b->d_rho[j] = b->d_rho[0];
        b->e_min[j] = b->e_min[0];
        b->e_max[j] = b->e_max[0];
        b->p_lim[j] = b->p_lim[0];
        b->v_max[j] = b->v_max[0];
    }
}

/* An RK4 stage of one lane: the state x + hk k (k's angle rates k0, k1 and its rates' rates k3..k7;
 * elevation and pitch are what the rates read, travel's angle none of them), its rates y3..y5 (the
 * next stage's angle rates) and the model's rates there, r3..r7.  Scalars in and out, so that the
 * loop over lanes vectorises (over arrays of a lane's state it does not). */
static inline HP_ALWAYS_INLINE void lane_stage(const hp_full_consts *c, double hk, double x0, double x1, double x3,
                                               double x4, double x5, double x6, double x7, double k0, double k1,
                                               double k3, double k4, double k5, double k6, double k7, double vf,
                                               double vb, double de, double dr, double *y3, double *y4,
                                               double *y5, double *r3, double *r4, double *r5, double *r6,
                                               double *r7)
{
    double t3 = x3 + hk * k3;
    double t4 = x4 + hk * k4;
    double t5 = x5 + hk * k5;
    hp_full_rates(c, x0 + hk * k0, x1 + hk * k1, t3, t4, t5, x6 + hk * k6, x7 + hk * k7, vf, vb, de, dr,
                  r3, r4, r5, r6, r7);
    *y3 = t3;
    *y4 = t4;
    *y5 = t5;
}

/* One RK4 sub-step of length h of every lane, with the end stops: hp_step's sub-step, lane by lane
 * (k1..k4 of the angles are the rates of the stage's state, as hp_step's derivatives give them). */
static inline HP_ALWAYS_INLINE void block_substep_body(hp_block *b, double h, int coulomb)
{
    int j;
    double hh = 0.5 * h;
    double h6 = h / 6.0;
HP_SIMD
    for (j = 0; j < HP_LANES; j++) {
        hp_full_consts c;
        double vf = b->vf[j], vb = b->vb[j], de = b->d_eps[j], dr = b->d_rho[j];
        double x0 = b->x[0][j], x1 = b->x[1][j], x2 = b->x[2][j], x3 = b->x[3][j];
        double x4 = b->x[4][j], x5 = b->x[5][j];
        double x6 = b->lag[j] != 0.0 ? b->x[6][j] : vf;
        double x7 = b->lag[j] != 0.0 ? b->x[7][j] : vb;
        double a3, a4, a5, a6, a7, b3, b4, b5, b6, b7, c3, c4, c5, c6, c7, d3, d4, d5, d6, d7;
        double t3, t4, t5, u3, u4, u5, w3, w4, w5;
        c.jr = b->jr[j];
        c.a = b->a[j];
        c.tg = b->tg[j];
        c.kh = b->kh[j];
        c.ka = b->ka[j];
        c.itau = b->itau[j];
        c.tf = b->tf[j];
        c.tb = b->tb[j];
        c.mu0 = b->mu[0][j];
        c.mu1 = b->mu[1][j];
        c.mu2 = b->mu[2][j];
        c.cc0 = b->cc[0][j];
        c.cc1 = b->cc[1][j];
        c.cc2 = b->cc[2][j];
        c.iw0 = b->iw[0][j];
        c.iw1 = b->iw[1][j];
        c.iw2 = b->iw[2][j];
        c.lag = 1;        /* every lane: see block_put */
        c.fric_on = 1;
        c.coulomb = coulomb;
        /* k1 = f(x); k2 = f(x + h/2 k1), k3 = f(x + h/2 k2), k4 = f(x + h k3), each stage's angle rates
         * the rates of its state (t3..t5 of k2, u3..u5 of k3, w3..w5 of k4) */
        hp_full_rates(&c, x0, x1, x3, x4, x5, x6, x7, vf, vb, de, dr, &a3, &a4, &a5, &a6, &a7);
        lane_stage(&c, hh, x0, x1, x3, x4, x5, x6, x7, x3, x4, a3, a4, a5, a6, a7, vf, vb, de, dr,
                   &t3, &t4, &t5, &b3, &b4, &b5, &b6, &b7);
        lane_stage(&c, hh, x0, x1, x3, x4, x5, x6, x7, t3, t4, b3, b4, b5, b6, b7, vf, vb, de, dr,
                   &u3, &u4, &u5, &c3, &c4, &c5, &c6, &c7);
        lane_stage(&c, h, x0, x1, x3, x4, x5, x6, x7, u3, u4, c3, c4, c5, c6, c7, vf, vb, de, dr,
                   &w3, &w4, &w5, &d3, &d4, &d5, &d6, &d7);
        /* k4's angle rates are w3, w4, w5 */
        x0 = x0 + h6 * (x3 + 2.0 * (t3 + u3) + w3);
        x1 = x1 + h6 * (x4 + 2.0 * (t4 + u4) + w4);
        x2 = x2 + h6 * (x5 + 2.0 * (t5 + u5) + w5);
        x3 = x3 + h6 * (a3 + 2.0 * (b3 + c3) + d3);
        x4 = x4 + h6 * (a4 + 2.0 * (b4 + c4) + d4);
        x5 = x5 + h6 * (a5 + 2.0 * (b5 + c5) + d5);
        x6 = x6 + h6 * (a6 + 2.0 * (b6 + c6) + d6);
        x7 = x7 + h6 * (a7 + 2.0 * (b7 + c7) + d7);
        hp_stop_axis(&x0, &x3, b->e_min[j], b->e_max[j]);
        hp_stop_axis(&x1, &x4, -b->p_lim[j], b->p_lim[j]);
        b->x[0][j] = x0;
        b->x[1][j] = x1;
        b->x[2][j] = x2;
        b->x[3][j] = x3;
        b->x[4][j] = x4;
        b->x[5][j] = x5;
        b->x[6][j] = x6;
        b->x[7][j] = x7;
    }
}

/* 1.0 where lane j's state is finite, by hp_not_finite's test: its sum, in its order, over the lane's 6
 * or 8 states */
static inline HP_ALWAYS_INLINE double block_lane_finite(const hp_block *b, int j)
{
    double s6 = 0.0 + b->x[0][j] + b->x[1][j] + b->x[2][j] + b->x[3][j] + b->x[4][j] + b->x[5][j];
    double sum = b->lag[j] != 0.0 ? s6 + b->x[6][j] + b->x[7][j] : s6;
    return sum - sum == 0.0 ? 1.0 : 0.0;
}

/* One step of dt of every lane, then block->finite: hp_step's test of the state each reached.  With
 * ``coulomb`` 0 (no lane has Coulomb friction) the Coulomb terms are left out: a product of zero and a
 * tanh, they change no sum but a zero's sign, and are three of a stage's seven calls to libmvec.  With
 * ``row`` (hp_simulate), every lane's voltages are the row's two, saturated at its own v_max, and its
 * friction widths follow the sub-step's length.  All of it in one function per vector width, so the
 * block's lanes are written and read at the same width (a vector load of values just stored one by
 * one waits for the stores to drain). */
static inline HP_ALWAYS_INLINE void block_step_body(hp_block *b, double dt, const double *row, int coulomb)
{
    int s, j;
    double h = dt / (double)b->substeps;
    if (row) {
        double vf = row[0], vb = row[1];
HP_SIMD
        for (j = 0; j < HP_LANES; j++) {
            b->vf[j] = hp_saturate(vf, b->v_max[j]);
            b->vb[j] = hp_saturate(vb, b->v_max[j]);
        }
        if (coulomb && h != b->h_widths) {   /* (without Coulomb terms the widths are not read) */
            int i;
            for (i = 0; i < 3; i++) {
HP_SIMD
                for (j = 0; j < HP_LANES; j++) {
                    b->iw[i][j] = 1.0 / hp_coulomb_width(b->cc[i][j], h, b->inertia[i][j], b->w0[j]);
                }
            }
            b->h_widths = h;
        }
    }
    for (s = 0; s < b->substeps; s++) {
        block_substep_body(b, h, coulomb);
    }
HP_SIMD
    for (j = 0; j < HP_LANES; j++) {
        b->finite[j] = block_lane_finite(b, j);
    }
}

/* block_step_body for each vector width, with and without the Coulomb terms */
#ifdef HP_VECTOR_MATH
__attribute__((target("avx512f"))) static void block_step_512(hp_block *b, double dt, const double *row)
{
    block_step_body(b, dt, row, 1);
}

__attribute__((target("avx512f"))) static void block_step_512_viscous(hp_block *b, double dt, const double *row)
{
    block_step_body(b, dt, row, 0);
}

__attribute__((target("avx2"))) static void block_step_256(hp_block *b, double dt, const double *row)
{
    block_step_body(b, dt, row, 1);
}

__attribute__((target("avx2"))) static void block_step_256_viscous(hp_block *b, double dt, const double *row)
{
    block_step_body(b, dt, row, 0);
}
#endif

static void block_step_128(hp_block *b, double dt, const double *row)
{
    block_step_body(b, dt, row, 1);
}

static void block_step_128_viscous(hp_block *b, double dt, const double *row)
{
    block_step_body(b, dt, row, 0);
}

int hp_lanes_width(void)
{
#ifdef HP_VECTOR_MATH
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f")) {
        return 512;
    }
    if (__builtin_cpu_supports("avx2")) {
        return 256;
    }
    return 128;
#else
    return 0;
#endif
}

/* The width the lanes run at when ``asked`` for at most that: the widest of 512, 256 and 128 within both
 * what was asked and what this CPU has (hp_lanes_width; 128 where it has no vector math: the lanes'
 * plain loop). */
static int lanes_width(int asked)
{
    int have = hp_lanes_width();
    int w = asked < have ? asked : have;
    return w >= 512 ? 512 : (w >= 256 ? 256 : 128);
}

/* block_step_body at the block's width */
static void block_step(hp_block *b, double dt, const double *row)
{
#ifdef HP_VECTOR_MATH
    int width = b->width;
    if (width == 512) {
        (b->coulomb ? block_step_512 : block_step_512_viscous)(b, dt, row);
        return;
    }
    if (width == 256) {
        (b->coulomb ? block_step_256 : block_step_256_viscous)(b, dt, row);
        return;
    }
#endif
    (b->coulomb ? block_step_128 : block_step_128_viscous)(b, dt, row);
}

/* hp_step_batch's block stepped by dt and each plant's result taken (its code in codes[plant index]),
 * then emptied; the number of its plants that diverged */
static int block_run(hp_block *b, const hp_plant *base, double dt, int *codes)
{
    int j, i;
    int failed = 0;
    if (b->n == 0) {
        return 0;
    }
    block_pad(b);
    block_step(b, dt, NULL);
    for (j = 0; j < b->n; j++) {
        double x[HP_MAX_STATES];
        int r;
        for (i = 0; i < HP_MAX_STATES; i++) {
            x[i] = b->x[i][j];
        }
        r = hp_commit(b->pl[j], x, dt, b->finite[j] == 0.0);
        if (codes) {
            codes[b->pl[j] - base] = r;
        }
        if (r != HP_OK) {
            failed++;
        }
    }
    b->n = 0;
    return failed;
}

/* hp_step_batch's blocks: one filling and one filled, which runs once the next is filled (so the values
 * packed into it one by one have left the store buffer before its vector loads read them) */
typedef struct {
    hp_block block[2];
    hp_block *fill, *filled;
} hp_pipe;

/* the filling block handed on (the filled one before it run first): the number of plants that diverged */
static int pipe_hand_on(hp_pipe *q, const hp_plant *base, double dt, int *codes)
{
    int failed = 0;
    hp_block *next = q->fill == &q->block[0] ? &q->block[1] : &q->block[0];
    if (q->fill->n == 0) {
        return 0;
    }
    if (q->filled) {
        failed = block_run(q->filled, base, dt, codes);
    }
    q->filled = q->fill;
    q->fill = next;
    next->n = 0;
    return failed;
}

int hp_step_batch(hp_plant *pls, int n, const double *v_front, const double *v_back, double dt,
                  const double *d_eps, const double *d_rho, int *codes)
{
    return hp_step_batch_at(512, pls, n, v_front, v_back, dt, d_eps, d_rho, codes);
}

int hp_step_batch_at(int width, hp_plant *pls, int n, const double *v_front, const double *v_back, double dt,
                     const double *d_eps, const double *d_rho, int *codes)
{
    hp_pipe q;
    int i;
    int failed = 0;
    width = lanes_width(width);
    block_init(&q.block[0], 1, width);
    block_init(&q.block[1], 1, width);
    q.fill = &q.block[0];
    q.filled = NULL;
    for (i = 0; i < n; i++) {
        hp_plant *pl = &pls[i];
        double de = d_eps ? d_eps[i] : 0.0;
        double dr = d_rho ? d_rho[i] : 0.0;
        double vf, vb;
        int r;
        if (pl->p.model != HP_MODEL_FULL) {
            r = hp_step(pl, v_front[i], v_back[i], dt, de, dr);
        } else {
            r = hp_prepare(pl, v_front[i], v_back[i], dt, de, dr, &vf, &vb);
            if (r == HP_OK) {
                hp_block *b;
                int j;
                if (q.fill->n > 0 && q.fill->substeps != pl->p.substeps) {
                    failed += pipe_hand_on(&q, pls, dt, codes);
                }
                b = q.fill;
                b->substeps = pl->p.substeps;
                j = block_put(b, pl);
                b->vf[j] = vf;
                b->vb[j] = vb;
                b->d_eps[j] = de;
                b->d_rho[j] = dr;
                if (b->n == HP_LANES) {
                    failed += pipe_hand_on(&q, pls, dt, codes);
                }
                continue;
            }
        }
        if (codes) {
            codes[i] = r;
        }
        if (r != HP_OK) {
            failed++;
        }
    }
    failed += pipe_hand_on(&q, pls, dt, codes);
    if (q.filled) {
        failed += block_run(q.filled, pls, dt, codes);
    }
    return failed;
}

/* the angles of a run at record r: where hp_simulate's out takes them */
static long out_at(int a, int r, int s, int k, int nrec, int nseg, int K)
{
    return (((long)a * nrec + r) * nseg + s) * K + k;
}

/* Trial k over segment s on the single path (hp_simulate's run of one trial); 1 when it failed. */
static int simulate_one(const hp_plant *proto, int k, int s, int K, int nseg, int L, const double *v_front,
                        const double *v_back, const double *dt, const double *x0, const int *rec, int nrec,
                        double *out)
{
    const double *vf = v_front + (long)s * L;
    const double *vb = v_back + (long)s * L;
    const double *h = dt + (long)s * (L - 1);
    const double *x = x0 + ((long)k * nseg + s) * HP_MAX_STATES;
    hp_plant pl = *proto;
    int ok = 1;
    int i, r, a;
    for (i = 0; i < HP_MAX_STATES; i++) {
        pl.x[i] = x[i];
    }
    r = 0;
    for (i = 0; i < L - 1 && r < nrec; i++) {
        if (ok && hp_step(&pl, vf[i], vb[i], h[i], 0.0, 0.0) != HP_OK) {
            ok = 0;
        }
        if (i + 1 == rec[r]) {
            for (a = 0; a < 3; a++) {
                out[out_at(a, r, s, k, nrec, nseg, K)] = ok ? pl.x[a] : NAN;
            }
            r++;
        }
    }
    return !ok;
}

/* Trials k0 .. k0 + m - 1 (full plants of one sub-step count, m <= HP_LANES) over segment s side by
 * side: simulate_one's runs, lane by lane (the checks hp_step makes: the row's voltages and step for
 * every lane, each lane's state once before its first step and after every step); the number that
 * failed. */
static int simulate_block(int width, const hp_plant *protos, int k0, int m, int s, int K, int nseg, int L,
                          const double *v_front, const double *v_back, const double *dt, const double *x0,
                          const int *rec, int nrec, double *out)
{
    const double *vf = v_front + (long)s * L;
    const double *vb = v_back + (long)s * L;
    const double *h = dt + (long)s * (L - 1);
    hp_plant pl[HP_LANES];
    hp_block b;
    int ok[HP_LANES], bad_start[HP_LANES];
    int i, j, r, a;
    int alive = m;
    int failed = 0;
    block_init(&b, protos[k0].p.substeps, width);
    for (j = 0; j < m; j++) {
        const double *x = x0 + ((long)(k0 + j) * nseg + s) * HP_MAX_STATES;
        pl[j] = protos[k0 + j];
        for (i = 0; i < HP_MAX_STATES; i++) {
            pl[j].x[i] = x[i];
        }
        ok[j] = 1;
        bad_start[j] = hp_not_finite(pl[j].x, pl[j].n_states);
        hp_refresh_friction(&pl[j], 1.0);   /* the totals; the widths follow each row's step */
        (void)block_put(&b, &pl[j]);
    }
    block_pad(&b);
    r = 0;
    for (i = 0; i < L - 1 && r < nrec; i++) {
        int row_ok = isfinite(vf[i]) && isfinite(vb[i]) && h[i] > 0.0;
        if (row_ok) {
            double row[2];
            row[0] = vf[i];
            row[1] = vb[i];
            block_step(&b, h[i], row);
        }
        for (j = 0; j < m; j++) {
            if (ok[j] && (!row_ok || bad_start[j] || b.finite[j] == 0.0)) {
                ok[j] = 0;
                failed++;
                alive--;
            }
        }
        if (alive == 0) {   /* every trial has failed: NaN at the records left, as simulate_one's */
            for (; r < nrec; r++) {
                for (j = 0; j < m; j++) {
                    for (a = 0; a < 3; a++) {
                        out[out_at(a, r, s, k0 + j, nrec, nseg, K)] = NAN;
                    }
                }
            }
            break;
        }
        if (i + 1 == rec[r]) {
            for (j = 0; j < m; j++) {
                for (a = 0; a < 3; a++) {
                    out[out_at(a, r, s, k0 + j, nrec, nseg, K)] = ok[j] ? b.x[a][j] : NAN;
                }
            }
            r++;
        }
    }
    return failed;
}

int hp_simulate(const hp_plant *protos, int K, int nseg, int L, const double *v_front, const double *v_back,
                const double *dt, const double *x0, const int *rec, int nrec, double *out)
{
    return hp_simulate_at(512, protos, K, nseg, L, v_front, v_back, dt, x0, rec, nrec, out);
}

int hp_simulate_at(int width, const hp_plant *protos, int K, int nseg, int L, const double *v_front,
                   const double *v_back, const double *dt, const double *x0, const int *rec, int nrec, double *out)
{
    int k, s;
    int failed = 0;
    width = lanes_width(width);
    for (s = 0; s < nseg; s++) {
        for (k = 0; k < K;) {
            int m = 0;
            while (k + m < K && m < HP_LANES && protos[k + m].p.model == HP_MODEL_FULL
                   && protos[k + m].p.substeps == protos[k].p.substeps) {
                m++;
            }
            if (m == 0) {
                failed += simulate_one(&protos[k], k, s, K, nseg, L, v_front, v_back, dt, x0, rec, nrec, out);
                k++;
            } else {
                failed += simulate_block(width, protos, k, m, s, K, nseg, L, v_front, v_back, dt, x0, rec, nrec,
                                         out);
                k += m;
            }
        }
    }
    return failed;
}
