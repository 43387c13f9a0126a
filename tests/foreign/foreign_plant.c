/*
 * A small "foreign" plant FMU written in C against the FMI 2.0 headers that
 * fmpy ships (fmpy/c-code). It stands for a plant exported by another tool:
 * its variable names are unlike the project's (angle_i, rate_i, torque_i,
 * tip_x_i, tip_y_i, length_i, angle_i_init, rate_i_init).
 *
 * Model (NLINKS joints, compile with -DNLINKS=n): a chain of unit-inertia
 * joints without gravity, integrated exactly over a communication step with
 * the torques held:
 *     angle_1'' = 0                      (passive, unactuated)
 *     angle_i'' = torque_i, i = 2..N     (double integrators)
 *     angle(t+h) = angle + h rate + h^2/2 torque,  rate(t+h) = rate + h torque.
 * tip_x_i, tip_y_i: distal end of link i of a planar chain pinned at the
 * origin, link j along (-sin theta_j, cos theta_j), theta_j = angle_1 + ... + angle_j.
 *
 * Compiled with -DFMI3 it is an FMI 3.0 co-simulation FMU instead (the subset of the API
 * a fixed-step master uses; the same model and names).
 *
 * Fault injection for the tests: a torque with |torque_i| > torque_limit makes
 * fmi2DoStep log an error and return fmi2Error; after t > nan_after (if >= 0)
 * the outputs angle_i become NaN.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef FMI3
#include "fmi3Functions.h"
#else
#include "fmi2Functions.h"
#endif

#ifndef NLINKS
#define NLINKS 4
#endif
#define N NLINKS

/* value references */
#define VR_ANGLE(i) ((i) - 1)
#define VR_RATE(i) (N + (i) - 1)
#define VR_TORQUE(i) (2 * N + (i) - 2) /* i = 2..N */
#define VR_TIPX(i) (3 * N + (i) - 1)
#define VR_TIPY(i) (4 * N + (i) - 1)
#define VR_LENGTH(i) (5 * N + (i) - 1)
#define VR_ANGLE0(i) (6 * N + (i) - 1)
#define VR_RATE0(i) (7 * N + (i) - 1)
#define VR_TORQUE_LIMIT (8 * N)
#define VR_NAN_AFTER (8 * N + 1)
#define N_VR (8 * N + 2)

typedef struct {
    double angle[N], rate[N], torque[N], length[N], angle0[N], rate0[N];
    double torque_limit, nan_after, time;
    int initialized;
#ifdef FMI3
    fmi3LogMessageCallback log3;
    fmi3InstanceEnvironment env3;
#else
    fmi2CallbackFunctions cb;
#endif
    char name[128];
} Model;

static void logmsg(Model *m, int status, const char *category, const char *msg) {
#ifdef FMI3
    if (m->log3) m->log3(m->env3, (fmi3Status)status, category, msg);
#else
    if (m->cb.logger) m->cb.logger(m->cb.componentEnvironment, m->name, (fmi2Status)status, category, "%s", msg);
#endif
}

static void defaults(Model *m) {
    int i;
    for (i = 0; i < N; i++) {
        m->length[i] = 0.5;
        m->angle0[i] = 0.0;
        m->rate0[i] = 0.0;
        m->torque[i] = 0.0;
    }
    m->torque_limit = 1e6;
    m->nan_after = -1.0;
    m->time = 0.0;
    m->initialized = 0;
}

static void start(Model *m) {
    int i;
    for (i = 0; i < N; i++) {
        m->angle[i] = m->angle0[i];
        m->rate[i] = m->rate0[i];
    }
}

static void tips(const Model *m, double *x, double *y) {
    double theta = 0.0, px = 0.0, py = 0.0;
    int i;
    for (i = 0; i < N; i++) {
        theta += m->angle[i];
        px += -m->length[i] * sin(theta);
        py += m->length[i] * cos(theta);
        x[i] = px;
        y[i] = py;
    }
}

static double *ref(Model *m, unsigned int vr) {
    if (vr < (unsigned int)N) return &m->angle[vr];
    if (vr < (unsigned int)(2 * N)) return &m->rate[vr - N];
    if (vr < (unsigned int)(3 * N - 1)) return &m->torque[vr - 2 * N + 1];
    if (vr >= (unsigned int)(5 * N) && vr < (unsigned int)(6 * N)) return &m->length[vr - 5 * N];
    if (vr >= (unsigned int)(6 * N) && vr < (unsigned int)(7 * N)) return &m->angle0[vr - 6 * N];
    if (vr >= (unsigned int)(7 * N) && vr < (unsigned int)(8 * N)) return &m->rate0[vr - 7 * N];
    if (vr == VR_TORQUE_LIMIT) return &m->torque_limit;
    if (vr == VR_NAN_AFTER) return &m->nan_after;
    return NULL;
}

#ifndef FMI3
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    Model *m;
    (void)guid; (void)res; (void)visible; (void)logging;
    if (type != fmi2CoSimulation) return NULL;
    m = (Model *)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->cb = *cb;
    strncpy(m->name, name ? name : "foreign_chain", sizeof(m->name) - 1);
    defaults(m);
    start(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stopDef, fmi2Real stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((Model *)c)->time = t0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    start((Model *)c);
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Model *m = (Model *)c;
    start(m);
    m->initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    Model *m = (Model *)c;
    defaults(m);
    start(m);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Model *m = (Model *)c;
    double x[N], y[N];
    size_t k;
    tips(m, x, y);
    for (k = 0; k < nvr; k++) {
        fmi2ValueReference r = vr[k];
        if (r >= (fmi2ValueReference)(3 * N) && r < (fmi2ValueReference)(4 * N)) {
            value[k] = x[r - 3 * N];
        } else if (r >= (fmi2ValueReference)(4 * N) && r < (fmi2ValueReference)(5 * N)) {
            value[k] = y[r - 4 * N];
        } else {
            double *p = ref(m, r);
            if (!p) {
                logmsg(m, 3, "logStatusError", "fmi2GetReal: unknown value reference");
                return fmi2Error;
            }
            value[k] = *p;
            if (r < (fmi2ValueReference)N && m->nan_after >= 0.0 && m->time > m->nan_after) value[k] = NAN;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Model *m = (Model *)c;
    size_t k;
    for (k = 0; k < nvr; k++) {
        double *p;
        if (vr[k] < (fmi2ValueReference)(2 * N) || (vr[k] >= (fmi2ValueReference)(3 * N) &&
                                                    vr[k] < (fmi2ValueReference)(5 * N))) {
            logmsg(m, 3, "logStatusError", "fmi2SetReal: cannot set an output");
            return fmi2Error;
        }
        p = ref(m, vr[k]);
        if (!p) {
            logmsg(m, 3, "logStatusError", "fmi2SetReal: unknown value reference");
            return fmi2Error;
        }
        *p = value[k];
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Model *m = (Model *)c;
    int i;
    char msg[256];
    (void)noSetPrior;
    for (i = 1; i < N; i++) {
        if (!(fabs(m->torque[i]) <= m->torque_limit)) {
            snprintf(msg, sizeof msg, "torque_%d = %g exceeds torque_limit = %g at t = %g", i + 1, m->torque[i],
                     m->torque_limit, t);
            logmsg(m, 3, "logStatusError", msg);
            return fmi2Error;
        }
    }
    for (i = 0; i < N; i++) {
        double u = (i == 0) ? 0.0 : m->torque[i];
        m->angle[i] += h * m->rate[i] + 0.5 * h * h * u;
        m->rate[i] += h * u;
    }
    m->time = t + h;
    return fmi2OK;
}

/* unsupported parts of the API */
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)c; (void)s; (void)n; return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)c; (void)s; (void)b; (void)n; return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    (void)c; (void)b; (void)n; (void)s; return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dz[],
                                        fmi2Real du[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dz; (void)du; return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
#endif /* !FMI3 */

#ifdef FMI3
/* ------------------------------------------------------------------ FMI 3.0 co-simulation */
#define VR_TIME (8 * N + 2)

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)c; (void)on; (void)n; (void)cat;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    Model *m;
    (void)token; (void)res; (void)visible; (void)logging; (void)eventMode; (void)early; (void)req; (void)nreq;
    (void)upd;
    m = (Model *)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->log3 = log;
    m->env3 = env;
    strncpy(m->name, name ? name : "foreign_chain3", sizeof(m->name) - 1);
    defaults(m);
    start(m);
    return m;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean stopDef, fmi3Float64 stop) {
    Model *m = (Model *)c;
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    m->time = t0;
    start(m);
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    Model *m = (Model *)c;
    start(m);
    m->initialized = 1;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) {
    Model *m = (Model *)c;
    defaults(m);
    start(m);
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 value[],
                          size_t nvalues) {
    Model *m = (Model *)c;
    double x[N], y[N];
    size_t k;
    (void)nvalues;
    tips(m, x, y);
    for (k = 0; k < nvr; k++) {
        fmi3ValueReference r = vr[k];
        if (r == VR_TIME) {
            value[k] = m->time;
        } else if (r >= (fmi3ValueReference)(3 * N) && r < (fmi3ValueReference)(4 * N)) {
            value[k] = x[r - 3 * N];
        } else if (r >= (fmi3ValueReference)(4 * N) && r < (fmi3ValueReference)(5 * N)) {
            value[k] = y[r - 4 * N];
        } else {
            double *p = ref(m, r);
            if (!p) {
                logmsg(m, 3, "logStatusError", "fmi3GetFloat64: unknown value reference");
                return fmi3Error;
            }
            value[k] = *p;
            if (r < (fmi3ValueReference)N && m->nan_after >= 0.0 && m->time > m->nan_after) value[k] = NAN;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 value[],
                          size_t nvalues) {
    Model *m = (Model *)c;
    size_t k;
    (void)nvalues;
    for (k = 0; k < nvr; k++) {
        double *p = (vr[k] < (fmi3ValueReference)(2 * N)) ? NULL : ref(m, vr[k]);
        if (!p) {
            logmsg(m, 3, "logStatusError", "fmi3SetFloat64: not settable");
            return fmi3Error;
        }
        *p = value[k];
    }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventNeeded, fmi3Boolean *terminate, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastTime) {
    Model *m = (Model *)c;
    int i;
    char msg[256];
    (void)noSetPrior;
    *eventNeeded = fmi3False;
    *terminate = fmi3False;
    *earlyReturn = fmi3False;
    *lastTime = t;
    for (i = 1; i < N; i++) {
        if (!(fabs(m->torque[i]) <= m->torque_limit)) {
            snprintf(msg, sizeof msg, "torque_%d = %g exceeds torque_limit = %g at t = %g", i + 1, m->torque[i],
                     m->torque_limit, t);
            logmsg(m, 3, "logStatusError", msg);
            return fmi3Error;
        }
    }
    for (i = 0; i < N; i++) {
        double u = (i == 0) ? 0.0 : m->torque[i];
        m->angle[i] += h * m->rate[i] + 0.5 * h * h * u;
        m->rate[i] += h * u;
    }
    m->time = t + h;
    *lastTime = m->time;
    return fmi3OK;
}
#endif /* FMI3 */
