/*
 * The native (C) plant FMU of ga-walker: FMI 2.0 co-simulation, no Python at run time.
 *
 * Built by plant_fmu/nativebuild.py, which generates plant_config.h (N, the guid, the start values, the
 * value-reference table, taken from the pythonfmu plant FMU's model description) and plant_gen.h (the C
 * translation of plant_fmu/_codegen.py's generated functions: the Dormand-Prince substep, the state
 * derivative, the mass matrix and bias, the link ends and energy).  This file does, in the same order of
 * floating-point operations, what the Python plant does:
 *
 *   plant_fmu/integrate.py   step()            -> integrate_pinned()
 *   plant_fmu/walking.py     walk_step(), Biped -> integrate_walking(), impact(), relabel()
 *   plant_fmu/simulate.py    PlantModel         -> build_model(), advance(), commit()
 *   plant_fmu/contact.py     mean force, check  -> advance(), contact_violation()
 *   plant_fmu/fmu_slave.py   the FMI variables  -> the fmi2* functions below
 *
 * Compile with -ffp-contract=off (no fused multiply-add), so that a*b + c rounds as in Python.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <float.h>
#include <locale.h>
#include <stdint.h>

#include "fmi2Functions.h"

#ifndef M_PI
#define M_PI 3.141592653589793   /* = math.pi */
#endif

enum { K_TAU, K_OUT, K_PAR, K_WALKING, K_CONTACT, K_COUNT, K_FEXT, K_SEED, K_STRING };
typedef struct { int type; int kind; int index; const char *name; } VarDef;  /* type: 0 Real, 1 Integer, 2 Boolean,
                                                                                3 String */

#include "plant_config.h"

#define NFLAT (6 * NL + 11)   /* q, qd, x, y, energy, 8 walking/contact, q_plus, qd_plus, ground_height(_next) */
#define NPAR (6 * NL + 7)
#define P_M 0
#define P_L NL
#define P_LC (2 * NL)
#define P_J (3 * NL)
#define P_Q0 (4 * NL)
#define P_QD0 (5 * NL)
#define P_G (6 * NL)
#define P_MAXSUB (6 * NL + 1)
#define P_TOL (6 * NL + 2)
#define P_SLOPE (6 * NL + 3)
#define P_MHIP (6 * NL + 4)
#define P_MU (6 * NL + 5)
#define P_SPREAD (6 * NL + 6)
/* plant_fmu.terrain */
#define MAX_SPREAD 0.1

/* plant_fmu.integrate */
#define MIN_SUBSTEP 1e-12
#define MAX_SUBSTEPS 100000
/* plant_fmu.walking */
#define MIN_STEP_FRACTION 0.1
#define EVENT_XTOL 1e-13
#define NE (NL + 4)

/* the chain's parameters as the generated code reads them (plant_fmu.mechanics.LinkChain._d) */
typedef struct { double P[NL][NL]; double s[NL]; double J[NL]; double g; double l[NL]; } Chain;

#include "plant_gen.h"

/* everything fmi2GetFMUstate saves (with the terrain_heights text, kept outside: see Saved) */
typedef struct {
    double par[NPAR];
    int walking, contact_check, terrain_seed;
    double tau[NL - 1];
    double fext[2];            /* F_ext_x, F_ext_y: the push at the hip, held over the step */
    double start_time;
    int initialized;
    int model;                 /* 1 built from par, 0 not yet (rebuilt on demand), -1 invalid parameters */
    /* the model (PlantModel) */
    Chain ch;
    double m_eff[NL], lc_eff[NL], J_eff[NL];
    double total_mass, weight, leg_length, normal[2], tangent[2], mu, max_substep, tol;
    double time, q[NL], qd[NL];
    double stance[2], t_impact, impact_loss, impact_ratio;
    double q_plus[NL], qd_plus[NL];   /* the last heel strike's post-impact state (the start before one) */
    int steps, scuffs;
    double grf[2], fr, mom[2];
    int contact_warned;
    int terrain_flat;          /* spread 0 and every given height 0: the flat slope (plant_fmu.terrain.Terrain.flat) */
    double flat[NFLAT];
} State;

typedef struct {
    fmi2CallbackFunctions cb;
    char *name;
    int logging;
    State st;
    char *terrain_text;        /* the String parameter terrain_heights as set (never NULL) */
    double *tz;                /* its numbers, parsed by build_model (z_1, z_2, ...) */
    int ntz;
    char msg[2048];
} Plant;

/* an fmi2FMUstate: the State and the terrain_heights text */
typedef struct { State st; char *text; } Saved;

#define SERIAL_MAGIC 0x67617750u   /* "Pwag" */

/* ------------------------------------------------------------------------------------- messages */

/* Python's repr of a float (the shortest string that reads back to the same double). */
static void py_repr(double v, char *out, size_t size) {
    char buf[64], digits[32];
    int p, e, nd = 0, neg;
    if (isnan(v)) { snprintf(out, size, "nan"); return; }
    if (isinf(v)) { snprintf(out, size, v < 0 ? "-inf" : "inf"); return; }
    if (v == 0.0) { snprintf(out, size, signbit(v) ? "-0.0" : "0.0"); return; }
    for (p = 1; p <= 17; p++) {
        snprintf(buf, sizeof buf, "%.*e", p - 1, v);
        if (strtod(buf, NULL) == v) break;
    }
    neg = buf[0] == '-';
    for (const char *c = buf + neg; *c && *c != 'e'; c++)
        if (*c >= '0' && *c <= '9') digits[nd++] = *c;
    while (nd > 1 && digits[nd - 1] == '0') nd--;
    digits[nd] = 0;
    e = atoi(strchr(buf, 'e') + 1);
    char *o = out;
    size_t left = size;
#define PUT(...) do { int k_ = snprintf(o, left, __VA_ARGS__); if (k_ < 0 || (size_t)k_ >= left) return; o += k_; left -= k_; } while (0)
    if (neg) PUT("-");
    if (e < -4 || e >= 16) {
        PUT("%c", digits[0]);
        if (nd > 1) PUT(".%s", digits + 1);
        PUT("e%c%02d", e < 0 ? '-' : '+', e < 0 ? -e : e);
    } else if (e < 0) {
        PUT("0.");
        for (int k = 0; k < -e - 1; k++) PUT("0");
        PUT("%s", digits);
    } else {
        for (int k = 0; k <= e; k++) PUT("%c", k < nd ? digits[k] : '0');
        PUT(".");
        if (nd > e + 1) PUT("%s", digits + e + 1); else PUT("0");
    }
#undef PUT
}

/* a few repr'd numbers per message: rotating buffers */
static const char *R(double v) {
    static char bufs[16][40];
    static int k = 0;
    char *b = bufs[k++ & 15];
    py_repr(v, b, 40);
    return b;
}

static void send(Plant *p, fmi2Status status, const char *category, const char *text) {
    if (p->cb.logger) {
        /* FMI loggers take the message as a printf format (some masters do not expand it): send the text
           itself as the format, with every '%' doubled (as plant_fmu.fmu_runtime.MasterLog does) */
        char buf[4200];
        size_t k = 0;
        for (const char *c = text; *c && k + 2 < sizeof buf; c++) {
            if (*c == '%') buf[k++] = '%';
            buf[k++] = *c;
        }
        buf[k] = 0;
        p->cb.logger(p->cb.componentEnvironment, p->name, status, category, buf);
    } else {
        fprintf(stderr, "[%s] %s\n", p->name, text);
    }
}

static void error(Plant *p, const char *text) { send(p, fmi2Error, "logStatusError", text); }

static void logf_(Plant *p, fmi2Status status, const char *category, const char *fmt, ...) {
    char buf[2048];
    va_list ap;
    if (!p->logging) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    send(p, status, category, buf);
}

/* ------------------------------------------------------------------------------------- the model */

static int finite_all(const double *v, int n) {
    for (int i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
    return 1;
}

/* numpy's sum of a float64 vector (pairwise, 8 accumulators from 8 entries on), for the sums the Python
   plant takes with ndarray.sum(): the total mass, the leg length */
static double np_sum(const double *a, int n) {
    if (n < 8) {
        double r = 0.0;
        for (int i = 0; i < n; i++) r += a[i];
        return r;
    }
    if (n <= 128) {
        double r[8];
        int i;
        for (int j = 0; j < 8; j++) r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++) r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++) res += a[i];
        return res;
    }
    int n2 = n / 2;
    n2 -= n2 % 8;
    return np_sum(a, n2) + np_sum(a + n2, n - n2);
}

/* LinkChain: validation of the per-link parameters and g (the messages of plant_fmu.mechanics) */
static int check_chain(const double *par, char *err, size_t size) {
    static const char *names[4] = {"m", "l", "lc", "J"};
    static const char *units[4] = {"kg", "m", "m", "kg*m2"};
    static const char *what[4] = {"mass", "length", "distance of the centre of mass from the proximal joint",
                                  "inertia about the centre of mass"};
    for (int k = 0; k < 4; k++) {
        for (int i = 0; i < NL; i++) {
            double v = par[k * NL + i];
            if (!isfinite(v)) {
                snprintf(err, size, "%s[%d] = %s %s (%s of link %d) must be finite", names[k], i + 1, R(v),
                         units[k], what[k], i + 1);
                return 0;
            }
            int strict = k < 2;
            if ((strict && v <= 0.0) || (!strict && v < 0.0)) {
                snprintf(err, size, "%s[%d] = %s %s (%s of link %d) must be %s 0", names[k], i + 1, R(v), units[k],
                         what[k], i + 1, strict ? ">" : ">=");
                return 0;
            }
        }
    }
    double g = par[P_G];
    if (!isfinite(g) || g < 0) {
        snprintf(err, size, "g = %s m/s2 (gravitational acceleration) must be finite and >= 0", R(g));
        return 0;
    }
    return 1;
}

/* Biped.check_extras */
static int check_extras(double m_hip, double slope, double mu, int which, char *err, size_t size) {
    if ((which & 1) && !(isfinite(m_hip) && m_hip >= 0)) {
        snprintf(err, size, "m_hip = %s must be finite and >= 0 kg", R(m_hip)); return 0; }
    if ((which & 2) && !(isfinite(slope) && -M_PI / 4 < slope && slope < M_PI / 4)) {
        snprintf(err, size, "slope = %s must be finite and in (-pi/4, pi/4) rad", R(slope)); return 0; }
    if ((which & 4) && !(isfinite(mu) && mu > 0)) {
        snprintf(err, size, "mu = %s must be finite and > 0", R(mu)); return 0; }
    return 1;
}

/* LinkChain.__init__: r, P = r^T diag(m) r, s = r^T m (sums in increasing k) */
static void derive_chain(State *s, const double *m, const double *l, const double *lc, const double *J, double g) {
    double r[NL][NL];
    Chain *c = &s->ch;
    for (int k = 0; k < NL; k++)
        for (int a = 0; a < NL; a++) r[k][a] = a < k ? l[a] : (a == k ? lc[k] : 0.0);
    for (int a = 0; a < NL; a++) {
        for (int b = 0; b < NL; b++) {
            double acc = 0.0;
            for (int k = 0; k < NL; k++) acc += r[k][a] * (m[k] * r[k][b]);
            c->P[a][b] = acc;
        }
        double acc = 0.0;
        for (int k = 0; k < NL; k++) acc += r[k][a] * m[k];
        c->s[a] = acc;
        c->J[a] = J[a];
        c->l[a] = l[a];
    }
    c->g = g;
    double tm = np_sum(m, NL);
    s->total_mass = tm;
    s->weight = tm * g;
    for (int k = 0; k < NL; k++) { s->m_eff[k] = m[k]; s->lc_eff[k] = lc[k]; s->J_eff[k] = J[k]; }
}

static void momentum(const State *s, const double *q, const double *qd, double *px, double *py) {
    double th = 0.0, thd = 0.0, x = 0.0, y = 0.0;
    for (int a = 0; a < NL; a++) {
        th += q[a];
        thd += qd[a];
        double w = s->ch.s[a] * thd;
        x -= w * cos(th);
        y -= w * sin(th);
    }
    *px = x; *py = y;
}

static double friction_ratio(double fn, double ft) {
    if (fn == 0.0) return ft == 0.0 ? 0.0 : DBL_MAX;
    return fabs(ft) / fn;
}

/* 0 none, 1 lift-off, 2 slip */
static int contact_violation(double fn, double ft, double mu) {
    if (!(fn > 0.0)) return 1;
    if (fabs(ft) > mu * fn) return 2;
    return 0;
}

/* ---- plant_fmu.terrain: the footholds' heights */

/* z_k, the height of foothold k above the slope line through foothold 0 (Terrain.height): the given heights,
   then spread * (2 u_k - 1) with u_k the k-th number of SplitMix64 seeded with terrain_seed */
static double terrain_z(const Plant *pl, const State *s, int k) {
    if (k <= 0) return 0.0;
    if (k <= pl->ntz) return pl->tz[k - 1];
    double spread = s->par[P_SPREAD];
    if (spread == 0.0) return 0.0;
    uint64_t z = (uint64_t)(int64_t)s->terrain_seed + (uint64_t)k * UINT64_C(0x9E3779B97F4A7C15);
    z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
    z ^= z >> 31;
    double u = (double)(z >> 11) * 0x1.0p-53;
    return spread * (2.0 * u - 1.0);
}

/* Biped.ground_levels: the normal offsets of the ground ahead of and behind the stance foot on foothold k */
static void ground_levels(const Plant *pl, const State *s, int k, double *ahead, double *behind) {
    if (s->terrain_flat) { *ahead = 0.0; *behind = 0.0; return; }
    double zk = terrain_z(pl, s, k), c = s->normal[1];
    *ahead = (terrain_z(pl, s, k + 1) - zk) * c;
    *behind = (terrain_z(pl, s, k - 1) - zk) * c;
}

static int is_sep(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\f' || c == '\v' || c == ','; }
static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* one number of terrain.parse_heights: [+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)? over the whole token */
static int is_number(const char *t, size_t len) {
    size_t i = 0, d = 0;
    if (i < len && (t[i] == '+' || t[i] == '-')) i++;
    while (i < len && is_digit(t[i])) { i++; d++; }
    if (i < len && t[i] == '.') { i++; while (i < len && is_digit(t[i])) { i++; d++; } }
    if (d == 0) return 0;
    if (i < len && (t[i] == 'e' || t[i] == 'E')) {
        size_t e = 0;
        i++;
        if (i < len && (t[i] == '+' || t[i] == '-')) i++;
        while (i < len && is_digit(t[i])) { i++; e++; }
        if (e == 0) return 0;
    }
    return i == len;
}

/* terrain.parse_heights: *out (malloc'd, or NULL for none), *count; 1 ok, 0 invalid (err says why) */
static int terrain_parse(const char *text, double **out, int *count, char *err, size_t size) {
    int n = 0, cap = 0;
    double *z = NULL;
    const char *c = text;
    const char *point = localeconv()->decimal_point;   /* strtod reads the locale's decimal point */
    *out = NULL; *count = 0;
    while (*c) {
        while (*c && is_sep(*c)) c++;
        if (!*c) break;
        const char *t = c;
        while (*c && !is_sep(*c)) c++;
        size_t len = (size_t)(c - t);
        if (!is_number(t, len)) {
            snprintf(err, size, "terrain_heights: entry %d '%.*s' is not a number (give the foothold heights in m, "
                     "separated by commas or whitespace, e.g. \"0.02, -0.01, 0.03\")", n + 1, (int)len, t);
            free(z);
            return 0;
        }
        /* a copy with the locale's decimal point (strtod is correctly rounded, as Python's float) */
        size_t plen = point && point[0] ? strlen(point) : 1;
        char *buf = malloc(len * plen + 1);
        if (!buf) { free(z); snprintf(err, size, "out of memory"); return 0; }
        size_t k = 0;
        for (size_t i = 0; i < len; i++) {
            if (t[i] == '.' && point && point[0]) { memcpy(buf + k, point, plen); k += plen; }
            else buf[k++] = t[i];
        }
        buf[k] = 0;
        double v = strtod(buf, NULL);
        free(buf);
        if (!isfinite(v)) {
            snprintf(err, size, "terrain_heights: entry %d = %s m must be finite", n + 1, R(v));
            free(z);
            return 0;
        }
        if (n == cap) {
            cap = cap ? 2 * cap : 16;
            double *nz = realloc(z, (size_t)cap * sizeof(double));
            if (!nz) { free(z); snprintf(err, size, "out of memory"); return 0; }
            z = nz;
        }
        z[n++] = v;
    }
    *out = z; *count = n;
    return 1;
}

static void outputs(const Plant *pl, State *s, const double *q, const double *qd, double *flat) {
    double x[NL], y[NL], e;
    gen_kin(&s->ch, q, qd, x, y, &e);
    double sx = 0.0, sy = 0.0;
    if (s->walking) {
        sx = s->stance[0]; sy = s->stance[1];
        for (int i = 0; i < NL; i++) { x[i] = x[i] + sx; y[i] = y[i] + sy; }
        e = e + s->total_mass * s->ch.g * sy;
    }
    for (int i = 0; i < NL; i++) {
        flat[i] = q[i]; flat[NL + i] = qd[i]; flat[2 * NL + i] = x[i]; flat[3 * NL + i] = y[i];
    }
    flat[4 * NL] = e;
    if (s->walking) {
        flat[4 * NL + 1] = s->t_impact; flat[4 * NL + 2] = sx; flat[4 * NL + 3] = sy;
        flat[4 * NL + 4] = s->impact_loss; flat[4 * NL + 5] = s->impact_ratio;
    } else {
        for (int k = 1; k <= 5; k++) flat[4 * NL + k] = 0.0;
    }
    flat[4 * NL + 6] = s->grf[0]; flat[4 * NL + 7] = s->grf[1]; flat[4 * NL + 8] = s->fr;
    for (int i = 0; i < NL; i++) {
        flat[4 * NL + 9 + i] = s->walking ? s->q_plus[i] : 0.0;
        flat[5 * NL + 9 + i] = s->walking ? s->qd_plus[i] : 0.0;
    }
    flat[6 * NL + 9] = s->walking ? terrain_z(pl, s, s->steps) : 0.0;
    flat[6 * NL + 10] = s->walking ? terrain_z(pl, s, s->steps + 1) : 0.0;
}

static void set_grf(State *s, double fx, double fy) {
    s->grf[0] = fx; s->grf[1] = fy;
    double fn = fx * s->normal[0] + fy * s->normal[1], ft = fx * s->tangent[0] + fy * s->tangent[1];
    s->fr = friction_ratio(fn, ft);
}

/* PlantModel._commit */
static void commit(const Plant *pl, State *s) {
    momentum(s, s->q, s->qd, &s->mom[0], &s->mom[1]);
    outputs(pl, s, s->q, s->qd, s->flat);
}

/* contact.ground_force with zero torques (the force at the start) */
static void initial_ground_force(State *s) {
    double x[2 * NL], u[NL], d[2 * NL];
    for (int i = 0; i < NL; i++) { x[i] = s->q[i]; x[NL + i] = s->qd[i]; u[i] = 0.0; }
    if (gen_f(&s->ch, x, u, d) != 0) { set_grf(s, NAN, NAN); return; }
    double th = 0.0, thd = 0.0, thdd = 0.0, ax[NL], ay[NL];
    for (int a = 0; a < NL; a++) {
        th += s->q[a]; thd += s->qd[a]; thdd += d[NL + a];
        double c = cos(th), sn = sin(th);
        ax[a] = s->ch.s[a] * (-c * thdd + sn * thd * thd);
        ay[a] = s->ch.s[a] * (-sn * thdd - c * thd * thd);
    }
    set_grf(s, np_sum(ax, NL), np_sum(ay, NL) + s->total_mass * s->ch.g);
}

/* PlantModel.from_parameters + __init__: 1 built, 0 invalid (err says why); the terrain_heights text of pl parsed
   into pl->tz */
static int build_model(Plant *pl, State *s, char *err, size_t size) {
    const double *par = s->par;
    double m[NL], l[NL], lc[NL], J[NL];
    if (s->contact_check < 0 || s->contact_check > 2) {
        snprintf(err, size, "contact_check = %d must be 0 (off), 1 (warn) or 2 (error)", s->contact_check);
        return 0;
    }
    {   /* terrain.check_terrain */
        double spread = par[P_SPREAD], *tz;
        int ntz;
        if (!(isfinite(spread) && 0.0 <= spread && spread <= MAX_SPREAD)) {
            snprintf(err, size, "terrain_spread = %s m must be finite and in [0, %s] m (the footholds' random heights "
                     "are uniform in [-terrain_spread, +terrain_spread])", R(spread), R(MAX_SPREAD));
            return 0;
        }
        if (!terrain_parse(pl->terrain_text, &tz, &ntz, err, size)) return 0;
        free(pl->tz);
        pl->tz = tz; pl->ntz = ntz;
        s->terrain_flat = spread == 0.0;
        for (int i = 0; i < ntz; i++) if (tz[i] != 0.0) s->terrain_flat = 0;
    }
    if (!check_chain(par, err, size)) return 0;
    for (int i = 0; i < NL; i++) {
        m[i] = par[P_M + i]; l[i] = par[P_L + i]; lc[i] = par[P_LC + i]; J[i] = par[P_J + i];
    }
    double m_hip = par[P_MHIP], slope = par[P_SLOPE], mu = par[P_MU];
    if (s->walking) {
        if (NL % 2) {
            snprintf(err, size, "a walking biped needs an even number of links (two legs), got n = %d", NL);
            return 0;
        }
        if (!check_extras(m_hip, slope, mu, 7, err, size)) return 0;
        for (int i = 0; i < NL / 2; i++) {
            int j = NL - 1 - i;
            const char *nm[4] = {"m", "l", "J", "lc"};
            double av[4] = {m[i], l[i], J[i], lc[i]}, bv[4] = {m[j], l[j], J[j], l[j] - lc[j]};
            for (int k = 0; k < 4; k++) {
                double a = av[k], b = bv[k], big = fmax(1.0, fmax(fabs(a), fabs(b)));
                if (fabs(a - b) > 1e-12 * big) {
                    char other[128];
                    if (k == 3) snprintf(other, sizeof other, "l[%d] - lc[%d] = %s", j + 1, j + 1, R(b));
                    else snprintf(other, sizeof other, "%s[%d] = %s", nm[k], j + 1, R(b));
                    snprintf(err, size, "walking needs symmetric legs: %s[%d] = %s but %s (link %d of the stance leg "
                             "and link %d of the swing leg must be the same body; lc is measured from each link's "
                             "proximal joint, so lc[%d] = l[%d] - lc[%d])", nm[k], i + 1, R(a), other, i + 1, j + 1,
                             i + 1, j + 1, j + 1);
                    return 0;
                }
            }
        }
    } else {
        if (!check_extras(m_hip, slope, mu, 7, err, size)) return 0;
        if (m_hip > 0 && NL % 2) {
            snprintf(err, size, "m_hip = %s kg needs a hip: an even number of links, got n = %d", R(m_hip), NL);
            return 0;
        }
    }
    /* Biped.lump_hip_mass: a point mass at the distal end of link n/2 */
    if (m_hip > 0) {
        int i = NL / 2 - 1;
        double mt = m[i] + m_hip;
        double c = (m[i] * lc[i] + m_hip * l[i]) / mt;
        J[i] = J[i] + m[i] * ((lc[i] - c) * (lc[i] - c)) + m_hip * ((l[i] - c) * (l[i] - c));
        m[i] = mt; lc[i] = c;
    }
    for (int i = 0; i < NL; i++) {
        if (!isfinite(par[P_Q0 + i])) { snprintf(err, size, "q_start[%d] = %s must be finite", i + 1, R(par[P_Q0 + i])); return 0; }
    }
    for (int i = 0; i < NL; i++) {
        if (!isfinite(par[P_QD0 + i])) { snprintf(err, size, "qd_start[%d] = %s must be finite", i + 1, R(par[P_QD0 + i])); return 0; }
    }
    if (!(isfinite(par[P_MAXSUB]) && par[P_MAXSUB] > 0)) {
        snprintf(err, size, "max_substep = %s s must be finite and > 0", R(par[P_MAXSUB])); return 0; }
    if (!(isfinite(par[P_TOL]) && par[P_TOL] > 0)) {
        snprintf(err, size, "tol = %s (relative and absolute) must be finite and > 0", R(par[P_TOL])); return 0; }
    derive_chain(s, m, l, lc, J, par[P_G]);
    s->max_substep = par[P_MAXSUB];
    s->tol = par[P_TOL];
    s->mu = mu;
    double sl = s->walking ? slope : 0.0;
    s->normal[0] = sin(sl); s->normal[1] = cos(sl);
    s->tangent[0] = cos(sl); s->tangent[1] = -sin(sl);
    s->leg_length = np_sum(l, NL / 2);
    s->time = s->start_time;
    for (int i = 0; i < NL; i++) { s->q[i] = par[P_Q0 + i]; s->qd[i] = par[P_QD0 + i]; }
    for (int i = 0; i < NL; i++) { s->q_plus[i] = s->q[i]; s->qd_plus[i] = s->qd[i]; }
    s->stance[0] = s->stance[1] = 0.0;
    s->steps = s->scuffs = 0;
    s->t_impact = s->start_time;
    s->impact_loss = s->impact_ratio = 0.0;
    s->contact_warned = -1;
    initial_ground_force(s);
    commit(pl, s);
    return 1;
}

/* ------------------------------------------------------------------------------------- integration */

static double grow_substep(double dt, double enorm, double max_substep) {
    double factor;
    if (enorm == 0.0) factor = 5.0;
    else { double f = 0.9 * pow(enorm, -0.2); factor = f < 5.0 ? f : 5.0; }
    double v = dt * factor;
    return v < max_substep ? v : max_substep;
}

/* 0 ok, -1 below MIN_SUBSTEP */
static int shrink_substep(double *dt, double enorm) {
    if (isfinite(enorm)) { double f = 0.9 * pow(enorm, -0.2); *dt = *dt * (f > 0.2 ? f : 0.2); }
    else *dt = *dt * 0.2;
    return *dt < MIN_SUBSTEP ? -1 : 0;
}

static double error_norm(double acc) {
    double e = sqrt(acc * (1.0 / (2 * NL)));
    return isfinite(e) ? e : INFINITY;
}

/* the generated state derivative and substep, without or with the push at the hip (integrate.push_inputs: u has
   NL entries, or NL + 2 with F_ext_x, F_ext_y last) */
static int deriv(const Chain *c, int push, const double *x, const double *u, double *o) {
    return push ? gen_fp(c, x, u, o) : gen_f(c, x, u, o);
}

static int dp5(const Chain *c, int push, const double *x, const double *k1, const double *u, double dt, double tol,
               double *xi, double *k7, double *acc) {
    return push ? gen_dp5p(c, x, k1, u, dt, tol, xi, k7, acc) : gen_dp5(c, x, k1, u, dt, tol, xi, k7, acc);
}

/* One trial substep of the loops of integrate.step and walk_step, from tt toward h: counted, the last one clipped
   to end at h, taken, its error measured. 1: within the tolerance (xi, k7, *enorm set); 0: rejected, *dt shrunk
   (try again); -1: failed (err says why) */
static int trial_substep(const State *s, int push, const double *x, const double *k1, const double *u, double tt,
                         double h, double *dt, int *last, int *count, double *xi, double *k7, double *enorm, char *err,
                         size_t size) {
    double acc;
    if (++*count > MAX_SUBSTEPS) { snprintf(err, size, "more than %d substeps in one step", MAX_SUBSTEPS); return -1; }
    *last = tt + *dt >= h * (1 - 1e-12);
    if (*last) *dt = h - tt;
    if (dp5(&s->ch, push, x, k1, u, *dt, s->tol, xi, k7, &acc)) {
        snprintf(err, size, "the integration failed: mass matrix not positive definite");
        return -1;
    }
    *enorm = error_norm(acc);
    if (*enorm <= 1.0) return 1;
    if (shrink_substep(dt, *enorm)) {
        snprintf(err, size, "substep fell below %s s (state diverging?)", R(MIN_SUBSTEP));
        return -1;
    }
    return 0;
}

/* integrate.step: x (2n) advanced by h with u held (push: u has NL + 2 entries); 0 ok, else err says why */
static int integrate_pinned(State *s, int push, double *x, const double *u, double h, char *err, size_t size) {
    double k1[2 * NL], xi[2 * NL], k7[2 * NL], enorm;
    double t = 0.0, dt = s->max_substep < h ? s->max_substep : h;
    int count = 0, last;
    if (!finite_all(x, 2 * NL)) { snprintf(err, size, "the state is not finite at the start of the step"); return -1; }
    if (!finite_all(u, push ? NL + 2 : NL)) { snprintf(err, size, "the torque or the push is not finite"); return -1; }
    if (deriv(&s->ch, push, x, u, k1)) {
        snprintf(err, size, "the integration failed: mass matrix not positive definite");
        return -1;
    }
    while (t < h) {
        int rc = trial_substep(s, push, x, k1, u, t, h, &dt, &last, &count, xi, k7, &enorm, err, size);
        if (rc < 0) return -1;
        if (rc == 0) continue;
        t = last ? h : t + dt;
        memcpy(x, xi, sizeof xi);
        memcpy(k1, k7, sizeof k7);
        if (!last) dt = grow_substep(dt, enorm, s->max_substep);
    }
    if (!finite_all(x, 2 * NL)) { snprintf(err, size, "the state became non-finite during the step"); return -1; }
    return 0;
}

/* ---- walking: geometry (Biped.foot, heel_strike_guard, joint_heights) */

/* (numpy's sums, as in Biped.foot) */
static void guard(const State *s, const double *q, const double *qd, double *d, double *dd, double *sa) {
    double th = 0.0, thd = 0.0, ls[NL], lc[NL], lct[NL], lst[NL];
    for (int a = 0; a < NL; a++) {
        th += q[a]; thd += qd[a];
        double l = s->ch.l[a], sn = sin(th), c = cos(th);
        ls[a] = l * sn; lc[a] = l * c; lct[a] = l * c * thd; lst[a] = l * sn * thd;
    }
    double px = -np_sum(ls, NL), py = np_sum(lc, NL), vx = -np_sum(lct, NL), vy = -np_sum(lst, NL);
    *d = px * s->normal[0] + py * s->normal[1];
    if (dd) *dd = vx * s->normal[0] + vy * s->normal[1];
    if (sa) *sa = px * s->tangent[0] + py * s->tangent[1];
}

static void foot(const State *s, const double *q, double *p) {
    double th = 0.0, ls[NL], lc[NL];
    for (int a = 0; a < NL; a++) { th += q[a]; ls[a] = s->ch.l[a] * sin(th); lc[a] = s->ch.l[a] * cos(th); }
    p[0] = -np_sum(ls, NL); p[1] = np_sum(lc, NL);
}

/* the joints' heights above the ground under each (walk_step's heights_of: ahead of the stance foot, s > 0, the
   level `ahead`, behind it the level `behind`; flat terrain: the slope line) */
static void joint_heights(const State *s, const double *q, double ahead, double behind, double *hts) {
    double x[NL], y[NL], e;
    gen_kin(&s->ch, q, q, x, y, &e);
    for (int i = 0; i < NL - 1; i++) hts[i] = x[i] * s->normal[0] + y[i] * s->normal[1];
    if (!s->terrain_flat)
        for (int i = 0; i < NL - 1; i++)
            hts[i] = hts[i] - (x[i] * s->tangent[0] + y[i] * s->tangent[1] > 0.0 ? ahead : behind);
}

/* walk_step's guard: the heel-strike guard measured to the ground under the swing foot */
static void ground_guard(const State *s, const double *q, const double *qd, double ahead, double behind, double *d,
                         double *dd, double *sa) {
    double sl;
    guard(s, q, qd, d, dd, &sl);
    if (!s->terrain_flat) *d = *d - (sl > 0.0 ? ahead : behind);
    if (sa) *sa = sl;
}

/* ---- Brent's method (the iteration of scipy.optimize.brentq: Brent 1973, "Algorithms for minimization
   without derivatives", ch. 4, in the arrangement of scipy's C implementation, so that the event times agree) */

typedef double (*RootFn)(double, void *);

/* 0 converged, -1 no sign change, -2 not converged in maxiter, -3 NaN */
static int brent(RootFn f, void *ctx, double a, double b, double xtol, double rtol, int maxiter, double *root) {
    double x0 = a, x1 = b, xb = 0.0, f0, f1, fb = 0.0, sp = 0.0, sc = 0.0;
    f0 = f(x0, ctx);
    f1 = f(x1, ctx);
    if (isnan(f0) || isnan(f1)) return -3;
    if (f0 * f1 > 0) return -1;
    if (f0 == 0) { *root = x0; return 0; }
    if (f1 == 0) { *root = x1; return 0; }
    for (int it = 0; it < maxiter; it++) {
        if (f0 != 0 && f1 != 0 && (signbit(f0) != signbit(f1))) { xb = x0; fb = f0; sp = sc = x1 - x0; }
        if (fabs(fb) < fabs(f1)) {             /* keep the best estimate in x1 */
            x0 = x1; x1 = xb; xb = x0;
            f0 = f1; f1 = fb; fb = f0;
        }
        double tol2 = (xtol + rtol * fabs(x1)) / 2, half = (xb - x1) / 2, step;
        if (f1 == 0 || fabs(half) < tol2) { *root = x1; return 0; }
        if (fabs(sp) > tol2 && fabs(f1) < fabs(f0)) {
            if (x0 == xb) step = -f1 * (x1 - x0) / (f1 - f0);            /* secant */
            else {                                                        /* inverse quadratic */
                double d0 = (f0 - f1) / (x0 - x1), db = (fb - f1) / (xb - x1);
                step = -f1 * (fb * db - f0 * d0) / (db * d0 * (fb - f0));
            }
            double lim = fabs(sp) < 3 * fabs(half) - tol2 ? fabs(sp) : 3 * fabs(half) - tol2;
            if (2 * fabs(step) < lim) { sp = sc; sc = step; }
            else { sp = half; sc = half; }
        } else { sp = half; sc = half; }
        x0 = x1; f0 = f1;
        if (fabs(sc) > tol2) x1 += sc;
        else x1 += (half > 0 ? tol2 : -tol2);
        f1 = f(x1, ctx);
        if (isnan(f1)) return -3;
    }
    *root = x1;
    return -2;
}

typedef struct { State *s; const double *x, *k1, *u; int joint; double tol; int push; double ahead, behind; } EventCtx;

static void state_at(EventCtx *e, double tau, double *xx) {
    double k7[2 * NL], acc;
    if (dp5(&e->s->ch, e->push, e->x, e->k1, e->u, tau, e->tol, xx, k7, &acc))
        for (int i = 0; i < 2 * NL; i++) xx[i] = NAN;
}

static double guard_at(double tau, void *ctx) {
    EventCtx *e = ctx;
    double xx[2 * NL], d;
    state_at(e, tau, xx);
    ground_guard(e->s, xx, xx + NL, e->ahead, e->behind, &d, NULL, NULL);
    return d;
}

static double height_at(double tau, void *ctx) {
    EventCtx *e = ctx;
    double xx[2 * NL], hts[NL];
    state_at(e, tau, xx);
    joint_heights(e->s, xx, e->ahead, e->behind, hts);
    return hts[e->joint];
}

/* Python's float %: the result has the sign of the divisor */
static double py_mod(double a, double b) {
    double r = fmod(a, b);
    if (r != 0.0) { if ((b < 0) != (r < 0)) r += b; }
    else r = copysign(0.0, b);
    return r;
}

static double wrap(double v, double lo) {
    double two_pi = 2.0 * M_PI;
    return lo + two_pi - py_mod(lo + two_pi - v, two_pi);
}

/* walking.relabel */
static void relabel(const double *q, const double *qd, double *qn, double *qdn) {
    double th = 0.0, thd = 0.0;
    for (int a = 0; a < NL; a++) { th += q[a]; thd += qd[a]; }
    qn[0] = th + M_PI;
    qdn[0] = thd;
    for (int j = 1; j < NL; j++) { qn[j] = -q[NL - j]; qdn[j] = -qd[NL - j]; }
    for (int j = 0; j < NL; j++) qn[j] = wrap(qn[j], j == NL / 2 ? 0.0 : -M_PI);
}

/* Gaussian elimination with partial pivoting: K x = b (K, b overwritten); 0 ok, -1 singular */
static int solve(double K[NE][NE], double *b, double *x) {
    for (int k = 0; k < NE; k++) {
        int p = k;
        for (int i = k + 1; i < NE; i++) if (fabs(K[i][k]) > fabs(K[p][k])) p = i;
        if (K[p][k] == 0.0) return -1;
        if (p != k) {
            for (int j = 0; j < NE; j++) { double t = K[k][j]; K[k][j] = K[p][j]; K[p][j] = t; }
            double t = b[k]; b[k] = b[p]; b[p] = t;
        }
        for (int i = k + 1; i < NE; i++) {
            double f = K[i][k] / K[k][k];
            K[i][k] = f;
            for (int j = k + 1; j < NE; j++) K[i][j] -= f * K[k][j];
            b[i] -= f * b[k];
        }
    }
    for (int i = NE - 1; i >= 0; i--) {
        double acc = b[i];
        for (int j = i + 1; j < NE; j++) acc -= K[i][j] * x[j];
        x[i] = acc / K[i][i];
    }
    return 0;
}

typedef struct { double q[NL], qd[NL], impulse[2], fn, ratio, loss, foot[2]; } Impact;

/* Biped.impact: 0 ok, -1 invalid (err says why) */
static int impact(State *s, const double *q, const double *qd, Impact *r, char *err, size_t size) {
    double D[NL * NL], bias[NL], th[NL], A[2][NL], Ef[2][NL];
    double De[NL + 2][NL + 2], K[NE][NE], rhs[NE], sol[NE], qde[NL + 2];
    gen_mb(&s->ch, q, qd, D, bias);
    double acc = 0.0;
    for (int a = 0; a < NL; a++) { acc += q[a]; th[a] = acc; }
    /* A = M dc/dq and the swing foot's Jacobian: columns j = sums over a >= j (from the end) */
    double ax = 0.0, ay = 0.0, ex = 0.0, ey = 0.0;
    for (int a = NL - 1; a >= 0; a--) {
        ax += -s->ch.s[a] * cos(th[a]); ay += -s->ch.s[a] * sin(th[a]);
        ex += -s->ch.l[a] * cos(th[a]); ey += -s->ch.l[a] * sin(th[a]);
        A[0][a] = ax; A[1][a] = ay; Ef[0][a] = ex; Ef[1][a] = ey;
    }
    memset(De, 0, sizeof De);
    memset(K, 0, sizeof K);
    for (int i = 0; i < NL; i++) {
        for (int j = 0; j < NL; j++) De[i][j] = D[i * NL + j];
        De[i][NL] = De[NL][i] = A[0][i];
        De[i][NL + 1] = De[NL + 1][i] = A[1][i];
    }
    De[NL][NL] = De[NL + 1][NL + 1] = s->total_mass;
    for (int i = 0; i < NL + 2; i++) for (int j = 0; j < NL + 2; j++) K[i][j] = De[i][j];
    for (int j = 0; j < NL; j++) {          /* E = [df/dq, I], K = [[De, -E^T], [E, 0]] */
        K[NL + 2][j] = Ef[0][j]; K[NL + 3][j] = Ef[1][j];
        K[j][NL + 2] = -Ef[0][j]; K[j][NL + 3] = -Ef[1][j];
    }
    K[NL + 2][NL] = K[NL + 3][NL + 1] = 1.0;
    K[NL][NL + 2] = K[NL + 1][NL + 3] = -1.0;
    for (int i = 0; i < NL + 2; i++) qde[i] = i < NL ? qd[i] : 0.0;
    double ke_minus = 0.0;
    for (int i = 0; i < NL + 2; i++) {
        double v = 0.0;
        for (int j = 0; j < NL + 2; j++) v += De[i][j] * qde[j];
        rhs[i] = v;
        ke_minus += 0.5 * qde[i] * v;
    }
    rhs[NL + 2] = rhs[NL + 3] = 0.0;
    if (solve(K, rhs, sol)) { snprintf(err, size, "invalid impact: singular impact equations"); return -1; }
    double ke_plus = 0.0;
    for (int i = 0; i < NL + 2; i++) {
        double v = 0.0;
        for (int j = 0; j < NL + 2; j++) v += De[i][j] * sol[j];
        ke_plus += 0.5 * sol[i] * v;
    }
    double lx = sol[NL + 2], ly = sol[NL + 3];
    double fn = lx * s->normal[0] + ly * s->normal[1], ft = lx * s->tangent[0] + ly * s->tangent[1];
    double ratio = fn > 0 ? fabs(ft) / fn : INFINITY;
    int v = contact_violation(fn, ft, s->mu);
    if (v == 1) {
        snprintf(err, size, "invalid impact: the ground would have to pull the swing foot down (normal impulse %.4g N s "
                 "<= 0)", fn);
        return -1;
    }
    if (v == 2) {
        char mu[40];
        snprintf(mu, sizeof mu, "%g", s->mu);
        snprintf(err, size, "invalid impact: the swing foot would slip (friction ratio |F_t/F_n| = %.4g > mu = %s; "
                 "impulse %.4g N s along the ground, %.4g N s normal)", ratio, mu, ft, fn);
        return -1;
    }
    double tx = sol[NL], ty = sol[NL + 1];
    double vn = tx * s->normal[0] + ty * s->normal[1];
    if (vn < -1e-9 * fmax(1.0, fmax(fabs(tx), fabs(ty)))) {
        snprintf(err, size, "invalid impact: the trailing foot would be pushed into the ground (its normal velocity "
                 "after the impact would be %.4g m/s < 0)", vn);
        return -1;
    }
    relabel(q, sol, r->q, r->qd);
    r->impulse[0] = lx; r->impulse[1] = ly;
    r->fn = fn; r->ratio = ratio; r->loss = ke_minus - ke_plus;
    foot(s, q, r->foot);
    return 0;
}

/* walking.walk_step: x (2n) advanced by h from t; the walking state of s updated; impulse summed.
   0 ok, -1 failed (err says why; s unchanged except through the caller's copy) */
static int integrate_walking(Plant *pl, State *s, int push, double *x, const double *u_in, double t, double h,
                             double *impulse, char *err, size_t size) {
    double u[NL + 2];           /* the held torques; relabeled with the state at a heel strike (walking.relabel_torques);
                                   with a push, F_ext_x and F_ext_y after them (world frame: not relabeled) */
    memcpy(u, u_in, (push ? NL + 2 : NL) * sizeof(double));
    double max_substep = s->max_substep, tol = s->tol;
    double k1[2 * NL], xi[2 * NL], k7[2 * NL], enorm;
    double min_step = MIN_STEP_FRACTION * s->leg_length;
    double tt = 0.0, dt = max_substep < h ? max_substep : h, d_prev, ahead, behind;
    int count = 0, below, last;
    if (deriv(&s->ch, push, x, u, k1)) goto notpd;
    ground_levels(pl, s, s->steps, &ahead, &behind);
    ground_guard(s, x, x + NL, ahead, behind, &d_prev, NULL, NULL);
    below = d_prev < 0.0;
    while (tt < h) {
        int rc = trial_substep(s, push, x, k1, u, tt, h, &dt, &last, &count, xi, k7, &enorm, err, size);
        if (rc < 0) return -1;
        if (rc == 0) continue;
        if (!finite_all(xi, 2 * NL)) { snprintf(err, size, "the state became non-finite during the step"); return -1; }
        double d1, dd1, s1, hts[NL];
        ground_guard(s, xi, xi + NL, ahead, behind, &d1, &dd1, &s1);
        joint_heights(s, xi, ahead, behind, hts);
        int ev = 0, fallen = 0;
        for (int i = 0; i < NL - 1; i++) if (hts[i] < 0.0) fallen = 1;
        if (d_prev > 0.0 && 0.0 >= d1 && s1 > min_step && dd1 < 0.0) ev = 1;
        else if (fallen) ev = 2;
        if (!ev) {
            if (d1 < 0.0 && !below) {
                below = 1;
                s->scuffs += 1;
                logf_(pl, fmi2Warning, "logEvents", "scuff at t = %.12g s: the swing foot went below the ground %+.4g m "
                      "along the slope from the stance foot (not a heel strike)", t + tt + dt, s1);
            } else if (d1 >= 0.0) below = 0;
            memcpy(x, xi, sizeof xi);
            memcpy(k1, k7, sizeof k7);
            d_prev = d1;
            tt = last ? h : tt + dt;
            if (!last) dt = grow_substep(dt, enorm, max_substep);
            continue;
        }
        EventCtx ec = {s, x, k1, u, 0, tol, push, ahead, behind};
        double xs[2 * NL], k1s[2 * NL];
        memcpy(xs, x, sizeof xs);
        memcpy(k1s, k1, sizeof k1s);
        ec.x = xs; ec.k1 = k1s;
        if (ev == 1) {
            double te, xe[2 * NL];
            int rc = brent(guard_at, &ec, 0.0, dt, EVENT_XTOL, 4 * DBL_EPSILON, 200, &te);
            if (rc) { snprintf(err, size, "locating the heel strike failed (Brent's method: %s)",
                               rc == -2 ? "no convergence" : rc == -1 ? "no sign change" : "NaN"); return -1; }
            state_at(&ec, te, xe);
            Impact r;
            if (impact(s, xe, xe + NL, &r, err, size)) return -1;
            double ti = t + tt + te;
            s->stance[0] = s->stance[0] + r.foot[0];
            s->stance[1] = s->stance[1] + r.foot[1];
            s->steps += 1;
            s->t_impact = ti;
            s->impact_loss = r.loss;
            s->impact_ratio = r.ratio;
            impulse[0] += r.impulse[0];
            impulse[1] += r.impulse[1];
            logf_(pl, fmi2OK, "logEvents", "heel strike %d at t = %.12g s: energy lost %.6g J, impulse %.6g N.s normal, "
                  "friction ratio %.4g", s->steps, ti, r.loss, r.fn, r.ratio);
            memcpy(x, r.q, sizeof r.q);
            memcpy(x + NL, r.qd, sizeof r.qd);
            memcpy(s->q_plus, r.q, sizeof r.q);
            memcpy(s->qd_plus, r.qd, sizeof r.qd);
            {   /* the motors keep their torques: tau'_j = -tau_{n+2-j}; the push stays at the hip */
                double v[NL];
                v[0] = 0.0;
                for (int i = 1; i < NL; i++) v[i] = -u[NL - i];
                memcpy(u, v, sizeof v);
            }
            if (deriv(&s->ch, push, x, u, k1)) goto notpd;
            tt = tt + te;
            ground_levels(pl, s, s->steps, &ahead, &behind);
            ground_guard(s, x, x + NL, ahead, behind, &d_prev, NULL, NULL);
            below = 0;
            double rest = dt - te > 1e-9 ? dt - te : 1e-9;
            dt = max_substep < rest ? max_substep : rest;
            continue;
        }
        /* a fall: the lowest joint */
        int j = 0;
        for (int i = 1; i < NL - 1; i++) if (hts[i] < hts[j]) j = i;
        ec.joint = j;
        double tf = 0.0;
        if (height_at(0.0, &ec) > 0) {
            if (brent(height_at, &ec, 0.0, dt, EVENT_XTOL, 4 * DBL_EPSILON, 100, &tf) == -1) tf = 0.0;
        }
        int joint = j + 2;
        char what[64];
        if (joint == NL / 2 + 1) snprintf(what, sizeof what, "the hip (chain joint %d)", joint);
        else snprintf(what, sizeof what, "chain joint %d", joint);
        snprintf(err, size, "the walker fell: %s reached the ground at t = %.10g s", what, t + tt + tf);
        return -1;
    }
    return 0;
notpd:
    snprintf(err, size, "the integration failed: mass matrix not positive definite");
    return -1;
}

/* PlantModel.advance: fmi2OK or fmi2Discard (state kept, message sent) */
static fmi2Status advance(Plant *pl, double t, double h) {
    State *s = &pl->st;
    char err[1024], msg[2048];
    double u[NL + 2], x[2 * NL], impulse[2] = {0.0, 0.0};
    u[0] = 0.0;
    for (int i = 1; i < NL; i++) u[i] = s->tau[i - 1];
    for (int i = 1; i < NL; i++) {
        if (!isfinite(u[i])) {
            snprintf(msg, sizeof msg, "input tau[%d] = %s N.m is not finite at t = %s s; step refused, state kept",
                     i + 1, R(u[i]), R(t));
            error(pl, msg);
            return fmi2Discard;
        }
    }
    double fx = s->fext[0], fy = s->fext[1];
    for (int k = 0; k < 2; k++) {
        if (!isfinite(s->fext[k])) {
            snprintf(msg, sizeof msg, "input %s = %s N is not finite at t = %s s; step refused, state kept",
                     k ? "F_ext_y" : "F_ext_x", R(s->fext[k]), R(t));
            error(pl, msg);
            return fmi2Discard;
        }
    }
    int push = fx != 0.0 || fy != 0.0;         /* integrate.push_inputs: a zero push takes the push-free code */
    u[NL] = fx; u[NL + 1] = fy;
    if (!(isfinite(h) && h > 0)) {
        snprintf(msg, sizeof msg, "communication step size h = %s s at t = %s s must be finite and > 0", R(h), R(t));
        error(pl, msg);
        return fmi2Discard;
    }
    for (int i = 0; i < NL; i++) { x[i] = s->q[i]; x[NL + i] = s->qd[i]; }
    State *nw = malloc(sizeof(State));
    if (!nw) { error(pl, "out of memory"); return fmi2Discard; }
    memcpy(nw, s, sizeof(State));
    int rc = s->walking ? integrate_walking(pl, nw, push, x, u, t, h, impulse, err, sizeof err)
                        : integrate_pinned(nw, push, x, u, h, err, sizeof err);
    if (rc) {
        if (!s->walking || strncmp(err, "the integration", 15) == 0 || strncmp(err, "substep", 7) == 0 ||
            strncmp(err, "more than", 9) == 0 || strncmp(err, "the state", 9) == 0) {
            char taus[512] = "[";
            for (int i = 1; i < NL; i++) {
                strncat(taus, R(u[i]), sizeof taus - strlen(taus) - 3);
                strncat(taus, i + 1 < NL ? ", " : "]", sizeof taus - strlen(taus) - 1);
            }
            snprintf(msg, sizeof msg, "state (q[1..%d], qd[1..%d]) diverged or became non-finite integrating from "
                     "t = %s s over h = %s s (tau = %s N.m; integrator: %s); step refused, state kept at t = %s s",
                     NL, NL, R(t), R(h), taus, err, R(t));
        } else {
            snprintf(msg, sizeof msg, "%s; step refused, state kept at t = %s s", err, R(t));
        }
        error(pl, msg);
        free(nw);
        return fmi2Discard;
    }
    /* the mean ground force over the step (heel-strike impulses excluded) and its check */
    double q[NL], qd[NL], mx, my;
    memcpy(q, x, sizeof q);
    memcpy(qd, x + NL, sizeof qd);
    momentum(nw, q, qd, &mx, &my);
    /* contact._mean_force: the push held over the step taken out */
    double gx = (mx - s->mom[0] - impulse[0]) / h - fx, gy = (my - s->mom[1] - impulse[1]) / h + s->weight - fy;
    double fn = gx * s->normal[0] + gy * s->normal[1], ft = gx * s->tangent[0] + gy * s->tangent[1];
    int stance = s->walking ? nw->steps : 0, warn = 0;
    char cmsg[1024] = "";
    if (s->contact_check != 0 && isfinite(gx) && isfinite(gy)) {
        int kind = contact_violation(fn, ft, s->mu);
        if (kind) {
            const char *where = s->walking ? "the stance foot (walking)" : "the stance foot";
            char what[400], comp[300], mu[40];
            snprintf(mu, sizeof mu, "%g", s->mu);
            if (kind == 1)
                snprintf(what, sizeof what, "lift-off at %s: the ground would have to pull (normal force %.6g N <= 0)",
                         where, fn);
            else
                snprintf(what, sizeof what, "slip at %s: friction ratio |F_t|/F_n = %.4g > mu = %s", where,
                         friction_ratio(fn, ft), mu);
            if (s->walking)
                snprintf(comp, sizeof comp, "grf_x = %.6g N, grf_y = %.6g N; along the ground %.6g N, normal %.6g N",
                         gx, gy, ft, fn);
            else
                snprintf(comp, sizeof comp, "grf_x = %.6g N, grf_y = %.6g N", gx, gy);
            snprintf(cmsg, sizeof cmsg, "%s over the step t = %s .. %s s (mean ground reaction force %s)", what, R(t),
                     R(t + h), comp);
            if (s->contact_check == 2) {
                snprintf(msg, sizeof msg, "%s (contact_check = 2: error); step refused, state kept at t = %s s",
                         cmsg, R(t));
                error(pl, msg);
                free(nw);
                return fmi2Discard;
            }
            if (s->contact_warned != stance) warn = 1;
        }
    }
    double flat[NFLAT];
    memcpy(nw->q, q, sizeof q);
    memcpy(nw->qd, qd, sizeof qd);
    outputs(pl, nw, q, qd, flat);
    if (!isfinite(flat[4 * NL])) {
        snprintf(msg, sizeof msg, "output energy = %s J is not finite at t = %s s; step refused, state kept at t = %s s",
                 R(flat[4 * NL]), R(t + h), R(t));
        error(pl, msg);
        free(nw);
        return fmi2Discard;
    }
    if (warn) {
        snprintf(msg, sizeof msg, "%s (contact_check = 1: warn; reported once per stance)", cmsg);
        send(pl, fmi2Warning, "logStatusWarning", msg);
        nw->contact_warned = stance;
    }
    set_grf(nw, gx, gy);
    nw->mom[0] = mx; nw->mom[1] = my;
    outputs(pl, nw, q, qd, nw->flat);
    nw->time = t + h;
    memcpy(s, nw, sizeof(State));
    free(nw);
    return fmi2OK;
}

/* the outputs shown for the current parameters (PlantSlave._current): the model, or NaN if invalid */
static void ensure_model(Plant *p) {
    State *s = &p->st;
    if (s->model != 0) return;
    char err[1024];
    s->model = build_model(p, s, err, sizeof err) ? 1 : -1;
    if (s->model < 0) {
        for (int i = 0; i < NFLAT; i++) s->flat[i] = NAN;
        s->steps = s->scuffs = 0;
    }
}

/* the terrain_heights text (a copy; 0 out of memory) */
static int set_terrain_text(Plant *p, const char *text) {
    char *t = malloc(strlen(text) + 1);
    if (!t) return 0;
    strcpy(t, text);
    free(p->terrain_text);
    p->terrain_text = t;
    return 1;
}

/* after a restored State: the heights of the restored text (valid if the saved model was) */
static void reparse_terrain(Plant *p) {
    char err[1024];
    double *tz;
    int ntz;
    if (terrain_parse(p->terrain_text, &tz, &ntz, err, sizeof err)) {
        free(p->tz);
        p->tz = tz; p->ntz = ntz;
    } else if (p->st.model == 1) {
        p->st.model = 0;      /* cannot happen: rebuilt (and refused) on demand */
    }
}

static int reset_state(Plant *p) {
    State *s = &p->st;
    memset(s, 0, sizeof *s);
    memcpy(s->par, PAR_DEFAULT, sizeof s->par);
    s->walking = DEFAULT_WALKING;
    s->contact_check = DEFAULT_CONTACT_CHECK;
    s->terrain_seed = DEFAULT_TERRAIN_SEED;
    s->model = 0;
    free(p->tz);
    p->tz = NULL; p->ntz = 0;
    return set_terrain_text(p, DEFAULT_TERRAIN_HEIGHTS);
}

/* ------------------------------------------------------------------------------------- FMI 2.0 */

#define PLANT(c) ((Plant *)(c))

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                          const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources; (void)visible;
    if (!cb || !name) return NULL;
    if (type != fmi2CoSimulation) {
        if (cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                                   "this FMU supports co-simulation only");
        return NULL;
    }
    if (!guid || strcmp(guid, GAW_GUID) != 0) {
        if (cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                                   "wrong guid: this binary is " GAW_GUID);
        return NULL;
    }
    Plant *p = calloc(1, sizeof(Plant));
    if (!p) return NULL;
    p->cb = *cb;
    p->name = malloc(strlen(name) + 1);
    if (!p->name) { free(p); return NULL; }
    strcpy(p->name, name);
    p->logging = logging ? 1 : 0;
    if (!reset_state(p)) { free(p->name); free(p); return NULL; }
    logf_(p, fmi2OK, "logAll", "plant FMU n = %d, native build %s (%s)", NL, GAW_GUID, GAW_MODEL_NAME);
    return p;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    free(PLANT(c)->name);
    free(PLANT(c)->terrain_text);
    free(PLANT(c)->tz);
    free(c);
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)n; (void)cats;
    if (!c) return fmi2Error;
    PLANT(c)->logging = on ? 1 : 0;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                                           fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    Plant *p = PLANT(c);
    if (!p) return fmi2Error;
    if (p->st.initialized) { error(p, "fmi2SetupExperiment after initialization is ignored"); return fmi2OK; }
    p->st.start_time = start;
    p->st.model = 0;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Plant *p = PLANT(c);
    if (!p) return fmi2Error;
    char err[1024], msg[1200];
    if (!build_model(p, &p->st, err, sizeof err)) {
        p->st.model = -1;
        snprintf(msg, sizeof msg, "invalid parameter at initialization: %s", err);
        error(p, msg);
        return fmi2Error;
    }
    p->st.model = 1;
    p->st.initialized = 1;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

FMI2_Export fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    if (!reset_state(PLANT(c))) { error(PLANT(c), "out of memory"); return fmi2Error; }
    return fmi2OK;
}

static const VarDef *lookup(Plant *p, fmi2ValueReference vr, int type) {
    if (vr >= NVARS || VARS[vr].type != type) {
        char msg[200];
        snprintf(msg, sizeof msg, "unknown %s value reference %u",
                 type == 0 ? "Real" : type == 1 ? "Integer" : type == 2 ? "Boolean" : "String", (unsigned)vr);
        error(p, msg);
        return NULL;
    }
    return &VARS[vr];
}

static int refuse_fixed(Plant *p, const char *name) {
    if (!p->st.initialized) return 0;
    char msg[200];
    snprintf(msg, sizeof msg, "parameter %s is fixed: it cannot be set after initialization", name);
    error(p, msg);
    return 1;
}

/* Get (set = 0) or set (set = 1) nvr variables of one type (0 Real, 1 Integer, 2 Boolean): Real values in r,
   Integer and Boolean ones in iv (both int: fmi2TypesPlatform.h); a set never writes to r or iv */
static fmi2Status access_vars(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, int type, int set,
                              double *r, int *iv) {
    Plant *p = PLANT(c);
    if (!p) return fmi2Error;
    State *s = &p->st;
    for (size_t k = 0; k < nvr; k++) {
        const VarDef *v = lookup(p, vr[k], type);
        if (!v) return fmi2Error;
        if (!set) {
            switch (v->kind) {
            case K_OUT: ensure_model(p); r[k] = s->flat[v->index]; break;
            case K_TAU: r[k] = s->tau[v->index]; break;
            case K_FEXT: r[k] = s->fext[v->index]; break;
            case K_PAR: r[k] = s->par[v->index]; break;
            case K_WALKING: iv[k] = s->walking ? fmi2True : fmi2False; break;
            case K_CONTACT: iv[k] = s->contact_check; break;
            case K_SEED: iv[k] = s->terrain_seed; break;
            default: ensure_model(p); iv[k] = v->index == 0 ? s->steps : s->scuffs;
            }
            continue;
        }
        if (v->kind == K_TAU) { s->tau[v->index] = r[k]; continue; }
        if (v->kind == K_FEXT) { s->fext[v->index] = r[k]; continue; }
        if (v->kind == K_OUT || v->kind == K_COUNT) {
            char msg[200];
            snprintf(msg, sizeof msg, "%s is an output: it cannot be set", v->name);
            error(p, msg);
            return fmi2Error;
        }
        if (refuse_fixed(p, v->name)) return fmi2Error;
        if (v->kind == K_PAR) s->par[v->index] = r[k];
        else if (v->kind == K_WALKING) s->walking = iv[k] ? 1 : 0;
        else if (v->kind == K_SEED) s->terrain_seed = iv[k];
        else s->contact_check = iv[k];
        s->model = 0;                                      /* rebuilt from the parameters on demand */
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return access_vars(c, vr, nvr, 0, 0, value, NULL);
}
FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return access_vars(c, vr, nvr, 0, 1, (double *)value, NULL);
}
FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return access_vars(c, vr, nvr, 1, 0, NULL, value);
}
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return access_vars(c, vr, nvr, 1, 1, NULL, (int *)value);
}
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return access_vars(c, vr, nvr, 2, 0, NULL, value);
}
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return access_vars(c, vr, nvr, 2, 1, NULL, (int *)value);
}

/* the one String variable: the parameter terrain_heights (the text as set; the pointer is valid until the next
   fmi2SetString, fmi2SetFMUstate, fmi2Reset or fmi2FreeInstance) */
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    Plant *p = PLANT(c);
    if (!p) return fmi2Error;
    for (size_t k = 0; k < nvr; k++) {
        if (!lookup(p, vr[k], 3)) return fmi2Error;
        value[k] = p->terrain_text;
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    Plant *p = PLANT(c);
    if (!p) return fmi2Error;
    for (size_t k = 0; k < nvr; k++) {
        const VarDef *v = lookup(p, vr[k], 3);
        if (!v) return fmi2Error;
        if (refuse_fixed(p, v->name)) return fmi2Error;
        if (!set_terrain_text(p, value[k] ? value[k] : "")) { error(p, "out of memory"); return fmi2Error; }
        p->st.model = 0;                                   /* rebuilt from the parameters on demand */
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    Plant *p = PLANT(c);
    if (!p) return fmi2Error;
    if (!p->st.initialized) {
        char msg[200];
        snprintf(msg, sizeof msg, "doStep at t = %s s before initialization", R(t));
        error(p, msg);
        return fmi2Discard;
    }
    return advance(p, t, h);
}

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)c; (void)s; (void)v; return fmi2Discard; }
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    Plant *p = PLANT(c);
    if (!p || s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = p->st.time;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)c; (void)s; (void)v; return fmi2Discard; }
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)c; (void)s; (void)v; return fmi2Discard; }
FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v; return fmi2Discard; }

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    if (c) error(PLANT(c), "canInterpolateInputs is false");
    return fmi2Error;
}
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    if (c) error(PLANT(c), "maxOutputDerivativeOrder is 0");
    return fmi2Error;
}
FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                                    const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                                    fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    if (c) error(PLANT(c), "providesDirectionalDerivative is false");
    return fmi2Error;
}

/* ---- state save/restore: a copy of State (everything but the callbacks, the name and the logging flag) */

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Plant *p = PLANT(c);
    if (!p || !state) return fmi2Error;
    Saved *s = *state ? (Saved *)*state : calloc(1, sizeof(Saved));
    if (!s) return fmi2Error;
    char *text = malloc(strlen(p->terrain_text) + 1);
    if (!text) { if (!*state) free(s); return fmi2Error; }
    strcpy(text, p->terrain_text);
    free(s->text);
    s->text = text;
    memcpy(&s->st, &p->st, sizeof(State));
    *state = s;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Plant *p = PLANT(c);
    if (!p || !state) return fmi2Error;
    const Saved *s = state;
    if (!set_terrain_text(p, s->text ? s->text : "")) { error(p, "out of memory"); return fmi2Error; }
    memcpy(&p->st, &s->st, sizeof(State));
    reparse_terrain(p);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    if (state && *state) { free(((Saved *)*state)->text); free(*state); *state = NULL; }
    return fmi2OK;
}

/* serialized: magic, sizeof(State), the guid (40 bytes), the State, the length of the terrain_heights text (4 bytes)
   and the text */
#define SERIAL_HEADER (4 + 4 + 40)

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c;
    if (!state || !size) return fmi2Error;
    const Saved *s = state;
    *size = SERIAL_HEADER + sizeof(State) + 4 + strlen(s->text ? s->text : "");
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    Plant *p = PLANT(c);
    if (!p || !state) return fmi2Error;
    const Saved *s = state;
    const char *text = s->text ? s->text : "";
    size_t tlen = strlen(text);
    if (size < SERIAL_HEADER + sizeof(State) + 4 + tlen || tlen > 0xFFFFFFFFu) return fmi2Error;
    unsigned magic = SERIAL_MAGIC, len = (unsigned)sizeof(State), tl = (unsigned)tlen;
    char guid[40] = {0};
    strncpy(guid, GAW_GUID, sizeof guid - 1);
    memcpy(bytes, &magic, 4);
    memcpy(bytes + 4, &len, 4);
    memcpy(bytes + 8, guid, 40);
    memcpy(bytes + SERIAL_HEADER, &s->st, sizeof(State));
    memcpy(bytes + SERIAL_HEADER + sizeof(State), &tl, 4);
    memcpy(bytes + SERIAL_HEADER + sizeof(State) + 4, text, tlen);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    Plant *p = PLANT(c);
    unsigned magic, len, tl;
    char guid[40] = {0};
    if (!p || !state) return fmi2Error;
    if (size < SERIAL_HEADER + sizeof(State) + 4) { error(p, "serialized state of the wrong size"); return fmi2Error; }
    memcpy(&magic, bytes, 4);
    memcpy(&len, bytes + 4, 4);
    memcpy(&tl, bytes + SERIAL_HEADER + sizeof(State), 4);
    strncpy(guid, GAW_GUID, sizeof guid - 1);
    if (magic != SERIAL_MAGIC || len != sizeof(State) || memcmp(bytes + 8, guid, 40) != 0) {
        error(p, "serialized state of another FMU (guid or layout differ)");
        return fmi2Error;
    }
    if (size != SERIAL_HEADER + sizeof(State) + 4 + (size_t)tl) {
        error(p, "serialized state of the wrong size");
        return fmi2Error;
    }
    Saved *s = calloc(1, sizeof(Saved));
    char *text = malloc((size_t)tl + 1);
    if (!s || !text) { free(s); free(text); return fmi2Error; }
    memcpy(&s->st, bytes + SERIAL_HEADER, sizeof(State));
    memcpy(text, bytes + SERIAL_HEADER + sizeof(State) + 4, tl);
    text[tl] = 0;
    s->text = text;
    if (*state) { free(((Saved *)*state)->text); free(*state); }
    *state = s;
    return fmi2OK;
}
