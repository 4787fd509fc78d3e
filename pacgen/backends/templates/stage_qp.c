/*
 * The part of ${prefix}.c that the controllers on the stage functions share (templates/stage_qp.c:
 * the rti backend's qp = "riccati" and the nlp backend's solver = "stage"): the stage data, the
 * rollout through the stage dynamics, the stage QPs at a linearization point z_bar in the step
 * d = z - z_bar (ds_0 = 0), their solution by the QP core pacgen_qp.h in ws->qpmem, the QP's step and
 * multipliers, the plan's cost and the terminal-set check. The stage functions of
 * ${prefix}_st_stages.c are generated once and called at every stage; no pointer into the workspace
 * outlives a call (the QP core's workspace is laid out in ws->qpmem at every QP).
 */
/* The smallest slack and multiplier a warm-started QP starts from: a QP's active set is nearly the
 * last one's (the next RTI step, the next SQP iteration), so its multipliers start closer to their
 * values than the core's default floor allows (a larger floor costs interior-point iterations to
 * shrink them back). */
#define PGQP_WARM_FLOOR ((pg_qp_real)1e-3)
#include "pacgen_qp.h"
#include "${prefix}_st_stages.h"

enum { NXS = ${nxs}, NZS = ${nxs} + ${prefix}_NU, NCS = ${ncs}, NC_N = ${nc_n}, N_FIRST = ${n_first},
       NPAR = ${npar}, NES = ${ne_s}, SEP_HAT = ${hat},
       NROWS = N * NCS + NC_N, /* rows over the horizon: stage k < N at k NCS, stage N last */
       NHP = NZS * (NZS + 1) / 2 /* a stage Hessian's packed lower triangle (pg_qp_opts.h_packed) */ };

/* The QP core's structs fit the sizes its memory block was computed with (pacgen/backends/structured/stage_qp.py);
 * a negative array size stops the build otherwise. */
typedef char qp_structs_fit[(sizeof(pgqp_stage) <= ${qp_stage_bytes} && sizeof(struct pg_qp_ws) <= ${qp_ws_bytes}) ? 1 : -1];
typedef char stage_work_fits[(${prefix}_st_STAGES_SZ_ARG <= sizeof(((${prefix}_workspace *)0)->arg) / sizeof(void *) &&
                              ${prefix}_st_STAGES_SZ_RES <= sizeof(((${prefix}_workspace *)0)->res) / sizeof(void *) &&
                              ${prefix}_st_STAGES_SZ_W <= sizeof(((${prefix}_workspace *)0)->w) / sizeof(pg_real)) ? 1 : -1];

/* Bounds of the stage variables: X of (12) and the covariance floor on s_k (k >= 1), U of (12) on u_k;
 * the upper sides of the rows of stage k < N and of stage N (the terminal set (8h) last). */
static const pg_real lbs[NXS] = {${lbs}};
static const pg_real ubs[NXS] = {${ubs}};
static const pg_real lbu[NU] = {${lbu}};
static const pg_real ubu[NU] = {${ubu}};
static const pg_real ubc[NCS > 0 ? NCS : 1] = {${ubc}};
static const pg_real ubc_n[NC_N > 0 ? NC_N : 1] = {${ubc_n}};

/* The QP core's stage dimensions. */
static const int nx_dims[N + 1] = {${dims_nx}}, nu_dims[N + 1] = {${dims_nu}}, ng_dims[N + 1] = {${dims_ng}};
/* The generated kernels of each stage kind (pacgen_qp.h's pg_qp_kernels, ${prefix}_st_stages.c,
 * pacgen/backends/structured/qp_kernels.py): stage 0 (the dynamics' products only), stages 1..N-1,
 * stage N. */
static const pg_qp_kernels kernels_first = {${kernels_first}}, kernels_path = {${kernels_path}},
                           kernels_N = {${kernels_N}};
static const pg_qp_kernels *const stage_kernels[N + 1] = {${stage_kernels}};

/* The QP core's workspace in ws->qpmem: laid out anew (cleared) when the last QP left no usable
 * iterate, else the one holding the last QP's solution, whose multipliers may start the next QP. */
static pg_qp_ws *qp_block(${prefix}_workspace *ws) {
    const pg_qp_dims dims = {N, nx_dims, nu_dims, ng_dims};
    return ws->qp_warm ? pg_qp_reuse(&dims, ws->qpmem, sizeof ws->qpmem) : pg_qp_create(&dims, ws->qpmem, sizeof ws->qpmem);
}

/* The float build's complementarity tolerance of the QP core (mean s'lambda). */
#define QP_FLOAT_TOL_COMP 1e-6f
/* Residuals up to which a row, a bound or the terminal set counts as met (a QP stopped by its
 * iteration bound is used when its dynamics and inequality residuals are below this). */
#define PRIMAL_TOL ((pg_real)${primal_tol})

/* The stage state s_k of the decision vector z of (8) (s_0 is measured: ws->s0). */
static pg_real *stage_s(${prefix}_workspace *ws, pg_real *z, int k) {
    return k == 0 ? ws->s0 : z + (k - 1) * STAGE + NU;
}

/* The multipliers of the Hessian one stage on (the last stage keeps its own). */
static void shift_multipliers(${prefix}_workspace *ws) {
    int k;
    if (ws->qp_warm) pg_qp_shift(qp_block(ws));
    for (k = 0; k + 1 < N; ++k) pgrt_copy(ws->pi + (k + 1) * NXS, ws->pi + k * NXS, NXS);
    for (k = 0; k + 1 < N; ++k) pgrt_copy(ws->nu + (k + 1) * NCS, ws->nu + k * NCS, NCS);
}

static void clear_multipliers(${prefix}_workspace *ws) {
    int k;
    ws->qp_warm = 0;
    for (k = 0; k < N * NXS; ++k) ws->pi[k] = 0.0;
    for (k = 0; k < NROWS; ++k) ws->nu[k] = 0.0;
}

/* The measured first stage state s_0 = (x_0, vech Sigma_0[, vech Sigma_0]) and the stage data
 * p_k = (mu_k, r^x, r^u, vech Sigma^r), mu_{k+1} = A^e mu_k + B^e mu_psi (6a), from ws->p (8i). */
static void stage_data(${prefix}_workspace *ws) {
    int k;
    pgrt_copy(ws->p, ws->s0, NX);
    pgrt_copy(ws->p + NX + NE, ws->s0 + NX, NES);
    if (SEP_HAT) pgrt_copy(ws->p + NX + NE, ws->s0 + NX + NES, NES);
    pgrt_copy(ws->p + NX, ws->pk, NE);
    pgrt_copy(ws->p + NX + NE + NES, ws->pk + NE, NPAR - NE);
    for (k = 1; k <= N; ++k) {
        ws->arg[0] = ws->pk + (k - 1) * NPAR;
        ws->res[0] = ws->pk + k * NPAR;
        call(${prefix}_st_mean_step, ws);
        pgrt_copy(ws->pk + (k - 1) * NPAR + NE, ws->pk + k * NPAR + NE, NPAR - NE);
    }
}

/* The decision vector z of (8) (STAGE values per stage) for the inputs ug: the stage data of ws->p,
 * then (8b)-(8d) through the stage dynamics from s_0, stage by stage (the rollout the OSQP
 * controller's whole-horizon `guess` computes, in code that does not depend on N). */
static void simulate_inputs(${prefix}_workspace *ws, const pg_real *ug, pg_real *z) {
    int k;
    stage_data(ws);
    for (k = 0; k < N; ++k) {
        pgrt_copy(ug + k * NU, z + k * STAGE, NU);
        ws->arg[0] = stage_s(ws, z, k);
        ws->arg[1] = z + k * STAGE;
        ws->arg[2] = ws->pk + k * NPAR;
        ws->res[0] = z + k * STAGE + NU;
        call(${prefix}_st_dyn, ws);
    }
}

/* The lower triangle of the n x n column-major H, column by column, into out (the QP core's packed
 * layout): the stage Hessians are kept at half their size, one full matrix at a time is evaluated. */
static void pack_lower(const pg_real *H, int n, pg_real *out) {
    int i, j;
    for (j = 0; j < n; ++j) {
        for (i = j; i < n; ++i) *out++ = H[j * n + i];
    }
}

/* The stage QPs at z_bar in the step d_k = z_k - z_bar_k (docs/qp_core.md's form), rho I added to
 * every Hessian: 0, or a
 * ${prefix}_DETAIL_* code when a stage function gave a non-finite value. */
static int stage_qps(${prefix}_workspace *ws, pg_real rho) {
    static const pg_real one = 1.0;
    int k, i, j;
    pg_real l;
    for (k = 0; k <= N; ++k) {
        pg_real *s = stage_s(ws, ws->z_bar, k), *u = ws->z_bar + k * STAGE, *pk = ws->pk + k * NPAR;
        pg_real *H = ws->Hd, *g = ws->g + k * NZS, *G = ws->G + k * NCS * NZS, *ug = ws->ug + k * NCS;
        pg_real *lb = ws->lb + k * NZS, *ub = ws->ub + k * NZS, *nu = ws->nu + k * NCS;
        int n = k < N ? NZS : NXS, nc = k < N ? NCS : NC_N;
        ws->arg[0] = s;
        if (k < N) {
            pg_real *AB = ws->AB + k * NXS * NZS, *b = ws->b + k * NXS;
            ws->arg[1] = u;
            ws->arg[2] = pk;
            /* (8b)-(8d): b_k = F(s_k, u_k) - s_{k+1}, [A_k B_k] = [F_s F_u] (column-major, back to back) */
            ws->res[0] = b;
            ws->res[1] = AB;
            ws->res[2] = AB + NXS * NXS;
            if (call(${prefix}_st_dyn_jac, ws)) return ${prefix}_DETAIL_NONFINITE_EVAL;
            for (i = 0; i < NXS; ++i) b[i] -= stage_s(ws, ws->z_bar, k + 1)[i];
            /* (21a) + (22): the gradient in (s_k, u_k) */
            ws->res[0] = &l;
            ws->res[1] = g;
            ws->res[2] = g + NXS;
            if (call(${prefix}_st_cost_grad, ws)) return ${prefix}_DETAIL_NONFINITE_EVAL;
            /* (12), (8g) with (9): rows and their Jacobian [C_s C_u] */
            ws->res[0] = ws->tmp;
            ws->res[1] = G;
            ws->res[2] = G + NCS * NXS;
            if (call(${prefix}_st_con_jac, ws)) return ${prefix}_DETAIL_NONFINITE_EVAL;
            /* the convexified Lagrangian Hessian at the last QP's multipliers (stage 0: over u_0) */
            ws->arg[3] = &one;
            ws->arg[4] = ws->pi + k * NXS;
            ws->arg[5] = nu;
            ws->res[0] = H;
            if (call(k == 0 ? ${prefix}_st_hess_cvx_first : ${prefix}_st_hess_cvx, ws)) return ${prefix}_DETAIL_NONFINITE_EVAL;
            if (!pgrt_all_finite(AB, NXS * NZS) || !pgrt_all_finite(b, NXS)) return ${prefix}_DETAIL_NONFINITE_EVAL;
        } else {
            ws->arg[1] = pk;
            ws->res[0] = &l;
            ws->res[1] = g;
            if (call(${prefix}_st_cost_grad_N, ws)) return ${prefix}_DETAIL_NONFINITE_EVAL;
            ws->res[0] = ws->tmp;
            ws->res[1] = G;
            if (call(${prefix}_st_con_jac_N, ws)) return ${prefix}_DETAIL_NONFINITE_EVAL;
            ws->arg[2] = &one;
            ws->arg[3] = nu;
            ws->res[0] = H;
            if (call(${prefix}_st_hess_cvx_N, ws)) return ${prefix}_DETAIL_NONFINITE_EVAL;
        }
        if (k == 0) {
            /* s_0 is fixed (ds_0 = 0): its block is I, so that stage 0's Newton matrix stays definite
             * whatever the exact second derivatives in s_0; only the first N_FIRST rows are rows of (8) */
            for (j = 0; j < NZS; ++j) {
                for (i = 0; i < NZS; ++i) {
                    if (i < NXS || j < NXS) H[j * NZS + i] = (i == j) ? (pg_real)1.0 : (pg_real)0.0;
                }
            }
            for (j = 0; j < NZS; ++j) {
                for (i = 0; i < N_FIRST; ++i) G[j * N_FIRST + i] = G[j * NCS + i];
            }
            nc = N_FIRST;
        }
        for (i = 0; i < n; ++i) H[i * n + i] += rho;
        pack_lower(H, n, ws->H + k * NHP);
        for (i = 0; i < nc; ++i) ug[i] = (k < N ? ubc[i] : ubc_n[i]) - ws->tmp[i];
        /* the (8h)-relaxation: the terminal rows are the last NT rows of stage N */
        if (k == N && ws->relax) {
            for (i = NC_N - NT; i < NC_N; ++i) ug[i] = INFINITY;
        }
        for (i = 0; i < NXS; ++i) {
            lb[i] = lbs[i] - s[i];
            ub[i] = ubs[i] - s[i];
        }
        if (k < N) {
            for (i = 0; i < NU; ++i) {
                lb[NXS + i] = lbu[i] - u[i];
                ub[NXS + i] = ubu[i] - u[i];
            }
        }
        if (!pgrt_all_finite(H, (size_t)(n * n)) || !pgrt_all_finite(g, (size_t)n) || !pgrt_all_finite(G, (size_t)(nc * n)))
            return ${prefix}_DETAIL_NONFINITE_EVAL;
        for (i = 0; i < nc; ++i) {
            if (isnan(ug[i])) return ${prefix}_DETAIL_NONFINITE_EVAL;
        }
    }
    return 0;
}

/* The QP's multipliers as the next Hessian's: pi_k of the dynamics rows, nu_k of the stage rows (only
 * the first N_FIRST at stage 0). */
static void qp_multipliers(const pg_qp_ws *q, pg_real *pi, pg_real *nu) {
    int k, i;
    for (k = 0; k <= N; ++k) {
        if (k < N) pgrt_copy(pg_qp_pi(q, k), pi + k * NXS, NXS);
        if (k == 0) {
            for (i = 0; i < NCS; ++i) nu[i] = 0.0;
            if (N_FIRST > 0) pg_qp_y_g(q, 0, nu);
        } else {
            pg_qp_y_g(q, k, nu + k * NCS);
        }
    }
}

/* The QP core's options of a stage QP: its defaults, at most max_iter iterations. */
static void stage_qp_opts(pg_qp_opts *opts, int max_iter) {
    pg_qp_default_opts(opts);
#ifdef PACGEN_FLOAT
    /* the core's float default for the mean complementarity is absolute (1e-4): at the scales of (8)
     * that leaves the active inputs visibly inside their bounds, so the fixed point would drift */
    opts->tol_comp = QP_FLOAT_TOL_COMP;
#endif
    opts->max_iter = max_iter;
    opts->h_packed = 1;
}

/* The stage QPs of ws (stage_qps) through the QP core with opts: its status. *q is its workspace in
 * ws->qpmem: laid out here when NULL (and left NULL when it cannot be: PG_QP_BAD_INPUT), else the one
 * of an earlier QP of this call, whose iterate a warm start begins from. */
static int solve_stage_qp(${prefix}_workspace *ws, const pg_qp_opts *opts, pg_qp_ws **q, pg_qp_info *info) {
    pg_qp_data data;
    int st;
    int k;
    info->status = PG_QP_BAD_INPUT;
    info->iter = 0;
    info->res_stat = info->res_eq = info->res_ineq = info->res_comp = info->obj = info->slack = 0.0;
    if (!*q) *q = qp_block(ws);
    if (!*q) return PG_QP_BAD_INPUT;
    for (k = 0; k <= N; ++k) {
        ws->Hp[k] = ws->H + k * NHP;
        ws->gp[k] = ws->g + k * NZS;
        ws->lbp[k] = ws->lb + k * NZS;
        ws->ubp[k] = ws->ub + k * NZS;
        ws->Gp[k] = ws->G + k * NCS * NZS;
        ws->ugp[k] = ws->ug + k * NCS;
        if (k < N) {
            ws->ABp[k] = ws->AB + k * NXS * NZS;
            ws->bp[k] = ws->b + k * NXS;
        }
    }
    data.H = ws->Hp;
    data.g = ws->gp;
    data.AB = ws->ABp;
    data.b = ws->bp;
    data.lb = ws->lbp;
    data.ub = ws->ubp;
    data.G = ws->Gp;
    data.lg = NULL;
    data.ug = ws->ugp;
    data.x0 = ws->x0;
    data.rows_off = NULL;
    data.kernels = stage_kernels;
    st = pg_qp_solve(*q, &data, opts, info);
    ws->qp_warm = st == PG_QP_SOLVED || st == PG_QP_MAX_ITER;
    return st;
}

/* The detail of a QP that was not solved or stopped by its bound (a ${prefix}_DETAIL_* code). */
/* |g|_inf of the stage QPs' cost gradient over the decided variables (the cost's scale). */
static pg_real gradient_max(const ${prefix}_workspace *ws) { return pgrt_max_abs(ws->g + NXS, (N + 1) * NZS - NU - NXS); }

static int qp_status_detail(int st) {
    if (st == PG_QP_INFEASIBLE) return ${prefix}_DETAIL_INFEASIBLE;
    if (st == PG_QP_BAD_INPUT) return ${prefix}_DETAIL_NONFINITE_EVAL;
    if (st == PG_QP_MAX_ITER) return ${prefix}_DETAIL_ITERATION_LIMIT;
    return ${prefix}_DETAIL_SOLVER_ERROR;
}

/* The cost (21)-(22) of the decision vector z, summed over the stages. */
static pg_real cost_of(${prefix}_workspace *ws, pg_real *z) {
    pg_real total = 0.0, l = 0.0;
    int k;
    for (k = 0; k <= N; ++k) {
        ws->arg[0] = stage_s(ws, z, k);
        ws->arg[1] = k < N ? z + k * STAGE : ws->pk + k * NPAR;
        ws->arg[2] = ws->pk + k * NPAR;
        ws->res[0] = &l;
        call(k < N ? ${prefix}_st_cost : ${prefix}_st_cost_N, ws);
        total += l;
    }
    return total;
}

/* The plan's cost. */
static pg_real plan_cost(${prefix}_workspace *ws) { return cost_of(ws, ws->z); }
