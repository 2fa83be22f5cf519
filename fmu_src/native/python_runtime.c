/*
 * Finding, starting and sharing the Python interpreter for the native FMI wrapper.
 *
 * The Python C API is looked up at run time (see python_runtime.h); this file owns that
 * table, the one-time start-up and the helpers every entry point uses to call Python.
 */
#define _GNU_SOURCE /* dladdr */
#include "python_runtime.h"

#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "bootstrap_source.h" /* generated: static const char BOOTSTRAP_SOURCE[] */

#define DEFAULT_LIBPYTHON "libpython" BUILT_FOR_VERSION ".so.1.0"

struct python_api py;
PyObject *bootstrap;

enum python_state { PYTHON_UNTRIED = 0, PYTHON_READY = 1, PYTHON_FAILED = -1 };
static pthread_mutex_t python_lock = PTHREAD_MUTEX_INITIALIZER;
static enum python_state python_state = PYTHON_UNTRIED;
/* How Python was found (shown when something fails, logged at instantiation), and the subset
   that is a fallback a user should know about; both grow as needed, nothing is cut. */
struct text_buffer { char *text; size_t used, capacity; };
static struct text_buffer python_report, python_warnings;

const char *python_report_text(void) { return python_report.text ? python_report.text : ""; }
const char *python_warnings_text(void) { return python_warnings.text ? python_warnings.text : ""; }

static void buffer_append(struct text_buffer *buffer, const char *format, va_list args) {
    va_list again;
    va_copy(again, args);
    int length = vsnprintf(NULL, 0, format, again);
    va_end(again);
    if (length < 0) return;
    size_t needed = buffer->used + (size_t)length + 1;
    if (needed > buffer->capacity) {
        size_t capacity = needed > 2 * buffer->capacity ? needed : 2 * buffer->capacity;
        char *grown = realloc(buffer->text, capacity);
        if (grown == NULL) return;
        buffer->text = grown;
        buffer->capacity = capacity;
    }
    vsnprintf(buffer->text + buffer->used, (size_t)length + 1, format, args);
    buffer->used += (size_t)length;
}

#define report_append(...) append(&python_report, __VA_ARGS__)

static void append(struct text_buffer *buffer, const char *format, ...) {
    va_list args;
    va_start(args, format);
    buffer_append(buffer, format, args);
    va_end(args);
}

/* A fallback: a "warning: " line in the report, logged as a warning by every instance. */
static void warning_append(const char *format, ...) {
    struct text_buffer *buffers[2] = {&python_report, &python_warnings};
    for (int k = 0; k < 2; ++k) {
        append(buffers[k], "%s", WARNING_PREFIX);
        va_list args;
        va_start(args, format);
        buffer_append(buffers[k], format, args);
        va_end(args);
    }
}


/* Small Python helpers (caller holds the GIL)                                          */

/* A tuple of n new references, stolen; NULL (all released) if any is NULL. */
PyObject *tuple_of(int n, ...) {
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

PyObject *new_ref(PyObject *object) {
    PY(Py_IncRef)(object);
    return object;
}

/* object.method(*args); args is stolen and may be NULL after a failed build. */
PyObject *call_method(PyObject *object, const char *method, PyObject *args) {
    if (args == NULL) return NULL;
    PyObject *bound = PY(PyObject_GetAttrString)(object, method);
    PyObject *result = bound ? PY(PyObject_Call)(bound, args, NULL) : NULL;
    PY(Py_DecRef)(bound);
    PY(Py_DecRef)(args);
    return result;
}


/* Fetch the pending Python exception as (one line, traceback); 0 when that itself fails. */
int take_exception(PyObject **one_line, PyObject **traceback) {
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
        report_append("libpython is Python %s but the wrapper was compiled for %s\n",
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
            if (text && strncmp(text, WARNING_PREFIX, strlen(WARNING_PREFIX)) == 0)
                warning_append("%s\n", text + strlen(WARNING_PREFIX));
            else if (text)
                report_append("%s\n", text);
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

/* The file a loaded symbol comes from (the libpython in use), or "" when unknown. */
static const char *library_of(void *symbol) {
    Dl_info info;
    return symbol && dladdr(symbol, &info) && info.dli_fname ? info.dli_fname : "";
}

static int same_file(const char *a, const char *b) {
    char real_a[4096], real_b[4096];
    return *a && *b && realpath(a, real_a) && realpath(b, real_b) && strcmp(real_a, real_b) == 0;
}

static int is_directory(const char *path) {
    struct stat info;
    return stat(path, &info) == 0 && S_ISDIR(info.st_mode);
}

/* The Python home for our own interpreter: REGIONFORM_PYTHONHOME, else the recorded home but
   only for the recorded libpython (another library's standard library would not match it),
   else NULL (Python derives it from the library's own location). */
static const char *choose_home(const char *recorded_home, const char *recorded_libpython,
                               const char *loaded, const char **source) {
    const char *home = getenv("REGIONFORM_PYTHONHOME");
    if (home && *home) {
        *source = "REGIONFORM_PYTHONHOME";
        return home;
    }
    *source = "python_env.json";
    if (!*recorded_home) return NULL;
    if (!same_file(loaded, recorded_libpython)) {
        warning_append("recorded Python home %s not used: it belongs to the recorded libpython %s, "
                       "this process uses %s; Python derives its home from that library\n",
                       recorded_home, *recorded_libpython ? recorded_libpython : "(none)",
                       *loaded ? loaded : "(unknown)");
        return NULL;
    }
    if (!is_directory(recorded_home)) {
        warning_append("recorded Python home %s is missing; Python derives its home from %s\n",
                       recorded_home, loaded);
        return NULL;
    }
    return recorded_home;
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
int ensure_python(const char *resources) {
    pthread_mutex_lock(&python_lock);
    if (python_state != PYTHON_UNTRIED) {
        int ready = python_state == PYTHON_READY;
        pthread_mutex_unlock(&python_lock);
        return ready;
    }
    python_state = PYTHON_FAILED; /* until proven otherwise; a failed start is not retried */
    int own_interpreter = 0, ok = 0, found = 0;
    void *library = NULL; /* note RTLD_DEFAULT is NULL too: "found" tells them apart */
    char recorded_libpython[4096] = "", recorded_home[4096] = "";
    char *env_path = NULL;
    if (asprintf(&env_path, "%s/python_env.json", resources) < 0) env_path = NULL;
    char *json = env_path ? read_text_file(env_path) : NULL;
    if (json) {
        json_string_member(json, "libpython", recorded_libpython, sizeof recorded_libpython);
        json_string_member(json, "home", recorded_home, sizeof recorded_home);
        free(json);
    } else {
        warning_append("no %s: the FMU does not know which Python built it\n",
                       env_path ? env_path : "python_env.json");
    }
    free(env_path);

    int (*host_is_initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (host_is_initialized != NULL && host_is_initialized()) {
        report_append("Python: the host process's own interpreter (%s)\n",
                      library_of((void *)host_is_initialized));
        library = RTLD_DEFAULT;
        found = 1;
    } else if (host_is_initialized != NULL) {
        report_append("Python: libpython already loaded by the host (%s), initialised by the FMU\n",
                      library_of((void *)host_is_initialized));
        library = RTLD_DEFAULT;
        found = 1;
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
        for (int i = 0; i < n && !found; ++i) {
            library = dlopen(candidates[i], RTLD_NOW | RTLD_GLOBAL);
            found = library != NULL;
            const char *error = library ? NULL : dlerror();
            if (!found && i + 1 < n)
                warning_append("recorded libpython %s cannot be loaded (%s); trying %s\n",
                               candidates[i], error, candidates[i + 1]);
            else
                report_append("libpython: tried %s (%s): %s\n", candidates[i], sources[i],
                              library ? "loaded" : error);
        }
        if (!found)
            report_append("set REGIONFORM_LIBPYTHON to the path of libpython%s.so\n",
                          BUILT_FOR_VERSION);
    }
    if (found && resolve_python_api(library)) {
        const char *loaded = library_of((void *)PY(Py_GetVersion));
        report_append("libpython in use: %s\n", *loaded ? loaded : "(unknown)");
        if (own_interpreter) {
            const char *source = NULL;
            const char *home = choose_home(recorded_home, recorded_libpython, loaded, &source);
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
