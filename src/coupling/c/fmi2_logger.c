/* The FMI 2.0 logger callback is variadic (printf-style: `message` is a format and its
 * arguments follow), which Rust cannot define. This shim formats the message and hands the text
 * to cusp's logger (`cusp_fmi2_log`, in coupling/fmi.rs). Messages longer than the buffer are
 * cut at 4 KiB, which is said in the text. */
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

extern void cusp_fmi2_log(void *env, const char *instance, int status, const char *category, const char *text);

void cusp_fmi2_logger(void *env, const char *instance, int status, const char *category, const char *message, ...) {
    char buf[4096];
    if (!message) {
        cusp_fmi2_log(env, instance, status, category, "");
        return;
    }
    va_list ap;
    va_start(ap, message);
    int n = vsnprintf(buf, sizeof buf, message, ap);
    va_end(ap);
    if (n < 0) {
        /* A format the C library cannot use: keep the format itself. */
        cusp_fmi2_log(env, instance, status, category, message);
        return;
    }
    if ((size_t)n >= sizeof buf) {
        const char *cut = " [message cut at 4 KiB]";
        memcpy(buf + sizeof buf - strlen(cut) - 1, cut, strlen(cut) + 1);
    }
    cusp_fmi2_log(env, instance, status, category, buf);
}
