/* A small engine control system as an FMI co-simulation FMU, for enginesim's tests: a PI
 * speed governor on speed_a and a PI rail pressure controller on rail_p_a. It cannot
 * start the engine (no start sequence): it governs a running one.
 *
 * Built by tests/fmu/build.py with the FMI headers fmpy ships, as FMI 2.0 (default) or
 * FMI 3.0 (-DFMI3). Sizes: -DN_CYL, -DN_INJ (injectors per cylinder), -DN_PUMP.
 * Test variants, by the defaults of two parameters: -DCRASH_ABOVE_RPM=n (a segfault in doStep
 * from t = 1 s on where the setpoint is above n rpm) and -DERROR_ABOVE_RPM=n (doStep returns
 * Error, with a log line, where the setpoint is above n rpm); -1: never.
 *
 * Value references: inputs 0 speed_a (rpm), 1 rail_p_a (bar), 2 rcs_speed_setpoint_rpm;
 * parameters 10.. (see PARAMS); outputs 100 + k: inj_dur_<c>_<i> (s), cylinder-major,
 * then fcv_pct_<p> (%).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef FMI3
#include "fmi3Functions.h"
#define OK fmi3OK
#define ERR fmi3Error
typedef fmi3Status Status;
typedef fmi3ValueReference VR;
#else
#include "fmi2Functions.h"
#define OK fmi2OK
#define ERR fmi2Error
typedef fmi2Status Status;
typedef fmi2ValueReference VR;
#endif

#ifndef N_CYL
#define N_CYL 6
#endif
#ifndef N_INJ
#define N_INJ 2
#endif
#ifndef N_PUMP
#define N_PUMP 2
#endif

#ifndef CRASH_ABOVE_RPM
#define CRASH_ABOVE_RPM -1.0
#endif
#ifndef ERROR_ABOVE_RPM
#define ERROR_ABOVE_RPM -1.0
#endif

#define N_OUT (N_CYL * N_INJ + N_PUMP)
enum { P_KP, P_KI, P_KP_RAIL, P_KI_RAIL, P_RAIL_SET, P_RATED, P_DUR0, P_DUR_FUEL, P_CRASH, P_ERROR, N_PAR };
static const double DEFAULTS[N_PAR] = {4.0, 1.0, 0.3, 1.5, 900.0, 97.0, 0.5e-3, 33.0e-3, CRASH_ABOVE_RPM,
                                       ERROR_ABOVE_RPM};

typedef struct {
    double in[3];          /* speed_a rpm, rail_p_a bar, setpoint rpm */
    double par[N_PAR];
    double out[N_OUT];
    double gov_i, rail_i;  /* integrators: fuel (fraction of rated), FCV % */
    int started;
    char name[64];
#ifdef FMI3
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
#else
    const fmi2CallbackFunctions *cb;
#endif
} ECS;

static void say(ECS *s, const char *msg) {
#ifdef FMI3
    if (s->log) s->log(s->env, fmi3Error, "logStatusError", msg);
#else
    if (s->cb && s->cb->logger) s->cb->logger(s->cb->componentEnvironment, s->name, fmi2Error, "logStatusError", "%s", msg);
#endif
}

static double clamp(double x, double lo, double hi) { return x < lo ? lo : x > hi ? hi : x; }

static ECS *create(const char *name) {
    ECS *s = calloc(1, sizeof(ECS));
    if (!s) return NULL;
    memcpy(s->par, DEFAULTS, sizeof(DEFAULTS));
    strncpy(s->name, name ? name : "ecs", sizeof(s->name) - 1);
    return s;
}

/* one ECS period of length h ending at t + h, on the inputs just set */
static Status step(ECS *s, double t, double h) {
    double *p = s->par;
    double speed = s->in[0], rail = s->in[1], set = s->in[2];
    if (p[P_CRASH] > 0.0 && set > p[P_CRASH] && t >= 1.0) {
        volatile int *nowhere = NULL;
        *nowhere = 1;                       /* the crash the test wants */
    }
    if (p[P_ERROR] > 0.0 && set > p[P_ERROR]) {
        char msg[128];
        snprintf(msg, sizeof msg, "setpoint %.1f rpm above this ECS's limit of %.1f rpm", set, p[P_ERROR]);
        say(s, msg);
        return ERR;
    }
    if (isnan(set)) set = speed;            /* no setpoint yet: hold the speed */
    double rel = speed / p[P_RATED];
    if (!s->started) {                      /* a warm start: propeller-law fuel at this speed */
        s->gov_i = clamp(rel * rel, 0.0, 1.0);
        s->rail_i = 50.0;
        s->started = 1;
    }
    double e = (set - speed) / p[P_RATED];
    double fuel = clamp(s->gov_i + p[P_KP] * e, 0.0, 1.1);
    s->gov_i = clamp(s->gov_i + p[P_KI] * e * h, 0.0, 1.1);
    double dur = fuel > 0.0 ? p[P_DUR0] + p[P_DUR_FUEL] * fuel : 0.0;
    double er = p[P_RAIL_SET] - rail;
    double fcv = clamp(s->rail_i + p[P_KP_RAIL] * er, 0.0, 100.0);
    s->rail_i = clamp(s->rail_i + p[P_KI_RAIL] * er * h, 0.0, 100.0);
    for (int k = 0; k < N_CYL * N_INJ; k++) s->out[k] = dur;
    for (int k = 0; k < N_PUMP; k++) s->out[N_CYL * N_INJ + k] = fcv;
    return OK;
}

static Status get(ECS *s, const VR vr[], size_t n, double v[]) {
    for (size_t k = 0; k < n; k++) {
        if (vr[k] < 3) v[k] = s->in[vr[k]];
        else if (vr[k] >= 10 && vr[k] < 10 + N_PAR) v[k] = s->par[vr[k] - 10];
        else if (vr[k] >= 100 && vr[k] < 100 + N_OUT) v[k] = s->out[vr[k] - 100];
        else return ERR;
    }
    return OK;
}

static Status set(ECS *s, const VR vr[], size_t n, const double v[]) {
    for (size_t k = 0; k < n; k++) {
        if (vr[k] < 3) s->in[vr[k]] = v[k];
        else if (vr[k] >= 50 && vr[k] < 60) continue;     /* spare inputs: unused */
        else if (vr[k] >= 10 && vr[k] < 10 + N_PAR) s->par[vr[k] - 10] = v[k];
        else return ERR;
    }
    return OK;
}

#ifdef FMI3
/* ------------------------------------------------------------------ FMI 3.0 */
const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance i, fmi3Boolean on, size_t n, const fmi3String c[]) { return OK; }
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference req[],
                                         size_t nreq, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback upd) {
    ECS *s = create(name);
    if (s) { s->env = env; s->log = log; }
    return s;
}
void fmi3FreeInstance(fmi3Instance i) { free(i); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance i, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean sd, fmi3Float64 t1) { return OK; }
fmi3Status fmi3ExitInitializationMode(fmi3Instance i) { return OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance i) { return OK; }
fmi3Status fmi3Terminate(fmi3Instance i) { return OK; }
fmi3Status fmi3Reset(fmi3Instance i) { return OK; }
fmi3Status fmi3GetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    return get(i, vr, n, v);
}
fmi3Status fmi3SetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[],
                          size_t nv) {
    return set(i, vr, n, v);
}
fmi3Status fmi3DoStep(fmi3Instance i, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *event,
                      fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last) {
    *event = fmi3False; *terminate = fmi3False; *early = fmi3False; *last = t + h;
    return step(i, t, h);
}
#else
/* ------------------------------------------------------------------ FMI 2.0 */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (type != fmi2CoSimulation) return NULL;
    ECS *s = create(name);
    if (s) s->cb = cb;
    return s;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1) { return OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return OK; }
fmi2Status fmi2Reset(fmi2Component c) { return OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    return get(c, vr, n, v);
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    return set(c, vr, n, v);
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) { return step(c, t, h); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { *v = fmi2OK; return OK; }
#endif
