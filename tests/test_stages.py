"""The stage functions (pacgen.stages), assembled over the horizon, are the monolithic OCP (8) of
pacgen.ocp: the same objective, constraint vector, Jacobian, cost gradient, exact Lagrangian Hessian
and convexified Hessians of the nlp backend, at random primal-dual points, on the built-ins, a
causal variant and draws of the random family (Luenberger and Kalman gains, Sigma^y = 0 and not,
with and without the polytopes (12)).

The variable permutation: the monolithic w = (u_0, s_1, u_1, ..., u_{N-1}, s_N) is the stage
variables (s_0, u_0, s_1, ..., s_N) in their order with the fixed s_0 left out, so column j of a
stage block lands at a fixed offset of w; the row map is built below (``row_map``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from test_stage_calls import _random_point

from pacgen import design, family, load_problem
from pacgen.backends.whole import sqpmethod
from pacgen.ocp import OCP
from pacgen.stages import CONVEXIFY_MARGIN, CONVEXIFY_RULES, Stages

DRAWS = [("small", 0), ("small", 6), ("small", 7), ("full", 4), ("full", 8)]


def _problems():
    out = [pytest.param(name, id=name) for name in ("paper_input", "paper_state", "paper_kalman", "causal",
                                                    "causal_no_terminal_set")]
    out += [pytest.param((scale, seed), id=family.spec_name(seed, scale)) for scale, seed in DRAWS]
    return out


@pytest.fixture(scope="module", params=_problems())
def case(request):
    which = request.param
    if isinstance(which, str) and which.startswith("causal"):
        p = load_problem("paper_input")     # with "causal" and no (8h), stage N has no rows at all
        problem = p.replace(options={**p.options, "tightening": "causal",
                                     "terminal_set": which == "causal"})
    else:
        problem = load_problem(which) if isinstance(which, str) else family.load(which[1], which[0])
    terminal = design.terminal(problem)
    return OCP(problem, terminal), Stages(problem, terminal)


def _a(v):
    return np.array(ca.densify(v), float)


def row_map(ocp: OCP, st: Stages) -> list:
    """For each row of the monolithic g: ("dyn", k, i) the i-th entry of s_{k+1} - F(s_k, u_k, p_k),
    ("con", k, i) row i of c(s_k, u_k, p_k), ("conN", N, i) row i of c_N(s_N, p_N)."""
    p, N = ocp.problem, ocp.problem.horizon
    nhu, nhx, nc = p.Hu.shape[0], p.Hx.shape[0], p.nc
    hx0 = nhu + (nc if st.causal else 0)          # where Hx x_k starts in c
    out = []
    for j in range(N):
        out += [("dyn", j, i) for i in range(st.nxs)]
        out += [("con", j, i) for i in range(nhu)]
        out += [("con", j + 1, hx0 + i) if j + 1 < N else ("conN", N, i) for i in range(nhx)]
    for j in range(1, N + 1):                      # (8g) on x_j
        if st.causal:
            out += [("con", j - 1, nhu + i) for i in range(nc)]
        elif j < N:
            out += [("con", j, hx0 + nhx + i) for i in range(nc)]
        else:
            out += [("conN", N, nhx + i) for i in range(nc)]
    out += [("conN", N, st.nc_N - st.n_terminal + i) for i in range(st.n_terminal)]
    assert len(out) == ocp.g_sym.shape[0]
    return out


def columns(ocp: OCP, st: Stages, k: int) -> np.ndarray:
    """Positions in w of (s_k, u_k) (k < N) or s_N; -1 for the fixed s_0."""
    nu, N = st.nu, ocp.problem.horizon
    s_cols = np.arange(st.nxs) + (k - 1) * ocp.stage + nu if k >= 1 else np.full(st.nxs, -1)
    return s_cols if k == N else np.concatenate([s_cols, k * ocp.stage + np.arange(nu)])


def causal_rows(ocp: OCP, st: Stages, rows: list) -> np.ndarray:
    """T with T g = the stage form of g: the causal rows (8g) of x_{k+1} minus h_s times the dynamics
    rows x_{k+1} - A x_k - B u_k (identity for the "predicted" tightening)."""
    T = np.eye(len(rows))
    if st.causal:
        p = ocp.problem
        where = {r: i for i, r in enumerate(rows)}
        for j in range(p.horizon):
            for i in range(p.nc):
                row = where[("con", j, p.Hu.shape[0] + i)]
                for n in range(p.nx):
                    T[row, where[("dyn", j, n)]] -= p.h_s[i, n]
    return T


def assemble(ocp: OCP, st: Stages, w, prm, lam, convexify=None):
    """(f, g, dg/dw, df/dw, H) of the monolithic layout from the stage functions, with the stage
    multipliers pi_k = -lam of the dynamics rows and nu_k = lam of the rows ``row_map`` gives;
    H is the exact Lagrangian Hessian, or the convexified one of rule ``convexify``."""
    N = ocp.problem.horizon
    x0, mu0, s0, r_x, r_u, s_r = ocp._split_params(prm)
    S = np.vstack([st.first_state(x0, s0), w.reshape(N, ocp.stage)[:, st.nu:]])
    U = w.reshape(N, ocp.stage)[:, :st.nu]
    P = st.data_trajectory(mu0, r_x, r_u, s_r)
    rows = row_map(ocp, st)
    pi = np.zeros((N, st.nxs))
    nu = np.zeros((N + 1, max(st.nc, st.nc_N)))
    for r, (kind, k, i) in enumerate(rows):
        if kind == "dyn":
            pi[k, i] = -lam[r]
        else:
            nu[k, i] = lam[r]
    f, grad = 0.0, np.zeros(ocp.nw)
    H = np.zeros((ocp.nw, ocp.nw))
    vals, jacs = {}, {}
    path, term = st.path, st.terminal_stage
    for k in range(N + 1):
        cols = columns(ocp, st, k)
        live = cols >= 0
        if k < N:
            args = (S[k], U[k], P[k])
            l, dl_s, dl_u = path.cost_grad(*args)
            F, F_s, F_u = path.dyn_jac(*args)
            c, C_s, C_u = path.con_jac(*args)
            Jf = np.hstack([_a(F_s), _a(F_u)])
            vals["dyn", k] = S[k + 1] - _a(F).ravel()
            jacs["dyn", k] = (Jf, cols, columns(ocp, st, k + 1)[:st.nxs])
            vals["con", k], jacs["con", k] = _a(c).ravel(), (np.hstack([_a(C_s), _a(C_u)]), cols, None)
            mults = (1.0, pi[k], nu[k, :st.nc])
            if convexify is None:
                Hk = path.hess_exact(*args, *mults)
            else:
                Hk = (st.hess_cvx_first if k == 0 else path.hess_cvx)(*args, *mults)
            g_k = np.concatenate([_a(dl_s).ravel(), _a(dl_u).ravel()])
        else:
            args = (S[N], P[N])
            l, dl_s = term.cost_grad(*args)
            c, C_s = term.con_jac(*args)
            vals["conN", N], jacs["conN", N] = _a(c).ravel(), (_a(C_s), cols, None)
            mults = (1.0, nu[N, :st.nc_N])
            Hk = (term.hess_exact if convexify is None else term.hess_cvx)(*args, *mults)
            g_k = _a(dl_s).ravel()
        f += _a(l).item()
        grad[cols[live]] += g_k[live]
        H[np.ix_(cols[live], cols[live])] += _a(Hk)[np.ix_(live, live)]
    g = np.array([vals[kind, k][i] for kind, k, i in rows])
    J = np.zeros((len(rows), ocp.nw))
    for r, (kind, k, i) in enumerate(rows):
        block, cols, next_cols = jacs[kind, k]
        live = cols >= 0
        sign = -1.0 if kind == "dyn" else 1.0
        J[r, cols[live]] += sign * block[i, live]
        if kind == "dyn":
            J[r, next_cols[i]] += 1.0
    return f, g, J, grad, H


def _monolithic(ocp: OCP):
    lam_f, lam = ca.SX.sym("lam_f"), ca.SX.sym("lam", ocp.g_sym.shape[0])
    lag = lam_f * ocp.f_sym + ca.dot(lam, ocp.g_sym)
    return ca.Function("mono", [ocp.w_sym, ocp.p_sym, lam_f, lam],
                       [ocp.f_sym, ocp.g_sym, ca.jacobian(ocp.g_sym, ocp.w_sym), ca.gradient(ocp.f_sym, ocp.w_sym),
                        ca.hessian(lag, ocp.w_sym)[0]])


def _close(got, want, what):
    want = np.asarray(want, float)
    assert np.all(np.isfinite(want)), what
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * max(1.0, float(np.max(np.abs(want), initial=0.0))),
                               err_msg=what)


def test_bounds_are_the_monolithic_ones(case):
    ocp, st = case
    N = ocp.problem.horizon
    lbw = np.concatenate([np.r_[st.lbu, st.lbs]] * N)
    ubw = np.concatenate([np.r_[st.ubu, st.ubs]] * N)
    np.testing.assert_array_equal(lbw, ocp.lbw)
    np.testing.assert_array_equal(ubw, ocp.ubw)
    rows = row_map(ocp, st)
    ub = {("con", k): st.ubc for k in range(N)} | {("conN", N): st.ubc_N}
    for r, (kind, k, i) in enumerate(rows):
        want = 0.0 if kind == "dyn" else ub[kind, k][i]
        assert ocp.ubg[r] == want and ocp.lbg[r] == (0.0 if kind == "dyn" else -np.inf), (r, kind, k, i)
    # stage 0 takes the first n_first rows: exactly those that have a monolithic row
    assert sorted(i for kind, k, i in rows if kind == "con" and k == 0) == list(range(st.n_first))
    # the terminal rows (8h) are the last rows of c_N and of g alike (the relaxed re-solve drops them)
    assert rows[len(rows) - st.n_terminal:] == [("conN", N, st.nc_N - st.n_terminal + i) for i in range(st.n_terminal)]


def test_assembled_stages_are_the_monolithic_nlp(case):
    """f, g, dg/dw, df/dw and the exact Lagrangian Hessian at random primal-dual points (rows of
    the causal tightening: through the dynamics, ``causal_rows``)."""
    ocp, st = case
    mono = _monolithic(ocp)
    rows = row_map(ocp, st)
    T = causal_rows(ocp, st, rows)
    rng = np.random.default_rng(5)
    for scale in (1.0, 30.0):
        w, prm, lam = _random_point(ocp, rng)
        lam = scale * lam
        f, g, J, grad, H = assemble(ocp, st, w, prm, lam)
        fm, gm, Jm, gradm, Hm = (_a(v) for v in mono(w, prm, 1.0, lam))
        _close(f, fm.item(), "objective")
        _close(g, T @ gm.ravel(), "g")
        _close(J, T @ Jm, "dg/dw")
        _close(grad, gradm.ravel(), "df/dw")
        # the rows T adds are linear (8b): the Hessian of lam' T g is that of lam' g at every point
        _close(H, Hm, "Lagrangian Hessian")
        if st.causal:   # the rows differ from the monolithic ones by h_s times the dynamics defect
            assert np.max(np.abs(g - gm.ravel())) > 1e-6


def test_assembled_convexified_hessian_is_the_nlp_backends(case):
    """The blockwise rules of the nlp backend (pacgen.backends.whole.sqpmethod.lagrangian_hessian) on the whole
    OCP and the stage Hessians' blocks give the same matrix; large multipliers make some block
    indefinite, so both branches of the rule are compared. The default rule on every problem; the
    other one (it differs only inside the shared block_rule) on paper_kalman and the causal one."""
    ocp, st = case
    for rule in CONVEXIFY_RULES if ocp.problem.name == "paper_kalman" or st.causal else [st.convexify]:
        _compare_convexified(ocp, st if rule == st.convexify else Stages(ocp.problem, ocp.terminal, rule), rule)


def _compare_convexified(ocp: OCP, st: Stages, rule: str):
    whole = sqpmethod.lagrangian_hessian(ocp, rule)
    rng = np.random.default_rng(9)
    replaced = 0
    for scale in (1.0, 30.0, 300.0):
        w, prm, lam = _random_point(ocp, rng)
        lam = scale * lam
        *_, H = assemble(ocp, st, w, prm, lam, convexify=rule)
        *_, He = assemble(ocp, st, w, prm, lam)
        _close(H, _a(whole(w, prm, 1.0, lam)), f"{rule} Hessian")
        replaced += not np.allclose(H, He, rtol=0, atol=1e-12)
        assert np.min(np.linalg.eigvalsh(H)) >= CONVEXIFY_MARGIN * (1 - 1e-3) - 1e-12 * np.max(np.abs(H))
    if ocp.problem.name == "paper_kalman":
        assert replaced, "no block was convexified: the test would not see a wrong rule"


def test_stage_functions_do_not_depend_on_the_horizon():
    """One set of stage functions serves every N: the functions of N = 5 and N = 40 are the same
    expressions (same C)."""
    p = load_problem("paper_kalman")
    terminal = design.terminal(p)
    texts = []
    for N in (5, 40):
        st = Stages(p.replace(horizon=N), terminal)
        cg = ca.CodeGenerator("s.c")
        for f in st.functions.values():
            cg.add(f)
        texts.append(cg.dump())
    assert texts[0] == texts[1]
