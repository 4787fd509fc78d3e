"""Status codes shared by the reference and every C backend (the C header mirrors this table).

0 is success, a positive code a usable result with a warning, a negative code an error after
which a safe input was still applied: codes -1..-9 applied the shifted previous plan, codes
-11..-19 (the same reason minus 10) the terminal controller (13) clipped to the input bounds.
"""

from __future__ import annotations

import numpy as np

OK = 0
ITERATION_LIMIT = 1
TERMINAL_RELAXED = 2
NULL_POINTER = -1
NONFINITE_INPUT = -2
SIGMA_NOT_SYMMETRIC = -3
SIGMA_INDEFINITE = -4
SOLVER_FAILED = -5
TERMINAL_OFFSET = -10

REASONS = {
    OK: "success",
    ITERATION_LIMIT: "iteration limit reached; the plan satisfies the constraints and is used",
    TERMINAL_RELAXED: "the terminal constraint (8h) was infeasible; solved without it (no recursive-feasibility "
                      "guarantee at this step)",
    NULL_POINTER: "a NULL pointer was passed",
    NONFINITE_INPUT: "an input (x, mu_e or Sigma_e) is NaN or infinite",
    SIGMA_NOT_SYMMETRIC: "Sigma_e is not symmetric",
    SIGMA_INDEFINITE: "Sigma_e is not positive semidefinite",
    SOLVER_FAILED: "the solver failed (infeasible or did not converge)",
}

SYMMETRY_TOL = 1e-9
PSD_TOL = 1e-12


def fallback_code(reason: int, shifted: bool) -> int:
    return reason if shifted else reason + TERMINAL_OFFSET


def message(code: int) -> str:
    """Human-readable text of a status code (same text as the C ``P_status_message``)."""
    if code >= 0:
        return REASONS.get(code, "unknown status")
    if code in REASONS:
        return REASONS[code] + "; applied the shifted previous plan" + _projected(code)
    if code - TERMINAL_OFFSET in REASONS and code - TERMINAL_OFFSET < 0:  # -11..-15 (not -10, -9)
        return REASONS[code - TERMINAL_OFFSET] + "; applied the terminal controller, clipped to the input bounds" \
            + _projected(code - TERMINAL_OFFSET)
    return "unknown status"


def _projected(reason: int) -> str:
    """After a failed solve the fallback input is projected onto the first-stage rows (pacgen.fallback)."""
    return ", projected onto the first-stage constraints" if reason == SOLVER_FAILED else ""


def check_inputs(x, mu, Sigma) -> int:
    """The input checks every backend performs before solving; 0 when the inputs are acceptable."""
    x, mu, Sigma = (np.asarray(a, float) for a in (x, mu, Sigma))
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(Sigma))):
        return NONFINITE_INPUT
    scale = max(1.0, float(np.max(np.abs(Sigma))))
    if np.max(np.abs(Sigma - Sigma.T)) > SYMMETRY_TOL * scale:
        return SIGMA_NOT_SYMMETRIC
    if np.min(np.linalg.eigvalsh(0.5 * (Sigma + Sigma.T))) < -PSD_TOL * scale:
        return SIGMA_INDEFINITE
    return OK
