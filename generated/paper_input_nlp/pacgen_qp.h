/*
 * pacgen_qp.h: the stage-structured QP core of the C runtime (docs/qp_core.md).
 *
 * Solves the stage-wise QP of the linearized OCP (8) of "On the Stability Properties of
 * Perception-aware Chance-constrained MPC in Uncertain Environments": stages k = 0..N with
 * z_k = [x_k; u_k] (nx_k + nu_k values, nu_N = 0),
 *
 *   min  sum_k 1/2 z_k' H_k z_k + g_k' z_k                    (H_k symmetric PSD, x-u cross terms allowed)
 *   s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,  k = 0..N-1       (the linearized (8b)-(8d))
 *        x_0 = the given x0                                    ((8e))
 *        lb_k <= z_k <= ub_k                                   (any side may be -inf / +inf)
 *        lg_k <= G_k z_k <= ug_k,  G_k = [C_k D_k]             (the stage rows (8f)-(8g); at k = N the
 *                                                              terminal polytope (8h))
 *
 * by a primal-dual interior point method (Mehrotra predictor-corrector) whose Newton system is
 * solved by a Riccati recursion over the stages: time and memory linear in N, no factorization is
 * cached between solves (the stage matrices change every SQP iteration).
 *
 * Hand-written once and unit-tested (tests/c/test_qp.c, tests/test_qp_core.py); a backend copies
 * it unchanged next to a controller (pacgen.backends.common.qp_header). Standalone: it does not
 * need pacgen_rt.h, and its pg_qp_real follows the same switch (double, or float with
 * PACGEN_FLOAT), so it is the same type as pacgen_rt.h's pg_real. Every function is static: two controllers linked into one program never
 * clash. C99, no heap, no globals, no I/O: every mutable byte lives in the caller's memory block,
 * so two workspaces can run in two threads. Deterministic: the same inputs give the same bits.
 *
 * Matrices are dense and column-major (the layout of CasADi's dense outputs), so that the Jacobian
 * of the stage dynamics with respect to z_k is [A_k B_k] as one array, and that of the stage rows
 * is G_k = [C_k D_k].
 */
#ifndef PACGEN_QP_H
#define PACGEN_QP_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

/* The arithmetic: double, or float when PACGEN_FLOAT is defined (the switch of pacgen_rt.h, so that
 * pg_qp_real and pacgen_rt.h's pg_real are the same type). */
#ifdef PACGEN_FLOAT
typedef float pg_qp_real;
#define PGQP_R(v) v##f
#define PGQP_FABS fabsf
#define PGQP_SQRT sqrtf
#else
typedef double pg_qp_real;
#define PGQP_R(v) v
#define PGQP_FABS fabs
#define PGQP_SQRT sqrt
#endif

#if defined(__GNUC__)
#define PG_QP_FN static __attribute__((unused))
/* The one-line helpers of the inner loops: inlined also at -Os (a call per side and iteration
 * otherwise costs more than the helper's work on a Cortex-M4). */
#define PGQP_INLINE static inline __attribute__((always_inline))
#else
#define PG_QP_FN static
#define PGQP_INLINE static inline
#endif

/* Status codes of pg_qp_solve (pg_qp_message gives the text). */
#define PG_QP_SOLVED 0           /* every residual within its tolerance */
#define PG_QP_MAX_ITER 1         /* the iteration bound was reached: the iterate is the last one */
#define PG_QP_INFEASIBLE 2       /* a certificate of primal infeasibility was found */
#define PG_QP_NUMERICAL (-1)     /* a non-finite iterate or a failed factorization */
#define PG_QP_BAD_INPUT (-2)     /* NULL pointer, non-finite data or options, lb > ub, lg > ug */

/* Values of pg_qp_opts.warm_start. */
#define PG_QP_COLD 0
#define PG_QP_WARM 1
#define PG_QP_WARM_DUAL 2

/* The largest stage dimension (nx_k, nu_k or ng_k) and horizon pg_qp_memsize accepts. */
#define PG_QP_MAX_DIM 4096
#define PG_QP_MAX_N 100000

/* Dimensions: N and, for k = 0..N, nx[k], nu[k] (nu[N] must be 0) and ng[k] (general rows).
 * Only read by pg_qp_memsize and pg_qp_create (which copies them into the workspace). */
typedef struct {
    int N;
    const int *nx;
    const int *nu;
    const int *ng;
} pg_qp_dims;

/* A generated kernel: one stage's dense work at its compile-time size, on the structural nonzeros
 * of its data (docs/qp_core.md, "Generated kernels"), in CasADi's calling convention (casadi_real
 * is pg_qp_real, casadi_int is int; iw and w are NULL: the kernel keeps its values in locals, and
 * no argument aliases another). */
typedef int (*pg_qp_kernel)(const pg_qp_real **arg, pg_qp_real **res, int *iw, pg_qp_real *w, int mem);

/* The kernels of one stage k (n = nx_k + nu_k); a NULL member is done by the core's loops. The core
 * uses a table only with h_packed = 1, the products with G_k only where the rows are on.
 *   factor  res[0] = L_k, the Riccati factor packed by rows as the loops write it, from arg[0] H_k
 *           (packed lower triangle), arg[1] the n box weights with the regularization, arg[2] the
 *           ng_k row weights, arg[3] G_k, arg[4] [A_k B_k], arg[5] Lxx of stage k + 1 packed by rows
 *           (arg[4], arg[5] empty at k = N), arg[6] the pivot floor PGQP_PIVOT. Not used at stage 0
 *           (only its input columns are factored). A nonzero return or a diagonal entry of L_k
 *           that is not positive and finite is a lost pivot, as in the loops.
 *   ab, abt res[0] = [A_k B_k] arg[1] (nx_{k+1} values), [A_k B_k]' arg[1] (n values); arg[0] = [A_k B_k]
 *   h       res[0] = H_k arg[1]; arg[0] = H_k (packed)
 *   g, gt   res[0] = G_k arg[1] (ng_k values), G_k' arg[1] (n values); arg[0] = G_k
 *   pmul    res[0] = P_k arg[1] + arg[2] (nx_k values), P_k = Lxx Lxx' of this stage's factor
 *           arg[0] = L_k (the cost-to-go the stage before uses) */
typedef struct {
    pg_qp_kernel factor, ab, abt, h, g, gt, pmul;
} pg_qp_kernels;

/* The data of one QP: arrays of N + 1 stage pointers (N for AB and b). Read only, never written.
 * With n_k = nx[k] + nu[k]:
 *   H[k]   n_k x n_k, symmetric: both triangles stored column-major (the lower one is read), or,
 *          with opts.h_packed = 1, the lower triangle only, packed column by column (column j
 *          holds rows j..n_k-1; n_k (n_k + 1) / 2 values), which halves the caller's storage
 *   g[k]   n_k
 *   AB[k]  nx[k+1] x n_k, column-major: [A_k B_k]          (k < N)
 *   b[k]   nx[k+1]                                          (k < N)
 *   lb[k], ub[k]  n_k box bounds on z_k; -inf / +inf sides are absent; the array lb (ub) or an
 *                 entry lb[k] may be NULL: no lower (upper) bounds at that stage. The x_0 part of
 *                 the stage-0 bounds is ignored (x_0 is fixed).
 *   G[k]   ng[k] x n_k, column-major; lg[k], ug[k] ng[k] (infinite sides absent; entries may be
 *          NULL when ng[k] = 0)
 *   x0     nx[0]
 *   rows_off  NULL, or N + 1 flags: rows_off[k] != 0 drops the general rows of stage k (e.g. the
 *             terminal rows (8h) when re-solving the relaxed problem), as if ng[k] were 0.
 *   kernels   NULL, or N + 1 entries: stage k's generated kernels (pg_qp_kernels), or NULL for
 *             the core's loops at that stage. */
typedef struct {
    const pg_qp_real *const *H;
    const pg_qp_real *const *g;
    const pg_qp_real *const *AB;
    const pg_qp_real *const *b;
    const pg_qp_real *const *lb;
    const pg_qp_real *const *ub;
    const pg_qp_real *const *G;
    const pg_qp_real *const *lg;
    const pg_qp_real *const *ug;
    const pg_qp_real *x0;
    const unsigned char *rows_off;
    const pg_qp_kernels *const *kernels;
} pg_qp_data;

/* Options (pg_qp_default_opts fills them; double and float defaults differ).
 *   max_iter    the iteration bound of one solve (>= 0); each iteration is one Riccati
 *               factorization and two back-substitutions, so the bound is a bound in time
 *   tol_stat    |stationarity|_inf (Lagrangian gradient)
 *   tol_eq      |dynamics residual|_inf
 *   tol_ineq    |bound and row violation|_inf
 *   tol_comp    the mean complementarity s'lambda / m
 *   reg         primal regularization added to the diagonal of the Newton matrix only (the
 *               residuals use the exact H), so that PSD and zero Hessian blocks factorize
 *   h_packed    0: every H[k] is a full n_k x n_k array; 1: its packed lower triangle (pg_qp_data)
 *   soft        0: every side is a constraint. > 0: the elastic mode, an l1 penalty of weight soft
 *               on the violation of every row side and of every state bound (the x part of the box
 *               of stages k >= 1): min ... + soft sum_i t_i s.t. c_i(z) + t_i >= 0, t_i >= 0 for
 *               those sides, the input bounds kept as constraints. The elastic QP always has a
 *               feasible point (any inputs within their bounds, the states from the dynamics), so
 *               it never reports PG_QP_INFEASIBLE; where the strict QP is feasible and soft exceeds
 *               every multiplier of its solution, both have the same solution (an exact penalty).
 *               pg_qp_info.slack is sum_i t_i at the final iterate, the linearized l1 violation.
 *   warm_start  0 (PG_QP_COLD): start from z = 0 (x_0 = x0), lambda = 1;
 *               1 (PG_QP_WARM): from the workspace's current primal-dual iterate (the last solution,
 *               or what pg_qp_set_z / pg_qp_set_pi wrote);
 *               2 (PG_QP_WARM_DUAL): z = 0 (x_0 = x0) but the multipliers (pi, lambda) of the
 *               workspace: for a sequence of QPs in the step from the last solution (an SQP or RTI
 *               iteration), whose primal start is 0 but whose active set is the last one's.
 *               A warm start reads the iterate of the workspace's block: use it after a solve in
 *               that block (pg_qp_reuse keeps it from one QP to the next). */
typedef struct {
    int max_iter;
    pg_qp_real tol_stat;
    pg_qp_real tol_eq;
    pg_qp_real tol_ineq;
    pg_qp_real tol_comp;
    pg_qp_real reg;
    int warm_start;
    int h_packed;
    pg_qp_real soft;
} pg_qp_opts;

/* What a solve did. */
typedef struct {
    int status;          /* as returned by pg_qp_solve */
    int iter;            /* iterations used (<= max_iter) */
    pg_qp_real res_stat;    /* final residuals, as compared with the tolerances */
    pg_qp_real res_eq;
    pg_qp_real res_ineq;
    pg_qp_real res_comp;
    pg_qp_real obj;         /* sum_k 1/2 z_k' H_k z_k + g_k' z_k at the final iterate */
    pg_qp_real slack;       /* elastic mode (opts.soft > 0): sum of the elastic slacks t_i; else 0 */
} pg_qp_info;

/* The workspace: a header at the start of the caller's block; the rest of the block holds every
 * array. Opaque: use the functions below. */
typedef struct pg_qp_ws pg_qp_ws;

/* Bytes of the memory block for dims (including alignment slack), or 0 when dims are invalid
 * (NULL, N < 1 or > PG_QP_MAX_N, a dimension < 0 or > PG_QP_MAX_DIM, nu[N] != 0). Linear in N. */
PG_QP_FN size_t pg_qp_memsize(const pg_qp_dims *dims);

/* Lays out a workspace for dims in mem (size bytes, any alignment) and returns it, or NULL when
 * dims are invalid or size < pg_qp_memsize(dims). Writes only inside [mem, mem + size). */
PG_QP_FN pg_qp_ws *pg_qp_create(const pg_qp_dims *dims, void *mem, size_t size);

/* As pg_qp_create, but when mem already holds the workspace pg_qp_create laid out for dims at this
 * address, that workspace with its iterate (the last solution) is returned unchanged, so that the
 * next solve can warm-start from it; otherwise (a fresh or moved block, other dims) it is laid out
 * and cleared as by pg_qp_create. Lets a caller keep no pointer into its memory between solves.
 * The block must have been written before (e.g. zeroed once, or by an earlier create). */
PG_QP_FN pg_qp_ws *pg_qp_reuse(const pg_qp_dims *dims, void *mem, size_t size);

/* Moves the multipliers of the workspace's iterate one stage towards stage 0 (stage k takes stage
 * k + 1's wherever their dimensions agree: pi when nx[k+1] = nx[k+2], the box sides when n_k =
 * n_{k+1}, the row sides when ng[k] = ng[k+1]; the rest keep theirs), the shift of a receding
 * horizon before a warm start (PG_QP_WARM_DUAL) at the next sampling time. */
PG_QP_FN void pg_qp_shift(pg_qp_ws *ws);

PG_QP_FN void pg_qp_default_opts(pg_qp_opts *opts);

/* Solves the QP of data (of the workspace's dims) with opts; info may be NULL. Returns a status
 * code. Never loops past opts->max_iter iterations, reads data only, writes only the workspace and
 * info. On PG_QP_SOLVED and PG_QP_MAX_ITER the workspace holds the last iterate. */
PG_QP_FN int pg_qp_solve(pg_qp_ws *ws, const pg_qp_data *data, const pg_qp_opts *opts, pg_qp_info *info);

/* The text of a status code ("unknown status" for others). */
PG_QP_FN const char *pg_qp_message(int status);

/* The solution of the last solve, stage k (0 <= k <= N; NULL / no-op outside):
 *   pg_qp_z   z_k = [x_k; u_k] (n_k values, inside the workspace)
 *   pg_qp_pi  the multiplier of x_{k+1} = A_k x_k + B_k u_k + b_k (nx[k+1] values, k < N)
 *   pg_qp_y_box  writes n_k values lambda_ub - lambda_lb (>0 at an active upper bound)
 *   pg_qp_y_g    writes ng[k] values lambda_ug - lambda_lg (0 for dropped rows)
 * so that the KKT conditions read, at every stage (the x_0 part of stage 0 excluded):
 *   H_k z_k + g_k + [A_k B_k]' pi_k - [pi_{k-1}; 0] + y_box_k + G_k' y_g_k = 0
 * (pi_{-1} = 0, no [A B]' pi term at k = N). Same sign convention as OSQP's y and CasADi's lam_g. */
PG_QP_FN const pg_qp_real *pg_qp_z(const pg_qp_ws *ws, int k);
PG_QP_FN const pg_qp_real *pg_qp_pi(const pg_qp_ws *ws, int k);
PG_QP_FN void pg_qp_y_box(const pg_qp_ws *ws, int k, pg_qp_real *out);
PG_QP_FN void pg_qp_y_g(const pg_qp_ws *ws, int k, pg_qp_real *out);

/* Warm start: overwrite the primal iterate of stage k (n_k values) or the dynamics multiplier of
 * stage k (nx[k+1] values) before a solve with warm_start = 1 (e.g. the shifted last solution). */
PG_QP_FN void pg_qp_set_z(pg_qp_ws *ws, int k, const pg_qp_real *z);
PG_QP_FN void pg_qp_set_pi(pg_qp_ws *ws, int k, const pg_qp_real *pi);

/* ---------------------------------------------------------------------------------------------
 * Implementation. Notation of docs/qp_core.md: every inequality side i of stage k is written
 * c_i(z) = J_i z_k - d_i >= 0 with slack s_i >= 0 and multiplier lambda_i >= 0; the sides of a stage
 * are [lower box (n_k), upper box (n_k), lower rows (ng_k), upper rows (ng_k)], absent sides
 * (infinite bounds, the x_0 part of stage 0, dropped rows) are masked out. In the elastic mode
 * (opts.soft = rho > 0) a soft side reads c_i(z) + t_i - s_i = 0 with t_i >= 0 of cost rho t_i and
 * its multiplier eta_i = rho - lambda_i >= 0 (the stationarity in t_i), complementarity t_i eta_i;
 * eliminating (s, t) from the Newton system leaves the side's weight 1 / (s / lambda + t / eta)
 * where a hard side has lambda / s (docs/qp_core.md, "The elastic mode").
 * ------------------------------------------------------------------------------------------- */

/* Internal constants (overridable at compile time for experiments). */
#ifdef PACGEN_FLOAT
#define PGQP_TOL_STAT_DEF 1e-3  /* the defaults of pg_qp_default_opts */
#define PGQP_TOL_FEAS_DEF 1e-4
#define PGQP_TOL_COMP_DEF 1e-4
#define PGQP_REG_DEF 1e-6
#define PGQP_INF_RATIO_DEF 1e-4 /* the Farkas test |E'pi - J'lambda| <= ratio * certificate value */
#define PGQP_REG_MIN_DEF 1e-6   /* the first raised regularization, relative to the gradient's scale */
#define PGQP_PIVOT_DEF 1e-5     /* the pivot floor of pgqp_chol, relative to the diagonal */
#define PGQP_COMP_FLOOR_DEF 0.5 /* the floor of the centering target, relative to tol_comp */
#else
#define PGQP_TOL_STAT_DEF 1e-8
#define PGQP_TOL_FEAS_DEF 1e-8
#define PGQP_TOL_COMP_DEF 1e-9
#define PGQP_REG_DEF 1e-10
#define PGQP_INF_RATIO_DEF 1e-7
#define PGQP_REG_MIN_DEF 1e-12
#define PGQP_PIVOT_DEF 1e-13
#define PGQP_COMP_FLOOR_DEF 0.1
#endif
#ifndef PGQP_INF_RATIO
#define PGQP_INF_RATIO ((pg_qp_real)PGQP_INF_RATIO_DEF)
#endif
#ifndef PGQP_REG_MIN
#define PGQP_REG_MIN ((pg_qp_real)PGQP_REG_MIN_DEF)
#endif
#ifndef PGQP_PIVOT
#define PGQP_PIVOT ((pg_qp_real)PGQP_PIVOT_DEF)
#endif
#ifndef PGQP_COMP_FLOOR
#define PGQP_COMP_FLOOR ((pg_qp_real)PGQP_COMP_FLOOR_DEF)
#endif
#define PGQP_TAU PGQP_R(0.995) /* fraction to the boundary */
#ifndef PGQP_WARM_FLOOR
#define PGQP_WARM_FLOOR PGQP_R(1e-2) /* the smallest slack and multiplier of a warm start */
#endif
#define PGQP_REG_TRIES 4
#ifndef PGQP_DIVERGE
#define PGQP_DIVERGE PGQP_R(1000.0)
#endif 
#define PGQP_BACKTRACKS 3
#define PGQP_ALIGN 16
#define PGQP_SIZE_LIMIT (SIZE_MAX / 8 / sizeof(pg_qp_real))
/* Entry (i, j), i >= j, of a lower triangle stored packed row by row (row i holds columns 0..i
 * back to back), so that the dot products of the factorization and the solves run over contiguous
 * memory. */
#define PGQP_ROW(i) (((i) * ((i) + 1)) / 2)
#define PGQP_LP(i, j) (PGQP_ROW(i) + (j))

typedef struct {
    int nx, nu, ng, nx1;               /* nx1 = nx of stage k + 1 (0 at k = N) */
    pg_qp_real *z, *dz, *rd;              /* n: iterate, step, Lagrangian gradient */
    pg_qp_real *pi, *dpi, *rb;            /* nx1: dynamics multiplier, its step, dynamics residual */
    pg_qp_real *s, *lam, *ds, *dlam;      /* m = 2 n + 2 ng: slacks, multipliers, their steps */
    pg_qp_real *t, *eta, *dt;             /* m: the elastic mode's slacks, their multipliers, the step of t */
    pg_qp_real *gz;                       /* ng: G z at the iterate (pgqp_constraints) */
    pg_qp_real *L;                        /* the stage's Riccati factor [Luu 0; Lxu Lxx], packed (PGQP_LP) */
    pg_qp_real *p, *y;                    /* nx, nu: the cost-to-go's gradient, Luu^{-1} r_u */
    unsigned char *act;                /* m: 1 where the side is present */
} pgqp_stage;

struct pg_qp_ws {
    int N;
    int maxn;
    int h_packed;    /* the layout of H[k] in the data of the current solve (pg_qp_opts.h_packed) */
    pg_qp_real soft; /* the elastic penalty of the current solve (pg_qp_opts.soft; 0: strict) */
    pgqp_stage *st;  /* N + 1 */
    pg_qp_real *M;      /* maxn x maxn scratch: the stage's Newton matrix */
    pg_qp_real *T;      /* maxn x maxn scratch: P_{k+1} [A_k B_k] */
    pg_qp_real *v;      /* maxn scratch */
    pg_qp_real *w;      /* maxm scratch: one value per side of a stage */
    pg_qp_real *c;      /* maxm scratch: c(z) of a stage, from which r_p = c(z) - s is formed where used */
};

static int pgqp_all_finite(const pg_qp_real *v, size_t n) {
    size_t i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

static size_t pgqp_round(size_t b) { return (b + PGQP_ALIGN - 1) / PGQP_ALIGN * PGQP_ALIGN; }

/* The real count and side count of a layout; 0 on invalid dims. */
static int pgqp_count(const pg_qp_dims *d, size_t *reals, size_t *sides, int *maxn, int *maxm) {
    int k;
    *maxm = 1;
    *reals = 0;
    *sides = 0;
    *maxn = 1;
    if (d == NULL || d->nx == NULL || d->nu == NULL || d->ng == NULL) return 0;
    if (d->N < 1 || d->N > PG_QP_MAX_N) return 0;
    if (d->nu[d->N] != 0) return 0;
    for (k = 0; k <= d->N; ++k) {
        size_t nx = (size_t)d->nx[k], nu = (size_t)d->nu[k], ng = (size_t)d->ng[k], n, nx1, m;
        if (d->nx[k] < 0 || d->nu[k] < 0 || d->ng[k] < 0) return 0;
        if (d->nx[k] > PG_QP_MAX_DIM || d->nu[k] > PG_QP_MAX_DIM || d->ng[k] > PG_QP_MAX_DIM) return 0;
        n = nx + nu;
        nx1 = k < d->N ? (size_t)d->nx[k + 1] : 0;
        m = 2 * n + 2 * ng;
        if ((int)n > *maxn) *maxn = (int)n;
        if ((int)m > *maxm) *maxm = (int)m;
        if (k < d->N && d->nx[k + 1] > *maxn) *maxn = d->nx[k + 1];
        *reals += 3 * n + 3 * nx1 + 7 * m + ng + n * (n + 1) / 2 + nx + nu;
        *sides += m;
        /* a block whose byte count would wrap size_t (a 32-bit core) is refused, not wrapped */
        if (*reals > PGQP_SIZE_LIMIT || *sides > PGQP_SIZE_LIMIT) return 0;
    }
    *reals += 2 * (size_t)(*maxn) * (size_t)(*maxn) + (size_t)(*maxn) + 2 * (size_t)(*maxm);
    return 1;
}

PG_QP_FN size_t pg_qp_memsize(const pg_qp_dims *dims) {
    size_t reals, sides;
    int maxn, maxm;
    if (!pgqp_count(dims, &reals, &sides, &maxn, &maxm)) return 0;
    return PGQP_ALIGN + pgqp_round(sizeof(struct pg_qp_ws)) +
           pgqp_round((size_t)(dims->N + 1) * sizeof(pgqp_stage)) + pgqp_round(reals * sizeof(pg_qp_real)) + sides;
}

PG_QP_FN pg_qp_ws *pg_qp_create(const pg_qp_dims *dims, void *mem, size_t size) {
    size_t reals, sides, need, pad;
    int maxn, maxm, k;
    unsigned char *base, *c;
    pg_qp_ws *ws;
    pg_qp_real *r;
    if (mem == NULL || !pgqp_count(dims, &reals, &sides, &maxn, &maxm)) return NULL;
    need = pg_qp_memsize(dims);
    if (size < need) return NULL;
    pad = (PGQP_ALIGN - (size_t)((uintptr_t)mem % PGQP_ALIGN)) % PGQP_ALIGN;
    base = (unsigned char *)mem + pad;
    ws = (pg_qp_ws *)(void *)base;
    ws->N = dims->N;
    ws->maxn = maxn;
    ws->st = (pgqp_stage *)(void *)(base + pgqp_round(sizeof(struct pg_qp_ws)));
    r = (pg_qp_real *)(void *)((unsigned char *)ws->st + pgqp_round((size_t)(dims->N + 1) * sizeof(pgqp_stage)));
    c = (unsigned char *)(r + reals);
    memset(r, 0, reals * sizeof(pg_qp_real));
    memset(c, 0, sides);
    ws->M = r;
    r += (size_t)maxn * (size_t)maxn;
    ws->T = r;
    r += (size_t)maxn * (size_t)maxn;
    ws->v = r;
    r += maxn;
    ws->w = r;
    r += maxm;
    ws->c = r;
    r += maxm;
    for (k = 0; k <= dims->N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int n, m;
        st->nx = dims->nx[k];
        st->nu = dims->nu[k];
        st->ng = dims->ng[k];
        st->nx1 = k < dims->N ? dims->nx[k + 1] : 0;
        n = st->nx + st->nu;
        m = 2 * n + 2 * st->ng;
        st->z = r; r += n;
        st->dz = r; r += n;
        st->rd = r; r += n;
        st->pi = r; r += st->nx1;
        st->dpi = r; r += st->nx1;
        st->rb = r; r += st->nx1;
        st->s = r; r += m;
        st->lam = r; r += m;
        st->ds = r; r += m;
        st->dlam = r; r += m;
        st->t = r; r += m;
        st->eta = r; r += m;
        st->dt = r; r += m;
        st->gz = r; r += st->ng;
        st->L = r; r += n * (n + 1) / 2;
        st->p = r; r += st->nx;
        st->y = r; r += st->nu;
        st->act = c; c += m;
    }
    return ws;
}

PG_QP_FN pg_qp_ws *pg_qp_reuse(const pg_qp_dims *dims, void *mem, size_t size) {
    size_t reals, sides, pad;
    int maxn, maxm, k;
    unsigned char *base;
    pg_qp_ws *ws;
    if (mem == NULL || !pgqp_count(dims, &reals, &sides, &maxn, &maxm) || size < pg_qp_memsize(dims)) return NULL;
    pad = (PGQP_ALIGN - (size_t)((uintptr_t)mem % PGQP_ALIGN)) % PGQP_ALIGN;
    base = (unsigned char *)mem + pad;
    ws = (pg_qp_ws *)(void *)base;
    /* the layout is a function of (dims, address): a header whose pointers are those create would
     * write here is the one it wrote (a moved block's pointers point elsewhere) */
    if (ws->N != dims->N || ws->maxn != maxn ||
        ws->st != (pgqp_stage *)(void *)(base + pgqp_round(sizeof(struct pg_qp_ws))) ||
        ws->M != (pg_qp_real *)(void *)((unsigned char *)ws->st + pgqp_round((size_t)(dims->N + 1) * sizeof(pgqp_stage))))
        return pg_qp_create(dims, mem, size);
    for (k = 0; k <= dims->N; ++k) {
        const pgqp_stage *st = &ws->st[k];
        if (st->nx != dims->nx[k] || st->nu != dims->nu[k] || st->ng != dims->ng[k]) return pg_qp_create(dims, mem, size);
    }
    return ws;
}

PG_QP_FN void pg_qp_shift(pg_qp_ws *ws) {
    int k, i;
    if (ws == NULL) return;
    for (k = 0; k < ws->N; ++k) {
        pgqp_stage *st = &ws->st[k];
        const pgqp_stage *nt = &ws->st[k + 1];
        int n = st->nx + st->nu, n1 = nt->nx + nt->nu;
        if (nt->nx1 == st->nx1) {
            for (i = 0; i < st->nx1; ++i) st->pi[i] = nt->pi[i];
        }
        if (n1 == n) {
            for (i = 0; i < 2 * n; ++i) st->lam[i] = nt->lam[i];
        }
        if (nt->ng == st->ng) {
            for (i = 0; i < 2 * st->ng; ++i) st->lam[2 * n + i] = nt->lam[2 * n1 + i];
        }
    }
}

PG_QP_FN void pg_qp_default_opts(pg_qp_opts *opts) {
    if (opts == NULL) return;
    opts->max_iter = 100;
    opts->tol_stat = (pg_qp_real)PGQP_TOL_STAT_DEF;
    opts->tol_eq = (pg_qp_real)PGQP_TOL_FEAS_DEF;
    opts->tol_ineq = (pg_qp_real)PGQP_TOL_FEAS_DEF;
    opts->tol_comp = (pg_qp_real)PGQP_TOL_COMP_DEF;
    opts->reg = (pg_qp_real)PGQP_REG_DEF;
    opts->warm_start = 0;
    opts->h_packed = 0;
    opts->soft = PGQP_R(0.0);
}

PG_QP_FN const char *pg_qp_message(int status) {
    switch (status) {
    case PG_QP_SOLVED: return "solved";
    case PG_QP_MAX_ITER: return "iteration bound reached";
    case PG_QP_INFEASIBLE: return "primal infeasible";
    case PG_QP_NUMERICAL: return "numerical failure (non-finite iterate or failed factorization)";
    case PG_QP_BAD_INPUT: return "bad input (NULL pointer, non-finite data, lower bound above upper bound)";
    default: return "unknown status";
    }
}

/* Bound k-th stage arrays, NULL where absent. */
PGQP_INLINE const pg_qp_real *pgqp_at(const pg_qp_real *const *a, int k) { return a == NULL ? NULL : a[k]; }

PGQP_INLINE int pgqp_rows_on(const pg_qp_data *d, int k, int ng) {
    return ng > 0 && (d->rows_off == NULL || d->rows_off[k] == 0);
}

/* Stage k's kernel table: NULL when the loops do its work (no table, or H not packed). */
PGQP_INLINE const pg_qp_kernels *pgqp_kern(const pg_qp_ws *ws, const pg_qp_data *d, int k) {
    return d->kernels != NULL && ws->h_packed ? d->kernels[k] : NULL;
}

/* res[0] = f(arg[0], arg[1], arg[2]) for a product kernel (the kernels cannot fail). */
PGQP_INLINE void pgqp_call(pg_qp_kernel f, const pg_qp_real *a, const pg_qp_real *x, const pg_qp_real *y,
                           pg_qp_real *out) {
    const pg_qp_real *arg[3];
    pg_qp_real *res[1];
    arg[0] = a;
    arg[1] = x;
    arg[2] = y;
    res[0] = out;
    (void)f(arg, res, NULL, NULL, 0);
}

/* 1 when side i of stage k (m sides, n = nx + nu) is elastic in this solve: the soft mode is on, the
 * side is present and it is a row side or a state bound (the input bounds stay constraints). */
PGQP_INLINE int pgqp_soft(const pg_qp_ws *ws, const pgqp_stage *st, int i) {
    int n = st->nx + st->nu, j = i < n ? i : i - n;
    return ws->soft > PGQP_R(0.0) && st->act[i] && (i >= 2 * n || j < st->nx);
}

/* The weight of side i in the Newton matrix: lambda / s, or 1 / (s / lambda + t / eta) when elastic. */
PGQP_INLINE pg_qp_real pgqp_weight(const pg_qp_ws *ws, const pgqp_stage *st, int i) {
    if (pgqp_soft(ws, st, i)) return PGQP_R(1.0) / (st->s[i] / st->lam[i] + st->t[i] / st->eta[i]);
    return st->lam[i] / st->s[i];
}

/* 1 when a lower side lo and an upper side hi are valid (NaN, lo = +inf, hi = -inf, lo > hi are not). */
static int pgqp_sides_valid(pg_qp_real lo, pg_qp_real hi) {
    if (isnan(lo) || isnan(hi)) return 0;
    if ((isinf(lo) && lo > 0) || (isinf(hi) && hi < 0)) return 0;
    return lo <= hi;
}

/* Checks the data and the options and sets the masks of the present sides: 0 or PG_QP_BAD_INPUT. */
static int pgqp_check(pg_qp_ws *ws, const pg_qp_data *d, const pg_qp_opts *o) {
    int k, i;
    if (d->H == NULL || d->g == NULL || d->AB == NULL || d->b == NULL || d->x0 == NULL) return PG_QP_BAD_INPUT;
    if (o->max_iter < 0 || !isfinite(o->reg) || o->reg < 0) return PG_QP_BAD_INPUT;
    if (o->warm_start < PG_QP_COLD || o->warm_start > PG_QP_WARM_DUAL) return PG_QP_BAD_INPUT;
    if (o->h_packed != 0 && o->h_packed != 1) return PG_QP_BAD_INPUT;
    ws->h_packed = o->h_packed;
    if (!isfinite(o->soft) || o->soft < 0) return PG_QP_BAD_INPUT;
    ws->soft = o->soft;
    if (isnan(o->tol_stat) || isnan(o->tol_eq) || isnan(o->tol_ineq) || isnan(o->tol_comp)) return PG_QP_BAD_INPUT;
    if (!pgqp_all_finite(d->x0, (size_t)ws->st[0].nx)) return PG_QP_BAD_INPUT;
    for (k = 0; k <= ws->N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int n = st->nx + st->nu, ng = st->ng;
        const pg_qp_real *lb = pgqp_at(d->lb, k), *ub = pgqp_at(d->ub, k);
        if (d->H[k] == NULL || d->g[k] == NULL) return PG_QP_BAD_INPUT;
        if (!pgqp_all_finite(d->H[k], o->h_packed ? (size_t)n * (size_t)(n + 1) / 2 : (size_t)n * (size_t)n) ||
            !pgqp_all_finite(d->g[k], (size_t)n))
            return PG_QP_BAD_INPUT;
        if (k < ws->N && st->nx1 > 0) {
            if (d->AB[k] == NULL || d->b[k] == NULL) return PG_QP_BAD_INPUT;
            if (!pgqp_all_finite(d->AB[k], (size_t)st->nx1 * (size_t)n) || !pgqp_all_finite(d->b[k], (size_t)st->nx1))
                return PG_QP_BAD_INPUT;
        }
        for (i = 0; i < n; ++i) {
            pg_qp_real lo = lb ? lb[i] : -INFINITY, hi = ub ? ub[i] : INFINITY;
            if (!pgqp_sides_valid(lo, hi)) return PG_QP_BAD_INPUT;
            st->act[i] = (unsigned char)(isfinite(lo) && !(k == 0 && i < st->nx));
            st->act[n + i] = (unsigned char)(isfinite(hi) && !(k == 0 && i < st->nx));
        }
        if (pgqp_rows_on(d, k, ng)) {
            const pg_qp_real *lg = pgqp_at(d->lg, k), *ug = pgqp_at(d->ug, k);
            if (d->G == NULL || d->G[k] == NULL) return PG_QP_BAD_INPUT;
            if (!pgqp_all_finite(d->G[k], (size_t)ng * (size_t)n)) return PG_QP_BAD_INPUT;
            for (i = 0; i < ng; ++i) {
                pg_qp_real lo = lg ? lg[i] : -INFINITY, hi = ug ? ug[i] : INFINITY;
                if (!pgqp_sides_valid(lo, hi)) return PG_QP_BAD_INPUT;
                st->act[2 * n + i] = (unsigned char)isfinite(lo);
                st->act[2 * n + ng + i] = (unsigned char)isfinite(hi);
            }
        } else {
            for (i = 0; i < 2 * ng; ++i) st->act[2 * n + i] = 0;
        }
    }
    return 0;
}

/* c(z) of the present sides of stage k into out (m values; 0 on absent sides); the rows' G z is
 * computed and kept in st->gz with refresh = 1, else taken from st->gz (z unchanged since). */
static void pgqp_constraints(pgqp_stage *st, const pg_qp_data *d, int k, const pg_qp_kernels *kn, const pg_qp_real *z,
                             int refresh, pg_qp_real *out) {
    int n = st->nx + st->nu, ng = st->ng, i, j;
    const pg_qp_real *lb = pgqp_at(d->lb, k), *ub = pgqp_at(d->ub, k);
    for (i = 0; i < n; ++i) {
        out[i] = st->act[i] ? z[i] - lb[i] : PGQP_R(0.0);
        out[n + i] = st->act[n + i] ? ub[i] - z[i] : PGQP_R(0.0);
    }
    if (pgqp_rows_on(d, k, ng)) {
        const pg_qp_real *G = d->G[k], *lg = pgqp_at(d->lg, k), *ug = pgqp_at(d->ug, k);
        if (refresh && kn != NULL && kn->g != NULL) {
            pgqp_call(kn->g, G, z, NULL, st->gz);
        } else if (refresh) {
            for (i = 0; i < ng; ++i) {
                pg_qp_real gz = PGQP_R(0.0);
                for (j = 0; j < n; ++j) gz += G[i + ng * j] * z[j];
                st->gz[i] = gz;
            }
        }
        for (i = 0; i < ng; ++i) {
            pg_qp_real gz = st->gz[i];
            out[2 * n + i] = st->act[2 * n + i] ? gz - lg[i] : PGQP_R(0.0);
            out[2 * n + ng + i] = st->act[2 * n + ng + i] ? ug[i] - gz : PGQP_R(0.0);
        }
    } else {
        for (i = 0; i < 2 * ng; ++i) out[2 * n + i] = PGQP_R(0.0);
    }
}

/* out += J' w for stage k (n values): box sides +-e_i, row sides +-G_i. scratch: ng + n values
 * (the kernel's argument and result). */
static void pgqp_jt(const pgqp_stage *st, const pg_qp_data *d, int k, const pg_qp_kernels *kn, const pg_qp_real *w,
                    pg_qp_real *out, pg_qp_real *scratch) {
    int n = st->nx + st->nu, ng = st->ng, i, j;
    for (i = 0; i < n; ++i) out[i] += w[i] - w[n + i];
    if (pgqp_rows_on(d, k, ng) && kn != NULL && kn->gt != NULL) {
        for (i = 0; i < ng; ++i) scratch[i] = w[2 * n + i] - w[2 * n + ng + i];
        pgqp_call(kn->gt, d->G[k], scratch, NULL, scratch + ng);
        for (j = 0; j < n; ++j) out[j] += scratch[ng + j];
    } else if (pgqp_rows_on(d, k, ng)) {
        const pg_qp_real *G = d->G[k];
        for (j = 0; j < n; ++j) {
            pg_qp_real acc = PGQP_R(0.0);
            for (i = 0; i < ng; ++i) acc += G[i + ng * j] * (w[2 * n + i] - w[2 * n + ng + i]);
            out[j] += acc;
        }
    }
}

/* out = J dz for stage k (m values). */
static void pgqp_j(const pgqp_stage *st, const pg_qp_data *d, int k, const pg_qp_kernels *kn, const pg_qp_real *dz,
                   pg_qp_real *out) {
    int n = st->nx + st->nu, ng = st->ng, i, j;
    for (i = 0; i < n; ++i) {
        out[i] = dz[i];
        out[n + i] = -dz[i];
    }
    if (pgqp_rows_on(d, k, ng) && kn != NULL && kn->g != NULL) {
        pgqp_call(kn->g, d->G[k], dz, NULL, out + 2 * n);
        for (i = 0; i < ng; ++i) out[2 * n + ng + i] = -out[2 * n + i];
    } else if (pgqp_rows_on(d, k, ng)) {
        const pg_qp_real *G = d->G[k];
        for (i = 0; i < ng; ++i) {
            pg_qp_real acc = PGQP_R(0.0);
            for (j = 0; j < n; ++j) acc += G[i + ng * j] * dz[j];
            out[2 * n + i] = acc;
            out[2 * n + ng + i] = -acc;
        }
    } else {
        for (i = 0; i < 2 * ng; ++i) out[2 * n + i] = PGQP_R(0.0);
    }
}

/* Column j of the lower triangle of H from its diagonal on: entry (i, j), i >= j, is at [i - j]
 * (H full column-major, or packed column by column). */
PGQP_INLINE const pg_qp_real *pgqp_hcol(const pg_qp_real *H, int n, int packed, int j) {
    return packed ? H + (size_t)j * (size_t)n - (size_t)j * (size_t)(j - 1) / 2 : H + (size_t)j * (size_t)n + (size_t)j;
}

/* out = H z, H symmetric of which the lower triangle is read. */
static void pgqp_symv(const pg_qp_real *H, int n, int packed, const pg_qp_real *z, pg_qp_real *out) {
    int i, j;
    for (i = 0; i < n; ++i) out[i] = PGQP_R(0.0);
    for (j = 0; j < n; ++j) {
        const pg_qp_real *Hj = pgqp_hcol(H, n, packed, j) - j;
        out[j] += Hj[j] * z[j];
        for (i = j + 1; i < n; ++i) {
            out[i] += Hj[i] * z[j];
            out[j] += Hj[i] * z[i];
        }
    }
}

typedef struct {
    pg_qp_real stat, eq, ineq, comp, obj;
    pg_qp_real t_norm, phi; /* the infeasibility certificate's |E'pi - J'lambda|_inf and its value */
    /* the scales of the residuals: the largest term of each (for the stationarity: of H z, g and
     * the multipliers), so that a tolerance is relative to the rounding error it can reach */
    pg_qp_real sc_stat, sc_eq, sc_ineq;
    pg_qp_real slack; /* the elastic mode's sum of t */
} pgqp_res;

PGQP_INLINE pg_qp_real pgqp_maxabs(pg_qp_real m, pg_qp_real v) {
    pg_qp_real a = PGQP_FABS(v);
    return (a > m || isnan(a)) ? a : m;
}

/* Residuals of the current iterate: rd, rb of every stage and the norms of every residual. */
static void pgqp_residuals(pg_qp_ws *ws, const pg_qp_data *d, pgqp_res *r) {
    int k, i, N = ws->N;
    size_t mtot = 0;
    pg_qp_real comp = PGQP_R(0.0);
    r->stat = r->eq = r->ineq = r->obj = r->t_norm = r->phi = PGQP_R(0.0);
    r->sc_stat = r->sc_eq = r->sc_ineq = r->slack = PGQP_R(0.0);
    for (k = 0; k <= N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int n = st->nx + st->nu, m = 2 * n + 2 * st->ng, first = k == 0 ? st->nx : 0;
        pg_qp_real *t = ws->v;
        const pg_qp_kernels *kn = pgqp_kern(ws, d, k);
        /* t = E'pi - J'lambda (the dual part of the Lagrangian gradient) */
        for (i = 0; i < n; ++i) t[i] = PGQP_R(0.0);
        if (k < N) {
            const pg_qp_real *AB = d->AB[k];
            int nx1 = st->nx1, j, fast = kn != NULL && kn->ab != NULL && kn->abt != NULL && nx1 > 0;
            if (fast) {
                pgqp_call(kn->abt, AB, st->pi, NULL, t);
                pgqp_call(kn->ab, AB, st->z, NULL, st->rb);
            } else {
                for (j = 0; j < n; ++j) {
                    pg_qp_real acc = PGQP_R(0.0);
                    for (i = 0; i < nx1; ++i) acc += AB[i + nx1 * j] * st->pi[i];
                    t[j] = acc;
                }
            }
            /* rb = A x + B u + b - x_{k+1} */
            for (i = 0; i < nx1; ++i) {
                pg_qp_real acc = PGQP_R(0.0);
                int jj;
                if (fast) {
                    acc = st->rb[i];
                } else {
                    for (jj = 0; jj < n; ++jj) acc += AB[i + nx1 * jj] * st->z[jj];
                }
                r->sc_eq = pgqp_maxabs(pgqp_maxabs(pgqp_maxabs(r->sc_eq, acc), d->b[k][i]), ws->st[k + 1].z[i]);
                acc += d->b[k][i] - ws->st[k + 1].z[i];
                st->rb[i] = acc;
                r->sc_stat = pgqp_maxabs(r->sc_stat, st->pi[i]);
                r->eq = pgqp_maxabs(r->eq, acc);
                r->phi += st->pi[i] * acc;
            }
        }
        if (k > 0) {
            const pg_qp_real *pim = ws->st[k - 1].pi;
            for (i = 0; i < st->nx; ++i) t[i] -= pim[i];
        }
        for (i = 0; i < m; ++i) ws->w[i] = st->act[i] ? -st->lam[i] : PGQP_R(0.0);
        pgqp_jt(st, d, k, kn, ws->w, t, ws->c);
        /* rd = H z + g + t */
        if (kn != NULL && kn->h != NULL)
            pgqp_call(kn->h, d->H[k], st->z, NULL, st->rd);
        else
            pgqp_symv(d->H[k], n, ws->h_packed, st->z, st->rd);
        for (i = 0; i < n; ++i) {
            r->obj += st->z[i] * (PGQP_R(0.5) * st->rd[i] + d->g[k][i]);
            if (i >= first) {
                r->sc_stat = pgqp_maxabs(pgqp_maxabs(pgqp_maxabs(r->sc_stat, st->rd[i]), d->g[k][i]), t[i]);
                r->sc_ineq = pgqp_maxabs(r->sc_ineq, st->z[i]);
            }
            st->rd[i] += d->g[k][i] + t[i];
            if (i >= first) {
                r->stat = pgqp_maxabs(r->stat, st->rd[i]);
                r->t_norm = pgqp_maxabs(r->t_norm, t[i]);
                r->phi -= st->z[i] * t[i];
            }
        }
        /* r_p = c(z) - s */
        pgqp_constraints(st, d, k, kn, st->z, 1, ws->c);
        for (i = 0; i < m; ++i) {
            if (!st->act[i]) continue;
            r->phi -= st->lam[i] * ws->c[i];
            r->sc_stat = pgqp_maxabs(r->sc_stat, st->lam[i]);
            r->sc_ineq = pgqp_maxabs(pgqp_maxabs(r->sc_ineq, ws->c[i]), st->s[i]);
            if (pgqp_soft(ws, st, i)) { /* c + t - s = 0, soft - lambda - eta = 0, t eta */
                r->sc_ineq = pgqp_maxabs(r->sc_ineq, st->t[i]);
                r->ineq = pgqp_maxabs(r->ineq, ws->c[i] + st->t[i] - st->s[i]);
                r->stat = pgqp_maxabs(r->stat, ws->soft - st->lam[i] - st->eta[i]);
                r->obj += ws->soft * st->t[i];
                r->slack += st->t[i];
                comp += st->t[i] * st->eta[i];
                ++mtot;
            } else {
                r->ineq = pgqp_maxabs(r->ineq, ws->c[i] - st->s[i]);
            }
            comp += st->s[i] * st->lam[i];
            ++mtot;
        }
    }
    r->comp = mtot ? comp / (pg_qp_real)mtot : PGQP_R(0.0);
}

/* Cholesky of the first ncols columns of the symmetric n x n matrix M (lower triangle, column-major)
 * into L (packed by rows, PGQP_LP), row by row: L(i, j) = (M(i, j) - L(i, 0:j) . L(j, 0:j)) / L(j, j),
 * two contiguous rows per dot product. A pivot below PGQP_PIVOT times its diagonal entry is
 * rounding noise (the Schur complement of a nearly dependent column, e.g. lambda / s of 1e8 on
 * parallel active rows): it is raised to that floor, so the step is damped along that direction
 * only. 0 on a non-positive or non-finite diagonal. */
static int pgqp_chol(const pg_qp_real *M, int n, int ncols, pg_qp_real *L) {
    int i, j, q;
    for (i = 0; i < n; ++i) {
        pg_qp_real *Li = L + PGQP_ROW(i);
        int last = i < ncols ? i : ncols;
        for (j = 0; j < last; ++j) {
            const pg_qp_real *Lj = L + PGQP_ROW(j);
            pg_qp_real a = M[i + n * j];
            for (q = 0; q < j; ++q) a -= Li[q] * Lj[q];
            Li[j] = a / Lj[j];
        }
        if (i < ncols) {
            pg_qp_real mii = M[i + n * i], di = mii;
            if (!(mii > PGQP_R(0.0)) || !isfinite(mii)) return 0;
            for (q = 0; q < i; ++q) di -= Li[q] * Li[q];
            if (!(di > PGQP_PIVOT * mii)) di = PGQP_PIVOT * mii;
            if (!isfinite(di)) return 0;
            Li[i] = PGQP_SQRT(di);
        }
    }
    return 1;
}

/* Stage k's factor by its generated kernel (pg_qp_data.kernels): the box weights with reg and the
 * row weights into the scratch ws->w (n + ng <= m values), Lxx of stage k + 1 packed by rows into
 * the scratch ws->T, the kernel, then the loops' pivot test on the diagonal. 0 on a lost pivot. */
static int pgqp_factor_kernel(pg_qp_ws *ws, const pg_qp_data *d, int k, pg_qp_real reg, pg_qp_kernel factor) {
    pgqp_stage *st = &ws->st[k];
    int n = st->nx + st->nu, ng = st->ng, nx1 = k < ws->N ? st->nx1 : 0, i, j;
    pg_qp_real *w = ws->w, *lxx = ws->T, pivot = PGQP_PIVOT;
    const pg_qp_real *arg[7];
    pg_qp_real *res[1];
    for (j = 0; j < n; ++j) {
        w[j] = reg;
        if (st->act[j]) w[j] += pgqp_weight(ws, st, j);
        if (st->act[n + j]) w[j] += pgqp_weight(ws, st, n + j);
    }
    for (j = 0; j < ng; ++j) {
        w[n + j] = PGQP_R(0.0);
        if (st->act[2 * n + j]) w[n + j] += pgqp_weight(ws, st, 2 * n + j);
        if (st->act[2 * n + ng + j]) w[n + j] += pgqp_weight(ws, st, 2 * n + ng + j);
    }
    if (nx1 > 0) {
        const pgqp_stage *nt = &ws->st[k + 1];
        pg_qp_real *o = lxx;
        for (i = 0; i < nx1; ++i) {
            const pg_qp_real *Li = nt->L + PGQP_LP(nt->nu + i, nt->nu);
            for (j = 0; j <= i; ++j) *o++ = Li[j];
        }
    }
    arg[0] = d->H[k];
    arg[1] = w;
    arg[2] = w + n;
    arg[3] = ng > 0 ? d->G[k] : w;
    arg[4] = nx1 > 0 ? d->AB[k] : w;
    arg[5] = lxx;
    arg[6] = &pivot;
    res[0] = st->L;
    if (factor(arg, res, NULL, NULL, 0) != 0) return 0;
    for (j = 0; j < n; ++j) {
        pg_qp_real l = st->L[PGQP_LP(j, j)];
        if (!(l > PGQP_R(0.0)) || !isfinite(l)) return 0;
    }
    return 1;
}

/* The square-root Riccati factorization of the Newton matrix over the stages, backward. Stage k's
 * matrix M_k = H_k + reg I + J_k' W_k J_k + [A_k B_k]' P_{k+1} [A_k B_k] (W = lambda / s, P_{k+1} =
 * Lxx_{k+1} Lxx_{k+1}') is ordered [u; x] and Cholesky-factored, L_k = [Luu 0; Lxu Lxx]: Luu Luu' is
 * the input block, and the Schur complement of the inputs, the cost-to-go P_k, is Lxx Lxx' (PSD by
 * construction). At k = 0 only the input columns are factored (x_0 is fixed). 0 on a lost pivot. */
static int pgqp_factor(pg_qp_ws *ws, const pg_qp_data *d, pg_qp_real reg) {
    int k, i, j, q;
    for (k = ws->N; k >= 0; --k) {
        pgqp_stage *st = &ws->st[k];
        int nx = st->nx, nu = st->nu, n = nx + nu, ng = st->ng, nx1 = st->nx1;
        pg_qp_real *M = ws->M, *T = ws->T;
        const pg_qp_real *H = d->H[k];
        const pg_qp_kernels *kn = pgqp_kern(ws, d, k);
        if (k > 0 && kn != NULL && kn->factor != NULL && (ng == 0 || pgqp_rows_on(d, k, ng))) {
            if (!pgqp_factor_kernel(ws, d, k, reg, kn->factor)) return 0;
            continue;
        }
        /* M (z order, lower triangle) = H + diag(reg + box weights) */
        for (j = 0; j < n; ++j) {
            pg_qp_real w = reg;
            const pg_qp_real *Hj = pgqp_hcol(H, n, ws->h_packed, j) - j;
            for (i = j; i < n; ++i) M[i + n * j] = Hj[i];
            if (st->act[j]) w += pgqp_weight(ws, st, j);
            if (st->act[n + j]) w += pgqp_weight(ws, st, n + j);
            M[j + n * j] += w;
        }
        if (pgqp_rows_on(d, k, ng)) { /* + G' diag(w) G, w = the rows' weights */
            const pg_qp_real *G = d->G[k];
            pg_qp_real *w = ws->w;
            int any = 0;
            for (q = 0; q < ng; ++q) {
                w[q] = PGQP_R(0.0);
                if (st->act[2 * n + q]) w[q] += pgqp_weight(ws, st, 2 * n + q);
                if (st->act[2 * n + ng + q]) w[q] += pgqp_weight(ws, st, 2 * n + ng + q);
                any |= w[q] != PGQP_R(0.0);
            }
            if (any) {
                for (j = 0; j < n; ++j) {
                    const pg_qp_real *Gj = G + ng * j;
                    for (i = j; i < n; ++i) {
                        const pg_qp_real *Gi = G + ng * i;
                        pg_qp_real a = PGQP_R(0.0);
                        for (q = 0; q < ng; ++q) a += Gi[q] * w[q] * Gj[q];
                        M[i + n * j] += a;
                    }
                }
            }
        }
        if (k < ws->N && nx1 > 0) { /* + T'T, T = Lxx_{k+1}' [A_k B_k] (nx1 x n) */
            const pgqp_stage *nt = &ws->st[k + 1];
            const pg_qp_real *AB = d->AB[k], *L1 = nt->L;
            int nu1 = nt->nu;
            for (j = 0; j < n; ++j) { /* column j of T: the rows of Lxx scaled by AB(q, j), summed */
                const pg_qp_real *ABj = AB + nx1 * j;
                pg_qp_real *Tj = T + nx1 * j;
                for (i = 0; i < nx1; ++i) Tj[i] = PGQP_R(0.0);
                for (q = 0; q < nx1; ++q) {
                    const pg_qp_real *Lq = L1 + PGQP_LP(nu1 + q, nu1); /* Lq[i] = Lxx(q, i), i <= q */
                    pg_qp_real a = ABj[q];
                    for (i = 0; i <= q; ++i) Tj[i] += Lq[i] * a;
                }
            }
            for (j = 0; j < n; ++j) {
                const pg_qp_real *Tj = T + nx1 * j;
                for (i = j; i < n; ++i) {
                    const pg_qp_real *Ti = T + nx1 * i;
                    pg_qp_real a = PGQP_R(0.0);
                    for (q = 0; q < nx1; ++q) a += Ti[q] * Tj[q];
                    M[i + n * j] += a;
                }
            }
        }
        /* reorder to [u; x] into T (lower triangle), then factor */
        for (j = 0; j < n; ++j) {
            int pj = j >= nx ? j - nx : j + nu;
            for (i = j; i < n; ++i) {
                int pi_ = i >= nx ? i - nx : i + nu;
                if (pi_ >= pj)
                    T[pi_ + n * pj] = M[i + n * j];
                else
                    T[pj + n * pi_] = M[i + n * j];
            }
        }
        if (!pgqp_chol(T, n, k == 0 ? nu : n, st->L)) return 0;
    }
    return 1;
}

/* out = P x + p of stage nt (P = Lxx Lxx', its cost-to-go): t = Lxx' x (rows of Lxx scaled and
 * summed), then out = p + Lxx t (row dot products). t: nx scratch. */
static void pgqp_pmul(const pgqp_stage *nt, const pg_qp_kernels *kn, const pg_qp_real *x, pg_qp_real *t, pg_qp_real *out) {
    int i, j, nx = nt->nx, nu = nt->nu;
    if (kn != NULL && kn->pmul != NULL) {
        pgqp_call(kn->pmul, nt->L, x, nt->p, out);
        return;
    }
    for (i = 0; i < nx; ++i) t[i] = PGQP_R(0.0);
    for (j = 0; j < nx; ++j) {
        const pg_qp_real *Lj = nt->L + PGQP_LP(nu + j, nu);
        pg_qp_real a = x[j];
        for (i = 0; i <= j; ++i) t[i] += Lj[i] * a;
    }
    for (i = 0; i < nx; ++i) {
        const pg_qp_real *Li = nt->L + PGQP_LP(nu + i, nu);
        pg_qp_real a = nt->p[i];
        for (j = 0; j <= i; ++j) a += Li[j] * t[j];
        out[i] = a;
    }
}

/* The Newton step for the right-hand side in dz of every stage (the reduced Lagrangian gradient
 * r_d + J'(W r_p + r_c / s), in z order): backward y_k = Luu^{-1} r_u and p_k = r_x - Lxu y_k, with
 * r = rhs_k + [A_k B_k]'(P_{k+1} rb_k + p_{k+1}); forward du = -Luu^{-T}(Lxu' dx + y), the dynamics,
 * and dpi_k = P_{k+1} dx_{k+1} + p_{k+1}. */
static void pgqp_backsolve(pg_qp_ws *ws, const pg_qp_data *d) {
    int k, i, j, N = ws->N;
    for (k = N; k >= 0; --k) {
        pgqp_stage *st = &ws->st[k];
        int nx = st->nx, nu = st->nu, n = nx + nu, nx1 = st->nx1;
        pg_qp_real *rv = st->dz, *y = st->y;
        const pg_qp_real *L = st->L;
        if (k < N && nx1 > 0) {
            const pgqp_stage *nt = &ws->st[k + 1];
            const pg_qp_kernels *kn = pgqp_kern(ws, d, k);
            const pg_qp_real *AB = d->AB[k];
            pg_qp_real *w = ws->w;
            pgqp_pmul(nt, pgqp_kern(ws, d, k + 1), st->rb, ws->v, w);
            if (kn != NULL && kn->abt != NULL) {
                pgqp_call(kn->abt, AB, w, NULL, ws->c);
                for (j = 0; j < n; ++j) rv[j] += ws->c[j];
            } else {
                for (j = 0; j < n; ++j) {
                    const pg_qp_real *ABj = AB + nx1 * j;
                    pg_qp_real a = PGQP_R(0.0);
                    for (i = 0; i < nx1; ++i) a += ABj[i] * w[i];
                    rv[j] += a;
                }
            }
        }
        for (i = 0; i < nu; ++i) {
            const pg_qp_real *Li = L + PGQP_ROW(i);
            pg_qp_real a = rv[nx + i];
            for (j = 0; j < i; ++j) a -= Li[j] * y[j];
            y[i] = a / Li[i];
        }
        if (k > 0) {
            for (i = 0; i < nx; ++i) {
                const pg_qp_real *Li = L + PGQP_ROW(nu + i);
                pg_qp_real a = rv[i];
                for (j = 0; j < nu; ++j) a -= Li[j] * y[j];
                st->p[i] = a;
            }
        }
    }
    for (i = 0; i < ws->st[0].nx; ++i) ws->st[0].dz[i] = PGQP_R(0.0);
    for (k = 0; k <= N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int nx = st->nx, nu = st->nu, nx1 = st->nx1;
        const pg_qp_real *L = st->L;
        pg_qp_real *du = st->dz + nx;
        for (i = 0; i < nu; ++i) du[i] = st->y[i];
        for (j = 0; j < nx; ++j) { /* du += Lxu' dx, row by row of Lxu */
            const pg_qp_real *Lj = L + PGQP_ROW(nu + j);
            pg_qp_real a = st->dz[j];
            for (i = 0; i < nu; ++i) du[i] += Lj[i] * a;
        }
        for (i = nu - 1; i >= 0; --i) {
            pg_qp_real a = du[i];
            for (j = i + 1; j < nu; ++j) a -= L[PGQP_LP(j, i)] * du[j];
            du[i] = a / L[PGQP_LP(i, i)];
        }
        for (i = 0; i < nu; ++i) du[i] = -du[i];
        if (k < N && nx1 > 0) {
            pgqp_stage *nt = &ws->st[k + 1];
            const pg_qp_kernels *kn = pgqp_kern(ws, d, k);
            const pg_qp_real *AB = d->AB[k];
            if (kn != NULL && kn->ab != NULL) {
                pgqp_call(kn->ab, AB, st->dz, NULL, nt->dz);
                for (i = 0; i < nx1; ++i) nt->dz[i] += st->rb[i];
            } else {
                for (i = 0; i < nx1; ++i) nt->dz[i] = st->rb[i];
                for (j = 0; j < nx + nu; ++j) {
                    const pg_qp_real *ABj = AB + nx1 * j;
                    pg_qp_real a = st->dz[j];
                    for (i = 0; i < nx1; ++i) nt->dz[i] += ABj[i] * a;
                }
            }
            pgqp_pmul(nt, pgqp_kern(ws, d, k + 1), nt->dz, ws->v, st->dpi);
        }
    }
}

/* The reduced right-hand side into dz: rd + J'(W rp + rc / s), rp = c(z) - s, rc = s lambda
 * (+ ds dlambda - sigma mu in the corrector, from the affine step in ds, dlam). */
static void pgqp_rhs(pg_qp_ws *ws, const pg_qp_data *d, int corrector, pg_qp_real sigma_mu) {
    int k, i;
    for (k = 0; k <= ws->N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int n = st->nx + st->nu, m = 2 * n + 2 * st->ng;
        pg_qp_real *w = ws->w;
        pgqp_constraints(st, d, k, NULL, st->z, 0, ws->c);
        for (i = 0; i < m; ++i) {
            pg_qp_real rc;
            if (!st->act[i]) {
                w[i] = PGQP_R(0.0);
                continue;
            }
            rc = st->s[i] * st->lam[i];
            if (corrector) rc += st->ds[i] * st->dlam[i] - sigma_mu;
            if (pgqp_soft(ws, st, i)) {
                pg_qp_real rt = st->t[i] * st->eta[i];
                if (corrector) rt -= st->dt[i] * st->dlam[i] + sigma_mu; /* deta = -dlam */
                w[i] = pgqp_weight(ws, st, i) * (ws->c[i] + st->t[i] - st->s[i] + rc / st->lam[i] - rt / st->eta[i]);
                continue;
            }
            w[i] = (st->lam[i] * (ws->c[i] - st->s[i]) + rc) / st->s[i];
        }
        for (i = 0; i < n; ++i) st->dz[i] = st->rd[i];
        pgqp_jt(st, d, k, pgqp_kern(ws, d, k), w, st->dz, ws->c);
    }
}

/* ds = J dz + rp, rp = c(z) - s (not c(z + dz) - s, which cancels once s is small), dlam = -(rc + lambda ds) / s
 * on the present sides; the largest step in (0, 1] that keeps s and lambda at least (1 - tau) of
 * their value. */
static pg_qp_real pgqp_ineq_step(pg_qp_ws *ws, const pg_qp_data *d, int corrector, pg_qp_real sigma_mu) {
    int k, i;
    pg_qp_real amax = PGQP_R(1.0);
    for (k = 0; k <= ws->N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int n = st->nx + st->nu, m = 2 * n + 2 * st->ng;
        pg_qp_real *jd = ws->w;
        pgqp_j(st, d, k, pgqp_kern(ws, d, k), st->dz, jd);
        pgqp_constraints(st, d, k, NULL, st->z, 0, ws->c);
        for (i = 0; i < m; ++i) {
            pg_qp_real rc, ds;
            if (!st->act[i]) {
                st->ds[i] = st->dlam[i] = PGQP_R(0.0);
                continue;
            }
            rc = st->s[i] * st->lam[i];
            if (corrector) rc += st->ds[i] * st->dlam[i] - sigma_mu;
            if (pgqp_soft(ws, st, i)) {
                /* dlam = -W (J dz + rp + rc / lambda - rt / eta), ds and dt from their
                 * complementarity rows, deta = -dlam */
                pg_qp_real rt = st->t[i] * st->eta[i], dl, dt;
                if (corrector) rt -= st->dt[i] * st->dlam[i] + sigma_mu;
                dl = -pgqp_weight(ws, st, i) *
                     (jd[i] + ws->c[i] + st->t[i] - st->s[i] + rc / st->lam[i] - rt / st->eta[i]);
                ds = -(rc + st->s[i] * dl) / st->lam[i];
                dt = (st->t[i] * dl - rt) / st->eta[i];
                st->ds[i] = ds;
                st->dlam[i] = dl;
                st->dt[i] = dt;
                if (dt < PGQP_R(0.0) && -dt * amax > st->t[i]) amax = -st->t[i] / dt;
                if (dl > PGQP_R(0.0) && dl * amax > st->eta[i]) amax = st->eta[i] / dl;
            } else {
                ds = jd[i] + (ws->c[i] - st->s[i]);
                st->ds[i] = ds;
                st->dlam[i] = -(rc + st->lam[i] * ds) / st->s[i];
            }
            if (ds < PGQP_R(0.0) && -ds * amax > st->s[i]) amax = -st->s[i] / ds;
            if (st->dlam[i] < PGQP_R(0.0) && -st->dlam[i] * amax > st->lam[i]) amax = -st->lam[i] / st->dlam[i];
        }
    }
    return amax;
}

/* The mean complementarity after a step alpha along (ds, dlam). */
static pg_qp_real pgqp_comp_after(const pg_qp_ws *ws, pg_qp_real alpha) {
    int k, i;
    size_t mtot = 0;
    pg_qp_real c = PGQP_R(0.0);
    for (k = 0; k <= ws->N; ++k) {
        const pgqp_stage *st = &ws->st[k];
        int m = 2 * (st->nx + st->nu) + 2 * st->ng;
        for (i = 0; i < m; ++i) {
            if (!st->act[i]) continue;
            c += (st->s[i] + alpha * st->ds[i]) * (st->lam[i] + alpha * st->dlam[i]);
            ++mtot;
            if (pgqp_soft(ws, st, i)) {
                c += (st->t[i] + alpha * st->dt[i]) * (st->eta[i] - alpha * st->dlam[i]);
                ++mtot;
            }
        }
    }
    return mtot ? c / (pg_qp_real)mtot : PGQP_R(0.0);
}

/* The starting point: z = 0 (x_0 = x0) or the workspace's iterate; s = max(c(z), floor),
 * lambda = 1 (cold) or max(lambda, floor) (warm). */
static void pgqp_start(pg_qp_ws *ws, const pg_qp_data *d, int warm) {
    int k, i;
    const pg_qp_real floor_s = warm ? PGQP_WARM_FLOOR : PGQP_R(1.0);
    for (k = 0; k <= ws->N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int n = st->nx + st->nu, m = 2 * n + 2 * st->ng;
        if (warm != PG_QP_WARM) {
            for (i = 0; i < n; ++i) st->z[i] = PGQP_R(0.0);
        }
        if (warm == PG_QP_COLD) {
            for (i = 0; i < st->nx1; ++i) st->pi[i] = PGQP_R(0.0);
        }
        if (k == 0) {
            for (i = 0; i < st->nx; ++i) st->z[i] = d->x0[i];
        }
        for (i = 0; i < n; ++i) {
            if (!isfinite(st->z[i])) st->z[i] = PGQP_R(0.0);
        }
        for (i = 0; i < st->nx1; ++i) {
            if (!isfinite(st->pi[i])) st->pi[i] = PGQP_R(0.0);
        }
        pgqp_constraints(st, d, k, pgqp_kern(ws, d, k), st->z, 1, ws->c);
        for (i = 0; i < m; ++i) {
            if (!st->act[i]) {
                st->s[i] = PGQP_R(1.0);
                st->lam[i] = PGQP_R(0.0);
                continue;
            }
            st->s[i] = ws->c[i] > floor_s ? ws->c[i] : floor_s;
            if (!warm || !(st->lam[i] > floor_s) || !isfinite(st->lam[i])) st->lam[i] = warm ? floor_s : PGQP_R(1.0);
            if (pgqp_soft(ws, st, i)) {
                /* t takes the violation of the start (c + t = s), lambda and eta share the penalty */
                pg_qp_real half = PGQP_R(0.5) * ws->soft;
                st->t[i] = st->s[i] - ws->c[i] > floor_s ? st->s[i] - ws->c[i] : floor_s;
                if (st->lam[i] > half) st->lam[i] = half;
                st->eta[i] = ws->soft - st->lam[i];
            }
        }
    }
}

static void pgqp_update(pg_qp_ws *ws, pg_qp_real alpha) {
    int k, i;
    for (k = 0; k <= ws->N; ++k) {
        pgqp_stage *st = &ws->st[k];
        int n = st->nx + st->nu, m = 2 * n + 2 * st->ng;
        for (i = 0; i < n; ++i) st->z[i] += alpha * st->dz[i];
        for (i = 0; i < st->nx1; ++i) st->pi[i] += alpha * st->dpi[i];
        for (i = 0; i < m; ++i) {
            if (!st->act[i]) continue;
            st->s[i] += alpha * st->ds[i];
            st->lam[i] += alpha * st->dlam[i];
            if (pgqp_soft(ws, st, i)) {
                st->t[i] += alpha * st->dt[i];
                st->eta[i] -= alpha * st->dlam[i];
            }
        }
    }
}

PGQP_INLINE pg_qp_real pgqp_max1(pg_qp_real v) { return v > PGQP_R(1.0) ? v : PGQP_R(1.0); }

/* The largest relative residual (NaN propagates: a NaN merit fails every comparison). */
static pg_qp_real pgqp_merit(const pgqp_res *r) {
    pg_qp_real a = r->stat / pgqp_max1(r->sc_stat), b = r->eq / pgqp_max1(r->sc_eq), c = r->ineq / pgqp_max1(r->sc_ineq);
    pg_qp_real m = a > b ? a : b;
    if (isnan(a) || isnan(b) || isnan(c)) return a + b + c;
    return m > c ? m : c;
}

/* 1 when the primal residuals are within their tolerances (relative to their scales). */
static int pgqp_primal_ok(const pgqp_res *r, const pg_qp_opts *o) {
    return r->eq <= o->tol_eq * pgqp_max1(r->sc_eq) && r->ineq <= o->tol_ineq * pgqp_max1(r->sc_ineq);
}

/* The Riccati factorization with the regularization reg, raised tenfold up to PGQP_REG_TRIES times
 * when a pivot is lost (e.g. lambda / s of 1e12 next to O(1) entries in float). */
static int pgqp_factor_reg(pg_qp_ws *ws, const pg_qp_data *d, pg_qp_real reg, pg_qp_real scale) {
    int t;
    pg_qp_real r = reg;
    for (t = 0; t <= PGQP_REG_TRIES; ++t) {
        if (pgqp_factor(ws, d, r)) return 1;
        r = r >= PGQP_REG_MIN * scale ? PGQP_R(10.0) * r : PGQP_REG_MIN * scale;
    }
    return 0;
}

PG_QP_FN int pg_qp_solve(pg_qp_ws *ws, const pg_qp_data *data, const pg_qp_opts *opts, pg_qp_info *info) {
    pgqp_res r = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
    int status = PG_QP_MAX_ITER, it = 0;
    if (ws == NULL || data == NULL || opts == NULL) {
        status = PG_QP_BAD_INPUT;
    } else if (pgqp_check(ws, data, opts) != 0) {
        status = PG_QP_BAD_INPUT;
    } else {
        pgqp_start(ws, data, opts->warm_start);
        pgqp_residuals(ws, data, &r);
        for (it = 0;; ++it) {
            pg_qp_real alpha, mu_aff, sigma, target, before;
            int back;
            if (!isfinite(r.stat) || !isfinite(r.eq) || !isfinite(r.ineq) || !isfinite(r.comp) ||
                !isfinite(r.phi) || !isfinite(r.t_norm) || !isfinite(r.sc_stat)) {
                status = PG_QP_NUMERICAL;
                break;
            }
            if (pgqp_primal_ok(&r, opts) && r.stat <= opts->tol_stat * pgqp_max1(r.sc_stat) &&
                r.comp <= opts->tol_comp) {
                status = PG_QP_SOLVED;
                break;
            }
            /* Farkas: E'pi - J'lambda ~ 0 with lambda'd + pi'e > 0 certifies that no z is feasible
             * (not in the elastic mode, which always has a feasible point) */
            if (!(ws->soft > PGQP_R(0.0)) && !pgqp_primal_ok(&r, opts) && r.phi > PGQP_R(0.0) &&
                r.t_norm <= PGQP_INF_RATIO * r.phi) {
                status = PG_QP_INFEASIBLE;
                break;
            }
            if (it >= opts->max_iter) {
                status = PG_QP_MAX_ITER;
                break;
            }
            if (!pgqp_factor_reg(ws, data, opts->reg, pgqp_max1(r.sc_stat))) {
                status = PG_QP_NUMERICAL;
                break;
            }
            /* predictor (affine scaling) */
            pgqp_rhs(ws, data, 0, PGQP_R(0.0));
            pgqp_backsolve(ws, data);
            alpha = pgqp_ineq_step(ws, data, 0, PGQP_R(0.0));
            mu_aff = pgqp_comp_after(ws, alpha);
            sigma = r.comp > PGQP_R(0.0) ? mu_aff / r.comp : PGQP_R(0.0);
            sigma = sigma * sigma * sigma;
            if (sigma > PGQP_R(1.0)) sigma = PGQP_R(1.0);
            /* corrector (Mehrotra); the centering target stays above a fraction of tol_comp, so
             * that lambda / s does not outgrow the arithmetic once complementarity is reached */
            target = sigma * r.comp;
            if (target < PGQP_COMP_FLOOR * opts->tol_comp) target = PGQP_COMP_FLOOR * opts->tol_comp;
            pgqp_rhs(ws, data, 1, target);
            pgqp_backsolve(ws, data);
            alpha = pgqp_ineq_step(ws, data, 1, target);
            alpha *= PGQP_TAU;
            if (!(alpha > PGQP_R(0.0))) {
                status = PG_QP_NUMERICAL;
                break;
            }
            /* the step, halved while the relative residual grows PGQP_DIVERGE-fold (a direction
             * spoilt by rounding, as float can near the solution); reverted if that persists */
            before = pgqp_merit(&r);
            pgqp_update(ws, alpha);
            pgqp_residuals(ws, data, &r);
            for (back = 0; back < PGQP_BACKTRACKS && !(pgqp_merit(&r) <= PGQP_DIVERGE * before); ++back) {
                alpha *= PGQP_R(0.5);
                pgqp_update(ws, -alpha);
                pgqp_residuals(ws, data, &r);
            }
            if (!(pgqp_merit(&r) <= PGQP_DIVERGE * before)) {
                pgqp_update(ws, -alpha);
                pgqp_residuals(ws, data, &r);
                ++it;
                status = PG_QP_NUMERICAL;
                break;
            }
        }
    }
    if (info != NULL) {
        info->status = status;
        info->iter = it;
        info->res_stat = r.stat;
        info->res_eq = r.eq;
        info->res_ineq = r.ineq;
        info->res_comp = r.comp;
        info->obj = r.obj;
        info->slack = r.slack;
    }
    return status;
}

PG_QP_FN const pg_qp_real *pg_qp_z(const pg_qp_ws *ws, int k) {
    if (ws == NULL || k < 0 || k > ws->N) return NULL;
    return ws->st[k].z;
}

PG_QP_FN const pg_qp_real *pg_qp_pi(const pg_qp_ws *ws, int k) {
    if (ws == NULL || k < 0 || k >= ws->N) return NULL;
    return ws->st[k].pi;
}

PG_QP_FN void pg_qp_y_box(const pg_qp_ws *ws, int k, pg_qp_real *out) {
    int i, n;
    if (ws == NULL || out == NULL || k < 0 || k > ws->N) return;
    n = ws->st[k].nx + ws->st[k].nu;
    for (i = 0; i < n; ++i) {
        const pgqp_stage *st = &ws->st[k];
        out[i] = (st->act[n + i] ? st->lam[n + i] : PGQP_R(0.0)) - (st->act[i] ? st->lam[i] : PGQP_R(0.0));
    }
}

PG_QP_FN void pg_qp_y_g(const pg_qp_ws *ws, int k, pg_qp_real *out) {
    int i, n, ng;
    if (ws == NULL || out == NULL || k < 0 || k > ws->N) return;
    n = ws->st[k].nx + ws->st[k].nu;
    ng = ws->st[k].ng;
    for (i = 0; i < ng; ++i) {
        const pgqp_stage *st = &ws->st[k];
        int lo = 2 * n + i, up = 2 * n + ng + i;
        out[i] = (st->act[up] ? st->lam[up] : PGQP_R(0.0)) - (st->act[lo] ? st->lam[lo] : PGQP_R(0.0));
    }
}

PG_QP_FN void pg_qp_set_z(pg_qp_ws *ws, int k, const pg_qp_real *z) {
    int i;
    if (ws == NULL || z == NULL || k < 0 || k > ws->N) return;
    for (i = 0; i < ws->st[k].nx + ws->st[k].nu; ++i) ws->st[k].z[i] = z[i];
}

PG_QP_FN void pg_qp_set_pi(pg_qp_ws *ws, int k, const pg_qp_real *pi) {
    int i;
    if (ws == NULL || pi == NULL || k < 0 || k >= ws->N) return;
    for (i = 0; i < ws->st[k].nx1; ++i) ws->st[k].pi[i] = pi[i];
}

#endif /* PACGEN_QP_H */
