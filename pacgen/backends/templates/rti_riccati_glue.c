/*
 * The rti backend's part of ${prefix}.c with the stage QP core (qp = "riccati"): the real-time
 * iteration on the stage functions of ${prefix}_st_stages.c (generated once, called at every stage)
 * and the Riccati interior point of pacgen_qp.h.
 *
 * One sampling time (${prefix}_solve): checks -> parameters (8i) -> the stage data p_k (mean (6a)
 * along the horizon) -> linearization point z_bar (the previous plan shifted by one stage,
 * terminal controller (13) appended, re-simulated through (8b)-(8d) from x by `guess`) -> per RTI
 * iteration: at every stage the dynamics (8b)-(8d) and their Jacobian, the cost gradient (21)-(22),
 * the rows (12), (8g) with (9) and at stage N the terminal set (8h), the convexified Lagrangian
 * Hessian at the last QP's multipliers plus rho_prox I; the QP in the step d = z - z_bar (ds_0 = 0)
 * solved by pg_qp_solve; z_bar <- z_bar + d. Fallback rules and statuses as the OSQP rti controller.
 * The stage QPs and their solution: templates/stage_qp.c (the QP core's memory kept from one QP to the
 * next, whose multipliers start it). Every mutable byte, the QP core's memory block included, is in
 * the workspace.
 */
/* Proximal weight on ||z - z_bar||^2 (the OSQP path's rho_prox). */
#define RHO_PROX ((pg_real)${rho_prox})
/* Interior-point iterations of one QP at most (each is one Riccati factorization: a bound in time). */
#define QP_MAX_ITER ${max_iter}
/* The elastic QPs' penalty: ELASTIC_FACTOR (1 + the largest |cost gradient| and |multiplier| of the
 * linearization), above the multipliers of a feasible linearization, so that there the elastic QP's
 * solution is the strict one (the exact-penalty property, docs/qp_core.md "The elastic mode"). */
#define ELASTIC_FACTOR ((pg_real)10.0)
/* The part of the solve budget the strict QPs leave to the elastic pass: a fifth, at most one QP's
 * iteration bound (an elastic QP from a cold start needs about as many iterations as a strict one). */
#define ELASTIC_RESERVE(budget) ((budget) / 5 < QP_MAX_ITER ? (budget) / 5 : QP_MAX_ITER)

/* Hooks of the shared part. */
static void backend_init(${prefix}_workspace *ws) {
    int i;
    rti_init(ws);
    for (i = 0; i < NW; ++i) ws->z[i] = ws->z_bar[i] = 0.0;
    for (i = 0; i < NXS; ++i) ws->x0[i] = 0.0;
    clear_multipliers(ws);
    ws->elastic = 0;
}

/* ||d||_inf over the decided variables (take_step makes it relative to 1 + ||z_bar + d||_inf). */
static pg_real step_size(const pg_qp_ws *q) {
    pg_real d = 0.0;
    int k, i;
    for (k = 0; k <= N; ++k) {
        const pg_real *dz = pg_qp_z(q, k);
        for (i = k == 0 ? NXS : 0; i < (k < N ? NZS : NXS); ++i) {
            pg_real a = dz[i] < 0 ? -dz[i] : dz[i];
            if (a > d) d = a;
        }
    }
    return d;
}

/* z_bar <- z_bar + d and the QP's multipliers as the next Hessian's. */
static void take_step(${prefix}_workspace *ws, const pg_qp_ws *q) {
    int k, i;
    for (k = 0; k <= N; ++k) {
        const pg_real *dz = pg_qp_z(q, k);
        if (k > 0) {
            pg_real *s = stage_s(ws, ws->z_bar, k);
            for (i = 0; i < NXS; ++i) s[i] += dz[i];
        }
        if (k < N) {
            for (i = 0; i < NU; ++i) ws->z_bar[k * STAGE + i] += dz[NXS + i];
        }
    }
    qp_multipliers(q, ws->pi, ws->nu);
    ws->qp_step = ws->qp_step / (1 + pgrt_max_abs(ws->z_bar, NW));
}

/* The elastic penalty at this linearization (ELASTIC_FACTOR). */
static pg_real elastic_penalty(const ${prefix}_workspace *ws) {
    pg_real a = gradient_max(ws), b = pgrt_max_abs(ws->pi, N * NXS), c = pgrt_max_abs(ws->nu, NROWS);
    return ELASTIC_FACTOR * (1 + (a > b ? (a > c ? a : c) : (b > c ? b : c)));
}

/* One QP of the core within the solve budget, charged to it (at least one unit, so that the budget
 * bounds the QPs, their stage functions, too): warm from the last QP's multipliers or cold, strict or
 * elastic (ws->elastic, always cold: the strict QP's multipliers are those of a certificate). */
static int core_qp(${prefix}_workspace *ws, int warm, pg_qp_ws **q, pg_qp_info *info) {
    pg_qp_opts opts;
    int st, left = budget_available(ws);
    stage_qp_opts(&opts, QP_MAX_ITER < left ? QP_MAX_ITER : left);
    opts.warm_start = warm && !ws->elastic ? PG_QP_WARM_DUAL : PG_QP_COLD;
    if (ws->elastic) opts.soft = elastic_penalty(ws);
    st = solve_stage_qp(ws, &opts, q, info);
    ws->budget_left -= info->iter > 0 ? info->iter : 1;
    ws->timing[4] += (pg_real)info->iter;
    return st;
}

/* Whether a QP stopped by its iteration bound has the core's feasibility residuals within PRIMAL_TOL. */
static int residuals_met(const pg_qp_info *info) { return info->res_eq <= PRIMAL_TOL && info->res_ineq <= PRIMAL_TOL; }

/* One QP through the QP core (rti_common.c's qp_iteration): start-up and RTI QPs have the same
 * iteration bound, the interior point needing about as many iterations from either start. A warm QP
 * that is not solved (infeasible, or at its bound short of feasibility, as an infeasible QP often is
 * before its certificate) is solved again cold, as the stage SQP's QPs are. */
static int qp_iteration(${prefix}_workspace *ws, int startup) {
    pgrt_ticks t0 = pgrt_now(), t1, t2;
    pg_qp_info info;
    pg_qp_ws *q = NULL;
    int k, r, st, warm = ws->qp_warm;
    (void)startup;
    if (budget_available(ws) < 1) return qp_result(ws, -1, ${prefix}_DETAIL_ITERATION_LIMIT); /* the solve budget is spent */
    r = stage_qps(ws, RHO_PROX);
    if (r) return qp_result(ws, -1, r);
    t1 = pgrt_now();
    /* the step from z_bar starts at 0 with the last QP's multipliers, shifted with the plan */
    st = core_qp(ws, warm, &q, &info);
    if ((st == PG_QP_INFEASIBLE || (st == PG_QP_MAX_ITER && !residuals_met(&info))) && warm && !ws->elastic &&
        budget_available(ws) > 0)
        st = core_qp(ws, 0, &q, &info);
    t2 = pgrt_now();
    ws->timing[1] += pgrt_seconds(t0, t1);
    ws->timing[3] += pgrt_seconds(t1, t2);
    if (st != PG_QP_SOLVED && st != PG_QP_MAX_ITER) return qp_result(ws, -1, qp_status_detail(st));
    ws->qp_step = step_size(q);
    take_step(ws, q);
    if (!pgrt_all_finite(ws->z_bar, NW)) return qp_result(ws, -1, ${prefix}_DETAIL_NONFINITE_EVAL);
    /* stopped by its bound: usable when the core's residuals and the plan's input bounds (12) are met */
    if (st != PG_QP_SOLVED) {
        for (k = 0; k < N; ++k) {
            if (!(pgrt_bound_violation(ws->z_bar + k * STAGE, lbu, ubu, NU) <= PRIMAL_TOL))
                return qp_result(ws, 2, ${prefix}_DETAIL_ITERATION_LIMIT);
        }
        if (!residuals_met(&info)) return qp_result(ws, 2, ${prefix}_DETAIL_ITERATION_LIMIT); /* not accurate enough */
    }
    /* an elastic plan that needed its slacks violates the linearized rows by their sum */
    if (ws->elastic && info.slack > PRIMAL_TOL) return qp_result(ws, 1, ${prefix}_DETAIL_SLACK_USED);
    return st == PG_QP_SOLVED ? 0 : qp_result(ws, 1, ${prefix}_DETAIL_ITERATION_LIMIT);
}

/* Whether the plan in ws->z satisfies the terminal rows (8h) exactly. */
static int terminal_rows_hold(${prefix}_workspace *ws) {
    int i;
    ws->arg[0] = stage_s(ws, ws->z, N);
    ws->arg[1] = ws->pk + N * NPAR;
    ws->res[0] = ws->tmp;
    if (call(${prefix}_st_con_N, ws)) return 0;
    for (i = NC_N - NT; i < NC_N; ++i) {
        if (!(ws->tmp[i] <= ubc_n[i] + PRIMAL_TOL)) return 0;
    }
    return 1;
}

/* The hooks of rti_common.c's solve. */
static void save_linearization(${prefix}_workspace *ws) {
    pgrt_copy(ws->z_bar, ws->z_lin, NW);
    pgrt_copy(ws->pi, ws->pi_lin, N * NXS);
    pgrt_copy(ws->nu, ws->nu_lin, NROWS);
}

static void restore_linearization(${prefix}_workspace *ws) {
    ws->qp_warm = 0; /* the core holds the QP that is discarded */
    pgrt_copy(ws->z_lin, ws->z_bar, NW);
    pgrt_copy(ws->pi_lin, ws->pi, N * NXS);
    pgrt_copy(ws->nu_lin, ws->nu, NROWS);
}

/* The interior point's iterations are bounded per QP (QP_MAX_ITER) and per solve (the budget) only. */
static void attempt_budget(${prefix}_workspace *ws, int iters, int retry) {
    (void)ws;
    (void)iters;
    (void)retry;
}

static int attempt_budget_left(const ${prefix}_workspace *ws) {
    (void)ws;
    return 1;
}

static int elastic_mode(${prefix}_workspace *ws, int on) {
    ws->elastic = on;
    return 1;
}

static int budget_available(const ${prefix}_workspace *ws) {
    return ws->budget_left - (ws->elastic ? 0 : ELASTIC_RESERVE(ws->budget));
}
