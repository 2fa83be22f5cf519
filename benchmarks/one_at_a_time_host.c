/*
 * Times a C host reading outputs of a co-simulation FMU, for benchmarks/one_at_a_time.py.
 *
 *   one_at_a_time_host FMU_DIR MODEL_ID GUID STOP STEP VR1,VR2,... REPEAT
 *
 * Runs REPEAT pairs of instances from t = 0 to STOP (t_k = k * STEP), one after the other,
 * alternating: "vectorised" reads every listed output in one fmi2GetReal call after each step,
 * "one_at_a_time" makes one fmi2GetReal call per output, as the FMU Compliance Checker does.
 * Prints "MODE seconds checksum" per instance; the checksums (sum of every value read) must
 * agree.
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment environment, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)environment;
    if (status != fmi2OK) fprintf(stderr, "LOG %d %s %s: %s\n", status, instance, category, message);
}

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void *symbol(void *library, const char *name) {
    void *found = dlsym(library, name);
    if (found == NULL) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(4);
    }
    return found;
}

static void check(fmi2Status status, const char *what) {
    if (status != fmi2OK) {
        fprintf(stderr, "%s returned status %d\n", what, status);
        exit(10 + status);
    }
}

int main(int argc, char **argv) {
    if (argc != 8) {
        fprintf(stderr, "usage: %s FMU_DIR MODEL_ID GUID STOP STEP VR1,VR2,... REPEAT\n", argv[0]);
        return 2;
    }
    int repeat = atoi(argv[7]);
    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    double stop = strtod(argv[4], NULL), step = strtod(argv[5], NULL);
    size_t n = 1;
    for (const char *p = argv[6]; *p; ++p) n += (*p == ',');
    fmi2ValueReference *vr = calloc(n, sizeof *vr);
    fmi2Real *values = calloc(n, sizeof *values);
    n = 0;
    for (char *token = strtok(argv[6], ","); token; token = strtok(NULL, ","))
        vr[n++] = (fmi2ValueReference)strtoul(token, NULL, 10);

    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 3;
    }
    fmi2InstantiateTYPE *instantiate = symbol(library, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = symbol(library, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter = symbol(library, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *leave = symbol(library, "fmi2ExitInitializationMode");
    fmi2DoStepTYPE *do_step = symbol(library, "fmi2DoStep");
    fmi2GetRealTYPE *get_real = symbol(library, "fmi2GetReal");
    fmi2TerminateTYPE *terminate = symbol(library, "fmi2Terminate");
    fmi2FreeInstanceTYPE *free_instance = symbol(library, "fmi2FreeInstance");
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

    long steps = (long)(stop / step + 0.5);
    const char *modes[2] = {"vectorised", "one_at_a_time"};
    for (int run = 0; run < 2 * repeat; ++run) {
        int mode = run % 2;
        fmi2Component c = instantiate(modes[mode], fmi2CoSimulation, argv[3], uri, &callbacks,
                                      fmi2False, fmi2False);
        if (c == NULL) return 5;
        check(setup(c, fmi2False, 0.0, 0.0, fmi2True, stop), "fmi2SetupExperiment");
        check(enter(c), "fmi2EnterInitializationMode");
        check(leave(c), "fmi2ExitInitializationMode");
        double checksum = 0.0, began = now();
        for (long k = 0; k < steps; ++k) {
            check(do_step(c, (double)k * step, step, fmi2True), "fmi2DoStep");
            if (mode == 0) {
                check(get_real(c, vr, n, values), "fmi2GetReal");
            } else {
                for (size_t i = 0; i < n; ++i) check(get_real(c, &vr[i], 1, &values[i]), "fmi2GetReal");
            }
            for (size_t i = 0; i < n; ++i) checksum += values[i];
        }
        double seconds = now() - began;
        check(terminate(c), "fmi2Terminate");
        free_instance(c);
        printf("%s %.6f %.17g\n", modes[mode], seconds, checksum);
    }
    free(vr);
    free(values);
    return 0;
}
