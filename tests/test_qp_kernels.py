"""The QP core's generated kernels (pacgen/backends/structured/qp_kernels.py): the patterns they
assume hold for the stage functions' values, the factorization equals numpy's Cholesky of the
Newton matrix assembled independently, and the generated C is called as the core calls it."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pacgen import design, family, load_problem
from pacgen.backends.structured import qp_kernels, stage_code
from pacgen.stages import Stages

# the paper's examples and family draws of every scale (quadrotor's kernels run in its controller
# tests; its terminal design alone would cost half a minute here)
CASES = [pytest.param("paper_input", id="paper_input"), pytest.param("paper_state", id="paper_state")] + \
    [pytest.param((scale, seed), id=f"{scale}_{seed}") for scale, seed in
     (("small", 3), ("small", 7), ("small", 11), ("full", 9), ("mid", 2))]


def _stages(which) -> Stages:
    problem = load_problem(which) if isinstance(which, str) else family.load(which[1], which[0])
    return Stages(problem, design.terminal(problem))


def _dense(sp: ca.Sparsity, values) -> np.ndarray:
    return np.array(ca.DM(sp, values).full())


@pytest.mark.parametrize("which", CASES)
def test_patterns_cover_the_stage_functions(which):
    """Every entry outside a kernel's pattern is zero in the stage functions' values at random
    points: the kernel drops nothing the glue can pass."""
    st = _stages(which)
    fn, sh = st.functions, qp_kernels.shapes(st)
    rng = np.random.default_rng(1)
    path, term = sh["qp_factor"], sh["qp_factor_N"]
    for _ in range(5):
        args = [rng.normal(size=fn["dyn_jac"].sparsity_in(i).shape) for i in range(fn["dyn_jac"].n_in())]
        _, F_s, F_u = (np.array(v) for v in fn["dyn_jac"](*args))
        _, C_s, C_u = (np.array(v) for v in fn["con_jac"](*args))
        H = np.array(fn["hess_cvx"](*args, 1.0, rng.normal(size=st.nxs), rng.normal(size=st.nc)))
        ab, g, h = np.hstack([F_s, F_u]), np.hstack([C_s, C_u]), H
        for value, sp in ((ab, path.AB), (g, path.G), (h, path.H)):
            outside = _dense(sp, np.ones(sp.nnz())) == 0
            assert np.all(value[outside] == 0)
        targs = [rng.normal(size=fn["con_jac_N"].sparsity_in(i).shape) for i in range(fn["con_jac_N"].n_in())]
        _, C_N = (np.array(v) for v in fn["con_jac_N"](*targs))
        H_N = np.array(fn["hess_cvx_N"](*targs, 1.0, rng.normal(size=st.nc_N)))
        for value, sp in ((C_N, term.G), (H_N, term.H)):
            assert np.all(value[_dense(sp, np.ones(sp.nnz())) == 0] == 0)


@pytest.mark.parametrize("which", CASES)
def test_factor_equals_numpy_cholesky(which):
    """L L' of the kernel's factor is the Newton matrix H + W_box + G' W_g G + [A B]' P [A B] in
    the order [u; x], assembled here with numpy (P = Lxx Lxx' of the next stage), to rounding."""
    st = _stages(which)
    rng = np.random.default_rng(2)
    ks = qp_kernels.kernels(st)
    for kind, s in qp_kernels.shapes(st).items():
        if kind not in ks:
            continue
        f = ks[kind]
        n = s.nx + s.nu
        H = _dense(s.H, rng.normal(size=s.H.nnz()))
        H = H + H.T + n * np.eye(n)
        wb, wg = rng.uniform(0.01, 5.0, n), rng.uniform(0.0, 5.0, s.ng)
        G, AB = _dense(s.G, rng.normal(size=s.G.nnz())), _dense(s.AB, rng.normal(size=s.AB.nnz()))
        Lxx = np.tril(rng.normal(size=(s.nx1, s.nx1))) + 2 * np.eye(s.nx1)
        M = H + np.diag(wb) + G.T @ np.diag(wg) @ G + AB.T @ Lxx @ Lxx.T @ AB
        order = list(range(s.nx, n)) + list(range(s.nx))
        ref = np.linalg.cholesky(M[np.ix_(order, order)])
        lxx = ca.DM(ca.Sparsity.upper(s.nx1), np.concatenate([Lxx[i, :i + 1] for i in range(s.nx1)] or [[]]))
        packed = np.array(f(ca.DM(ca.Sparsity.lower(n), np.concatenate([H[j:, j] for j in range(n)])),
                            wb, wg, G, AB, lxx, 1e-13).nonzeros())
        assert packed.size == n * (n + 1) // 2
        L = np.zeros((n, n))
        L[np.tril_indices(n)] = packed
        assert np.abs(L - ref).max() <= 1e-10 * max(1.0, np.abs(ref).max()), kind


@pytest.mark.parametrize("which", CASES)
def test_products_equal_numpy(which):
    """The product kernels of the path and the terminal stage ([A B] x, [A B]' y, H x, G x, G' y and
    the cost-to-go P x + p from the packed factor) equal numpy's on data within their patterns."""
    st = _stages(which)
    ks, sh = qp_kernels.kernels(st), qp_kernels.shapes(st)
    rng = np.random.default_rng(3)
    for tag, s in (("", sh["qp_factor"]), ("_N", sh["qp_factor_N"])):
        n = s.nx + s.nu
        H = _dense(s.H, rng.normal(size=s.H.nnz()))
        H = np.tril(H + H.T)
        H = H + np.tril(H, -1).T
        G, AB = _dense(s.G, rng.normal(size=s.G.nnz())), _dense(s.AB, rng.normal(size=s.AB.nnz()))
        x, y, yg = rng.normal(size=n), rng.normal(size=s.nx1), rng.normal(size=s.ng)
        hp = ca.DM(ca.Sparsity.lower(n), np.concatenate([H[j:, j] for j in range(n)]))
        cases = [("h", (hp, x), H @ x), ("g", (G, x), G @ x), ("gt", (G, yg), G.T @ yg)]
        if tag == "":
            cases += [("ab", (AB, x), AB @ x), ("abt", (AB, y), AB.T @ y)]
        L = np.tril(rng.normal(size=(n, n))) + 2 * np.eye(n)
        Lxx, xs, p = L[s.nu:, s.nu:], rng.normal(size=s.nx), rng.normal(size=s.nx)
        lp = ca.DM(ca.Sparsity.upper(n), np.concatenate([L[i, :i + 1] for i in range(n)]))
        cases.append(("pmul", (lp, xs, p), Lxx @ Lxx.T @ xs + p))
        for member, args, ref in cases:
            if f"qp_{member}{tag}" not in ks:
                continue
            got = np.array(ks[f"qp_{member}{tag}"](*args)).ravel()
            assert got.shape == ref.shape and np.allclose(got, ref, rtol=1e-12, atol=1e-12), (member, tag)


def test_tables_name_generated_kernels():
    """Every member a stage kind's table names is generated; stage 0 shares the path's dynamics
    products and nothing else, stage N has no dynamics."""
    st = _stages("paper_input")
    names = set(qp_kernels.kernels(st))
    tables = qp_kernels.tables(names)
    for table in tables.values():
        assert tuple(table) == qp_kernels.MEMBERS
        assert {v for v in table.values() if v} <= names
    assert {m for m, v in tables["first"].items() if v} == {"ab", "abt"}
    assert tables["N"]["ab"] is None and tables["N"]["abt"] is None
    assert all(v is not None for v in tables["path"].values())
    assert qp_kernels.stage_tables(4) == ["first", "path", "path", "path", "N"]
    assert qp_kernels.tables(names - {"qp_factor"})["path"]["factor"] is None


def test_large_factorizations_are_left_to_the_loops(monkeypatch):
    """A kernel longer than MAX_STATEMENTS is not generated (the loops do its work): with the limit
    between the sizes of paper_input's products and its factorizations, the factorizations go and
    the products stay, and the path table then has no factor."""
    st = _stages("paper_input")
    sizes = {name: int(f.n_instructions()) for name, f in qp_kernels.kernels(st).items()}
    limit = max(v for name, v in sizes.items() if "factor" not in name)
    assert limit < min(sizes["qp_factor"], sizes["qp_factor_N"])
    monkeypatch.setattr(qp_kernels, "MAX_STATEMENTS", limit)
    names = set(qp_kernels.kernels(st))
    assert names == {name for name in sizes if "factor" not in name}
    assert qp_kernels.tables(names)["path"]["factor"] is None


def test_the_pivot_floor_is_the_cores():
    """A Newton matrix that is rank one on the support of one terminal row (M = diag(w) + g g', w = 0
    there): each pivot after the first of the support is rounding noise and is raised to the floor
    times its diagonal entry g_i^2, as pgqp_chol does; off the support the pivots are w."""
    st = _stages(("mid", 2))
    s, f = qp_kernels.shapes(st)["qp_factor_N"], qp_kernels.kernels(st)["qp_factor_N"]
    n = s.nx
    pattern = _dense(s.G, np.ones(s.G.nnz())) != 0
    row = int(np.argmax(pattern.sum(axis=1)))
    support = np.flatnonzero(pattern[row])
    assert support.size >= 2
    G = np.zeros((s.ng, n))
    G[row, support] = np.arange(1.0, support.size + 1)
    wb, wg = np.where(pattern[row], 0.0, 2.0), np.zeros(s.ng)
    wg[row] = 1.0
    L = np.zeros((n, n))
    L[np.tril_indices(n)] = np.array(f(ca.DM(ca.Sparsity.lower(n), np.zeros(n * (n + 1) // 2)), wb, wg, G,
                                       np.zeros((0, n)), ca.DM(ca.Sparsity.upper(0), []), 1e-5).nonzeros())
    d2, g2 = L.diagonal() ** 2, G[row] ** 2
    assert d2[support[0]] == pytest.approx(g2[support[0]])
    assert np.allclose(d2[support[1:]], 1e-5 * g2[support[1:]], rtol=1e-6)
    off = np.setdiff1d(np.arange(n), support)
    assert np.allclose(d2[off], 2.0)


def test_null_checks_are_removed_from_the_kernels_only():
    text = """static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  a0=arg[0]? arg[0][3] : 0;
  if (res[0]!=0) res[0][1]=a0;
  return 0;
}

static int casadi_f1(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  a0=arg[1]? arg[1][2] : 0;
  if (res[0]!=0) res[0][0]=a0;
  return 0;
}

CASADI_SYMBOL_EXPORT int p_stage(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem){
  return casadi_f0(arg, res, iw, w, mem);
}

CASADI_SYMBOL_EXPORT int p_qp_factor(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem){
  return casadi_f1(arg, res, iw, w, mem);
}
"""
    out = stage_code.without_null_checks(text, ["p_qp_factor"])
    f0, f1 = out.split("static int casadi_f1")
    assert "arg[0]? arg[0][3] : 0" in f0 and "if (res[0]!=0) res[0][1]=a0;" in f0
    assert "a0=arg[1][2];" in f1 and "  res[0][0]=a0;" in f1 and "!=0" not in f1.split("CASADI_SYMBOL")[0]
    with pytest.raises(RuntimeError, match="no generated body"):
        stage_code.without_null_checks(text, ["p_missing"])


@pytest.mark.parametrize("real", ["double", "float"])
def test_generated_kernels_need_no_work_arrays(tmp_path, real):
    """The kernels' C keeps its values in locals (the core passes NULL iw and w) and reads its
    arguments without NULL tests, in double and float."""
    st = _stages(("mid", 2))
    files = stage_code.generate(st, tmp_path, "pk", real=real, kernels=qp_kernels.kernels(st))
    text = (tmp_path / files[0]).read_text()
    for kind in qp_kernels.kernels(st):
        assert f"int pk_{kind}(" in text
    assert "pk_qp_factor_first" not in text
