"""The rti backend: a real-time iteration of the OCP (8), a few QPs per sampling time, on one of two stacks.

``qp = "riccati"`` (the default) is the structured stack: the stage functions of pacgen.stages and
the stage QP core ``pacgen_qp.h`` (pacgen.backends.structured.riccati_rti), code independent of N,
a reentrant workspace. ``qp = "osqp"`` is the whole-problem stack: one sparse QP of the whole horizon
solved by OSQP's generated ADMM (pacgen.backends.whole.osqp_rti). This module holds the options both
read (RtiOptions), checks them and picks the stack; each stack writes its own files.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pacgen.backends import common as cg
from pacgen.backends import precision as prec
from pacgen.backends.structured import riccati_rti
from pacgen.backends.whole import osqp_rti
from pacgen.backends.whole.osqp_rti import OSQP_SETTINGS
from pacgen.design import Terminal
from pacgen.design import terminal as design_terminal
from pacgen.errors import SpecError
from pacgen.problem.spec import Problem

# A plan too old to shift is dropped (the next solve linearizes at the terminal controller's rollout),
# and the fallback after a NULL x, mu_e or Sigma_e is the terminal controller from r^x.
FALLBACK_RULES = cg.FallbackRules(keep_expired_plan=False)

# The largest QP count per step (P_rti_set_iterations, RtiOptions) and ADMM budget per QP: their
# product, the ADMM iterations a step may spend, stays below 2^31 (C int).
MAX_ITERATIONS = 1000
MAX_ADMM_BUDGET = (2**31 - 1) // (2 * MAX_ITERATIONS)

# Defaults, chosen by measurement (docs/rti.md); `RtiOptions.make(...)` overrides them for one build.
DEFAULTS = {
    "iterations": 1,            # RTI iterations (QPs) per sampling time
    "startup_iterations": 30,   # at most this many QPs in the first solve after init / set_reference
    "startup_tol": 1e-6,        # the start-up stops at a solved QP whose relative step is below this
    "rho_prox": 0.3,            # proximal (Levenberg) weight rho_prox of the QP Hessian
    "rti_max_iter": 400,        # ADMM iteration cap of a QP at a warm-started RTI step (bounds the step time)
    "rti_step_budget": 400,     # ADMM iterations one RTI step may spend per QP across all its attempts
    "rti_first_attempt_budget": 250,  # of which the first attempt (with (8h)) may use this many
    "rti_accept_prim_res": 1e-4,  # a QP stopped by its cap is used when its primal residual is below this
    "rti_first_pass": 5,        # ADMM iterations of the first pass (termination tested every iteration)
    "rti_max_qps": 8,           # QPs per RTI step at most: more than `iterations` while the step is large
    "rti_extra_tol": 1e-4,      # relative step ||z - z_bar||_inf / (1 + ||z||_inf) above which one more QP runs
    "tangent": "point",         # where the sqrt of (9) is linearized: "point" z_bar, "boundary" (RtiQP._tangent_rows)
    "slack_penalty": 0.0,       # exact L1 penalty on slacks of (9) and (8h); 0: hard rows (docs/rti.md)
    "budget": None,             # the work one P_solve may do over all its QPs; None: the QP solver's BUDGETS
    "qp": "riccati",            # the QP solver: "riccati" (pacgen_qp.h, docs/rti.md) or "osqp" (generated ADMM)
}
QP_SOLVERS = ("riccati", "osqp")   # the default first

# The default solve budget of each QP solver, in its unit (BUDGET_UNITS); docs/robustness.md, "The
# default budgets", says how each default was chosen.
BUDGETS = {"riccati": 150, "osqp": 12_000}
BUDGET_UNITS = {"riccati": riccati_rti.BUDGET_UNIT, "osqp": osqp_rti.BUDGET_UNIT}
BUDGET_MAX = 10_000_000         # P_set_budget's range

# Single precision (`--float`): float keeps about 7 digits, so OSQP's residuals cannot reach the double
# build's 1e-6 on values of order 10 and every QP would run into its iteration cap (docs/embedded.md).
# The further QPs' threshold on the relative step is ten times the float QPs' feasibility tolerance
# (1e-4, OSQP's eps and the QP core's float default): a float QP's step is only known to about that,
# so with the double build's 1e-4 a further QP ran at nearly every step on the rounding of the first.
FLOAT_SETTINGS = {"eps_abs": 1e-4, "eps_rel": 1e-4, "eps_prim_inf": 1e-4, "eps_dual_inf": 1e-4, "startup_tol": 1e-4,
                  "rti_extra_tol": 1e-3}


@dataclasses.dataclass(frozen=True)
class RtiOptions:
    """The rti build options: DEFAULTS and OSQP_SETTINGS with some keys overridden.

    Frozen and hashable so that one options object describes one build; ``opts[key]`` is the
    overridden value, else the default.
    """

    overrides: tuple = ()

    @classmethod
    def make(cls, **kw) -> "RtiOptions":
        """Options with ``kw`` overriding the defaults (``None`` values are ignored).

        Raises
        ------
        SpecError
            For a key that is neither in DEFAULTS nor in OSQP_SETTINGS, or a budget out of range.
        """
        unknown = sorted(set(kw) - set(DEFAULTS) - set(OSQP_SETTINGS))
        if unknown:
            raise SpecError("rti option", f"unknown rti option(s) {unknown}; known: "
                            f"{sorted(set(DEFAULTS) | set(OSQP_SETTINGS))}")
        opts = cls(tuple(sorted((k, v) for k, v in kw.items() if v is not None)))
        if opts["qp"] not in QP_SOLVERS:
            raise SpecError("--qp", f"unknown rti QP solver {opts['qp']!r}; choose one of {', '.join(QP_SOLVERS)}")
        if opts["qp"] == "riccati" and (opts["tangent"] != DEFAULTS["tangent"] or opts["slack_penalty"] != 0):
            raise SpecError("--qp", "the riccati QP linearizes (9) at z_bar with hard rows: tangent = "
                                    f"{DEFAULTS['tangent']!r} and slack_penalty = 0 only")
        for key in ("iterations", "startup_iterations"):
            if not 1 <= int(opts[key]) <= MAX_ITERATIONS:
                raise SpecError("rti option", f"rti {key.replace('_', ' ')} must be in 1..{MAX_ITERATIONS}, "
                                              f"got {opts[key]}")
        tol = opts["startup_tol"]
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 <= tol < 1:
            raise SpecError("rti option", f"rti startup_tol must be a number in [0, 1), got {tol!r}")
        budget = opts.budget()
        if isinstance(budget, bool) or not isinstance(budget, int) or not 1 <= budget <= BUDGET_MAX:
            raise SpecError("budget", f"the rti solve budget must be an integer in 1..{BUDGET_MAX}, got {budget!r}")
        if int(opts["rti_step_budget"]) > MAX_ADMM_BUDGET:
            raise SpecError("rti option", f"rti_step_budget must be at most {MAX_ADMM_BUDGET}")
        if not 1 <= int(opts["rti_first_attempt_budget"]) <= int(opts["rti_step_budget"]):
            raise SpecError("rti option", "the rti ADMM budgets need 1 <= rti_first_attempt_budget <= rti_step_budget")
        if not 1 <= int(opts["rti_max_qps"]) <= MAX_ITERATIONS:
            raise SpecError("rti option", f"rti_max_qps must be in 1..{MAX_ITERATIONS}, got {opts['rti_max_qps']}")
        tol = opts["rti_extra_tol"]
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 <= tol < 1:
            raise SpecError("rti option", f"rti_extra_tol must be a number in [0, 1), got {tol!r}")
        return opts

    def __getitem__(self, key):
        return dict(self.overrides).get(key, DEFAULTS.get(key, OSQP_SETTINGS.get(key)))

    def budget(self) -> int:
        """The solve budget: the build's, else its QP solver's default (BUDGETS)."""
        value = self["budget"]
        return BUDGETS[self["qp"]] if value is None else value


def generate(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal | None = None,
             options: RtiOptions | dict | None = None, precision: str = "double") -> list:
    """Write the rti backend's sources into ``out_dir``; returns the written file names.

    ``precision`` "float" makes the whole controller single precision: the CasADi functions, the
    glue, the QP solver and the API (pacgen.backends.precision).
    """
    real = prec.check(precision)
    terminal = terminal or design_terminal(problem)
    opts = options if isinstance(options, RtiOptions) else RtiOptions.make(**(options or {}))
    if real == "float":   # the float defaults, where the build does not set the key itself
        opts = RtiOptions.make(**{**FLOAT_SETTINGS, **dict(opts.overrides)})
    if opts["qp"] == "riccati":
        return riccati_rti.generate(problem, out_dir, prefix, terminal, opts, real, FALLBACK_RULES, BUDGET_MAX,
                                    MAX_ITERATIONS)
    return osqp_rti.generate(problem, out_dir, prefix, terminal, opts, real, FALLBACK_RULES, BUDGET_MAX,
                             MAX_ITERATIONS)
