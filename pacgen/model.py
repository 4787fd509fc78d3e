"""CasADi functions of the environment model (19), estimator (20), predictor (6) and tightening (9).

These are the building blocks every backend shares: the IPOPT reference
evaluates them symbolically inside the OCP, code generation exports them to C,
and the numpy wrappers drive the closed-loop simulator.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.linalg

from pacgen.errors import SolverError, SpecError
from pacgen.problem import expr
from pacgen.problem.spec import Problem

# Under-root offset that keeps the tightening (9) differentiable at Sigma = 0; it makes gamma
# larger by at most sqrt(SQRT_SMOOTHING) = 1e-6, i.e. conservative.
SQRT_SMOOTHING = 1e-12

DOUBLING_STEPS = 30   # Sigma^r (22), Kalman: step k of the doubling is worth 2^k Riccati steps


def vech(M):
    """Lower-triangular entries column by column (the independent entries of a symmetric matrix)."""
    n = M.shape[0]
    return ca.vertcat(*[M[i, j] for j in range(n) for i in range(j, n)])


def unvech(v, n):
    """Inverse of ``vech``: a symmetric CasADi matrix."""
    rows = [[None] * n for _ in range(n)]
    k = 0
    for j in range(n):
        for i in range(j, n):
            rows[i][j] = rows[j][i] = v[k]
            k += 1
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def vech_np(M: np.ndarray) -> np.ndarray:
    n = M.shape[0]
    return np.array([M[i, j] for j in range(n) for i in range(j, n)])


def unvech_np(v: np.ndarray, n: int) -> np.ndarray:
    M = np.zeros((n, n))
    k = 0
    for j in range(n):
        for i in range(j, n):
            M[i, j] = M[j, i] = v[k]
            k += 1
    return M


def frobenius_sq_vech(v, n):
    """||M||_F^2 from vech(M): off-diagonal entries count twice (cost (22))."""
    k, total = 0, 0
    for j in range(n):
        for i in range(j, n):
            total = total + (1 if i == j else 2) * v[k] ** 2
            k += 1
    return total


@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    """Symbolic model of one ``Problem``; build once with ``Model(problem)``."""

    problem: Problem

    @property
    def ns(self) -> int:
        """Number of independent entries of a symmetric ne x ne covariance."""
        ne = self.problem.ne
        return ne * (ne + 1) // 2

    # --------------------------------------------------------------- sensing (19b)
    @cached_property
    def sensing(self) -> ca.Function:
        """(x, u, xe) -> (C^e, D^e) of (19b)."""
        p = self.problem
        x, u, xe = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu), ca.SX.sym("xe", p.ne)
        C = _matrix_expr(p.C, "environment.C", (p.nye, p.ne), x, u, xe, p.parameters)
        D = _matrix_expr(p.D, "environment.D", (p.nye, p.nzeta), x, u, xe, p.parameters)
        return ca.Function("sensing", [x, u, xe], [C, D], ["x", "u", "xe"], ["C", "D"])

    @cached_property
    def sensing_uses_xe(self) -> bool:
        """Whether C^e or D^e depend on xe; then Sigma^r depends on the estimate mu^e."""
        xe = ca.SX.sym("xe", self.problem.ne)
        x, u = ca.SX.sym("x", self.problem.nx), ca.SX.sym("u", self.problem.nu)
        C, D = self.sensing(x, u, xe)
        return bool(ca.depends_on(ca.vertcat(ca.vec(C), ca.vec(D)), xe))

    # --------------------------------------------------------------- estimator gain
    def gain_expr(self, C, D, Sigma):
        """L_k of (20): the constant Luenberger gain, or the predictor-form Kalman gain
        L = -A^e Sigma C^T (C Sigma C^T + D Sigma_zeta D^T)^-1 (sign so that Lambda = A^e + L C)."""
        p = self.problem
        if p.gain == "luenberger":
            return ca.DM(p.L)
        S = C @ Sigma @ C.T + D @ ca.DM(p.Sigma_zeta) @ D.T
        return -ca.DM(p.Ae) @ Sigma @ C.T @ ca.inv(S) if p.nye <= 3 else \
            -ca.DM(p.Ae) @ Sigma @ ca.solve(S, C).T

    def _step(self, x, u, mu, Sigma, extra_cov):
        """Shared part of (20b)/(6b): Lambda Sigma Lambda^T + Q + L (D Sz D^T + extra) L^T."""
        p = self.problem
        C, D = self.sensing(x, u, mu)
        L = self.gain_expr(C, D, Sigma)
        Lam = ca.DM(p.Ae) + L @ C
        Qe = ca.DM(p.Be @ p.Sigma_psi @ p.Be.T)
        R = L @ (D @ ca.DM(p.Sigma_zeta) @ D.T + extra_cov) @ L.T
        Sigma_next = Lam @ Sigma @ Lam.T + Qe + R
        return C, D, L, Lam, 0.5 * (Sigma_next + Sigma_next.T)

    # --------------------------------------------------------------- estimator (20)
    @cached_property
    def estimator(self) -> ca.Function:
        """(x, u, y, mu, Sigma) -> (mu+, Sigma+): (20a), (20b). Sigma is the a-priori covariance;
        (20a) subtracts the measurement-noise mean D mu_zeta, which is zero in the paper."""
        p = self.problem
        x, u = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu)
        y, mu = ca.SX.sym("y", p.nye), ca.SX.sym("mu", p.ne)
        Sigma = ca.SX.sym("Sigma", p.ne, p.ne)
        C, D, L, Lam, Sigma_next = self._step(x, u, mu, Sigma, ca.DM.zeros(p.nye, p.nye))
        mu_next = Lam @ mu + ca.DM(p.Be @ p.mu_psi) - L @ (y - D @ ca.DM(p.mu_zeta))  # (20a)
        return ca.Function("estimator", [x, u, y, mu, Sigma], [mu_next, Sigma_next],
                           ["x", "u", "y", "mu", "Sigma"], ["mu_next", "Sigma_next"])

    @cached_property
    def covariance_step(self) -> ca.Function:
        """(x, u, mu, vech Sigma) -> vech Sigma+: g_Sigma of (8d), i.e. (20b) with R."""
        return self._vech_step("covariance_step", np.zeros((self.problem.nye,) * 2))

    @cached_property
    def predictor_step(self) -> ca.Function:
        """(x, u, mu, vech Sigma-hat) -> vech Sigma-hat+: g-hat_Sigma of (6b)/(8c), R-hat with Sigma^y."""
        return self._vech_step("predictor_step", self.problem.Sigma_y)

    def _vech_step(self, name, extra):
        p = self.problem
        x, u, mu = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu), ca.SX.sym("mu", p.ne)
        s = ca.SX.sym("s", self.ns)
        *_, Sigma_next = self._step(x, u, mu, unvech(s, p.ne), ca.DM(extra))
        return ca.Function(name, [x, u, mu, s], [vech(Sigma_next)], ["x", "u", "mu", "s"], ["s_next"])

    def mean_prediction(self, mu):
        """(6a) with mu^y = C mu + D mu_zeta replacing y in (20a): mu+ = A^e mu + B^e mu_psi."""
        return ca.DM(self.problem.Ae) @ mu + ca.DM(self.problem.Be @ self.problem.mu_psi)

    # --------------------------------------------------------------- tightening (9)
    @cached_property
    def z_quantile(self) -> np.ndarray:
        """Phi^-1(1 - eps_i) of (9); 0 with ``tightening = "none"`` (no back-off, (8g) on the mean)."""
        if self.problem.options["tightening"] == "none":
            return np.zeros(self.problem.nc)
        from scipy.stats import norm  # here: scipy.stats is heavy, and a build from the cache never asks

        return norm.ppf(1.0 - self.problem.epsilon)

    def gamma_expr(self, mu, s):
        """gamma(M) of (9): h_e mu + Phi^-1(1-eps) sqrt(h_e Sigma h_e^T), smoothed at Sigma = 0."""
        p = self.problem
        Sigma = unvech(s, p.ne)
        out = []
        for i in range(p.nc):
            he = ca.DM(p.h_e[i]).T
            var = he @ Sigma @ he.T
            # fmax keeps SQP trial points with a (slightly) negative variance finite
            out.append(he @ mu + float(self.z_quantile[i]) * ca.sqrt(ca.fmax(var, 0.0) + SQRT_SMOOTHING))
        return ca.vertcat(*out)

    @cached_property
    def gamma(self) -> ca.Function:
        mu, s = ca.SX.sym("mu", self.problem.ne), ca.SX.sym("s", self.ns)
        return ca.Function("gamma", [mu, s], [self.gamma_expr(mu, s)], ["mu", "s"], ["gamma"])

    # --------------------------------------------------------------- numpy wrappers
    def estimate(self, x, u, y, mu, Sigma):
        """One estimator step (20) in numpy."""
        mu_n, S_n = self.estimator(x, u, y, mu, Sigma)
        return np.asarray(mu_n).ravel(), np.asarray(S_n)

    def gamma_np(self, mu, Sigma) -> np.ndarray:
        return np.asarray(self.gamma(mu, vech_np(np.asarray(Sigma)))).ravel()

    def sensing_np(self, x, u, xe):
        C, D = self.sensing(x, u, xe)
        return np.asarray(C), np.asarray(D)

    def sigma_ref(self, r_x, r_u, mu) -> np.ndarray:
        """Sigma^r: the Lyapunov solution of (22) at the reference, with the steady-state gain.

        Luenberger: Sigma = Lambda Sigma Lambda^T + Q + R (scipy). Kalman: the filter's
        steady-state (DARE) solution. ``mu`` matters only when C^e or D^e involve xe.
        """
        p = self.problem
        C, D = self.sensing_np(r_x, r_u, mu)
        Qe = p.Be @ p.Sigma_psi @ p.Be.T
        Rz = D @ p.Sigma_zeta @ D.T
        if p.gain == "luenberger":
            Lam = p.Ae + p.L @ C
            radius = max(abs(np.linalg.eigvals(Lam)))
            if radius >= 1.0:
                raise SpecError("estimator.L", f"Lambda = A^e + L C^e at the reference has spectral radius "
                                f"{radius:.4g} >= 1: no steady-state covariance Sigma^r exists")
            Sig = scipy.linalg.solve_discrete_lyapunov(Lam, Qe + p.L @ Rz @ p.L.T)
        else:
            Sig = _kalman_steady_state(p.Ae, C, Qe, Rz)
        return 0.5 * (Sig + Sig.T)


    def sigma_ref_function(self, name: str) -> ca.Function:
        """(r_x, r_u, mu) -> Sigma^r of (22) as a CasADi function for C, checked against ``sigma_ref``.

        Luenberger: the Kronecker linear solve of the Lyapunov equation. Kalman: the filter DARE by the
        structure-preserving doubling algorithm, DOUBLING_STEPS steps of one ne x ne inverse each; step
        k matches 2^k Riccati iterations, so slowly converging filters (an eigenvalue of the error
        dynamics near 1) converge where a fixed count of Riccati steps does not.

        Raises
        ------
        SolverError
            When the function differs from the scipy solution at (r^x, r^u, mu0).
        """
        p = self.problem
        Qe = ca.DM(p.Be @ p.Sigma_psi @ p.Be.T)
        if p.gain == "luenberger":
            r_x, r_u, mu = ca.SX.sym("r_x", p.nx), ca.SX.sym("r_u", p.nu), ca.SX.sym("mu", p.ne)
            C, D = self.sensing(r_x, r_u, mu)
            L = ca.DM(p.L)
            Lam = ca.DM(p.Ae) + L @ C
            rhs = ca.vec(Qe + L @ D @ ca.DM(p.Sigma_zeta) @ D.T @ L.T)
            Sig = ca.reshape(ca.solve(ca.DM.eye(p.ne ** 2) - ca.kron(Lam, Lam), rhs), p.ne, p.ne)
        else:
            r_x, r_u, mu, Sig = self._doubling_sigma(name)
        Sig = 0.5 * (Sig + Sig.T)
        f = ca.Function(name, [r_x, r_u, mu], [Sig], ["r_x", "r_u", "mu"], ["Sigma_r"])
        ref = self.sigma_ref(p.r_x, p.r_u, p.mu0)
        got = np.asarray(f(p.r_x, p.r_u, p.mu0))
        if not np.allclose(got, ref, rtol=1e-9, atol=1e-12):
            raise SolverError(f"Sigma^r for C differs from scipy's by {np.max(np.abs(got - ref)):.3g}; "
                              "the doubling iteration did not converge")
        return f

    def _doubling_sigma(self, name: str) -> tuple:
        """The a-priori steady-state Kalman covariance, Sigma = A Sigma A^T + Q - A Sigma C^T (C Sigma C^T
        + R)^-1 C Sigma A^T with A = A^e, Q = B^e Sigma_psi B^e^T, R = D Sigma_zeta D^T at the reference.

        Doubling (the dual form of the control DARE): A_0 = A^T, G_0 = C^T R^-1 C, H_0 = Q,
        W = I + G_k H_k, A_k+1 = A_k W^-1 A_k, G_k+1 = G_k + A_k W^-1 G_k A_k^T,
        H_k+1 = H_k + A_k^T H_k W^-1 A_k; H_k -> Sigma.
        """
        p = self.problem
        n = p.ne
        Ak, Gk, Hk = ca.SX.sym("A", n, n), ca.SX.sym("G", n, n), ca.SX.sym("H", n, n)
        Wi = ca.inv(ca.DM.eye(n) + Gk @ Hk) if n <= 3 else ca.solve(ca.DM.eye(n) + Gk @ Hk, ca.DM.eye(n))
        G_next = Gk + Ak @ Wi @ Gk @ Ak.T
        H_next = Hk + Ak.T @ Hk @ Wi @ Ak
        step = ca.Function(f"{name}_doubling", [Ak, Gk, Hk],
                           [Ak @ Wi @ Ak, 0.5 * (G_next + G_next.T), 0.5 * (H_next + H_next.T)])
        r_x, r_u, mu = ca.MX.sym("r_x", p.nx), ca.MX.sym("r_u", p.nu), ca.MX.sym("mu", p.ne)
        C, D = self.sensing(r_x, r_u, mu)
        Rz = D @ ca.DM(p.Sigma_zeta) @ D.T
        A, G, H = ca.MX(ca.DM(p.Ae.T)), C.T @ ca.solve(Rz, C), ca.MX(ca.DM(p.Be @ p.Sigma_psi @ p.Be.T))
        for _ in range(DOUBLING_STEPS):   # a chain of calls: compact generated code
            A, G, H = step(A, G, H)
        return r_x, r_u, mu, H


def reference_violation(problem: Problem) -> np.ndarray:
    """Per chance constraint i, the probability that the reference itself violates it under the
    prior belief: P[h_s r^x + h_e xe > h_b] for xe ~ N(mu0, Sigma0).

    From (9) at x = r^x and M = (mu0, Sigma0): h_s r^x + h_e mu0 + Phi^-1(1 - e) sigma_i <= h_b,
    sigma_i = sqrt(h_e Sigma0 h_e^T), holds exactly for e >= 1 - Phi((h_b - h_s r^x - h_e mu0) /
    sigma_i), which is that probability (h_e xe is Gaussian with mean h_e mu0 and sd sigma_i).
    When it exceeds eps_i the closed loop cannot hold (4) at steady state for environments drawn
    from the prior: at the reference the constraint fails for more of them than eps_i allows.
    (A static environment, A^e = I and B^e = 0, keeps this distribution at every step.)
    """
    p = problem
    slack = p.h_b - p.h_s @ p.r_x - p.h_e @ p.mu0
    sigma = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", p.h_e, p.Sigma0, p.h_e), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sigma > 0, slack / np.where(sigma > 0, sigma, 1.0), np.where(slack >= 0, np.inf, -np.inf))
    from scipy.stats import norm

    return norm.sf(z)


def _kalman_steady_state(Ae, C, Qe, Rz):
    """A-priori steady-state covariance of the Kalman filter; a clear error where none is stabilizing."""
    reason = None
    try:
        Sig = scipy.linalg.solve_discrete_are(Ae.T, C.T, Qe, Rz)
    except (np.linalg.LinAlgError, ValueError) as exc:
        reason = str(exc)
    else:
        S = C @ Sig @ C.T + Rz
        Lam = Ae - Ae @ Sig @ C.T @ np.linalg.solve(S, C)
        if max(abs(np.linalg.eigvals(Lam))) < 1.0 - 1e-9 and np.all(np.isfinite(Sig)):
            return Sig
        reason = "the Riccati solution does not give a stable error dynamics"
    raise SpecError("estimator.gain", "no stabilizing steady-state Kalman covariance Sigma^r exists at the "
                    f"reference ({reason}); with A^e = I this happens when there is no process noise "
                    "(B^e Sigma_psi B^e^T = 0) or the measurement noise is singular: use a Luenberger gain")


def _matrix_expr(entries, field, shape, x, u, xe, parameters):
    """A sensing matrix from spec entries (numbers or expression strings) or a Python callable."""
    if callable(entries):
        try:
            M = ca.SX(entries(x, u, xe))
        except Exception as exc:  # a user callable may raise anything; report it against the field
            raise SpecError(field, f"the Python callable failed on CasADi symbols: {exc}") from None
        if M.shape != shape:
            raise SpecError(field, f"the callable must return shape {shape}, got {M.shape}")
        return M
    symbols = {"x": x, "u": u, "xe": xe}
    rows = []
    for i, row in enumerate(entries):
        rows.append(ca.horzcat(*[expr.parse(e, f"{field}[{i}][{j}]", symbols, parameters) if isinstance(e, str)
                                 else ca.SX(e) for j, e in enumerate(row)]))
    return ca.vertcat(*rows)
