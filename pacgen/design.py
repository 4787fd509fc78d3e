"""Terminal ingredients of the OCP: controller (13), costs (21b)/(22), terminal set (8h)."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from pacgen.errors import DesignError
from pacgen.ocp import Terminal
from pacgen.spec import Problem


def lqr_gain(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """K_f of (13) (u = K_f x, so A + B K_f is stable) and the DARE solution of (A, B, Q_c, R_c)."""
    A, B, Q, R = problem.A, problem.B, problem.Q, problem.R
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"no LQR terminal controller: the DARE of (A, B, Q_c, R_c) has no solution ({exc})")
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def feedforward(problem: Problem, K_f: np.ndarray) -> np.ndarray:
    """F_f of (13) for r = (r^x, r^u): kappa_f = r^u + K_f (x - r^x), so r^x is the closed-loop steady state."""
    return np.hstack([-K_f, np.eye(problem.nu)])


def terminal(problem: Problem) -> Terminal:
    """Terminal ingredients; "auto" weights need the Corollary 3 synthesis."""
    K, P_dare = lqr_gain(problem) if problem.K_f is None else (problem.K_f, None)
    if max(abs(np.linalg.eigvals(problem.A + problem.B @ K))) >= 1:
        raise DesignError("terminal.K_f does not stabilize A + B K_f")
    if isinstance(problem.P, str):
        if P_dare is None:
            P_dare = scipy.linalg.solve_discrete_lyapunov((problem.A + problem.B @ K).T,
                                                           problem.Q + K.T @ problem.R @ K)
        P_c = P_dare
    else:
        P_c = problem.P
    if isinstance(problem.W, str):
        raise DesignError("cost.W = 'auto' requires the Corollary 3 design")
    W_c = float(problem.W)
    empty = np.zeros((0, problem.nx))
    return Terminal(K_f=K, F_f=feedforward(problem, K), P_c=P_c, W_c=W_c, Hx=empty,
                    Hr=np.zeros((0, problem.nx + problem.nu)), Heta=np.zeros((0, problem.nc)), h=np.zeros(0))
