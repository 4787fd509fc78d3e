"""The rti backend with the stage QP core (`--qp riccati`): the same controller API as `--qp osqp`,
its inputs against the OSQP controller's and IPOPT's, validate's closed-loop rule, the workspace
holding every mutable byte, no heap, single precision, and the option's checks.

Every build goes to pytest's tmp_path. Timing is not tested here (docs/rti.md measures it).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pgbuild
import pytest

from pacgen import backends, cli
from pacgen.analysis import validate
from pacgen.analysis.simulate import simulate
from pacgen.backends import rti as codegen_rti
from pacgen.backends.structured import riccati_rti
from pacgen.controllers import cffi_loader as runtime
from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController
from pacgen.errors import SpecError
from pacgen.problem.scenario import Noise

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not on PATH")

# the statuses a usable rti step returns (a fallback is negative)
USABLE = {st.OK, st.ITERATION_LIMIT, st.TERMINAL_RELAXED}
CASES = ("paper_input", "paper_kalman", "family_6", "family_11")

_builds: dict = {}


Built, problem_of = pgbuild.Built, pgbuild.problem_of


def build(tmp_path_factory, name: str, qp: str, precision: str = "double") -> Built:
    """One rti build per (problem, qp, precision) and session; paper_input's riccati build goes
    through the command line (`pacgen build --qp riccati`)."""
    key = (name, qp, precision)
    if key not in _builds:
        out = tmp_path_factory.mktemp(f"{name}_{qp}_{precision}")
        prefix = f"{name}_{qp[:3]}{'_f' if precision == 'float' else ''}"
        if key == ("paper_input", "riccati", "double"):
            assert cli.main(["build", name, "--backend", "rti", "--qp", "riccati", "--name", prefix, "--out", str(out),
                             "--no-validate"]) == 0
            _builds[key] = Built(out / prefix, prefix)
        else:
            b = backends.build(problem_of(name), "rti", out, prefix=prefix, options={"qp": qp}, precision=precision)
            _builds[key] = Built(b.directory, b.prefix)
    return _builds[key]


def test_the_build_is_the_stage_functions_and_the_qp_core(tmp_path_factory, tmp_path, paper_input):
    """No OSQP in a riccati build; the QP core and the stage functions are in it, the header is the
    rti API; the generated functions' C (stage functions, estimator, sensing, fallback rows) is the same
    for every N: only the controller's data in the glue grows."""
    d, prefix = build(tmp_path_factory, "paper_input", "riccati")
    assert not (d / "osqp").exists()
    for f in ("pacgen_qp.h", f"{prefix}_st_stages.c", f"lib{prefix}.so", f"lib{prefix}.a"):
        assert (d / f).is_file(), f
    meta = json.loads((d / "problem.json").read_text())
    assert meta["backend"] == "rti" and meta["qp"] == "riccati" and meta["rti"]["iterations"] == 1
    header = (d / f"{prefix}.h").read_text()
    assert f"int {prefix}_rti_set_iterations(" in header and f"void {prefix}_rti_timing(" in header
    texts = []
    for n in (5, 20):
        b = backends.build(paper_input.replace(horizon=n), "rti", tmp_path / f"N{n}", prefix="pi", compile=False,
                           options={"qp": "riccati"})
        texts.append([(b.directory / f).read_text() for f in ("pi_st_stages.c", "pi_casadi.c")])
    assert texts[0] == texts[1]


@pytest.mark.parametrize("name", CASES)
def test_inputs_agree_with_osqp_and_ipopt(tmp_path_factory, name):
    """First input within 1e-3 of IPOPT's (a converged start-up); the closed loop, from the same
    noise, within 1e-3 of the OSQP controller's at every step, with usable statuses only and at most
    rti_max_qps QPs per step after the start-up (the further QPs of a large step)."""
    p = problem_of(name)
    ric = runtime.load_controller(build(tmp_path_factory, name, "riccati").directory)
    osq = runtime.load_controller(build(tmp_path_factory, name, "osqp").directory)
    a, b = ric.solve(p.x0, p.mu0, p.Sigma0), ReferenceController(p).solve(p.x0, p.mu0, p.Sigma0)
    assert a.status == b.status == st.OK, (a, b)
    assert np.max(np.abs(a.u - b.u)) <= 1e-3, (a.u, b.u)
    assert 1 <= a.iterations <= codegen_rti.DEFAULTS["startup_iterations"]
    noise = Noise.draw(p, p.steps, p.seed)
    tr_r, tr_o = (simulate(p, c, steps=p.steps, noise=noise) for c in (ric, osq))   # simulate resets
    assert set(tr_r.status.tolist()) <= USABLE, tr_r.status
    assert np.all(tr_r.iterations[1:] >= 1)
    assert np.all(tr_r.iterations[1:] <= codegen_rti.DEFAULTS["rti_max_qps"])
    assert np.all(tr_r.u >= p.u_min - 1e-9) and np.all(tr_r.u <= p.u_max + 1e-9)
    assert np.max(np.abs(tr_r.u - tr_o.u)) <= 1e-3
    assert tr_r.violations <= tr_o.violations


@pytest.mark.parametrize("name", ["paper_input", "family_6"])
def test_validate_closed_loop_rule(tmp_path_factory, name):
    """validate's rule of the rti backend (backends.REGISTRY["rti"].closed_loop) against IPOPT's
    closed loop: chance constraints, final state and Sigma, cost."""
    p = problem_of(name)
    c = runtime.load_controller(build(tmp_path_factory, name, "riccati").directory)
    rep = validate.validate_backend(p, c, validate.reference_runs(p, p.steps, 1))
    rule = backends.REGISTRY["rti"].closed_loop
    assert rep.passed, rep.extra
    assert rep.extra["final_state_error"] <= rule.final_tolerance and rep.extra["cost_increase"] <= rule.cost_margin
    assert all(int(k) in USABLE for k in rep.statuses), rep.statuses


def test_an_infeasible_linearization_is_solved_elastic(tmp_path_factory, paper_input):
    """From states where every admissible input leaves the state bounds (12) at the next stage (a
    closed form from A, B and the bounds: the dynamics (8b) are linear, so each QP's linearization
    has no point either), the rti does not fall back: the elastic QP's plan, reported as
    ITERATION_LIMIT with SLACK_USED, with its first input within the input bounds (12), from a
    fresh controller (start-up) and over the steps that follow, within the solve budget and the
    header's QP count."""
    p = paper_input
    d = build(tmp_path_factory, "paper_input", "riccati").directory
    meta = json.loads((d / "problem.json").read_text())
    c = runtime.load_controller(d)
    rng = np.random.default_rng(7)
    states = np.column_stack([rng.uniform(-10, 10, 400), rng.uniform(-10, 10, 400)])
    # the least and the largest next state over the input box, per coordinate
    lo = states @ p.A.T + np.minimum(p.B * p.u_min, p.B * p.u_max).sum(axis=1)
    hi = states @ p.A.T + np.maximum(p.B * p.u_min, p.B * p.u_max).sum(axis=1)
    infeasible = states[((lo > p.x_max) | (hi < p.x_min)).any(axis=1)][:6]
    assert len(infeasible) == 6
    for x in infeasible:
        c.reset()
        for _ in range(3):
            r = c.solve(x, p.mu0, p.Sigma0)
            assert r.status == st.ITERATION_LIMIT and r.detail == st.DETAIL_SLACK_USED, (x, r)
            assert np.all(r.u >= p.u_min - 1e-6) and np.all(r.u <= p.u_max + 1e-6), (x, r.u)
            assert 0 < r.budget_used <= meta["rti"]["budget"] and r.iterations <= meta["solve_bound"]["qps"]
            assert np.isnan(r.kkt_residual) and np.isnan(r.violation)   # the rti does not measure them


def test_an_elastic_step_keeps_the_first_stage_rows_where_an_input_can(tmp_path_factory, paper_input):
    """Where the horizon's linearization has no point but some admissible input keeps x_1 within
    the state bounds (12) (a closed form from A, B and the bounds), the elastic plan's first input
    is projected onto the first-stage rows, as a fallback's is: the next state is within (12)."""
    p = paper_input
    c = runtime.load_controller(build(tmp_path_factory, "paper_input", "riccati").directory)
    rng = np.random.default_rng(3)
    states = np.column_stack([rng.uniform(-12, 12, 3000), rng.uniform(-12, 12, 3000)])
    lo = states @ p.A.T + np.minimum(p.B * p.u_min, p.B * p.u_max).sum(axis=1)
    hi = states @ p.A.T + np.maximum(p.B * p.u_min, p.B * p.u_max).sum(axis=1)
    elastic, outside = 0, []
    for x in states[~((lo > p.x_max) | (hi < p.x_min)).any(axis=1)]:
        c.reset()
        r = c.solve(x, p.mu0, p.Sigma0)
        if r.detail != st.DETAIL_SLACK_USED:
            continue
        elastic += 1
        x1 = p.A @ x + p.B @ r.u
        if np.any(x1 > p.x_max + 1e-6) or np.any(x1 < p.x_min - 1e-6):
            outside.append((x, r.u, x1))
    assert elastic >= 100 and not outside, (elastic, outside[:3])


def test_two_workspaces_interleaved(tmp_path_factory, paper_kalman):
    """Two workspaces of one library stepped alternately give bit for bit what each gives alone:
    every mutable byte is in the workspace."""
    d = build(tmp_path_factory, "paper_kalman", "riccati").directory
    pgbuild.interleaved_bit_identical(lambda: runtime.load_controller(d), paper_kalman, USABLE)



def test_workspace_moved_between_steps(tmp_path_factory, paper_kalman):
    """A workspace copied to another address between two steps (its bytes only: no pointer into it
    outlives a call) goes on solving: the QP core's block is laid out anew there, and the inputs stay
    within 1e-3 of the workspace left in place, with usable statuses."""
    p = paper_kalman
    d = build(tmp_path_factory, "paper_kalman", "riccati").directory
    fixed, moving = runtime.load_controller(d), runtime.load_controller(d)
    for k in range(12):
        x = p.x0 + 0.01 * k
        if k % 3 == 1:   # the bytes to a fresh buffer, 8 bytes off its start every other time
            buf = moving.ffi.new("double[]", moving.workspace_size // 8 + 2)
            dst = moving.ffi.cast(f"{moving.prefix}_workspace *", buf + k % 2)
            moving.ffi.memmove(dst, moving.ws, moving.workspace_size)
            moving._ws, moving.ws = buf, dst
        a, b = fixed.solve(x, p.mu0, p.Sigma0), moving.solve(x, p.mu0, p.Sigma0)
        assert a.status in USABLE and b.status in USABLE
        assert np.max(np.abs(a.u - b.u)) <= 1e-3, (k, a.u, b.u)

def test_no_heap_allocation(tmp_path_factory, tmp_path, paper_input):
    """tests/c/alloc_count.c with -DPG_RTI: no heap allocation in P_init and in 40 closed-loop steps
    (fallback cases and P_rti_set_iterations included); no step falls back; x1 reaches r^x."""
    d, prefix = build(tmp_path_factory, "paper_input", "riccati")
    steps = pgbuild.alloc_count(tmp_path, Built(d, prefix), paper_input, steps=40, flags=["-DPG_RTI"])
    assert all(int(s[2]) >= 0 for s in steps), steps
    assert abs(float(steps[-1][3]) - paper_input.r_x[0]) < 1e-2
    assert all(float(s[-1]) > 0 for s in steps)             # P_rti_timing: the QP core's time


def test_bad_inputs_under_sanitizer(tmp_path_factory, tmp_path, paper_input):
    """tests/c/robust.c with -DPG_RTI under AddressSanitizer + UBSan: the cases and status ranges of
    the OSQP controller's test (test_rti.rti_robust_cases), the same public API."""
    from test_rti import rti_robust_cases

    pgbuild.robust_sanitized(tmp_path, build(tmp_path_factory, "paper_input", "riccati"), paper_input,
                             rti_robust_cases(paper_input), flags=["-DPG_RTI"])


def test_float(tmp_path_factory, paper_kalman):
    """--float: the first input within 1e-3 of IPOPT's, a closed loop of usable statuses within the
    float tolerance of validate's rule of the double controller's final state."""
    p = paper_kalman
    c = runtime.load_controller(build(tmp_path_factory, "paper_kalman", "riccati", "float").directory)
    assert c.meta["real"] == "float"
    a, b = c.solve(p.x0, p.mu0, p.Sigma0), ReferenceController(p).solve(p.x0, p.mu0, p.Sigma0)
    assert a.status == st.OK and np.max(np.abs(a.u - b.u)) <= 1e-3, (a.u, b.u)
    noise = Noise.draw(p, p.steps, p.seed)
    tr = simulate(p, c, steps=p.steps, noise=noise)
    ref = simulate(p, runtime.load_controller(build(tmp_path_factory, "paper_kalman", "riccati").directory),
                   steps=p.steps, noise=noise)
    assert set(tr.status.tolist()) <= USABLE
    assert np.max(np.abs(tr.x[-1] - ref.x[-1])) <= backends.REGISTRY["rti"].closed_loop.final_tolerance


def test_rho_prox_reaches_the_riccati_c(tmp_path, paper_input):
    """The riccati build's own proximal weight is used unless rho_prox is set, and a set rho_prox
    reaches its generated C (an option that did not would be a silent no-op)."""
    p = paper_input
    base = backends.build(p, "rti", tmp_path / "base", compile=False, options={"qp": "riccati"})
    changed = backends.build(p, "rti", tmp_path / "changed", compile=False, options={"qp": "riccati", "rho_prox": 0.3})
    info = [json.loads((b.directory / "problem.json").read_text())["rti"]["rho_prox"] for b in (base, changed)]
    assert info == [riccati_rti.RICCATI_DEFAULTS["riccati_rho_prox"], 0.3]
    assert (base.directory / "paper_input_rti.c").read_text() != (changed.directory / "paper_input_rti.c").read_text()

def test_the_qp_option_is_checked(tmp_path, capsys, paper_input):
    """An unknown --qp is refused naming it (exit 2); so are options the riccati QP does not have."""
    with pytest.raises(SpecError, match="--qp"):
        codegen_rti.RtiOptions.make(qp="qpoases")
    with pytest.raises(SpecError, match="--qp"):
        codegen_rti.RtiOptions.make(qp="riccati", slack_penalty=10.0)
    assert codegen_rti.RtiOptions.make()["qp"] == codegen_rti.QP_SOLVERS[0] == "riccati"   # the default
    code = cli.main(["build", "paper_input", "--backend", "rti", "--qp", "qpoases", "--out", str(tmp_path),
                     "--no-validate"])
    err = capsys.readouterr().err
    assert code == 2 and "--qp" in err and "qpoases" in err
    assert not any(tmp_path.iterdir())
