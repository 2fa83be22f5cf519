/* The log line both C test hosts (host.c, host_win64.c) write for an FMU's logger callback. */
#ifndef HOST_LOG_H
#define HOST_LOG_H

#include <stdarg.h>
#include <stdio.h>

#include "fmi2Functions.h"

/* One message to stderr as "LOG status=S category=C instance=I: message" (parsed by the tests). */
static void write_log_line(fmi2String instance, fmi2Status status, fmi2String category,
                           fmi2String message, va_list args) {
    char text[16384];
    vsnprintf(text, sizeof text, message, args);
    fprintf(stderr, "LOG status=%d category=%s instance=%s: %s\n", (int)status,
            category ? category : "", instance ? instance : "", text);
    fflush(stderr);
}

#endif
