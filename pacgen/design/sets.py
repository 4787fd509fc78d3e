"""Polytopes and the maximal output admissible set O_inf of (14) (Gilbert-Tan, LPs with HiGHS).

Equation numbers refer to the paper (On the Stability Properties of Perception-aware
Chance-constrained MPC in Uncertain Environments).

Lifted system of (14). The admissible references are the steady states of (11a) inside the
box ``[reference] x_min..x_max, u_min..u_max``: r = (r^x, r^u) with A r^x + B r^u = r^x. Their
affine hull is parameterized as r = r0 + G theta (G orthonormal, possibly with zero columns when
the box is a single point, the default). The LPs work in the deviation coordinates
x~ = x - r^x, in which the terminal controller (13) u = r^u + K_f (x - r^x) gives

    x~+ = (A + B K_f) x~,   theta+ = theta,   eta+ = eta,

so a constraint row a x~ + b theta + c eta <= d at time k reads (a A_K^k) x~ + b theta + c eta <= d.
The constraint set Y collects, at every time k, the state rows (12) H^x x <= K^x (and the box),
the input rows (12) of u = kappa_f(x, r), and the tightened chance-constraint rows (9)
h_s x + eta_i <= h_b of (14). Rows whose value does not change along the closed loop (no x~ part,
e.g. the perception input u2 = r^u_2 when K_f has a zero row) enter once.

Finite determination (Gilbert-Tan). O_inf of (14) itself need not be finitely determined when a
constraint is active at the steady state (here: h_b = 0 rows), so, as in Gilbert-Tan, the
steady-state version of every time-varying row (x~ = 0) is added tightened by
``SS_REL * max(|rhs|, ||row||)``, a relative margin that becomes additive where the right-hand side
is 0. The resulting set is a (slightly smaller) positively invariant, constraint-admissible
subset of O_inf, equal to O_k for the determination index k.

Explicit eta bounds. eta <= eta_hi (the largest eta for which some admissible reference satisfies
the tightened steady-state chance row) is part of the set. Below eta_lo = h_b - max_X h_s x the
chance rows are implied by X, so O_inf(eta) = O_inf(eta_lo) there; eta_lo is reported and used
to form the union of the terminal sets over all estimates (the domain of Corollary 3). No LP uses
eta >= eta_lo as a constraint (each LP is bounded without it: eta only enters with a positive
coefficient), so the rows are exact for every eta <= eta_hi, however negative.

Redundancy removal runs after each Gilbert-Tan step and once more at the end (each row tested
against all remaining ones, in a fixed order), so the same problem always gives identical rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg
from scipy.optimize import linprog

from pacgen.errors import DesignError

SS_REL = 1e-3        # steady-state tightening (relative; additive where the rhs is 0)
LP_TOL = 1e-9        # a row is redundant if its LP maximum is <= rhs + LP_TOL (rows have unit norm)
ZERO = 1e-13         # coefficients below this (relative) are set to exactly 0
MAX_INDEX = 500      # Gilbert-Tan iterations before giving up
_HIGHS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10, "presolve": True}


# ----------------------------------------------------------------------------- LP helpers

def lp_max(c, H, h, bounds=None):
    """max c z s.t. H z <= h (HiGHS dual simplex). Returns (value, z); value = +inf if unbounded,
    -inf if infeasible."""
    n = len(c)
    res = linprog(-np.asarray(c, float), A_ub=H if len(h) else None, b_ub=h if len(h) else None,
                  bounds=bounds if bounds is not None else [(None, None)] * n, method="highs-ds",
                  options=_HIGHS)
    if res.status == 3:
        return np.inf, None
    if res.status == 2:
        return -np.inf, None
    if res.status != 0:
        raise DesignError(f"LP failed ({res.message})")
    return -res.fun, res.x


def farkas_rows(H, h, tol=1e-9):
    """The rows of an infeasible H z <= h that contradict each other, from an infeasibility
    certificate (Farkas' lemma): y >= 0 with y' H = 0 and y' h < 0, found by the LP
    min y' h s.t. H' y = 0, y >= 0, sum y = 1. Returns (indices with y_i > tol, y), or None when
    the system is feasible (the LP's optimum is >= 0)."""
    m = H.shape[0]
    A_eq = np.vstack([H.T, np.ones((1, m))])
    b_eq = np.concatenate([np.zeros(H.shape[1]), [1.0]])
    res = linprog(h, A_eq=A_eq, b_eq=b_eq, bounds=[(0.0, None)] * m, method="highs-ds", options=_HIGHS)
    if res.status != 0 or res.fun >= -tol * max(1.0, float(np.max(np.abs(h), initial=0.0))):
        return None
    y = res.x
    return [int(i) for i in np.flatnonzero(y > tol * y.max())], y


def normalize(H, h):
    """Rows scaled to unit 2-norm; tiny coefficients cleaned to exact zeros (deterministic output)."""
    H, h = np.array(H, float), np.array(h, float)
    if H.size == 0:
        return H.reshape(0, H.shape[1] if H.ndim == 2 else 0), h.reshape(0)
    norm = np.linalg.norm(H, axis=1)
    keep = norm > 0
    H, h, norm = H[keep] / norm[keep, None], h[keep] / norm[keep], norm[keep]
    H[np.abs(H) < ZERO] = 0.0
    return H, h


def unique_rows(H, h, tol=1e-12):
    """Drop exact duplicates (same normalized row, keep the smallest rhs), keeping first order."""
    out_H, out_h = [], []
    for a, b in zip(H, h):
        for i, a2 in enumerate(out_H):
            if np.max(np.abs(a - a2)) <= tol:
                out_h[i] = min(out_h[i], b)
                break
        else:
            out_H.append(a)
            out_h.append(b)
    n = H.shape[1]
    return np.array(out_H, float).reshape(-1, n), np.array(out_h, float)


def remove_redundant(H, h, protect: int = 0, bounds=None):
    """Sequentially drop rows implied by the others (one LP each, last row first).

    The first ``protect`` rows are never dropped. The LP for row i maximizes it over the remaining
    rows plus a_i z <= h_i + 1 (bounded even if row i was the only bound in its direction).
    """
    H, h = unique_rows(H, h)
    keep = np.ones(len(h), dtype=bool)
    for i in range(len(h) - 1, protect - 1, -1):
        keep[i] = False
        Hk = np.vstack([H[keep], H[i]])
        hk = np.concatenate([h[keep], [h[i] + 1.0]])
        val, _ = lp_max(H[i], Hk, hk, bounds)
        if val == -np.inf:
            raise DesignError("the set is empty")
        if not val <= h[i] + LP_TOL:
            keep[i] = True
    return H[keep], h[keep]


def chebyshev_center(H, h):
    """Center and radius of the largest ball inside {H z <= h} (radius < 0: empty)."""
    n = H.shape[1]
    norms = np.linalg.norm(H, axis=1)
    c = np.zeros(n + 1)
    c[-1] = 1.0
    Hc = np.hstack([H, norms[:, None]])
    val, z = lp_max(c, Hc, h, [(None, None)] * n + [(None, 1e6)])
    if not np.isfinite(val):
        return None, -np.inf
    return z[:n], val


def bounding_box(H, h):
    n = H.shape[1]
    lo, hi = np.zeros(n), np.zeros(n)
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        hi[i] = lp_max(e, H, h)[0]
        lo[i] = -lp_max(-e, H, h)[0]
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise DesignError("the set is unbounded: give finite state and input bounds")
    return lo, hi


def vertices(H, h):
    """Vertices of a bounded full-dimensional polytope (qhull); 1-D handled directly."""
    n = H.shape[1]
    if n == 1:
        lo, hi = bounding_box(H, h)
        return np.array([[lo[0]], [hi[0]]])
    from scipy.spatial import HalfspaceIntersection

    center, radius = chebyshev_center(H, h)
    if center is None or radius <= 1e-9:
        raise DesignError("polytope has an empty interior")
    hs = HalfspaceIntersection(np.hstack([H, -h[:, None]]), center)
    V = hs.intersections
    V = V[np.all(np.isfinite(V), axis=1)]
    # qhull returns one point per facet combination: merge duplicates, sort for determinism
    V = np.unique(np.round(V, 10), axis=0)
    return V


def sample(H, h, n, rng, lo=None, hi=None):
    """n points uniformly distributed in {H z <= h} (rejection from the bounding box)."""
    if lo is None:
        lo, hi = bounding_box(H, h)
    out, total = [], 0
    tries = 0
    while total < n:
        batch = rng.uniform(lo, hi, size=(max(4 * n, 1000), len(lo)))
        ok = np.all(batch @ H.T <= h + 1e-12, axis=1)
        out.append(batch[ok])
        total += int(ok.sum())
        tries += 1
        if tries > 200:
            raise DesignError("cannot sample the set (it is too thin inside its bounding box)")
    return np.vstack(out)[:n]


# ----------------------------------------------------------------------------- O_inf (14)

@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceSet:
    """Admissible references r = r0 + G theta (steady states of (11a) in the reference box)."""

    r0: np.ndarray          # (nx + nu,)
    G: np.ndarray           # (nx + nu, ntheta), orthonormal columns
    Hth: np.ndarray         # box rows in theta
    hth: np.ndarray

    @property
    def ntheta(self) -> int:
        return self.G.shape[1]

    def theta(self, r) -> np.ndarray:
        return self.G.T @ (np.asarray(r, float) - self.r0)

    def contains(self, r, tol=1e-8) -> bool:
        r = np.asarray(r, float)
        th = self.theta(r)
        on_hull = np.max(np.abs(self.r0 + self.G @ th - r), initial=0.0) <= tol * max(1.0, np.max(np.abs(r)))
        return bool(on_hull and np.all(self.Hth @ th <= self.hth + tol))


def reference_set(A, B, r_x, r_u, r_min, r_max) -> ReferenceSet:
    """Steady states (A - I) r^x + B r^u = 0 with r_min <= r <= r_max; fixed components pinned."""
    nx, nu = B.shape
    r = np.concatenate([r_x, r_u])
    fixed = np.asarray(r_min) == np.asarray(r_max)
    E = np.hstack([A - np.eye(nx), B])
    rows = [E] + ([np.eye(nx + nu)[fixed]] if np.any(fixed) else [])
    Aeq = np.vstack(rows)
    G = scipy.linalg.null_space(Aeq, rcond=1e-10)
    if G.shape[1]:
        # deterministic orientation: largest-magnitude entry of each column positive
        for j in range(G.shape[1]):
            i = int(np.argmax(np.abs(G[:, j])))
            if G[i, j] < 0:
                G[:, j] = -G[:, j]
        G[np.abs(G) < ZERO] = 0.0
    r0 = r - G @ (G.T @ r) if G.shape[1] else r.copy()
    Hth, hth = [], []
    for i in range(nx + nu):
        if fixed[i] or not np.any(G[i]):
            continue
        if np.isfinite(r_max[i]):
            Hth.append(G[i])
            hth.append(r_max[i] - r0[i])
        if np.isfinite(r_min[i]):
            Hth.append(-G[i])
            hth.append(r0[i] - r_min[i])
    nth = G.shape[1]
    if Hth:
        Hth, hth = normalize(np.array(Hth, float), np.array(hth, float))
    else:
        Hth, hth = np.zeros((0, nth)), np.zeros(0)
    return ReferenceSet(r0=r0, G=G, Hth=Hth, hth=hth)


@dataclasses.dataclass(frozen=True, eq=False)
class OInf:
    """O_inf of (14) as rows Hx x + Hth theta + Heta eta <= h in (x, theta, eta), r = r0 + G theta.

    ``terminal_rows()`` gives the same set in (x, r, eta) for the OCP's terminal constraint (8h),
    without the rows that involve r only (those just say that r is admissible).
    """

    Hx: np.ndarray
    Hth: np.ndarray
    Heta: np.ndarray
    h: np.ndarray
    ref: ReferenceSet
    A_K: np.ndarray
    BF: np.ndarray           # B F_f of (13): x+ = A_K x + B F_f r
    index: int               # determination index k*: O_inf = O_{k*}
    eta_lo: np.ndarray       # chance rows inactive (implied by X) for eta <= eta_lo
    eta_hi: np.ndarray       # empty for any eta_i > eta_hi_i
    lps: int                 # LPs solved
    nx: int

    @property
    def n_rows(self) -> int:
        return len(self.h)

    @property
    def H(self) -> np.ndarray:
        return np.hstack([self.Hx, self.Hth, self.Heta])

    def lifted_dynamics(self):
        """z+ = Phi z + phi for z = (x, theta, eta): x+ = A_K x + B F_f r, r = r0 + G theta ((11a), (13))."""
        nx, nth, nc = self.nx, self.ref.ntheta, self.Heta.shape[1]
        Phi = np.eye(nx + nth + nc)
        Phi[:nx, :nx] = self.A_K
        Phi[:nx, nx:nx + nth] = self.BF @ self.ref.G
        phi = np.zeros(nx + nth + nc)
        phi[:nx] = self.BF @ self.ref.r0
        return Phi, phi

    def terminal_rows(self):
        """(Hx, Hr, Heta, h) with O_inf(eta) = {(x, r): Hx x + Hr r + Heta eta <= h} for admissible r."""
        G, r0 = self.ref.G, self.ref.r0
        Hr = self.Hth @ G.T
        h = self.h + Hr @ r0
        keep = np.any(self.Hx != 0, axis=1) | np.any(self.Heta != 0, axis=1)
        H, h = normalize(np.hstack([self.Hx, Hr, self.Heta])[keep], h[keep])
        nx, nr = self.nx, G.shape[0]
        return H[:, :nx], H[:, nx:nx + nr], H[:, nx + nr:], h

    def contains(self, x, r, eta, tol=1e-9) -> bool:
        th = self.ref.theta(r)
        return bool(np.all(self.Hx @ x + self.Hth @ th + self.Heta @ eta <= self.h + tol))

    def slice(self, eta, r):
        """O_inf(eta) for a fixed admissible reference r, as rows in x only."""
        th = self.ref.theta(r)
        return normalize(self.Hx, self.h - self.Hth @ th - self.Heta @ np.asarray(eta, float))


def _polytope_rows(lo, hi, H, K):
    """Rows (a, b) of a x <= b for the finite box bounds (upper, then lower, per entry) and H x <= K (12)."""
    n = lo.shape[0]
    rows = []
    for i in range(n):
        if np.isfinite(hi[i]):
            rows.append((np.eye(n)[i], hi[i]))
        if np.isfinite(lo[i]):
            rows.append((-np.eye(n)[i], -lo[i]))
    return rows + list(zip(H, K))


def output_rows(problem, K_f, ref: ReferenceSet):
    """The constraint set Y of (14) in deviation coordinates (x~, theta, eta): list of
    (row, rhs, original rhs, kind)."""
    p = problem
    nx, _nu, nc = p.nx, p.nu, p.nc
    Gx, Gu = ref.G[:nx], ref.G[nx:]
    r0x, r0u = ref.r0[:nx], ref.r0[nx:]
    nth = ref.ntheta
    rows = []

    def add(ax, ath, aeta, rhs_orig, offset, kind):
        rows.append((np.concatenate([ax, ath, aeta]), rhs_orig - offset, rhs_orig, kind))

    z_eta = np.zeros(nc)
    # state rows (12): box and polytope, x = x~ + r0x + Gx theta
    for a, b in _polytope_rows(p.x_min, p.x_max, p.Hx, p.Kx):
        add(a, a @ Gx, z_eta, b, a @ r0x, "state")
    # input rows (12) of u = r^u + K_f x~ = r0u + Gu theta + K_f x~
    for a, b in _polytope_rows(p.u_min, p.u_max, p.Hu, p.Ku):
        add(a @ K_f, a @ Gu, z_eta, b, a @ r0u, "input")
    # tightened chance-constraint rows (9)/(14): h_s x + eta_i <= h_b
    for i in range(nc):
        e = np.zeros(nc)
        e[i] = 1.0
        add(p.h_s[i], p.h_s[i] @ Gx, e, p.h_b[i], p.h_s[i] @ r0x, "chance")
    return rows, nth


def maximal_output_admissible_set(problem, K_f, F_f, ref: ReferenceSet) -> OInf:
    """Gilbert-Tan: add H Phi^k z <= h until every next-step row is redundant (see module doc)."""
    p = problem
    nx, nc = p.nx, p.nc
    A_K = p.A + p.B @ K_f
    if max(abs(np.linalg.eigvals(A_K))) >= 1.0:
        raise DesignError("A + B K_f is not Schur stable: no finitely determined O_inf")
    rows, nth = output_rows(p, K_f, ref)
    n = nx + nth + nc
    lps = 0

    varying, constant = [], []
    for a, b, orig, kind in rows:
        if np.linalg.norm(a[:nx]) > ZERO * max(1.0, np.linalg.norm(a)):
            varying.append((a, b, orig, kind))
        else:
            constant.append((a, b))
    # constant rows: reference box, constant outputs, tightened steady-state rows, eta <= eta_hi
    Hc, hc = [], []
    for a, b in zip(ref.Hth, ref.hth):
        Hc.append(np.concatenate([np.zeros(nx), a, np.zeros(nc)]))
        hc.append(b)
    for a, b in constant:
        Hc.append(a)
        hc.append(b)
    for a, b, orig, _kind in varying:
        margin = SS_REL * max(abs(orig), np.linalg.norm(a))
        Hc.append(np.concatenate([np.zeros(nx), a[nx:]]))
        hc.append(b - margin)
    # eta_hi: largest eta_i with an admissible theta satisfying the tightened steady-state rows
    Hc0, hc0 = normalize(np.array(Hc).reshape(-1, n), np.array(hc))
    eta_hi = np.zeros(nc)
    for i in range(nc):
        c = np.zeros(n)
        c[nx + nth + i] = 1.0
        val, _ = lp_max(c, Hc0, hc0, [(0.0, 0.0)] * nx + [(None, None)] * (n - nx))
        lps += 1
        if val == -np.inf:
            raise DesignError("no admissible reference satisfies the (tightened) steady-state constraints: "
                              "the reference violates a state, input or chance constraint at steady state")
        eta_hi[i] = min(val, 1e6)
        Hc.append(c)
        hc.append(eta_hi[i])
    # eta_lo: below it each chance row is implied by X (h_b - max_X h_s x)
    Hxbox = [(a[:nx], b + a[:nx] @ ref.r0[:nx]) for a, b, orig, kind in rows if kind == "state"]
    HX = np.array([a for a, _ in Hxbox]).reshape(-1, nx)
    hX = np.array([b for _, b in Hxbox])
    eta_lo = np.zeros(nc)
    for i in range(nc):
        val, _ = lp_max(p.h_s[i], HX, hX)
        lps += 1
        if not np.isfinite(val):
            raise DesignError("the state constraints do not bound h_s x: give finite state bounds")
        eta_lo[i] = p.h_b[i] - val

    Hv, hv = normalize(np.array([a for a, *_ in varying]).reshape(-1, n), np.array([b for _, b, *_ in varying]))
    Hcn, hcn = normalize(np.array(Hc).reshape(-1, n), np.array(hc))
    H, h = np.vstack([Hcn, Hv]), np.concatenate([hcn, hv])
    if lp_max(np.zeros(n), H, h)[0] == -np.inf:
        raise DesignError("O_inf is empty: the constraints cannot hold at the reference for any eta")
    H, h = remove_redundant(H, h)
    lps += len(h)

    Phi = np.eye(n)
    Phi[:nx, :nx] = A_K
    cur = Hv.copy()
    index = 0
    for k in range(1, MAX_INDEX + 1):
        cur = cur @ Phi
        added = False
        for a, b in zip(cur, hv):
            s = np.linalg.norm(a)
            a_n, b_n = a / s, b / s
            val, _ = lp_max(a_n, H, h)
            lps += 1
            if val == np.inf:
                raise DesignError("O_inf LP unbounded: give finite state bounds")
            if not val <= b_n + LP_TOL:
                a_n = a_n.copy()
                a_n[np.abs(a_n) < ZERO] = 0.0
                H, h = np.vstack([H, a_n]), np.concatenate([h, [b_n]])
                added = True
        if not added:
            index = k - 1
            break
        H, h = remove_redundant(H, h)
        lps += len(h)
    else:
        raise DesignError(f"O_inf is not finitely determined within {MAX_INDEX} steps")
    H, h = remove_redundant(H, h)
    lps += len(h)
    # back to plain coordinates: x~ = x - r0x - Gx theta
    Gx, r0x = ref.G[:nx], ref.r0[:nx]
    ax, ath, aeta = H[:, :nx], H[:, nx:nx + nth], H[:, nx + nth:]
    Hth_plain = ath - ax @ Gx
    h_plain = h + ax @ r0x
    Hfull, hfull = normalize(np.hstack([ax, Hth_plain, aeta]), h_plain)
    return OInf(Hx=Hfull[:, :nx], Hth=Hfull[:, nx:nx + nth], Heta=Hfull[:, nx + nth:], h=hfull, ref=ref,
                A_K=A_K, BF=p.B @ F_f, index=index, eta_lo=eta_lo, eta_hi=eta_hi, lps=lps, nx=nx)


def invariance_margins(o: OInf) -> np.ndarray:
    """For each row j: h_j - max{row_j(Phi z + phi) : z in O_inf} (>= 0: positively invariant)."""
    Phi, phi = o.lifted_dynamics()
    H, h = o.H, o.h
    out = np.empty(len(h))
    for j in range(len(h)):
        val, _ = lp_max(H[j] @ Phi, H, h)
        out[j] = h[j] - (val + H[j] @ phi)
    return out


def admissibility_margins(problem, K_f, o: OInf) -> np.ndarray:
    """For each row of Y at time 0 (state, input, chance rows in plain coordinates):
    rhs - max over O_inf (>= 0: Theorem 1 / Corollary 1 condition 1)."""
    p, nx, ref = problem, problem.nx, o.ref
    rows, nth = output_rows(p, K_f, ref)
    Gx, r0x = ref.G[:nx], ref.r0[:nx]
    out = []
    for a, b, _orig, _kind in rows:
        ax, ath, aeta = a[:nx], a[nx:nx + nth], a[nx + nth:]
        # plain coordinates: a x~ = a x - a r0x - a Gx theta
        c = np.concatenate([ax, ath - ax @ Gx, aeta])
        val, _ = lp_max(c, o.H, o.h)
        out.append(b + ax @ r0x - val)
    return np.array(out)
