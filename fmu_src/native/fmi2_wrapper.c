/*
 * FMI 2.0 co-simulation entry points that drive a pythonfmu ``Fmi2Slave`` object.
 *
 * A drop-in replacement for pythonfmu 0.7's C++ wrapper (same protocol towards the Python
 * slave) that loads in any FMI host:
 *
 *  - It links no libpython. Every Python C API function is looked up at run time with
 *    dlsym into the table ``py`` below, and no header macro that touches Python data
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
 * bootstrap.py, embedded here by build_native.py as BOOTSTRAP_SOURCE.
 */
#include <Python.h> /* types, prototypes and the PyConfig layout only: nothing is linked */

#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "bootstrap_source.h" /* generated: static const char BOOTSTRAP_SOURCE[] */

#define WRAPPER_NAME "regionform native FMI wrapper"
#define STRINGIFY_(x) #x
#define STRINGIFY(x) STRINGIFY_(x)
#define BUILT_FOR_VERSION STRINGIFY(PY_MAJOR_VERSION) "." STRINGIFY(PY_MINOR_VERSION)
#define DEFAULT_LIBPYTHON "libpython" BUILT_FOR_VERSION ".so.1.0"

/* ------------------------------------------------------------------------------------ */
/* Python C API resolved at run time                                                    */

#define PYTHON_API(X)                                                                    \
    X(Py_IsInitialized) X(Py_GetVersion) X(PyGILState_Ensure) X(PyGILState_Release)      \
    X(PyEval_SaveThread) X(PyErr_Occurred) X(PyErr_Fetch) X(PyErr_NormalizeException)    \
    X(PyErr_Clear) X(Py_IncRef) X(Py_DecRef) X(PyObject_GetAttrString) X(PyObject_Call)  \
    X(PyObject_IsTrue) X(PyTuple_New) X(PyTuple_SetItem) X(PyList_New) X(PyList_SetItem) \
    X(PySequence_Size) X(PySequence_GetItem) X(PyFloat_FromDouble) X(PyFloat_AsDouble)   \
    X(PyLong_FromLong) X(PyLong_FromUnsignedLong) X(PyLong_AsLong) X(PyBool_FromLong)    \
    X(PyUnicode_FromString) X(PyUnicode_AsUTF8) X(PyBytes_FromStringAndSize)             \
    X(PyBytes_AsStringAndSize) X(PyModule_New) X(PyModule_GetDict) X(PyDict_SetItemString)\
    X(PyEval_GetBuiltins) X(Py_CompileStringExFlags) X(PyEval_EvalCode)                   \
    X(PyPreConfig_InitIsolatedConfig) X(Py_PreInitialize) X(PyConfig_InitIsolatedConfig) \
    X(PyConfig_SetBytesString) X(Py_InitializeFromConfig) X(PyConfig_Clear)              \
    X(PyStatus_Exception)

#define DECLARE_FIELD(name) __typeof__(name) *p_##name;
static struct { PYTHON_API(DECLARE_FIELD) PyObject *none; } py;
/* Token pasting keeps header macros of the same name from expanding. */
#define PY(name) (py.p_##name)

enum python_state { PYTHON_UNTRIED = 0, PYTHON_READY = 1, PYTHON_FAILED = -1 };
static pthread_mutex_t python_lock = PTHREAD_MUTEX_INITIALIZER;
static enum python_state python_state = PYTHON_UNTRIED;
static char python_report[8192]; /* how Python was found; shown when something fails */
static PyObject *bootstrap;      /* module made from bootstrap.py, lives forever */

/* ------------------------------------------------------------------------------------ */
/* Component and logging                                                                */

typedef struct {
    fmi2CallbackFunctions callbacks; /* copied: the host's struct need not outlive the call */
    char *instance_name;
    char *resources;
    fmi2Boolean visible;
    fmi2Boolean logging_on;
    char **categories; /* enabled debug categories; none stored = all */
    size_t n_categories;
    PyObject *slave_class;
    PyObject *slave;
    PyObject *log_queue;
    PyObject *string_buffer; /* keeps fmi2GetString results alive until the next call */
    double last_successful_time;
    fmi2Boolean slave_wants_to_stop;
} Component;

static void report_append(const char *format, ...) {
    size_t used = strlen(python_report);
    if (used + 1 >= sizeof python_report) return;
    va_list args;
    va_start(args, format);
    vsnprintf(python_report + used, sizeof python_report - used, format, args);
    va_end(args);
}

static void emit(const fmi2CallbackFunctions *callbacks, const char *instance_name,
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

static void log_text(Component *c, fmi2Status status, const char *category, const char *text) {
    emit(&c->callbacks, c->instance_name, status, category, text);
}

static void log_format(Component *c, fmi2Status status, const char *category,
                       const char *format, ...) {
    char text[2048];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    log_text(c, status, category, text);
}

static int debug_category_enabled(const Component *c, const char *category) {
    if (!c->logging_on) return 0;
    if (c->n_categories == 0) return 1;
    for (size_t i = 0; i < c->n_categories; ++i)
        if (strcmp(c->categories[i], category) == 0 || strcmp(c->categories[i], "logAll") == 0)
            return 1;
    return 0;
}

static fmi2Status worst(fmi2Status a, fmi2Status b) { return a > b ? a : b; }

static char *copy_string(const fmi2CallbackFunctions *callbacks, const char *text) {
    size_t length = strlen(text) + 1;
    char *copy = callbacks->allocateMemory ? callbacks->allocateMemory(length, 1)
                                           : calloc(length, 1);
    if (copy) memcpy(copy, text, length);
    return copy;
}

static void release_memory(const fmi2CallbackFunctions *callbacks, void *pointer) {
    if (pointer == NULL) return;
    if (callbacks->freeMemory) callbacks->freeMemory(pointer);
    else free(pointer);
}

/* ------------------------------------------------------------------------------------ */
/* Small Python helpers (caller holds the GIL)                                          */

/* A tuple of n new references, stolen; NULL (all released) if any is NULL. */
static PyObject *tuple_of(int n, ...) {
    PyObject *items[8];
    int missing = 0;
    va_list args;
    va_start(args, n);
    for (int i = 0; i < n; ++i) {
        items[i] = va_arg(args, PyObject *);
        missing |= (items[i] == NULL);
    }
    va_end(args);
    PyObject *tuple = missing ? NULL : PY(PyTuple_New)(n);
    if (tuple == NULL) {
        for (int i = 0; i < n; ++i) PY(Py_DecRef)(items[i]);
        return NULL;
    }
    for (int i = 0; i < n; ++i) PY(PyTuple_SetItem)(tuple, i, items[i]);
    return tuple;
}

static PyObject *new_ref(PyObject *object) {
    PY(Py_IncRef)(object);
    return object;
}

/* object.method(*args); args is stolen and may be NULL after a failed build. */
static PyObject *call_method(PyObject *object, const char *method, PyObject *args) {
    if (args == NULL) return NULL;
    PyObject *bound = PY(PyObject_GetAttrString)(object, method);
    PyObject *result = bound ? PY(PyObject_Call)(bound, args, NULL) : NULL;
    PY(Py_DecRef)(bound);
    PY(Py_DecRef)(args);
    return result;
}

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

/* Fetch the pending Python exception as (one line, traceback); 0 when that itself fails. */
static int take_exception(PyObject **one_line, PyObject **traceback) {
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    PY(PyErr_Fetch)(&type, &value, &tb);
    if (type == NULL) {
        *one_line = PY(PyUnicode_FromString)("unknown error (no Python exception set)");
        *traceback = new_ref(py.none);
        return *one_line != NULL;
    }
    PY(PyErr_NormalizeException)(&type, &value, &tb);
    PyObject *args = tuple_of(3, type, value ? value : new_ref(py.none),
                              tb ? tb : new_ref(py.none));
    PyObject *pair = bootstrap ? call_method(bootstrap, "describe_exception", args) : NULL;
    if (!bootstrap) PY(Py_DecRef)(args);
    if (pair == NULL) {
        PY(PyErr_Clear)();
        return 0;
    }
    *one_line = PY(PySequence_GetItem)(pair, 0);
    *traceback = PY(PySequence_GetItem)(pair, 1);
    PY(Py_DecRef)(pair);
    if (*one_line == NULL || *traceback == NULL) {
        PY(PyErr_Clear)();
        return 0;
    }
    return 1;
}

/* Forward the slave's queued log messages; fmi2Error if the queue cannot be read. */
static fmi2Status drain_log_queue(Component *c) {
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
            int is_debug = PY(PyObject_IsTrue)(debug) == 1;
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
static fmi2Status python_failure(Component *c, const char *what) {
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
static fmi2Status finish_call(Component *c, PyObject *result, const char *what) {
    if (result == NULL) return python_failure(c, what);
    PY(Py_DecRef)(result);
    return drain_log_queue(c);
}

/* ------------------------------------------------------------------------------------ */
/* Finding and starting Python                                                          */

static int resolve_python_api(void *library) {
    const char *missing = NULL;
#define RESOLVE(name)                                                                     \
    py.p_##name = (__typeof__(name) *)dlsym(library, #name);                              \
    if (py.p_##name == NULL && missing == NULL) missing = #name;
    PYTHON_API(RESOLVE)
#undef RESOLVE
    py.none = (PyObject *)dlsym(library, "_Py_NoneStruct");
    if (missing == NULL && py.none == NULL) missing = "_Py_NoneStruct";
    if (missing != NULL) {
        report_append("libpython lacks %s (not a CPython >= 3.8 library?)\n", missing);
        return 0;
    }
    return 1;
}

/* Minimal reader for one top-level string member of python_env.json (written by us). */
static int json_string_member(const char *json, const char *key, char *out, size_t size) {
    char quoted[128];
    snprintf(quoted, sizeof quoted, "\"%s\"", key);
    int depth = 0;
    for (const char *p = json; *p; ++p) {
        if (*p == '{' || *p == '[') ++depth;
        else if (*p == '}' || *p == ']') --depth;
        else if (*p == '"') {
            int is_key = depth == 1 && strncmp(p, quoted, strlen(quoted)) == 0;
            const char *q = p + 1;
            while (*q && *q != '"') q += (*q == '\\' && q[1]) ? 2 : 1;
            if (!*q) return 0;
            if (is_key) {
                const char *v = q + 1;
                while (*v == ' ' || *v == '\n' || *v == '\t' || *v == '\r' || *v == ':') ++v;
                if (*v != '"') return 0; /* null: not recorded */
                size_t n = 0;
                for (++v; *v && *v != '"' && n + 1 < size; ++v) {
                    if (*v == '\\' && v[1]) {
                        ++v;
                        out[n++] = *v == 'n' ? '\n' : *v == 't' ? '\t' : *v;
                    } else {
                        out[n++] = *v;
                    }
                }
                out[n] = '\0';
                return 1;
            }
            p = q;
        }
    }
    return 0;
}

static char *read_text_file(const char *path) {
    FILE *file = fopen(path, "rb");
    if (file == NULL) return NULL;
    size_t capacity = 4096, length = 0, got;
    char *text = malloc(capacity);
    while (text && (got = fread(text + length, 1, capacity - length - 1, file)) > 0) {
        length += got;
        if (capacity - length < 2) {
            char *grown = realloc(text, capacity * 2);
            if (grown == NULL) { free(text); text = NULL; break; }
            text = grown;
            capacity *= 2;
        }
    }
    fclose(file);
    if (text) text[length] = '\0';
    return text;
}

static int status_failed(PyStatus status, const char *step) {
    if (!PY(PyStatus_Exception)(status)) return 0;
    report_append("%s failed: %s%s%s\n", step, status.func ? status.func : "",
                  status.func ? ": " : "", status.err_msg ? status.err_msg : "(no message)");
    return 1;
}

static int memory_allocator_from_environment(void) {
    /* Honour PYTHONMALLOC although the config is isolated: valgrind runs need "malloc". */
    const char *name = getenv("PYTHONMALLOC");
    if (name == NULL || !*name) return PYMEM_ALLOCATOR_NOT_SET;
    static const struct { const char *name; int allocator; } known[] = {
        {"default", PYMEM_ALLOCATOR_DEFAULT}, {"debug", PYMEM_ALLOCATOR_DEBUG},
        {"malloc", PYMEM_ALLOCATOR_MALLOC},   {"malloc_debug", PYMEM_ALLOCATOR_MALLOC_DEBUG},
        {"pymalloc", PYMEM_ALLOCATOR_PYMALLOC}, {"pymalloc_debug", PYMEM_ALLOCATOR_PYMALLOC_DEBUG},
    };
    for (size_t i = 0; i < sizeof known / sizeof known[0]; ++i)
        if (strcmp(name, known[i].name) == 0) return known[i].allocator;
    report_append("PYTHONMALLOC=%s not understood, ignored\n", name);
    return PYMEM_ALLOCATOR_NOT_SET;
}

/* Start our own interpreter in the library just loaded; caller holds python_lock. */
static int initialise_interpreter(const char *home, const char *home_source) {
    const char *version = PY(Py_GetVersion)();
    if (strncmp(version, BUILT_FOR_VERSION ".", strlen(BUILT_FOR_VERSION ".")) != 0) {
        report_append("libpython is Python %.20s but the wrapper was compiled for %s\n",
                      version, BUILT_FOR_VERSION);
        return 0;
    }
    PyPreConfig preconfig;
    PY(PyPreConfig_InitIsolatedConfig)(&preconfig);
    preconfig.utf8_mode = 1; /* paths and resources are UTF-8 whatever the host's locale */
    preconfig.allocator = memory_allocator_from_environment();
    if (status_failed(PY(Py_PreInitialize)(&preconfig), "Py_PreInitialize")) return 0;

    /* Isolated: the host's PYTHONPATH/PYTHONHOME must not redirect the FMU; ours do. */
    PyConfig config;
    PY(PyConfig_InitIsolatedConfig)(&config);
    config.install_signal_handlers = 0; /* the host owns SIGINT */
    report_append("PYTHONHOME: %s (%s)\n", home ? home : "(not set: derived by Python)",
                  home_source);
    if (home && status_failed(PY(PyConfig_SetBytesString)(&config, &config.home, home),
                              "setting PYTHONHOME")) {
        PY(PyConfig_Clear)(&config);
        return 0;
    }
    PyStatus status = PY(Py_InitializeFromConfig)(&config);
    PY(PyConfig_Clear)(&config);
    return !status_failed(status, "Py_InitializeFromConfig");
}

static int load_bootstrap(void) {
    PyObject *code = PY(Py_CompileStringExFlags)(BOOTSTRAP_SOURCE, "<regionform fmi2 bootstrap>",
                                                 Py_file_input, NULL, -1);
    PyObject *module = code ? PY(PyModule_New)("_regionform_fmi2_bootstrap") : NULL;
    PyObject *globals = module ? PY(PyModule_GetDict)(module) : NULL; /* borrowed */
    int ok = globals && PY(PyDict_SetItemString)(globals, "__builtins__",
                                                 PY(PyEval_GetBuiltins)()) == 0;
    PyObject *result = ok ? PY(PyEval_EvalCode)(code, globals, globals) : NULL;
    PY(Py_DecRef)(code);
    PY(Py_DecRef)(result);
    if (result == NULL) {
        PY(Py_DecRef)(module);
        return 0;
    }
    bootstrap = module;
    return 1;
}

/* Bootstrap, sys.path set-up and the report; caller holds the GIL. */
static int prepare_interpreter(const char *resources, int own_interpreter) {
    if (!load_bootstrap()) {
        report_append("the wrapper's bootstrap code failed to run\n");
        PY(PyErr_Clear)();
        return 0;
    }
    const char *override = getenv("REGIONFORM_PYTHONPATH");
    PyObject *lines = call_method(
        bootstrap, "prepare_sys_path",
        tuple_of(3, PY(PyUnicode_FromString)(resources),
                 PY(PyUnicode_FromString)(override ? override : ""),
                 PY(PyBool_FromLong)(own_interpreter)));
    PyObject *facts = call_method(bootstrap, "describe_interpreter", tuple_of(0));
    for (int pass = 0; pass < 2; ++pass) {
        PyObject *list = pass == 0 ? lines : facts;
        Py_ssize_t count = list ? PY(PySequence_Size)(list) : 0;
        for (Py_ssize_t i = 0; i < count; ++i) {
            PyObject *item = PY(PySequence_GetItem)(list, i);
            const char *text = item ? PY(PyUnicode_AsUTF8)(item) : NULL;
            if (text) report_append("%s\n", text);
            PY(Py_DecRef)(item);
        }
    }
    int ok = lines != NULL && facts != NULL;
    if (!ok) {
        PyObject *line = NULL, *traceback = NULL;
        if (take_exception(&line, &traceback))
            report_append("setting up sys.path raised %s\n", PY(PyUnicode_AsUTF8)(line));
        PY(Py_DecRef)(line);
        PY(Py_DecRef)(traceback);
    }
    PY(Py_DecRef)(lines);
    PY(Py_DecRef)(facts);
    return ok;
}

/*
 * Make sure an interpreter runs, once per process (per copy of this library).
 *
 * We never call Py_FinalizeEx: the host may keep this library mapped and instantiate again
 * (numpy and other extension modules do not support a second initialisation in one
 * process), another FMU or the host itself may still use the interpreter, and at process
 * exit finalising from a library destructor races atexit ordering - exactly the double
 * destruction that crashes pythonfmu's wrapper. Per-instance objects are released in
 * fmi2FreeInstance; the interpreter goes away with the process.
 */
static int ensure_python(const char *resources) {
    pthread_mutex_lock(&python_lock);
    if (python_state != PYTHON_UNTRIED) {
        int ready = python_state == PYTHON_READY;
        pthread_mutex_unlock(&python_lock);
        return ready;
    }
    python_state = PYTHON_FAILED; /* until proven otherwise; a failed start is not retried */
    int own_interpreter = 0, ok = 0;
    void *library = NULL;
    char recorded_libpython[4096] = "", recorded_home[4096] = "";
    char env_path[4096];
    snprintf(env_path, sizeof env_path, "%s/python_env.json", resources);
    char *json = read_text_file(env_path);
    if (json) {
        json_string_member(json, "libpython", recorded_libpython, sizeof recorded_libpython);
        json_string_member(json, "home", recorded_home, sizeof recorded_home);
        free(json);
    } else {
        report_append("no %s\n", env_path);
    }

    int (*host_is_initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (host_is_initialized != NULL && host_is_initialized()) {
        report_append("Python: the host process's own interpreter\n");
        library = RTLD_DEFAULT;
    } else if (host_is_initialized != NULL) {
        report_append("Python: libpython already loaded by the host, initialised by the FMU\n");
        library = RTLD_DEFAULT;
        own_interpreter = 1;
    } else {
        own_interpreter = 1;
        const char *override = getenv("REGIONFORM_LIBPYTHON");
        const char *candidates[2];
        const char *sources[2];
        int n = 0;
        if (override && *override) {
            candidates[n] = override; sources[n++] = "REGIONFORM_LIBPYTHON";
        } else {
            if (*recorded_libpython) {
                candidates[n] = recorded_libpython; sources[n++] = "python_env.json";
            }
            candidates[n] = DEFAULT_LIBPYTHON; sources[n++] = "default soname";
        }
        for (int i = 0; i < n && library == NULL; ++i) {
            library = dlopen(candidates[i], RTLD_NOW | RTLD_GLOBAL);
            const char *error = library ? NULL : dlerror();
            report_append("libpython: tried %s (%s): %s\n", candidates[i], sources[i],
                          library ? "loaded" : error);
        }
        if (library == NULL)
            report_append("set REGIONFORM_LIBPYTHON to the path of libpython%s.so\n",
                          BUILT_FOR_VERSION);
    }
    if (library != NULL && resolve_python_api(library)) {
        if (own_interpreter) {
            const char *home = getenv("REGIONFORM_PYTHONHOME");
            const char *source = "REGIONFORM_PYTHONHOME";
            if (home == NULL || !*home) {
                home = *recorded_home ? recorded_home : NULL;
                source = "python_env.json";
            }
            ok = initialise_interpreter(home, source);
            if (ok) {
                ok = prepare_interpreter(resources, 1);
                /* Release the GIL this thread got from initialisation, so that any host
                   thread can take it with PyGILState_Ensure. */
                PY(PyEval_SaveThread)();
            }
        } else {
            PyGILState_STATE gil = PY(PyGILState_Ensure)();
            ok = prepare_interpreter(resources, 0);
            PY(PyGILState_Release)(gil);
        }
    }
    python_state = ok ? PYTHON_READY : PYTHON_FAILED;
    pthread_mutex_unlock(&python_lock);
    return ok;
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
    PyObject *pair = call_method(
        bootstrap, "instantiate",
        tuple_of(4, new_ref(c->slave_class), PY(PyUnicode_FromString)(c->instance_name),
                 PY(PyUnicode_FromString)(c->resources), PY(PyBool_FromLong)(c->visible)));
    if (pair == NULL) return python_failure(c, "creating the slave");
    c->slave = PY(PySequence_GetItem)(pair, 0);
    c->log_queue = PY(PySequence_GetItem)(pair, 1);
    PY(Py_DecRef)(pair);
    return drain_log_queue(c);
}

static void release_python_objects(Component *c) {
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

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuGUID; /* pythonfmu's GUID is regenerated per build; nothing to compare with */
    const char *name = instanceName ? instanceName : "";
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        emit(functions, name, fmi2Error, "logStatusError",
             "fmi2Instantiate: the host passed no memory callbacks");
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
    Component *c = functions->allocateMemory(1, sizeof *c);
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
                   WRAPPER_NAME, python_report, BUILT_FOR_VERSION);
        release_component(c);
        return NULL;
    }
    PyGILState_STATE gil = PY(PyGILState_Ensure)();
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
                   described ? PY(PyUnicode_AsUTF8)(line) : "", python_report);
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
static Component *usable(fmi2Component component, const char *function) {
    Component *c = component;
    if (c == NULL) return NULL;
    if (c->slave == NULL) {
        log_format(c, fmi2Error, "logStatusError",
                   "%s: no slave object (its creation or fmi2Reset failed)", function);
        return NULL;
    }
    return c;
}

#define ENTER(function)                                                                  \
    Component *c = usable(component, function);                                          \
    if (c == NULL) return fmi2Error;                                                     \
    PyGILState_STATE gil = PY(PyGILState_Ensure)();                                      \
    fmi2Status status = fmi2OK;
#define LEAVE()                                                                          \
    PY(PyGILState_Release)(gil);                                                         \
    return status;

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
    c->categories = c->callbacks.allocateMemory(nCategories, sizeof(char *));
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

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    ENTER("fmi2GetReal")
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
    LEAVE()
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    ENTER("fmi2GetInteger")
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
    ENTER("fmi2GetBoolean")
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
    ENTER("fmi2GetString")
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
    ENTER("fmi2GetFMUstate")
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
    ENTER("fmi2SerializedFMUstateSize")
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
    ENTER("fmi2SerializeFMUstate")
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
