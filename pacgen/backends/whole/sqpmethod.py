"""The nlp backend on the whole-problem stack (``solver = "sqpmethod"``): CasADi's SQP of the
OCP (8) generated for the whole horizon, with qrqp, plus data and thin glue.

What is generated: the CasADi functions (the SQP solver of the OCP (8), its KKT residual, the
dynamically feasible initial guess, the estimator (20), Sigma^r (22) and the sensing model
(19b)) in ``<prefix>_casadi.c``, and the glue ``<prefix>.c`` that holds the problem data and calls
them. What is not generated: the shared core ``pacgen_rt.h`` (checks, fallback, shifting, timing)
is copied unchanged from the package's ``c_runtime/``. Output is deterministic: no timestamps, floats ``%.17g``.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import casadi as ca
import numpy as np

from pacgen.backends import precision as prec
from pacgen.backends.common import (
    GEN_SILENCE,
    FallbackRules,
    casadi_source,
    common_values,
    fmt,
    glue_source,
    glue_values,
    has_simulator,
    main_values,
    problem_json,
    render,
    runtime_header,
    sim_source,
)
from pacgen.controllers import fallback
from pacgen.design import Terminal
from pacgen.errors import SolverError
from pacgen.ocp import OCP
from pacgen.problem.spec import Problem
from pacgen.stages import CONVEXIFY_MARGIN, convexify_blocks

# The templates of this solver's part of the glue, in order (common.glue_source).
GLUE_TEMPLATES = ("guess.c", "nlp_starts.c", "nlp_glue.c")

# CasADi's own options of sqpmethod and qrqp (keys of the nlp options that only this solver reads).
QPSOL_OPTIONS = {"print_iter": False, "print_header": False, "error_on_fail": False}
CASADI_DEFAULTS = {
    "qpsol": "qrqp", "qpsol_options": QPSOL_OPTIONS,
    "print_header": False, "print_iteration": False, "print_status": False, "print_time": False,
    "error_on_fail": False, "tol_pr": 1e-9, "tol_du": 1e-9, "min_step_size": 1e-16,
}

# The solve budget of this solver: KKT factorizations of qrqp (one per QP iteration, plus one per QP),
# summed over the QPs of every SQP iteration, start and relaxation of one P_solve. Each factorization
# is a fixed amount of work, so the count bounds the solve time (docs/robustness.md).
BUDGET_UNIT = "KKT factorizations of the QP solver"

# Single precision (`--float`): about 7 significant digits, so the SQP and pacgen's convergence
# check stop at what float can resolve rather than iterate on rounding noise.
FLOAT_SQP = {"tol_pr": 1e-5, "tol_du": 1e-5, "min_step_size": 1e-7,
             "qpsol_options": {**QPSOL_OPTIONS, "constr_viol_tol": 1e-6, "dual_inf_tol": 1e-6}}
TOLERANCES = {"double": {"primal": 1e-7, "kkt": 1e-6}, "float": {"primal": 1e-4, "kkt": 1e-3}}

# ----------------------------------------------------------------------------- CasADi functions


def sqp_options(defaults: dict, real: str = "double", overrides: dict | None = None) -> dict:
    """The options of CasADi's sqpmethod for one build: the nlp ``defaults`` (this solver's budget
    included), the float tolerances when ``real`` is "float", then the build's ``overrides``."""
    return {**defaults, **(FLOAT_SQP if real == "float" else {}), **(overrides or {})}


def lagrangian_hessian(ocp: OCP, convexify: str) -> ca.Function:
    """The positive definite Hessian the QP of each SQP step uses (sqpmethod's ``hess_lag``).

    Parameters
    ----------
    ocp : OCP
        The OCP (8); its cost (21)-(22) is exactly quadratic in the decision vector w.
    convexify : {"blockwise", "blockwise-gn", "gauss-newton"}
        "blockwise": the exact Hessian of the Lagrangian lam_f f + lam_g' g; every diagonal block
        (connected component of its sparsity) that depends on (w, p, lam) is kept where all pivots
        of its L D L^T factorization are >= CONVEXIFY_MARGIN, else its diagonal is raised by its
        Gershgorin bound so that every eigenvalue is >= CONVEXIFY_MARGIN; a constant block (the
        cost alone) is checked once here. "blockwise-gn": a block that is not positive definite is
        replaced by its block of the cost's Hessian plus CONVEXIFY_MARGIN I. "gauss-newton": the
        constant Hessian of the cost, with
        CONVEXIFY_MARGIN on the diagonal of the variables the cost does not contain.

    Returns
    -------
    casadi.Function
        (w, p, lam_f, lam_g) -> H, symmetric, with the whole diagonal in its sparsity.
    """
    w, prm = ocp.w_sym, ocp.p_sym
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ocp.g_sym.shape[0])
    nw, margin = ocp.nw, CONVEXIFY_MARGIN
    H_cost = np.array(ca.evalf(ca.hessian(ocp.f_sym, w)[0]))   # constant: the cost is quadratic in w
    if convexify == "gauss-newton":
        Hc = ca.sparsify(ca.DM(H_cost))
        zero = np.diag(H_cost) == 0     # variables the cost does not contain (Sigma-hat of (8c))
        H = lam_f * Hc + ca.DM(ca.Sparsity.diag(nw), np.where(zero, margin, 0.0))
        return ca.Function("hess_gauss_newton", [w, prm, lam_f, lam_g],
                           [ca.project(H, Hc.sparsity() + ca.Sparsity.diag(nw))])
    H = ca.hessian(lam_f * ocp.f_sym + ca.dot(lam_g, ocp.g_sym), w)[0]
    pattern = H.sparsity() + ca.Sparsity.diag(nw)
    symbols = ca.vertcat(w, prm, lam_f, lam_g)
    H = convexify_blocks(ca.project(H, pattern), H_cost, symbols, convexify, ocp.stage_calls,
                         lambda B: _constant_block(B, symbols, ocp))
    return ca.Function("hess_blockwise", [w, prm, lam_f, lam_g], [ca.project(H, pattern)])


def _constant_block(B, symbols, ocp: OCP) -> np.ndarray:
    """The value of a block that does not depend on ``symbols``.

    Evaluated at the nominal point of the spec (its x0, estimate and reference, the terminal
    controller's rollout, unit multipliers) rather than by ``evalf``: with ``stage_calls`` a
    constant entry can still be written as a call of the covariance step, which needs finite
    arguments.

    Raises
    ------
    SolverError
        When the value is not finite.
    """
    w, prm = ocp.nominal_point()
    point = np.concatenate([w, prm, [1.0], np.ones(ocp.g_sym.shape[0])])
    value = np.array(ca.Function("block", [symbols], [B])(point))
    if not np.all(np.isfinite(value)):
        raise SolverError("a constant block of the Lagrangian Hessian is not finite at the nominal point")
    return value


def _nlpsol_options(ocp: OCP, real: str, overrides: dict | None, defaults: dict) -> dict:
    """sqp_options translated for CasADi: pacgen's ``convexify`` becomes a hess_lag function or
    CasADi's convexify_strategy."""
    opts = sqp_options(defaults, real, overrides)
    opts.pop("budget")   # enforced by the patched generated code (_patch_qp_budget) and the glue
    opts.pop("solver")
    convexify = opts.pop("convexify")
    if convexify in ("blockwise", "blockwise-gn", "gauss-newton"):
        opts["convexify_strategy"] = "none"
        opts["hess_lag"] = lagrangian_hessian(ocp, convexify)
        opts.pop("max_iter_eig", None)
    else:
        opts["convexify_strategy"] = convexify
    return opts


def casadi_functions(ocp: OCP, prefix: str, real: str, overrides: dict | None, defaults: dict) -> dict:
    """All CasADi functions the C glue calls, keyed by their C name (``defaults``: the nlp options)."""
    p, model = ocp.problem, ocp.model
    w, prm = ocp.w_sym, ocp.p_sym
    nlp = ca.nlpsol(f"{prefix}_cs_nlp", "sqpmethod", ocp.nlp, _nlpsol_options(ocp, real, overrides, defaults))
    lam_x, lam_g = ca.SX.sym("lam_x", ocp.nw), ca.SX.sym("lam_g", ocp.g_sym.shape[0])
    lag = ocp.f_sym + ca.dot(lam_g, ocp.g_sym) + ca.dot(lam_x, w)   # CasADi's multiplier sign convention
    kkt = ca.Function(f"{prefix}_cs_kkt", [w, prm, lam_x, lam_g], [ca.gradient(lag, w), ca.gradient(ocp.f_sym, w)])
    useq = ca.SX.sym("useq", p.horizon * p.nu)
    guess = ca.Function(f"{prefix}_cs_guess", [useq, prm], [ocp.rollout_expr(useq, prm)])
    x, u, y = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu), ca.SX.sym("y", p.nye)
    mu, Sigma = ca.SX.sym("mu", p.ne), ca.SX.sym("Sigma", p.ne, p.ne)
    est = model.estimator
    estimator = ca.Function(f"{prefix}_cs_estimator", [x, u, y, mu, Sigma], est(x, u, y, mu, Sigma))
    xe = ca.SX.sym("xe", p.ne)
    sensing = ca.Function(f"{prefix}_cs_sensing", [x, u, xe], model.sensing(x, u, xe))
    return {"nlp": nlp, "kkt": kkt, "guess": guess, "estimator": estimator,
            "sigma_ref": model.sigma_ref_function(f"{prefix}_cs_sigma_ref"), "sensing": sensing,
            "stage1": fallback.first_stage_function(ocp, f"{prefix}_cs_stage1")}


# ----------------------------------------------------------------------------- files


def workspace_members(sizes: dict, ocp: OCP, prefix: str) -> str:
    p = ocp.problem
    ng = ocp.g_sym.shape[0]
    r = f"{prefix}_real"
    lines = [
        f"    const {r} *arg[{sizes['arg']}];  /* CasADi work arrays */",
        f"    {r} *res[{sizes['res']}];",
        f"    {prec.CASADI_INT} iw[{sizes['iw']}];",
        f"    {r} w[{sizes['w']}];",
        f"    {r} z[{ocp.nw}], z0[{ocp.nw}], lam_x[{ocp.nw}], grad[{ocp.nw}], grad_f[{ocp.nw}];  /* decision vector, multipliers */",
        f"    {r} g[{ng}], lam_g[{ng}];",
        f"    {r} p[{ocp.np_}];  /* OCP parameters (8i) */",
        f"    {r} useq[{p.horizon * p.nu}];  /* last successful plan u_0..u_(N-1) */",
        f"    {r} x_end[{p.nx}];  /* its predicted terminal state x_N */",
        f"    {r} f;",
        f"    {r} r_x[{p.nx}], r_u[{p.nu}], sigma_r[{p.ne * p.ne}];",
        "    int has_plan, steps_since, sqp_ret;",
        "    int budget;  /* the solve budget (P_set_budget) */",
        f"    {prefix}_info info;",
    ]
    return "\n".join(lines)


def generate(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal, real: str, options: dict,
             defaults: dict, rules: FallbackRules, budget_max: int) -> list:
    """Write the sqpmethod controller's sources into ``out_dir`` (called by nlp.generate).

    ``options`` are the nlp overrides (checked by nlp.check_options), ``defaults`` the nlp option
    defaults with this solver's budget, ``rules`` the nlp backend's fallback rules and
    ``budget_max`` the range of P_set_budget. Returns the written file names, sorted.
    """
    # calls in double only: a float build of the calls took a different SQP path (docs/embedded.md)
    ocp = OCP(problem, terminal, stage_calls=real == "double")
    funcs = casadi_functions(ocp, prefix, real, options, defaults)
    out_dir.mkdir(parents=True, exist_ok=True)
    cg_name = f"{prefix}_casadi"
    casadi_source([funcs[key] for key in ("nlp", "kkt", "guess", "estimator", "sigma_ref", "sensing", "stage1")],
                  out_dir, cg_name, real)
    _patch_iteration_counter(out_dir / f"{cg_name}.c", cg_name)
    _patch_sqp_exit(out_dir / f"{cg_name}.c", cg_name)
    _patch_qp_budget(out_dir / f"{cg_name}.c", cg_name)
    if real == "float":   # after the patches: their text gets float math and literals too
        cs_path = out_dir / f"{cg_name}.c"
        cs_path.write_text(prec.float_math(cs_path.read_text()))
    sizes = {k: max(1, max(int(getattr(f, f"sz_{k}")()) for f in funcs.values()))
             for k in ("arg", "res", "iw", "w")}
    p = problem
    values = common_values(problem, prefix, "nlp", "sqpmethod", real)
    values.update(
        thread_note="one workspace per thread is not enough: the CasADi-generated SQP keeps per-library "
                    "solver memory, so call the functions of one library from one thread at a time.",
        backend_defines=f"#define {prefix}_NW {ocp.nw}   /* NLP decision variables */\n"
                        f"#define {prefix}_NG {ocp.g_sym.shape[0]}   /* NLP constraints */\n",
        workspace_members=workspace_members(sizes, ocp, prefix),
        budget=sqp_options(defaults, real, options)["budget"], budget_max=budget_max, budget_unit=BUDGET_UNIT,
        budget_scope="the QPs of every SQP iteration, start and relaxation; one per QP iteration and one per QP")
    files = {f"{prefix}.h": render("header.h", **values)}
    glue = dict(values, **glue_values(p, terminal, ocp, prefix, funcs, rules),
                lbw=fmt(ocp.lbw), ubw=fmt(ocp.ubw), lbg=fmt(ocp.lbg), ubg=fmt(ocp.ubg),
                ubg_relaxed=fmt(ocp.ubg_relaxed), primal_tol="%g" % TOLERANCES[real]["primal"],
                kkt_tol="%g" % TOLERANCES[real]["kkt"], **{f"sqp_exit_{k}": v for k, v in SQP_EXIT.items()})
    files[f"{prefix}.c"] = glue_source(GLUE_TEMPLATES, glue)
    own = [f"{prefix}.c"]
    if has_simulator(real):
        sim_name, files[sim_name] = sim_source(problem, prefix, values)
        own.append(sim_name)
    build_vals = dict(values, own_sources=" ".join(own), gen_sources=f"{cg_name}.c",
                      generated_list=f"{cg_name}.c", gen_silence=" ".join(GEN_SILENCE),
                      gen_silence_cmake=";".join(GEN_SILENCE), extra_include="", cmake_include="")
    files["Makefile"] = render("Makefile", **build_vals)
    files["CMakeLists.txt"] = render("CMakeLists.txt", **build_vals)
    files["main.c"] = render("main.c", **values, **main_values(problem, prefix))
    files["problem.json"] = problem_json(problem, terminal, "nlp", "sqpmethod", {
        "prefix": prefix, "nw": ocp.nw, "ng": int(ocp.g_sym.shape[0]), "np": ocp.np_,
        "sqp_options": sqp_options(defaults, real, options), "sigma_r_uses_mu": bool(ocp.model.sensing_uses_xe), "real": real})
    for name, text in files.items():
        (out_dir / name).write_text(text)
    shutil.copyfile(runtime_header(), out_dir / "pacgen_rt.h")
    return sorted(list(files) + [f"{cg_name}.c", "pacgen_rt.h"])


def _patch_iteration_counter(path: Path, cg_name: str) -> None:
    """Expose the SQP iteration count: CasADi keeps it in a local variable of the generated solver.

    One hidden, prefixed counter is added; the build fails loudly if CasADi's code changes shape.
    """
    text = path.read_text()
    anchor, hook = "\n    iter_count++;\n", f"\n    iter_count++;\n    {cg_name}_sqp_iterations = iter_count;\n"
    decl_anchor = f"#ifndef casadi_int\n#define casadi_int {prec.CASADI_INT}\n#endif\n"
    if text.count(anchor) != 1 or text.count(decl_anchor) != 1:
        raise SolverError(f"unexpected CasADi output in {path.name}: cannot attach the iteration counter")
    text = text.replace(anchor, hook).replace(
        decl_anchor, decl_anchor + f"\n/* pacgen: SQP iteration count of the last solve */\n"
                                   f"casadi_int {cg_name}_sqp_iterations = 0;\n")
    path.write_text(text)


# Why the generated SQP stopped, recorded by _patch_sqp_exit in <prefix>_casadi_sqp_exit (the glue
# maps it to a pacgen.controllers.status detail): "inside" is the value while it runs, so it remains when the
# SQP returned from inside its loop (a failed function evaluation).
SQP_EXIT = {"inside": 0, "converged": 1, "iteration_limit": 2, "small_step": 3, "convexify": 4}

_SQP_BREAK = re.compile(r"^(?P<indent>[ \t]*)if \((?P<cond>iter_count >= [^\n]*)\) break;$", re.M)

_SQP_CONVEXIFY = re.compile(r"^(?P<indent>[ \t]*)if \((?P<call>casadi_convexify_eval\([^\n]*\))\) return 1;$", re.M)

_SQP_QP = re.compile(r"^(?P<indent>[ \t]*)ret = (?P<call>casadi_f\d+\(d->arg, d->res, d->iw, d->w, 0\));\n"
                     r"(?P=indent)if \(ret == -1000\) return -1000;$", re.M)



def _patch_sqp_exit(path: Path, cg_name: str) -> None:
    """Expose why the generated SQP stopped: CasADi's generated sqpmethod returns 0 for every way out
    of its loop (converged, iteration limit, small step) and ignores its QP's return flag.

    Two prefixed counters are added: ``<cg>_sqp_exit`` (SQP_EXIT, set at each exit of the loop) and
    ``<cg>_sqp_qp_flag`` (the return flag of the last QP). The build fails loudly if CasADi's code
    changes shape.
    """
    text = path.read_text()
    exit_var, flag_var = f"{cg_name}_sqp_exit", f"{cg_name}_sqp_qp_flag"
    breaks = list(_SQP_BREAK.finditer(text))
    kinds = ["converged" if "pr_inf" in m["cond"] else "small_step" if "dx_norminf" in m["cond"] else "iteration_limit"
             for m in breaks]
    qp = list(_SQP_QP.finditer(text))
    convexify = list(_SQP_CONVEXIFY.finditer(text))
    anchor = f"casadi_int {cg_name}_sqp_iterations = 0;\n"
    if sorted(kinds) != ["converged", "iteration_limit", "small_step"] or len(qp) != 1 or len(convexify) > 1 \
            or text.count(anchor) != 1:
        raise SolverError(f"unexpected CasADi output in {path.name}: cannot attach the SQP exit flags")

    def on_break(m):
        kind = "converged" if "pr_inf" in m["cond"] else "small_step" if "dx_norminf" in m["cond"] else "iteration_limit"
        return f"{m['indent']}if ({m['cond']}) {{ {exit_var} = {SQP_EXIT[kind]}; break; }}"

    text = _SQP_BREAK.sub(on_break, text)
    text = _SQP_CONVEXIFY.sub(lambda m: f"{m['indent']}if ({m['call']}) {{ {exit_var} = {SQP_EXIT['convexify']}; "
                                        f"return 1; }}", text)
    text = _SQP_QP.sub(lambda m: f"{m['indent']}ret = {m['call']};\n{m['indent']}{flag_var} = ret;\n"
                                 f"{m['indent']}if (ret == -1000) return -1000;", text)
    text = text.replace(anchor, anchor + f"/* pacgen: why the last SQP stopped, and the return flag of its last QP */\n"
                                         f"casadi_int {exit_var} = 0;\ncasadi_int {flag_var} = 0;\n")
    path.write_text(text)



_QP_MAX_ITER = re.compile(r"^(?P<indent>[ \t]*)p\.max_iter = (?P<n>\d+);$", re.M)


def _patch_qp_budget(path: Path, cg_name: str) -> None:
    """Bound the work of one P_solve: CasADi's generated SQP limits the SQP iterations of one run and
    the iterations of each QP, not their sum over the runs of a solve.

    Two prefixed counters are added: ``<cg>_qp_budget``, the KKT factorizations the rest of the solve
    may use (set by the glue from P_set_budget), and ``<cg>_qp_factorizations``, those used. Each QP
    may iterate at most budget - 1 times (qrqp factorizes once per iteration and once at its start)
    and the SQP stops as at its iteration limit once the budget is spent. The build fails loudly if
    CasADi's code changes shape.
    """
    text = path.read_text()
    budget, used, exit_var = f"{cg_name}_qp_budget", f"{cg_name}_qp_factorizations", f"{cg_name}_sqp_exit"
    anchor = f"casadi_int {cg_name}_sqp_iterations = 0;\n"
    after_qp = "  d_qp.iter_count = d.iter;\n"
    limit = re.compile(r"if \((?P<cond>iter_count >= \d+)\) \{ " + re.escape(exit_var) + f" = {SQP_EXIT['iteration_limit']};")
    if len(_QP_MAX_ITER.findall(text)) != 1 or text.count(after_qp) != 1 or len(limit.findall(text)) != 1 \
            or text.count(anchor) != 1:
        raise SolverError(f"unexpected CasADi output in {path.name}: cannot attach the solve budget")
    text = _QP_MAX_ITER.sub(lambda m: f"{m['indent']}p.max_iter = {budget} - 1 < {m['n']} ? {budget} - 1 : {m['n']};\n"
                                      f"{m['indent']}if (p.max_iter < 0) p.max_iter = 0;", text)
    text = text.replace(after_qp, after_qp + f"  {used} += d.iter + 1;\n  {budget} -= d.iter + 1;\n")
    text = limit.sub(lambda m: f"if ({m['cond']} || {budget} <= 0) {{ {exit_var} = {SQP_EXIT['iteration_limit']};", text)
    text = text.replace(anchor, anchor + f"/* pacgen: KKT factorizations left to this solve, and used by it */\n"
                                         f"casadi_int {budget} = 0;\ncasadi_int {used} = 0;\n")
    path.write_text(text)
