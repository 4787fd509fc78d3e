"""The statistics of a Monte Carlo campaign: exact Clopper-Pearson intervals per (step, chance
constraint), the verdict on the chance constraints (4), the summary of the counts, and the
agreement of two campaigns within their intervals.

Time steps are never pooled (they are correlated within a run) and step 0 is reported apart
because x_0 is given: its violations depend only on x_0 and the prior, not on the controller.

The verdict. A chance constraint (4) says P[violation] <= eps_i at every step. Where it is active
and the Gaussian tightening (9) is exact the rate *equals* eps_i, so no finite campaign can show
it below eps_i. The verdict has three outcomes. ``violated``: some cell (step k >= 1,
constraint i) is significantly above eps_i at a family-wise error of ``ALPHA`` = 5 %.
``proved`` (asked for with ``prove``): every cell's one-sided upper Clopper-Pearson bound,
simultaneous over the cells (Bonferroni, at 1 - ALPHA / cells), lies within eps_i + margin.
Otherwise ``not shown violated``. The family-wise test is the Westfall-Young step-down max-T
test, resampling whole runs: runs are independent while the cells of one run are not (the same
runs violate at every late step), and a test that knows this counts a block of such cells as
about one, where Holm's correction, valid under any dependence, divides alpha by all of them.
docs/montecarlo.md has the simulation that chose it (level kept, fewer runs for a sustained
excess). Holm over the exact per-cell binomial tests remains for counts without the per-run
records.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy.stats import beta as beta_dist
from scipy.stats import binom, norm

from pacgen.controllers import status as st
from pacgen.errors import SpecError

CONFIDENCE = 0.95
ALPHA = 0.05     # family-wise error of the verdict over all (step >= 1, constraint) cells
POWER = 0.8      # the power the warning's "runs needed" is computed for
RESAMPLES = 1000  # bootstrap resamples of the max-T test
# The largest share of steps that may fall back before a campaign fails (``Summary.max_fallback``,
# ``pacgen montecarlo --max-fallback``). A fallback step applies the shifted previous plan or the
# terminal controller (13), not the certified controller: above 1 % of the steps the campaign
# measures that mix rather than the controller Corollary 3 is about, and 1 % is a fifth of the
# smallest eps of the built-in examples (0.05), so the fallback steps alone cannot carry a rate at eps.
MAX_FALLBACK = 0.01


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


def exceedance_pvalues(counts, n: int, epsilon) -> np.ndarray:
    """One-sided exact binomial p-values of H0: p <= eps against p > eps, P[X >= k | n, eps].

    The same as ``scipy.stats.binomtest(k, n, eps, alternative="greater").pvalue`` per cell;
    ``epsilon`` broadcasts against ``counts`` (one eps per column, i.e. per constraint).
    """
    k = np.asarray(counts, dtype=float)
    return binom.sf(k - 1.0, n, np.broadcast_to(np.asarray(epsilon, float), k.shape))


def holm_reject(pvalues, alpha: float = ALPHA) -> np.ndarray:
    """Holm's step-down test over all entries of ``pvalues``: which hypotheses are rejected with
    a family-wise error <= ``alpha`` under any dependence between them.

    Sorted ascending, p_(j) (j = 1..m) is rejected while p_(j) <= alpha / (m - j + 1) holds for
    it and for every smaller p-value.
    """
    p = np.asarray(pvalues, float)
    flat = p.ravel()
    m = flat.size
    order = np.argsort(flat, kind="stable")
    thresholds = alpha / (m - np.arange(m))
    ok = flat[order] <= thresholds
    first_kept = int(np.argmin(ok)) if not np.all(ok) else m
    reject = np.zeros(m, bool)
    reject[order[:first_kept]] = True
    return reject.reshape(p.shape)


def simultaneous_upper(counts, n: int, alpha: float = ALPHA) -> np.ndarray:
    """One-sided upper Clopper-Pearson bounds that hold for all ``counts.size`` cells at once
    with probability >= 1 - ``alpha`` (Bonferroni: each at 1 - alpha / cells)."""
    k = np.asarray(counts, dtype=float)
    level = 1.0 - alpha / max(1, k.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        hi = np.where(k < n, beta_dist.ppf(level, k + 1, n - k), 1.0)
    return np.nan_to_num(hi, nan=1.0)


# ----------------------------------------------------------------------------- the max-T test

def pack_runs(violated) -> np.ndarray:
    """Each run's violation record, one bit per (step, constraint) cell: runs x ceil(cells / 8) bytes."""
    v = np.asarray(violated, bool)
    return np.packbits(v.reshape(v.shape[0], -1), axis=1)


def unpack_runs(bits, shape) -> np.ndarray:
    """The inverse of ``pack_runs``: runs x ``shape`` bool."""
    cells = int(np.prod(shape))
    return np.unpackbits(np.asarray(bits, np.uint8), axis=1, count=cells).astype(bool).reshape(-1, *shape)


class PackedRuns:
    """Runs' violation records as ``pack_runs`` keeps them (one bit per cell), read back a block of
    runs at a time, the cells of steps ``first_step``.. only: the max-T test over 10^6 runs never
    holds more than one block unpacked."""

    def __init__(self, bits, shape, first_step: int = 0):
        self.bits, self.shape, self.first_step = np.asarray(bits, np.uint8), tuple(shape), first_step
        self.runs = int(self.bits.shape[0])
        self.cells = (self.shape[0] - first_step) * int(np.prod(self.shape[1:]))

    def rows(self, a: int, b: int) -> np.ndarray:
        """Runs a..b-1 as (b - a) x cells bool."""
        v = unpack_runs(self.bits[a:b], self.shape)[:, self.first_step:]
        return v.reshape(v.shape[0], -1)


class _BoolRuns:
    """A runs x cells bool array with the ``rows`` of ``PackedRuns``."""

    def __init__(self, violated):
        self.V = np.asarray(violated, bool)
        self.runs, self.cells = self.V.shape

    def rows(self, a: int, b: int) -> np.ndarray:
        return self.V[a:b]


RESAMPLE_BLOCK = 2_000_000   # resamples x runs of one block of the bootstrap's weights (about 40 MB)


def bootstrap_deviations(records, resamples: int, rng) -> tuple:
    """The bootstrap over runs of the per-cell counts, a block of runs at a time: (resamples x cells
    resampled counts, the observed counts). One resample draws R runs with replacement, i.e. run
    weights ~ Multinomial(R, 1/R each); they are drawn in two stages that give exactly that law: how
    many of the R draws fall in each block of runs (Multinomial(R, block sizes / R)), then which runs
    of the block they pick (uniform). So the memory is one block's weights and unpacked records
    (``RESAMPLE_BLOCK`` entries), whatever R."""
    runs, m = records.runs, records.cells
    size = max(1, RESAMPLE_BLOCK // max(1, resamples))
    starts = np.arange(0, runs, size)
    sizes = np.minimum(size, runs - starts)
    per_block = rng.multinomial(runs, sizes / runs, size=resamples)          # resamples x blocks
    total = np.zeros((resamples, m))
    counts = np.zeros(m)
    for j, (a, n) in enumerate(zip(starts, sizes)):
        V = records.rows(int(a), int(a + n)).astype(np.float32)
        counts += V.sum(axis=0, dtype=np.float64)
        draws = per_block[:, j]
        picks = rng.integers(0, n, size=int(draws.sum())) + np.repeat(np.arange(resamples) * n, draws)
        weights = np.bincount(picks, minlength=resamples * n).reshape(resamples, n).astype(np.float32)
        total += weights @ V      # exact: integer sums below 2^24 per block
    return total, counts


def maxt_stepdown(violated, epsilon, alpha: float = ALPHA, resamples: int = RESAMPLES, seed: int = 0):
    """Westfall-Young step-down max-T test of H0_c: p_c <= eps_c in every cell c, resampling runs.

    ``violated``: runs x cells bool (runs independent, cells within a run dependent in any way), or
    a ``PackedRuns``. Each cell's statistic is its count's excess over R eps_c in units of the null
    standard deviation sqrt(R eps_c (1 - eps_c)); the null distribution of the largest one is
    estimated by the bootstrap over runs (``resamples`` resamples of R runs with replacement,
    ``bootstrap_deviations``, centred at the observed counts, in the same units), which keeps the
    dependence between cells: cells that the same runs violate count as one, not as many. A cell
    far above eps widens its own resampled spread (its rate's variance exceeds the null's), which
    makes the test conservative there. Step-down: reject every cell above the (1 - alpha) quantile
    of the maximum over the cells not yet rejected, drop them, repeat. Returns (reject mask over
    cells, the first step's critical value q: a single cell is rejected when its count exceeds
    R eps + q sqrt(R eps (1 - eps))).
    """
    records = violated if hasattr(violated, "rows") else _BoolRuns(violated)
    runs, m = records.runs, records.cells
    eps = np.broadcast_to(np.asarray(epsilon, float), (m,))
    total, counts = bootstrap_deviations(records, resamples, np.random.default_rng(seed))
    sd0 = np.sqrt(runs * eps * (1.0 - eps))
    stat = (counts - runs * eps) / sd0
    dev = ((total - counts) / sd0).astype(np.float32)
    reject = np.zeros(m, bool)
    first = None
    while not reject.all():
        q = float(np.quantile(dev[:, ~reject].max(axis=1), 1.0 - alpha, method="higher"))
        first = q if first is None else first
        new = ~reject & (stat > q)
        if not new.any():
            break
        reject |= new
    return reject, first


def critical_counts(runs, epsilon, cells: int, alpha: float = ALPHA, q: float | None = None) -> np.ndarray:
    """The count a single cell must exceed to be rejected at family-wise ``alpha`` over ``cells``
    cells, for arrays of ``runs``: Holm's first step (the exact binomial test at alpha / cells)
    without ``q``; with ``q`` the max-T test's R eps + q sqrt(R eps (1 - eps))."""
    R = np.asarray(runs, float)
    if q is None:
        return binom.isf(alpha / cells, R, epsilon)
    return np.floor(R * epsilon + q * np.sqrt(R * epsilon * (1.0 - epsilon)))


def runs_for_power(rate: float, epsilon: float, cells: int, alpha: float = ALPHA, power: float = POWER,
                   q: float | None = None) -> int | None:
    """The smallest number of runs R with which a cell whose true violation rate is ``rate`` is
    rejected with probability >= ``power`` by the family-wise test (``critical_counts``), i.e.
    P[Bin(R, rate) > critical count] >= power. None when ``rate`` <= ``epsilon`` (no excess).

    The exact binomial power has a saw-tooth in R; the search brackets the first R that reaches
    ``power`` on a geometric grid around the normal approximation
    ((z_a sqrt(eps (1 - eps)) + z_b sqrt(p (1 - p))) / (p - eps))^2 and then scans the bracket.
    """
    if rate <= epsilon:
        return None
    za = norm.isf(alpha / cells) if q is None else q
    zb = norm.ppf(power)
    guess = ((za * np.sqrt(epsilon * (1 - epsilon)) + zb * np.sqrt(rate * (1 - rate))) / (rate - epsilon)) ** 2

    def reaches(R):
        return binom.sf(critical_counts(R, epsilon, cells, alpha, q), R, rate) >= power

    grid = np.unique(np.concatenate([np.arange(1, 65), np.geomspace(1, 8 * guess + 64, 400)]).astype(int))
    ok = reaches(grid)
    if not ok.any():
        return None
    j = int(np.argmax(ok))
    lo = int(grid[j - 1]) + 1 if j else 1
    R = np.arange(lo, int(grid[j]) + 1)
    return int(R[np.argmax(reaches(R))])


VIOLATED, PROVED, NOT_SHOWN = "violated", "proved", "not shown violated"
METHODS = {"max-T": "Westfall-Young step-down max-T test, bootstrap over runs",
           "holm": "one-sided exact binomial test per cell, Holm over all cells"}


@dataclasses.dataclass(frozen=True)
class Verdict:
    """The verdict on the cells (step k >= 1, constraint i) of one campaign.

    ``above``: cells significantly above eps at family-wise ``alpha`` (by ``method``), as
    (constraint, step, rate, the cell's own exact one-sided p-value); ``upper``: the simultaneous
    one-sided upper bounds, steps 1..K; ``proved_margin``: the smallest margin >= 0 with upper <=
    eps + margin at every cell; ``prove``: the margin asked for (None: no proof asked).
    ``pointwise``: cells whose own two-sided 95 % interval lies above eps, as (constraint, step,
    rate, lower bound, excess in null standard deviations); ``unresolved`` those the family-wise
    test does not reject, and ``runs_needed`` the runs that would reject the worst of them (its
    rate taken as true) with power ``POWER`` (None when there is none).
    """

    above: list
    upper: np.ndarray
    proved_margin: float
    alpha: float
    prove: float | None = None
    method: str = "holm"
    pointwise: list = dataclasses.field(default_factory=list)
    runs_needed: int | None = None
    critical: float | None = None        # max-T: the first step's critical value q

    @property
    def consistent(self) -> bool:
        """No cell significantly above its eps."""
        return not self.above

    @property
    def proved(self) -> bool:
        """Every simultaneous upper bound within eps + ``prove`` (False without ``prove``)."""
        return self.prove is not None and self.proved_margin <= self.prove

    @property
    def outcome(self) -> str:
        """``violated`` (some cell significantly above eps), ``proved`` (asked with ``prove`` and
        proved) or ``not shown violated``."""
        if self.above:
            return VIOLATED
        return PROVED if self.proved else NOT_SHOWN

    @property
    def passed(self) -> bool:
        """Exit 0: not violated and, when a proof was asked, proved."""
        return self.consistent and (self.prove is None or self.proved)

    @property
    def unresolved(self) -> list:
        """Cells whose own interval lies above eps that the family-wise test does not reject."""
        rejected = {c[:2] for c in self.above}
        return [c for c in self.pointwise if c[:2] not in rejected]

    @property
    def worst_unresolved(self):
        """The unresolved cell with the largest excess in null sds (the one ``runs_needed`` is for)."""
        return max(self.unresolved, key=lambda c: c[4], default=None)


def verdict(counts, runs: int, epsilon, prove: float | None = None, alpha: float = ALPHA,
            violated=None, resamples: int = RESAMPLES, seed: int = 0) -> Verdict:
    """The verdict from violation counts ``counts`` ((steps+1) x nc, row 0 = step 0, left out).

    Parameters
    ----------
    counts : array (steps+1, nc)
        Runs with a violation per step and constraint.
    runs : int
        Number of runs (the binomial n of every cell).
    epsilon : array (nc,)
        The eps_i of (4) each column is checked against.
    prove : float, optional
        Ask for the one-sided proof within eps + ``prove``; ``passed`` is then the proof.
    alpha : float
        Family-wise error of the test and of the simultaneous bounds.
    violated : array (runs, steps+1, nc) bool or PackedRuns of all steps, optional
        Each run's violation record: the test is then the max-T test (``maxt_stepdown``), which
        uses the dependence between cells; without it, Holm over the exact per-cell tests.
    resamples, seed : int
        The max-T test's bootstrap.
    """
    cells = np.asarray(counts)[1:]
    eps = np.broadcast_to(np.asarray(epsilon, float), cells.shape[1:])
    method = "holm" if violated is None else "max-T"
    if cells.size == 0:
        return Verdict([], np.zeros(cells.shape), 0.0, alpha, prove, method)
    pvalues = exceedance_pvalues(cells, runs, eps)
    q = None
    if violated is None:
        reject = holm_reject(pvalues, alpha)
    else:
        records = violated if isinstance(violated, PackedRuns) else \
            _BoolRuns(np.asarray(violated, bool)[:, 1:, :].reshape(runs, -1))
        if isinstance(records, PackedRuns):
            records = PackedRuns(records.bits, records.shape, first_step=1)
        flat, q = maxt_stepdown(records, np.broadcast_to(eps, cells.shape).ravel(), alpha, resamples, seed)
        reject = flat.reshape(cells.shape)
    order = [(k, i) for i in range(cells.shape[1]) for k in range(cells.shape[0])]
    above = [(int(i), int(k) + 1, float(cells[k, i] / runs), float(pvalues[k, i])) for k, i in order if reject[k, i]]
    lower, _ = clopper_pearson(cells, runs)
    excess = (cells - runs * eps) / np.sqrt(runs * eps * (1.0 - eps))
    pointwise = [(int(i), int(k) + 1, float(cells[k, i] / runs), float(lower[k, i]), float(excess[k, i]))
                 for k, i in order if lower[k, i] > eps[i]]
    upper = simultaneous_upper(cells, runs, alpha)
    margin = float(max(0.0, np.max(upper - eps)))
    v = Verdict(above, upper, margin, alpha, prove, method, pointwise, None, q)
    worst = v.worst_unresolved
    if worst is not None:
        needed = runs_for_power(worst[2], float(eps[worst[0]]), cells.size, alpha, q=q)
        v = dataclasses.replace(v, runs_needed=needed)
    return v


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
    status_steps: dict          # status code -> runs with that status at step k, k = 0..steps-1
    fallback_details: dict      # detail name -> fallback steps (status < 0) the solver gave that reason for
    fallback_detail_runs: dict  # detail name -> runs with at least one fallback step of that reason
    mean_cost: float            # mean closed-loop cost sum_k l(xi_k, u_k) over runs
    std_cost: float
    wall_s: float
    seed: int
    jobs: int
    after_fallback: dict = dataclasses.field(default_factory=dict)  # violations at k+1 after a fallback at k
    trajectories: dict = dataclasses.field(default_factory=dict)  # a few runs for the fan plot
    bits: np.ndarray | None = None        # each run's violation record, ``pack_runs`` of runs x (steps+1) x nc
    solve_time_s: float = 0.0             # how the runs executed (``montecarlo.run``): every solve's own time,
    workers: int = 1                      # the workers of the (last) session,
    overhead_ratio: float = float("nan")  # wall / (solve time / workers), over all sessions,
    peak_memory: dict = dataclasses.field(default_factory=dict)   # MB per process (``montecarlo.peak_memory``)
    sessions: list = dataclasses.field(default_factory=list)      # one entry per session of a --resume campaign
    deadline: dict | None = None          # solves slower than the spec's dt (``deadline.count``); None: no dt
    prove: float | None = None            # the margin of the one-sided proof asked for, if any
    test: str = "max-T"                   # the family-wise test: "max-T" (needs ``bits``) or "holm"
    variant: str = ""                     # the controller's variant and its name in tables (``backends.label``)
    label: str = ""
    max_fallback: float | None = None     # the largest share of fallback steps that passes (None: not checked)
    uncovered_runs: int = 0               # runs with a fallback or a dropped terminal set at some step
    _verdicts: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def __repr__(self) -> str:
        """The headline of the campaign; the data stay in the attributes (``to_dict()`` for all)."""
        worst = float(np.max(self.rate[1:])) if self.rate[1:].size else 0.0
        return (f"Summary({self.label or self.backend}: {self.runs} runs x {self.steps} steps, {self.outcome}, "
                f"passed={self.passed}, max rate {worst:.4g} (eps {', '.join(f'{e:g}' for e in self.epsilon)}), "
                f"fallback steps {self.fallback_share['steps_share']:.3g}, mean cost {self.mean_cost:.6g})")

    @property
    def violated(self) -> np.ndarray | None:
        """runs x (steps+1) x nc bool, unpacked from ``bits``."""
        return None if self.bits is None else unpack_runs(self.bits, self.counts.shape)

    @property
    def verdict(self) -> Verdict:
        """The test of every cell (step >= 1, constraint) against eps, and the proof if asked
        (computed once per ``prove`` and ``test``: the max-T test resamples the runs)."""
        key = (self.prove, self.test)
        if key not in self._verdicts:
            record = PackedRuns(self.bits, self.counts.shape) if self.test == "max-T" and self.bits is not None \
                else None
            self._verdicts[key] = verdict(self.counts, self.runs, self.epsilon, self.prove, violated=record,
                                          seed=self.seed)
        return self._verdicts[key]

    @property
    def outcome(self) -> str:
        """``violated``, ``proved`` or ``not shown violated`` (``Verdict.outcome``)."""
        return self.verdict.outcome

    @property
    def passed(self) -> bool:
        """No cell significantly above eps (family-wise 5 %) and, with ``prove``, every
        simultaneous upper bound within eps + ``prove``; with ``max_fallback``, at most that share
        of the steps fell back (``fallback_passed``)."""
        return self.verdict.passed and self.fallback_passed

    @property
    def fallback_passed(self) -> bool:
        """The share of fallback steps is at most ``max_fallback`` (True when not checked)."""
        return self.max_fallback is None or self.fallback_share["steps_share"] <= self.max_fallback

    @property
    def coverage(self) -> dict:
        """The steps and runs the certificate (Corollary 3: recursive feasibility from the terminal
        set (8h) and the optimal input of (8)) does not cover: fallback steps (status < 0; of them,
        ``terminal_controller`` applied the terminal controller (13), codes -11..-19) and steps
        solved without the terminal set (status 2), and the runs with either at some step."""
        steps = lambda codes: int(sum(int(np.sum(self.status_steps[c])) for c in codes))  # noqa: E731
        runs = lambda codes: int(sum(self.status_runs.get(c, 0) for c in codes))  # noqa: E731
        terminal = [c for c in self.status_steps if c <= st.TERMINAL_OFFSET]
        return {"fallback_runs": self.fallback_runs, "fallback_steps": self.fallback_steps,
                "terminal_controller_steps": steps(terminal),
                "terminal_dropped_runs": self.status_runs.get(st.TERMINAL_RELAXED, 0),
                "terminal_dropped_steps": steps([st.TERMINAL_RELAXED] if st.TERMINAL_RELAXED in self.status_steps else []),
                "uncovered_runs": self.uncovered_runs, "runs": self.runs, "steps": self.runs * self.steps,
                "covered": self.uncovered_runs == 0 and runs(terminal) == 0}

    @property
    def fallback_check(self) -> dict:
        """The share of fallback steps against ``max_fallback`` (the ``--json`` record)."""
        return {"max_fallback": self.max_fallback, "steps_share": self.fallback_share["steps_share"],
                "passed": self.fallback_passed}

    @property
    def consistent(self) -> bool:
        """No cell (step >= 1, constraint) significantly above eps, whatever ``prove`` asks."""
        return self.verdict.consistent

    @property
    def exceeding(self) -> list:
        """(constraint, step, rate, p-value) of the cells significantly above eps (family-wise)."""
        return self.verdict.above

    @property
    def failing(self) -> list:
        """The cells that fail what was asked, as (constraint, step, rate, bound): without ``prove``
        the cells significantly above eps (bound: the p-value), with it the cells whose
        simultaneous upper bound exceeds eps + ``prove`` (bound: that upper bound)."""
        v = self.verdict
        if self.prove is None:
            return v.above
        return [(int(i), int(k) + 1, float(self.rate[k + 1, i]), float(v.upper[k, i]))
                for i in range(self.counts.shape[1]) for k in range(self.steps)
                if v.upper[k, i] > self.epsilon[i] + self.prove]

    def constraint_rows(self) -> list:
        v = self.verdict
        failing = self.failing
        rows = []
        for i in range(self.counts.shape[1]):
            r, u = self.rate[1:, i], self.upper[1:, i]
            worst = int(np.argmax(u)) + 1 if u.size else 0
            steps = sorted(k for c, k, *_ in failing if c == i)
            own = sorted(k for c, k, *_ in v.pointwise if c == i)
            rejected = sorted(k for c, k, *_ in v.above if c == i)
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
                "proved_margin": float(max(0.0, np.max(v.upper[:, i] - self.epsilon[i]))) if u.size else 0.0,
                "passed": not steps,
                "failing_steps": steps,
                "violated_steps": rejected,
                "above_eps_steps": own,
                "rate_above_eps_steps": (high := [int(k) + 1 for k in np.flatnonzero(r > self.epsilon[i])]),
                "state": VIOLATED if rejected else ("above eps" if own else ("rate above eps" if high else "ok")),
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
            "status_steps": {str(c): [int(n) for n in k] for c, k in sorted(self.status_steps.items())},
            "fallback_details": self.fallback_details,
            "mean_cost": self.mean_cost, "std_cost": self.std_cost,
            "variant": self.variant, "label": self.label or self.backend,
            "passed": self.passed,
            "fallback_check": self.fallback_check,
            "certificate_coverage": self.coverage,
            "verdict": self.outcome,
            "verdict_test": self.verdict_dict(),
            "warning": self.warning(),
            "fallback_share": self.fallback_share,
            "failing": [{"constraint": c, "step": k, "rate": r,
                         ("upper_bound" if self.prove is not None else "p_value"): b}
                        for c, k, r, b in self.failing],
            "consistent": self.consistent,
            "significantly_above": [{"constraint": c, "step": k, "rate": r, "p_value": pv}
                                    for c, k, r, pv in self.exceeding],
            "proved_margin": self.verdict.proved_margin,
            "confidence": CONFIDENCE, "seed": self.seed, "jobs": self.jobs,
            "wall_s": self.wall_s,
        }
        if per_step:
            out["per_step"] = {"violations": self.counts.tolist(), "rate": self.rate.tolist(),
                               "lower": self.lower.tolist(), "upper": self.upper.tolist()}
        return out

    def verdict_dict(self) -> dict:
        """What the verdict means for this summary, in words and numbers (for --json and reports)."""
        v = self.verdict
        cells = int(self.counts[1:].size)
        test = (f"{METHODS[v.method]} of p <= eps in each of the {cells} cells (step >= 1, constraint), "
                f"family-wise error {v.alpha:g}" + (f", {RESAMPLES} resamples" if v.method == "max-T" else ""))
        proof = (f"simultaneous one-sided Clopper-Pearson upper bound (Bonferroni over {cells} cells, "
                 f"family-wise {v.alpha:g}) <= eps + margin in every cell")
        return {"outcome": v.outcome, "method": v.method, "test": test, "proof": proof, "alpha": v.alpha,
                "cells": cells, "critical_value": v.critical,
                "prove": self.prove, "proved": v.proved if self.prove is not None else None,
                "proved_margin": v.proved_margin}

    def warning(self) -> dict | None:
        """Cells whose own 95 % interval lies above eps but which the family-wise test does not
        reject, and the runs that would reject the worst of them with ``POWER`` (None: no such cell)."""
        v = self.verdict
        worst = v.worst_unresolved
        if worst is None:
            return None
        return {"cells": [{"constraint": c, "step": k, "rate": r, "lower": lo} for c, k, r, lo, _ in v.unresolved],
                "worst": {"constraint": worst[0], "step": worst[1], "rate": worst[2]},
                "runs_needed": v.runs_needed, "power": POWER, "alpha": v.alpha}

    @property
    def fallback_share(self) -> dict:
        """The share of runs and of steps that fell back (status < 0), in all and by detail code."""
        steps = self.runs * self.steps
        share = lambda n, of: n / of if of else 0.0  # noqa: E731
        return {"runs": self.fallback_runs, "runs_share": share(self.fallback_runs, self.runs),
                "steps": self.fallback_steps, "steps_share": share(self.fallback_steps, steps),
                "by_detail": {name: {"steps": n, "steps_share": share(n, steps),
                                     "runs": self.fallback_detail_runs.get(name, 0),
                                     "runs_share": share(self.fallback_detail_runs.get(name, 0), self.runs)}
                              for name, n in sorted(self.fallback_details.items(), key=lambda kv: -kv[1])}}


INTS = ("fallback_runs", "iteration_limit_runs", "feasible_runs", "fallback_steps", "uncovered_runs")


class Tally:
    """What a ``Summary`` is made of, merged chunk by chunk as runs arrive: per-cell violation
    counts, status and detail counts, each chunk's cost mean and spread (combined by Chan's pairwise
    update in the order of the chunks' first runs, so the result does not depend on the order the
    chunks arrive in), the violations after a fallback, and each run's violation
    record packed to one bit per cell (the max-T test resamples runs: that is all it needs). Nothing
    else is kept per run, so a campaign's memory is ceil((steps+1) nc / 8) bytes a run; ``state`` /
    ``from_state`` save and restore it (``pacgen montecarlo --resume``)."""

    def __init__(self, steps: int, nc: int):
        self.steps, self.nc = steps, nc
        self.runs = 0
        self.counts = np.zeros((steps + 1, nc), np.int64)
        self.ints = dict.fromkeys(INTS, 0)
        self.after_violations = np.zeros(nc, np.int64)
        self.status_runs, self.fallback_details, self.fallback_detail_runs = {}, {}, {}
        self.status_steps = {}    # status code -> runs with it at step k (steps,)
        self.moments = {}         # first run of a chunk -> (runs, cost mean, cost M2) of the chunk
        self.bits = {}            # first run of a chunk -> its runs' packed records

    def add(self, start: int, violated, status=None, detail=None, cost=None) -> None:
        """The runs start.. of one chunk: ``violated`` runs x (steps+1) x nc bool, ``status`` and
        ``detail`` runs x steps, ``cost`` per run."""
        v = np.asarray(violated, bool)
        n = v.shape[0]
        if int(start) in self.bits:
            raise ValueError(f"the chunk of runs {start}.. was added before")
        status = np.zeros((n, self.steps), int) if status is None else np.asarray(status)
        cost = np.zeros(n) if cost is None else np.asarray(cost, float)
        self.counts += v.sum(axis=0)
        fell = status < 0
        self.ints["fallback_runs"] += int(np.sum(np.any(fell, axis=1)))
        self.ints["iteration_limit_runs"] += int(np.sum(np.any(status == st.ITERATION_LIMIT, axis=1)))
        self.ints["feasible_runs"] += int(np.sum(np.all(status >= 0, axis=1)))
        self.ints["fallback_steps"] += int(np.sum(fell))
        self.ints["uncovered_runs"] += int(np.sum(np.any(fell | (status == st.TERMINAL_RELAXED), axis=1)))
        for c in np.unique(status):
            self.status_runs[int(c)] = self.status_runs.get(int(c), 0) + int(np.sum(np.any(status == c, axis=1)))
            per_step = np.sum(status == c, axis=0).astype(np.int64)
            self.status_steps[int(c)] = self.status_steps.get(int(c), np.zeros(self.steps, np.int64)) + per_step
        if detail is not None:
            detail = np.asarray(detail)
            for c in np.unique(detail[fell]):
                name = st.detail_name(int(c))
                self.fallback_details[name] = self.fallback_details.get(name, 0) + int(np.sum(detail[fell] == c))
                self.fallback_detail_runs[name] = self.fallback_detail_runs.get(name, 0) + \
                    int(np.sum(np.any(fell & (detail == c), axis=1)))
        self.after_violations += [int(v[:, 1:, i][fell].sum()) for i in range(self.nc)]
        if n:
            mean = float(np.mean(cost))
            self.moments[int(start)] = (n, mean, float(np.sum((cost - mean) ** 2)))
        self.runs += n
        self.bits[int(start)] = pack_runs(v)

    def cost(self) -> tuple:
        """Mean and M2 (sum of squared deviations) of the cost over all runs: the chunks' moments
        combined by Chan et al.'s pairwise update, in the order of their first runs."""
        runs, mean, m2 = 0, 0.0, 0.0
        for k in sorted(self.moments):
            n, mean_b, m2_b = self.moments[k]
            total = runs + n
            delta = mean_b - mean
            mean += delta * n / total
            m2 += m2_b + delta * delta * runs * n / total
            runs = total
        return mean, m2

    def done(self) -> list:
        """The run ranges (start, stop) added so far, merged where they touch, in order."""
        out = []
        for a in sorted(self.bits):
            b = a + self.bits[a].shape[0]
            if out and out[-1][1] == a:
                out[-1] = (out[-1][0], b)
            else:
                out.append((a, b))
        return out

    def missing(self, runs: int) -> list:
        """The run ranges of 0..runs-1 not added yet."""
        out, at = [], 0
        for a, b in self.done():
            if a > at:
                out.append((at, min(a, runs)))
            at = max(at, b)
        if at < runs:
            out.append((at, runs))
        return [(a, b) for a, b in out if b > a]

    def summary(self, epsilon, backend: str = "", wall_s: float = 0.0, seed: int = 0, jobs: int = 1) -> Summary:
        """The Summary of every run added so far (runs in the order of their first index)."""
        runs, nc = self.runs, self.nc
        epsilon = np.broadcast_to(np.asarray(epsilon, float), (nc,)).copy()
        lower, upper = clopper_pearson(self.counts, runs)
        n = self.ints["fallback_steps"]   # the steps after a fallback are the fallback steps
        lo, hi = clopper_pearson(self.after_violations, max(n, 1))
        after = {"steps": n, "violations": [int(c) for c in self.after_violations],
                 "rate": [int(c) / n if n else 0.0 for c in self.after_violations],
                 "interval": [[float(a), float(b)] if n else [0.0, 1.0] for a, b in zip(lo, hi)]}
        bits = np.concatenate([self.bits[k] for k in sorted(self.bits)]) if self.bits else \
            pack_runs(np.zeros((0, self.steps + 1, nc), bool))
        return Summary(
            runs=runs, steps=self.steps, backend=backend, epsilon=epsilon, counts=self.counts.copy(),
            rate=self.counts / runs if runs else np.zeros_like(self.counts, float), lower=lower, upper=upper,
            fallback_runs=self.ints["fallback_runs"], iteration_limit_runs=self.ints["iteration_limit_runs"],
            feasible_runs=self.ints["feasible_runs"], fallback_steps=self.ints["fallback_steps"],
            status_runs=dict(sorted(self.status_runs.items())),
            status_steps={c: self.status_steps[c].copy() for c in sorted(self.status_steps)},
            fallback_details=dict(sorted(self.fallback_details.items())),
            fallback_detail_runs=dict(sorted(self.fallback_detail_runs.items())),
            mean_cost=self.cost()[0] if runs else float("nan"),
            std_cost=float(np.sqrt(self.cost()[1] / runs)) if runs else float("nan"),
            wall_s=wall_s, seed=seed, jobs=jobs, after_fallback=after, bits=bits,
            uncovered_runs=self.ints["uncovered_runs"])

    def state(self) -> dict:
        """Arrays and JSON text that ``from_state`` turns back into this tally (``numpy.savez``): the
        packed records of all chunks as one array, in the order of their first run."""
        starts = sorted(self.bits)
        codes = sorted(self.status_steps)
        meta = {"steps": self.steps, "nc": self.nc, "runs": self.runs, "ints": self.ints,
                "status_runs": {str(k): v for k, v in self.status_runs.items()}, "status_codes": codes,
                "fallback_details": self.fallback_details, "fallback_detail_runs": self.fallback_detail_runs,
                "moments": [[k, *self.moments[k]] for k in sorted(self.moments)]}
        bits = np.concatenate([self.bits[k] for k in starts]) if starts else \
            pack_runs(np.zeros((0, self.steps + 1, self.nc), bool))
        return {"meta": np.array(json.dumps(meta)), "counts": self.counts, "after": self.after_violations,
                "status_steps": np.array([self.status_steps[c] for c in codes], np.int64).reshape(len(codes), self.steps),
                "starts": np.array(starts, np.int64),
                "sizes": np.array([self.bits[k].shape[0] for k in starts], np.int64), "bits": bits}

    @classmethod
    def from_state(cls, data) -> Tally:
        meta = json.loads(str(data["meta"]))
        t = cls(meta["steps"], meta["nc"])
        t.runs, t.ints = meta["runs"], {**dict.fromkeys(INTS, 0), **meta["ints"]}
        t.status_runs = {int(k): v for k, v in meta["status_runs"].items()}
        t.status_steps = {int(c): np.array(row, np.int64) for c, row in zip(meta["status_codes"], data["status_steps"])}
        t.fallback_details, t.fallback_detail_runs = meta["fallback_details"], meta["fallback_detail_runs"]
        t.moments = {int(k): (int(n), mean, m2) for k, n, mean, m2 in meta["moments"]}
        t.counts, t.after_violations = np.array(data["counts"]), np.array(data["after"])
        bits, at = np.array(data["bits"]), 0
        for a, n in zip(np.asarray(data["starts"]).tolist(), np.asarray(data["sizes"]).tolist()):
            t.bits[int(a)] = bits[at:at + n]
            at += n
        return t


def summarize(violated: np.ndarray, epsilon, status: np.ndarray | None = None, cost: np.ndarray | None = None,
              backend: str = "", wall_s: float = 0.0, seed: int = 0, jobs: int = 1,
              detail: np.ndarray | None = None) -> Summary:
    """Statistics from per-run data: ``violated`` runs x (steps+1) x nc bool, ``status`` and ``detail``
    (the solver's reason, pacgen.controllers.status.DETAILS) runs x steps (one ``Tally`` chunk)."""
    violated = np.asarray(violated, bool)
    _, steps1, nc = violated.shape
    tally = Tally(steps1 - 1, nc)
    tally.add(0, violated, status, detail, cost)
    return tally.summary(epsilon, backend, wall_s, seed, jobs)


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
    return Counts(runs, counts, str(d.get("label") or d.get("backend", "")))
