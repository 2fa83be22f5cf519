/* The FMU's variable table as the C code sees it.
 *
 * rf_model_data.c is generated at build time (regionform.fmi.native_build) from the same table
 * the Python FMU declares (regionform.fmi.variables.fmu_variables): one row per value
 * reference with its type, causality, variability and the engine field it maps to, the
 * names (for messages) and the start values. Nothing here is copied by hand. */
#ifndef RF_MODEL_H
#define RF_MODEL_H

enum { RF_REAL = 0, RF_INTEGER = 1, RF_BOOLEAN = 2 };
enum { RF_PARAMETER = 0, RF_INPUT = 1, RF_OUTPUT = 2 };
enum { RF_FIXED = 0, RF_TUNABLE = 1, RF_DISCRETE = 2, RF_CONTINUOUS = 3 };

/* What a value reference means; "index" picks the entry of a vector field
 * (k - 1 for [k], 2 (i - 1) + axis for robot i's x/y, ...). */
enum {
    RF_F_STEP, RF_F_MAX_SPEED,
    RF_F_KS, RF_F_KP, RF_F_KIJ, RF_F_KL, RF_F_ALPHA, RF_F_GAMMA, RF_F_R, RF_F_RN, RF_F_ADAPT,
    RF_F_ADAPTATION_GAIN,
    RF_F_REGION_SHAPE, RF_F_REGION_R1, RF_F_REGION_R2, RF_F_REGION_RADIUS, RF_F_REGION_A,
    RF_F_REGION_B, RF_F_REGION_ANGLE, RF_F_REGION_WIDTH, RF_F_REGION_HEIGHT, RF_F_REGION_SIDE,
    RF_F_REGION_CENTER, RF_F_REGION_OFFSET, RF_F_REGION_N_VERTICES, RF_F_REGION_VERTEX,
    RF_F_PATH_KIND, RF_F_PATH_START, RF_F_PATH_POSITION, RF_F_PATH_VELOCITY, RF_F_PATH_CENTER,
    RF_F_PATH_RADIUS, RF_F_PATH_PERIOD, RF_F_PATH_PHASE, RF_F_PATH_CLOCKWISE,
    RF_F_PATH_N_WAYPOINTS, RF_F_PATH_WAYPOINT_T, RF_F_PATH_WAYPOINT_X, RF_F_PATH_WAYPOINT_Y,
    RF_F_ROBOT_X0, RF_F_ROBOT_MASS, RF_F_ROBOT_DAMPING, RF_F_ROBOT_MASS_HAT0,
    RF_F_ROBOT_DAMPING_HAT0,
    RF_F_USE_EXTERNAL, RF_F_REFERENCE, RF_F_ACTIVE, RF_F_ENTRY, RF_F_REFERENCE_DERIVATIVES,
    RF_F_OUT_POSITION, RF_F_OUT_VELOCITY, RF_F_OUT_V, RF_F_OUT_MAX_VIOLATION,
    RF_F_OUT_MIN_SPACING, RF_F_OUT_N_INSIDE, RF_F_OUT_N_ACTIVE,
    RF_N_FIELDS
};

typedef struct {
    unsigned char type, causality, variability, field;
    int index;
} rf_variable;

typedef struct {
    const char *model_identifier;
    const char *guid;
    int n_robots;
    int n_variables;
    const rf_variable *variables;   /* by value reference 0 .. n_variables - 1 */
    const char *const *names;
    const double *start;            /* start values (Integer and Boolean as doubles) */
} rf_model;

extern const rf_model rf_model_data;

#endif
