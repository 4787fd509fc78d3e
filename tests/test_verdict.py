"""The Monte Carlo verdict: its three outcomes and exit codes, the max-T test against Holm on
simulated campaigns (level and power), the power calculation against simulation, the fallback
share, and the probability that the reference violates a chance constraint under the prior.

Simulated campaigns: run r draws a latent z_r ~ N(0, 1) and cell c is violated when
sqrt(rho) z_r + sqrt(1 - rho) e_rc > Phi^-1(1 - p_c): the rate of cell c is p_c and rho sets how
much the same runs violate every cell (the closed loop's late steps: rho near 1). Seeds are fixed,
tolerances are 3 binomial standard errors of the simulation.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import binomtest, norm

from pacgen import cli
from pacgen.analysis import mc_report
from pacgen.analysis import montecarlo as mc
from pacgen.analysis import statistics as S
from pacgen.model import reference_violation
from pacgen.problem import spec

SPECS = "tests/specs"


def campaign(rng, runs, rates, rho):
    z = rng.standard_normal((runs, 1))
    e = rng.standard_normal((runs, len(rates)))
    return np.sqrt(rho) * z + np.sqrt(1 - rho) * e > norm.isf(np.asarray(rates, float))


def three_sigma(p, n):
    return 3 * np.sqrt(p * (1 - p) / n)


def as_violated(cells):
    """runs x cells -> runs x (steps+1) x 1 with an empty step 0."""
    return np.concatenate([np.zeros((cells.shape[0], 1), bool), cells], axis=1)[:, :, None]


# ----------------------------------------------------------------------------- the test itself

def test_pack_runs_keeps_one_bit_per_cell():
    rng = np.random.default_rng(0)
    v = rng.random((37, 11, 3)) < 0.3
    bits = S.pack_runs(v)
    assert bits.dtype == np.uint8 and bits.shape == (37, -(-33 // 8))
    assert np.array_equal(S.unpack_runs(bits, (11, 3)), v)
    s = S.summarize(v, 0.1)
    assert np.array_equal(s.violated, v) and s.bits.nbytes == bits.nbytes


def test_bootstrap_in_blocks_of_runs_is_the_bootstrap_over_all_runs(monkeypatch):
    """Over many small blocks of runs (two-stage multinomial draws) a resample is still R runs drawn
    with replacement: a cell every run violates resamples to exactly R, two identical cells resample
    identically, and a cell with c of R violated resamples to Binomial(R, c / R) in mean and spread."""
    monkeypatch.setattr(S, "RESAMPLE_BLOCK", 4000)      # 2000 resamples: blocks of 2 runs
    rng = np.random.default_rng(1)
    R, c = 301, 60
    v = np.zeros((R, 3), bool)
    v[:, 0] = True
    v[rng.choice(R, c, replace=False), 1] = True
    v[:, 2] = v[:, 1]
    total, counts = S.bootstrap_deviations(S._BoolRuns(v), 2000, np.random.default_rng(0))
    assert counts.tolist() == [R, c, c]
    assert np.all(total[:, 0] == R) and np.array_equal(total[:, 1], total[:, 2])
    var = R * (c / R) * (1 - c / R)
    assert abs(total[:, 1].mean() - c) < 4 * np.sqrt(var / 2000)
    assert abs(total[:, 1].var() / var - 1) < 4 * np.sqrt(2 / 2000)


def test_the_verdict_from_packed_records_equals_the_verdict_from_bools():
    """The campaign keeps its records packed (one bit per cell) and the test unpacks one block of
    runs at a time: the same rejections and critical value as from the bool array."""
    rng = np.random.default_rng(3)
    cells = campaign(rng, 500, np.r_[np.full(8, 0.1), 0.16], 0.8)
    v = as_violated(cells)
    counts = v.sum(axis=0)
    from_bools = S.verdict(counts, 500, 0.1, violated=v)
    from_bits = S.verdict(counts, 500, 0.1, violated=S.PackedRuns(S.pack_runs(v), v.shape[1:]))
    assert from_bools.method == from_bits.method == "max-T"
    assert from_bools.above == from_bits.above and from_bools.critical == from_bits.critical
    assert from_bits.above                                  # the 16 % cell is found: the test can fail


def test_maxt_keeps_the_family_wise_level_where_holm_does_and_beyond():
    """200 campaigns of 300 runs, 30 cells all exactly at eps = 0.1: independent cells and cells
    the same runs violate. The max-T test rejects some cell in at most 5 % (+ 3 SE)."""
    rng = np.random.default_rng(1)
    reps = 150
    for rho in (0.0, 0.95):
        wrong = sum(S.maxt_stepdown(campaign(rng, 300, np.full(30, 0.1), rho), 0.1, resamples=300, seed=r)[0].any()
                    for r in range(reps))
        assert wrong / reps <= 0.05 + three_sigma(0.05, reps), rho


def test_maxt_detects_a_sustained_excess_that_holm_misses():
    """The reported case: rate 0.137 at 11 late steps that the same runs violate, 300 runs,
    eps = 0.1. Each cell's p-value is about 0.02-0.03, above Holm's 0.05 / 30; the max-T test
    counts the block as about one cell."""
    rng = np.random.default_rng(2)
    rates = np.concatenate([np.linspace(0.0, 0.1, 19), np.full(11, 0.137)])
    reps, maxt, holm = 120, 0, 0
    for r in range(reps):
        v = campaign(rng, 300, rates, 0.95)
        maxt += S.maxt_stepdown(v, 0.1, resamples=300, seed=r)[0].any()
        holm += S.holm_reject(S.exceedance_pvalues(v.sum(axis=0), 300, 0.1)).any()
    assert maxt / reps > holm / reps + 0.1


def test_runs_for_power_against_simulation_holm():
    """Holm's first step: the cell is rejected when its exact p-value is <= alpha / cells. At the
    computed R the simulated power is 80 % (3 SE); at 0.7 R it is clearly below."""
    rate, eps, cells = 0.15, 0.1, 30
    R = S.runs_for_power(rate, eps, cells)
    assert R is not None and S.runs_for_power(0.09, eps, cells) is None
    rng = np.random.default_rng(3)
    n = 4000
    for runs, lo, hi in ((R, 0.8 - three_sigma(0.8, n), 0.8 + 0.06), (int(0.7 * R), 0.0, 0.8 - 0.1)):
        hits = rng.binomial(runs, rate, size=n)
        others = rng.binomial(runs, 0.05, size=(n, cells - 1))
        p = S.exceedance_pvalues(np.column_stack([hits, others]), runs, eps)
        power = np.mean([S.holm_reject(row)[0] for row in p])
        assert lo <= power <= hi, (runs, power)


def test_runs_for_power_against_simulation_maxt():
    """The max-T test's critical value q from one campaign of 300 runs, carried to the R the
    calculation asks for: the simulated power at that R is about 80 %."""
    rng = np.random.default_rng(4)
    rates = np.concatenate([np.linspace(0.0, 0.1, 19), np.full(11, 0.15)])
    _, q = S.maxt_stepdown(campaign(rng, 300, rates, 0.95), 0.1, resamples=400, seed=0)
    R = S.runs_for_power(0.15, 0.1, 30, q=q)
    assert R < S.runs_for_power(0.15, 0.1, 30)              # fewer runs than Holm needs
    reps = 120
    hit = sum(S.maxt_stepdown(campaign(rng, R, rates, 0.95), 0.1, resamples=300, seed=r)[0][-1] for r in range(reps))
    assert abs(hit / reps - 0.8) <= three_sigma(0.8, reps) + 0.03, (R, hit / reps)


# ----------------------------------------------------------------------------- outcomes, text, exit codes

def crafted(kind: str) -> np.ndarray:
    """runs x (steps+1) x 1 violation records for each outcome."""
    rng = np.random.default_rng(7)
    if kind == "violated":          # the same 20 % of the runs violate at steps 6-10
        cells = campaign(rng, 300, np.r_[np.full(5, 0.02), np.full(5, 0.2)], 1.0)
    elif kind == "low":             # far below eps everywhere: the data prove eps + a small margin
        cells = campaign(rng, 2000, np.full(10, 0.01), 0.5)
    else:                           # "borderline": 29 independent cells at 40/300 and one at 44/300
        cells = np.zeros((300, 30), bool)
        for c in range(30):
            cells[rng.choice(300, 44 if c == 29 else 40, replace=False), c] = True
    return as_violated(cells)


def test_three_outcomes_of_the_verdict():
    v = S.summarize(crafted("violated"), 0.1)
    assert v.outcome == "violated" and not v.passed and {k for _, k, *_ in v.exceeding} == set(range(6, 11))
    low = S.summarize(crafted("low"), 0.1)
    assert low.outcome == "not shown violated" and low.passed
    low.prove = low.verdict.proved_margin + 1e-9
    assert low.outcome == "proved" and low.passed
    low.prove = 0.0 if low.verdict.proved_margin > 0 else -1.0
    assert low.outcome == "not shown violated" and not low.passed     # asked, not proved: exit 1
    v.prove = 1.0
    assert v.outcome == "violated" and not v.passed                   # a violation beats any proof
    assert low.to_dict(per_step=False)["verdict"] == "not shown violated"


def test_the_proof_sentence_agrees_with_the_verdict():
    """Beside VIOLATED no bound is claimed; beside NOT SHOWN VIOLATED the bound the data prove,
    rounded up (so it still holds), and why the verdict is not PROVED; with a --prove margin
    that holds, the bound, and with one that fails, what fails."""
    v = S.summarize(crafted("violated"), 0.1)
    assert mc_report.proof_text(v) == "" and not any("prove" in x for x in mc_report.verdict_lines(v))
    zero = S.summarize(crafted("low"), 0.1)            # every bound within eps
    assert zero.verdict.proved_margin == 0 and "P[violation] <= eps at every cell" in mc_report.proof_text(zero)
    low = S.summarize(crafted("borderline"), 0.1)      # not shown violated, bounds above eps
    text = mc_report.proof_text(low)
    assert low.outcome == "not shown violated", text
    margin = float(text.split("<= eps + ")[1].split()[0])
    assert low.verdict.proved_margin <= margin <= 1.1 * low.verdict.proved_margin, text
    assert "0.0000" not in text and f"--prove {margin:g} would make it PROVED" in text
    low.prove = margin
    assert low.outcome == "proved" and mc_report.proof_text(low).endswith("Clopper-Pearson bounds).")
    low.prove = margin / 10
    assert "NOT PROVED within eps + " in mc_report.proof_text(low)
    assert mc_report.round_up(0.0) == 0.0 and mc_report.round_up(0.012) >= 0.012
    assert mc_report.round_up(0.01231) == pytest.approx(0.013)


def test_a_cell_whose_interval_lies_above_eps_is_never_ok_and_gets_a_warning():
    s = S.summarize(crafted("borderline"), 0.1)
    lo, _ = S.clopper_pearson(44, 300)
    assert lo > 0.1 and binomtest(44, 300, 0.1, alternative="greater").pvalue > 0.05 / 30
    assert s.outcome == "not shown violated"
    row = s.constraint_rows()[0]
    assert row["state"] == "above eps" and row["above_eps_steps"] == [30]
    text = "\n".join(mc_report.verdict_lines(s))
    line = mc_report.cell_state(row)
    assert "ok" not in line.split() and "ABOVE EPS at step(s) 30" in line
    w = s.warning()
    assert w["worst"] == {"constraint": 0, "step": 30, "rate": pytest.approx(44 / 300)}
    assert w["runs_needed"] == S.runs_for_power(44 / 300, 0.1, 30, q=s.verdict.critical) > 300
    assert f"by {w['runs_needed']:,} runs" in text and "constraint 0 at step(s) 30" in text
    # a constraint with every rate at or below eps is "ok"
    assert mc_report.cell_state(S.summarize(crafted("low"), 0.1).constraint_rows()[0]) == "ok"


def test_fallback_share_by_detail_code_stands_next_to_the_verdict():
    from pacgen.controllers import status as st

    violated = np.zeros((4, 4, 1), bool)
    status = np.zeros((4, 3), int)
    detail = np.zeros((4, 3), int)
    status[0, :2], detail[0, :2] = -5, st.DETAIL_INFEASIBLE
    status[1, 2], detail[1, 2] = -15, st.DETAIL_ITERATION_LIMIT
    status[2, 0], detail[2, 0] = -5, st.DETAIL_INFEASIBLE
    s = S.summarize(violated, 0.1, status, detail=detail)
    f = s.fallback_share
    assert (f["runs"], f["steps"]) == (3, 4) and f["runs_share"] == 0.75 and f["steps_share"] == 4 / 12
    assert f["by_detail"]["INFEASIBLE"] == {"steps": 3, "steps_share": 0.25, "runs": 2, "runs_share": 0.5}
    assert f["by_detail"]["ITERATION_LIMIT"]["runs"] == 1
    lines = mc_report.verdict_lines(s)
    assert lines[0].startswith("VERDICT:")
    assert "INFEASIBLE 3 steps (25.0 %) in 2 runs (50.0 %)" in lines[-1] and "3 of 4 runs (75.0 %)" in lines[-1]


@pytest.mark.parametrize("kind, extra, code, outcome", [
    ("violated", [], 1, "violated"), ("low", [], 0, "not shown violated"), ("low", ["--prove", "0.5"], 0, "proved"),
    ("low", ["--prove", "0"], 1, "not shown violated")])
def test_cli_outcomes_and_exit_codes(monkeypatch, capsys, kind, extra, code, outcome):
    violated = crafted(kind)
    if kind == "low":
        violated[:, 1, 0] = np.arange(violated.shape[0]) < 200   # exactly eps at step 1: eps itself is not proved
    def fake_run(problem, *args, **kwargs):
        s = S.summarize(violated, problem.epsilon, backend="fake")
        s.workers, s.solve_time_s, s.overhead_ratio = 1, 0.0, float("nan")
        return s

    monkeypatch.setattr(mc, "run", fake_run)
    args = ["montecarlo", f"{SPECS}/cart3.toml", "--backend", "reference", "--quiet", *extra]
    assert cli.main(args + ["--json"]) == code
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == outcome and out["passed"] is (code == 0)
    assert out["verdict_test"]["method"] == "max-T" and "fallback_share" in out
    assert cli.main(args) == code
    assert f"VERDICT: {outcome.upper()}" in capsys.readouterr().out


# ----------------------------------------------------------------------------- the reference under the prior

def prior_variants():
    """The built-in examples, the test specs, and each with random priors (mean and covariance)."""
    rng = np.random.default_rng(11)
    base = [spec.load(n) for n in ("paper_input", "paper_state", "paper_kalman")]
    base += [spec.load(f"{SPECS}/{n}.toml") for n in ("cart3", "lane_keeping")]
    out = list(base)
    for p in base:
        for _ in range(3):
            A = rng.normal(size=(p.ne, p.ne))
            out.append(p.replace(mu0=p.mu0 + rng.normal(scale=1.5, size=p.ne), Sigma0=A @ A.T + 0.1 * np.eye(p.ne)))
    return out


def test_reference_violation_against_draws_from_the_prior():
    rng = np.random.default_rng(12)
    n = 200_000
    problems = prior_variants()
    assert len(problems) >= 20
    for p in problems:
        got = reference_violation(p)
        xe = rng.multivariate_normal(p.mu0, p.Sigma0, size=n)
        want = np.mean(p.h_s @ p.r_x + xe @ p.h_e.T > p.h_b, axis=0)
        assert np.all(np.abs(got - want) <= three_sigma(np.clip(got, 1e-4, 0.5), n) + 1e-4), (p.name, got, want)
    cart = spec.load(f"{SPECS}/cart3.toml")
    assert reference_violation(cart) == pytest.approx([norm.cdf(-1.0)])   # P[xe < 1.5], xe ~ N(2.5, 1)


def test_design_warns_when_the_reference_violates_more_than_eps(capsys, monkeypatch):
    from pacgen import design

    memo = {}
    real = design.certificate
    monkeypatch.setattr(design, "certificate", lambda p, **kw: memo.setdefault(p.name, real(p, **kw)))  # one design, two outputs
    assert cli.main(["design", f"{SPECS}/cart3.toml"]) == 0
    text = capsys.readouterr().out
    assert "probability 0.1587 (constraint 0, eps = 0.1)" in text
    assert "WARNING: constraint 0: the reference violates it for 15.9 % of the environments" in text
    assert cli.main(["design", f"{SPECS}/cart3.toml", "--json"]) == 0
    risk = json.loads(capsys.readouterr().out)["reference_violation"]
    assert risk == [{"constraint": 0, "probability": pytest.approx(norm.cdf(-1.0)), "epsilon": 0.1,
                     "exceeds_epsilon": True}]


def test_the_reported_case_is_violated_where_holm_saw_nothing():
    """tests/specs/cart3.toml with the rti controller, 300 runs (the reported campaign: 45/300 =
    0.15 at the late steps, where the report said PASSED). The max-T test rejects the block of
    late steps; Holm on the same data does not, and then warns with the runs it would need. The
    campaign's controller was the OSQP rti, kept as ``--qp osqp`` (the riccati rti's elastic QP no
    longer falls back at those steps, so its campaign is not the reported case)."""
    p = spec.load(f"{SPECS}/cart3.toml")
    s = mc.run(p, "rti", runs=300, jobs=2, options={"qp": "osqp"})
    assert s.outcome == "violated" and max(k for _, k, *_ in s.exceeding) == 30
    assert s.rate[1:, 0].max() > 0.13 and s.fallback_runs > 60
    text = "\n".join(mc_report.verdict_lines(s))
    assert "VERDICT: VIOLATED" in text and "by detail code: " in text
    s.test = "holm"
    assert s.outcome == "not shown violated" and s.verdict.pointwise
    w = s.warning()
    assert w is not None and w["runs_needed"] > 300
    assert mc_report.cell_state(s.constraint_rows()[0]).startswith("ABOVE EPS")
