"""The rti backend on OSQP (`--qp osqp`, the whole-problem QP of the real-time iteration; the
default, the Riccati QP core, has tests/test_rti_riccati.py): `pacgen build/validate --backend rti`, pacgen.load, and the C API checks
of the nlp backend run for this backend too (no heap allocation in P_solve, bad inputs under
AddressSanitizer, two controllers in one program) with the programs of tests/c and -DPG_RTI (their
checks of the rti-only API P_rti_set_iterations, P_rti_timing).

Every build goes to pytest's tmp_path. Timing is not tested here (benchmarks/rti_bench.py measures it).
"""

from __future__ import annotations

import json
import re
import shutil
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pgbuild
import pytest

from pacgen import backends, cli
from pacgen.analysis.simulate import simulate
from pacgen.backends import rti as codegen_rti
from pacgen.backends.whole import osqp_rti
from pacgen.controllers import cffi_loader as runtime
from pacgen.controllers import status as st
from pacgen.errors import SpecError

EXAMPLES = ("paper_input", "paper_state", "paper_kalman")

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not on PATH")

_builds: dict = {}


class Built(NamedTuple):
    """What pgbuild's helpers use of a build: its folder and C prefix."""
    directory: Path
    prefix: str


def rti_build(tmp_path_factory, name: str, qp: str | None = None) -> Built:
    """`pacgen build NAME --backend rti [--qp QP]` (CLI, no quick validation), once per session and QP
    solver (None: the default one)."""
    key = (name, qp)
    if key not in _builds:
        out = tmp_path_factory.mktemp(f"rti_{name}_{qp or 'default'}")
        flags = [] if qp is None else ["--qp", qp]
        # the Kalman examples have no Corollary 3 certificate (their gain depends on Sigma)
        flags += ["--allow-uncertified"] if name.endswith("kalman") else []
        assert cli.main(["build", name, "--backend", "rti", *flags, "--out", str(out), "--no-validate"]) == 0
        _builds[key] = Built(out / f"{name}_rti", f"{name}_rti")
    return _builds[key]


def osqp_build(tmp_path_factory, name: str) -> Built:
    """The OSQP rti build of ``name`` (this module's subject)."""
    return rti_build(tmp_path_factory, name, "osqp")


# ----------------------------------------------------------------------------- build and validate

@pytest.mark.parametrize("name", EXAMPLES)
def test_build_and_validate(tmp_path_factory, tmp_path, monkeypatch, capsys, name):
    d, prefix = osqp_build(tmp_path_factory, name)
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
    code = cli.main(["validate", name, "--backend", "rti", "--qp", "osqp", "--json"])
    rep = json.loads(capsys.readouterr().out)["backends"][0]
    assert code == 0 and rep["passed"], rep
    assert rep["chance_constraints_satisfied"] and rep["violations"] <= rep["violations_reference"]
    assert rep["final_state_error"] <= 1e-3 and rep["final_sigma_error"] <= 1e-3
    assert rep["cost_increase"] <= 0.05
    assert all(int(k) >= 0 for k in rep["statuses"])


def test_validate_twenty_iterations_matches_ipopt(tmp_path, monkeypatch, capsys):
    """--rti-iterations 20: the per-step input agrees with IPOPT to 1e-3 (checked by validate)."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    code = cli.main(["validate", "paper_input", "--backend", "rti", "--qp", "osqp", "--rti-iterations", "20", "--json",
                     "--steps", "15"])
    rep = json.loads(capsys.readouterr().out)["backends"][0]
    assert code == 0 and rep["passed"] and rep["du_checked"] and rep["iterations"] == 20, rep
    assert rep["max_abs_du"] <= 1e-3


def test_generated_sources_deterministic(tmp_path, paper_input):
    p = paper_input
    a = backends.build(p, "rti", tmp_path / "a", compile=False, options={"qp": "osqp", "iterations": 3})
    b = backends.build(p, "rti", tmp_path / "b", compile=False, options={"qp": "osqp", "iterations": 3})
    assert a.files == b.files
    for f in a.files:
        assert (a.directory / f).read_bytes() == (b.directory / f).read_bytes(), f
    text = (a.directory / "paper_input_rti.h").read_text()
    assert "#define paper_input_rti_RTI_ITERATIONS 3" in text
    ws = (a.directory / "osqp" / "paper_input_rti_osqp_workspace.c").read_text()
    stamped = [f for f in a.files if f.startswith("osqp/") and "autogenerated by OSQP on" in (a.directory / f).read_text()]
    assert not stamped, stamped                                      # OSQP's generation time is removed
    assert "static const OSQPInt paper_input_rti_osqp_linsys_KKT_i[" in ws    # constant data in flash
    never = re.compile(r"(?<![A-Za-z_])(inf|INFINITY|nan|NAN)(?![A-Za-z_0-9])")
    assert not never.search(ws)                                      # OSQP data: +-1e30, never inf
    glue = (a.directory / "paper_input_rti.c").read_text()
    assert "INFINITY" not in glue


def test_qp_never_sees_infinity(paper_input):
    """Infinite NLP bounds reach OSQP as +-1e30 (its infinity), never as inf."""
    p = paper_input
    from pacgen.design import terminal
    from pacgen.ocp import OCP

    ocp = OCP(p, terminal(p))
    qp = osqp_rti.RtiQP(ocp, "t", 0.3, 0.0)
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
    qb = osqp_rti.RtiQP(ocp, "t", 0.3, 0.0, tangent="boundary")
    _, lb_, ub_, _ = (np.asarray(v).ravel() for v in qb.qpdata(z, prm))
    Azb = (qb.A_matrix(z, prm) @ z)[:qb.ng]
    assert np.all((ub_ - Azb)[fin] <= (ocp.ubg - g)[fin] + 1e-12)


# ----------------------------------------------------------------------------- pacgen.load

def test_load_runs_closed_loop(tmp_path_factory, paper_input):
    p = paper_input
    c = runtime.load_controller(osqp_build(tmp_path_factory, "paper_input").directory)
    assert c.backend == "rti"
    tr = simulate(p, c, steps=p.steps)
    assert np.all(tr.status >= 0)
    assert np.all(tr.u >= p.u_min - 1e-12) and np.all(tr.u <= p.u_max + 1e-12)
    assert np.max(np.abs(tr.x[-1] - p.r_x)) < 1e-2         # reaches the reference
    bound = codegen_rti.DEFAULTS["startup_iterations"]
    assert 1 < tr.iterations[0] <= bound and np.all(tr.iterations[1:] == 1)  # start-up, then one QP per step
    assert np.all(tr.solve_time_s > 0)
    assert tr.violations == 0
    c.reset()
    assert c.solve(p.x0, p.mu0, p.Sigma0).iterations == tr.iterations[0]   # P_set_reference forgets the plan


# ----------------------------------------------------------------------------- start-up

def _first_solve_against_ipopt(c, p):
    from pacgen.controllers.reference import ReferenceController

    a, b = c.solve(p.x0, p.mu0, p.Sigma0), ReferenceController(p).solve(p.x0, p.mu0, p.Sigma0)
    return a, b, float(np.max(np.abs(a.u - b.u)))


@pytest.mark.parametrize("name", EXAMPLES)
def test_startup_first_input_agrees_with_ipopt(tmp_path_factory, name, request):
    """The start-up (terminal-controller rollout, then QPs until the convergence test) gives IPOPT's
    first input within validate's 1e-3, within its bound of QPs."""
    p = request.getfixturevalue(name)
    c = runtime.load_controller(osqp_build(tmp_path_factory, name).directory)
    a, b, du = _first_solve_against_ipopt(c, p)
    assert a.status == b.status == st.OK and du <= 1e-3, (a, b)
    assert 1 <= a.iterations <= codegen_rti.DEFAULTS["startup_iterations"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 6, 11])
def test_startup_on_family_draws_within_its_bound(tmp_path, seed):
    """On family draws: with the convergence test off (startup_tol 0) the start-up runs its bound K of
    QPs; with it on it stops within K (a property of every run, not a count), and both first inputs
    agree with IPOPT's within 1e-3."""
    from pacgen import family

    p = family.load(seed)
    bound = 12
    counts = {}
    for tol in (0.0, 1e-6):
        built = backends.build(p, "rti", tmp_path / f"t{tol:g}", options={"qp": "osqp", "startup_iterations": bound,
                                                                          "startup_tol": tol})
        a, b, du = _first_solve_against_ipopt(runtime.load_controller(built.directory), p)
        assert a.status == b.status == st.OK and du <= 1e-3, (tol, a, b)
        counts[tol] = a.iterations
    assert counts[0.0] == bound and 1 <= counts[1e-6] <= bound, counts


# ----------------------------------------------------------------------------- C programs of tests/c

def test_c_closed_loop_no_heap_allocation(tmp_path_factory, tmp_path, paper_input):
    """tests/c/alloc_count.c with -DPG_RTI: no heap allocation in P_init and in 40 closed-loop steps
    (fallback cases and P_rti_set_iterations included), no step falls back, x1 reaches r^x and
    P_rti_timing reports the OSQP time of every step."""
    built = osqp_build(tmp_path_factory, "paper_input")
    steps = pgbuild.alloc_count(tmp_path, built, paper_input, steps=40, flags=["-DPG_RTI"])
    assert all(int(s[2]) >= 0 for s in steps), steps
    assert abs(float(steps[-1][3]) - paper_input.r_x[0]) < 1e-2     # x1 reaches r^x = 2
    assert all(s[-2] == "osqp_s" and float(s[-1]) > 0 for s in steps)


def rti_robust_cases(p) -> list:
    """(kind, x, mu, Sigma) of tests/c/robust.c and the range its rti status must lie in: first without
    a plan (the terminal controller, codes -11..-15), then with one (the shifted plan, codes -1..-5)."""
    ok, x0, mu0, S0 = (st.OK, st.ITERATION_LIMIT), p.x0, p.mu0, p.Sigma0
    nan_x, inf_mu = np.r_[np.nan, x0[1:]], np.r_[np.inf, mu0[1:]]
    nonsym, indef = S0 + np.array([[0.0, 1.0], [0.0, 0.0]]), np.diag([1.0, -1.0])
    usable_or_fallback = (st.SOLVER_FAILED + st.TERMINAL_OFFSET, st.ITERATION_LIMIT)   # never a crash
    term = st.TERMINAL_OFFSET
    return [((pgbuild.NULL_WS, x0, mu0, S0), (st.NULL_POINTER,) * 2),
            ((0, nan_x, mu0, S0), (st.NONFINITE_INPUT + term,) * 2),
            ((pgbuild.NULL_SIGMA, x0, mu0, S0), (st.NULL_POINTER + term,) * 2),
            ((0, x0, mu0, S0), ok),
            ((0, nan_x, mu0, S0), (st.NONFINITE_INPUT,) * 2),
            ((0, x0, inf_mu, S0), (st.NONFINITE_INPUT,) * 2),
            ((0, x0, mu0, nonsym), (st.SIGMA_NOT_SYMMETRIC,) * 2),
            ((0, x0, mu0, indef), (st.SIGMA_INDEFINITE,) * 2),
            ((0, x0, mu0, S0), ok),
            ((0, np.full(p.nx, 9.9), mu0, S0), usable_or_fallback),    # cannot be kept inside X
            ((0, x0, mu0, S0), usable_or_fallback)]                    # recovery


def test_bad_inputs_under_sanitizer(tmp_path_factory, tmp_path, paper_input):
    """tests/c/robust.c with -DPG_RTI under AddressSanitizer + UBSan: guards, u inside U, documented
    statuses, P_estimate, P_sensing, P_set_reference and the rti-only API; the statuses of the cases."""
    built = osqp_build(tmp_path_factory, "paper_input")
    rows = pgbuild.robust_sanitized(tmp_path, built, paper_input, rti_robust_cases(paper_input), flags=["-DPG_RTI"])
    # a NULL Sigma_e without a plan: the terminal controller from the given x, as the reference does
    from pacgen.controllers.reference import ReferenceController

    u_ref = ReferenceController(paper_input)._fallback(paper_input.x0, st.NULL_POINTER, 0.0, 0).u
    u_c = np.array([float(v) for v in rows[2][4:4 + paper_input.nu]])
    np.testing.assert_allclose(u_c, u_ref, rtol=0, atol=1e-12)


def test_two_backends_and_two_rti_controllers_in_one_program(tmp_path_factory, tmp_path, built_input, paper_input,
                                                             paper_kalman):
    """tests/c/two_controllers.c with paper_input's nlp controller and the rti controllers of paper_input
    and paper_kalman: each gives what it gives alone, P_init resets it, and the rti start-up converges
    to the nlp solution."""
    builds = built_input, osqp_build(tmp_path_factory, "paper_input"), osqp_build(tmp_path_factory, "paper_kalman")
    problems = paper_input, paper_input, paper_kalman
    rows = pgbuild.controllers_together(tmp_path, builds, problems, [np.zeros(2)] * 3, calls=3)
    assert [int(rows[tag][0][2]) for tag in "ABC"] == [st.OK] * 3, rows
    ua, ub = (np.array(rows[tag][0][3:5], float) for tag in "AB")
    assert np.max(np.abs(ua - ub)) < 1e-4               # rti start-up converges to the NLP solution


def test_two_workspaces_in_two_threads(tmp_path_factory, tmp_path, paper_input):
    """tests/c/threads.c under ThreadSanitizer: two workspaces of one rti library in two threads give
    bit-identical inputs, statuses and costs to the same two runs one after the other (OSQP's solver
    state is in the workspace), and no data race is reported."""
    pgbuild.threads_bit_identical(tmp_path, osqp_build(tmp_path_factory, "paper_input"), paper_input)


@pytest.mark.parametrize("key, value", [("rti_step_budget", 300), ("rti_first_attempt_budget", 50),
                                        ("rti_max_iter", 80), ("rti_first_pass", 3), ("rho_prox", 0.5),
                                        ("startup_tol", 1e-3)])
def test_every_budget_option_changes_the_generated_sources(tmp_path, paper_input, key, value):
    """An option that did not reach the generated C would be a silent no-op."""
    p = paper_input
    base = backends.build(p, "rti", tmp_path / "base", compile=False, options={"qp": "osqp"})
    changed = backends.build(p, "rti", tmp_path / "changed", compile=False, options={"qp": "osqp", key: value})
    differ = [f for f in base.files if (base.directory / f).read_bytes() != (changed.directory / f).read_bytes()]
    assert "paper_input_rti.c" in differ or "osqp/paper_input_rti_osqp_workspace.c" in differ, (key, differ)
    info = json.loads((changed.directory / "problem.json").read_text())["rti"]
    assert info[key] == value


def test_budgets_are_checked(tmp_path, paper_input):
    p = paper_input
    glue = (backends.build(p, "rti", tmp_path / "d", compile=False, options={"qp": "osqp"}).directory / "paper_input_rti.c").read_text()
    assert f"#define STEP_ADMM_BUDGET {codegen_rti.DEFAULTS['rti_step_budget']}\n" in glue
    assert f"#define FIRST_ATTEMPT_BUDGET {codegen_rti.DEFAULTS['rti_first_attempt_budget']}\n" in glue
    with pytest.raises(SpecError, match="rti_first_attempt_budget <= rti_step_budget"):
        backends.build(p, "rti", tmp_path / "e", compile=False,
                       options={"qp": "osqp", "rti_step_budget": 50, "rti_first_attempt_budget": 60})
    with pytest.raises(SpecError, match="unknown rti option"):
        codegen_rti.RtiOptions.make(rti_budget=10)
