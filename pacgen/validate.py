"""Validation: the compiled C controllers against the IPOPT reference on the same data.

Two checks per backend and seed: (1) open-loop replay: the C controller is fed exactly the
states and estimates of the reference closed loop, step by step, and its input is compared;
(2) its own closed loop from the same noise draws, compared state by state.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from pacgen.ocp import ReferenceController
from pacgen.simulate import Noise, simulate
from pacgen.spec import Problem

TIGHT_IPOPT = {"ipopt.tol": 1e-12, "ipopt.bound_relax_factor": 0.0}
DU_TOLERANCE = {"nlp": 1e-5, "rti": 1e-3}


@dataclasses.dataclass
class BackendReport:
    backend: str
    max_abs_du: float
    max_abs_dx_closed_loop: float
    steps: int
    statuses: dict
    passed: bool
    extra: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("backend", "max_abs_du", "max_abs_dx_closed_loop", "steps",
                                           "statuses", "passed")}
        d.update(self.extra)
        return d


def reference_runs(problem: Problem, steps: int, seeds: int, reference: ReferenceController | None = None):
    """Reference closed loops with tight IPOPT settings, with their noise for replay."""
    reference = reference or ReferenceController(problem, ipopt_options=TIGHT_IPOPT)
    runs = []
    for seed in range(seeds):
        noise = Noise.draw(problem, steps, problem.seed + seed)
        runs.append((noise, simulate(problem, reference, steps=steps, noise=noise)))
    return runs


def validate_backend(problem: Problem, controller, runs, tolerance: float | None = None) -> BackendReport:
    """Compare one C controller with the reference runs."""
    du, dx, statuses, steps = 0.0, 0.0, Counter(), 0
    for noise, ref in runs:
        controller.reset()
        for k in range(ref.u.shape[0]):
            res = controller.solve(ref.x[k], ref.mu[k], ref.Sigma[k])
            statuses[int(res.status)] += 1
            du = max(du, float(np.max(np.abs(res.u - ref.u[k]))))
            steps += 1
        own = simulate(problem, controller, steps=ref.u.shape[0], noise=noise)
        dx = max(dx, float(np.max(np.abs(own.x - ref.x))))
    tol = DU_TOLERANCE.get(controller.backend, 1e-5) if tolerance is None else tolerance
    passed = du <= tol and all(code >= 0 for code in statuses)
    return BackendReport(controller.backend, du, dx, steps, {str(k): v for k, v in sorted(statuses.items())},
                         bool(passed), {"tolerance_du": tol})
