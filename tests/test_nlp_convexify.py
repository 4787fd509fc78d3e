"""The nlp backend's Hessian convexification ("blockwise", pacgen.backends.whole.sqpmethod.lagrangian_hessian).

tests/specs/lane_keeping.toml is the regression spec: with CasADi's eigen-clip the eigenvalue
iteration ran out on its per-stage Hessian blocks (near-repeated eigenvalues from the two
symmetric boundaries with equal variances) and the C controller fell back at the first steps
where IPOPT solved every step (docs/nlp.md; the failure itself is in tests/test_detail.py).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import pacgen
from pacgen import backends
from pacgen.analysis.simulate import simulate
from pacgen.analysis.validate import reference_runs
from pacgen.backends import nlp as codegen
from pacgen.backends.whole import sqpmethod
from pacgen.controllers import status as st
from pacgen.design import terminal
from pacgen.errors import SpecError
from pacgen.ocp import OCP
from pacgen.problem import spec
from pacgen.stages import CONVEXIFY_MARGIN

LANE_KEEPING = Path(__file__).resolve().parent / "specs" / "lane_keeping.toml"


@pytest.fixture(scope="module")
def lane_keeping():
    return spec.load(str(LANE_KEEPING))


def test_lane_keeping_never_falls_back_where_ipopt_solved(lane_keeping, tmp_path):
    """IPOPT (the tight settings of pacgen validate) solves all 40 steps; the nlp controller, fed
    the same states (replay) and in its own closed loop from the same noise, never falls back
    where IPOPT solved, and agrees with it to the validate tolerance."""
    p = lane_keeping
    assert codegen.SQP_OPTIONS["convexify"] == "blockwise-gn"
    (noise, ref), = reference_runs(p, p.steps, 1)
    assert np.all(ref.status >= 0)
    ctrl = pacgen.load_controller(backends.build(p, "nlp", tmp_path).directory)
    ctrl.reset()
    replay = [ctrl.solve(ref.x[k], ref.mu[k], ref.Sigma[k]) for k in range(p.steps)]
    assert [r.status for r in replay] == [st.OK] * p.steps, [(r.status, r.detail_message) for r in replay]
    assert max(float(np.max(np.abs(r.u - ref.u[k]))) for k, r in enumerate(replay)) <= 1e-5
    own = simulate(p, ctrl, steps=p.steps, noise=noise)
    assert np.all(own.status[ref.status >= 0] >= 0), own.status
    assert np.max(np.abs(own.x - ref.x)) <= 1e-5


def _hessians(problem, seed=0):
    ocp = OCP(problem, terminal(problem))
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ocp.g_sym.shape[0])
    H = ca.hessian(lam_f * ocp.f_sym + ca.dot(lam_g, ocp.g_sym), ocp.w_sym)[0]
    exact = ca.Function("exact", [ocp.w_sym, ocp.p_sym, lam_f, lam_g], [H])
    return ocp, exact, sqpmethod.lagrangian_hessian(ocp, "blockwise")


@pytest.mark.parametrize("name", ["lane_keeping", "paper_state"])
def test_blockwise_hessian_is_positive_definite_and_exact_where_it_can_be(name, lane_keeping):
    """With any multipliers the blockwise Hessian has every eigenvalue >= the margin (up to
    rounding); at multipliers that leave the exact Hessian positive definite it is the exact one."""
    p = lane_keeping if name == "lane_keeping" else spec.load(name)
    ocp, exact, blockwise = _hessians(p)
    rng = np.random.default_rng(1)
    prm = ocp.pack_params(p.x0, p.mu0, p.Sigma0, p.r_x, p.r_u, ocp.model.sigma_ref(p.r_x, p.r_u, p.mu0))
    w = ocp.forward_guess(prm)
    ng = ocp.g_sym.shape[0]
    for scale in (1.0, 10.0, 100.0):
        H = np.array(ca.densify(blockwise(w, prm, 1.0, scale * rng.standard_normal(ng))))
        assert np.allclose(H, H.T)
        lo = np.min(np.linalg.eigvalsh(H))
        assert lo >= CONVEXIFY_MARGIN * (1 - 1e-3) - 1e-12 * np.max(np.abs(H)), lo
    # at IPOPT's solution of the first step, with its multipliers
    ipopt = ca.nlpsol("ipopt", "ipopt", ocp.nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    sol = ipopt(x0=w, p=prm, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg)
    assert ipopt.stats()["success"]
    He = np.array(ca.densify(exact(sol["x"], prm, 1.0, sol["lam_g"])))
    Hb = np.array(ca.densify(blockwise(sol["x"], prm, 1.0, sol["lam_g"])))
    if np.min(np.linalg.eigvalsh(He)) > CONVEXIFY_MARGIN:
        np.testing.assert_array_equal(Hb, He)
    else:   # some block is not positive definite there: only its diagonal moves
        off = ~np.eye(ocp.nw, dtype=bool)
        np.testing.assert_array_equal(Hb[off], He[off])
        assert np.all(np.diag(Hb) >= np.diag(He))


def test_gauss_newton_hessian_is_the_cost_hessian(lane_keeping):
    ocp, exact, _ = _hessians(lane_keeping)
    gn = sqpmethod.lagrangian_hessian(ocp, "gauss-newton")
    ng = ocp.g_sym.shape[0]
    w = np.ones(ocp.nw)
    prm = np.ones(ocp.np_)
    np.testing.assert_array_equal(np.array(ca.densify(gn(w, prm, 1.0, np.ones(ng)))),
                                  np.array(ca.densify(exact(w, prm, 1.0, np.zeros(ng)))))


def test_convexify_option_is_checked():
    with pytest.raises(SpecError, match="unknown convexify 'cholesky'"):
        codegen.check_options({"convexify": "cholesky"})
    with pytest.raises(SpecError, match="no_such_option"):
        codegen.check_options({"no_such_option": 1})


def test_blockwise_gn_is_positive_definite_and_exact_where_exact_is():
    """At random points the default Hessian is positive definite (>= the margin), and every block
    whose exact Hessian is positive definite is kept exact."""
    from pacgen.problem import spec as spec_mod

    p = spec_mod.load("paper_state")
    ocp, exact, _ = _hessians(p)
    hyb = sqpmethod.lagrangian_hessian(ocp, "blockwise-gn")
    rng = np.random.default_rng(2)
    ng = ocp.g_sym.shape[0]
    for _ in range(5):
        w = rng.standard_normal(ocp.nw)
        prm = np.abs(rng.standard_normal(ocp.np_)) + 0.1
        lam = 30 * rng.standard_normal(ng)
        H = np.array(ca.densify(hyb(w, prm, 1.0, lam)))
        He = np.array(ca.densify(exact(w, prm, 1.0, lam)))
        assert np.allclose(H, H.T)
        assert np.min(np.linalg.eigvalsh(H)) >= CONVEXIFY_MARGIN * (1 - 1e-3) - 1e-12 * np.max(np.abs(H))
        same = np.isclose(H, He, rtol=0, atol=1e-12)
        if np.min(np.linalg.eigvalsh(He)) > CONVEXIFY_MARGIN:
            assert same.all()


def test_default_sqp_converges_where_blockwise_stalled():
    """Family draw 14, step 0 (docs/conformance.md): with the Gershgorin-shifted blocks the SQP
    stopped at max_iter with |du| 0.08; with the default it reaches IPOPT's solution."""
    from pacgen import family
    from pacgen.analysis.validate import TIGHT_IPOPT
    from pacgen.controllers.reference import ReferenceController

    p = family.load(14)
    ref = ReferenceController(p, ipopt_options=TIGHT_IPOPT)
    ocp = ref.ocp
    prm = ref.params(p.x0, p.mu0, p.Sigma0)
    guess = ocp.forward_guess(prm)
    bounds = dict(p=prm, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg)
    w_ipopt = np.asarray(ref.solver(x0=guess, **bounds)["x"]).ravel()
    sqp = ca.nlpsol("sqp", "sqpmethod", ocp.nlp, sqpmethod._nlpsol_options(ocp, "double", None, codegen.defaults("sqpmethod")))
    w = np.asarray(sqp(x0=guess, **bounds)["x"]).ravel()
    assert sqp.stats()["iter_count"] < codegen.SQP_OPTIONS["max_iter"]
    du = np.max(np.abs(ocp.unpack(w, prm)["u"][0] - ocp.unpack(w_ipopt, prm)["u"][0]))
    assert du <= 1e-6, du
