/* The FMI component and the logging/error helpers shared by the entry points. */
#ifndef REGIONFORM_COMPONENT_H
#define REGIONFORM_COMPONENT_H

#include <stdarg.h>

#include "python_runtime.h"

#include "fmi2Functions.h"

#define WRAPPER_NAME "regionform native FMI wrapper"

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
    /* Real outputs served from one Python call per change of the slave (fmi2_calls.c):
       the slave's output value references (sorted, unique), their values, the position of
       each in them by value reference (output_slots[vr], -1 for none; n_slots = largest + 1)
       and whether those values are still the slave's. Every entry point that may change an
       output clears outputs_valid (ENTER); only the reading ones (ENTER_READING) keep it. */
    fmi2ValueReference *output_references;
    size_t n_outputs;
    fmi2Real *output_values;
    long *output_slots;
    size_t n_slots;
    int outputs_valid;
} Component;

void emit(const fmi2CallbackFunctions *callbacks, const char *instance_name, fmi2Status status,
          const char *category, const char *text);
void log_text(Component *c, fmi2Status status, const char *category, const char *text);
void log_format(Component *c, fmi2Status status, const char *category, const char *format, ...)
    __attribute__((format(printf, 4, 5)));
int debug_category_enabled(const Component *c, const char *category);
fmi2Status worst(fmi2Status a, fmi2Status b);
char *format_text(const char *format, va_list args);
void *allocate_memory(const fmi2CallbackFunctions *callbacks, size_t count, size_t size);
char *copy_string(const fmi2CallbackFunctions *callbacks, const char *text);
void release_memory(const fmi2CallbackFunctions *callbacks, void *pointer);

/* These need the GIL. */
fmi2Status drain_log_queue(Component *c);
fmi2Status python_failure(Component *c, const char *what);
fmi2Status finish_call(Component *c, PyObject *result, const char *what);
/* The Real output buffer (fmi2_calls.c): drop it; (re)load the slave's output references. */
void forget_outputs(Component *c);
fmi2Status load_output_references(Component *c);

Component *usable(fmi2Component component, const char *function);
/* For entry points that only read the slave: the buffered outputs stay valid. */
#define ENTER_READING(function)                                                          \
    Component *c = usable(component, function);                                          \
    if (c == NULL) return fmi2Error;                                                     \
    PyGILState_STATE gil = PY(PyGILState_Ensure)();                                      \
    fmi2Status status = fmi2OK;
/* For every other entry point: whatever the slave does may change an output. */
#define ENTER(function)                                                                  \
    ENTER_READING(function)                                                              \
    c->outputs_valid = 0;
#define LEAVE()                                                                          \
    PY(PyGILState_Release)(gil);                                                         \
    return status;


#endif
