/* FMU variable values -> engine: parameters checked and mapped through the generated table
 * (rf_model_data.c), inputs applied before each step, outputs read from the engine. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rf_instance.h"

static int fail(char *err, size_t err_len, const char *name, const char *what, double value) {
    snprintf(err, err_len, "%s: %s, got %.17g", name, what, value);
    return -1;
}

void rf_reset_values(rf_instance *c) {
    const rf_model *md = &rf_model_data;
    for (int vr = 0; vr < md->n_variables; ++vr) c->values[vr] = md->start[vr];
    c->dirty = 1;
}

int rf_find_input_references(rf_instance *c) {
    const rf_model *md = &rf_model_data;
    int found = 0, n = md->n_robots;
    for (int i = 0; i < n; ++i) c->active_vr[i] = c->entry_vr[2 * i] = c->entry_vr[2 * i + 1] = -1;
    for (int k = 0; k < 6; ++k) c->reference_vr[k] = -1;
    c->use_external_vr = -1;
    c->derivatives_vr = -1;
    for (int vr = 0; vr < md->n_variables; ++vr) {
        const rf_variable *v = &md->variables[vr];
        if (v->field == RF_F_ACTIVE) c->active_vr[v->index] = vr, ++found;
        else if (v->field == RF_F_ENTRY) c->entry_vr[v->index] = vr, ++found;
        else if (v->field == RF_F_REFERENCE) c->reference_vr[v->index] = vr, ++found;
        else if (v->field == RF_F_USE_EXTERNAL) c->use_external_vr = vr, ++found;
        else if (v->field == RF_F_REFERENCE_DERIVATIVES) c->derivatives_vr = vr;
    }
    return found == 3 * n + 7 ? 0 : -1;
}

/* Everything the parameters fix: settings, region, path and the robots' true (m, d). */
int rf_configure_from_values(rf_instance *c, char *err, size_t err_len) {
    const rf_model *md = &rf_model_data;
    rf_settings s;
    rf_region_params region;
    rf_path_params path;
    memset(&s, 0, sizeof s);
    memset(&region, 0, sizeof region);
    memset(&path, 0, sizeof path);
    int kl_vr[RF_MAX_OBJECTIVES], gain_vr[2] = {-1, -1}, r_vr = -1, rn_vr = -1;
    for (int k = 0; k < RF_MAX_OBJECTIVES; ++k) kl_vr[k] = -1;
    double *theta = c->entry_scratch;  /* (n, 2), copied into the engine once all is valid */
    for (int vr = 0; vr < md->n_variables; ++vr) {
        const rf_variable *v = &md->variables[vr];
        if (v->causality != RF_PARAMETER) continue;
        double x = c->values[vr];
        const char *name = md->names[vr];
        int i = v->index;
        if (v->type == RF_REAL && !isfinite(x)) return fail(err, err_len, name, "expected a finite number", x);
        switch (v->field) {
        case RF_F_STEP: s.step = x; break;
        case RF_F_MAX_SPEED: s.max_speed = x; break;
        case RF_F_KS: s.Ks[i] = x; break;
        case RF_F_KP: s.kp = x; break;
        case RF_F_KIJ: s.kij = x; break;
        case RF_F_KL: s.kl[i] = x; kl_vr[i] = vr; break;
        case RF_F_ALPHA: s.alpha = x; break;
        case RF_F_GAMMA: s.gamma = x; break;
        case RF_F_R: s.r = x; r_vr = vr; break;
        case RF_F_RN: s.rN = x; rn_vr = vr; break;
        case RF_F_ADAPT: s.adapt = x != 0.0; break;
        case RF_F_ADAPTATION_GAIN: s.adaptation_gain[i] = x; gain_vr[i] = vr; break;
        case RF_F_REGION_SHAPE: region.shape = (int)x; break;
        case RF_F_REGION_R1: region.r1 = x; break;
        case RF_F_REGION_R2: region.r2 = x; break;
        case RF_F_REGION_RADIUS: region.radius = x; break;
        case RF_F_REGION_A: region.a = x; break;
        case RF_F_REGION_B: region.b = x; break;
        case RF_F_REGION_ANGLE: region.angle_deg = x; break;
        case RF_F_REGION_WIDTH: region.width = x; break;
        case RF_F_REGION_HEIGHT: region.height = x; break;
        case RF_F_REGION_SIDE: region.side = x; break;
        case RF_F_REGION_CENTER: region.center[i] = x; break;
        case RF_F_REGION_OFFSET: region.offset[i] = x; break;
        case RF_F_REGION_N_VERTICES: region.n_vertices = (int)x; break;
        case RF_F_REGION_VERTEX: region.vertex[i / 2][i % 2] = x; break;
        case RF_F_PATH_KIND: path.kind = (int)x; break;
        case RF_F_PATH_START: path.start[i] = x; break;
        case RF_F_PATH_POSITION: path.position[i] = x; break;
        case RF_F_PATH_VELOCITY: path.velocity[i] = x; break;
        case RF_F_PATH_CENTER: path.center[i] = x; break;
        case RF_F_PATH_RADIUS: path.radius = x; break;
        case RF_F_PATH_PERIOD: path.period = x; break;
        case RF_F_PATH_PHASE: path.phase_deg = x; break;
        case RF_F_PATH_CLOCKWISE: path.clockwise = x != 0.0; break;
        case RF_F_PATH_N_WAYPOINTS: path.n_waypoints = (int)x; break;
        case RF_F_PATH_WAYPOINT_T: path.waypoint_t[i] = x; break;
        case RF_F_PATH_WAYPOINT_X: path.waypoint_x[i] = x; break;
        case RF_F_PATH_WAYPOINT_Y: path.waypoint_y[i] = x; break;
        case RF_F_REFERENCE_DERIVATIVES:
            if (x != 0.0 && x != 1.0)
                return fail(err, err_len, name, "must be 0 (the velocity and acceleration inputs) or 1 "
                            "(differenced from the position inputs)", x);
            break;
        case RF_F_ROBOT_MASS:
            if (!(x > 0.0)) return fail(err, err_len, name, "expected a positive number", x);
            theta[2 * i] = x;
            break;
        case RF_F_ROBOT_DAMPING:
            if (!(x >= 0.0)) return fail(err, err_len, name, "expected a non-negative number", x);
            theta[2 * i + 1] = x;
            break;
        default: break;  /* the start (x0, estimates) is read by rf_start_from_values */
        }
        int positive = v->field == RF_F_STEP || v->field == RF_F_MAX_SPEED || v->field == RF_F_KS ||
                       v->field == RF_F_KP || v->field == RF_F_KIJ || v->field == RF_F_ALPHA ||
                       v->field == RF_F_GAMMA || v->field == RF_F_R || v->field == RF_F_RN;
        if (positive && !(x > 0.0)) return fail(err, err_len, name, "expected a positive number", x);
    }
    if (!(s.rN > s.r) && rn_vr >= 0 && r_vr >= 0) {
        snprintf(err, err_len, "%s: must exceed r = %g, got %g: the paper requires r_N > r so that every "
                 "robot closer than r is a neighbour (eq. 11)", md->names[rn_vr], s.r, s.rN);
        return -1;
    }
    for (int k = 0; k < 2; ++k) {
        double g = s.adaptation_gain[k];
        if (gain_vr[k] >= 0 && (s.adapt ? !(g > 0.0) : !(g >= 0.0)))
            return fail(err, err_len, md->names[gain_vr[k]],
                        s.adapt ? "expected a positive number" : "expected a non-negative number", g);
    }
    rf_region probe;
    if (rf_region_build(&probe, &region, err, err_len) != 0) return -1;
    for (int k = 0; k < probe.n; ++k)
        if (kl_vr[k] >= 0 && !(s.kl[k] > 0.0))
            return fail(err, err_len, md->names[kl_vr[k]], "expected a positive number", s.kl[k]);
    if (rf_engine_configure(c->engine, &s, &region, &path, err, err_len) != 0) return -1;
    memcpy(c->engine->theta, theta, 2u * (size_t)md->n_robots * sizeof(double));
    c->dirty = 0;
    return 0;
}

/* The state at the start time: positions x0, estimates hat0, active robots from the inputs. */
int rf_start_from_values(rf_instance *c, char *err, size_t err_len) {
    const rf_model *md = &rf_model_data;
    if (rf_configure_from_values(c, err, err_len) != 0) return -1;
    int n = md->n_robots;
    double *x0 = c->engine->q, *hat0 = c->engine->th;
    for (int vr = 0; vr < md->n_variables; ++vr) {
        const rf_variable *v = &md->variables[vr];
        double x = c->values[vr];
        if (v->field == RF_F_ROBOT_X0) x0[v->index] = x;
        else if (v->field == RF_F_ROBOT_MASS_HAT0) hat0[2 * v->index] = x;
        else if (v->field == RF_F_ROBOT_DAMPING_HAT0) hat0[2 * v->index + 1] = x;
    }
    for (int i = 0; i < n; ++i) c->active_scratch[i] = c->values[c->active_vr[i]] != 0.0;
    rf_engine_start(c->engine, c->start_time, x0, c->engine->theta, hat0, c->active_scratch);
    c->started = 1;
    c->stale = 1;
    c->failed = 0;
    c->last_good_time = c->start_time;
    c->n_samples = 0;
    return rf_apply_inputs_from_values(c, c->start_time, err, err_len);
}

/* Velocity and acceleration at the newest of the samples from the polynomial through them
 * (regionform.motion.region_motion.differenced_hold): the quadratic through three, x' = d_2 + dd (t_2 - t_1),
 * x'' = 2 dd with d_k = (x_k - x_{k-1}) / (t_k - t_{k-1}), dd = (d_2 - d_1) / (t_2 - t_0);
 * the line through two; nothing from one. */
static void differenced_hold(const rf_instance *c, double v[2], double a[2]) {
    int n = c->n_samples;
    const double *t = c->sample_time;
    for (int k = 0; k < 2; ++k) {
        const double *x2 = c->sample_position[n - 1], *x1 = n > 1 ? c->sample_position[n - 2] : x2;
        v[k] = a[k] = 0.0;
        if (n < 2) continue;
        double d2 = (x2[k] - x1[k]) / (t[n - 1] - t[n - 2]);
        v[k] = d2;
        if (n < 3) continue;
        double d1 = (x1[k] - c->sample_position[n - 3][k]) / (t[n - 2] - t[n - 3]);
        double dd = (d2 - d1) / (t[n - 1] - t[n - 3]);
        v[k] = d2 + dd * (t[n - 1] - t[n - 2]);
        a[k] = 2.0 * dd;
    }
}

/* Keep the samples before `time` (the last RF_REFERENCE_SAMPLES - 1 of them), add (time, p). */
static void add_sample(rf_instance *c, double time, const double p[2]) {
    int kept = 0;
    for (int k = 0; k < c->n_samples; ++k) kept += c->sample_time[k] < time;  /* times increase */
    int first = kept > RF_REFERENCE_SAMPLES - 1 ? kept - (RF_REFERENCE_SAMPLES - 1) : 0;
    int n = 0;
    for (int k = first; k < kept; ++k, ++n) {
        c->sample_time[n] = c->sample_time[k];
        c->sample_position[n][0] = c->sample_position[k][0];
        c->sample_position[n][1] = c->sample_position[k][1];
    }
    c->sample_time[n] = time;
    c->sample_position[n][0] = p[0];
    c->sample_position[n][1] = p[1];
    c->n_samples = n + 1;
}

/* robot[i].active, robot[i].x_entry / y_entry and the external reference at communication
 * point `time`, as the Python FMU applies them at the start of a step. */
int rf_apply_inputs_from_values(rf_instance *c, double time, char *err, size_t err_len) {
    int n = rf_model_data.n_robots;
    for (int i = 0; i < n; ++i) {
        c->active_scratch[i] = c->values[c->active_vr[i]] != 0.0;
        c->entry_scratch[2 * i] = c->values[c->entry_vr[2 * i]];
        c->entry_scratch[2 * i + 1] = c->values[c->entry_vr[2 * i + 1]];
    }
    if (rf_engine_apply_inputs(c->engine, c->active_scratch, c->entry_scratch, err, err_len) != 0) return -1;
    double ref[6];
    for (int k = 0; k < 6; ++k) ref[k] = c->values[c->reference_vr[k]];
    int use = c->values[c->use_external_vr] != 0.0;
    if (!use) {
        c->n_samples = 0;
    } else if (c->derivatives_vr >= 0 && c->values[c->derivatives_vr] == 1.0) {
        add_sample(c, time, ref);
        differenced_hold(c, ref + 2, ref + 4);
    }
    if (rf_engine_set_external(c->engine, use, ref, ref + 2, ref + 4, err, err_len) != 0) return -1;
    c->stale = 1;
    return 0;
}

double rf_output_value(rf_instance *c, int vr) {
    const rf_variable *v = &rf_model_data.variables[vr];
    if (v->field == RF_F_OUT_POSITION) return c->engine->q[v->index];
    if (v->field == RF_F_OUT_VELOCITY) return c->engine->v[v->index];
    if (c->stale) {
        rf_engine_measure(c->engine, &c->metrics);
        c->stale = 0;
    }
    switch (v->field) {
    case RF_F_OUT_V: return c->metrics.V;
    case RF_F_OUT_MAX_VIOLATION: return c->metrics.max_violation;
    case RF_F_OUT_MIN_SPACING: return c->metrics.min_spacing;
    case RF_F_OUT_N_INSIDE: return (double)c->metrics.n_inside;
    case RF_F_OUT_N_ACTIVE: return (double)c->metrics.n_active;
    default: return 0.0;
    }
}
