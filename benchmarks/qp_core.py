"""Benchmark of the stage QP core (pacgen_qp.h) against OSQP's generated code, same run.

    python benchmarks/qp_core.py [--horizons 15 30 60] [--repeat 200] [--osqp-repeat 20] [--seed 0]
                                 [--terminal-rows 120] [--osqp-eps 1e-6] [--json]
    python benchmarks/qp_core.py --flops [--shapes mid paper_input] [--horizons 30 60] [--repeat 200]

``--flops``: per shape and N, the floating-point operations of one interior-point iteration and of
its Riccati factorization, counted from the stage dimensions (iteration_flops, factor_flops), the
rate the core achieves on them (iterations x flops / median solve time; the factorization timed
alone at the last iterate), in double and float, and in the same run the rate of a dense
microkernel of the same sizes (the stage's M = H + T'T and its Cholesky at compile-time sizes,
-O3 -march=native -ffast-math: what this machine attains on that work).

For each horizon N one random stage QP of the mid-size shape (tests/c/qpcore.random_qp: 12 stage
states = 6 states + 6 covariance entries, 4 inputs, 10 rows per stage, the terminal polytope's
rows at stage N) is solved, each time cold-started, by

- ``riccati``: pacgen_qp.h (double, -O2), the data in static arrays, every solve from scratch (it
  caches nothing between solves: the matrices of an SQP change every iteration), REPEAT times;
- ``osqp``: OSQP's generated code (``codegen(parameters="matrices")``, double, -O2) of the same QP
  written as one sparse QP, cold-started (warm_starting off), with OSQP's default settings and
  eps_abs = eps_rel = EPS, no polishing (not available in embedded mode). Timed twice: the solve
  alone on the factorization cached at code generation, and ``osqp_update_data_mat`` (the new
  matrices an SQP iteration brings: a KKT refactorization) plus the solve; OSQP_REPEAT times
  (its solves are a hundred times longer).

Times: per solve, the process's CPU time (clock_gettime(CLOCK_PROCESS_CPUTIME_ID)) inside C,
median and p99: CPU time, so that other processes on a shared machine do not inflate one solver's
samples more than the other's. Memory: the core's
workspace (``pg_qp_memsize``) and the QP data it reads (the stage arrays); OSQP's data + bss of
the generated workspace object (matrices, KKT factor, iterates), all in bytes; text of the solver
objects. Also reported: IPM iterations, OSQP iterations, and the largest difference between the
two solutions. Not a test: the numbers depend on the machine (docs/qp_core.md records them).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "c"))
import qpcore  # noqa: E402

CFLAGS = ["-std=c99", "-O2", "-D_POSIX_C_SOURCE=199309L"]

CORE_MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "pacgen_qp.h"
#include "qp_data.h"

static unsigned char mem[QB_MEM];

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    int R = argc > 1 ? atoi(argv[1]) : 100, r, k, i, status = 0;
    int RF = argc > 2 ? atoi(argv[2]) : 0;
    pg_qp_dims d = {QB_N, qb_nx, qb_nu, qb_ng};
    pg_qp_data q = {qb_H, qb_g, qb_AB, qb_b, qb_lb, qb_ub, qb_G, qb_lg, qb_ug, qb_x0, NULL, NULL};
    pg_qp_opts o;
    pg_qp_info info;
    pg_qp_ws *ws = pg_qp_create(&d, mem, sizeof mem);
    if (ws == NULL) return 3;
    pg_qp_default_opts(&o);
    for (r = 0; r < R; ++r) {
        double t0 = now();
        status = pg_qp_solve(ws, &q, &o, &info);
        printf("t %.9f\n", now() - t0);
    }
    /* the Riccati factorization alone, at the last iterate's weights */
    for (r = 0; r < RF; ++r) {
        double t0 = now();
        if (!pgqp_factor(ws, &q, o.reg)) return 4;
        printf("f %.9f\n", now() - t0);
    }
    printf("status %d iter %d memsize %lu obj %.17g\n", status, info.iter, (unsigned long)pg_qp_memsize(&d),
           (double)info.obj);
    for (k = 0; k <= QB_N; ++k) {
        const pg_qp_real *z = pg_qp_z(ws, k);
        for (i = 0; i < qb_nx[k] + qb_nu[k]; ++i) printf("z %.17g\n", (double)z[i]);
    }
    return 0;
}
"""

OSQP_MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "osqp.h"
#include "bq_workspace.h"
#include "osqp_vals.h"

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    int R = argc > 1 ? atoi(argv[1]) : 100, r, i;
    for (r = 0; r < R; ++r) {
        double t0 = now(), t1, t2;
        osqp_update_data_mat(&bq_solver, ov_Px, OSQP_NULL, OV_NP, ov_Ax, OSQP_NULL, OV_NA);
        t1 = now();
        osqp_cold_start(&bq_solver);
        osqp_solve(&bq_solver);
        t2 = now();
        printf("t %.9f %.9f\n", t2 - t1, t2 - t0);
    }
    printf("status %d iter %d obj %.17g\n", (int)bq_solver.info->status_val, (int)bq_solver.info->iter,
           bq_solver.info->obj_val);
    for (i = 0; i < OV_N; ++i) printf("z %.17g\n", bq_solver.solution->x[i]);
    return 0;
}
"""


MICRO_MAIN = r"""
/* The dense microkernel of one stage's factorization at compile-time sizes (N1 stages of an n x n
 * matrix M = H + T'T, T q x n, then its Cholesky factor in place): what this machine attains on the
 * same flops with constant trip counts the compiler unrolls and vectorizes. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static REAL T[N1][QQ][NN], H[NN][NN], M[NN][NN];

static void stage(const REAL (*Tk)[NN]) {
    int i, j, q;
    for (j = 0; j < NN; ++j)
        for (i = j; i < NN; ++i) {
            REAL a = H[j][i];
            for (q = 0; q < QQ; ++q) a += Tk[q][i] * Tk[q][j];
            M[j][i] = a;
        }
    for (j = 0; j < NN; ++j) { /* right-looking Cholesky, column j of the lower triangle (M[j][i], i >= j) */
        REAL d = (REAL)sqrt((double)M[j][j]), inv = (REAL)1 / d;
        M[j][j] = d;
        for (i = j + 1; i < NN; ++i) M[j][i] *= inv;
        for (q = j + 1; q < NN; ++q) {
            REAL a = M[j][q];
            for (i = q; i < NN; ++i) M[q][i] -= M[j][i] * a;
        }
    }
}

int main(int argc, char **argv) {
    int R = argc > 1 ? atoi(argv[1]) : 100, r, k, i, j, q;
    double sink = 0;
    for (k = 0; k < N1; ++k)
        for (q = 0; q < QQ; ++q)
            for (i = 0; i < NN; ++i) T[k][q][i] = (REAL)(0.01 * ((k * 7 + q * 3 + i) % 11));
    for (j = 0; j < NN; ++j)
        for (i = 0; i < NN; ++i) H[j][i] = (REAL)(i == j ? NN + 1.0 : 0.1);
    for (r = 0; r < R; ++r) {
        double t0 = now();
        for (k = 0; k < N1; ++k) {
            stage((const REAL (*)[NN])T[k]);
            sink += M[NN - 1][NN - 1];
        }
        printf("t %.9f\n", now() - t0);
    }
    printf("sink %g\n", sink);
    return 0;
}
"""

# Compiler flags of the microkernel: the attainable rate of this code on this machine (constant sizes,
# reassociation allowed so that the reductions vectorize, the host's vector units).
MICRO_CFLAGS = ["-std=c99", "-O3", "-march=native", "-ffast-math", "-D_POSIX_C_SOURCE=199309L"]


def factor_flops(qp: qpcore.StageQP) -> int:
    """Floating-point operations of pgqp_factor (a multiply-add counts 2): per stage M = H + box
    weights (2 per diagonal side), + G'WG (3 per product term), T = Lxx' [A B] and T'T (2 each), and
    the Cholesky of the [u; x] matrix (stage 0: its input columns)."""
    total = 0
    N = qp.N
    for k in range(N + 1):
        nx, nu, ng = qp.nx[k], qp.nu[k], qp.ng[k]
        n, nx1 = nx + nu, (qp.nx[k + 1] if k < N else 0)
        P = n * (n + 1) // 2
        total += 4 * n + (3 * P * ng + 3 * ng if ng else 0)
        total += 2 * n * (nx1 * (nx1 + 1) // 2) + 2 * P * nx1
        ncols = nu if k == 0 else n
        for i in range(n):
            total += sum(2 * j + 1 for j in range(min(i, ncols))) + (2 * i + 1 if i < ncols else 0)
    return total


def iteration_flops(qp: qpcore.StageQP) -> int:
    """Floating-point operations of one interior-point iteration without the safeguards' repetitions:
    one factorization, the predictor and the corrector (right-hand side J'(W r_p + r_c / s), the
    Riccati back-substitution, J dz and the step to the boundary), the affine complementarity, the
    update and the residuals (H z, [A B] z, [A B]' pi, J'lambda, G z)."""
    total = factor_flops(qp)
    N = qp.N
    for k in range(N + 1):
        nx, nu, ng = qp.nx[k], qp.nu[k], qp.ng[k]
        n, nx1 = nx + nu, (qp.nx[k + 1] if k < N else 0)
        m = 2 * n + 2 * ng
        pmul = 2 * nx1 * (nx1 + 1) + nx1
        rhs = 5 * m + 2 * ng * n + 2 * n
        back = 2 * pmul + 4 * n * nx1 + nx1 + nu * (nu + 1) + 2 * nx * nu + 2 * nu * nx + nu * nu + 2 * nu
        step = 2 * ng * n + 8 * m
        res = 4 * n * nx1 + 3 * nx1 + 2 * n * n + 2 * ng * n * 2 + 6 * m + 4 * n
        total += 2 * (rhs + back + step) + 4 * m + (2 * n + 2 * nx1 + 4 * m) + res
    return total


def micro_shape(qp: qpcore.StageQP) -> tuple:
    """(stages, n, q) of the microkernel: the path stages' n = nx + nu and q = nx_{k+1} (the T'T
    term), for N + 1 stages."""
    return qp.N + 1, qp.nx[1] + qp.nu[1], qp.nx[1]


def micro_flops(stages: int, n: int, q: int) -> int:
    P = n * (n + 1) // 2
    chol = sum(1 + (n - 1 - j) + sum(2 * (n - i) for i in range(j + 1, n)) for j in range(n))
    return stages * (2 * P * q + P + chol)


def bench_micro(qp, d: Path, real: str, repeat: int) -> dict:
    d.mkdir(parents=True, exist_ok=True)
    stages, n, q = micro_shape(qp)
    (d / "micro.c").write_text(MICRO_MAIN)
    exe = d / f"micro_{real}"
    run(["gcc", *MICRO_CFLAGS, f"-DREAL={real}", f"-DN1={stages}", f"-DNN={n}", f"-DQQ={q}", d / "micro.c", "-lm",
         "-o", exe])
    times = np.array([float(line.split()[1]) for line in run([exe, repeat]).splitlines() if line.startswith("t ")])
    flops = micro_flops(stages, n, q)
    return {"flops": flops, "gflops": flops / float(np.median(times)) / 1e9}


def c_array(ctype: str, name: str, values) -> str:
    vals = ", ".join(str(int(v)) if ctype == "int" else repr(float(v)) for v in values) or "0"
    vals = vals.replace("inf", "INFINITY")
    return f"static const {ctype} {name}[] = {{{vals}}};\n"


def core_data(qp: qpcore.StageQP, mem: int) -> str:
    """The QP as static arrays of pg_qp_real (double, or float with PACGEN_FLOAT)."""
    out = ["#include <math.h>\n", f"#define QB_N {qp.N}\n#define QB_MEM {mem + 64}\n",
           c_array("int", "qb_nx", qp.nx), c_array("int", "qb_nu", qp.nu), c_array("int", "qb_ng", qp.ng),
           c_array("pg_qp_real", "qb_x0", qp.x0)]
    for field in ("H", "g", "AB", "b", "lb", "ub", "G", "lg", "ug"):
        arrays = getattr(qp, field)
        for k, a in enumerate(arrays):
            out.append(c_array("pg_qp_real", f"qb_{field}_{k}", np.asarray(a, float).ravel(order="F")))
        out.append(f"static const pg_qp_real *const qb_{field}[] = "
                   f"{{{', '.join(f'qb_{field}_{k}' for k in range(len(arrays)))}}};\n")
    return "".join(out)


def data_bytes(qp: qpcore.StageQP) -> int:
    return 8 * sum(np.asarray(a).size for f in ("H", "g", "AB", "b", "lb", "ub", "G", "lg", "ug")
                   for a in getattr(qp, f))


def run(cmd, **kw) -> str:
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    return proc.stdout


def size_of(objs) -> dict:
    out = run(["size", *objs]).splitlines()[1:]
    tot = np.sum([[int(v) for v in line.split()[:3]] for line in out], axis=0)
    return {"text": int(tot[0]), "data": int(tot[1]), "bss": int(tot[2])}


def bench_core(qp, d: Path, repeat: int, real: str = "double", factor_repeat: int = 0) -> dict:
    d.mkdir()
    lib = qpcore.load(d, "double")
    mem = lib.memsize(qp.nx, qp.nu, qp.ng)
    (d / "qp_data.h").write_text(core_data(qp, mem))
    (d / "main.c").write_text(CORE_MAIN)
    obj = d / "core.o"
    fl = ["-DPACGEN_FLOAT"] if real == "float" else []
    run(["gcc", *CFLAGS, *fl, "-c", f"-I{qpcore.RUNTIME}", f"-I{d}", d / "main.c", "-o", obj])
    run(["gcc", obj, "-lm", "-o", d / "core"])
    # text of the solver alone: the one translation unit of tests/c/qp_target.c
    tobj = d / "qp_target.o"
    run(["gcc", *CFLAGS, "-c", f"-I{qpcore.RUNTIME}", qpcore.HERE / "qp_target.c", "-o", tobj])
    lines = run([d / "core", repeat, factor_repeat]).splitlines()
    times = np.array([float(line.split()[1]) for line in lines if line.startswith("t ")])
    ftimes = np.array([float(line.split()[1]) for line in lines if line.startswith("f ")])
    status = next(line for line in lines if line.startswith("status")).split()
    z = np.array([float(line.split()[1]) for line in lines if line.startswith("z ")])
    it = int(status[3])
    out = {"times": times, "status": int(status[1]), "iter": it, "workspace": int(status[5]),
           "obj": float(status[7]), "z": z, "data": data_bytes(qp), "text": size_of([tobj])["text"],
           "iteration_flops": iteration_flops(qp), "factor_flops": factor_flops(qp)}
    out["gflops"] = out["iteration_flops"] * max(it, 1) / float(np.median(times)) / 1e9
    if len(ftimes):
        out["factor_gflops"] = out["factor_flops"] / float(np.median(ftimes)) / 1e9
    return out


def bench_osqp(qp, d: Path, repeat: int, eps: float) -> dict:
    import osqp

    P, q, A, lo, hi = qpcore.sparse(qp)
    Pu = sp.triu(P, format="csc")
    Pu.sort_indices()
    A = sp.csc_matrix(A)
    A.sort_indices()
    solver = osqp.OSQP()
    solver.setup(P=Pu, q=q, A=A, l=lo, u=hi, eps_abs=eps, eps_rel=eps, max_iter=100000, polishing=False,
                 warm_starting=False, verbose=False)
    tgt = d / "osqp"
    solver.codegen(str(tgt), parameters="matrices", prefix="bq_", force_rewrite=True, extension_name=None)
    (tgt / "osqp_vals.h").write_text(f"#define OV_NP {Pu.nnz}\n#define OV_NA {A.nnz}\n#define OV_N {P.shape[0]}\n"
                                     + c_array("OSQPFloat", "ov_Px", Pu.data) + c_array("OSQPFloat", "ov_Ax", A.data))
    (tgt / "main.c").write_text(OSQP_MAIN)
    inc = [f"-I{tgt}", f"-I{tgt / 'inc' / 'public'}", f"-I{tgt / 'inc' / 'private'}"]
    objs = []
    for src in sorted((tgt / "src").glob("*.c")) + [tgt / "bq_workspace.c", tgt / "main.c"]:
        o = tgt / (src.stem + ".o")
        run(["gcc", *CFLAGS, "-w", *inc, "-c", src, "-o", o])
        objs.append(o)
    run(["gcc", *objs, "-lm", "-o", tgt / "osqp_bench"])
    lines = run([tgt / "osqp_bench", repeat]).splitlines()
    t = np.array([[float(v) for v in line.split()[1:]] for line in lines if line.startswith("t ")])
    status = next(line for line in lines if line.startswith("status")).split()
    z = np.array([float(line.split()[1]) for line in lines if line.startswith("z ")])
    ws = size_of([tgt / "bq_workspace.o"])
    lib = size_of([o for o in objs if o.stem not in ("bq_workspace", "main")])
    return {"solve": t[:, 0], "update_solve": t[:, 1], "status": int(status[1]), "iter": int(status[3]),
            "obj": float(status[5]), "z": z, "static": ws["data"] + ws["bss"] + lib["data"] + lib["bss"],
            "text": lib["text"] + ws["text"]}


def stats(t) -> str:
    return f"{np.median(t) * 1e3:.3f} / {np.percentile(t, 99) * 1e3:.3f}"


# The shapes of the flops table: (name, nx, nu, rows per stage, terminal rows): the mid-size one of
# the hidden problem and quadrotor (12 stage states, 4 inputs) and paper_input's stage QP.
SHAPES = {"mid": (12, 4, 10, 120), "paper_input": (5, 2, 2, 23)}


def flops_table(a) -> int:
    """Per shape and N: the flops of one iteration and of the factorization (counted from the stage
    dimensions), the rates the core achieves (double and float) and the dense microkernel's of the
    same sizes, in the same run."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="pacgen-qpflops-") as tmp:
        for shape in a.shapes:
            nx, nu, ng, ng_N = SHAPES[shape]
            for N in a.horizons:
                qp = qpcore.random_qp(np.random.default_rng(a.seed), N=N, nx=nx, nu=nu, ng=ng, ng_N=ng_N)
                row = {"shape": shape, "N": N}
                for real in ("double", "float"):
                    d = Path(tmp) / f"{shape}_N{N}_{real}"
                    core = bench_core(qp, d, a.repeat, real, a.repeat)
                    micro = bench_micro(qp, d, real, a.repeat)
                    row[real] = {"iter": core["iter"], "status": core["status"], "iteration_flops": core["iteration_flops"],
                                 "factor_flops": core["factor_flops"], "gflops": core["gflops"],
                                 "factor_gflops": core["factor_gflops"], "micro_gflops": micro["gflops"],
                                 "median_ms": float(np.median(core["times"])) * 1e3}
                print(f"{shape} N={N}: done", file=sys.stderr, flush=True)
                rows.append(row)
    if a.json:
        print(json.dumps(rows))
        return 0
    print("| shape | N | flops / iteration | of it factorization | iterations | precision | solve ms | "
          "core GFLOP/s (iteration) | factorization GFLOP/s | microkernel GFLOP/s | factorization / microkernel |")
    print("|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    for r in rows:
        for real in ("double", "float"):
            c = r[real]
            print(f"| {r['shape']} | {r['N']} | {c['iteration_flops']:,} | {c['factor_flops']:,} | {c['iter']} | {real} | "
                  f"{c['median_ms']:.3f} | {c['gflops']:.2f} | {c['factor_gflops']:.2f} | {c['micro_gflops']:.2f} | "
                  f"{c['factor_gflops'] / c['micro_gflops']:.0%} |")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[15, 30, 60])
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--terminal-rows", type=int, default=120)
    ap.add_argument("--osqp-repeat", type=int, default=20)
    ap.add_argument("--osqp-eps", type=float, default=1e-6)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--flops", action="store_true",
                    help="the flops table instead: core and dense microkernel rates, double and float, no OSQP")
    ap.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    a = ap.parse_args(argv)
    if a.flops:
        return flops_table(a)
    rows = []
    with tempfile.TemporaryDirectory(prefix="pacgen-qpbench-") as tmp:
        for N in a.horizons:
            qp = qpcore.random_qp(np.random.default_rng(a.seed), N=N, nx=12, nu=4, ng=10, ng_N=a.terminal_rows)
            d = Path(tmp) / f"N{N}"
            d.mkdir()
            core = bench_core(qp, d / "core", a.repeat)
            osq = bench_osqp(qp, d, a.osqp_repeat, a.osqp_eps)
            rows.append({"N": N, "core": core, "osqp": osq,
                         "dz": float(np.abs(core["z"] - osq["z"]).max()),
                         "dobj": abs(core["obj"] - osq["obj"]) / (1 + abs(core["obj"]))})
    if a.json:
        print(json.dumps([{"N": r["N"], "dz": r["dz"], "dobj": r["dobj"],
                           **{f"core_{k}": (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r["core"].items() if k != "z"},
                           **{f"osqp_{k}": (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r["osqp"].items() if k != "z"}}
                          for r in rows]))
        return 0
    print("| N | riccati IPM: median / p99 ms | iterations | OSQP solve: median / p99 ms | OSQP update + solve | "
          "OSQP iterations | riccati workspace + QP data (bytes) | OSQP data + bss (bytes) | text riccati / OSQP | "
          "max abs dz | rel. d obj |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        c, o = r["core"], r["osqp"]
        print(f"| {r['N']} | {stats(c['times'])} | {c['iter']} | {stats(o['solve'])} | {stats(o['update_solve'])} | "
              f"{o['iter']} | {c['workspace']:,} + {c['data']:,} | {o['static']:,} | {c['text']:,} / {o['text']:,} | "
              f"{r['dz']:.1e} | {r['dobj']:.1e} |")
    print(f"(statuses: riccati {[r['core']['status'] for r in rows]}, OSQP {[r['osqp']['status'] for r in rows]}; "
          f"riccati workspace ratio N={rows[-1]['N']} / N={rows[-2]['N'] if len(rows) > 1 else rows[0]['N']}: "
          f"{rows[-1]['core']['workspace'] / rows[max(len(rows) - 2, 0)]['core']['workspace']:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
