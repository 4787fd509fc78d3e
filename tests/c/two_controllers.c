/*
 * Two generated controllers in one program: both headers, both static libraries.
 *     gcc -DPREFIX_A=paper_input_nlp -DHEADER_A='"paper_input_nlp.h"'
 *         -DPREFIX_B=paper_state_nlp -DHEADER_B='"paper_state_nlp.h"' ... liba.a libb.a
 * Input file (argv[1]): calls, then for A and for B: x0[NX] mu0[NE] Sigma0[NE*NE] dx[NX].
 * The calls are interleaved A, B, A, B, ...; call j solves at x0 + j dx. Output lines
 * "A j status u..." and "B j status u...", compared by the test with each library loaded alone.
 */
#include HEADER_A
#include HEADER_B
#include "pg_test.h"

#define A_(name) PG(PREFIX_A, name)
#define B_(name) PG(PREFIX_B, name)

static A_(_workspace) wa;
static B_(_workspace) wb;

int main(int argc, char **argv) {
    double xa[A_(_NX)], mua[A_(_NE)], Sa[A_(_NE) * A_(_NE)], dxa[A_(_NX)], ua[A_(_NU)], x[A_(_NX)];
    double xb[B_(_NX)], mub[B_(_NE)], Sb[B_(_NE) * B_(_NE)], dxb[B_(_NX)], ub[B_(_NU)], y[B_(_NX)];
    int calls, j, i, s;
    FILE *f;
    if (argc < 2 || !(f = fopen(argv[1], "r"))) return 2;
    calls = pg_read_int(f);
    pg_read(f, xa, A_(_NX));
    pg_read(f, mua, A_(_NE));
    pg_read(f, Sa, A_(_NE) * A_(_NE));
    pg_read(f, dxa, A_(_NX));
    pg_read(f, xb, B_(_NX));
    pg_read(f, mub, B_(_NE));
    pg_read(f, Sb, B_(_NE) * B_(_NE));
    pg_read(f, dxb, B_(_NX));
    fclose(f);
    if (A_(_init)(&wa) != 0 || B_(_init)(&wb) != 0) return 1;
    printf("workspaces %lu %lu\n", A_(_workspace_size)(), B_(_workspace_size)());
    for (j = 0; j < calls; ++j) {
        for (i = 0; i < A_(_NX); ++i) x[i] = xa[i] + j * dxa[i];
        s = A_(_solve)(&wa, x, mua, Sa, ua);
        printf("A %d %d", j, s);
        pg_print("", ua, A_(_NU));
        printf("  # %s\n", A_(_status_message)(s));
        for (i = 0; i < B_(_NX); ++i) y[i] = xb[i] + j * dxb[i];
        s = B_(_solve)(&wb, y, mub, Sb, ub);
        printf("B %d %d", j, s);
        pg_print("", ub, B_(_NU));
        printf("  # %s\n", B_(_status_message)(s));
    }
    return 0;
}
