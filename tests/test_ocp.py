"""The OCP (8) and the IPOPT reference controller: KKT conditions of the returned solution, a second
solver (CasADi sqpmethod), the cost (21)-(22) and predictions (8b)-(8d), (6a), (9) recomputed in
numpy, the tightening conventions, warm starts and fallbacks."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.stats import norm

from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController
from pacgen.controllers.result import SolveResult
from pacgen.model import unvech_np
from pacgen.ocp import OCP


def solve_raw(ctrl, x, mu, Sigma):
    """Solve (8) directly with the controller's IPOPT instance to get the multipliers."""
    prm = ctrl.params(x, mu, Sigma)
    ocp = ctrl.ocp
    sol = ctrl.solver(x0=ocp.forward_guess(prm), p=prm, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg)
    assert ctrl.solver.stats()["success"], ctrl.solver.stats()["return_status"]
    return prm, {k: np.asarray(v).ravel() for k, v in sol.items()}


def check_kkt(ctrl, x, mu, Sigma, tol=1e-6):
    """First-order optimality of min f s.t. lbg <= g <= ubg, lbw <= w <= ubw in CasADi's sign
    convention (L = f + lam_g^T g + lam_x^T w; positive multipliers on active upper bounds)."""
    ocp = ctrl.ocp
    prm, sol = solve_raw(ctrl, x, mu, Sigma)
    w, lam_g, lam_x = sol["x"], sol["lam_g"], sol["lam_x"]
    grad_f = ca.Function("gf", [ocp.w_sym, ocp.p_sym], [ca.gradient(ocp.f_sym, ocp.w_sym)])
    jac_g = ca.Function("jg", [ocp.w_sym, ocp.p_sym], [ca.jacobian(ocp.g_sym, ocp.w_sym)])
    g_fun = ca.Function("g", [ocp.w_sym, ocp.p_sym], [ocp.g_sym])
    gf = np.asarray(grad_f(w, prm)).ravel()
    J = np.asarray(ca.densify(jac_g(w, prm)))
    g = np.asarray(g_fun(w, prm)).ravel()
    scale = max(1.0, np.max(np.abs(gf)))
    # stationarity
    residual = gf + J.T @ lam_g + lam_x
    assert np.max(np.abs(residual)) < tol * scale, np.max(np.abs(residual))
    # primal feasibility
    assert np.all(g <= ocp.ubg + 1e-8) and np.all(g >= ocp.lbg - 1e-8)
    assert np.all(w <= ocp.ubw + 1e-8) and np.all(w >= ocp.lbw - 1e-8)
    # dual feasibility + complementarity, for constraints and bounds
    for value, lo, hi, lam in ((g, ocp.lbg, ocp.ubg, lam_g), (w, ocp.lbw, ocp.ubw, lam_x)):
        up, down = np.maximum(lam, 0.0), np.maximum(-lam, 0.0)
        assert np.all(up[~np.isfinite(hi)] < tol) and np.all(down[~np.isfinite(lo)] < tol)
        fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
        assert np.max(up[fin_hi] * (hi[fin_hi] - value[fin_hi]), initial=0) < tol
        assert np.max(down[fin_lo] * (value[fin_lo] - lo[fin_lo]), initial=0) < tol
    return prm, sol, g


def chance_rows(ocp):
    """Indices of the tightened chance constraints (9) in g: N * nc rows after dynamics and polytopes."""
    p = ocp.problem
    per_stage = p.nx + ocp.ns * (2 if ocp.separate_hat else 1) + p.Hu.shape[0] + p.Hx.shape[0]
    start = p.horizon * per_stage
    return np.arange(start, start + ocp.n_chance)


@pytest.fixture(scope="module")
def ctrl_sigma_y(paper_input):
    """Sigma^y != 0 in (6b): (8c) gets its own variables and the ICCs use Sigma-hat, not Sigma."""
    ctrl = ReferenceController(paper_input.replace(Sigma_y=0.05 * np.eye(2)))
    assert ctrl.ocp.separate_hat
    return ctrl


@pytest.mark.parametrize("which", ["input", "causal", "state", "sigma_y"])
def test_kkt_at_initial_state(which, ctrl_input, ctrl_causal, ctrl_state, ctrl_sigma_y):
    ctrl = {"input": ctrl_input, "causal": ctrl_causal, "state": ctrl_state, "sigma_y": ctrl_sigma_y}[which]
    p = ctrl.problem
    prm, sol, g = check_kkt(ctrl, p.x0, p.mu0, p.Sigma0)
    rows = chance_rows(ctrl.ocp)
    assert np.all(ctrl.ocp.ubg[rows] == np.tile(p.h_b, p.horizon))
    if which in ("causal", "state"):
        # the chance constraints shape these plans: some are active with a positive multiplier
        assert np.max(sol["lam_g"][rows]) > 1e-3
    else:
        # paper_input, "predicted": no ICC is active at k = 0 (x_1 may use the covariance after the
        # next measurement); the perception input sits at its upper bound u2 = 1 instead
        assert np.max(sol["lam_g"][rows]) < 1e-6
        assert sol["lam_x"][1] > 1e-3  # an active upper bound has a positive multiplier
        assert sol["x"][1] == pytest.approx(1.0, abs=1e-8)
    # the controller returns u_0 of this solution (10)
    ctrl.reset()
    res = ctrl.solve(p.x0, p.mu0, p.Sigma0)
    np.testing.assert_allclose(res.u, ctrl.ocp.unpack(sol["x"], prm)["u"][0], atol=1e-8)
    assert res.cost == pytest.approx(float(sol["f"][0]), rel=1e-9)


def test_kkt_mid_run(runs, ctrl_input):
    tr = runs.get("input")
    for k in (2, 5):
        check_kkt(ctrl_input, tr.x[k], tr.mu[k], tr.Sigma[k])


def test_second_solver_agrees(ctrl_input, paper_input):
    """CasADi's SQP method (qrqp QPs) on the same NLP reaches the IPOPT solution."""
    p = paper_input
    prm, sol = solve_raw(ctrl_input, p.x0, p.mu0, p.Sigma0)
    sqp = ca.nlpsol("sqp", "sqpmethod", ctrl_input.ocp.nlp,
                    {"qpsol": "qrqp", "print_time": False, "print_header": False, "print_iteration": False,
                     "print_status": False, "max_iter": 100, "tol_pr": 1e-10, "tol_du": 1e-10,
                     "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False}})
    ocp = ctrl_input.ocp
    other = sqp(x0=ocp.forward_guess(prm), p=prm, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg)
    assert sqp.stats()["success"]
    assert float(other["f"]) == pytest.approx(float(sol["f"][0]), rel=1e-8)
    u_sqp = ocp.unpack(np.asarray(other["x"]).ravel(), prm)["u"]
    np.testing.assert_allclose(u_sqp, ocp.unpack(sol["x"], prm)["u"], atol=1e-4)


# ----------------------------------------------------------------------------- plan contents

def numpy_plan_checks(ctrl, res: SolveResult, x0, mu0, Sigma0):
    """Recompute predictions (8b), (8d), (8c)/(6), (6a), gamma (9) and the cost (21)-(22) in numpy
    (Luenberger gain: Lambda = A^e + L C^e, R = L D Sigma_zeta D^T L^T of (20b))."""
    p, T = ctrl.problem, ctrl.terminal
    N = p.horizon
    assert res.plan_u.shape == (N, p.nu) and res.plan_x.shape == (N + 1, p.nx)
    assert res.plan_Sigma.shape == res.plan_Sigma_hat.shape == (N + 1, p.ne, p.ne)
    assert res.plan_gamma.shape == (N + 1, p.nc)
    np.testing.assert_allclose(res.plan_x[0], x0)          # (8i)
    np.testing.assert_allclose(res.plan_Sigma[0], Sigma0)
    np.testing.assert_allclose(res.plan_Sigma_hat[0], Sigma0)
    np.testing.assert_array_equal(res.u, res.plan_u[0])     # (10)
    assert np.all(res.plan_u >= p.u_min - 1e-9) and np.all(res.plan_u <= p.u_max + 1e-9)  # (8f)
    assert np.all(res.plan_x >= p.x_min - 1e-9) and np.all(res.plan_x <= p.x_max + 1e-9)
    Sr = ctrl.sigma_ref(mu0)
    mu = np.array(mu0, float)
    z = norm.ppf(1 - p.epsilon)
    cost = 0.0
    for j in range(N + 1):
        x, S, Sh = res.plan_x[j], res.plan_Sigma[j], res.plan_Sigma_hat[j]
        gam = p.h_e @ mu + z * np.sqrt(np.einsum("ij,jk,ik->i", p.h_e, Sh, p.h_e))   # (9) on M-hat_j
        np.testing.assert_allclose(res.plan_gamma[j], gam, atol=2e-6)
        if j == N:
            cost += (x - p.r_x) @ T.P_c @ (x - p.r_x) + T.W_c * np.sum((S - Sr) ** 2)   # (21b), (22)
            break
        u = res.plan_u[j]
        cost += (x - p.r_x) @ p.Q @ (x - p.r_x) + (u - p.r_u) @ p.R @ (u - p.r_u) \
            + p.S * np.sum((S - Sr) ** 2)                                               # (21a), (22)
        np.testing.assert_allclose(res.plan_x[j + 1], p.A @ x + p.B @ u, atol=1e-8)     # (8b)
        C, D = ctrl.model.sensing_np(x, u, mu)   # (19b) at the estimate (checked in test_model)
        Lam = p.Ae + p.L @ C
        Q = p.Be @ p.Sigma_psi @ p.Be.T
        R = p.L @ D @ p.Sigma_zeta @ D.T @ p.L.T
        R_hat = p.L @ (D @ p.Sigma_zeta @ D.T + p.Sigma_y) @ p.L.T
        np.testing.assert_allclose(res.plan_Sigma[j + 1], Lam @ S @ Lam.T + Q + R, atol=1e-8)        # (8d)
        np.testing.assert_allclose(res.plan_Sigma_hat[j + 1], Lam @ Sh @ Lam.T + Q + R_hat, atol=1e-8)  # (8c)
        mu = p.Ae @ mu + p.Be @ p.mu_psi                                                # (6a)
    assert res.cost == pytest.approx(cost, rel=1e-7)


@pytest.mark.parametrize("which", ["input", "state"])
def test_cost_function_matches_numpy(which, ctrl_input, ctrl_state):
    """V_N of (7) with (21)-(22) at an arbitrary decision vector (not only at the optimum)."""
    ctrl = ctrl_input if which == "input" else ctrl_state
    p, ocp, T = ctrl.problem, ctrl.ocp, ctrl.terminal
    rng = np.random.default_rng(11)
    x0, mu0 = rng.standard_normal(2), np.array([3.0, 3.5])
    prm = ctrl.params(x0, mu0, p.Sigma0)
    w = rng.standard_normal(ocp.nw)
    tr = ocp.unpack(w, prm)
    Sr = ctrl.sigma_ref(mu0)
    S = [unvech_np(s, 2) for s in tr["s"]]
    dx = tr["x"] - p.r_x
    du = tr["u"] - p.r_u
    N = p.horizon
    expected = sum(dx[j] @ p.Q @ dx[j] + du[j] @ p.R @ du[j] + p.S * np.sum((S[j] - Sr) ** 2) for j in range(N)) \
        + dx[N] @ T.P_c @ dx[N] + T.W_c * np.sum((S[N] - Sr) ** 2)
    assert float(ocp.cost_function(w, prm)) == pytest.approx(expected, rel=1e-12)


def test_plan_matches_numpy_predictions(ctrl_input, paper_input):
    p = paper_input
    ctrl_input.reset()
    res = ctrl_input.solve(p.x0, p.mu0, p.Sigma0)
    assert res.status == st.OK and res.iterations > 0 and res.solve_time_s > 0
    assert res.solver_status == "Solve_Succeeded"
    numpy_plan_checks(ctrl_input, res, p.x0, p.mu0, p.Sigma0)


@pytest.fixture(scope="module")
def ctrl_rich(rich):
    """A^e != I, B^e mu_psi != 0, state-dependent C^e, full L: the predicted mean (6a) moves."""
    return ReferenceController(rich)


def test_plan_and_kkt_rich_problem(ctrl_rich):
    p = ctrl_rich.problem
    check_kkt(ctrl_rich, p.x0, p.mu0, p.Sigma0)
    ctrl_rich.reset()
    res = ctrl_rich.solve(p.x0, p.mu0, p.Sigma0)
    assert res.status == st.OK
    numpy_plan_checks(ctrl_rich, res, p.x0, p.mu0, p.Sigma0)


def test_plan_with_measurement_prediction_covariance(ctrl_sigma_y):
    """Sigma^y != 0: R-hat of (6b) in (8c), and the ICCs use Sigma-hat, not Sigma."""
    ctrl = ctrl_sigma_y
    p = ctrl.problem
    ctrl.reset()
    res = ctrl.solve(p.x0, p.mu0, p.Sigma0)
    assert res.status == st.OK
    numpy_plan_checks(ctrl, res, p.x0, p.mu0, p.Sigma0)
    assert np.all(np.diag(res.plan_Sigma_hat[-1]) > np.diag(res.plan_Sigma[-1]) + 1e-4)


@pytest.mark.parametrize("name", ["paper_input", "paper_state"])
@pytest.mark.parametrize("mode", ["predicted", "causal"])
def test_tightening_convention_in_plan(name, mode, request, ctrl_input, ctrl_causal, ctrl_state):
    """(8g)/(9) on x_1..x_N: "predicted" pairs x_j with M-hat_j, "causal" with M-hat_{j-1}."""
    ctrl = {("paper_input", "predicted"): ctrl_input, ("paper_input", "causal"): ctrl_causal,
            ("paper_state", "predicted"): ctrl_state}.get((name, mode))
    if ctrl is None:
        p = request.getfixturevalue(name)
        ctrl = ReferenceController(p.replace(options={**p.options, "tightening": mode}))
    p = ctrl.problem
    assert p.options["tightening"] == mode
    ctrl.reset()
    res = ctrl.solve(p.x0, p.mu0, p.Sigma0)
    assert res.status == st.OK
    lhs = res.plan_x[1:] @ p.h_s.T
    gam = res.plan_gamma[1:] if mode == "predicted" else res.plan_gamma[:-1]
    slack = p.h_b - (lhs + gam)
    assert np.all(slack >= -1e-7)
    if (name, mode) != ("paper_input", "predicted"):
        assert np.min(slack) < 1e-6  # active: the constraint really is this one
    if mode == "causal":  # x_1 is held to the current covariance Sigma_0: x1_1 <= -gamma_1(M_0)
        assert res.plan_x[1, 0] <= -res.plan_gamma[0, 0] + 1e-7
    if name == "paper_input":
        # "predicted" lets x_1 use the smaller covariance after the next measurement
        assert (res.plan_x[1, 0] > 0.4) == (mode == "predicted")


def test_initial_state_is_not_constrained(ctrl_input, paper_input):
    """x_0 is measured, not decided: an x_0 that violates the tightened ICC still gives a plan."""
    p = paper_input
    x0 = np.array([3.5, 0.0])
    assert x0[0] + ctrl_input.model.gamma_np(p.mu0, p.Sigma0)[0] > 0  # violates h_s x_0 + gamma(M_0) <= h_b
    ctrl_input.reset()
    res = ctrl_input.solve(x0, p.mu0, p.Sigma0)
    assert res.status == st.OK
    assert np.all(res.plan_x[1:] @ p.h_s.T + res.plan_gamma[1:] <= p.h_b + 1e-7)


# ----------------------------------------------------------------------------- guesses, warm start, fallback

def test_guesses_are_dynamically_feasible(ctrl_input, paper_input):
    p, ocp = paper_input, ctrl_input.ocp
    prm = ctrl_input.params(p.x0, p.mu0, p.Sigma0)
    g_fun = ca.Function("g", [ocp.w_sym, ocp.p_sym], [ocp.g_sym])
    eq = ocp.lbg == ocp.ubg
    guess = ocp.forward_guess(prm)
    assert np.max(np.abs(np.asarray(g_fun(guess, prm)).ravel()[eq])) < 1e-12
    _, sol = solve_raw(ctrl_input, p.x0, p.mu0, p.Sigma0)
    x1 = ocp.unpack(sol["x"], prm)["x"][1]
    prm1 = ctrl_input.params(x1, p.mu0, p.Sigma0 * 0.5)
    shifted = ocp.shifted_guess(sol["x"], prm, prm1)
    assert np.max(np.abs(np.asarray(g_fun(shifted, prm1)).ravel()[eq])) < 1e-12
    # the shifted inputs are the previous plan's u_1..u_{N-1}
    np.testing.assert_allclose(ocp.unpack(shifted, prm1)["u"][:-1], ocp.unpack(sol["x"], prm)["u"][1:])
    # pack/unpack round trip
    tr = ocp.unpack(sol["x"], prm)
    np.testing.assert_array_equal(ocp.pack(tr["u"], tr["x"], tr["s"], tr["s_hat"]), sol["x"])


def test_warm_start_uses_previous_plan(ctrl_input, paper_input):
    p = paper_input
    ctrl_input.reset()
    first = ctrl_input.solve(p.x0, p.mu0, p.Sigma0)
    assert ctrl_input.w_prev is not None
    # the next solve starts from the shifted plan and reaches the same answer as a cold start
    x1, S1 = first.plan_x[1], first.plan_Sigma[1]
    warm_res = ctrl_input.solve(x1, p.mu0, S1)
    ctrl_input.reset()
    cold_res = ctrl_input.solve(x1, p.mu0, S1)
    assert warm_res.status == cold_res.status == st.OK
    np.testing.assert_allclose(warm_res.u, cold_res.u, atol=1e-6)
    ctrl_input.reset()
    assert ctrl_input.w_prev is None


@pytest.mark.parametrize("bad,code", [
    (dict(x=[np.nan, 0.0]), st.NONFINITE_INPUT),
    (dict(Sigma=[[4.0, 1.0], [0.0, 4.0]]), st.SIGMA_NOT_SYMMETRIC),
    (dict(Sigma=[[1.0, 3.0], [3.0, 1.0]]), st.SIGMA_INDEFINITE),
])
def test_fallback_on_bad_inputs(bad, code, ctrl_input, paper_input):
    p = paper_input
    args = {"x": p.x0, "mu": p.mu0, "Sigma": p.Sigma0, **bad}
    ctrl_input.reset()
    res = ctrl_input.solve(**args)  # no previous plan: the terminal controller, clipped
    assert res.status == code + st.TERMINAL_OFFSET
    assert np.all(res.u >= p.u_min) and np.all(res.u <= p.u_max) and np.all(np.isfinite(res.u))
    assert "terminal controller" in st.message(res.status)
    ctrl_input.reset()
    good = ctrl_input.solve(p.x0, p.mu0, p.Sigma0)
    res = ctrl_input.solve(**args)  # with a previous plan: its shifted input u_1
    assert res.status == code and "shifted" in st.message(res.status)
    np.testing.assert_allclose(res.u, good.plan_u[1])
    ctrl_input.reset()


def test_infeasible_state_falls_back(ctrl_input, paper_input):
    p = paper_input
    ctrl_input.reset()
    res = ctrl_input.solve(np.array([9.9, 5.0]), p.mu0, p.Sigma0)  # x1 > 10 is unavoidable at j=1
    assert res.status == st.SOLVER_FAILED + st.TERMINAL_OFFSET
    assert np.isnan(res.cost) and res.plan_x is None
    assert np.all(res.u >= p.u_min) and np.all(res.u <= p.u_max)
    ctrl_input.reset()


def test_status_messages():
    assert st.message(st.OK) == "success"
    assert st.fallback_code(st.SOLVER_FAILED, shifted=False) == -15
    assert st.check_inputs([0, 0], [0, 0], np.eye(2)) == st.OK
    assert st.check_inputs([0, np.inf], [0, 0], np.eye(2)) == st.NONFINITE_INPUT
    assert st.message(-99) == "unknown status"


def test_ocp_sizes(paper_input, ctrl_input):
    ocp = ctrl_input.ocp
    p = paper_input
    assert isinstance(ocp, OCP)
    assert ocp.ns == 3 and not ocp.separate_hat
    assert ocp.nw == p.horizon * (p.nu + p.nx + 3)
    assert ocp.n_chance == p.horizon * p.nc
