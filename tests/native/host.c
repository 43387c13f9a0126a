/* A minimal native (C) co-simulation host: controller + plant FMUs, Gauss-Seidel, h = 1 ms. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat, fmi2String msg, ...) {
    if (st >= fmi2Warning) fprintf(stderr, "[%s status %d] %s\n", inst, (int)st, msg);
}
typedef struct { void *h; fmi2Component c;
  fmi2InstantiateTYPE *inst; fmi2SetupExperimentTYPE *setup; fmi2EnterInitializationModeTYPE *enter;
  fmi2ExitInitializationModeTYPE *exit_; fmi2GetRealTYPE *get; fmi2SetRealTYPE *set; fmi2DoStepTYPE *step;
  fmi2TerminateTYPE *term; fmi2FreeInstanceTYPE *free_; } FMU;

static int load(FMU *f, const char *dir, const char *id, const char *guid, const char *name) {
    char lib[4096], res[4096];
    snprintf(lib, sizeof lib, "%s/binaries/linux64/%s.so", dir, id);
    snprintf(res, sizeof res, "file://%s/resources", dir);
    f->h = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
    if (!f->h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
#define SYM(field, n) f->field = dlsym(f->h, n); if (!f->field) { fprintf(stderr, "no %s\n", n); return 1; }
    SYM(inst, "fmi2Instantiate") SYM(setup, "fmi2SetupExperiment") SYM(enter, "fmi2EnterInitializationMode")
    SYM(exit_, "fmi2ExitInitializationMode") SYM(get, "fmi2GetReal") SYM(set, "fmi2SetReal") SYM(step, "fmi2DoStep")
    SYM(term, "fmi2Terminate") SYM(free_, "fmi2FreeInstance")
    static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    f->c = f->inst(name, fmi2CoSimulation, guid, res, &cb, fmi2False, fmi2False);
    if (!f->c) { fprintf(stderr, "fmi2Instantiate failed for %s\n", name); return 1; }
    return f->setup(f->c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK;
}

int main(int argc, char **argv) {
    /* argv: ctrl_dir ctrl_id ctrl_guid plant_dir plant_id plant_guid steps, then value references:
       ctrl q/qd inputs (8), ctrl tau (3), ctrl q_ref/qd_ref (8), plant q/qd (8), plant tau (3), plant starts (8) */
    if (argc < 8 + 38) { fprintf(stderr, "usage\n"); return 2; }
    /* HOST_ONLY=plant or HOST_ONLY=controller: load and step that FMU alone (the plant with zero torque, the
       controller fed its own reference), to count exit crashes per FMU */
    const char *only = getenv("HOST_ONLY");
    int use_c = !only || strcmp(only, "plant") != 0, use_p = !only || strcmp(only, "controller") != 0;
    FMU c, p;
    if ((use_c && load(&c, argv[1], argv[2], argv[3], "controller")) || (use_p && load(&p, argv[4], argv[5], argv[6], "plant")))
        return 1;
    int steps = atoi(argv[7]);
    fmi2ValueReference v[38];
    for (int i = 0; i < 38; i++) v[i] = (fmi2ValueReference)atoi(argv[8 + i]);
    fmi2ValueReference *cin = v, *ctau = v + 8, *cref = v + 11, *pq = v + 19, *ptau = v + 27, *pstart = v + 30;
    double x[8] = {0}, tau[3] = {0}, pert[8] = {0.005, 0.005, -0.005, 0.005, 0, 0, 0, 0};
    if (use_c) {
        if (c.enter(c.c) || c.exit_(c.c)) { fprintf(stderr, "controller init failed\n"); return 1; }
        c.get(c.c, cref, 8, x);
    }
    if (use_p) {
        for (int i = 0; i < 8 && use_c; i++) x[i] += pert[i];
        if (use_c) p.set(p.c, pstart, 8, x);
        if (p.enter(p.c) || p.exit_(p.c)) { fprintf(stderr, "plant init failed\n"); return 1; }
    }
    for (int k = 0; k < steps; k++) {
        double t = k * 1e-3;
        if (use_p) p.get(p.c, pq, 8, x); else c.get(c.c, cref, 8, x);
        if (use_c) { c.set(c.c, cin, 8, x); c.get(c.c, ctau, 3, tau); }
        if (use_p) p.set(p.c, ptau, 3, tau);
        if ((use_p && p.step(p.c, t, 1e-3, fmi2True) != fmi2OK) || (use_c && c.step(c.c, t, 1e-3, fmi2True) != fmi2OK)) {
            fprintf(stderr, "step failed at t = %g\n", t); return 1; }
    }
    if (use_p) p.get(p.c, pq, 8, x);
    for (int i = 0; i < 8; i++) printf("%.17g\n", x[i]);
    fflush(stdout);
    if (use_c) c.term(c.c);
    if (use_p) p.term(p.c);
    if (use_c) c.free_(c.c);
    if (use_p) p.free_(p.c);
    fprintf(stderr, "freed both instances\n");
    if (getenv("HOST_QUICK_EXIT")) _exit(0);
    return 0;
}
