/* The swarm engine's stepping (see rf_engine.h): the right-hand side of eqs. 1 and 8-20, RK4,
 * the divergence guard, and the metrics (V of eq. 22, max_violation, min_spacing, n_inside);
 * regionform.engine.kernels (_rhs, _advance) and regionform.engine.core (Engine.advance, the
 * metrics). Everything a step calls is in this one file, so that its static functions inline
 * whatever the host's compiler flags (no link-time optimisation needed). Buffers, constants,
 * joining and leaving are in rf_engine_setup.c, the pair list in rf_pairs.c. */
#include "rf_engine.h"

#include <float.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

/* work buffers, each 2 n: stage state, k1..k4, candidate state, the spacing sums (plus for
 * the i side, minus for the j side, as the kernel's two bincounts), the objective sums, and
 * where f_l and s go when they are not kept */
enum { QS = 0, VS = 1, TS = 2, K0 = 3, QN = 15, VN = 16, TN = 17, PLUS = 18, MINUS = 19,
       PLUS_DOT = 20, MINUS_DOT = 21, XI = 22, RATE_A = 23, RATE_B = 24, SCRATCH = 25 };
typedef char rf_work_buffers_fit[SCRATCH + 1 == RF_WORK_BUFFERS ? 1 : -1];  /* rf_engine_new allocates them */

#define BUFFER(e, k) ((e)->work + (size_t)(k) * 2u * (size_t)(e)->n)

void rf_engine_reference(const rf_engine *e, double t, double xo[2], double vo[2], double ao[2]) {
    if (!e->external) {
        rf_path_sample(&e->path, t, xo, vo, ao);
        return;
    }
    double dt = t - e->ext_time;  /* a second-order hold of the host's reference */
    for (int k = 0; k < 2; ++k) {
        xo[k] = e->ext_p[k] + e->ext_v[k] * dt + 0.5 * e->ext_a[k] * dt * dt;
        vo[k] = e->ext_v[k] + e->ext_a[k] * dt;
        ao[k] = e->ext_a[k];
    }
}

/* The members' compact arrays (cq, cv, cth, ctheta, the work buffers, the pair list's
 * reference positions) are planes: coordinate c of member k at [c * m + k], m = n_members, so
 * that the loops over robots run on contiguous numbers (several at once where the compiler
 * vectorises; each robot's operations are the same either way). */

/* eqs. 9, 13, 33-34: pair (i, j) adds its term to i and subtracts it from j (eq. 11). The list
 * is sorted with i < j, so each i's pairs come in one run: its sums are kept in registers over
 * the run and added once (0.0 + the run's sum is the sum itself: the same numbers as adding
 * each term to the buffer, in the same order). */
static void spacing_terms(int m, const double *restrict x, const double *restrict vel, const int *restrict pair_i,
                          const int *restrict pair_j, int n_pairs, double cut, double kij,
                          double *restrict plus, double *restrict minus, double *restrict plus_dot,
                          double *restrict minus_dot) {
    const double *x0 = x, *x1 = x + m, *v0 = vel, *v1 = vel + m;
    for (int p = 0; p < n_pairs;) {
        int i = pair_i[p];
        double xi0 = x0[i], xi1 = x1[i], vi0 = v0[i], vi1 = v1[i];
        double sum0 = 0.0, sum1 = 0.0, sum_dot0 = 0.0, sum_dot1 = 0.0;
        for (; p < n_pairs && pair_i[p] == i; ++p) {
            int j = pair_j[p];
            double dx0 = xi0 - x0[j], dx1 = xi1 - x1[j];
            double g = cut - (dx0 * dx0 + dx1 * dx1);
            if (g > 0.0) {
                double dv0 = vi0 - v0[j], dv1 = vi1 - v1[j];
                double gdot = -2.0 * (dx0 * dv0 + dx1 * dv1);
                double c = -2.0 * kij * g;
                double f0 = c * dx0, f1 = c * dx1;
                double fd0 = (-2.0 * kij) * (gdot * dx0 + g * dv0);
                double fd1 = (-2.0 * kij) * (gdot * dx1 + g * dv1);
                sum0 += f0;
                sum1 += f1;
                minus[j] += f0;
                minus[m + j] += f1;
                sum_dot0 += fd0;
                sum_dot1 += fd1;
                minus_dot[j] += fd0;
                minus_dot[m + j] += fd1;
            }
        }
        plus[i] += sum0;
        plus[m + i] += sum1;
        plus_dot[i] += sum_dot0;
        plus_dot[m + i] += sum_dot1;
    }
}

/* eq. 3 for objective l: f = d^T A d + b.d + c, grad = 2 A d + b, Hessian 2 A; its terms of
 * eq. 8 and eqs. 31-32 (fdot switches off with the constraint) added to xi, rate_a, rate_b.
 * f_out: where f goes (robot n's at f_out[n]). */
RF_CLONES
static void objective_terms(int m, const double *restrict x, const double *restrict vel, double centre0,
                            double centre1, double vo0, double vo1, const double hessian[2][2], double b0,
                            double b1, double constant, double k, double *restrict xi, double *restrict rate_a,
                            double *restrict rate_b, double *restrict f_out) {
    const double *x0 = x, *x1 = x + m, *v0 = vel, *v1 = vel + m;
    double h00 = hessian[0][0], h01 = hessian[0][1], h10 = hessian[1][0], h11 = hessian[1][1];
    for (int n = 0; n < m; ++n) {
        double d0 = x0[n] - centre0, d1 = x1[n] - centre1;
        double dv0 = v0[n] - vo0, dv1 = v1[n] - vo1;
        double g0 = (d0 * h00 + d1 * h10) + b0;
        double g1 = (d0 * h01 + d1 * h11) + b1;
        double f = 0.5 * ((g0 + b0) * d0 + (g1 + b1) * d1) + constant;
        f_out[n] = f;
        double w = k * (f > 0.0 ? f : 0.0);
        double fdot = f > 0.0 ? g0 * dv0 + g1 * dv1 : 0.0;
        xi[n] += w * g0;
        xi[m + n] += w * g1;
        rate_a[n] += (k * fdot) * g0;
        rate_a[m + n] += (k * fdot) * g1;
        rate_b[n] += w * (h00 * dv0 + h01 * dv1);
        rate_b[m + n] += w * (h10 * dv0 + h11 * dv1);
    }
}

/* eqs. 14-20 for every member from the sums of eqs. 8-13: kq, kv, kt (and s into sliding) */
RF_CLONES
static void controls(int m, const double *restrict vel, const double *restrict th, const double *restrict true_theta,
                     const double *restrict xi, const double *restrict rate_a, const double *restrict rate_b,
                     const double *restrict plus, const double *restrict minus, const double *restrict plus_dot,
                     const double *restrict minus_dot, const rf_settings *s, const double vo[2], const double ao[2],
                     double *restrict sliding, double *restrict kq, double *restrict kv, double *restrict kt) {
    double kp = s->kp, alpha = s->alpha, gamma = s->gamma;
    double ks0 = s->Ks[0], ks1 = s->Ks[1], gain0 = s->adaptation_gain[0], gain1 = s->adaptation_gain[1];
    double vo0 = vo[0], vo1 = vo[1], ao0 = ao[0], ao1 = ao[1];
    for (int n = 0; n < m; ++n) {
        double v0 = vel[n], v1 = vel[m + n];
        double xi0 = xi[n], xi1 = xi[m + n];
        double rho0 = plus[n] - minus[n], rho1 = plus[m + n] - minus[m + n];
        double rho_dot0 = plus_dot[n] - minus_dot[n];
        double rho_dot1 = plus_dot[m + n] - minus_dot[m + n];
        /* eqs. 14-16 */
        double xr_dot0 = vo0 - alpha * xi0 - gamma * rho0;
        double xr_dot1 = vo1 - alpha * xi1 - gamma * rho1;
        double xr_ddot0 = ao0 - alpha * (rate_a[n] + rate_b[n]) - gamma * rho_dot0;
        double xr_ddot1 = ao1 - alpha * (rate_a[m + n] + rate_b[m + n]) - gamma * rho_dot1;
        double s0 = v0 - xr_dot0, s1 = v1 - xr_dot1;
        sliding[n] = s0;
        sliding[m + n] = s1;
        /* eq. 19 with Y theta_hat = m_hat xr'' + d_hat xr' (eq. 18), then eq. 1: m q'' + d q' = u */
        double m_hat = th[n], d_hat = th[m + n];
        double mass = true_theta[n], damping = true_theta[m + n];
        double u0 = -ks0 * s0 + (m_hat * xr_ddot0 + d_hat * xr_dot0);
        double u1 = -ks1 * s1 + (m_hat * xr_ddot1 + d_hat * xr_dot1);
        u0 -= kp * (alpha * xi0 + gamma * rho0);
        u1 -= kp * (alpha * xi1 + gamma * rho1);
        kq[n] = v0;
        kq[m + n] = v1;
        kv[n] = (u0 - damping * v0) / mass;
        kv[m + n] = (u1 - damping * v1) / mass;
        /* eq. 20: theta_hat' = -L Y^T s */
        kt[n] = -gain0 * (xr_ddot0 * s0 + xr_ddot1 * s1);
        kt[m + n] = -gain1 * (xr_dot0 * s0 + xr_dot1 * s1);
    }
    if (!s->adapt) memset(kt, 0, 2u * (size_t)m * sizeof(double));  /* theta_hat held fixed */
}

/* Derivatives of (q, v, theta_hat) of the members at one stage (eqs. 1, 8-20), the operations
 * of regionform.engine.kernels._rhs in its order. record: also keep f_l and s (for the metrics). */
static void rhs(rf_engine *e, const double *restrict x, const double *restrict vel, const double *restrict th,
                const double xo[2], const double vo[2], const double ao[2],
                const int *pair_i, const int *pair_j, int n_pairs,
                double *restrict kq, double *restrict kv, double *restrict kt, int record) {
    const rf_settings *s = &e->s;
    int m = e->n_members, n_objectives = e->region.n;
    double *restrict plus = BUFFER(e, PLUS), *restrict minus = BUFFER(e, MINUS);
    double *restrict plus_dot = BUFFER(e, PLUS_DOT), *restrict minus_dot = BUFFER(e, MINUS_DOT);
    double *restrict xi = BUFFER(e, XI), *restrict rate_a = BUFFER(e, RATE_A), *restrict rate_b = BUFFER(e, RATE_B);
    memset(plus, 0, (size_t)(RATE_B + 1 - PLUS) * 2u * (size_t)e->n * sizeof(double));  /* PLUS..RATE_B */
    spacing_terms(m, x, vel, pair_i, pair_j, n_pairs, s->r * s->r, s->kij, plus, minus, plus_dot, minus_dot);
    double vo0 = vo[0], vo1 = vo[1];
    for (int l = 0; l < n_objectives; ++l)
        objective_terms(m, x, vel, xo[0] + e->region.offset[l][0], xo[1] + e->region.offset[l][1], vo0, vo1,
                        e->hessian[l], e->region.linear[l][0], e->region.linear[l][1], e->region.constant[l],
                        e->kl[l], xi, rate_a, rate_b, record ? e->f + (size_t)l * (size_t)m : BUFFER(e, SCRATCH));
    controls(m, vel, th, e->ctheta, xi, rate_a, rate_b, plus, minus, plus_dot, minus_dot, s, vo, ao,
             record ? e->sliding : BUFFER(e, SCRATCH), kq, kv, kt);
}

/* members' rows of the full arrays into the compact planes, and back */
static void gather(rf_engine *e) {
    int m = e->n_members;
    for (int k = 0; k < m; ++k) {
        int i = e->members[k];
        for (int c = 0; c < 2; ++c) {
            e->cq[c * m + k] = e->q[2 * i + c];
            e->cv[c * m + k] = e->v[2 * i + c];
            e->cth[c * m + k] = e->th[2 * i + c];
            e->ctheta[c * m + k] = e->theta[2 * i + c];
        }
    }
}

static void scatter(rf_engine *e) {
    int m = e->n_members;
    for (int k = 0; k < m; ++k) {
        int i = e->members[k];
        for (int c = 0; c < 2; ++c) {
            e->q[2 * i + c] = e->cq[c * m + k];
            e->v[2 * i + c] = e->cv[c * m + k];
            e->th[2 * i + c] = e->cth[c * m + k];
        }
    }
}

/* stage state y + factor k of 2 m numbers (eq. 1's RK4 stages) */
static void stage_state(int count, const double *restrict y, double factor, const double *restrict k,
                        double *restrict out) {
    for (int a = 0; a < count; ++a) out[a] = y[a] + factor * k[a];
}

/* y + h / 6 (k1 + 2 (k2 + k3) + k4) */
static void rk4_combine(int count, const double *restrict y, double sixth, const double *restrict k1,
                        const double *restrict k2, const double *restrict k3, const double *restrict k4,
                        double *restrict out) {
    for (int a = 0; a < count; ++a) out[a] = y[a] + sixth * (k1[a] + 2.0 * (k2[a] + k3[a]) + k4[a]);
}

/* One RK4 step of the members into QN, VN, TN (regionform.engine.kernels._advance). */
RF_CLONES
static void rk4_step(rf_engine *e, double tk, double h) {
    int count = 2 * e->n_members;
    double half = 0.5 * h, sixth = h / 6.0;
    double *qs = BUFFER(e, QS), *vs = BUFFER(e, VS), *ts = BUFFER(e, TS);
    double stage_time[3] = {tk, tk + 0.5 * h, tk + h};
    double xo[3][2], vo[3][2], ao[3][2];
    for (int w = 0; w < 3; ++w) rf_engine_reference(e, stage_time[w], xo[w], vo[w], ao[w]);
    for (int stage = 0; stage < 4; ++stage) {
        double *kq = BUFFER(e, K0 + 3 * stage), *kv = BUFFER(e, K0 + 3 * stage + 1);
        double *kt = BUFFER(e, K0 + 3 * stage + 2);
        const double *sq = e->cq, *sv = e->cv, *st = e->cth;
        if (stage > 0) {
            double factor = stage == 3 ? h : half;
            stage_state(count, e->cq, factor, BUFFER(e, K0 + 3 * stage - 3), qs);
            stage_state(count, e->cv, factor, BUFFER(e, K0 + 3 * stage - 2), vs);
            stage_state(count, e->cth, factor, BUFFER(e, K0 + 3 * stage - 1), ts);
            sq = qs;
            sv = vs;
            st = ts;
        }
        int when = stage == 0 ? 0 : (stage == 3 ? 2 : 1);
        rf_pairs_near(e, sq);
        rhs(e, sq, sv, st, xo[when], vo[when], ao[when], e->near_i, e->near_j, e->n_near, kq, kv, kt, 0);
    }
    rk4_combine(count, e->cq, sixth, BUFFER(e, 3), BUFFER(e, 6), BUFFER(e, 9), BUFFER(e, 12), BUFFER(e, QN));
    rk4_combine(count, e->cv, sixth, BUFFER(e, 4), BUFFER(e, 7), BUFFER(e, 10), BUFFER(e, 13), BUFFER(e, VN));
    rk4_combine(count, e->cth, sixth, BUFFER(e, 5), BUFFER(e, 8), BUFFER(e, 11), BUFFER(e, 14), BUFFER(e, TN));
}

/* Whether every member's candidate state is finite and slower than half max_speed (speed^2 <
 * quarter_max2), in one pass without branches: then the guard below has nothing to report. */
RF_CLONES
static int clearly_good(int m, const double *restrict qn, const double *restrict vn, const double *restrict tn,
                        double quarter_max2) {
    int flagged = 0;
    for (int n = 0; n < m; ++n) {
        double speed2 = vn[n] * vn[n] + vn[m + n] * vn[m + n];
        int finite = (fabs(qn[n]) <= DBL_MAX) & (fabs(qn[m + n]) <= DBL_MAX) & (fabs(vn[n]) <= DBL_MAX) &
                     (fabs(vn[m + n]) <= DBL_MAX) & (fabs(tn[n]) <= DBL_MAX) & (fabs(tn[m + n]) <= DBL_MAX);
        flagged |= !finite | !(speed2 < quarter_max2);
    }
    return !flagged;
}

/* The engine's divergence guard on the candidate step: first non-finite robot, then the
 * fastest one. 0 when the step is good, else -1 with the engine's message. */
static int guard(rf_engine *e, double when, char *err, size_t err_len) {
    const double *qn = BUFFER(e, QN), *vn = BUFFER(e, VN), *tn = BUFFER(e, TN);
    int m = e->n_members;
    if (clearly_good(m, qn, vn, tn, 0.25 * e->s.max_speed * e->s.max_speed)) return 0;
    for (int n = 0; n < m; ++n) {
        if (!(isfinite(qn[n]) && isfinite(qn[m + n]) && isfinite(vn[n]) &&
              isfinite(vn[m + n]) && isfinite(tn[n]) && isfinite(tn[m + n]))) {
            snprintf(err, err_len, "simulation diverged at t = %.6g s (robot %d): state is not finite",
                     when, e->members[n] + 1);
            return -1;
        }
    }
    int fastest = -1;
    double top = -1.0;
    for (int n = 0; n < m; ++n) {
        double speed = sqrt(vn[n] * vn[n] + vn[m + n] * vn[m + n]);
        if (speed > top) {
            fastest = n;
            top = speed;
        }
    }
    if (m && top > e->s.max_speed) {
        snprintf(err, err_len,
                 "simulation diverged at t = %.6g s (robot %d): speed %.3g m/s exceeds max_speed %g m/s",
                 when, e->members[fastest] + 1, top, e->s.max_speed);
        return -1;
    }
    return 0;
}

int rf_engine_advance(rf_engine *e, double t, double interval, char *err, size_t err_len,
                      double *good_time) {
    *good_time = e->time;
    if (!(interval > 0 && isfinite(interval))) {
        snprintf(err, err_len, "communication step must be a positive number, got %.17g", interval);
        return RF_ERROR;
    }
    if (fabs(t - e->time) > 1e-9 * fmax(1.0, fabs(t))) {
        snprintf(err, err_len, "communication point t = %.17g does not continue from t = %.17g", t,
                 e->time);
        return RF_ERROR;
    }
    double count = ceil(interval / e->s.step * (1.0 - RF_SUBSTEP_TOLERANCE));
    if (!(count <= 2147483647.0)) {
        snprintf(err, err_len, "communication step %.17g s needs more than 2^31 RK4 steps of %g s",
                 interval, e->s.step);
        return RF_ERROR;
    }
    long n = count < 1.0 ? 1 : (long)count;
    double h = interval / (double)n;
    if (e->n_members > 0) {
        gather(e);
        e->n_near = -1;  /* the state may have been set since the last step */
        for (long k = 0; k < n; ++k) {
            /* VerletPairs.update's rule, counting 1.5 max|v| h for the coming step */
            if (!e->has_reference || rf_pairs_stale(e, 1.0 * h)) {
                if (rf_pairs_build(e) != 0) {
                    scatter(e);
                    snprintf(err, err_len, "out of memory for the neighbour pair list");
                    return RF_ERROR;
                }
            }
            rk4_step(e, t + (double)k * h, h);
            if (guard(e, t + (double)(k + 1) * h, err, err_len) != 0) {
                scatter(e);
                *good_time = t + (double)k * h;
                return RF_DIVERGED;
            }
            size_t bytes = 2u * (size_t)e->n_members * sizeof(double);
            memcpy(e->cq, BUFFER(e, QN), bytes);
            memcpy(e->cv, BUFFER(e, VN), bytes);
            memcpy(e->cth, BUFFER(e, TN), bytes);
        }
        scatter(e);
    }
    e->time = t + interval;
    *good_time = e->time;
    return RF_OK;
}

void rf_engine_measure(rf_engine *e, rf_metrics *out) {
    memset(out, 0, sizeof *out);
    int m = e->n_members;
    if (m == 0) {
        out->min_spacing = RF_NO_PAIR_SPACING;
        return;
    }
    gather(e);
    if (!e->has_reference || rf_pairs_stale(e, 0.0)) rf_pairs_build(e);
    double xo[3][2];
    rf_engine_reference(e, e->time, xo[0], xo[1], xo[2]);
    rf_pairs_near(e, e->cq);  /* the pairs within r are among them, in the list's order: the same sums */
    rhs(e, e->cq, e->cv, e->cth, xo[0], xo[1], xo[2], e->near_i, e->near_j, e->n_near, BUFFER(e, 3),
        BUFFER(e, 4), BUFFER(e, 5), 1);
    const rf_settings *s = &e->s;
    double kinetic = 0.0, estimate = 0.0, region = 0.0, spacing = 0.0, worst_distance = 0.0;
    int n_inside = 0, any_near = 0;
    for (int n = 0; n < m; ++n) {
        const double *sl = e->sliding, *theta = e->ctheta, *hat = e->cth;
        kinetic += 0.5 * theta[n] * (sl[n] * sl[n] + sl[m + n] * sl[m + n]);
        for (int c = 0; c < 2; ++c) {
            double dtheta = theta[c * m + n] - hat[c * m + n];
            estimate += dtheta * dtheta * (s->adapt ? 1.0 / s->adaptation_gain[c] : 1.0);
        }
        int inside = 1;
        double worst = -INFINITY;
        for (int l = 0; l < e->region.n; ++l) {
            double f = e->f[(size_t)l * (size_t)m + (size_t)n];
            if (!(f <= 0.0)) {
                inside = 0;
                region += e->kl[l] * f * f;
            }
            worst = f > worst ? f : worst;
        }
        n_inside += inside;
        if (!(worst <= -RF_VIOLATION_SCREEN)) {  /* maybe outside: the exact distance */
            double at[2] = {e->cq[n], e->cq[m + n]};
            double d = rf_region_distance_at(&e->region, at, xo[0]);
            worst_distance = any_near && !(d > worst_distance) ? worst_distance : d;
            any_near = 1;
        }
    }
    double nearest2 = INFINITY;
    for (int p = 0; p < e->n_pairs; ++p) {
        int i = e->pair_i[p], j = e->pair_j[p];
        double dx0 = e->cq[i] - e->cq[j], dx1 = e->cq[m + i] - e->cq[m + j];
        double d2 = dx0 * dx0 + dx1 * dx1;
        nearest2 = d2 < nearest2 ? d2 : nearest2;
        double g = s->r * s->r - d2;
        if (g > 0.0) spacing += g * g;
    }
    out->V = kinetic + 0.5 * estimate + 0.5 * s->alpha * s->kp * region + 0.5 * s->gamma * s->kp * s->kij * spacing;
    out->max_violation = worst_distance;
    double nearest = sqrt(nearest2);
    if (!(nearest < s->rN)) nearest = sqrt(rf_nearest_spacing2(e));  /* the list has no pair below rN */
    out->min_spacing = isfinite(nearest) ? nearest : RF_NO_PAIR_SPACING;
    out->n_inside = n_inside;
    out->n_active = m;
}
