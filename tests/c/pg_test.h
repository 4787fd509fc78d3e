/*
 * Shared helpers of the C test programs that use a generated controller through its public
 * header only. The prefix is chosen at compile time:
 *     gcc -DPREFIX=paper_input_nlp -DHEADER='"paper_input_nlp.h"' ...
 * P(_solve) is then paper_input_nlp_solve, P(_NX) is paper_input_nlp_NX, and so on.
 */
#ifndef PG_TEST_H
#define PG_TEST_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#define PG_CAT_(a, b) a##b
#define PG_CAT(a, b) PG_CAT_(a, b)
#define PG(prefix, name) PG_CAT(prefix, name)

#define PG_MAX 64 /* upper bound for nzeta, npsi in the test programs' own arrays */

/* Read n doubles (C99 strtod syntax, so "nan", "inf" work) from f; exits 3 on a short file. */
static inline void pg_read(FILE *f, double *v, int n) {
    int i;
    for (i = 0; i < n; ++i) {
        if (fscanf(f, "%lf", &v[i]) != 1) {
            fprintf(stderr, "short input file (value %d of %d)\n", i, n);
            exit(3);
        }
    }
}

static inline int pg_read_int(FILE *f) {
    int v;
    if (fscanf(f, "%d", &v) != 1) {
        fprintf(stderr, "short input file (integer)\n");
        exit(3);
    }
    return v;
}

static inline void pg_print(const char *label, const double *v, int n) {
    int i;
    printf("%s", label);
    for (i = 0; i < n; ++i) printf(" %.17g", v[i]);
}

/* y = M v for a row-major m x n matrix M, added to y. */
static inline void pg_matvec_add(const double *M, const double *v, int m, int n, double *y) {
    int i, j;
    for (i = 0; i < m; ++i) {
        for (j = 0; j < n; ++j) y[i] += M[i * n + j] * v[j];
    }
}

#endif
