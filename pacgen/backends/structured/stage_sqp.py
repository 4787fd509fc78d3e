"""The nlp backend on the structured stack (``solver = "stage"``, the default): an SQP of the OCP (8)
on the stage functions of pacgen.stages, each QP solved by the stage QP core ``pacgen_qp.h``.

CasADi generates every function and derivative, as stage functions generated once and called at
every stage (``<prefix>_st_stages.c``, N-free): the dynamics (8b)-(8d), the cost (21)-(22), the rows
(12), (8g) with the tightening (9), the terminal set (8h) and the Lagrangian Hessian blocks with the
blockwise convexification. The SQP loop is pacgen's C (templates/nlp_stage_glue.c): exact
convexified Hessian at the QP multipliers, the QP of docs/stages.md in the step, an l1
exact-penalty merit with a backtracking line search, convergence on the KKT residual of (8) and the
violation (docs/backends.md); the starts, the (8h)-relaxation, the fallback and the statuses of the sqpmethod
solver; the solve budget counts the QP core's interior-point iterations (one Riccati factorization
each). The whole-horizon sqpmethod grows with N in code, data and compile time; this controller's
code does not, only its data per stage.
"""

from __future__ import annotations

from pathlib import Path

from pacgen.backends import common as cg
from pacgen.backends.structured import solve_bound, stage_qp
from pacgen.design import Terminal
from pacgen.errors import SpecError
from pacgen.problem.spec import Problem

# The templates of this solver's part of the glue, in order (common.glue_source).
GLUE_TEMPLATES = ("stage_qp.c", "nlp_starts.c", "nlp_stage_glue.c")

# The nlp options this solver reads (the others configure CasADi's sqpmethod and are refused).
OPTIONS = ("solver", "budget", "max_iter", "convexify")
CONVEXIFY = ("blockwise", "blockwise-gn")

# The attempts of one solve at most (templates/nlp_stage_glue.c).
ATTEMPTS = 6

# The solve budget's unit: the QP core's interior-point iterations over every QP of one P_solve.
BUDGET_UNIT = "interior-point iterations of the QP core"

# Interior-point iterations of one QP at most (each one Riccati factorization: a bound in time).
QP_MAX_ITER = 50

# QPs of one SQP iteration at most: the QP warm, then cold where it is not solved, then the elastic one.
QPS_PER_ITERATION = 3


def default_budget(max_iter: int) -> int:
    """The default solve budget for ``max_iter`` SQP iterations per attempt: 2 max_iter QP_MAX_ITER.

    The first attempt of a solve may use half of the budget (templates/nlp_stage_glue.c), so this
    budget lets it run to its own SQP iteration limit with every QP at the QP core's iteration
    bound: what ends an attempt is the SQP's convergence or its iteration limit, never the budget.
    The rule follows from the solver's own limits, not from the problems it was measured on.
    """
    return 2 * max_iter * QP_MAX_ITER

# Convergence (templates/nlp_stage_glue.c): the l1 violation of (8) below "primal" and the KKT residual
# of (8) below "kkt", the relative QP step |d|_inf / (1 + |z|_inf) below "step" or the QP's predicted
# decrease of the cost below "decrease" (1 + |cost|); the violation also decides whether an early
# stop's point is used. "qp_comp" is the mean complementarity the QPs are solved to: a weakly active
# bound of multiplier lambda keeps a slack of about qp_comp / lambda, which leaves a stationarity
# residual of about |H| qp_comp / lambda, so qp_comp = kkt^2 keeps it below kkt for every multiplier
# above kkt (a smaller one is below kkt in the stationarity whatever its bound's slack). In float the
# Newton matrix bounds it: lambda / s of an O(1) multiplier at 1e9 is about what float's 7 digits
# factorize (the QP core raises its regularization beyond), so float keeps 1e-9 there. Float carries
# about 7 digits, and its QP core's other tolerances are 1e-4..1e-3.
TOLERANCES = {"double": {"step": 1e-8, "decrease": 1e-12, "kkt": 1e-9, "primal": 1e-7, "qp_comp": 1e-18},
              "float": {"step": 1e-5, "decrease": 1e-9, "kkt": 1e-5, "primal": 1e-4, "qp_comp": 1e-9}}


def check_options(options: dict) -> dict:
    """``options`` (nlp options with ``solver = "stage"``) when this solver reads every key.

    Raises
    ------
    SpecError
        For an sqpmethod-only key, or a ``convexify`` this solver does not have.
    """
    unused = sorted(set(options) - set(OPTIONS))
    if unused:
        raise SpecError("--solver", f"the stage solver does not use the nlp option(s) {unused}; "
                                    f"it reads {', '.join(OPTIONS)}")
    if options.get("convexify", "blockwise-gn") not in CONVEXIFY:
        raise SpecError("--solver", f"the stage solver's convexify is one of {', '.join(CONVEXIFY)}, "
                                    f"got {options['convexify']!r}")
    return options


def generate(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal, real: str, options: dict,
             defaults: dict, rules: cg.FallbackRules, budget_max: int) -> list:
    """Write the stage SQP controller's sources into ``out_dir`` (called by nlp.generate).

    ``options`` are the nlp overrides (checked by nlp.check_options), ``defaults`` nlp's option
    defaults, ``rules`` its fallback rules and ``budget_max`` the range of P_set_budget.
    """
    options = check_options(options)
    opts = {**{k: defaults[k] for k in OPTIONS}, **options}
    convexify, max_iter = opts["convexify"], int(opts["max_iter"])
    budget = int(options["budget"]) if "budget" in options else default_budget(max_iter)
    tol = TOLERANCES[real]
    b = stage_qp.setup(problem, out_dir, prefix, terminal, real, convexify)
    st, N = b.stages, problem.horizon
    r = f"{prefix}_real"
    # six attempts (two starts and the projected input, each with and without (8h)), each of at most
    # max_iter SQP iterations of two QPs (strict, elastic) and a line search, and its stage QPs at the
    # start point
    wcet = solve_bound.bound(b.dims, st.functions, b.funcs, real, budget,
                             ATTEMPTS * (QPS_PER_ITERATION * max_iter + 1), QP_MAX_ITER,
                             plans=2 * ATTEMPTS + 1, sqp_evaluations=solve_bound.LINE_SEARCH_TRIALS + 2,
                             memsize_bytes=b.qpmem)
    values = cg.common_values(problem, prefix, "nlp", "stage", real)
    values.update(
        thread_note=stage_qp.THREAD_NOTE,
        backend_defines=f"#define {prefix}_NW {b.ocp.nw}   /* NLP decision variables */\n"
                        f"#define {prefix}_NQP_STAGE {st.nxs}   /* stage state of the QP core: x, vech Sigma"
                        f"[, vech Sigma-hat] */\n"
                        f"#define {prefix}_QP_MEMORY_BYTES {b.qpmem}   /* the QP core's memory inside the "
                        f"workspace (pg_qp_memsize) */\n"
                        f"/* SQP on the stage functions and the stage QP core (docs/nlp.md): at most {max_iter} SQP "
                        f"iterations per attempt,\n * {QP_MAX_ITER} interior-point iterations per QP; "
                        f"{prefix}_info.iterations counts SQP iterations. */\n" + wcet.header_defines(prefix),
        workspace_members=stage_qp.workspace_members(b, [
            f"    {r} d[{(N + 1) * (st.nxs + problem.nu)}];  /* the QP's step, stage by stage */",
            f"    {r} z_try[{b.ocp.nw}];  /* the line search's trial point */",
            f"    {r} pi_qp[{N * st.nxs}], nu_qp[{max(1, N * st.nc + st.nc_N)}];  /* the QP's multipliers */",
            f"    {r} yb[{(N + 1) * (st.nxs + problem.nu)}], yb_qp[{(N + 1) * (st.nxs + problem.nu)}];"
            "  /* multipliers of the bounds: the iterate's, the QP's */",
            f"    {r} x_end[{problem.nx}];  /* the plan's predicted terminal state x_N */",
            f"    {r} pi_plan[{N * st.nxs}], nu_plan[{max(1, N * st.nc + st.nc_N)}];  /* and its multipliers */",
            "    int attempt_left, sqp_iterations;  /* this attempt's budget; its SQP iterations */",
        ]),
        budget=budget, budget_max=budget_max, budget_unit=BUDGET_UNIT,
        budget_scope="the QPs of every SQP iteration, start and relaxation; one Riccati factorization each")
    files = {f"{prefix}.h": cg.render("header.h", **values)}
    glue = dict(stage_qp.glue_values(b, values, rules, tol["primal"]), sqp_max_iter=max_iter,
                qp_max_iter=QP_MAX_ITER, step_tol="%.17g" % tol["step"],
                decrease_tol="%.17g" % tol["decrease"], kkt_tol="%.17g" % tol["kkt"],
                qp_comp_tol="%.17g" % tol["qp_comp"])
    files[f"{prefix}.c"] = cg.glue_source(GLUE_TEMPLATES, glue)
    return stage_qp.write(b, out_dir, files, values, "nlp", "stage", {
        "solver": "stage", "sqp_options": opts, "solve_bound": wcet.as_json(),
        "stage_sqp": {"max_iter": max_iter, "qp_max_iter": QP_MAX_ITER, "convexify": convexify, "budget": budget,
                      **{f"{k}_tol": v for k, v in tol.items()}}})
