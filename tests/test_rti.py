"""The rti backend (issue 5): `pacgen build/validate --backend rti`, pacgen.load, and the C API checks
of the nlp backend run for this backend too (no heap allocation in P_solve, bad inputs under
AddressSanitizer, two controllers in one program).

Every build goes to pytest's tmp_path; the C test programs are written there from the strings below.
Timing is not tested here (benchmarks/rti_bench.py measures it).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from pacgen import cli, codegen, codegen_rti, runtime, spec
from pacgen.errors import SolverError
from pacgen.simulate import simulate

EXAMPLES = ("paper_input", "paper_state", "paper_kalman")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-D_POSIX_C_SOURCE=199309L"]
SANITIZE = ["-g", "-O1", "-fno-omit-frame-pointer", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not on PATH")

_builds: dict = {}


def rti_build(tmp_path_factory, name: str) -> Path:
    """`pacgen build NAME --backend rti` (CLI, no quick validation), once per session."""
    if name not in _builds:
        out = tmp_path_factory.mktemp(f"rti_{name}")
        assert cli.main(["build", name, "--backend", "rti", "--out", str(out), "--no-validate"]) == 0
        _builds[name] = out / f"{name}_rti"
    return _builds[name]


def gcc(out: Path, args) -> Path:
    cmd = ["gcc", *[str(a) for a in args], "-lm", "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, " ".join(cmd) + "\n" + proc.stderr
    return out


def run(exe: Path, env=None) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([str(exe)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})})


# ----------------------------------------------------------------------------- build and validate

@pytest.mark.parametrize("name", EXAMPLES)
def test_build_and_validate(tmp_path_factory, tmp_path, monkeypatch, capsys, name):
    d = rti_build(tmp_path_factory, name)
    prefix = f"{name}_rti"
    for f in (f"{prefix}.h", f"{prefix}.c", f"{prefix}_casadi.c", "Makefile", "CMakeLists.txt", "main.c",
              "problem.json", "pacgen_rt.h", f"lib{prefix}.a", f"lib{prefix}.so",
              f"osqp/{prefix}_osqp_workspace.c", "osqp/src/osqp_api.c"):
        assert (d / f).is_file(), f
    meta = json.loads((d / "problem.json").read_text())
    assert meta["backend"] == "rti" and meta["rti"]["iterations"] == 1
    header = (d / f"{prefix}.h").read_text()
    assert f"#define {prefix}_RTI_ITERATIONS 1" in header and "OSQP" in header
    capsys.readouterr()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))   # validate's own build: inside tmp_path
    code = cli.main(["validate", name, "--backend", "rti", "--json"])
    rep = json.loads(capsys.readouterr().out)["backends"][0]
    assert code == 0 and rep["passed"], rep
    assert rep["chance_constraints_satisfied"] and rep["violations"] <= rep["violations_reference"]
    assert rep["final_state_error"] <= 1e-3 and rep["final_sigma_error"] <= 1e-3
    assert rep["cost_increase"] <= 0.05
    assert all(int(k) >= 0 for k in rep["statuses"])


def test_validate_twenty_iterations_matches_ipopt(tmp_path, monkeypatch, capsys):
    """--rti-iterations 20: the per-step input agrees with IPOPT to 1e-3 (checked by validate)."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    code = cli.main(["validate", "paper_input", "--backend", "rti", "--rti-iterations", "20", "--json",
                     "--steps", "15"])
    rep = json.loads(capsys.readouterr().out)["backends"][0]
    assert code == 0 and rep["passed"] and rep["du_checked"] and rep["rti_iterations"] == 20, rep
    assert rep["max_abs_du"] <= 1e-3


def test_generated_sources_deterministic(tmp_path):
    p = spec.load("paper_input")
    with codegen_rti.options(iterations=3):
        a = codegen.build(p, "rti", tmp_path / "a", compile=False)
        b = codegen.build(p, "rti", tmp_path / "b", compile=False)
    assert a.files == b.files
    for f in a.files:
        assert (a.directory / f).read_bytes() == (b.directory / f).read_bytes(), f
    text = (a.directory / "paper_input_rti.h").read_text()
    assert "#define paper_input_rti_RTI_ITERATIONS 3" in text
    ws = (a.directory / "osqp" / "paper_input_rti_osqp_workspace.c").read_text()
    assert "timestamp removed" in ws
    never = re.compile(r"(?<![A-Za-z_])(inf|INFINITY|nan|NAN)(?![A-Za-z_0-9])")
    assert not never.search(ws)                                      # OSQP data: +-1e30, never inf
    glue = (a.directory / "paper_input_rti.c").read_text()
    assert "INFINITY" not in glue


def test_qp_never_sees_infinity():
    """Infinite NLP bounds reach OSQP as +-1e30 (its infinity), never as inf."""
    p = spec.load("paper_input")
    from pacgen.design import terminal
    from pacgen.ocp import OCP

    ocp = OCP(p, terminal(p))
    qp = codegen_rti.RtiQP(ocp, "t", 0.3, 0.0)
    assert np.all(np.isfinite(qp.lb_bounds)) and np.all(np.isfinite(qp.ub_bounds))
    prm = ocp.pack_params(p.x0, p.mu0, p.Sigma0, p.r_x, p.r_u, ocp.model.sigma_ref(p.r_x, p.r_u, p.mu0))
    _, lg, ug, q = (np.asarray(v).ravel() for v in qp.qpdata(np.zeros(qp.nz), prm))
    assert np.all(np.isfinite(lg)) and np.all(np.isfinite(ug)) and np.max(np.abs(np.r_[lg, ug])) <= 1e30
    # the linearized constraints at a point equal the NLP constraints there (pattern with explicit zeros)
    z = np.r_[ocp.forward_guess(prm), np.zeros(qp.nsl)]
    A = qp.A_matrix(z, prm)
    assert A.nnz == qp.nnzA
    g = np.asarray(qp.g_fun(z, prm)).ravel()
    _, lg, ug, _ = (np.asarray(v).ravel() for v in qp.qpdata(z, prm))
    Az = (A @ z)[:qp.ng]
    fin = np.isfinite(ocp.ubg)
    assert np.allclose((ug - Az)[fin], (ocp.ubg - g)[fin], atol=1e-9)
    # the "boundary" tangent (option) is never less conservative than the plain linearization at z_bar:
    # at z_bar its rows of (9)/(8h) are >= g (the tangent of the concave sqrt over-estimates it)
    qb = codegen_rti.RtiQP(ocp, "t", 0.3, 0.0, tangent="boundary")
    _, lb_, ub_, _ = (np.asarray(v).ravel() for v in qb.qpdata(z, prm))
    Azb = (qb.A_matrix(z, prm) @ z)[:qb.ng]
    assert np.all((ub_ - Azb)[fin] <= (ocp.ubg - g)[fin] + 1e-12)


# ----------------------------------------------------------------------------- pacgen.load

def test_load_runs_closed_loop(tmp_path_factory):
    d = rti_build(tmp_path_factory, "paper_input")
    p = spec.load("paper_input")
    c = runtime.load(d)
    assert c.backend == "rti"
    tr = simulate(p, c, steps=p.steps)
    assert np.all(tr.status >= 0)
    assert np.all(tr.u >= p.u_min - 1e-12) and np.all(tr.u <= p.u_max + 1e-12)
    assert np.max(np.abs(tr.x[-1] - p.r_x)) < 1e-2         # reaches the reference
    assert tr.iterations[0] == 30 and np.all(tr.iterations[1:] == 1)  # start-up, then one QP per step
    assert np.all(tr.solve_time_s > 0)
    assert tr.violations == 0
    c.reset()
    assert c.solve(p.x0, p.mu0, p.Sigma0).iterations == 30    # P_set_reference forgets the plan


# ----------------------------------------------------------------------------- C programs

ALLOC_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include HEADER
#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define P(name) CAT(PREFIX, name)

static long n_alloc = 0;
static int counting = 0;
void *__real_malloc(size_t n);
void *__real_calloc(size_t n, size_t m);
void *__real_realloc(void *q, size_t n);
void *__wrap_malloc(size_t n) { if (counting) ++n_alloc; return __real_malloc(n); }
void *__wrap_calloc(size_t n, size_t m) { if (counting) ++n_alloc; return __real_calloc(n, m); }
void *__wrap_realloc(void *q, size_t n) { if (counting) ++n_alloc; return __real_realloc(q, n); }

int main(void) {
    static P(_workspace) ws;
    double x[P(_NX)] = {0}, mu[P(_NE)], Sigma[P(_NE) * P(_NE)], u[P(_NU)], y[P(_NYE)];
    double C[P(_NYE) * P(_NE)], D[P(_NYE) * 64], xe[P(_NE)], t[5];
    int k, i, j, st, bad = 0;
    if (P(_init)(&ws) != 0) return 2;
    for (i = 0; i < P(_NE); ++i) {
        mu[i] = 3.0 + 0.5 * i; xe[i] = 3.0 + 0.4 * i;
        for (j = 0; j < P(_NE); ++j) Sigma[i * P(_NE) + j] = (i == j) ? 4.0 : 0.0;
    }
    counting = 1;
    for (k = 0; k < 40; ++k) {
        st = P(_solve)(&ws, x, mu, Sigma, u);
        if (st < 0) bad++;
        P(_rti_timing)(&ws, t);
        P(_sensing)(x, u, xe, C, D);
        for (i = 0; i < P(_NYE); ++i) {   /* noise-free measurement of the true environment */
            y[i] = 0.0;
            for (j = 0; j < P(_NE); ++j) y[i] += C[i * P(_NE) + j] * xe[j];
        }
        if (P(_estimate)(&ws, x, u, y, mu, Sigma) != 0) return 3;
        /* double integrator (11a) of the built-in examples: x1 += x2 + u1/2, x2 += u1 */
        x[0] += x[1] + 0.5 * u[0];
        x[1] += u[0];
        printf("step %d %d %.17g %.17g %.17g\n", k, st, u[0], x[0], t[3]);
    }
    counting = 0;
    printf("allocations %ld bad %d\n", n_alloc, bad);
    return 0;
}
"""

ROBUST_C = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include HEADER
#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define P(name) CAT(PREFIX, name)
#define NX P(_NX)
#define NU P(_NU)
#define NE P(_NE)

static const double u_min[2] = {-5.0, 0.0}, u_max[2] = {5.0, 1.0};
static int failures = 0;

/* u is surrounded by canaries: a write outside u[0..NU-1] is reported (ASan catches it too). */
static void check(const char *what, P(_workspace) *ws, const double *x, const double *mu, const double *S,
                  int expect_lo, int expect_hi, int expect_detail) {
    double buf[NU + 2];
    double *u = buf + 1;
    int i, st;
    P(_info) info;
    buf[0] = buf[NU + 1] = 12345.0;
    for (i = 0; i < NU; ++i) u[i] = NAN;
    st = P(_solve)(ws, x, mu, S, u);
    for (i = 0; i < NU; ++i) {
        if (!isfinite(u[i]) || u[i] < u_min[i] - 1e-12 || u[i] > u_max[i] + 1e-12) {
            printf("FAIL %s: u[%d] = %g\n", what, i, u[i]);
            failures++;
        }
    }
    if (buf[0] != 12345.0 || buf[NU + 1] != 12345.0) { printf("FAIL %s: wrote outside u\n", what); failures++; }
    if (st < expect_lo || st > expect_hi) { printf("FAIL %s: status %d not in [%d, %d]\n", what, st, expect_lo, expect_hi); failures++; }
    P(_get_info)(ws, &info);
    if (info.status != st || (expect_detail >= 0 && info.detail != expect_detail) ||
        !strcmp(P(_detail_message)(info.detail), "unknown detail")) {
        printf("FAIL %s: detail %d (expected %d)\n", what, info.detail, expect_detail);
        failures++;
    }
    printf("case %s status %d: %s; detail %d: %s\n", what, st, P(_status_message)(st), info.detail,
           P(_detail_message)(info.detail));
}

int main(void) {
    static P(_workspace) ws;
    double x[NX] = {0.0, 0.0}, mu[NE] = {3.2, 4.0}, S[NE * NE] = {4.0, 0.0, 0.0, 4.0};
    double bad_x[NX] = {NAN, 0.0}, inf_mu[NE] = {INFINITY, 4.0};
    double nonsym[NE * NE] = {4.0, 1.0, 0.0, 4.0}, indef[NE * NE] = {1.0, 0.0, 0.0, -1.0};
    double far[NX] = {9.9, 9.9}, u[NU];
    if (P(_solve)(NULL, x, mu, S, u) != -1) { printf("FAIL NULL ws\n"); failures++; }
    if (P(_init)(NULL) != -1) { printf("FAIL init NULL\n"); failures++; }
    P(_init)(&ws);
    /* no plan yet: the terminal controller, codes -11..-15 */
    check("nan_x_cold", &ws, bad_x, mu, S, -12, -12, P(_DETAIL_INVALID_INPUT));
    check("null_sigma_cold", &ws, x, mu, NULL, -11, -11, P(_DETAIL_INVALID_INPUT));
    check("ok", &ws, x, mu, S, 0, 1, -1);
    /* with a plan: the shifted plan, codes -1..-5 */
    check("nan_x", &ws, bad_x, mu, S, -2, -2, P(_DETAIL_INVALID_INPUT));
    check("inf_mu", &ws, x, inf_mu, S, -2, -2, P(_DETAIL_INVALID_INPUT));
    check("nonsym", &ws, x, mu, nonsym, -3, -3, P(_DETAIL_INVALID_INPUT));
    check("indef", &ws, x, mu, indef, -4, -4, P(_DETAIL_INVALID_INPUT));
    check("ok_again", &ws, x, mu, S, 0, 1, -1);
    /* a state that cannot be kept inside X: a usable or a fallback result, never a crash */
    check("infeasible_state", &ws, far, mu, S, -15, 1, -1);
    check("recover", &ws, x, mu, S, -15, 1, -1);
    printf("failures %d\n", failures);
    return failures != 0;
}
"""

TWO_C = r"""
#include <stdio.h>
#include "paper_input_nlp.h"
#include "paper_input_rti.h"
#include "paper_kalman_rti.h"

int main(void) {
    static paper_input_nlp_workspace a;
    static paper_input_rti_workspace b;
    static paper_kalman_rti_workspace c;
    double x[2] = {0.0, 0.0}, mu[2] = {3.2, 4.0}, S[4] = {4.0, 0.0, 0.0, 4.0};
    double ua[2], ub[2], uc[2], ub2[2];
    int sa, sb, sc, k;
    paper_input_nlp_init(&a);
    paper_input_rti_init(&b);
    paper_kalman_rti_init(&c);
    for (k = 0; k < 3; ++k) {
        sa = paper_input_nlp_solve(&a, x, mu, S, ua);
        sb = paper_input_rti_solve(&b, x, mu, S, ub);
        sc = paper_kalman_rti_solve(&c, x, mu, S, uc);
        printf("%d %d %d %.17g %.17g %.17g %.17g %.17g %.17g\n", sa, sb, sc, ua[0], ua[1], ub[0], ub[1], uc[0], uc[1]);
    }
    /* the same rti library again after the other controllers ran: the same input */
    paper_input_rti_init(&b);
    paper_input_rti_solve(&b, x, mu, S, ub2);
    printf("again %.17g %.17g\n", ub2[0], ub2[1]);
    return 0;
}
"""


def _program(tmp: Path, name: str, text: str, d: Path, prefix: str, flags=(), libs=None, sources=None) -> Path:
    src = tmp / f"{name}.c"
    src.write_text(text)
    inc = tmp / f"include_{prefix}"     # the public header alone on the include path
    inc.mkdir(exist_ok=True)
    shutil.copyfile(d / f"{prefix}.h", inc / f"{prefix}.h")
    libs = [d / f"lib{prefix}.a"] if libs is None else libs
    return gcc(tmp / name, [*CFLAGS, *flags, f"-DPREFIX={prefix}", f'-DHEADER="{prefix}.h"', f"-I{inc}", src,
                            *(sources or []), *libs])


def test_c_closed_loop_no_heap_allocation(tmp_path_factory, tmp_path):
    d = rti_build(tmp_path_factory, "paper_input")
    exe = _program(tmp_path, "alloc", ALLOC_C, d, "paper_input_rti",
                   flags=["-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc"])
    proc = run(exe)
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.splitlines()[-1].split()
    assert last[:2] == ["allocations", "0"] and last[3] == "0", proc.stdout
    steps = [line.split() for line in proc.stdout.splitlines() if line.startswith("step ")]
    assert len(steps) == 40
    assert abs(float(steps[-1][4]) - 2.0) < 1e-2          # x1 reaches r^x = 2
    assert all(float(s[5]) > 0 for s in steps)            # OSQP time of P_rti_timing


def _sanitized_sources(tmp: Path, d: Path, prefix: str) -> list:
    """All of the controller's sources compiled with AddressSanitizer + UBSan (glue with -Werror)."""
    objs, procs = [], []
    inc = ["-I", str(d), "-I", str(d / "osqp"), "-I", str(d / "osqp/inc/public"), "-I", str(d / "osqp/inc/private")]
    srcs = [d / f"{prefix}.c", d / f"{prefix}_casadi.c", *sorted((d / "osqp").rglob("*.c"))]
    for i, s in enumerate(srcs):
        o = tmp / f"san_{i}.o"
        flags = CFLAGS if i == 0 else ["-std=c99", *codegen_rti.OSQP_SILENCE]
        procs.append((s, subprocess.Popen(["gcc", *flags, *SANITIZE, *inc, "-c", str(s), "-o", str(o)],
                                          stderr=subprocess.PIPE, text=True)))
        objs.append(o)
    for s, pr in procs:
        _, err = pr.communicate()
        assert pr.returncode == 0, f"{s}: {err}"
    return objs


def test_bad_inputs_under_sanitizer(tmp_path_factory, tmp_path):
    d = rti_build(tmp_path_factory, "paper_input")
    objs = _sanitized_sources(tmp_path, d, "paper_input_rti")
    exe = _program(tmp_path, "robust", ROBUST_C, d, "paper_input_rti", flags=SANITIZE, libs=objs)
    proc = run(exe, env={"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1", "UBSAN_OPTIONS": "halt_on_error=1"})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "failures 0" in proc.stdout and "ERROR: AddressSanitizer" not in proc.stderr


def test_two_backends_and_two_rti_controllers_in_one_program(tmp_path_factory, tmp_path):
    rti_a = rti_build(tmp_path_factory, "paper_input")
    rti_b = rti_build(tmp_path_factory, "paper_kalman")
    nlp = codegen.build(spec.load("paper_input"), "nlp", tmp_path_factory.mktemp("nlp"))
    inc = tmp_path / "include"
    inc.mkdir()
    for dd, pf in ((nlp.directory, "paper_input_nlp"), (rti_a, "paper_input_rti"), (rti_b, "paper_kalman_rti")):
        shutil.copyfile(dd / f"{pf}.h", inc / f"{pf}.h")
    src = tmp_path / "two.c"
    src.write_text(TWO_C)
    exe = gcc(tmp_path / "two", [*CFLAGS, f"-I{inc}", src, nlp.directory / "libpaper_input_nlp.a",
                                 rti_a / "libpaper_input_rti.a", rti_b / "libpaper_kalman_rti.a"])
    proc = run(exe)
    assert proc.returncode == 0, proc.stderr
    rows = [line.split() for line in proc.stdout.splitlines()]
    first = rows[0]
    assert first[:3] == ["0", "0", "0"], proc.stdout
    ua, ub = np.array(first[3:5], float), np.array(first[5:7], float)
    assert np.max(np.abs(ua - ub)) < 1e-4               # rti start-up converges to the NLP solution
    assert rows[-1][0] == "again" and np.allclose(np.array(rows[-1][1:], float), ub, atol=1e-12)


@pytest.mark.parametrize("key, value", [("rti_step_budget", 90), ("rti_first_attempt_budget", 50),
                                        ("rti_max_iter", 80), ("rti_first_pass", 3), ("rho_prox", 0.5)])
def test_every_budget_option_changes_the_generated_sources(tmp_path, key, value):
    """An option that did not reach the generated C would be a silent no-op."""
    p = spec.load("paper_input")
    base = codegen.build(p, "rti", tmp_path / "base", compile=False)
    with codegen_rti.options(**{key: value}):
        changed = codegen.build(p, "rti", tmp_path / "changed", compile=False)
    differ = [f for f in base.files if (base.directory / f).read_bytes() != (changed.directory / f).read_bytes()]
    assert "paper_input_rti.c" in differ or "osqp/paper_input_rti_osqp_workspace.c" in differ, (key, differ)
    info = json.loads((changed.directory / "problem.json").read_text())["rti"]
    assert info[key] == value


def test_budgets_are_checked(tmp_path):
    p = spec.load("paper_input")
    glue = (codegen.build(p, "rti", tmp_path / "d", compile=False).directory / "paper_input_rti.c").read_text()
    assert f"#define STEP_ADMM_BUDGET {codegen_rti.DEFAULTS['rti_step_budget']}\n" in glue
    assert f"#define FIRST_ATTEMPT_BUDGET {codegen_rti.DEFAULTS['rti_first_attempt_budget']}\n" in glue
    with codegen_rti.options(rti_step_budget=50, rti_first_attempt_budget=60):
        with pytest.raises(SolverError, match="rti_first_attempt_budget <= rti_step_budget"):
            codegen.build(p, "rti", tmp_path / "e", compile=False)
    with pytest.raises(KeyError, match="unknown rti options"):
        with codegen_rti.options(rti_budget=10):
            pass
