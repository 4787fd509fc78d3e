"""Closed-loop simulation: plant (11), true environment (19), estimator (20), any controller.

Timing convention at step k: the controller sees (x_k, mu_k, Sigma_k) and returns u_k; the
environment is measured with the perception quality of (x_k, u_k) (19b); the estimator (20)
gives (mu_{k+1}, Sigma_{k+1}); the plant moves to x_{k+1} = A x_k + B u_k (11a).
A controller is any object with ``solve(x, mu, Sigma) -> SolveResult`` and ``reset()``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from pacgen.model import Model
from pacgen.problem.scenario import Noise
from pacgen.problem.spec import Problem


@dataclasses.dataclass
class Trajectory:
    """Everything recorded along one closed-loop run (k = 0..steps for states, 0..steps-1 for inputs)."""

    x: np.ndarray
    u: np.ndarray
    mu: np.ndarray
    Sigma: np.ndarray
    xe: np.ndarray
    y: np.ndarray
    gamma: np.ndarray         # gamma(M_k) of (9) at the true estimate, (steps+1) x nc
    status: np.ndarray
    iterations: np.ndarray
    solve_time_s: np.ndarray
    cost: np.ndarray          # V_N at each step's plan
    stage_cost: np.ndarray    # l(xi_k, u_k) of (21a)+(22)
    violated: np.ndarray      # (steps+1) x nc: h_s x_k + h_e xe_k > h_b (true constraint)
    plans: list = dataclasses.field(default_factory=list)  # SolveResult per step (not exported)

    def __repr__(self) -> str:
        """The run in one line; the arrays stay in the attributes."""
        return (f"Trajectory({len(self.u)} steps, x_final={np.round(self.x[-1], 4).tolist()}, "
                f"violations={self.violations}, fallback steps={int(np.sum(self.status < 0))}, "
                f"closed-loop cost={float(self.stage_cost.sum()):.6g})")

    @property
    def violations(self) -> int:
        """Time steps and constraints at which the true constraint h_s x + h_e xe <= h_b was violated."""
        return int(self.violated.sum())

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name).tolist() for f in dataclasses.fields(self) if f.name != "plans"}
        out["violations"] = self.violations
        out["closed_loop_cost"] = float(self.stage_cost.sum())
        return out

    def save(self, path: str | Path) -> None:
        """Export to ``.npz`` or ``.json`` (by suffix)."""
        path = Path(path)
        if path.suffix == ".json":
            path.write_text(json.dumps(self.to_dict()))
        else:
            np.savez(path, **{k: np.asarray(v) for k, v in self.to_dict().items()})


def stage_cost(problem: Problem, x, u, Sigma, r_x, r_u, Sigma_r) -> float:
    """l(xi, u) = ||x - r^x||_Qc^2 + ||u - r^u||_Rc^2 + S_c ||Sigma - Sigma^r||_F^2, (21a) + (22)."""
    dx, du = x - r_x, u - r_u
    return float(dx @ problem.Q @ dx + du @ problem.R @ du + problem.S * np.sum((Sigma - Sigma_r) ** 2))


def simulate(problem: Problem, controller, steps: int | None = None, seed: int | None = None,
             noise: Noise | None = None, x0=None, mu0=None, Sigma0=None, progress=None) -> Trajectory:
    """Run the closed loop; ``noise`` replays a previous run's draws exactly."""
    p, model = problem, Model(problem)
    steps = p.steps if steps is None else steps
    noise = noise or Noise.draw(p, steps, p.seed if seed is None else seed)
    x = np.array(p.x0 if x0 is None else x0, float)
    mu = np.array(p.mu0 if mu0 is None else mu0, float)
    Sigma = np.array(p.Sigma0 if Sigma0 is None else Sigma0, float)
    xe = noise.xe0.copy()
    controller.reset()
    rec = {k: [] for k in ("x", "u", "mu", "Sigma", "xe", "y", "status", "iterations", "solve_time_s",
                           "cost", "stage_cost", "gamma")}
    plans = []
    r_x, r_u = getattr(controller, "r_x", p.r_x), getattr(controller, "r_u", p.r_u)
    for k in range(steps):
        res = controller.solve(x, mu, Sigma)
        u = np.asarray(res.u, float)
        C, D = model.sensing_np(x, u, xe)
        y = C @ xe + D @ noise.zeta[k]                       # (19b), true environment
        if model.sensing_uses_xe or k == 0:
            Sigma_r = model.sigma_ref(r_x, r_u, mu)
        for key, val in (("x", x), ("u", u), ("mu", mu), ("Sigma", Sigma), ("xe", xe), ("y", y),
                         ("status", res.status), ("iterations", res.iterations),
                         ("solve_time_s", res.solve_time_s), ("cost", res.cost),
                         ("stage_cost", stage_cost(p, x, u, Sigma, r_x, r_u, Sigma_r)),
                         ("gamma", model.gamma_np(mu, Sigma))):
            rec[key].append(val)
        plans.append(res)
        mu, Sigma = model.estimate(x, u, y, mu, Sigma)       # (20)
        x = p.A @ x + p.B @ u                                # (11a)
        xe = p.Ae @ xe + p.Be @ noise.psi[k]                 # (19a)
        if progress:
            progress(k + 1, steps)
    rec["x"].append(x)
    rec["mu"].append(mu)
    rec["Sigma"].append(Sigma)
    rec["xe"].append(xe)
    rec["gamma"].append(model.gamma_np(mu, Sigma))
    arr = {k: np.array(v) for k, v in rec.items()}
    violated = (arr["x"] @ p.h_s.T + arr["xe"] @ p.h_e.T) > p.h_b
    return Trajectory(**arr, violated=violated, plans=plans)
