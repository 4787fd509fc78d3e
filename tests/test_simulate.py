"""Closed-loop simulator: plant (11), environment (19), estimator (20), the reference controller;
the paper's qualitative behaviour (Section V, Figs. 1, 3, 4); records, export, replay, violations."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import norm

from pacgen.analysis.simulate import Noise, Trajectory, simulate, stage_cost
from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController, SolveResult
from pacgen.model import Model

SEEDS = (0, 1, 2)


# ----------------------------------------------------------------------------- Figs. 1 and 3 (paper_input)

def icc_active(problem, res, tol=1e-6):
    """Whether a plan has an active tightened chance constraint (8g)/(9) at some j = 1..N."""
    lag = 1 if problem.options["tightening"] == "causal" else 0
    N = problem.horizon
    lhs = res.plan_x[1:] @ problem.h_s.T + res.plan_gamma[1 - lag:N + 1 - lag]
    return bool(np.any(lhs > problem.h_b - tol))


# States x_k at the last 10 of the 40 control steps, k = 30..39. (x_40, after the last input, is
# checked separately below: in seed 1 it leaves r^x because the estimate mu^e_1 drops to 2.33,
# which makes -gamma(M^e) < r^x_1, and the controller rightly backs off.)
LAST10 = slice(30, 40)


@pytest.mark.parametrize("seed", SEEDS)
def test_paper_input_closed_loop(seed, runs, ctrl_input, paper_input):
    p, tr = paper_input, runs.get("input", seed)
    assert np.all(tr.status == st.OK)
    u2 = tr.u[:, 1]
    # the perception input is used while Sigma is large...
    assert u2[0] >= 0.5 and u2[1] >= 0.5
    # ...and falls toward 0 as Sigma approaches Sigma^r (22)
    Sr = ctrl_input.sigma_ref(p.mu0)
    dist = np.linalg.norm(tr.Sigma - Sr, axis=(1, 2))
    assert np.all(np.diff(u2[1:8]) < 0) and np.all(np.diff(dist[:8]) < 0)
    far, near = dist[:-1] > 0.5, dist[:-1] < 0.01
    assert far.any() and near.any() and u2[far].min() > u2[near].max()
    # later it is used again only when a tightened constraint (9) is active in the plan
    assert all(u2[k] < 0.05 or icc_active(p, tr.plans[k]) for k in range(10, 40))
    late = [k for k in range(12, 40) if not icc_active(p, tr.plans[k])]
    assert len(late) >= 20 and np.all(u2[late] < 1e-4)
    # Sigma converges to Sigma^r (the Lyapunov solution of (22)); the residual ~1e-6 is IPOPT
    # keeping u2 ~1e-5 off its (weakly active) lower bound
    np.testing.assert_allclose(tr.Sigma[20:40], np.broadcast_to(Sr, (20, 2, 2)), rtol=1e-4)
    # x converges to r^x: within 0.05 over the last 10 of 40 steps
    assert tr.x.shape == (41, 2)
    assert np.max(np.abs(tr.x[LAST10] - p.r_x)) < 0.05
    # the estimate stays near the true environment (its error covariance is Sigma^r)
    assert np.max(np.abs(tr.mu[LAST10] - tr.xe[LAST10])) < 5 * np.sqrt(Sr[0, 0])


@pytest.mark.parametrize("seed", SEEDS)
def test_paper_input_leaves_reference_only_when_constrained(seed, runs, paper_input):
    """Once settled, x leaves r^x (by > 0.05) only in response to an active tightened constraint."""
    p, tr = paper_input, runs.get("input", seed)
    for k in range(20, 40):
        if np.max(np.abs(tr.x[k + 1] - p.r_x)) > 0.05:
            assert icc_active(p, tr.plans[k]), k


@pytest.mark.parametrize("label,seed", [("input", s) for s in SEEDS] + [("causal", 0), ("state", 0)])
def test_tightened_constraints_hold_in_every_plan(label, seed, runs, paper_input, paper_input_causal, paper_state):
    """h_s x_j + gamma_j <= h_b (8g)/(9) for j = 1..N ("predicted") or gamma_{j-1} ("causal")."""
    p = {"input": paper_input, "causal": paper_input_causal, "state": paper_state}[label]
    tr = runs.get(label, seed)
    lag = 1 if p.options["tightening"] == "causal" else 0
    N = p.horizon
    assert len(tr.plans) == 40
    for k, res in enumerate(tr.plans):
        assert res.status == st.OK, k
        lhs = res.plan_x[1:] @ p.h_s.T + res.plan_gamma[1 - lag:N + 1 - lag]
        assert np.all(lhs <= p.h_b + 1e-7), (k, np.max(lhs - p.h_b))
        # the plan starts at the measured state and estimate (8i)
        np.testing.assert_allclose(res.plan_x[0], tr.x[k])
        np.testing.assert_allclose(res.plan_gamma[0], tr.gamma[k], atol=1e-9)


def test_kalman_closed_loop(ctrl_kalman_input, kalman_input):
    """"kalman" gain with process noise: Sigma converges to the steady-state Riccati solution."""
    tr = simulate(kalman_input, ctrl_kalman_input)
    assert np.all(tr.status == st.OK)
    assert tr.u[0, 1] >= 0.5
    Sr = ctrl_kalman_input.sigma_ref(tr.mu[-1])
    np.testing.assert_allclose(tr.Sigma[LAST10], np.broadcast_to(Sr, (10, 2, 2)), rtol=1e-3)
    assert np.max(np.abs(tr.x[LAST10] - kalman_input.r_x)) < 0.05
    assert not np.allclose(tr.xe[-1], tr.xe[0])  # B^e psi moves the environment (19a)


# ----------------------------------------------------------------------------- Fig. 4 (paper_state)

def test_paper_state_moves_toward_xe_then_settles(runs, paper_state):
    """State-dependent sensing D = Dbar (d0 + |(x1 - xe1)/l_L|^beta): the perception-aware run moves
    x1 toward xe1 faster and so reduces Sigma faster than the same problem with a 100x smaller
    perception weight (S_c, W_c of (22)); both then settle at r^x."""
    p = paper_state
    aware = runs.get("state")
    blind_p = p.replace(S=p.S / 100, W=p.W / 100)
    blind = simulate(blind_p, ReferenceController(blind_p))
    for tr in (aware, blind):
        assert np.all(tr.status == st.OK)
        assert np.max(np.abs(tr.x[-10:] - p.r_x)) < 0.05
    xe1 = aware.xe[0, 0]
    gap_aware, gap_blind = np.abs(aware.x[:, 0] - xe1), np.abs(blind.x[:, 0] - xe1)
    assert gap_aware[1] < gap_blind[1] - 0.1          # closer to xe1 right away
    assert gap_aware[1:4].sum() < gap_blind[1:4].sum()
    assert aware.Sigma[2, 0, 0] < blind.Sigma[2, 0, 0]  # and senses better for it
    assert aware.Sigma[1:6, 0, 0].sum() < blind.Sigma[1:6, 0, 0].sum()
    # the perception benefit also shows in the perception stage cost (22) it targets
    Sr = [Model(p).sigma_ref(p.r_x, p.r_u, m) for m in aware.mu[:6]]
    Sr_b = [Model(p).sigma_ref(p.r_x, p.r_u, m) for m in blind.mu[:6]]
    perc = sum(np.sum((aware.Sigma[k] - Sr[k]) ** 2) for k in range(6))
    perc_b = sum(np.sum((blind.Sigma[k] - Sr_b[k]) ** 2) for k in range(6))
    assert perc < perc_b
    # the covariance settles near its (estimate-dependent) Sigma^r
    assert np.max(np.abs(aware.Sigma[-1] - Model(p).sigma_ref(p.r_x, p.r_u, aware.mu[-1]))) < 5e-3


# ----------------------------------------------------------------------------- records

def test_records_follow_the_loop(runs, paper_input, ctrl_input):
    """Every recorded step obeys (11a), (19), (20) and (9), recomputed in numpy."""
    p, tr = paper_input, runs.get("input", 1)
    K = 40
    shapes = {"x": (K + 1, 2), "u": (K, 2), "mu": (K + 1, 2), "Sigma": (K + 1, 2, 2), "xe": (K + 1, 2),
              "y": (K, 2), "gamma": (K + 1, 2), "status": (K,), "iterations": (K,), "solve_time_s": (K,),
              "cost": (K,), "stage_cost": (K,), "violated": (K + 1, 2)}
    for key, shape in shapes.items():
        assert getattr(tr, key).shape == shape, key
    noise = Noise.draw(p, K, 1)
    np.testing.assert_array_equal(tr.xe, np.tile(p.xe, (K + 1, 1)))  # static environment, B^e = 0
    Sr = ctrl_input.sigma_ref(p.mu0)
    for k in range(K):
        x, u, mu, S = tr.x[k], tr.u[k], tr.mu[k], tr.Sigma[k]
        np.testing.assert_allclose(tr.x[k + 1], p.A @ x + p.B @ u, atol=1e-12)             # (11a)
        d = 0.5 * (1 - 0.8 * u[1])
        np.testing.assert_allclose(tr.y[k], tr.xe[k] + d * noise.zeta[k], atol=1e-12)     # (19b)
        np.testing.assert_allclose(tr.mu[k + 1], 0.55 * mu + 0.45 * tr.y[k], atol=1e-12)  # (20a)
        np.testing.assert_allclose(tr.Sigma[k + 1], 0.3025 * S + 0.2025 * d ** 2 * np.eye(2), atol=1e-12)  # (20b)
        assert tr.stage_cost[k] == pytest.approx(                                         # (21a) + (22)
            (x - p.r_x) @ p.Q @ (x - p.r_x) + u @ p.R @ u + p.S * np.sum((S - Sr) ** 2), rel=1e-12)
        assert tr.cost[k] == pytest.approx(tr.plans[k].cost)
        np.testing.assert_array_equal(u, tr.plans[k].u)
    # gamma(M_k) of (9): h_e = -e_i, so gamma_i = -mu_i + Phi^-1(0.95) sqrt(Sigma_ii)
    expected = -tr.mu + norm.ppf(0.95) * np.sqrt(np.diagonal(tr.Sigma, axis1=1, axis2=2))
    np.testing.assert_allclose(tr.gamma, expected, atol=2e-6)
    assert np.all(tr.solve_time_s > 0) and np.all(tr.iterations > 0)


def test_records_state_dependent_sensing(runs, paper_state):
    """paper_state: the plant measures with D(x_k, xe) (19b), the estimator (20) uses D(x_k, mu_k)."""
    p, tr = paper_state, runs.get("state")
    noise = Noise.draw(p, 40, 0)

    def dbar(x1, e1):  # D = Dbar (d0 + |(x1 - xe1)/l_L|^beta) I, Section V
        return 0.2 * (0.05 + abs(x1 - e1) ** 2.0)

    for k in range(40):
        x, mu, S = tr.x[k], tr.mu[k], tr.Sigma[k]
        d_true, d_est = dbar(x[0], tr.xe[k, 0]), dbar(x[0], mu[0])
        np.testing.assert_allclose(tr.y[k], tr.xe[k] + d_true * noise.zeta[k], atol=1e-12)          # (19b)
        np.testing.assert_allclose(tr.mu[k + 1], 0.55 * mu + 0.45 * tr.y[k], atol=1e-12)            # (20a)
        np.testing.assert_allclose(tr.Sigma[k + 1], 0.3025 * S + 0.2025 * d_est ** 2 * np.eye(2),
                                   rtol=1e-12, atol=1e-15)                                          # (20b)


def test_stage_cost_function(paper_input):
    p = paper_input
    x, u, S, Sr = np.array([1.0, -1.0]), np.array([0.5, 0.2]), np.eye(2), 0.5 * np.eye(2)
    # (21a) + (22): 0.1*1 + 0.01*1 + 0.1*0.25 + 0.1*0.04 + 5 * (0.25 + 0.25)
    assert stage_cost(p, x, u, S, p.r_x, p.r_u, Sr) == pytest.approx(0.1 + 0.01 + 0.025 + 0.004 + 2.5)
    assert stage_cost(p, x, u, S, np.array([1.0, -1.0]), u, S) == 0.0


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_export_round_trip(suffix, tmp_path, runs):
    tr = runs.get("input")
    path = tmp_path / f"run{suffix}"
    tr.save(path)
    if suffix == ".json":
        data = {k: np.asarray(v) for k, v in json.loads(path.read_text()).items()}
    else:
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
    for key in ("x", "u", "mu", "Sigma", "xe", "y", "gamma", "status", "iterations", "solve_time_s",
                "cost", "stage_cost", "violated"):
        np.testing.assert_array_equal(data[key], getattr(tr, key), err_msg=key)
    assert int(data["violations"]) == tr.violations
    assert float(data["closed_loop_cost"]) == pytest.approx(tr.stage_cost.sum())
    assert "plans" not in data


class Scripted:
    """A pluggable controller: fixed inputs, ignoring the estimate."""

    name = "scripted"

    def __init__(self, inputs):
        self.inputs, self.k = np.asarray(inputs, float), 0

    def reset(self):
        self.k = 0

    def solve(self, x, mu, Sigma):
        u = self.inputs[self.k]
        self.k += 1
        return SolveResult(u=u, status=st.OK, iterations=0, cost=0.0, solve_time_s=0.0)


def test_violation_count_by_hand(paper_input):
    """u = (1, 0) from x0 = 0: x1 = 0, 0.5, 2, 4.5, 8 and x2 = 0, 1, 2, 3, 4 against xe = (3, 3.5):
    x1 - xe1 > 0 at k = 3, 4 and x2 - xe2 > 0 at k = 4, i.e. 3 true violations of (4)."""
    tr = simulate(paper_input, Scripted([[1.0, 0.0]] * 4), steps=4)
    np.testing.assert_allclose(tr.x[:, 0], [0, 0.5, 2, 4.5, 8])
    np.testing.assert_allclose(tr.x[:, 1], [0, 1, 2, 3, 4])
    expected = np.array([[0, 0], [0, 0], [0, 0], [1, 0], [1, 1]], bool)
    np.testing.assert_array_equal(tr.violated, expected)
    assert tr.violations == 3
    # exactly on the boundary is not a violation (h_s x + h_e xe <= h_b)
    p = paper_input.replace(xe=np.array([2.0, 3.5]))
    tr = simulate(p, Scripted([[1.0, 0.0]] * 2), steps=2)
    assert tr.x[2, 0] == 2.0 and not tr.violated[2, 0]


def test_noise_replay_is_identical(paper_input, ctrl_input, ctrl_causal, paper_input_causal):
    p = paper_input.replace(xe=None)  # xe drawn from N(mu0, Sigma0) as part of the noise
    ctrl = ctrl_input  # the OCP does not involve the true xe, so the same controller serves
    noise = Noise.draw(p, 12, seed=7)
    a = simulate(p, ctrl, noise=noise, steps=12)
    b = simulate(p, ctrl, noise=noise, steps=12)
    c = simulate(p, ctrl, seed=7, steps=12)
    for key in ("x", "u", "mu", "Sigma", "xe", "y", "gamma", "status", "violated"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
        np.testing.assert_array_equal(getattr(a, key), getattr(c, key), err_msg=key)
    np.testing.assert_array_equal(a.xe[0], noise.xe0)
    other = simulate(p, ctrl, seed=8, steps=12)
    assert not np.allclose(other.xe[0], a.xe[0]) and not np.allclose(other.y, a.y)
    # a second controller sees exactly the same environment and measurement noise
    q = paper_input_causal.replace(xe=None)
    d = simulate(q, ctrl_causal, noise=noise, steps=12)
    np.testing.assert_array_equal(d.xe, a.xe)
    assert noise.zeta.shape == (12, 2) and noise.psi.shape == (12, 2)


def test_noise_draw_statistics(paper_input):
    """xe0 ~ N(mu0, Sigma0) when the spec omits xe; zeta ~ N(mu_zeta, Sigma_zeta) (19b)."""
    p = paper_input.replace(xe=None, mu_zeta=np.array([0.5, -0.5]),
                            Sigma_zeta=np.array([[1.0, 0.5], [0.5, 2.0]]))
    xe0 = np.array([Noise.draw(p, 1, seed=s).xe0 for s in range(4000)])
    assert np.allclose(xe0.mean(0), p.mu0, atol=0.12) and np.allclose(np.cov(xe0.T), p.Sigma0, atol=0.4)
    zeta = Noise.draw(p, 20000, seed=3).zeta
    assert np.allclose(zeta.mean(0), p.mu_zeta, atol=0.05)
    assert np.allclose(np.cov(zeta.T), p.Sigma_zeta, atol=0.06)
    assert np.array_equal(Noise.draw(paper_input, 3, seed=0).xe0, paper_input.xe)  # given xe is used


def test_causal_and_predicted_differ(runs):
    pred, caus = runs.get("input"), runs.get("causal")
    assert np.all(pred.status == st.OK) and np.all(caus.status == st.OK)
    assert np.max(np.abs(pred.u[:3] - caus.u[:3])) > 0.1
    # "causal" holds x_1 to the current covariance: it starts more cautiously
    assert caus.x[1, 0] < pred.x[1, 0] - 0.3
    # both reach the reference
    assert np.max(np.abs(caus.x[-10:] - caus.x[-1])) < 0.05


def test_simulate_overrides(paper_input, ctrl_input):
    tr = simulate(paper_input, ctrl_input)  # the built-in scenario: 40 steps
    assert isinstance(tr, Trajectory) and tr.u.shape[0] == paper_input.steps
    short = simulate(paper_input, ctrl_input, steps=3, x0=[1.0, 0.0], mu0=[3.0, 3.0], Sigma0=np.eye(2))
    np.testing.assert_array_equal(short.x[0], [1.0, 0.0])
    np.testing.assert_array_equal(short.mu[0], [3.0, 3.0])
    np.testing.assert_array_equal(short.Sigma[0], np.eye(2))
    seen = []
    simulate(paper_input, ctrl_input, steps=2, progress=lambda d, n: seen.append((d, n)))
    assert seen == [(1, 2), (2, 2)]
