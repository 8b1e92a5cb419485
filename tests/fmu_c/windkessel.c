/* A three-element Windkessel as a co-simulation FMU, written the way a third party writes one:
 * its own variable names (input `inflow`, output `pressure`), SI units (m3/s, Pa), its own
 * integrator (the exact solution of the RC part for an inflow held over each step) and no code
 * shared with cusp. Built by the tests with `cc -shared -fPIC`; `-DFMI3` gives the FMI 3.0
 * co-simulation API, without it FMI 2.0.
 *
 *   pressure = p_c + R_p * inflow,   C dp_c/dt = inflow - (p_c - P_d) / R_d
 *
 * Value references: 0 inflow, 1 pressure, 2 R_p, 3 C, 4 R_d, 5 P_d, 6 p0, 7 fail_at, 8 p_c.
 * `fail_at` >= 0 makes the step that passes that time return Error with a logged message (how a
 * model reports that it cannot go on); its start value is -1 (never), or -DFAIL_AT=<s>.
 * -DNEEDS_PYTHON makes the binary refer to a libpython symbol, as an FMU that embeds Python does. The FMI types are declared here; nothing else is needed. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define NVARS 9

#ifdef NEEDS_PYTHON
/* What a binary that embeds Python (as PythonFMU's do) refers to: resolved only where the
 * process has libpython loaded. */
extern char _Py_NoneStruct;
void *windkessel_python_none(void) { return &_Py_NoneStruct; }
#endif

typedef struct {
    double v[NVARS];
    int initialized;
} State;

typedef struct {
    State s;
    char name[64];
    void *env;
    void *logger;
} Instance;

static void defaults(State *s) {
    memset(s, 0, sizeof *s);
    s->v[2] = 8366980.0;      /* R_p, Pa.s/m3 (83.6698 dyn.s/cm5) */
    s->v[3] = 1.67055e-8;     /* C, m3/Pa (1.67055e-3 cm5/dyn) */
    s->v[4] = 128764600.0;    /* R_d, Pa.s/m3 (1287.646 dyn.s/cm5) */
    s->v[5] = 0.0;            /* P_d, Pa */
    s->v[6] = 12532.302592;   /* p0, Pa (94 mmHg) */
#ifdef FAIL_AT
    s->v[7] = FAIL_AT;        /* fail_at, s */
#else
    s->v[7] = -1.0;           /* fail_at, s: never */
#endif
}

static void outputs(State *s) { s->v[1] = s->v[8] + s->v[2] * s->v[0]; }

/* Advance p_c over h with the inflow held; 0 on success. */
static int advance(State *s, double h) {
    double pinf = s->v[5] + s->v[4] * s->v[0];
    double tau = s->v[4] * s->v[3];
    s->v[8] = pinf + (s->v[8] - pinf) * exp(-h / tau);
    outputs(s);
    return isfinite(s->v[1]) ? 0 : 1;
}

#ifndef FMI3
/* ------------------------------------------------------------------ FMI 2.0 co-simulation */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define GUID "{5b0c2a6e-9d1f-4c43-a7a0-2f1d3c8e9b41}"

static void say(Instance *in, fmi2Status st, const char *msg) {
    fmi2CallbackLogger log = (fmi2CallbackLogger)in->logger;
    if (log) log(in->env, in->name, st, st >= fmi2Error ? "logStatusError" : "logAll", msg);
}

const char *fmi2GetTypesPlatform(void) { return "default"; }
const char *fmi2GetVersion(void) { return "2.0"; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *f, fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources; (void)visible; (void)logging;
    if (!f || type != fmi2CoSimulation) return NULL;
    if (!guid || strcmp(guid, GUID) != 0) {
        if (f->logger) f->logger(f->componentEnvironment, name, fmi2Error, "logStatusError", "windkessel: wrong GUID");
        return NULL;
    }
    Instance *in = calloc(1, sizeof *in);
    if (!in) return NULL;
    snprintf(in->name, sizeof in->name, "%s", name ? name : "windkessel");
    in->env = f->componentEnvironment;
    in->logger = (void *)f->logger;
    defaults(&in->s);
    return in;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) { (void)c; (void)on; (void)n; (void)cats; return fmi2OK; }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_defined, fmi2Real stop) {
    (void)c; (void)tol_defined; (void)tol; (void)t0; (void)stop_defined; (void)stop;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *in = c;
    in->s.v[8] = in->s.v[6];
    in->s.initialized = 1;
    outputs(&in->s);
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) {
    Instance *in = c;
    defaults(&in->s);
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Instance *in = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVARS || vr[i] == 1 || vr[i] == 8) {
            say(in, fmi2Error, "windkessel: fmi2SetReal of a variable that cannot be set");
            return fmi2Error;
        }
        in->s.v[vr[i]] = v[i];
    }
    if (in->s.initialized) outputs(&in->s);
    return fmi2OK;
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Instance *in = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVARS) return fmi2Error;
        v[i] = in->s.v[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    Instance *in = c;
    (void)no_prior;
    if (in->s.v[7] >= 0.0 && t + h > in->s.v[7]) {
        /* FMI 2.0's logger is printf-style: the host formats the arguments. */
        fmi2CallbackLogger log = (fmi2CallbackLogger)in->logger;
        if (log) log(in->env, in->name, fmi2Error, "logStatusError", "windkessel: the capacitor ruptured at t = %.6f s (fail_at = %.6f s)", t + h, in->s.v[7]);
        return fmi2Error;
    }
    return advance(&in->s, h) ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) {
    Instance *in = c;
    if (!*st) *st = malloc(sizeof(State));
    if (!*st) return fmi2Error;
    memcpy(*st, &in->s, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) {
    Instance *in = c;
    if (!st) return fmi2Error;
    memcpy(&in->s, st, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) {
    (void)c;
    if (st) { free(*st); *st = NULL; }
    return fmi2OK;
}

#else
/* ------------------------------------------------------------------ FMI 3.0 co-simulation */
#include <stdbool.h>
#include <stdint.h>
typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef double fmi3Float64;
typedef bool fmi3Boolean;
typedef const char *fmi3String;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String, fmi3String);
typedef void (*fmi3IntermediateUpdateCallback)(void);

#define TOKEN "{5b0c2a6e-9d1f-4c43-a7a0-2f1d3c8e9b41}"

static void say(Instance *in, fmi3Status st, const char *msg) {
    fmi3LogMessageCallback log = (fmi3LogMessageCallback)in->logger;
    if (log) log(in->env, st, st >= fmi3Error ? "logStatusError" : "logAll", msg);
}

const char *fmi3GetVersion(void) { return "3.0"; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean event_mode, fmi3Boolean early_return,
                                         const fmi3ValueReference required[], size_t n_required,
                                         fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback update) {
    (void)resources; (void)visible; (void)logging; (void)event_mode; (void)early_return; (void)required; (void)n_required; (void)update;
    if (!token || strcmp(token, TOKEN) != 0) {
        if (log) log(env, fmi3Error, "logStatusError", "windkessel: wrong instantiation token");
        return NULL;
    }
    Instance *in = calloc(1, sizeof *in);
    if (!in) return NULL;
    snprintf(in->name, sizeof in->name, "%s", name ? name : "windkessel");
    in->env = env;
    in->logger = (void *)log;
    defaults(&in->s);
    return in;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tol_defined, fmi3Float64 tol, fmi3Float64 t0, fmi3Boolean stop_defined, fmi3Float64 stop) {
    (void)c; (void)tol_defined; (void)tol; (void)t0; (void)stop_defined; (void)stop;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    Instance *in = c;
    in->s.v[8] = in->s.v[6];
    in->s.initialized = 1;
    outputs(&in->s);
    return fmi3OK;
}
fmi3Status fmi3Terminate(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) {
    Instance *in = c;
    defaults(&in->s);
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    Instance *in = c;
    if (nv != n) return fmi3Error;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVARS || vr[i] == 1 || vr[i] == 8) {
            say(in, fmi3Error, "windkessel: fmi3SetFloat64 of a variable that cannot be set");
            return fmi3Error;
        }
        in->s.v[vr[i]] = v[i];
    }
    if (in->s.initialized) outputs(&in->s);
    return fmi3OK;
}
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    Instance *in = c;
    if (nv != n) return fmi3Error;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVARS) return fmi3Error;
        v[i] = in->s.v[vr[i]];
    }
    return fmi3OK;
}
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_prior, fmi3Boolean *event_needed,
                      fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last) {
    Instance *in = c;
    (void)no_prior;
    *event_needed = false;
    *terminate = false;
    *early = false;
    *last = t + h;
    if (in->s.v[7] >= 0.0 && t + h > in->s.v[7]) {
        char msg[160];
        snprintf(msg, sizeof msg, "windkessel: the capacitor ruptured at t = %.6f s (fail_at = %.6f s)", t + h, in->s.v[7]);
        say(in, fmi3Error, msg);
        return fmi3Error;
    }
    return advance(&in->s, h) ? fmi3Error : fmi3OK;
}
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *st) {
    Instance *in = c;
    if (!*st) *st = malloc(sizeof(State));
    if (!*st) return fmi3Error;
    memcpy(*st, &in->s, sizeof(State));
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState st) {
    Instance *in = c;
    if (!st) return fmi3Error;
    memcpy(&in->s, st, sizeof(State));
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *st) {
    (void)c;
    if (st) { free(*st); *st = NULL; }
    return fmi3OK;
}
#endif
