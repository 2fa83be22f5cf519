/* Reference paths x_o(t) that carry the desired region (Cheah, Hou, Slotine, sec. III,
 * eqs. 3-7, 14-15), with x_o'(t) and x_o''(t) in closed form for the controller.
 *
 * Mirrors regionform.motion.paths: the same kinds, the same parameter checks and the same values
 * as Path.__call__ (the scalar call). Pure functions, no globals, no allocation. */
#ifndef RF_PATHS_H
#define RF_PATHS_H

#include <stddef.h>

#define RF_MAX_WAYPOINTS 16    /* the FMU's path.waypoint[k] parameters, k = 1..16 */

/* kind codes: exactly regionform.fmi.variables.PATH_CODES, plus waypoints */
#define RF_PATH_PAPER 1
#define RF_PATH_STATIC 2
#define RF_PATH_LINE 3
#define RF_PATH_CIRCLE 4
#define RF_PATH_WAYPOINTS 6

typedef struct {
    int kind;
    double start[2];      /* paper, line */
    double position[2];   /* static */
    double velocity[2];   /* line */
    double center[2], radius, period, phase_deg; int clockwise;  /* circle */
    int n_waypoints;                     /* waypoints: 2..RF_MAX_WAYPOINTS */
    double waypoint_t[RF_MAX_WAYPOINTS]; /* strictly increasing times (speed already turned into times) */
    double waypoint_x[RF_MAX_WAYPOINTS];
    double waypoint_y[RF_MAX_WAYPOINTS];
} rf_path_params;

/* Precomputed path; fields private to rf_paths.c. */
typedef struct {
    int kind;
    double x0, y0, vx, vy;                  /* paper, static, line: start and velocity */
    double cx, cy, radius, phase, rate;     /* circle: phase in rad, rate = +-2 pi / period */
    int n_knots;                            /* waypoints */
    double knot[RF_MAX_WAYPOINTS];
    /* per interval i: (c3x, c2x, c1x, c0x, c3y, c2y, c1y, c0y), the cubic in t - knot[i] */
    double coefficient[RF_MAX_WAYPOINTS - 1][8];
    double first[2], last[2];
} rf_path;

/* 0 on success; else -1 and a one-line message naming the offending key in err
 * (e.g. "path.radius: must be > 0, got -1.0"), the wording of regionform.motion.paths keyed under
 * "path.". err may be NULL. */
int rf_path_build(rf_path *out, const rf_path_params *p, char *err, size_t err_len);

/* x_o(t), v_o(t), a_o(t): same values as regionform's Path.__call__ (scalar call) to
 * round-off (waypoints: clamped cubic spline, held at the ends, like scipy's
 * CubicSpline(bc_type="clamped") used by regionform.motion.paths). */
void rf_path_sample(const rf_path *p, double t, double pos[2], double vel[2], double acc[2]);

#endif
