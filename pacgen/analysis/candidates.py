"""Two candidate plans of one sampling time judged on the OCP (8) itself.

When a C controller and the IPOPT reference return different inputs for the same (x, mu_e,
Sigma_e), the difference alone does not say which of them solved (8) worse: IPOPT can stop in a
local optimum or early, an optimum can be flat (many inputs of the same cost), or the C can be
wrong. Each candidate, an input sequence u_0..u_(N-1), is rolled out through (8b)-(8d) and (6a)
(so the dynamics hold exactly), then evaluated: its objective V_N, (21a)-(21b) with (22), the
largest violation of (8e)-(8h) with and without the terminal rows (8h), and a KKT residual of
(8). The better candidate is the one feasible on the stricter problem, then the one of lower
objective; equal objectives within ``OBJECTIVE_TOLERANCE`` are ``equivalent``. IPOPT is also
re-solved from both candidates, which tells a local optimum (IPOPT from the C's plan stays at the
C's objective) from an early stop (both starts reach the same lower objective).
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import casadi as ca
import numpy as np
from scipy.optimize import lsq_linear

from pacgen.ocp import OCP

FEASIBILITY_TOLERANCE = 1e-6    # largest violation of (8e)-(8h) a feasible plan may have (as IPOPT's ITERATION_LIMIT check)
OBJECTIVE_TOLERANCE = 1e-6      # relative difference of V_N below which two feasible plans are equally good
ACTIVE_TOLERANCE = 1e-6         # a row within this of its bound takes part in the KKT residual
RESOLVE_IPOPT = {"ipopt.tol": 1e-12, "ipopt.bound_relax_factor": 0.0, "ipopt.honor_original_bounds": "yes",
                 "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 500}

C_WORSE, REFERENCE_WORSE, EQUIVALENT = "C worse", "reference worse", "equivalent"
VERDICTS = (C_WORSE, REFERENCE_WORSE, EQUIVALENT)


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One candidate on the OCP (8) of one sampling time."""

    objective: float          # V_N: (21a) summed over the stages, (21b), with (22)
    violation: float          # largest violation of (8e)-(8h) (and the bounds of (8e), (8f))
    violation_relaxed: float  # the same without the terminal rows (8h)
    kkt: float                # stationarity residual of (8) with least-squares multipliers, relative
    resolved_objective: float = float("nan")   # V_N where IPOPT, started at this plan, stops
    resolved_violation: float = float("nan")

    @property
    def rank(self) -> int:
        """0: feasible on (8); 1: feasible once (8h) is dropped; 2: infeasible."""
        if self.violation <= FEASIBILITY_TOLERANCE:
            return 0
        return 1 if self.violation_relaxed <= FEASIBILITY_TOLERANCE else 2

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Comparison:
    """The C's and the reference's plan of one step, and which is better on (8)."""

    verdict: str              # one of VERDICTS
    c: Evaluation
    reference: Evaluation
    reason: str               # the deciding quantity, in words

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "reason": self.reason, "c": self.c.to_dict(),
                "reference": self.reference.to_dict()}


def relative_gap(a: float, b: float) -> float:
    """(a - b) / max(1, |b|): the objective difference at which ``OBJECTIVE_TOLERANCE`` applies."""
    return (a - b) / max(1.0, abs(b))


RANKS = ("feasible on (8)", "feasible only without (8h)", "infeasible")   # Evaluation.rank in words


def decide(c: Evaluation, reference: Evaluation) -> tuple:
    """(verdict, reason) from two evaluations: feasibility first (on (8), then without (8h)), then
    V_N; within ``OBJECTIVE_TOLERANCE`` of each other two plans of the same feasibility are
    ``equivalent``, and so are two infeasible plans of equal violation."""
    names = RANKS
    if c.rank != reference.rank:
        verdict = C_WORSE if c.rank > reference.rank else REFERENCE_WORSE
        return verdict, f"C's plan {names[c.rank]}, the reference's {names[reference.rank]}"
    if c.rank == 2:
        gap = c.violation_relaxed - reference.violation_relaxed
        if abs(gap) <= FEASIBILITY_TOLERANCE:
            return EQUIVALENT, f"both infeasible by {c.violation_relaxed:.2e}"
        verdict = C_WORSE if gap > 0 else REFERENCE_WORSE
        return verdict, f"both infeasible: C's by {c.violation_relaxed:.2e}, the reference's by {reference.violation_relaxed:.2e}"
    gap = relative_gap(c.objective, reference.objective)
    text = f"V_N {c.objective:.8g} (C) vs {reference.objective:.8g} (reference), {names[c.rank]}"
    if abs(gap) <= OBJECTIVE_TOLERANCE:
        return EQUIVALENT, text
    return (C_WORSE if gap > 0 else REFERENCE_WORSE), text


class Judge:
    """The OCP (8) of one problem with what judging a candidate needs: the rollout, objective,
    rows, their derivatives and an IPOPT to re-solve from a candidate. Made once per problem,
    used at every step that disagrees."""

    def __init__(self, ocp: OCP):
        self.ocp = ocp

    @cached_property
    def _derivatives(self) -> ca.Function:
        o = self.ocp
        return ca.Function("kkt_parts", [o.w_sym, o.p_sym],
                           [ca.gradient(o.f_sym, o.w_sym), ca.jacobian(o.g_sym, o.w_sym)])

    @cached_property
    def _ipopt(self):
        return ca.nlpsol("judge", "ipopt", self.ocp.nlp, RESOLVE_IPOPT)

    def decision_vector(self, plan_u, prm) -> np.ndarray:
        """The candidate's decision vector of (8): its inputs rolled out through (8b)-(8d), (6a)."""
        plan_u = np.asarray(plan_u, float).reshape(self.ocp.problem.horizon, self.ocp.problem.nu)
        return self.ocp.rollout(plan_u, prm)

    def kkt_residual(self, w, prm, ubg) -> float:
        """|grad f + J^T lambda|_inf / max(1, |grad f|_inf) at w, lambda the least-squares multipliers.

        The first-order condition of (8): equality rows (8b)-(8d) take multipliers of any sign,
        rows and bounds of (8e)-(8h) within ``ACTIVE_TOLERANCE`` of a bound (or beyond it) take
        multipliers of the sign that pushes back into the feasible side, inactive ones none
        (complementarity). A KKT point has residual ~0; a feasible plan with a large residual has
        a descent direction left.
        """
        o = self.ocp
        grad, jac = (np.asarray(v) for v in self._derivatives(w, prm))
        grad, jac = grad.ravel(), ca.DM(jac).full()
        g = np.asarray(o.g_function(w, prm)).ravel()
        w = np.asarray(w, float).ravel()
        eye = np.eye(w.size)
        cols, lower, upper = [], [], []
        eq = np.isfinite(o.lbg) & (o.lbg == ubg)
        for i in np.flatnonzero(eq):
            cols.append(jac[i]), lower.append(-np.inf), upper.append(np.inf)
        for value, lo, hi, rows in ((g, o.lbg, ubg, jac), (w, o.lbw, o.ubw, eye)):
            for i in range(value.size):
                if rows is jac and eq[i]:
                    continue
                if np.isfinite(hi[i]) and value[i] >= hi[i] - ACTIVE_TOLERANCE * max(1.0, abs(hi[i])):
                    cols.append(rows[i]), lower.append(0.0), upper.append(np.inf)
                if np.isfinite(lo[i]) and value[i] <= lo[i] + ACTIVE_TOLERANCE * max(1.0, abs(lo[i])):
                    cols.append(rows[i]), lower.append(-np.inf), upper.append(0.0)
        scale = max(1.0, float(np.max(np.abs(grad))))
        if not cols:
            return float(np.max(np.abs(grad))) / scale
        M = np.array(cols).T
        fit = lsq_linear(M, -grad, bounds=(np.array(lower), np.array(upper)), lsmr_tol="auto")
        return float(np.max(np.abs(grad + M @ fit.x))) / scale

    def evaluate(self, plan_u, prm, resolve: bool = True) -> Evaluation:
        """The candidate ``plan_u`` (N x nu) on the OCP (8) with parameters ``prm`` (8i)."""
        o = self.ocp
        w = self.decision_vector(plan_u, prm)
        violation = o.max_violation(w, prm)
        relaxed = o.max_violation(w, prm, o.ubg_relaxed) if o.n_terminal else violation
        ubg = o.ubg if violation <= FEASIBILITY_TOLERANCE or relaxed > FEASIBILITY_TOLERANCE else o.ubg_relaxed
        objective = float(o.cost_function(w, prm))
        kkt = self.kkt_residual(w, prm, ubg)
        res_obj = res_viol = float("nan")
        if resolve:
            sol = self._ipopt(x0=w, p=prm, lbx=o.lbw, ubx=o.ubw, lbg=o.lbg, ubg=ubg)
            w_r = np.asarray(sol["x"]).ravel()
            res_obj, res_viol = float(sol["f"]), o.max_violation(w_r, prm, ubg)
        return Evaluation(objective, violation, relaxed, kkt, res_obj, res_viol)

    def compare(self, c_plan, reference_plan, prm, resolve: bool = True) -> Comparison:
        """Which of the C's plan and the reference's is better on the OCP (8) at ``prm``."""
        c = self.evaluate(c_plan, prm, resolve)
        ref = self.evaluate(reference_plan, prm, resolve)
        verdict, reason = decide(c, ref)
        return Comparison(verdict, c, ref, reason)
