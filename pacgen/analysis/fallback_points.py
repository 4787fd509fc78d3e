"""Whether the OCP (8) had a feasible point at a fallback step: held against the controller or not.

A controller that falls back (status < 0) where (8) has a feasible point failed to find it; where
(8) has none, no controller could have solved the step, and the fallback input (shifted plan or
terminal controller (13), projected onto the first-stage rows: ``pacgen.controllers.fallback``) is
the designed answer. Two checks, the cheap one first, at the step's belief (x_k, mu_k, Sigma_k):

1. the first-step LP: is there an input u_0 with G u_0 <= h, the first-stage rows (8g) on x_1 =
   A x + B u_0 (tightening (9)) and (12) on u_0 and x_1, linearized at the applied input
   (``fallback.first_stage_function``; exact with the causal tightening)? With none, no input keeps
   x_1 admissible and (8) has no feasible point (with or without (8h)).
2. where the LP has a point, the phase-1 NLP of (8) without the terminal set (8h)
   (``pacgen.analysis.feasibility.Phase1``, ``ubg_relaxed``): the weakest problem the controllers
   solve (TERMINAL_RELAXED). Its optimal violation t* <= ``FEAS_TOL`` is a feasible point; a
   converged t* above it is none. A phase-1 solve that fails shows nothing: the step counts as
   having a feasible point (held against the controller), so only a proof excuses a fallback.

Only the few fallback steps are checked, after their chunk ran; the OCP and its solvers are built
on the first one.
"""

from __future__ import annotations

import numpy as np

from pacgen.problem.spec import Problem

FEASIBLE, NO_FEASIBLE_POINT = 1, 0


class FallbackPoints:
    """The classification of a problem's fallback steps (``classify``), built on first use."""

    def __init__(self, problem: Problem, r_x=None, r_u=None, phase1: bool = True):
        self.problem, self.phase1 = problem, phase1
        self.r_x = np.asarray(problem.r_x if r_x is None else r_x, float)
        self.r_u = np.asarray(problem.r_u if r_u is None else r_u, float)
        self._parts = None

    def _build(self):
        from pacgen import design
        from pacgen.analysis.feasibility import Phase1
        from pacgen.controllers.fallback import first_stage_function
        from pacgen.model import Model
        from pacgen.ocp import OCP

        terminal = design.terminal(self.problem)
        ocp = OCP(self.problem, terminal)
        self._parts = (ocp, terminal, Model(self.problem), first_stage_function(ocp),
                       Phase1(ocp, ocp.ubg_relaxed) if self.phase1 else None)
        return self._parts

    def params(self, x, mu, Sigma) -> np.ndarray:
        """The parameters (8i) of (8) at the belief (x, mu, Sigma), with the reference r and Sigma^r (22)."""
        ocp, _, model, _, _ = self._parts or self._build()
        at = mu if model.sensing_uses_xe else self.problem.mu0
        Sigma = np.asarray(Sigma, float).reshape(self.problem.ne, self.problem.ne)
        return ocp.pack_params(x, mu, Sigma, self.r_x, self.r_u, model.sigma_ref(self.r_x, self.r_u, at))

    def first_step_input(self, x, mu, Sigma, u) -> np.ndarray | None:
        """An input u_0 that keeps x_1 admissible (the first-step LP, linearized at ``u``), None when
        there is none."""
        from scipy.optimize import linprog

        _, _, _, stage1, _ = self._parts or self._build()
        G, h = stage1(np.asarray(u, float), self.params(x, mu, Sigma))
        G, h = np.asarray(G, float), np.asarray(h, float).ravel()
        if not (np.all(np.isfinite(G)) and np.all(np.isfinite(h))):
            return None
        res = linprog(np.zeros(G.shape[1]), A_ub=G, b_ub=h, bounds=[(None, None)] * G.shape[1], method="highs")
        return res.x if res.status == 0 else None

    def classify(self, x, mu, Sigma, u) -> int:
        """FEASIBLE or NO_FEASIBLE_POINT for (8) (without (8h)) at the belief (x, mu, Sigma), where
        the controller applied ``u``."""
        u0 = self.first_step_input(x, mu, Sigma, u)
        if u0 is None:
            return NO_FEASIBLE_POINT
        if not self.phase1:
            return FEASIBLE
        from pacgen.analysis.feasibility import FEAS_TOL, _terminal_inputs

        _, terminal, _, _, solver = self._parts
        x = np.asarray(x, float)
        guess = _terminal_inputs(self.problem, terminal, self.problem.A @ x + self.problem.B @ u0, self.r_x, self.r_u)
        guess = np.vstack([u0, guess[:-1]])   # u0 first, then the terminal controller (13)
        t, _ = solver.solve(self.params(x, mu, Sigma), guess)
        return NO_FEASIBLE_POINT if FEAS_TOL < t < np.inf else FEASIBLE

    def count(self, status, x, mu, Sigma, u) -> tuple:
        """(fallback steps with a feasible point, without) of one run: ``status`` per step, the
        belief ``x``, ``mu``, ``Sigma`` and the applied ``u`` per step (k = 0..steps-1)."""
        found = [self.classify(x[k], mu[k], Sigma[k], u[k]) for k in np.flatnonzero(np.asarray(status) < 0)]
        return sum(f == FEASIBLE for f in found), sum(f == NO_FEASIBLE_POINT for f in found)
