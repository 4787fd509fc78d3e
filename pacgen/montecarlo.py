"""Monte Carlo check of the chance constraints (4): R independent closed loops, exact intervals.

Each run draws the true environment state from the prior, xe_0 ~ N(mu0, Sigma0), and its own
process and measurement noise from child ``i`` of ``numpy.random.SeedSequence(seed)``, so every
run is reproducible on its own and the result does not depend on how runs are spread over worker
processes. Per chance constraint i and time step k the number of runs with a true violation
h_s x_k + h_e xe_k > h_b is counted; time steps are never pooled (they are correlated within a
run), and step 0 is reported apart because x_0 is given: its violations depend only on x_0 and the
prior, not on the controller. Each count gets an exact Clopper-Pearson 95% interval; the check
passes when every upper bound of every step k >= 1 is within epsilon_i.

The closed loop is the one of ``pacgen.simulate`` (same timing convention and noise draws). For
the C backends it runs through the library's own ``P_solve``, ``P_sensing`` and ``P_estimate``
with preallocated buffers, which keeps the Python overhead per step to a few microseconds.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.stats import beta as beta_dist

from pacgen import status as st
from pacgen.errors import SpecError
from pacgen.model import Model
from pacgen.simulate import Noise, simulate
from pacgen.spec import Problem

CONFIDENCE = 0.95
TERMINAL_RELAXED = getattr(st, "TERMINAL_RELAXED", 2)  # solved without the terminal set (8h)
BACKENDS = ("reference", "nlp", "rti")


# ----------------------------------------------------------------------------- statistics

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
        """Shown within eps: every upper 95% bound of every step >= 1 is <= eps (the issue's check)."""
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
            "terminal_relaxed_runs": self.status_runs.get(TERMINAL_RELAXED, 0),
            "status_runs": {str(c): n for c, n in sorted(self.status_runs.items())},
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
              backend: str = "", wall_s: float = 0.0, seed: int = 0, jobs: int = 1) -> Summary:
    """Statistics from per-run data: ``violated`` runs x (steps+1) x nc bool, ``status`` runs x steps."""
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
        mean_cost=float(np.mean(cost)) if runs else float("nan"),
        std_cost=float(np.std(cost)) if runs else float("nan"),
        wall_s=wall_s, seed=seed, jobs=jobs, failing=failing, after_fallback=after_fallback(violated, status))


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


# ----------------------------------------------------------------------------- one run

def run_seed(seed: int, index: int) -> np.random.SeedSequence:
    """Run ``index``'s seed: child ``index`` of ``SeedSequence(seed)`` (same as ``.spawn(R)[index]``)."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


def prior_problem(problem: Problem) -> Problem:
    """The problem without ``simulation.xe``, so that ``Noise.draw`` samples xe_0 from N(mu0, Sigma0)."""
    return problem if problem.xe is None else problem.replace(xe=None)


def draw_noise(problem: Problem, steps: int, seed: int, index: int, prior: Problem | None = None) -> Noise:
    """Run ``index``'s draws: xe_0 from the prior N(mu0, Sigma0) (never ``simulation.xe``) and noise.
    ``prior`` is ``prior_problem(problem)`` when the caller has it already."""
    return Noise.draw(prior or prior_problem(problem), steps, run_seed(seed, index))


@dataclasses.dataclass
class RunData:
    x: np.ndarray           # (steps+1) x nx
    u: np.ndarray           # steps x nu
    xe: np.ndarray          # (steps+1) x ne
    mu: np.ndarray          # (steps+1) x ne
    Sigma: np.ndarray       # (steps+1) x ne x ne
    status: np.ndarray      # steps
    iterations: np.ndarray  # steps
    solve_time_s: np.ndarray


class PythonLoop:
    """The closed loop of any controller object through ``pacgen.simulate`` (reference, test fakes)."""

    def __init__(self, problem: Problem, controller):
        self.problem, self.controller = problem, controller

    def run(self, noise: Noise, steps: int) -> RunData:
        tr = simulate(self.problem, self.controller, steps=steps, noise=noise)
        return RunData(tr.x, tr.u, tr.xe, tr.mu, tr.Sigma, tr.status, tr.iterations, tr.solve_time_s)


class CLoop:
    """The closed loop of ``pacgen.simulate`` for a loaded C controller, with its own C functions.

    Plant (11a), environment (19a) and measurement (19b) are computed here with numpy; the solve,
    the sensing matrices and the estimator (20) are the library's ``P_solve``, ``P_sensing`` and
    ``P_estimate`` called through cffi on preallocated buffers.
    """

    def __init__(self, problem: Problem, controller):
        p, c = problem, controller
        self.problem, self.controller = p, c
        ffi, lib, P = c.ffi, c.lib, c.prefix
        self._solve = getattr(lib, f"{P}_solve")
        self._estimate = getattr(lib, f"{P}_estimate")
        self._sensing = getattr(lib, f"{P}_sensing")
        self._get_info = getattr(lib, f"{P}_get_info")
        self.ws, self.info = c.ws, c._info
        self.x, self.u = np.zeros(p.nx), np.zeros(p.nu)
        self.mu, self.S = np.zeros(p.ne), np.zeros(p.ne * p.ne)
        self.xe, self.y = np.zeros(p.ne), np.zeros(p.nye)
        self.C, self.D = np.zeros(p.nye * p.ne), np.zeros(p.nye * p.nzeta)
        self.C2, self.D2 = self.C.reshape(p.nye, p.ne), self.D.reshape(p.nye, p.nzeta)
        buf = lambda a: ffi.from_buffer("double[]", a)  # noqa: E731
        self.px, self.pu, self.pmu, self.pS = buf(self.x), buf(self.u), buf(self.mu), buf(self.S)
        self.pxe, self.py, self.pC, self.pD = buf(self.xe), buf(self.y), buf(self.C), buf(self.D)

    def run(self, noise: Noise, steps: int) -> RunData:
        p = self.problem
        X = np.empty((steps + 1, p.nx))
        U = np.empty((steps, p.nu))
        MU = np.empty((steps + 1, p.ne))
        SIG = np.empty((steps + 1, p.ne * p.ne))
        XE = np.empty((steps + 1, p.ne))
        status = np.empty(steps, int)
        iters = np.empty(steps, int)
        times = np.empty(steps)
        # the environment (19a) does not depend on the control: its whole path up front
        XE[0] = noise.xe0
        drift = noise.psi @ p.Be.T
        for k in range(steps):
            XE[k + 1] = p.Ae @ XE[k] + drift[k]
        zeta = noise.zeta
        A, B = p.A, p.B
        x, u, mu, S, xe, y, C2, D2 = self.x, self.u, self.mu, self.S, self.xe, self.y, self.C2, self.D2
        x[:] = p.x0
        mu[:] = p.mu0
        S[:] = p.Sigma0.ravel()
        self.controller.reset()
        solve, sensing, estimate, get_info = self._solve, self._sensing, self._estimate, self._get_info
        ws, info = self.ws, self.info
        px, pu, pmu, pS, pxe, py, pC, pD = self.px, self.pu, self.pmu, self.pS, self.pxe, self.py, self.pC, self.pD
        for k in range(steps):
            X[k] = x
            MU[k] = mu
            SIG[k] = S
            status[k] = solve(ws, px, pmu, pS, pu)
            get_info(ws, info)
            iters[k] = info.iterations
            times[k] = info.solve_time_s
            U[k] = u
            xe[:] = XE[k]
            sensing(px, pu, pxe, pC, pD)
            np.add(C2 @ xe, D2 @ zeta[k], out=y)           # (19b) at the true environment
            estimate(ws, px, pu, py, pmu, pS)                # (20), in place
            np.add(A @ x, B @ u, out=x)                      # (11a)
        X[steps] = x
        MU[steps] = mu
        SIG[steps] = S
        return RunData(X, U, XE, MU, SIG.reshape(steps + 1, p.ne, p.ne), status, iters, times)


def closed_loop_cost(problem: Problem, model: Model, data: RunData, r_x, r_u, sigma_r) -> float:
    """sum_k l(xi_k, u_k) of (21a) + (22) as in ``pacgen.simulate`` (vectorized over k)."""
    p = problem
    steps = data.u.shape[0]
    dx, du = data.x[:steps] - r_x, data.u - r_u
    if sigma_r is None:  # Sigma^r depends on mu_k when the sensing involves xe
        sig = np.array([model.sigma_ref(r_x, r_u, data.mu[k]) for k in range(steps)])
    else:
        sig = sigma_r
    dS = data.Sigma[:steps] - sig
    return float(np.einsum("ki,ij,kj->", dx, p.Q, dx) + np.einsum("ki,ij,kj->", du, p.R, du)
                 + p.S * np.sum(dS ** 2))


# ----------------------------------------------------------------------------- workers

@dataclasses.dataclass
class ControllerRecipe:
    """How a worker obtains its controller: a built C directory, the reference, or a factory."""

    backend: str
    problem: Problem                      # the problem the closed loop and the statistics use
    directory: str | None = None          # C backends: a `pacgen build` output, loaded per process
    factory: Callable | None = None       # tests: factory(problem) -> controller (runs in-process)

    def make(self):
        if self.factory is not None:
            return self.factory(self.problem)
        if self.directory is not None:
            from pacgen.runtime import load

            return load(self.directory)
        from pacgen.ocp import ReferenceController

        return ReferenceController(self.problem)


class Worker:
    """One process's controller, built or loaded once, and its loop."""

    def __init__(self, recipe: ControllerRecipe, steps: int, seed: int, keep: int):
        from pacgen.runtime import CController

        self.problem, self.steps, self.seed, self.keep = recipe.problem, steps, seed, keep
        self.controller = recipe.make()
        self.loop = CLoop(self.problem, self.controller) if isinstance(self.controller, CController) \
            else PythonLoop(self.problem, self.controller)
        self.model = Model(self.problem)
        self.prior = prior_problem(self.problem)
        p = self.problem
        self.r_x = getattr(self.controller, "r_x", p.r_x)
        self.r_u = getattr(self.controller, "r_u", p.r_u)
        self.sigma_r = None if self.model.sensing_uses_xe else self.model.sigma_ref(self.r_x, self.r_u, p.mu0)

    def run_chunk(self, start: int, stop: int) -> dict:
        p, steps = self.problem, self.steps
        n = stop - start
        violated = np.empty((n, steps + 1, p.nc), bool)
        status = np.empty((n, steps), np.int8)
        iters = np.empty((n, steps), np.int32)
        cost = np.empty(n)
        kept = {}
        for j, i in enumerate(range(start, stop)):
            data = self.loop.run(draw_noise(p, steps, self.seed, i, self.prior), steps)
            violated[j] = (data.x @ p.h_s.T + data.xe @ p.h_e.T) > p.h_b
            status[j] = data.status
            iters[j] = data.iterations
            cost[j] = closed_loop_cost(p, self.model, data, self.r_x, self.r_u, self.sigma_r)
            if i < self.keep:
                kept[i] = {"x": data.x, "xe": data.xe, "u": data.u}
        return {"start": start, "violated": violated, "status": status, "iterations": iters, "cost": cost,
                "kept": kept}


_WORKER: Worker | None = None


def _init_worker(recipe, steps, seed, keep):
    global _WORKER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER = Worker(recipe, steps, seed, keep)


def _run_chunk(bounds):
    return _WORKER.run_chunk(*bounds)


def _chunks(runs: int, jobs: int) -> list:
    size = max(1, min(100, -(-runs // (8 * jobs))))
    return [(s, min(runs, s + size)) for s in range(0, runs, size)]


class ProgressBar:
    """A progress bar on stderr: redrawn in place on a terminal, every 10% otherwise."""

    def __init__(self, total: int, label: str = "montecarlo", stream=None, enabled: bool = True):
        self.total, self.label, self.done = total, label, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self._last_decile = -1

    def update(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        frac = self.done / max(1, self.total)
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        if self.tty:
            width = 30
            bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
            self.stream.write(f"\r{self.label} [{bar}] {self.done}/{self.total} runs, "
                              f"{elapsed:.0f} s, eta {eta:.0f} s ")
            if self.done >= self.total:
                self.stream.write("\n")
        elif int(10 * frac) > self._last_decile:
            self._last_decile = int(10 * frac)
            self.stream.write(f"{self.label}: {self.done}/{self.total} runs ({elapsed:.0f} s)\n")
        self.stream.flush()


def default_jobs() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run(problem: Problem, backend: str = "nlp", runs: int = 1000, steps: int | None = None,
        jobs: int | None = None, seed: int | None = None, directory: str | Path | None = None,
        factory: Callable | None = None, keep: int = 100, progress: bool = False,
        check_problem: Problem | None = None) -> Summary:
    """R independent closed loops of one controller, spread over ``jobs`` processes.

    ``backend`` "reference" uses the IPOPT reference; "nlp"/"rti" build the C controller once into
    a temporary directory (or use the given ``directory``) and every worker loads it. ``factory``
    (tests) replaces the controller by ``factory(problem)`` (with jobs = 1 it runs in this process).
    ``check_problem`` (default ``problem``) gives the epsilon the rates are checked against.
    """
    if runs < 1:
        raise SpecError("--runs", "must be a positive integer")
    steps = problem.steps if steps is None else steps
    if steps < 1:
        raise SpecError("--steps", "must be a positive integer")
    seed = problem.seed if seed is None else seed
    jobs = default_jobs() if jobs is None else jobs
    if jobs < 1:
        raise SpecError("--jobs", "must be a positive integer")
    jobs = min(jobs, runs)
    eps = (check_problem or problem).epsilon
    with tempfile.TemporaryDirectory(prefix="pacgen-mc-") as tmp:
        if factory is None and backend != "reference" and directory is None:
            if backend not in BACKENDS:
                raise SpecError("--backend", f"unknown backend {backend!r} ({', '.join(BACKENDS)})")
            from pacgen import codegen

            directory = codegen.build(problem, backend, Path(tmp)).directory
        recipe = ControllerRecipe(backend, problem, str(directory) if directory else None, factory)
        t0 = time.perf_counter()
        bar = ProgressBar(runs, f"montecarlo {backend}", enabled=progress)
        parts = []
        chunks = _chunks(runs, jobs)
        if jobs == 1:
            worker = Worker(recipe, steps, seed, keep)
            for a, b in chunks:
                parts.append(worker.run_chunk(a, b))
                bar.update(b - a)
        else:
            ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
            with ctx.Pool(jobs, initializer=_init_worker, initargs=(recipe, steps, seed, keep)) as pool:
                for part in pool.imap_unordered(_run_chunk, chunks):
                    parts.append(part)
                    bar.update(part["violated"].shape[0])
        wall = time.perf_counter() - t0
    parts.sort(key=lambda d: d["start"])
    violated = np.concatenate([d["violated"] for d in parts])
    status = np.concatenate([d["status"] for d in parts]).astype(int)
    cost = np.concatenate([d["cost"] for d in parts])
    summary = summarize(violated, eps, status, cost, backend=backend, wall_s=wall, seed=seed, jobs=jobs)
    kept = {}
    for d in parts:
        kept.update(d["kept"])
    summary.trajectories = {k: kept[k] for k in sorted(kept)}
    summary.violated = violated
    summary.iterations = np.concatenate([d["iterations"] for d in parts])
    summary.status = status
    return summary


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
    import json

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


def agreement_report(a, b, result: dict) -> str:
    """Text of ``agreement``: the verdict, the counts, and the pointwise-disjoint cells."""
    lines = [f"agreement with {b.backend or 'the other run'} ({b.runs} runs): "
             f"{'agree' if result['agree'] else 'DISAGREE'} (simultaneous {100 * result['confidence']:.0f}% "
             f"intervals: {result['disjoint_simultaneous']} of {result['cells']} cells apart; pointwise "
             f"{100 * result['confidence']:.0f}% intervals: {result['disjoint']} apart)"]
    for k, i in result["disjoint_cells"]:
        cells = []
        for s in (a, b):
            lo, hi = clopper_pearson(s.counts[k, i], s.runs, result["confidence"])
            cells.append(f"{s.counts[k, i] / s.runs:.4f} [{float(lo):.4f}, {float(hi):.4f}]")
        lines.append(f"  step {k}, constraint {i}: {cells[0]} vs {cells[1]}"
                     + ("" if (k, i) in result["disjoint_simultaneous_cells"] else " (overlap simultaneously)"))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- reporting

def text_report(problem: Problem, s: Summary) -> str:
    lines = [f"{problem.name}: {s.runs} runs x {s.steps} steps, backend {s.backend}, seed {s.seed}, "
             f"{s.jobs} job(s), {s.wall_s:.1f} s "
             f"(tightening {problem.options['tightening']!r}"
             + ("" if problem.options["terminal_set"] else ", no terminal set")
             + ", xe ~ N(mu0, Sigma0) per run)"]
    for row in s.constraint_rows():
        i = row["index"]
        k = row["worst_step"]
        lines.append(
            f"  constraint {i} (eps = {row['epsilon']:.3g}): worst step {k}: "
            f"{row['worst_step_violations']}/{s.runs} = {s.rate[k, i]:.4f}, 95% CI "
            f"[{s.lower[k, i]:.4f}, {s.upper[k, i]:.4f}]; max rate {row['max_rate']:.4f} "
            f"(step {row['max_rate_step']}); step 0 (x0 and prior only): {s.rate[0, i]:.4f} "
            f"[{row['step0_interval'][0]:.4f}, {row['step0_interval'][1]:.4f}]  "
            + ("ok" if row["passed"] else f"EXCEEDS eps at step(s) {_ranges(row['failing_steps'])}"))
    lines.append(f"  runs: {s.feasible_runs} stayed feasible, {s.fallback_runs} fell back at least once "
                 f"({s.fallback_steps} steps), {s.iteration_limit_runs} hit an iteration limit, "
                 f"{s.status_runs.get(TERMINAL_RELAXED, 0)} dropped the terminal set at some step; "
                 f"mean closed-loop cost {s.mean_cost:.4f} (sd {s.std_cost:.4f})")
    af = s.after_fallback
    if af.get("steps"):
        lines.append("  after a fallback step, the next step was violated: " + ", ".join(
            f"constraint {i} {v}/{af['steps']} = {r:.4f} [{lo:.4f}, {hi:.4f}]"
            for i, (v, r, (lo, hi)) in enumerate(zip(af["violations"], af["rate"], af["interval"]))))
    if s.exceeding:
        worst = max(s.exceeding, key=lambda f: f[3] - s.epsilon[f[0]])
        lines.append(f"  {len(s.exceeding)} (constraint, step) pair(s) are significantly above epsilon (lower "
                     f"bound > eps); worst: constraint {worst[0]} at step {worst[1]}, rate {worst[2]:.4f}, "
                     f"lower bound {worst[3]:.4f}")
    else:
        lines.append("  consistent with epsilon: no step >= 1 has a lower 95% bound above epsilon")
    if s.passed:
        lines.append("  PASSED: every upper 95% bound of every step >= 1 is within epsilon")
    else:
        worst = max(s.failing, key=lambda f: f[3] - s.epsilon[f[0]])
        lines.append(f"  FAILED: {len(s.failing)} (constraint, step) pair(s) have an upper bound above epsilon; "
                     f"worst: constraint {worst[0]} at step {worst[1]}, rate {worst[2]:.4f}, "
                     f"upper bound {worst[3]:.4f}")
    return "\n".join(lines)


def _ranges(steps: list) -> str:
    out, i = [], 0
    while i < len(steps):
        j = i
        while j + 1 < len(steps) and steps[j + 1] == steps[j] + 1:
            j += 1
        out.append(str(steps[i]) if i == j else f"{steps[i]}-{steps[j]}")
        i = j + 1
    return ",".join(out)


def plot(problem: Problem, s: Summary, path: str) -> None:
    """Top: violation rate per step with its 95% band against epsilon, per constraint.
    Bottom: a fan of the constraint margins h_b - h_s x_k - h_e xe_k of the kept runs (< 0: violated)."""
    from pacgen import plots  # noqa: F401  (selects the headless backend)
    import matplotlib.pyplot as plt

    p = problem
    k = np.arange(s.steps + 1)
    fig, axes = plt.subplots(2, p.nc, figsize=(5.5 * p.nc, 6.5), squeeze=False)
    for i in range(p.nc):
        ax = axes[0, i]
        ax.fill_between(k, s.lower[:, i], s.upper[:, i], color="tab:blue", alpha=0.25, step="mid",
                        label="95% Clopper-Pearson")
        ax.plot(k, s.rate[:, i], ".-", color="tab:blue", lw=1, label="violation rate")
        ax.axhline(s.epsilon[i], color="darkred", ls="--", lw=1.2, label=f"eps = {s.epsilon[i]:g}")
        ax.axvspan(-0.5, 0.5, color="0.85", zorder=0)
        ax.set_title(f"constraint {i}: {s.runs} runs, {s.backend}", fontsize=9)
        ax.set_xlabel("time step k (k = 0 shaded: x0 and prior only)")
        ax.set_ylabel("P[violation]")
        ax.set_xlim(-0.5, s.steps + 0.5)
        ax.legend(fontsize=7)
        ax = axes[1, i]
        for t in s.trajectories.values():
            margin = p.h_b[i] - t["x"] @ p.h_s[i] - t["xe"] @ p.h_e[i]
            ax.plot(k, margin, color="tab:gray", lw=0.6, alpha=0.5)
        ax.axhline(0.0, color="darkred", lw=1)
        ax.set_xlabel("time step k")
        ax.set_ylabel(f"h_b - h_s x - h_e xe (constraint {i})")
        ax.set_title(f"fan of {len(s.trajectories)} runs (below 0: violated)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
