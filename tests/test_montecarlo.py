"""`pacgen montecarlo`: counting, exact intervals, reproducibility, the fast C loop, and the check
that tells a tightened controller from a broken one."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs
from scipy.stats import beta, binomtest

from pacgen import cli
from pacgen.analysis import montecarlo as mc
from pacgen.analysis import resume as resume_file
from pacgen.analysis import statistics as mc_stats
from pacgen.analysis.simulate import simulate
from pacgen.backends.cache import controller_digest
from pacgen.controllers.result import SolveResult
from pacgen.errors import SpecError
from pacgen.problem import spec


@pytest.fixture(scope="module")
def causal_dir(paper_input_causal, tmp_path_factory):
    from pacgen import backends

    return str(backends.build(paper_input_causal, "nlp", tmp_path_factory.mktemp("mc_causal")).directory)


# ----------------------------------------------------------------------------- statistics

def test_clopper_pearson_equals_scipy_exact_interval():
    for n in (1, 7, 50, 300, 10000):
        for k in sorted({0, 1, n // 20, n // 3, n - 1, n}):
            lo, hi = mc_stats.clopper_pearson(k, n)
            ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
            assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12), (k, n)


def test_summarize_counts_per_step_and_constraint_against_scipy():
    """A known case: 200 runs, 3 steps, 2 constraints, with violation counts set by hand."""
    runs, steps = 200, 3
    counts = np.array([[150, 0],     # step 0: far above eps, but step 0 never decides `passed`
                       [3, 0],
                       [10, 40],     # constraint 1 at step 2: 20 % >> eps
                       [0, 1]])
    rng = np.random.default_rng(1)
    violated = np.zeros((runs, steps + 1, 2), bool)
    for k in range(steps + 1):
        for i in range(2):
            violated[rng.choice(runs, counts[k, i], replace=False), k, i] = True
    status = np.zeros((runs, steps), int)
    status[5, 1] = -5          # one run falls back once
    status[6, :] = -15         # one run falls back every step
    status[7, 2] = 1           # one run hits the iteration limit
    status[8, 0] = status[9, 2] = 2   # two runs drop the terminal set once
    s = mc_stats.summarize(violated, [0.05, 0.05], status, cost=np.arange(runs, dtype=float))
    assert np.array_equal(s.counts, counts)
    for k in range(steps + 1):
        for i in range(2):
            ci = binomtest(int(counts[k, i]), runs).proportion_ci(confidence_level=0.95, method="exact")
            assert s.lower[k, i] == pytest.approx(ci.low, abs=1e-12)
            assert s.upper[k, i] == pytest.approx(ci.high, abs=1e-12)
            assert s.rate[k, i] == pytest.approx(counts[k, i] / runs, rel=1e-15)
    # 10/200 = eps exactly is no evidence against eps; 40/200 is (p ~ 1e-11, far below 0.05 / 6)
    p_40 = binomtest(40, runs, 0.05, alternative="greater").pvalue
    assert s.failing == [(1, 2, pytest.approx(0.2), pytest.approx(p_40, rel=1e-9))]
    assert not s.passed and not s.consistent
    assert s.exceeding == s.failing
    assert s.fallback_runs == 2 and s.fallback_steps == 4 and s.iteration_limit_runs == 1
    assert s.feasible_runs == runs - 2
    assert s.status_runs == {-15: 1, -5: 1, 0: runs - 1, 1: 1, 2: 2}
    assert s.to_dict()["terminal_relaxed_runs"] == 2
    assert s.mean_cost == pytest.approx((runs - 1) / 2)
    rows = s.to_dict()["constraints"]
    assert rows[1]["worst_step"] == 2 and rows[1]["max_rate"] == pytest.approx(0.2)
    assert rows[0]["step0_rate"] == pytest.approx(0.75) and rows[0]["passed"] and rows[0]["failing_steps"] == []
    assert not rows[1]["passed"] and rows[1]["failing_steps"] == [2]


def test_step_zero_is_reported_apart_and_never_fails_the_check():
    violated = np.zeros((100, 3, 1), bool)
    violated[:60, 0, 0] = True                           # 60 % at step 0
    s = mc_stats.summarize(violated, [0.05])
    assert s.passed and s.consistent                      # 0/100 at steps 1, 2
    assert s.constraint_rows()[0]["step0_rate"] == pytest.approx(0.6)


# ----------------------------------------------------------------------------- the verdict


def holm_by_adjusted_pvalues(pvalues, alpha):
    """Holm through adjusted p-values, max_{j <= i} min(1, (m - j + 1) p_(j)) <= alpha: another
    formulation than the step-down thresholds of the product."""
    p = np.asarray(pvalues, float).ravel()
    m = p.size
    order = np.argsort(p, kind="stable")
    adjusted = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * p[order]))
    reject = np.zeros(m, bool)
    reject[order] = adjusted <= alpha
    return reject.reshape(np.shape(pvalues))


def counts_table(rows):
    """(steps+1) x nc counts with a step-0 row far above eps (never part of the verdict)."""
    return np.vstack([np.full((1, len(rows[0])), 9000), np.asarray(rows)])


def test_exceedance_pvalues_equal_scipy_binomtest_greater():
    counts = counts_table([[0, 480], [523, 600], [10000, 452]])
    eps = np.array([0.05, 0.03])
    got = mc_stats.exceedance_pvalues(counts[1:], 10000, eps)
    for (k, i), c in np.ndenumerate(counts[1:]):
        want = binomtest(int(c), 10000, eps[i], alternative="greater").pvalue
        assert got[k, i] == pytest.approx(want, rel=1e-9, abs=1e-300), (k, i)
    # the direction: a count below n eps has a p-value near 1, one above it near 0
    assert got[0, 0] == pytest.approx(1.0) and got[1, 1] < 1e-12


def test_holm_against_adjusted_pvalues_and_against_bonferroni():
    rng = np.random.default_rng(12)
    for _ in range(200):
        p = rng.uniform(0, 0.05, size=rng.integers(1, 12)) ** rng.uniform(0.5, 3)
        assert np.array_equal(mc_stats.holm_reject(p, 0.05), holm_by_adjusted_pvalues(p, 0.05))
    # Holm rejects where Bonferroni (every p <= alpha / m) does not: 0.013 > 0.05 / 4 but <= 0.05 / 3
    p = np.array([0.001, 0.013, 0.3, 0.9])
    assert mc_stats.holm_reject(p).tolist() == [True, True, False, False]
    assert (p <= 0.05 / p.size).tolist() == [True, False, False, False]
    # step-down: once one is kept, larger p-values are kept even below their own threshold
    assert mc_stats.holm_reject(np.array([0.02, 0.02, 0.02])).tolist() == [False, False, False]


def test_verdict_passes_a_rate_at_eps_and_fails_one_above_it():
    """10,000 runs: 523 at step 1 (the measured causal rate, 0.0523 against eps = 0.05) is no
    evidence against eps; 600 (0.06) is, even after Holm over the 6 cells."""
    at_eps = counts_table([[523, 200], [498, 455], [51, 12]])
    v = mc_stats.verdict(at_eps, 10000, [0.05, 0.05])
    assert v.passed and v.consistent and v.above == []
    above = at_eps.copy()
    above[2, 1] = 600
    v = mc_stats.verdict(above, 10000, [0.05, 0.05])
    pv = binomtest(600, 10000, 0.05, alternative="greater").pvalue
    assert pv < 0.05 / 6
    assert not v.passed and v.above == [(1, 2, pytest.approx(0.06), pytest.approx(pv, rel=1e-9))]
    # eps per constraint: the same 600 is fine against eps = 0.07
    assert mc_stats.verdict(above, 10000, [0.05, 0.07]).passed


def test_verdict_family_wise_error_of_an_exact_controller_is_within_alpha():
    """Every one of 80 cells exactly at eps: the verdict fails in at most 5 % of 400 simulated
    campaigns, where a pointwise test at 5 % per cell fails in most."""
    rng = np.random.default_rng(5)
    fails, pointwise = 0, 0
    for _ in range(400):
        counts = counts_table(rng.binomial(10000, 0.05, size=(40, 2)))
        fails += not mc_stats.verdict(counts, 10000, [0.05, 0.05]).passed
        pointwise += bool(np.any(mc_stats.exceedance_pvalues(counts[1:], 10000, 0.05) <= 0.05))
    assert fails / 400 <= 0.05
    assert pointwise / 400 > 0.5


def test_proof_margin_against_scipy_beta_and_the_prove_option():
    counts = counts_table([[523, 200], [498, 455], [51, 12]])
    eps = 0.05
    level = 1 - 0.05 / 6
    uppers = [binomtest(int(c), 10000).proportion_ci(confidence_level=2 * level - 1, method="exact").high
              for c in counts[1:].ravel()]
    want = max(uppers) - eps                                      # 523/10000: its one-sided upper bound
    assert want == pytest.approx(beta.ppf(level, 524, 10000 - 523) - eps, rel=1e-9)
    v = mc_stats.verdict(counts, 10000, [eps, eps])
    assert v.proved_margin == pytest.approx(want, rel=1e-9) and 0 < want < 0.02
    assert mc_stats.verdict(counts, 10000, [eps, eps], prove=want + 1e-6).passed
    assert not mc_stats.verdict(counts, 10000, [eps, eps], prove=want - 1e-6).passed
    assert not mc_stats.verdict(counts, 10000, [eps, eps], prove=0.0).passed
    # all cells far below eps: the data prove eps itself (margin 0)
    low = counts_table([[100, 20], [80, 0], [1, 0]])
    assert mc_stats.verdict(low, 10000, [eps, eps]).proved_margin == pytest.approx(0.0, abs=1e-15)
    assert mc_stats.verdict(low, 10000, [eps, eps], prove=0.0).passed


def test_summary_with_prove_names_the_cells_above_eps_plus_margin():
    runs = 1000
    violated = np.zeros((runs, 3, 1), bool)
    violated[:52, 1, 0] = True      # 5.2 %: consistent, but its upper bound exceeds eps + 0.001
    violated[:10, 2, 0] = True
    s = mc_stats.summarize(violated, [0.05])
    assert s.passed and s.failing == []
    s.prove = 0.001
    assert not s.passed
    assert [f[:2] for f in s.failing] == [(0, 1)]
    assert s.failing[0][3] == pytest.approx(beta.ppf(1 - 0.05 / 2, 53, runs - 52), rel=1e-9)
    d = s.to_dict(per_step=False)
    assert d["passed"] is False and d["verdict"] == "not shown violated" and d["verdict_test"]["prove"] == 0.001 and d["verdict_test"]["proved"] is False
    assert d["failing"] == [{"constraint": 0, "step": 1, "rate": pytest.approx(0.052),
                             "upper_bound": pytest.approx(s.failing[0][3])}]
    s.prove = d["proved_margin"]
    assert s.passed


# ----------------------------------------------------------------------------- runs with a fake controller

class FixedInput:
    """A fake controller: always u = 0, so x stays at x0 = 0 and constraint i is violated at every
    step exactly when xe_i < 0 (the environment is static); the counts are known in advance."""

    name = backend = "fixed"

    def __init__(self, problem):
        self.nu = problem.nu

    def reset(self):
        pass

    def solve(self, x, mu, Sigma):
        return SolveResult(u=np.zeros(self.nu), status=0, iterations=0, cost=0.0, solve_time_s=0.0)


def fixed_input(problem):
    return FixedInput(problem)


def test_fake_controller_counts_match_the_known_draws_and_binomial_test(paper_input):
    runs, steps = 120, 3
    s = mc.run(paper_input, "fixed", runs=runs, steps=steps, jobs=1, seed=7, factory=fixed_input)
    xe0 = np.array([mc.draw_noise(paper_input, steps, 7, i).xe0 for i in range(runs)])
    expected = (xe0 < 0).sum(axis=0)                      # h_s x + h_e xe = -xe_i > 0
    assert expected[0] > 0                                 # the case is not vacuous
    for k in range(steps + 1):
        assert np.array_equal(s.counts[k], expected)
        for i in range(paper_input.nc):
            ci = binomtest(int(expected[i]), runs).proportion_ci(confidence_level=0.95, method="exact")
            assert (s.lower[k, i], s.upper[k, i]) == (pytest.approx(ci.low), pytest.approx(ci.high))
    # xe_0 comes from the prior N(mu0, Sigma0), not from simulation.xe
    assert not np.allclose(xe0, paper_input.xe)
    assert np.mean(xe0, axis=0) == pytest.approx(paper_input.mu0, abs=0.6)


def test_runs_are_reproducible_and_independent_of_the_number_of_jobs(paper_input):
    a = mc.run(paper_input, "fixed", runs=40, steps=2, jobs=1, seed=3, factory=fixed_input)
    b = mc.run(paper_input, "fixed", runs=40, steps=2, jobs=2, seed=3, factory=fixed_input)
    c = mc.run(paper_input, "fixed", runs=40, steps=2, jobs=2, seed=4, factory=fixed_input)
    assert np.array_equal(a.violated, b.violated)
    assert not np.array_equal(a.violated, c.violated)
    # run i's seed is child i of SeedSequence(seed)
    kids = np.random.SeedSequence(3).spawn(5)
    assert all(np.array_equal(mc.run_seed(3, i).generate_state(4), kids[i].generate_state(4)) for i in range(5))


# ----------------------------------------------------------------------------- real controllers

def test_c_loop_replays_simulate_exactly(paper_input, built_input):
    """The fast loop (P_solve, P_sensing, P_estimate through cffi) is pacgen.simulate's closed loop."""
    from pacgen.controllers.cffi_loader import load_controller

    ctrl = load_controller(built_input.directory)
    loop = mc.CLoop(paper_input, ctrl)
    worker = mc.Worker(mc.ControllerRecipe("nlp", paper_input, built_input.directory), 12, 0, 0)
    for i in (0, 5):
        noise = mc.draw_noise(paper_input, 12, 0, i)
        fast = loop.run(noise, 12)
        ref = simulate(paper_input, ctrl, steps=12, noise=noise)
        np.testing.assert_allclose(fast.x, ref.x, atol=1e-12)
        np.testing.assert_allclose(fast.mu, ref.mu, atol=1e-12)
        np.testing.assert_allclose(fast.Sigma, ref.Sigma, atol=1e-12)
        assert np.array_equal(fast.status, ref.status)
        cost = mc.closed_loop_cost(paper_input, worker.model, fast, worker.r_x, worker.r_u, worker.sigma_r)
        assert cost == pytest.approx(ref.stage_cost.sum(), rel=1e-12)


def test_small_scale_reference_and_nlp_agree(paper_input, built_input):
    steps = 4
    ref = mc.run(paper_input, "reference", runs=16, steps=steps, jobs=2, seed=11)
    nlp = mc.run(paper_input, "nlp", runs=16, steps=steps, jobs=2, seed=11, directory=built_input.directory)
    for s in (ref, nlp):
        assert s.counts.shape == (steps + 1, paper_input.nc) and s.runs == 16
        assert s.feasible_runs + s.fallback_runs == 16
        assert np.isfinite(s.mean_cost)
    # same draws: identical step-0 counts; the controllers agree within the intervals afterwards
    assert np.array_equal(ref.counts[0], nlp.counts[0])
    assert mc_stats.agreement(ref, nlp)["agree"]
    # and mostly the very same runs violate
    assert np.mean(ref.violated == nlp.violated) > 0.9


def test_predicted_tightening_is_significantly_above_eps_at_the_first_steps(paper_input, built_input):
    """The paper's tightening (9) with M-hat_{j|k} uses the covariance after the measurement at
    step j, not the one x_j was decided with: an independent implementation measured 17 % at step 2."""
    s = mc.run(paper_input, "nlp", runs=300, steps=3, jobs=2, seed=0, directory=built_input.directory)
    assert not s.passed and not s.consistent
    assert (0, 2) in [e[:2] for e in s.exceeding]
    assert s.rate[2, 0] > 0.1


def test_causal_tightening_passes_where_the_predicted_one_does_not(paper_input_causal, causal_dir):
    """With M-hat_{j-1|k} the first decision is exact: x_1 = mu_1 - Phi^-1(1 - eps) sigma_0 from the
    prior, so P[violation at step 1] = eps (not below it): the verdict passes, a proof within eps
    itself cannot."""
    s = mc.run(paper_input_causal, "nlp", runs=300, steps=10, jobs=2, seed=0, directory=causal_dir)
    assert s.passed and s.consistent, s.exceeding
    assert s.lower[1, 0] <= 0.05 <= s.upper[1, 0]
    s.prove = 0.0
    assert not s.passed and (0, 1) in [f[:2] for f in s.failing]


def test_without_terminal_set_causal_is_consistent_at_every_step_and_predicted_is_not(paper_input):
    """With no terminal constraint (8h) the OCP stays feasible for environments where the fixed
    reference is not admissible; then the tightening alone decides (10,000 runs: docs/montecarlo.md)."""
    results = {}
    for tight in ("causal", "predicted"):
        p = paper_input.replace(options={**paper_input.options, "tightening": tight, "terminal_set": False})
        results[tight] = mc.run(p, "nlp", runs=300, steps=10, jobs=2, seed=0)
    assert results["causal"].consistent, results["causal"].exceeding
    assert {(0, 2), (0, 3)} <= {e[:2] for e in results["predicted"].exceeding}


def test_controller_without_tightening_fails_the_check(paper_input):
    """``tightening = "none"``: (8g) on the mean, no back-off of (9); checked against the spec's
    eps = 0.05, the first steps are far above it."""
    broken = paper_input.replace(options={**paper_input.options, "tightening": "none"})
    s = mc.run(broken, "reference", runs=60, steps=3, jobs=2, seed=0)
    assert s.epsilon == pytest.approx([0.05] * paper_input.nc)
    assert not s.passed and not s.consistent
    assert (0, 2) in [f[:2] for f in s.failing]
    assert s.rate[1:, 0].max() > 0.2


def test_no_tightening_zeroes_the_quantile_only():
    from pacgen.model import Model
    from pacgen.problem import spec

    p = spec.load("paper_input")
    none = p.replace(options={**p.options, "tightening": "none"})
    mu, Sigma = np.array([3.0, 4.0]), np.diag([0.5, 2.0])
    assert np.array_equal(Model(none).z_quantile, np.zeros(p.nc))
    assert Model(p).z_quantile == pytest.approx(np.full(p.nc, 1.6448536269514722))
    # gamma of (9) without back-off: h_e mu (plus the smoothing under the root, times 0)
    assert Model(none).gamma_np(mu, Sigma) == pytest.approx(p.h_e @ mu, abs=1e-12)
    assert np.all(Model(p).gamma_np(mu, Sigma) > p.h_e @ mu + 1.0)


def test_cli_montecarlo_without_tightening_fails_naming_the_cells(capsys):
    code = cli.main(["montecarlo", "--backend", "reference", "--tightening", "none", "--runs", "60", "--steps", "3",
                     "--jobs", "2", "--seed", "0", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["passed"] is False and out["tightening"] == "none"
    assert {"constraint": 0, "step": 2} in [{k: f[k] for k in ("constraint", "step")} for f in out["failing"]]
    assert all(f["p_value"] < 0.05 for f in out["failing"])


@pytest.mark.parametrize("args, option", [(["--runs", "0"], "--runs"), (["--prove", "-1"], "--prove"),
                                          (["--prove", "nan"], "--prove"), (["--steps", "0"], "--steps")])
def test_cli_montecarlo_bad_numbers_name_the_option(capsys, args, option):
    assert cli.main(["montecarlo", "--backend", "reference", "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert option in err and "Traceback" not in err


def test_cli_montecarlo_json_schema(capsys, built_input, monkeypatch):
    monkeypatch.setattr(mc, "run", _run_with_dir(mc.run, built_input.directory))
    code = cli.main(["montecarlo", "--backend", "nlp", "--runs", "12", "--steps", "3", "--jobs", "2",
                     "--seed", "5", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    for key in ("runs", "steps", "backend", "constraints", "fallbacks", "passed", "wall_s", "verdict",
                "proved_margin", "failing", "significantly_above"):
        assert key in out
    assert out["runs"] == 12 and out["steps"] == 3 and out["backend"] == "nlp"
    for row in out["constraints"]:
        assert set(row) >= {"index", "epsilon", "max_rate", "max_upper_bound", "worst_step"}
    assert code == (0 if out["passed"] else 1)
    assert len(out["per_step"]["violations"]) == 4
    # a proof within eps + 1 always holds (every bound is <= 1): exit 0, and the text says so
    code = cli.main(["montecarlo", "--backend", "nlp", "--runs", "12", "--steps", "3", "--jobs", "2",
                     "--seed", "5", "--quiet", "--prove", "1"])
    assert code == 0 and "VERDICT: PROVED within eps + 1 at every cell" in capsys.readouterr().out


def test_montecarlo_counts_deadline_misses_only_with_dt(paper_input, built_input, capsys, monkeypatch, tmp_path):
    """The solves measured in C take more than a nanosecond and less than a day: dt = 1 ns misses
    every step, dt = 1 day none, no dt says nothing (library, --json and text)."""
    kw = dict(runs=6, steps=3, seed=2, directory=built_input.directory, jobs=1)
    assert mc.run(paper_input, "nlp", **kw).deadline is None
    late = mc.run(paper_input.replace(dt=1e-9), "nlp", **kw).deadline
    assert late["misses"] == late["solves"] == 18 and late["worst_s"] > 1e-9
    assert mc.run(paper_input.replace(dt=86400.0), "nlp", **kw).deadline["misses"] == 0
    monkeypatch.setattr(mc, "run", _run_with_dir(mc.run, built_input.directory))
    argv = ["montecarlo", "--backend", "nlp", "--runs", "4", "--steps", "3", "--jobs", "1", "--quiet"]
    cli.main(argv + ["--json"])
    assert "deadline" not in json.loads(capsys.readouterr().out)
    cli.main(argv)
    assert "deadline" not in capsys.readouterr().out
    path = tmp_path / "dt.toml"
    path.write_text(spec.builtin_text("paper_input").replace("\nhorizon = ", "\ndt = 1e-9\nhorizon = ", 1))
    cli.main(argv[:1] + [str(path)] + argv[1:] + ["--json"])
    assert json.loads(capsys.readouterr().out)["deadline"]["misses"] == 12
    cli.main(argv[:1] + [str(path)] + argv[1:])
    assert "deadline misses (solve slower than dt = 1e-06 ms, on this host): 12 of 12 solves" in capsys.readouterr().out


def _run_with_dir(real, directory):
    def run(*args, **kwargs):
        kwargs.setdefault("directory", directory)
        return real(*args, **kwargs)
    return run


def test_rti_small_scale(paper_input, tmp_path):
    s = mc.run(paper_input, "rti", runs=8, steps=3, jobs=2, seed=0)
    assert s.counts.shape == (4, paper_input.nc) and s.runs == 8


# ----------------------------------------------------------------------------- agreement of two runs

def test_agreement_pointwise_and_simultaneous_against_scipy():
    steps, nc = 40, 2
    a = mc_stats.Counts(10000, np.full((steps + 1, nc), 500), "rti")
    same = mc_stats.agreement(a, mc_stats.Counts(200, np.full((steps + 1, nc), 10), "reference"))
    assert same["agree"] and same["disjoint"] == 0 and same["cells"] == steps * nc
    # one cell apart at 95% but not at the Bonferroni level 1 - 0.05/80 (the measured step-11 cell)
    cb = np.full((steps + 1, nc), 10)
    ca = np.full((steps + 1, nc), 500)
    ca[11, 0], cb[11, 0] = 19, 3
    r = mc_stats.agreement(mc_stats.Counts(10000, ca), mc_stats.Counts(200, cb))
    assert r["disjoint_cells"] == [(11, 0)] and r["disjoint_simultaneous"] == 0 and r["agree"]
    level = 1 - 0.05 / 80
    assert r["simultaneous_confidence"] == pytest.approx(level)
    lo_b = binomtest(3, 200).proportion_ci(level, method="exact").low
    hi_a = binomtest(19, 10000).proportion_ci(level, method="exact").high
    lo_b95 = binomtest(3, 200).proportion_ci(0.95, method="exact").low
    hi_a95 = binomtest(19, 10000).proportion_ci(0.95, method="exact").high
    assert lo_b95 > hi_a95 and lo_b <= hi_a          # what makes the two verdicts differ
    # clearly different controllers: apart at every level
    cb[5, 1] = 60                                     # 30 % against 5 %
    r = mc_stats.agreement(mc_stats.Counts(10000, ca), mc_stats.Counts(200, cb))
    assert not r["agree"] and (5, 1) in r["disjoint_simultaneous_cells"]
    # step 0 (x_0 given) is never compared
    cb[0, 0] = 200
    assert (0, 0) not in mc_stats.agreement(mc_stats.Counts(10000, ca), mc_stats.Counts(200, cb))["disjoint_cells"]
    with pytest.raises(Exception, match="--compare"):
        mc_stats.agreement(mc_stats.Counts(10, np.zeros((3, 2), int)), mc_stats.Counts(10, np.zeros((4, 2), int)))


def test_agreement_false_alarm_rate_of_one_controller_is_within_five_percent():
    """Two runs of the same controller (same rates, 80 cells, 10,000 against 200 runs): the
    simultaneous verdict disagrees in at most 5 % of the pairs, the pointwise one far more often."""
    rng = np.random.default_rng(3)
    p = rng.uniform(0.002, 0.2, size=(41, 2))
    pairs, simultaneous, pointwise = 400, 0, 0
    for _ in range(pairs):
        r = mc_stats.agreement(mc_stats.Counts(10000, rng.binomial(10000, p)), mc_stats.Counts(200, rng.binomial(200, p)))
        simultaneous += not r["agree"]
        pointwise += r["disjoint"] > 0
    assert simultaneous / pairs <= 0.05
    assert pointwise / pairs > 2 * simultaneous / pairs + 0.05


def test_cli_montecarlo_compare(capsys, built_input, monkeypatch, tmp_path):
    monkeypatch.setattr(mc, "run", _run_with_dir(mc.run, built_input.directory))
    args = ["montecarlo", "--backend", "nlp", "--runs", "12", "--steps", "3", "--jobs", "2", "--seed", "5", "--quiet"]
    cli.main(args + ["--json"])
    first = tmp_path / "first.json"
    first.write_text(capsys.readouterr().out)
    cli.main(args + ["--json", "--compare", str(first)])
    out = json.loads(capsys.readouterr().out)
    assert out["agreement"]["agree"] and out["agreement"]["disjoint"] == 0     # the very same runs
    assert out["agreement"]["runs"] == 12 and out["agreement"]["cells"] == 3 * 2
    cli.main(args + ["--compare", str(first)])
    assert "agreement with nlp (stage) (12 runs): agree" in capsys.readouterr().out
    # a bad file is named, before any run starts, without a traceback
    bad = tmp_path / "bad.json"
    bad.write_text('{"runs": 12}')
    assert cli.main(args + ["--compare", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "--compare" in err and "Traceback" not in err
    assert cli.main(args + ["--compare", str(tmp_path / "missing.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    short = tmp_path / "short.json"
    short.write_text(first.read_text().replace('"steps": 3', '"steps": 2'))
    data = json.loads(first.read_text())
    data["per_step"]["violations"] = data["per_step"]["violations"][:3]
    short.write_text(json.dumps(data))
    assert cli.main(args + ["--compare", str(short)]) == 2
    assert "same steps" in capsys.readouterr().err


def test_after_fallback_counts_the_step_each_fallback_input_decides():
    """Violations at k+1 after status_k < 0, pooled over runs and steps, against scipy."""
    violated = np.zeros((3, 5, 2), bool)
    status = np.zeros((3, 4), int)
    status[0, 1] = -5          # decides step 2 of run 0: violated for constraint 0
    violated[0, 2, 0] = True
    status[1, 3] = -15         # decides step 4 of run 1: not violated
    status[2, 0] = -5          # decides step 1 of run 2: violated for constraint 1
    violated[2, 1, 1] = True
    violated[2, 0, :] = True   # step 0 is never decided by a fallback
    violated[1, 3, 0] = True   # a violation not after a fallback
    s = mc_stats.summarize(violated, 0.05, status)
    af = s.after_fallback
    assert af["steps"] == 3 and af["violations"] == [1, 1]
    assert af["rate"] == pytest.approx([1 / 3, 1 / 3])
    ci = binomtest(1, 3).proportion_ci(0.95, method="exact")
    assert af["interval"][0] == pytest.approx([ci.low, ci.high])
    assert "after_fallback" in s.to_dict(per_step=False)
    none = mc_stats.summarize(violated, 0.05, np.zeros((3, 4), int)).after_fallback
    assert none["steps"] == 0 and none["rate"] == pytest.approx([0.0, 0.0], abs=0)


def test_fallback_details_count_only_fallback_steps():
    from pacgen.controllers import status as st

    status = np.array([[0, -15, -5], [1, 0, -15]])
    detail = np.array([[st.DETAIL_NONE, st.DETAIL_INFEASIBLE, st.DETAIL_ITERATION_LIMIT],
                       [st.DETAIL_ITERATION_LIMIT, st.DETAIL_NONE, st.DETAIL_INFEASIBLE]])
    violated = np.zeros((2, 4, 1), bool)
    s = mc_stats.summarize(violated, 0.05, status, detail=detail)
    assert s.fallback_details == {"INFEASIBLE": 2, "ITERATION_LIMIT": 1}
    assert s.fallback_detail_runs == {"INFEASIBLE": 2, "ITERATION_LIMIT": 1}
    assert mc_stats.summarize(violated, 0.05, status).fallback_details == {}


@settings(max_examples=25, deadline=None)
@given(runs=hs.integers(1, 40), steps=hs.integers(1, 6), nc=hs.integers(1, 3), cuts=hs.lists(hs.integers(0, 40), max_size=4),
       seed=hs.integers(0, 2**31 - 1))
def test_tally_in_chunks_and_through_its_state_equals_one_summarize(runs, steps, nc, cuts, seed):
    """Runs merged chunk by chunk (in any order), and a tally saved and restored midway, give the
    Summary of all runs at once: the same counts, statuses, details, packed records and, to
    rounding, the cost's mean and spread."""
    rng = np.random.default_rng(seed)
    violated = rng.random((runs, steps + 1, nc)) < 0.3
    status = rng.choice([0, 0, 0, 1, -5, -6], size=(runs, steps))
    detail = np.where(status < 0, rng.choice([0, 1, 2], size=(runs, steps)), 0)
    cost = rng.normal(10.0, 3.0, runs)
    whole = mc_stats.summarize(violated, 0.1, status, cost, detail=detail)
    bounds = sorted({0, runs, *(c for c in cuts if c < runs)})
    chunks = list(zip(bounds[:-1], bounds[1:]))[::-1]
    tally = mc_stats.Tally(steps, nc)
    for i, (a, b) in enumerate(chunks):
        tally.add(a, violated[a:b], status[a:b], detail[a:b], cost[a:b])
        if i == 0:
            tally = mc_stats.Tally.from_state(dict(tally.state()))
    merged = tally.summary(0.1)
    assert merged.runs == whole.runs
    np.testing.assert_array_equal(merged.counts, whole.counts)
    np.testing.assert_array_equal(merged.bits, whole.bits)
    for name in ("fallback_runs", "iteration_limit_runs", "feasible_runs", "fallback_steps", "status_runs",
                 "fallback_details", "fallback_detail_runs", "after_fallback"):
        assert getattr(merged, name) == getattr(whole, name), name
    assert merged.status_steps.keys() == whole.status_steps.keys() == set(np.unique(status).tolist())
    for c, per_step in whole.status_steps.items():
        np.testing.assert_array_equal(merged.status_steps[c], per_step)
        np.testing.assert_array_equal(per_step, np.sum(status == c, axis=0))
    assert tally.missing(runs) == [] and tally.done() == [(0, runs)]
    assert merged.mean_cost == pytest.approx(float(np.mean(cost)), rel=1e-12)
    assert merged.std_cost == pytest.approx(float(np.std(cost)), rel=1e-9, abs=1e-12)


def test_tally_missing_runs_are_the_complement_of_the_chunks_added():
    tally = mc_stats.Tally(2, 1)
    for a, b in ((10, 20), (0, 5), (20, 25), (40, 50)):
        tally.add(a, np.zeros((b - a, 3, 1), bool))
    assert tally.done() == [(0, 5), (10, 25), (40, 50)]
    assert tally.missing(60) == [(5, 10), (25, 40), (50, 60)]
    assert tally.missing(45) == [(5, 10), (25, 40)]


# ----------------------------------------------------------------------------- --resume

def assert_same_campaign(a, b):
    """Everything a campaign keeps is the same: counts, bits, status and detail counts, fan runs,
    and the cost (its chunks lie on one grid whatever ran them, combined in one order)."""
    assert a.runs == b.runs
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_array_equal(a.bits, b.bits)
    assert a.status_steps.keys() == b.status_steps.keys()
    for c in a.status_steps:
        np.testing.assert_array_equal(a.status_steps[c], b.status_steps[c])
    for name in ("status_runs", "fallback_runs", "fallback_steps", "fallback_details", "fallback_detail_runs",
                 "after_fallback", "feasible_runs", "iteration_limit_runs"):
        assert getattr(a, name) == getattr(b, name), name
    assert a.mean_cost == b.mean_cost and a.std_cost == b.std_cost
    assert sorted(a.trajectories) == sorted(b.trajectories)
    for k, t in a.trajectories.items():
        for key in ("x", "xe", "u"):
            np.testing.assert_array_equal(t[key], b.trajectories[k][key])
    assert a.outcome == b.outcome and a.verdict.critical == b.verdict.critical


def test_an_interrupted_campaign_resumed_equals_an_uninterrupted_one(paper_input, built_input, tmp_path):
    """Stopped after k chunks (as Ctrl-C stops it), the resume file holds exactly those chunks;
    the same call continues with the runs not done (on another engine) and ends with the campaign
    an uninterrupted run gives."""
    d = built_input.directory
    kw = dict(runs=48, steps=4, seed=13, directory=d, keep=5)
    whole = mc.run(paper_input, "nlp", jobs=1, **kw)
    assert whole.counts[1:].sum() > 0 and whole.bits.shape[0] == 48
    path = tmp_path / "campaign.npz"
    seen = []

    def stop_after_two(part, tally):
        seen.append(len(part["cost"]))
        return len(seen) == 2

    with pytest.raises(mc.Interrupted) as info:
        mc.run(paper_input, "nlp", jobs=2, resume=path, on_chunk=stop_after_two, **kw)
    assert info.value.done == sum(seen) < 48 and info.value.exit_code == 130
    assert sorted(p.name for p in tmp_path.iterdir()) == ["campaign.npz"]       # no temporary file left
    again = mc.run(paper_input, "nlp", jobs=1, resume=path, on_chunk=lambda part, t: seen.append(len(part["cost"])),
                   **kw)
    assert sum(seen) == 48                                    # every run once, none twice
    assert_same_campaign(whole, again)
    assert [s["runs"] for s in again.sessions] == [seen[0] + seen[1], 48 - seen[0] - seen[1]]
    assert again.wall_s == pytest.approx(sum(s["wall_s"] for s in again.sessions))
    done = mc.run(paper_input, "nlp", jobs=1, resume=path, on_chunk=lambda *a: pytest.fail("ran a chunk again"), **kw)
    assert_same_campaign(whole, done)


def test_a_campaign_without_resume_file_still_raises_keyboard_interrupt(paper_input):
    with pytest.raises(KeyboardInterrupt):
        mc.run(paper_input, "fixed", runs=8, steps=2, jobs=1, seed=3, factory=fixed_input, on_chunk=lambda *a: True)


def test_resume_refuses_a_file_of_other_solver_code(paper_input, tmp_path, monkeypatch):
    """The resume file records the digest of pacgen's controller code; after a change of the solvers
    the file is refused (naming it), not merged with runs of the new code."""
    path = tmp_path / "mc.npz"
    kw = dict(runs=8, steps=2, jobs=1, seed=3, factory=fixed_input)
    mc.run(paper_input, "fixed", resume=path, **kw)
    assert resume_file.read(path).settings["solvers"] == controller_digest()
    before = path.read_bytes()
    monkeypatch.setattr(resume_file, "controller_digest", lambda: "f" * 64)
    with pytest.raises(SpecError, match="other solver code") as err:
        mc.run(paper_input, "fixed", resume=path, **kw)
    assert err.value.field == "--resume" and path.read_bytes() == before


def test_cli_resume_with_another_setting_exits_2_naming_it(capsys, built_input, monkeypatch, tmp_path):
    monkeypatch.setattr(mc, "run", _run_with_dir(mc.run, built_input.directory))
    path = str(tmp_path / "mc.npz")
    argv = ["montecarlo", "--backend", "nlp", "--runs", "12", "--steps", "3", "--jobs", "1", "--seed", "5",
            "--json", "--quiet", "--resume", path]
    first = cli.main(argv)
    out = json.loads(capsys.readouterr().out)
    assert first in (0, 1) and out["runs"] == 12 and out["peak_memory"]["main_mb"] > 0
    for option, value in (("--seed", "6"), ("--steps", "4"), ("--runs", "13"), ("--tightening", "causal"),
                          ("--fan", "3")):
        args = list(argv)
        if option in args:
            args[args.index(option) + 1] = value
        else:
            args += [option, value]
        assert cli.main(args) == 2, option
        err = capsys.readouterr().err
        assert "--resume" in err and option in err and "Traceback" not in err, err
    assert cli.main(argv) == first                            # the same settings: the same campaign
    again = json.loads(capsys.readouterr().out)
    assert again["per_step"] == out["per_step"] and again["status_steps"] == out["status_steps"]
    (tmp_path / "junk.npz").write_text("not a resume file")
    assert cli.main(argv[:-1] + [str(tmp_path / "junk.npz")]) == 2
    assert "not a `pacgen montecarlo --resume` file" in capsys.readouterr().err


@pytest.mark.slow
def test_sigterm_stops_the_cli_keeping_the_runs_done_and_the_same_command_continues(tmp_path):
    """As a user would: SIGTERM to `pacgen montecarlo --resume FILE` once FILE holds some runs;
    it exits 130 saying so, and the same command finishes the campaign with every run once."""
    import os
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "mc.npz"
    argv = [sys.executable, "-c", "import sys; from pacgen.cli import main; sys.exit(main())", "montecarlo", "paper_input", "--backend", "reference", "--runs",
            "400", "--steps", "2", "--jobs", "1", "--seed", "1", "--fan", "0", "--json", "--no-per-step",
            "--resume", str(path)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONWARNINGS": "ignore"})
    deadline = time.monotonic() + 600
    while not path.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "interrupted after" in err and str(path) in err and "Traceback" not in err
    with np.load(path) as data:
        done = json.loads(str(data["meta"]))["runs"]
    assert 0 < done < 400
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=1200)
    assert proc.returncode in (0, 1), proc.stderr
    result = json.loads(proc.stdout)
    assert result["runs"] == 400 and len(result["sessions"]) == 2 and result["sessions"][0]["runs"] == done
