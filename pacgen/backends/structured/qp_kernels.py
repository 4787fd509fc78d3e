"""Generated kernels of the stage QP core: each stage shape's Riccati factorization at its
compile-time size, on the structural nonzeros of the stage functions' Jacobians and Hessians.

The QP core (``pacgen_qp.h``) factors the Newton matrix of every stage in loops over run-time
dimensions, which on a Cortex-M4 spend more instructions on loop control and index arithmetic
than on the arithmetic itself (stages of 5-13 variables). The generator knows each stage's
dimensions and which entries of [A_k B_k], G_k and H_k the stage functions can make nonzero (the
known dynamics (11) and the sparsity of the covariance step (8d), the rows (12), (8g), (8h), the
cost (21)-(22)), so the same factorization is written here as a CasADi SX function of those
entries and generated next to the stage functions: straight-line code without loops, without
the structural zeros, with one division per pivot. The core calls it through
``pg_qp_data.kernels`` (docs/qp_core.md, "Generated kernels") and keeps its own loops as the
path of every other caller; the result is the same factorization up to rounding (the order of
the sums differs).

A kernel's inputs and output are the arrays the core already holds, in its layouts: H_k packed
column by column (``h_packed`` = 1), the box weights (regularization included) and the row
weights, G_k and [A_k B_k] column-major, the next stage's factor and the Cholesky factor L_k,
both packed by rows (``PGQP_LP``; CasADi's upper-triangular pattern of L_k' has that order),
and the pivot floor.
"""

from __future__ import annotations

import dataclasses

import casadi as ca

from pacgen.stages import Stages


@dataclasses.dataclass(frozen=True)
class Shape:
    """One stage kind: dimensions and the structural patterns of its QP data."""

    nx: int
    nu: int
    ng: int
    nx1: int
    H: ca.Sparsity
    G: ca.Sparsity
    AB: ca.Sparsity


def _pattern(f: ca.Function, index: int) -> ca.Sparsity:
    """The structural nonzeros of output ``index`` of ``f`` (densified outputs: the zeros that no
    input can change are dropped)."""
    return ca.sparsify(f.call(f.sx_in())[index]).sparsity()


def _hessian_pattern(f: ca.Function, n: int) -> ca.Sparsity:
    """A stage Hessian's entries: ``f``'s nonzeros and the diagonal (the glue adds rho_prox there)."""
    return _pattern(f, 0) + ca.Sparsity.diag(n)


def shapes(stages: Stages) -> dict:
    """The stage kinds with a kernel (templates/stage_qp.c) by name: stages 1..N-1 and stage N.
    Stage 0 (s_0 fixed: its Hessian block the identity, the first ``n_first`` rows, only the input
    columns factored) keeps the core's loops: it is one stage of N + 1, and a kernel of its own
    would add as much code as the path's."""
    fn = stages.functions
    nxs, nu = stages.nxs, stages.problem.nu
    AB = ca.horzcat(ca.SX(_pattern(fn["dyn_jac"], 1)), ca.SX(_pattern(fn["dyn_jac"], 2))).sparsity()
    G = ca.horzcat(ca.SX(_pattern(fn["con_jac"], 1)), ca.SX(_pattern(fn["con_jac"], 2))).sparsity()
    return {
        "qp_factor": Shape(nxs, nu, stages.nc, nxs, _hessian_pattern(fn["hess_cvx"], nxs + nu), G, AB),
        "qp_factor_N": Shape(nxs, 0, stages.nc_N, 0, _hessian_pattern(fn["hess_cvx_N"], nxs),
                             _pattern(fn["con_jac_N"], 1), ca.Sparsity(0, nxs)),
    }


def factor_kernel(name: str, s: Shape) -> ca.Function:
    """The factorization of pgqp_factor at one stage kind as a CasADi function.

    M = H + diag(w_box) + G' diag(w_g) G + T'T with T = Lxx_{k+1}' [A B] (the Newton matrix of the
    interior point's reduced system, docs/qp_core.md), reordered to [u; x] and factored by
    Cholesky with the core's pivot floor (a pivot below ``pivot`` times its diagonal entry is
    raised to it). Lxx_{k+1}, the next stage's cost-to-go factor, comes packed by rows on its own
    (the core copies it out of L_{k+1}), so one kernel serves stage N - 1, whose next stage has no
    inputs, as every other.
    """
    n = s.nx + s.nu
    Hin = ca.SX.sym("H", ca.Sparsity.lower(n))
    wb = ca.SX.sym("w_box", n)
    wg = ca.SX.sym("w_g", s.ng)
    Gin = ca.SX.sym("G", s.ng, n)
    ABin = ca.SX.sym("AB", s.nx1, n)
    Lxx_in = ca.SX.sym("Lxx_next", ca.Sparsity.upper(s.nx1))
    pivot = ca.SX.sym("pivot")
    H = ca.tril2symm(ca.project(Hin, s.H.intersect(ca.Sparsity.lower(n))))
    G = ca.project(Gin, s.G)
    AB = ca.project(ABin, s.AB)
    M = H + ca.diag(wb)
    if s.ng:
        M = M + G.T @ ca.diag(wg) @ G
    if s.nx1:
        T = Lxx_in @ AB    # Lxx' [A B]: the input holds Lxx' (packed by rows = upper pattern of Lxx')
        M = M + T.T @ T
    order = list(range(s.nx, n)) + list(range(s.nx))
    M = M[order, order]
    L = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    inv = [None] * n
    for i in range(n):
        for j in range(i):
            a = M[i, j]
            for q in range(j):
                a = a - L[i][q] * L[j][q]
            L[i][j] = a * inv[j]
        mii = M[i, i]
        d = mii
        for q in range(i):
            d = d - L[i][q] * L[i][q]
        L[i][i] = ca.sqrt(ca.fmax(d, pivot * mii))
        inv[i] = 1 / L[i][i]
    # every entry of the packed factor is written, the structural zeros of L too (dense output)
    out = ca.SX(ca.Sparsity.upper(n), ca.vertcat(*(L[i][j] for i in range(n) for j in range(i + 1))))
    return ca.Function(name, [Hin, wb, wg, Gin, ABin, Lxx_in, pivot], [out],
                       ["H", "w_box", "w_g", "G", "AB", "Lxx_next", "pivot"], ["L"])


def _product(name: str, rows: int, cols: int, pattern: ca.Sparsity, transposed: bool) -> ca.Function:
    """out = A x (or A' x with ``transposed``) for a column-major rows x cols A, on its pattern."""
    Ain = ca.SX.sym("A", rows, cols)
    A = ca.project(Ain, pattern)
    x = ca.SX.sym("x", rows if transposed else cols)
    return ca.Function(name, [Ain, x], [ca.densify(A.T @ x if transposed else A @ x)], ["A", "x"], ["out"])


def _symmetric_product(name: str, n: int, pattern: ca.Sparsity) -> ca.Function:
    """out = H x for H given by its lower triangle packed column by column, on its pattern."""
    Hin = ca.SX.sym("H", ca.Sparsity.lower(n))
    H = ca.tril2symm(ca.project(Hin, pattern.intersect(ca.Sparsity.lower(n))))
    x = ca.SX.sym("x", n)
    return ca.Function(name, [Hin, x], [ca.densify(H @ x)], ["H", "x"], ["out"])


def _cost_to_go(name: str, nx: int, nu: int) -> ca.Function:
    """out = P x + p of a stage with nx states and nu inputs: P = Lxx Lxx', Lxx the state block of
    its factor L (packed by rows, pgqp_pmul)."""
    n = nx + nu
    Lin = ca.SX.sym("L", ca.Sparsity.upper(n))
    Lxx = Lin.T[nu:, nu:]
    x, p = ca.SX.sym("x", nx), ca.SX.sym("p", nx)
    return ca.Function(name, [Lin, x, p], [ca.densify(Lxx @ (Lxx.T @ x) + p)], ["L", "x", "p"], ["out"])


# The largest kernel generated, in CasADi statements (Function.n_instructions; about 6 bytes of
# Cortex-M4 code each at -Os): a factorization's straight-line code grows as n^3, the loops' code
# not at all, and at larger stages the loops' overhead is a smaller part of their work, so beyond
# this size the core's loops factor the stage (two such kernels stay within about 50 KB of flash).
MAX_STATEMENTS = 4096


def kernels(stages: Stages) -> dict:
    """Every kernel by name (without the prefix), of the path stages and of stage N; a
    factorization longer than MAX_STATEMENTS is left to the core's loops (not in the dict)."""
    sh = shapes(stages)
    path, term = sh["qp_factor"], sh["qp_factor_N"]
    n = path.nx + path.nu
    out = {
        "qp_factor": factor_kernel("qp_factor", path),
        "qp_ab": _product("qp_ab", path.nx1, n, path.AB, False),
        "qp_abt": _product("qp_abt", path.nx1, n, path.AB, True),
        "qp_h": _symmetric_product("qp_h", n, path.H),
        "qp_g": _product("qp_g", path.ng, n, path.G, False),
        "qp_gt": _product("qp_gt", path.ng, n, path.G, True),
        "qp_pmul": _cost_to_go("qp_pmul", path.nx, path.nu),
        "qp_factor_N": factor_kernel("qp_factor_N", term),
        "qp_h_N": _symmetric_product("qp_h_N", term.nx, term.H),
        "qp_g_N": _product("qp_g_N", term.ng, term.nx, term.G, False),
        "qp_gt_N": _product("qp_gt_N", term.ng, term.nx, term.G, True),
        "qp_pmul_N": _cost_to_go("qp_pmul_N", term.nx, 0),
    }
    return {name: f for name, f in out.items() if int(f.n_instructions()) <= MAX_STATEMENTS}


# The members of pacgen_qp.h's pg_qp_kernels, in its order.
MEMBERS = ("factor", "ab", "abt", "h", "g", "gt", "pmul")


def tables(names) -> dict:
    """The kernel table of each stage kind: member -> kernel name, None where the core's loops do
    the work (no such kernel among ``names``, the generated ones). Stage 0 has its own Hessian
    block, rows and factorization (``shapes``) and shares the dynamics' products with the path;
    stage N has no dynamics."""
    def pick(name):
        return name if name in names else None
    return {
        "first": {m: pick(f"qp_{m}") if m in ("ab", "abt") else None for m in MEMBERS},
        "path": {m: pick(f"qp_{m}") for m in MEMBERS},
        "N": {m: None if m in ("ab", "abt") else pick(f"qp_{m}_N") for m in MEMBERS},
    }


def stage_tables(N: int) -> list:
    """The kind of the kernel table of each stage k = 0..N."""
    return ["first"] + ["path"] * (N - 1) + ["N"]
