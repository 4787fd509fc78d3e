"""The statistics of a Monte Carlo campaign: exact Clopper-Pearson intervals per (step, chance
constraint), the summary of the counts, and the agreement of two campaigns within their intervals.

Time steps are never pooled (they are correlated within a run) and step 0 is reported apart
because x_0 is given: its violations depend only on x_0 and the prior, not on the controller.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy.stats import beta as beta_dist

from pacgen.controllers import status as st
from pacgen.errors import SpecError

CONFIDENCE = 0.95


def clopper_pearson(k, n, confidence: float = CONFIDENCE):
    """Exact two-sided Clopper-Pearson interval for k successes out of n (arrays broadcast).

    Identical to ``scipy.stats.binomtest(k, n).proportion_ci(confidence, method="exact")``.
    """
    k = np.asarray(k, dtype=float)
    n = np.broadcast_to(np.asarray(n, dtype=float), k.shape)
    alpha = 1.0 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, beta_dist.ppf(alpha / 2, k, n - k + 1), 0.0)
        hi = np.where(k < n, beta_dist.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
    return np.nan_to_num(lo, nan=0.0), np.nan_to_num(hi, nan=1.0)


@dataclasses.dataclass
class Summary:
    """Counts, rates and intervals per time step (rows 0..steps) and chance constraint (columns)."""

    runs: int
    steps: int
    backend: str
    epsilon: np.ndarray
    counts: np.ndarray          # (steps+1) x nc violation counts
    rate: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    fallback_runs: int          # runs with at least one fallback (status < 0)
    iteration_limit_runs: int   # runs with at least one iteration-limit step (status 1)
    feasible_runs: int          # runs in which every solve succeeded (status >= 0)
    fallback_steps: int
    status_runs: dict           # status code -> number of runs in which it occurred at least once
    fallback_details: dict      # detail name -> fallback steps (status < 0) the solver gave that reason for
    mean_cost: float            # mean closed-loop cost sum_k l(xi_k, u_k) over runs
    std_cost: float
    wall_s: float
    seed: int
    jobs: int
    failing: list               # [(constraint, step, rate, upper)] with upper > eps, steps >= 1
    after_fallback: dict = dataclasses.field(default_factory=dict)  # violations at k+1 after a fallback at k
    trajectories: dict = dataclasses.field(default_factory=dict)  # a few runs for the fan plot
    violated: np.ndarray | None = None    # runs x (steps+1) x nc, when run() produced it
    iterations: np.ndarray | None = None  # runs x steps
    status: np.ndarray | None = None      # runs x steps

    @property
    def passed(self) -> bool:
        """Shown within eps: every upper 95% bound of every step >= 1 is <= eps (a one-sided proof)."""
        return not self.failing

    @property
    def exceeding(self) -> list:
        """(constraint, step, rate, lower) where even the lower 95% bound is above eps, steps >= 1:
        a violation rate significantly higher than eps (the check a broken controller fails)."""
        return [(int(i), int(k), float(self.rate[k, i]), float(self.lower[k, i]))
                for i in range(self.counts.shape[1]) for k in range(1, self.steps + 1)
                if self.lower[k, i] > self.epsilon[i]]

    @property
    def consistent(self) -> bool:
        """No step >= 1 has a violation rate significantly above eps (every lower bound <= eps)."""
        return not self.exceeding

    def constraint_rows(self) -> list:
        rows = []
        for i in range(self.counts.shape[1]):
            r, u = self.rate[1:, i], self.upper[1:, i]
            worst = int(np.argmax(u)) + 1 if u.size else 0
            rows.append({
                "index": i, "epsilon": float(self.epsilon[i]),
                "max_rate": float(r.max()) if r.size else 0.0,
                "max_rate_step": int(np.argmax(r)) + 1 if r.size else 0,
                "max_upper_bound": float(u.max()) if u.size else 0.0,
                "worst_step": worst,
                "worst_step_violations": int(self.counts[worst, i]),
                "worst_step_lower_bound": float(self.lower[worst, i]),
                "step0_rate": float(self.rate[0, i]),
                "step0_interval": [float(self.lower[0, i]), float(self.upper[0, i])],
                "passed": bool(np.all(u <= self.epsilon[i])),
                "failing_steps": [int(k) + 1 for k in np.flatnonzero(u > self.epsilon[i])],
            })
        return rows

    def to_dict(self, per_step: bool = True) -> dict:
        out = {
            "runs": self.runs, "steps": self.steps, "backend": self.backend,
            "constraints": self.constraint_rows(),
            "fallbacks": self.fallback_runs,
            "fallback_steps": self.fallback_steps,
            "after_fallback": self.after_fallback,
            "iteration_limit_runs": self.iteration_limit_runs,
            "feasible_runs": self.feasible_runs,
            "terminal_relaxed_runs": self.status_runs.get(st.TERMINAL_RELAXED, 0),
            "status_runs": {str(c): n for c, n in sorted(self.status_runs.items())},
            "fallback_details": self.fallback_details,
            "mean_cost": self.mean_cost, "std_cost": self.std_cost,
            "passed": self.passed,
            "failing": [{"constraint": c, "step": k, "rate": r, "upper_bound": u} for c, k, r, u in self.failing],
            "consistent": self.consistent,
            "significantly_above": [{"constraint": c, "step": k, "rate": r, "lower_bound": lo}
                                    for c, k, r, lo in self.exceeding],
            "confidence": CONFIDENCE, "seed": self.seed, "jobs": self.jobs,
            "wall_s": self.wall_s,
        }
        if per_step:
            out["per_step"] = {"violations": self.counts.tolist(), "rate": self.rate.tolist(),
                               "lower": self.lower.tolist(), "upper": self.upper.tolist()}
        return out


def summarize(violated: np.ndarray, epsilon, status: np.ndarray | None = None, cost: np.ndarray | None = None,
              backend: str = "", wall_s: float = 0.0, seed: int = 0, jobs: int = 1,
              detail: np.ndarray | None = None) -> Summary:
    """Statistics from per-run data: ``violated`` runs x (steps+1) x nc bool, ``status`` and ``detail``
    (the solver's reason, pacgen.controllers.status.DETAILS) runs x steps."""
    violated = np.asarray(violated, bool)
    runs, steps1, nc = violated.shape
    epsilon = np.broadcast_to(np.asarray(epsilon, float), (nc,)).copy()
    counts = violated.sum(axis=0)
    rate = counts / runs
    lower, upper = clopper_pearson(counts, runs)
    status = np.zeros((runs, steps1 - 1), int) if status is None else np.asarray(status)
    cost = np.zeros(runs) if cost is None else np.asarray(cost, float)
    failing = [(int(i), int(k), float(rate[k, i]), float(upper[k, i]))
               for i in range(nc) for k in range(1, steps1) if upper[k, i] > epsilon[i]]
    return Summary(
        runs=runs, steps=steps1 - 1, backend=backend, epsilon=epsilon, counts=counts, rate=rate,
        lower=lower, upper=upper,
        fallback_runs=int(np.sum(np.any(status < 0, axis=1))),
        iteration_limit_runs=int(np.sum(np.any(status == st.ITERATION_LIMIT, axis=1))),
        feasible_runs=int(np.sum(np.all(status >= 0, axis=1))),
        fallback_steps=int(np.sum(status < 0)),
        status_runs={int(c): int(np.sum(np.any(status == c, axis=1))) for c in np.unique(status)},
        fallback_details=fallback_details(status, detail),
        mean_cost=float(np.mean(cost)) if runs else float("nan"),
        std_cost=float(np.std(cost)) if runs else float("nan"),
        wall_s=wall_s, seed=seed, jobs=jobs, failing=failing, after_fallback=after_fallback(violated, status))


def fallback_details(status: np.ndarray, detail: np.ndarray | None) -> dict:
    """Fallback steps (status < 0) counted by the solver's reason (detail name); {} without details."""
    if detail is None:
        return {}
    codes = np.asarray(detail)[np.asarray(status) < 0]
    return {st.detail_name(int(c)): int(np.sum(codes == c)) for c in np.unique(codes)}


def after_fallback(violated: np.ndarray, status: np.ndarray) -> dict:
    """How safe the fallback inputs were: over all (run, step k) with status_k < 0, the share with
    a violation at step k+1 (the step that input decides), per constraint, with its exact interval.
    (Steps are pooled here on purpose: this rates the fallback input, not a time step.)"""
    mask = np.asarray(status) < 0
    n = int(mask.sum())
    counts = [int(violated[:, 1:, i][mask].sum()) for i in range(violated.shape[2])]
    lo, hi = clopper_pearson(np.array(counts), max(n, 1))
    return {"steps": n, "violations": counts,
            "rate": [c / n if n else 0.0 for c in counts],
            "interval": [[float(a), float(b)] if n else [0.0, 1.0] for a, b in zip(lo, hi)]}


def agreement(a, b, confidence: float = CONFIDENCE) -> dict:
    """Whether two Monte Carlo results (``Summary`` or ``Counts``) agree, per cell (step k >= 1, constraint i).

    Pointwise: the two ``confidence`` intervals of every cell overlap. With many cells (80 for 40
    steps and 2 constraints) a disjoint pair or two are expected by chance alone even for one and
    the same controller, so the verdict ``agree`` uses simultaneous intervals: Bonferroni, at
    1 - (1 - confidence) / cells per cell, which hold for all cells of one result at once with
    probability >= ``confidence``. Step 0 is left out (x_0 is given: it does not depend on the
    controller)."""
    ca_, cb = np.asarray(a.counts), np.asarray(b.counts)
    if ca_.shape != cb.shape:
        raise SpecError("--compare", f"the two runs have {ca_.shape[0] - 1} and {cb.shape[0] - 1} steps, "
                        f"{ca_.shape[1]} and {cb.shape[1]} constraints: the same steps and constraints are needed")
    cells = int(ca_[1:].size)

    def disjoint(level):
        la, ua = clopper_pearson(ca_[1:], a.runs, level)
        lb, ub = clopper_pearson(cb[1:], b.runs, level)
        apart = (la > ub) | (lb > ua)
        return [(int(k) + 1, int(i)) for k, i in zip(*np.nonzero(apart))]

    pointwise = disjoint(confidence)
    level = 1.0 - (1.0 - confidence) / max(1, cells)
    simultaneous = disjoint(level)
    return {"cells": cells, "confidence": confidence,
            "disjoint": len(pointwise), "disjoint_cells": pointwise,
            "simultaneous_confidence": level, "disjoint_simultaneous": len(simultaneous),
            "disjoint_simultaneous_cells": simultaneous, "agree": not simultaneous}


@dataclasses.dataclass
class Counts:
    """Violation counts of a finished run (what ``agreement`` needs), e.g. read back from --json."""

    runs: int
    counts: np.ndarray   # (steps+1) x nc
    backend: str = ""


def load_counts(path: str | Path) -> Counts:
    """A previous run's ``pacgen montecarlo --json`` output, for ``--compare``."""

    try:
        d = json.loads(Path(path).read_text())
        counts = np.asarray(d["per_step"]["violations"], int)
        runs = int(d["runs"])
    except FileNotFoundError:
        raise SpecError("--compare", f"{path}: no such file") from None
    except (OSError, ValueError, TypeError, KeyError) as exc:
        raise SpecError("--compare", f"{path}: not a `pacgen montecarlo --json` output with per-step tables "
                        f"(run without --no-per-step): {exc!r}") from None
    if counts.ndim != 2 or runs < 1 or np.any(counts < 0) or np.any(counts > runs):
        raise SpecError("--compare", f"{path}: per_step.violations must be a (steps+1) x constraints table of "
                        f"counts between 0 and runs = {runs}")
    return Counts(runs, counts, str(d.get("backend", "")))
