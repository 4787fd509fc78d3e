"""The rti backend on the whole-problem stack (``qp = "osqp"``): one sparse QP of the whole horizon
per sampling time, solved by OSQP's generated C.

The QP (real-time iteration of the OCP (8), multiple shooting, decision vector z = w of pacgen.ocp):

    min_z  1/2 z^T (H + rho_prox I) z + (c(p) - rho_prox z_bar)^T z
    s.t.   lbg - g(z_bar, p) + J z_bar <= J(z_bar, p) z <= ubg - g(z_bar, p) + J z_bar   (8b)-(8d), (9), (12), (8h)
           lbw <= z <= ubw

H is the (constant) Hessian of the cost (21)-(22), which is exactly quadratic in w; c(p) its linear
part. J is CasADi's structural Jacobian of all constraints g of the NLP (dynamics, covariance
(8c)/(8d), tightening (9), polytopes (12) and the terminal-set rows (8h) of the design), so the CSC
pattern is fixed at build time and entries that happen to be zero at a point stay in it. z_bar is
the previous plan shifted by one stage (terminal controller appended) and re-simulated from the
measured state, the same guess the IPOPT reference starts from. The proximal term rho_prox/2
||z - z_bar||^2 keeps the full-step iteration from oscillating (feasibility study); at a fixed
point z = z_bar it vanishes, so the fixed points are KKT points of (8) (Gauss-Newton Hessian).

Generated: ``<prefix>_casadi.c`` (qpdata, guess, cost, estimator, Sigma^r, sensing), ``osqp/``
(OSQP 1.1.3 embedded mode 2 sources and the solver workspace, timestamps stripped), the glue
``<prefix>.c`` from templates/rti_glue.c, the public header (templates/header.h, the same API as
every backend) and the build files.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.sparse as sp

from pacgen.backends import common as cg
from pacgen.backends import precision as prec
from pacgen.backends.whole import osqp_state
from pacgen.design import Terminal
from pacgen.errors import SolverError, SpecError
from pacgen.ocp import OCP
from pacgen.problem.spec import Problem

# The solve budget's unit: ADMM iterations over every QP of one P_solve.
BUDGET_UNIT = "ADMM iterations"

# The templates of this backend's part of the glue, in order (common.glue_source).
GLUE_TEMPLATES = ("guess.c", "rti_common.c", "rti_glue.c")

OSQP_INFTY = 1e30   # OSQP's infinity: bounds are clipped to +-1e30, never inf in C

OSQP_SETTINGS = {
    "rho": 1.0,                 # ADMM step; fixed (adaptive rho would refactorize inside solves)
    "sigma": 1e-6,
    "alpha": 1.6,
    "eps_abs": 1e-6,
    "eps_rel": 1e-6,
    "eps_prim_inf": 1e-5,
    "eps_dual_inf": 1e-5,
    "max_iter": 400,            # ADMM iteration cap of a start-up QP
    "check_termination": 5,
    "check_dualgap": False,     # the duality-gap test costs an objective evaluation per check
    "adaptive_rho": False,
    "adaptive_rho_interval": 0,
    "scaling": 0,               # scaling would redo the Ruiz equilibration at every matrix update
    "warm_starting": True,
    "polishing": False,         # not available in embedded mode
    "verbose": False,
}

# OSQP's generated sources warn under -Wextra; silenced for those files only (documented in the Makefile).
OSQP_SILENCE = cg.GEN_SILENCE + ["-Wno-unused-const-variable", "-Wno-missing-field-initializers",
                                 "-Wno-old-style-declaration", "-Wno-strict-prototypes", "-Wno-parentheses",
                                 "-Wno-empty-body"]


# ----------------------------------------------------------------------------- the QP

class RtiQP:
    """Patterns and CasADi functions of the RTI QP of one OCP.

    QP variables z = (w, s): the decision vector w of (8) and one slack s_i >= 0 per row of the
    tightened chance constraints (9) and of the terminal set (8h), with the exact L1 penalty
    ``slack_penalty`` * sum(s). The tangent of the concave sqrt in (9) over-estimates it, so the
    linearization at a point with a larger Sigma than the solution's can be infeasible although
    (8) is feasible (e.g. a tight terminal row after an estimate jump); the slack keeps every
    QP feasible, and it is zero at the solution of (8) whenever (8) is feasible with multipliers
    below the penalty.
    """

    def __init__(self, ocp: OCP, prefix: str, rho_prox: float, slack_penalty: float, tangent: str = "point"):
        self.ocp, self.prefix, self.rho_prox = ocp, prefix, float(rho_prox)
        self.slack_penalty = float(slack_penalty)
        if tangent not in ("boundary", "point"):
            raise SolverError(f"unknown tangent rule {tangent!r} (boundary, point)")
        self.tangent = tangent
        p = ocp.problem
        w, prm = ocp.w_sym, ocp.p_sym
        nw, ng = ocp.nw, int(ocp.g_sym.shape[0])
        self.per_stage = p.nx + ocp.ns * (2 if ocp.separate_hat else 1) + p.Hu.shape[0] + p.Hx.shape[0]
        # (9) and (8h) rows; slack_penalty = 0 keeps them hard (no slacks)
        self.soft_rows = np.arange(p.horizon * self.per_stage, ng) if self.slack_penalty > 0 else np.arange(0)
        nsl = len(self.soft_rows)
        self.nw, self.nsl, self.ng = nw, nsl, ng
        self.nz = nw + nsl
        self.m = ng + self.nz
        sl = ca.SX.sym("s", nsl)
        z = ca.vertcat(w, sl)
        E = sp.csc_matrix((np.ones(nsl), (self.soft_rows, np.arange(nsl))), shape=(ng, nsl))
        # the constraints whose linearization the QP uses: g itself ("point"), or g with every sqrt of
        # the tightening (9) replaced by its tangent at a chosen variance V0 ("boundary", see _tangent_rows)
        g_nlp = ocp.g_sym
        if tangent == "boundary":
            g_t, V0, v0_of = self._tangent_rows(w, prm)
        else:
            g_t, V0, v0_of = g_nlp, ca.SX.zeros(0), ca.SX.zeros(0)
        g = g_nlp - ca.mtimes(ca.DM(E), sl) if nsl else g_nlp
        g_t = g_t - ca.mtimes(ca.DM(E), sl) if nsl else g_t
        f = ocp.f_sym + self.slack_penalty * ca.sum1(sl) if nsl else ocp.f_sym
        H = ca.hessian(f, z)[0]
        if ca.depends_on(H, ca.vertcat(z, prm)):
            raise SpecError("cost", "the cost is not quadratic with a constant Hessian: the rti backend needs (21)-(22)")
        Hn = sp.csc_matrix(np.array(ca.evalf(H)))
        Pm = sp.triu(Hn + self.rho_prox * sp.eye(self.nz), format="csc")
        Pm.sort_indices()
        self.P = Pm
        c = ca.substitute(ca.gradient(f, z), z, ca.SX.zeros(self.nz))
        J = ca.jacobian(g_t, z)
        Aexpr = ca.vertcat(J, ca.SX.eye(self.nz))
        self.A_sparsity = Aexpr.sparsity()
        nz = Aexpr.nonzeros()
        allsym = ca.vertcat(z, prm, V0)
        self.var_idx = [k for k, e in enumerate(nz) if ca.depends_on(e, allsym)]
        var_set = set(self.var_idx)
        const_idx = [k for k in range(len(nz)) if k not in var_set]
        A_const_vals = self._constant_values([nz[k] for k in const_idx], allsym, v0_of) if const_idx \
            else np.zeros(0)
        self.A_const_idx, self.A_const_vals = const_idx, A_const_vals
        self.nnzA = len(nz)
        # linearized bounds (clipped to OSQP's infinity), at the linearization point z_bar
        zb = ca.SX.sym("z_bar", self.nz)
        if V0.numel():   # tangent points chosen at z_bar, then held fixed (not differentiated)
            v0b = ca.substitute(v0_of, w, zb[:nw])
            J = ca.substitute(J, V0, v0b)
            g_t = ca.substitute(g_t, V0, v0b)
            nz = [ca.substitute(e, V0, v0b) for e in nz]
        g_b = ca.substitute(g_t, z, zb)
        Jz = ca.mtimes(ca.substitute(J, z, zb), zb)
        lg, ug = [], []
        for i in range(ng):
            off = Jz[i] - g_b[i]
            lg.append(ca.SX(-OSQP_INFTY) if not np.isfinite(ocp.lbg[i]) else max(ocp.lbg[i], -OSQP_INFTY) + off)
            ug.append(ca.SX(OSQP_INFTY) if not np.isfinite(ocp.ubg[i]) else min(ocp.ubg[i], OSQP_INFTY) + off)
        Avar = ca.vertcat(*[ca.substitute(nz[k], z, zb) for k in self.var_idx]) if self.var_idx else ca.SX.zeros(0)
        q = c - self.rho_prox * zb
        self.qpdata = ca.Function(f"{prefix}_cs_qpdata", [zb, prm], [Avar, ca.vertcat(*lg), ca.vertcat(*ug), q],
                                  ["z_bar", "p"], ["A_var", "l_g", "u_g", "q"])
        self.cost = ca.Function(f"{prefix}_cs_cost", [w, prm], [ocp.f_sym])
        # the terminal rows (8h) of the NLP, exact: does a plan computed without them satisfy them?
        ng_all = ocp.g_sym.shape[0]
        self.terminal_rows = ca.Function(f"{prefix}_cs_term", [w, prm], [ocp.g_sym[ng_all - ocp.n_terminal:]])
        self.g_fun = ca.Function("g", [z, prm], [g])
        self.lb_bounds = np.clip(np.r_[ocp.lbw, np.zeros(nsl)], -OSQP_INFTY, OSQP_INFTY)
        self.ub_bounds = np.clip(np.r_[ocp.ubw, np.full(nsl, np.inf)], -OSQP_INFTY, OSQP_INFTY)
        self.dual_shift = self._dual_shift()

    def _constant_values(self, entries: list, allsym, v0_of) -> np.ndarray:
        """The values of entries that depend on none of ``allsym`` (z, p, V0).

        Evaluated at the OCP's nominal point, not by ``evalf``: a constant entry can still be
        written as a call of a covariance step (``OCP(stage_calls=True)``), which needs finite
        arguments.

        Raises
        ------
        SolverError
            When a value is not finite.
        """
        w0, prm0 = self.ocp.nominal_point()
        v0 = np.asarray(ca.Function("v0", [self.ocp.w_sym, self.ocp.p_sym], [v0_of])(w0, prm0)).ravel() \
            if v0_of.numel() else np.zeros(0)
        point = np.concatenate([w0, np.zeros(self.nsl), prm0, v0])
        vals = np.asarray(ca.Function("const", [allsym], [ca.vertcat(*entries)])(point)).ravel()
        if not np.all(np.isfinite(vals)):
            raise SolverError("a constant entry of the QP's constraint matrix is not finite at the nominal point")
        return vals

    def _tangent_rows(self, w, prm):
        """g with the tightening's sqrt in the rows of (9) and (8h) replaced by a tangent.

        gamma_i = h_e,i mu + z_i sqrt(v), v = h_e,i Sigma-hat h_e,i^T (+ smoothing), is linearized in
        the QP. The tangent of the concave sqrt at any V0 > 0 over-estimates it, so every choice of
        V0 keeps the linearized rows conservative; at V0 = v(z_bar) (the plain Jacobian) a row can
        demand a negative variance when the row is tight and v(z_bar) is much larger than the
        variance it allows (infeasible QPs after estimate jumps, docs/rti.md). Here V0 is
        the variance at which the row would be active at z_bar, b^2 with b = (h_b - h_s x - h_e mu)/z
        (for the terminal rows, per gamma and with the other gammas at z_bar), when that is smaller
        than v(z_bar), clipped to [1e-2 v(z_bar), v(z_bar)]: then the linearized row is exact in v
        at its boundary. A row that no variance can satisfy at z_bar (b <= 0) keeps V0 = v(z_bar). At a fixed point of the iteration every active row has V0 = v, so fixed
        points are still KKT points of (8).

        Returns (g_t(w, prm, V0), V0 symbols, V0 as a function of (w, prm))."""
        from pacgen.model import SQRT_SMOOTHING, unvech

        ocp, p, m, T = self.ocp, self.ocp.problem, self.ocp.model, self.ocp.terminal
        N, ns, nc = p.horizon, ocp.ns, p.nc
        x0, mu0, s0, r_x, r_u, _ = ocp._split_params(prm)
        xs, shs, mus = [x0], [s0], [mu0]
        mu = mu0
        for j in range(N):
            blk = w[j * ocp.stage:(j + 1) * ocp.stage]
            xs.append(blk[p.nu:p.nu + p.nx])
            s_n = blk[p.nu + p.nx:p.nu + p.nx + ns]
            shs.append(blk[p.nu + p.nx + ns:] if ocp.separate_hat else s_n)
            mu = m.mean_prediction(mu)
            mus.append(mu)
        zq = np.asarray(m.z_quantile, float)
        V0 = ca.SX.sym("V0", (N + 1) * nc)
        var, mean = {}, {}
        for j in range(N + 1):
            S = unvech(shs[j], p.ne)
            for i in range(nc):
                he = ca.DM(p.h_e[i]).T
                var[j, i] = (he @ S @ he.T) + SQRT_SMOOTHING
                mean[j, i] = he @ mus[j]

        def tangent(j, i):
            v0 = V0[j * nc + i]
            return mean[j, i] + float(zq[i]) * (ca.sqrt(v0) + (var[j, i] - v0) / (2 * ca.sqrt(v0)))

        def gamma_bar(j, i):
            return mean[j, i] + float(zq[i]) * ca.sqrt(var[j, i])

        lag = 1 if p.options["tightening"] == "causal" else 0
        cand = {key: [] for key in var}
        rows = []
        for j in range(1, N + 1):
            k = j - lag
            gam = ca.vertcat(*[tangent(k, i) for i in range(nc)])
            rows.append(ca.DM(p.h_s) @ xs[j] + gam)
            for i in range(nc):
                if zq[i] > 0:
                    b = (float(p.h_b[i]) - ca.DM(p.h_s[i]).T @ xs[j] - mean[k, i]) / float(zq[i])
                    cand[k, i].append(ca.if_else(b > 0, b * b, var[k, i]))
        if T.h.shape[0]:
            r = ca.vertcat(r_x, r_u)
            gam = ca.vertcat(*[tangent(N, i) for i in range(nc)])
            rows.append(ca.DM(T.Hx) @ xs[N] + ca.DM(T.Hr) @ r + ca.DM(T.Heta) @ gam)
            gbar = [gamma_bar(N, i) for i in range(nc)]
            for row in range(T.h.shape[0]):
                base = float(T.h[row]) - ca.DM(T.Hx[row]).T @ xs[N] - ca.DM(T.Hr[row]).T @ r
                for k in range(nc):
                    h_k = float(T.Heta[row, k])
                    if h_k > 0 and zq[k] > 0:
                        rest = sum(float(T.Heta[row, l]) * gbar[l] for l in range(nc) if l != k)
                        b = ((base - rest) / h_k - mean[N, k]) / float(zq[k])
                        cand[N, k].append(ca.if_else(b > 0, b * b, var[N, k]))
        v0 = []
        for j in range(N + 1):
            for i in range(nc):
                vb = var[j, i]
                c = vb
                for e in cand[j, i]:
                    c = ca.fmin(c, e)
                v0.append(ca.fmax(c, 1e-2 * vb))
        n_dyn = N * self.per_stage
        g_t = ca.vertcat(ocp.g_sym[:n_dyn], *rows)
        if g_t.shape[0] != ocp.g_sym.shape[0]:
            raise SolverError("internal: the rebuilt rows of (9)/(8h) do not match the OCP's constraints")
        # with V0 = v(w) the tangent rows are the OCP's rows: check at a point
        check = ca.Function("check", [w, prm], [ca.substitute(g_t, V0, ca.vertcat(*[var[j, i] for j in range(N + 1)
                                                                                        for i in range(nc)])) - ocp.g_sym])
        rng = np.random.default_rng(0)
        wp = np.abs(rng.standard_normal(ocp.nw)) + 0.5
        pp = np.abs(rng.standard_normal(ocp.np_)) + 0.5
        if np.max(np.abs(np.asarray(check(wp, pp)))) > 1e-9:
            raise SolverError("internal: the rebuilt rows of (9)/(8h) differ from the OCP's constraints")
        return g_t, V0, ca.vertcat(*v0)

    def A_matrix(self, z_bar, prm) -> sp.csc_matrix:
        """A at a point, on the fixed pattern."""
        vals = np.zeros(self.nnzA)
        vals[self.A_const_idx] = self.A_const_vals
        vals[self.var_idx] = np.asarray(self.qpdata(z_bar, prm)[0]).ravel()
        colind, row = self.A_sparsity.get_ccs()
        return sp.csc_matrix((vals, np.array(row), np.array(colind)), shape=(self.m, self.nz))

    def _dual_shift(self) -> np.ndarray:
        """Row map for the dual warm start: row r of the new QP takes the old dual of row src[r]
        (the same constraint one stage later); the last stage, the terminal rows and the slack
        bounds keep theirs."""
        ocp, p = self.ocp, self.ocp.problem
        N = p.horizon
        src = np.arange(self.m)
        blocks = [(0, self.per_stage), (N * self.per_stage, p.nc), (self.ng, ocp.stage)]  # dynamics, chance, bounds
        for off, b in blocks:
            for j in range(N - 1):
                for i in range(b):
                    src[off + j * b + i] = off + (j + 1) * b + i
        return src


# ----------------------------------------------------------------------------- OSQP code generation

def _osqp_codegen(qp: RtiQP, out_dir: Path, prefix: str, prm0: np.ndarray, z0: np.ndarray,
                  opts, real: str) -> int:
    """OSQP's generated solver in ``out_dir/osqp``, its workspace split by ``osqp_state``; returns
    the size bound of the solver state in 8-byte words."""
    import osqp

    A = qp.A_matrix(z0, prm0)
    A.data[A.data == 0.0] = 1.0   # keep every structural entry in the pattern (values replaced at run time)
    l = np.concatenate([np.full(qp.ng, -1.0), qp.lb_bounds])
    u = np.concatenate([np.full(qp.ng, 1.0), qp.ub_bounds])
    settings = {k: opts[k] for k in OSQP_SETTINGS}
    solver = osqp.OSQP()
    solver.setup(P=qp.P, q=np.zeros(qp.nz), A=A, l=l, u=u, **settings)
    with tempfile.TemporaryDirectory(prefix="pacgen-osqp-") as tmp:
        tgt = Path(tmp) / "osqp"
        solver.codegen(str(tgt), parameters="matrices", prefix=f"{prefix}_osqp_", force_rewrite=True,
                       extension_name=None, use_float=real == "float")
        dst = out_dir / "osqp"
        if dst.exists():
            shutil.rmtree(dst)
        dst.mkdir(parents=True)
        for sub in ("src", "inc"):
            shutil.copytree(tgt / sub, dst / sub)
        for f in tgt.glob("*.[ch]"):
            if f.name != "emosqp.c":
                shutil.copyfile(f, dst / f.name)
    # determinism: OSQP stamps the generation time into its files
    for f in sorted(dst.glob("*.[ch]")):
        text = f.read_text()
        new = re.sub(r"autogenerated by OSQP on .*", "autogenerated by OSQP (pacgen: timestamp removed)", text)
        if new != text:
            f.write_text(new)
    if real == "float":   # OSQP's sources write double literals even with OSQP_USE_FLOAT
        for f in sorted(dst.rglob("*.[ch]")):
            f.write_text(prec.float_math(f.read_text()))
    ws = (dst / f"{prefix}_osqp_workspace.c").read_text()
    m = re.search(r"OSQPInt\s+\w+A_csc_p\[(\d+)\]", ws)
    if ws.count("OSQPFloat") == 0:
        raise SolverError("unexpected OSQP codegen output")
    # the A pattern OSQP stored must be ours (no dropped entries): checked on the nonzero count
    nz = re.search(r"OSQPFloat\s+\w+data_A_csc_x\[(\d+)\]", ws) or re.search(r"\w+A_x\[(\d+)\]", ws)
    if nz and int(nz.group(1)) != qp.nnzA:
        raise SolverError(f"OSQP dropped entries of the A pattern ({nz.group(1)} != {qp.nnzA})")
    del m
    int_bytes = 8 if "OSQP_USE_LONG" in (dst / "osqp_configure.h").read_text() else 4
    real_bytes = 4 if real == "float" else 8
    osqp_state.const_message_tables(dst)
    return osqp_state.rewrite(dst, prefix, {"OSQPFloat": real_bytes, "QDLDL_float": real_bytes, "OSQPInt": int_bytes,
                                            "QDLDL_int": int_bytes, "QDLDL_bool": 4})


def _osqp_sources(out_dir: Path) -> list:
    return sorted(str(p.relative_to(out_dir)) for p in (out_dir / "osqp").rglob("*.c"))


# ----------------------------------------------------------------------------- files

def generate(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal, opts, real: str,
             rules: cg.FallbackRules, budget_max: int, max_iterations: int) -> list:
    """Write the OSQP rti controller's sources into ``out_dir`` (called by rti.generate).

    ``opts`` are the rti options (rti.RtiOptions, the float defaults already applied), ``rules`` the
    rti backend's fallback rules, ``budget_max`` the range of P_set_budget and ``max_iterations``
    the largest QP count per step. Returns the written file names.
    """
    p = problem
    ocp = OCP(problem, terminal, stage_calls=True)
    iterations, startup = int(opts["iterations"]), int(opts["startup_iterations"])
    qp = RtiQP(ocp, prefix, opts["rho_prox"], opts["slack_penalty"], opts["tangent"])
    model = ocp.model
    funcs = {"qpdata": qp.qpdata, "cost": qp.cost, "term": qp.terminal_rows, **cg.plant_functions(ocp, prefix)}
    out_dir.mkdir(parents=True, exist_ok=True)
    cg_name = cg.casadi_file(funcs, out_dir, prefix, real)
    # OSQP workspace generated at the problem's default scenario (values are replaced at run time)
    prm0 = ocp.pack_params(p.x0, p.mu0, p.Sigma0, p.r_x, p.r_u, model.sigma_ref(p.r_x, p.r_u, p.mu0))
    state_words = _osqp_codegen(qp, out_dir, prefix, prm0, np.r_[ocp.forward_guess(prm0), np.zeros(qp.nsl)], opts, real)

    sizes = {k: max(1, max(int(getattr(f, f"sz_{k}")()) for f in funcs.values())) for k in ("arg", "res", "iw", "w")}
    nav = len(qp.var_idx)
    values = cg.common_values(problem, prefix, "rti", "osqp", real)
    values.update(
        thread_note="one workspace per thread is enough: every mutable byte, OSQP's solver state (iterates, KKT matrix and factor) included, "
                    "is in the workspace and the library's data is const, so workspaces of one library may be "
                    "used in several threads at once.",
        backend_defines=_backend_defines(prefix, qp, iterations, startup, opts, max_iterations),
        workspace_members=_workspace_members(sizes, qp, ocp, prefix, state_words),
        budget=opts.budget(), budget_max=budget_max, budget_unit=BUDGET_UNIT,
        budget_scope="every QP: start-up, with and without (8h), recovery")
    files = {f"{prefix}.h": cg.render("header.h", **values)}
    var_idx = np.array(qp.var_idx, dtype=int)
    if qp.ng != ocp.g_sym.shape[0]:  # the glue drops (8h) by its rows' position: the NLP's last rows
        raise SolverError("RTI QP rows do not match the NLP constraints")
    glue = dict(values, **cg.glue_values(p, terminal, ocp, prefix, funcs, rules),
                nz=qp.nz, nsl=qp.nsl, m=qp.m, nav=max(1, nav), nav_real=nav,
                A_var_idx=_ifmt(var_idx), dual_src=_ifmt(qp.dual_shift),
                lb_bounds=cg.fmt(qp.lb_bounds), ub_bounds=cg.fmt(qp.ub_bounds), term_h=cg.fmt(terminal.h),
                iterations=iterations, startup_iterations=startup, startup_tol="%.17g" % float(opts["startup_tol"]),
                max_iter_startup=int(opts["max_iter"]), max_iter_rti=int(opts["rti_max_iter"]),
                first_pass=int(opts["rti_first_pass"]), step_budget=int(opts["rti_step_budget"]),
                first_attempt_budget=int(opts["rti_first_attempt_budget"]), max_qps=int(opts["rti_max_qps"]),
                extra_tol="%.17g" % float(opts["rti_extra_tol"]), accept_prim_res="%.17g" % float(opts["rti_accept_prim_res"]), check_termination=int(opts["check_termination"]))
    files[f"{prefix}.c"] = cg.glue_source(GLUE_TEMPLATES, glue)
    gen_sources = [f"{cg_name}.c"] + _osqp_sources(out_dir)
    include = "-Iosqp -Iosqp/inc/public -Iosqp/inc/private"
    own = [f"{prefix}.c"]
    if cg.has_simulator(real):
        sim_name, files[sim_name] = cg.sim_source(problem, prefix, values)
        own.append(sim_name)
    build_vals = dict(values, own_sources=" ".join(own), gen_sources=" ".join(gen_sources),
                      generated_list=f"{cg_name}.c, osqp/", gen_silence=" ".join(OSQP_SILENCE),
                      gen_silence_cmake=";".join(OSQP_SILENCE), extra_include=include,
                      cmake_include="osqp osqp/inc/public osqp/inc/private")
    files["Makefile"] = cg.render("rti_Makefile", **build_vals)
    files["CMakeLists.txt"] = cg.render("CMakeLists.txt", **build_vals)
    files["main.c"] = cg.render("main.c", **values, **cg.main_values(problem, prefix))
    files["problem.json"] = cg.problem_json(problem, terminal, "rti", "osqp", {
        "prefix": prefix, "nw": qp.nw, "qp_variables": qp.nz, "slacks": qp.nsl, "ng": qp.ng, "np": ocp.np_, "qp_rows": qp.m, "nnz_A": qp.nnzA,
        "nnz_A_varying": nav, "nnz_P": int(qp.P.nnz), "rti": {"iterations": iterations,
                                                               "startup_iterations": startup,
                                                               "startup_tol": float(opts["startup_tol"]),
                                                               "rho_prox": float(opts["rho_prox"]),
                                                               "rti_max_iter": int(opts["rti_max_iter"]),
                                                               "rti_first_pass": int(opts["rti_first_pass"]),
                                                               "rti_step_budget": int(opts["rti_step_budget"]),
                                                               "rti_first_attempt_budget": int(opts["rti_first_attempt_budget"]),
                                                               "rti_max_qps": int(opts["rti_max_qps"]),
                                                               "rti_extra_tol": float(opts["rti_extra_tol"]),
                                                               "tangent": str(opts["tangent"]),
                                                               "budget": opts.budget()},
        "osqp_settings": {k: opts[k] for k in OSQP_SETTINGS},
        "sigma_r_uses_mu": bool(model.sensing_uses_xe), "real": real})
    for name, text in files.items():
        (out_dir / name).write_text(text)
    shutil.copyfile(cg.runtime_header(), out_dir / "pacgen_rt.h")
    return sorted(list(files) + [f"{cg_name}.c", "pacgen_rt.h"] + _osqp_sources(out_dir)
                  + sorted(str(p.relative_to(out_dir)) for p in (out_dir / "osqp").rglob("*.h")))


def _ifmt(a) -> str:
    a = np.asarray(a, dtype=int).ravel()
    return ", ".join(str(int(v)) for v in a) if a.size else "0"


def _backend_defines(prefix: str, qp: RtiQP, iterations: int, startup: int, opts, max_iterations: int) -> str:
    s = {k: opts[k] for k in OSQP_SETTINGS}
    soft = (f" * The rows of (9) and (8h) are softened with slacks s >= 0 and the exact penalty {qp.slack_penalty:g} sum(s);\n"
            f" * a step whose slacks exceed 1e-6 returns {prefix}_ITERATION_LIMIT.\n") if qp.nsl else ""
    return f"""#define {prefix}_NW {qp.nw}   /* decision vector of (8) */
#define {prefix}_NQP_VARS {qp.nz}   /* QP variables: the decision vector and {qp.nsl} slacks of (9)/(8h) */
#define {prefix}_NQP_ROWS {qp.m}   /* QP constraint rows: {qp.ng} linearized constraints + {qp.nz} bounds */
#define {prefix}_RTI_ITERATIONS {iterations}   /* default QPs per sampling time */
#define {prefix}_RTI_STARTUP_ITERATIONS {startup}   /* default bound on the QPs of the first solve after init/set_reference */
/* The start-up (from the terminal controller's rollout (13)) stops early at a QP solved to OSQP's tolerances
 * whose step ||z - z_bar||_inf is at most {float(opts['startup_tol']):g} (1 + ||z||_inf). */
#define {prefix}_RTI_MAX_ITERATIONS {max_iterations}   /* largest QP count per step (the ADMM budgets stay in int) */
/* After a lost plan (N failed steps in a row) a step runs {prefix}_RTI_ITERATIONS QPs from the terminal
 * controller's rollout instead, so that its time stays bounded. */
/* RTI QP (docs/rti.md): proximal weight rho_prox = {float(opts['rho_prox']):g} on ||z - z_bar||^2.
 * OSQP {_osqp_version()} settings, chosen by measurement (docs/rti.md): rho = {s['rho']:g} (fixed,
 * adaptive_rho = {int(bool(s['adaptive_rho']))}: no refactorization inside a solve), sigma = {s['sigma']:g},
 * alpha = {s['alpha']:g}, eps_abs = {s['eps_abs']:g}, eps_rel = {s['eps_rel']:g}, at most {s['max_iter']} ADMM
 * iterations per start-up QP and {int(opts['rti_max_iter'])} per QP of a warm-started RTI step, and
 * {int(opts['rti_step_budget'])} per QP for all attempts of one step together ({int(opts['rti_first_attempt_budget'])} for the first, with (8h)):
 * this bounds the step time. After the step's QPs, further QPs (each linearized at the last solution) while the
 * relative step ||z - z_bar||_inf / (1 + ||z||_inf) exceeds {float(opts['rti_extra_tol']):g}, up to {int(opts['rti_max_qps'])} QPs in the step, inside
 * the same budget (the rest of the step's after a first attempt that kept (8h)). Termination tested after every iteration for the first {int(opts['rti_first_pass'])} ADMM
 * iterations of an RTI QP, then every {s['check_termination']}; check_dualgap = 0, scaling = {s['scaling']}
 * (no re-equilibration at each matrix update), warm start from the shifted previous primal/dual.
{soft} * Statuses of the rti backend: {prefix}_OK when every QP of the step was solved to these tolerances (the
 * plan is then one real-time iteration of (8), which converges over the sampling times, not necessarily
 * its exact solution); {prefix}_ITERATION_LIMIT when a QP stopped at its cap with a primal residual below
 * {float(opts['rti_accept_prim_res']):g} (plan used); {prefix}_SOLVER_FAILED when a QP was infeasible or did not
 * converge (e.g. a linearization of the tightening (9) that is infeasible although (8) is feasible,
 * docs/rti.md), with the fallback input of the table below. */
struct {prefix}_workspace;
/* Set the QPs per sampling time and at start-up for this workspace, each in 1..{prefix}_RTI_MAX_ITERATIONS.
 * Returns {prefix}_OK, {prefix}_NULL_POINTER or {prefix}_INVALID_ARGUMENT (out of range, nothing changed). */
int {prefix}_rti_set_iterations(struct {prefix}_workspace *ws, int iterations, int startup_iterations);
/* Timing of the last {prefix}_solve, seconds, measured inside C: t[0] linearization (shift, re-simulation,
 * qpdata), t[1] matrix update (A values and KKT refactorization), t[2] vector update and warm start,
 * t[3] OSQP iterations; t[4] ADMM iterations summed over the QPs of the step. */
void {prefix}_rti_timing(const struct {prefix}_workspace *ws, {prefix}_real t[5]);
"""


def _osqp_version() -> str:
    import osqp

    return osqp.__version__


def _workspace_members(sizes: dict, qp: RtiQP, ocp: OCP, prefix: str, state_words: int) -> str:
    p = ocp.problem
    nav = max(1, len(qp.var_idx))
    r = f"{prefix}_real"
    return "\n".join([
        f"    const {r} *arg[{sizes['arg']}];  /* CasADi work arrays */",
        f"    {r} *res[{sizes['res']}];",
        f"    {prec.CASADI_INT} iw[{sizes['iw']}];",
        f"    {r} w[{sizes['w']}];",
        f"    {r} z[{qp.nz}], z_bar[{qp.nz}];  /* plan and linearization point: decision vector of (8), slacks */",
        f"    {r} y[{qp.m}], y_tmp[{qp.m}];  /* QP duals (warm start) */",
        f"    {r} q[{qp.nz}], l[{qp.m}], u[{qp.m}];  /* QP vectors */",
        f"    {r} A_var[{nav}];  /* the changing values of the QP matrix A */",
        f"    {r} p[{ocp.np_}];  /* OCP parameters (8i) */",
        f"    {r} useq[{p.horizon * p.nu}];  /* current plan u_0..u_(N-1) */",
        f"    {r} r_x[{p.nx}], r_u[{p.nu}], sigma_r[{p.ne * p.ne}];",
        f"    {r} qp_step;  /* relative step ||z - z_bar||_inf / (1 + ||z||_inf) of the last solved QP */",
        f"    {r} timing[5];  /* last solve: linearization, matrix update, vector update, OSQP, ADMM iterations */",
        f"    {r} z_lin[{qp.nz}], y_lin[{qp.m}];  /* this step's linearization point and duals (for the retry) */",
        "    int has_plan, steps_since, iterations, startup_iterations, fresh, relax, admm_budget;",
        "    int budget, budget_left;  /* the solve budget (P_set_budget) and what is left of it in this solve */",
        f"    int qp_detail;  /* why the last QP (or step attempt) was not solved: a {prefix}_DETAIL_* code */",
        f"    {prefix}_info info;",
        "    int osqp_bound;  /* the OSQP state below is filled (its KKT factorization succeeded) */",
        "    /* OSQP's solver state (<prefix>_osqp_state of osqp/, filled by P_init), 8-byte aligned: */",
        f"    union {{ double d; void *p; long long i; }} osqp_state[{state_words}];",
    ])
