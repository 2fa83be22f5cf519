/* The objective values f_l of a planar desired region (Cheah, Hou, Slotine, eq. 3) and the
 * exact Euclidean distance to it (the max_violation output); the region is built by rf_geometry.c.
 *
 * Every function mirrors one of regionform's Python library, in the same order of
 * operations, so the values agree bit for bit and the distances to round-off:
 *   rf_region_values     the objective values of regionform.engine.kernels / Region.evaluate
 *   rf_region_distance   regionform.geometry.regions.Region.distance with the geometries of
 *                        regionform.geometry.region_geometry (_Discs, _Ellipse, _Polygon)
 */
#include "rf_geometry.h"
#include "rf_numpy.h"

#include <float.h>
#include <math.h>

#define NEWTON_STEPS 60  /* region_geometry._NEWTON_STEPS */

/* eq. 3 for objective l at d_l = x - x_o - offset_l: g = 2 A d + b (the Hessian is 2 A),
 * f = d^T A d + b.d + c = (g + b).d / 2 + c. "fused": 2 A d as Region.evaluate's BLAS matmul
 * rounds it (what Region.contains decides on); else as the compiled kernel (regionform.engine.kernels). */
static double objective_value(const rf_region *r, int l, double d0, double d1, int fused)
{
    double b0 = r->linear[l][0], b1 = r->linear[l][1];
    double h00 = 2.0 * r->matrix[l][0][0], h01 = 2.0 * r->matrix[l][0][1];
    double h10 = 2.0 * r->matrix[l][1][0], h11 = 2.0 * r->matrix[l][1][1];
    double g0 = (fused ? rf_blas_dot2(d0, d1, h00, h10) : d0 * h00 + d1 * h10) + b0;
    double g1 = (fused ? rf_blas_dot2(d0, d1, h01, h11) : d0 * h01 + d1 * h11) + b1;
    return 0.5 * ((g0 + b0) * d0 + (g1 + b1) * d1) + r->constant[l];
}

void rf_region_values(const rf_region *r, const double d[2], double f[RF_MAX_OBJECTIVES])
{
    int l;
    for (l = 0; l < r->n; ++l)
        f[l] = objective_value(r, l, d[0] - r->offset[l][0], d[1] - r->offset[l][1], 0);
}

/* region_geometry._ellipse_distance: distance from (u, v) to the axis-aligned ellipse's disc.
 * The nearest boundary point is (a^2 u/(t + a^2), b^2 v/(t + b^2)) with t >= 0 the root of
 * F(t) = (a u/(t + a^2))^2 + (b v/(t + b^2))^2 - 1; Newton from below the root climbs to it
 * monotonically (F is convex and decreasing there). */
static double ellipse_distance(double u, double v, double a, double b)
{
    double a2 = a * a, b2 = b * b;
    double au2 = (a * u) * (a * u), bv2 = (b * v) * (b * v);
    double t = fmax(0.0, sqrt(au2 + bv2) - fmax(a2, b2));
    int k;
    for (k = 0; k < NEWTON_STEPS; ++k) {
        double pa = t + a2, pb = t + b2;
        double F = au2 / (pa * pa) + bv2 / (pb * pb) - 1.0;
        double dF = -2.0 * (au2 / pow(pa, 3.0) + bv2 / pow(pb, 3.0));
        double step = dF < 0 ? F / dF : 0.0;
        t = fmax(0.0, t - step);
        if (fabs(step) <= 1e-15 * (t + a2 + b2)) break;
    }
    return hypot(u - a2 * u / (t + a2), v - b2 * v / (t + b2));
}

/* region_geometry._unit for one vector: length 1, a zero vector becomes (1, 0) */
static void unit(double x, double y, double out[2])
{
    double n = rf_norm2(x, y);
    if (n > 0) {
        out[0] = x / n;
        out[1] = y / n;
    } else {
        out[0] = 1.0;
        out[1] = 0.0;
    }
}

/* region_geometry._Discs.distance: circle, ring, crescent */
static double discs_distance(const rf_region *r, const double p[2])
{
    double u[2], outer[2], inner[2], best = INFINITY;
    int k;
    if (!r->has_hole || r->concentric) {
        /* disc or annulus: the nearest boundary point is radial */
        double x = p[0] - r->c1[0], y = p[1] - r->c1[1];
        double rho = sqrt(x * x + y * y);
        double gap = fmax(rho - r->disc_r1, 0.0);
        return r->has_hole ? fmax(gap, r->disc_r2 - rho) : gap;
    }
    /* the nearest point of each boundary arc is its radial projection if that lies on the
     * arc, else an arc end: a crossing of the two circles (the crescent's horn tips) */
    unit(p[0] - r->c1[0], p[1] - r->c1[1], u);
    outer[0] = r->c1[0] + r->disc_r1 * u[0];
    outer[1] = r->c1[1] + r->disc_r1 * u[1];
    unit(p[0] - r->c2[0], p[1] - r->c2[1], u);
    inner[0] = r->c2[0] + r->disc_r2 * u[0];
    inner[1] = r->c2[1] + r->disc_r2 * u[1];
    if (rf_norm2(outer[0] - r->c2[0], outer[1] - r->c2[1]) >= r->disc_r2 * (1 - 1e-12))
        best = fmin(best, rf_norm2(p[0] - outer[0], p[1] - outer[1]));
    if (rf_norm2(inner[0] - r->c1[0], inner[1] - r->c1[1]) <= r->disc_r1 * (1 + 1e-12))
        best = fmin(best, rf_norm2(p[0] - inner[0], p[1] - inner[1]));
    for (k = 0; k < r->n_crossings; ++k)
        best = fmin(best, rf_norm2(p[0] - r->crossing[k][0], p[1] - r->crossing[k][1]));
    return best;
}

/* region_geometry._Ellipse.distance via Objective.set_distance */
static double ellipse_region_distance(const rf_region *r, const double p[2])
{
    double d[2], uv[2];
    double phi = -r->ellipse_phi;
    d[0] = p[0] - r->ellipse_center[0];
    d[1] = p[1] - r->ellipse_center[1];
    rf_blas_rotate(d, cos(phi), sin(phi), uv);
    return ellipse_distance(uv[0], uv[1], r->ellipse_a, r->ellipse_b);
}

/* region_geometry._Polygon.distance: the nearest edge segment */
static double polygon_distance(const rf_region *r, const double p[2])
{
    double best = INFINITY;
    int k;
    for (k = 0; k < r->n_vertices; ++k) {
        double rel0 = p[0] - r->vertex[k][0], rel1 = p[1] - r->vertex[k][1];
        double e0 = r->edge[k][0], e1 = r->edge[k][1];
        double along = (rel0 * e0 + rel1 * e1) / (e0 * e0 + e1 * e1);
        along = along < 0 ? 0 : (along > 1 ? 1 : along);
        best = fmin(best, rf_norm2(rel0 - along * e0, rel1 - along * e1));
    }
    return best;
}

static double outside_distance(const rf_region *r, const double p[2])
{
    switch (r->shape) {
    case RF_SHAPE_RING:
    case RF_SHAPE_CRESCENT:
    case RF_SHAPE_CIRCLE: return discs_distance(r, p);
    case RF_SHAPE_ELLIPSE: return ellipse_region_distance(r, p);
    default: return polygon_distance(r, p);
    }
}

/* Region.distance: 0 where Region.contains (every f_l <= 0 as Region.evaluate rounds it), else
 * the geometry's distance, at least DBL_MIN (np.finfo(float).tiny) */
double rf_region_distance(const rf_region *r, const double d[2])
{
    int l;
    for (l = 0; l < r->n; ++l)
        if (!(objective_value(r, l, d[0] - r->offset[l][0], d[1] - r->offset[l][1], 1) <= 0.0))
            return fmax(outside_distance(r, d), DBL_MIN);
    return 0.0;
}

double rf_region_distance_at(const rf_region *r, const double x[2], const double x_o[2])
{
    double p[2];
    int l;
    p[0] = x[0] - x_o[0];
    p[1] = x[1] - x_o[1];
    for (l = 0; l < r->n; ++l)  /* Region.evaluate: d_l = x - (x_o + offset_l) */
        if (!(objective_value(r, l, x[0] - (x_o[0] + r->offset[l][0]), x[1] - (x_o[1] + r->offset[l][1]), 1) <= 0.0))
            return fmax(outside_distance(r, p), DBL_MIN);
    return 0.0;
}
