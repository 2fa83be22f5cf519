/*
 * FMI 2.0 co-simulation entry points that drive a pythonfmu ``Fmi2Slave`` object.
 *
 * A drop-in replacement for pythonfmu 0.7's C++ wrapper (same protocol towards the Python
 * slave) that loads in any FMI host:
 *
 *  - It links no libpython. Every Python C API function is looked up at run time with
 *    dlsym into the table ``py`` (python_runtime.h), and no header macro that touches Python data
 *    (Py_None, Py_DECREF's inline code, type checks) is used: Py_DecRef etc. instead.
 *    ``-Wl,-z,defs`` at build time makes any slip a link error.
 *  - If the host already runs Python (fmpy), that interpreter is used. Otherwise libpython
 *    is dlopen-ed RTLD_NOW | RTLD_GLOBAL (numpy's extension modules resolve PyFloat_Type etc.
 *    from the global scope, which a host loading us RTLD_LOCAL would not provide) and
 *    initialised from resources/python_env.json, overridable with REGIONFORM_LIBPYTHON,
 *    REGIONFORM_PYTHONHOME, REGIONFORM_PYTHONPATH.
 *  - The interpreter is never finalised, see ensure_python().
 *  - Every entry point takes the GIL with PyGILState_Ensure, so any host thread may call.
 *
 * The Python side of the protocol (paths, class lookup, log queue, exception text) is in
 * bootstrap.py (embedded by build_native.py); python_runtime.c finds and starts Python,
 * fmi2_calls.c holds the value, state and stepping functions.
 */
#include "component.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------------------------ */
/* Logging                                                                              */

void emit(const fmi2CallbackFunctions *callbacks, const char *instance_name,
                 fmi2Status status, const char *category, const char *text) {
    if (callbacks == NULL || callbacks->logger == NULL) {
        fprintf(stderr, "[%s] %s: %s\n", instance_name ? instance_name : "?", category, text);
        return;
    }
    /* The logger's message is a printf format string (FMI 2.0 spec 2.1.5): escape '%'. */
    size_t length = strlen(text), percents = 0;
    for (const char *p = text; *p; ++p) percents += (*p == '%');
    char *escaped = malloc(length + percents + 1);
    if (escaped == NULL) return;
    char *out = escaped;
    for (const char *p = text; *p; ++p) {
        *out++ = *p;
        if (*p == '%') *out++ = '%';
    }
    *out = '\0';
    callbacks->logger(callbacks->componentEnvironment, instance_name ? instance_name : "",
                      status, category, escaped);
    free(escaped);
}

void log_text(Component *c, fmi2Status status, const char *category, const char *text) {
    emit(&c->callbacks, c->instance_name, status, category, text);
}

/* printf into a buffer of the exact size: no message is ever cut. */
char *format_text(const char *format, va_list args) {
    va_list again;
    va_copy(again, args);
    int length = vsnprintf(NULL, 0, format, again);
    va_end(again);
    char *text = length < 0 ? NULL : malloc((size_t)length + 1);
    if (text != NULL) vsnprintf(text, (size_t)length + 1, format, args);
    return text;
}

void log_format(Component *c, fmi2Status status, const char *category,
                       const char *format, ...) {
    va_list args;
    va_start(args, format);
    char *text = format_text(format, args);
    va_end(args);
    log_text(c, status, category, text ? text : format);
    free(text);
}

int debug_category_enabled(const Component *c, const char *category) {
    if (!c->logging_on) return 0;
    if (c->n_categories == 0) return 1;
    for (size_t i = 0; i < c->n_categories; ++i)
        if (strcmp(c->categories[i], category) == 0 || strcmp(c->categories[i], "logAll") == 0)
            return 1;
    return 0;
}

fmi2Status worst(fmi2Status a, fmi2Status b) { return a > b ? a : b; }

/* The host's allocateMemory, or calloc for a host that passes none (FMI 2.0.x, 2.1.5: with
   canNotUseMemoryManagementFunctions="true" both memory callbacks may be NULL). */
void *allocate_memory(const fmi2CallbackFunctions *callbacks, size_t count, size_t size) {
    return callbacks->allocateMemory ? callbacks->allocateMemory(count, size) : calloc(count, size);
}

char *copy_string(const fmi2CallbackFunctions *callbacks, const char *text) {
    size_t length = strlen(text) + 1;
    char *copy = allocate_memory(callbacks, length, 1);
    if (copy) memcpy(copy, text, length);
    return copy;
}

void release_memory(const fmi2CallbackFunctions *callbacks, void *pointer) {
    if (pointer == NULL) return;
    if (callbacks->freeMemory) callbacks->freeMemory(pointer);
    else free(pointer);
}


/* Forward the slave's queued log messages; fmi2Error if the queue cannot be read. */
fmi2Status drain_log_queue(Component *c) {
    if (c->log_queue == NULL) return fmi2OK;
    Py_ssize_t queued = PY(PySequence_Size)(c->log_queue);
    if (queued == 0) return fmi2OK; /* the common case: no Python call at all */
    PyObject *messages = call_method(bootstrap, "drain", tuple_of(1, new_ref(c->log_queue)));
    if (messages == NULL) {
        PyObject *line = NULL, *traceback = NULL;
        if (!take_exception(&line, &traceback)) return fmi2Fatal;
        log_format(c, fmi2Error, "logStatusError", "cannot read the slave's log queue: %s",
                   PY(PyUnicode_AsUTF8)(line));
        PY(Py_DecRef)(line);
        PY(Py_DecRef)(traceback);
        return fmi2Error;
    }
    Py_ssize_t count = PY(PySequence_Size)(messages);
    for (Py_ssize_t i = 0; i < count; ++i) {
        PyObject *entry = PY(PySequence_GetItem)(messages, i);
        PyObject *status = entry ? PY(PySequence_GetItem)(entry, 0) : NULL;
        PyObject *category = entry ? PY(PySequence_GetItem)(entry, 1) : NULL;
        PyObject *text = entry ? PY(PySequence_GetItem)(entry, 2) : NULL;
        PyObject *debug = entry ? PY(PySequence_GetItem)(entry, 3) : NULL;
        if (status && category && text && debug) {
            long level = PY(PyLong_AsLong)(status);
            const char *category_text = PY(PyUnicode_AsUTF8)(category);
            const char *message = PY(PyUnicode_AsUTF8)(text);
            /* fmi2OK messages are information: forwarded only when debug logging is on */
            int is_debug = PY(PyObject_IsTrue)(debug) == 1 || level == fmi2OK;
            if (category_text && message && (!is_debug || debug_category_enabled(c, category_text)))
                log_text(c, (fmi2Status)level, category_text, message);
        }
        PY(PyErr_Clear)(); /* a malformed entry is dropped, not fatal */
        PY(Py_DecRef)(debug);
        PY(Py_DecRef)(text);
        PY(Py_DecRef)(category);
        PY(Py_DecRef)(status);
        PY(Py_DecRef)(entry);
    }
    PY(Py_DecRef)(messages);
    return fmi2OK;
}

/*
 * The slave raised: log "what raised Type: message" (and the traceback under logAll when
 * debug logging is on) and return fmi2Error. fmi2Fatal only when even formatting the
 * exception fails, i.e. the interpreter itself is broken.
 */
fmi2Status python_failure(Component *c, const char *what) {
    PyObject *line = NULL, *traceback = NULL;
    if (!take_exception(&line, &traceback)) {
        log_format(c, fmi2Fatal, "logStatusFatal",
                   "%s failed and the Python interpreter cannot describe why", what);
        return fmi2Fatal;
    }
    fmi2Status drained = drain_log_queue(c); /* the slave's own messages came first */
    log_format(c, fmi2Error, "logStatusError", "%s raised %s", what, PY(PyUnicode_AsUTF8)(line));
    if (debug_category_enabled(c, "logAll")) {
        const char *text = PY(PyUnicode_AsUTF8)(traceback);
        if (text) log_text(c, fmi2Error, "logAll", text);
        PY(PyErr_Clear)();
    }
    PY(Py_DecRef)(line);
    PY(Py_DecRef)(traceback);
    return worst(fmi2Error, drained);
}

/* Finish a call whose Python result is ignored. */
fmi2Status finish_call(Component *c, PyObject *result, const char *what) {
    if (result == NULL) return python_failure(c, what);
    PY(Py_DecRef)(result);
    return drain_log_queue(c);
}

/* ------------------------------------------------------------------------------------ */
/* Instance life cycle                                                                  */

/* "file:///a%20b/resources" -> "/a b/resources" (also file:/ and file://localhost/). */
static char *resource_path(const fmi2CallbackFunctions *callbacks, const char *uri) {
    const char *path = uri;
    if (strncmp(path, "file://localhost/", 17) == 0) path += 16;
    else if (strncmp(path, "file:///", 8) == 0) path += 7;
    else if (strncmp(path, "file:/", 6) == 0) path += 5;
    char *decoded = copy_string(callbacks, path);
    if (decoded == NULL) return NULL;
    char *out = decoded;
    for (const char *p = path; *p; ++p) {
        unsigned int byte;
        if (p[0] == '%' && p[1] && p[2] && sscanf(p + 1, "%2x", &byte) == 1) {
            *out++ = (char)byte;
            p += 2;
        } else {
            *out++ = *p;
        }
    }
    *out = '\0';
    while (out > decoded + 1 && out[-1] == '/') *--out = '\0';
    return decoded;
}

/* (Re)create the slave object; caller holds the GIL. */
static fmi2Status create_slave(Component *c) {
    PY(Py_DecRef)(c->slave);
    PY(Py_DecRef)(c->log_queue);
    c->slave = c->log_queue = NULL;
    forget_outputs(c);
    PyObject *pair = call_method(
        bootstrap, "instantiate",
        tuple_of(4, new_ref(c->slave_class), PY(PyUnicode_FromString)(c->instance_name),
                 PY(PyUnicode_FromString)(c->resources), PY(PyBool_FromLong)(c->visible)));
    if (pair == NULL) return python_failure(c, "creating the slave");
    c->slave = PY(PySequence_GetItem)(pair, 0);
    c->log_queue = PY(PySequence_GetItem)(pair, 1);
    PY(Py_DecRef)(pair);
    fmi2Status status = drain_log_queue(c);
    return worst(status, load_output_references(c));
}

static void release_python_objects(Component *c) {
    forget_outputs(c);
    PY(Py_DecRef)(c->string_buffer);
    PY(Py_DecRef)(c->log_queue);
    PY(Py_DecRef)(c->slave);
    PY(Py_DecRef)(c->slave_class);
    c->string_buffer = c->log_queue = c->slave = c->slave_class = NULL;
}

static void release_component(Component *c) {
    fmi2CallbackFunctions callbacks = c->callbacks;
    for (size_t i = 0; i < c->n_categories; ++i) release_memory(&callbacks, c->categories[i]);
    release_memory(&callbacks, c->categories);
    release_memory(&callbacks, c->instance_name);
    release_memory(&callbacks, c->resources);
    release_memory(&callbacks, c);
}

/* Lines marked WARNING_PREFIX as logStatusWarning (always); the others as fmi2OK under logAll,
   only when debug logging is on. */
static void log_lines(Component *c, const char *text) {
    const size_t marker = strlen(WARNING_PREFIX);
    while (text && *text) {
        const char *end = strchr(text, '\n');
        size_t length = end ? (size_t)(end - text) : strlen(text);
        int warning = length >= marker && strncmp(text, WARNING_PREFIX, marker) == 0;
        if (warning || debug_category_enabled(c, "logAll")) {
            char *line = strndup(text + (warning ? marker : 0), length - (warning ? marker : 0));
            if (line) log_text(c, warning ? fmi2Warning : fmi2OK,
                               warning ? "logStatusWarning" : "logAll", line);
            free(line);
        }
        text = end ? end + 1 : NULL;
    }
}

/* What this instance runs on: libpython, home, site folders, where the packages came from,
   and every fallback taken (as warnings). Caller holds the GIL. */
static void log_environment(Component *c) {
    if (debug_category_enabled(c, "logAll"))
        log_format(c, fmi2OK, "logAll", "%s: how Python was started:\n%s", WRAPPER_NAME,
                   python_report_text());
    log_lines(c, python_warnings_text());
    PyObject *lines = call_method(bootstrap, "module_report",
                                  tuple_of(1, PY(PyUnicode_FromString)(c->resources)));
    Py_ssize_t count = lines ? PY(PySequence_Size)(lines) : 0;
    for (Py_ssize_t i = 0; i < count; ++i) {
        PyObject *item = PY(PySequence_GetItem)(lines, i);
        const char *text = item ? PY(PyUnicode_AsUTF8)(item) : NULL;
        if (text) log_lines(c, text);
        PY(Py_DecRef)(item);
    }
    PY(Py_DecRef)(lines);
    PY(PyErr_Clear)(); /* a report that cannot be made must not fail the instantiation */
}

/* fmuGUID must be this FMU's (FMI 2.0: the host passes the guid of the modelDescription.xml
   it read). Caller holds the GIL; logs why when it returns 0. */
static int guid_accepted(Component *c, fmi2String guid) {
    PyObject *verdict = call_method(bootstrap, "check_guid",
                                    tuple_of(2, PY(PyUnicode_FromString)(c->resources),
                                             PY(PyUnicode_FromString)(guid ? guid : "")));
    if (verdict == NULL) {
        python_failure(c, "fmi2Instantiate: checking the GUID");
        return 0;
    }
    int accepted = 1;
    if (verdict != py.none) {
        const char *text = PY(PyUnicode_AsUTF8)(verdict);
        accepted = text && strncmp(text, WARNING_PREFIX, strlen(WARNING_PREFIX)) == 0;
        if (accepted) log_lines(c, text);
        else log_format(c, fmi2Error, "logStatusError", "fmi2Instantiate: %s",
                        text ? text : "the GUID check failed");
    }
    PY(Py_DecRef)(verdict);
    PY(PyErr_Clear)();
    return accepted;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    const char *name = instanceName ? instanceName : "";
    static const fmi2CallbackFunctions no_callbacks; /* logger and memory functions all NULL */
    if (functions == NULL) functions = &no_callbacks;
    if ((functions->allocateMemory == NULL) != (functions->freeMemory == NULL)) {
        emit(functions, name, fmi2Error, "logStatusError",
             "fmi2Instantiate: the host passed only one of allocateMemory and freeMemory; pass "
             "both, or neither (the FMU then uses calloc and free)");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        emit(functions, name, fmi2Error, "logStatusError",
             "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    if (fmuResourceLocation == NULL) {
        emit(functions, name, fmi2Error, "logStatusError",
             "fmi2Instantiate: fmuResourceLocation is NULL, the Python slave lives in resources/");
        return NULL;
    }
    Component *c = allocate_memory(functions, 1, sizeof *c);
    if (c == NULL) return NULL;
    c->callbacks = *functions;
    c->instance_name = copy_string(functions, name);
    c->resources = resource_path(functions, fmuResourceLocation);
    c->visible = visible;
    c->logging_on = loggingOn;
    if (c->instance_name == NULL || c->resources == NULL) {
        release_component(c);
        return NULL;
    }
    if (!ensure_python(c->resources)) {
        log_format(c, fmi2Error, "logStatusError",
                   "fmi2Instantiate: %s cannot start Python. What it tried:\n%s"
                   "To point the FMU at a Python %s environment set REGIONFORM_LIBPYTHON, "
                   "REGIONFORM_PYTHONHOME and REGIONFORM_PYTHONPATH.",
                   WRAPPER_NAME, python_report_text(), BUILT_FOR_VERSION);
        release_component(c);
        return NULL;
    }
    PyGILState_STATE gil = PY(PyGILState_Ensure)();
    if (!guid_accepted(c, fmuGUID)) {
        PY(PyGILState_Release)(gil);
        release_component(c);
        return NULL;
    }
    PyObject *resources = PY(PyUnicode_FromString)(c->resources);
    PyObject *added = call_method(bootstrap, "add_resources", tuple_of(1, resources));
    PY(Py_DecRef)(added);
    c->slave_class = added ? call_method(bootstrap, "find_slave_class",
                                         tuple_of(1, PY(PyUnicode_FromString)(c->resources)))
                           : NULL;
    fmi2Status status = c->slave_class ? create_slave(c) : fmi2Error;
    if (c->slave_class == NULL || c->slave == NULL) {
        PyObject *line = NULL, *traceback = NULL;
        int described = c->slave_class == NULL && take_exception(&line, &traceback);
        log_format(c, fmi2Error, "logStatusError",
                   "fmi2Instantiate: %s could not create the Python slave from %s%s%s\n"
                   "Python environment:\n%s",
                   WRAPPER_NAME, c->resources, described ? ": " : "",
                   described ? PY(PyUnicode_AsUTF8)(line) : "", python_report_text());
        if (described && debug_category_enabled(c, "logAll"))
            log_text(c, fmi2Error, "logAll", PY(PyUnicode_AsUTF8)(traceback));
        PY(Py_DecRef)(line);
        PY(Py_DecRef)(traceback);
        PY(PyErr_Clear)();
        release_python_objects(c);
        PY(PyGILState_Release)(gil);
        release_component(c);
        return NULL;
    }
    log_environment(c);
    PY(PyGILState_Release)(gil);
    (void)status;
    return c;
}

void fmi2FreeInstance(fmi2Component component) {
    Component *c = component;
    if (c == NULL) return;
    PyGILState_STATE gil = PY(PyGILState_Ensure)();
    release_python_objects(c);
    PyObject *flushed = call_method(bootstrap, "flush_standard_streams", tuple_of(0));
    PY(Py_DecRef)(flushed);
    PY(PyErr_Clear)();
    PY(PyGILState_Release)(gil);
    release_component(c);
}

/* The component if it can run Python code, else NULL after logging why. */
Component *usable(fmi2Component component, const char *function) {
    Component *c = component;
    if (c == NULL) return NULL;
    if (c->slave == NULL) {
        log_format(c, fmi2Error, "logStatusError",
                   "%s: no slave object (its creation or fmi2Reset failed)", function);
        return NULL;
    }
    return c;
}


/* ------------------------------------------------------------------------------------ */
/* Common functions                                                                     */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[]) {
    Component *c = component;
    if (c == NULL) return fmi2Error;
    for (size_t i = 0; i < c->n_categories; ++i) release_memory(&c->callbacks, c->categories[i]);
    release_memory(&c->callbacks, c->categories);
    c->categories = NULL;
    c->n_categories = 0;
    c->logging_on = loggingOn;
    if (nCategories == 0 || categories == NULL) return fmi2OK;
    c->categories = allocate_memory(&c->callbacks, nCategories, sizeof(char *));
    if (c->categories == NULL) return fmi2Error;
    for (size_t i = 0; i < nCategories; ++i)
        if (categories[i] && (c->categories[c->n_categories] = copy_string(&c->callbacks, categories[i])))
            ++c->n_categories;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ENTER("fmi2SetupExperiment")
    /* pythonfmu 0.7: setup_experiment(start_time, stop_time | None, tolerance | None) */
    PyObject *result = call_method(
        c->slave, "setup_experiment",
        tuple_of(3, PY(PyFloat_FromDouble)(startTime),
                 stopTimeDefined ? PY(PyFloat_FromDouble)(stopTime) : new_ref(py.none),
                 toleranceDefined ? PY(PyFloat_FromDouble)(tolerance) : new_ref(py.none)));
    status = finish_call(c, result, "setup_experiment");
    c->last_successful_time = startTime;
    LEAVE()
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component) {
    ENTER("fmi2EnterInitializationMode")
    status = finish_call(c, call_method(c->slave, "enter_initialization_mode", tuple_of(0)),
                         "enter_initialization_mode");
    LEAVE()
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    ENTER("fmi2ExitInitializationMode")
    status = finish_call(c, call_method(c->slave, "exit_initialization_mode", tuple_of(0)),
                         "exit_initialization_mode");
    LEAVE()
}

fmi2Status fmi2Terminate(fmi2Component component) {
    ENTER("fmi2Terminate")
    status = finish_call(c, call_method(c->slave, "terminate", tuple_of(0)), "terminate");
    LEAVE()
}

fmi2Status fmi2Reset(fmi2Component component) {
    Component *c = component;
    if (c == NULL || c->slave_class == NULL) return fmi2Error;
    PyGILState_STATE gil = PY(PyGILState_Ensure)();
    /* pythonfmu semantics: a reset is a fresh instance of the slave class. */
    fmi2Status status = create_slave(c);
    if (c->slave == NULL) status = worst(status, fmi2Error);
    c->last_successful_time = 0.0;
    c->slave_wants_to_stop = fmi2False;
    PY(PyGILState_Release)(gil);
    return status;
}
