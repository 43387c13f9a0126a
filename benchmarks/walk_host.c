/* A native (C) co-simulation host for the speed of a walk: controller + plant FMUs, Gauss-Seidel at a fixed step,
   the walking connections (plant q, qd, t_impact, steps -> controller; controller tau -> plant), until the plant has
   counted K heel strikes.  benchmarks/bench_native_controller.py writes the plan and reads the result.

   Usage: walk_host PLAN OUT.bin
   PLAN: whitespace-separated, in this order:
     ctrl_dir ctrl_id ctrl_guid  plant_dir plant_id plant_guid
     n h strikes max_steps
     nc  then nc triples "type vr value" (type R, I or B): controller parameters, set in initialization mode
     2n controller q_ref, qd_ref value references; 2n perturbation values; 2n plant q_start, qd_start references
     2n + 1 controller q, qd, t_impact references; the controller's steps reference; n - 1 controller tau references
     2n + 1 plant q, qd, t_impact references; the plant's steps reference; n - 1 plant tau references
     np  then np triples: plant parameters (the start q_ref + perturbation is set after them)
   Prints "loop_wall_seconds steps strikes loop_cpu_seconds" on stdout; writes q (n doubles) after every step to OUT.bin. */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat, fmi2String msg, ...) {
    (void)env; (void)cat;
    if (st >= fmi2Warning) fprintf(stderr, "[%s status %d] %s\n", inst, (int)st, msg);
}

typedef struct {
    void *h; fmi2Component c;
    fmi2InstantiateTYPE *inst; fmi2SetupExperimentTYPE *setup; fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_; fmi2GetRealTYPE *get; fmi2SetRealTYPE *set; fmi2GetIntegerTYPE *geti;
    fmi2SetIntegerTYPE *seti; fmi2SetBooleanTYPE *setb; fmi2DoStepTYPE *step; fmi2TerminateTYPE *term;
    fmi2FreeInstanceTYPE *free_;
} FMU;

static int load(FMU *f, const char *dir, const char *id, const char *guid, const char *name) {
    char lib[4096], res[4096];
    snprintf(lib, sizeof lib, "%s/binaries/linux64/%s.so", dir, id);
    snprintf(res, sizeof res, "file://%s/resources", dir);
    f->h = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
    if (!f->h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
#define SYM(field, n) f->field = dlsym(f->h, n); if (!f->field) { fprintf(stderr, "no %s\n", n); return 1; }
    SYM(inst, "fmi2Instantiate") SYM(setup, "fmi2SetupExperiment") SYM(enter, "fmi2EnterInitializationMode")
    SYM(exit_, "fmi2ExitInitializationMode") SYM(get, "fmi2GetReal") SYM(set, "fmi2SetReal")
    SYM(geti, "fmi2GetInteger") SYM(seti, "fmi2SetInteger") SYM(setb, "fmi2SetBoolean") SYM(step, "fmi2DoStep")
    SYM(term, "fmi2Terminate") SYM(free_, "fmi2FreeInstance")
    static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    f->c = f->inst(name, fmi2CoSimulation, guid, res, &cb, fmi2False, fmi2False);
    if (!f->c) { fprintf(stderr, "fmi2Instantiate failed for %s\n", name); return 1; }
    return f->setup(f->c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK;
}

static int set_params(FMU *f, FILE *in) {
    int count;
    if (fscanf(in, "%d", &count) != 1) return 1;
    for (int k = 0; k < count; k++) {
        char type[4];
        unsigned vr;
        double v;
        if (fscanf(in, "%3s %u %lf", type, &vr, &v) != 3) return 1;
        fmi2ValueReference r = vr;
        fmi2Status st;
        if (type[0] == 'R') st = f->set(f->c, &r, 1, &v);
        else { fmi2Integer i = (fmi2Integer)v; st = type[0] == 'I' ? f->seti(f->c, &r, 1, &i) : f->setb(f->c, &r, 1, &i); }
        if (st != fmi2OK) { fprintf(stderr, "setting parameter vr %u failed\n", vr); return 1; }
    }
    return 0;
}

static int read_vrs(FILE *in, fmi2ValueReference *v, int count) {
    for (int k = 0; k < count; k++) { unsigned x; if (fscanf(in, "%u", &x) != 1) return 1; v[k] = x; }
    return 0;
}

int main(int argc, char **argv) {
    if (argc != 3) { fprintf(stderr, "usage: walk_host PLAN OUT.bin\n"); return 2; }
    FILE *in = fopen(argv[1], "r");
    if (!in) { perror(argv[1]); return 2; }
    char cd[4096], cid[256], cg[256], pd[4096], pid[256], pg[256];
    int n, strikes, max_steps;
    double h;
    if (fscanf(in, "%4095s %255s %255s %4095s %255s %255s %d %lf %d %d", cd, cid, cg, pd, pid, pg, &n, &h, &strikes,
               &max_steps) != 10 || n < 2 || n > 64) { fprintf(stderr, "bad plan\n"); return 2; }
    FMU c, p;
    if (load(&c, cd, cid, cg, "controller") || load(&p, pd, pid, pg, "plant")) return 1;
    int m = 2 * n;
    fmi2ValueReference cref[128], pstart[128], cin[129], csteps, ctau[64], pout[129], psteps, ptau[64];
    double pert[128], x[129], tau[64];
    if (c.enter(c.c) || set_params(&c, in) || c.exit_(c.c)) { fprintf(stderr, "controller init failed\n"); return 1; }
    if (read_vrs(in, cref, m)) return 2;
    for (int i = 0; i < m; i++) if (fscanf(in, "%lf", &pert[i]) != 1) return 2;
    if (read_vrs(in, pstart, m) || read_vrs(in, cin, m + 1) || read_vrs(in, &csteps, 1) || read_vrs(in, ctau, n - 1)
        || read_vrs(in, pout, m + 1) || read_vrs(in, &psteps, 1) || read_vrs(in, ptau, n - 1)) return 2;
    if (c.get(c.c, cref, (size_t)m, x) != fmi2OK) return 1;
    for (int i = 0; i < m; i++) x[i] += pert[i];
    if (p.enter(p.c) || set_params(&p, in) || p.set(p.c, pstart, (size_t)m, x) || p.exit_(p.c)) {
        fprintf(stderr, "plant init failed\n"); return 1; }
    fclose(in);
    double *traj = malloc(sizeof(double) * (size_t)n * (size_t)max_steps);
    if (!traj) return 1;
    fmi2Integer s = 0;
    int k = 0;
    struct timespec a, b, ca, cb;
    clock_gettime(CLOCK_MONOTONIC, &a);
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ca);
    p.get(p.c, pout, (size_t)m + 1, x);
    p.geti(p.c, &psteps, 1, &s);
    while (s < strikes && k < max_steps) {
        double t = k * h;
        if (c.set(c.c, cin, (size_t)m + 1, x) || c.seti(c.c, &csteps, 1, &s) || c.get(c.c, ctau, (size_t)n - 1, tau)
            || p.set(p.c, ptau, (size_t)n - 1, tau) || p.step(p.c, t, h, fmi2True) || c.step(c.c, t, h, fmi2True)) {
            fprintf(stderr, "step failed at t = %g\n", t);
            return 1;
        }
        k++;
        p.get(p.c, pout, (size_t)m + 1, x);
        p.geti(p.c, &psteps, 1, &s);
        memcpy(traj + (size_t)(k - 1) * n, x, sizeof(double) * n);
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &cb);
    double dt = (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
    double cpu = (double)(cb.tv_sec - ca.tv_sec) + 1e-9 * (double)(cb.tv_nsec - ca.tv_nsec);
    FILE *out = fopen(argv[2], "wb");
    if (!out || fwrite(traj, sizeof(double) * n, (size_t)k, out) != (size_t)k) { perror(argv[2]); return 1; }
    fclose(out);
    printf("%.9f %d %d %.9f\n", dt, k, (int)s, cpu);
    fflush(stdout);
    c.term(c.c); p.term(p.c);
    c.free_(c.c); p.free_(p.c);
    free(traj);
    return 0;
}
