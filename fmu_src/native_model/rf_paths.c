/* Reference paths x_o(t) of the desired region (Cheah, Hou, Slotine, sec. III, eqs. 3-7;
 * x_o' and x_o'' feed eqs. 14-15), mirroring regionform.motion.paths in the same order of operations:
 *   rf_path_build    regionform.motion.path_registry.make_path (_build_paper, _build_static, _build_line,
 *                    _build_circle, _build_waypoints with the times already known) and
 *                    scipy's CubicSpline(times, points, bc_type="clamped")
 *   rf_path_sample   Path.__call__ of _PaperPath, _LinePath, _CirclePath, _WaypointPath
 */
#include "rf_paths.h"
#include "rf_format.h"

#include <math.h>
#include <string.h>

#define RF_PI 3.14159265358979323846
#define RF_MAX_COORDINATE 1e9 /* paths.MAX_COORDINATE */

/* paths._vector: both coordinates finite */
static int check_vector(const char *key, const double v[2], char *err, size_t err_len)
{
    char text[100] = "";
    if (isfinite(v[0]) && isfinite(v[1])) return 0;
    rf_repr_list(v, 2, text, sizeof text);
    return rf_fail(err, err_len, "path.%s: must be finite, got %s", key, text);
}

/* errors.finite_number, the one scalar check: finite, and > 0 when positive */
static int check_real(const char *key, double value, int positive, char *err, size_t err_len)
{
    char text[40];
    rf_repr_double(value, text, sizeof text);
    if (!isfinite(value)) return rf_fail(err, err_len, "path.%s: must be a finite number, got %s", key, text);
    if (positive && value <= 0.0) return rf_fail(err, err_len, "path.%s: must be > 0, got %g", key, value);
    return 0;
}

/* LAPACK's dgtsv (Gaussian elimination with partial pivoting, then back substitution), the
 * solver scipy's solve_banded uses for a tridiagonal system, for one right-hand side
 * (dgtsv treats each right-hand side column alike). dl, d, du, b are overwritten. */
static void solve_tridiagonal(int n, double *dl, double *d, double *du, double *b)
{
    int i;
    for (i = 0; i < n - 1; ++i) {
        if (fabs(d[i]) >= fabs(dl[i])) {
            double fact = dl[i] / d[i];  /* d[i] != 0: the spline's system is nonsingular */
            d[i + 1] = d[i + 1] - fact * du[i];
            b[i + 1] = b[i + 1] - fact * b[i];
            if (i < n - 2) dl[i] = 0.0;
        } else {
            double fact = d[i] / dl[i], temp = d[i + 1];
            d[i] = dl[i];
            d[i + 1] = du[i] - fact * temp;
            if (i < n - 2) {
                dl[i] = du[i + 1];
                du[i + 1] = -fact * dl[i];
            }
            du[i] = temp;
            temp = b[i];
            b[i] = b[i + 1];
            b[i + 1] = temp - fact * b[i + 1];
        }
    }
    b[n - 1] = b[n - 1] / d[n - 1];
    if (n > 1) b[n - 2] = (b[n - 2] - du[n - 2] * b[n - 1]) / d[n - 2];
    for (i = n - 3; i >= 0; --i) b[i] = (b[i] - du[i] * b[i + 1] - dl[i] * b[i + 2]) / d[i];
}

/* scipy.interpolate.CubicSpline(t, y, bc_type="clamped") for one coordinate: the knot slopes s
 * from its tridiagonal system (zero slope at both ends), then CubicHermiteSpline's
 * coefficients per interval, stored as (c3, c2, c1, c0) of the cubic in t - t_i. */
static void clamped_spline(rf_path *out, int n, const double *t, const double *y, int column)
{
    double dx[RF_MAX_WAYPOINTS], slope[RF_MAX_WAYPOINTS];
    double dl[RF_MAX_WAYPOINTS], d[RF_MAX_WAYPOINTS], du[RF_MAX_WAYPOINTS], s[RF_MAX_WAYPOINTS];
    int i;
    for (i = 0; i < n - 1; ++i) {
        dx[i] = t[i + 1] - t[i];
        slope[i] = (y[i + 1] - y[i]) / dx[i];
    }
    /* banded A: diagonal 2 (dx[i-1] + dx[i]), upper dx[i-1], lower dx[i+1]; clamped rows
     * 0 and n-1 read s = 0 */
    for (i = 1; i < n - 1; ++i) {
        d[i] = 2 * (dx[i - 1] + dx[i]);
        du[i] = dx[i - 1];
        s[i] = 3 * (dx[i] * slope[i - 1] + dx[i - 1] * slope[i]);
    }
    for (i = 0; i < n - 2; ++i) dl[i] = dx[i + 1];
    d[0] = 1.0;
    du[0] = 0.0;
    s[0] = 0.0;
    d[n - 1] = 1.0;
    dl[n - 2] = 0.0;
    s[n - 1] = 0.0;
    solve_tridiagonal(n, dl, d, du, s);
    for (i = 0; i < n - 1; ++i) {
        double cubic = (s[i] + s[i + 1] - 2 * slope[i]) / dx[i];
        double *c = out->coefficient[i] + 4 * column;
        c[0] = cubic / dx[i];
        c[1] = (slope[i] - s[i]) / dx[i] - cubic;
        c[2] = s[i];
        c[3] = y[i];
    }
}

static int build_waypoints(rf_path *out, const rf_path_params *p, char *err, size_t err_len)
{
    char text[1200] = "";
    int n = p->n_waypoints, i;
    if (n < 2 || n > RF_MAX_WAYPOINTS)
        return rf_fail(err, err_len, "path.n_waypoints: %d is not in 2..%d", n, RF_MAX_WAYPOINTS);
    for (i = 0; i < n; ++i) {
        int finite = isfinite(p->waypoint_x[i]) && isfinite(p->waypoint_y[i]);
        if (!finite || fabs(p->waypoint_x[i]) > RF_MAX_COORDINATE || fabs(p->waypoint_y[i]) > RF_MAX_COORDINATE) {
            int k;
            snprintf(text, sizeof text, "[");
            for (k = 0; k < n; ++k) {
                double point[2];
                point[0] = p->waypoint_x[k];
                point[1] = p->waypoint_y[k];
                if (k > 0) strncat(text, ", ", sizeof text - strlen(text) - 1);
                rf_repr_list(point, 2, text, sizeof text);
            }
            strncat(text, "]", sizeof text - strlen(text) - 1);
            if (!finite) return rf_fail(err, err_len, "path.points: must be finite, got %s", text);
            return rf_fail(err, err_len, "path.points: must lie within %g m of the origin, got %s", RF_MAX_COORDINATE, text);
        }
    }
    for (i = 0; i < n; ++i) {
        if (!isfinite(p->waypoint_t[i])) {
            rf_repr_list(p->waypoint_t, n, text, sizeof text);
            return rf_fail(err, err_len, "path.times: must be finite, got %s", text);
        }
    }
    for (i = 0; i + 1 < n; ++i) {
        if (p->waypoint_t[i + 1] - p->waypoint_t[i] <= 0.0) {
            rf_repr_list(p->waypoint_t, n, text, sizeof text);
            return rf_fail(err, err_len, "path.times: must be strictly increasing, got %s", text);
        }
    }
    out->n_knots = n;
    memcpy(out->knot, p->waypoint_t, (size_t)n * sizeof(double));
    clamped_spline(out, n, p->waypoint_t, p->waypoint_x, 0);
    clamped_spline(out, n, p->waypoint_t, p->waypoint_y, 1);
    out->first[0] = p->waypoint_x[0];
    out->first[1] = p->waypoint_y[0];
    out->last[0] = p->waypoint_x[n - 1];
    out->last[1] = p->waypoint_y[n - 1];
    return 0;
}

int rf_path_build(rf_path *out, const rf_path_params *p, char *err, size_t err_len)
{
    rf_path path;
    memset(&path, 0, sizeof path);
    if (err != NULL && err_len > 0) err[0] = '\0';
    path.kind = p->kind;
    switch (p->kind) {
    case RF_PATH_PAPER:
        if (check_vector("start", p->start, err, err_len)) return -1;
        path.x0 = p->start[0];
        path.y0 = p->start[1];
        break;
    case RF_PATH_STATIC:
        if (check_vector("position", p->position, err, err_len)) return -1;
        path.x0 = p->position[0];
        path.y0 = p->position[1];
        break;
    case RF_PATH_LINE:
        if (check_vector("start", p->start, err, err_len) || check_vector("velocity", p->velocity, err, err_len))
            return -1;
        path.x0 = p->start[0];
        path.y0 = p->start[1];
        path.vx = p->velocity[0];
        path.vy = p->velocity[1];
        break;
    case RF_PATH_CIRCLE:
        if (check_vector("center", p->center, err, err_len) || check_real("radius", p->radius, 1, err, err_len)
            || check_real("period", p->period, 1, err, err_len) || check_real("phase", p->phase_deg, 0, err, err_len))
            return -1;
        path.cx = p->center[0];
        path.cy = p->center[1];
        path.radius = p->radius;
        path.phase = p->phase_deg * (RF_PI / 180.0);  /* math.radians */
        path.rate = (p->clockwise ? -1.0 : 1.0) * 2.0 * RF_PI / p->period;
        break;
    case RF_PATH_WAYPOINTS:
        if (build_waypoints(&path, p, err, err_len)) return -1;
        break;
    default:
        /* regionform.fmi.variables.decode's wording for an unknown code */
        return rf_fail(err, err_len, "path.kind: %d is not one of 1 = paper, 2 = static, 3 = line, 4 = circle, "
                       "6 = waypoints", p->kind);
    }
    *out = path;
    return 0;
}

static void put(double out[2], double x, double y)
{
    out[0] = x;
    out[1] = y;
}

/* _WaypointPath.__call__: the held end points outside the knots, else the cubic of the
 * interval bisect_right(knots, t) - 1 (NaN falls into the last one and stays NaN) */
static void sample_waypoints(const rf_path *p, double t, double pos[2], double vel[2], double acc[2])
{
    const double *c;
    double dt, a3, a2, a1, a0, b3, b2, b1, b0;
    int lo = 0, hi = p->n_knots, i;
    if (t <= p->knot[0] || t >= p->knot[p->n_knots - 1]) {
        const double *held = t <= p->knot[0] ? p->first : p->last;
        put(pos, held[0], held[1]);
        put(vel, 0.0, 0.0);
        put(acc, 0.0, 0.0);
        return;
    }
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (t < p->knot[mid]) hi = mid;
        else lo = mid + 1;
    }
    i = lo - 1 < p->n_knots - 2 ? lo - 1 : p->n_knots - 2;
    dt = t - p->knot[i];
    c = p->coefficient[i];
    a3 = c[0]; a2 = c[1]; a1 = c[2]; a0 = c[3];
    b3 = c[4]; b2 = c[5]; b1 = c[6]; b0 = c[7];
    put(pos, ((a3 * dt + a2) * dt + a1) * dt + a0, ((b3 * dt + b2) * dt + b1) * dt + b0);
    put(vel, (3.0 * a3 * dt + 2.0 * a2) * dt + a1, (3.0 * b3 * dt + 2.0 * b2) * dt + b1);
    put(acc, 6.0 * a3 * dt + 2.0 * a2, 6.0 * b3 * dt + 2.0 * b2);
}

void rf_path_sample(const rf_path *p, double t, double pos[2], double vel[2], double acc[2])
{
    switch (p->kind) {
    case RF_PATH_PAPER: {
        /* sec. IV: x_o = start + (t/2, 2 sin(t/2)) */
        double half = 0.5 * t, sin_half = sin(half);
        put(pos, p->x0 + half, p->y0 + 2.0 * sin_half);
        put(vel, 0.5, cos(half));
        put(acc, 0.0, -0.5 * sin_half);
        break;
    }
    case RF_PATH_STATIC:
    case RF_PATH_LINE:
        put(pos, p->x0 + p->vx * t, p->y0 + p->vy * t);
        put(vel, p->vx, p->vy);
        put(acc, 0.0, 0.0);
        break;
    case RF_PATH_CIRCLE: {
        double angle = p->phase + p->rate * t, w = p->rate;
        double rc = p->radius * cos(angle), rs = p->radius * sin(angle);
        put(pos, p->cx + rc, p->cy + rs);
        put(vel, -w * rs, w * rc);
        put(acc, -w * w * rc, -w * w * rs);
        break;
    }
    case RF_PATH_WAYPOINTS:
        sample_waypoints(p, t, pos, vel, acc);
        break;
    default:  /* never built: rf_path_build refuses unknown kinds */
        put(pos, NAN, NAN);
        put(vel, NAN, NAN);
        put(acc, NAN, NAN);
    }
}
