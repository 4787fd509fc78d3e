/*
 * libFuzzer harness of a generated controller, through its public header only (built and run by
 * benchmarks/fuzz.sh; clang -fsanitize=fuzzer with ASan + UBSan, or -O2 + UBSan).
 *
 * An input is a short sequence of API calls. Its first byte picks the start: a cold workspace
 * (filled with a poison pattern, then P_init) or one of NSNAP warm snapshots, taken once at start-up
 * along a nominal closed loop (x(k+1) = A x + B u (11a), the environment measured through P_sensing
 * and estimated by P_estimate (20)), so that most inputs solve from a warm plan and cost a few warm
 * solves. The rest decodes into up to MAX_CALLS calls (fewer once the solves used SEQUENCE_BUDGET): init, set_reference, set_budget (small
 * budgets, the shipped default, out-of-range values), solve, a closed-loop step (sensing, estimate,
 * the dynamics), estimate and sensing with hostile arguments, get_info, the status and detail texts,
 * and with -DPG_RTI rti_set_iterations and rti_timing. The solve budget is the shipped one unless
 * the input sets another, so a long solve stays reachable. A solve's arguments come from one regime
 * byte: mostly the closed-loop state with small perturbations (Sigma_e kept symmetric PSD), sometimes
 * wide or huge values, each entry drawn alone (specials: DBL_MAX, denormals, +-Inf, NaN; raw bytes),
 * or NULL pointers.
 *
 * After every call:
 *   - the guard bytes around every output and around both workspaces are intact (ASan also checks
 *     every access);
 *   - the inputs are unchanged;
 *   - the status is in the documented set of the call, the detail in the detail set, and both texts
 *     are non-NULL and non-empty;
 *   - u is finite and inside [u_min, u_max] on every status but NULL_POINTER with u or ws NULL;
 *   - a status >= 0 only when every input was non-NULL, finite and Sigma_e symmetric, and then the
 *     cost is finite;
 *   - estimate leaves mu_e and Sigma_e unchanged on error;
 *   - the solve stayed within its budget (P_info.budget_used <= the budget set, counted, not timed);
 *   - when a worst-case solve bound is given (BOUND_QPS, BOUND_QP_ITERATIONS: benchmarks/fuzz.sh takes
 *     them from the header's <prefix>_WCET_MAX_QPS and _WCET_QP_MAX_ITER, or PACGEN_FUZZ_BOUND), the
 *     solve stayed within it: at most BOUND_QPS QPs (P_info.iterations; with the shipped QP counts of a
 *     step, which rti_set_iterations can raise) and min(budget, BOUND_QPS * BOUND_QP_ITERATIONS)
 *     interior-point iterations (budget_used). This is the hook of the bound check (check_bound).
 * Determinism: when bit 3 of the first byte is set (half of the inputs, so that the other half runs at
 * full speed), the same sequence then runs on a second workspace (at another address, warmed up
 * independently from another poison pattern) and must give bit-identical outputs, call by call
 * (statuses, u, info without its timing, estimates, sensing matrices).
 * A violation prints what failed and aborts (a libFuzzer finding).
 *
 * At exit each process appends "<units> <wall s> <cpu s> <median cpu s> <qps>" to the file named by
 * PACGEN_FUZZ_STATS (benchmarks/fuzz.sh): the largest budget use, wall time and CPU time of its solves,
 * the median CPU time of a solve of the nominal closed loop (measured at start-up, the figure that
 * the slowest solve is compared with; on a loaded machine wall time overstates the work) and the most
 * QPs (P_info.iterations) of one solve.
 *
 * Compile-time inputs: -DPREFIX=... -DHEADER='"<prefix>.h"' and -include nominal.h, which defines
 * NOM_X, NOM_MU, NOM_SIGMA, NOM_Y, NOM_U, NOM_RX, NOM_RU, U_MIN, U_MAX, NOM_A, NOM_B, NOM_XE and
 * NOM_NZETA (written by fuzz.sh from problem.json); -include bound.h may define BOUND_QPS and
 * BOUND_QP_ITERATIONS (the solve bound above).
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include HEADER
#include "pg_test.h"

#define P(name) PG(PREFIX, name)
#define NX P(_NX)
#define NU P(_NU)
#define NE P(_NE)
#define NY P(_NYE)
#define NZ 64 /* >= nzeta: D is written into a guarded buffer of NY * NZ */
#define MAX_CALLS 12
/* A sequence ends once its solves have used this many budget units: every solve keeps the budget set
 * (the shipped one unless the input sets another), and an input costs at most about two solves that
 * run out of it. */
#define SEQUENCE_BUDGET (2L * P(_BUDGET))
#define NSNAP 3         /* warm snapshots, after SNAP_STEPS closed-loop steps */
#define WARM_STEPS 12   /* closed-loop steps of the warm-up (the last snapshot) */
#define MEDIAN_RUNS 3   /* nominal closed loops timed at start-up for the median solve */
static const int SNAP_STEPS[NSNAP] = {1, 4, WARM_STEPS};

typedef P(_workspace) workspace;

typedef struct {
    const uint8_t *data;
    size_t size, pos;
} stream;

static uint8_t next_byte(stream *s) { return s->pos < s->size ? s->data[s->pos++] : 0; }

/* A small signed perturbation in [-1, 1) from one byte. */
static double next_unit(stream *s) { return (double)(int8_t)next_byte(s) / 128.0; }

static double special(uint8_t k) {
    static const double table[] = {0.0, -0.0, 1.0, -1.0, DBL_MAX, -DBL_MAX, 1.7976931348623155e308, DBL_MIN,
                                   4.9406564584124654e-324, -4.9406564584124654e-324, 1e300, -1e300, 1e-300,
                                   INFINITY, -INFINITY, NAN};
    return table[k % (sizeof table / sizeof table[0])];
}

/* One double drawn alone: nominal, nominal + noise * 10^(e - 4), a special value or raw bytes. */
static double next_double(stream *s, double nominal) {
    uint8_t mode = next_byte(s);
    switch (mode % 4) {
    case 0: return nominal;
    case 1: {
        int16_t noise = (int16_t)(next_byte(s) | (next_byte(s) << 8));
        return nominal + (double)noise / 32768.0 * pow(10.0, (double)(mode / 4 % 12) - 4.0);
    }
    case 2: return special(next_byte(s));
    default: {
        uint8_t raw[8];
        double v;
        int i;
        for (i = 0; i < 8; ++i) raw[i] = next_byte(s);
        memcpy(&v, raw, sizeof v);
        return v;
    }
    }
}

static void next_doubles(stream *s, const double *nominal, double *v, int n) {
    int i;
    for (i = 0; i < n; ++i) v[i] = next_double(s, nominal[i]);
}

/* A pointer argument is NULL with probability 1/16 (not at the end of the input: a short input means
 * non-NULL arguments). */
static int is_null(stream *s) { return (next_byte(s) & 15) == 15; }

#ifdef PG_RTI
/* An iteration count: nominal, or in and around the range 1..P_RTI_MAX_ITERATIONS, or extreme. */
static int next_int(stream *s, int nominal) {
    static const int table[] = {0, -1, 1, 2, 3, 7, 30, 50, 100, 1000, 1001, INT_MAX, INT_MIN, 10000001};
    uint8_t k = next_byte(s);
    return k < 128 ? nominal : table[k % (sizeof table / sizeof table[0])];
}
#endif

/* Guarded storage: every output between two canaries (pg_test.h); gws2 is the workspace of the replay. */
PG_GUARDED_OUTPUTS(workspace, P(_info), NU, NE, NY, NZ);
static PG_GUARDED(workspace, ws, , gws2);
#ifdef PG_RTI
static PG_GUARDED(double, v, [5], gt);
#endif

/* The closed loop the harness drives: plant state, estimate and the last input applied. */
typedef struct {
    double x[NX], mu[NE], S[NE * NE], u[NU];
} loop_state;

/* A warm start: the workspace bytes (restored at the same address, so its internal pointers hold)
 * and the loop state at that point. */
typedef struct {
    workspace ws;
    loop_state cl;
    int budget;
} snapshot;
static snapshot snaps[2][NSNAP];

/* The run in progress: which workspace, its loop state and budget, and the output trace. */
typedef struct {
    workspace *ws;
    int replica;         /* 0: gws, 1: gws2 */
    loop_state cl;
    int budget;
    int calls;
    int raised;          /* rti_set_iterations set QP counts other than the shipped ones */
    long used;           /* budget units used by the solves of the sequence so far */
    uint64_t trace[MAX_CALLS + 1];
} run;

static int slowest_units = 0, most_qps = 0;
static double slowest_s = 0.0, slowest_cpu_s = 0.0; /* wall time (P_info) and CPU time */
static double median_cpu_s = 0.0;

static double cpu_now(void) {
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* At exit: the slowest solve of this process and the nominal median, appended to PACGEN_FUZZ_STATS. */
static void report(void) {
    const char *path = getenv("PACGEN_FUZZ_STATS");
    FILE *f = path ? fopen(path, "a") : NULL;
    if (!f) return;
    fprintf(f, "%d %.6f %.6f %.9f %d\n", slowest_units, slowest_s, slowest_cpu_s, median_cpu_s, most_qps);
    fclose(f);
}

#define REQUIRE(cond, ...)                                          \
    do {                                                            \
        if (!(cond)) {                                              \
            fprintf(stderr, "INVARIANT %s (line %d): ", #cond, __LINE__); \
            fprintf(stderr, __VA_ARGS__);                           \
            fprintf(stderr, "\n");                                  \
            abort();                                                \
        }                                                           \
    } while (0)

static void check_guards(const char *call) {
    REQUIRE(PG_OUTPUTS_INTACT() && PG_INTACT(gws2), "%s wrote outside its outputs", call);
#ifdef PG_RTI
    REQUIRE(PG_INTACT(gt), "%s wrote outside its outputs", call);
#endif
}

/* FNV-1a over the bytes of one call's outputs: the determinism trace. */
static void mix(run *r, const void *p, size_t n) {
    const unsigned char *b = (const unsigned char *)p;
    uint64_t h = r->trace[r->calls];
    size_t i;
    for (i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ULL;
    r->trace[r->calls] = h;
}
static void mix_int(run *r, int v) { mix(r, &v, sizeof v); }

static int all_finite(const double *v, int n) {
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

static int symmetric(const double *S) {
    double scale = 1.0;
    int i, j;
    for (i = 0; i < NE * NE; ++i) {
        if (fabs(S[i]) > scale) scale = fabs(S[i]);
    }
    for (i = 0; i < NE; ++i) {
        for (j = i + 1; j < NE; ++j) {
            if (fabs(S[i * NE + j] - S[j * NE + i]) > 1e-9 * scale) return 0;
        }
    }
    return 1;
}

static void check_text(int status) {
    const char *m = P(_status_message)(status), *d = P(_detail_message)(status);
    REQUIRE(m != NULL && m[0] != '\0' && d != NULL && d[0] != '\0', "status/detail text of %d", status);
}

/* The documented statuses of P_solve: OK, the two warnings, the errors -1..-5 (shifted plan) and the same
 * reasons with the terminal controller (-11..-15). */
static int solve_status_documented(int st) {
    return st == P(_OK) || st == P(_ITERATION_LIMIT) || st == P(_TERMINAL_RELAXED) ||
           (st <= P(_NULL_POINTER) && st >= P(_SOLVER_FAILED)) ||
           (st <= P(_NULL_POINTER) + P(_TERMINAL_OFFSET) && st >= P(_SOLVER_FAILED) + P(_TERMINAL_OFFSET));
}

/* ---- the arguments of a solve -------------------------------------------------------------------- */

/* The regime of one solve's arguments (one byte): 0-4 near the closed-loop state (x, mu_e perturbed by
 * 0 or 10^(k-6), k = 1..7, of a unit, Sigma_e scaled and plus a rank-one term, so symmetric PSD), 5 wide or huge (the
 * same structure, perturbations up to 10^300, Sigma_e possibly indefinite), 6 every entry drawn alone
 * (next_double: specials, raw bytes), 7 like 6 with NULL pointers. */
typedef struct {
    double x[NX], mu[NE], S[NE * NE];
    int nws, nx, nmu, nS, nu;
} solve_args;

static void structured(stream *s, const loop_state *cl, solve_args *a, int wide) {
    uint8_t scale_byte = next_byte(s);
    double scale = wide ? pow(10.0, (double)(scale_byte % 31) * 10.0 - 10.0)
                        : (scale_byte % 8 == 0 ? 0.0 : pow(10.0, (double)(scale_byte % 8) - 6.0));
    double v[NE], factor;
    int i, j;
    for (i = 0; i < NX; ++i) a->x[i] = cl->x[i] + scale * next_unit(s);
    for (i = 0; i < NE; ++i) a->mu[i] = cl->mu[i] + scale * next_unit(s);
    factor = pow(2.0, (double)((int)(next_byte(s) % 17) - 8) * (wide ? 8.0 : 0.5));
    for (i = 0; i < NE; ++i) v[i] = scale * next_unit(s);
    for (i = 0; i < NE; ++i) {
        for (j = 0; j < NE; ++j) a->S[i * NE + j] = factor * cl->S[i * NE + j] + v[i] * v[j];
    }
    if (wide && (scale_byte & 0x80)) a->S[0] = -a->S[0] - 1.0; /* indefinite */
}

static void solve_arguments(stream *s, const loop_state *cl, solve_args *a) {
    uint8_t regime = next_byte(s) % 8;
    a->nws = a->nx = a->nmu = a->nS = a->nu = 0;
    if (regime <= 5) {
        structured(s, cl, a, regime == 5);
        return;
    }
    if (regime == 7) {
        a->nws = is_null(s), a->nx = is_null(s), a->nmu = is_null(s), a->nS = is_null(s), a->nu = is_null(s);
    }
    next_doubles(s, cl->x, a->x, NX);
    next_doubles(s, cl->mu, a->mu, NE);
    next_doubles(s, cl->S, a->S, NE * NE);
}

/* ---- the calls ------------------------------------------------------------------------------------- */

static void record_slowest(int units, double wall, double cpu, int qps) {
    if (units > slowest_units) slowest_units = units;
    if (qps > most_qps) most_qps = qps;
    if (wall > slowest_s) slowest_s = wall;
    if (cpu > slowest_cpu_s) slowest_cpu_s = cpu;
}

/* The worst-case bound of one solve, when one is given (see the top); without one the budget check
 * of call_solve is the bound. */
static void check_bound(const run *r, const P(_info) *info) {
#ifdef BOUND_QPS
    long iterations = (long)BOUND_QPS * (long)BOUND_QP_ITERATIONS;
    if (r->budget < iterations) iterations = r->budget;
    REQUIRE(r->raised || info->iterations <= BOUND_QPS, "solve bound: %d QPs > %d (status %d)", info->iterations,
            BOUND_QPS, info->status);
    REQUIRE(info->budget_used <= iterations, "solve bound: %d iterations > %ld (status %d)", info->budget_used,
            iterations, info->status);
#else
    (void)r;
    (void)info;
#endif
}

static void call_solve(run *r, const solve_args *a) {
    double xc[NX], muc[NE], Sc[NE * NE], cpu;
    int st, j, valid;
    memcpy(xc, a->x, sizeof xc);
    memcpy(muc, a->mu, sizeof muc);
    memcpy(Sc, a->S, sizeof Sc);
    for (j = 0; j < NU; ++j) gu.v[j] = -7.25;
    cpu = cpu_now();
    st = P(_solve)(a->nws ? NULL : r->ws, a->nx ? NULL : xc, a->nmu ? NULL : muc, a->nS ? NULL : Sc,
                   a->nu ? NULL : gu.v);
    cpu = cpu_now() - cpu;
    check_guards("solve");
    check_text(st);
    mix_int(r, st);
    REQUIRE(memcmp(xc, a->x, sizeof xc) == 0 && memcmp(muc, a->mu, sizeof muc) == 0 &&
                memcmp(Sc, a->S, sizeof Sc) == 0, "solve changed an input");
    REQUIRE(solve_status_documented(st), "solve gave the undocumented status %d", st);
    if (a->nws || a->nu) {
        REQUIRE(st == P(_NULL_POINTER), "NULL ws/u gave %d", st);
        for (j = 0; j < NU; ++j) REQUIRE(gu.v[j] == -7.25, "u written although ws or u is NULL");
        return;
    }
    mix(r, gu.v, sizeof(double) * NU);
    for (j = 0; j < NU; ++j)
        REQUIRE(isfinite(gu.v[j]) && gu.v[j] >= U_MIN[j] && gu.v[j] <= U_MAX[j], "status %d: u[%d] = %g", st, j,
                gu.v[j]);
    valid = !a->nx && !a->nmu && !a->nS && all_finite(a->x, NX) && all_finite(a->mu, NE) &&
            all_finite(a->S, NE * NE) && symmetric(a->S);
    REQUIRE(st < 0 || valid, "status %d for invalid inputs", st);
    P(_get_info)(r->ws, &ginfo.v);
    check_guards("get_info");
    REQUIRE(ginfo.v.status == st, "info.status %d != %d", ginfo.v.status, st);
    REQUIRE(ginfo.v.detail >= P(_DETAIL_NONE) && ginfo.v.detail <= P(_DETAIL_SLACK_USED), "detail %d of status %d",
            ginfo.v.detail, st);
    REQUIRE(st < 0 || isfinite(ginfo.v.cost), "status %d with the cost %g", st, ginfo.v.cost);
    REQUIRE(ginfo.v.budget_used >= 0 && ginfo.v.budget_used <= r->budget, "budget_used %d > budget %d",
            ginfo.v.budget_used, r->budget);
    mix_int(r, ginfo.v.status);
    mix_int(r, ginfo.v.detail);
    mix_int(r, ginfo.v.iterations);
    mix_int(r, ginfo.v.budget_used);
    mix(r, &ginfo.v.cost, sizeof ginfo.v.cost);
    check_bound(r, &ginfo.v);
    record_slowest(ginfo.v.budget_used, ginfo.v.solve_time_s, cpu, ginfo.v.iterations);
    r->used += ginfo.v.budget_used;
    memcpy(r->cl.u, gu.v, sizeof r->cl.u);
}

static void call_set_reference(run *r, stream *s) {
    double r_x[NX], r_u[NU], rxc[NX], ruc[NU];
    uint8_t regime = next_byte(s) % 4;
    int nws = 0, nrx = 0, nru = 0, st;
    if (regime == 0) { /* the design's reference: accepted, forgets the plan */
        memcpy(r_x, NOM_RX, sizeof r_x);
        memcpy(r_u, NOM_RU, sizeof r_u);
    } else {
        if (regime == 3) nws = is_null(s), nrx = is_null(s), nru = is_null(s);
        next_doubles(s, NOM_RX, r_x, NX);
        next_doubles(s, NOM_RU, r_u, NU);
    }
    memcpy(rxc, r_x, sizeof r_x);
    memcpy(ruc, r_u, sizeof r_u);
    st = P(_set_reference)(nws ? NULL : r->ws, nrx ? NULL : r_x, nru ? NULL : r_u);
    check_guards("set_reference");
    check_text(st);
    mix_int(r, st);
    REQUIRE(memcmp(r_x, rxc, sizeof r_x) == 0 && memcmp(r_u, ruc, sizeof r_u) == 0, "set_reference changed r");
    REQUIRE(st == P(_OK) || st == P(_NULL_POINTER) || st == P(_NONFINITE_INPUT) || st == P(_INVALID_ARGUMENT),
            "set_reference gave %d", st);
    REQUIRE(st != P(_OK) || (all_finite(r_x, NX) && all_finite(r_u, NU)), "a non-finite reference was accepted");
    REQUIRE(regime != 0 || st == P(_OK), "the design's reference was rejected (%d)", st);
}

/* The closed loop advances one sampling time: the measurement at the true environment (19b) with
 * noise zeta, the estimate (20) from it, and the plant (11a) with the last input plus noise w. */
static void call_step(run *r, stream *s) {
    double C[NY * NE], D[NY * NZ], y[NY], zeta[NZ], noise = pow(10.0, (double)(next_byte(s) % 6) - 5.0);
    double xn[NX];
    int i, j, st;
    st = P(_sensing)(r->cl.x, r->cl.u, NOM_XE, C, D);
    mix_int(r, st);
    if (st != P(_OK)) return;
    for (i = 0; i < NOM_NZETA; ++i) zeta[i] = next_unit(s);
    for (i = 0; i < NY; ++i) {
        y[i] = 0.0;
        for (j = 0; j < NE; ++j) y[i] += C[i * NE + j] * NOM_XE[j];
        for (j = 0; j < NOM_NZETA; ++j) y[i] += D[i * NOM_NZETA + j] * zeta[j];
    }
    memcpy(gmu.v, r->cl.mu, sizeof r->cl.mu);
    memcpy(gS.v, r->cl.S, sizeof r->cl.S);
    st = P(_estimate)(r->ws, r->cl.x, r->cl.u, y, gmu.v, gS.v);
    check_guards("estimate");
    check_text(st);
    mix_int(r, st);
    if (st == P(_OK)) {
        REQUIRE(all_finite(gmu.v, NE) && all_finite(gS.v, NE * NE) && symmetric(gS.v), "estimate OK, not finite");
        mix(r, gmu.v, sizeof(double) * NE);
        mix(r, gS.v, sizeof(double) * NE * NE);
        memcpy(r->cl.mu, gmu.v, sizeof r->cl.mu);
        memcpy(r->cl.S, gS.v, sizeof r->cl.S);
    }
    for (i = 0; i < NX; ++i) {
        xn[i] = noise * next_unit(s);
        for (j = 0; j < NX; ++j) xn[i] += NOM_A[i * NX + j] * r->cl.x[j];
        for (j = 0; j < NU; ++j) xn[i] += NOM_B[i * NU + j] * r->cl.u[j];
    }
    memcpy(r->cl.x, xn, sizeof xn);
}

static void call_estimate(run *r, stream *s) {
    double x[NX], u[NU], y[NY], xc[NX], uc[NU], yc[NY], mu0[NE], S0[NE * NE];
    int nws = is_null(s), nx = is_null(s), nu = is_null(s), ny = is_null(s), nmu = is_null(s), nS = is_null(s), st;
    next_doubles(s, r->cl.x, x, NX);
    next_doubles(s, r->cl.u, u, NU);
    next_doubles(s, NOM_Y, y, NY);
    next_doubles(s, r->cl.mu, gmu.v, NE);
    next_doubles(s, r->cl.S, gS.v, NE * NE);
    memcpy(xc, x, sizeof x);
    memcpy(uc, u, sizeof u);
    memcpy(yc, y, sizeof y);
    memcpy(mu0, gmu.v, sizeof mu0);
    memcpy(S0, gS.v, sizeof S0);
    st = P(_estimate)(nws ? NULL : r->ws, nx ? NULL : x, nu ? NULL : u, ny ? NULL : y, nmu ? NULL : gmu.v,
                      nS ? NULL : gS.v);
    check_guards("estimate");
    check_text(st);
    mix_int(r, st);
    REQUIRE(memcmp(x, xc, sizeof x) == 0 && memcmp(u, uc, sizeof u) == 0 && memcmp(y, yc, sizeof y) == 0,
            "estimate changed an input");
    REQUIRE(st == P(_OK) || (st <= P(_NULL_POINTER) && st >= P(_SIGMA_INDEFINITE)), "estimate gave %d", st);
    if (st != P(_OK)) {
        REQUIRE(memcmp(gmu.v, mu0, sizeof mu0) == 0 && memcmp(gS.v, S0, sizeof S0) == 0,
                "estimate error %d changed the estimate", st);
    } else {
        REQUIRE(all_finite(gmu.v, NE) && all_finite(gS.v, NE * NE) && symmetric(gS.v), "estimate OK, not finite");
        mix(r, gmu.v, sizeof(double) * NE);
        mix(r, gS.v, sizeof(double) * NE * NE);
    }
}

static void call_sensing(run *r, stream *s) {
    double x[NX], u[NU], xe[NE];
    int nx = is_null(s), nu = is_null(s), nxe = is_null(s), nC = is_null(s), nD = is_null(s), st;
    next_doubles(s, r->cl.x, x, NX);
    next_doubles(s, r->cl.u, u, NU);
    next_doubles(s, NOM_XE, xe, NE);
    st = P(_sensing)(nx ? NULL : x, nu ? NULL : u, nxe ? NULL : xe, nC ? NULL : gC.v, nD ? NULL : gD.v);
    check_guards("sensing");
    check_text(st);
    mix_int(r, st);
    REQUIRE(st == P(_OK) || st == P(_NULL_POINTER) || st == P(_NONFINITE_INPUT), "sensing gave %d", st);
    if (st == P(_OK)) {
        REQUIRE(all_finite(gC.v, NY * NE) && all_finite(gD.v, NY * NOM_NZETA), "sensing OK with a non-finite C/D");
        mix(r, gC.v, sizeof(double) * NY * NE);
        mix(r, gD.v, sizeof(double) * NY * NOM_NZETA);
    }
}

/* Budgets: the shipped default most of the time, small ones (where a solve stops early), a few
 * larger ones up to the default, and values out of range. */
static void call_set_budget(run *r, stream *s) {
    static const int table[] = {1, 2, 3, 5, 8, 13, 30, 100, 400, P(_BUDGET) / 2, 0, -1, INT_MIN, INT_MAX,
                                P(_BUDGET_MAX) + 1};
    uint8_t k = next_byte(s);
    int nws = (k & 0x7f) == 0x7f, b = k < 96 ? P(_BUDGET) : table[k % (sizeof table / sizeof table[0])], st;
    st = P(_set_budget)(nws ? NULL : r->ws, b);
    check_guards("set_budget");
    mix_int(r, st);
    if (nws) {
        REQUIRE(st == P(_NULL_POINTER), "set_budget NULL ws gave %d", st);
        return;
    }
    REQUIRE((st == P(_OK)) == (b >= 1 && b <= P(_BUDGET_MAX)), "set_budget(%d) gave %d", b, st);
    REQUIRE(st == P(_OK) || st == P(_INVALID_ARGUMENT), "set_budget(%d) gave %d", b, st);
    if (st == P(_OK)) r->budget = b;
}

static void call_get_info(run *r, stream *s) {
    int nws = is_null(s), ninfo = is_null(s);
    P(_get_info)(nws ? NULL : r->ws, ninfo ? NULL : &ginfo.v);
    check_guards("get_info");
}

#ifdef PG_RTI
static void call_rti(run *r, stream *s) {
    int nws = is_null(s), it = next_int(s, 1), su = next_int(s, 30), st;
    st = P(_rti_set_iterations)(nws ? NULL : r->ws, it, su);
    check_guards("rti_set_iterations");
    mix_int(r, st);
    if (!nws) {
        int ok = it >= 1 && su >= 1 && it <= P(_RTI_MAX_ITERATIONS) && su <= P(_RTI_MAX_ITERATIONS);
        REQUIRE((st == P(_OK)) == ok, "rti_set_iterations(%d, %d) gave %d", it, su, st);
        REQUIRE(st == P(_OK) || st == P(_INVALID_ARGUMENT), "rti_set_iterations gave %d", st);
        if (st == P(_OK)) r->raised = it != P(_RTI_ITERATIONS) || su != P(_RTI_STARTUP_ITERATIONS);
    } else {
        REQUIRE(st == P(_NULL_POINTER), "rti_set_iterations NULL ws gave %d", st);
    }
    P(_rti_timing)(is_null(s) ? NULL : r->ws, is_null(s) ? NULL : gt.v);
    check_guards("rti_timing");
}
#endif

/* A cold workspace: every byte a poison pattern (different per replica, so that a read of a byte
 * P_init did not set shows as a difference between the two runs), then P_init. */
static void cold_start(run *r) {
    memset(r->ws, r->replica ? 0xff : 0x5a, sizeof *r->ws);
    REQUIRE(P(_init)(r->ws) == P(_OK), "init");
    r->budget = P(_BUDGET);
    memcpy(r->cl.x, NOM_X, sizeof r->cl.x);
    memcpy(r->cl.mu, NOM_MU, sizeof r->cl.mu);
    memcpy(r->cl.S, NOM_SIGMA, sizeof r->cl.S);
    memcpy(r->cl.u, NOM_U, sizeof r->cl.u);
}

/* One nominal closed-loop step: a solve at the loop state, then the loop advances (no noise). */
static double nominal_step(run *r) {
    static const uint8_t quiet[1] = {0};
    stream s = {quiet, 0, 0};
    solve_args a;
    double cpu;
    memcpy(a.x, r->cl.x, sizeof a.x);
    memcpy(a.mu, r->cl.mu, sizeof a.mu);
    memcpy(a.S, r->cl.S, sizeof a.S);
    a.nws = a.nx = a.nmu = a.nS = a.nu = 0;
    cpu = cpu_now();
    call_solve(r, &a);
    cpu = cpu_now() - cpu;
    call_step(r, &s);
    return cpu;
}

static int compare_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Run the decoded sequence of the input on replica `replica`. */
static void run_sequence(run *r, int replica, const uint8_t *data, size_t size) {
    stream s = {data, size, 0};
    uint8_t start = next_byte(&s);
    memset(r, 0, sizeof *r);
    r->replica = replica;
    r->ws = replica ? &gws2.ws : &gws.ws;
    if (start % 8 == 0) {
        cold_start(r);
    } else {
        const snapshot *snap = &snaps[replica][(start % 8 - 1) % NSNAP];
        memcpy(r->ws, &snap->ws, sizeof *r->ws);
        r->cl = snap->cl;
        r->budget = snap->budget;
    }
    while (s.pos < s.size && r->calls < MAX_CALLS && r->used < SEQUENCE_BUDGET) {
        uint8_t op = next_byte(&s);
        switch (op % 12) {
        case 0: REQUIRE(P(_init)(r->ws) == P(_OK), "init"); r->budget = P(_BUDGET); r->raised = 0; break;
        case 1: call_set_reference(r, &s); break;
        case 2: case 3: case 4: {
            solve_args a;
            solve_arguments(&s, &r->cl, &a);
            call_solve(r, &a);
            break;
        }
        case 5: case 6: call_step(r, &s); break;
        case 7: call_estimate(r, &s); break;
        case 8: call_sensing(r, &s); break;
        case 9: call_set_budget(r, &s); break;
        case 10: call_get_info(r, &s); break;
        default:
#ifdef PG_RTI
            if (op & 0x10) {
                call_rti(r, &s);
                break;
            }
#endif
            check_text((int)(int8_t)next_byte(&s));
            break;
        }
        ++r->calls;
    }
}

int LLVMFuzzerInitialize(int *argc, char ***argv) {
    static run r;
    static double times[MEDIAN_RUNS * WARM_STEPS];
    uint64_t first[WARM_STEPS] = {0};
    int replica, k, m, n = 0;
    (void)argc;
    (void)argv;
    PG_ARM_OUTPUTS();
    PG_ARM(gws2);
#ifdef PG_RTI
    PG_ARM(gt);
#endif
    /* the warm snapshots of both replicas, along the same nominal closed loop */
    for (replica = 0; replica < 2; ++replica) {
        memset(&r, 0, sizeof r);
        r.replica = replica;
        r.ws = replica ? &gws2.ws : &gws.ws;
        cold_start(&r);
        for (k = 1, m = 0; k <= WARM_STEPS; ++k) {
            r.calls = 0;
            r.trace[0] = 0;
            nominal_step(&r);
            if (replica == 0) first[k - 1] = r.trace[0];
            REQUIRE(first[k - 1] == r.trace[0], "warm-up step %d differs between two workspaces", k);
            if (m < NSNAP && k == SNAP_STEPS[m]) {
                memcpy(&snaps[replica][m].ws, r.ws, sizeof *r.ws);
                snaps[replica][m].cl = r.cl;
                snaps[replica][m].budget = r.budget;
                ++m;
            }
        }
    }
    /* the nominal median: CPU time of the solves of MEDIAN_RUNS closed loops from a cold start */
    for (m = 0; m < MEDIAN_RUNS; ++m) {
        memset(&r, 0, sizeof r);
        r.ws = &gws.ws;
        cold_start(&r);
        for (k = 0; k < WARM_STEPS; ++k) times[n++] = nominal_step(&r);
    }
    qsort(times, (size_t)n, sizeof times[0], compare_double);
    median_cpu_s = times[n / 2];
    slowest_units = most_qps = 0;
    slowest_s = slowest_cpu_s = 0.0;
    atexit(report);
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static run a, b;
    int k;
    run_sequence(&a, 0, data, size);
    if (size == 0 || !(data[0] & 8)) return 0;
    run_sequence(&b, 1, data, size);
    REQUIRE(a.calls == b.calls, "the replay made %d calls, the first run %d", b.calls, a.calls);
    for (k = 0; k < a.calls; ++k)
        REQUIRE(a.trace[k] == b.trace[k], "call %d gave other outputs on a second workspace", k);
    return 0;
}
