/* The swarm engine of the native runtime: the closed loop of Cheah, Hou and Slotine,
 * "Region following formation control for multi-robot systems", eqs. 1 and 8-22, for
 * planar point masses (M = m I, C = 0, D = d I, theta = (m, d)), integrated with fixed-step
 * RK4 over each communication step.
 *
 * It mirrors regionform.engine.core and its compiled point-mass path regionform.engine.kernels, operation
 * for operation: the same stage order, the same sorted Verlet pair list (pairs i < j summed as
 * the kernel's two bincounts), the same rebuild rule, divergence guard, substep count and
 * stage times t_k = t + k h, so both give the same numbers to round-off.
 *
 * No globals, no allocation while stepping (every buffer is made by rf_engine_new; the pair
 * list grows only at a rebuild when it is full). */
#ifndef RF_ENGINE_H
#define RF_ENGINE_H

#include <stddef.h>
#include <stdlib.h> /* and with it the C library's own macros (__GLIBC__, below) */

#include "rf_geometry.h"
#include "rf_paths.h"

#define RF_MESSAGE_LEN 512

/* The loops over robots also compiled for AVX2 and AVX-512 (x86-64-v4) and picked at load time
 * by the CPU (glibc's ifunc; elsewhere the one portable build): wider vectors, the same IEEE
 * operations on each robot (no fused multiply-add: -ffp-contract=off), so the same numbers.
 * gcc 12 or newer: gcc 11 knows no "arch=x86-64-v4" in target_clones (it stops with "no
 * dispatcher found"), and then gets the portable build. */
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 12 && defined(__x86_64__) && defined(__GLIBC__)
#define RF_CLONES __attribute__((target_clones("default", "avx2", "arch=x86-64-v4")))
#else
#define RF_CLONES
#endif

/* Relative tolerance when counting RK4 steps in a communication step (regionform.engine.core). */
#define RF_SUBSTEP_TOLERANCE 1e-9
/* Robots with every objective below -RF_VIOLATION_SCREEN (m^2) are inside for sure. */
#define RF_VIOLATION_SCREEN 1e-6
/* Near pairs: within (1 + RF_NEAR_MARGIN) r; kept while no member moved 0.45 margin. */
#define RF_NEAR_MARGIN 0.25
/* Finite stand-in for "no pair" in the min_spacing output (regionform.fmi.variables). */
#define RF_NO_PAIR_SPACING 1e300

/* The work buffers of 2 n numbers each that rf_engine.c's stepping uses (its enum names them). */
#define RF_WORK_BUFFERS 26

enum { RF_OK = 0, RF_ERROR = 1, RF_DIVERGED = 2 };

/* Constants of the controller and the integrator (the FMU's simulation.* and controller.*). */
typedef struct {
    double step, max_speed;
    double Ks[2], kp, kij, kl[RF_MAX_OBJECTIVES], alpha, gamma, r, rN;
    int adapt;
    double adaptation_gain[2];
} rf_settings;

typedef struct {
    double V, max_violation, min_spacing;  /* min_spacing: RF_NO_PAIR_SPACING for < 2 robots */
    int n_inside, n_active;
} rf_metrics;

typedef struct {
    int n;                 /* robots (fixed at build time) */
    rf_settings s;
    rf_region region;
    rf_path path;
    double hessian[RF_MAX_OBJECTIVES][2][2];  /* 2 A_l */
    double kl[RF_MAX_OBJECTIVES];

    /* state, full arrays of n robots (x, y interleaved) */
    double time;
    double *q, *v, *th, *theta;
    unsigned char *active;
    int external;                             /* the host steers x_o (reference.* inputs) */
    double ext_time, ext_p[2], ext_v[2], ext_a[2];

    /* the active robots, compacted (pairs index into these); planes: coordinate c of member
       k at [c n_members + k], as the work buffers and the reference positions below */
    int n_members;
    int *members;
    double *cq, *cv, *cth, *ctheta;
    double *work;                             /* RF_WORK_BUFFERS buffers of 2 n (rf_engine.c) */

    /* Verlet pair list over the members: within rN + skin, sorted i < j */
    double skin;
    int n_pairs, pair_capacity, has_reference;
    int *pair_i, *pair_j;
    double *reference;                        /* member positions at the last build */
    /* near pairs: those of the list within (1 + RF_NEAR_MARGIN) r, in its order, taken at
       near_reference; n_near < 0 when they must be taken anew (as regionform.engine.kernels) */
    int n_near;
    int *near_i, *near_j;
    double *near_reference;
    int *cell_head, *cell_next, cell_capacity;
    int *scratch;

    /* metrics */
    double *f;                                /* f_l of member k at [l n_members + k] */
    double *sliding;                          /* s of the members, planes as cq */
} rf_engine;

rf_engine *rf_engine_new(int n_robots);
void rf_engine_free(rf_engine *e);

/* Constants from settings, region and path: 0, or -1 with a message naming the key. */
int rf_engine_configure(rf_engine *e, const rf_settings *s, const rf_region_params *region,
                        const rf_path_params *path, char *err, size_t err_len);

/* The initial state at t0: positions x0 (n, 2), theta = (m, d) and its estimates (n, 2). */
void rf_engine_start(rf_engine *e, double t0, const double *x0, const double *theta,
                     const double *theta_hat0, const unsigned char *active);

/* Joining and leaving (Engine.apply_inputs): a robot switched on starts at rest at its entry
 * position. 0, or -1 with a message (an entry position that is not finite). */
int rf_engine_apply_inputs(rf_engine *e, const unsigned char *active, const double *entry,
                           char *err, size_t err_len);

/* The host's region reference from now on (Engine.set_external_reference): x_o(t) = p + v dt
 * + a dt^2 / 2 with dt = t - (current time). 0, or -1 when not finite. */
int rf_engine_set_external(rf_engine *e, int enabled, const double p[2], const double v[2],
                           const double a[2], char *err, size_t err_len);

/* Members and pair list after active flags or positions changed outside advance. */
void rf_engine_refresh_members(rf_engine *e);

/* x_o, x_o', x_o'' at t (the built-in path, or the host's reference). */
void rf_engine_reference(const rf_engine *e, double t, double xo[2], double vo[2], double ao[2]);

/* Integrate from t over interval (Engine.advance). RF_OK; RF_ERROR (bad step or t, message
 * in err, state unchanged); RF_DIVERGED (the engine's message in err, state at the last good
 * RK4 step, whose time is *good_time). */
int rf_engine_advance(rf_engine *e, double t, double interval, char *err, size_t err_len,
                      double *good_time);

/* V (eq. 22), exact max_violation, min_spacing, n_inside, n_active of the current state. */
void rf_engine_measure(rf_engine *e, rf_metrics *out);

/* pair list (rf_pairs.c) */
int rf_pairs_build(rf_engine *e);
int rf_pairs_stale(const rf_engine *e, double margin);
void rf_pairs_near(rf_engine *e, const double *pos);
double rf_nearest_spacing2(rf_engine *e);

#endif
