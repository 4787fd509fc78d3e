"""Recursive-feasibility region (Fig. 2): initial states x0 for which the OCP (8) is feasible."""

from __future__ import annotations

import numpy as np

from pacgen.spec import Problem


def region_grid(problem: Problem, controller, n: int = 25, span=None):
    """Feasibility of (8) for the initial (mu0, Sigma0) on an n x n grid of x0 (2-state systems).

    Each point solves the OCP from a forward-simulated guess; feasible means the solver converged
    to a point satisfying all constraints (a phase-1 answer: the cost only steers the search).
    """
    lo = np.where(np.isfinite(problem.x_min), problem.x_min, -10.0) if span is None else span[0]
    hi = np.where(np.isfinite(problem.x_max), problem.x_max, 10.0) if span is None else span[1]
    g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    mask = np.zeros_like(g1, dtype=bool)
    for idx in np.ndindex(g1.shape):
        controller.reset()
        res = controller.solve(np.array([g1[idx], g2[idx]]), problem.mu0, problem.Sigma0)
        mask[idx] = res.status >= 0
    controller.reset()
    return g1, g2, mask
