/* One FMU instance of the native runtime (shared by rf_fmi2.c, rf_values.c, rf_state.c). */
#ifndef RF_INSTANCE_H
#define RF_INSTANCE_H

#include "fmi2Functions.h"
#include "rf_engine.h"
#include "rf_model.h"

#define RF_REFERENCE_SAMPLES 3  /* the quadratic through the last three positions */

enum { RF_INSTANTIATED = 0, RF_INITIALIZATION = 1, RF_STEPPING = 2, RF_TERMINATED = 3 };

typedef struct {
    fmi2CallbackLogger logger;        /* may be NULL */
    fmi2ComponentEnvironment environment;
    char *name;
    int logging;

    int phase;
    double start_time;
    double *values;                   /* parameters and inputs, by value reference */
    int dirty;                        /* a parameter changed since the engine was configured */
    int started;                      /* the engine holds a state (initialisation or later) */
    rf_engine *engine;
    int stale;                        /* metrics lag the state (computed on the first read) */
    rf_metrics metrics;
    int failed;                       /* diverged: no more steps */
    char failed_message[RF_MESSAGE_LEN];
    double last_good_time;

    /* value references of the inputs read at every step */
    int *active_vr, *entry_vr;        /* (n), (n, 2) */
    int reference_vr[6], use_external_vr;
    int derivatives_vr;               /* reference.derivatives, -1 when the table has none */
    /* reference.derivatives = 1: the host's reference positions at the last communication
       points (oldest first), differenced into x_o' and x_o'' */
    int n_samples;
    double sample_time[RF_REFERENCE_SAMPLES], sample_position[RF_REFERENCE_SAMPLES][2];
    unsigned char *active_scratch;
    double *entry_scratch;
} rf_instance;

/* rf_fmi2.c */
void rf_log(rf_instance *c, fmi2Status status, const char *category, const char *message);
void rf_logf(rf_instance *c, fmi2Status status, const char *category, const char *format, ...);

/* rf_values.c: the parameters into the engine (0, or -1 with a message naming the variable) */
int rf_configure_from_values(rf_instance *c, char *err, size_t err_len);
int rf_start_from_values(rf_instance *c, char *err, size_t err_len);
int rf_apply_inputs_from_values(rf_instance *c, double time, char *err, size_t err_len);
void rf_reset_values(rf_instance *c);
int rf_find_input_references(rf_instance *c);
double rf_output_value(rf_instance *c, int vr);

/* rf_state.c: serialised FMU states (versioned little-endian layout, see there) */
size_t rf_state_size(const rf_instance *c);
void rf_state_write(const rf_instance *c, unsigned char *out);
int rf_state_read(rf_instance *c, const unsigned char *data, size_t size, char *err, size_t err_len);

#endif
