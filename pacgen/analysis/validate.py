"""Validation: the compiled C controllers against the IPOPT reference on the same data.

Two checks per backend and seed: (1) open-loop replay: the C controller is fed exactly the
states and estimates of the reference closed loop, step by step, and its input is compared;
(2) its own closed loop from the same noise draws, compared state by state.

A replayed step whose inputs differ by more than the tolerance is judged on the OCP (8) itself
(``pacgen.analysis.candidates``): the C's plan and IPOPT's are evaluated (objective, constraint
violation, KKT residual) and re-solved by IPOPT. Only a step where the C's plan is worse counts
against the C; a reference that is worse (a local optimum or an early stop of IPOPT) or a tie (a
flat optimum) is reported as such. The verdict names the criterion that decided it.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from pacgen import backends, design
from pacgen.analysis import candidates
from pacgen.analysis.simulate import Noise, simulate
from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController
from pacgen.ocp import OCP
from pacgen.problem.spec import Problem

TIGHT_IPOPT = {"ipopt.tol": 1e-12, "ipopt.bound_relax_factor": 0.0}
# only where the tight solve fails (paper_state: P_c ~ 1e5 scales the cost badly) is the step
# re-solved with IPOPT's acceptable level (1e-9): the other steps keep the tight optimum
RETRY_IPOPT = {**TIGHT_IPOPT, "ipopt.acceptable_tol": 1e-9, "ipopt.acceptable_iter": 3}
DU_TOLERANCE = {name: b.du_tolerance for name, b in backends.REGISTRY.items()}
FLOAT_DU_TOLERANCE = backends.FLOAT_DU_TOLERANCE
CONVERGED = (st.OK, st.TERMINAL_RELAXED)   # reference statuses at which IPOPT met its tolerance


@dataclasses.dataclass
class BackendReport:
    backend: str
    max_abs_du: float
    max_abs_dx_closed_loop: float
    steps: int
    statuses: dict
    passed: bool
    extra: dict = dataclasses.field(default_factory=dict)
    # per replayed step (all runs, in order): reference status, backend status, |du|, detail text
    replay: list = dataclasses.field(default_factory=list)
    # per run: closed-loop cost of the backend's own loop over the reference loop's, minus 1
    cost_increase: list = dataclasses.field(default_factory=list)

    def __repr__(self) -> str:
        """The verdict in one line; the replayed steps stay in the attributes."""
        return (f"BackendReport({self.label}: {'passed' if self.passed else 'FAILED'}, max |du| = {self.max_abs_du:.3g}, "
                f"max |dx| closed loop = {self.max_abs_dx_closed_loop:.3g}, {self.steps} steps)")

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("backend", "max_abs_du", "max_abs_dx_closed_loop", "steps",
                                           "statuses", "passed")}
        d.update(self.extra)
        d["judged_steps"] = [{"step": r.step, "abs_du": r.abs_du, **r.comparison} for r in self.replay if r.comparison]
        d["exit_measures"] = [{"step": r.step, "kkt_residual": r.kkt_residual, "violation": r.violation}
                              for r in self.replay if np.isfinite(r.kkt_residual) and np.isfinite(r.violation)]
        return d

    @property
    def label(self) -> str:
        """The build's name: ``nlp (stage)``, or the backend when the build names no variant."""
        return self.extra.get("label", self.backend)

    @property
    def verdict_text(self) -> str:
        """``PASS: ...`` or ``FAIL: ...`` with the criterion that decided (``decide``)."""
        return self.extra.get("verdict", "PASS" if self.passed else "FAIL")


def reference_runs(problem: Problem, steps: int, seeds: int, reference: ReferenceController | None = None,
                   stepwise: bool = True):
    """Reference closed loops with tight IPOPT settings, with their noise for replay.

    ``stepwise`` (``Noise.draw``): a run of K steps is the start of every longer run, so
    ``--steps K`` and ``--steps K' > K`` replay the same first K steps; without it (the draws of
    ``pacgen simulate``) every step count is another scenario.
    """
    reference = reference or ReferenceController(problem, ipopt_options=TIGHT_IPOPT, retry_options=RETRY_IPOPT)
    runs = []
    for seed in range(seeds):
        noise = Noise.draw(problem, steps, problem.seed + seed, stepwise=stepwise)
        runs.append((noise, simulate(problem, reference, steps=steps, noise=noise)))
    return runs


def du_tolerance(controller, tolerance: float | None = None) -> float:
    """The per-step |du| tolerance of a controller: ``tolerance``, else the float or backend default."""
    if tolerance is not None:
        return tolerance
    if getattr(controller, "meta", {}).get("real") == "float":
        return FLOAT_DU_TOLERANCE
    return DU_TOLERANCE.get(controller.backend, 1e-5)


def step_params(judge: candidates.Judge, ref, k: int, controller) -> np.ndarray:
    """The parameters (8i) of replayed step ``k``: the reference's state and estimate, the
    controller's reference r and Sigma^r (22) at it."""
    r_x = np.asarray(getattr(controller, "r_x", judge.ocp.problem.r_x), float)
    r_u = np.asarray(getattr(controller, "r_u", judge.ocp.problem.r_u), float)
    mu = ref.mu[k] if judge.ocp.model.sensing_uses_xe else ref.mu[0]
    return judge.ocp.pack_params(ref.x[k], ref.mu[k], ref.Sigma[k], r_x, r_u,
                                 judge.ocp.model.sigma_ref(r_x, r_u, mu))


def judge_step(judge: candidates.Judge, ref, k: int, res, controller) -> dict:
    """The OCP (8) verdict of a replayed step where the C solved and the inputs differ: the
    C's plan against the reference's (``candidates.Judge.compare``); where the reference fell
    back, the C's plan alone (better, unless it is infeasible even without (8h)). {} when the C
    reports no plan."""
    if res.plan_u is None:
        return {}
    prm = step_params(judge, ref, k, controller)
    ref_plan = ref.plans[k].plan_u if k < len(ref.plans) and ref.status[k] >= 0 else None
    if ref_plan is None:
        c = judge.evaluate(res.plan_u, prm)
        verdict = candidates.C_WORSE if c.rank == 2 else candidates.REFERENCE_WORSE
        return {"verdict": verdict, "reason": f"the reference fell back; the C's plan is {candidates.RANKS[c.rank]}",
                "c": c.to_dict(), "reference": None}
    return judge.compare(res.plan_u, ref_plan, prm).to_dict()


def validate_backend(problem: Problem, controller, runs, tolerance: float | None = None,
                     judge: candidates.Judge | None = None) -> BackendReport:
    """Compare one C controller with the reference runs.

    Steps whose inputs differ by more than the tolerance, where the C solved, are judged on the
    OCP (8) (``judge``, made on first use); the |du| criterion counts only the agreeing steps and
    those where the C's plan is worse.

    Raises
    ------
    BuildMismatchError
        ``controller`` is a C controller built for another problem (``CController.check``).
    """
    if hasattr(controller, "check") and hasattr(controller, "digest"):
        controller.check(problem)
    du, dx, statuses, details, steps = 0.0, 0.0, Counter(), Counter(), 0
    tol = du_tolerance(controller, tolerance)
    rule = backends.REGISTRY[controller.backend].closed_loop if controller.backend in backends.REGISTRY else None
    judging = rule is None or rule_iterations(controller) >= rule.du_iterations   # is |du| a criterion?
    pairs = []
    replay, cost_increase = [], []
    for noise, ref in runs:
        controller.reset()
        apart = None   # the last judged step after which the two plans differ (their fallbacks too)
        reference_failed = 0
        for k in range(ref.u.shape[0]):
            res = controller.solve(ref.x[k], ref.mu[k], ref.Sigma[k])
            statuses[int(res.status)] += 1
            if res.detail != st.DETAIL_NONE:
                details[st.detail_name(int(res.detail))] += 1
            step_du = float(np.max(np.abs(res.u - ref.u[k])))
            du = max(du, step_du)
            comparison = {}
            reference_fell_back = ref.status[k] < 0 <= res.status
            if res.status >= 0 and ((judging and step_du > tol) or reference_fell_back):
                judge = judge or candidates.Judge(OCP(problem, design.terminal(problem)))
                comparison = judge_step(judge, ref, k, res, controller)
            elif res.status < 0 and ref.status[k] < 0 and step_du > tol and apart is not None:
                # both fell back, each to its own last plan, which differ since the judged step
                comparison = {"verdict": apart.judgement, "c": None, "reference": None,
                              "reason": f"both fell back, each to its own plan: they differ since step "
                                        f"{apart.step} ({apart.judgement})"}
            step = ReplayStep(k, int(ref.status[k]), int(res.status), step_du, failure_reason(res),
                              st.detail_name(int(res.detail)), comparison, res.kkt_residual, res.violation)
            if step.judgement in (candidates.REFERENCE_WORSE, candidates.EQUIVALENT) and step.comparison.get("c"):
                apart = step
            elif res.status >= 0 and ref.status[k] >= 0 and step_du <= tol:
                apart = None
            reference_failed += bool(reference_fell_back and step.judgement == candidates.REFERENCE_WORSE)
            replay.append(step)
            steps += 1
        own = simulate(problem, controller, steps=ref.u.shape[0], noise=noise)
        dx = max(dx, float(np.max(np.abs(own.x - ref.x))))
        pairs.append((ref, own, reference_failed))
        cost_increase.append(relative_increase(float(own.stage_cost.sum()), float(ref.stage_cost.sum())))
    extra = {"tolerance_du": tol, "details": dict(sorted(details.items())),  # replayed steps with a detail
             "precision": getattr(controller, "meta", {}).get("real", "double")}
    if getattr(controller, "label", None):
        extra["label"] = controller.label
    # a fallback fails only where the reference solved: where IPOPT fails too, the backend must
    # apply the same fallback, which the |du| bound checks
    extra["fallback_where_reference_solved"] = sum(1 for r in replay if r.reference_status >= 0 > r.status)
    extra["fallback_points"] = fallback_points(problem, controller, runs, replay)
    if rule is None:   # an exact controller solves (8) to its tolerance wherever IPOPT does
        extra["iteration_limit_where_reference_converged"] = sum(
            1 for r in replay if r.status == st.ITERATION_LIMIT and r.reference_status in CONVERGED)
    judged = Counter(r.judgement for r in replay if r.judgement)
    extra["judged"] = {v: judged.get(v, 0) for v in candidates.VERDICTS}
    # |du| that counts against the C: agreeing steps, unjudged ones, and those where the C is worse
    extra["max_abs_du_counted"] = max((r.abs_du for r in replay if r.judgement in ("", candidates.C_WORSE)),
                                      default=0.0)
    extra["max_abs_du_excused"] = max((r.abs_du for r in replay if r.judgement not in ("", candidates.C_WORSE)),
                                      default=0.0)
    if rule is not None:
        _, more = closed_loop_criteria(problem, controller, pairs, extra["max_abs_du_counted"], tol, rule)
        extra.update(more)
    criteria = decisive_criteria(extra, replay)
    passed = all(c["passed"] for c in criteria)
    extra["criteria"] = criteria
    extra["decided_by"], extra["verdict"] = decide(criteria)
    return BackendReport(controller.backend, du, dx, steps, {str(k): v for k, v in sorted(statuses.items())},
                         bool(passed), extra, replay, cost_increase)


def fallback_points(problem: Problem, controller, runs, replay: list) -> dict:
    """Whether (8) had a feasible point at each replayed step where the C fell back, at the
    reference's belief (``pacgen.analysis.fallback_points``): the counts and the steps of each
    kind (the step of its run, as in ``judged_steps``)."""
    from pacgen.analysis.fallback_points import FEASIBLE, FallbackPoints

    points = FallbackPoints(problem, getattr(controller, "r_x", None), getattr(controller, "r_u", None))
    beliefs = [(ref.x[k], ref.mu[k], ref.Sigma[k], ref.u[k]) for _, ref in runs for k in range(ref.u.shape[0])]
    out = {"feasible_point": [], "no_feasible_point": []}
    for i, r in enumerate(replay):
        if r.status < 0:
            kind = points.classify(*beliefs[i]) == FEASIBLE
            out["feasible_point" if kind else "no_feasible_point"].append(r.step)
    return {"feasible_point_steps": len(out["feasible_point"]), "no_feasible_point_steps": len(out["no_feasible_point"]),
            **{f"{k}_at": v for k, v in out.items()}}


def _criterion(name: str, passed: bool, text: str, value, limit, checked: bool = True) -> dict:
    return {"name": name, "passed": bool(passed), "checked": bool(checked), "value": value, "limit": limit,
            "text": text}


def decisive_criteria(extra: dict, replay: list) -> list:
    """validate's criteria in the order they decide, each with its value, limit and its text.

    ``fallback_where_reference_solved``: no fallback where IPOPT solved; for an exact backend
    (no ``ClosedLoopRule``), ``iteration_limit_where_reference_converged``: no step stopped at its
    iteration limit (status ITERATION_LIMIT: a plan that satisfies the constraints but not (8)'s
    optimality conditions) where IPOPT converged, in double and float alike; for a backend with a
    ``ClosedLoopRule``: ``chance_constraints`` (4), ``final_state``, ``final_sigma``,
    ``cost_increase``; and ``du``: the per-step |du| where the C's plan is not better or as good
    on (8) (not checked for a closed-loop rule below its iteration count).
    """
    out = []
    n = extra["fallback_where_reference_solved"]
    out.append(_criterion("fallback_where_reference_solved", n == 0,
                          f"{n} fallback(s) where IPOPT solved" if n else "no fallback where IPOPT solved", n, 0))
    if "iteration_limit_where_reference_converged" in extra:
        n = extra["iteration_limit_where_reference_converged"]
        out.append(_criterion("iteration_limit_where_reference_converged", n == 0,
                              f"{n} step(s) at the iteration limit where IPOPT converged" if n else
                              "no iteration limit where IPOPT converged", n, 0))
    if "chance_constraints_satisfied" in extra:
        e = extra
        out.append(_criterion("chance_constraints", e["chance_constraints_satisfied"],
                              f"chance constraints (4) {'as' if e['chance_constraints_satisfied'] else 'violated more than'} "
                              f"the reference's ({e['violations']} violations, reference {e['violations_reference']})",
                              e["violations"], e["violations_reference"]))
        compared = e["runs_compared"] > 0
        skipped = (f" not compared: the reference loop fell back at {e['reference_fallbacks_where_c_solved']} "
                   "step(s) where the C solved")
        for key, name, what in (("final_state_error", "final_state", "final |dx|"),
                                ("final_sigma_error", "final_sigma", "final |dSigma|")):
            ok = e[key] <= e["tolerance_final"]
            text = f"{what} = {e[key]:.2e} {'<=' if ok else '>'} {e['tolerance_final']:g}" if compared else what + skipped
            out.append(_criterion(name, ok, text, e[key], e["tolerance_final"], compared))
        ok = e["cost_increase"] <= e["tolerance_cost_increase"]
        text = (f"closed-loop cost {100 * e['cost_increase']:+.3f} % {'<=' if ok else '>'} "
                f"+{100 * e['tolerance_cost_increase']:g} % vs reference") if compared else "closed-loop cost" + skipped
        out.append(_criterion("cost_increase", ok, text, e["cost_increase"], e["tolerance_cost_increase"], compared))
    checked = extra.get("du_checked", True)
    v, tol = extra["max_abs_du_counted"], extra["tolerance_du"]
    judged = extra["judged"]
    worse = judged[candidates.C_WORSE]
    excused = judged[candidates.REFERENCE_WORSE] + judged[candidates.EQUIVALENT]
    # one max |du| per set of steps, each named: the steps that count, and those excused on (8)
    where = f" on the {len(replay) - excused} other step(s)" if excused else ""
    if not checked:
        text = (f"per-step |du| not checked (< {extra['du_iterations']} iterations per step; max |du| over all "
                f"steps = {max(v, extra['max_abs_du_excused']):.2e})")
    elif v <= tol:
        text = f"max |du| = {v:.2e} <= {tol:.0e}{where}"
    else:
        over = sum(1 for r in replay if r.judgement in ("", candidates.C_WORSE) and r.abs_du > tol)
        text = f"max |du| = {v:.2e} > {tol:.0e} at {over} step(s)" + (
            f", {worse} where the C's plan is worse on the OCP (8)" if worse else "")
    if excused and checked:
        text += (f"; {excused} step(s) differ by up to {extra['max_abs_du_excused']:.2e} where the C's plan is "
                 f"as good or better on (8) ({judged[candidates.REFERENCE_WORSE]} reference worse, "
                 f"{judged[candidates.EQUIVALENT]} equivalent)")
    out.append(_criterion("du", v <= tol or not checked, text, v, tol, checked))
    return out


def decide(criteria: list) -> tuple:
    """(deciding criterion's name, verdict text): the first failed criterion, else "all" with the
    text of every criterion."""
    for c in criteria:
        if not c["passed"]:
            return c["name"], f"FAIL: {c['text']}"
    return "all", "PASS: " + "; ".join(c["text"] for c in criteria)


def rule_iterations(controller) -> int:
    """The solver iterations per step of a backend with a ``ClosedLoopRule`` (build option ``iterations``)."""
    return int(getattr(controller, "meta", {}).get(controller.backend, {}).get("iterations", 1))


@dataclasses.dataclass(frozen=True)
class ReplayStep:
    """One replayed step: the backend solved the reference's (x, mu_e, Sigma_e) at step ``step``."""

    step: int
    reference_status: int
    status: int
    abs_du: float
    reason: str
    detail: str = "NONE"    # the solver's reason (pacgen.controllers.status detail name)
    comparison: dict = dataclasses.field(default_factory=dict)   # candidates.Comparison.to_dict of a differing step
    kkt_residual: float = float("nan")   # the solver's convergence measures at exit (SolveResult; nan: not reported)
    violation: float = float("nan")

    @property
    def judgement(self) -> str:
        """The OCP (8) verdict of a differing step (``candidates.VERDICTS``), "" when not judged."""
        return self.comparison.get("verdict", "")


def failure_reason(result) -> str:
    """The readable reason of a solve: its status text and, when the solver says why, the detail."""
    if result.status == st.OK:
        return ""
    text = st.message(int(result.status))
    detail = st.detail_message(int(result.detail)) if result.detail != st.DETAIL_NONE else ""
    return f"{text} [{detail}]" if detail else text


def relative_increase(cost: float, reference: float) -> float:
    """cost / reference - 1, or the difference when the reference cost is not positive."""
    return cost / reference - 1.0 if reference > 0 else cost - reference


def _tightening_excess(problem: Problem, traj) -> np.ndarray:
    """Per constraint, the largest h_s x_k + gamma(M_k) - h_b over the loop (k >= 1): (9) holds where <= 0."""
    g = traj.x @ problem.h_s.T + traj.gamma - problem.h_b
    return np.max(g[1:], axis=0)


def closed_loop_criteria(problem: Problem, controller, pairs, du: float, tol: float, rule: backends.ClosedLoopRule):
    """The pass rule of a backend with a ``ClosedLoopRule``: its own closed loop, from the same
    noise, satisfies the chance constraints (4) like the reference loop (per constraint and seed,
    no more steps with h_s x_k + h_e xe_k > h_b than the reference loop; the largest
    h_s x_k + gamma(M_k) - h_b of both loops, (9) at the true estimate, is reported alongside),
    ends within ``rule.final_tolerance`` of the reference's final state and Sigma, and costs at
    most ``rule.cost_margin`` more; with >= ``rule.du_iterations`` iterations per step, the
    replayed per-step input also agrees with IPOPT to ``tol``."""
    iterations = rule_iterations(controller)
    viol_own = viol_ref = 0
    chance_ok, final_x, final_S, ratio = True, 0.0, 0.0, -np.inf
    tight_own, tight_ref = -np.inf, -np.inf
    compared = failed = 0
    for ref, own, reference_failed in pairs:
        vr, vo = ref.violated.sum(axis=0), own.violated.sum(axis=0)
        viol_ref, viol_own = viol_ref + int(vr.sum()), viol_own + int(vo.sum())
        er, eo = _tightening_excess(problem, ref), _tightening_excess(problem, own)
        tight_ref, tight_own = max(tight_ref, float(er.max())), max(tight_own, float(eo.max()))
        chance_ok = chance_ok and bool(np.all(vo <= vr))
        if reference_failed:
            # the reference loop fell back where the C solved (a worse reference): its final
            # state and cost are no yardstick for the C's own loop
            failed += reference_failed
            continue
        compared += 1
        final_x = max(final_x, float(np.max(np.abs(own.x[-1] - ref.x[-1]))))
        final_S = max(final_S, float(np.max(np.abs(own.Sigma[-1] - ref.Sigma[-1]))))
        c_ref, c_own = float(ref.stage_cost.sum()), float(own.stage_cost.sum())
        ratio = max(ratio, relative_increase(c_own, c_ref))
    du_checked = iterations >= rule.du_iterations
    ratio = max(ratio, 0.0) if compared == 0 else ratio
    passed = (chance_ok and final_x <= rule.final_tolerance and final_S <= rule.final_tolerance
              and ratio <= rule.cost_margin and (du <= tol or not du_checked))
    return passed, {
        "iterations": iterations, "du_iterations": rule.du_iterations,
        "du_checked": du_checked,
        "chance_constraints_satisfied": chance_ok,
        "violations": viol_own, "violations_reference": viol_ref,
        "max_tightened_constraint": tight_own, "max_tightened_constraint_reference": tight_ref,
        "final_state_error": final_x, "final_sigma_error": final_S,
        "cost_increase": ratio,
        "tolerance_final": rule.final_tolerance, "tolerance_cost_increase": rule.cost_margin,
        "runs_compared": compared, "reference_fallbacks_where_c_solved": failed,
    }
