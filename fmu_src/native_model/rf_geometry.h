/* Planar desired regions of region following formation control (Cheah, Hou, Slotine):
 * the objectives f_l(x - x_ol) <= 0 of eq. (3) for the shapes of sec. II / IV, and the exact
 * Euclidean distance to their intersection.
 *
 * Mirrors regionform.geometry.regions (make_region, Objective) and regionform.geometry.region_geometry
 * (_Discs, _Ellipse, _Polygon): the same objectives in the same order with the same numbers,
 * so the engine's kernel and this code see identical quadratic forms. Pure functions, no
 * globals, no allocation: several instances may share a process. */
#ifndef RF_GEOMETRY_H
#define RF_GEOMETRY_H

#include <stddef.h>

#define RF_MAX_OBJECTIVES 8
#define RF_MAX_VERTICES 8      /* matches regionform.fmi.variables.MAX_VERTICES */

/* shape codes: exactly regionform.fmi.variables.SHAPE_CODES */
#define RF_SHAPE_RING 1
#define RF_SHAPE_CRESCENT 2
#define RF_SHAPE_CIRCLE 3
#define RF_SHAPE_ELLIPSE 4
#define RF_SHAPE_RECTANGLE 5
#define RF_SHAPE_SQUARE 6
#define RF_SHAPE_TRIANGLE 7
#define RF_SHAPE_POLYGON 8

/* The keys of the scenario's [region] table (regionform.fmi.variables.SHAPE_KEYS); a shape
 * reads only its own keys. Lengths in m, angle_deg in degrees. */
typedef struct {
    int shape;
    double r1, r2, radius, a, b, angle_deg, width, height, side;
    double center[2];     /* ring/circle/ellipse/rectangle: "center" key (default 0,0) */
    double offset[2];     /* crescent: offset of the removed circle */
    int n_vertices;       /* triangle 3, polygon 3..RF_MAX_VERTICES */
    double vertex[RF_MAX_VERTICES][2];
} rf_region_params;

/* Objective l: f_l(d) = d^T A_l d + b_l . d + c_l with d = x - x_o - offset_l, i.e. exactly
 * what regionform.engine.kernels.quadratic_forms(region) returns for the same region (same order of
 * objectives, same values). The fields after "constant" are private to rf_geometry.c and rf_distance.c. */
typedef struct {
    int n;                                   /* number of objectives */
    double offset[RF_MAX_OBJECTIVES][2];
    double matrix[RF_MAX_OBJECTIVES][2][2];  /* A_l (symmetric) */
    double linear[RF_MAX_OBJECTIVES][2];     /* b_l */
    double constant[RF_MAX_OBJECTIVES];      /* c_l */

    /* private: what rf_region_distance needs */
    int shape;
    /* circle, ring, crescent: disc (c1, r1) minus the open disc (c2, r2) when has_hole */
    double c1[2], disc_r1, c2[2], disc_r2;
    int has_hole, concentric, n_crossings;
    double crossing[2][2];                   /* where the two circles meet */
    /* ellipse */
    double ellipse_center[2], ellipse_a, ellipse_b, ellipse_phi;
    /* rectangle, square, triangle, polygon: counter-clockwise vertices */
    int n_vertices;
    double vertex[RF_MAX_VERTICES][2];
    double edge[RF_MAX_VERTICES][2];         /* vertex[k+1] - vertex[k] */
} rf_region;

/* 0 on success; else -1 and a one-line message naming the offending key in err
 * (e.g. "region.r2: must be greater than r1 = 0.8 (got 0.5)"), the wording of the Python
 * scenario validator (regionform.geometry.regions, keyed under "region."). err may be NULL. */
int rf_region_build(rf_region *out, const rf_region_params *p, char *err, size_t err_len);

/* Euclidean distance from point d (= x - x_o) to the region's set, 0 inside: equals
 * Region.distance(d, 0) of regionform for the same region (same definition; "inside" is
 * decided on f_l rounded as Region.evaluate rounds it); a point outside gets at least
 * DBL_MIN, as there. */
double rf_region_distance(const rf_region *r, const double d[2]);

/* The same with the point and the reference given apart: equals Region.distance(x, x_o),
 * whose objectives see d_l = x - (x_o + offset_l) (rounded differently from (x - x_o) - offset_l). */
double rf_region_distance_at(const rf_region *r, const double x[2], const double x_o[2]);

/* f_l(d - offset_l) for every objective into f[0..n-1], d = x - x_o, in the order of
 * operations of the compiled kernel regionform.engine.kernels (g = 2 A d + b, f = (g + b).d / 2 + c,
 * no fused multiply-add). */
void rf_region_values(const rf_region *r, const double d[2], double f[RF_MAX_OBJECTIVES]);

#endif
