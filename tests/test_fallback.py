"""The projection of fallback inputs onto the first-stage constraints (pacgen/fallback.py).

Hildreth's projection against OSQP and the KKT conditions (independent), the first-stage
rows against the tightening (9) written out by hand and against finite differences of the OCP's
own constraints, and the reference controller's fallback: projected only after a failed solve.
"""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.optimize import nnls

from pacgen.controllers import fallback
from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController
from pacgen.design import terminal
from pacgen.model import Model, unvech_np, vech_np
from pacgen.ocp import OCP
from pacgen.problem import spec


def _random_polytope(rng, n, m):
    """m rows G u <= h around an interior point, and a start point mostly outside."""
    G = rng.normal(size=(m, n))
    inner = rng.normal(size=n)
    h = G @ inner + rng.uniform(0.1, 1.0, size=m)
    u0 = inner + 3.0 * rng.normal(size=n)
    return G, h, u0


def _osqp_projection(u0, G, h):
    solver = osqp.OSQP()
    solver.setup(sp.eye(len(u0), format="csc"), -np.asarray(u0, float), sp.csc_matrix(G), np.full(len(h), -np.inf),
                 np.asarray(h, float), eps_abs=1e-12, eps_rel=1e-12, polishing=True, max_iter=100000, verbose=False)
    res = solver.solve(raise_error=True)
    assert res.info.status == "solved", res.info.status
    return res.x


@pytest.mark.parametrize("seed", range(12))
def test_project_matches_osqp_and_kkt(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 9))
    G, h, u0 = _random_polytope(rng, n, m)
    u = fallback.project(u0, G, h, sweeps=5000)
    # independent: OSQP (polished) on min 1/2 ||u - u0||^2 s.t. G u <= h
    ref = _osqp_projection(u0, G, h)
    np.testing.assert_allclose(u, ref, atol=1e-7)
    # KKT: feasible, u0 - u = G_A^T lam with lam >= 0 on the active rows
    assert np.max(G @ u - h) <= 1e-9
    active = G @ u - h > -1e-7
    if active.any():
        lam, resid = nnls(G[active].T, u0 - u)
        assert resid <= 1e-7
    else:
        np.testing.assert_allclose(u, u0, atol=1e-12)


def test_project_keeps_feasible_points_and_skips_unusable_rows():
    G = np.array([[1.0, 0.0], [np.nan, 1.0], [0.0, 0.0], [0.0, 1.0]])
    h = np.array([1.0, -5.0, -1.0, np.inf])
    u0 = np.array([0.5, 2.0])
    np.testing.assert_array_equal(fallback.project(u0, G, h), u0)   # row 0 holds, rows 1-3 skipped
    np.testing.assert_allclose(fallback.project(np.array([4.0, 2.0]), G, h), [1.0, 2.0], atol=1e-15)


def test_project_is_finite_on_contradictory_rows():
    G = np.array([[1.0], [-1.0]])
    h = np.array([-1.0, -1.0])   # u <= -1 and u >= 1
    u = fallback.project(np.array([0.0]), G, h)
    assert np.all(np.isfinite(u)) and abs(u[0]) <= 1.0 + 1e-12


@pytest.fixture(scope="module", params=["causal", "predicted"])
def setup(request, paper_input):
    p = paper_input.replace(options={**paper_input.options, "tightening": request.param})
    ocp = OCP(p, terminal(p))
    m = Model(p)
    x, mu, S = p.x0 + np.array([0.3, -0.2]), p.mu0 - 1.0, 0.5 * p.Sigma0
    prm = ocp.pack_params(x, mu, S, p.r_x, p.r_u, m.sigma_ref(p.r_x, p.r_u, p.mu0))
    return p, ocp, m, fallback.first_stage_function(ocp), x, mu, S, prm


def test_first_stage_rows_are_the_tightening_and_bounds(setup):
    """The chance rows (9) on x_1 = A x + B u and the boxes of (12), written out by hand."""
    p, ocp, m, f, x, mu, S, prm = setup
    u0 = np.array([0.4, 0.3])
    G, h = (np.asarray(a) for a in f(u0, prm))
    h = h.ravel()
    if p.options["tightening"] == "causal":   # gamma of the current estimate: exactly linear in u
        gam = m.gamma_np(mu, S)
    else:                                      # gamma of Sigma-hat_1 ((8c), or (8d) without Sigma^y) at u0
        step = m.predictor_step if ocp.separate_hat else m.covariance_step
        s1 = np.asarray(step(x, u0, mu, vech_np(S))).ravel()
        gam = m.gamma_np(np.asarray(m.mean_prediction(mu)).ravel(), unvech_np(s1, p.ne))
    x1_at = p.A @ x + p.B @ u0
    np.testing.assert_allclose(G[:p.nc] @ u0 - h[:p.nc], p.h_s @ x1_at + gam - p.h_b, atol=1e-12)
    # the upper bounds of u and x_1, then the lower ones (all finite in paper_input)
    want_G = np.vstack([p.h_s @ p.B, np.eye(p.nu), p.B, -np.eye(p.nu), -p.B])
    want_h = np.r_[p.u_max, p.x_max - p.A @ x, -p.u_min, -p.x_min + p.A @ x]
    np.testing.assert_allclose(G[p.nc:], want_G[p.nc:], atol=1e-14)
    np.testing.assert_allclose(h[p.nc:], want_h, atol=1e-12)
    if p.options["tightening"] == "causal":
        np.testing.assert_allclose(G[:p.nc], p.h_s @ p.B, atol=1e-14)


@pytest.mark.parametrize("name, tightening", [("paper_input", "causal"), ("paper_input", "predicted"),
                                              ("paper_state", "predicted"), ("paper_kalman", "predicted")])
def test_first_stage_rows_linearize_the_ocp_constraints(name, tightening):
    """G is the u-Jacobian of the OCP's own first-stage rows along the rollout (finite differences),
    h makes the linearization exact at u_f; for every sensing model of the built-in examples."""
    p = spec.load(name)
    p = p.replace(options={**p.options, "tightening": tightening})
    ocp = OCP(p, terminal(p))
    m = Model(p)
    x, mu, S = p.x0 + 0.3, p.mu0 - 1.0, 0.5 * p.Sigma0
    prm = ocp.pack_params(x, mu, S, p.r_x, p.r_u, m.sigma_ref(p.r_x, p.r_u, p.mu0))
    f = fallback.first_stage_function(ocp)
    u0 = np.clip(np.full(p.nu, 0.3), p.u_min, p.u_max)
    G, h = (np.asarray(a) for a in f(u0, prm))
    h = h.ravel()

    def rows(u):
        w = ocp.rollout(np.r_[u, np.zeros((p.horizon - 1) * p.nu)], prm)
        return np.asarray(ocp.g_function(w, prm)).ravel()[ocp.first_stage_rows]

    d = 1e-6
    fd = np.column_stack([(rows(u0 + d * e) - rows(u0 - d * e)) / (2 * d) for e in np.eye(p.nu)])
    n_rows = len(ocp.first_stage_rows)
    finite_ub = np.isfinite(ocp.ubg[ocp.first_stage_rows])
    k = int(finite_ub.sum())                      # the upper rows of g come first in (G, h)
    np.testing.assert_allclose(G[:k], fd[finite_ub], atol=1e-6)
    np.testing.assert_allclose(G[:k] @ u0 - h[:k], rows(u0)[finite_ub] - ocp.ubg[ocp.first_stage_rows][finite_ub],
                               atol=1e-12)
    assert n_rows >= p.nc
    if name == "paper_input" and tightening == "predicted":   # the perception input u2 enters via Sigma-hat_1
        assert np.max(np.abs(G[:p.nc, 1])) > 1e-3
    if name == "paper_state":   # Sigma-hat_1 comes from the sensing at x_0, which u_0 does not move
        np.testing.assert_allclose(G[:p.nc], p.h_s @ p.B, atol=1e-12)


def test_reference_fallback_is_projected_after_a_failed_solve(setup):
    """After a failed solve the fallback input is the nearest input that keeps x_1 admissible for
    the current estimate; after an input error (estimate unusable) it is not projected."""
    p, ocp, m, f, x, mu, S, prm = setup
    ctrl = ReferenceController(p)
    res = ctrl.solve(p.x0, p.mu0, p.Sigma0)
    assert res.status >= 0
    # the estimate moves: the environment is much closer than planned for
    x1 = p.A @ p.x0 + p.B @ res.u
    prm = ctrl.params(x1, p.mu0 - 1.5, p.Sigma0)
    plan_u = ctrl.ocp.shifted_input(ctrl.w_prev, ctrl.prm_prev, 1)
    fb = ctrl._fallback(x1, st.SOLVER_FAILED, 0.0, 0, prm)
    assert fb.status == st.SOLVER_FAILED
    G, h = (np.asarray(a) for a in ctrl.stage1(plan_u, prm))
    h = h.ravel()
    assert np.max(G @ plan_u - h) > 0.1            # the shifted plan would violate the first stage
    assert np.max(G @ fb.u - h) <= 1e-9            # the applied input does not
    np.testing.assert_allclose(fb.u, _osqp_projection(plan_u, G, h), atol=1e-7)
    assert "projected" in st.message(fb.status)
    assert ctrl.w_prev is None                      # the stale plan is dropped: the next fallback is (13)
    fb2 = ctrl._fallback(x1, st.SOLVER_FAILED, 0.0, 0, prm)
    assert fb2.status == st.SOLVER_FAILED + st.TERMINAL_OFFSET
    # an input error: the shifted plan as it is
    ctrl2 = ReferenceController(p)
    ctrl2.solve(p.x0, p.mu0, p.Sigma0)
    bad = ctrl2._fallback(x1, st.NONFINITE_INPUT, 0.0, 0)
    np.testing.assert_allclose(bad.u, plan_u, atol=0)
    assert "projected" not in st.message(bad.status)


@pytest.mark.parametrize("offset", [-5.0, -8.0])
def test_a_fallback_with_no_admissible_input_sits_at_the_input_bounds(setup, offset):
    """docs/robustness.md: where no input keeps x_1 admissible (the estimate moved onto the
    state), the projected fallback input leaves a plan input near 0.1 for a bound of the box
    (every input that acts on a violated row), and that input does the most against the violation: its largest row violation is the
    smallest over a grid of the whole box (an independent search)."""
    p, ocp, m, f, x, mu, S, prm = setup
    prm = ocp.pack_params(p.x0, p.mu0 + offset, p.Sigma0, p.r_x, p.r_u, m.sigma_ref(p.r_x, p.r_u, p.mu0))
    planned = np.array([0.1, 0.5])
    G, h = (np.asarray(a) for a in f(planned, prm))
    h = h.ravel()
    grid = np.stack(np.meshgrid(*(np.linspace(lo, hi, 41) for lo, hi in zip(p.u_min, p.u_max))), -1).reshape(-1, p.nu)
    least = np.min(np.max(grid @ G.T - h, axis=1))
    assert least > 0                                  # no input of the box keeps x_1 admissible
    u = fallback.project_input(f, planned, prm, p.u_min, p.u_max)
    acting = np.any(np.abs(G[G @ u - h > 0]) > 1e-9, axis=0)     # the inputs that move a violated row
    assert acting.any() and np.all(np.minimum(np.abs(u - p.u_min), np.abs(u - p.u_max))[acting] < 1e-12), u
    assert np.max(G @ u - h) <= least + 1e-9


def test_rti_fallbacks_in_closed_loop_keep_the_first_step_admissible(tmp_path):
    """Every failed solve of the OSQP rti controller in 40 Monte Carlo runs (causal tightening, where the
    first-stage rows are exactly linear in u): wherever some input keeps x_1 admissible (an LP
    says so), the applied input does, i.e. h_s x_{k+1} + gamma(M_k) <= h_b and (12) hold. (The nlp
    backend did not fail in these runs; its fallback inputs equal the reference's in
    tests/test_c_api.py.)"""
    from scipy.optimize import linprog

    from pacgen import backends
    from pacgen.analysis import montecarlo as mc
    from pacgen.controllers.cffi_loader import load_controller

    p = spec.load("paper_input")
    p = p.replace(options={**p.options, "tightening": "causal"})
    ctrl = load_controller(backends.build(p, "rti", tmp_path, options={"qp": "osqp"}).directory)
    loop = mc.CLoop(p, ctrl)
    ref = ReferenceController(p)
    checked = infeasible = 0
    for i in range(40):
        data = loop.run(mc.draw_noise(p, 40, 0, i), 40)
        for k in np.flatnonzero(np.isin(data.status, [st.SOLVER_FAILED, st.SOLVER_FAILED + st.TERMINAL_OFFSET])):
            prm = ref.params(data.x[k], data.mu[k], data.Sigma[k])
            u = data.u[k]
            G, h = (np.asarray(a) for a in ref.stage1(u, prm))
            h = h.ravel()
            lp = linprog(np.zeros(p.nu), A_ub=G, b_ub=h, bounds=[(None, None)] * p.nu, method="highs")
            if lp.status != 0:
                infeasible += 1
                continue
            checked += 1
            assert np.max(G @ u - h) <= 1e-7, (i, k, u, G @ u - h)
            x1 = p.A @ data.x[k] + p.B @ u                      # (8g) written out: causal gamma(M_k)
            gam = Model(p).gamma_np(data.mu[k], data.Sigma[k])
            assert np.all(p.h_s @ x1 + gam <= p.h_b + 1e-7)
    assert checked >= 5, (checked, infeasible)


def test_nlp_last_attempt_starts_from_the_projected_input(tmp_path):
    """paper_state, noise seed 1, step 1: IPOPT needs the (8h) relaxation; CasADi's SQP stalls
    from the shifted plan and from the terminal controller's rollout, strict and relaxed, and
    reaches IPOPT's solution only from the projected fallback input (its last attempt). That takes
    about 5,000 KKT factorizations (about 0.5 s): with the default solve budget it reaches IPOPT's
    solution; with a budget of 200 the step falls back within it."""
    from pacgen import backends
    from pacgen.analysis.simulate import Noise, simulate
    from pacgen.backends.nlp import BUDGETS
    from pacgen.controllers.cffi_loader import load_controller

    p = spec.load("paper_state")
    ref = simulate(p, ReferenceController(p), noise=Noise.draw(p, p.steps, p.seed + 1), steps=2)
    assert list(ref.status) == [st.OK, st.TERMINAL_RELAXED]
    c = load_controller(backends.build(p, "nlp", tmp_path, options={"solver": "sqpmethod"}).directory)
    assert c.set_budget(200) == st.OK
    assert c.solve(ref.x[0], ref.mu[0], ref.Sigma[0]).status == st.OK
    r = c.solve(ref.x[1], ref.mu[1], ref.Sigma[1])
    assert r.status == st.SOLVER_FAILED and r.budget_used <= 200, r
    assert np.all(r.u >= p.u_min) and np.all(r.u <= p.u_max)
    assert c.set_budget(BUDGETS["sqpmethod"]) == st.OK
    c.reset()
    assert c.solve(ref.x[0], ref.mu[0], ref.Sigma[0]).status == st.OK
    r = c.solve(ref.x[1], ref.mu[1], ref.Sigma[1])
    assert r.status == st.TERMINAL_RELAXED and r.budget_used <= BUDGETS["sqpmethod"]
    np.testing.assert_allclose(r.u, ref.u[1], atol=1e-5)


def test_stage_sqp_reaches_the_relaxed_solution_within_its_default_budget(tmp_path):
    """The same step with the default stage SQP: within its default budget it reaches IPOPT's
    (8h)-relaxed solution; with a budget of one QP iteration it falls back inside U."""
    from pacgen import backends
    from pacgen.analysis.simulate import Noise, simulate
    from pacgen.backends.nlp import BUDGETS
    from pacgen.controllers.cffi_loader import load_controller

    p = spec.load("paper_state")
    ref = simulate(p, ReferenceController(p), noise=Noise.draw(p, p.steps, p.seed + 1), steps=2)
    c = load_controller(backends.build(p, "nlp", tmp_path).directory)
    assert c.variant == "stage"
    assert c.solve(ref.x[0], ref.mu[0], ref.Sigma[0]).status == st.OK
    r = c.solve(ref.x[1], ref.mu[1], ref.Sigma[1])
    assert r.status == st.TERMINAL_RELAXED and r.budget_used <= BUDGETS["stage"], r
    np.testing.assert_allclose(r.u, ref.u[1], atol=1e-5)
    c.reset()
    assert c.set_budget(1) == st.OK
    assert c.solve(ref.x[0], ref.mu[0], ref.Sigma[0]).status in (st.ITERATION_LIMIT, st.SOLVER_FAILED,
                                                                 st.SOLVER_FAILED + st.TERMINAL_OFFSET)
    r = c.solve(ref.x[1], ref.mu[1], ref.Sigma[1])
    assert r.status < 0 or r.status == st.ITERATION_LIMIT
    assert r.budget_used <= 1 and np.all(r.u >= p.u_min) and np.all(r.u <= p.u_max)
