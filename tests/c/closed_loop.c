/*
 * A closed loop written against the generated header only (linked with lib<prefix>.a):
 * plant (11a), true environment (19a), measurement (19b) through P_sensing, estimator (20)
 * through P_estimate and controller (10) through P_solve, fed with the noise draws of
 * pacgen.simulate.Noise so that tests/test_c_api.py can compare it with the Python reference.
 *
 * Input file (argv[1]), whitespace-separated numbers:
 *   steps nzeta npsi  x0[NX] mu0[NE] Sigma0[NE*NE] xe0[NE]
 *   A[NX*NX] B[NX*NU] Ae[NE*NE] Be[NE*npsi]  zeta[steps*nzeta] psi[steps*npsi]
 * Output: one line per step "step k status iterations time_s x ... u ... mu ... Sigma ...",
 * then "final x ... mu ... Sigma ...". Exit 0, or 1 when an API call fails.
 */
#include <string.h>

#include HEADER
#include "pg_test.h"

#define P(name) PG(PREFIX, name)
#define NX P(_NX)
#define NU P(_NU)
#define NE P(_NE)
#define NY P(_NYE)
#define MAX_STEPS 1000

static P(_workspace) ws; /* static storage */
static double zeta[MAX_STEPS * PG_MAX], psi[MAX_STEPS * PG_MAX];

int main(int argc, char **argv) {
    double x[NX], mu[NE], Sigma[NE * NE], xe[NE], A[NX * NX], B[NX * NU], Ae[NE * NE], Be[NE * PG_MAX];
    double u[NU], y[NY], C[NY * NE], D[NY * PG_MAX], xn[NX], xen[NE];
    P(_info) info;
    int steps, nz, npsi, k, i, status;
    FILE *f;
    if (argc < 2 || !(f = fopen(argv[1], "r"))) return 2;
    steps = pg_read_int(f);
    nz = pg_read_int(f);
    npsi = pg_read_int(f);
    if (steps < 0 || steps > MAX_STEPS || nz > PG_MAX || npsi > PG_MAX) return 2;
    pg_read(f, x, NX);
    pg_read(f, mu, NE);
    pg_read(f, Sigma, NE * NE);
    pg_read(f, xe, NE);
    pg_read(f, A, NX * NX);
    pg_read(f, B, NX * NU);
    pg_read(f, Ae, NE * NE);
    pg_read(f, Be, NE * npsi);
    pg_read(f, zeta, steps * nz);
    pg_read(f, psi, steps * npsi);
    fclose(f);
    if (P(_init)(&ws) != 0) return 1;
    for (k = 0; k < steps; ++k) {
        status = P(_solve)(&ws, x, mu, Sigma, u);
        P(_get_info)(&ws, &info);
        if (info.status != status) return 1;
        printf("step %d %d %d %.9g", k, status, info.iterations, info.solve_time_s);
        pg_print(" x", x, NX);
        pg_print(" u", u, NU);
        pg_print(" mu", mu, NE);
        pg_print(" Sigma", Sigma, NE * NE);
        printf("\n");
        if (P(_sensing)(x, u, xe, C, D) != 0) return 1;
        memset(y, 0, sizeof y);
        pg_matvec_add(C, xe, NY, NE, y);
        pg_matvec_add(D, zeta + k * nz, NY, nz, y);
        if (P(_estimate)(&ws, x, u, y, mu, Sigma) != 0) return 1;
        memset(xn, 0, sizeof xn);
        pg_matvec_add(A, x, NX, NX, xn);
        pg_matvec_add(B, u, NX, NU, xn);
        memset(xen, 0, sizeof xen);
        pg_matvec_add(Ae, xe, NE, NE, xen);
        pg_matvec_add(Be, psi + k * npsi, NE, npsi, xen);
        for (i = 0; i < NX; ++i) x[i] = xn[i];
        for (i = 0; i < NE; ++i) xe[i] = xen[i];
    }
    pg_print("final x", x, NX);
    pg_print(" mu", mu, NE);
    pg_print(" Sigma", Sigma, NE * NE);
    printf("\n");
    return 0;
}
