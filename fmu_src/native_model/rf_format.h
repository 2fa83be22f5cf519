/* One-line parameter messages of the native runtime, in the wording of regionform's Python
 * validators: Python's repr() of floats and lists, so a value prints as the scenario
 * checker prints it. Header-only (static inline) so that every file including it stays
 * self-contained; private to rf_geometry.c and rf_paths.c. */
#ifndef RF_FORMAT_H
#define RF_FORMAT_H

#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Writes the formatted message into err (when given) and returns -1. */
static inline int rf_fail(char *err, size_t err_len, const char *fmt, ...)
{
    if (err != NULL && err_len > 0) {
        va_list args;
        va_start(args, fmt);
        vsnprintf(err, err_len, fmt, args);
        va_end(args);
    }
    return -1;
}

/* Python's repr(float): the shortest digits that read back as x, fixed notation for
 * decimal exponents -4..15 (with ".0" when integral), else d.ddde+XX. */
static inline void rf_repr_double(double x, char *out, size_t len)
{
    char buf[40], digits[20];
    const char *c, *e;
    int precision, exponent, n_digits = 0, k;
    size_t used = 0;
    if (len == 0) return;
    if (isnan(x)) { snprintf(out, len, "nan"); return; }
    if (isinf(x)) { snprintf(out, len, x < 0 ? "-inf" : "inf"); return; }
    for (precision = 1; precision < 17; ++precision) {
        snprintf(buf, sizeof buf, "%.*e", precision - 1, x);
        if (strtod(buf, NULL) == x) break;
    }
    snprintf(buf, sizeof buf, "%.*e", precision - 1, x);
    e = strchr(buf, 'e');
    for (c = buf; c < e; ++c)
        if (*c >= '0' && *c <= '9') digits[n_digits++] = *c;
    exponent = atoi(e + 1);
    while (n_digits > 1 && digits[n_digits - 1] == '0') --n_digits;
#define RF_PUT(ch) do { if (used + 1 < len) out[used++] = (ch); } while (0)
    if (buf[0] == '-') RF_PUT('-');
    if (exponent >= -4 && exponent < 16) {
        if (exponent < 0) {
            RF_PUT('0'); RF_PUT('.');
            for (k = 0; k < -exponent - 1; ++k) RF_PUT('0');
            for (k = 0; k < n_digits; ++k) RF_PUT(digits[k]);
        } else {
            for (k = 0; k <= exponent; ++k) RF_PUT(k < n_digits ? digits[k] : '0');
            RF_PUT('.');
            if (n_digits > exponent + 1)
                for (k = exponent + 1; k < n_digits; ++k) RF_PUT(digits[k]);
            else
                RF_PUT('0');
        }
        out[used] = '\0';
    } else {
        RF_PUT(digits[0]);
        if (n_digits > 1) {
            RF_PUT('.');
            for (k = 1; k < n_digits; ++k) RF_PUT(digits[k]);
        }
        out[used] = '\0';
        snprintf(out + used, len - used, "e%c%02d", exponent < 0 ? '-' : '+', abs(exponent));
    }
#undef RF_PUT
}

/* "[a, b, ...]" as Python prints a list of floats; appended to out (which holds a string). */
static inline void rf_repr_list(const double *values, int count, char *out, size_t len)
{
    char item[40];
    size_t used = strlen(out);
    int k;
    for (k = 0; k < count; ++k) {
        rf_repr_double(values[k], item, sizeof item);
        if (used < len) snprintf(out + used, len - used, "%s%s", k == 0 ? "[" : ", ", item);
        used = strlen(out);
    }
    if (used < len) snprintf(out + used, len - used, count == 0 ? "[]" : "]");
}

#endif
