"""The IPOPT reference controller: the OCP (8) solved by CasADi + IPOPT at each sampling time."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from pacgen import design
from pacgen.controllers import arguments, fallback
from pacgen.controllers import status as st
from pacgen.controllers.result import SolveResult
from pacgen.design import Terminal
from pacgen.errors import SpecError
from pacgen.model import unvech_np
from pacgen.ocp import OCP
from pacgen.problem.spec import Problem

# The solve budget: IPOPT iterations of one solve summed over its attempts (first, retry, without (8h));
# each attempt may use at most options.ipopt_max_iter of them and what the earlier ones left.
DEFAULT_BUDGET = 400
BUDGET_MAX = 10_000_000


def check_budget(budget) -> int:
    """The solve budget, an integer in 1..BUDGET_MAX.

    Raises
    ------
    SpecError
        Naming ``budget``.
    """
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or not 1 <= budget <= BUDGET_MAX:
        raise SpecError("budget", f"the solve budget must be an integer in 1..{BUDGET_MAX}, got {budget!r}")
    return int(budget)


class ReferenceController:
    """The IPOPT reference: solves (8) at each sampling time and applies u_0 (10)."""

    def __init__(self, problem: Problem, terminal: Terminal | None = None, ipopt_options: dict | None = None,
                 retry_options: dict | None = None, budget: int = DEFAULT_BUDGET, raise_on_status: bool = False):
        self.problem = problem
        self.raise_on_status = bool(raise_on_status)
        self.terminal = terminal if terminal is not None else design.terminal(problem)
        self.ocp = OCP(problem, self.terminal)
        self.model = self.ocp.model
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": problem.options["ipopt_tol"],
                "ipopt.max_iter": problem.options["ipopt_max_iter"],
                "ipopt.bound_relax_factor": 0.0, "ipopt.honor_original_bounds": "yes"}
        opts.update(ipopt_options or {})
        self.budget = check_budget(budget)
        self._options = {"first": opts, "retry": {**opts, **retry_options} if retry_options else None}
        self._solvers = {}
        self.max_iter = int(opts["ipopt.max_iter"])
        self.solver = self._solver("first", min(self.max_iter, self.budget))
        # a second IPOPT, used only when the first fails at a step (e.g. acceptable-level settings)
        self.retry = self._solver("retry", min(self.max_iter, self.budget)) if retry_options else None
        self.stage1 = fallback.first_stage_function(self.ocp)
        self.set_reference(problem.r_x, problem.r_u)

    name = "reference"

    def _solver(self, kind: str, max_iter: int):
        """The IPOPT of an attempt ("first" or "retry") with max_iter iterations, made on first use:
        an attempt after a failed one may use only what the budget has left."""
        key = (kind, max_iter)
        if key not in self._solvers:
            opts = {**self._options[kind], "ipopt.max_iter": max_iter}
            self._solvers[key] = ca.nlpsol("pacmpc" if kind == "first" else "pacmpc_retry", "ipopt", self.ocp.nlp, opts)
        return self._solvers[key]

    def _attempt(self, kind: str, used: int):
        """The solver of the next attempt, or None when the budget is spent."""
        left = self.budget - used
        return self._solver(kind, min(self.max_iter, left)) if left > 0 else None

    def set_reference(self, r_x, r_u):
        self.r_x, self.r_u = np.asarray(r_x, float), np.asarray(r_u, float)
        self._sigma_r_cache = None
        self.reset()

    def reset(self):
        self.w_prev, self.prm_prev, self.steps_since = None, None, 0

    def sigma_ref(self, mu):
        """Sigma^r (22): fixed for the reference unless C^e/D^e involve xe (then at mu^e)."""
        if self.model.sensing_uses_xe:
            return self.model.sigma_ref(self.r_x, self.r_u, mu)
        if self._sigma_r_cache is None:
            self._sigma_r_cache = self.model.sigma_ref(self.r_x, self.r_u, mu)
        return self._sigma_r_cache

    def params(self, x, mu, Sigma):
        return self.ocp.pack_params(np.asarray(x, float), np.asarray(mu, float), np.asarray(Sigma, float),
                                    self.r_x, self.r_u, self.sigma_ref(mu))

    def solve(self, x, mu, Sigma) -> SolveResult:
        """Solve (8) for the current state and estimate; fall back to a safe input on failure.

        Parameters
        ----------
        x : array-like, shape (nx,)
        mu : array-like, shape (ne,)
            The estimate mu^e of the environment (20).
        Sigma : array-like, shape (ne, ne) (or ne*ne entries, row-major)
            Its covariance Sigma^e.

        Returns
        -------
        SolveResult
            u_0 (10), the status, the plan of (8) (inputs, states, Sigma (8d), Sigma-hat (8c), gamma (9)).

        Raises
        ------
        SpecError
            An argument of the wrong shape, naming it.
        StatusError
            A negative status, when the controller was made with ``raise_on_status=True``.
        """
        p = self.problem
        x, mu = arguments.vector(x, p.nx, "x", "nx"), arguments.vector(mu, p.ne, "mu_e", "ne")
        Sigma = arguments.square(Sigma, p.ne, "Sigma_e", "ne")
        result = self._solve(x, mu, Sigma)
        return result.check() if self.raise_on_status else result

    def _solve(self, x, mu, Sigma) -> SolveResult:
        bad = st.check_inputs(x, mu, Sigma)
        if bad:
            return self._fallback(x, bad, 0.0, 0)
        prm = self.params(x, mu, Sigma)
        guess = self.ocp.forward_guess(prm) if self.w_prev is None else \
            self.ocp.shifted_guess(self.w_prev, self.prm_prev, prm)
        t0 = time.perf_counter()
        w, cost, code, iters, ret = self._ipopt(self.solver, guess, prm)
        first_ret = ret  # a failed step reports its first attempt (pacgen.controllers.status)
        if code is None and self.retry is not None and self._attempt("retry", iters) is not None:
            w, cost, code, more, ret = self._ipopt(self._attempt("retry", iters), guess, prm)
            iters += more
        if code is None and self.ocp.n_terminal and self._attempt("first", iters) is not None:
            # (8h) infeasible (e.g. r^x not admissible for this estimate): keep (8b)-(8g), drop (8h)
            w, cost, code, more, ret = self._ipopt(self._attempt("first", iters), guess, prm, self.ocp.ubg_relaxed)
            iters += more
            code = None if code is None else st.TERMINAL_RELAXED
        elapsed = time.perf_counter() - t0
        if code is None:
            detail = st.ipopt_detail(first_ret)
            result = self._fallback(x, st.SOLVER_FAILED, elapsed, iters, prm,
                                    detail if detail != st.DETAIL_NONE else st.DETAIL_SOLVER_ERROR)
            result.solver_status, result.budget_used = first_ret, iters
            return result
        self.w_prev, self.prm_prev, self.steps_since = w, prm, 0
        result = self._result(w, prm, code, iters, elapsed, cost, ret)
        result.budget_used = iters
        return result

    def _ipopt(self, solver, guess, prm, ubg=None):
        """One IPOPT solve -> (w, cost, status code or None on failure, iterations, IPOPT status)."""
        ubg = self.ocp.ubg if ubg is None else ubg
        sol = solver(x0=guess, p=prm, lbx=self.ocp.lbw, ubx=self.ocp.ubw, lbg=self.ocp.lbg, ubg=ubg)
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        ret = stats.get("return_status", "")
        if stats.get("success") or ret in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            code = st.OK
        elif ret == "Maximum_Iterations_Exceeded" and self.ocp.max_violation(w, prm, ubg) < 1e-6:
            code = st.ITERATION_LIMIT
        else:
            code = None
        return w, float(sol["f"]), code, int(stats.get("iter_count", 0)), ret

    def _result(self, w, prm, code, iters, elapsed, cost, ret) -> SolveResult:
        tr = self.ocp.unpack(w, prm)
        ne = self.problem.ne
        return SolveResult(
            u=tr["u"][0].copy(), status=code, iterations=iters, cost=cost, solve_time_s=elapsed,
            plan_u=tr["u"], plan_x=tr["x"],
            plan_Sigma=np.array([unvech_np(s, ne) for s in tr["s"]]),
            plan_Sigma_hat=np.array([unvech_np(s, ne) for s in tr["s_hat"]]),
            plan_gamma=np.asarray(self.ocp.gamma_traj(prm, w)), solver_status=ret,
            detail=st.DETAIL_ITERATION_LIMIT if code == st.ITERATION_LIMIT else st.status_detail(code))

    def _fallback(self, x, reason, elapsed, iters, prm=None, detail=None) -> SolveResult:
        """A safe input inside U: the shifted previous plan, else the terminal controller clipped;
        after a failed solve (valid inputs ``prm``) projected onto the first-stage rows (pacgen.controllers.fallback)."""
        self.steps_since += 1
        u = self.ocp.shifted_input(self.w_prev, self.prm_prev, self.steps_since)
        if u is not None:
            code = st.fallback_code(reason, shifted=True)
        else:
            xv = np.asarray(x, float)
            xv = xv if np.all(np.isfinite(xv)) else self.r_x
            u = np.clip(self.terminal.control(xv, self.r_x, self.r_u), self.problem.u_min, self.problem.u_max)
            code = st.fallback_code(reason, shifted=False)
        if reason == st.SOLVER_FAILED and prm is not None:
            projected = fallback.project_input(self.stage1, u, prm, self.problem.u_min, self.problem.u_max)
            if np.any(projected != u):  # not the plan's input: drop the stale plan (as the C backends)
                self.w_prev = None
            u = projected
        if detail is None:
            detail = st.status_detail(reason)
        return SolveResult(u=u, status=code, iterations=iters, cost=float("nan"), solve_time_s=elapsed,
                           detail=st.DETAIL_SOLVER_ERROR if detail is None else detail)
