/*
 * FMI 2.0 value access, FMU state and co-simulation stepping, forwarded to the Python
 * slave (get_real/set_real..., _get_fmu_state..., do_step). See fmi2_wrapper.c.
 */
#include "component.h"

#include <stdint.h>
#include <string.h>

static PyObject *value_reference_list(const fmi2ValueReference vr[], size_t nvr) {
    PyObject *list = PY(PyList_New)((Py_ssize_t)nvr);
    for (size_t i = 0; list != NULL && i < nvr; ++i) {
        PyObject *item = PY(PyLong_FromUnsignedLong)(vr[i]);
        if (item == NULL || PY(PyList_SetItem)(list, (Py_ssize_t)i, item) != 0) {
            PY(Py_DecRef)(list);
            return NULL;
        }
    }
    return list;
}


/* ------------------------------------------------------------------------------------ */
/* Getting and setting values                                                           */

/* slave.get_<kind>(vrs) as a sequence of exactly nvr items, or NULL with status set. */
static PyObject *get_values(Component *c, const char *method, const fmi2ValueReference vr[],
                            size_t nvr, fmi2Status *status) {
    PyObject *values = call_method(c->slave, method, tuple_of(1, value_reference_list(vr, nvr)));
    if (values == NULL) {
        *status = python_failure(c, method);
        return NULL;
    }
    Py_ssize_t count = PY(PySequence_Size)(values);
    if (count != (Py_ssize_t)nvr) {
        PY(Py_DecRef)(values);
        if (count < 0) {
            *status = python_failure(c, method);
        } else {
            log_format(c, fmi2Error, "logStatusError", "%s returned %zd values for %zu references",
                       method, count, nvr);
            *status = fmi2Error;
        }
        return NULL;
    }
    return values;
}

void forget_outputs(Component *c) {
    release_memory(&c->callbacks, c->output_references);
    release_memory(&c->callbacks, c->output_values);
    release_memory(&c->callbacks, c->output_slots);
    c->output_references = NULL;
    c->output_values = NULL;
    c->output_slots = NULL;
    c->n_outputs = c->n_slots = 0;
    c->outputs_valid = 0;
}

/* output_slots from output_references (sorted, unique): a read looks each reference up in
   O(1), so a host reading 40,000 outputs in one call pays no search per value. */
static int index_outputs(Component *c, size_t count) {
    c->n_slots = count > 0 ? (size_t)c->output_references[count - 1] + 1 : 0;
    c->output_slots = c->n_slots ? allocate_memory(&c->callbacks, c->n_slots, sizeof(long)) : NULL;
    if (c->n_slots && c->output_slots == NULL) return 0;
    for (size_t vr = 0; vr < c->n_slots; ++vr) c->output_slots[vr] = -1;
    for (size_t i = 0; i < count; ++i) c->output_slots[c->output_references[i]] = (long)i;
    return 1;
}

/* The slave's Real output value references (bootstrap.real_output_references: sorted, unique;
   none for a slave that does not list them) into c->output_references. Caller holds the GIL. */
fmi2Status load_output_references(Component *c) {
    PyObject *list = call_method(bootstrap, "real_output_references",
                                 tuple_of(1, new_ref(c->slave)));
    if (list == NULL) return python_failure(c, "listing the slave's Real outputs");
    Py_ssize_t count = PY(PySequence_Size)(list);
    fmi2Status status = count < 0 ? python_failure(c, "listing the slave's Real outputs") : fmi2OK;
    if (count > 0) {
        c->output_references = allocate_memory(&c->callbacks, (size_t)count, sizeof(fmi2ValueReference));
        c->output_values = allocate_memory(&c->callbacks, (size_t)count, sizeof(fmi2Real));
        if (c->output_references == NULL || c->output_values == NULL) {
            forget_outputs(c); /* no buffer: every read goes to the slave, still correct */
            count = 0;
        }
    }
    for (Py_ssize_t i = 0; i < count; ++i) {
        PyObject *item = PY(PySequence_GetItem)(list, i);
        long vr = item ? PY(PyLong_AsLong)(item) : -1;
        PY(Py_DecRef)(item);
        if (PY(PyErr_Occurred)() || vr < 0) {
            forget_outputs(c);
            PY(Py_DecRef)(list);
            return python_failure(c, "listing the slave's Real outputs");
        }
        c->output_references[i] = (fmi2ValueReference)vr;
    }
    if (count > 0 && !index_outputs(c, (size_t)count)) {
        forget_outputs(c); /* no buffer: every read goes to the slave, still correct */
        count = 0;
    }
    if (count > 0) c->n_outputs = (size_t)count;
    PY(Py_DecRef)(list);
    return status;
}

/* c->output_values from ONE bootstrap.real_output_bytes(slave) call: every buffered output
   as native doubles in output_references order, copied at once (no Python float per value).
   Needs the GIL. */
static fmi2Status fill_outputs(Component *c) {
    PyObject *data = call_method(bootstrap, "real_output_bytes", tuple_of(1, new_ref(c->slave)));
    if (data == NULL) return python_failure(c, "get_real (the buffered outputs)");
    char *bytes = NULL;
    Py_ssize_t length = -1;
    fmi2Status status = fmi2OK;
    if (PY(PyBytes_AsStringAndSize)(data, &bytes, &length) != 0) {
        status = python_failure(c, "get_real (the buffered outputs)");
    } else if ((size_t)length != c->n_outputs * sizeof(fmi2Real)) {
        log_format(c, fmi2Error, "logStatusError", "real_output_bytes returned %zd bytes for %zu outputs",
                   length, c->n_outputs);
        status = fmi2Error;
    } else {
        memcpy(c->output_values, bytes, (size_t)length);
        status = drain_log_queue(c);
    }
    PY(Py_DecRef)(data);
    return status;
}

/* slave.get_real(vrs) into value[]; needs the GIL. */
static fmi2Status python_get_real(Component *c, const fmi2ValueReference vr[], size_t nvr,
                                  fmi2Real value[]) {
    fmi2Status status = fmi2OK;
    PyObject *values = get_values(c, "get_real", vr, nvr, &status);
    for (size_t i = 0; values != NULL && i < nvr; ++i) {
        PyObject *item = PY(PySequence_GetItem)(values, (Py_ssize_t)i);
        value[i] = item ? PY(PyFloat_AsDouble)(item) : -1.0;
        PY(Py_DecRef)(item);
        if (value[i] == -1.0 && PY(PyErr_Occurred)()) {
            status = python_failure(c, "get_real (converting a value to float)");
            break;
        }
    }
    if (values != NULL) status = worst(status, drain_log_queue(c));
    PY(Py_DecRef)(values);
    return status;
}

static int all_outputs(const Component *c, const fmi2ValueReference vr[], size_t nvr) {
    for (size_t i = 0; i < nvr; ++i)
        if (vr[i] >= c->n_slots || c->output_slots[vr[i]] < 0) return 0;
    return 1;
}

/*
 * A host reading outputs one fmi2GetReal call at a time (the FMU Compliance Checker does)
 * would pay a Python call per value. So a request for outputs only is served from
 * c->output_values, filled by ONE Python call for all outputs the first time outputs are
 * read after an entry point that may have changed them (ENTER clears outputs_valid). A
 * buffered read takes no GIL: it touches no Python object, and FMI 2.0 forbids calling one
 * instance from two threads at once.
 */
fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    Component *c = usable(component, "fmi2GetReal");
    if (c == NULL) return fmi2Error;
    fmi2Status status = fmi2OK;
    if (nvr > 0 && all_outputs(c, vr, nvr)) {
        if (!c->outputs_valid) {
            PyGILState_STATE gil = PY(PyGILState_Ensure)();
            status = fill_outputs(c);
            c->outputs_valid = status <= fmi2Warning;
            PY(PyGILState_Release)(gil);
        }
        if (!c->outputs_valid) return status;
        for (size_t i = 0; i < nvr; ++i) value[i] = c->output_values[c->output_slots[vr[i]]];
        return status;
    }
    PyGILState_STATE gil = PY(PyGILState_Ensure)();
    status = python_get_real(c, vr, nvr, value);
    PY(PyGILState_Release)(gil);
    return status;
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    ENTER_READING("fmi2GetInteger")
    PyObject *values = get_values(c, "get_integer", vr, nvr, &status);
    for (size_t i = 0; values != NULL && i < nvr; ++i) {
        PyObject *item = PY(PySequence_GetItem)(values, (Py_ssize_t)i);
        long number = item ? PY(PyLong_AsLong)(item) : -1;
        PY(Py_DecRef)(item);
        if (number == -1 && PY(PyErr_Occurred)()) {
            status = python_failure(c, "get_integer (converting a value to int)");
            break;
        }
        if (number < INT32_MIN || number > INT32_MAX) {
            log_format(c, fmi2Error, "logStatusError",
                       "get_integer: %ld does not fit a 32-bit fmi2Integer", number);
            status = fmi2Error;
            break;
        }
        value[i] = (fmi2Integer)number;
    }
    if (values != NULL) status = worst(status, drain_log_queue(c));
    PY(Py_DecRef)(values);
    LEAVE()
}

fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    ENTER_READING("fmi2GetBoolean")
    PyObject *values = get_values(c, "get_boolean", vr, nvr, &status);
    for (size_t i = 0; values != NULL && i < nvr; ++i) {
        PyObject *item = PY(PySequence_GetItem)(values, (Py_ssize_t)i);
        int truth = item ? PY(PyObject_IsTrue)(item) : -1;
        PY(Py_DecRef)(item);
        if (truth < 0) {
            status = python_failure(c, "get_boolean (converting a value to bool)");
            break;
        }
        value[i] = truth ? fmi2True : fmi2False;
    }
    if (values != NULL) status = worst(status, drain_log_queue(c));
    PY(Py_DecRef)(values);
    LEAVE()
}

fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    ENTER_READING("fmi2GetString")
    PyObject *values = get_values(c, "get_string", vr, nvr, &status);
    /* Our own list holds the str objects whose UTF-8 buffers we hand out. */
    PyObject *keep = values ? PY(PyList_New)((Py_ssize_t)nvr) : NULL;
    for (size_t i = 0; keep != NULL && i < nvr; ++i) {
        PyObject *item = PY(PySequence_GetItem)(values, (Py_ssize_t)i);
        const char *text = item ? PY(PyUnicode_AsUTF8)(item) : NULL;
        if (item) PY(PyList_SetItem)(keep, (Py_ssize_t)i, item);
        if (text == NULL) {
            status = python_failure(c, "get_string (values must be str)");
            PY(Py_DecRef)(keep);
            keep = NULL;
            break;
        }
        value[i] = text;
    }
    if (keep != NULL) {
        PY(Py_DecRef)(c->string_buffer);
        c->string_buffer = keep;
        status = worst(status, drain_log_queue(c));
    } else if (values != NULL && status == fmi2OK) {
        status = python_failure(c, "get_string");
    }
    PY(Py_DecRef)(values);
    LEAVE()
}

typedef PyObject *(*make_value)(const void *values, size_t i);
static PyObject *make_real(const void *v, size_t i) {
    return PY(PyFloat_FromDouble)(((const fmi2Real *)v)[i]);
}
static PyObject *make_integer(const void *v, size_t i) {
    return PY(PyLong_FromLong)(((const fmi2Integer *)v)[i]);
}
static PyObject *make_boolean(const void *v, size_t i) {
    return PY(PyBool_FromLong)(((const fmi2Boolean *)v)[i]);
}
static PyObject *make_string(const void *v, size_t i) {
    const char *text = ((const fmi2String *)v)[i];
    return PY(PyUnicode_FromString)(text ? text : "");
}

static fmi2Status set_values(fmi2Component component, const char *function, const char *method,
                             const fmi2ValueReference vr[], size_t nvr, const void *values,
                             make_value make) {
    ENTER(function)
    PyObject *list = PY(PyList_New)((Py_ssize_t)nvr);
    for (size_t i = 0; list != NULL && i < nvr; ++i) {
        PyObject *item = make(values, i);
        if (item == NULL || PY(PyList_SetItem)(list, (Py_ssize_t)i, item) != 0) {
            PY(Py_DecRef)(list);
            list = NULL;
        }
    }
    PyObject *result = call_method(c->slave, method,
                                   tuple_of(2, value_reference_list(vr, nvr), list));
    status = finish_call(c, result, method);
    LEAVE()
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    return set_values(component, "fmi2SetReal", "set_real", vr, nvr, value, make_real);
}
fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    return set_values(component, "fmi2SetInteger", "set_integer", vr, nvr, value, make_integer);
}
fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    return set_values(component, "fmi2SetBoolean", "set_boolean", vr, nvr, value, make_boolean);
}
fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    return set_values(component, "fmi2SetString", "set_string", vr, nvr, value, make_string);
}

/* ------------------------------------------------------------------------------------ */
/* FMU state: the Python object returned by _get_fmu_state is the fmi2FMUstate          */

fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    if (FMUstate == NULL) return fmi2Error;
    ENTER_READING("fmi2GetFMUstate")
    PyObject *state = call_method(c->slave, "_get_fmu_state", tuple_of(0));
    if (state == NULL) {
        status = python_failure(c, "_get_fmu_state");
    } else {
        PY(Py_DecRef)((PyObject *)*FMUstate); /* FMI 2.0: a non-NULL state is overwritten */
        *FMUstate = state;
        status = drain_log_queue(c);
    }
    LEAVE()
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate) {
    if (FMUstate == NULL) return fmi2Error;
    ENTER("fmi2SetFMUstate")
    status = finish_call(c, call_method(c->slave, "_set_fmu_state",
                                        tuple_of(1, new_ref((PyObject *)FMUstate))),
                         "_set_fmu_state");
    LEAVE()
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    if (component == NULL || FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    PyGILState_STATE gil = PY(PyGILState_Ensure)();
    PY(Py_DecRef)((PyObject *)*FMUstate);
    *FMUstate = NULL;
    PY(PyGILState_Release)(gil);
    return fmi2OK;
}

/* SlaveClass._fmu_state_to_bytes(state) as (pointer, length) into *bytes (a new ref). */
static fmi2Status state_to_bytes(Component *c, fmi2FMUstate state, PyObject **bytes,
                                 char **data, Py_ssize_t *length) {
    *bytes = call_method(c->slave_class, "_fmu_state_to_bytes",
                         tuple_of(1, new_ref((PyObject *)state)));
    if (*bytes == NULL || PY(PyBytes_AsStringAndSize)(*bytes, data, length) != 0) {
        PY(Py_DecRef)(*bytes);
        *bytes = NULL;
        return python_failure(c, "_fmu_state_to_bytes");
    }
    return drain_log_queue(c);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate FMUstate,
                                      size_t *size) {
    if (FMUstate == NULL || size == NULL) return fmi2Error;
    ENTER_READING("fmi2SerializedFMUstateSize")
    PyObject *bytes;
    char *data;
    Py_ssize_t length;
    status = state_to_bytes(c, FMUstate, &bytes, &data, &length);
    if (bytes != NULL) *size = (size_t)length;
    PY(Py_DecRef)(bytes);
    LEAVE()
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    if (FMUstate == NULL || serializedState == NULL) return fmi2Error;
    ENTER_READING("fmi2SerializeFMUstate")
    PyObject *bytes;
    char *data;
    Py_ssize_t length;
    status = state_to_bytes(c, FMUstate, &bytes, &data, &length);
    if (bytes != NULL && (size_t)length != size) {
        log_format(c, fmi2Error, "logStatusError",
                   "fmi2SerializeFMUstate: state serialises to %zd bytes, buffer holds %zu "
                   "(_fmu_state_to_bytes must be deterministic)", length, size);
        status = fmi2Error;
    } else if (bytes != NULL) {
        memcpy(serializedState, data, size);
    }
    PY(Py_DecRef)(bytes);
    LEAVE()
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    if (FMUstate == NULL || (serializedState == NULL && size > 0)) return fmi2Error;
    ENTER("fmi2DeSerializeFMUstate")
    PyObject *state = call_method(
        c->slave_class, "_fmu_state_from_bytes",
        tuple_of(1, PY(PyBytes_FromStringAndSize)(serializedState, (Py_ssize_t)size)));
    if (state == NULL) {
        status = python_failure(c, "_fmu_state_from_bytes");
    } else {
        *FMUstate = state; /* a fresh state: the spec does not say *FMUstate may be freed */
        status = drain_log_queue(c);
    }
    LEAVE()
}

/* ------------------------------------------------------------------------------------ */
/* Co-simulation                                                                        */

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER("fmi2DoStep")
    PyObject *result = call_method(c->slave, "do_step",
                                   tuple_of(2, PY(PyFloat_FromDouble)(currentCommunicationPoint),
                                            PY(PyFloat_FromDouble)(communicationStepSize)));
    int carry_on = result ? PY(PyObject_IsTrue)(result) : -1;
    PY(Py_DecRef)(result);
    if (carry_on < 0) {
        status = python_failure(c, "do_step");
    } else {
        status = drain_log_queue(c);
        if (carry_on) {
            c->last_successful_time = currentCommunicationPoint + communicationStepSize;
        } else {
            c->slave_wants_to_stop = fmi2True; /* do_step returned False: the slave logs why */
            status = worst(status, fmi2Discard);
        }
    }
    LEAVE()
}

fmi2Status fmi2CancelStep(fmi2Component component) {
    if (component) log_text(component, fmi2Error, "logStatusError",
                            "fmi2CancelStep: doStep never runs asynchronously here");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value) {
    (void)component; (void)s; (void)value;
    return fmi2Discard; /* no asynchronous doStep, so no pending status to report */
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value) {
    Component *c = component;
    if (c == NULL || value == NULL) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = c->last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Integer *value) {
    (void)component; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Boolean *value) {
    Component *c = component;
    if (c == NULL || value == NULL) return fmi2Error;
    if (s != fmi2Terminated) return fmi2Discard;
    *value = c->slave_wants_to_stop;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind s,
                               fmi2String *value) {
    (void)component; (void)s; (void)value;
    return fmi2Discard;
}

static fmi2Status unsupported(fmi2Component component, const char *function) {
    if (component) log_format(component, fmi2Error, "logStatusError",
                              "%s is not supported by this FMU", function);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component component,
                                        const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
    (void)dvUnknown;
    return unsupported(component, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(component, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(component, "fmi2GetRealOutputDerivatives");
}
