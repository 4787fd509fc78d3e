/*
 * A flat C API over pacgen_qp.h for the Python tests (tests/qp_loader.py compiles it into a shared
 * library, double or float with -DPACGEN_FLOAT, and loads it with cffi). Stage arrays are passed
 * concatenated over k = 0..N; the stage pointer arrays are built here.
 */
#include "pacgen_qp.h"

#define QPF_MAXN 1024

size_t qpf_memsize(int N, const int *nx, const int *nu, const int *ng) {
    pg_qp_dims d;
    d.N = N;
    d.nx = nx;
    d.nu = nu;
    d.ng = ng;
    return pg_qp_memsize(&d);
}

int qpf_real_size(void) { return (int)sizeof(pg_qp_real); }

/* The elastic penalty (pg_qp_opts.soft) of the next qpf_solve calls; 0: strict. */
static pg_qp_real qpf_soft = 0;
void qpf_set_soft(pg_qp_real soft) { qpf_soft = soft; }

/* opts: max_iter, warm_start as ints; tol[5] = stat, eq, ineq, comp, reg (NULL: defaults).
 * info_out[7] = iter, res_stat, res_eq, res_ineq, res_comp, obj, slack. Lower / upper bound arrays are
 * always given (use +-inf for absent sides). Returns the status, or -100 when the horizon is too
 * long for this wrapper or the workspace could not be created. */
int qpf_solve(int N, const int *nx, const int *nu, const int *ng, void *mem, size_t size, int create,
              const pg_qp_real *H, const pg_qp_real *g, const pg_qp_real *AB, const pg_qp_real *b, const pg_qp_real *lb,
              const pg_qp_real *ub, const pg_qp_real *G, const pg_qp_real *lg, const pg_qp_real *ug, const pg_qp_real *x0,
              const unsigned char *rows_off, int max_iter, int warm_start, const pg_qp_real *tol,
              pg_qp_real *z_out, pg_qp_real *pi_out, pg_qp_real *ybox_out, pg_qp_real *yg_out, double *info_out) {
    const pg_qp_real *Hp[QPF_MAXN], *gp[QPF_MAXN], *ABp[QPF_MAXN], *bp[QPF_MAXN], *lbp[QPF_MAXN], *ubp[QPF_MAXN];
    const pg_qp_real *Gp[QPF_MAXN], *lgp[QPF_MAXN], *ugp[QPF_MAXN];
    pg_qp_dims d;
    pg_qp_data q;
    pg_qp_opts o;
    pg_qp_info info;
    pg_qp_ws *ws;
    size_t oH = 0, on = 0, oA = 0, ox = 0, oG = 0, og = 0;
    int k, i, status;
    if (N + 1 > QPF_MAXN) return -100;
    d.N = N;
    d.nx = nx;
    d.nu = nu;
    d.ng = ng;
    ws = create ? pg_qp_create(&d, mem, size) : (pg_qp_ws *)(void *)((unsigned char *)mem +
                                                                    (PGQP_ALIGN - (uintptr_t)mem % PGQP_ALIGN) % PGQP_ALIGN);
    if (ws == NULL) return -100;
    for (k = 0; k <= N; ++k) {
        int n = nx[k] + nu[k], nx1 = k < N ? nx[k + 1] : 0;
        Hp[k] = H + oH;
        gp[k] = g + on;
        lbp[k] = lb + on;
        ubp[k] = ub + on;
        Gp[k] = G + oG;
        lgp[k] = lg + og;
        ugp[k] = ug + og;
        ABp[k] = AB + oA;
        bp[k] = b + ox;
        oH += (size_t)n * (size_t)n;
        on += (size_t)n;
        oG += (size_t)ng[k] * (size_t)n;
        og += (size_t)ng[k];
        oA += (size_t)nx1 * (size_t)n;
        ox += (size_t)nx1;
    }
    q = (pg_qp_data){Hp, gp, ABp, bp, lbp, ubp, Gp, lgp, ugp, x0, rows_off, NULL};
    pg_qp_default_opts(&o);
    o.max_iter = max_iter;
    o.warm_start = warm_start;
    o.soft = qpf_soft;
    if (tol != NULL) {
        o.tol_stat = tol[0];
        o.tol_eq = tol[1];
        o.tol_ineq = tol[2];
        o.tol_comp = tol[3];
        o.reg = tol[4];
    }
    status = pg_qp_solve(ws, &q, &o, &info);
    on = ox = og = 0;
    for (k = 0; k <= N; ++k) {
        int n = nx[k] + nu[k], nx1 = k < N ? nx[k + 1] : 0;
        const pg_qp_real *z = pg_qp_z(ws, k);
        for (i = 0; i < n; ++i) z_out[on + (size_t)i] = z[i];
        pg_qp_y_box(ws, k, ybox_out + on);
        pg_qp_y_g(ws, k, yg_out + og);
        if (k < N) {
            const pg_qp_real *pi = pg_qp_pi(ws, k);
            for (i = 0; i < nx1; ++i) pi_out[ox + (size_t)i] = pi[i];
        }
        on += (size_t)n;
        og += (size_t)ng[k];
        ox += (size_t)nx1;
    }
    info_out[0] = info.iter;
    info_out[1] = info.res_stat;
    info_out[2] = info.res_eq;
    info_out[3] = info.res_ineq;
    info_out[4] = info.res_comp;
    info_out[5] = info.obj;
    info_out[6] = info.slack;
    return status;
}

const char *qpf_message(int status) { return pg_qp_message(status); }
