/*
 * Two (or three) generated controllers in one program: their headers, their static libraries.
 *     gcc -DPREFIX_A=paper_input_nlp -DHEADER_A='"paper_input_nlp.h"'
 *         -DPREFIX_B=paper_state_nlp -DHEADER_B='"paper_state_nlp.h"' ... liba.a libb.a
 * and optionally -DPREFIX_C=... -DHEADER_C=... libc.a; the controllers may be of different backends.
 * Input file (argv[1]): calls, then per controller (A, B[, C]): x0[NX] mu0[NE] Sigma0[NE*NE] dx[NX].
 * The calls are interleaved A, B[, C], A, ...; call j solves at x0 + j dx. Output: "workspaces"
 * with each P_workspace_size, lines "A j status u...", "B j status u..." (and "C ..."), compared by
 * the test with each library loaded alone, and after all calls, per controller, P_init again and a
 * solve at x0: "again A status u...", which must equal call 0.
 */
#include HEADER_A
#include HEADER_B
#ifdef PREFIX_C
#include HEADER_C
#endif
#include "pg_test.h"

/* One controller T with the symbol prefix PFX: its workspace, inputs and the three steps of main. */
#define CONTROLLER(T, PFX)                                                                        \
    static struct {                                                                               \
        PG(PFX, _workspace) ws;                                                                   \
        double x0[PG(PFX, _NX)], mu[PG(PFX, _NE)], S[PG(PFX, _NE) * PG(PFX, _NE)], dx[PG(PFX, _NX)]; \
    } c_##T;                                                                                      \
    static void read_##T(FILE *f) {                                                               \
        pg_read(f, c_##T.x0, PG(PFX, _NX));                                                       \
        pg_read(f, c_##T.mu, PG(PFX, _NE));                                                       \
        pg_read(f, c_##T.S, PG(PFX, _NE) * PG(PFX, _NE));                                         \
        pg_read(f, c_##T.dx, PG(PFX, _NX));                                                       \
    }                                                                                             \
    static int init_##T(void) {                                                                   \
        printf(" %lu", PG(PFX, _workspace_size)());                                               \
        return PG(PFX, _init)(&c_##T.ws);                                                         \
    }                                                                                             \
    static void solve_##T(const char *label, int j) {                                             \
        double x[PG(PFX, _NX)], u[PG(PFX, _NU)];                                                  \
        int i, s;                                                                                 \
        for (i = 0; i < PG(PFX, _NX); ++i) x[i] = c_##T.x0[i] + j * c_##T.dx[i];                  \
        s = PG(PFX, _solve)(&c_##T.ws, x, c_##T.mu, c_##T.S, u);                                  \
        printf("%s%d %d", label, j, s);                                                           \
        pg_print("", u, PG(PFX, _NU));                                                            \
        printf("  # %s\n", PG(PFX, _status_message)(s));                                          \
    }                                                                                             \
    static void again_##T(void) {                                                                 \
        if (PG(PFX, _init)(&c_##T.ws) != 0) exit(1);                                              \
        solve_##T("again " #T " ", 0);                                                            \
    }

CONTROLLER(A, PREFIX_A)
CONTROLLER(B, PREFIX_B)
#ifdef PREFIX_C
CONTROLLER(C, PREFIX_C)
#endif

int main(int argc, char **argv) {
    int calls, j;
    FILE *f;
    if (argc < 2 || !(f = fopen(argv[1], "r"))) return 2;
    calls = pg_read_int(f);
    read_A(f);
    read_B(f);
#ifdef PREFIX_C
    read_C(f);
#endif
    fclose(f);
    printf("workspaces");
    if (init_A() != 0 || init_B() != 0) return 1;
#ifdef PREFIX_C
    if (init_C() != 0) return 1;
#endif
    printf("\n");
    for (j = 0; j < calls; ++j) {
        solve_A("A ", j);
        solve_B("B ", j);
#ifdef PREFIX_C
        solve_C("C ", j);
#endif
    }
    again_A();
    again_B();
#ifdef PREFIX_C
    again_C();
#endif
    return 0;
}
