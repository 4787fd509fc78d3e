"""The worst-case instruction bound of one solve of a controller on the stage QP core.

A Cortex-M4 (as ``pacgen target-test`` counts instructions: QEMU ``-icount``) has no cache and no
out-of-order execution, so the instructions of one solve follow from the work it does. That work
is bounded by the build's own limits: the solve budget bounds the interior-point iterations of
the QP core (every glue charges each QP's iterations to it and caps each QP's ``max_iter`` by
what is left), the glue's loop structure bounds the QPs (and with them the stage-function
evaluations) and the per-solve parts run a fixed number of times. So

    bound = fixed + min(budget, QP_max) * per_QP + min(budget, QP_max * qp_max_iter) * per_iteration

(a QP is charged at least one unit of the budget, so the budget bounds the QPs too), where each term is a count of elementary operations derived here from the stage dimensions
(nx_k, nu_k, ng_k, N), loop by loop as pacgen_qp.h and templates/stage_qp.c run them, times
one calibrated constant: the Cortex-M4 instructions per operation of the build's arithmetic
(``INSTRUCTIONS_PER_OP``). An operation is one pass of an innermost loop body (a multiply-add, a
division, a comparison or a copy of one value), one entry into a loop counts ``LOOP_OPS``
operations, one CasADi instruction (``Function.n_instructions``: one statement of the generated
C) one operation and a call of a generated function ``CALL_OPS``.

Worst cases taken, so that no solve exceeds the bound: every interior-point iteration factors
1 + PGQP_REG_TRIES times (the retries with a raised regularization) and evaluates the residuals
2 + PGQP_BACKTRACKS times (every halving and the revert); every SQP iteration's line search runs
to its smallest step; every QP the glue can start is started (retries without (8h), recovery,
further QPs). The bound is for the build's default iteration counts and budget (the header's
``<prefix>_WCET_*`` give it for another budget).
"""

from __future__ import annotations

import dataclasses
import math

# Instructions per operation on the Cortex-M4F (-Os, as targets.CORTEX_M4_CFLAGS), by arithmetic
# (double: the software routines): calibrated once (benchmarks/solve_bound.py, docs/qp_core.md,
# "Worst-case bound") as the largest measured instructions / operations of a solve on paper_input
# and quadrotor (float 6.2, double 53), with a margin of 1.3.
INSTRUCTIONS_PER_OP = {"float": 8.0, "double": 70.0}
LOOP_OPS = 3           # a loop's entry and exit: index set-up, the first test, the pointer arithmetic
CALL_OPS = 40          # a call of a generated function: the glue's argument set-up, CasADi's prologue

# pacgen_qp.h's safeguards (its PGQP_REG_TRIES, PGQP_BACKTRACKS)
REG_TRIES = 4
BACKTRACKS = 3
# The nlp stage SQP's line search halves alpha from 1 while alpha >= MIN_ALPHA = 1e-8: at most
# this many trial points (templates/nlp_stage_glue.c).
LINE_SEARCH_TRIALS = 1 + math.ceil(math.log2(1e8))


class Stage:
    """One stage's dimensions: n = nx + nu, m = 2 n + 2 ng sides, packed = n (n + 1) / 2."""

    __slots__ = ("nx", "nu", "ng", "nx1", "first", "n", "m", "packed")

    def __init__(self, nx: int, nu: int, ng: int, nx1: int, first: bool):
        self.nx, self.nu, self.ng, self.nx1, self.first = nx, nu, ng, nx1, first
        self.n = nx + nu
        self.m, self.packed = 2 * self.n + 2 * ng, self.n * (self.n + 1) // 2


def stages_of(dims: dict) -> list:
    """The stages of a build's ``stage_dims`` (nx, nu, ng per stage)."""
    nx, nu, ng = dims["nx"], dims["nu"], dims["ng"]
    N = len(nx) - 1
    return [Stage(nx[k], nu[k], ng[k], nx[k + 1] if k < N else 0, k == 0) for k in range(N + 1)]


def _ops(body: int, loops: int) -> int:
    return body + LOOP_OPS * loops


def factor_ops(s: Stage) -> int:
    """pgqp_factor at one stage: M = H + the box weights, + G'WG, + T'T with T = Lxx' [A B], the
    reordering and pgqp_chol."""
    n, P, ng, nx1 = s.n, s.packed, s.ng, s.nx1
    ops = _ops(P + 12 * n, n + 1)
    if ng:
        ops += _ops(12 * ng + P * ng, 1 + n + P)
    if nx1:
        ops += _ops(n * (nx1 + nx1 * (nx1 + 1) // 2), n * (2 + nx1))
        ops += _ops(P * nx1, n + P)
    ops += _ops(P, n)
    ncols = s.nu if s.first else n
    chol = 0
    for i in range(n):
        last = min(i, ncols)
        chol += sum(j + 2 for j in range(last)) + (i + 4 if i < ncols else 0)
    return ops + _ops(chol, n + P)


def _pmul(nx1: int) -> int:
    return _ops(nx1 + 2 * (nx1 * (nx1 + 1) // 2), 2 + 2 * nx1)


def backsolve_ops(s: Stage) -> int:
    """pgqp_backsolve at one stage: the backward gradient pass and the forward pass."""
    n, nx, nu, nx1 = s.n, s.nx, s.nu, s.nx1
    ops = _ops(nu * (nu + 1) // 2 + 2 * nu, nu) + _ops(nx * nu + 2 * nx, nx)
    ops += _ops(3 * nu + nx * nu + nu * (nu + 1) // 2, nx + nu + 3)
    if nx1:
        ops += 2 * _pmul(nx1) + _ops(n * nx1, n) + _ops(nx1 + n * nx1, n + 1)
    return ops


def _constraints(s: Stage, refresh: bool) -> int:
    return _ops(4 * s.n + 4 * s.ng + (s.ng * s.n if refresh else 0), 2 + (s.ng if refresh else 0))


def _jt(s: Stage) -> int:
    return _ops(2 * s.n + 2 * s.ng * s.n, 1 + s.n)


def rhs_ops(s: Stage) -> int:
    """pgqp_rhs at one stage."""
    return _constraints(s, False) + _ops(14 * s.m + s.n, 2) + _jt(s)


def ineq_step_ops(s: Stage) -> int:
    """pgqp_ineq_step at one stage."""
    return _ops(2 * s.n + s.ng * s.n + 2 * s.ng, 1 + s.ng) + _constraints(s, False) + _ops(24 * s.m, 1)


def residual_ops(s: Stage) -> int:
    """pgqp_residuals at one stage."""
    n, nx1 = s.n, s.nx1
    ops = _ops(n, 1) + _ops(2 * n * nx1 + 8 * nx1, 2 * n + 1) + _ops(s.nx + s.m, 2) + _jt(s)
    ops += _ops(n + 3 * s.packed, n + 1) + _ops(10 * n, 1) + _constraints(s, True) + _ops(16 * s.m, 1)
    return ops


def update_ops(s: Stage) -> int:
    """pgqp_update at one stage (and pgqp_comp_after, of the same loop over the sides)."""
    return _ops(2 * s.n + 2 * s.nx1 + 8 * s.m, 3)


def iteration_ops(stages: list) -> int:
    """One interior-point iteration of pg_qp_solve, worst case: 1 + REG_TRIES factorizations, the
    predictor and the corrector (right-hand side, back-substitution, step to the boundary), the
    complementarity after the affine step, and 2 + BACKTRACKS updates and residual evaluations."""
    return sum((1 + REG_TRIES) * factor_ops(s) + 2 * (rhs_ops(s) + backsolve_ops(s) + ineq_step_ops(s))
               + update_ops(s) + (2 + BACKTRACKS) * (update_ops(s) + residual_ops(s)) for s in stages)


def qp_fixed_ops(stages: list, memsize_reals: int) -> int:
    """pg_qp_solve's work outside its iterations (pgqp_check, pgqp_start, the first residuals) and
    laying out the block (pg_qp_create clears it)."""
    ops = _ops(memsize_reals, 2)
    for s in stages:
        ops += _ops(s.packed + s.n + s.nx1 * s.n + s.nx1 + 8 * s.n + s.ng * s.n + 8 * s.ng, 6)
        ops += _ops(4 * s.n + 2 * s.nx1 + 6 * s.m, 4) + _constraints(s, True)
        ops += residual_ops(s)
    return ops


def casadi_ops(f) -> int:
    """One call of the generated function ``f`` (a CasADi Function)."""
    return CALL_OPS + int(f.n_instructions())


def stage_qps_ops(stages: list, fn: dict) -> int:
    """templates/stage_qp.c's stage_qps and solve_stage_qp: at every stage the stage functions and the
    QP data written from them; the QP's step and multipliers read back (step_size, take_step,
    qp_multipliers, read_qp)."""
    ops = 0
    N = len(stages) - 1
    for k, s in enumerate(stages):
        n = s.n
        if k < N:
            ops += sum(casadi_ops(fn[name]) for name in ("dyn_jac", "cost_grad", "con_jac"))
            ops += casadi_ops(fn["hess_cvx_first" if k == 0 else "hess_cvx"])
            ops += _ops(s.nx1 + s.nx1 * n, 2)
        else:
            ops += sum(casadi_ops(fn[name]) for name in ("cost_grad_N", "con_jac_N", "hess_cvx_N"))
        ops += _ops(2 * n * n + s.ng * n, n + 2)           # stage 0's identity block and rows
        ops += _ops(n + s.packed + 2 * s.ng + 4 * n, n + 5)
        ops += _ops(n * n + n + s.ng * n + s.ng, 4)          # the finiteness checks
        ops += _ops(16 + 8 * n + 4 * s.nx1 + 4 * s.ng, 6)     # pointers, step, multipliers
    return ops


def plan_ops(stages: list, fn: dict) -> int:
    """One pass over the plan through the stage functions: the stage data (6a), the rollout
    through the dynamics and the cost of every stage."""
    N = len(stages) - 1
    return N * (casadi_ops(fn["mean_step"]) + casadi_ops(fn["dyn"]) + casadi_ops(fn["cost"])) \
        + casadi_ops(fn["cost_N"]) + casadi_ops(fn["con_N"]) + _ops(sum(8 * s.n for s in stages), 4 * N)


def solve_fixed_ops(stages: list, fn: dict, plant: dict, plans: int) -> int:
    """The solve's parts outside its QPs: the input checks and parameters, ``plans`` passes over the
    plan (plan_ops), the fallback with its first-stage projection (the whole-OCP functions)."""
    return 2000 + plans * plan_ops(stages, fn) + sum(casadi_ops(f) for f in plant.values()) * 2


@dataclasses.dataclass(frozen=True)
class Bound:
    """The bound of one build in Cortex-M4 instructions (as target-test counts them)."""

    real: str
    budget: int
    max_qps: int
    qp_max_iter: int
    fixed: int          # instructions outside the QPs
    per_qp: int         # of one QP outside its interior-point iterations
    per_iteration: int  # of one interior-point iteration
    ops_per_iteration: int
    instructions_per_op: float

    @property
    def iterations(self) -> int:
        """Interior-point iterations of one solve at most."""
        return min(self.budget, self.max_qps * self.qp_max_iter)

    @property
    def qps(self) -> int:
        """QPs of one solve at most (each is charged at least one unit of the budget)."""
        return min(self.budget, self.max_qps)

    @property
    def instructions(self) -> int:
        return self.fixed + self.qps * self.per_qp + self.iterations * self.per_iteration

    def for_budget(self, budget: int) -> "Bound":
        """The bound of the same build run with another solve budget (P_set_budget)."""
        return dataclasses.replace(self, budget=int(budget))

    def as_json(self) -> dict:
        return {**dataclasses.asdict(self), "iterations": self.iterations, "qps": self.qps,
                "instructions": self.instructions}

    def header_defines(self, prefix: str) -> str:
        """The header's statement of the bound."""
        return (f"/* Worst-case bound of one {prefix}_solve on a Cortex-M4F ({self.real}, -Os), in instructions\n"
                f" * (docs/qp_core.md, \"Worst-case bound\"): FIXED + min(budget, MAX_QPS) * PER_QP + min(budget,\n"
                f" * MAX_QPS * QP_MAX_ITER) * PER_ITERATION, counted from the stage dimensions, for the budget set by\n"
                f" * {prefix}_set_budget; at {prefix}_BUDGET it is {prefix}_WCET_INSTRUCTIONS. MAX_QPS is for the default\n"
                f" * QP counts of a step (rti_set_iterations can raise it). */\n"
                f"#define {prefix}_WCET_FIXED {self.fixed}UL\n"
                f"#define {prefix}_WCET_PER_QP {self.per_qp}UL\n"
                f"#define {prefix}_WCET_PER_ITERATION {self.per_iteration}UL\n"
                f"#define {prefix}_WCET_MAX_QPS {self.max_qps}\n"
                f"#define {prefix}_WCET_QP_MAX_ITER {self.qp_max_iter}\n"
                f"#define {prefix}_WCET_INSTRUCTIONS {self.instructions}UL\n")


def bound(dims: dict, stage_functions: dict, plant_functions: dict, real: str, budget: int, max_qps: int,
          qp_max_iter: int, plans: int, sqp_evaluations: int = 0, memsize_bytes: int = 0) -> Bound:
    """The Bound of a build: ``dims`` its stage dimensions, ``stage_functions`` the stage functions by
    their names (pacgen.stages.Stages.functions), ``plant_functions`` the whole-OCP ones it calls,
    ``max_qps`` the QPs one solve can start, ``plans`` the passes over the plan outside them and
    ``sqp_evaluations`` the merit evaluations (cost and violation of the plan) per QP (the SQP's line
    search; 0 for the rti)."""
    stages = stages_of(dims)
    c = INSTRUCTIONS_PER_OP[real]
    real_bytes = 4 if real == "float" else 8
    it_ops = iteration_ops(stages)
    merit = sqp_evaluations * (plan_ops(stages, stage_functions)
                               + len(stages) * casadi_ops(stage_functions["con"]))
    qp_ops = qp_fixed_ops(stages, memsize_bytes // real_bytes) + stage_qps_ops(stages, stage_functions) + merit
    fixed = solve_fixed_ops(stages, stage_functions, plant_functions, plans)
    return Bound(real, int(budget), int(max_qps), int(qp_max_iter), int(math.ceil(c * fixed)),
                 int(math.ceil(c * qp_ops)), int(math.ceil(c * it_ops)), it_ops, c)
