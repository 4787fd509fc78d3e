"""Recursive-feasibility region (Fig. 2): initial states x0 for which the OCP (8) is feasible.

With the terminal set (8h) Z_f = O_inf(gamma(M-hat_N)) of Corollaries 2-3, feasibility of (8) at
x0 implies feasibility at every later step (with probability prod(1 - eps_i)), so the set of x0
where (8) is feasible for the initial belief (mu0, Sigma0) is the region of Fig. 2.

Each grid point solves a phase-1 problem instead of the OCP itself:

    min_{w, t}  t   s.t.  the dynamics (8b)-(8d) hold exactly, u in U (hard bounds),
                          every other constraint of (8) (states (8f), chance constraints (8g)/(9),
                          terminal set (8h)) relaxed by t >= 0,

which is always feasible, so the solver never has to prove infeasibility (slow and unreliable
for an interior-point method); x0 is feasible iff t* <= ``FEAS_TOL``. The grid is visited in a
serpentine order and each solve is warm-started from its neighbour's inputs re-simulated from the
new x0. The optimal violation t*(x0) is returned too (a smooth field whose zero level set is the
region's boundary).
"""

from __future__ import annotations

import weakref

import casadi as ca
import numpy as np

from pacgen.problem.spec import Problem

FEAS_TOL = 1e-6
_SOLVERS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


class Phase1:
    """The phase-1 NLP of one OCP (built once per OCP)."""

    def __init__(self, ocp):
        p = ocp.problem
        self.ocp = ocp
        w, prm = ocp.w_sym, ocp.p_sym
        t = ca.SX.sym("t")
        g = ocp.g_sym
        lbg, ubg = ocp.lbg, ocp.ubg
        eq = np.flatnonzero(lbg == ubg)
        up = np.flatnonzero((lbg != ubg) & np.isfinite(ubg))
        lo = np.flatnonzero((lbg != ubg) & np.isfinite(lbg))
        # state bounds (8f) move into the relaxed constraints; input and covariance bounds stay hard
        stage = ocp.stage
        xi = np.array([j * stage + p.nu + i for j in range(p.horizon) for i in range(p.nx)], dtype=int)
        lbw, ubw = ocp.lbw.copy(), ocp.ubw.copy()
        xu = xi[np.isfinite(ubw[xi])]
        xl = xi[np.isfinite(lbw[xi])]
        parts = [g[eq.tolist()], g[up.tolist()] - t, g[lo.tolist()] + t, w[xu.tolist()] - t, w[xl.tolist()] + t]
        self.lbg = np.concatenate([lbg[eq], np.full(len(up), -np.inf), lbg[lo], np.full(len(xu), -np.inf), lbw[xl]])
        self.ubg = np.concatenate([ubg[eq], ubg[up], np.full(len(lo), np.inf), ubw[xu], np.full(len(xl), np.inf)])
        lbw[xi], ubw[xi] = -np.inf, np.inf
        self.lbx = np.concatenate([lbw, [0.0]])
        self.ubx = np.concatenate([ubw, [np.inf]])
        nlp = {"x": ca.vertcat(w, t), "p": prm, "f": t, "g": ca.vertcat(*parts)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-9,
                "ipopt.max_iter": 200, "ipopt.mu_strategy": "adaptive"}
        self.solver = ca.nlpsol("phase1", "ipopt", nlp, opts)
        self.viol = ca.Function("viol", [w, prm], [g])
        self.rollout = ocp.rollout_function

    def violation(self, w, prm) -> float:
        """Largest violation of the constraints and bounds of (8) at w."""
        g = np.asarray(self.viol(w, prm)).ravel()
        o = self.ocp
        v = np.concatenate([g - o.ubg, o.lbg - g, w - o.ubw, o.lbw - w])
        return float(max(0.0, np.max(v[np.isfinite(v)])))

    def solve(self, prm, us_guess):
        """(t*, inputs): t* = 0 at once when the re-simulated guess is already feasible."""
        w0 = np.asarray(self.rollout(np.asarray(us_guess, float).ravel(), prm)).ravel()
        t0 = self.violation(w0, prm)
        if t0 <= FEAS_TOL:
            return t0, us_guess
        t0 += 1e-3
        sol = self.solver(x0=np.concatenate([w0, [t0]]), p=prm, lbx=self.lbx, ubx=self.ubx,
                          lbg=self.lbg, ubg=self.ubg)
        x = np.asarray(sol["x"]).ravel()
        ok = self.solver.stats().get("success", False)
        return float(x[-1]) if ok else np.inf, self.ocp.unpack(x[:-1], prm)["u"]


def phase1(controller) -> Phase1:
    ocp = controller.ocp
    if ocp not in _SOLVERS:
        _SOLVERS[ocp] = Phase1(ocp)
    return _SOLVERS[ocp]


def region_grid(problem: Problem, controller, n: int = 25, span=None, mu0=None, Sigma0=None,
                return_violation: bool = False, refine: bool = True, axes=(0, 1)):
    """Feasibility of (8) for the initial belief (mu0, Sigma0) on an n x n grid of x0 over the
    states ``axes`` = (I, J), the other states of x0 fixed at the spec's x0 (a 2-D slice when nx > 2).

    Returns (x_I grid, x_J grid, feasible mask) and, with ``return_violation``, the phase-1 optimum t*
    (nan where it was not computed). With ``refine`` the phase-1 problem is solved on every other
    grid line first; a remaining point is solved only when its coarse neighbours disagree, else it
    inherits their common answer (features thinner than two grid steps can be missed).
    """
    p = problem
    mu0 = p.mu0 if mu0 is None else np.asarray(mu0, float)
    Sigma0 = p.Sigma0 if Sigma0 is None else np.asarray(Sigma0, float)
    I, J = axes
    lo = np.where(np.isfinite(p.x_min), p.x_min, -10.0)[[I, J]] if span is None else np.asarray(span[0], float)
    hi = np.where(np.isfinite(p.x_max), p.x_max, 10.0)[[I, J]] if span is None else np.asarray(span[1], float)
    g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    viol = np.full(g1.shape, np.nan)
    plans: dict = {}
    solver = phase1(controller)
    T = controller.terminal

    def solve(i, j, guess):
        x0 = np.array(p.x0, float)
        x0[[I, J]] = g1[i, j], g2[i, j]
        prm = controller.params(x0, mu0, Sigma0)
        if guess is None:
            guess = _terminal_inputs(p, T, x0, controller.r_x, controller.r_u)
        t, us = solver.solve(prm, guess)
        if not np.isfinite(t):  # retry from the terminal controller
            t, us = solver.solve(prm, _terminal_inputs(p, T, x0, controller.r_x, controller.r_u))
        viol[i, j] = t
        if np.isfinite(t):
            plans[(i, j)] = us
        return us if np.isfinite(t) else guess

    coarse = sorted(set(range(0, n, 2)) | {n - 1}) if refine else list(range(n))
    guess = None
    for a, i in enumerate(coarse):
        for j in (coarse if a % 2 == 0 else coarse[::-1]):
            guess = solve(i, j, guess)
    if refine:
        ok = viol <= FEAS_TOL
        for i in range(n):
            for j in range(n):
                if not np.isnan(viol[i, j]):
                    continue
                ii = [k for k in coarse if abs(k - i) <= 1 and (k == i or i not in coarse)]
                jj = [k for k in coarse if abs(k - j) <= 1 and (k == j or j not in coarse)]
                nb = [(a, b) for a in ii for b in jj if not np.isnan(viol[a, b])]
                votes = {bool(ok[a, b]) for a, b in nb}
                if len(votes) == 1:
                    ok[i, j] = votes.pop()
                    continue
                near = next((plans[q] for q in nb if q in plans), None)
                solve(i, j, near)
                ok[i, j] = viol[i, j] <= FEAS_TOL
        mask = ok
    else:
        mask = viol <= FEAS_TOL
    return (g1, g2, mask, viol) if return_violation else (g1, g2, mask)


def _terminal_inputs(p, T, x0, r_x, r_u):
    us, x = [], np.array(x0, float)
    for _ in range(p.horizon):
        u = np.clip(T.control(x, r_x, r_u), p.u_min, p.u_max)
        us.append(u)
        x = p.A @ x + p.B @ u
    return np.array(us)
