/*
 * The nlp backend's part of ${prefix}.c: CasADi's generated SQP (sqpmethod with qrqp) of the OCP
 * (8), tried from up to three starts, each with and without the terminal rows (8h) (docs/nlp.md).
 */

/* CasADi-generated functions of this backend (${prefix}_casadi.c). */
int ${prefix}_cs_nlp(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int ${prefix}_cs_kkt(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
extern casadi_int ${prefix}_casadi_sqp_iterations;
/* Attached to the generated SQP by pacgen (codegen._patch_sqp): why the last SQP stopped, and the
 * return flag of its last QP (qrqp: 0 solved, -1 iteration limit, otherwise no feasible step). */
extern casadi_int ${prefix}_casadi_sqp_exit;
extern casadi_int ${prefix}_casadi_sqp_qp_flag;
/* The solve budget, attached by pacgen (codegen._patch_qp_budget): KKT factorizations left to this
 * solve (every QP of every SQP iteration, start and relaxation draws from it), and used by it. */
extern casadi_int ${prefix}_casadi_qp_budget;
extern casadi_int ${prefix}_casadi_qp_factorizations;
#define SQP_EXIT_INSIDE ${sqp_exit_inside}        /* returned from inside: a function evaluation failed */
#define SQP_EXIT_CONVERGED ${sqp_exit_converged}     /* its tolerances tol_pr, tol_du were met */
#define SQP_EXIT_ITERATION_LIMIT ${sqp_exit_iteration_limit}
#define SQP_EXIT_SMALL_STEP ${sqp_exit_small_step}    /* the step fell below min_step_size */
#define SQP_EXIT_CONVEXIFY ${sqp_exit_convexify}     /* the Hessian convexification failed */

/* Problem data of this backend, printed with %.17g. */
static const pg_real lbw[NW] = {${lbw}};
static const pg_real ubw[NW] = {${ubw}};
static const pg_real lbg[NG] = {${lbg}};
static const pg_real ubg[NG] = {${ubg}};
static const pg_real ubg_relaxed[NG] = {${ubg_relaxed}};  /* ubg without the terminal rows (8h) */

/* Convergence check of the generated SQP, which reports no status of its own. */
#define PRIMAL_TOL ((pg_real)${primal_tol})
#define KKT_TOL ((pg_real)${kkt_tol})

/* Hooks of the shared part: this backend keeps no state of its own beyond the plan and the budget. */
static void backend_init(${prefix}_workspace *ws) { (void)ws; }
static void backend_forget_plan(${prefix}_workspace *ws) { (void)ws; }
static void backend_solve_begin(${prefix}_workspace *ws) {
    ${prefix}_casadi_qp_budget = ws->budget;
    ${prefix}_casadi_qp_factorizations = 0;
}
static int backend_budget_used(const ${prefix}_workspace *ws) {
    (void)ws;
    return (int)${prefix}_casadi_qp_factorizations;
}

static pg_real kkt_residual(${prefix}_workspace *ws) {
    ws->arg[0] = ws->z;
    ws->arg[1] = ws->p;
    ws->arg[2] = ws->lam_x;
    ws->arg[3] = ws->lam_g;
    ws->res[0] = ws->grad;
    ws->res[1] = ws->grad_f;
    call(${prefix}_cs_kkt, ws);
    /* stationarity of the Lagrangian relative to the objective gradient's scale */
    return pgrt_max_abs(ws->grad, NW) / ((pg_real)1 + pgrt_max_abs(ws->grad_f, NW));
}

/* Why the last SQP stopped before its tolerances were met (a ${prefix}_DETAIL_* code). */
static int sqp_detail(const ${prefix}_workspace *ws, int ret) {
    if (!pgrt_all_finite(ws->z, NW) || !pgrt_all_finite(ws->g, NG) || !isfinite(ws->f))
        return ${prefix}_DETAIL_NONFINITE_EVAL;
    if (${prefix}_casadi_sqp_exit == SQP_EXIT_CONVEXIFY) return ${prefix}_DETAIL_CONVEXIFY_FAILED;
    if (ret != 0) return ${prefix}_casadi_sqp_exit == SQP_EXIT_INSIDE ? ${prefix}_DETAIL_NONFINITE_EVAL : ${prefix}_DETAIL_SOLVER_ERROR;
    if (${prefix}_casadi_sqp_qp_flag != 0)
        return ${prefix}_casadi_sqp_qp_flag == -1 ? ${prefix}_DETAIL_ITERATION_LIMIT : ${prefix}_DETAIL_INFEASIBLE;
    if (${prefix}_casadi_sqp_exit == SQP_EXIT_ITERATION_LIMIT) return ${prefix}_DETAIL_ITERATION_LIMIT;
    if (${prefix}_casadi_sqp_exit == SQP_EXIT_SMALL_STEP) return ${prefix}_DETAIL_STEP_TOO_SMALL;
    return ${prefix}_DETAIL_SOLVER_ERROR;
}

/* One SQP solve from ws->z0 with the constraint upper bounds ub; ${prefix}_DETAIL_NONE when it ended at a
 * point that satisfies every bound and constraint to PRIMAL_TOL, else the detail of why not
 * (sqp_detail). ws->sqp_ret keeps the SQP's return value for sqp_detail. */
static int run_sqp(${prefix}_workspace *ws, const pg_real *ub) {
    pg_real viol;
    ws->arg[0] = ws->z0;
    ws->arg[1] = ws->p;
    ws->arg[2] = lbw;
    ws->arg[3] = ubw;
    ws->arg[4] = lbg;
    ws->arg[5] = ub;
    ws->arg[6] = NULL; /* multipliers are not warm-started: it made qrqp stall */
    ws->arg[7] = NULL;
    ws->res[0] = ws->z;
    ws->res[1] = &ws->f;
    ws->res[2] = ws->g;
    ws->res[3] = ws->lam_x;
    ws->res[4] = ws->lam_g;
    ws->res[5] = NULL;
    ${prefix}_casadi_sqp_iterations = 0;
    ${prefix}_casadi_sqp_exit = SQP_EXIT_INSIDE;
    ${prefix}_casadi_sqp_qp_flag = 0;
    ws->sqp_ret = call(${prefix}_cs_nlp, ws);
    ws->info.iterations += (int)${prefix}_casadi_sqp_iterations;
    viol = pgrt_bound_violation(ws->g, lbg, ub, NG);
    if (pgrt_bound_violation(ws->z, lbw, ubw, NW) > viol) viol = pgrt_bound_violation(ws->z, lbw, ubw, NW);
    if (ws->sqp_ret == 0 && pgrt_all_finite(ws->z, NW) && viol <= PRIMAL_TOL) return ${prefix}_DETAIL_NONE;
    return sqp_detail(ws, ws->sqp_ret);
}

/* The share of the solve budget that attempt k may use, set as the generated SQP's budget: half of
 * what is left, all of it for the last attempt, so that a start that stalls leaves budget to the
 * later starts, one of which may be the only one that converges. Returns 0 when nothing is left. */
static int attempt_budget(const ${prefix}_workspace *ws, int k) {
    casadi_int left = (casadi_int)ws->budget - ${prefix}_casadi_qp_factorizations;
    int last = k == (NT > 0 ? 5 : 4);
    if (left <= 0) return 0;
    ${prefix}_casadi_qp_budget = last ? left : (left + 1) / 2;
    return 1;
}

API int ${prefix}_solve(${prefix}_workspace *ws, const pg_real x[${prefix}_NX], const pg_real mu_e[${prefix}_NE],
                   const pg_real Sigma_e[${prefix}_NE * ${prefix}_NE], pg_real u[${prefix}_NU]) {
    pgrt_ticks t0 = pgrt_now();
    pg_real kkt;
    int status, k, relaxed, detail, first_detail = ${prefix}_DETAIL_SOLVER_ERROR;
    if (!solve_begin(ws, t0, x, mu_e, Sigma_e, u, &status)) return status;
    /* attempts: the shifted plan (8i) with and without the terminal rows (8h), then the same from the
     * terminal controller's rollout, then from the projected fallback input. Dropping (8h) (e.g. the
     * reference is not admissible for this estimate) keeps (8b)-(8g) but gives no
     * recursive-feasibility guarantee at this step. A failed step reports the detail of its first
     * attempt. */
    relaxed = -1;
    for (k = 0; k < 6 && relaxed < 0; ++k) {
        int mode = k / 2, without = k % 2;
        if (mode == GUESS_TERMINAL && !ws->has_plan) continue; /* the first guess was this one */
        if (without && NT == 0) continue;
        if (!attempt_budget(ws, k)) break; /* the solve budget is spent: the fallback */
        if (k % 2 == 0) {
            initial_guess(ws, x, mode, ws->z);
            pgrt_copy(ws->z, ws->z0, NW);
        }
        detail = run_sqp(ws, without ? ubg_relaxed : ubg);
        if (detail == ${prefix}_DETAIL_NONE) relaxed = without;
        else if (k == 0) first_detail = detail;
    }
    if (relaxed < 0) return finish(ws, t0, fallback(ws, x, ${prefix}_SOLVER_FAILED, u), first_detail);
    kkt = kkt_residual(ws);
    ws->info.kkt_residual = kkt;
    status = relaxed ? ${prefix}_TERMINAL_RELAXED : (kkt <= KKT_TOL) ? ${prefix}_OK : ${prefix}_ITERATION_LIMIT;
    detail = relaxed ? ${prefix}_DETAIL_TERMINAL_RELAXED : (kkt <= KKT_TOL) ? ${prefix}_DETAIL_NONE : sqp_detail(ws, ws->sqp_ret);
    pgrt_copy(ws->z + (N - 1) * STAGE + NU, ws->x_end, NX);
    ws->info.cost = ws->f;
    keep_plan(ws, ws->z, u);
    return finish(ws, t0, status, detail);
}
