"""Stabilizing design (pacgen.design): controller (13), Corollary 3 (23a)-(23c), certificate,
terminal constraint (8h) in the OCP, Lemma 1 along closed loops, feasibility region (Fig. 2).

Every margin of the certificate is re-checked here independently of pacgen.design's own code.
Equation numbers refer to the paper (On the Stability Properties of Perception-aware
Chance-constrained MPC in Uncertain Environments).
"""

from __future__ import annotations

import json
import re

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
from conftest import base_dict

from pacgen import cli, design
from pacgen.analysis.simulate import simulate
from pacgen.controllers.reference import ReferenceController
from pacgen.design import synthesis
from pacgen.design.ingredients import SIGNIFICANT_DIGITS, canonical
from pacgen.errors import DesignError
from pacgen.model import Model, vech_np
from pacgen.ocp import OCP
from pacgen.problem import spec

EXAMPLES = ("paper_input", "paper_state", "quadrotor")   # quadrotor: the mid-size built-in


@pytest.fixture(scope="module", params=EXAMPLES)
def cert(request):
    p = request.getfixturevalue(request.param)
    d, conds, notes = design.certificate(p)
    return p, d, conds, notes


def _write(tmp_path, data, fname="spec.toml"):
    lines = []

    def val(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    for k, v in data.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and v and not isinstance(v[0], dict)):
            lines.append(f"{k} = {val(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{a} = {val(b)}" for a, b in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{a} = {val(b)}" for a, b in item.items()]
    path = tmp_path / fname
    path.write_text("\n".join(lines) + "\n")
    return path


# ----------------------------------------------------------------------------- certificate

def test_every_condition_passes(cert):
    p, d, conds, notes = cert
    for c in conds:
        print(f"{p.name}: {'PASS' if c.passed else 'FAIL'} {c.margin:+.3e} {c.name}")
    assert all(c.passed for c in conds), [c.name for c in conds if not c.passed]
    names = " ".join(c.name for c in conds)
    for key in ("(23a)", "(23b)", "(23c)", "Assumption 2", "Assumption 3", "invariant"):
        assert key in names
    assert any("prod_i (1 - eps_i)" in n for n in notes)


def test_terminal_controller_13(cert):
    p, d, *_ = cert
    K, P = design.lqr_gain(p)
    assert np.allclose(d.K_f, K)
    assert max(abs(np.linalg.eigvals(p.A + p.B @ d.K_f))) < 1
    # the reference is the closed-loop steady state of (11a), (13)
    r = np.concatenate([p.r_x, p.r_u])
    x_ss = np.linalg.solve(np.eye(p.nx) - p.A - p.B @ d.K_f, p.B @ d.F_f @ r)
    assert np.allclose(x_ss, p.r_x, atol=1e-12)
    assert np.allclose(d.K_f @ x_ss + d.F_f @ r, p.r_u, atol=1e-12)


def test_user_K_f_accepted():
    data = base_dict("paper_input")
    data["terminal"] = {"K_f": [[-0.3, -0.9], [0.0, 0.0]]}
    p = spec.from_dict(data)
    d = design.synthesize(p)
    assert np.array_equal(d.K_f, np.array([[-0.3, -0.9], [0.0, 0.0]]))
    assert design.terminal(p).h.shape[0] > 0
    data["terminal"] = {"K_f": [[0.3, 0.0], [0.0, 0.0]]}
    with pytest.raises(DesignError, match="does not stabilize"):
        design.synthesize(spec.from_dict(data))


def test_23c_by_numpy_eigenvalues(cert):
    p, d, *_ = cert
    A_K = p.A + p.B @ d.K_f
    D = d.P_c - (d.K_f.T @ p.R @ d.K_f + p.Q + d.M_c + A_K.T @ d.P_c @ A_K)
    lam = np.linalg.eigvals(0.5 * (D + D.T)).real
    assert lam.min() > 0, lam
    assert np.linalg.eigvals(d.P_c).real.min() > 0
    assert np.array_equal(design.terminal(p).P_c, d.P_c)   # P = "auto" uses the (23c) design
    print(f"{p.name}: (23c) min eigenvalue {lam.min():.4g}")


def test_23b_and_theta(cert):
    p, d, *_ = cert
    Lam = p.Ae + p.L @ np.eye(p.ne)   # C^e = I in both examples: Lambda constant
    theta = float(np.sum(Lam ** 2))
    assert d.lambda_constant
    assert theta == pytest.approx(d.theta_Lambda, rel=1e-12)
    margin = d.W_c * (1 - (1 + 1 / d.rho) * theta ** 2) - p.S
    assert d.rho > 0 and margin > 0
    print(f"{p.name}: theta_Lambda {theta:.4g}, rho {d.rho:.4g}, (23b) margin {margin:.4g}")


def _sample_Zf(p, d, n, rng):
    """Points (x, mu) of the union of Z_f = O_inf(gamma(M)) (rejection sampling, own code)."""
    Hx, Hr, He, h = d.o_inf.terminal_rows()
    r = np.concatenate([p.r_x, p.r_u])
    lo, hi = p.x_min, p.x_max
    out_x, out_mu = [], []
    while sum(len(a) for a in out_x) < n:
        x = rng.uniform(lo, hi, (20000, p.nx))
        if d.mu_box is None:
            mu = np.tile(p.mu0, (len(x), 1))
            eta = np.tile(d.o_inf.eta_lo, (len(x), 1))
        else:
            mu = rng.uniform(d.mu_box[0], d.mu_box[1], (len(x), p.ne))
            eta = mu @ p.h_e.T          # gamma(M) >= h_e mu: the largest Z_f for this mean
        ok = np.all(x @ Hx.T + (Hr @ r) + eta @ He.T <= h, axis=1)
        out_x.append(x[ok])
        out_mu.append(mu[ok])
    return np.vstack(out_x)[:n], np.vstack(out_mu)[:n]


def _ratio_23a(p, d, n, rng):
    """The largest W_c (1 + rho) ||R(x, kappa_f) - R(r)||_F^2 / x~' M_c x~ over n points of Z_f
    (own sampler and numpy R; Lambda constant, so R-bar = R(x) - R(r^x) as in the paper)."""
    m = Model(p)
    X, MU = _sample_Zf(p, d, n, rng)
    r = np.concatenate([p.r_x, p.r_u])

    def R(x, u, mu):
        _, D = m.sensing_np(x, u, mu)
        return p.L @ D @ p.Sigma_zeta @ D.T @ p.L.T

    worst = 0.0
    for x, mu in zip(X, MU):
        u = d.K_f @ x + d.F_f @ r
        dx = x - p.r_x
        f = d.W_c * (1 + d.rho) * np.sum((R(x, u, mu) - R(p.r_x, p.r_u, mu)) ** 2)
        if f > 0:
            worst = max(worst, f / max(dx @ d.M_c @ dx, 1e-300))
    return worst


def test_23a_on_sampled_Zf(cert):
    """(23a) x~' M_c x~ >= W_c (1 + rho) ||R(x, kappa_f) - R(r)||_F^2 on 10^4 points of Z_f."""
    p, d, *_ = cert
    worst = _ratio_23a(p, d, 10_000, np.random.default_rng(123))
    assert worst <= 1.0, worst
    assert np.linalg.eigvalsh(d.M_c).min() >= -1e-12
    print(f"{p.name}: (23a) largest ratio over 10^4 points of Z_f {worst:.4g}, M_c = {d.M_c.tolist()}")


def test_json_output(capsys):
    rc = cli.main(["design", "paper_input", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    for key in ("conditions", "K_f", "F_f", "P_c", "M_c", "W_c", "S_c", "rho", "theta_Lambda",
                "o_inf_rows", "o_inf_index"):
        assert key in out
    assert all(set(c) >= {"name", "margin", "passed"} and c["passed"] for c in out["conditions"])
    kinds = {c["name"].split(" ")[0]: c["check"] for c in out["conditions"]}
    assert set(kinds.values()) <= {"exact", "bound", "sampled"}
    assert kinds["(23a)"] == "bound" and kinds["(23c)"] == "exact" and kinds["Assumption"] == "exact"
    assert out["o_inf_rows"] > 0 and out["o_inf_index"] >= 1


@pytest.mark.parametrize("name", EXAMPLES)
def test_design_command(name, capsys):
    rc = cli.main(["design", name])
    out = capsys.readouterr().out
    assert rc == 0 and "FAIL" not in out and "prod_i (1 - eps_i)" in out


def test_W_auto(paper_input):
    p = paper_input.replace(W="auto")
    d, conds, _ = design.certificate(p)
    assert all(c.passed for c in conds)
    th = d.theta_Lambda
    assert d.W_c == pytest.approx((1 + synthesis.TAU) * p.S / (1 - th))
    assert d.rho == pytest.approx(th / (1 - th))
    assert design.terminal(p).W_c == d.W_c


def test_no_design_explained(tmp_path, capsys):
    """Lambda = 0.9 I: ||Lambda||_F^2 = 1.62 >= 1, so (1 + 1/rho) theta^2 >= 1 for every rho."""
    data = base_dict("paper_input")
    data["estimator"]["L"] = [[-0.1, 0.0], [0.0, -0.1]]
    data["cost"]["W"] = "auto"
    path = _write(tmp_path, data)
    rc = cli.main(["design", str(path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "theta_Lambda" in err and ">= 1" in err and "estimator.L" in err
    with pytest.raises(DesignError):
        design.synthesize(spec.load(str(path)))
    # with a given W the controller still runs, but the certificate fails (exit 2)
    data["cost"]["W"] = 12.5
    path = _write(tmp_path, data, "given.toml")
    assert cli.main(["design", str(path)]) == 2
    cap = capsys.readouterr()
    assert "(23b)" in cap.err and "remedy: estimator.gain = \"luenberger\", estimator.L = [[" in cap.err
    assert "remedy: estimator.gain" in cap.out


def test_mid_size_builtins(quadrotor, quadrotor_kalman):
    """The mid-size test bed: nx >= 6, nu >= 3, ne >= 2, >= 2 chance constraints, N >= 30, sensing that
    depends on the state and on the input (19b); the Kalman variant differs only in the estimator,
    the environment's drift and W_c (its certificate is that of test_kalman_not_applicable)."""
    for p in (quadrotor, quadrotor_kalman):
        assert p.nx >= 6 and p.nu >= 3 and p.ne >= 2 and p.nc >= 2 and p.horizon >= 30, p.name
        m = Model(p)
        x, u, xe = (ca.SX.sym(n, k) for n, k in (("x", p.nx), ("u", p.nu), ("xe", p.ne)))
        _, D = m.sensing(x, u, xe)
        assert ca.depends_on(ca.vec(D), x) and ca.depends_on(ca.vec(D), u), p.name
    assert quadrotor.gain == "luenberger" and quadrotor.W == "auto" and quadrotor.P == "auto"
    assert quadrotor_kalman.gain == "kalman"
    for field in ("A", "B", "x_min", "x_max", "u_min", "u_max", "h_s", "h_e", "h_b", "Q", "R", "r_x", "x0"):
        assert np.array_equal(getattr(quadrotor, field), getattr(quadrotor_kalman, field)), field
    assert np.any(quadrotor_kalman.Be) and not np.any(quadrotor.Be) and quadrotor_kalman.W > 0


def test_kalman_not_applicable(kalman_input):
    """paper_input with process noise B^e = 0.1 I and the Kalman gain of (20)."""
    d, conds, notes = design.certificate(kalman_input)
    ReferenceController(kalman_input)  # P = 'auto' still gives a controller
    assert not d.applicable
    failed = [c.name for c in conds if not c.passed]
    assert any("(23a)" in n for n in failed) and any("(23b)" in n for n in failed)
    assert np.all(np.isfinite(d.P_c)) and d.terminal.h.shape[0] > 0
    with pytest.raises(DesignError, match="kalman"):
        design.synthesize(kalman_input.replace(W="auto"))


def test_cached_per_problem(paper_input):
    a = design.terminal(paper_input)
    b = design.terminal(paper_input)
    assert a is b
    c = design.terminal(spec.load("paper_input"))   # same content -> same design
    assert np.array_equal(a.h, c.h) and np.array_equal(a.P_c, c.P_c)




def test_content_cache_is_bounded(monkeypatch):
    """A campaign over many specs keeps only the most recently used designs by content."""
    monkeypatch.setattr(synthesis, "CONTENT_CACHE_SIZE", 2)
    monkeypatch.setattr(synthesis, "_CONTENT_CACHE", synthesis.OrderedDict())

    def problem(q):
        d = base_dict()
        d["cost"]["Q"] = [[q, 0.0], [0.0, q]]
        return spec.from_dict(d)

    first = synthesis.synthesize(problem(1.0))
    assert synthesis.synthesize(problem(1.0)) is first          # a new object of the same content
    second = synthesis.synthesize(problem(2.0))
    assert synthesis.synthesize(problem(2.0)) is second
    synthesis.synthesize(problem(1.0))                           # used again: now the most recent
    synthesis.synthesize(problem(3.0))                           # evicts Q = 2, keeps Q = 1
    assert len(synthesis._CONTENT_CACHE) == 2
    assert synthesis.synthesize(problem(1.0)) is first
    assert synthesis.synthesize(problem(2.0)) is not second      # designed anew
# ----------------------------------------------------------------------------- canonical design numbers

def test_canonical_rounds_to_the_stated_digits():
    """canonical: SIGNIFICANT_DIGITS significant digits, relative change <= 5e-13, idempotent,
    infinities kept, a scalar stays a float, and a value one ulp away rounds alike."""
    rng = np.random.default_rng(3)
    v = rng.standard_normal(2000) * 10.0 ** rng.integers(-12, 12, 2000)
    c = canonical(v)
    assert np.all(np.abs(c - v) <= 0.5 * 10.0 ** (1 - SIGNIFICANT_DIGITS) * np.abs(v) * (1 + 1e-15))
    assert np.array_equal(canonical(c), c)
    assert [float("%.12g" % a) for a in v[:50]] == list(c[:50])
    near = np.nextafter(v, np.inf)
    assert np.mean(canonical(near) == c) > 0.99                  # only values at a rounding boundary flip
    assert canonical(np.array([np.inf, -np.inf, 0.0])).tolist() == [np.inf, -np.inf, 0.0]
    assert isinstance(canonical(0.123456789012345), float) and canonical(0.123456789012345) == 0.123456789012


@pytest.mark.parametrize("name", ["paper_input", "paper_state", "paper_kalman"])
def test_terminal_numbers_are_canonical(name):
    """Every number the design hands on is already rounded (what the OCP and the C get)."""
    T = design.terminal(spec.load(name))
    for field in ("K_f", "F_f", "P_c", "Hx", "Hr", "Heta", "h"):
        a = getattr(T, field)
        assert np.array_equal(canonical(a), a), field
    assert canonical(T.W_c) == T.W_c


# ----------------------------------------------------------------------------- terminal constraint (8h)

def test_terminal_constraint_in_ocp(paper_input, ctrl_input):
    T = ctrl_input.terminal
    d = design.synthesize(paper_input)
    Hx, Hr, He, h = d.o_inf.terminal_rows()
    assert T.h.shape[0] == len(h) > 0 and np.array_equal(T.Hx, canonical(Hx))      # rounded where made
    off = paper_input.replace(options={**paper_input.options, "terminal_set": False})
    assert design.terminal(off).h.shape[0] == 0
    n_on = OCP(paper_input, T).g_sym.shape[0]
    n_off = OCP(off, design.terminal(off)).g_sym.shape[0]
    assert n_on - n_off == len(h)
    # a solved plan ends in O_inf(gamma(M-hat_N))
    ctrl_input.reset()
    res = ctrl_input.solve(paper_input.x0, paper_input.mu0, paper_input.Sigma0)
    assert res.status == 0
    r = np.concatenate([paper_input.r_x, paper_input.r_u])
    lhs = T.Hx @ res.plan_x[-1] + T.Hr @ r + T.Heta @ res.plan_gamma[-1]
    assert np.all(lhs <= T.h + 1e-7)


def test_paper_input_behaviour_kept(paper_input, ctrl_input):
    tr = simulate(paper_input, ctrl_input)
    assert np.all(tr.status >= 0)
    u2 = tr.u[:, 1]
    assert u2[0] >= 0.5 and u2[1] >= 0.5
    assert u2[-10:].max() < 0.05
    assert np.allclose(tr.x[-1], paper_input.r_x, atol=1e-3)


# ----------------------------------------------------------------------------- Lemma 1

def test_lemma1_value_decrease(paper_input, ctrl_input):
    """V*(k+1) - V*(k) <= -l(xi_k, u_k) + 1e-6 wherever the shifted candidate is feasible (17b)."""
    p, c = paper_input, ctrl_input
    ocp = c.ocp
    checked, skipped, worst = 0, 0, -np.inf
    for x0 in ([0.0, 0.0], [-3.0, 1.0], [1.0, -1.5]):
        tr = simulate(p, c, x0=np.array(x0), steps=25)
        for k in range(len(tr.plans) - 1):
            a, b = tr.plans[k], tr.plans[k + 1]
            if a.status != 0 or b.status != 0:
                skipped += 1
                continue
            w = ocp.pack(a.plan_u, a.plan_x, np.array([vech_np(S) for S in a.plan_Sigma]),
                         np.array([vech_np(S) for S in a.plan_Sigma_hat]))
            prm_a = c.params(tr.x[k], tr.mu[k], tr.Sigma[k])
            prm_b = c.params(tr.x[k + 1], tr.mu[k + 1], tr.Sigma[k + 1])
            cand = ocp.shifted_guess(w, prm_a, prm_b)
            if ocp.max_violation(cand, prm_b) > 1e-7:
                skipped += 1
                continue
            delta = tr.cost[k + 1] - tr.cost[k] + tr.stage_cost[k]
            worst = max(worst, delta)
            assert delta <= 1e-6, (x0, k, delta)
            checked += 1
    print(f"Lemma 1: checked {checked} steps (skipped {skipped}), worst V(k+1) - V(k) + l = {worst:.3g}")
    assert checked >= 30


# ----------------------------------------------------------------------------- Fig. 2 region

def test_region_matches_ocp(paper_input, ctrl_input):
    from pacgen.analysis.feasibility import region_grid

    g1, g2, mask, viol = region_grid(paper_input, ctrl_input, n=9, return_violation=True, refine=False)
    assert mask.any() and not mask.all()
    for idx in np.ndindex(g1.shape):
        ctrl_input.reset()
        res = ctrl_input.solve(np.array([g1[idx], g2[idx]]), paper_input.mu0, paper_input.Sigma0)
        assert (res.status >= 0) == bool(mask[idx]), (g1[idx], g2[idx], viol[idx])
    ctrl_input.reset()
    # the refined grid agrees with the exhaustive one
    full = region_grid(paper_input, ctrl_input, n=13, refine=False)[2]
    fast = region_grid(paper_input, ctrl_input, n=13)[2]
    assert np.array_equal(full, fast)


def test_simulate_plot(tmp_path):
    out = tmp_path / "fig.png"
    rc = cli.main(["simulate", "paper_input", "--plot", str(out), "--x0", "0", "0", "--x0", "-3", "1",
                   "--x0", "1", "-1.5"])
    assert rc == 0 and out.stat().st_size > 0


def test_sigma_ref_consistent(paper_input):
    """R-bar = 0 at the reference: Sigma^r solves the Lyapunov equation of (22)."""
    m = Model(paper_input)
    S = m.sigma_ref(paper_input.r_x, paper_input.r_u, paper_input.mu0)
    Lam = paper_input.Ae + paper_input.L
    _, D = m.sensing_np(paper_input.r_x, paper_input.r_u, paper_input.mu0)
    R = paper_input.L @ D @ D.T @ paper_input.L.T
    assert np.allclose(S, scipy.linalg.solve_discrete_lyapunov(Lam, R))


# ----------------------------------------------------------------------------- remedies, uncertified builds

def _certified(p) -> bool:
    return all(c.passed for c in design.certificate(p)[1])


def test_kalman_remedy_applied_certifies(kalman_input):
    """A Kalman gain fails Corollary 3; the remedy of its failing (23a)/(23b) is a computed
    Luenberger gain, and the spec with it is certified."""
    _, conds, _ = design.certificate(kalman_input)
    failed = [c for c in conds if not c.passed]
    fix = next(c.remedy for c in failed if c.name.startswith("(23b)"))
    assert "estimator.L = " in fix and "< 1 with it" in fix, fix
    L = np.array(json.loads(fix.split("estimator.L = ")[1].split(" (")[0]))
    fixed = kalman_input.replace(gain="luenberger", L=L)
    assert np.sum((fixed.Ae + L @ Model(fixed).sensing_np(fixed.r_x, fixed.r_u, fixed.mu0)[0]) ** 2) < 1
    assert _certified(fixed)


def test_no_design_names_a_gain_that_works(tmp_path, capsys):
    """theta_Lambda >= 1 with W = "auto": no design; the message's example gain gives one that is certified."""
    data = base_dict("paper_input")
    data["estimator"]["L"] = [[-0.1, 0.0], [0.0, -0.1]]
    data["cost"]["W"] = "auto"
    assert cli.main(["design", str(_write(tmp_path, data))]) == 2
    err = capsys.readouterr().err
    L = json.loads(err.split("e.g. estimator.L = ")[1].split(" (")[0])
    data["estimator"]["L"] = L
    assert _certified(spec.load(str(_write(tmp_path, data, "fixed.toml"))))


def test_W_too_small_remedy(paper_input):
    """A given W_c below S_c / (1 - theta_Lambda^2): (23b) fails and its remedy's W_c certifies."""
    d = design.synthesize(paper_input)
    need = paper_input.S / (1 - d.theta_Lambda ** 2)
    p = paper_input.replace(W=0.9 * need)
    c = next(c for c in design.certificate(p)[1] if c.name.startswith("(23b)"))
    assert not c.passed and "cost.W >= " in c.remedy
    W = float(c.remedy.split("cost.W >= ")[1].split(" ")[0])
    assert W > need and _certified(p.replace(W=W))


def test_uncertified_build_exits_1(tmp_path, monkeypatch, capsys):
    """`pacgen build` of an uncertified design exits 1 with the failing conditions and their
    remedies, marks problem.json certified = false and keeps the library; --allow-uncertified
    exits 0. (backends.build is replaced: the certificate handling is what is tested.)"""
    from pacgen import backends
    from pacgen.backends.result import BuildResult

    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "problem.json").write_text(json.dumps({"prefix": "paper_kalman_nlp"}))
    (lib / "paper_kalman_nlp.h").write_text("#define paper_kalman_nlp_NC 2    /* chance constraints (4) */\n")
    monkeypatch.setattr(backends, "build", lambda *a, **k: BuildResult(lib, "paper_kalman_nlp", ["problem.json"],
                                                                       0.0, 0, 0))
    args = ["build", "paper_kalman", "--no-validate", "--out", str(tmp_path), "--no-cache"]
    assert cli.main(args) == 1
    cap = capsys.readouterr()
    assert "not certified" in cap.err and "--allow-uncertified" in cap.err and str(lib) in cap.err
    assert "remedy for (23a), (23b): estimator.gain = \"luenberger\"" in cap.out, cap.out
    assert json.loads((lib / "problem.json").read_text())["certified"] is False
    assert cli.main(args + ["--allow-uncertified"]) == 0
    assert "remedy" in capsys.readouterr().out and (lib / "problem.json").is_file()
    header = (lib / "paper_kalman_nlp.h").read_text()          # marked once, however often built
    assert header.count("_CERTIFIED") == 1 and "#define paper_kalman_nlp_CERTIFIED 0 " in header, header


def test_certified_build_marks_problem_json_and_the_header(tmp_path, monkeypatch, capsys):
    from pacgen import backends
    from pacgen.backends.result import BuildResult

    (tmp_path / "problem.json").write_text("{}")
    (tmp_path / "paper_input_nlp.h").write_text("#define paper_input_nlp_NC 2\n")
    monkeypatch.setattr(backends, "build", lambda *a, **k: BuildResult(tmp_path, "paper_input_nlp",
                                                                       ["problem.json"], 0.0, 0, 0))
    assert cli.main(["build", "paper_input", "--no-validate", "--out", str(tmp_path), "--no-cache"]) == 0
    assert json.loads((tmp_path / "problem.json").read_text())["certified"] is True
    assert "#define paper_input_nlp_CERTIFIED 1 " in (tmp_path / "paper_input_nlp.h").read_text()
    assert "remedy" not in capsys.readouterr().out


def test_not_stabilizable_names_the_mode(paper_input):
    """An unstable mode that no input reaches: the error names its eigenvalue and left eigenvector,
    which satisfy w' A = lambda w' and w' B = 0 (checked here with numpy)."""
    A = np.array([[1.1, 0.0], [0.3, 0.9]])
    B = np.array([[0.0, 0.0], [1.0, 0.5]])
    with pytest.raises(DesignError) as exc:
        z = np.zeros(2)
        design.synthesize(paper_input.replace(A=A, B=B, r_x=z, r_u=z, r_x_min=z, r_x_max=z, r_u_min=z, r_u_max=z))
    msg = str(exc.value)
    assert "not stabilizable" in msg and "eigenvalue 1.1 " in msg and "system.B" in msg, msg
    w = np.array(json.loads(msg.split("left eigenvector w = ")[1].split("]")[0] + "]"))
    assert np.allclose(w @ A, 1.1 * w) and np.allclose(w @ B, 0.0) and np.linalg.norm(w) == pytest.approx(1.0)
    # a stabilizable pair with the same unstable eigenvalue is not reported
    assert synthesis.unstabilizable_modes(A, np.array([[1.0, 0.0], [0.0, 1.0]])) == []


def test_jointly_infeasible_chance_constraints_named(tmp_path, capsys):
    """Two chance constraints that cannot hold together (x_0 <= xe_0 and x_0 >= xe_0 + 1): `pacgen
    design` exits 2 naming both rows, and the certificate's weights combine the named rows into
    0 <= negative (recomputed here from the spec)."""
    data = base_dict("paper_input")
    data["chance_constraints"].append({"h_s": [-1.0, 0.0], "h_e": [1.0, 0.0], "h_b": -1.0, "epsilon": 0.05})
    path = _write(tmp_path, data)
    assert cli.main(["design", str(path)]) == 2
    err = capsys.readouterr().err
    assert "cannot hold together" in err and "chance_constraints[0]" in err and "chance_constraints[2]" in err, err
    assert "Traceback" not in err and "unbounded" not in err
    p = spec.load(str(path))
    named = [int(k) for k in re.findall(r"chance_constraints\[(\d)\]", err)]
    weights = [float(w) for w in err.split("weights ")[1].split(" of these")[0].split(", ")]
    assert len(weights) == len(named)
    combo = sum(w * p.h_s[i] for w, i in zip(weights, named))
    rhs = sum(w * (p.h_b[i] - p.h_e[i] @ p.mu0) for w, i in zip(weights, named))
    assert np.allclose(combo, 0.0, atol=1e-9) and rhs < 0


def test_flatter_noise_never_a_worse_bound(tmp_path):
    """paper_state with the noise's length scale l_L doubled (a flatter D^e, so a pointwise smaller
    ||R-bar||): both certified, and the bound of (23a) is no larger in the LP's own measure
    tr(Y m_unit), Y = sum_k A_K^k A_K^k' (scipy), than for the steeper noise."""
    out = []
    for l_L in (1.0, 2.0):
        data = base_dict("paper_state")
        data["parameters"]["l_L"] = l_L
        p = spec.load(str(_write(tmp_path, data, f"l{l_L:g}.toml")))
        d, conds, _ = design.certificate(p)
        assert all(c.passed for c in conds), (l_L, [c.name for c in conds if not c.passed])
        A_K = p.A + p.B @ d.K_f
        Y = scipy.linalg.solve_discrete_lyapunov(A_K, np.eye(p.nx))
        out.append(float(np.trace(Y @ d.m_unit)))
    assert out[1] <= out[0] * (1 + 1e-6), out


# draws of the random family with a Luenberger gain, cost.W = "auto" and a state-dependent D^e,
# from seeds past the 200 of docs/problems.md
FAMILY_STATE_SEEDS = (242, 245, 258)


@pytest.mark.parametrize("seed", FAMILY_STATE_SEEDS)
def test_family_state_dependent_noise_certified(seed):
    """The certificate passes on family draws with state-dependent sensing noise, and (23a) holds
    on 5,000 points of Z_f drawn by this test's own sampler with R computed in numpy."""
    from pacgen import family

    p = family.load(seed)
    assert p.gain == "luenberger" and p.W == "auto"
    x, u, xe = (ca.SX.sym(n, k) for n, k in (("x", p.nx), ("u", p.nu), ("xe", p.ne)))
    assert ca.depends_on(ca.vec(Model(p).sensing(x, u, xe)[1]), x)
    d, conds, _ = design.certificate(p)
    assert all(c.passed for c in conds), [c.name for c in conds if not c.passed]
    assert d.lambda_constant
    assert _ratio_23a(p, d, 5_000, np.random.default_rng(seed)) <= 1.0


def _lyapunov_decrease(p, d, n, rng):
    """Corollary 3's claim checked on the closed loop under kappa_f (13) with own numpy code: for
    n states of Z_f and covariances Sigma = Sigma^r + Sigma-bar >= 0, the terminal cost
    V = ||x - r^x||_{P_c}^2 + W_c ||Sigma - Sigma^r||_F^2 of (21b), (22) decreases by at least the
    stage cost, V(x+, Sigma+) - V(x, Sigma) + l_c + S_c ||Sigma-bar||_F^2 <= 0, with x+ of (11a)
    and Sigma+ = Lambda Sigma Lambda' + B^e Sigma_psi B^e' + L D Sigma_zeta D' L' of (20).
    Returns the largest value of the left side over the points, relative to V."""
    m = Model(p)
    X, MU = _sample_Zf(p, d, n, rng)
    Qe = p.Be @ p.Sigma_psi @ p.Be.T
    worst = -np.inf
    for x, mu in zip(X, MU):
        u = p.r_u + d.K_f @ (x - p.r_x)
        C, D = m.sensing_np(x, u, mu)
        Cr, Dr = m.sensing_np(p.r_x, p.r_u, mu)
        Lr = p.Ae + p.L @ Cr
        Sr = scipy.linalg.solve_discrete_lyapunov(Lr, Qe + p.L @ Dr @ p.Sigma_zeta @ Dr.T @ p.L.T)
        G = rng.standard_normal((p.ne, p.ne))
        Sig = G @ G.T * rng.uniform(0.0, 2.0) + Sr * rng.uniform(0.0, 2.0)
        Lam = p.Ae + p.L @ C
        Sig_n = Lam @ Sig @ Lam.T + Qe + p.L @ D @ p.Sigma_zeta @ D.T @ p.L.T
        dx, dxn = x - p.r_x, p.A @ x + p.B @ u - p.r_x
        V = dx @ d.P_c @ dx + d.W_c * np.sum((Sig - Sr) ** 2)
        Vn = dxn @ d.P_c @ dxn + d.W_c * np.sum((Sig_n - Sr) ** 2)
        stage = dx @ p.Q @ dx + (u - p.r_u) @ p.R @ (u - p.r_u) + d.S_c * np.sum((Sig - Sr) ** 2)
        worst = max(worst, (Vn - V + stage) / max(V, 1e-300))
    return worst


@pytest.mark.parametrize("seed", FAMILY_STATE_SEEDS)
def test_family_lyapunov_decrease(seed):
    """Where the certificate passes, the terminal cost is a Lyapunov function of the closed loop
    under kappa_f on Z_f (the statement Corollary 3 proves via (18a)-(18b)), on 2,000 sampled
    states and covariances of each family draw with state-dependent noise."""
    from pacgen import family

    p = family.load(seed)
    d, conds, _ = design.certificate(p)
    assert all(c.passed for c in conds)
    worst = _lyapunov_decrease(p, d, 2_000, np.random.default_rng(seed + 1))
    assert worst <= 1e-9, worst


def test_kalman_conditions_not_applicable_are_not_called_checked(kalman_input):
    _, conds, _ = design.certificate(kalman_input)
    kinds = {c.name.split(" ")[0]: c.check for c in conds}
    assert kinds["(23a)"] == kinds["(23b)"] == "n/a" and kinds["(23c)"] == "exact"
