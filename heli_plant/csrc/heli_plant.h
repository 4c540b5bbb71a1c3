/* The 3-DOF helicopter's plant models, compiled: the one implementation of their dynamics.
 *
 * Four models (HP_MODEL_*), each integrated by the same fixed-step RK4 with inelastic end stops,
 * voltage saturation, smoothed Coulomb friction and the fault hooks (per-rotor thrust factors,
 * extra friction).  Purely reactive: no clock, no heap, no globals; time passed in.  The arithmetic
 * follows heli_plant/models.py (the reference the tests hold this to, step for step) operation
 * for operation, so both give the same doubles: build without -ffast-math and with
 * -ffp-contract=off.
 *
 * One rig one step at a time (hp_step) and many rigs or states at once (hp_step_batch, hp_simulate:
 * hp_lanes.c).
 */
#ifndef HELI_PLANT_H
#define HELI_PLANT_H

#define HP_MODEL_PAPER_LINEAR 0
#define HP_MODEL_QUANSER_NONLINEAR 1
#define HP_MODEL_FULL 2
#define HP_MODEL_BRENTARI 3

#define HP_MAX_STATES 8

/* what hp_step returns */
#define HP_OK 0
#define HP_BAD_VOLTAGE 1      /* a motor voltage is not finite */
#define HP_BAD_DISTURBANCE 2  /* a disturbance is not finite */
#define HP_BAD_STEP 3         /* dt is not > 0 */
#define HP_BAD_STATE 4        /* the state was not finite before the step */
#define HP_DIVERGED 5         /* the state is not finite after it (left as it was before) */

/* The rig's numbers, as RigParams has them (SI, angles in radians). */
typedef struct {
    int model;
    int substeps;
    double kf, m_f, m_b, m_w, l_h, l_a, l_w, g, j_e, j_p, j_t;
    double mu_e, mu_p, mu_t, coulomb_e, coulomb_p, coulomb_t, friction_smoothing, rotor_tau;
    double v_max, elevation_min, elevation_max, pitch_limit;
    /* paper-linear: the linear model's coefficients (heli_plant.params.linear_coefficients) */
    double b1, b2, b3, v_op;
    /* brentari */
    double c_lambda, b_lambda, a_eps1, a_eps2, c_eps, b_eps, a_theta, c_theta, b_theta;
} hp_params;

/* One plant: its constants, its fault hooks and its state. */
typedef struct {
    hp_params p;
    int n_states;
    int has_stops;
    int saturates;
    int lag;
    /* constants of the model */
    double k[12];
    double inertia[3];        /* per axis, for the Coulomb smoothing width and friction torques */
    double base_mu[3], base_cc[3];
    /* fault hooks (the caller sets them; hp_step notices a change) */
    double thrust_front, thrust_back;
    double extra_viscous[3], extra_coulomb[3];
    /* friction totals for the last sub-step length */
    double fric_h;
    double fric_xv[3], fric_xc[3];
    double mu[3], cc[3], iw[3];
    int fric_on;
    double x[HP_MAX_STATES];
    double x_bad[HP_MAX_STATES];   /* the state a step that diverged reached (for the caller's message) */
    double t;
} hp_plant;

/* Set up ``pl`` for ``p`` (thrust factors 1, no extra friction, state zero); 0, or -1 for an
 * unknown model or substeps outside 1..100. */
int hp_init(hp_plant *pl, const hp_params *p);

/* The derivatives of the model at state ``x`` with voltages held (after saturation), into ``dx``. */
void hp_derivatives(const hp_plant *pl, const double *x, double v_front, double v_back,
                    double d_eps, double d_rho, double *dx);

/* Advance by dt seconds holding the voltages (zero-order hold); HP_OK or why not. */
int hp_step(hp_plant *pl, double v_front, double v_back, double dt, double d_eps, double d_rho);

/* ``n`` plants, each one step with its own voltages (``d_eps``/``d_rho`` may be NULL: none); the
 * number of plants that did not step (their codes in ``codes`` when it is not NULL).  Full plants
 * step side by side in vector lanes (hp_lanes.c): equal to hp_step to rounding, not to the bit. */
int hp_step_batch(hp_plant *pls, int n, const double *v_front, const double *v_back, double dt,
                  const double *d_eps, const double *d_rho, int *codes);

/* hp_step_batch with its lanes at most ``width`` bits wide (512, 256, 128; never wider than the CPU's
 * hp_lanes_width): how the tests run the narrower vector paths a CPU also has. */
int hp_step_batch_at(int width, hp_plant *pls, int n, const double *v_front, const double *v_back, double dt,
                     const double *d_eps, const double *d_rho, int *codes);

/* ``n`` steps of one plant from its state, the angles after each into ``angles`` (3 n doubles):
 * the index of the step that failed (its code in ``*code``), or n. */
int hp_run(hp_plant *pl, int n, const double *v_front, const double *v_back, const double *dt,
           double *angles, int *code);

/* The full model's constants from the lumped parameters identification fits, in place of those
 * hp_init derived from masses and lengths: the pitch inertia (m_f + m_b) l_h^2, the elevation inertia
 * at rho = 0, m_w l_w^2 + (m_f + m_b) l_a^2, the gravity torque at eps = 0, each rotor's thrust per
 * volt (as the thrust factors, the arms l_h and l_a kept), the model's viscous and Coulomb friction
 * per axis and the rotor lag (0: none).  0, or -1 when ``pl`` is not a full model. */
int hp_set_full_lumped(hp_plant *pl, double j_p, double j_e, double t_g, double kf_front, double kf_back,
                       const double *mu, const double *coulomb, double rotor_tau);

/* Segments of a record replayed under parameter sets, identification's batch: for each of ``K``
 * plants ``protos[k]`` and each of ``nseg`` segments, a copy of the plant from the state
 * ``x0[(k * nseg + s) * HP_MAX_STATES ...]`` stepped through the segment's ``L - 1`` rows (voltages
 * ``v_front[s * L + i]``, ``v_back[s * L + i]``, held for ``dt[s * (L - 1) + i]``); after the rows
 * ``rec[0..nrec)`` (1..L-1, increasing) the angles go to ``out[((a * nrec + r) * nseg + s) * K + k]``
 * (a = 0, 1, 2).  A segment whose step fails (a diverging trial) records NaN from there on.  The
 * number of segment runs that failed.  Full plants' runs go side by side in vector lanes (hp_lanes.c):
 * equal to hp_step's to rounding, not to the bit. */
int hp_simulate(const hp_plant *protos, int K, int nseg, int L, const double *v_front, const double *v_back,
                const double *dt, const double *x0, const int *rec, int nrec, double *out);

/* hp_simulate with its lanes at most ``width`` bits wide (as hp_step_batch_at). */
int hp_simulate_at(int width, const hp_plant *protos, int K, int nseg, int L, const double *v_front,
                   const double *v_back, const double *dt, const double *x0, const int *rec, int nrec, double *out);

/* The vector width in bits the lanes of hp_step_batch and hp_simulate run at on this CPU (512, 256 or
 * 128), or 0 where the build has no vector math (the lanes then call libm, one lane at a time). */
int hp_lanes_width(void);

#endif
