"""The OCP (8) with its covariance steps as call nodes (``stage_calls``, what the nlp code generator
uses) is the same NLP as the inlined one the reference solves: the same constraints, Jacobian and
Lagrangian Hessian at random points, on the built-ins and on draws of the random family, Kalman
gains included; and it is what keeps the generated C of a long Kalman horizon small."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pacgen import design, family
from pacgen.backends.whole import sqpmethod
from pacgen.ocp import OCP

# family draws with a design: Luenberger and Kalman gains (seed 4: Kalman, ne = 3, N = 23)
DRAWS = [("small", 0), ("small", 3), ("full", 1), ("full", 4)]


def _derivatives(ocp: OCP) -> ca.Function:
    lam = ca.SX.sym("lam", ocp.g_sym.shape[0])
    lag = ocp.f_sym + ca.dot(lam, ocp.g_sym)
    return ca.Function("d", [ocp.w_sym, ocp.p_sym, lam],
                       [ocp.g_sym, ca.jacobian(ocp.g_sym, ocp.w_sym), ca.hessian(lag, ocp.w_sym)[0]])


def _random_point(ocp: OCP, rng):
    """A rollout of perturbed inputs from the spec's x0 and estimate, with perturbed states on
    top: the covariances stay positive definite (every function is finite) but the dynamics rows
    are not zero and no structure of the terminal controller's rollout is left."""
    p = ocp.problem
    w0, prm = ocp.nominal_point()
    us = ocp.unpack(w0, prm)["u"] + 0.3 * rng.standard_normal((p.horizon, p.nu))
    W = ocp.rollout(us, prm).reshape(p.horizon, ocp.stage)
    W[:, p.nu:p.nu + p.nx] += 0.1 * rng.standard_normal((p.horizon, p.nx))
    return W.ravel(), prm, rng.standard_normal(ocp.g_sym.shape[0])


def _problems():
    out = [pytest.param(name, id=name) for name in ("paper_input", "paper_state", "paper_kalman")]
    out += [pytest.param((scale, seed), id=family.spec_name(seed, scale)) for scale, seed in DRAWS]
    return out


@pytest.fixture(params=_problems())
def pair(request):
    from pacgen import load_problem
    which = request.param
    problem = load_problem(which) if isinstance(which, str) else family.load(which[1], which[0])
    terminal = design.terminal(problem)
    return OCP(problem, terminal), OCP(problem, terminal, stage_calls=True)


def test_same_nlp_values_and_derivatives(pair):
    inline, calls = pair
    assert calls.nw == inline.nw and calls.g_sym.shape == inline.g_sym.shape
    np.testing.assert_array_equal(calls.lbg, inline.lbg)
    np.testing.assert_array_equal(calls.ubw, inline.ubw)
    f_in, f_ca = _derivatives(inline), _derivatives(calls)
    rng = np.random.default_rng(7)
    for _ in range(3):
        point = _random_point(inline, rng)
        for a, b in zip(f_in(*point), f_ca(*point)):
            a, b = np.array(ca.densify(a)), np.array(ca.densify(b))
            assert np.all(np.isfinite(a))
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * max(1.0, np.max(np.abs(a))))


def test_calls_rollout_matches_inline(pair):
    inline, calls = pair
    rng = np.random.default_rng(3)
    w, prm, _ = _random_point(inline, rng)
    us = inline.unpack(w, prm)["u"]
    np.testing.assert_allclose(calls.rollout(us, prm), inline.rollout(us, prm), rtol=1e-12, atol=1e-12)


def test_calls_shrink_generated_hessian_of_a_long_kalman_horizon():
    """One copy of the Kalman step's second derivatives instead of N: the Lagrangian Hessian's C of
    draw 4 (Kalman, ne = 3, N = 23) must be less than a third of the inlined one's."""
    problem = family.load(4)
    assert problem.gain == "kalman" and problem.ne == 3 and problem.horizon >= 20
    terminal = design.terminal(problem)
    sizes = []
    for stage_calls in (False, True):
        hess = sqpmethod.lagrangian_hessian(OCP(problem, terminal, stage_calls=stage_calls), "blockwise-gn")
        cg = ca.CodeGenerator("h.c")
        cg.add(hess)
        sizes.append(len(cg.dump()))
    assert sizes[1] < sizes[0] / 3, sizes


@pytest.mark.parametrize("tangent", ["point", "boundary"])
def test_rti_qp_data_same_with_calls(pair, tangent):
    """The rti QP of the OCP with calls: the same constraint matrix, bounds and linear term at a
    random point as with the inlined OCP (the constant entries of a call are evaluated at the
    nominal point, not by evalf; a call may keep an entry varying that the inlined graph folds)."""
    from pacgen.backends.whole import osqp_rti
    inline, calls = pair
    qi, qc = (osqp_rti.RtiQP(ocp, "t", 0.3, 1e3, tangent=tangent) for ocp in (inline, calls))
    assert set(qi.var_idx) <= set(qc.var_idx)
    rng = np.random.default_rng(11)
    w, prm, _ = _random_point(inline, rng)
    zb = np.concatenate([w, np.zeros(qi.nsl)])
    a, b = qi.A_matrix(zb, prm).toarray(), qc.A_matrix(zb, prm).toarray()
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * np.max(np.abs(a)))
    for a, b in list(zip(qi.qpdata(zb, prm), qc.qpdata(zb, prm)))[1:]:
        a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * max(1.0, np.max(np.abs(a), initial=0.0)))
