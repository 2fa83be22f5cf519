/* Serialised FMU states: data only, a versioned little-endian layout read with explicit checks.
 *
 *   "RFSTATE\0"             8 bytes magic
 *   u32 version             RF_STATE_VERSION
 *   u32 g, g bytes          GUID of the build that wrote it
 *   u32 robots, u32 dim, u32 variables
 *   u32 phase, started, dirty, failed, external
 *   f64 start_time, time, last_good_time, ext_time, ext_p[2], ext_v[2], ext_a[2]
 *   u32 s, f64 (t, x, y)[RF_REFERENCE_SAMPLES]   differenced reference samples, s in use
 *   u32 m, m bytes          the divergence message (m < RF_MESSAGE_LEN)
 *   f64 values[variables]   every parameter and input, by value reference
 *   f64 q[2 robots], v[2 robots], theta_hat[2 robots]
 *   u8  active[robots]
 *   u32 CRC-32 (IEEE) of all bytes before it
 *
 * The pair list is not stored: the forces are summed over the sorted pairs closer than r,
 * which a rebuilt list holds in the same order, so a replay is bit-identical without it. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "rf_instance.h"

#define RF_STATE_VERSION 2u
static const unsigned char MAGIC[8] = {'R', 'F', 'S', 'T', 'A', 'T', 'E', 0};

static uint32_t crc32(const unsigned char *data, size_t size) {
    uint32_t table[256];
    for (uint32_t k = 0; k < 256; ++k) {
        uint32_t c = k;
        for (int b = 0; b < 8; ++b) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        table[k] = c;
    }
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < size; ++i) crc = table[(crc ^ data[i]) & 0xFFu] ^ (crc >> 8);
    return crc ^ 0xFFFFFFFFu;
}

typedef struct {
    unsigned char *out;
    const unsigned char *in;
    size_t pos, size;
} cursor;

static void put_u32(cursor *w, uint32_t x) {
    for (int b = 0; b < 4; ++b) w->out[w->pos++] = (unsigned char)(x >> (8 * b));
}

static void put_f64(cursor *w, double x) {
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    for (int b = 0; b < 8; ++b) w->out[w->pos++] = (unsigned char)(bits >> (8 * b));
}

static void put_bytes(cursor *w, const void *data, size_t n) {
    memcpy(w->out + w->pos, data, n);
    w->pos += n;
}

static uint32_t get_u32(cursor *r) {
    uint32_t x = 0;
    for (int b = 0; b < 4; ++b) x |= (uint32_t)r->in[r->pos++] << (8 * b);
    return x;
}

static double get_f64(cursor *r) {
    uint64_t bits = 0;
    for (int b = 0; b < 8; ++b) bits |= (uint64_t)r->in[r->pos++] << (8 * b);
    double x;
    memcpy(&x, &bits, sizeof x);
    return x;
}

static size_t fixed_size(size_t guid_len, size_t message_len) {
    const rf_model *md = &rf_model_data;
    size_t n = (size_t)md->n_robots;
    return 8 + 4 + 4 + guid_len + 3 * 4 + 5 * 4 + 10 * 8 + 4 + 3 * 8 * RF_REFERENCE_SAMPLES + 4 + message_len +
           8 * (size_t)md->n_variables + 3 * 2 * n * 8 + n + 4;
}

size_t rf_state_size(const rf_instance *c) {
    return fixed_size(strlen(rf_model_data.guid), strlen(c->failed_message));
}

void rf_state_write(const rf_instance *c, unsigned char *out) {
    const rf_model *md = &rf_model_data;
    const rf_engine *e = c->engine;
    size_t n = (size_t)md->n_robots, guid_len = strlen(md->guid), message_len = strlen(c->failed_message);
    cursor w = {out, NULL, 0, 0};
    put_bytes(&w, MAGIC, sizeof MAGIC);
    put_u32(&w, RF_STATE_VERSION);
    put_u32(&w, (uint32_t)guid_len);
    put_bytes(&w, md->guid, guid_len);
    put_u32(&w, (uint32_t)md->n_robots);
    put_u32(&w, 2u);
    put_u32(&w, (uint32_t)md->n_variables);
    put_u32(&w, (uint32_t)c->phase);
    put_u32(&w, (uint32_t)c->started);
    put_u32(&w, (uint32_t)c->dirty);
    put_u32(&w, (uint32_t)c->failed);
    put_u32(&w, (uint32_t)e->external);
    double scalars[10] = {c->start_time, e->time, c->last_good_time, e->ext_time, e->ext_p[0], e->ext_p[1],
                          e->ext_v[0], e->ext_v[1], e->ext_a[0], e->ext_a[1]};
    for (int k = 0; k < 10; ++k) put_f64(&w, scalars[k]);
    put_u32(&w, (uint32_t)c->n_samples);
    for (int k = 0; k < RF_REFERENCE_SAMPLES; ++k) {
        put_f64(&w, c->sample_time[k]);
        put_f64(&w, c->sample_position[k][0]);
        put_f64(&w, c->sample_position[k][1]);
    }
    put_u32(&w, (uint32_t)message_len);
    put_bytes(&w, c->failed_message, message_len);
    for (int vr = 0; vr < md->n_variables; ++vr) put_f64(&w, c->values[vr]);
    for (size_t k = 0; k < 2 * n; ++k) put_f64(&w, e->q[k]);
    for (size_t k = 0; k < 2 * n; ++k) put_f64(&w, e->v[k]);
    for (size_t k = 0; k < 2 * n; ++k) put_f64(&w, e->th[k]);
    put_bytes(&w, e->active, n);
    put_u32(&w, crc32(out, w.pos));
}

#define REFUSE(...) do { snprintf(err, err_len, __VA_ARGS__); return -1; } while (0)

/* c == NULL: check only. Nothing of c changes unless every check passes. */
int rf_state_read(rf_instance *c, const unsigned char *data, size_t size, char *err, size_t err_len) {
    const rf_model *md = &rf_model_data;
    size_t n = (size_t)md->n_robots, guid_len = strlen(md->guid);
    size_t header = 8 + 4 + 4;
    if (data == NULL || size < header)
        REFUSE("not a regionform native FMU state: %lu bytes, a state has at least %lu", (unsigned long)size, (unsigned long)fixed_size(guid_len, 0));
    cursor r = {NULL, data, 0, size};
    if (memcmp(data, MAGIC, sizeof MAGIC) != 0)
        REFUSE("not a regionform native FMU state (magic bytes differ)");
    r.pos = sizeof MAGIC;
    uint32_t version = get_u32(&r);
    if (version != RF_STATE_VERSION)
        REFUSE("state format version %u, this FMU reads version %u", (unsigned)version, RF_STATE_VERSION);
    uint32_t stored_guid_len = get_u32(&r);
    if (stored_guid_len > 256 || r.pos + stored_guid_len + 12 > size)
        REFUSE("truncated state: %lu bytes end inside its header", (unsigned long)size);
    if (stored_guid_len != guid_len || memcmp(data + r.pos, md->guid, guid_len) != 0)
        REFUSE("state of another build: GUID %.*s, this FMU is %s", (int)stored_guid_len,
               (const char *)(data + r.pos), md->guid);
    r.pos += guid_len;
    uint32_t robots = get_u32(&r), dim = get_u32(&r), variables = get_u32(&r);
    if (robots != (uint32_t)md->n_robots) REFUSE("state for %u robots, this FMU holds %d", (unsigned)robots, md->n_robots);
    if (dim != 2u) REFUSE("state of dimension %u, this FMU is planar (2)", (unsigned)dim);
    if (variables != (uint32_t)md->n_variables)
        REFUSE("state with %u variables, this FMU has %d", (unsigned)variables, md->n_variables);
    size_t samples_at = r.pos + 5 * 4 + 10 * 8, message_at = samples_at + 4 + 3 * 8 * RF_REFERENCE_SAMPLES;
    if (message_at + 4 > size) REFUSE("truncated state: %lu bytes, expected at least %lu", (unsigned long)size, (unsigned long)(message_at + 4));
    cursor peek = {NULL, data, samples_at, size};
    uint32_t n_samples = get_u32(&peek);
    peek.pos = message_at;
    uint32_t message_len = get_u32(&peek);
    if (message_len >= RF_MESSAGE_LEN) REFUSE("state message length %u exceeds %d", (unsigned)message_len, RF_MESSAGE_LEN - 1);
    size_t expected = fixed_size(guid_len, message_len);
    if (size != expected) REFUSE("%s state: %lu bytes, expected %lu", size < expected ? "truncated" : "overlong", (unsigned long)size, (unsigned long)expected);
    cursor tail = {NULL, data, size - 4, size};
    uint32_t stored_crc = get_u32(&tail), computed = crc32(data, size - 4);
    if (stored_crc != computed)
        REFUSE("checksum mismatch (stored %08x, computed %08x): the state is corrupted", (unsigned)stored_crc, (unsigned)computed);
    uint32_t phase = get_u32(&r), started = get_u32(&r), dirty = get_u32(&r), failed = get_u32(&r), external = get_u32(&r);
    if (phase > RF_TERMINATED || started > 1 || dirty > 1 || failed > 1 || external > 1 ||
        n_samples > RF_REFERENCE_SAMPLES)
        REFUSE("state flags out of range (phase %u)", (unsigned)phase);
    if (c == NULL) return 0;

    rf_engine *e = c->engine;
    double scalars[10];
    for (int k = 0; k < 10; ++k) scalars[k] = get_f64(&r);
    r.pos += 4;  /* number of samples, read above */
    c->n_samples = (int)n_samples;
    for (int k = 0; k < RF_REFERENCE_SAMPLES; ++k) {
        c->sample_time[k] = get_f64(&r);
        c->sample_position[k][0] = get_f64(&r);
        c->sample_position[k][1] = get_f64(&r);
    }
    r.pos += 4;  /* message length, read above */
    memcpy(c->failed_message, data + r.pos, message_len);
    c->failed_message[message_len] = '\0';
    r.pos += message_len;
    for (int vr = 0; vr < md->n_variables; ++vr) c->values[vr] = get_f64(&r);
    for (size_t k = 0; k < 2 * n; ++k) e->q[k] = get_f64(&r);
    for (size_t k = 0; k < 2 * n; ++k) e->v[k] = get_f64(&r);
    for (size_t k = 0; k < 2 * n; ++k) e->th[k] = get_f64(&r);
    for (size_t k = 0; k < n; ++k) e->active[k] = data[r.pos++] ? 1 : 0;
    c->phase = (int)phase;
    c->started = (int)started;
    c->failed = (int)failed;
    c->start_time = scalars[0];
    e->time = scalars[1];
    c->last_good_time = scalars[2];
    e->external = (int)external;
    e->ext_time = scalars[3];
    for (int k = 0; k < 2; ++k) {
        e->ext_p[k] = scalars[4 + k];
        e->ext_v[k] = scalars[6 + k];
        e->ext_a[k] = scalars[8 + k];
    }
    rf_engine_refresh_members(e);  /* and a fresh pair list at the next step */
    c->stale = 1;
    c->dirty = 1;
    if (started) {
        char reason[RF_MESSAGE_LEN];
        /* the constants come from the parameter values; a pending tunable change stays pending */
        if (rf_configure_from_values(c, reason, sizeof reason) != 0 && !dirty)
            REFUSE("the state's parameters are invalid: %s", reason);
        c->dirty = (int)dirty;
    }
    return 0;
}
