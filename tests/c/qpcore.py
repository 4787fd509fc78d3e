"""Test and benchmark helpers of the stage QP core pacgen/backends/c_runtime/pacgen_qp.h.

- ``load(out_dir, precision)``: the core compiled through tests/c/qp_flat.c into a shared library
  (double, or float with -DPACGEN_FLOAT) and loaded with cffi (ABI mode, as
  pacgen.controllers.cffi_loader does for controllers).
- ``StageQP`` and ``random_qp``: the stage-wise QP of docs/qp_core.md and a random family of them.
- ``sparse(qp)``: the same QP as one sparse QP over w = [z_0; ...; z_N] (x_0 fixed by an equality
  row), in OSQP's form l <= A w <= u, for the independent solvers (OSQP, IPOPT / qpOASES via CasADi).
- ``kkt(qp, sol)``: the KKT residuals of a solution computed in numpy from the QP alone.
"""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import cffi
import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
RUNTIME = HERE.parent.parent / "pacgen" / "backends" / "c_runtime"
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
STATUS = {"solved": 0, "max_iter": 1, "infeasible": 2, "numerical": -1, "bad_input": -2}

CDEF = """
size_t qpf_memsize(int N, const int *nx, const int *nu, const int *ng);
int qpf_real_size(void);
void qpf_set_soft(REAL soft);
int qpf_solve(int N, const int *nx, const int *nu, const int *ng, void *mem, size_t size, int create,
              const REAL *H, const REAL *g, const REAL *AB, const REAL *b, const REAL *lb,
              const REAL *ub, const REAL *G, const REAL *lg, const REAL *ug, const REAL *x0,
              const unsigned char *rows_off, int max_iter, int warm_start, const REAL *tol,
              REAL *z_out, REAL *pi_out, REAL *ybox_out, REAL *yg_out, double *info_out);
const char *qpf_message(int status);
"""


def compile_lib(out: Path, precision: str = "double", extra=()) -> Path:
    flags = ["-DPACGEN_FLOAT"] if precision == "float" else []
    cmd = ["gcc", *FLAGS, "-O2", "-fPIC", "-shared", *flags, *extra, f"-I{RUNTIME}", str(HERE / "qp_flat.c"),
           "-lm", "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, " ".join(cmd) + "\n" + proc.stderr
    return out


@dataclasses.dataclass
class StageQP:
    """Stage k: H[k], g[k] over z_k = [x_k; u_k]; AB[k] = [A_k B_k], b[k] (k < N); bounds lb, ub;
    rows G[k] = [C_k D_k] with lg, ug; x0. Dense numpy arrays, +-inf for absent sides."""

    nx: list
    nu: list
    H: list
    g: list
    AB: list
    b: list
    lb: list
    ub: list
    G: list
    lg: list
    ug: list
    x0: np.ndarray
    rows_off: list | None = None

    @property
    def N(self) -> int:
        return len(self.nx) - 1

    @property
    def ng(self) -> list:
        return [G.shape[0] for G in self.G]

    def n(self, k: int) -> int:
        return self.nx[k] + self.nu[k]


class Solution:
    def __init__(self, status, z, pi, ybox, yg, info):
        self.status, self.z, self.pi, self.ybox, self.yg = status, z, pi, ybox, yg
        self.iter = int(info[0])
        self.res = dict(zip(("stat", "eq", "ineq", "comp"), info[1:5]))
        self.obj = info[5]
        self.slack = info[6]


class QPLib:
    """The core through qp_flat.c: ``solve(qp)`` -> Solution (per-stage lists of arrays)."""

    def __init__(self, path: Path, precision: str):
        self.precision = precision
        self.real = "float" if precision == "float" else "double"
        self.dtype = np.float32 if precision == "float" else np.float64
        self.ffi = cffi.FFI()
        self.ffi.cdef(CDEF.replace("REAL", self.real))
        self.lib = self.ffi.dlopen(str(path))
        assert self.lib.qpf_real_size() == np.dtype(self.dtype).itemsize

    def _ints(self, v):
        return self.ffi.new("int[]", [int(x) for x in v])

    def memsize(self, nx, nu, ng) -> int:
        return int(self.lib.qpf_memsize(len(nx) - 1, self._ints(nx), self._ints(nu), self._ints(ng)))

    def message(self, status: int) -> str:
        return self.ffi.string(self.lib.qpf_message(status)).decode()

    def _flat(self, arrays, order="F"):
        parts = [np.asarray(a, float).ravel(order=order) for a in arrays]
        v = np.concatenate(parts) if parts else np.zeros(0)
        return np.ascontiguousarray(v if v.size else np.zeros(1), dtype=self.dtype)

    def _ptr(self, a):
        return self.ffi.cast(f"{self.real} *", self.ffi.from_buffer(a))

    def solve(self, qp: StageQP, max_iter=100, tol=None, warm=False, mem=None, create=True, soft=0.0) -> Solution:
        """tol: (stat, eq, ineq, comp, reg) or None for the defaults. mem: a numpy uint8 buffer
        (the workspace; reused for warm starts), or None for a fresh one of memsize bytes. soft: the
        elastic mode's penalty (0: strict)."""
        nx, nu, ng, N = qp.nx, qp.nu, qp.ng, qp.N
        size = self.memsize(nx, nu, ng)
        assert size > 0
        if mem is None:
            mem = np.zeros(size, np.uint8)
        keep = [self._flat(qp.H), self._flat(qp.g), self._flat(qp.AB), self._flat(qp.b), self._flat(qp.lb),
                self._flat(qp.ub), self._flat(qp.G), self._flat(qp.lg), self._flat(qp.ug), self._flat([qp.x0])]
        nz, npi, nyg = sum(qp.n(k) for k in range(N + 1)), sum(nx[1:]), sum(ng)
        out = [np.zeros(max(c, 1), self.dtype) for c in (nz, npi, nz, nyg)]
        info = np.zeros(7)
        self.lib.qpf_set_soft(float(soft))
        rows = self.ffi.NULL if qp.rows_off is None else self.ffi.new("unsigned char[]", [int(bool(r)) for r in qp.rows_off])
        tl = self.ffi.NULL if tol is None else self.ffi.new(f"{self.real}[]", [float(t) for t in tol])
        status = self.lib.qpf_solve(N, self._ints(nx), self._ints(nu), self._ints(ng),
                                    self.ffi.from_buffer(mem), len(mem), int(create),
                                    *[self._ptr(a) for a in keep], rows, max_iter, int(warm), tl,
                                    *[self._ptr(a) for a in out], self.ffi.cast("double *", self.ffi.from_buffer(info)))
        z = _split(out[0], [qp.n(k) for k in range(N + 1)])
        pi = _split(out[1], nx[1:])
        ybox = _split(out[2], [qp.n(k) for k in range(N + 1)])
        yg = _split(out[3], ng)
        return Solution(int(status), z, pi, ybox, yg, info)


def _split(v, sizes):
    out, o = [], 0
    for s in sizes:
        out.append(np.asarray(v[o:o + s], float))
        o += s
    return out


def load(out_dir: Path, precision: str = "double") -> QPLib:
    path = compile_lib(Path(out_dir) / f"libqpcore_{precision}.so", precision)
    return QPLib(path, precision)


# ---------------------------------------------------------------------------------------------
# the random family

def random_qp(rng: np.random.Generator, N=6, nx=3, nu=2, ng=2, ng_N=4, kind="feasible", vary=False) -> StageQP:
    """A random stage QP with a known feasible point (kinds "feasible", "degenerate",
    "illcond"), or one whose terminal rows contradict each other ("infeasible"). Every feasible
    kind is bounded below (H PD, or every variable boxed).

    Feasible by construction: a rollout z* of the dynamics from x0 strictly satisfies every bound
    and row; random H_k = M M' (rank-deficient in "degenerate", with zero blocks and duplicated
    rows; condition number ~1e6 in "illcond"), cross terms included.
    """
    nxs = [nx + (int(rng.integers(0, 2)) if vary else 0) for _ in range(N + 1)]
    nus = [nu + (int(rng.integers(-1, 2)) if vary else 0) for _ in range(N)] + [0]
    nus = [max(v, 0) for v in nus]
    x0 = rng.normal(size=nxs[0])
    H, g, AB, b, lb, ub, G, lg, ug, zs = [], [], [], [], [], [], [], [], [], []
    x = x0
    for k in range(N + 1):
        n = nxs[k] + nus[k]
        u = rng.normal(size=nus[k]) * 0.5
        z = np.r_[x, u]
        zs.append(z)
        r = n if kind != "degenerate" else max(n // 2, 0)
        Mh = rng.normal(size=(n, r))
        if kind == "illcond":
            Mh = Mh @ np.diag(np.logspace(0, -3, r))
        Hk = Mh @ Mh.T
        if kind == "degenerate" and k % 3 == 1:
            Hk = np.zeros((n, n))
        H.append(Hk)
        g.append(rng.normal(size=n) * (10.0 if kind == "illcond" else 1.0))
        # box: on about half of the variables, around the feasible point (x_0's ignored)
        lo = np.full(n, -np.inf)
        hi = np.full(n, np.inf)
        # (both sides everywhere in "degenerate": a semidefinite H leaves the QP bounded)
        mask = (rng.random(n) < 0.5) | (kind == "degenerate")
        lo[mask] = z[mask] - rng.uniform(0.05, 1.0, mask.sum())
        mask = (rng.random(n) < 0.5) | (kind == "degenerate")
        hi[mask] = z[mask] + rng.uniform(0.05, 1.0, mask.sum())
        lb.append(lo)
        ub.append(hi)
        m = ng if k < N else ng_N
        Gk = rng.normal(size=(m, n))
        if kind == "degenerate" and m >= 2:
            Gk[1] = Gk[0]                    # a duplicate row
            if m >= 3:
                Gk[2] = 2.0 * Gk[0]          # a parallel one
        gz = Gk @ z
        glo = gz - rng.uniform(0.05, 1.0, m)
        ghi = gz + rng.uniform(0.05, 1.0, m)
        if kind == "degenerate" and m >= 3:
            glo[1], ghi[1] = glo[0], ghi[0]
            glo[2], ghi[2] = 2 * glo[0], 2 * ghi[0]
        one_sided = rng.random(m) < 0.3
        glo[one_sided] = -np.inf
        G.append(Gk)
        lg.append(glo)
        ug.append(ghi)
        if k < N:
            A = rng.normal(size=(nxs[k + 1], nxs[k])) / np.sqrt(nxs[k])
            B = rng.normal(size=(nxs[k + 1], nus[k]))
            if kind == "illcond":
                B = B * 1e-2
            bk = rng.normal(size=nxs[k + 1]) * 0.1
            AB.append(np.hstack([A, B]))
            b.append(bk)
            x = A @ x + B @ u + bk
    if kind == "infeasible":
        # the terminal rows: a^T x_N <= c and -a^T x_N <= -c - 1 (i.e. a^T x_N >= c + 1)
        n = nxs[N]
        a = rng.normal(size=n)
        c = a @ zs[N]
        G[N] = np.vstack([G[N], a, -a])
        lg[N] = np.r_[lg[N], -np.inf, -np.inf]
        ug[N] = np.r_[ug[N], c, -c - 1.0]
    return StageQP(nxs, nus, H, g, AB, b, lb, ub, G, lg, ug, x0)


def sparse(qp: StageQP):
    """(P, q, A, l, u) of the QP over w = [z_0; ...; z_N]: x_0 = x0, x_{k+1} - [A_k B_k] z_k = b_k,
    the bounds (x_0's omitted) and the rows, one sparse matrix (OSQP's form)."""
    N = qp.N
    off = np.cumsum([0] + [qp.n(k) for k in range(N + 1)])
    nw = off[-1]
    P = sp.block_diag([sp.csc_matrix(h) for h in qp.H], format="csc")
    q = np.concatenate(qp.g)
    rows, lo, hi = [], [], []
    E = sp.lil_matrix((qp.nx[0], nw))
    E[:, :qp.nx[0]] = np.eye(qp.nx[0])
    rows.append(E)
    lo.append(qp.x0)
    hi.append(qp.x0)
    for k in range(N):
        E = sp.lil_matrix((qp.nx[k + 1], nw))
        E[:, off[k + 1]:off[k + 1] + qp.nx[k + 1]] = np.eye(qp.nx[k + 1])
        E[:, off[k]:off[k + 1]] = -qp.AB[k]
        rows.append(E)
        lo.append(qp.b[k])
        hi.append(qp.b[k])
    for k in range(N + 1):
        first = qp.nx[0] if k == 0 else 0
        idx = [i for i in range(first, qp.n(k)) if np.isfinite(qp.lb[k][i]) or np.isfinite(qp.ub[k][i])]
        if idx:
            S = sp.lil_matrix((len(idx), nw))
            for r, i in enumerate(idx):
                S[r, off[k] + i] = 1.0
            rows.append(S)
            lo.append(qp.lb[k][idx])
            hi.append(qp.ub[k][idx])
        if qp.G[k].shape[0] and not (qp.rows_off and qp.rows_off[k]):
            S = sp.lil_matrix((qp.G[k].shape[0], nw))
            S[:, off[k]:off[k + 1]] = qp.G[k]
            rows.append(S)
            lo.append(qp.lg[k])
            hi.append(qp.ug[k])
    A = sp.vstack([sp.csc_matrix(r) for r in rows], format="csc")
    return P, q, A, np.concatenate(lo), np.concatenate(hi)


def stack(parts) -> np.ndarray:
    return np.concatenate([np.asarray(p, float) for p in parts]) if parts else np.zeros(0)


def kkt(qp: StageQP, sol: Solution) -> dict:
    """Infinity-norm KKT residuals of (z, pi, y_box, y_g) in the convention of docs/qp_core.md:
    stationarity (absolute, and relative to its largest term as the core's test is), dynamics,
    bound / row violation, sign of the multipliers, complementarity."""
    N = qp.N
    stat = eq = viol = sign = comp = 0.0
    terms = 1.0   # the largest term of the stationarity (H z, g, the multipliers): its scale
    for k in range(N + 1):
        nx, z = qp.nx[k], sol.z[k]
        rows_on = qp.G[k].shape[0] and not (qp.rows_off and qp.rows_off[k])
        yg = sol.yg[k] if rows_on else np.zeros(qp.G[k].shape[0])
        r = qp.H[k] @ z + qp.g[k] + sol.ybox[k] + qp.G[k].T @ yg
        terms = max(terms, np.abs(qp.H[k] @ z).max(initial=0), np.abs(qp.g[k]).max(initial=0),
                    np.abs(sol.ybox[k]).max(initial=0), np.abs(yg).max(initial=0),
                    np.abs(sol.pi[k]).max(initial=0) if k < N else 0.0)
        if k < N:
            r = r + qp.AB[k].T @ sol.pi[k]
            eq = max(eq, np.abs(qp.AB[k] @ z + qp.b[k] - sol.z[k + 1][:qp.nx[k + 1]]).max(initial=0.0))
        if k > 0:
            r[:nx] -= sol.pi[k - 1]
        first = nx if k == 0 else 0
        stat = max(stat, np.abs(r[first:]).max(initial=0.0))
        sides = [(z[first:], qp.lb[k][first:], qp.ub[k][first:], sol.ybox[k][first:])]
        if rows_on:
            sides.append((qp.G[k] @ z, qp.lg[k], qp.ug[k], yg))
        for v, lo, hi, y in sides:
            viol = max(viol, np.maximum(lo - v, 0).max(initial=0.0), np.maximum(v - hi, 0).max(initial=0.0))
            yu, yl = np.maximum(y, 0), np.maximum(-y, 0)
            sign = max(sign, yu[~np.isfinite(hi)].max(initial=0.0), yl[~np.isfinite(lo)].max(initial=0.0))
            with np.errstate(invalid="ignore"):
                cu = np.where(np.isfinite(hi), yu * np.abs(hi - v), 0.0)
                cl = np.where(np.isfinite(lo), yl * np.abs(v - lo), 0.0)
            comp = max(comp, cu.max(initial=0.0), cl.max(initial=0.0))
    return {"stat": stat, "stat_rel": stat / terms, "eq": eq, "viol": viol, "sign": sign, "comp": comp}


def objective(qp: StageQP, z) -> float:
    return float(sum(0.5 * zk @ Hk @ zk + gk @ zk for zk, Hk, gk in zip(z, qp.H, qp.g)))


def osqp_solve(qp: StageQP, eps=1e-9, max_iter=200000):
    """(status string, w) from OSQP at high accuracy (polished)."""
    import osqp

    P, q, A, lo, hi = sparse(qp)
    s = osqp.OSQP()
    s.setup(P=sp.triu(P, format="csc"), q=q, A=A, l=lo, u=hi, eps_abs=eps, eps_rel=eps, max_iter=max_iter,
            polishing=True, verbose=False, eps_prim_inf=1e-6, eps_dual_inf=1e-6)
    r = s.solve()
    return r.info.status, r.x


def unstack(qp: StageQP, w):
    return _split(np.asarray(w, float), [qp.n(k) for k in range(qp.N + 1)])


def elastic_ipopt(qp: StageQP, rho: float):
    """(objective, l1 violation) of the elastic QP (docs/qp_core.md) from IPOPT on its smooth form
    with explicit slacks: every row side and every state bound of stages k >= 1 soft at cost rho
    per unit of violation, the dynamics, x_0 and the input bounds hard."""
    import casadi as ca

    N = qp.N
    zs = [ca.SX.sym(f"z{k}", qp.n(k)) for k in range(N + 1)]
    f, g, lo, hi, ts = 0, [], [], [], []

    def soft(v, low, high):
        for i in range(v.shape[0]):
            for bound, sign in ((low[i], 1.0), (high[i], -1.0)):
                if np.isfinite(bound):
                    t = ca.SX.sym("t")
                    ts.append(t)
                    g.append(sign * (v[i] - bound) + t)
                    lo.append(0.0)
                    hi.append(np.inf)

    for k in range(N + 1):
        z, nx = zs[k], qp.nx[k]
        f += 0.5 * ca.dot(z, ca.mtimes(ca.DM(qp.H[k]), z)) + ca.dot(ca.DM(qp.g[k]), z)
        if k == 0:
            g.append(z[:nx] - ca.DM(qp.x0))
            lo += [0.0] * nx
            hi += [0.0] * nx
        else:
            soft(z[:nx], qp.lb[k][:nx], qp.ub[k][:nx])
        for i in range(nx, qp.n(k)):
            g.append(z[i])
            lo.append(qp.lb[k][i])
            hi.append(qp.ub[k][i])
        if qp.G[k].shape[0] and not (qp.rows_off and qp.rows_off[k]):
            soft(ca.mtimes(ca.DM(qp.G[k]), z), qp.lg[k], qp.ug[k])
        if k < N:
            g.append(zs[k + 1][:qp.nx[k + 1]] - ca.mtimes(ca.DM(qp.AB[k]), z) - ca.DM(qp.b[k]))
            lo += [0.0] * qp.nx[k + 1]
            hi += [0.0] * qp.nx[k + 1]
    t = ca.vertcat(*ts)
    w = ca.vertcat(*zs, t)
    solver = ca.nlpsol("elastic", "ipopt", {"x": w, "f": f + rho * ca.sum1(t), "g": ca.vertcat(*g)},
                       {"print_time": False, "ipopt": {"print_level": 0, "tol": 1e-12, "sb": "yes"}})
    nt = t.shape[0]
    r = solver(x0=0, lbx=[-np.inf] * (w.shape[0] - nt) + [0.0] * nt, lbg=lo, ubg=hi)
    assert solver.stats()["success"], solver.stats()["return_status"]
    return float(r["f"]), float(np.sum(np.asarray(r["x"]).ravel()[-nt:]))
