"""The rti backend on the structured stack (``qp = "riccati"``, the default): the real-time iteration
on the stage functions of pacgen.stages and the stage-structured QP core ``pacgen_qp.h``.

One sampling time: the linearization point z_bar is the previous plan shifted by one stage
(terminal controller (13) appended) or, at start-up, the terminal controller's rollout, both
re-simulated through (8b)-(8d) from the measured state; every stage k evaluates the same
generated stage functions at (s_k, u_k, p_k) and fills the stage QP of docs/stages.md in the
step d_k = z_k - z_bar_k (ds_0 = 0): H_k the convexified Lagrangian Hessian of the stage at the
last QP's multipliers plus the proximal weight rho_prox I (RICCATI_DEFAULTS' unless set), g_k the cost gradient,
[A_k B_k] and b_k = F(s_k, u_k) - s_{k+1} of the dynamics, the bounds (12) and the covariance floor
less z_bar_k, the rows (12), (8g) with (9) and, at stage N, the terminal set (8h). The QP core's
interior point solves it under an iteration bound, from d = 0 and the last QP's multipliers (an RTI
QP's active set is nearly the last one's, so this warm start saves most interior-point
iterations); z_bar + d is the plan. The stage functions'
C (``<prefix>_st_stages.c``) does not depend on N; the controller's data per stage does.
Hand-written loop: templates/rti_riccati_glue.c.
"""

from __future__ import annotations

from pathlib import Path

from pacgen.backends import common as cg
from pacgen.backends.structured import solve_bound, stage_qp
from pacgen.design import Terminal
from pacgen.problem.spec import Problem

# The templates of this backend's part of the glue, in order (common.glue_source).
GLUE_TEMPLATES = ("rti_common.c", "stage_qp.c", "rti_riccati_glue.c")

# QP core per-solve iteration bound and the solve budget in interior-point iterations (P_set_budget);
# "budget" of rti.DEFAULTS counts ADMM iterations, so a riccati build without --budget uses this.
# The proximal weight of a riccati build without rho_prox set: the interior point solves each QP
# exactly, so the weight is only there to keep the stage QPs strictly convex, and a weight as small
# as this one lets each QP take (nearly) the full SQP step of (8) instead of a damped one, so that
# fewer QPs reach the start-up's tolerance and the further QPs' threshold (docs/rti.md).
RICCATI_DEFAULTS = {"riccati_max_iter": 40, "riccati_rho_prox": 0.003}

# The solve budget's unit: the QP core's interior-point iterations over every QP of one P_solve.
BUDGET_UNIT = "interior-point iterations of the QP core"


def generate(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal, opts, real: str,
             rules: cg.FallbackRules, budget_max: int, max_iterations: int) -> list:
    """Write the riccati rti controller's sources into ``out_dir`` (called by rti.generate).

    ``opts`` are the rti options (RtiOptions, the float defaults already applied), ``rules`` the rti
    backend's fallback rules, ``budget_max`` the range of P_set_budget and ``max_iterations`` the
    largest QP count per step.
    """
    b = stage_qp.setup(problem, out_dir, prefix, terminal, real)
    stages = b.stages
    over = dict(opts.overrides)
    iterations, startup = int(opts["iterations"]), int(opts["startup_iterations"])
    rho = float(opts["rho_prox"]) if "rho_prox" in over else RICCATI_DEFAULTS["riccati_rho_prox"]
    budget = opts.budget()
    startup_tol = float(opts["startup_tol"])
    max_iter = RICCATI_DEFAULTS["riccati_max_iter"]
    wcet = solve_bound.bound(b.dims, stages.functions, b.funcs, real, budget,
                             max_qps(iterations, startup, int(opts["rti_max_qps"])), max_iter, plans=3,
                             memsize_bytes=b.qpmem)
    values = cg.common_values(problem, prefix, "rti", "riccati", real)
    values.update(
        thread_note=stage_qp.THREAD_NOTE,
        backend_defines=_backend_defines(prefix, stages.nxs, stages.nc, stages.nc_N, b.qpmem, iterations, startup,
                                         rho, max_iter, startup_tol, max_iterations) + wcet.header_defines(prefix),
        workspace_members=stage_qp.workspace_members(b, _own_members(b)),
        budget=budget, budget_max=budget_max, budget_unit=BUDGET_UNIT,
        budget_scope="every QP: start-up, with and without (8h), recovery")
    files = {f"{prefix}.h": cg.render("header.h", **values)}
    glue = dict(stage_qp.glue_values(b, values, rules, float(opts["rti_accept_prim_res"])),
                rho_prox="%.17g" % rho, max_iter=max_iter, startup_tol="%.17g" % startup_tol,
                max_qps=int(opts["rti_max_qps"]), extra_tol="%.17g" % float(opts["rti_extra_tol"]))
    files[f"{prefix}.c"] = cg.glue_source(GLUE_TEMPLATES, glue)
    return stage_qp.write(b, out_dir, files, values, "rti", "riccati", {
        "qp": "riccati", "solve_bound": wcet.as_json(),
        "rti": {"iterations": iterations, "startup_iterations": startup, "startup_tol": startup_tol,
                "rho_prox": rho, "qp_max_iter": max_iter, "budget": budget, "qp": "riccati",
                "rti_max_qps": int(opts["rti_max_qps"]), "rti_extra_tol": float(opts["rti_extra_tol"])}})


def max_qps(iterations: int, startup: int, most: int) -> int:
    """The QP solves one solve can start (templates/rti_common.c, rti_riccati_glue.c): the start-up's
    QPs with and without (8h) and the elastic QP; or a step's with and without (8h), the recovery's
    RECOVERY_QPS, the elastic QP and the further QPs up to ``most`` in the step. Every strict QP
    counts twice (its cold retry), an elastic one once (always cold)."""
    recovery = 5
    further = max(0, most - min(iterations, recovery))
    return 1 + max(4 * startup, 4 * iterations + 2 * recovery + 2 * further)


def _backend_defines(prefix: str, nxs: int, nc: int, nc_n: int, qpmem: int, iterations: int, startup: int,
                     rho: float, max_iter: int, startup_tol: float, max_iterations: int) -> str:
    return f"""#define {prefix}_NQP_STAGE {nxs}   /* stage state of the QP core: x, vech Sigma[, vech Sigma-hat] */
#define {prefix}_QP_MEMORY_BYTES {qpmem}   /* the QP core's memory inside the workspace (pg_qp_memsize) */
#define {prefix}_RTI_ITERATIONS {iterations}   /* default QPs per sampling time */
#define {prefix}_RTI_STARTUP_ITERATIONS {startup}   /* largest QP count of the first solve after init/set_reference */
#define {prefix}_RTI_MAX_ITERATIONS {max_iterations}   /* largest QP count per step */
/* RTI on the stage-structured QP core (docs/rti.md, "The Riccati QP"): per QP, the stage functions at
 * every stage, the convexified Lagrangian Hessian at the last QP's multipliers plus rho_prox = {rho:g} I,
 * {nc} rows per stage ({nc_n} at stage N, the terminal set (8h) last), at most {max_iter} interior-point
 * iterations. The start-up QPs stop early once a step changes the plan by less than {startup_tol:g} (relative).
 * Statuses: {prefix}_OK when every QP was solved to the core's tolerances; {prefix}_ITERATION_LIMIT when a QP
 * stopped at its bound with feasibility residuals within the acceptance tolerance (plan used), or when
 * every strict QP set failed and the elastic QPs' plan violates the linearized rows (detail SLACK_USED;
 * its first input within the bounds (12)); {prefix}_SOLVER_FAILED when the elastic QPs failed too or
 * the budget was spent, with the fallback input below. */
struct {prefix}_workspace;
/* Set the QPs per sampling time and at start-up for this workspace, each in 1..{prefix}_RTI_MAX_ITERATIONS.
 * Returns {prefix}_OK, {prefix}_NULL_POINTER or {prefix}_INVALID_ARGUMENT (out of range, nothing changed). */
int {prefix}_rti_set_iterations(struct {prefix}_workspace *ws, int iterations, int startup_iterations);
/* Timing of the last {prefix}_solve, seconds, measured inside C: t[0] linearization point (shift,
 * re-simulation), t[1] stage functions and QP data, t[2] 0, t[3] the QP core; t[4] interior-point
 * iterations summed over the QPs of the step. */
void {prefix}_rti_timing(const struct {prefix}_workspace *ws, {prefix}_real t[5]);
"""


def _own_members(b: stage_qp.StageBuild) -> list:
    """The workspace members of the rti loop (after stage_qp.workspace_members')."""
    prefix, st, N = b.prefix, b.stages, b.problem.horizon
    r = f"{prefix}_real"
    return [
        f"    {r} z_lin[{b.ocp.nw}];  /* this step's linearization point (for the retry without (8h)) */",
        f"    {r} pi_lin[{N * st.nxs}], nu_lin[{max(1, N * st.nc + st.nc_N)}];  /* and its multipliers */",
        f"    {r} timing[5];",
        f"    {r} qp_step;  /* relative step ||d||_inf / (1 + ||z||_inf) of the last QP */",
        "    int iterations, startup_iterations, fresh;",
        "    int elastic;  /* the QPs are elastic (the step's last attempt, after every strict one failed) */",
        f"    int qp_detail;  /* why the last QP was not solved: a {prefix}_DETAIL_* code */",
    ]
