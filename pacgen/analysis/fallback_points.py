"""Whether the OCP (8) had a feasible point at a fallback step: held against the controller or not.

A controller that falls back (status < 0) where (8) has a feasible point failed to find it; where
(8) has none, no controller could have solved the step, and the fallback input (shifted plan or
terminal controller (13), projected onto the first-stage rows: ``pacgen.controllers.fallback``) is
the designed answer. Only a proof excuses a fallback: the first-step LP at the step's belief
(x_k, mu_k, Sigma_k), is there an input u_0 with G u_0 <= h, the first-stage rows (8g) on x_1 =
A x + B u_0 (tightening (9)) and (12) on u_0 and x_1 (``fallback.first_stage_function``)? These
rows are linear in u_0 unless the tightening is "predicted" (gamma of the predicted covariance
then depends on u_0 through the sensing (19b), and the rows are linearized at the applied input).
So with the causal tightening (or none) an infeasible LP proves that no input keeps x_1
admissible and (8) has no feasible point, with or without (8h); with the predicted tightening the
LP proves nothing and every fallback step is held against the controller. A local solver's
failure to find a point of the nonconvex (8) is no proof either, so none is used.

Only the few fallback steps are checked, after their chunk ran; the OCP is built on the first one.
"""

from __future__ import annotations

import numpy as np

from pacgen.problem.spec import Problem

FEASIBLE, NO_FEASIBLE_POINT = 1, 0


class FallbackPoints:
    """The classification of a problem's fallback steps (``classify``), built on first use."""

    def __init__(self, problem: Problem, r_x=None, r_u=None):
        self.problem = problem
        self.exact = problem.options["tightening"] != "predicted"   # the first-step rows are linear in u_0
        self.r_x = np.asarray(problem.r_x if r_x is None else r_x, float)
        self.r_u = np.asarray(problem.r_u if r_u is None else r_u, float)
        self._parts = None

    def _build(self):
        from pacgen import design
        from pacgen.controllers.fallback import first_stage_function
        from pacgen.model import Model
        from pacgen.ocp import OCP

        ocp = OCP(self.problem, design.terminal(self.problem))
        self._parts = (ocp, Model(self.problem), first_stage_function(ocp))
        return self._parts

    def params(self, x, mu, Sigma) -> np.ndarray:
        """The parameters (8i) of (8) at the belief (x, mu, Sigma), with the reference r and Sigma^r (22)."""
        ocp, model, _ = self._parts or self._build()
        at = mu if model.sensing_uses_xe else self.problem.mu0
        Sigma = np.asarray(Sigma, float).reshape(self.problem.ne, self.problem.ne)
        return ocp.pack_params(x, mu, Sigma, self.r_x, self.r_u, model.sigma_ref(self.r_x, self.r_u, at))

    def first_step_input(self, x, mu, Sigma, u) -> np.ndarray | None:
        """An input u_0 that keeps x_1 admissible (the first-step LP, linearized at ``u``), None when
        the LP is proven infeasible (an LP that cannot be set up or solved returns ``u``: no proof)."""
        from scipy.optimize import linprog

        _, _, stage1 = self._parts or self._build()
        G, h = stage1(np.asarray(u, float), self.params(x, mu, Sigma))
        G, h = np.asarray(G, float), np.asarray(h, float).ravel()
        if not (np.all(np.isfinite(G)) and np.all(np.isfinite(h))):
            return np.asarray(u, float)          # no LP to solve: nothing is proven
        res = linprog(np.zeros(G.shape[1]), A_ub=G, b_ub=h, bounds=[(None, None)] * G.shape[1], method="highs")
        if res.status == 2:                      # HiGHS proved the rows infeasible
            return None
        return res.x if res.status == 0 else np.asarray(u, float)

    def classify(self, x, mu, Sigma, u) -> int:
        """NO_FEASIBLE_POINT where it is proven that (8) has none at the belief (x, mu, Sigma) (the
        controller applied ``u``), else FEASIBLE: the step is held against the controller."""
        if self.exact and self.first_step_input(x, mu, Sigma, u) is None:
            return NO_FEASIBLE_POINT
        return FEASIBLE

    def count(self, status, x, mu, Sigma, u) -> tuple:
        """(fallback steps with a feasible point, without) of one run: ``status`` per step, the
        belief ``x``, ``mu``, ``Sigma`` and the applied ``u`` per step (k = 0..steps-1)."""
        found = [self.classify(x[k], mu[k], Sigma[k], u[k]) for k in np.flatnonzero(np.asarray(status) < 0)]
        return sum(f == FEASIBLE for f in found), sum(f == NO_FEASIBLE_POINT for f in found)
