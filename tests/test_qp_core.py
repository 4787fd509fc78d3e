"""Tests of the stage QP core pacgen/backends/c_runtime/pacgen_qp.h (docs/qp_core.md).

The C unit tests (tests/c/test_qp.c: closed forms, bad input, iteration bound, guard bytes,
determinism) run in double and float and under AddressSanitizer + UBSan; tests/c/qp_threads.c
runs two workspaces in two threads (also under ThreadSanitizer). From Python, through cffi
(tests/c/qpcore.py), random stage QPs of the family qpcore.random_qp (feasible, degenerate:
duplicate and parallel rows and zero Hessian blocks, ill-conditioned: Hessian condition ~1e6 and
weak inputs, infeasible: contradicting terminal rows; dimensions varying per stage) are compared
with OSQP (eps 1e-9, polished), IPOPT and qpOASES (via CasADi) on the same QP written as one sparse
QP, and their KKT residuals are computed independently in numpy.
"""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pgbuild
import pytest
import qpcore
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pacgen.backends import targets

S = qpcore.STATUS
KINDS = ("feasible", "degenerate", "illcond")
# agreement with the references, relative to 1 + |reference|: the double build solves to 1e-8
# residuals, the float build to 1e-4 (stationarity 1e-3 relative; the PACGEN_FLOAT defaults:
# complementarity 1e-4 moves the objective by up to ~1e-3 relative)
OBJ_TOL = {"double": 1e-6, "float": 2e-3}
ELASTIC_FLOAT_TOL = 1e-2
KKT_TOL = {"double": 1e-6, "float": 5e-3}   # stationarity relative to its largest term
FEAS_TOL = {"double": 1e-7, "float": 1e-4}
Z_TOL = {"double": 1e-4, "float": 2e-2}
HYPO = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def libs(tmp_path_factory):
    d = tmp_path_factory.mktemp("qpcore")
    return {p: qpcore.load(d, p) for p in ("double", "float")}


def draw(seed: int, kind: str, **kw) -> qpcore.StageQP:
    rng = np.random.default_rng(seed)
    shape = dict(N=int(rng.integers(2, 9)), nx=int(rng.integers(1, 5)), nu=int(rng.integers(1, 4)),
                 ng=int(rng.integers(0, 4)), ng_N=int(rng.integers(1, 7)), vary=bool(rng.integers(0, 2)))
    shape.update(kw)
    return qpcore.random_qp(rng, kind=kind, **shape)


def scale(qp) -> float:
    return 1.0 + max(max(np.abs(g).max(initial=0) for g in qp.g), max(np.abs(h).max(initial=0) for h in qp.H))


def check_kkt(qp, sol, precision):
    r = qpcore.kkt(qp, sol)
    tol = KKT_TOL[precision]
    assert r["stat_rel"] <= tol, r
    assert r["eq"] <= FEAS_TOL[precision] and r["viol"] <= FEAS_TOL[precision], r
    assert r["sign"] == 0.0, r               # no multiplier on an absent side
    assert r["comp"] <= 10 * tol * scale(qp), r


def ipopt_obj(qp) -> float:
    P, q, A, lo, hi = qpcore.sparse(qp)
    w = ca.SX.sym("w", P.shape[0])
    Pd, Ad = ca.DM(P.toarray()), ca.DM(A.toarray())
    f = 0.5 * ca.dot(w, ca.mtimes(Pd, w)) + ca.dot(ca.DM(q), w)
    solver = ca.nlpsol("s", "ipopt", {"x": w, "f": f, "g": ca.mtimes(Ad, w)},
                       {"print_time": False, "ipopt": {"print_level": 0, "tol": 1e-12, "sb": "yes"}})
    r = solver(x0=0, lbg=lo, ubg=hi)
    assert solver.stats()["success"], solver.stats()["return_status"]
    return float(r["f"])


def qpoases_solve(qp):
    P, q, A, lo, hi = qpcore.sparse(qp)
    Pd, Ad = ca.DM(P.toarray()), ca.DM(A.toarray())
    solver = ca.conic("s", "qpoases", {"h": Pd.sparsity(), "a": Ad.sparsity()},
                      {"printLevel": "none", "error_on_fail": False})
    r = solver(h=Pd, g=q, a=Ad, lba=lo, uba=hi)
    return solver.stats()["success"], np.asarray(r["x"]).ravel(), float(r["cost"])


# ---------------------------------------------------------------------------------------------
# C unit tests

def _compile(tmp_path, name, source, flags):
    return pgbuild.compile_c(tmp_path / name, [pgbuild.HERE / source], ["-pedantic", *flags], includes=[pgbuild.RUNTIME])


@pytest.mark.parametrize("precision", ["double", "float"])
def test_c_unit_tests(tmp_path, precision):
    exe = _compile(tmp_path, "test_qp", "test_qp.c", ["-O2"] + (["-DPACGEN_FLOAT"] if precision == "float" else []))
    proc = pgbuild.run([exe])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith("ok "), proc.stdout


def test_c_unit_tests_under_sanitizers(tmp_path):
    pgbuild.require_sanitizers(tmp_path)
    exe = _compile(tmp_path, "test_qp_asan", "test_qp.c", pgbuild.SANITIZE)
    proc = pgbuild.run([exe], env=pgbuild.SANITIZER_ENV)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "runtime error" not in proc.stderr and "AddressSanitizer" not in proc.stderr, proc.stderr


@pytest.mark.parametrize("precision", ["double", "float"])
def test_two_threads_bit_identical(tmp_path, precision):
    exe = _compile(tmp_path, "qp_threads", "qp_threads.c",
                   ["-O2", "-pthread"] + (["-DPACGEN_FLOAT"] if precision == "float" else []))
    proc = pgbuild.run([exe])
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stdout + proc.stderr


def test_two_threads_under_thread_sanitizer(tmp_path):
    (tmp_path / "p.c").write_text("int main(void) { return 0; }\n")
    if pgbuild.run(["gcc", "-fsanitize=thread", tmp_path / "p.c", "-o", tmp_path / "p"]).returncode != 0:
        pytest.skip("gcc cannot link -fsanitize=thread here")
    exe = _compile(tmp_path, "qp_threads_tsan", "qp_threads.c", ["-g", "-O1", "-fsanitize=thread", "-pthread"])
    proc = pgbuild.run([exe], env={"TSAN_OPTIONS": "halt_on_error=1"})
    if "unexpected memory mapping" in proc.stderr:
        pytest.skip("ThreadSanitizer cannot run under this kernel's memory layout")
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stdout + proc.stderr
    assert "ThreadSanitizer" not in proc.stderr, proc.stderr


def _undefined(nm: str, obj) -> set:
    out = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


HEAP = {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign"}


def test_object_has_no_heap_and_no_io(tmp_path):
    obj = tmp_path / "qp_target.o"
    cmd = ["gcc", *pgbuild.CFLAGS, "-pedantic", "-O2", "-c", f"-I{pgbuild.RUNTIME}", pgbuild.HERE / "qp_target.c", "-o", obj]
    proc = pgbuild.run(cmd)
    assert proc.returncode == 0, proc.stderr
    undefined = _undefined("nm", obj)
    assert not undefined & HEAP, undefined
    assert undefined <= {"memset", "sqrt", "memcpy"}, undefined


def test_cortex_m4_float_build(tmp_path):
    """The float core compiles with -Werror for the Cortex-M4 and calls no soft-double helper."""
    target = targets.get("cortex-m4")
    if shutil.which(target.tool("gcc")) is None:
        pytest.skip("arm-none-eabi-gcc is not on PATH")
    obj = tmp_path / "qp_target.o"
    cmd = [target.tool("gcc"), "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion", *target.arch_cflags,
           "-DPACGEN_FLOAT", "-c", f"-I{pgbuild.RUNTIME}", pgbuild.HERE / "qp_target.c", "-o", obj]
    proc = pgbuild.run(cmd)
    assert proc.returncode == 0, proc.stderr
    undefined = _undefined(target.tool("nm"), obj)
    assert not undefined & HEAP, undefined
    assert not [s for s in undefined if s.startswith("__aeabi_d") or s.endswith("2d")], undefined
    assert undefined <= {"memset", "sqrtf", "memcpy"}, undefined


# ---------------------------------------------------------------------------------------------
# random stage QPs against OSQP, IPOPT and qpOASES

@HYPO
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS), precision=st.sampled_from(["double", "float"]))
def test_random_qps_agree_with_osqp(libs, seed, kind, precision):
    qp = draw(seed, kind)
    sol = libs[precision].solve(qp)
    status, w = qpcore.osqp_solve(qp)
    ref = qpcore.unstack(qp, w) if status == "solved" else None
    # double: always solved; float: solved, or the iteration bound on the hardest draws, where
    # the iterate must satisfy the same properties (test_float_solves_most_draws bounds how often)
    assert sol.status == S["solved"] or (precision == "float" and sol.status == S["max_iter"]), (sol.status, sol.res)
    # OSQP (ADMM) may not reach 1e-9 on an ill-conditioned draw: IPOPT is the reference there
    obj = qpcore.objective(qp, ref) if ref is not None else ipopt_obj(qp)
    assert abs(qpcore.objective(qp, sol.z) - obj) <= OBJ_TOL[precision] * (1 + abs(obj))
    assert abs(sol.obj - obj) <= OBJ_TOL[precision] * (1 + abs(obj))
    check_kkt(qp, sol, precision)
    if kind == "feasible" and ref is not None:   # strictly convex: one solution
        dz = max(np.abs(a - b).max(initial=0) for a, b in zip(sol.z, ref))
        assert dz <= Z_TOL[precision] * (1 + max(np.abs(r).max(initial=0) for r in ref)), dz


def test_float_solves_most_draws(libs):
    """The float build certifies (status solved) at least 90 % of the random family."""
    draws = [draw(seed, kind) for seed in range(40) for kind in KINDS]
    solved = sum(libs["float"].solve(qp).status == S["solved"] for qp in draws)
    assert solved >= 0.9 * len(draws), (solved, len(draws))


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS))
def test_random_qps_agree_with_ipopt_and_qpoases(libs, seed, kind):
    qp = draw(seed, kind)
    sol = libs["double"].solve(qp)
    assert sol.status == S["solved"]
    obj = ipopt_obj(qp)
    assert abs(sol.obj - obj) <= OBJ_TOL["double"] * (1 + abs(obj))
    ok, w, cost = qpoases_solve(qp)
    if ok:   # qpOASES may stop on the semidefinite (degenerate) draws; IPOPT is the reference there
        assert abs(sol.obj - cost) <= OBJ_TOL["double"] * (1 + abs(cost))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), precision=st.sampled_from(["double", "float"]))
def test_infeasible_qps_are_detected(libs, seed, precision):
    qp = draw(seed, "infeasible")
    status, _ = qpcore.osqp_solve(qp)
    assert status == "primal infeasible", status
    sol = libs[precision].solve(qp, max_iter=200)
    assert sol.status == S["infeasible"], (sol.status, sol.iter, sol.res)
    # the same QP without the contradicting terminal rows is solved
    qp.rows_off = [0] * qp.N + [1]
    assert libs[precision].solve(qp).status == S["solved"]


@settings(max_examples=10, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), precision=st.sampled_from(["double", "float"]),
       rho=st.sampled_from([0.1, 1.0, 100.0]))
@example(seed=3715, precision="float", rho=1.0)
def test_elastic_mode_agrees_with_ipopt(libs, seed, precision, rho):
    """The elastic mode on infeasible QPs (contradicting terminal rows): solved, never reported
    infeasible, its objective (with rho times the slacks) and its l1 violation those of IPOPT on
    the same l1-penalized QP written with explicit slacks (qpcore.elastic_ipopt). In float the
    objective is held to ELASTIC_FLOAT_TOL: the slacks' complementarity stops at single-precision
    level on a problem whose objective is dominated by rho times a unit slack."""
    qp = draw(seed, "infeasible")
    sol = libs[precision].solve(qp, max_iter=200, soft=rho)
    assert sol.status == S["solved"], (sol.status, sol.iter, sol.res)
    obj, viol = qpcore.elastic_ipopt(qp, rho)
    tol = ELASTIC_FLOAT_TOL if precision == "float" else OBJ_TOL[precision]
    assert abs(sol.obj - obj) <= tol * (1 + abs(obj)), (sol.obj, obj)
    assert sol.slack >= 1.0 - OBJ_TOL[precision]   # the two terminal rows are 1 apart
    if rho >= 1.0:   # a unique violation (the cost does not pay for more than the contradiction)
        assert abs(sol.slack - viol) <= 10 * OBJ_TOL[precision] * (1 + viol), (sol.slack, viol)


@settings(max_examples=10, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1))
def test_elastic_mode_is_exact_above_the_multipliers(libs, seed):
    """On a feasible QP with a penalty above every multiplier of its solution, the elastic QP has
    the strict QP's solution and no slack (an exact penalty)."""
    qp = draw(seed, "feasible")
    strict = libs["double"].solve(qp)
    assert strict.status == S["solved"]
    ymax = max(np.abs(np.concatenate([*strict.ybox, *strict.yg])).max(initial=0.0), 1e-3)
    sol = libs["double"].solve(qp, soft=10 * ymax)
    assert sol.status == S["solved"], (sol.status, sol.res)
    assert sol.slack <= 1e-7 and abs(sol.obj - strict.obj) <= 1e-6 * (1 + abs(strict.obj))
    dz = max(np.abs(a - b).max(initial=0.0) for a, b in zip(sol.z, strict.z))
    assert dz <= 1e-5, dz


def test_dropped_terminal_rows_agree_with_osqp(libs):
    """rows_off drops a stage's general rows: the same as the QP without them (qpcore.sparse honours it)."""
    for seed in range(6):
        qp = draw(seed, "feasible", ng_N=6)
        qp.rows_off = [0] * qp.N + [1]
        sol = libs["double"].solve(qp)
        status, w = qpcore.osqp_solve(qp)
        assert sol.status == S["solved"] and status == "solved"
        obj = qpcore.objective(qp, qpcore.unstack(qp, w))
        assert abs(sol.obj - obj) <= OBJ_TOL["double"] * (1 + abs(obj))
        assert np.all(sol.yg[qp.N] == 0)
        check_kkt(qp, sol, "double")


# ---------------------------------------------------------------------------------------------
# interface properties from Python

def mid(seed=0, N=30, ng_N=120):
    """The mid-size stage shape: 12 stage states (6 + 6 covariance entries), 4 inputs, 10 rows."""
    return qpcore.random_qp(np.random.default_rng(seed), N=N, nx=12, nu=4, ng=10, ng_N=ng_N)


def test_mid_size_agrees_with_osqp(libs):
    qp = mid(1)
    sol = libs["double"].solve(qp)
    assert sol.status == S["solved"]
    status, w = qpcore.osqp_solve(qp)
    assert status == "solved"
    obj = qpcore.objective(qp, qpcore.unstack(qp, w))
    assert abs(sol.obj - obj) <= OBJ_TOL["double"] * (1 + abs(obj))
    check_kkt(qp, sol, "double")
    solf = libs["float"].solve(qp)
    assert solf.status == S["solved"]
    assert abs(solf.obj - obj) <= OBJ_TOL["float"] * (1 + abs(obj))
    check_kkt(qp, solf, "float")


@pytest.mark.parametrize("precision", ["double", "float"])
def test_iteration_bound_is_honored(libs, precision):
    qp = mid(2)
    full = libs[precision].solve(qp)
    assert full.status == S["solved"] and full.iter > 3
    for bound in (0, 1, 3, full.iter - 1):
        sol = libs[precision].solve(qp, max_iter=bound)
        assert sol.status == S["max_iter"] and sol.iter == bound
        assert libs[precision].message(sol.status) == "iteration bound reached"


def test_memsize_linear_in_N(libs):
    for p in ("double", "float"):
        sizes = {}
        for N in (15, 30, 60):
            nx, nu, ng = [12] * (N + 1), [4] * N + [0], [10] * N + [160]
            sizes[N] = libs[p].memsize(nx, nu, ng)
        assert sizes[60] / sizes[30] <= 2.2 and sizes[30] / sizes[15] <= 2.2, sizes
        assert sizes[60] - sizes[30] == pytest.approx(2 * (sizes[30] - sizes[15]), rel=0.02)  # affine in N



def test_build_time_memsize_covers_the_core(libs):
    """stage_qp.qp_memsize, the block a stage controller's workspace reserves at build time, is at least
    pg_qp_memsize for every shape (exactly it on a 64-bit host, whose struct sizes are the bounds)."""
    import ctypes

    from pacgen.backends.structured import stage_qp
    for p, real_bytes in (("double", 8), ("float", 4)):
        for nx, nu, ng in (([9] * 31, [4] * 30 + [0], [0] + [2] * 29 + [80]),
                           ([5] * 11, [2] * 10 + [0], [0] + [2] * 9 + [23]), ([1, 3, 2], [2, 1, 0], [0, 4, 1])):
            built, core = stage_qp.qp_memsize(nx, nu, ng, real_bytes), libs[p].memsize(nx, nu, ng)
            assert built >= core
            if ctypes.sizeof(ctypes.c_void_p) == 8:
                assert built == core

@pytest.mark.parametrize("precision", ["double", "float"])
def test_memory_outside_the_block_and_data_untouched(libs, precision):
    lib = libs[precision]
    qp = mid(3, N=8)
    size = lib.memsize(qp.nx, qp.nu, qp.ng)
    for shift in (0, 1, 5):
        buf = np.full(size + 256 + shift, 0xA5, np.uint8)
        mem = buf[128 + shift:128 + shift + size]
        before = [a.copy() for a in qp.H + qp.G + qp.AB]
        for warm in (False, True):
            sol = lib.solve(qp, warm=warm, mem=mem, create=not warm)
            assert sol.status == S["solved"]
        assert np.all(buf[:128 + shift] == 0xA5) and np.all(buf[128 + shift + size:] == 0xA5)
        assert all(np.array_equal(a, b) for a, b in zip(before, qp.H + qp.G + qp.AB))


@pytest.mark.parametrize("where", ["H", "g", "AB", "b", "G", "x0"])
def test_non_finite_data_is_bad_input(libs, where):
    for precision in ("double", "float"):
        for bad in (np.nan, np.inf):
            qp = draw(7, "feasible", ng=2)
            target = getattr(qp, where)
            arr = target if isinstance(target, np.ndarray) else target[1]
            arr.flat[0] = bad
            sol = libs[precision].solve(qp)
            assert sol.status == S["bad_input"] and sol.iter == 0


def test_warm_start_from_the_solution(libs):
    lib = libs["double"]
    qp = mid(4, N=15)
    size = lib.memsize(qp.nx, qp.nu, qp.ng)
    mem = np.zeros(size, np.uint8)
    cold = lib.solve(qp, mem=mem)
    warm = lib.solve(qp, mem=mem, warm=True, create=False)
    assert cold.status == warm.status == S["solved"]
    assert abs(cold.obj - warm.obj) <= 1e-7 * (1 + abs(cold.obj))
    check_kkt(qp, warm, "double")


def test_messages(libs):
    msgs = {libs["double"].message(c) for c in S.values()}
    assert len(msgs) == len(S) and "unknown status" not in msgs
    assert libs["double"].message(99) == "unknown status"


def test_tolerances_and_regularization(libs):
    """A looser tolerance stops no later and within itself; the regularization changes the Newton
    matrix only, so a large one reaches the same solution (the residuals use the exact H)."""
    lib = libs["double"]
    qp = mid(5, N=15)
    tight = lib.solve(qp)
    loose = lib.solve(qp, tol=(1e-3, 1e-3, 1e-3, 1e-3, 1e-10))
    assert tight.status == loose.status == S["solved"]
    assert loose.iter <= tight.iter and loose.res["comp"] <= 1e-3
    assert tight.res["comp"] <= 1e-9 < loose.res["comp"]
    heavy = lib.solve(qp, tol=(1e-8, 1e-8, 1e-8, 1e-9, 1e-3), max_iter=300)
    assert heavy.status == S["solved"]
    assert abs(heavy.obj - tight.obj) <= 1e-7 * (1 + abs(tight.obj))
    check_kkt(qp, heavy, "double")


def test_the_header_ships_with_the_backends():
    from pacgen.backends import common

    assert common.qp_header().read_bytes() == (pgbuild.RUNTIME / "pacgen_qp.h").read_bytes()
