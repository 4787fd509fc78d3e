"""pacgen validate: steps where the C and IPOPT differ judged on the OCP (8) itself, verdicts that
do not depend on --steps, and a printed verdict that names the criterion that decided it."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pgbuild
import pytest

from pacgen import backends, cli, design
from pacgen.analysis import candidates, validate
from pacgen.controllers import status as st
from pacgen.controllers.result import SolveResult
from pacgen.ocp import OCP

STEP = 2     # a replayed step of paper_input's reference loop with an active input bound in its plan


@pytest.fixture(scope="module")
def judged():
    """paper_input's judge, its reference loop and the parameters (8i) of step STEP."""
    p = pgbuild.problem("paper_input")
    noise, ref = pgbuild.reference_run("paper_input")
    judge = candidates.Judge(OCP(p, design.terminal(p)))
    return p, noise, ref, judge, validate.step_params(judge, ref, STEP, p)


def worse_plan(judge, plan, prm):
    """A feasible plan of higher V_N than the optimum ``plan``: a step towards the terminal
    controller's rollout (a feasible start), kept only where it stays feasible."""
    other = judge.ocp.unpack(judge.ocp.forward_guess(prm), prm)["u"]
    for t in (0.3, 0.1, 0.03, 0.01):
        mix = (1 - t) * plan + t * other
        if judge.evaluate(mix, prm, resolve=False).rank == 0:
            return mix
    return plan + 1e-3 * np.sign(other - plan)


def test_the_comparison_has_known_answers(judged):
    """The reference's own plan against itself is equivalent, feasible and a KKT point; a perturbed
    plan is C worse (feasible with a higher V_N, or infeasible), and with the roles swapped the
    reference is worse; IPOPT re-solved from the perturbed plan gets back to the optimum."""
    _, _, ref, judge, prm = judged
    plan = ref.plans[STEP].plan_u
    same = judge.compare(plan, plan, prm)
    assert same.verdict == candidates.EQUIVALENT and same.c.rank == 0, same
    assert same.c.objective == pytest.approx(ref.plans[STEP].cost, rel=1e-9)
    assert same.c.kkt < 1e-5, same.c
    bad = worse_plan(judge, plan, prm)
    worse = judge.compare(bad, plan, prm)
    assert worse.verdict == candidates.C_WORSE, worse
    assert worse.c.rank > 0 or worse.c.objective > worse.reference.objective
    assert worse.c.kkt > 10 * same.c.kkt
    assert worse.c.resolved_objective == pytest.approx(ref.plans[STEP].cost, rel=1e-6)
    assert judge.compare(plan, bad, prm).verdict == candidates.REFERENCE_WORSE


def test_decide_orders_feasibility_before_the_objective():
    """A plan feasible on (8) beats one feasible only without (8h), whatever their objectives; of
    equal feasibility the lower V_N wins beyond the tolerance, within it they tie."""
    e = candidates.Evaluation
    strict, relaxed = e(10.0, 0.0, 0.0, 0.0), e(1.0, 0.5, 0.0, 0.0)
    assert candidates.decide(strict, relaxed)[0] == candidates.REFERENCE_WORSE
    assert candidates.decide(relaxed, strict)[0] == candidates.C_WORSE
    tie = e(10.0 * (1 + 0.1 * candidates.OBJECTIVE_TOLERANCE), 0.0, 0.0, 0.0)
    assert candidates.decide(tie, strict)[0] == candidates.EQUIVALENT
    assert candidates.decide(e(10.1, 0.0, 0.0, 0.0), strict)[0] == candidates.C_WORSE


class _Replayer:
    """A stand-in C controller: the reference's inputs and plans, or the given ones at some steps."""

    backend, meta, label = "nlp", {}, "nlp (test)"

    def __init__(self, problem, ref, plans: dict):
        self.problem, self.ref, self.plans, self.k = problem, ref, plans, 0
        self.r_x, self.r_u = problem.r_x, problem.r_u

    def reset(self):
        self.k = 0

    def solve(self, x, mu, Sigma):
        k, self.k = self.k % self.ref.u.shape[0], self.k + 1
        plan = self.plans.get(k, self.ref.plans[k].plan_u)
        return SolveResult(u=plan[0].copy(), status=st.OK, iterations=1, cost=0.0, solve_time_s=0.0, plan_u=plan)


def test_a_worse_reference_is_reported_and_does_not_fail_the_c(judged):
    """A step where the C's plan is worse on (8) fails validate, and the verdict says so; the same
    difference where the reference's plan is the worse one (its IPOPT stopped short) passes, is
    counted as "reference worse" and named in the verdict; either way max |du| is the raw one."""
    p, noise, ref, judge, prm = judged
    plan = ref.plans[STEP].plan_u
    bad = worse_plan(judge, plan, prm)
    c_bad = validate.validate_backend(p, _Replayer(p, ref, {STEP: bad}), [(noise, ref)], judge=judge)
    assert not c_bad.passed and c_bad.extra["decided_by"] == "du" and c_bad.extra["judged"]["C worse"] == 1
    assert c_bad.verdict_text.startswith("FAIL: max |du|") and "worse on the OCP (8)" in c_bad.verdict_text
    plans = [dataclasses.replace(r) for r in ref.plans]
    plans[STEP] = dataclasses.replace(plans[STEP], u=bad[0].copy(), plan_u=bad)
    u = ref.u.copy()
    u[STEP] = bad[0]
    short_ref = dataclasses.replace(ref, u=u, plans=plans)
    rep = validate.validate_backend(p, _Replayer(p, ref, {}), [(noise, short_ref)], judge=judge)
    assert rep.passed and rep.extra["judged"]["reference worse"] == 1 and rep.max_abs_du > rep.extra["tolerance_du"]
    assert rep.verdict_text.startswith("PASS") and "1 reference worse" in rep.verdict_text
    # one figure per set of steps, each labelled: the raw max |du| is the excused step's
    counted = f"max |du| = {rep.extra['max_abs_du_counted']:.2e} <= "
    assert counted in rep.verdict_text and f"on the {rep.steps - 1} other step(s)" in rep.verdict_text
    assert f"1 step(s) differ by up to {rep.max_abs_du:.2e}" in rep.verdict_text, rep.verdict_text
    step = next(j for j in rep.to_dict()["judged_steps"] if j["step"] == STEP)
    assert step["verdict"] == "reference worse" and step["c"]["objective"] < step["reference"]["objective"]


def test_a_reference_that_fell_back_where_the_c_solved_is_the_worse_one(judged):
    """Where IPOPT fell back and the C solved with a feasible plan, the step is "reference worse",
    not a C failure, and so is the next step where both fall back, each to its own plan."""
    p, noise, ref, judge, prm = judged
    other = judge.ocp.unpack(judge.ocp.forward_guess(prm), prm)["u"]
    plans = [dataclasses.replace(r) for r in ref.plans]
    plans[STEP] = dataclasses.replace(plans[STEP], u=other[0].copy(), plan_u=None, status=st.SOLVER_FAILED)
    u, status = ref.u.copy(), ref.status.copy()
    u[STEP], status[STEP] = other[0], st.SOLVER_FAILED
    u[STEP + 1], status[STEP + 1] = other[1], st.SOLVER_FAILED
    failed_ref = dataclasses.replace(ref, u=u, status=status, plans=plans)

    class FallsBackNext(_Replayer):
        def solve(self, x, mu, Sigma):
            res = super().solve(x, mu, Sigma)
            if self.k - 1 == STEP + 1:     # both fall back here: the C to its own plan's u_1
                return dataclasses.replace(res, u=self.ref.plans[STEP].plan_u[1].copy(), status=st.SOLVER_FAILED,
                                           plan_u=None)
            return res

    rep = validate.validate_backend(p, FallsBackNext(p, ref, {}), [(noise, failed_ref)], judge=judge)
    verdicts = {j["step"]: j["verdict"] for j in rep.to_dict()["judged_steps"]}
    assert verdicts == {STEP: "reference worse", STEP + 1: "reference worse"}, rep.to_dict()["judged_steps"]
    assert rep.passed and rep.extra["fallback_where_reference_solved"] == 0, rep.verdict_text


def test_a_run_of_k_steps_is_the_start_of_a_longer_one(paper_input):
    """validate's noise is drawn step by step: the reference loop of 5 steps is the first 5 steps
    of the 9-step loop (the default draws of different lengths are different scenarios)."""
    (_, a), = validate.reference_runs(paper_input, 5, 1)
    (_, b), = validate.reference_runs(paper_input, 9, 1)
    assert np.array_equal(a.x, b.x[:6]) and np.array_equal(a.u, b.u[:5]) and np.array_equal(a.Sigma, b.Sigma[:6])


@pytest.mark.parametrize("seed", [1, 9])
def test_verdicts_do_not_change_with_the_step_count_on_family_draws(tmp_path, seed):
    """On small draws of the random family, the nlp (stage) verdict of validate and its deciding
    criterion are the same at 5, 10 and 15 steps."""
    p = pgbuild.problem_of(f"family_{seed}")
    built = backends.build(p, "nlp", tmp_path, options={"solver": "stage"})
    from pacgen.controllers.cffi_loader import load_controller
    c = load_controller(built.directory)
    verdicts = {}
    for steps in (5, 10, 15):
        rep = validate.validate_backend(p, c, validate.reference_runs(p, steps, 1))
        verdicts[steps] = (rep.passed, rep.extra["decided_by"])
    assert len(set(verdicts.values())) == 1, verdicts


def test_cli_names_the_criterion_that_decided(capsys):
    """The first line per backend is its verdict with the deciding criterion: with a budget too
    small to solve, rti fails on its fallbacks where IPOPT solved (not on a |du| line); the JSON
    carries the same verdict, the criterion's name and every criterion."""
    args = ["validate", "paper_input", "--backend", "rti", "--qp", "riccati", "--budget", "1", "--steps", "3"]
    assert cli.main(args) == 1
    first = capsys.readouterr().out.splitlines()[0]
    assert re.fullmatch(r"rti \(riccati\): FAIL: \d+ fallback\(s\) where IPOPT solved", first), first
    assert cli.main(args + ["--json"]) == 1
    rep, = json.loads(capsys.readouterr().out)["backends"]
    assert rep["decided_by"] == "fallback_where_reference_solved" and rep["verdict"] == first.split(": ", 1)[1]
    assert {c["name"] for c in rep["criteria"]} >= {"fallback_where_reference_solved", "du", "cost_increase"}
