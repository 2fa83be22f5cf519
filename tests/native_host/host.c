/*
 * A minimal non-Python FMI 2.0 co-simulation host, for tests/test_native_host.py.
 *
 *   host [options] FMU_DIR MODEL_ID GUID STOP STEP VR1,VR2,...
 *
 * Loads FMU_DIR/binaries/linux64/MODEL_ID.so with dlopen(RTLD_NOW | RTLD_LOCAL) as FMI
 * Library does, simulates from t = 0 to STOP with t_k = k * STEP and prints one CSV row
 * "instance,time,values..." to stdout after initialisation and after every step. Log
 * messages go to stderr as "LOG status=S category=C instance=I: message".
 *
 * Options:
 *   --instances N     run N (1 or 2) instances interleaved step by step in this thread
 *   --threads         run the instances each in its own thread, concurrently
 *   --set VR=VALUE    fmi2SetReal before initialisation (repeatable, all instances)
 *   --replay          at the middle step save the FMU state, serialise and deserialise it,
 *                     finish the run, then restore it and run the second half again as
 *                     instance "1" rows (instance 0 only)
 *   --reset-on-error  after a failing fmi2DoStep call fmi2Reset and run again from t = 0
 *                     without the --set values; the rerun is printed as instance "1" rows
 *   --debug-logging   instantiate with loggingOn = fmi2True
 *   --memory KIND     host (calloc/free, the default), none (both memory callbacks NULL) or
 *                     allocate-only (freeMemory NULL)
 *
 * Exit status: 0 all OK; 2 usage; 3 dlopen failed; 4 a symbol is missing; 5 fmi2Instantiate
 * returned NULL; 10 + status when a call returned a status other than fmi2OK (11 warning,
 * 12 discard, 13 error, 14 fatal).
 */
#define _GNU_SOURCE
#include <limits.h>
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "host_log.h"

#define MAX_VARIABLES 64
#define MAX_SETTINGS 16

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization_mode;
    fmi2ExitInitializationModeTYPE *exit_initialization_mode;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *serialized_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
    fmi2GetTypesPlatformTYPE *get_types_platform;
    fmi2GetVersionTYPE *get_version;
} Api;

typedef struct {
    int index;
    fmi2Component component;
    int result; /* exit status contribution */
} Run;

static Api api;
static const char *fmu_dir, *guid;
static double stop_time, step_size;
static fmi2ValueReference variables[MAX_VARIABLES];
static size_t n_variables;
static fmi2ValueReference set_vr[MAX_SETTINGS];
static double set_value[MAX_SETTINGS];
static size_t n_settings;
static int replay, reset_on_error, debug_logging;
static pthread_mutex_t output_lock = PTHREAD_MUTEX_INITIALIZER;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    va_list args;
    va_start(args, message);
    pthread_mutex_lock(&output_lock);
    write_log_line(instance, status, category, message, args);
    pthread_mutex_unlock(&output_lock);
    va_end(args);
}

static int check(fmi2Status status, const char *call, int instance, double time) {
    if (status == fmi2OK) return 0;
    pthread_mutex_lock(&output_lock);
    fprintf(stderr, "HOST instance %d: %s returned status %d at t = %.17g\n", instance, call,
            (int)status, time);
    fflush(stderr);
    pthread_mutex_unlock(&output_lock);
    return 10 + (int)status;
}

static int print_row(Run *run, int label, double time) {
    fmi2Real values[MAX_VARIABLES];
    int failed = check(api.get_real(run->component, variables, n_variables, values),
                       "fmi2GetReal", run->index, time);
    if (failed) return failed;
    pthread_mutex_lock(&output_lock);
    printf("%d,%.17g", label, time);
    for (size_t i = 0; i < n_variables; ++i) printf(",%.17g", values[i]);
    printf("\n");
    pthread_mutex_unlock(&output_lock);
    return 0;
}

static int initialise(Run *run, int with_settings) {
    int failed = check(api.setup_experiment(run->component, fmi2False, 0.0, 0.0, fmi2True,
                                            stop_time),
                       "fmi2SetupExperiment", run->index, 0.0);
    if (!failed && with_settings && n_settings > 0)
        failed = check(api.set_real(run->component, set_vr, n_settings, set_value),
                       "fmi2SetReal", run->index, 0.0);
    if (!failed)
        failed = check(api.enter_initialization_mode(run->component),
                       "fmi2EnterInitializationMode", run->index, 0.0);
    if (!failed)
        failed = check(api.exit_initialization_mode(run->component),
                       "fmi2ExitInitializationMode", run->index, 0.0);
    if (!failed) failed = print_row(run, run->index, 0.0);
    return failed;
}

static long step_count(void) { return lround(stop_time / step_size); }

/* One communication step k -> k + 1 (t_k = k * h, not accumulated). */
static int step(Run *run, long k, int label) {
    double t = k * step_size;
    int failed = check(api.do_step(run->component, t, step_size, fmi2True), "fmi2DoStep",
                       run->index, t);
    if (!failed) failed = print_row(run, label, (k + 1) * step_size);
    return failed;
}

static int finish(Run *run) {
    return check(api.terminate(run->component), "fmi2Terminate", run->index, stop_time);
}

/* The --replay check: save at the middle, run on, restore from the serialised copy, rerun. */
static int run_with_replay(Run *run) {
    long n = step_count(), middle = n / 2;
    fmi2FMUstate saved = NULL, restored = NULL;
    int failed = initialise(run, 1);
    for (long k = 0; k < n && !failed; ++k) {
        if (k == middle) {
            size_t size = 0;
            failed = check(api.get_state(run->component, &saved), "fmi2GetFMUstate", 0, k * step_size);
            if (!failed) failed = check(api.serialized_size(run->component, saved, &size),
                                        "fmi2SerializedFMUstateSize", 0, k * step_size);
            fmi2Byte *bytes = failed ? NULL : malloc(size);
            if (!failed) failed = check(api.serialize(run->component, saved, bytes, size),
                                        "fmi2SerializeFMUstate", 0, k * step_size);
            if (!failed) failed = check(api.deserialize(run->component, bytes, size, &restored),
                                        "fmi2DeSerializeFMUstate", 0, k * step_size);
            free(bytes);
        }
        if (!failed) failed = step(run, k, 0);
    }
    if (!failed) failed = check(api.set_state(run->component, restored), "fmi2SetFMUstate", 0, middle * step_size);
    for (long k = middle; k < n && !failed; ++k) failed = step(run, k, 1);
    if (saved) failed |= check(api.free_state(run->component, &saved), "fmi2FreeFMUstate", 0, 0.0);
    if (restored) failed |= check(api.free_state(run->component, &restored), "fmi2FreeFMUstate", 0, 0.0);
    if (!failed) failed = finish(run);
    return failed;
}

static int simulate_one(Run *run) {
    int failed = initialise(run, 1);
    long n = step_count();
    for (long k = 0; k < n && !failed; ++k) failed = step(run, k, run->index);
    if (failed && reset_on_error) {
        int reset = check(api.reset(run->component), "fmi2Reset", run->index, 0.0);
        if (reset) return reset;
        Run again = *run;
        again.index = 1;
        failed = initialise(&again, 0);
        for (long k = 0; k < n && !failed; ++k) failed = step(&again, k, 1);
        if (!failed) failed = finish(&again);
        return failed;
    }
    if (!failed) failed = finish(run);
    return failed;
}

static void *simulate_thread(void *argument) {
    Run *run = argument;
    run->result = simulate_one(run);
    return NULL;
}

static void *load(void *library, const char *name) {
    void *symbol = dlsym(library, name);
    if (symbol == NULL) {
        fprintf(stderr, "HOST: missing symbol %s: %s\n", name, dlerror());
        exit(4);
    }
    return symbol;
}

/* RFC 3986 file URI: percent-encode everything but unreserved characters and '/'. */
static void file_uri(char *out, size_t size, const char *folder, const char *suffix) {
    size_t n = (size_t)snprintf(out, size, "file://");
    for (const char *parts[2] = {folder, suffix}, **part = parts; part < parts + 2; ++part)
        for (const unsigned char *p = (const unsigned char *)*part; *p && n + 4 < size; ++p) {
            if (strchr("-._~/", *p) || (*p >= '0' && *p <= '9') || ((*p | 32) >= 'a' && (*p | 32) <= 'z'))
                out[n++] = (char)*p;
            else
                n += (size_t)snprintf(out + n, size - n, "%%%02X", *p);
        }
    out[n] = '\0';
}

static int usage(void) {
    fprintf(stderr, "usage: host [--instances N] [--threads] [--set VR=VALUE] [--replay] "
                    "[--reset-on-error] [--debug-logging] [--memory host|none|allocate-only] FMU_DIR MODEL_ID GUID STOP STEP "
                    "VR1,VR2,...\n");
    return 2;
}

int main(int argc, char **argv) {
    int instances = 1, threads = 0, arg = 1;
    const char *memory = "host";
    for (; arg < argc && strncmp(argv[arg], "--", 2) == 0; ++arg) {
        if (strcmp(argv[arg], "--instances") == 0 && arg + 1 < argc) {
            instances = atoi(argv[++arg]);
        } else if (strcmp(argv[arg], "--threads") == 0) {
            threads = 1;
        } else if (strcmp(argv[arg], "--set") == 0 && arg + 1 < argc && n_settings < MAX_SETTINGS) {
            char *equals = strchr(argv[++arg], '=');
            if (equals == NULL) return usage();
            set_vr[n_settings] = (fmi2ValueReference)strtoul(argv[arg], NULL, 10);
            set_value[n_settings++] = strtod(equals + 1, NULL);
        } else if (strcmp(argv[arg], "--replay") == 0) {
            replay = 1;
        } else if (strcmp(argv[arg], "--reset-on-error") == 0) {
            reset_on_error = 1;
        } else if (strcmp(argv[arg], "--debug-logging") == 0) {
            debug_logging = 1;
        } else if (strcmp(argv[arg], "--memory") == 0 && arg + 1 < argc) {
            memory = argv[++arg];
        } else {
            return usage();
        }
    }
    if (argc - arg != 6 || instances < 1 || instances > 2) return usage();
    fmu_dir = argv[arg];
    const char *model_id = argv[arg + 1];
    guid = argv[arg + 2];
    stop_time = strtod(argv[arg + 3], NULL);
    step_size = strtod(argv[arg + 4], NULL);
    for (char *token = strtok(argv[arg + 5], ","); token && n_variables < MAX_VARIABLES;
         token = strtok(NULL, ","))
        variables[n_variables++] = (fmi2ValueReference)strtoul(token, NULL, 10);
    if (step_size <= 0.0 || n_variables == 0) return usage();

    char absolute[4096], path[4200], uri[13000];
    if (realpath(fmu_dir, absolute) == NULL) {
        fprintf(stderr, "HOST: no such FMU folder %s\n", fmu_dir);
        return 2;
    }
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", absolute, model_id);
    file_uri(uri, sizeof uri, absolute, "/resources");
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        fprintf(stderr, "HOST: dlopen %s failed: %s\n", path, dlerror());
        return 3;
    }
    api.instantiate = load(library, "fmi2Instantiate");
    api.free_instance = load(library, "fmi2FreeInstance");
    api.setup_experiment = load(library, "fmi2SetupExperiment");
    api.enter_initialization_mode = load(library, "fmi2EnterInitializationMode");
    api.exit_initialization_mode = load(library, "fmi2ExitInitializationMode");
    api.terminate = load(library, "fmi2Terminate");
    api.reset = load(library, "fmi2Reset");
    api.do_step = load(library, "fmi2DoStep");
    api.get_real = load(library, "fmi2GetReal");
    api.set_real = load(library, "fmi2SetReal");
    api.get_state = load(library, "fmi2GetFMUstate");
    api.set_state = load(library, "fmi2SetFMUstate");
    api.free_state = load(library, "fmi2FreeFMUstate");
    api.serialized_size = load(library, "fmi2SerializedFMUstateSize");
    api.serialize = load(library, "fmi2SerializeFMUstate");
    api.deserialize = load(library, "fmi2DeSerializeFMUstate");
    api.get_types_platform = load(library, "fmi2GetTypesPlatform");
    api.get_version = load(library, "fmi2GetVersion");
    if (strcmp(api.get_version(), "2.0") != 0 || strcmp(api.get_types_platform(), "default") != 0) {
        fprintf(stderr, "HOST: unexpected version %s / platform %s\n", api.get_version(),
                api.get_types_platform());
        return 4;
    }

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    if (strcmp(memory, "none") == 0) { /* FMI 2.0.x 2.1.5: allowed with canNotUseMemory... */
        callbacks.allocateMemory = NULL;
        callbacks.freeMemory = NULL;
    } else if (strcmp(memory, "allocate-only") == 0) {
        callbacks.freeMemory = NULL;
    } else if (strcmp(memory, "host") != 0) {
        return usage();
    }
    Run runs[2] = {{0, NULL, 0}, {1, NULL, 0}};
    for (int i = 0; i < instances; ++i) {
        char name[32];
        snprintf(name, sizeof name, "instance%d", i);
        runs[i].component = api.instantiate(name, fmi2CoSimulation, guid, uri, &callbacks,
                                            fmi2False, debug_logging ? fmi2True : fmi2False);
        if (runs[i].component == NULL) {
            fprintf(stderr, "HOST: fmi2Instantiate returned NULL for %s\n", name);
            for (int j = 0; j < i; ++j) api.free_instance(runs[j].component);
            return 5;
        }
    }

    int result = 0;
    if (replay) {
        result = run_with_replay(&runs[0]);
    } else if (threads) {
        pthread_t thread[2];
        for (int i = 0; i < instances; ++i)
            pthread_create(&thread[i], NULL, simulate_thread, &runs[i]);
        for (int i = 0; i < instances; ++i) pthread_join(thread[i], NULL);
        for (int i = 0; i < instances; ++i) result = result ? result : runs[i].result;
    } else if (instances == 1) {
        result = simulate_one(&runs[0]);
    } else {
        long n = step_count();
        for (int i = 0; i < instances && !result; ++i) result = initialise(&runs[i], 1);
        for (long k = 0; k < n && !result; ++k)
            for (int i = 0; i < instances && !result; ++i) result = step(&runs[i], k, i);
        for (int i = 0; i < instances && !result; ++i) result = finish(&runs[i]);
    }
    for (int i = 0; i < instances; ++i) api.free_instance(runs[i].component);
    fflush(stdout);
    return result;
}
