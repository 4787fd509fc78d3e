"""Sound checks of the design: bounds that hold on all of Z_f, beside the sampled checks.

* (23a), x~' m x~ >= ||R-bar||_F^2 on Z_f, by a branch and bound with interval arithmetic
  (:mod:`pacgen.design.interval`) in the coordinates y = (x~, theta, mu), x~ = x - r^x(theta).
  A box passes when either
  - the direct enclosure holds: the upper end of ||R-bar||^2 over the box is at most the lower
    end of x~' m x~ over it (m = V diag(l) V^T, each (V^T x~)_i an exact linear range), or
  - the mean-value form holds: R-bar vanishes at x~ = 0 (the reference is a fixed point of (20b)
    under kappa_f (13)), so R-bar(x~) = J x~ with J in the interval hull [Jc - Jr, Jc + Jr] of the
    Jacobian dR-bar/dx~ over the box stretched to x~ = 0; then ||J x~||^2 <= (1 + 1/a) ||Jc x~||^2
    + (1 + a) x~' diag(d) x~, d the row sums of Jr^T Jr, and m - (1 + 1/a) Jc^T Jc - (1 + a) diag(d)
    >= 0 for some a > 0 proves the box (this form is what works near the reference, where both
    sides of (23a) vanish).
  What the bound trusts beyond the interval arithmetic: the eigendecomposition of m and the
  smallest eigenvalues of the mean-value test (floating point, with relative slack 1e-10 and
  1e-12), the bounding box of Z_f from LPs (widened by 1e-7 relative), and R-bar = 0 at x~ = 0,
  which holds to the residual of F_f that the certificate's (13) row checks.
  Where Lambda depends on (x, u) and Sigma^r varies over Z_f (sensing that involves xe, or a set
  of references), R-bar involves the fixed point Sigma^r of (22), which has no SX expression: the
  check is then not available.
* theta_Lambda of Corollary 3 bounded from above by the same branch and bound, so (23b) holds with
  the bound.
* Assumptions 2-3 (covariance part) by the structure of (20b)/(6b): the predictor and the
  estimator use the same gain L, so g-hat_Sigma - g_Sigma = L Sigma^y L^T >= 0 (the spec checks
  Sigma^y >= 0);
  with the Luenberger gain the predictor is the congruence Sigma -> Lambda Sigma Lambda^T plus
  terms free of Sigma, monotone in the Loewner order; with the Kalman gain and Sigma^y = 0 it is
  the Riccati map, a pointwise minimum over gains of such congruences, monotone as well; gamma (9)
  is nondecreasing in Sigma since every Phi^-1(1 - eps_i) >= 0 (the spec keeps eps_i in (0, 0.5);
  0 without tightening). Elsewhere the sampled checks stand alone.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from pacgen.design import interval, sets
from pacgen.problem.spec import Problem

MAX_BOXES = 100_000        # boxes a branch and bound may test before it gives up
_ALPHAS = np.logspace(-3, 2, 16)  # the mean-value form's splitting parameter a, tried on every box
_EIG_TOL = 1e-12           # relative: a smallest eigenvalue above -_EIG_TOL |matrix| counts as >= 0
_LP_WIDEN = 1e-7           # relative widening of the LP-computed bounding box


@dataclasses.dataclass
class SoundCheck:
    """Whether a condition was proven on the whole set, and how; where it was found false, the
    points of Z_f (domain coordinates (x, theta, mu)) where it fails."""

    proven: bool
    how: str                # the argument, or why there is none
    counterexamples: np.ndarray | None = None


def _frame(dom):
    """v = T y + c for y = (x~, theta, mu), v = (x, theta, mu) the domain's coordinates."""
    nx, nth = dom.nx, dom.nth
    dim = dom.H.shape[1]
    T = np.eye(dim)
    T[:nx, nx:nx + nth] = dom.o.ref.G[:nx]
    c = np.zeros(dim)
    c[:nx] = dom.o.ref.r0[:nx]
    return T, c


def _coordinates(dom):
    """The domain's rows in y = (x~, theta, mu), and its bounding box."""
    T, c = _frame(dom)
    Hy, hy = dom.H @ T, dom.h - dom.H @ c
    lo, hi = sets.bounding_box(Hy, hy)
    pad = _LP_WIDEN * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
    return Hy, hy, lo - pad, hi + pad


def _in_y(problem: Problem, dom):
    """The symbol y = (x~, theta, mu) and x, r, mu of the domain's points as SX expressions of it."""
    nx, nth, nmu = dom.nx, dom.nth, dom.nmu
    y = ca.SX.sym("y", nx + nth + nmu)
    r = ca.DM(dom.o.ref.r0) + (ca.DM(dom.o.ref.G) @ y[nx:nx + nth] if nth else 0)
    mu = y[nx + nth:] if nmu else ca.DM(problem.mu0)
    return y, y[:nx] + r[:nx], r, mu


def _rbar_in_y(problem: Problem, sym, dom, lambda_constant: bool):
    """R-bar (as a vector) as an SX expression of y, or None where Sigma^r varies over Z_f."""
    p = problem
    y, x, r, mu = _in_y(p, dom)
    xt = y[:dom.nx]
    if lambda_constant:
        Sr = ca.DM.zeros(p.ne * p.ne)
    elif dom.nmu or dom.nth:
        return None, None, None
    else:
        Sr = ca.DM(sym.sigma_r(np.asarray(dom.o.ref.r0), p.mu0).T.ravel())
    E = sym.rbar_vec(x, r, mu, Sr)
    return y, xt, E


def bound_23a(problem: Problem, sym, dom, m_unit, lambda_constant: bool,
              max_boxes: int = MAX_BOXES) -> SoundCheck:
    """(23a) with the quadratic bound ``m_unit`` on all of Z_f (``dom``: the synthesis's Domain,
    ``sym``: its Symbols), by :func:`interval.branch_and_bound`."""
    p = problem
    y, xt, E = _rbar_in_y(p, sym, dom, lambda_constant)
    if y is None:
        return SoundCheck(False, "no bound: Lambda depends on (x, u) and Sigma^r of (22) varies over Z_f")
    nx = p.nx
    m = 0.5 * (m_unit + m_unit.T)
    lam, V = np.linalg.eigh(m)
    lam = np.clip(lam, 0.0, None)
    try:
        fsq = interval.IntervalFunction(ca.Function("rbar_sq_y", [y], [ca.sumsqr(E)]))
        e_val = interval.IntervalFunction(ca.Function("rbar_y", [y], [ca.densify(E)]))
        jac_y = interval.IntervalFunction(ca.Function("rbar_jac_all", [y], [ca.densify(ca.jacobian(E, y))]))
        jac = interval.IntervalFunction(ca.Function("rbar_jac_y", [y], [ca.densify(ca.jacobian(E, xt))]))
    except interval.Unsupported as exc:
        return SoundCheck(False, f"no bound: {exc}")
    mE, dim = E.shape[0], y.shape[0]
    m_scale = max(float(np.max(np.abs(m))), 1e-300)

    def test(L, U):
        # the direct enclosure: sup ||R-bar||^2 <= inf x~' m x~ over the box, with ||R-bar||^2
        # enclosed naturally and by the centered form R-bar(c) + J(box) (y - c)
        F_hi = fsq([L], [U])[0][1][:, 0]
        cen = 0.5 * (L + U)
        r_y = np.nextafter(np.maximum(U - cen, cen - L), np.inf)
        El, Eh = e_val([cen], [cen])[0]
        Jl, Jh = jac_y([L], [U])[0]
        Jabs = np.maximum(np.abs(Jl), np.abs(Jh)).reshape(len(L), dim, mE)   # column-major entries
        score = split_score(L, U, Jabs)
        spread = np.einsum("bjk,bj->bk", Jabs, r_y) * (1.0 + 1e-12)
        F_c = np.sum(np.maximum((El - spread) ** 2, (Eh + spread) ** 2), axis=1) * (1.0 + 1e-12)
        F_hi = np.minimum(F_hi, F_c)
        mid, rad = 0.5 * (L[:, :nx] + U[:, :nx]), 0.5 * (U[:, :nx] - L[:, :nx])
        c, w = mid @ V, rad @ np.abs(V)
        w = w * (1.0 + 1e-12) + 1e-300
        low = np.where((c - w > 0) | (c + w < 0), np.minimum((c - w) ** 2, (c + w) ** 2), 0.0)
        q_lo = (low @ lam) * (1.0 - 1e-10)
        ok = F_hi <= q_lo
        # the mean-value form on the box stretched to x~ = 0
        todo = np.flatnonzero(~ok)
        if len(todo):
            L0, U0 = L[todo].copy(), U[todo].copy()
            L0[:, :nx] = np.minimum(L0[:, :nx], 0.0)
            U0[:, :nx] = np.maximum(U0[:, :nx], 0.0)
            Jl, Jh = jac([L0], [U0])[0]
            Jl = Jl.reshape(len(todo), nx, mE).transpose(0, 2, 1)   # column-major entries
            Jh = Jh.reshape(len(todo), nx, mE).transpose(0, 2, 1)
            if np.all(np.isfinite(Jl)) and np.all(np.isfinite(Jh)):
                Jc, Jr = 0.5 * (Jl + Jh), 0.5 * (Jh - Jl) * (1.0 + 1e-12)
                G = np.einsum("bki,bkj->bij", Jc, Jc)
                dvec = np.einsum("bki,bkj->bi", Jr, Jr)
                a = _ALPHAS[None, :, None, None]
                Mt = m[None, None] - (1.0 + 1.0 / a) * G[:, None] - (1.0 + a) * (
                    dvec[:, None, :, None] * np.eye(nx)[None, None])
                scale = m_scale + np.max(np.abs(G), axis=(1, 2)) + np.max(dvec, axis=1)
                emin = np.linalg.eigvalsh(Mt)[..., 0]
                ok[todo] = np.any(emin >= -_EIG_TOL * scale[:, None], axis=1)
        return ok, score

    def split_score(L, U, Jabs):
        """A side's width times how much either side of (23a) can change along it over the box
        (Jabs: the largest |dR-bar/dy| over it)."""
        El, Eh = e_val([L], [U])[0]
        dF = 2.0 * np.einsum("bjk,bk->bj", Jabs, np.maximum(np.abs(El), np.abs(Eh)))
        xmax = np.maximum(np.abs(L[:, :nx]), np.abs(U[:, :nx]))
        dq = np.zeros_like(dF)
        dq[:, :nx] = 2.0 * xmax @ np.abs(m)
        return (U - L) * (dF + dq + 1e-300)

    T, c = _frame(dom)

    def witness(Y):
        """Points where (23a) is false outright (by more than rounding)."""
        x, r, mu = dom.split(Y @ T.T + c)
        F = sym.rbar(p, x, r, mu)
        q = np.sum((Y[:, :nx] @ m) * Y[:, :nx], axis=1)
        return F > q * (1.0 + 1e-9) + 1e-300

    Hy, hy, lo, hi = _coordinates(dom)
    proof = interval.branch_and_bound(Hy, hy, lo, hi, test, max_boxes, witness=witness)
    if proof.proven:
        return SoundCheck(True, f"interval bound on all of Z_f ({proof.boxes} boxes)")
    if proof.witnesses is not None:
        pts = proof.witnesses @ T.T + c
        x, r, mu = dom.split(pts)
        Yt = proof.witnesses[:, :nx]
        worst = float(np.max(sym.rbar(p, x, r, mu) / np.maximum(np.sum((Yt @ m) * Yt, axis=1), 1e-300)))
        return SoundCheck(False, f"false at {len(pts)} points of Z_f the samples missed (ratio up to {worst:.4g}, "
                                 f"found among {proof.boxes} boxes)", pts)
    return SoundCheck(False, f"no bound within {proof.boxes} boxes ({proof.open_boxes} open, "
                             f"{100 * proof.open_share:.2g} % of the box)")


def bound_theta_lambda(problem: Problem, sym, dom, limit: float, max_boxes: int = MAX_BOXES) -> SoundCheck:
    """max over Z_f of ||Lambda(x, kappa_f(x, r))||_F^2 <= limit, on all of Z_f."""
    y, x, r, mu = _in_y(problem, dom)
    try:
        f = interval.IntervalFunction(ca.Function("lam_y", [y], [sym.lam_fro(x, r, mu)]))
    except interval.Unsupported as exc:
        return SoundCheck(False, f"no bound: {exc}")
    Hy, hy, lo, hi = _coordinates(dom)
    proof = interval.bound_max(f, Hy, hy, lo, hi, limit, max_boxes)
    if proof.proven:
        return SoundCheck(True, f"theta_Lambda <= {limit:.6g} on all of Z_f (interval bound, {proof.boxes} boxes)")
    return SoundCheck(False, f"no bound of theta_Lambda by {limit:.6g} within {proof.boxes} boxes")


def assumption2(problem: Problem) -> SoundCheck:
    """Assumption 2's covariance part by structure: g-hat_Sigma - g_Sigma = L Sigma^y L^T, whatever
    the gain (both steps use the same L)."""
    return SoundCheck(True, "exact: g-hat_Sigma - g_Sigma = L Sigma^y L^T >= 0 and gamma (9) is monotone in Sigma")


def assumption3(problem: Problem) -> SoundCheck:
    """Assumption 3 (Loewner monotonicity of the predictor) by structure."""
    if problem.gain == "luenberger":
        return SoundCheck(True, "exact: g-hat(Sigma + Delta) - g-hat(Sigma) = Lambda Delta Lambda^T >= 0")
    if not np.any(np.asarray(problem.Sigma_y, float)):
        return SoundCheck(True, "exact: with Sigma^y = 0 the Kalman predictor is the Riccati map, monotone")
    return SoundCheck(False, "the Kalman gain with Sigma^y != 0: L(Sigma) Sigma^y L(Sigma)^T need not be "
                             "monotone; sampled only")
