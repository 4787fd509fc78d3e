"""The nlp backend's stage SQP (`--solver stage`): the SQP of templates/nlp_stage_glue.c on the stage
functions and the stage QP core, against IPOPT (first inputs, validate's nlp rule in closed loop),
its statuses and solve budget, bad inputs under the sanitizers, the workspace holding every mutable
byte (two interleaved workspaces, two threads under ThreadSanitizer, no heap), code that does not grow
with N, and the option's checks.

Every build goes to pytest's tmp_path. Timing is not tested here (docs/nlp.md measures it).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pgbuild
import pytest

from pacgen import backends, cli
from pacgen.analysis import validate
from pacgen.backends import nlp
from pacgen.controllers import cffi_loader as runtime
from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController
from pacgen.errors import SpecError

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not on PATH")

# the statuses of a usable solve (a fallback is negative)
USABLE = {st.OK, st.ITERATION_LIMIT, st.TERMINAL_RELAXED}
CASES = ("paper_input", "paper_kalman", "paper_state", "family_6", "family_11")
DU = backends.REGISTRY["nlp"].du_tolerance

_builds: dict = {}


Built, problem_of = pgbuild.Built, pgbuild.problem_of


def build(tmp_path_factory, name: str, precision: str = "double") -> Built:
    """One stage-SQP build per (problem, precision) and session; paper_input's goes through the
    command line (`pacgen build --solver stage`)."""
    key = (name, precision)
    if key not in _builds:
        out = tmp_path_factory.mktemp(f"{name}_stage_{precision}")
        prefix = f"{name}_sq{'_f' if precision == 'float' else ''}"
        if key == ("paper_input", "double"):
            assert cli.main(["build", name, "--backend", "nlp", "--solver", "stage", "--name", prefix, "--out",
                             str(out), "--no-validate"]) == 0
            _builds[key] = Built(out / prefix, prefix)
        else:
            b = backends.build(problem_of(name), "nlp", out, prefix=prefix, options={"solver": "stage"},
                               precision=precision)
            _builds[key] = Built(b.directory, b.prefix)
    return _builds[key]


def test_the_build_is_the_stage_functions_and_the_qp_core(tmp_path_factory, tmp_path, paper_input):
    """The build holds the QP core and the stage functions, not CasADi's SQP; the header says that
    workspaces may run in several threads; the generated functions' C (stage functions, estimator,
    sensing, fallback rows) is byte-identical for two horizons: only the glue's data grows with N."""
    d, prefix = build(tmp_path_factory, "paper_input")
    for f in ("pacgen_qp.h", f"{prefix}_st_stages.c", f"lib{prefix}.so", f"lib{prefix}.a"):
        assert (d / f).is_file(), f
    assert "_cs_nlp" not in (d / f"{prefix}_casadi.c").read_text()
    meta = json.loads((d / "problem.json").read_text())
    assert meta["backend"] == "nlp" and meta["solver"] == "stage"
    header = (d / f"{prefix}.h").read_text()
    assert "several threads at once" in header and "one thread at a time" not in header
    texts = []
    for n in (5, 40):
        b = backends.build(paper_input.replace(horizon=n), "nlp", tmp_path / f"N{n}", prefix="pi", compile=False,
                           options={"solver": "stage"})
        texts.append([(b.directory / f).read_bytes() for f in ("pi_st_stages.c", "pi_st_stages.h", "pi_casadi.c")])
    assert texts[0] == texts[1]


@pytest.mark.parametrize("name", CASES)
def test_first_input_agrees_with_ipopt(tmp_path_factory, name):
    """From the terminal controller's rollout (no plan yet) the SQP converges: status OK and the
    first input within the nlp tolerance (1e-5) of IPOPT's, inside the budget."""
    p = problem_of(name)
    c = runtime.load_controller(build(tmp_path_factory, name).directory)
    a, b = c.solve(p.x0, p.mu0, p.Sigma0), ReferenceController(p).solve(p.x0, p.mu0, p.Sigma0)
    assert a.status == b.status == st.OK, (a, b)
    assert np.max(np.abs(a.u - b.u)) <= DU, (a.u, b.u)
    assert 1 <= a.budget_used <= nlp.BUDGETS["stage"]


@pytest.mark.parametrize("name", ["paper_input", "paper_kalman", "paper_state", "family_6"])
def test_validate_nlp_rule(tmp_path_factory, name):
    """validate with the nlp backend's rule (|du| <= 1e-5 at every replayed step of IPOPT's closed
    loop, no fallback where IPOPT solved), usable statuses only, each solve inside its budget."""
    p = problem_of(name)
    c = runtime.load_controller(build(tmp_path_factory, name).directory)
    rep = validate.validate_backend(p, c, validate.reference_runs(p, p.steps, 1))
    assert rep.passed and rep.max_abs_du <= DU, (rep.max_abs_du, rep.statuses, rep.extra)
    assert all(int(k) in USABLE for k in rep.statuses), rep.statuses
    c.reset()
    for k in range(5):
        r = c.solve(p.x0 * (1 - 0.1 * k), p.mu0, p.Sigma0)
        assert r.status in USABLE and 1 <= r.budget_used <= nlp.BUDGETS["stage"]


def test_the_budget_bounds_the_solve(tmp_path_factory, paper_input):
    """P_set_budget: a solve never uses more interior-point iterations than its budget; a budget
    too small to converge gives a usable early stop or the fallback, never anything else; a
    generous budget gives back IPOPT's input."""
    p = paper_input
    c = runtime.load_controller(build(tmp_path_factory, "paper_input").directory)
    ref = ReferenceController(p).solve(p.x0, p.mu0, p.Sigma0)
    for budget in (1, 3, 10, 40):
        c.reset()
        assert c.set_budget(budget) == st.OK
        r = c.solve(p.x0, p.mu0, p.Sigma0)
        assert r.budget_used <= budget, (budget, r)
        assert r.status in USABLE or r.status in (st.SOLVER_FAILED, st.SOLVER_FAILED + st.TERMINAL_OFFSET), r
        assert np.all(r.u >= p.u_min - 1e-12) and np.all(r.u <= p.u_max + 1e-12)
    assert c.set_budget(0) == st.INVALID_ARGUMENT
    c.reset()
    assert c.set_budget(nlp.BUDGETS["stage"]) == st.OK
    r = c.solve(p.x0, p.mu0, p.Sigma0)
    assert r.status == st.OK and np.max(np.abs(r.u - ref.u)) <= DU


def test_two_workspaces_interleaved(tmp_path_factory, paper_kalman):
    """Two workspaces of one library stepped alternately give bit for bit what each gives alone:
    every mutable byte is in the workspace."""
    d = build(tmp_path_factory, "paper_kalman").directory
    pgbuild.interleaved_bit_identical(lambda: runtime.load_controller(d), paper_kalman, USABLE)


def test_two_workspaces_in_two_threads(tmp_path_factory, tmp_path, paper_input):
    """tests/c/threads.c under ThreadSanitizer: two workspaces of one library in two threads give
    bit-identical inputs, statuses and costs to the same two runs one after the other, and no data
    race is reported."""
    rows = pgbuild.threads_bit_identical(tmp_path, build(tmp_path_factory, "paper_input"), paper_input)
    assert all(int(r[3]) in USABLE for r in rows), rows


def test_no_heap_allocation(tmp_path_factory, tmp_path, paper_input):
    """tests/c/alloc_count.c: no heap allocation in P_init and in 40 closed-loop steps (fallback
    cases included); no step falls back; x1 reaches r^x."""
    steps = pgbuild.alloc_count(tmp_path, build(tmp_path_factory, "paper_input"), paper_input, steps=40)
    assert all(int(s[2]) >= 0 for s in steps), steps
    assert abs(float(steps[-1][3]) - paper_input.r_x[0]) < 1e-2


def test_bad_inputs_under_sanitizer(tmp_path_factory, tmp_path, paper_input):
    """tests/c/robust.c under AddressSanitizer + UBSan: the cases of the rti controllers' test (the
    same public API; test_rti.rti_robust_cases), a usable solve also relaxed (8h)."""
    from test_rti import rti_robust_cases

    cases = [(c, (lo, st.TERMINAL_RELAXED if hi == st.ITERATION_LIMIT else hi))
             for c, (lo, hi) in rti_robust_cases(paper_input)]
    pgbuild.robust_sanitized(tmp_path, build(tmp_path_factory, "paper_input"), paper_input, cases)


@pytest.fixture(scope="module")
def kalman_float(tmp_path_factory, paper_kalman):
    """paper_kalman's float build, loaded, and its validation over 10 steps."""
    p = paper_kalman
    c = runtime.load_controller(build(tmp_path_factory, "paper_kalman", "float").directory)
    return c, validate.validate_backend(p, c, validate.reference_runs(p, 10, 1))


def test_float(paper_kalman, kalman_float):
    """--float: the first input within the float tolerance of IPOPT's; a closed loop of usable
    statuses within the float tolerance of the reference."""
    p, (c, rep) = paper_kalman, kalman_float
    assert c.meta["real"] == "float"
    c.reset()
    a, b = c.solve(p.x0, p.mu0, p.Sigma0), ReferenceController(p).solve(p.x0, p.mu0, p.Sigma0)
    assert a.status in USABLE and np.max(np.abs(a.u - b.u)) <= backends.FLOAT_DU_TOLERANCE, (a.u, b.u)
    assert rep.max_abs_du <= backends.FLOAT_DU_TOLERANCE and rep.extra["fallback_where_reference_solved"] == 0, \
        (rep.max_abs_du, rep.statuses)


def test_float_converges_where_ipopt_does(kalman_float):
    """The float build passes validate: no step stops at its iteration limit where IPOPT converged,
    and every converged step's KKT residual and violation are within the float tolerances."""
    from pacgen.backends.structured import stage_sqp

    rep = kalman_float[1]
    assert rep.passed, (rep.statuses, rep.extra["details"], rep.extra["criteria"])
    assert "ITERATION_LIMIT" not in rep.extra["details"], rep.extra["details"]
    tol = stage_sqp.TOLERANCES["float"]
    ok = [r for r in rep.replay if r.status == st.OK]
    assert ok and all(r.kkt_residual <= tol["kkt"] and r.violation <= tol["primal"] for r in ok), \
        [(r.step, r.kkt_residual, r.violation) for r in ok]


@pytest.mark.parametrize("key, value", [("solver", "stage"), ("budget", 77), ("max_iter", 7),
                                        ("convexify", "blockwise")])
def test_every_option_changes_the_generated_sources(tmp_path, paper_input, key, value):
    """Each option the stage solver reads changes what is generated (solver against sqpmethod, the
    others against the stage solver's defaults)."""
    base = {"solver": "sqpmethod"} if key == "solver" else {}

    def sources(opts, tag):
        b = backends.build(paper_input, "nlp", tmp_path / tag, prefix="pi", compile=False, options=opts or None)
        return {f: (b.directory / f).read_bytes() for f in b.files if f.endswith((".c", ".h"))}

    assert sources(base, "a") != sources({**base, key: value}, "b")


def test_the_solver_option_is_checked(tmp_path, capsys):
    """An unknown --solver is refused naming it (exit 2), before anything is written; so are the
    sqpmethod options the stage solver does not read, and convexify rules it does not have."""
    with pytest.raises(SpecError, match="--solver"):
        nlp.check_options({"solver": "ipopt"})
    for bad in ({"tol_pr": 1e-6}, {"qpsol": "qrqp"}, {"convexify": "eigen-clip"}):
        with pytest.raises(SpecError, match="--solver"):
            nlp.generate(pgbuild.problem("paper_input"), tmp_path / "x", "pi", options={"solver": "stage", **bad})
    assert nlp.SQP_OPTIONS["solver"] in nlp.SOLVERS
    code = cli.main(["build", "paper_input", "--backend", "nlp", "--solver", "ipopt", "--out", str(tmp_path / "o"),
                     "--no-validate"])
    err = capsys.readouterr().err
    assert code == 2 and "--solver" in err and "ipopt" in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


@pytest.mark.parametrize("name", ["family_115", "family_119", "family_220"])
def test_no_fallback_where_ipopt_solves(tmp_path_factory, name):
    """Small draws on which the stage SQP fell back where IPOPT solved (115, 119: the QP of an
    iteration infeasible, its linearization without a point; 220: a QP at its iteration bound):
    over IPOPT's closed loop of 40 steps, replayed, no fallback where IPOPT solved, no step that
    stops at an iteration limit (the SQP converges), and validate passes."""
    p = problem_of(name)
    c = runtime.load_controller(build(tmp_path_factory, name).directory)
    rep = validate.validate_backend(p, c, validate.reference_runs(p, 40, 1))
    assert rep.extra["fallback_where_reference_solved"] == 0, (rep.statuses, rep.extra["details"])
    assert "ITERATION_LIMIT" not in rep.extra["details"], (rep.statuses, rep.extra["details"])
    assert rep.passed, rep.extra["criteria"]


@pytest.mark.parametrize("name", ["paper_input", "paper_state", "family_6"])
def test_the_convergence_measures_at_exit(tmp_path_factory, name):
    """P_info's convergence measures at the returned plan, over IPOPT's closed loop replayed: on every
    converged step (status OK) the l1 violation of (8) is within the stated primal tolerance
    (stage_sqp.TOLERANCES) and not below the largest violation of the plan's own rollout on (8)
    computed independently (candidates.Judge, CasADi's OCP) less the rollout's difference; the KKT
    residual is reported and within the stated KKT tolerance at every usable step (the KKT test is
    what ends the steps); after a fallback neither is."""
    from pacgen import design
    from pacgen.analysis import candidates
    from pacgen.backends.structured import stage_sqp
    from pacgen.ocp import OCP

    p = problem_of(name)
    c = runtime.load_controller(build(tmp_path_factory, name).directory)
    judge = candidates.Judge(OCP(p, design.terminal(p)))
    primal, kkt = stage_sqp.TOLERANCES["double"]["primal"], stage_sqp.TOLERANCES["double"]["kkt"]
    for _, ref in validate.reference_runs(p, 10, 1):
        c.reset()
        for k in range(ref.u.shape[0]):
            r = c.solve(ref.x[k], ref.mu[k], ref.Sigma[k])
            if r.status < 0:
                assert np.isnan(r.kkt_residual) and np.isnan(r.violation)
                continue
            assert np.isfinite(r.kkt_residual) and 0 <= r.kkt_residual <= kkt and np.isfinite(r.violation), \
                (k, r.kkt_residual)
            if r.status == st.OK:
                assert r.violation <= primal, (k, r.violation)
                ev = judge.evaluate(r.plan_u, validate.step_params(judge, ref, k, c), resolve=False)
                assert ev.violation <= r.violation + 1e-6, (k, ev.violation, r.violation)


def test_validate_json_reports_the_measures_per_step(tmp_path_factory, paper_input):
    """validate's JSON lists the convergence measures of every replayed step that reports them (every
    usable stage-SQP step), as strict JSON, the violation within the primal tolerance at OK steps."""
    from pacgen.backends.structured import stage_sqp

    c = runtime.load_controller(build(tmp_path_factory, "paper_input").directory)
    rep = validate.validate_backend(paper_input, c, validate.reference_runs(paper_input, 10, 1))
    d = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    usable = [r for r in rep.replay if r.status >= 0]
    assert len(d["exit_measures"]) == len(usable) > 0
    primal = stage_sqp.TOLERANCES["double"]["primal"]
    assert all(m["violation"] <= primal for m, r in zip(d["exit_measures"], usable) if r.status == st.OK)
