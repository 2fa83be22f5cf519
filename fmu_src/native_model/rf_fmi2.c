/* FMI 2.0 co-simulation interface of the native runtime: life cycle, value access, steps,
 * FMU states. Memory comes from calloc/free (the modelDescription says
 * canNotUseMemoryManagementFunctions="true", so a host may pass no allocator at all). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "rf_instance.h"

static const char *const CATEGORIES[] = {"logStatusWarning", "logStatusDiscard", "logStatusError",
                                         "logStatusFatal", "logAll"};
static const char *const PHASE_NAMES[] = {"instantiated", "initialization", "stepping", "terminated"};

void rf_log(rf_instance *c, fmi2Status status, const char *category, const char *message) {
    if (c == NULL || c->logger == NULL) return;
    if (status == fmi2OK && !c->logging) return;  /* errors are always reported */
    /* the logger formats printf-style: pass '%' through as "%%" */
    char text[2 * RF_MESSAGE_LEN + 64];
    size_t k = 0;
    for (const char *p = message; *p && k + 2 < sizeof text; ++p) {
        if (*p == '%') text[k++] = '%';
        text[k++] = *p;
    }
    text[k] = '\0';
    c->logger(c->environment, c->name, status, category, text);
}

void rf_logf(rf_instance *c, fmi2Status status, const char *category, const char *format, ...) {
    char message[2 * RF_MESSAGE_LEN];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    rf_log(c, status, category, message);
}

static fmi2Status error(rf_instance *c, const char *format, ...) {
    char message[2 * RF_MESSAGE_LEN];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    rf_log(c, fmi2Error, "logStatusError", message);
    return fmi2Error;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    if (nCategories > 0 && categories == NULL) return error(c, "fmi2SetDebugLogging: %lu categories but no list", (unsigned long)nCategories);
    for (size_t k = 0; k < nCategories; ++k) {
        int known = 0;
        for (size_t j = 0; j < sizeof CATEGORIES / sizeof *CATEGORIES; ++j)
            known |= categories[k] != NULL && strcmp(categories[k], CATEGORIES[j]) == 0;
        if (!known) return error(c, "fmi2SetDebugLogging: unknown log category '%s'", categories[k] ? categories[k] : "(null)");
    }
    c->logging = loggingOn ? 1 : 0;
    return fmi2OK;
}

static void free_instance(rf_instance *c) {
    if (c == NULL) return;
    rf_engine_free(c->engine);
    free(c->values);
    free(c->active_vr);
    free(c->entry_vr);
    free(c->active_scratch);
    free(c->entry_scratch);
    free(c->name);
    free(c);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    const rf_model *md = &rf_model_data;
    rf_instance probe;  /* for messages before the instance exists */
    memset(&probe, 0, sizeof probe);
    probe.logger = functions != NULL ? functions->logger : NULL;
    probe.environment = functions != NULL ? functions->componentEnvironment : NULL;
    probe.name = (char *)(instanceName != NULL ? instanceName : "");
    if (fmuType != fmi2CoSimulation) {
        error(&probe, "fmi2Instantiate: %s is a co-simulation FMU (fmuType = fmi2CoSimulation), got fmuType %d",
              md->model_identifier, (int)fmuType);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, md->guid) != 0) {
        error(&probe, "fmi2Instantiate: GUID %s does not match this FMU's %s (modelDescription.xml of another build?)",
              fmuGUID != NULL ? fmuGUID : "(null)", md->guid);
        return NULL;
    }
    rf_instance *c = calloc(1, sizeof *c);
    size_t n = (size_t)md->n_robots;
    if (c != NULL) {
        c->logger = probe.logger;
        c->environment = probe.environment;
        c->logging = loggingOn ? 1 : 0;
        c->name = malloc(strlen(probe.name) + 1);
        c->values = calloc((size_t)md->n_variables, sizeof(double));
        c->active_vr = calloc(n, sizeof(int));
        c->entry_vr = calloc(2 * n, sizeof(int));
        c->active_scratch = calloc(n, 1);
        c->entry_scratch = calloc(2 * n, sizeof(double));
        c->engine = rf_engine_new(md->n_robots);
    }
    if (c == NULL || !c->name || !c->values || !c->active_vr || !c->entry_vr || !c->active_scratch ||
        !c->entry_scratch || !c->engine) {
        error(&probe, "fmi2Instantiate: out of memory for %d robots", md->n_robots);
        free_instance(c);
        return NULL;
    }
    strcpy(c->name, probe.name);
    if (rf_find_input_references(c) != 0) {
        error(&probe, "fmi2Instantiate: the variable table lacks robot or reference inputs");
        free_instance(c);
        return NULL;
    }
    rf_reset_values(c);
    c->phase = RF_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component component) { free_instance(component); }

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    rf_instance *c = component;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (c == NULL) return fmi2Error;
    if (c->phase != RF_INSTANTIATED)
        return error(c, "fmi2SetupExperiment called in state '%s'", PHASE_NAMES[c->phase]);
    if (!isfinite(startTime)) return error(c, "fmi2SetupExperiment: start time must be finite, got %g", startTime);
    c->start_time = startTime;
    c->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    if (c->phase != RF_INSTANTIATED)
        return error(c, "fmi2EnterInitializationMode called in state '%s'", PHASE_NAMES[c->phase]);
    c->phase = RF_INITIALIZATION;
    c->dirty = 1;
    return fmi2OK;
}

/* Before initialisation ends, the outputs follow the parameters and inputs as set so far. */
static fmi2Status refresh_start(rf_instance *c) {
    char err[RF_MESSAGE_LEN];
    if (c->phase > RF_INITIALIZATION || !c->dirty) return fmi2OK;
    if (rf_start_from_values(c, err, sizeof err) != 0) {
        c->started = 0;
        return error(c, "invalid parameters: %s", err);
    }
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    if (c->phase != RF_INITIALIZATION)
        return error(c, "fmi2ExitInitializationMode called in state '%s'", PHASE_NAMES[c->phase]);
    c->dirty = 1;
    if (refresh_start(c) != fmi2OK) return fmi2Error;
    c->phase = RF_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    if (c->phase != RF_STEPPING) /* FMI 2.0 co-simulation: only an initialised slave terminates */
        return error(c, "fmi2Terminate called in state '%s' (only after initialisation)", PHASE_NAMES[c->phase]);
    c->phase = RF_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    rf_reset_values(c);
    c->phase = RF_INSTANTIATED;
    c->start_time = 0.0;
    c->started = 0;
    c->failed = 0;
    c->failed_message[0] = '\0';
    return fmi2OK;
}

/* ---------------------------------------------------------------- value access */

static fmi2Status check_reference(rf_instance *c, fmi2ValueReference vr, int type, const char *call) {
    static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean"};
    const rf_model *md = &rf_model_data;
    if (vr >= (fmi2ValueReference)md->n_variables)
        return error(c, "%s: unknown value reference %u", call, (unsigned)vr);
    if (md->variables[vr].type != type)
        return error(c, "%s: %s (vr %u) is a %s, not a %s", call, md->names[vr], (unsigned)vr,
                     TYPE_NAMES[md->variables[vr].type], TYPE_NAMES[type]);
    return fmi2OK;
}

static fmi2Status get_values(rf_instance *c, const fmi2ValueReference vr[], size_t nvr, int type,
                             double *out, const char *call) {
    const rf_model *md = &rf_model_data;
    if (c == NULL) return fmi2Error;
    if (nvr > 0 && (vr == NULL || out == NULL)) return error(c, "%s: no value references or no value array", call);
    for (size_t k = 0; k < nvr; ++k) {
        if (check_reference(c, vr[k], type, call) != fmi2OK) return fmi2Error;
        if (md->variables[vr[k]].causality == RF_OUTPUT) {
            if (refresh_start(c) != fmi2OK) return fmi2Error;
            if (!c->started) return error(c, "%s: %s has no value before fmi2EnterInitializationMode", call, md->names[vr[k]]);
            out[k] = rf_output_value(c, (int)vr[k]);
        } else {
            out[k] = c->values[vr[k]];
        }
    }
    return fmi2OK;
}

static fmi2Status set_values(rf_instance *c, const fmi2ValueReference vr[], size_t nvr, int type,
                             const double *in, const char *call) {
    const rf_model *md = &rf_model_data;
    if (c == NULL) return fmi2Error;
    if (nvr > 0 && (vr == NULL || in == NULL)) return error(c, "%s: no value references or values", call);
    if (c->phase == RF_TERMINATED) /* FMI 2.0: after fmi2Terminate only gets, states and reset */
        return error(c, "%s: no variable can be set after fmi2Terminate", call);
    for (size_t k = 0; k < nvr; ++k) {
        if (check_reference(c, vr[k], type, call) != fmi2OK) return fmi2Error;
        const rf_variable *v = &md->variables[vr[k]];
        if (v->causality == RF_OUTPUT) return error(c, "%s: %s is an output and cannot be set", call, md->names[vr[k]]);
        if (v->causality == RF_PARAMETER && c->phase >= RF_STEPPING && v->variability != RF_TUNABLE)
            return error(c, "%s: %s is a fixed parameter and cannot be set after initialisation", call, md->names[vr[k]]);
    }
    for (size_t k = 0; k < nvr; ++k) {
        if (c->values[vr[k]] == in[k] && !isnan(in[k])) continue;
        c->values[vr[k]] = in[k];
        if (md->variables[vr[k]].causality == RF_PARAMETER || c->phase <= RF_INITIALIZATION) c->dirty = 1;
    }
    return fmi2OK;
}

#define CHUNK 256

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return get_values(c, vr, nvr, RF_REAL, value, "fmi2GetReal");
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return set_values(c, vr, nvr, RF_REAL, value, "fmi2SetReal");
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    double buffer[CHUNK];
    if (nvr > 0 && value == NULL) return error(c, "fmi2GetInteger: no value array");
    for (size_t done = 0; done < nvr; done += CHUNK) {
        size_t count = nvr - done < CHUNK ? nvr - done : CHUNK;
        if (get_values(c, vr + done, count, RF_INTEGER, buffer, "fmi2GetInteger") != fmi2OK) return fmi2Error;
        for (size_t k = 0; k < count; ++k) value[done + k] = (fmi2Integer)buffer[k];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    double buffer[CHUNK];
    if (nvr > 0 && value == NULL) return error(c, "fmi2SetInteger: no value array");
    for (size_t done = 0; done < nvr; done += CHUNK) {
        size_t count = nvr - done < CHUNK ? nvr - done : CHUNK;
        for (size_t k = 0; k < count; ++k) buffer[k] = (double)value[done + k];
        if (set_values(c, vr + done, count, RF_INTEGER, buffer, "fmi2SetInteger") != fmi2OK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    double buffer[CHUNK];
    if (nvr > 0 && value == NULL) return error(c, "fmi2GetBoolean: no value array");
    for (size_t done = 0; done < nvr; done += CHUNK) {
        size_t count = nvr - done < CHUNK ? nvr - done : CHUNK;
        if (get_values(c, vr + done, count, RF_BOOLEAN, buffer, "fmi2GetBoolean") != fmi2OK) return fmi2Error;
        for (size_t k = 0; k < count; ++k) value[done + k] = buffer[k] != 0.0 ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    double buffer[CHUNK];
    if (nvr > 0 && value == NULL) return error(c, "fmi2SetBoolean: no value array");
    for (size_t done = 0; done < nvr; done += CHUNK) {
        size_t count = nvr - done < CHUNK ? nvr - done : CHUNK;
        for (size_t k = 0; k < count; ++k) buffer[k] = value[done + k] ? 1.0 : 0.0;
        if (set_values(c, vr + done, count, RF_BOOLEAN, buffer, "fmi2SetBoolean") != fmi2OK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)value;
    if (nvr == 0) return fmi2OK;
    return error(c, "fmi2GetString: this FMU has no String variables (vr %u)", vr ? (unsigned)vr[0] : 0u);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)value;
    if (nvr == 0) return fmi2OK;
    return error(c, "fmi2SetString: this FMU has no String variables (vr %u)", vr ? (unsigned)vr[0] : 0u);
}

/* ---------------------------------------------------------------- stepping */

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    rf_instance *c = component;
    char err[RF_MESSAGE_LEN];
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) return fmi2Error;
    if (c->phase != RF_STEPPING)
        return error(c, "fmi2DoStep called in state '%s' (initialise the FMU first)", PHASE_NAMES[c->phase]);
    if (c->failed) return error(c, "the simulation already failed: %s", c->failed_message);
    if (!(communicationStepSize > 0))
        return error(c, "communication step size must be positive, got %.17g", communicationStepSize);
    if (!isfinite(currentCommunicationPoint))
        return error(c, "communication point must be finite, got %.17g", currentCommunicationPoint);
    if (c->dirty && rf_configure_from_values(c, err, sizeof err) != 0)  /* a tunable parameter changed */
        return error(c, "invalid parameters: %s", err);
    if (rf_apply_inputs_from_values(c, currentCommunicationPoint, err, sizeof err) != 0) return error(c, "%s", err);
    int status = rf_engine_advance(c->engine, currentCommunicationPoint, communicationStepSize, err,
                                   sizeof err, &c->last_good_time);
    c->stale = 1;
    if (status == RF_ERROR) return error(c, "%s", err);
    if (status == RF_DIVERGED) {
        c->failed = 1;
        c->engine->time = c->last_good_time;  /* the outputs hold this state */
        strncpy(c->failed_message, err, sizeof c->failed_message - 1);
        c->failed_message[sizeof c->failed_message - 1] = '\0';
        rf_log(c, fmi2Discard, "logStatusDiscard", err);
        return fmi2Discard;
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return error(c, "fmi2CancelStep: fmi2DoStep never returns fmi2Pending here");
}

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    if (s != fmi2DoStepStatus || value == NULL) return error(c, "fmi2GetStatus: only fmi2DoStepStatus is available");
    *value = c->failed ? fmi2Discard : fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    if (s != fmi2LastSuccessfulTime || value == NULL)
        return error(c, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is available");
    *value = c->last_good_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return error(c, "fmi2GetIntegerStatus: no integer status is defined");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean *value) {
    rf_instance *c = component;
    if (c == NULL) return fmi2Error;
    if (s != fmi2Terminated || value == NULL) return error(c, "fmi2GetBooleanStatus: only fmi2Terminated is available");
    *value = c->failed ? fmi2True : fmi2False;  /* a diverged run cannot go on */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return error(c, "fmi2GetStringStatus: no string status is defined");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return error(c, "fmi2SetRealInputDerivatives: canInterpolateInputs is false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return error(c, "fmi2GetRealOutputDerivatives: maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return error(c, "fmi2GetDirectionalDerivative: providesDirectionalDerivative is false");
}

/* ---------------------------------------------------------------- FMU states
 * An FMU state is kept in its serialised form (rf_state.c), so that every state a host holds,
 * in memory or from a file, goes through the same checked reader. */

typedef struct {
    size_t size;
    unsigned char *bytes;
} rf_saved_state;

fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    rf_instance *c = component;
    if (c == NULL || FMUstate == NULL) return fmi2Error;
    size_t size = rf_state_size(c);
    rf_saved_state *saved = *FMUstate;
    if (saved == NULL) saved = calloc(1, sizeof *saved);
    unsigned char *bytes = saved != NULL ? realloc(saved->bytes, size) : NULL;
    if (bytes == NULL) {
        if (*FMUstate == NULL) free(saved);
        return error(c, "fmi2GetFMUstate: out of memory (%lu bytes)", (unsigned long)size);
    }
    saved->bytes = bytes;
    saved->size = size;
    rf_state_write(c, bytes);
    *FMUstate = saved;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate) {
    rf_instance *c = component;
    char err[RF_MESSAGE_LEN];
    if (c == NULL) return fmi2Error;
    rf_saved_state *saved = FMUstate;
    if (saved == NULL) return error(c, "fmi2SetFMUstate: no state");
    if (rf_state_read(c, saved->bytes, saved->size, err, sizeof err) != 0)
        return error(c, "fmi2SetFMUstate: %s", err);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    (void)component;
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    rf_saved_state *saved = *FMUstate;
    free(saved->bytes);
    free(saved);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    rf_saved_state *saved = FMUstate;
    if (saved == NULL || size == NULL) return error(c, "fmi2SerializedFMUstateSize: no state");
    *size = saved->size;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    rf_saved_state *saved = FMUstate;
    if (saved == NULL || serializedState == NULL) return error(c, "fmi2SerializeFMUstate: no state");
    if (size < saved->size)
        return error(c, "fmi2SerializeFMUstate: buffer of %lu bytes, the state needs %lu", (unsigned long)size, (unsigned long)saved->size);
    memcpy(serializedState, saved->bytes, saved->size);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    rf_instance *c = component;
    char err[RF_MESSAGE_LEN];
    if (c == NULL || FMUstate == NULL) return fmi2Error;
    if (serializedState == NULL && size > 0) return error(c, "fmi2DeSerializeFMUstate: no bytes");
    /* check everything before accepting: a probe instance reads the blob */
    if (rf_state_read(NULL, (const unsigned char *)serializedState, size, err, sizeof err) != 0)
        return error(c, "fmi2DeSerializeFMUstate: %s", err);
    rf_saved_state *saved = *FMUstate != NULL ? *FMUstate : calloc(1, sizeof *saved);
    unsigned char *bytes = saved != NULL ? realloc(saved->bytes, size) : NULL;
    if (bytes == NULL) {
        if (*FMUstate == NULL) free(saved);
        return error(c, "fmi2DeSerializeFMUstate: out of memory (%lu bytes)", (unsigned long)size);
    }
    memcpy(bytes, serializedState, size);
    saved->bytes = bytes;
    saved->size = size;
    *FMUstate = saved;
    return fmi2OK;
}
