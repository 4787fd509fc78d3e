/*
 * Reentrancy of c_runtime/pacgen_qp.h (run by tests/test_qp_core.py, also under
 * -fsanitize=thread): two workspaces solve two different random stage QPs in two threads, each
 * ROUNDS times, and every result must be bit-identical to the same solves run one after the other
 * in the main thread. Prints "ok" and exits 0, or FAIL lines.
 */
#include <pthread.h>
#include <stdio.h>
#include <string.h>

#include "pacgen_qp.h"

#define HN 24
#define NX 4
#define NU 2
#define NG 3
#define NGN 8
#define ROUNDS 20
#define NZ (NX + NU)

typedef struct {
    int nx[HN + 1], nu[HN + 1], ng[HN + 1];
    pg_qp_real H[HN + 1][NZ * NZ], g[HN + 1][NZ], AB[HN][NX * NZ], b[HN][NX];
    pg_qp_real lb[HN + 1][NZ], ub[HN + 1][NZ], G[HN + 1][NGN * NZ], lg[HN + 1][NGN], ug[HN + 1][NGN], x0[NX];
    const pg_qp_real *Hp[HN + 1], *gp[HN + 1], *ABp[HN], *bp[HN], *lbp[HN + 1], *ubp[HN + 1], *Gp[HN + 1], *lgp[HN + 1],
        *ugp[HN + 1];
    pg_qp_dims dims;
    pg_qp_data data;
    unsigned char mem[200000];
    pg_qp_ws *ws;
    pg_qp_real z[ROUNDS][HN + 1][NZ];
    int status[ROUNDS];
} problem;

static problem probs[2];

static unsigned long lcg_state;
static double uniform(void) { /* in [-1, 1) */
    lcg_state = lcg_state * 6364136223846793005UL + 1442695040888963407UL;
    return (double)((lcg_state >> 11) & 0xFFFFFFUL) / (double)0x800000 - 1.0;
}

/* A random QP, feasible by construction: bounds and rows around a rollout. */
static void make(problem *p, unsigned long seed) {
    int k, i, j;
    pg_qp_real x[NX], xn[NX];
    lcg_state = seed;
    for (i = 0; i < NX; ++i) x[i] = p->x0[i] = (pg_qp_real)(2.0 * uniform());
    for (k = 0; k <= HN; ++k) {
        int n = k < HN ? NZ : NX, ng = k < HN ? NG : NGN;
        pg_qp_real z[NZ];
        p->nx[k] = NX;
        p->nu[k] = k < HN ? NU : 0;
        p->ng[k] = ng;
        for (i = 0; i < n; ++i) z[i] = i < NX ? x[i] : (pg_qp_real)(0.3 * uniform());
        for (j = 0; j < n; ++j) {
            for (i = 0; i < n; ++i) p->H[k][i + n * j] = 0;
        }
        for (j = 0; j < n; ++j) { /* H = M M' with M random n x n */
            pg_qp_real m[NZ];
            for (i = 0; i < n; ++i) m[i] = (pg_qp_real)uniform();
            for (i = 0; i < n; ++i) {
                int q;
                for (q = 0; q < n; ++q) p->H[k][i + n * q] += m[i] * m[q];
            }
        }
        for (i = 0; i < n; ++i) {
            p->g[k][i] = (pg_qp_real)uniform();
            p->lb[k][i] = i >= NX ? z[i] - (pg_qp_real)(0.5 + 0.5 * uniform()) : -INFINITY;
            p->ub[k][i] = i >= NX ? z[i] + (pg_qp_real)(0.5 + 0.5 * uniform()) : INFINITY;
        }
        for (i = 0; i < ng; ++i) {
            pg_qp_real gz = 0;
            for (j = 0; j < n; ++j) {
                p->G[k][i + ng * j] = (pg_qp_real)uniform();
                gz += p->G[k][i + ng * j] * z[j];
            }
            p->lg[k][i] = gz - (pg_qp_real)(0.2 + 0.2 * uniform());
            p->ug[k][i] = gz + (pg_qp_real)(0.2 + 0.2 * uniform());
        }
        if (k < HN) {
            for (i = 0; i < NX; ++i) {
                xn[i] = p->b[k][i] = (pg_qp_real)(0.1 * uniform());
                for (j = 0; j < NZ; ++j) {
                    p->AB[k][i + NX * j] = (pg_qp_real)(j < NX ? 0.5 * uniform() + (i == j) : uniform());
                    xn[i] += p->AB[k][i + NX * j] * z[j];
                }
            }
            memcpy(x, xn, sizeof x);
            p->ABp[k] = p->AB[k];
            p->bp[k] = p->b[k];
        }
        p->Hp[k] = p->H[k]; p->gp[k] = p->g[k]; p->lbp[k] = p->lb[k]; p->ubp[k] = p->ub[k];
        p->Gp[k] = p->G[k]; p->lgp[k] = p->lg[k]; p->ugp[k] = p->ug[k];
    }
    p->dims.N = HN; p->dims.nx = p->nx; p->dims.nu = p->nu; p->dims.ng = p->ng;
    p->data.H = p->Hp; p->data.g = p->gp; p->data.AB = p->ABp; p->data.b = p->bp;
    p->data.lb = p->lbp; p->data.ub = p->ubp; p->data.G = p->Gp; p->data.lg = p->lgp; p->data.ug = p->ugp;
    p->data.x0 = p->x0; p->data.rows_off = NULL; p->data.kernels = NULL;
    p->ws = pg_qp_create(&p->dims, p->mem, sizeof p->mem);
}

/* ROUNDS solves of p, alternating cold and warm starts and a perturbed x0, stored in p->z. */
static void *run(void *arg) {
    problem *p = (problem *)arg;
    pg_qp_opts o;
    int r, k;
    pg_qp_default_opts(&o);
    for (r = 0; r < ROUNDS; ++r) {
        o.warm_start = r % 2;
        p->x0[0] += (pg_qp_real)0.001;
        p->status[r] = pg_qp_solve(p->ws, &p->data, &o, NULL);
        for (k = 0; k <= HN; ++k) memcpy(p->z[r][k], pg_qp_z(p->ws, k), sizeof(pg_qp_real) * (size_t)(p->nx[k] + p->nu[k]));
    }
    return NULL;
}

int main(void) {
    static pg_qp_real seq[2][ROUNDS][HN + 1][NZ];
    int seq_status[2][ROUNDS], i, failures = 0;
    pthread_t th[2];
    for (i = 0; i < 2; ++i) {
        make(&probs[i], 12345UL + 977UL * (unsigned long)i);
        if (probs[i].ws == NULL) {
            printf("FAIL: workspace %d\n", i);
            return 1;
        }
        run(&probs[i]);
        memcpy(seq[i], probs[i].z, sizeof seq[i]);
        memcpy(seq_status[i], probs[i].status, sizeof seq_status[i]);
        make(&probs[i], 12345UL + 977UL * (unsigned long)i); /* the same problem, a fresh workspace */
    }
    for (i = 0; i < 2; ++i) {
        if (pthread_create(&th[i], NULL, run, &probs[i]) != 0) {
            printf("FAIL: pthread_create\n");
            return 1;
        }
    }
    for (i = 0; i < 2; ++i) pthread_join(th[i], NULL);
    for (i = 0; i < 2; ++i) {
        int r;
        if (memcmp(seq[i], probs[i].z, sizeof seq[i]) != 0) {
            printf("FAIL: thread %d differs from the sequential run\n", i);
            ++failures;
        }
        for (r = 0; r < ROUNDS; ++r) {
            if (seq_status[i][r] != probs[i].status[r] || probs[i].status[r] != PG_QP_SOLVED) {
                printf("FAIL: thread %d round %d status %d (sequential %d)\n", i, r, probs[i].status[r],
                       seq_status[i][r]);
                ++failures;
            }
        }
    }
    if (memcmp(seq[0], seq[1], sizeof seq[0]) == 0) {
        printf("FAIL: the two problems gave the same solutions\n");
        ++failures;
    }
    if (failures) return 1;
    printf("ok\n");
    return 0;
}
