/*
 * The rti backend's part of ${prefix}.c: the real-time iteration through OSQP's generated solver
 * in osqp/.
 *
 * One sampling time (${prefix}_solve): checks -> parameters (8i) -> linearization point z_bar (the
 * previous plan shifted by one stage, terminal controller appended, re-simulated from x by
 * `guess`) -> per RTI iteration: qpdata(z_bar, p) gives the changing A values, l, u, q; OSQP's A
 * values are updated (one KKT refactorization), then l, u, q, the warm start (z_bar, shifted
 * duals) and the ADMM solve; z_bar <- solution. Fallback rules and statuses as the nlp backend.
 */
#include "osqp.h"
#include "${prefix}_osqp_workspace.h"  /* ${prefix}_osqp_state, ${prefix}_osqp_bind */

/* CasADi-generated functions of this backend (${prefix}_casadi.c). */
int ${prefix}_cs_qpdata(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int ${prefix}_cs_cost(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int ${prefix}_cs_term(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);

enum { NZV = ${nz}, NSL = ${nsl}, M = ${m}, NAV = ${nav}, NAV_REAL = ${nav_real} };

/* Problem data of this backend, printed with %.17g. */
static const OSQPInt A_var_idx[NAV] = {${A_var_idx}};  /* CSC positions of the changing A values */
static const int dual_src[M] = {${dual_src}};           /* dual warm start: row r <- old row dual_src[r] */
static const pg_real lb_bounds[NZV] = {${lb_bounds}};    /* lbw, ubw clipped to +-1e30 (OSQP's infinity); */
static const pg_real ub_bounds[NZV] = {${ub_bounds}};    /* slacks in [0, 1e30] */
static const pg_real term_h[NT > 0 ? NT : 1] = {${term_h}};  /* right-hand sides of (8h) */

/* A QP stopped by max_iter (or "solved inaccurate") is used when its primal residual is below this. */
#define PRIMAL_TOL ((pg_real)${accept_prim_res})
/* OSQP's infinity: bounds are clipped to +-QP_INF. */
#define QP_INF ((pg_real)1e30)
/* Slacks of the softened rows (9)/(8h) above this make the step's status ${prefix}_ITERATION_LIMIT. */
#define SLACK_TOL ((pg_real)1e-6)
/* ADMM iteration caps: start-up QPs (cold) and QPs of a warm-started RTI step (bounds its time). */
#define MAX_ITER_STARTUP ${max_iter_startup}
#define MAX_ITER_RTI ${max_iter_rti}
#define FIRST_PASS ${first_pass}
#define CHECK_TERMINATION ${check_termination}
/* ADMM iterations that one RTI step (per QP of the step) may spend in all, across its attempts
 * (with and without (8h), recovery): each ADMM iteration is a fixed amount of work, so this bounds
 * the step time (docs/rti.md). */
#define STEP_ADMM_BUDGET ${step_budget}
#define FIRST_ATTEMPT_BUDGET ${first_attempt_budget}

/* OSQP's solver state lives in the workspace (osqp/${prefix}_osqp_workspace.h): the block reserved
 * there must hold it (a negative array size stops the build otherwise). */
typedef char osqp_state_fits[sizeof(${prefix}_osqp_state) <= sizeof(((${prefix}_workspace *)0)->osqp_state) ? 1 : -1];

static ${prefix}_osqp_state *osqp_state(${prefix}_workspace *ws) {
    return (${prefix}_osqp_state *)(void *)ws->osqp_state;
}

/* Hooks of the shared part. */
static void backend_init(${prefix}_workspace *ws) {
    int i;
    ws->osqp_bound = ${prefix}_osqp_bind(osqp_state(ws)) == 0;
    rti_init(ws);
    for (i = 0; i < M; ++i) ws->y[i] = 0.0;
    pgrt_copy(lb_bounds, ws->l + NG, NZV);
    pgrt_copy(ub_bounds, ws->u + NG, NZV);
    for (i = 0; i < NZV; ++i) ws->z[i] = ws->z_bar[i] = 0.0;
}

/* The duals shifted by one stage (the last stage, the terminal rows and the slack bounds keep
 * theirs), or zero; the slacks of z_bar start at zero either way. */
static void shift_multipliers(${prefix}_workspace *ws) {
    int k;
    pgrt_gather(ws->y, dual_src, M, ws->y_tmp);
    pgrt_copy(ws->y_tmp, ws->y, M);
    for (k = NW; k < NZV; ++k) ws->z_bar[k] = 0.0;
}

static void clear_multipliers(${prefix}_workspace *ws) {
    int k;
    for (k = 0; k < M; ++k) ws->y[k] = 0.0;
    for (k = NW; k < NZV; ++k) ws->z_bar[k] = 0.0;
}

/* ||z - z_bar||_inf relative to 1 + ||z||_inf: the step of one QP of the iteration. */
static pg_real step_size(const pg_real *z, const pg_real *z_bar) {
    pg_real d = 0.0, m = 0.0;
    int i;
    for (i = 0; i < NZV; ++i) {
        pg_real a = z[i] - z_bar[i], b = z[i] < 0 ? -z[i] : z[i];
        if (a < 0) a = -a;
        if (a > d) d = a;
        if (b > m) m = b;
    }
    return d / (1 + m);
}

/* The ${prefix}_DETAIL_* code of an OSQP status that is not a usable solution. */
static int osqp_detail(OSQPInt st) {
    switch (st) {
    case OSQP_PRIMAL_INFEASIBLE:
    case OSQP_PRIMAL_INFEASIBLE_INACCURATE: return ${prefix}_DETAIL_INFEASIBLE;
    case OSQP_SOLVED_INACCURATE:
    case OSQP_MAX_ITER_REACHED:
    case OSQP_TIME_LIMIT_REACHED: return ${prefix}_DETAIL_ITERATION_LIMIT;
    default: return ${prefix}_DETAIL_SOLVER_ERROR; /* dual infeasible (unbounded), non-convex, unsolved */
    }
}

/* One QP through OSQP (rti_common.c's qp_iteration). */
static int qp_iteration(${prefix}_workspace *ws, int startup) {
    OSQPSolver *solver = &osqp_state(ws)->${prefix}_osqp_solver;
    pgrt_ticks t0 = pgrt_now(), t1, t2, t3, t4;
    OSQPInt st;
    if (!ws->osqp_bound) return qp_result(ws, -1, ${prefix}_DETAIL_SOLVER_ERROR); /* P_init's factorization failed */
    if (ws->budget_left < 1) return qp_result(ws, -1, ${prefix}_DETAIL_ITERATION_LIMIT); /* the solve budget is spent */
    ws->arg[0] = ws->z_bar;
    ws->arg[1] = ws->p;
    ws->res[0] = ws->A_var;
    ws->res[1] = ws->l;  /* rows 0..NG-1; the bound rows NG.. are constant */
    ws->res[2] = ws->u;
    ws->res[3] = ws->q;
    if (call(${prefix}_cs_qpdata, ws)) return qp_result(ws, -1, ${prefix}_DETAIL_NONFINITE_EVAL);
    if (!pgrt_all_finite(ws->A_var, NAV_REAL) || !pgrt_all_finite(ws->q, NZV) ||
        !pgrt_all_finite(ws->l, NG) || !pgrt_all_finite(ws->u, NG))
        return qp_result(ws, -1, ${prefix}_DETAIL_NONFINITE_EVAL);
    pgrt_clip_scalar(ws->l, NG, -QP_INF, QP_INF);
    pgrt_clip_scalar(ws->u, NG, -QP_INF, QP_INF);
    if (ws->relax) pgrt_clip_scalar(ws->u + (NG - NT), NT, QP_INF, QP_INF); /* drop (8h): its rows are last */
    t1 = pgrt_now();
    if (NAV_REAL > 0 && osqp_update_data_mat(solver, OSQP_NULL, OSQP_NULL, 0, ws->A_var, A_var_idx, NAV_REAL))
        return qp_result(ws, -1, ${prefix}_DETAIL_SOLVER_ERROR); /* the KKT refactorization failed */
    t2 = pgrt_now();
    if (osqp_update_data_vec(solver, ws->q, ws->l, ws->u) || osqp_warm_start(solver, ws->z_bar, ws->y))
        return qp_result(ws, -1, ${prefix}_DETAIL_SOLVER_ERROR);
    t3 = pgrt_now();
    if (startup) {
        solver->settings->check_termination = CHECK_TERMINATION;
        solver->settings->max_iter = MAX_ITER_STARTUP < ws->budget_left ? MAX_ITER_STARTUP : ws->budget_left;
        osqp_solve(solver);
    } else {
        /* A warm-started RTI QP usually converges in 1-3 ADMM iterations: a first pass tests
         * termination after every iteration; a QP that needs more continues from its iterates
         * (warm_starting) with the cheaper test every CHECK_TERMINATION iterations. */
        OSQPInt cap = ws->admm_budget < MAX_ITER_RTI ? ws->admm_budget : MAX_ITER_RTI;
        if (cap > ws->budget_left) cap = ws->budget_left;
        if (cap < 1) return qp_result(ws, -1, ${prefix}_DETAIL_ITERATION_LIMIT); /* the step's budget is spent */
        solver->settings->check_termination = 1;
        solver->settings->max_iter = cap < FIRST_PASS ? cap : FIRST_PASS;
        osqp_solve(solver);
        if (solver->info->status_val != OSQP_SOLVED && cap > FIRST_PASS) {
            OSQPInt done = solver->info->iter;
            solver->settings->check_termination = CHECK_TERMINATION;
            solver->settings->max_iter = cap - FIRST_PASS;
            osqp_solve(solver);
            solver->info->iter += done;
        }
        ws->admm_budget -= (int)solver->info->iter;
    }
    t4 = pgrt_now();
    ws->budget_left -= (int)solver->info->iter;
    ws->timing[0] += pgrt_seconds(t0, t1);
    ws->timing[1] += pgrt_seconds(t1, t2);
    ws->timing[2] += pgrt_seconds(t2, t3);
    ws->timing[3] += pgrt_seconds(t3, t4);
    ws->timing[4] += (pg_real)solver->info->iter;
    st = solver->info->status_val;
    if (st != OSQP_SOLVED && st != OSQP_SOLVED_INACCURATE && st != OSQP_MAX_ITER_REACHED)
        return qp_result(ws, -1, osqp_detail(st));
    if (!pgrt_all_finite(solver->solution->x, NZV) || !pgrt_all_finite(solver->solution->y, M))
        return qp_result(ws, -1, ${prefix}_DETAIL_NONFINITE_EVAL);
    if ((st != OSQP_SOLVED && !(solver->info->prim_res <= PRIMAL_TOL)) ||
        !(pgrt_bound_violation(solver->solution->x, lb_bounds, ub_bounds, NZV) <= PRIMAL_TOL)) {
        pgrt_copy(solver->solution->x, ws->z_bar, NZV);
        pgrt_copy(solver->solution->y, ws->y, M);
        return qp_result(ws, 2, ${prefix}_DETAIL_ITERATION_LIMIT); /* stopped by its cap, not accurate enough */
    }
    ws->qp_step = step_size(solver->solution->x, ws->z_bar);
    pgrt_copy(solver->solution->x, ws->z_bar, NZV);
    pgrt_copy(solver->solution->y, ws->y, M);
    if (NSL > 0 && pgrt_max_abs(ws->z_bar + NW, NSL) > SLACK_TOL) return qp_result(ws, 1, ${prefix}_DETAIL_SLACK_USED);
    return st == OSQP_SOLVED ? 0 : qp_result(ws, 1, ${prefix}_DETAIL_ITERATION_LIMIT);
}

/* Whether the plan in ws->z satisfies the terminal rows (8h) of the NLP exactly. */
static int terminal_rows_hold(${prefix}_workspace *ws) {
    pg_real g[NT > 0 ? NT : 1];
    int i;
    ws->arg[0] = ws->z;
    ws->arg[1] = ws->p;
    ws->res[0] = g;
    if (call(${prefix}_cs_term, ws)) return 0;
    for (i = 0; i < NT; ++i) {
        if (!(g[i] <= term_h[i] + PRIMAL_TOL)) return 0;
    }
    return 1;
}

/* The hooks of rti_common.c's solve. */
static void save_linearization(${prefix}_workspace *ws) {
    pgrt_copy(ws->z_bar, ws->z_lin, NZV);
    pgrt_copy(ws->y, ws->y_lin, M);
}

static void restore_linearization(${prefix}_workspace *ws) {
    pgrt_copy(ws->z_lin, ws->z_bar, NZV);
    pgrt_copy(ws->y_lin, ws->y, M);
}

/* ADMM iterations per QP of the step: with a retry without (8h) possible, the first attempt leaves
 * part of the budget to it; the retry, or else the further QPs, get the rest. */
static void attempt_budget(${prefix}_workspace *ws, int iters, int retry) {
    if (retry)
        ws->admm_budget += (STEP_ADMM_BUDGET - FIRST_ATTEMPT_BUDGET) * iters;
    else
        ws->admm_budget = (NT > 0 && !ws->relax) ? FIRST_ATTEMPT_BUDGET * iters : STEP_ADMM_BUDGET * iters;
}

static int attempt_budget_left(const ${prefix}_workspace *ws) { return ws->admm_budget > 0; }

/* The OSQP QPs have their own soft rows (the slacks of (9)/(8h)), no elastic mode. */
static int elastic_mode(${prefix}_workspace *ws, int on) {
    (void)ws;
    (void)on;
    return 0;
}

static int budget_available(const ${prefix}_workspace *ws) { return ws->budget_left; }

static pg_real plan_cost(${prefix}_workspace *ws) {
    pg_real cost = NAN;
    ws->arg[0] = ws->z;
    ws->arg[1] = ws->p;
    ws->res[0] = &cost;
    call(${prefix}_cs_cost, ws);
    return cost;
}
