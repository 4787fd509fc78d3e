"""Stabilizing design of Sections III-IV: terminal controller (13), terminal set O_inf(eta) (14)
used as Z_f in (8h), Corollary 3 synthesis of (rho, W_c, M_c, P_c) from (23a)-(23c), and the
numerical certificate printed by ``pacgen design``.

Equation numbers refer to the paper (On the Stability Properties of Perception-aware
Chance-constrained MPC in Uncertain Environments). Choices the paper leaves open, or where
its statements only hold with care, are documented at the function that makes them:

* Z_f(M^e) = O_inf(gamma(M^e)) (Corollary 3). Every quantity "over Z_f" (theta_Lambda, (23a)) is
  taken over the union of Z_f over all estimates, so one (rho, W_c, M_c, P_c) serves every step:
  O_inf(eta) shrinks as eta grows (Corollary 2), and since gamma(M) >= h_e mu the union over the
  covariances is O_inf(h_e mu) (or O_inf(eta_lo) when the sensing model does not involve xe).
* When C^e or D^e involve xe, the predictor evaluates them at mu^e, so R, Sigma^r and Lambda
  depend on the estimate; Corollary 3 is then certified on the design box of estimates
  ``mu0 +- options.design_sigmas sqrt(diag Sigma0)`` (default 3; :func:`mu_box`), an assumption the report states.
* R-bar of (23a): the paper's proof of (18b) uses Sigma-bar+ = Lambda Sigma-bar Lambda^T + R-bar,
  true when Lambda does not depend on (x, u). In general we take
  R-bar = Lambda Sigma^r Lambda^T + Q + R(x, u) - Sigma^r (the one-step deviation of (20b) from
  Sigma^r), which makes that identity exact and equals R(x, u) - R(r^x, r^u) when Lambda is constant.
* Corollary 3 needs the estimator gain L = L(x, u) of (20). With the Kalman gain (L depends on
  Sigma) (23a) bounds nothing: the certificate reports it as not applicable, P = "auto" uses
  M_c = 0 (so only the control part (18a) holds) and W = "auto" is refused.
* (23b) and (23c) are made strict by small documented factors (``TAU``, ``EPS_P``) so that every
  margin is positive rather than zero up to rounding.
* Assumptions 2-3 cannot hold for every measurement realization (the innovation moves mu^e by a
  Gaussian amount): what the proof of Theorem 1 uses deterministically is their covariance part,
  with the mean at its predicted value (unbiased by Assumption 1); the remainder is what the
  probability prod(1 - eps_i) accounts for. (The paper's Theorems 1-2 print prod(eps_i); it should
  read prod(1 - eps_i).) See :func:`assumption2_margin`, :func:`assumption3_margin`.
"""

from __future__ import annotations

import dataclasses
import json
import weakref
from collections import OrderedDict

import casadi as ca
import numpy as np
import scipy.linalg
from scipy.optimize import linprog, minimize

from pacgen.design import sets, sound
from pacgen.design.ingredients import Terminal, canonical
from pacgen.errors import DesignError
from pacgen.model import Model
from pacgen.problem.spec import Problem

TAU = 1e-2           # (23b) is met with slack TAU * S_c
EPS_P = 1e-2         # (23c): P_c solves the Lyapunov equation with (1 + EPS_P)(Q + K^T R K + M_c)
REL_MARGIN = 2e-2    # (23a): the fit stops when no point of Z_f found has x~' m x~ < (1 + REL_MARGIN) ||R-bar||^2
MAX_FIT_ROUNDS = 20  # fit / adversarial search / refit rounds of (23a)
ADVERSARIAL_STARTS = 6  # local maximizations of the (23a) ratio per round, from the batch and from the fit set
SEARCH_BATCH = 2_000  # new points of Z_f drawn each round of the adversarial search
N_CONFIRM = 50_000   # points of Z_f that confirm a round without new points before the fit stops
N_VERIFY = 10_000    # sampled points of Z_f for (23a) and theta_Lambda verification
VERIFY_SEED = 2024   # their seed (design and certificate use the same points)
N_FRESH = 10_000     # fresh samples of the certificate's second, independent sampled check of (23a)
FRESH_SEED = 7919    # their seed
CONFIRM_SEED = 104729  # seeds of the fit's confirmation samples (CONFIRM_SEED + round; neither VERIFY nor FRESH)
N_ASSUME = 2_000     # sampled (x, u, M) for Assumptions 2-3
SOUND_ROUNDS = 4     # refits on the points of Z_f where the interval bound found (23a) false
CHECK_TOL = 1e-9     # a margin >= -CHECK_TOL passes (LP / eigenvalue rounding)
NOTE_PROBABILITY = ("Theorems 1-2 (and Corollaries 1-3): the probability of recursive feasibility at each "
                    "step is prod_i (1 - eps_i); the paper's prod_i eps_i is a typo.")


# ----------------------------------------------------------------------------- terminal controller (13)

def lqr_gain(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """K_f of (13) (u = K_f x, so A + B K_f is stable) and the DARE solution of (A, B, Q_c, R_c)."""
    A, B, Q, R = problem.A, problem.B, problem.Q, problem.R
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        modes = unstabilizable_modes(A, B)
        if modes:
            raise DesignError("no LQR terminal controller: (system.A, system.B) is not stabilizable: " + "; ".join(
                f"the mode of eigenvalue {_cfmt(lam)} (|lambda| = {abs(lam):.4g} >= 1) is not moved by any input: "
                f"w' B = 0 for its left eigenvector w = [{', '.join(_cfmt(v) for v in w)}], so w' x evolves as "
                "w' x+ = lambda w' x whatever u" for lam, w in modes)
                + "; give system.B an input acting on it (or make the mode stable)") from exc
        raise DesignError(f"no LQR terminal controller: the DARE of (A, B, Q_c, R_c) has no solution ({exc})") from exc
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    K[np.abs(K) < 1e-14 * max(1.0, np.max(np.abs(K)))] = 0.0  # exact zeros for inputs without effect
    return K, P


def unstabilizable_modes(A, B, tol=1e-9):
    """The modes of A that no input moves and that are not stable (Hautus test: rank
    [A - lambda I, B] < n for an eigenvalue |lambda| >= 1), each as (lambda, w) with w the unit
    left null vector of [A - lambda I, B], so w' A = lambda w' and w' B = 0. Empty iff (A, B) is
    stabilizable, the condition for the DARE of (13) to have a stabilizing solution."""
    n = A.shape[0]
    out = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - tol or any(abs(lam - m) < 1e-9 for m, _ in out):
            continue
        U, sv, _ = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]))
        if sv[-1] <= tol * max(1.0, sv[0]):
            w = U[:, -1].conj()
            w = w / w[np.argmax(np.abs(w))]                  # largest entry 1: a readable direction
            out.append((complex(lam), w / np.linalg.norm(w)))
    return out


def _cfmt(z) -> str:
    z = complex(z)
    return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"


def feedforward(problem: Problem, K_f: np.ndarray) -> np.ndarray:
    """F_f of (13) for r = (r^x, r^u): kappa_f = r^u + K_f (x - r^x), so r^x is the closed-loop steady state."""
    return np.hstack([-K_f, np.eye(problem.nu)]) + 0.0  # + 0.0: no negative zeros


def reference_set(problem: Problem) -> sets.ReferenceSet:
    """Admissible references H^r r <= K^r of (14): steady states inside the [reference] bounds."""
    p = problem
    return sets.reference_set(p.A, p.B, p.r_x, p.r_u, np.concatenate([p.r_x_min, p.r_u_min]),
                              np.concatenate([p.r_x_max, p.r_u_max]))


def steady_state_residual(problem: Problem, K_f, F_f, ref: sets.ReferenceSet) -> float:
    """max over the admissible references (r0 and r0 + G e_j) of |x_ss - r^x| + |kappa_f(x_ss, r) - r^u|,
    x_ss = (I - A - B K_f)^-1 B F_f r: zero iff the reference is the steady state of (11a), (13)."""
    p = problem
    A_K = p.A + p.B @ K_f
    worst = 0.0
    for r in [ref.r0] + [ref.r0 + ref.G[:, j] for j in range(ref.ntheta)]:
        x_ss = np.linalg.solve(np.eye(p.nx) - A_K, p.B @ F_f @ r)
        u_ss = K_f @ x_ss + F_f @ r
        worst = max(worst, float(np.max(np.abs(x_ss - r[:p.nx]))), float(np.max(np.abs(u_ss - r[p.nx:]))))
    return worst


def check_jointly_feasible(problem: Problem) -> None:
    """The state constraints (12) and the chance rows (9) with the environment at its prior mean
    and no tightening, h_s x + h_e mu0 <= h_b, must hold together for some x: every tightening
    gamma(M) >= h_e mu only removes states. If they cannot, the rows of the infeasibility
    certificate (:func:`sets.farkas_rows`) are named, with the certificate's combination."""
    p = problem
    rows, names = [], []
    for i in range(p.nx):
        e = np.eye(p.nx)[i]
        if np.isfinite(p.x_max[i]):
            rows.append((e, p.x_max[i]))
            names.append(f"system.x_max[{i}]: x[{i}] <= {p.x_max[i]:g}")
        if np.isfinite(p.x_min[i]):
            rows.append((-e, -p.x_min[i]))
            names.append(f"system.x_min[{i}]: x[{i}] >= {p.x_min[i]:g}")
    for k, (a, b) in enumerate(zip(p.Hx, p.Kx)):
        rows.append((a, b))
        names.append(f"system.Hx[{k}] x <= system.Kx[{k}] = {b:g}")
    for i in range(p.nc):
        b = p.h_b[i] - p.h_e[i] @ p.mu0
        rows.append((p.h_s[i], b))
        names.append(f"chance_constraints[{i}]: h_s x <= h_b - h_e mu0 = {b:g}")
    if not rows:
        return
    H = np.array([a for a, _ in rows]).reshape(-1, p.nx)
    h = np.array([b for _, b in rows])
    found = sets.farkas_rows(H, h)
    if found is None:
        return
    idx, y = found
    raise DesignError("the constraints cannot hold together for any state (with the environment at its prior "
                      "mean mu0 and no tightening; the chance constraints only tighten further): "
                      + "; ".join(names[i] for i in idx)
                      + f". Infeasibility certificate: the combination with weights "
                      f"{', '.join(f'{y[i] / y[idx].max():.3g}' for i in idx)} of these rows reads 0 <= "
                      f"{float(y @ h) / y[idx].max():.4g}")


def terminal_controller(problem: Problem):
    """(K_f, F_f) of (13): LQR of (A, B, Q_c, R_c) unless terminal.K_f is given; checked."""
    p = problem
    K = lqr_gain(p)[0] if p.K_f is None else np.array(p.K_f, float)
    radius = max(abs(np.linalg.eigvals(p.A + p.B @ K)))
    if radius >= 1.0:
        raise DesignError(f"terminal.K_f does not stabilize A + B K_f (spectral radius {radius:.4g} >= 1), "
                          "so no terminal set O_inf and no Lyapunov P_c (23c) exist")
    K = canonical(K)
    return K, canonical(feedforward(p, K))


# ----------------------------------------------------------------------------- design object

@dataclasses.dataclass(frozen=True, eq=False)
class Design:
    """Everything designed for one problem; ``terminal`` is what the OCP uses."""

    K_f: np.ndarray
    F_f: np.ndarray
    o_inf: sets.OInf
    theta_Lambda: float
    lambda_constant: bool
    rho: float
    W_c: float
    S_c: float
    M_c: np.ndarray
    P_c: np.ndarray
    mu_box: tuple | None            # (lo, hi) of estimates covered, when sensing involves xe
    applicable: bool                # Corollary 3 applies (Luenberger-type gain of (20))
    reason: str                     # why not, or why (23b) has no solution, else ""
    sources: dict                   # {"W": "auto"|"given", "P": "auto"|"given"}
    m_unit: np.ndarray              # quadratic bound of ||R-bar||_F^2 (M_c = W_c (1 + rho) m_unit)
    terminal: Terminal
    notes: tuple = ()
    fit_points: np.ndarray | None = None  # the points of Z_f (23a) was fitted and verified on
    fit_rounds: int = 0                   # fit / adversarial search rounds used
    fit_converged: bool = False           # the last round found no point below REL_MARGIN
    bound_23a: "sound.SoundCheck | None" = None  # the interval bound of (23a) on all of Z_f


_CACHE: "weakref.WeakKeyDictionary[Problem, Design]" = weakref.WeakKeyDictionary()
# designs by spec content, the most recently used last: a campaign over many specs keeps only the
# last CONTENT_CACHE_SIZE of them (each holds its terminal set's polytope)
_CONTENT_CACHE: "OrderedDict[str, Design]" = OrderedDict()
CONTENT_CACHE_SIZE = 32


def _content_key(problem: Problem):
    if callable(problem.C) or callable(problem.D):
        return None
    return json.dumps(problem.to_dict(), sort_keys=True, default=str)


def synthesize(problem: Problem) -> Design:
    """The stabilizing design (cached per problem: the same spec gives the same object)."""
    if problem in _CACHE:
        return _CACHE[problem]
    key = _content_key(problem)
    if key is not None and key in _CONTENT_CACHE:
        d = _CONTENT_CACHE[key]
        _CONTENT_CACHE.move_to_end(key)
    else:
        d = _synthesize(problem)
        if key is not None:
            _CONTENT_CACHE[key] = d
            while len(_CONTENT_CACHE) > CONTENT_CACHE_SIZE:
                _CONTENT_CACHE.popitem(last=False)
    _CACHE[problem] = d
    return d


def terminal(problem: Problem) -> Terminal:
    """Terminal ingredients for the OCP (8): kappa_f (13), P_c (21b)/(23c), W_c (22)/(23b) and the
    terminal set (8h) Z_f = O_inf(gamma(M-hat_N)) (off with options.terminal_set = false)."""
    return synthesize(problem).terminal


def mu_box(problem: Problem):
    """Design box of estimates when C^e/D^e involve xe: mu0 +- options.design_sigmas sqrt(diag Sigma0)
    (None otherwise)."""
    if not Model(problem).sensing_uses_xe:
        return None
    s = float(problem.options["design_sigmas"]) * np.sqrt(np.diag(problem.Sigma0))
    return problem.mu0 - s, problem.mu0 + s


# ----------------------------------------------------------------------------- Z_f domain

class Domain:
    """Union of Z_f = O_inf(gamma(M)) over the estimates, as a polytope in v = (x, theta[, mu])."""

    def __init__(self, problem: Problem, o: sets.OInf, box):
        p = problem
        self.problem, self.o, self.box = p, o, box
        self.nx, self.nth = p.nx, o.ref.ntheta
        if box is None:
            H = np.hstack([o.Hx, o.Hth])
            h = o.h - o.Heta @ o.eta_lo
            self.nmu = 0
        else:
            ne = p.ne
            H = np.hstack([o.Hx, o.Hth, o.Heta @ p.h_e])
            h = o.h.copy()
            I = np.eye(ne)
            pad = np.zeros((ne, p.nx + self.nth))
            H = np.vstack([H, np.hstack([pad, I]), np.hstack([pad, -I])])
            h = np.concatenate([h, box[1], -box[0]])
            self.nmu = ne
        self.H, self.h = sets.normalize(H, h)
        self.lo, self.hi = sets.bounding_box(self.H, self.h)

    def split(self, V):
        V = np.atleast_2d(V)
        nx, nth = self.nx, self.nth
        x = V[:, :nx]
        r = self.o.ref.r0 + V[:, nx:nx + nth] @ self.o.ref.G.T
        mu = V[:, nx + nth:] if self.nmu else np.tile(self.problem.mu0, (len(V), 1))
        return x, r, mu

    def sample(self, n, seed):
        return sets.sample(self.H, self.h, n, np.random.default_rng(seed), self.lo, self.hi)

    def vertices(self):
        try:
            return sets.vertices(self.H, self.h)
        except (DesignError, Exception):  # degenerate (flat) domains: sampling covers them
            return np.zeros((0, self.H.shape[1]))


# ----------------------------------------------------------------------------- symbolic pieces

def eval_map(f: ca.Function, *args):
    """Evaluate a CasADi function column-wise on n points (args: arrays n x dim)."""
    n = args[0].shape[0]
    out = f.map(n)(*[np.asarray(a, float).T for a in args])
    if isinstance(out, (list, tuple)):
        return [np.asarray(o) for o in out]
    return np.asarray(out)


class Symbols:
    """Lambda(x, u) and R-bar(x, u) of (20), (23a) as CasADi functions."""

    def __init__(self, problem: Problem, K_f, F_f):
        p, m = problem, Model(problem)
        self.model = m
        x, mu = ca.SX.sym("x", p.nx), ca.SX.sym("mu", p.ne)
        r = ca.SX.sym("r", p.nx + p.nu)
        u = ca.DM(K_f) @ x + ca.DM(F_f) @ r                      # kappa_f (13)
        C, D = m.sensing(x, u, mu)
        L = ca.DM(p.L) if p.gain == "luenberger" else None
        self.luenberger = L is not None
        if L is None:
            return
        Lam = ca.DM(p.Ae) + L @ C
        self.lam_fro = ca.Function("lam_fro", [x, r, mu], [ca.sumsqr(Lam)])
        Sz = ca.DM(p.Sigma_zeta)
        R = L @ D @ Sz @ D.T @ L.T
        Cr, Dr = m.sensing(r[:p.nx], r[p.nx:], mu)
        Rr = L @ Dr @ Sz @ Dr.T @ L.T
        Lam_r = ca.DM(p.Ae) + L @ Cr
        self.lambda_constant = not bool(ca.depends_on(ca.vec(Lam), ca.vertcat(x, r, mu)))
        Sr_v = ca.SX.sym("Sr", p.ne * p.ne)                       # column-major Sigma^r
        Sr = ca.reshape(Sr_v, p.ne, p.ne)
        Qe = ca.DM(p.Be @ p.Sigma_psi @ p.Be.T)
        if self.lambda_constant:
            Rbar = R - Rr                                         # (23a) as in the paper
        else:
            Rbar = Lam @ Sr @ Lam.T + Qe + R - Sr                 # exact one-step deviation (see module doc)
        self.rbar_sq = ca.Function("rbar_sq", [x, r, mu, Sr_v], [ca.sumsqr(Rbar)])
        self.rbar_vec = ca.Function("rbar_vec", [x, r, mu, Sr_v], [ca.vec(Rbar)])
        self.lam_r_fro = ca.Function("lam_r", [r, mu], [ca.sumsqr(Lam_r)])

    def sigma_r(self, r, mu):
        p = self.model.problem
        return self.model.sigma_ref(r[:p.nx], r[p.nx:], mu)

    def rbar(self, problem, x, r, mu):
        """||R-bar||_F^2 at n points."""
        n = x.shape[0]
        if self.lambda_constant:
            Sr = np.zeros((n, problem.ne * problem.ne))
        elif not self.model.sensing_uses_xe and np.allclose(r, r[0]):
            Sr = np.tile(self.sigma_r(r[0], mu[0]).T.ravel(), (n, 1))
        else:
            Sr = np.array([self.sigma_r(r[i], mu[i]).T.ravel() for i in range(n)])
        out = eval_map(self.rbar_sq, x, r, mu, Sr)
        return np.asarray(out).ravel()

    def lam(self, x, r, mu):
        return np.asarray(eval_map(self.lam_fro, x, r, mu)).ravel()


# ----------------------------------------------------------------------------- Corollary 3

def _theta_lambda(sym: Symbols, dom: Domain, V) -> float:
    """theta_Lambda = max over Z_f of ||Lambda(x, kappa_f(x, r))||_F^2 (Corollary 3): exact when
    Lambda is constant, else the max over vertices and samples refined by a local optimization."""
    x, r, mu = dom.split(V[:1])
    if sym.lambda_constant:
        return float(sym.lam(x, r, mu)[0])
    vals = sym.lam(*dom.split(V))
    best = float(vals.max())
    cons = {"type": "ineq", "fun": lambda v: dom.h - dom.H @ v, "jac": lambda v: -dom.H}
    for i in np.argsort(-vals)[:5]:
        res = minimize(lambda v: -float(sym.lam(*dom.split(v[None]))[0]), V[i], constraints=[cons],
                       method="SLSQP", options={"maxiter": 100})
        if np.all(dom.H @ res.x <= dom.h + 1e-9):
            best = max(best, -float(res.fun))
    return best


def verification_points(dom: "Domain") -> np.ndarray:
    """The points of Z_f on which (23a) is fitted and then verified: the vertices of the domain
    polytope and N_VERIFY uniform samples (fixed seed, so design and certificate see the same)."""
    return np.vstack([dom.vertices(), dom.sample(N_VERIFY, seed=VERIFY_SEED)])


def _near_reference(dom: "Domain", V, nx, rng):
    """Points r^x + t d for t = 1e-4 of the state span, d the coordinate axes and random unit
    directions, with the (theta, mu) of random points of V: the ratio ||R-bar||^2 / ||x~||^2 tends
    there to the squared directional derivative of R-bar, which a quadratic bound must cover too."""
    span = np.maximum(dom.hi[:nx] - dom.lo[:nx], 1e-6)
    dirs = np.vstack([np.eye(nx), -np.eye(nx), rng.standard_normal((8 * nx * nx, nx))])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    base = V[rng.integers(0, len(V), len(dirs))].copy()
    _, rb, _ = dom.split(base)
    base[:, :nx] = rb[:, :nx] + 1e-4 * dirs * span
    return base[np.all(base @ dom.H.T <= dom.h, axis=1)]


def _ray_points(dom: "Domain", V, dirs, nx, rng, bases=3):
    """Points r^x + t d along the unit state directions ``dirs`` at fractions of the distance to the
    boundary of the polytope, with the (theta, mu) of ``bases`` random points of V: the rays from
    the reference on which the ratio ||R-bar||^2 / ||x~||^2 of (23a) varies with the distance only."""
    out = []
    dv = np.zeros((len(dirs), V.shape[1]))
    dv[:, :nx] = dirs
    for b in V[rng.integers(0, len(V), bases)]:
        v0 = b.copy()
        v0[:nx] = dom.split(b[None])[1][0, :nx]
        if np.any(dom.H @ v0 > dom.h):
            continue
        hd = dv @ dom.H.T                                     # (directions, rows)
        room = dom.h - dom.H @ v0
        t_max = np.min(np.where(hd > 1e-12, room / np.where(hd > 1e-12, hd, 1.0), np.inf), axis=1)
        t_max = np.where(np.isfinite(t_max), t_max, 0.0)
        for frac in (0.05, 0.2, 0.5, 0.8, 0.99):
            out.append(v0 + frac * t_max[:, None] * dv)
    return np.vstack(out) if out else np.zeros((0, V.shape[1]))


def _eigen_probes(dom: "Domain", M, V, nx, rng, jitter=4):
    """:func:`_ray_points` along the eigenvectors of M, both signs, a few jittered copies of each,
    and random directions near the span of the weak ones (eigenvalue <= 1e-6 of the largest).
    The ratio ||R-bar||^2 / x~^T M x~ is largest where x~^T M x~ is small, along M's weak
    directions; a line of them is a set that random samples of Z_f rarely come near."""
    lam, vec = np.linalg.eigh(M)
    dirs = []
    for k in range(nx):
        for sign in (1.0, -1.0):
            d = sign * vec[:, k]
            dirs.append(d)
            dirs.extend(d + 0.1 * rng.standard_normal((jitter, nx)))
    weak = vec[:, lam <= 1e-6 * max(lam[-1], 1e-300)]
    if weak.shape[1] > 1:                                  # its basis is arbitrary: random combinations
        comb = weak @ rng.standard_normal((weak.shape[1], 10 * nx))
        dirs.extend(comb.T + 0.1 * np.linalg.norm(comb, axis=0)[:, None] * rng.standard_normal((10 * nx, nx)))
    dirs = np.array(dirs)
    return _ray_points(dom, V, dirs / np.linalg.norm(dirs, axis=1, keepdims=True), nx, rng)


def _quad_coef(Xt, iu):
    """x~^T M x~ = sum_{i<=j} c_ij M_ij with c_ii = x~_i^2, c_ij = 2 x~_i x~_j."""
    C = Xt[:, iu[0]] * Xt[:, iu[1]]
    C[:, iu[0] != iu[1]] *= 2.0
    return C


def _sym_from_upper(vals, nx, iu):
    M = np.zeros((nx, nx))
    M[iu] = vals
    return M + M.T - np.diag(np.diag(M))


def _ratio(problem, sym: "Symbols", dom: "Domain", M, V):
    """||R-bar||^2 / x~^T M x~ at the points V (0 where R-bar = 0). x~^T M x~ is floored at
    1e-12 lambda_max(M) ||x~||^2, so a direction M does not weigh counts as nearly unbounded
    rather than as a division by zero."""
    x, r, mu = dom.split(V)
    F = sym.rbar(problem, x, r, mu)
    Xt = x - r[:, :problem.nx]
    floor = 1e-12 * max(float(np.max(np.linalg.eigvalsh(M))), 1e-300) * np.sum(Xt ** 2, axis=1)
    q = np.maximum(np.sum((Xt @ M) * Xt, axis=1), floor)
    return np.where(F > 0, F / np.maximum(q, 1e-300), 0.0)


def _worst_points(problem, sym: "Symbols", dom: "Domain", M, starts, target):
    """Adversarial search of (23a): maximize the ratio ||R-bar||^2 / x~^T M x~ over the domain
    polytope (SLSQP from ``starts``); returns the points where it exceeds ``target``."""
    cons = {"type": "ineq", "fun": lambda v: dom.h - dom.H @ v, "jac": lambda v: -dom.H}
    found = []
    for v0 in starts:
        out = minimize(lambda v: -float(_ratio(problem, sym, dom, M, v[None])[0]), v0, constraints=[cons],
                       method="SLSQP", options={"maxiter": 60})
        if np.all(dom.H @ out.x <= dom.h + 1e-9) and -out.fun > target:
            found.append(out.x)
    return found


def _fit_lp(Xt, F, cY, cuts, iu, grow):
    """The LP of :func:`_quadratic_bound`: min tr(Y M) s.t. x~^T M x~ >= grow ||R-bar||^2 at every
    point and d^T M d >= 0 for every cut direction d. Rows are divided by ||x~||^2, M by the
    largest ratio ||R-bar||^2 / ||x~||^2 and each row by its own, so every tolerance of the solver
    is relative to the data."""
    nx = Xt.shape[1]
    nrm = np.sum(Xt ** 2, axis=1)
    ok = nrm > 1e-24
    ratio = F[ok] / nrm[ok]
    scale = max(float(ratio.max(initial=0.0)), 1e-300)
    # each row divided by its own ratio (floored at 1e-6 of the largest): the solver's absolute
    # feasibility tolerance is then relative to every point's own ||R-bar||^2, not to the largest
    w = 1.0 / np.maximum(ratio / scale, 1e-6)
    A_ub = -_quad_coef(Xt[ok], iu) / nrm[ok, None] * w[:, None]
    b_ub = -grow * ratio / scale * w
    if cuts:
        A_ub = np.vstack([A_ub, -_quad_coef(np.array(cuts), iu)])
        b_ub = np.concatenate([b_ub, np.zeros(len(cuts))])
    res = linprog(cY, A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * len(cY), method="highs-ds")
    if res.status != 0:
        raise DesignError(f"no quadratic bound M_c for (23a) ({res.message}): ||R-bar||_F^2 does not "
                          "vanish quadratically at the reference")
    return scale * _sym_from_upper(res.x, nx, iu)


def _quadratic_bound(problem, sym: "Symbols", dom: "Domain", V_verify, seed=1):
    """m_unit >= 0 with (x - r^x)^T m_unit (x - r^x) >= ||R-bar||_F^2 on Z_f with relative margin
    REL_MARGIN, for (23a).

    Fitted on the points where it is then verified (``V_verify``: vertices and samples of Z_f)
    plus points close to r^x in many directions and along rays from it (:func:`_ray_points`), by
    an LP over the entries of m_unit that minimizes tr(Y m_unit), Y = sum_k A_K^k A_K^k^T (the
    trace of the P_c it adds through (23c)), with x~^T m_unit x~ >= (1 + 2 REL_MARGIN) ||R-bar||^2
    at every point; cutting planes enforce m_unit >= 0 (a small negative eigenvalue left is
    clipped, which only enlarges m_unit). Then iterated: each round draws a new batch of
    SEARCH_BATCH points of Z_f, adds points along the weak directions of m_unit
    (:func:`_eigen_probes`) and maximizes the ratio ||R-bar||^2 / x~^T m_unit x~ over the polytope
    (SLSQP) from the worst points of the batch and of the fit set; every point whose relative
    margin is below REL_MARGIN joins the fit set and the LP is solved again, until a round finds
    none, confirmed on N_CONFIRM further points of Z_f (at most MAX_FIT_ROUNDS).

    The LP is scaled by the ratios (:func:`_fit_lp`), so a flatter noise (a smaller ||R-bar||)
    never gets a looser fit; on the same points its feasible set only grows when ||R-bar||
    shrinks pointwise, so its optimum never grows. Returns (m_unit, the fit points with the
    adversarial ones, the rounds used, whether the last round found no point below the margin)."""
    p = problem
    nx = p.nx
    rng = np.random.default_rng(seed)
    x, r, mu = dom.split(V_verify)
    if np.max(sym.rbar(p, x, r, mu), initial=0.0) <= 1e-300:
        return np.zeros((nx, nx)), V_verify, 0, True
    dirs = rng.standard_normal((8 * nx * nx, nx))
    rays = _ray_points(dom, V_verify, dirs / np.linalg.norm(dirs, axis=1, keepdims=True), nx, rng)
    V = np.vstack([V_verify, _near_reference(dom, V_verify, nx, rng), rays])
    cuts = []
    target = 1.0 / (1.0 + REL_MARGIN)
    M, converged, rounds = np.zeros((nx, nx)), False, 0
    x, r, mu = dom.split(V)
    F = sym.rbar(p, x, r, mu)
    while rounds < MAX_FIT_ROUNDS:
        M = _fit_psd(dom, x - r[:, :nx], F, cuts)
        rounds += 1
        batch = np.vstack([dom.sample(SEARCH_BATCH, seed=VERIFY_SEED + rounds), _eigen_probes(dom, M, V, nx, rng)])
        rb = _ratio(p, sym, dom, M, batch)
        rv = _ratio(p, sym, dom, M, V)
        starts = np.vstack([batch[np.argsort(-rb)[:ADVERSARIAL_STARTS]], V[np.argsort(-rv)[:ADVERSARIAL_STARTS]]])
        new = [batch[rb > target]] + [np.array(v)[None] for v in _worst_points(p, sym, dom, M, starts, target)]
        new = np.vstack(new)
        if not len(new):
            # a round without new points is confirmed on a large sample before the fit stops: the
            # ratio can exceed the bound on a small part of Z_f (near a face of the estimate box)
            # that a batch misses and the certificate's fresh samples then hit
            wide = dom.sample(N_CONFIRM, seed=CONFIRM_SEED + rounds)
            rw = _ratio(p, sym, dom, M, wide)
            over = wide[rw > target]
            if len(over):
                found = _worst_points(p, sym, dom, M, over[np.argsort(-rw[rw > target])[:ADVERSARIAL_STARTS]], target)
                new = np.vstack([over] + [np.array(v)[None] for v in found])
        if not len(new):
            converged = True
            break
        xn, rn, mun = dom.split(new)
        V, x, r, mu = np.vstack([V, new]), np.vstack([x, xn]), np.vstack([r, rn]), np.vstack([mu, mun])
        F = np.concatenate([F, sym.rbar(p, xn, rn, mun)])
    if not converged:
        # the last round's points join the fit, and the bound is enlarged (scaled or a ridge added)
        # to cover the points of a last confirmation sample above it: the fit stopped at its round
        # limit while still finding points, which the LP's points alone then leave uncovered
        M = _fit_psd(dom, x - r[:, :nx], F, cuts)
        wide = dom.sample(N_CONFIRM, seed=CONFIRM_SEED + rounds + 1)
        V = np.vstack([V, wide])
        M = _cover(p, sym, dom, M, V, _trace_weight(dom))
    return M, V, rounds, converged


def _trace_weight(dom: "Domain"):
    """Y = sum_k A_K^k A_K^k^T: tr(Y M) is the trace of the P_c that M adds through (23c)."""
    return scipy.linalg.solve_discrete_lyapunov(dom.o.A_K, np.eye(dom.nx))


def _fit_psd(dom: "Domain", Xt, F, cuts):
    """:func:`_fit_lp` with cutting planes d^T M d >= 0 along negative eigenvectors (added to
    ``cuts``) until M >= 0 up to 1e-6 of its scale; what is left negative is clipped, which only
    enlarges M, so the bound still holds at every point."""
    nx = Xt.shape[1]
    iu = np.triu_indices(nx)
    Y = _trace_weight(dom)
    cY = np.where(iu[0] == iu[1], Y[iu], 2.0 * Y[iu])
    for _ in range(MAX_FIT_ROUNDS):
        M = _fit_lp(Xt, F, cY, cuts, iu, 1.0 + 2.0 * REL_MARGIN)
        w, Vec = np.linalg.eigh(M)
        if w[0] >= -1e-6 * max(1e-300, abs(w[-1])):
            break
        cuts.extend(list(Vec[:, w < 0].T))
    M = (Vec * np.clip(w, 0.0, None)) @ Vec.T
    return 0.5 * (M + M.T)


def _sound_refit(problem, sym: "Symbols", dom: "Domain", M, V, lambda_constant):
    """The interval bound of (23a) (:func:`sound.bound_23a`) on the fitted M. Where it finds points
    of Z_f at which the bound fails, the local maxima of the ratio ||R-bar||^2 / x~' M x~ from them
    are found and M is enlarged to cover them all with the design margin, by the cheaper (in the
    trace of the P_c it adds through (23c)) of a scaling k M (the LP's shape kept) and a ridge
    M + delta I (for points along directions M hardly weighs, where ||R-bar|| is small but not
    zero), at most SOUND_ROUNDS times, each bound with the spec's options.design_boxes boxes. Returns
    (M, the fit points with those found, the last bound's outcome)."""
    p = problem
    Y = _trace_weight(dom)
    boxes = int(p.options["design_boxes"])
    for _ in range(SOUND_ROUNDS):
        check = sound.bound_23a(p, sym, dom, M, lambda_constant, boxes)
        if check.counterexamples is None:
            return M, V, check
        new = check.counterexamples
        found = _worst_points(p, sym, dom, M, new[:ADVERSARIAL_STARTS], 0.0)
        new = np.vstack([new] + [np.asarray(v)[None] for v in found])
        V = np.vstack([V, new])
        M = _cover(p, sym, dom, M, new, Y)
    return M, V, sound.bound_23a(p, sym, dom, M, lambda_constant, boxes)


def _cover(problem, sym: "Symbols", dom: "Domain", M, points, Y):
    """M enlarged to hold (23a) at ``points`` with the design margin, by the cheaper (in tr(Y M),
    the trace of the P_c it adds through (23c)) of a scaling k M (the fitted shape kept) and a
    ridge M + delta I (for points along directions M hardly weighs, where ||R-bar|| is small but
    not zero)."""
    p = problem
    x, r, mu = dom.split(points)
    Xt = x - r[:, :p.nx]
    need = (1.0 + 2.0 * REL_MARGIN) * sym.rbar(p, x, r, mu)
    q = np.sum((Xt @ M) * Xt, axis=1)
    scale = max(1.0, float(np.max(need / np.maximum(q, 1e-300))))
    ridge = max(0.0, float(np.max((need - q) / np.maximum(np.sum(Xt ** 2, axis=1), 1e-300))))
    if (scale - 1.0) * np.trace(Y @ M) <= ridge * np.trace(Y):
        return scale * M
    return M + ridge * np.eye(p.nx)


def verify_23a(problem, sym: "Symbols", dom: "Domain", m_unit, V) -> float:
    """(23a) on the points V: the largest ratio ||R-bar||^2 / x~^T m_unit x~ (<= 1 holds; the
    relative margin is 1 / ratio - 1, 0 ratio where R-bar vanishes)."""
    return float(np.max(_ratio(problem, sym, dom, m_unit, V), initial=0.0))


def choose_rho_W(problem: Problem, theta: float):
    """(rho, W_c, reason) from (23b) S_c <= W_c [1 - (1 + 1/rho) theta_Lambda^2].

    W = "auto": minimize W_c (1 + rho) (the factor of M_c in (23a), hence of P_c) subject to (23b)
    with slack TAU S_c; the optimum is rho = theta/(1 - theta), W_c = (1 + TAU) S_c / (1 - theta).
    W given: the smallest rho meeting (23b) with slack TAU S_c (or half the available slack).
    A design exists only if theta_Lambda < 1 (then some rho makes (1 + 1/rho) theta^2 < 1)."""
    S = float(problem.S)
    if theta >= 1.0:
        L, theta_L = suggested_gain(problem)
        reason = (f"(23b) needs (1 + 1/rho) theta_Lambda^2 < 1 for some rho > 0, i.e. theta_Lambda < 1, but "
                  f"theta_Lambda = max ||Lambda||_F^2 over Z_f = {theta:.6g} >= 1 (Lambda = A^e + L C^e): the "
                  "estimator (20) does not contract the covariance fast enough in the Frobenius norm; choose "
                  f"estimator.L so that ||A^e + L C^e||_F^2 < 1, e.g. estimator.L = {L.tolist()} "
                  f"(||A^e + L C^e||_F^2 = {theta_L:.3g} at the reference)")
        return 1.0, (float(problem.W) if not isinstance(problem.W, str) else float("nan")), reason
    if isinstance(problem.W, str):
        rho = theta / (1.0 - theta) if theta > 0 else 1e6
        return rho, (1.0 + TAU) * S / (1.0 - theta), ""
    W, t = float(problem.W), theta ** 2
    for slack in (TAU, None):
        target = S * (1.0 + slack) if slack is not None else 0.5 * (S + W * (1.0 - t))
        inv = (1.0 - target / W) / t - 1.0 if t > 0 else np.inf
        if inv > 0:
            return (1.0 / inv if np.isfinite(inv) else 1e6), W, ""
        if W * (1.0 - t) <= S:
            break
    rho = theta / (1.0 - theta) if theta > 0 else 1e6
    reason = (f"cost.W = {W:g} is too small for (23b): it needs W_c > S_c / (1 - theta_Lambda^2) = "
              f"{S / (1.0 - t):.6g} (S_c = {S:g}, theta_Lambda = {theta:.6g}); use cost.W = \"auto\"")
    return rho, W, reason


THETA_REMEDY = 0.5   # theta_Lambda the suggested estimator gain aims at, at the reference


def suggested_gain(problem: Problem) -> tuple[np.ndarray, float]:
    """A Luenberger gain L of (20) with a smaller theta_Lambda = ||A^e + L C^e||_F^2, for the remedy
    of a failing (23b) (or of a Kalman gain, for which Corollary 3 does not apply).

    With C^e at the reference (r^x, r^u, mu0), L_ls = -A^e C^e+ minimizes ||A^e + L C^e||_F; the
    gain is a L_ls with the smallest a in [0, 1] that gives ||A^e + a L_ls C^e||_F^2 <= THETA_REMEDY
    (a quadratic in a), the smallest step from L = 0 toward it, since a larger gain passes more
    measurement noise into R-bar of (23a). When even a = 1 does not get there it is L_ls.
    Returns (L, ||A^e + L C^e||_F^2 at the reference)."""
    p = problem
    C, _ = Model(p).sensing_np(p.r_x, p.r_u, p.mu0)
    L_ls = -p.Ae @ np.linalg.pinv(C)
    G = L_ls @ C
    a0, a1, a2 = float(np.sum(p.Ae ** 2)), 2.0 * float(np.sum(p.Ae * G)), float(np.sum(G ** 2))
    roots = np.roots([a2, a1, a0 - THETA_REMEDY]) if a2 > 0 else np.zeros(0)
    cand = sorted(float(r.real) for r in roots if abs(r.imag) < 1e-12 and 0.0 <= r.real <= 1.0)
    a = 0.0 if a0 <= THETA_REMEDY else (cand[0] if cand else 1.0)
    L = canonical(a * L_ls)
    return L, float(np.sum((p.Ae + L @ C) ** 2))


def lyapunov_P(A_K, K_f, Q, R, M):
    """P_c of (23c): P = A_K^T P A_K + (1 + EPS_P)(Q_c + K_f^T R_c K_f + M_c) (strict by EPS_P)."""
    Z = (1.0 + EPS_P) * (Q + K_f.T @ R @ K_f + M)
    P = scipy.linalg.solve_discrete_lyapunov(A_K.T, Z)
    return 0.5 * (P + P.T)


def _synthesize(problem: Problem) -> Design:
    p = problem
    check_jointly_feasible(p)
    K, F = terminal_controller(p)
    ref = reference_set(p)
    res = steady_state_residual(p, K, F, ref)
    if res > 1e-8 * max(1.0, np.max(np.abs(ref.r0))):
        raise DesignError(f"F_f of (13) does not make the reference the closed-loop steady state "
                          f"(residual {res:.3g})")
    o = sets.maximal_output_admissible_set(p, K, F, ref)
    A_K = p.A + p.B @ K
    box = mu_box(p)
    dom = Domain(p, o, box)
    sym = Symbols(p, K, F)
    notes = [NOTE_PROBABILITY]
    if box is not None:
        notes.append("C^e/D^e involve xe (evaluated at mu^e): Corollary 3 is certified for estimates in "
                     f"mu0 +- {p.options['design_sigmas']:g} sqrt(diag Sigma0) = [{_fmt(box[0])}, {_fmt(box[1])}] "
                     "(options.design_sigmas)")
    sources = {"W": "auto" if isinstance(p.W, str) else "given", "P": "auto" if isinstance(p.P, str) else "given"}
    if not sym.luenberger:
        reason = ("Corollary 3 needs the estimator (20) with a gain L = L(x, u); with estimator.gain = 'kalman' "
                  "L depends on Sigma, so (23a)-(23b) do not bound the perception cost (18b)")
        if isinstance(p.W, str):
            raise DesignError(f"cost.W = 'auto': {reason}; give cost.W or use a Luenberger gain")
        theta, rho, W, m_unit, applicable, lam_const = float("nan"), float("nan"), float(p.W), \
            np.zeros((p.nx, p.nx)), False, False
        fit_points, fit_rounds, converged, bound = None, 0, False, None
        notes.append("P_c = 'auto' uses M_c = 0 (control part (18a) only): " + reason)
    else:
        applicable, lam_const = True, sym.lambda_constant
        V_fit = verification_points(dom)
        theta = _theta_lambda(sym, dom, V_fit)
        rho, W, reason = choose_rho_W(p, theta)
        if reason and isinstance(p.W, str):
            raise DesignError(f"no stabilizing design (Corollary 3): {reason}")
        m_unit, fit_points, fit_rounds, converged = _quadratic_bound(p, sym, dom, V_fit)
        if np.any(m_unit):
            m_unit, fit_points, bound = _sound_refit(p, sym, dom, m_unit, fit_points, lam_const)
        else:
            bound = sound.SoundCheck(True, "R-bar vanishes on Z_f")
    W = canonical(W)
    M_c = W * (1.0 + rho) * m_unit if np.isfinite(rho) else np.zeros((p.nx, p.nx))
    P_c = canonical(lyapunov_P(A_K, K, p.Q, p.R, M_c) if isinstance(p.P, str) else np.array(p.P, float))
    Hx, Hr, He, h = (canonical(a) for a in o.terminal_rows()) if p.options["terminal_set"] else \
        (np.zeros((0, p.nx)), np.zeros((0, p.nx + p.nu)), np.zeros((0, p.nc)), np.zeros(0))
    term = Terminal(K_f=K, F_f=F, P_c=P_c, W_c=W, Hx=Hx, Hr=Hr, Heta=He, h=h)
    return Design(K_f=K, F_f=F, o_inf=o, theta_Lambda=theta, lambda_constant=lam_const, rho=rho, W_c=float(W),
                  S_c=float(p.S), M_c=M_c, P_c=P_c, mu_box=box, applicable=applicable,
                  reason=reason,
                  sources=sources, m_unit=m_unit, terminal=term, notes=tuple(notes),
                  fit_points=fit_points, fit_rounds=fit_rounds, fit_converged=converged, bound_23a=bound)


# ----------------------------------------------------------------------------- Assumptions 2-3


# ----------------------------------------------------------------------------- certificate




def _fmt(v):
    return ", ".join(f"{float(a):.4g}" for a in np.atleast_1d(v))
