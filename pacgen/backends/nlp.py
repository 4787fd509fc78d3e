"""The nlp backend: the OCP (8) solved to convergence by an SQP in generated C, on one of two stacks.

``solver = "stage"`` (the default) is the structured stack: pacgen's SQP on the stage functions of
pacgen.stages and the stage QP core ``pacgen_qp.h`` (pacgen.backends.structured.stage_sqp), whose
code does not grow with N and whose workspace is reentrant. ``solver = "sqpmethod"`` is the
whole-problem stack: CasADi's sqpmethod with qrqp generated for the whole horizon
(pacgen.backends.whole.sqpmethod). This module holds the options both read, checks them and picks
the stack; each stack writes its own files.
"""

from __future__ import annotations

from pathlib import Path

from pacgen.backends.common import FallbackRules
from pacgen.backends.structured import stage_sqp
from pacgen.backends.whole import sqpmethod
from pacgen.design import Terminal
from pacgen.design import terminal as design_terminal
from pacgen.errors import SpecError
from pacgen.problem.spec import Problem

# The solvers of the OCP (8) ("solver", a pacgen key: docs/nlp.md), the default first.
SOLVERS = ("stage", "sqpmethod")

# The nlp build options and their defaults: pacgen's keys (solver, budget, max_iter, convexify) and
# CasADi's options of sqpmethod (read by that solver only). "budget": None is each solver's own
# default, BUDGETS.
SQP_OPTIONS = {
    **sqpmethod.CASADI_DEFAULTS,
    "max_iter": 100,
    "convexify": "blockwise-gn",
    "budget": None,
    "solver": SOLVERS[0],
}

# The default solve budget of each solver, in its unit (BUDGET_UNITS): the work one P_solve may do,
# which bounds its time because each unit is a fixed amount of work (docs/robustness.md, "The
# default budgets", says how each default was chosen).
BUDGETS = {"stage": stage_sqp.default_budget(SQP_OPTIONS["max_iter"]), "sqpmethod": 10_000}
BUDGET_UNITS = {"stage": stage_sqp.BUDGET_UNIT, "sqpmethod": sqpmethod.BUDGET_UNIT}
BUDGET_MAX = 10_000_000   # P_set_budget's range

# How the QP of each SQP step gets a positive definite Hessian ("convexify", a pacgen key: docs/nlp.md).
#   "blockwise": the exact Lagrangian Hessian; each diagonal block (connected component of its
#       sparsity) is kept where an LDL^T factorization shows it positive definite, else shifted by its
#       Gershgorin bound; straight-line code, nothing that can fail or run out of iterations.
#   "blockwise-gn" (the default): the same, but a block that is not positive definite is replaced by
#       its block of the cost's Hessian (+ CONVEXIFY_MARGIN I): a Gershgorin shift of a block with
#       eigenvalues down to -1e4 made the SQP converge linearly and stop at max_iter (docs/conformance.md).
#   "gauss-newton": the Hessian of the cost (21)-(22) alone, which is constant (the cost is exactly
#       quadratic in w), plus CONVEXIFY_MARGIN on the variables the cost does not contain.
#   CasADi's own strategies on the exact Hessian: "eigen-clip" and "eigen-reflect" (an eigenvalue
#       iteration per block, which can fail: sqpmethod then stops), "regularize" (one Gershgorin
#       shift of the whole Hessian), "none". The stage solver has the first two.
CONVEXIFY_CHOICES = ("blockwise", "blockwise-gn", "gauss-newton", "eigen-clip", "eigen-reflect", "regularize", "none")

# As the reference controller (pacgen.controllers.reference): a plan too old to shift stays for the
# next solve's first guess, and the fallback without a plan is the terminal controller from x when
# x is finite, also after a NULL mu_e or Sigma_e.
FALLBACK_RULES = FallbackRules(keep_expired_plan=True)


def defaults(solver: str = SOLVERS[0]) -> dict:
    """The option defaults of a build with ``solver``: SQP_OPTIONS with its budget."""
    return {**SQP_OPTIONS, "solver": solver, "budget": BUDGETS[solver]}


def check_options(overrides: dict | None) -> dict:
    """The nlp build options: keys of SQP_OPTIONS (and CasADi's ``max_iter_eig``).

    Raises
    ------
    SpecError
        For an unknown key, solver or ``convexify``, or a budget out of range.
    """
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(SQP_OPTIONS) - {"max_iter_eig"})
    if unknown:
        raise SpecError("nlp option", f"unknown nlp option(s) {unknown}; known: {sorted(SQP_OPTIONS)}, max_iter_eig")
    solver = overrides.get("solver", SQP_OPTIONS["solver"])
    if solver not in SOLVERS:
        raise SpecError("--solver", f"unknown nlp solver {solver!r} (one of {', '.join(SOLVERS)})")
    budget = overrides.get("budget", BUDGETS[solver])
    if isinstance(budget, bool) or not isinstance(budget, int) or not 1 <= budget <= BUDGET_MAX:
        raise SpecError("budget", f"the nlp solve budget must be an integer in 1..{BUDGET_MAX}, got {budget!r}")
    if overrides.get("convexify", "blockwise") not in CONVEXIFY_CHOICES:
        raise SpecError("nlp option", f"unknown convexify {overrides['convexify']!r} "
                        f"(one of {', '.join(CONVEXIFY_CHOICES)})")
    return overrides


def generate(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal | None = None,
             precision: str = "double", options: dict | None = None) -> list:
    """Write the nlp backend's sources into ``out_dir``.

    Parameters
    ----------
    problem, out_dir, prefix, terminal
        The problem, the output folder, the C symbol prefix and the terminal ingredients
        (designed when None).
    precision : {"double", "float"}
        The arithmetic of the whole controller, its API included (pacgen.backends.precision).
    options : dict, optional
        Overrides of SQP_OPTIONS (``solver``, ``budget``, ``convexify``, ``max_iter``, ...; see
        ``check_options``).

    Returns
    -------
    list of str
        The written file names, sorted.
    """
    options = check_options(options)
    terminal = terminal or design_terminal(problem)
    solver = options.get("solver", SQP_OPTIONS["solver"])
    stack = stage_sqp if solver == "stage" else sqpmethod
    return stack.generate(problem, out_dir, prefix, terminal, precision, options, defaults(solver), FALLBACK_RULES,
                          BUDGET_MAX)
