/*
 * A minimal win64 FMI 2.0 co-simulation host, cross-compiled with x86_64-w64-mingw32-gcc and
 * run under wine (tests/fmi_hosts.py builds and runs it).
 *
 *   host_win64.exe [--set VR=VALUE]... FMU_DIR MODEL_ID GUID STOP STEP VR1,VR2,...
 *
 * Loads FMU_DIR\binaries\win64\MODEL_ID.dll with LoadLibraryA and its functions with
 * GetProcAddress, as Windows FMI tools do; instantiates with a logger and calloc/free,
 * sets the --set values (fmi2SetReal) before initialisation, simulates from t = 0 to STOP
 * with t_k = k * STEP and prints "0,time,values..." (%.17g, the same rows as host.c) after
 * initialisation and after every step; then terminates and frees the instance.
 * FMU_DIR is a Windows path (under wine: Z:\ is the Unix root).
 *
 * Exit status: 0 all OK; 2 usage; 3 LoadLibrary failed; 4 a symbol is missing or the FMU's
 * version/platform is wrong; 5 fmi2Instantiate returned NULL; 10 + status when a call
 * returned a status other than fmi2OK.
 */
#include <windows.h>

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "host_log.h"

#define MAX_VARIABLES 64
#define MAX_SETTINGS 64

static HMODULE library;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    va_list args;
    va_start(args, message);
    write_log_line(instance, status, category, message, args);
    va_end(args);
}

static void *load(const char *name) {
    FARPROC symbol = GetProcAddress(library, name);
    if (symbol == NULL) {
        fprintf(stderr, "HOST: missing symbol %s (error %lu)\n", name, (unsigned long)GetLastError());
        exit(4);
    }
    void *pointer;
    memcpy(&pointer, &symbol, sizeof pointer); /* function pointer -> void * without a cast warning */
    return pointer;
}

static int check(fmi2Status status, const char *call, double time) {
    if (status == fmi2OK) return 0;
    fprintf(stderr, "HOST: %s returned status %d at t = %.17g\n", call, (int)status, time);
    return 10 + (int)status;
}

static int usage(void) {
    fprintf(stderr, "usage: host_win64.exe [--set VR=VALUE]... FMU_DIR MODEL_ID GUID STOP STEP VR1,VR2,...\n");
    return 2;
}

/* file:///Z:/folder/resources, percent-encoding all but unreserved characters, '/' and ':'. */
static void resource_uri(char *out, size_t size, const char *folder) {
    size_t n = (size_t)snprintf(out, size, "file:///");
    char path[4200];
    snprintf(path, sizeof path, "%s\\resources", folder);
    for (const unsigned char *p = (const unsigned char *)path; *p && n + 4 < size; ++p) {
        if (*p == '\\')
            out[n++] = '/';
        else if (strchr("-._~/:", *p) || (*p >= '0' && *p <= '9') || ((*p | 32) >= 'a' && (*p | 32) <= 'z'))
            out[n++] = (char)*p;
        else
            n += (size_t)snprintf(out + n, size - n, "%%%02X", *p);
    }
    out[n] = '\0';
}

int main(int argc, char **argv) {
    fmi2ValueReference set_vr[MAX_SETTINGS], variables[MAX_VARIABLES];
    fmi2Real set_value[MAX_SETTINGS], values[MAX_VARIABLES];
    size_t n_settings = 0, n_variables = 0;
    int arg = 1;
    for (; arg < argc && strncmp(argv[arg], "--", 2) == 0; ++arg) {
        char *equals = arg + 1 < argc ? strchr(argv[arg + 1], '=') : NULL;
        if (strcmp(argv[arg], "--set") != 0 || equals == NULL || n_settings == MAX_SETTINGS) return usage();
        ++arg;
        set_vr[n_settings] = (fmi2ValueReference)strtoul(argv[arg], NULL, 10);
        set_value[n_settings++] = strtod(equals + 1, NULL);
    }
    if (argc - arg != 6) return usage();
    const char *fmu_dir = argv[arg], *model_id = argv[arg + 1], *guid = argv[arg + 2];
    double stop_time = strtod(argv[arg + 3], NULL), step_size = strtod(argv[arg + 4], NULL);
    for (char *token = strtok(argv[arg + 5], ","); token && n_variables < MAX_VARIABLES;
         token = strtok(NULL, ","))
        variables[n_variables++] = (fmi2ValueReference)strtoul(token, NULL, 10);
    if (step_size <= 0.0 || n_variables == 0) return usage();

    char path[4200], uri[13000];
    snprintf(path, sizeof path, "%s\\binaries\\win64\\%s.dll", fmu_dir, model_id);
    resource_uri(uri, sizeof uri, fmu_dir);
    library = LoadLibraryA(path);
    if (library == NULL) {
        fprintf(stderr, "HOST: LoadLibrary %s failed (error %lu)\n", path, (unsigned long)GetLastError());
        return 3;
    }
    fmi2GetVersionTYPE *get_version = load("fmi2GetVersion");
    fmi2GetTypesPlatformTYPE *get_types_platform = load("fmi2GetTypesPlatform");
    fmi2InstantiateTYPE *instantiate = load("fmi2Instantiate");
    fmi2FreeInstanceTYPE *free_instance = load("fmi2FreeInstance");
    fmi2SetupExperimentTYPE *setup_experiment = load("fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter_initialization = load("fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_initialization = load("fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = load("fmi2SetReal");
    fmi2GetRealTYPE *get_real = load("fmi2GetReal");
    fmi2DoStepTYPE *do_step = load("fmi2DoStep");
    fmi2TerminateTYPE *terminate = load("fmi2Terminate");
    if (strcmp(get_version(), "2.0") != 0 || strcmp(get_types_platform(), "default") != 0) {
        fprintf(stderr, "HOST: unexpected version %s / platform %s\n", get_version(), get_types_platform());
        return 4;
    }

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component component = instantiate("win64", fmi2CoSimulation, guid, uri, &callbacks,
                                          fmi2False, fmi2False);
    if (component == NULL) {
        fprintf(stderr, "HOST: fmi2Instantiate returned NULL\n");
        return 5;
    }
    int failed = check(setup_experiment(component, fmi2False, 0.0, 0.0, fmi2True, stop_time),
                       "fmi2SetupExperiment", 0.0);
    if (!failed && n_settings > 0)
        failed = check(set_real(component, set_vr, n_settings, set_value), "fmi2SetReal", 0.0);
    if (!failed) failed = check(enter_initialization(component), "fmi2EnterInitializationMode", 0.0);
    if (!failed) failed = check(exit_initialization(component), "fmi2ExitInitializationMode", 0.0);
    long steps = lround(stop_time / step_size);
    for (long k = 0; k <= steps && !failed; ++k) {
        double t = k * step_size;
        if (k > 0) failed = check(do_step(component, (k - 1) * step_size, step_size, fmi2True), "fmi2DoStep", t);
        if (!failed) failed = check(get_real(component, variables, n_variables, values), "fmi2GetReal", t);
        if (failed) break;
        printf("0,%.17g", t);
        for (size_t i = 0; i < n_variables; ++i) printf(",%.17g", values[i]);
        printf("\n");
    }
    if (!failed) failed = check(terminate(component), "fmi2Terminate", stop_time);
    free_instance(component);
    fflush(stdout);
    return failed;
}
