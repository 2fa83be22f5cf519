/* Planar desired regions (Cheah, Hou, Slotine, eq. 3 and the regions of sec. III / IV): their
 * objectives f_l, built from the scenario's [region] keys.
 *
 * Mirrors regionform's Python library in the same order of operations, so the objectives agree
 * bit for bit:
 *   rf_region_build      regionform.geometry.regions.make_planar_region (_build_* and the objectives
 *                        _circle, _ellipse, _half_plane, _polygon_region, _convex_polygon)
 * The objective values and the exact distance to the region are in rf_distance.c.
 */
#include "rf_geometry.h"
#include "rf_format.h"
#include "rf_numpy.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define RF_PI 3.14159265358979323846

/* regions._number: finite, and > 0 when positive */
static int check_number(const char *key, double value, int positive, char *err, size_t err_len)
{
    char text[40];
    if (!isfinite(value)) {
        rf_repr_double(value, text, sizeof text);
        return rf_fail(err, err_len, "region.%s: must be a finite number, got %s", key, text);
    }
    if (positive && value <= 0)
        return rf_fail(err, err_len, "region.%s: must be > 0, got %g", key, value);
    return 0;
}

/* regions._vector: both elements finite; "vertex " in front for a polygon's vertices */
static int check_vector(const char *key, const char *lead, const double v[2], char *err, size_t err_len)
{
    int i;
    char text[40];
    for (i = 0; i < 2; ++i) {
        if (!isfinite(v[i])) {
            rf_repr_double(v[i], text, sizeof text);
            return rf_fail(err, err_len, "region.%s: %selement %d: must be a finite number, got %s", key, lead, i, text);
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ objectives (eq. 3) */

/* regions._circle: inside |d|^2 - R^2, outside R^2 - |d|^2 (the ring's f1, sec. III). */
static void add_circle(rf_region *r, int inside, double radius, const double center[2])
{
    int l = r->n++;
    double sign = inside ? 1.0 : -1.0;
    r->offset[l][0] = center[0];
    r->offset[l][1] = center[1];
    r->matrix[l][0][0] = sign;
    r->matrix[l][0][1] = 0.0;
    r->matrix[l][1][0] = 0.0;
    r->matrix[l][1][1] = sign;
    r->linear[l][0] = 0.0;
    r->linear[l][1] = 0.0;
    r->constant[l] = -sign * (radius * radius);
}

/* regions._ellipse: a b ((u/a)^2 + (v/b)^2 - 1), (u, v) the coordinates along the rotated
 * semi-axes: A = a b Q diag(1/a^2, 1/b^2) Q^T with Q's columns the axis directions. */
static void add_ellipse(rf_region *r, double a, double b, double angle_deg, const double center[2])
{
    int l = r->n++, i, j;
    double phi = angle_deg * (RF_PI / 180.0);
    double c = cos(phi), s = sin(phi);
    double ab = a * b;
    /* axes = _rotate(I, phi).T = [[c, -s], [s, c]]; scaled = (a b axes) @ diag */
    double axes[2][2], scaled[2][2], diag[2];
    axes[0][0] = c; axes[0][1] = -s;
    axes[1][0] = s; axes[1][1] = c;
    diag[0] = 1.0 / (a * a);
    diag[1] = 1.0 / (b * b);
    for (i = 0; i < 2; ++i)
        for (j = 0; j < 2; ++j)
            scaled[i][j] = (ab * axes[i][j]) * diag[j];
    for (i = 0; i < 2; ++i)
        for (j = 0; j < 2; ++j)
            r->matrix[l][i][j] = rf_blas_dot2(scaled[i][0], scaled[i][1], axes[j][0], axes[j][1]);
    r->offset[l][0] = center[0];
    r->offset[l][1] = center[1];
    r->linear[l][0] = 0.0;
    r->linear[l][1] = 0.0;
    r->constant[l] = -a * b;
    r->ellipse_center[0] = center[0];
    r->ellipse_center[1] = center[1];
    r->ellipse_a = a;
    r->ellipse_b = b;
    r->ellipse_phi = phi;
}

/* regions._half_plane: f = 2 L (n.d - level), |n| = 1, offset 0 */
static void add_half_plane(rf_region *r, const double normal_in[2], double level, double scale)
{
    int l = r->n++;
    double length = rf_blas_norm2(normal_in[0], normal_in[1]);
    double n0 = normal_in[0] / length, n1 = normal_in[1] / length;
    r->offset[l][0] = 0.0;
    r->offset[l][1] = 0.0;
    r->matrix[l][0][0] = r->matrix[l][0][1] = r->matrix[l][1][0] = r->matrix[l][1][1] = 0.0;
    r->linear[l][0] = 2.0 * scale * n0;
    r->linear[l][1] = 2.0 * scale * n1;
    r->constant[l] = -2.0 * scale * level;
}

/* region_geometry._polygon_area: signed shoelace area, > 0 counter-clockwise */
static double polygon_area(int n, double v[][2])
{
    double x[RF_MAX_VERTICES], y[RF_MAX_VERTICES], x_next[RF_MAX_VERTICES], y_next[RF_MAX_VERTICES];
    int k;
    for (k = 0; k < n; ++k) {
        x[k] = v[k][0];
        y[k] = v[k][1];
        x_next[k] = v[(k + 1) % n][0];
        y_next[k] = v[(k + 1) % n][1];
    }
    return 0.5 * (rf_blas_dot(n, x, y_next) - rf_blas_dot(n, x_next, y));
}

/* region_geometry._polygon_centroid */
static void polygon_centroid(int n, double v[][2], double out[2])
{
    double cross[RF_MAX_VERTICES], x_sum[RF_MAX_VERTICES], y_sum[RF_MAX_VERTICES], three_sum;
    int k;
    for (k = 0; k < n; ++k) {
        int next = (k + 1) % n;
        cross[k] = v[k][0] * v[next][1] - v[next][0] * v[k][1];
        x_sum[k] = v[k][0] + v[next][0];
        y_sum[k] = v[k][1] + v[next][1];
    }
    three_sum = 3.0 * rf_numpy_sum(n, cross);
    out[0] = rf_blas_dot(n, x_sum, cross) / three_sum;
    out[1] = rf_blas_dot(n, y_sum, cross) / three_sum;
}

/* regions._polygon_region: one half-plane per counter-clockwise edge, scaled by the
 * circumradius L about the centroid (the scaling of the regions module docstring). */
static void build_polygon_objectives(rf_region *r, int n, double v[][2])
{
    double centroid[2], scale = 0.0;
    int k;
    polygon_centroid(n, v, centroid);
    for (k = 0; k < n; ++k) {
        double gap = rf_norm2(v[k][0] - centroid[0], v[k][1] - centroid[1]);
        if (gap > scale) scale = gap;
    }
    r->n_vertices = n;
    for (k = 0; k < n; ++k) {
        int next = (k + 1) % n;
        double e0 = v[next][0] - v[k][0], e1 = v[next][1] - v[k][1];
        double length = rf_norm2(e0, e1);
        double normal[2];
        normal[0] = e1 / length;
        normal[1] = -e0 / length;
        add_half_plane(r, normal, rf_blas_dot2(normal[0], normal[1], v[k][0], v[k][1]), scale);
        r->vertex[k][0] = v[k][0];
        r->vertex[k][1] = v[k][1];
        r->edge[k][0] = e0;
        r->edge[k][1] = e1;
    }
}

/* regions._convex_polygon: validated convex vertices, made counter-clockwise in place */
static int check_convex_polygon(int n, double v[][2], char *err, size_t err_len)
{
    double lo[2], hi[2], span, min_gap = INFINITY, turning = 0.0;
    double cross[RF_MAX_VERTICES];
    int i, j, positive = 1, negative = 1;
    for (i = 0; i < n; ++i)
        if (check_vector("vertices", "vertex ", v[i], err, err_len) != 0) return -1;
    lo[0] = hi[0] = v[0][0];
    lo[1] = hi[1] = v[0][1];
    for (i = 1; i < n; ++i)
        for (j = 0; j < 2; ++j) {
            if (v[i][j] < lo[j]) lo[j] = v[i][j];
            if (v[i][j] > hi[j]) hi[j] = v[i][j];
        }
    span = fmax(hi[0] - lo[0], hi[1] - lo[1]);
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j)
            if (i != j) min_gap = fmin(min_gap, rf_norm2(v[i][0] - v[j][0], v[i][1] - v[j][1]));
    if (span == 0 || min_gap <= 1e-9 * span)
        return rf_fail(err, err_len, "region.vertices: has repeated vertices");
    for (i = 0; i < n; ++i) {
        int prev = (i + n - 1) % n, next = (i + 1) % n;
        double in0 = v[i][0] - v[prev][0], in1 = v[i][1] - v[prev][1];
        double out0 = v[next][0] - v[i][0], out1 = v[next][1] - v[i][1];
        cross[i] = in0 * out1 - in1 * out0;
        if (fabs(cross[i]) <= 1e-9 * rf_norm2(in0, in1) * rf_norm2(out0, out1))
            return rf_fail(err, err_len, "region.vertices: is degenerate: three consecutive vertices are collinear");
        turning += atan2(cross[i], in0 * out0 + in1 * out1);
        positive = positive && cross[i] > 0;
        negative = negative && cross[i] < 0;
    }
    if (!(positive || negative) || fabs(fabs(turning) - 2 * RF_PI) > 1e-6)
        return rf_fail(err, err_len, "region.vertices: must be a convex polygon (vertices in order, no self-crossing)");
    if (!(polygon_area(n, v) > 0)) {
        for (i = 0; i < n / 2; ++i) {
            double x = v[i][0], y = v[i][1];
            v[i][0] = v[n - 1 - i][0];
            v[i][1] = v[n - 1 - i][1];
            v[n - 1 - i][0] = x;
            v[n - 1 - i][1] = y;
        }
    }
    return 0;
}

/* region_geometry._Discs: disc (c1, r1) minus the open disc (c2, r2) when has_hole */
static void set_discs(rf_region *r, const double c1[2], double r1, const double *c2, double r2)
{
    r->c1[0] = c1[0];
    r->c1[1] = c1[1];
    r->disc_r1 = r1;
    r->has_hole = c2 != NULL;
    r->n_crossings = 0;
    if (c2 == NULL) return;
    r->c2[0] = c2[0];
    r->c2[1] = c2[1];
    r->disc_r2 = r2;
    r->concentric = c1[0] == c2[0] && c1[1] == c2[1];
    {
        double gap = rf_blas_norm2(c2[0] - c1[0], c2[1] - c1[1]);
        if (fabs(r1 - r2) < gap && gap < r1 + r2) {
            double along = (gap * gap + r1 * r1 - r2 * r2) / (2 * gap);
            double axis0 = (c2[0] - c1[0]) / gap, axis1 = (c2[1] - c1[1]) / gap;
            double base0 = c1[0] + along * axis0, base1 = c1[1] + along * axis1;
            double half = sqrt(fmax(r1 * r1 - along * along, 0.0));
            double side0 = half * -axis1, side1 = half * axis0;
            r->crossing[0][0] = base0 + side0;
            r->crossing[0][1] = base1 + side1;
            r->crossing[1][0] = base0 - side0;
            r->crossing[1][1] = base1 - side1;
            r->n_crossings = 2;
        }
    }
}

/* ------------------------------------------------------------------ shapes */

static int build_ring(rf_region *r, const rf_region_params *p, char *err, size_t err_len)
{
    if (check_number("r1", p->r1, 1, err, err_len) || check_number("r2", p->r2, 1, err, err_len)
        || check_vector("center", "", p->center, err, err_len))
        return -1;
    if (p->r1 >= p->r2)
        return rf_fail(err, err_len, "region.r2: must be greater than r1 = %g (got %g)", p->r1, p->r2);
    /* sec. III / IV-A: f1 = r1^2 - |d|^2 <= 0, f2 = |d|^2 - r2^2 <= 0 about the common center */
    add_circle(r, 0, p->r1, p->center);
    add_circle(r, 1, p->r2, p->center);
    set_discs(r, p->center, p->r2, p->center, p->r1);
    return 0;
}

static int build_crescent(rf_region *r, const rf_region_params *p, char *err, size_t err_len)
{
    static const double origin[2] = {0.0, 0.0};
    if (check_number("r1", p->r1, 1, err, err_len) || check_number("r2", p->r2, 1, err, err_len)
        || check_vector("offset", "", p->offset, err, err_len))
        return -1;
    if (rf_blas_norm2(p->offset[0], p->offset[1]) + p->r1 <= p->r2) {
        char text[90] = "";
        rf_repr_list(p->offset, 2, text, sizeof text);
        return rf_fail(err, err_len, "region.r2: the removed circle (radius %g at offset %s) covers the whole outer "
                    "disc of radius %g: a crescent that removes everything", p->r2, text, p->r1);
    }
    /* sec. IV-B: f1 = |d|^2 - r1^2 <= 0, f2 = r2^2 - |d - offset|^2 <= 0 */
    add_circle(r, 1, p->r1, origin);
    add_circle(r, 0, p->r2, p->offset);
    set_discs(r, origin, p->r1, p->offset, p->r2);
    return 0;
}

static int build_circle(rf_region *r, const rf_region_params *p, char *err, size_t err_len)
{
    if (check_number("radius", p->radius, 1, err, err_len) || check_vector("center", "", p->center, err, err_len))
        return -1;
    add_circle(r, 1, p->radius, p->center);
    set_discs(r, p->center, p->radius, NULL, 0.0);
    return 0;
}

static int build_ellipse(rf_region *r, const rf_region_params *p, char *err, size_t err_len)
{
    if (check_number("a", p->a, 1, err, err_len) || check_number("b", p->b, 1, err, err_len)
        || check_number("angle", p->angle_deg, 0, err, err_len) || check_vector("center", "", p->center, err, err_len))
        return -1;
    add_ellipse(r, p->a, p->b, p->angle_deg, p->center);
    return 0;
}

/* regions._build_rectangle: the corners rotated by angle (degrees) about the center */
static int build_rectangle(rf_region *r, const rf_region_params *p, char *err, size_t err_len)
{
    static const double sign[4][2] = {{-1, -1}, {1, -1}, {1, 1}, {-1, 1}};
    double width, height, center[2] = {0.0, 0.0}, corners[4][2], phi, c, s;
    int k;
    if (p->shape == RF_SHAPE_SQUARE) {
        if (check_number("side", p->side, 1, err, err_len)) return -1;
        width = height = p->side;
    } else {
        if (check_number("width", p->width, 1, err, err_len) || check_number("height", p->height, 1, err, err_len)
            || check_vector("center", "", p->center, err, err_len))
            return -1;
        width = p->width;
        height = p->height;
        center[0] = p->center[0];
        center[1] = p->center[1];
    }
    if (check_number("angle", p->angle_deg, 0, err, err_len)) return -1;
    phi = p->angle_deg * (RF_PI / 180.0);
    c = cos(phi);
    s = sin(phi);
    for (k = 0; k < 4; ++k) {
        double corner[2];
        corner[0] = 0.5 * (sign[k][0] * width);
        corner[1] = 0.5 * (sign[k][1] * height);
        rf_blas_rotate(corner, c, s, corners[k]);
        corners[k][0] += center[0];
        corners[k][1] += center[1];
    }
    build_polygon_objectives(r, 4, corners);
    return 0;
}

static int build_polygon(rf_region *r, const rf_region_params *p, char *err, size_t err_len)
{
    double v[RF_MAX_VERTICES][2];
    int n = p->n_vertices, k;
    /* the FMU's parameter range first (regionform.fmi.variables.region_and_path) */
    if (n < 3 || n > RF_MAX_VERTICES)
        return rf_fail(err, err_len, "region.n_vertices: %d is not in 3..%d", n, RF_MAX_VERTICES);
    if (p->shape == RF_SHAPE_TRIANGLE && n != 3)
        return rf_fail(err, err_len, "region.vertices: needs exactly 3 vertices, got %d", n);
    for (k = 0; k < n; ++k) {
        v[k][0] = p->vertex[k][0];
        v[k][1] = p->vertex[k][1];
    }
    if (check_convex_polygon(n, v, err, err_len) != 0) return -1;
    build_polygon_objectives(r, n, v);
    return 0;
}

int rf_region_build(rf_region *out, const rf_region_params *p, char *err, size_t err_len)
{
    int status;
    rf_region r;
    memset(&r, 0, sizeof r);
    if (err != NULL && err_len > 0) err[0] = '\0';
    r.shape = p->shape;
    switch (p->shape) {
    case RF_SHAPE_RING: status = build_ring(&r, p, err, err_len); break;
    case RF_SHAPE_CRESCENT: status = build_crescent(&r, p, err, err_len); break;
    case RF_SHAPE_CIRCLE: status = build_circle(&r, p, err, err_len); break;
    case RF_SHAPE_ELLIPSE: status = build_ellipse(&r, p, err, err_len); break;
    case RF_SHAPE_RECTANGLE:
    case RF_SHAPE_SQUARE: status = build_rectangle(&r, p, err, err_len); break;
    case RF_SHAPE_TRIANGLE:
    case RF_SHAPE_POLYGON: status = build_polygon(&r, p, err, err_len); break;
    default:
        /* regionform.fmi.variables.decode's wording for an unknown code */
        return rf_fail(err, err_len, "region.shape: %d is not one of 1 = ring, 2 = crescent, 3 = circle, 4 = ellipse, "
                    "5 = rectangle, 6 = square, 7 = triangle, 8 = polygon", p->shape);
    }
    if (status != 0) return status;
    *out = r;
    return 0;
}
