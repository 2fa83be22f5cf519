/*
 * A leader vehicle as a self-contained FMI 2.0 co-simulation FMU (C99, no Python).
 *
 * A kinematic unicycle (position x, y, heading th, forward speed v) tracks a list of
 * waypoints:
 *
 *     x' = v cos th,   y' = v sin th,   th' = w,   v' = (v_target - v) / speed_time_constant
 *     w  = max_turn_rate tanh(turn_gain e / max_turn_rate),   e = wrap(bearing to target - th)
 *
 * v_target is cruise_speed until the last waypoint is reached (then 0, unless ``loop`` starts
 * over at the first). A waypoint counts as reached within acceptance_radius, checked after
 * every internal step. Each communication step is split into equal RK4 steps no longer than
 * ``step``. The outputs are the position, velocity and acceleration
 *
 *     a = v' (cos th, sin th) + v w (-sin th, cos th)
 *
 * at the communication point: what a swarm's region reference x_o, x_o', x_o'' needs.
 *
 * leader_variables.h (written by regionform/sim/leader_fmu.py from the same table as the
 * modelDescription.xml) numbers the variables: Reals, Integers and Booleans each from 0.
 */
#include "fmi2Functions.h"
#include "leader_variables.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

typedef enum { INSTANTIATED, INITIALIZING, STEPPING, TERMINATED, FAILED } Phase;

typedef struct {
    double real[N_REALS];
    int integer[N_INTEGERS];
    int boolean[N_BOOLEANS];
    double time;
    double state[4]; /* x, y, th, v */
    int target;      /* 0-based waypoint index; n_waypoints once the last one is reached */
    Phase phase;
} State;

typedef struct {
    State s;
    fmi2CallbackFunctions callbacks;
    char *instance_name;
    int logging_on;
} Leader;

static void log_message(Leader *c, fmi2Status status, const char *format, ...) {
    char text[512];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    if (c->callbacks.logger == NULL) return;
    if (status == fmi2OK && !c->logging_on) return;
    /* the logger's message is a printf format: pass the text as an argument */
    c->callbacks.logger(c->callbacks.componentEnvironment, c->instance_name, status,
                        status == fmi2OK ? "logAll" : "logStatusError", "%s", text);
}

/* ------------------------------------------------------------------------------------ */
/* The model                                                                            */

static double wrap_angle(double a) {
    a = fmod(a + M_PI, 2.0 * M_PI);
    if (a < 0.0) a += 2.0 * M_PI;
    return a - M_PI;
}

static int n_waypoints(const State *s) { return s->integer[I_N_WAYPOINTS]; }

static void waypoint(const State *s, int k, double *wx, double *wy) {
    *wx = s->real[R_WAYPOINT_X + 2 * k];
    *wy = s->real[R_WAYPOINT_X + 2 * k + 1];
}

/* turn rate and speed rate for state q while heading for s->target */
static void controls(const State *s, const double q[4], double *w, double *v_dot) {
    const double *p = s->real;
    double v_target = 0.0;
    *w = 0.0;
    if (s->target < n_waypoints(s)) {
        double wx, wy;
        waypoint(s, s->target, &wx, &wy);
        double e = wrap_angle(atan2(wy - q[1], wx - q[0]) - q[2]);
        *w = p[R_MAX_TURN_RATE] * tanh(p[R_TURN_GAIN] * e / p[R_MAX_TURN_RATE]);
        v_target = p[R_CRUISE_SPEED];
    }
    *v_dot = (v_target - q[3]) / p[R_SPEED_TIME_CONSTANT];
}

static void derivatives(const State *s, const double q[4], double dq[4]) {
    double w, v_dot;
    controls(s, q, &w, &v_dot);
    dq[0] = q[3] * cos(q[2]);
    dq[1] = q[3] * sin(q[2]);
    dq[2] = w;
    dq[3] = v_dot;
}

static void rk4_step(const State *s, double q[4], double h) {
    double k1[4], k2[4], k3[4], k4[4], t[4];
    derivatives(s, q, k1);
    for (int i = 0; i < 4; ++i) t[i] = q[i] + 0.5 * h * k1[i];
    derivatives(s, t, k2);
    for (int i = 0; i < 4; ++i) t[i] = q[i] + 0.5 * h * k2[i];
    derivatives(s, t, k3);
    for (int i = 0; i < 4; ++i) t[i] = q[i] + h * k3[i];
    derivatives(s, t, k4);
    for (int i = 0; i < 4; ++i) q[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* move on past every waypoint within the acceptance radius */
static void advance_target(State *s) {
    while (s->target < n_waypoints(s)) {
        double wx, wy;
        waypoint(s, s->target, &wx, &wy);
        if (hypot(wx - s->state[0], wy - s->state[1]) > s->real[R_ACCEPTANCE_RADIUS]) break;
        s->target += 1;
        if (s->target == n_waypoints(s) && s->boolean[B_LOOP]) s->target = 0;
        if (s->target == 0) break; /* a loop whose waypoints all lie within the radius */
    }
}

static void publish(State *s) {
    double w, v_dot;
    const double *q = s->state;
    controls(s, q, &w, &v_dot);
    double c = cos(q[2]), sn = sin(q[2]);
    s->real[R_X] = q[0];
    s->real[R_Y] = q[1];
    s->real[R_VX] = q[3] * c;
    s->real[R_VY] = q[3] * sn;
    s->real[R_AX] = v_dot * c - q[3] * w * sn;
    s->real[R_AY] = v_dot * sn + q[3] * w * c;
    s->real[R_HEADING] = q[2];
    s->real[R_SPEED] = q[3];
    s->real[R_TURN_RATE] = w;
    s->integer[I_WAYPOINT] = s->target < n_waypoints(s) ? s->target + 1 : 0;
}

static void start_state(State *s) {
    s->state[0] = s->real[R_X0];
    s->state[1] = s->real[R_Y0];
    s->state[2] = s->real[R_HEADING0] * M_PI / 180.0;
    s->state[3] = s->real[R_SPEED0];
    s->target = 0;
    if (n_waypoints(s) >= 1 && n_waypoints(s) <= MAX_WAYPOINTS) advance_target(s);
}

/* the first parameter out of range, named as in the modelDescription, or NULL */
static const char *check_parameters(const State *s, char *why, size_t size) {
    for (int i = 0; i < N_REALS; ++i) {
        if (!isfinite(s->real[i])) {
            snprintf(why, size, "must be finite, got %g", s->real[i]);
            return REAL_NAMES[i];
        }
    }
    static const int positive[] = {R_STEP, R_SPEED_TIME_CONSTANT, R_TURN_GAIN, R_MAX_TURN_RATE,
                                   R_ACCEPTANCE_RADIUS};
    for (size_t i = 0; i < sizeof positive / sizeof positive[0]; ++i) {
        if (!(s->real[positive[i]] > 0.0)) {
            snprintf(why, size, "must be > 0, got %g", s->real[positive[i]]);
            return REAL_NAMES[positive[i]];
        }
    }
    if (!(s->real[R_CRUISE_SPEED] >= 0.0)) {
        snprintf(why, size, "must be >= 0, got %g", s->real[R_CRUISE_SPEED]);
        return REAL_NAMES[R_CRUISE_SPEED];
    }
    if (n_waypoints(s) < 1 || n_waypoints(s) > MAX_WAYPOINTS) {
        snprintf(why, size, "must be in 1..%d, got %d", MAX_WAYPOINTS, n_waypoints(s));
        return INTEGER_NAMES[I_N_WAYPOINTS];
    }
    return NULL;
}

static void set_defaults(State *s) {
    memcpy(s->real, REAL_START, sizeof s->real);
    memcpy(s->integer, INTEGER_START, sizeof s->integer);
    memcpy(s->boolean, BOOLEAN_START, sizeof s->boolean);
    s->time = 0.0;
    s->phase = INSTANTIATED;
    start_state(s);
    publish(s);
}

/* ------------------------------------------------------------------------------------ */
/* FMI 2.0                                                                              */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation, (void)visible;
    Leader probe = {0};
    if (functions != NULL) probe.callbacks = *functions;
    probe.instance_name = (char *)(instanceName ? instanceName : "leader");
    if (fmuType != fmi2CoSimulation) {
        log_message(&probe, fmi2Error, "this FMU supports co-simulation only");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, LEADER_GUID) != 0) {
        log_message(&probe, fmi2Error, "GUID %s does not match this FMU's %s",
                    fmuGUID ? fmuGUID : "(null)", LEADER_GUID);
        return NULL;
    }
    Leader *c = calloc(1, sizeof *c);
    if (c == NULL) return NULL;
    c->callbacks = probe.callbacks;
    c->instance_name = malloc(strlen(probe.instance_name) + 1);
    if (c->instance_name == NULL) {
        free(c);
        return NULL;
    }
    strcpy(c->instance_name, probe.instance_name);
    c->logging_on = loggingOn;
    set_defaults(&c->s);
    return c;
}

void fmi2FreeInstance(fmi2Component component) {
    Leader *c = component;
    if (c == NULL) return;
    free(c->instance_name);
    free(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t n,
                               const fmi2String categories[]) {
    (void)n, (void)categories;
    ((Leader *)component)->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime) {
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    ((Leader *)component)->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component) {
    Leader *c = component;
    c->s.phase = INITIALIZING;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    Leader *c = component;
    char why[256];
    const char *bad = check_parameters(&c->s, why, sizeof why);
    if (bad != NULL) {
        log_message(c, fmi2Error, "%s: %s", bad, why);
        c->s.phase = FAILED;
        return fmi2Error;
    }
    start_state(&c->s);
    publish(&c->s);
    c->s.phase = STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    ((Leader *)component)->s.phase = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    set_defaults(&((Leader *)component)->s);
    return fmi2OK;
}

static fmi2Status check_refs(Leader *c, const fmi2ValueReference vr[], size_t nvr, int count,
                             const char *what) {
    for (size_t i = 0; i < nvr; ++i) {
        if (vr[i] >= (fmi2ValueReference)count) {
            log_message(c, fmi2Error, "%s: no variable with value reference %u", what, vr[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* Parameters may be set until initialisation ends; outputs never. */
static fmi2Status check_settable(Leader *c, const fmi2ValueReference vr[], size_t nvr,
                                 const char *const *names, const int *is_parameter,
                                 const char *what) {
    for (size_t i = 0; i < nvr; ++i) {
        if (!is_parameter[vr[i]]) {
            log_message(c, fmi2Error, "%s: %s is an output", what, names[vr[i]]);
            return fmi2Error;
        }
        if (c->s.phase != INSTANTIATED && c->s.phase != INITIALIZING) {
            log_message(c, fmi2Error, "%s: parameter %s is fixed after initialisation", what,
                        names[vr[i]]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    Leader *c = component;
    if (check_refs(c, vr, nvr, N_REALS, "fmi2GetReal") != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) value[i] = c->s.real[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    Leader *c = component;
    if (check_refs(c, vr, nvr, N_INTEGERS, "fmi2GetInteger") != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) value[i] = c->s.integer[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    Leader *c = component;
    if (check_refs(c, vr, nvr, N_BOOLEANS, "fmi2GetBoolean") != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) value[i] = c->s.boolean[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    (void)value;
    return check_refs(component, vr, nvr, 0, "fmi2GetString");
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    Leader *c = component;
    if (check_refs(c, vr, nvr, N_REALS, "fmi2SetReal") != fmi2OK ||
        check_settable(c, vr, nvr, REAL_NAMES, REAL_IS_PARAMETER, "fmi2SetReal") != fmi2OK)
        return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) c->s.real[vr[i]] = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    Leader *c = component;
    if (check_refs(c, vr, nvr, N_INTEGERS, "fmi2SetInteger") != fmi2OK ||
        check_settable(c, vr, nvr, INTEGER_NAMES, INTEGER_IS_PARAMETER, "fmi2SetInteger") != fmi2OK)
        return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) c->s.integer[vr[i]] = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    Leader *c = component;
    if (check_refs(c, vr, nvr, N_BOOLEANS, "fmi2SetBoolean") != fmi2OK ||
        check_settable(c, vr, nvr, BOOLEAN_NAMES, BOOLEAN_IS_PARAMETER, "fmi2SetBoolean") != fmi2OK)
        return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) c->s.boolean[vr[i]] = value[i] != fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)value;
    return check_refs(component, vr, nvr, 0, "fmi2SetString");
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    Leader *c = component;
    State *s = &c->s;
    if (s->phase != STEPPING) {
        log_message(c, fmi2Error, "fmi2DoStep: initialise the FMU first");
        return fmi2Error;
    }
    if (!(communicationStepSize > 0.0)) {
        log_message(c, fmi2Error, "fmi2DoStep: step size must be > 0, got %g", communicationStepSize);
        return fmi2Error;
    }
    /* hosts pass sizes such as 0.010000000000000009: a whole number of steps within 1e-9 */
    double ratio = communicationStepSize / s->real[R_STEP];
    double whole = floor(ratio + 0.5);
    long n = (long)(fabs(ratio - whole) <= 1e-9 * (whole > 1.0 ? whole : 1.0) ? whole : ceil(ratio));
    if (n < 1) n = 1;
    double h = communicationStepSize / (double)n;
    for (long k = 0; k < n; ++k) {
        rk4_step(s, s->state, h);
        advance_target(s);
    }
    s->time = currentCommunicationPoint + communicationStepSize;
    publish(s);
    return fmi2OK;
}

/* No asynchronous steps: the status queries have nothing to report but the last time. */
fmi2Status fmi2CancelStep(fmi2Component component) { (void)component; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind kind, fmi2Status *value) {
    (void)component, (void)kind, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind kind, fmi2Real *value) {
    if (kind != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = ((Leader *)component)->s.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind kind, fmi2Integer *value) {
    (void)component, (void)kind, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind kind, fmi2Boolean *value) {
    (void)component, (void)kind, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind kind, fmi2String *value) {
    (void)component, (void)kind, (void)value;
    return fmi2Discard;
}

/* The FMU state is the plain struct: copies are exact, so replays are bit-identical. */
fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    Leader *c = component;
    State *copy = *FMUstate != NULL ? *FMUstate : malloc(sizeof *copy);
    if (copy == NULL) return fmi2Error;
    *copy = c->s;
    *FMUstate = copy;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate) {
    if (FMUstate == NULL) return fmi2Error;
    ((Leader *)component)->s = *(State *)FMUstate;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    (void)component;
    if (FMUstate != NULL) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate FMUstate, size_t *size) {
    (void)component;
    (void)FMUstate;
    *size = sizeof(State);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    (void)component;
    if (FMUstate == NULL || size < sizeof(State)) return fmi2Error;
    memcpy(serializedState, FMUstate, sizeof(State));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    (void)component;
    if (size != sizeof(State)) return fmi2Error;
    State *copy = *FMUstate != NULL ? *FMUstate : malloc(sizeof *copy);
    if (copy == NULL) return fmi2Error;
    memcpy(copy, serializedState, sizeof(State));
    *FMUstate = copy;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component component, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown, (void)nUnknown, (void)vKnown, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    log_message(component, fmi2Error, "fmi2GetDirectionalDerivative is not provided");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[], const fmi2Real value[]) {
    (void)component, (void)vr, (void)order, (void)value;
    return nvr == 0 ? fmi2OK : fmi2Error; /* the leader has no inputs */
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)order, (void)value;
    log_message(component, fmi2Error, "fmi2GetRealOutputDerivatives is not provided");
    return nvr == 0 ? fmi2OK : fmi2Error;
}
