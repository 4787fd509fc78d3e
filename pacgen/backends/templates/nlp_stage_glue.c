/*
 * The nlp backend's part of ${prefix}.c with solver = "stage": an SQP of the OCP (8) on the stage
 * functions of ${prefix}_st_stages.c (generated once, called at every stage) whose QPs the stage QP
 * core pacgen_qp.h solves (templates/stage_qp.c), tried from the starts of templates/nlp_starts.c,
 * each with and without the terminal rows (8h) (docs/nlp.md).
 *
 * One SQP iteration at z_bar: at every stage the dynamics (8b)-(8d) and their Jacobian, the cost
 * gradient (21)-(22), the rows (12), (8g) with (9) and at stage N the terminal set (8h), the exact
 * Lagrangian Hessian at the multipliers (pi, nu) with its diagonal blocks convexified
 * (pacgen.stages.block_rule); the QP in the step d = z - z_bar solved by the interior point; a
 * backtracking line search on the l1 exact-penalty merit
 *     phi(z) = sum_k l_k + sigma (sum_k |F(s_k, u_k) - s_{k+1}|_1 + sum_k |max(0, c_k - ubc_k)|_1),
 * sigma >= 1.1 max |multiplier of the QP| (Powell's rule: at least that, else halfway down to it; Armijo
 * on the directional derivative g'd - sigma (phi_v - the QP's linearized violation), nonmonotone
 * against the last NONMONOTONE iterates, up to the merit's rounding error merit_noise); z_bar <- z_bar +
 * alpha d, multipliers <- the QP's (a full step in the duals), until one of the convergence tests
 * below holds.
 * Elastic mode: where the QP of an iteration is not solved (infeasible: its linearization has no
 * point, e.g. far from the solution), it is solved again cold, then with an l1 penalty rho of the
 * rows and state bounds (pg_qp_opts.soft, docs/qp_core.md), the merit's sigma raised to at least
 * rho: the step then decreases phi (Sl1QP) unless the hard rows (dynamics, input bounds) need more.
 * The following iterations stay elastic while the QP's linearized violation is above PRIMAL_TOL,
 * then return to the strict QP. An elastic step that does not descend on phi, or a stationary
 * point of the elastic merit that violates (8), raises rho tenfold, up to ELASTIC_MAX_RAISES times;
 * then the attempt reports INFEASIBLE ((8) is locally infeasible from this start) and the next
 * start is tried.
 * Every mutable byte, the QP core's memory included, is in the workspace.
 */

/* SQP iterations of one attempt at most, interior-point iterations of one QP at most. */
#define SQP_MAX_ITER ${sqp_max_iter}
#define QP_MAX_ITER ${qp_max_iter}
/* The QP core's tolerances: residuals (relative; double only) and the mean complementarity. */
#define QP_TOL ((pg_real)1e-10)
/* The residuals (absolute) below which a QP stopped by its iteration bound is used as solved. */
#ifdef PACGEN_FLOAT
#define QP_USABLE ((pg_real)1e-3)
#else
#define QP_USABLE ((pg_real)1e-6)
#endif
/* The QP's mean complementarity (stage_sqp.TOLERANCES "qp_comp"): the interior point leaves a weakly
 * active bound or row of multiplier lambda at a slack of about QP_TOL_COMP / lambda, a step d away
 * from z_bar whose stationarity residual -H d at z_bar no later iterate removes (the line search cuts
 * a step that leaves an active bound, since it raises the cost). */
#define QP_TOL_COMP ((pg_real)${qp_comp_tol})
/* Convergence, with the violation below PRIMAL_TOL: the KKT residual below KKT_TOL (below), or, at two
 * iterations in a row, the relative QP step below STEP_TOL, or, where
 * the QP was made at a point that satisfies (8) to PRIMAL_TOL too, the change of the cost it
 * predicts, |g'd + 1/2 d'H d|, below DECREASE_TOL (1 + |cost|) (at a feasible point of (8) it is of
 * the order of the squared KKT residual; from a point that violates (8), even within PRIMAL_TOL, the
 * QP's step restores feasibility, raising the cost: a predicted increase is not a converged step). */
#define STEP_TOL ((pg_real)${step_tol})
#define DECREASE_TOL ((pg_real)${decrease_tol})
/* The KKT residual of (8) at the new point with the QP's multipliers below KKT_TOL
 * (kkt_residual) needs no further QP to confirm it. */
#define KKT_TOL ((pg_real)${kkt_tol})
/* The line search: sufficient decrease (Armijo) and the smallest step, below which it is taken anyway. */
#define ARMIJO ((pg_real)1e-4)
#define MIN_ALPHA ((pg_real)1e-8)
/* sigma of the merit: at least this factor times the largest multiplier of the QP. */
#define PENALTY_FACTOR ((pg_real)1.1)
/* The elastic penalty rho: ELASTIC_FACTOR max(sigma, 1 + |gradient of the cost|_inf) at first (above
 * every multiplier the merit has seen, in the cost's units), raised tenfold at most
 * ELASTIC_MAX_RAISES times. */
#define ELASTIC_FACTOR ((pg_real)10.0)
#define ELASTIC_MAX_RAISES 2
/* The line search is nonmonotone (Grippo, Lampariello and Lucidi): Armijo against the largest merit
 * of the current and the last NONMONOTONE iterates, so that a full step that raises phi for a
 * moment (the Maratos effect of the l1 merit near the solution, or a curved valley) is kept. */
#define NONMONOTONE 3
/* The unit roundoff of the arithmetic, for the merit's rounding error (merit_noise). */
#ifdef PACGEN_FLOAT
#define REAL_EPS FLT_EPSILON
#else
#define REAL_EPS DBL_EPSILON
#endif

/* Hooks of the shared part. */
static void backend_init(${prefix}_workspace *ws) {
    int i;
    for (i = 0; i < NW; ++i) ws->z[i] = ws->z_bar[i] = 0.0;
    for (i = 0; i < NXS; ++i) ws->x0[i] = 0.0;
    for (i = 0; i < NX; ++i) ws->x_end[i] = 0.0;
    clear_multipliers(ws);
    pgrt_copy(ws->pi, ws->pi_plan, N * NXS);
    pgrt_copy(ws->nu, ws->nu_plan, NROWS);
    ws->relax = 0;
    ws->budget_left = ws->attempt_left = ws->sqp_iterations = 0;
}

static void backend_forget_plan(${prefix}_workspace *ws) { (void)ws; }

static void backend_solve_begin(${prefix}_workspace *ws) { ws->budget_left = ws->budget; }

static int backend_budget_used(const ${prefix}_workspace *ws) { return ws->budget - ws->budget_left; }

/* The rows of stage k < N that are rows of (8): only the first N_FIRST at stage 0 (s_0 is measured). */
static int stage_rows(int k) { return k == 0 ? N_FIRST : NCS; }

/* The l1 violation of (8b)-(8d), of the state bounds (12) with the covariance floor and of the rows
 * (12), (8g) and, unless ws->relax, (8h), at z; NAN when a stage function failed. (The input bounds
 * hold at every iterate: every QP keeps them.) */
static pg_real violation(${prefix}_workspace *ws, pg_real *z) {
    pg_real v = 0.0;
    int k, i, nc;
    for (k = 0; k <= N; ++k) {
        const pg_real *ub = k < N ? ubc : ubc_n;
        ws->arg[0] = stage_s(ws, z, k);
        ws->arg[1] = k < N ? z + k * STAGE : ws->pk + k * NPAR;
        ws->arg[2] = ws->pk + k * NPAR;
        if (k < N) {
            const pg_real *s1 = stage_s(ws, z, k + 1);
            ws->res[0] = ws->tmp;
            if (call(${prefix}_st_dyn, ws)) return NAN;
            for (i = 0; i < NXS; ++i) {
                v += PGRT_FABS(ws->tmp[i] - s1[i]);
                if (s1[i] < lbs[i]) v += lbs[i] - s1[i];
                if (s1[i] > ubs[i]) v += s1[i] - ubs[i];
            }
        }
        ws->res[0] = ws->tmp;
        if (call(k < N ? ${prefix}_st_con : ${prefix}_st_con_N, ws)) return NAN;
        nc = k < N ? stage_rows(k) : NC_N - (ws->relax ? NT : 0);
        for (i = 0; i < nc; ++i) {
            if (ws->tmp[i] > ub[i]) v += ws->tmp[i] - ub[i];
        }
    }
    return v;
}

/* Whether z satisfies the bounds (12) and the covariance floor and, to PRIMAL_TOL, every row of (8)
 * (the terminal set unless ws->relax). */
static int feasible(${prefix}_workspace *ws, pg_real *z) {
    int k;
    pg_real v = violation(ws, z);
    if (!(v <= PRIMAL_TOL)) return 0;
    for (k = 0; k < N; ++k) {
        if (!(pgrt_bound_violation(z + k * STAGE, lbu, ubu, NU) <= PRIMAL_TOL)) return 0;
        if (!(pgrt_bound_violation(stage_s(ws, z, k + 1), lbs, ubs, NXS) <= PRIMAL_TOL)) return 0;
    }
    return 1;
}

/* z_try = z_bar + alpha d (d in the QP's stage layout: [ds_k; du_k]). */
static void trial_point(${prefix}_workspace *ws, pg_real alpha) {
    int k, i;
    for (k = 0; k <= N; ++k) {
        const pg_real *dk = ws->d + k * NZS;
        if (k > 0) {
            pg_real *s = stage_s(ws, ws->z_try, k), *s_bar = stage_s(ws, ws->z_bar, k);
            for (i = 0; i < NXS; ++i) s[i] = s_bar[i] + alpha * dk[i];
        }
        if (k < N) {
            for (i = 0; i < NU; ++i) ws->z_try[k * STAGE + i] = ws->z_bar[k * STAGE + i] + alpha * dk[NXS + i];
        }
    }
}

/* The QP's step into ws->d, its multipliers into ws->pi_qp, ws->nu_qp, ws->yb_qp; the largest
 * |multiplier|. */
static pg_real read_qp(${prefix}_workspace *ws, const pg_qp_ws *q) {
    pg_real a, b, c;
    int k;
    for (k = 0; k <= N; ++k) {
        pgrt_copy(pg_qp_z(q, k), ws->d + k * NZS, k < N ? NZS : NXS);
        pg_qp_y_box(q, k, ws->yb_qp + k * NZS);
    }
    for (k = 0; k < NXS; ++k) ws->d[k] = ws->yb_qp[k] = 0.0; /* ds_0 = 0 */
    qp_multipliers(q, ws->pi_qp, ws->nu_qp);
    a = pgrt_max_abs(ws->pi_qp, N * NXS);
    b = pgrt_max_abs(ws->nu_qp, NROWS);
    c = pgrt_max_abs(ws->yb_qp, (N + 1) * NZS - NU);
    return a > b ? (a > c ? a : c) : (b > c ? b : c);
}

/* |x| * side, where an infinite side (an absent bound or row) counts as 1. */
static pg_real slack_product(pg_real x, pg_real side) {
    pg_real a = PGRT_FABS(x);
    return isfinite(side) ? a * PGRT_FABS(side) : a;
}

/* The KKT residual of (8) at z_bar with the multipliers (pi, nu, yb), from the stage QPs' data at
 * z_bar (stage_qps): the largest stationarity entry of the Lagrangian,
 *     g_k + [A_k B_k]' pi_k - [pi_{k-1}; 0] + yb_k + [C_k D_k]' nu_k
 * over the decided variables, relative to 1 + |g|_inf, or of the complementarity products of the
 * rows and the bounds with their multipliers (a multiplier of the wrong sign counts as itself). */
static pg_real kkt_residual(const ${prefix}_workspace *ws) {
    pg_real stat = 0.0, comp = 0.0, scale = 1.0;
    int k, i, j;
    for (k = 0; k <= N; ++k) {
        const pg_real *g = ws->g + k * NZS, *G = ws->G + k * NCS * NZS, *AB = ws->AB + k * NXS * NZS;
        const pg_real *yb = ws->yb + k * NZS, *nu = ws->nu + k * NCS, *ug = ws->ug + k * NCS;
        const pg_real *lb = ws->lb + k * NZS, *ub = ws->ub + k * NZS;
        int n = k < N ? NZS : NXS, nc = k == 0 ? N_FIRST : (k < N ? NCS : NC_N);
        for (j = k == 0 ? NXS : 0; j < n; ++j) {
            pg_real s = g[j] + yb[j];
            if (k < N) {
                for (i = 0; i < NXS; ++i) s += AB[j * NXS + i] * ws->pi[k * NXS + i];
            }
            if (k > 0 && j < NXS) s -= ws->pi[(k - 1) * NXS + j];
            for (i = 0; i < nc; ++i) s += G[j * nc + i] * nu[i];
            if (PGRT_FABS(s) > stat) stat = PGRT_FABS(s);
            if (PGRT_FABS(g[j]) > scale) scale = PGRT_FABS(g[j]);
            s = yb[j] > 0 ? slack_product(yb[j], ub[j]) : slack_product(yb[j], lb[j]);
            if (s > comp) comp = s;
        }
        for (i = 0; i < nc; ++i) {
            pg_real s = nu[i] < 0 ? -nu[i] : slack_product(nu[i], ug[i]);
            if (s > comp) comp = s;
        }
    }
    stat /= scale;
    return stat > comp ? stat : comp;
}

/* A bound of the rounding error of phi(z_try) - phi(z_bar) (the merit above) at a merit value f0 +
 * sigma v: each stage cost is computed to about REAL_EPS |l_k| (the costs are not negative, so their
 * sum is about |f0|), each entry of a dynamics residual F(s_k, u_k) - s_{k+1} to about REAL_EPS
 * (|F| + |s_{k+1}|), about 2 REAL_EPS |s_{k+1}|, which the l1 norm adds up instead of cancelling; two
 * evaluations, twice that. In float it is of the order of the decrease the QP predicts near a solution
 * (the cost's valley is flat to sqrt(REAL_EPS) in z while the gradients, and so the QP's step, are
 * accurate to REAL_EPS): an Armijo test that ignores it rejects every step there and stalls at a point
 * whose KKT residual is far above its tolerance. The line search tolerates an increase of phi up to it
 * (the noise-tolerant Armijo condition of Berahas, Byrd and Nocedal, "Derivative-free optimization of
 * noisy functions via quasi-Newton methods", 2019). */
static pg_real merit_noise(${prefix}_workspace *ws, pg_real f0, pg_real sigma) {
    pg_real s1 = 0.0;
    int k, i;
    for (k = 1; k <= N; ++k) {
        const pg_real *s = stage_s(ws, ws->z_bar, k);
        for (i = 0; i < NXS; ++i) s1 += PGRT_FABS(s[i]);
    }
    return PGRT_R(2.0) * REAL_EPS * (PGRT_FABS(f0) + PGRT_R(2.0) * sigma * s1);
}

/* Charges a QP of iter interior-point iterations to the solve's and the attempt's budget: at least
 * one unit, so that the budget bounds the QPs (their stage functions) too. */
static void charge(${prefix}_workspace *ws, int iter) {
    ws->budget_left -= iter > 0 ? iter : 1;
    ws->attempt_left -= iter > 0 ? iter : 1;
}

/* The options of one QP of the SQP within the attempt's budget: to the SQP's tolerances, warm from
 * the last QP's multipliers (warm) or cold, strict (rho = 0) or elastic with penalty rho. */
static void sqp_qp_opts(const ${prefix}_workspace *ws, pg_qp_opts *opts, int warm, pg_real rho) {
    stage_qp_opts(opts, QP_MAX_ITER < ws->attempt_left ? QP_MAX_ITER : ws->attempt_left);
    /* an SQP to convergence needs the QP's solution, not an interior iterate: a weakly active
     * bound (small multiplier) keeps a slack of about tol_comp / multiplier */
#ifndef PACGEN_FLOAT
    opts->tol_stat = opts->tol_eq = opts->tol_ineq = QP_TOL;
#endif
    opts->tol_comp = QP_TOL_COMP;
    if (warm) opts->warm_start = PG_QP_WARM_DUAL;
    opts->soft = rho;
}

/* One QP (solve_stage_qp), charged to the budget: a QP stopped by its iteration bound with its
 * residuals below QP_USABLE counts as solved (on a badly scaled QP the stationarity can stall at
 * rounding level above QP_TOL; the SQP's own tests judge the point it leads to). */
static int solve_sqp_qp(${prefix}_workspace *ws, const pg_qp_opts *opts, pg_qp_ws **q, pg_qp_info *info) {
    int st = solve_stage_qp(ws, opts, q, info);
    charge(ws, info->iter);
    if (st == PG_QP_MAX_ITER && info->res_stat <= QP_USABLE && info->res_comp <= QP_USABLE &&
        info->res_eq <= PRIMAL_TOL && info->res_ineq <= PRIMAL_TOL)
        return PG_QP_SOLVED;
    return st;
}

/* The QP of one SQP iteration at z_bar (stage_qps): in the current mode (*elastic, penalty *rho),
 * warm from the last QP's multipliers when the QP core's block holds them (the last QP of this SQP,
 * or of the last solve's, shifted with the plan); where that QP is not solved (infeasible,
 * or stopped by its iteration bound, as an infeasible QP often is before its certificate), the same
 * QP from a cold start, and where the strict QP is still not solved, the elastic QP of the same
 * linearization from a cold start (the strict QP's iterate is a certificate, not a point), which
 * has a feasible point by construction. Its status; every QP is charged to the budget. */
static int step_qp(${prefix}_workspace *ws, pg_qp_ws **q, pg_qp_info *info, int *elastic, pg_real *rho,
                   pg_real sigma) {
    pg_qp_opts opts;
    int st, warm = ws->qp_warm;
    sqp_qp_opts(ws, &opts, warm, *elastic ? *rho : 0);
    st = solve_sqp_qp(ws, &opts, q, info);
    if (st == PG_QP_SOLVED || st == PG_QP_BAD_INPUT || st == PG_QP_NUMERICAL) return st;
    if (warm && ws->attempt_left > 0) {
        sqp_qp_opts(ws, &opts, 0, *elastic ? *rho : 0);
        st = solve_sqp_qp(ws, &opts, q, info);
        if (st == PG_QP_SOLVED) return st;
    }
    if (*elastic || ws->attempt_left < 1) return st;
    if (!(*rho > 0)) {
        pg_real gmax = 1 + gradient_max(ws);
        *rho = ELASTIC_FACTOR * (sigma > gmax ? sigma : gmax);
    }
    *elastic = 1;
    sqp_qp_opts(ws, &opts, 0, *rho);
    return solve_sqp_qp(ws, &opts, q, info);
}

/* One SQP from z_bar within ws->attempt_left interior-point iterations, from the last plan's
 * multipliers shifted by one stage with it (warm) or from zero: ${prefix}_DETAIL_NONE when it
 * converged, else why it stopped (z_bar is the last iterate; its SQP iterations in
 * ws->sqp_iterations). */
static int run_sqp(${prefix}_workspace *ws, int warm) {
    pg_real sigma = 1.0, rho = 0.0;
    pg_qp_ws *q = NULL;
    pg_real fh[NONMONOTONE], vh[NONMONOTONE];
    int it, k, st, r, elastic = 0, raises = 0, nh = 0, stalled = 0;
    if (warm) {
        pgrt_copy(ws->pi_plan, ws->pi, N * NXS);
        pgrt_copy(ws->nu_plan, ws->nu, NROWS);
        shift_multipliers(ws);
        for (k = N_FIRST; k < NCS; ++k) ws->nu[k] = 0.0; /* not rows of (8) at stage 0 */
    } else {
        clear_multipliers(ws);
    }
    /* the first QP of the first SQP from the shifted plan starts from the last solve's QP
     * multipliers, shifted with it (shift_multipliers); the others start cold (the attempt without
     * (8h) follows one at this sampling time, whose QPs the core's block then holds) */
    if (!warm || ws->relax) ws->qp_warm = 0;
    for (k = 0; k < (N + 1) * NZS; ++k) ws->yb[k] = 0.0;
    ws->sqp_iterations = 0;
    r = stage_qps(ws, 0.0);
    if (r) return r;
    for (it = 0; it < SQP_MAX_ITER; ++it) {
        pg_qp_info info;
        pg_real f0, v0, f1, v1, slope = 0.0, alpha = 1.0, ymax, step, ref, noise;
        if (ws->attempt_left < 1) return ${prefix}_DETAIL_ITERATION_LIMIT; /* this attempt's budget is spent */
        st = step_qp(ws, &q, &info, &elastic, &rho, sigma);
        ws->info.iterations += 1;
        if (st != PG_QP_SOLVED) return qp_status_detail(st);
        /* sigma: Powell's rule, at least PENALTY_FACTOR times the QP's multipliers (then d descends
         * on phi), else halfway down to it, so that the large multipliers of one far iterate do not
         * keep the line search cutting the steps of every later one; at least rho when elastic */
        ymax = PENALTY_FACTOR * read_qp(ws, q);
        sigma = ymax > PGRT_R(0.5) * (sigma + ymax) ? ymax : PGRT_R(0.5) * (sigma + ymax);
        if (elastic && rho > sigma) sigma = rho;
        f0 = cost_of(ws, ws->z_bar);
        v0 = violation(ws, ws->z_bar);
        for (k = 0; k < (N + 1) * NZS - NU; ++k) slope += ws->g[k] * ws->d[k];
        /* the merit's directional derivative: the linearized violation falls from v0 to the QP's
         * (0 for a strict QP, its elastic slacks otherwise) */
        slope -= sigma * (v0 - (elastic ? info.slack : 0));
        ref = f0 + sigma * v0;
        for (k = 0; k < nh; ++k) {
            if (fh[k] + sigma * vh[k] > ref) ref = fh[k] + sigma * vh[k];
        }
        noise = merit_noise(ws, f0, sigma);
        for (;;) {
            trial_point(ws, alpha);
            f1 = cost_of(ws, ws->z_try);
            v1 = violation(ws, ws->z_try);
            if (f1 + sigma * v1 <= ref + ARMIJO * alpha * slope + noise || alpha < MIN_ALPHA) break;
            alpha *= PGRT_R(0.5);
        }
        if (elastic && (!(slope < 0) || alpha < MIN_ALPHA)) {
            /* no descent on phi from the elastic step: the multipliers of the hard rows (dynamics,
             * input bounds) outgrew rho, or z_bar is a stationary point of the elastic merit that
             * violates (8). A larger penalty and the QP again, or (8) is locally infeasible. */
            if (raises >= ELASTIC_MAX_RAISES) return ${prefix}_DETAIL_INFEASIBLE;
            rho *= ELASTIC_FACTOR;
            ++raises;
            continue;
        }
        if (!isfinite(f1) || !isfinite(v1) || !pgrt_all_finite(ws->z_try, NW)) return ${prefix}_DETAIL_NONFINITE_EVAL;
        fh[it % NONMONOTONE] = f0;
        vh[it % NONMONOTONE] = v0;
        if (nh < NONMONOTONE) ++nh;
        pgrt_copy(ws->z_try, ws->z_bar, NW);
        /* the multipliers: the QP's, whatever alpha (a full step in the duals): they are the QP's
         * estimate of (8)'s at z_bar + d, and a blend alpha of them with the last ones (the shifted
         * plan's at the first iteration, wrong at the last stages) keeps a KKT residual of the size
         * of that error after a cut step */
        pgrt_copy(ws->pi_qp, ws->pi, N * NXS);
        pgrt_copy(ws->nu_qp, ws->nu, NROWS);
        pgrt_copy(ws->yb_qp, ws->yb, (N + 1) * NZS);
        ws->sqp_iterations = it + 1;
        /* the stage QPs at the new point: the next QP's data, and the KKT residual's */
        r = stage_qps(ws, 0.0);
        if (r) return r;
        step = pgrt_max_abs(ws->d, (N + 1) * NZS - NU);
        if (v1 <= PRIMAL_TOL && kkt_residual(ws) <= KKT_TOL) return ${prefix}_DETAIL_NONE;
        /* the step and decrease tests do not measure optimality (a small step of a fast-converging
         * SQP still leaves a KKT residual of its size): they stop the SQP where they hold at two
         * iterations in a row, the second QP, made where the first one's step ended, confirming
         * that no further progress is made (a degenerate or badly scaled point whose KKT residual
         * stays above KKT_TOL) */
        if (v1 <= PRIMAL_TOL && (step <= STEP_TOL * (1 + pgrt_max_abs(ws->z_bar, NW)) ||
                                 (v0 <= PRIMAL_TOL && PGRT_FABS(info.obj) <= DECREASE_TOL * (1 + PGRT_FABS(f0))))) {
            if (stalled) return ${prefix}_DETAIL_NONE;
            stalled = 1;
        } else {
            stalled = 0;
        }
        if (elastic && v1 > PRIMAL_TOL && step <= STEP_TOL * (1 + pgrt_max_abs(ws->z_bar, NW))) {
            /* a stationary point of the elastic merit that violates (8): a larger penalty, or (8) is
             * locally infeasible */
            if (raises >= ELASTIC_MAX_RAISES) return ${prefix}_DETAIL_INFEASIBLE;
            rho *= ELASTIC_FACTOR;
            ++raises;
        }
        /* back to the strict QP once the linearization is met */
        if (elastic && info.slack <= PRIMAL_TOL) elastic = 0;
    }
    return ${prefix}_DETAIL_ITERATION_LIMIT;
}

API int ${prefix}_solve(${prefix}_workspace *ws, const pg_real x[${prefix}_NX], const pg_real mu_e[${prefix}_NE],
                   const pg_real Sigma_e[${prefix}_NE * ${prefix}_NE], pg_real u[${prefix}_NU]) {
    pgrt_ticks t0 = pgrt_now();
    int status, k, accepted = -1, detail = ${prefix}_DETAIL_NONE, first_detail = ${prefix}_DETAIL_SOLVER_ERROR;
    if (!solve_begin(ws, t0, x, mu_e, Sigma_e, u, &status)) return status;
    /* attempts as the sqpmethod solver's: the shifted plan (8i) with and without the terminal rows
     * (8h), then the same from the terminal controller's rollout, then from the projected fallback
     * input; attempt k may use half of the budget left (the last one all of it), so that a start that
     * stalls leaves budget to the later starts. Dropping (8h) keeps (8b)-(8g) but gives no
     * recursive-feasibility guarantee at this step. An attempt that stopped early at a point that
     * satisfies (8) to PRIMAL_TOL is kept (ITERATION_LIMIT); a failed step reports ITERATION_LIMIT
     * when the solve budget ran out, else its first attempt's detail. */
    for (k = 0; k < 6 && accepted < 0; ++k) {
        int mode = k / 2, without = k % 2;
        if (mode == GUESS_TERMINAL && !ws->has_plan) continue; /* the first guess was this one */
        if (without && NT == 0) continue;
        if (ws->budget_left < 1) break; /* the solve budget is spent: the fallback */
        ws->attempt_left = k == (NT > 0 ? 5 : 4) ? ws->budget_left : (ws->budget_left + 1) / 2;
        if (!without) initial_guess(ws, x, mode, ws->z); /* without (8h): the same start as with it */
        pgrt_copy(ws->z, ws->z_bar, NW);
        ws->relax = without;
        detail = run_sqp(ws, mode == GUESS_SHIFTED && ws->has_plan);
        if (detail == ${prefix}_DETAIL_NONE || (ws->sqp_iterations > 0 && feasible(ws, ws->z_bar))) accepted = k;
        else if (k == 0) first_detail = detail;
    }
    if (accepted < 0) {
        if (ws->budget_left < 1) first_detail = ${prefix}_DETAIL_ITERATION_LIMIT;
        return finish(ws, t0, fallback(ws, x, ${prefix}_SOLVER_FAILED, u), first_detail);
    }
    pgrt_copy(ws->z_bar, ws->z, NW);
    pgrt_copy(ws->pi, ws->pi_plan, N * NXS);
    pgrt_copy(ws->nu, ws->nu_plan, NROWS);
    pgrt_copy(stage_s(ws, ws->z, N), ws->x_end, NX);
    ws->info.cost = plan_cost(ws);
    /* the convergence measures at the returned point (the stage QPs' data and multipliers are at z_bar) */
    ws->info.kkt_residual = kkt_residual(ws);
    ws->info.violation = violation(ws, ws->z_bar);
    keep_plan(ws, ws->z, u);
    if (ws->relax) return finish(ws, t0, ${prefix}_TERMINAL_RELAXED, ${prefix}_DETAIL_TERMINAL_RELAXED);
    return finish(ws, t0, detail == ${prefix}_DETAIL_NONE ? ${prefix}_OK : ${prefix}_ITERATION_LIMIT, detail);
}
