/*
 * The stage functions of the OCP (8) (pacgen.backends.structured.stage_code) called N times from C with a
 * caller-owned work buffer: gcc -DPREFIX=pk -DHEADER='"pk_stages.h"' -DN_MAX=.. -DOUT_MAX=.. -pthread
 * and linked with -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free.
 *
 * Input file: N, s_k (k = 0..N), u_k (k < N), p_k (k = 0..N), lam_f, pi_k (k < N), nu_k (k < N),
 * nu_N. Per stage k < N it calls dyn_jac, cost_grad, con_jac, hess_exact and hess_cvx
 * (hess_cvx_first at k = 0), at stage N cost_grad_N, con_jac_N, hess_exact_N and hess_cvx_N, then
 * the rollout s_{k+1} = dyn(s_k, u_k, p_k) from s_0 and mean_step(mu_k), and prints
 *     "values v..."       every output in that order (%.17g),
 *     "allocations n"     heap allocations during one evaluation of all of them (must be 0),
 *     "reentrant 1"       when two threads, each with its own work buffer, evaluating all of them
 *                         at once and repeatedly, get bit-identical results to the sequential run,
 *     "work_ok 1"         when every function's CasADi work sizes fit the header's SZ macros.
 */
#include <pthread.h>

#include HEADER
#include "pg_alloc.h"
#include "pg_test.h"

#define P(name) PG(PREFIX, name)
#define NS P(_STAGES_NS)
#define NU P(_STAGES_NU)
#define NP P(_STAGES_NP)
#define NC P(_STAGES_NC)
#define NCN P(_STAGES_NC_N)
#define ONE(n) ((n) > 0 ? (n) : 1)
#define REPEAT 200


/* Everything a call may write besides its outputs: CasADi's work arrays, owned by the caller. */
typedef struct {
    const casadi_real *arg[P(_STAGES_SZ_ARG)];
    casadi_real *res[P(_STAGES_SZ_RES)];
    casadi_int iw[P(_STAGES_SZ_IW)];
    casadi_real w[P(_STAGES_SZ_W)];
} stage_work;

typedef struct {
    int (*eval)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);
    int (*work)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);
    const casadi_int *(*sparsity_out)(casadi_int);
    casadi_int (*n_out)(void);
} stage_fn;

#define FN(name) {P(name), P(name##_work), P(name##_sparsity_out), P(name##_n_out)}
enum { DYN, DYN_JAC, COST_GRAD, CON_JAC, HESS, HESS_CVX, HESS_FIRST, COST_GRAD_N, CON_JAC_N, HESS_N, HESS_CVX_N,
       MEAN, N_FN };
static const stage_fn fns[N_FN] = {FN(_dyn), FN(_dyn_jac), FN(_cost_grad), FN(_con_jac), FN(_hess_exact),
                                   FN(_hess_cvx), FN(_hess_cvx_first), FN(_cost_grad_N), FN(_con_jac_N),
                                   FN(_hess_exact_N), FN(_hess_cvx_N), FN(_mean_step)};

/* the inputs, read once, then only read */
static int N;
static casadi_real S[N_MAX + 1][NS], U[N_MAX][NU], PRM[N_MAX + 1][NP], lam_f, PI[N_MAX][NS];
static casadi_real NUK[N_MAX][ONE(NC)], NUN[ONE(NCN)];

static casadi_int nnz(const casadi_int *sp) {
    /* CasADi's compressed column format; {nrow, ncol, 1} is a dense pattern */
    return sp[2] == 1 && sp[1] > 0 ? sp[0] * sp[1] : sp[2 + sp[1]];
}

/* One call: inputs `in`, outputs appended at *cursor. */
static int call(int which, stage_work *ws, const casadi_real **in, int n_in, casadi_real **cursor) {
    const stage_fn *f = &fns[which];
    casadi_int i, n_out = f->n_out();
    for (i = 0; i < n_in; ++i) ws->arg[i] = in[i];
    for (i = 0; i < n_out; ++i) {
        ws->res[i] = *cursor;
        *cursor += nnz(f->sparsity_out(i));
    }
    return f->eval(ws->arg, ws->res, ws->iw, ws->w, 0);
}

/* Every output, in the order of the header comment, into out; its length, or -1 on a failed call. */
static long evaluate(stage_work *ws, casadi_real *out) {
    casadi_real *cur = out, s[NS], *next;
    int k, bad = 0;
    for (k = 0; k < N; ++k) {
        const casadi_real *in[6] = {S[k], U[k], PRM[k], &lam_f, PI[k], NUK[k]};
        bad |= call(DYN_JAC, ws, in, 3, &cur);
        bad |= call(COST_GRAD, ws, in, 3, &cur);
        bad |= call(CON_JAC, ws, in, 3, &cur);
        bad |= call(HESS, ws, in, 6, &cur);
        bad |= call(k == 0 ? HESS_FIRST : HESS_CVX, ws, in, 6, &cur);
    }
    {
        const casadi_real *in[4] = {S[N], PRM[N], &lam_f, NUN};
        bad |= call(COST_GRAD_N, ws, in, 2, &cur);
        bad |= call(CON_JAC_N, ws, in, 2, &cur);
        bad |= call(HESS_N, ws, in, 4, &cur);
        bad |= call(HESS_CVX_N, ws, in, 4, &cur);
    }
    memcpy(s, S[0], sizeof s);
    for (k = 0; k < N; ++k) {
        const casadi_real *in[3] = {s, U[k], PRM[k]};
        next = cur;
        bad |= call(DYN, ws, in, 3, &cur);
        memcpy(s, next, sizeof s);
    }
    for (k = 0; k < N; ++k) {
        const casadi_real *in[1] = {PRM[k]};   /* mu_k leads p_k */
        bad |= call(MEAN, ws, in, 1, &cur);
    }
    if (cur - out > OUT_MAX) {
        printf("FAIL: OUT_MAX %d is too small for %ld outputs\n", OUT_MAX, (long)(cur - out));
        exit(1);
    }
    return bad ? -1 : (long)(cur - out);
}

typedef struct {
    stage_work ws;
    casadi_real out[OUT_MAX];
    long n;
    int same;
    const casadi_real *expect;
} job;

static void *run(void *arg) {
    job *j = (job *)arg;
    int r;
    j->same = 1;
    for (r = 0; r < REPEAT; ++r) {
        memset(&j->ws, 0xff, sizeof j->ws);       /* a work buffer's content is never an input */
        j->n = evaluate(&j->ws, j->out);
        j->same &= j->n > 0 && memcmp(j->out, j->expect, (size_t)j->n * sizeof(casadi_real)) == 0;
    }
    return NULL;
}

static job seq, th[2];

int main(int argc, char **argv) {
    int k, i, work_ok = 1;
    long before, n;
    pthread_t tid[2];
    FILE *f;
    if (argc < 2 || !(f = fopen(argv[1], "r"))) return 2;
    N = pg_read_int(f);
    if (N < 1 || N > N_MAX) return 2;
    for (k = 0; k <= N; ++k) pg_read(f, S[k], NS);
    for (k = 0; k < N; ++k) pg_read(f, U[k], NU);
    for (k = 0; k <= N; ++k) pg_read(f, PRM[k], NP);
    pg_read(f, &lam_f, 1);
    for (k = 0; k < N; ++k) pg_read(f, PI[k], NS);
    for (k = 0; k < N; ++k) pg_read(f, NUK[k], NC);
    pg_read(f, NUN, NCN);
    fclose(f);

    for (i = 0; i < N_FN; ++i) {
        casadi_int a, r, iw, w;
        fns[i].work(&a, &r, &iw, &w);
        work_ok &= a <= P(_STAGES_SZ_ARG) && r <= P(_STAGES_SZ_RES) && iw <= P(_STAGES_SZ_IW) && w <= P(_STAGES_SZ_W);
    }
    printf("work_ok %d\n", work_ok);

    before = n_alloc;
    n = evaluate(&seq.ws, seq.out);
    printf("allocations %ld\n", n_alloc - before);
    if (n < 0) {
        printf("FAIL: a stage function returned nonzero\n");
        return 1;
    }
    printf("values");
    for (i = 0; i < n; ++i) printf(" %.17g", seq.out[i]);
    printf("\n");

    for (i = 0; i < 2; ++i) {
        th[i].expect = seq.out;
        if (pthread_create(&tid[i], NULL, run, &th[i]) != 0) return 1;
    }
    for (i = 0; i < 2; ++i) pthread_join(tid[i], NULL);
    printf("reentrant %d\n", th[0].same && th[1].same && th[0].n == n && th[1].n == n);
    return 0;
}
