"""Detail codes: every failed (or warned) solve says why, in the reference and in both C backends.

pacgen.status.DETAILS is the one table; the C header's P_DETAIL_* macros and P_detail_message are
generated from it, so the texts are compared here for every code. Each detail a backend can
reach is provoked: invalid inputs, an infeasible state (an infeasible QP in the SQP and in the
rti backend, IPOPT's local infeasibility), an overflowing state (NaN/Inf evaluations), an
iteration limit forced by a build option, a step-size limit, the terminal-set relaxation, the
eigen-clip convexification failure of tests/specs/lane_keeping.toml, and the rti slacks.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "c"))
import pgbuild  # noqa: E402

import pacgen  # noqa: E402
from pacgen import backends  # noqa: E402
from pacgen.controllers import status as st  # noqa: E402
from pacgen.controllers.reference import ReferenceController  # noqa: E402
from pacgen.problem import spec  # noqa: E402

LANE_KEEPING = Path(__file__).resolve().parent / "specs" / "lane_keeping.toml"
FAR = np.array([9.9, 9.9])          # x1 > 10 at j = 1 whatever the input: (12) cannot hold
HUGE = np.array([1e308, -1e308])    # the problem functions overflow


@pytest.fixture(scope="module")
def problem():
    return pgbuild.problem("paper_input")


@pytest.fixture(scope="module")
def nlp(tmp_path_factory):
    return pacgen.load_controller(pgbuild.build(tmp_path_factory, "paper_input").directory)


@pytest.fixture(scope="module")
def rti(tmp_path_factory, problem):
    return pacgen.load_controller(backends.build(problem, "rti", tmp_path_factory.mktemp("detail_rti")).directory)


def solve(ctrl, x, problem, Sigma=None):
    ctrl.reset()
    return ctrl.solve(np.asarray(x, float), problem.mu0, problem.Sigma0 if Sigma is None else Sigma)


# ----------------------------------------------------------------------------- the table

def test_table_is_complete():
    codes = sorted(st.DETAILS)
    assert codes == list(range(len(codes))) and codes[0] == st.DETAIL_NONE
    names = [st.DETAILS[c][0] for c in codes]
    assert len(set(names)) == len(names)
    for c in codes:
        name, text = st.DETAILS[c]
        assert getattr(st, "DETAIL_" + name) == c and st.detail_name(c) == name
        assert text and '"' not in text and "\\" not in text          # a plain C string literal
    assert st.detail_message(99) == "unknown detail" and st.detail_name(-1) == "UNKNOWN"
    assert st.ipopt_detail("Solve_Succeeded") == st.DETAIL_NONE
    assert st.ipopt_detail("Infeasible_Problem_Detected") == st.DETAIL_INFEASIBLE
    assert st.ipopt_detail("Search_Direction_Becomes_Too_Small") == st.DETAIL_STEP_TOO_SMALL
    assert st.ipopt_detail("Restoration_Failed") == st.DETAIL_STEP_TOO_SMALL
    assert st.ipopt_detail("Maximum_Iterations_Exceeded") == st.DETAIL_ITERATION_LIMIT
    assert st.ipopt_detail("Invalid_Number_Detected") == st.DETAIL_NONFINITE_EVAL
    assert st.ipopt_detail("Not_Enough_Degrees_Of_Freedom") == st.DETAIL_SOLVER_ERROR


@pytest.mark.parametrize("backend", ["nlp", "rti"])
def test_c_texts_and_macros_are_the_table(backend, nlp, rti):
    ctrl = {"nlp": nlp, "rti": rti}[backend]
    for code in range(-3, len(st.DETAILS) + 3):
        assert ctrl.detail_message(code) == st.detail_message(code), code
    text = (ctrl.directory / f"{ctrl.prefix}.h").read_text()
    macros = {m[1]: int(m[2]) for m in re.finditer(rf"#define {ctrl.prefix}_DETAIL_(\w+)\s+(-?\d+)", text)}
    assert macros == {name: c for c, (name, _) in st.DETAILS.items()}
    assert re.search(r"int status;\s*/\*[^*]*\*/\s*int detail;", text)


# ----------------------------------------------------------------------------- the reference (IPOPT)

@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy overflows on the huge state, as intended
def test_reference_details(ctrl_input, problem):
    p = problem
    assert solve(ctrl_input, p.x0, p).detail == st.DETAIL_NONE
    bad = solve(ctrl_input, [np.nan, 0.0], p)
    assert bad.status == st.NONFINITE_INPUT + st.TERMINAL_OFFSET and bad.detail == st.DETAIL_INVALID_INPUT
    res = solve(ctrl_input, FAR, p)
    assert res.status == st.SOLVER_FAILED + st.TERMINAL_OFFSET
    assert res.detail == st.DETAIL_INFEASIBLE and res.solver_status == "Infeasible_Problem_Detected"
    assert "infeasible" in res.detail_message
    res = solve(ctrl_input, HUGE, p)
    assert res.status < 0 and res.detail == st.DETAIL_NONFINITE_EVAL
    ctrl_input.reset()


def test_reference_forced_iteration_limit(problem):
    ctrl = ReferenceController(problem, ipopt_options={"ipopt.max_iter": 2})
    res = ctrl.solve(problem.x0, problem.mu0, problem.Sigma0)
    assert res.status in (st.ITERATION_LIMIT, st.SOLVER_FAILED + st.TERMINAL_OFFSET)
    assert res.detail == st.DETAIL_ITERATION_LIMIT, (res.status, res.solver_status)


# ----------------------------------------------------------------------------- nlp backend

def test_nlp_details(nlp, problem):
    p = problem
    ok = solve(nlp, p.x0, p)
    assert ok.status == st.OK and ok.detail == st.DETAIL_NONE
    bad = solve(nlp, [np.nan, 0.0], p)
    assert bad.status == st.NONFINITE_INPUT + st.TERMINAL_OFFSET and bad.detail == st.DETAIL_INVALID_INPUT
    res = solve(nlp, p.x0, p, Sigma=np.array([[1.0, 3.0], [3.0, 1.0]]))
    assert res.status == st.SIGMA_INDEFINITE + st.TERMINAL_OFFSET and res.detail == st.DETAIL_INVALID_INPUT
    res = solve(nlp, FAR, p)   # the SQP's QP has no feasible step
    assert res.status == st.SOLVER_FAILED + st.TERMINAL_OFFSET and res.detail == st.DETAIL_INFEASIBLE
    res = solve(nlp, HUGE, p)
    assert res.status == st.SOLVER_FAILED + st.TERMINAL_OFFSET and res.detail == st.DETAIL_NONFINITE_EVAL
    nlp.reset()


@pytest.mark.parametrize("option,detail", [({"max_iter": 1}, st.DETAIL_ITERATION_LIMIT),
                                           ({"solver": "sqpmethod", "min_step_size": 1e3}, st.DETAIL_STEP_TOO_SMALL)])
def test_nlp_stopped_early(option, detail, problem, tmp_path):
    """One SQP iteration (max_iter = 1), or a step-size floor above every step (an option of the
    whole-problem sqpmethod): from the cold start
    the SQP stops before convergence; usable (status 1) or not (-15), the detail says why."""
    built = backends.build(problem, "nlp", tmp_path, compile=True, options=option)
    res = solve(pacgen.load_controller(built.directory), problem.x0, problem)
    assert res.status in (st.ITERATION_LIMIT, st.SOLVER_FAILED + st.TERMINAL_OFFSET), res
    assert res.detail == detail, res


def test_nlp_eigen_clip_failure_is_reported(tmp_path):
    """CasADi's eigen-clip convexification on the regression spec (docs/nlp.md): the failed
    eigenvalue iteration is reported as CONVEXIFY_FAILED, not as a silent fallback."""
    p = spec.load(str(LANE_KEEPING))
    built = backends.build(p, "nlp", tmp_path, options={"solver": "sqpmethod", "convexify": "eigen-clip"})
    res = pacgen.load_controller(built.directory).solve(p.x0, p.mu0, p.Sigma0)
    assert res.status == st.SOLVER_FAILED + st.TERMINAL_OFFSET
    assert res.detail == st.DETAIL_CONVEXIFY_FAILED


# ----------------------------------------------------------------------------- rti backend

def test_rti_details(rti, problem):
    p = problem
    ok = solve(rti, p.x0, p)
    assert ok.status == st.OK and ok.detail == st.DETAIL_NONE
    bad = solve(rti, p.x0, p, Sigma=np.array([[4.0, 1.0], [0.0, 4.0]]))
    assert bad.status == st.SIGMA_NOT_SYMMETRIC + st.TERMINAL_OFFSET and bad.detail == st.DETAIL_INVALID_INPUT
    # (12) cannot hold: every strict QP is infeasible, the elastic QP's plan is applied (no fallback)
    res = solve(rti, FAR, p)
    assert res.status == st.ITERATION_LIMIT and res.detail == st.DETAIL_SLACK_USED, res
    assert np.all(res.u >= p.u_min) and np.all(res.u <= p.u_max)
    res = solve(rti, HUGE, p)
    assert res.status == st.SOLVER_FAILED + st.TERMINAL_OFFSET and res.detail == st.DETAIL_NONFINITE_EVAL
    rti.reset()


def test_rti_budget_and_slacks(problem, tmp_path):
    """The OSQP rti: a one-iteration ADMM budget (the QPs stop at their cap: ITERATION_LIMIT, usable or not), and
    softened rows (slack_penalty > 0) at an estimate so uncertain that (9) cannot hold at j = 1
    without its slack (SLACK_USED, status 1)."""
    capped = pacgen.load_controller(backends.build(problem, "rti", tmp_path / "capped", options={
        "qp": "osqp", "max_iter": 1, "rti_max_iter": 1, "rti_step_budget": 1, "rti_first_attempt_budget": 1}).directory)
    res = solve(capped, problem.x0, problem)
    assert res.status in (st.ITERATION_LIMIT, st.SOLVER_FAILED + st.TERMINAL_OFFSET), res
    assert res.detail == st.DETAIL_ITERATION_LIMIT, res
    # the start-up at Sigma_e = 100 I needs more ADMM iterations than a budget of 1000 (it stops after 5
    # of its 30 QPs): a larger one for this build
    soft = pacgen.load_controller(backends.build(problem, "rti", tmp_path / "soft",
                                                 options={"qp": "osqp", "slack_penalty": 100.0, "budget": 20000}).directory)
    res = solve(soft, [2.9, 0.0], problem, Sigma=100.0 * np.eye(2))
    assert res.status == st.ITERATION_LIMIT and res.detail == st.DETAIL_SLACK_USED, res
