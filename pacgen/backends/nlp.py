"""C code generation for the exact-NLP backend: CasADi functions + data + thin glue.

What is generated: the CasADi functions (the SQP solver of the OCP (8), its KKT residual, the
dynamically feasible initial guess, the estimator (20), Sigma^r (22) and the sensing model
(19b)) in ``<prefix>_casadi.c``, and the glue ``<prefix>.c`` that holds the problem data and calls
them. What is not generated: the shared core ``pacgen_rt.h`` (checks, fallback, shifting, timing)
is copied unchanged from the package's ``c_runtime/``. Output is deterministic: no timestamps, floats ``%.17g``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import casadi as ca

from pacgen.backends.common import (
    GEN_SILENCE,
    check_sigma_ref,
    common_values,
    conversion_buffer,
    fallback_source,
    fmt,
    glue_source,
    io_sizes,
    main_values,
    problem_json,
    render,
    runtime_header,
    sigma_ref_function,
    status_cases,
)
from pacgen.controllers import fallback
from pacgen.design import Terminal
from pacgen.design import terminal as design_terminal
from pacgen.errors import SolverError
from pacgen.ocp import OCP
from pacgen.problem.spec import Problem

SQP_OPTIONS = {
    "qpsol": "qrqp",
    "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
    "print_header": False, "print_iteration": False, "print_status": False, "print_time": False,
    "error_on_fail": False, "max_iter": 100, "tol_pr": 1e-9, "tol_du": 1e-9, "min_step_size": 1e-16,
    "convexify_strategy": "eigen-clip",
}
# Single precision (`--float`): about 7 significant digits, so the SQP and pacgen's convergence
# check stop at what float can resolve (chosen so that paper_input converges at every step).
FLOAT_SQP = {"tol_pr": 1e-5, "tol_du": 1e-5, "min_step_size": 1e-7,
             "qpsol_options": {**SQP_OPTIONS["qpsol_options"], "constr_viol_tol": 1e-6, "dual_inf_tol": 1e-6}}
TOLERANCES = {"double": {"primal": 1e-7, "kkt": 1e-6}, "float": {"primal": 1e-4, "kkt": 1e-3}}


# ----------------------------------------------------------------------------- CasADi functions


def sqp_options(real: str = "double") -> dict:
    return {**SQP_OPTIONS, **(FLOAT_SQP if real == "float" else {})}


def casadi_functions(ocp: OCP, prefix: str, real: str = "double") -> dict:
    """All CasADi functions the C glue calls, keyed by their C name."""
    p, model = ocp.problem, ocp.model
    w, prm = ocp.w_sym, ocp.p_sym
    nlp = ca.nlpsol(f"{prefix}_cs_nlp", "sqpmethod", ocp.nlp, sqp_options(real))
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
            "sigma_ref": sigma_ref_function(model, f"{prefix}_cs_sigma_ref"), "sensing": sensing,
            "stage1": fallback.first_stage_function(ocp, f"{prefix}_cs_stage1")}


# ----------------------------------------------------------------------------- files


def workspace_members(sizes: dict, ocp: OCP, P: str, real: str = "double") -> str:
    p = ocp.problem
    ng = ocp.g_sym.shape[0]
    lines = [
        f"    const double *arg[{sizes['arg']}];  /* CasADi work arrays */",
        f"    double *res[{sizes['res']}];",
        f"    long long iw[{sizes['iw']}];",
        f"    {real} w[{sizes['w']}];  /* CasADi work ({real}) */",
        f"    {real} buf[{sizes['buf']}];  /* {real} copies of a CasADi call's arguments and results */",
        f"    double z[{ocp.nw}], z0[{ocp.nw}], lam_x[{ocp.nw}], grad[{ocp.nw}], grad_f[{ocp.nw}];  /* decision vector, multipliers */",
        f"    double g[{ng}], lam_g[{ng}];",
        f"    double p[{ocp.np_}];  /* OCP parameters (8i) */",
        f"    double useq[{p.horizon * p.nu}];  /* last successful plan u_0..u_(N-1) */",
        f"    double x_end[{p.nx}];  /* its predicted terminal state x_N */",
        "    double f;",
        f"    double r_x[{p.nx}], r_u[{p.nu}], sigma_r[{p.ne * p.ne}];",
        "    int has_plan, steps_since;",
        f"    {P}_info info;",
    ]
    return "\n".join(lines)


def generate(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal | None = None,
             precision: str = "double") -> list:
    """Write the nlp backend's sources into ``out_dir``.

    Parameters
    ----------
    problem, out_dir, prefix, terminal
        The problem, the output folder, the C symbol prefix and the terminal ingredients
        (designed when None).
    precision : {"double", "float"}
        The arithmetic of the CasADi functions; the API stays double.

    Returns
    -------
    list of str
        The written file names, sorted.
    """
    real = precision
    terminal = terminal or design_terminal(problem)
    ocp = OCP(problem, terminal)
    funcs = casadi_functions(ocp, prefix, real)
    check_sigma_ref(ocp.model, funcs["sigma_ref"])
    out_dir.mkdir(parents=True, exist_ok=True)
    cg_name = f"{prefix}_casadi"
    cg = ca.CodeGenerator(f"{cg_name}.c", {"with_header": False, "casadi_real": real})
    for key in ("nlp", "kkt", "guess", "estimator", "sigma_ref", "sensing", "stage1"):
        cg.add(funcs[key])
    cg.generate(str(out_dir) + "/")
    _patch_iteration_counter(out_dir / f"{cg_name}.c", cg_name)
    sizes = {k: max(1, max(int(getattr(f, f"sz_{k}")()) for f in funcs.values()))
             for k in ("arg", "res", "iw", "w")}
    sizes["buf"] = conversion_buffer(funcs)
    sens = funcs["sensing"]
    p = problem
    values = common_values(problem, prefix, "nlp")
    values.update(
        ws_kib="%.1f" % (8 * (sizes["w"] + sizes["iw"] + 6 * ocp.nw) / 1024),
        thread_note="the CasADi-generated SQP keeps per-library solver memory, so call the "
                    "functions of one library from one thread at a time.",
        backend_defines=f"#define {prefix}_NW {ocp.nw}   /* NLP decision variables */\n"
                        f"#define {prefix}_NG {ocp.g_sym.shape[0]}   /* NLP constraints */\n",
        workspace_members=workspace_members(sizes, ocp, prefix, real))
    files = {f"{prefix}.h": render("header.h", **values)}
    glue = dict(values, ns=ocp.ns, nw=ocp.nw, ng=ocp.g_sym.shape[0], np=ocp.np_,
                lbw=fmt(ocp.lbw), ubw=fmt(ocp.ubw), lbg=fmt(ocp.lbg), ubg=fmt(ocp.ubg),
                ubg_relaxed=fmt(ocp.ubg_relaxed), nt=ocp.n_terminal,
                K_f=fmt(terminal.K_f), F_f=fmt(terminal.F_f), A=fmt(p.A), B=fmt(p.B),
                u_min=fmt(p.u_min), u_max=fmt(p.u_max), r_x=fmt(p.r_x), r_u=fmt(p.r_u),
                sigma_r_uses_mu=int(ocp.model.sensing_uses_xe), status_cases=status_cases(),
                sensing_sz_arg=max(1, sens.sz_arg()), sensing_sz_res=max(1, sens.sz_res()),
                sensing_sz_iw=max(1, sens.sz_iw()), sensing_sz_w=max(1, sens.sz_w()),
                real=real, io_sizes=io_sizes({k: funcs[k] for k in ("nlp", "kkt", "guess", "sigma_ref", "stage1")}),
                fallback=fallback_source(funcs["stage1"], prefix, f"call({prefix}_cs_stage1, IO_stage1, ws)"),
                primal_tol="%g" % TOLERANCES[real]["primal"],
                kkt_tol="%g" % TOLERANCES[real]["kkt"])
    files[f"{prefix}.c"] = glue_source("nlp_glue.c", glue)
    build_vals = dict(values, own_sources=f"{prefix}.c", gen_sources=f"{cg_name}.c",
                      generated_list=f"{cg_name}.c", gen_silence=" ".join(GEN_SILENCE),
                      gen_silence_cmake=";".join(GEN_SILENCE), extra_include="", cmake_include="")
    files["Makefile"] = render("Makefile", **build_vals)
    files["CMakeLists.txt"] = render("CMakeLists.txt", **build_vals)
    files["main.c"] = render("main.c", **values, **main_values(problem))
    files["problem.json"] = problem_json(problem, terminal, "nlp", {
        "prefix": prefix, "nw": ocp.nw, "ng": int(ocp.g_sym.shape[0]), "np": ocp.np_,
        "sqp_options": sqp_options(real), "sigma_r_uses_mu": bool(ocp.model.sensing_uses_xe), "real": real})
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
    decl_anchor = "#ifndef casadi_int\n#define casadi_int long long int\n#endif\n"
    if text.count(anchor) != 1 or text.count(decl_anchor) != 1:
        raise SolverError(f"unexpected CasADi output in {path.name}: cannot attach the iteration counter")
    text = text.replace(anchor, hook).replace(
        decl_anchor, decl_anchor + f"\n/* pacgen: SQP iteration count of the last solve */\n"
                                   f"casadi_int {cg_name}_sqp_iterations = 0;\n")
    path.write_text(text)
