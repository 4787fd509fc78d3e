"""The solve budget of every controller: hard but valid inputs stop within it (counted in its units, not
timed), the result is the best admissible plan so far or the fallback, and the budget is set at build
time (`pacgen build --budget`, the backend option) and at run time (P_set_budget).

The reproducers: on paper_state, x = (10.1, 0) with the nominal estimate and x = (0.77, 1.54) with
mu_e = (3.2, 0) kept one nlp solve busy for seconds (tens of thousands of KKT factorizations in
qrqp) and one rti solve for 60 QPs; a far-away reference on paper_input (now rejected by
P_set_reference, tests/test_hostile.py).
"""

from __future__ import annotations

import json

import numpy as np
import pgbuild
import pytest
from test_rti import rti_build

import pacgen
from pacgen import backends, cli
from pacgen.analysis.simulate import simulate
from pacgen.backends import nlp, rti
from pacgen.controllers import reference
from pacgen.controllers import status as st
from pacgen.errors import SpecError

HARD = [((10.1, 0.0), None), ((0.77, 1.54), (3.2, 0.0))]


@pytest.fixture(scope="module")
def state_nlp(tmp_path_factory):
    return pacgen.load_controller(pgbuild.build(tmp_path_factory, "paper_state").directory)


@pytest.fixture(scope="module")
def state_rti(tmp_path_factory):
    return pacgen.load_controller(rti_build(tmp_path_factory, "paper_state").directory)


def hard_solves(p, c):
    for x, mu in HARD:
        c.reset()
        yield c.solve(np.array(x), np.array(p.mu0 if mu is None else mu), p.Sigma0)


def assert_safe(p, r):
    assert np.all(np.isfinite(r.u)) and np.all(r.u >= p.u_min) and np.all(r.u <= p.u_max), r
    assert r.status in (st.OK, st.ITERATION_LIMIT, st.TERMINAL_RELAXED) or r.status in (
        st.SOLVER_FAILED, st.SOLVER_FAILED + st.TERMINAL_OFFSET), r


# why a solve that does not converge stopped: on the budget, or (nlp) on a QP its solver proves
# infeasible before spending it; which of them a hard state meets depends on the active-set path,
# which differs between CPUs; (rti) the elastic QP's plan where every strict QP failed
STOP_REASONS = (st.DETAIL_NONE, st.DETAIL_ITERATION_LIMIT, st.DETAIL_INFEASIBLE, st.DETAIL_TERMINAL_RELAXED,
                st.DETAIL_SLACK_USED)


@pytest.mark.parametrize("backend", ["nlp", "rti"])
def test_hard_states_stop_within_the_default_budget(backend, state_nlp, state_rti, paper_state):
    """The hard states, cold and warm from the previous plan, stop within the default budget
    with a safe input and a reason from STOP_REASONS (without a budget they take tens of
    thousands of factorizations or ADMM iterations on some CPUs)."""
    c = state_nlp if backend == "nlp" else state_rti
    default = backends.get(backend).budget()
    assert c.meta.get("sqp_options", c.meta.get("rti", {}))["budget"] == default
    results = list(hard_solves(paper_state, c))
    results.append(c.solve(np.array([0.77, 1.54]), np.array([3.2, 0.0]), paper_state.Sigma0))  # warm
    for r in results:
        assert_safe(paper_state, r)
        assert 0 < r.budget_used <= default, r
        assert r.detail in STOP_REASONS, r
        assert r.status >= 0 or r.detail != st.DETAIL_NONE, r              # a fallback says why


@pytest.mark.parametrize("backend, budget", [("nlp", 40), ("nlp", 700), ("rti", 30), ("rti", 500)])
def test_run_time_budget_bounds_every_solve(backend, budget, state_nlp, state_rti, paper_state):
    """P_set_budget: every solve of the hard states and of a short closed loop within it."""
    p, c = paper_state, (state_nlp if backend == "nlp" else state_rti)
    assert c.set_budget(budget) == st.OK
    try:
        for r in hard_solves(p, c):
            assert_safe(p, r)
            assert r.budget_used <= budget, r
        traj = simulate(p, c, steps=8, seed=0)
        assert max(r.budget_used for r in traj.plans) <= budget
        for r in traj.plans:
            assert_safe(p, r)
    finally:
        default = backends.get(backend).budget()
        assert c.set_budget(default) == st.OK


@pytest.mark.parametrize("backend", ["nlp", "rti"])
def test_set_budget_range(backend, state_nlp, state_rti):
    c = state_nlp if backend == "nlp" else state_rti
    top = nlp.BUDGET_MAX if backend == "nlp" else rti.BUDGET_MAX
    for bad in (0, -1, top + 1, 2**31 - 1, -(2**31)):
        assert c.set_budget(bad) == st.INVALID_ARGUMENT, bad
    assert c.set_budget(top) == st.OK
    assert c.set_budget(1) == st.OK
    r = c.solve(np.zeros(2), c.meta["problem"]["mu0"], np.array(c.meta["problem"]["Sigma0"]))
    assert r.budget_used <= 1 and np.all(np.isfinite(r.u))
    default = backends.get(backend).budget()
    assert c.set_budget(default) == st.OK


def test_reference_budget_counts_ipopt_iterations(paper_state):
    p = paper_state
    ref = reference.ReferenceController(p, budget=30)
    for r in hard_solves(p, ref):
        assert_safe(p, r)
        assert r.budget_used <= 30, r
    ref.reset()
    nominal = ref.solve(p.x0, p.mu0, p.Sigma0)
    assert nominal.status == st.OK and 0 < nominal.budget_used <= 30
    for bad in (0, True, 1.5, reference.BUDGET_MAX + 1):
        with pytest.raises(SpecError, match="budget"):
            reference.ReferenceController(p, budget=bad)


def test_build_budget_option(tmp_path, paper_input):
    """--budget of every variant of both backends reaches the header, in the variant's unit."""
    for backend, variant in ((b.name, v) for b in backends.REGISTRY.values() for v in b.variants()):
        b = backends.get(backend)
        built = backends.build(paper_input, backend, tmp_path / variant, compile=False,
                               options={"budget": 500, b.variant_key: variant})
        header = (built.directory / f"{built.prefix}.h").read_text()
        assert f"#define {built.prefix}_BUDGET 500\n" in header and b.budget_unit(variant) in header
        meta = json.loads((built.directory / "problem.json").read_text())
        assert meta["sqp_options" if backend == "nlp" else "rti"]["budget"] == 500
        with pytest.raises(SpecError, match="budget"):
            backends.build(paper_input, backend, tmp_path / "bad", compile=False, options={"budget": 0})


def test_cli_budget_flag(tmp_path, capsys):
    assert cli.main(["build", "paper_input", "--budget", "0", "--out", str(tmp_path)]) == 2
    assert "--budget" in capsys.readouterr().err
