"""The sound checks of the design (pacgen.design.interval, pacgen.design.sound): interval
enclosures that contain every value, a branch and bound that proves what holds and finds points
where it does not, and (23a) proven on all of Z_f or refuted at points checked independently."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pacgen.design import interval, sound
from pacgen.design.certificate import certificate
from pacgen.design.synthesis import Domain, Symbols, synthesize
from pacgen.problem.spec import load

_x = ca.SX.sym("x", 3)
EXPRESSIONS = [
    _x[0] * _x[1] - _x[2] / (2.5 + _x[0] ** 2),
    ca.sqrt(1.0 + _x[0] ** 2) * ca.exp(0.3 * _x[1]) + ca.fabs(_x[2]) ** 1.5,
    ca.tanh(_x[0] - _x[1]) * ca.log(3.0 + _x[2] ** 2) + ca.sin(_x[0]) * ca.cos(2.0 * _x[1]),
    ca.fmax(_x[0], _x[1]) - ca.fmin(_x[1], _x[2]) + (_x[0] * _x[1] * _x[2]) ** 3,
    (0.5 * (1 - 0.7 * _x[0])) ** 2 * (0.1 + (_x[1] / 2.0) ** 2 + (_x[2] / 2.0) ** 4),
    1.0 / (4.0 + _x[0] + _x[1] ** 2) - _x[2] ** -2 * 0.0 + ca.atan(_x[2]),
]


@settings(max_examples=60, deadline=None, derandomize=True)
@given(k=st.integers(0, len(EXPRESSIONS) - 1),
       lo=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
       width=st.lists(st.floats(0.0, 1.5), min_size=3, max_size=3),
       seed=st.integers(0, 10_000))
def test_the_interval_contains_every_value_of_the_box(k, lo, width, seed):
    f = ca.Function("f", [_x], [EXPRESSIONS[k]])
    lo = np.array(lo)
    hi = lo + np.array(width)
    ivl, ivh = interval.IntervalFunction(f)([lo[None]], [hi[None]])[0]
    pts = np.random.default_rng(seed).uniform(lo, hi, (400, 3))
    pts = np.vstack([pts, lo, hi, 0.5 * (lo + hi)])
    vals = np.array(f.map(len(pts))(pts.T)).ravel()
    vals = vals[np.isfinite(vals)]
    assert np.all(vals >= ivl[0, 0]) and np.all(vals <= ivh[0, 0]), (ivl, ivh, vals.min(), vals.max())


def test_a_point_box_gives_the_value_to_rounding():
    f = ca.Function("f", [_x], [EXPRESSIONS[1]])
    p = np.array([[0.3, -0.4, 1.2]])
    lo, hi = interval.IntervalFunction(f)([p], [p])[0]
    v = float(f(p[0]))
    assert lo[0, 0] <= v <= hi[0, 0] and hi[0, 0] - lo[0, 0] <= 1e-13 * abs(v)


def test_an_operation_without_a_rule_is_named():
    y = ca.SX.sym("y")
    with pytest.raises(interval.Unsupported, match="operation"):
        interval.IntervalFunction(ca.Function("g", [y], [ca.erf(y)]))


def _disk_test(limit):
    f = interval.IntervalFunction(ca.Function("r2", [_x[:2]], [ca.sumsqr(_x[:2])]))
    return lambda L, U: f([L], [U])[0][1][:, 0] <= limit


def test_branch_and_bound_proves_what_holds_on_the_polytope_and_not_beyond():
    """x^2 + y^2 <= 1.01 holds on the diamond |x| + |y| <= 1 though not on its bounding box."""
    H = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    h = np.ones(4)
    lo, hi = -np.ones(2), np.ones(2)
    proof = interval.branch_and_bound(H, h, lo, hi, _disk_test(1.01))
    assert proof.proven and proof.boxes > 1
    box_only = interval.branch_and_bound(np.zeros((1, 2)), np.ones(1), lo, hi, _disk_test(1.01), max_boxes=5_000)
    assert not box_only.proven


def test_branch_and_bound_stops_at_a_point_where_the_property_is_false():
    H = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    h = np.ones(4)

    def false_at(P):
        return np.sum(P ** 2, axis=1) > 0.9

    proof = interval.branch_and_bound(H, h, -np.ones(2), np.ones(2), _disk_test(0.9), witness=false_at)
    assert not proof.proven and proof.witnesses is not None
    assert np.all(np.sum(proof.witnesses ** 2, axis=1) > 0.9) and np.all(np.abs(proof.witnesses) <= 1.0)


# ----------------------------------------------------------------------------- (23a) on designs

def _rbar_numpy(p, d, v):
    """||R-bar||_F^2 of (23a) with R in numpy (Lambda constant: R-bar = R(x, u) - R(r^x, r^u)),
    independent of the CasADi functions the checks use."""
    from pacgen.model import Model

    m = Model(p)
    dom = Domain(p, d.o_inf, d.mu_box)
    x, r, mu = dom.split(v[None])
    x, r, mu = x[0], r[0], mu[0]
    u = d.K_f @ x + d.F_f @ r
    _, D = m.sensing_np(x, u, mu)
    _, Dr = m.sensing_np(r[:p.nx], r[p.nx:], mu)
    Rb = p.L @ (D @ p.Sigma_zeta @ D.T - Dr @ p.Sigma_zeta @ Dr.T) @ p.L.T
    return float(np.sum(Rb ** 2)), x - r[:p.nx]


@pytest.mark.parametrize("name", ["paper_state", "quadrotor"])
def test_the_examples_state_dependent_noise_is_bounded_on_all_of_z_f(name):
    """The built-ins with a state-dependent D^e have (23a) proven by the interval bound, and a
    bound half as large is refuted at points where (23a) fails when evaluated independently."""
    p = load(name)
    d, conds, _ = certificate(p)
    a = next(c for c in conds if c.name.startswith("(23a)"))
    assert a.passed and a.check == "bound", a.detail
    assert d.lambda_constant
    dom, sym = Domain(p, d.o_inf, d.mu_box), Symbols(p, d.K_f, d.F_f)
    weak = sound.bound_23a(p, sym, dom, 0.5 * d.m_unit, d.lambda_constant)
    assert not weak.proven and weak.counterexamples is not None
    for v in weak.counterexamples[:5]:
        assert np.all(dom.H @ v <= dom.h + 1e-12)
        F, xt = _rbar_numpy(p, d, v)
        assert F > xt @ (0.5 * d.m_unit) @ xt


def test_a_family_draw_is_proven_and_the_proof_checks_out_on_fresh_points():
    from pacgen import family

    p = family.load(242)
    d, conds, _ = certificate(p)
    a = next(c for c in conds if c.name.startswith("(23a)"))
    assert a.passed and a.check == "bound", a.detail
    dom = Domain(p, d.o_inf, d.mu_box)
    for v in dom.sample(300, seed=99):
        F, xt = _rbar_numpy(p, d, v)
        assert F <= xt @ d.m_unit @ xt * (1 + 1e-9) + 1e-300


def test_theta_lambda_bound_is_a_true_upper_bound_and_refuses_a_lower_one():
    p = load("paper_state").replace(C=(("1.0 + 0.1*x[0]", 0.0), (0.0, 1.0)))
    d = synthesize(p)
    assert not d.lambda_constant
    dom, sym = Domain(p, d.o_inf, d.mu_box), Symbols(p, d.K_f, d.F_f)
    assert sound.bound_theta_lambda(p, sym, dom, d.theta_Lambda * 1.05).proven
    assert not sound.bound_theta_lambda(p, sym, dom, d.theta_Lambda * 0.95, max_boxes=20_000).proven


def test_assumptions_are_exact_by_structure_only_where_the_structure_holds():
    p = load("paper_input")
    assert sound.assumption2(p).proven and sound.assumption3(p).proven
    k = load("paper_kalman")
    assert sound.assumption2(k).proven
    assert sound.assumption3(k).proven == bool(np.all(np.asarray(k.Sigma_y) == 0))
    noisy = k.replace(Sigma_y=0.01 * np.eye(k.Sigma_y.shape[0]))
    assert sound.assumption2(noisy).proven and not sound.assumption3(noisy).proven


def test_a_larger_budget_closes_the_bound_where_the_synthesis_left_it_open():
    """Family seed 141: the synthesis's 60,000 boxes leave (23a) sampled; 300,000 prove it. The
    budget is the spec's options.design_boxes: certify(boxes=N) is the design a build of the spec
    with that option gets."""
    import pacgen
    from pacgen import family

    p = family.load(141)
    first = next(c for c in pacgen.certify(p).conditions if c.name.startswith("(23a)"))
    assert first.passed and first.check == "sampled" and "no bound within" in first.detail
    cert = pacgen.certify(p, boxes=300_000)
    more = next(c for c in cert.conditions if c.name.startswith("(23a)"))
    assert more.passed and more.check == "bound", more.detail
    spec_boxes = p.replace(options={**p.options, "design_boxes": 300_000})
    assert np.array_equal(synthesize(spec_boxes).M_c, cert.design.M_c)
    assert synthesize(spec_boxes).bound_23a.proven and not synthesize(p).bound_23a.proven


def test_design_boxes_must_be_positive(capsys):
    from pacgen import cli

    assert cli.main(["design", "paper_input", "--boxes", "0"]) == 2
    assert "--boxes" in capsys.readouterr().err


def test_a_failing_23a_gets_the_larger_budget_as_its_computed_remedy(monkeypatch):
    """Where (23a) fails (the stand-in: a synthesis at the spec's budget whose search missed the
    points where its bound is exceeded, m_unit at half the fitted one), the remedy is the design
    with 4 x the boxes, certified before it is named: applied to the spec, the certificate passes."""
    import dataclasses
    import importlib

    cert_module = importlib.import_module("pacgen.design.certificate")   # the package exports the function
    real = cert_module.synthesize
    p = load("paper_state")
    base = p.options["design_boxes"]

    def missed(problem):
        d = real(problem)
        if problem.options["design_boxes"] > base:
            return d
        return dataclasses.replace(d, m_unit=0.5 * d.m_unit, bound_23a=None)

    monkeypatch.setattr(cert_module, "synthesize", missed)
    _, conds, _ = certificate(p)
    a = next(c for c in conds if c.name.startswith("(23a)"))
    assert not a.passed
    assert f"options.design_boxes = {cert_module.BOX_REMEDY * base}" in a.remedy and "holds" in a.remedy, a.remedy
    fixed = p.replace(options={**p.options, "design_boxes": cert_module.BOX_REMEDY * base})
    assert all(c.passed for c in certificate(fixed)[1])


def test_a_failing_23a_on_an_estimate_box_gets_a_smaller_box_as_its_remedy(monkeypatch):
    """paper_state's D^e involves xe, so Z_f's domain has the estimate box mu0 +- 3 sqrt(Sigma0) as
    a side. Where (23a) fails on it and more boxes do not help (the stand-in: the synthesis on the
    spec's box misses the points where its bound is exceeded, whatever its budget), the remedy is the
    certificate over a box of 2/3 the width, options.design_sigmas = 2, certified before it is named;
    applied to the spec, the certificate passes and says which estimates it covers."""
    import dataclasses
    import importlib

    cert_module = importlib.import_module("pacgen.design.certificate")
    real = cert_module.synthesize
    p = load("paper_state")

    def missed(problem):
        d = real(problem)
        if problem.options["design_sigmas"] < p.options["design_sigmas"]:
            return d
        return dataclasses.replace(d, m_unit=0.5 * d.m_unit, bound_23a=None)

    monkeypatch.setattr(cert_module, "synthesize", missed)
    a = next(c for c in certificate(p)[1] if c.name.startswith("(23a)"))
    assert not a.passed
    assert "options.design_sigmas = 2 " in a.remedy and "holds" in a.remedy and "fewer estimates" in a.remedy, a.remedy
    fixed = p.replace(options={**p.options, "design_sigmas": 2.0})
    d, conds, notes = certificate(fixed)
    assert all(c.passed for c in conds)
    assert any("mu0 +- 2 sqrt(diag Sigma0)" in n for n in notes), notes
    assert np.all(d.mu_box[1] - d.mu_box[0] < real(p).mu_box[1] - real(p).mu_box[0])
