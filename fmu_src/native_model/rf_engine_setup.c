/* The swarm engine's cold part (see rf_engine.h): its buffers, its constants, the initial state,
 * robots joining and leaving, and the host's region reference - what runs between steps, never
 * inside one. Mirrors regionform.engine.core (Engine.__init__: buffers, constants and the initial
 * state; Engine.apply_inputs; Engine.set_external_reference). The stepping itself (eqs. 1 and
 * 8-20, RK4, the divergence guard), x_o(t) and the metrics are in rf_engine.c. */
#include "rf_engine.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

rf_engine *rf_engine_new(int n_robots) {
    rf_engine *e = calloc(1, sizeof *e);
    if (e == NULL || n_robots < 1) {
        free(e);
        return NULL;
    }
    size_t n = (size_t)n_robots;
    e->n = n_robots;
    e->q = calloc(2 * n, sizeof(double));
    e->v = calloc(2 * n, sizeof(double));
    e->th = calloc(2 * n, sizeof(double));
    e->theta = calloc(2 * n, sizeof(double));
    e->active = calloc(n, 1);
    e->members = calloc(n, sizeof(int));
    e->cq = calloc(2 * n, sizeof(double));
    e->cv = calloc(2 * n, sizeof(double));
    e->cth = calloc(2 * n, sizeof(double));
    e->ctheta = calloc(2 * n, sizeof(double));
    e->work = calloc((size_t)RF_WORK_BUFFERS * 2 * n, sizeof(double));
    e->reference = calloc(2 * n, sizeof(double));
    e->pair_capacity = 16 * n_robots;
    e->pair_i = calloc((size_t)e->pair_capacity, sizeof(int));
    e->pair_j = calloc((size_t)e->pair_capacity, sizeof(int));
    e->near_i = calloc((size_t)e->pair_capacity, sizeof(int));
    e->near_j = calloc((size_t)e->pair_capacity, sizeof(int));
    e->near_reference = calloc(2 * n, sizeof(double));
    e->n_near = -1;
    e->cell_capacity = 4 * n_robots + 16;
    e->cell_head = calloc((size_t)e->cell_capacity, sizeof(int));
    e->cell_next = calloc(n, sizeof(int));
    e->scratch = calloc(n, sizeof(int));
    e->f = calloc(n * RF_MAX_OBJECTIVES, sizeof(double));
    e->sliding = calloc(2 * n, sizeof(double));
    if (!e->q || !e->v || !e->th || !e->theta || !e->active || !e->members || !e->cq || !e->cv ||
        !e->cth || !e->ctheta || !e->work || !e->reference || !e->pair_i || !e->pair_j ||
        !e->near_i || !e->near_j || !e->near_reference ||
        !e->cell_head || !e->cell_next || !e->scratch || !e->f || !e->sliding) {
        rf_engine_free(e);
        return NULL;
    }
    return e;
}

void rf_engine_free(rf_engine *e) {
    if (e == NULL) return;
    free(e->q); free(e->v); free(e->th); free(e->theta); free(e->active); free(e->members);
    free(e->cq); free(e->cv); free(e->cth); free(e->ctheta); free(e->work); free(e->reference);
    free(e->pair_i); free(e->pair_j); free(e->near_i); free(e->near_j); free(e->near_reference);
    free(e->cell_head); free(e->cell_next); free(e->scratch);
    free(e->f); free(e->sliding);
    free(e);
}

int rf_engine_configure(rf_engine *e, const rf_settings *s, const rf_region_params *region,
                        const rf_path_params *path, char *err, size_t err_len) {
    rf_region built_region;
    rf_path built_path;
    if (rf_region_build(&built_region, region, err, err_len) != 0) return -1;
    if (rf_path_build(&built_path, path, err, err_len) != 0) return -1;
    double old_rn = e->s.rN;
    e->s = *s;
    e->region = built_region;
    e->path = built_path;
    for (int m = 0; m < built_region.n; ++m) {
        for (int a = 0; a < 2; ++a)
            for (int b = 0; b < 2; ++b) e->hessian[m][a][b] = 2.0 * built_region.matrix[m][a][b];
        e->kl[m] = s->kl[m];
    }
    e->skin = 0.5 * s->rN;  /* VerletPairs(rN, 0.5 rN) */
    if (s->rN != old_rn) e->has_reference = 0;
    return 0;
}

void rf_engine_refresh_members(rf_engine *e) {
    int m = 0;
    for (int i = 0; i < e->n; ++i)
        if (e->active[i]) e->members[m++] = i;
    e->n_members = m;
    e->has_reference = 0;  /* VerletPairs.invalidate */
}

void rf_engine_start(rf_engine *e, double t0, const double *x0, const double *theta,
                     const double *theta_hat0, const unsigned char *active) {
    size_t n2 = 2u * (size_t)e->n;
    e->time = t0;
    memmove(e->q, x0, n2 * sizeof(double));  /* x0 may be e->q itself */
    memset(e->v, 0, n2 * sizeof(double));
    memmove(e->theta, theta, n2 * sizeof(double));
    memmove(e->th, theta_hat0, n2 * sizeof(double));
    for (int i = 0; i < e->n; ++i) e->active[i] = active[i] ? 1 : 0;
    e->external = 0;
    rf_engine_refresh_members(e);
}

int rf_engine_apply_inputs(rf_engine *e, const unsigned char *active, const double *entry,
                           char *err, size_t err_len) {
    /* As Engine.apply_inputs: a joining robot starts at rest at its entry position, or where it
       left when the entry is NaN in both coordinates (the inputs' start value); a robot that
       leaves is frozen at rest. */
    int changed = 0;
    for (int i = 0; i < e->n && !changed; ++i) changed = (active[i] != 0) != (e->active[i] != 0);
    if (!changed) return 0;
    for (int i = 0; i < e->n; ++i) {
        int no_entry = isnan(entry[2 * i]) && isnan(entry[2 * i + 1]);
        if (active[i] && !e->active[i] && !no_entry && !(isfinite(entry[2 * i]) && isfinite(entry[2 * i + 1]))) {
            snprintf(err, err_len, "entry position of joining robot %d is not finite (NaN in every coordinate: "
                     "where it left)", i + 1);
            return -1;
        }
    }
    for (int i = 0; i < e->n; ++i) {
        int joining = active[i] && !e->active[i];
        if (joining && !(isnan(entry[2 * i]) && isnan(entry[2 * i + 1]))) {
            e->q[2 * i] = entry[2 * i];
            e->q[2 * i + 1] = entry[2 * i + 1];
        }
        if (joining || !active[i]) {
            e->v[2 * i] = 0.0;
            e->v[2 * i + 1] = 0.0;
        }
        e->active[i] = active[i] ? 1 : 0;
    }
    rf_engine_refresh_members(e);
    return 0;
}

int rf_engine_set_external(rf_engine *e, int enabled, const double p[2], const double v[2],
                           const double a[2], char *err, size_t err_len) {
    if (!enabled) {
        e->external = 0;
        return 0;
    }
    for (int k = 0; k < 2; ++k) {
        if (!(isfinite(p[k]) && isfinite(v[k]) && isfinite(a[k]))) {
            snprintf(err, err_len, "external region reference is not finite");
            return -1;
        }
    }
    e->external = 1;
    e->ext_time = e->time;
    for (int k = 0; k < 2; ++k) {
        e->ext_p[k] = p[k];
        e->ext_v[k] = v[k];
        e->ext_a[k] = a[k];
    }
    return 0;
}
