"""Whether (8) had a feasible point at a fallback step (pacgen.analysis.fallback_points), checked
against independent answers: the IPOPT reference solving the step (a feasible point) and interval
arithmetic on x_1 = A x + B u over the input box (no input keeps x_1 within (12)); the counts in
the Monte Carlo tally, its JSON and the --max-fallback rule that holds only the steps with a
feasible point against the controller."""

from __future__ import annotations

import json

import numpy as np
import pgbuild
import pytest

from pacgen.analysis import montecarlo as mc
from pacgen.analysis import resume
from pacgen.analysis.fallback_points import FEASIBLE, NO_FEASIBLE_POINT, FallbackPoints
from pacgen.analysis.statistics import Tally
from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController
from pacgen.controllers.result import SolveResult

PROBLEMS = ["paper_input", "paper_state", "family_1", "family_4", "family_9"]


def x1_box_excluded(p, x) -> bool:
    """Interval arithmetic: every input of the box U puts some state of x_1 = A x + B u outside
    the state box (12), so no input keeps x_1 admissible."""
    mid, rad = (p.u_max + p.u_min) / 2, (p.u_max - p.u_min) / 2
    centre, spread = p.A @ x + p.B @ mid, np.abs(p.B) @ rad
    return bool(np.any(centre - spread > p.x_max) or np.any(centre + spread < p.x_min))


def far_state(p):
    """A state far beyond the state box, from which x_1 cannot come back within one step."""
    span = np.where(np.isfinite(p.x_max - p.x_min), p.x_max - p.x_min, 1.0)
    return np.where(np.isfinite(p.x_max), p.x_max, 0.0) + 1e3 * (1 + span)


@pytest.mark.parametrize("tightening", ["causal", "predicted"])
@pytest.mark.parametrize("name", PROBLEMS)
def test_the_classification_agrees_with_independent_answers(name, tightening):
    """At x0 with the prior belief IPOPT solves (8), so it has a feasible point; far outside the
    state box interval arithmetic excludes every input, so it has none: the LP finds none, and with
    the causal tightening (rows linear in u_0) that is proven and excuses the step, while with the
    predicted one (rows linearized) it proves nothing and the step is held."""
    p = pgbuild.problem_of(name)
    p = p.replace(options={**p.options, "tightening": tightening})
    points = FallbackPoints(p)
    res = ReferenceController(p).solve(p.x0, p.mu0, p.Sigma0)
    assert res.status in (st.OK, st.TERMINAL_RELAXED)
    assert points.classify(p.x0, p.mu0, p.Sigma0, res.u) == FEASIBLE
    far = far_state(p)
    assert x1_box_excluded(p, far)
    assert points.first_step_input(far, p.mu0, p.Sigma0, np.zeros(p.nu)) is None
    expected = NO_FEASIBLE_POINT if tightening == "causal" else FEASIBLE
    assert points.classify(far, p.mu0, p.Sigma0, np.zeros(p.nu)) == expected


class Runaway:
    """A fake controller that reports a fallback (SOLVER_FAILED) at every step and applies the
    largest input, so the state leaves the box: the first steps have a feasible point, the later
    ones none (interval arithmetic tells which)."""

    name = backend = "runaway"

    def __init__(self, problem):
        self.u = np.array(problem.u_max, float)

    def reset(self):
        pass

    def solve(self, x, mu, Sigma):
        return SolveResult(u=self.u.copy(), status=st.SOLVER_FAILED, iterations=0, cost=0.0, solve_time_s=0.0)


def test_montecarlo_counts_the_fallback_steps_apart(paper_input_causal):
    """A campaign whose every step falls back: each fallback step is classified; the steps the
    interval arithmetic excludes count as without a feasible point, step 0 (x0, the prior) with
    one; the max-fallback check holds only the steps with a feasible point against it (the causal
    tightening: its first-step rows are linear in u_0, so the LP's answer is a proof)."""
    runs, steps = 3, 8
    s = mc.run(paper_input_causal, "runaway", runs=runs, steps=steps, jobs=1, seed=5, factory=Runaway, keep=runs)
    assert s.fallback_steps == runs * steps
    assert s.fallback_feasible_steps + s.fallback_infeasible_steps == s.fallback_steps
    excluded = sum(x1_box_excluded(paper_input_causal, t["x"][k]) for t in s.trajectories.values() for k in range(steps))
    assert 0 < excluded <= s.fallback_infeasible_steps
    assert s.fallback_feasible_steps >= runs          # step 0 of every run: x0 and the prior
    d = json.loads(json.dumps(s.to_dict(per_step=False)))
    assert d["fallback_share"]["no_feasible_point_steps"] == s.fallback_infeasible_steps
    assert d["fallback_share"]["feasible_point_steps"] == s.fallback_feasible_steps
    assert d["fallback_check"]["held_steps"] == s.fallback_feasible_steps


def tally_with(fallbacks: int, without: int, steps: int = 10, runs: int = 10) -> Tally:
    """A tally of ``runs`` runs whose first run falls back at ``fallbacks`` steps, ``without`` of
    them where (8) had no feasible point."""
    t = Tally(steps, 1)
    status = np.zeros((runs, steps), int)
    status[0, :fallbacks] = st.SOLVER_FAILED
    t.add(0, np.zeros((runs, steps + 1, 1), bool), status, np.full((runs, steps), st.DETAIL_INFEASIBLE),
          np.ones(runs), (fallbacks - without, without))
    return t


@pytest.mark.parametrize("without,passed", [(5, True), (3, True), (2, False), (0, False)])
def test_max_fallback_holds_only_the_steps_with_a_feasible_point(without, passed):
    """5 of 100 steps fall back, max-fallback 2 %: the check passes exactly when at most 2 of them
    had a feasible point; the share of all fallback steps is reported unchanged."""
    s = tally_with(5, without).summary(0.05)
    s.max_fallback = 0.02
    assert s.fallback_share["steps_share"] == 0.05
    assert s.fallback_check["held_share"] == (5 - without) / 100
    assert s.fallback_check["no_feasible_point_steps"] == without
    assert s.fallback_passed is passed and s.fallback_check["passed"] is passed


def test_the_counts_survive_a_resume_file(tmp_path):
    t = Tally.from_state(tally_with(5, 3).state())
    assert (t.ints["fallback_feasible_steps"], t.ints["fallback_infeasible_steps"]) == (2, 3)
    assert resume.FORMAT >= 2


def test_validate_classifies_the_fallback_steps_where_ipopt_solved(paper_input, tmp_path):
    """rti with a budget too small to solve falls back where IPOPT solved: IPOPT's plan is a
    feasible point of (8) there, so every such step is classified as having one."""
    from pacgen import backends
    from pacgen.analysis import validate
    from pacgen.controllers.cffi_loader import load_controller

    built = backends.build(paper_input, "rti", tmp_path, options={"qp": "riccati", "budget": 1})
    runs = validate.reference_runs(paper_input, 3, 1)
    rep = validate.validate_backend(paper_input, load_controller(built.directory), runs)
    fp = rep.extra["fallback_points"]
    fell = [r.step for r in rep.replay if r.status < 0]
    solved = [r.step for r in rep.replay if r.status < 0 <= r.reference_status]
    assert solved and fp["feasible_point_steps"] + fp["no_feasible_point_steps"] == len(fell)
    assert set(solved) <= set(fp["feasible_point_at"])
    assert json.loads(json.dumps(rep.to_dict()))["fallback_points"] == fp


def test_batch_and_step_by_step_campaigns_classify_alike(paper_input, tmp_path):
    """A C controller that falls back (rti at a budget too small to solve): the batch campaign
    without trajectories (its fallback runs run again step by step) and the step-by-step one count
    the same fallback steps with and without a feasible point, every fallback step classified."""
    from pacgen import backends

    directory = backends.build(paper_input, "rti", tmp_path, options={"qp": "riccati", "budget": 2}).directory
    kw = dict(runs=12, steps=6, jobs=1, seed=2, directory=directory, keep=0)
    a, b = mc.run(paper_input, "rti", **kw), mc.run(paper_input, "rti", batch=False, **kw)
    assert a.fallback_steps == b.fallback_steps > 0
    assert (a.fallback_feasible_steps, a.fallback_infeasible_steps) == (b.fallback_feasible_steps,
                                                                        b.fallback_infeasible_steps)
    assert a.fallback_feasible_steps + a.fallback_infeasible_steps == a.fallback_steps
