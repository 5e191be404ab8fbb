/* The fmi2CallbackLogger that an imported FMU calls: printf-style and variadic, which stable
 * Rust cannot define. It formats the message and hands it to the Rust sink in the
 * environment pointer that fmi2Instantiate was given. */
#include <stdarg.h>
#include <stdio.h>

typedef struct {
    void (*sink)(void *data, int status, const char *category, const char *message);
    void *data;
} cosim_log_env;

void cosim_fmi2_logger(void *env, const char *instance, int status, const char *category,
                       const char *format, ...) {
    char message[4096];
    va_list args;
    (void)instance;
    if (env == NULL) {
        return;
    }
    va_start(args, format);
    vsnprintf(message, sizeof message, format != NULL ? format : "", args);
    va_end(args);
    cosim_log_env *e = (cosim_log_env *)env;
    if (e->sink != NULL) {
        e->sink(e->data, status, category != NULL ? category : "", message);
    }
}
