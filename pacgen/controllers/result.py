"""What one controller solve returns, the same for the IPOPT reference and the C backends."""

from __future__ import annotations

import dataclasses

import numpy as np

from pacgen.controllers import status as st
from pacgen.errors import StatusError


@dataclasses.dataclass
class SolveResult:
    """What a controller returns for one sampling time."""

    u: np.ndarray                   # applied input u_0 (10)
    status: int                     # pacgen status code (see pacgen.controllers.status)
    iterations: int
    cost: float                     # V_N at the returned plan (nan when no plan)
    solve_time_s: float
    plan_u: np.ndarray | None = None      # N x nu
    plan_x: np.ndarray | None = None      # (N+1) x nx
    plan_Sigma: np.ndarray | None = None  # (N+1) x ne x ne, (8d)
    plan_Sigma_hat: np.ndarray | None = None  # (N+1) x ne x ne, (8c)
    plan_gamma: np.ndarray | None = None  # (N+1) x nc, gamma(M-hat_j) of (9)
    solver_status: str = ""         # the solver's own status text (reference: IPOPT's return_status)
    detail: int = st.DETAIL_NONE    # why the solver stopped (pacgen.controllers.status.DETAILS), as P_info.detail
    budget_used: int = 0            # of the solve budget (C: P_BUDGET's unit; reference: IPOPT iterations)
    kkt_residual: float = float("nan")  # the KKT residual of (8) at exit as the C SQP measures it (P_info); nan: not computed
    violation: float = float("nan")     # the l1 violation of (8) at exit (P_info); nan: not computed

    def __repr__(self) -> str:
        u = np.array2string(np.asarray(self.u), precision=6, separator=", ")
        return (f"SolveResult(u={u}, status={self.status}, iterations={self.iterations}, "
                f"cost={self.cost:.6g}, solve_time_s={self.solve_time_s:.3g})")

    @property
    def ok(self) -> bool:
        """Whether the status is not negative: the input is the solver's, not a fallback."""
        return self.status >= 0

    def check(self) -> SolveResult:
        """This result when its status is not negative.

        Returns
        -------
        SolveResult
            ``self``, so that ``u = controller.solve(x, mu, Sigma).check().u`` reads as one call.

        Raises
        ------
        StatusError
            With ``status``, the status text and this result (whose ``u`` is the safe fallback input).
        """
        if self.status < 0:
            raise StatusError("solve", self.status, f"{st.message(self.status)} ({self.detail_message})", self)
        return self

    @property
    def detail_message(self) -> str:
        """The text of ``detail`` (the C ``P_detail_message``)."""
        return st.detail_message(self.detail)
