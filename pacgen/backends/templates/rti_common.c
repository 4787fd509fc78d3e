/*
 * The part of the rti backend's glue that its two QP solvers share (templates/rti_common.c): the
 * hooks of glue_core.c but backend_init, the rti-only API, the QPs of one step and the solve (one
 * sampling time: checks -> parameters (8i) -> linearization point -> QPs, with the retry without
 * (8h), the recovery from the terminal controller's rollout and the fallback). The solver's part
 * follows and defines qp_iteration and the hooks declared here.
 */

/* Start-up convergence test (at most the start-up QP count): a start-up stops after a QP solved to
 * its solver's tolerances whose step ||z - z_bar||_inf is at most STARTUP_TOL (1 + ||z||_inf). At
 * z = z_bar the QP's KKT conditions are those of (8) at z_bar (the proximal term vanishes), so (8)'s
 * KKT residual is then the QP's plus O(step). */
#define STARTUP_TOL ((pg_real)${startup_tol})
/* QPs of the recovery attempt after a failed step. */
#define RECOVERY_QPS 5
/* Further QPs of an RTI step (not of the start-up): after the step's QPs, while the last one's relative
 * step ||z - z_bar||_inf / (1 + ||z||_inf) is above EXTRA_TOL, one more QP linearized at its solution
 * (a further SQP iteration of (8) at this sampling time, with the same (8h) choice), up to MAX_QPS QPs
 * in the step, inside the step's solver budget and the solve budget. A large step means the plan is
 * still far from the fixed point of the iteration (a KKT point of (8)), e.g. where (8h) became active
 * or was dropped; a further QP that is not solved is discarded (the plan before it is kept). */
#define MAX_QPS ${max_qps}
#define EXTRA_TOL ((pg_real)${extra_tol})

/* One QP of the real-time iteration at z_bar (the solver's part); 0 solved, 1 usable (iteration
 * limit, or slack > 0), 2 not converged but finite (only start-up QPs before the last one continue
 * from it), -1 failed. On every result but 0, ws->qp_detail says why (a ${prefix}_DETAIL_* code). */
static int qp_iteration(${prefix}_workspace *ws, int startup);

/* Hooks of the solve below, defined by the solver's part (simulate_inputs: templates/guess.c, or
 * the riccati part's rollout through the stage functions): the multipliers of the last QP shifted by
 * one stage with the plan, or cleared, saving and restoring the linearization point with the
 * multipliers for a retry, the solver's iteration budget of an attempt (retry 0: the first; 1: the
 * rest of the step's) and whether any is left,
 * whether the plan ws->z satisfies the terminal rows (8h) exactly, the plan's cost (21)-(22), and
 * elastic_mode: switches the QPs of the following iterations to the solver's elastic mode (on) or
 * back to its strict QPs, and returns whether the solver has one; budget_available: what is left of
 * the solve budget to the current QPs (the strict ones leave a part to the elastic pass). */
static void simulate_inputs(${prefix}_workspace *ws, const pg_real *ug, pg_real *z);
static void shift_multipliers(${prefix}_workspace *ws);
static void clear_multipliers(${prefix}_workspace *ws);
static void save_linearization(${prefix}_workspace *ws);
static void restore_linearization(${prefix}_workspace *ws);
static void attempt_budget(${prefix}_workspace *ws, int iters, int retry);
static int attempt_budget_left(const ${prefix}_workspace *ws);
static int terminal_rows_hold(${prefix}_workspace *ws);
static pg_real plan_cost(${prefix}_workspace *ws);
static int elastic_mode(${prefix}_workspace *ws, int on);
static int budget_available(const ${prefix}_workspace *ws);

/* The rti state of a fresh workspace (P_init). */
static void rti_init(${prefix}_workspace *ws) {
    int i;
    ws->fresh = 1;
    ws->relax = 0;
    ws->iterations = ${prefix}_RTI_ITERATIONS;
    ws->startup_iterations = ${prefix}_RTI_STARTUP_ITERATIONS;
    ws->qp_detail = ${prefix}_DETAIL_NONE;
    for (i = 0; i < 5; ++i) ws->timing[i] = 0.0;
}

/* Linearization point z_bar: the plan shifted by its age (terminal controller (13) appended at the
 * predicted x_N, multipliers shifted alike), or the terminal controller from x (multipliers zero);
 * both are re-simulated through (8b)-(8d) from the measured x by the generated `guess`. */
static void linearization_point(${prefix}_workspace *ws, const pg_real *x) {
    pg_real ug[N * NU]; /* the guess's inputs: ws->useq keeps the last plan for the fallback */
    int s, age = ws->steps_since + 1;
    if (ws->has_plan) {
        pg_real xN[NX];
        pgrt_copy(ws->useq, ug, N * NU);
        pgrt_copy(ws->z + (N - 1) * STAGE + NU, xN, NX);
        for (s = 0; s < age; ++s) {
            shift_plan(ws, ug, xN);
            shift_multipliers(ws);
        }
    } else {
        terminal_rollout(ws, x, 0, ug);
        clear_multipliers(ws);
    }
    simulate_inputs(ws, ug, ws->z_bar);
}

/* After a new reference: the next solve starts up again (start-up QPs), with (8h). */
static void backend_forget_plan(${prefix}_workspace *ws) {
    ws->fresh = 1;
    ws->relax = 0;
}

static void backend_solve_begin(${prefix}_workspace *ws) {
    int k;
    for (k = 0; k < 5; ++k) ws->timing[k] = 0.0;
    ws->budget_left = ws->budget;
    (void)elastic_mode(ws, 0);
}

static int backend_budget_used(const ${prefix}_workspace *ws) { return ws->budget - ws->budget_left; }

API int ${prefix}_rti_set_iterations(struct ${prefix}_workspace *ws, int iterations, int startup_iterations) {
    if (!ws) return ${prefix}_NULL_POINTER;
    if (iterations < 1 || startup_iterations < 1 || iterations > ${prefix}_RTI_MAX_ITERATIONS ||
        startup_iterations > ${prefix}_RTI_MAX_ITERATIONS)
        return ${prefix}_INVALID_ARGUMENT;
    ws->iterations = iterations;
    ws->startup_iterations = startup_iterations;
    return ${prefix}_OK;
}

API void ${prefix}_rti_timing(const struct ${prefix}_workspace *ws, pg_real t[5]) {
    if (ws && t) pgrt_copy(ws->timing, t, 5);
}

/* Record why a QP was not solved (ws->qp_detail) and pass its result on. */
static int qp_result(${prefix}_workspace *ws, int result, int detail) {
    ws->qp_detail = detail;
    return result;
}

/* The QPs of one step from z_bar: the worst usable result (0 or 1), or -1 when a QP failed; with
 * a result 1 or -1, ws->qp_detail is why (of the QP that gave it; SLACK_USED ranks above the
 * iteration limit among the usable ones). */
static int rti_iterations(${prefix}_workspace *ws, int startup, int iters) {
    int k, worst = 0, warn = ${prefix}_DETAIL_NONE;
    for (k = 0; k < iters; ++k) {
        int r = qp_iteration(ws, startup);
        ws->info.iterations += 1;
        if (r == 2 && startup && k + 1 < iters) continue; /* start-up: the next QP continues from it */
        if (r < 0 || r == 2) return -1;
        if (r > worst) worst = r;
        if (startup && r == 0 && ws->qp_step <= STARTUP_TOL) break; /* converged: the start-up ends */
        if (r == 1 && warn != ${prefix}_DETAIL_SLACK_USED) warn = ws->qp_detail;
        if (budget_available(ws) < 1 && k + 1 < iters) { /* the solve budget is spent: keep this usable plan */
            worst = 1;
            if (warn == ${prefix}_DETAIL_NONE) warn = ${prefix}_DETAIL_ITERATION_LIMIT;
            break;
        }
    }
    ws->qp_detail = warn;
    return worst;
}

/* The further QPs of a usable step (EXTRA_TOL above), `done` QPs already run: a further QP replaces
 * the plan only when it was solved to its solver's tolerances (the linearization it started from is
 * saved and restored otherwise); the step's result and detail stay those of its QPs. */
static void further_iterations(${prefix}_workspace *ws, int done) {
    int detail = ws->qp_detail;
    pg_real step = ws->qp_step;
    while (done < MAX_QPS && step > EXTRA_TOL && attempt_budget_left(ws) && budget_available(ws) > 0) {
        save_linearization(ws);
        ws->info.iterations += 1;
        ++done;
        if (qp_iteration(ws, 0) != 0) {
            restore_linearization(ws);
            break;
        }
        step = ws->qp_step;
    }
    ws->qp_step = step;
    ws->qp_detail = detail;
}

API int ${prefix}_solve(${prefix}_workspace *ws, const pg_real x[${prefix}_NX], const pg_real mu_e[${prefix}_NE],
                   const pg_real Sigma_e[${prefix}_NE * ${prefix}_NE], pg_real u[${prefix}_NU]) {
    pgrt_ticks t0 = pgrt_now();
    int status, iters, startup, worst = 0, first_detail, qps, partial, elastic = 0;
    if (!solve_begin(ws, t0, x, mu_e, Sigma_e, u, &status)) return status;
    /* start-up QPs only on the first solve after init/set_reference; after a lost plan (N
     * failures in a row) the usual QP count from the terminal controller keeps the step bounded */
    startup = !ws->has_plan && ws->fresh;
    iters = startup ? ws->startup_iterations : ws->iterations;
    linearization_point(ws, x);
    ws->timing[0] = pgrt_seconds(t0, pgrt_now());
    save_linearization(ws);
    /* After a step that had to drop (8h), this step starts without it too (one QP set per step
     * while the reference stays inadmissible); a plan that satisfies (8h) anyway restores it. */
    partial = NT > 0 && !ws->relax; /* a retry without (8h) possible: the first attempt's budget is part */
    attempt_budget(ws, iters, 0);
    qps = iters;
    worst = rti_iterations(ws, startup, iters);
    first_detail = ws->qp_detail; /* a failed step reports its first attempt */
    if (worst < 0 && NT > 0 && !ws->relax) {
        attempt_budget(ws, iters, 1);
        partial = 0;
        /* (8h) infeasible (e.g. the reference is not admissible for this estimate): the same
         * iterations without the terminal rows, keeping (8b)-(8g); no recursive-feasibility guarantee */
        restore_linearization(ws);
        ws->relax = 1;
        worst = rti_iterations(ws, startup, iters);
    }
    if (worst < 0 && ws->has_plan) {
        /* the shifted plan linearizes badly (e.g. after a jump of the estimate): once more from the
         * terminal controller's rollout with cold multipliers, RECOVERY_QPS QPs, without (8h) */
        ws->has_plan = 0;
        linearization_point(ws, x);
        ws->has_plan = 1;
        ws->relax = NT > 0;
        qps = RECOVERY_QPS;
        worst = rti_iterations(ws, 0, RECOVERY_QPS);
    }
    if (worst < 0 && elastic_mode(ws, 1)) {
        /* every strict QP set failed (the linearization of (8) has no point, or its QPs stalled): the
         * step's own linearization once more with the elastic QPs (an l1 penalty of the violated rows,
         * (8h) among them, the input bounds (12) kept), which always have a point: the first input
         * is admissible and the plan is the least violating one of the linearization, in place of the
         * fallback input. One QP (the part of the budget the strict QPs left bounds one QP), as an RTI
         * step's */
        restore_linearization(ws);
        ws->relax = 0;
        qps = 1;
        worst = rti_iterations(ws, 0, 1);
        elastic = 1;
    }
    if (worst < 0) return finish(ws, t0, fallback(ws, x, ${prefix}_SOLVER_FAILED, u), first_detail);
    if (!startup) {
        if (partial) attempt_budget(ws, iters, 1); /* the rest the retry without (8h) did not need */
        further_iterations(ws, qps);
    }
    pgrt_copy(ws->z_bar, ws->z, sizeof ws->z / sizeof ws->z[0]);
    if (ws->relax && terminal_rows_hold(ws)) ws->relax = 0;
    ws->fresh = 0;
    ws->info.cost = plan_cost(ws);
    keep_plan(ws, ws->z, u);
    if (elastic && worst > 0 && ws->qp_detail == ${prefix}_DETAIL_SLACK_USED && project_first_stage(ws, u)) {
        /* the elastic plan violates rows of its linearization: its first input is projected onto
         * the first-stage rows, as a fallback's is, so that x_1 meets (8g) with (9) and (12) as after
         * a fallback; an input that moved is not the plan's, which is dropped (as a fallback drops it) */
        ws->has_plan = 0;
    }
    if (ws->relax) return finish(ws, t0, ${prefix}_TERMINAL_RELAXED, ${prefix}_DETAIL_TERMINAL_RELAXED);
    return finish(ws, t0, worst ? ${prefix}_ITERATION_LIMIT : ${prefix}_OK, worst ? ws->qp_detail : ${prefix}_DETAIL_NONE);
}
