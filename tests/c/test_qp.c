/*
 * Unit tests of c_runtime/pacgen_qp.h (run by tests/test_qp_core.py in double and float builds,
 * and under -fsanitize=address,undefined). Prints "ok <n> checks" and exits 0, or FAIL lines.
 *
 * Closed forms: a one-step scalar problem whose input bound is active (the solution and every
 * multiplier by hand), a terminal row that binds and the same problem with the row dropped, an
 * infeasible terminal row, and a horizon-N double integrator checked against its KKT conditions
 * computed here independently. Interface properties: bad input, the iteration bound, guard bytes
 * around the memory block at any alignment, determinism, warm start, memsize linear in N, packed Hessians, reuse of a block, a
 * dual warm start after a shift.
 */
#include <float.h>
#include <stdio.h>
#include <string.h>

#include "pacgen_qp.h"
#include "pg_check.h"

#ifdef PACGEN_FLOAT
#define TOL 2e-3
#else
#define TOL 1e-7
#endif

static int near(double a, double b, double tol) { return fabs(a - b) <= tol * (1.0 + fabs(b)); }

#define GUARD 64
#define MAGIC 0x5A
static unsigned char block[GUARD + 200000 + GUARD + 16];

/* A workspace inside block at byte offset `shift`, guard bytes armed around [shift + GUARD, + size). */
static pg_qp_ws *guarded(const pg_qp_dims *d, size_t shift, size_t *size) {
    *size = pg_qp_memsize(d);
    memset(block, MAGIC, sizeof block);
    if (*size == 0 || shift + 2 * GUARD + *size > sizeof block) return NULL;
    return pg_qp_create(d, block + shift + GUARD, *size);
}

static int intact(size_t shift, size_t size) {
    size_t i;
    for (i = 0; i < shift + GUARD; ++i) {
        if (block[i] != MAGIC) return 0;
    }
    for (i = shift + GUARD + size; i < sizeof block; ++i) {
        if (block[i] != MAGIC) return 0;
    }
    return 1;
}

/* ---- the scalar problem: min 1/2 q x1^2 + 1/2 r u0^2, x1 = a x0 + b u0, u0 <= umax ---- */
static const int s_nx[2] = {1, 1}, s_nu[2] = {1, 0}, s_ng[2] = {0, 1};
static pg_qp_real s_H0[4], s_g0[2] = {0, 0}, s_H1[1], s_g1[1] = {0}, s_AB[2], s_b[1] = {0};
static pg_qp_real s_lb0[2], s_ub0[2], s_G1[1] = {1}, s_lg1[1], s_ug1[1], s_x0[1];
static const pg_qp_real *s_Hp[2] = {s_H0, s_H1}, *s_gp[2] = {s_g0, s_g1}, *s_ABp[1] = {s_AB}, *s_bp[1] = {s_b};
static const pg_qp_real *s_lbp[2] = {s_lb0, NULL}, *s_ubp[2] = {s_ub0, NULL};
static const pg_qp_real *s_Gp[2] = {NULL, s_G1}, *s_lgp[2] = {NULL, s_lg1}, *s_ugp[2] = {NULL, s_ug1};

static void scalar(pg_qp_data *q, double a, double b, double qx, double r, double x0, double umax, double xmax) {
    s_H0[0] = 0; s_H0[1] = 0; s_H0[2] = 0; s_H0[3] = (pg_qp_real)r;
    s_H1[0] = (pg_qp_real)qx;
    s_AB[0] = (pg_qp_real)a; s_AB[1] = (pg_qp_real)b;
    s_lb0[0] = -INFINITY; s_lb0[1] = -INFINITY;
    s_ub0[0] = INFINITY; s_ub0[1] = (pg_qp_real)umax;
    s_lg1[0] = -INFINITY; s_ug1[0] = (pg_qp_real)xmax;
    s_x0[0] = (pg_qp_real)x0;
    q->H = s_Hp; q->g = s_gp; q->AB = s_ABp; q->b = s_bp; q->lb = s_lbp; q->ub = s_ubp;
    q->G = s_Gp; q->lg = s_lgp; q->ug = s_ugp; q->x0 = s_x0; q->rows_off = NULL; q->kernels = NULL;
}

static void test_scalar_closed_form(void) {
    pg_qp_dims d = {1, s_nx, s_nu, s_ng};
    pg_qp_data q;
    pg_qp_opts o;
    pg_qp_info info;
    size_t size;
    pg_qp_ws *ws = guarded(&d, 3, &size); /* unaligned on purpose */
    const double a = 1.2, b = 0.5, qx = 2.0, r = 0.1, x0 = -3.0;
    double ufree = -qx * a * b * x0 / (r + qx * b * b), x1, y[2], pi;
    pg_qp_real yb[2], yg[1];
    CHECK(ws != NULL);
    pg_qp_default_opts(&o);
    /* the input bound inactive: u = ufree, no terminal row binding (xmax large) */
    scalar(&q, a, b, qx, r, x0, ufree + 1.0, 100.0);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    CHECK(near(pg_qp_z(ws, 0)[1], ufree, TOL));
    CHECK(near(pg_qp_z(ws, 0)[0], x0, 0.0)); /* x_0 is the given x0 exactly */
    x1 = a * x0 + b * ufree;
    CHECK(near(pg_qp_z(ws, 1)[0], x1, TOL));
    /* stationarity in x_1: qx x1 - pi_0 = 0 */
    CHECK(near(pg_qp_pi(ws, 0)[0], qx * x1, TOL));
    CHECK(near(info.obj, 0.5 * qx * x1 * x1 + 0.5 * r * ufree * ufree + 0.0, TOL));
    /* the input bound active: u = umax, y_box(u) = -(r u + b pi), pi = qx x1 */
    scalar(&q, a, b, qx, r, x0, ufree - 1.0, 100.0);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    CHECK(near(pg_qp_z(ws, 0)[1], ufree - 1.0, TOL));
    x1 = a * x0 + b * (ufree - 1.0);
    pi = qx * x1;
    CHECK(near(pg_qp_pi(ws, 0)[0], pi, TOL));
    pg_qp_y_box(ws, 0, yb);
    CHECK(near(yb[1], -(r * (ufree - 1.0) + b * pi), TOL));
    CHECK(yb[1] > 0); /* an active upper side: positive */
    CHECK(yb[0] == 0); /* x_0's bounds are ignored */
    /* the terminal row x_1 <= xmax binds: u = (xmax - a x0) / b */
    scalar(&q, a, b, qx, r, x0, 100.0, x1 - 0.5);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    CHECK(near(pg_qp_z(ws, 1)[0], x1 - 0.5, TOL));
    CHECK(near(pg_qp_z(ws, 0)[1], (x1 - 0.5 - a * x0) / b, TOL));
    /* multipliers: r u + b pi = 0, qx x1 - pi + y_g = 0 */
    pg_qp_y_g(ws, 1, yg);
    y[0] = -r * pg_qp_z(ws, 0)[1] / b;
    y[1] = y[0] - qx * (x1 - 0.5);
    CHECK(near(pg_qp_pi(ws, 0)[0], y[0], TOL));
    CHECK(near(yg[0], y[1], TOL));
    CHECK(yg[0] > 0);
    /* the same with the terminal row dropped: the free solution again, y_g = 0 */
    {
        unsigned char off[2] = {0, 1};
        scalar(&q, a, b, qx, r, x0, 100.0, x1 - 0.5);
        q.rows_off = off;
        CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
        CHECK(near(pg_qp_z(ws, 0)[1], ufree, TOL));
        pg_qp_y_g(ws, 1, yg);
        CHECK(yg[0] == 0);
    }
    /* infeasible: |u| <= 1 cannot reach x_1 <= a x0 - 10 */
    scalar(&q, a, b, qx, r, x0, 1.0, a * x0 - 10.0);
    s_lb0[1] = -1.0;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_INFEASIBLE);
    CHECK(info.status == PG_QP_INFEASIBLE);
    CHECK(info.iter <= o.max_iter);
    CHECK(intact(3, size));
}

/* The elastic mode (opts.soft = rho) on the scalar problem: the l1 penalty's closed forms. */
static void test_elastic_closed_form(void) {
    pg_qp_dims d = {1, s_nx, s_nu, s_ng};
    pg_qp_data q;
    pg_qp_opts o;
    pg_qp_info info;
    size_t size;
    pg_qp_ws *ws = guarded(&d, 5, &size);
    const double a = 1.2, b = 0.5, qx = 2.0, r = 0.1, x0 = -3.0, xmax = a * x0 - 10.0;
    double u, x1, rho;
    pg_qp_real yg[1];
    CHECK(ws != NULL);
    pg_qp_default_opts(&o);
    /* the infeasible row x_1 <= a x0 - 10 with |u| <= 1: the strict QP is infeasible, the elastic
     * one keeps u at its bound (the penalty's pull rho b exceeds the cost's), t = x_1 - xmax and
     * the row's multiplier is the penalty */
    rho = 100.0;
    scalar(&q, a, b, qx, r, x0, 1.0, xmax);
    s_lb0[1] = -1.0;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_INFEASIBLE);
    o.soft = (pg_qp_real)rho;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    x1 = a * x0 - b;
    CHECK(near(pg_qp_z(ws, 0)[1], -1.0, TOL));
    CHECK(near(pg_qp_z(ws, 1)[0], x1, TOL));
    CHECK(near(info.slack, x1 - xmax, TOL));
    pg_qp_y_g(ws, 1, yg);
    CHECK(near(yg[0], rho, TOL));
    CHECK(near(pg_qp_pi(ws, 0)[0], qx * x1 + rho, TOL)); /* qx x1 - pi + y_g = 0 */
    CHECK(near(info.obj, 0.5 * qx * x1 * x1 + 0.5 * r + rho * (x1 - xmax), TOL));
    /* a small penalty and wide input bounds: the minimizer of the penalized cost,
     * qx b (a x0 + b u) + r u + rho b = 0 */
    rho = 1.0;
    o.soft = (pg_qp_real)rho;
    scalar(&q, a, b, qx, r, x0, 100.0, xmax);
    s_lb0[1] = -100.0;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    u = -(qx * a * b * x0 + rho * b) / (qx * b * b + r);
    x1 = a * x0 + b * u;
    CHECK(near(pg_qp_z(ws, 0)[1], u, TOL));
    CHECK(near(info.slack, x1 - xmax, TOL));
    /* a feasible QP whose row binds, with a penalty above its multiplier: the strict solution
     * (an exact penalty), no slack */
    o.soft = PGQP_R(0.0);
    scalar(&q, a, b, qx, r, x0, 100.0, -4.0);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    u = pg_qp_z(ws, 0)[1];
    pg_qp_y_g(ws, 1, yg);
    CHECK(near(u, (-4.0 - a * x0) / b, TOL) && yg[0] > 0);
    o.soft = (pg_qp_real)(10.0 * yg[0]);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    CHECK(near(pg_qp_z(ws, 0)[1], u, TOL));
    CHECK(fabs(info.slack) <= TOL);
    /* a state bound is elastic too: x_1 >= 50 cannot be reached with |u| <= 1 */
    {
        pg_qp_real lb1[1] = {50.0}, ub1[1] = {INFINITY};
        const pg_qp_real *lbp[2] = {s_lb0, lb1}, *ubp[2] = {s_ub0, ub1};
        scalar(&q, a, b, qx, r, x0, 1.0, 100.0);
        s_lb0[1] = -1.0;
        q.lb = lbp;
        q.ub = ubp;
        o.soft = PGQP_R(0.0);
        CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_INFEASIBLE);
        o.soft = PGQP_R(100.0);
        CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
        CHECK(near(pg_qp_z(ws, 0)[1], 1.0, TOL));
        CHECK(near(info.slack, 50.0 - (a * x0 + b), TOL));
    }
    /* a negative or non-finite penalty is bad input */
    o.soft = PGQP_R(-1.0);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    o.soft = (pg_qp_real)NAN;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    CHECK(intact(5, size));
}

/* ---- a double integrator over N stages with input bounds, a state row per stage and a terminal box ---- */
#define DI_N 20
static int di_nx[DI_N + 1], di_nu[DI_N + 1], di_ng[DI_N + 1];
static pg_qp_real di_H[DI_N + 1][9], di_g[DI_N + 1][3], di_AB[DI_N][6], di_b[DI_N][2];
static pg_qp_real di_lb[DI_N + 1][3], di_ub[DI_N + 1][3], di_G[DI_N + 1][12], di_lg[DI_N + 1][4], di_ug[DI_N + 1][4];
static pg_qp_real di_x0[2] = {1.5, 0.0};
static const pg_qp_real *di_Hp[DI_N + 1], *di_gp[DI_N + 1], *di_ABp[DI_N], *di_bp[DI_N], *di_lbp[DI_N + 1],
    *di_ubp[DI_N + 1], *di_Gp[DI_N + 1], *di_lgp[DI_N + 1], *di_ugp[DI_N + 1];

static void di_setup(pg_qp_dims *d, pg_qp_data *q, int N) {
    int k, i;
    const pg_qp_real h = (pg_qp_real)0.1;
    for (k = 0; k <= N; ++k) {
        int n = k < N ? 3 : 2;
        di_nx[k] = 2;
        di_nu[k] = k < N ? 1 : 0;
        di_ng[k] = k < N ? 1 : 4;
        for (i = 0; i < 9; ++i) di_H[k][i] = 0;
        di_H[k][0] = 1.0;                  /* position */
        di_H[k][1 + n] = (pg_qp_real)0.1;   /* velocity */
        di_H[k][1] = di_H[k][n] = (pg_qp_real)0.05; /* a cross term */
        if (k < N) di_H[k][2 + 2 * n] = (pg_qp_real)0.01;
        if (k == N) { di_H[k][0] = 10.0; di_H[k][3] = 1.0; }
        di_g[k][0] = (pg_qp_real)0.1;
        di_g[k][1] = di_g[k][2] = 0;
        for (i = 0; i < 3; ++i) { di_lb[k][i] = -INFINITY; di_ub[k][i] = INFINITY; }
        if (k < N) { di_lb[k][2] = -1.0; di_ub[k][2] = 1.0; }
        di_lb[k][1] = -2.0; /* velocity >= -2 */
        if (k < N) {
            /* a row on position + velocity: -6 <= p + v <= 6 (G 1 x 3 column-major) */
            di_G[k][0] = 1.0; di_G[k][1] = 1.0; di_G[k][2] = 0.0;
            di_lg[k][0] = -6.0; di_ug[k][0] = 6.0;
            di_AB[k][0] = 1.0; di_AB[k][1] = 0.0; di_AB[k][2] = h; di_AB[k][3] = 1.0;
            di_AB[k][4] = (pg_qp_real)0.5 * h * h; di_AB[k][5] = h;
            di_b[k][0] = 0.0; di_b[k][1] = (pg_qp_real)-0.01;
            di_ABp[k] = di_AB[k]; di_bp[k] = di_b[k];
        } else {
            /* the terminal box |p| <= 0.5, |v| <= 0.5 as four rows (4 x 2 column-major) */
            pg_qp_real G[8] = {1, -1, 0, 0, 0, 0, 1, -1};
            for (i = 0; i < 8; ++i) di_G[k][i] = G[i];
            for (i = 0; i < 4; ++i) { di_lg[k][i] = -INFINITY; di_ug[k][i] = (pg_qp_real)0.5; }
        }
        di_Hp[k] = di_H[k]; di_gp[k] = di_g[k]; di_lbp[k] = di_lb[k]; di_ubp[k] = di_ub[k];
        di_Gp[k] = di_G[k]; di_lgp[k] = di_lg[k]; di_ugp[k] = di_ug[k];
    }
    d->N = N; d->nx = di_nx; d->nu = di_nu; d->ng = di_ng;
    q->H = di_Hp; q->g = di_gp; q->AB = di_ABp; q->b = di_bp; q->lb = di_lbp; q->ub = di_ubp;
    q->G = di_Gp; q->lg = di_lgp; q->ug = di_ugp; q->x0 = di_x0; q->rows_off = NULL; q->kernels = NULL;
}

/* The KKT conditions of the solution in ws, computed here from the data (docs/qp_core.md). */
static double di_kkt(const pg_qp_ws *ws, const pg_qp_data *q, int N) {
    double worst = 0.0;
    int k, i, j;
    for (k = 0; k <= N; ++k) {
        int n = di_nx[k] + di_nu[k], ng = di_ng[k];
        const pg_qp_real *z = pg_qp_z(ws, k);
        pg_qp_real yb[3], yg[4];
        double r[3];
        pg_qp_y_box(ws, k, yb);
        pg_qp_y_g(ws, k, yg);
        for (i = 0; i < n; ++i) {
            r[i] = q->g[k][i] + yb[i];
            for (j = 0; j < n; ++j) r[i] += q->H[k][i + n * j] * z[j];
            for (j = 0; j < ng; ++j) r[i] += q->G[k][j + ng * i] * yg[j];
            if (k < N)
                for (j = 0; j < 2; ++j) r[i] += q->AB[k][j + 2 * i] * pg_qp_pi(ws, k)[j];
            if (k > 0 && i < 2) r[i] -= pg_qp_pi(ws, k - 1)[i];
            if (k > 0 || i >= 2) worst = fmax(worst, fabs(r[i]));
            /* feasibility and complementarity of the bounds */
            if (k > 0 || i >= 2) {
                worst = fmax(worst, fmax(q->lb[k][i] - z[i], z[i] - q->ub[k][i]));
                if (yb[i] > 0) worst = fmax(worst, fabs(yb[i] * (q->ub[k][i] - z[i])));
                if (yb[i] < 0) worst = fmax(worst, fabs(yb[i] * (z[i] - q->lb[k][i])));
            }
        }
        for (j = 0; j < ng; ++j) {
            double gz = 0.0;
            for (i = 0; i < n; ++i) gz += q->G[k][j + ng * i] * z[i];
            worst = fmax(worst, fmax(q->lg[k][j] - gz, gz - q->ug[k][j]));
            if (yg[j] > 0) worst = fmax(worst, fabs(yg[j] * (q->ug[k][j] - gz)));
            if (yg[j] < 0) worst = fmax(worst, fabs(yg[j] * (gz - q->lg[k][j])));
        }
        if (k < N) {
            const pg_qp_real *z1 = pg_qp_z(ws, k + 1);
            for (i = 0; i < 2; ++i) {
                double e = q->b[k][i] - z1[i];
                for (j = 0; j < n; ++j) e += q->AB[k][i + 2 * j] * z[j];
                worst = fmax(worst, fabs(e));
            }
        }
    }
    return worst;
}

static void test_double_integrator(void) {
    pg_qp_dims d;
    pg_qp_data q;
    pg_qp_opts o;
    pg_qp_info info, info2;
    size_t size;
    pg_qp_ws *ws;
    pg_qp_real z_first[3], pi_first[2];
    int status;
    di_setup(&d, &q, DI_N);
    ws = guarded(&d, 0, &size);
    CHECK(ws != NULL);
    pg_qp_default_opts(&o);
    status = pg_qp_solve(ws, &q, &o, &info);
    CHECK(status == PG_QP_SOLVED);
    CHECK(di_kkt(ws, &q, DI_N) < 50 * TOL);
    CHECK(pg_qp_z(ws, 0)[2] <= -0.999); /* the start at p = 5 brakes at the input bound */
    CHECK(intact(0, size));
    memcpy(z_first, pg_qp_z(ws, 1), sizeof z_first);
    memcpy(pi_first, pg_qp_pi(ws, 1), sizeof pi_first);
    /* determinism: a fresh workspace at another alignment gives the same bits */
    ws = guarded(&d, 7, &size);
    CHECK(pg_qp_solve(ws, &q, &o, &info2) == PG_QP_SOLVED);
    CHECK(memcmp(z_first, pg_qp_z(ws, 1), sizeof z_first) == 0);
    CHECK(memcmp(pi_first, pg_qp_pi(ws, 1), sizeof pi_first) == 0);
    CHECK(info2.iter == info.iter && memcmp(&info2.obj, &info.obj, sizeof info.obj) == 0);
    CHECK(intact(7, size));
    /* warm start from the solution: solved again, to the same point */
    o.warm_start = 1;
    CHECK(pg_qp_solve(ws, &q, &o, &info2) == PG_QP_SOLVED);
    CHECK(near(pg_qp_z(ws, 1)[2], z_first[2], 1e3 * TOL));
    CHECK(di_kkt(ws, &q, DI_N) < 50 * TOL);
    /* a warm start from a shifted plan written with pg_qp_set_z / pg_qp_set_pi */
    {
        int k;
        for (k = 0; k < DI_N; ++k) {
            pg_qp_real zk[3];
            memcpy(zk, pg_qp_z(ws, k + 1), sizeof zk);
            if (k + 1 == DI_N) zk[2] = 0;
            pg_qp_set_z(ws, k, zk);
            if (k + 1 < DI_N) pg_qp_set_pi(ws, k, pg_qp_pi(ws, k + 1));
        }
        CHECK(pg_qp_solve(ws, &q, &o, &info2) == PG_QP_SOLVED);
        CHECK(di_kkt(ws, &q, DI_N) < 50 * TOL);
    }
    CHECK(intact(7, size));
    /* the iteration bound: 0 and 2 iterations are honored and reported */
    o.warm_start = 0;
    o.max_iter = 0;
    CHECK(pg_qp_solve(ws, &q, &o, &info2) == PG_QP_MAX_ITER);
    CHECK(info2.iter == 0);
    o.max_iter = 2;
    CHECK(pg_qp_solve(ws, &q, &o, &info2) == PG_QP_MAX_ITER);
    CHECK(info2.iter == 2);
    o.max_iter = info.iter;
    CHECK(pg_qp_solve(ws, &q, &o, &info2) == PG_QP_SOLVED); /* exactly enough */
    CHECK(intact(7, size));
}

static void test_bad_input(void) {
    pg_qp_dims d;
    pg_qp_data q;
    pg_qp_opts o;
    pg_qp_info info;
    size_t size;
    pg_qp_ws *ws;
    int bad_nu[DI_N + 1], k;
    di_setup(&d, &q, DI_N);
    ws = guarded(&d, 1, &size);
    pg_qp_default_opts(&o);
    CHECK(pg_qp_solve(NULL, &q, &o, &info) == PG_QP_BAD_INPUT);
    CHECK(pg_qp_solve(ws, NULL, &o, &info) == PG_QP_BAD_INPUT);
    CHECK(pg_qp_solve(ws, &q, NULL, &info) == PG_QP_BAD_INPUT);
    CHECK(info.status == PG_QP_BAD_INPUT);
    CHECK(pg_qp_solve(ws, &q, &o, NULL) == PG_QP_SOLVED); /* info is optional */
    /* non-finite data: rejected before any iteration */
    di_H[3][0] = NAN;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    CHECK(info.iter == 0);
    di_H[3][0] = INFINITY;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_H[3][0] = 1.0;
    di_AB[5][2] = NAN;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_AB[5][2] = (pg_qp_real)0.1;
    di_x0[1] = -INFINITY;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_x0[1] = 0.0;
    di_lb[4][2] = NAN;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_lb[4][2] = 2.0; /* lb > ub */
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_lb[4][2] = INFINITY; /* a lower side at +inf */
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_lb[4][2] = -1.0;
    di_ug[DI_N][1] = -INFINITY; /* an upper side at -inf */
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_ug[DI_N][1] = (pg_qp_real)0.5;
    di_G[DI_N][2] = NAN;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    {
        unsigned char off[DI_N + 1];
        memset(off, 0, sizeof off);
        off[DI_N] = 1; /* a dropped stage's rows are not read */
        q.rows_off = off;
        CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
        q.rows_off = NULL;
    }
    di_G[DI_N][2] = 0.0;
    di_Hp[2] = NULL;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    di_Hp[2] = di_H[2];
    o.max_iter = -1;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    pg_qp_default_opts(&o);
    o.tol_stat = NAN;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    pg_qp_default_opts(&o);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED); /* restored: solves again */
    CHECK(intact(1, size));
    /* dims: nu[N] != 0, negative sizes, N < 1, NULL; create: too small, NULL memory */
    for (k = 0; k <= DI_N; ++k) bad_nu[k] = 1;
    d.nu = bad_nu;
    CHECK(pg_qp_memsize(&d) == 0);
    CHECK(pg_qp_create(&d, block, sizeof block) == NULL);
    bad_nu[DI_N] = 0;
    bad_nu[3] = -1;
    CHECK(pg_qp_memsize(&d) == 0);
    d.nu = di_nu;
    d.N = 0;
    CHECK(pg_qp_memsize(&d) == 0);
    d.N = DI_N;
    CHECK(pg_qp_memsize(NULL) == 0);
    {
        /* the largest dims: refused where the byte count would not fit a size_t, never wrapped */
        static int big[PG_QP_MAX_N + 1], zero[PG_QP_MAX_N + 1];
        pg_qp_dims huge = {PG_QP_MAX_N, big, zero, big};
        size_t m;
        for (k = 0; k <= PG_QP_MAX_N; ++k) big[k] = PG_QP_MAX_DIM;
        m = pg_qp_memsize(&huge);
        CHECK(m == 0 || m > (size_t)PG_QP_MAX_N * PG_QP_MAX_DIM * PG_QP_MAX_DIM / 2 * sizeof(pg_qp_real));
        big[0] = PG_QP_MAX_DIM + 1;
        CHECK(pg_qp_memsize(&huge) == 0);
    }
    CHECK(pg_qp_create(&d, NULL, size) == NULL);
    CHECK(pg_qp_create(&d, block, pg_qp_memsize(&d) - 1) == NULL);
    CHECK(pg_qp_create(&d, block, pg_qp_memsize(&d)) != NULL);
    /* the getters outside the horizon */
    CHECK(pg_qp_z(ws, -1) == NULL && pg_qp_z(ws, DI_N + 1) == NULL && pg_qp_pi(ws, DI_N) == NULL);
    CHECK(pg_qp_z(NULL, 0) == NULL);
}

static void test_memsize_linear(void) {
    int nx[61], nu[61], ng[61], k;
    pg_qp_dims d30 = {30, nx, nu, ng}, d60 = {60, nx, nu, ng};
    size_t m30, m60;
    for (k = 0; k <= 60; ++k) {
        nx[k] = 12;
        nu[k] = 4;
        ng[k] = 10;
    }
    nu[30] = 0;
    ng[30] = 160;
    m30 = pg_qp_memsize(&d30);
    nu[30] = 4;
    ng[30] = 10;
    nu[60] = 0;
    ng[60] = 160;
    m60 = pg_qp_memsize(&d60);
    CHECK(m30 > 0 && m60 > m30);
    CHECK((double)m60 / (double)m30 <= 2.2);
}

static void test_messages(void) {
    int codes[5] = {PG_QP_SOLVED, PG_QP_MAX_ITER, PG_QP_INFEASIBLE, PG_QP_NUMERICAL, PG_QP_BAD_INPUT};
    int i, j;
    for (i = 0; i < 5; ++i) {
        CHECK(strlen(pg_qp_message(codes[i])) > 5);
        CHECK(strcmp(pg_qp_message(codes[i]), "unknown status") != 0);
        for (j = 0; j < i; ++j) CHECK(strcmp(pg_qp_message(codes[i]), pg_qp_message(codes[j])) != 0);
    }
    CHECK(strcmp(pg_qp_message(42), "unknown status") == 0);
}

/* The caller-side options of an RTI or SQP sequence: H packed (its lower triangle by columns) gives
 * the solution of the full H; pg_qp_reuse keeps the block's iterate at the same address and lays a
 * moved block out anew; a dual warm start (after pg_qp_shift too) solves to the cold solution. */
static void test_packed_reuse_and_dual_warm_start(void) {
    static pg_qp_real hp[DI_N + 1][6];
    static unsigned char moved[200000 + 16];
    const pg_qp_real *hpp[DI_N + 1];
    pg_qp_dims d;
    pg_qp_data q, full;
    pg_qp_opts o;
    pg_qp_info info;
    size_t size;
    pg_qp_ws *ws, *again;
    pg_qp_real cold[DI_N + 1][3];
    int k, i, j;
    di_setup(&d, &q, DI_N);
    ws = guarded(&d, 5, &size);
    CHECK(ws != NULL);
    pg_qp_default_opts(&o);
    CHECK(o.h_packed == 0);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    for (k = 0; k <= DI_N; ++k) memcpy(cold[k], pg_qp_z(ws, k), (size_t)(di_nx[k] + di_nu[k]) * sizeof(pg_qp_real));
    /* packed lower triangles: the same solution */
    for (k = 0; k <= DI_N; ++k) {
        int n = di_nx[k] + di_nu[k], c = 0;
        for (j = 0; j < n; ++j) {
            for (i = j; i < n; ++i) hp[k][c++] = di_H[k][i + n * j];
        }
        hpp[k] = hp[k];
    }
    q.H = hpp;
    o.h_packed = 1;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    for (k = 0; k <= DI_N; ++k) {
        for (i = 0; i < di_nx[k] + di_nu[k]; ++i) CHECK(near(pg_qp_z(ws, k)[i], cold[k][i], TOL));
    }
    full = q;
    full.H = di_Hp; /* di_kkt reads full Hessians */
    CHECK(di_kkt(ws, &full, DI_N) < 50 * TOL);
    o.h_packed = 2;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    o.h_packed = 1;
    /* reuse at the same address: the same workspace, the iterate kept */
    again = pg_qp_reuse(&d, block + 5 + GUARD, size);
    CHECK(again == ws);
    CHECK(near(pg_qp_z(again, 3)[1], cold[3][1], TOL));
    CHECK(intact(5, size));
    /* a moved copy of the block: laid out anew, its iterate cleared */
    memcpy(moved + 3, block + 5 + GUARD, size);
    again = pg_qp_reuse(&d, moved + 3, size);
    CHECK(again != NULL && pg_qp_z(again, 3)[1] == 0);
    CHECK(pg_qp_reuse(&d, moved + 3, size - 1) == NULL);
    /* a dual warm start from the solution and from its multipliers shifted by one stage */
    o.warm_start = PG_QP_WARM_DUAL;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    CHECK(di_kkt(ws, &full, DI_N) < 50 * TOL);
    pg_qp_shift(ws);
    pg_qp_shift(NULL);
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_SOLVED);
    for (k = 0; k <= DI_N; ++k) {
        for (i = 0; i < di_nx[k] + di_nu[k]; ++i) CHECK(near(pg_qp_z(ws, k)[i], cold[k][i], 10 * TOL));
    }
    o.warm_start = 3;
    CHECK(pg_qp_solve(ws, &q, &o, &info) == PG_QP_BAD_INPUT);
    CHECK(intact(5, size));
}

int main(void) {
    pg_qp_opts o;
    pg_qp_default_opts(&o);
    CHECK(o.max_iter > 0 && o.tol_stat > 0 && o.reg >= 0 && o.warm_start == 0);
    pg_qp_default_opts(NULL);
    test_scalar_closed_form();
    test_elastic_closed_form();
    test_double_integrator();
    test_bad_input();
    test_memsize_linear();
    test_packed_reuse_and_dual_warm_start();
    test_messages();
    return pg_check_report();
}
