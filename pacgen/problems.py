"""A random family of PAC-MPC problems: one seed draws one commented TOML spec.

The family exists to exercise the whole pipeline (spec, design, OCP, code generation) on problems
nobody hand-tuned, including the degenerate structure hand-written examples avoid: repeated
eigenvalues, equal variances, equal rows. Every draw comes from ``numpy.random.default_rng(seed)``
alone, so the same seed gives byte-identical text. Equations refer to the paper (Bonzanini,
Mesbah, Di Cairano, "On the Stability Properties of Perception-aware Chance-constrained MPC in
Uncertain Environments").

The family (U(a, b) uniform, G a standard Gaussian matrix; "equal" choices are drawn on purpose, so that a
good fraction of the draws has symmetric or repeated structure):

* Sizes: N uniform in 5-30; nx in 1-4; a perception input with probability 1/2; 1-2 actuating
  inputs (at most nx, and nu = actuating + perception <= 3); ne in 1-3.
* System (11): A is, with probability 0.8, a Gaussian matrix scaled to a spectral radius
  U(0.8, 1.2), else a Jordan chain lambda I + tau (superdiagonal), tau U(0.2, 1), with lambda = 1
  (an integrator chain, as the paper's double integrator) or U(0.8, 1.2) half of the time each.
  B has Gaussian actuating columns, and a zero column for the perception input (it only acts on
  D^e). (A, B) must pass the PBH test: sigma_min([A - lambda I, B]) >= ``PBH_MIN`` for every
  eigenvalue |lambda| >= 1 (B, then A, is redrawn until it does). E = I.
* Constraints (12): the state box |x_i| <= U(4, 12) (one common bound with probability 0.35);
  with probability 0.3 one or two polytope rows Hx x <= Kx with Kx = 0.7 of the box's support,
  and, with two or more actuating inputs, a row Hu u <= Ku at 0.8 of the input box's support.
  The actuating inputs get symmetric boxes U(1.2, 2.5) times the largest LQR input along the
  closed loop from x0 (at least 0.5, and above the reference input); a perception input lies in
  [0, 1].
* Reference: a random steady state of (A, B) (the null space of [A - I, B]), scaled so that
  max |r^x_i| / x_max_i is U(0.1, 0.4), or the origin with probability 0.25; the perception
  input's reference is 0 (no perception effort at steady state).
* Cost (21)-(22): Q and the actuating block of R random SPD (eigenvalues U(0.01, 1), or q I with
  probability 0.35); R is block-diagonal with the perception weight U(0.05, 0.5), so the LQR
  terminal controller (13) leaves the perception input at its reference; S_c U(0.5, 5).
* Chance-constraint directions (4): 1-4 rows. With probability 0.3 the paper's repeated pattern
  h_s = e_(i mod nx), h_e = -e_(i mod ne) with one epsilon; otherwise each row is axis-aligned
  (+-e_a, +-e_j) or dense (Gaussian, normalized) with its own epsilon U(0.01, 0.2) (one common
  epsilon with probability 0.3). Each row gets a margin U(0.1, 0.3) times its support on the
  state box.
* Initial state: x0 = r^x + t d, d the best of 20 random directions and t <= U(0.2, 0.5) of the
  largest bound, as large as the unconstrained LQR closed loop from x0 allows while it keeps 0.85
  of the box and 0.9 of the polytopes over the horizon: the scenario starts away from the
  reference, and (12) alone does not make step 0 infeasible.
* Environment (19): A^e = I (probability 1/2) or I + 0.05 G scaled to a spectral radius <= 0.999;
  B^e = 0 (probability 1/2 with a Luenberger gain) or a small drift b I or diag(b_i), b in
  U(0.01, 0.1), with Sigma_psi = I and mu_psi = 0; C^e = I or a random I + 0.4 G with condition
  number <= 5 (n_y = ne); zeta standard normal. D^e = Dbar * f, Dbar diagonal, equal variances
  (d I), full, symmetric full (equal diagonal, equal off-diagonal) or equal rows (rank one: only
  with a Luenberger gain, the Kalman filter needs a nonsingular noise); entries U(0.1, 0.8). f is
  constant or state-dependent without a perception input ((d0 + ((x_a - xe_j)/l_L)**p) or
  (d0 + (x_a/l_L)**p), p = 2 or 4), and input-dependent ((1 - beta u_p), beta U(0.3, 0.9)) or
  combined (both) with one; l_L is U(1, 2) times the largest |x_a - mu0_j| (|x_a|) over the
  box, so the state factor stays below d0 + 1 inside it.
* Estimator (20): Luenberger (probability 0.7) with L = (Lambda - A^e) C^-1 for a drawn stable
  Lambda (lambda I, diagonal, or triangular with coupling; eigenvalues U(0.1, 0.75)), or
  "kalman". Sigma_y = 0 (probability 1/2) or a small diagonal U(0.01, 0.1).
* Chance-constraint offsets h_b: the larger of the reference level h_s r^x + gamma + margin
  (gamma the tightening (9) at the end of the scenario, near the reference, with the largest
  predicted mean: the reference is admissible with the margin) and the path level
  max_k (h_s x_k + gamma_k) - push along the LQR closed loop from x0 (predicted mean and
  covariance, perception input at 0, over steps + N steps; gamma_k the larger tightening of
  M-hat_(k-1) and M-hat_k, so the level holds for "predicted" and "causal" alike), push
  U(-0.25, 0.5) times the margin: where the push is positive and the path level wins, the MPC
  has to bend the LQR path, so a good share of the draws has active chance constraints.
* W_c, P_c: "auto" where Corollary 3 applies (Luenberger gain and theta_Lambda =
  ||Lambda||_F^2 < 1, so (23b) has a solution); otherwise explicit: W_c U(1.5, 4) S_c and P_c
  1.05 times the DARE solution of (A, B, Q, R) (so (23c) holds with M_c = 0).
* Scenario: mu0 U(-3, 3); Sigma0 s I (probability 0.4), diagonal or full SPD with eigenvalues
  U(0.25, 4); the true xe = mu0 + Sigma0^(1/2) z, z standard normal clipped to +-1.5; tightening
  "predicted" or "causal" with probability 1/2; 40 simulation steps.

A draw is *kept* when its stabilizing design exists and IPOPT solves the OCP (8) at step 0
(:func:`keep`); :func:`family` counts the discarded draws by reason. ``docs/problems.md`` has
the same definition and the measured kept fraction.
"""

from __future__ import annotations

import collections
import json
import tomllib

import numpy as np
import scipy.linalg
from scipy.stats import norm

from pacgen.errors import DesignError, PacgenError, SpecError

NX_RANGE = (1, 4)
NU_RANGE = (1, 3)
NE_RANGE = (1, 3)
NC_RANGE = (1, 4)
HORIZON_RANGE = (5, 30)
RADIUS_RANGE = (0.8, 1.2)
EPS_RANGE = (0.01, 0.2)
# Size classes: "full" is the family; "small" the same family with fewer states, environment states
# and stages and the Kalman gain only for ne = 1 (CI-sized campaigns: small generated code).
SCALES = {"full": {"nx": NX_RANGE, "ne": NE_RANGE, "horizon": HORIZON_RANGE, "kalman_max_ne": 3},
          "small": {"nx": (1, 3), "ne": (1, 2), "horizon": (5, 12), "kalman_max_ne": 1}}
STEPS = 40
PBH_MIN = 0.05        # PBH margin: uncontrollable-looking unstable modes make LQR and O_inf ill-posed
SIG = 6               # significant digits of the printed entries


# ----------------------------------------------------------------------------- public API

def draw(seed: int, scale: str = "full") -> str:
    """The TOML text of one commented spec of the family, reproducible from ``seed`` alone.

    Parameters
    ----------
    seed : int
        Non-negative seed of ``numpy.random.default_rng``; the spec is named ``rand_<seed>``
        (``rand_small_<seed>`` for the small size class).
    scale : {"full", "small"}
        The size class (``SCALES``).

    Returns
    -------
    str
        A spec that ``pacgen.problem.spec.load`` accepts; its comments say what was drawn and from which
        range, so a failing draw can be read without re-running the generator.

    Raises
    ------
    SpecError
        ``seed`` is not a non-negative integer, or ``scale`` is unknown.
    """
    _check_seed(seed)
    check_scale(scale)
    return _Drawer(seed, scale).text()


def check_scale(scale: str) -> str:
    """``scale`` when it is a size class of ``SCALES``.

    Raises
    ------
    SpecError
        Naming ``--scale`` otherwise.
    """
    if scale not in SCALES:
        raise SpecError("--scale", f"unknown size class {scale!r}; choose one of {', '.join(SCALES)}")
    return scale


def spec_name(seed: int, scale: str = "full") -> str:
    """The name of the spec of draw ``seed``: ``rand_<seed>``, or ``rand_<scale>_<seed>``."""
    return f"rand_{seed}" if scale == "full" else f"rand_{scale}_{seed}"


def scale_flag(scale: str = "full") -> str:
    """The ``--scale`` option of ``pacgen random-spec`` for ``scale`` ("" for the full family)."""
    return "" if scale == "full" else f" --scale {scale}"


def load(seed: int, scale: str = "full"):
    """The validated :class:`pacgen.problem.spec.Problem` of :func:`draw` (``seed``)."""
    from pacgen.problem import spec

    return spec.from_dict(tomllib.loads(draw(seed, scale)))


def keep(seed: int, scale: str = "full"):
    """Whether the draw of ``seed`` is a usable problem: its design exists and IPOPT solves step 0.

    The family is meant for campaigns over controllers, which only make sense on problems with a
    stabilizing design (Section IV) and a feasible first OCP (8); a draw failing either is
    discarded with a short reason from a small stable set, so a campaign can count them.

    Parameters
    ----------
    seed : int
        The draw's seed.

    Returns
    -------
    tuple
        ``(problem, None)`` when kept, ``(None, reason)`` otherwise. Reasons: ``"spec: <field>"``
        (the draw is not a valid spec: a bug of this module), ``"design: <what>"`` (a
        :class:`DesignError` of :func:`pacgen.design.synthesize`, its message up to the first
        detail, or the field of a :class:`SpecError` raised there),
        ``"ipopt step 0: status <code> (<IPOPT return status>)"`` (the first solve fell back) and
        ``"ipopt step 0: <field or error class>"`` (a pacgen error while building or solving).
        Any other exception propagates: it is a bug, not a property of the draw.
    """
    from pacgen import design
    from pacgen.controllers.reference import ReferenceController

    try:
        problem = load(seed, scale)
    except SpecError as exc:
        return None, f"spec: {exc.field}"
    try:
        design.synthesize(problem)
    except DesignError as exc:
        return None, "design: " + _category(str(exc))
    except SpecError as exc:
        return None, f"design: {exc.field}"
    try:
        result = ReferenceController(problem).solve(problem.x0, problem.mu0, problem.Sigma0)
    except SpecError as exc:
        return None, f"ipopt step 0: {exc.field}"
    except PacgenError as exc:
        return None, f"ipopt step 0: {type(exc).__name__}"
    if result.status < 0:
        return None, f"ipopt step 0: status {result.status} ({result.solver_status or 'no solve'})"
    return problem, None


def family(count: int, start_seed: int = 0):
    """Draw ``count`` seeds from ``start_seed`` on and keep the usable ones (:func:`keep`).

    ``count`` is the number of draws, not of kept problems: the discarded draws are part of the
    result, so that a campaign reports how representative its problems are.

    Parameters
    ----------
    count : int
        Number of consecutive seeds to draw.
    start_seed : int, optional
        The first seed.

    Returns
    -------
    kept : list of (int, Problem)
        The kept problems with their seeds, in seed order.
    discarded : collections.Counter
        Discard reason -> number of draws; ``count == len(kept) + sum(discarded.values())``.
    """
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        raise SpecError("count", "must be a non-negative integer")
    _check_seed(start_seed)
    kept, discarded = [], collections.Counter()
    for seed in range(start_seed, start_seed + count):
        problem, reason = keep(seed)
        if problem is None:
            discarded[reason] += 1
        else:
            kept.append((seed, problem))
    return kept, discarded


def pbh_margin(A, B) -> float:
    """Smallest sigma_min([A - lambda I, B]) over the eigenvalues |lambda| >= 1 of A (inf if none).

    (A, B) is stabilizable iff this is positive (Popov-Belevitch-Hautus); the family asks for
    ``PBH_MIN`` so that the LQR terminal controller (13) and O_inf (14) are well conditioned.
    """
    A, B = np.atleast_2d(np.asarray(A, float)), np.asarray(B, float).reshape(len(A), -1)
    n = A.shape[0]
    out = np.inf
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0 - 1e-9:
            M = np.hstack([A - lam * np.eye(n), B.astype(complex)])
            out = min(out, float(np.linalg.svd(M, compute_uv=False)[-1]))
    return out


def spectral_radius(M) -> float:
    """max |eig(M)| (0 for an empty matrix)."""
    M = np.atleast_2d(np.asarray(M, float))
    return float(max(abs(np.linalg.eigvals(M)))) if M.size else 0.0


# ----------------------------------------------------------------------------- helpers

def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SpecError("seed", f"must be a non-negative integer, got {seed!r}")


def _category(message: str) -> str:
    """A DesignError message cut to its stable head: before the first ': ' and before a
    parenthesized detail (kept when it names an equation or corollary), numbers removed."""
    import re

    head = message.split(": ", 1)[0]
    head = re.sub(r"\s*\((?!\d+[a-z]?\)|Corollary \d+\))[^)]*\).*$", "", head)
    head = re.sub(r"[-+]?\d+\.\d+(?:e[-+]?\d+)?", "#", head)
    return head.strip()


def _r(v, sig=SIG):
    """Round to ``sig`` significant digits (the printed value is exactly this float)."""
    a = np.asarray(v, float)
    out = np.vectorize(lambda t: float(f"{t:.{sig}g}") + 0.0)(a) if a.size else a.copy()
    return out if a.ndim else float(out)


def _f(v) -> str:
    """TOML float literal, exact round trip."""
    return repr(float(v) + 0.0)


def _vec(v) -> str:
    return "[" + ", ".join(_f(t) for t in np.ravel(v)) + "]"


def _mat(M) -> str:
    M = np.atleast_2d(np.asarray(M, float))
    return "[" + ", ".join(_vec(row) for row in M) + "]"


def _entry(e) -> str:
    return json.dumps(e) if isinstance(e, str) else _f(e)


def _sensing(M) -> str:
    return "[" + ", ".join("[" + ", ".join(_entry(e) for e in row) + "]" for row in M) + "]"


def _spd(rng, n, lo, hi, equal):
    """A random SPD matrix (eigenvalues U(lo, hi), random eigenvectors) or q I, rounded, symmetric."""
    if equal:
        return _r(rng.uniform(lo, hi), 3) * np.eye(n)
    Qm, _ = np.linalg.qr(rng.standard_normal((n, n)))
    M = (Qm * rng.uniform(lo, hi, n)) @ Qm.T
    M = _r(0.5 * (M + M.T), 4)
    return 0.5 * (M + M.T)


def _describe(a, sig=3) -> str:
    return ", ".join(f"{t:.{sig}g}" for t in np.ravel(a))


class _Drawer:
    """One draw: the numbers (already rounded as printed) and the comments that explain them."""

    def __init__(self, seed: int, scale: str = "full"):
        self.seed = int(seed)
        self.scale = scale
        self.sizes = SCALES[scale]
        self.rng = np.random.default_rng(self.seed)
        self.notes = {}
        self._sizes()
        self._system()
        self._reference()
        self._cost()
        self._chance_rows()
        self._initial_state()
        self._input_bounds()
        self._environment()
        self._estimator()
        self._sensing_model()
        self._offsets()
        self._terminal_weights()

    @property
    def name(self) -> str:
        return spec_name(self.seed, self.scale)

    # ------------------------------------------------------------------ sizes and system (11), (12)
    def _sizes(self):
        g = self.rng
        lo_n, hi_n = self.sizes["horizon"]
        self.N = int(g.integers(lo_n, hi_n + 1))
        self.nx = int(g.integers(self.sizes["nx"][0], self.sizes["nx"][1] + 1))
        self.perception = bool(g.random() < 0.5)
        self.n_act = int(g.integers(1, min(self.nx, 2, NU_RANGE[1] - self.perception) + 1))
        self.nu = self.n_act + self.perception
        self.ne = int(g.integers(self.sizes["ne"][0], self.sizes["ne"][1] + 1))

    def _system(self):
        g, nx = self.rng, self.nx
        for _ in range(100):
            if g.random() < 0.8:
                G = g.standard_normal((nx, nx))
                target = g.uniform(RADIUS_RANGE[0] + 1e-3, RADIUS_RANGE[1] - 1e-3)
                A = _r(G * (target / spectral_radius(G)))
                kind = f"Gaussian, scaled to the drawn spectral radius {target:.4g}"
            else:
                lam = 1.0 if g.random() < 0.5 else _r(g.uniform(RADIUS_RANGE[0] + 1e-3, RADIUS_RANGE[1] - 1e-3), 4)
                tau = _r(g.uniform(0.2, 1.0), 3)
                A = lam * np.eye(nx) + tau * np.eye(nx, k=1)
                kind = (f"Jordan chain {lam:g} I + {tau:g} superdiagonal"
                        + (" (integrators)" if lam == 1.0 else "") + ": repeated eigenvalue")
            for _ in range(50):
                B_act = _r(g.standard_normal((nx, self.n_act)), 4)
                margin = pbh_margin(A, B_act)
                if margin >= PBH_MIN:
                    break
            if margin >= PBH_MIN:
                break
        self.A, self.B_act = A, B_act
        self.B = np.hstack([B_act, np.zeros((nx, int(self.perception)))])
        self.notes["A"] = f"spectral radius {spectral_radius(A):.4g} (drawn in 0.8-1.2); {kind}"
        self.notes["B"] = ((f"PBH margin {margin:.3g} >= {PBH_MIN} (stabilizable)" if np.isfinite(margin)
                            else "A is Schur stable (stabilizable)")
                           + ("; last column: the perception input" if self.perception else ""))
        equal = g.random() < 0.35
        xb = np.full(nx, _r(g.uniform(4.0, 12.0), 2)) if equal else _r(g.uniform(4.0, 12.0, nx), 2)
        self.xb = xb
        self.notes["x_max"] = "state box |x_i| <= U(4, 12)" + (", one common bound" if equal else "")

    def _reference(self):
        g, nx = self.rng, self.nx
        M = np.hstack([self.A - np.eye(nx), self.B_act])
        _, s, Vt = np.linalg.svd(M)
        rank = int(np.sum(s > 1e-10 * max(1.0, s[0])))
        null = Vt[rank:]
        origin = g.random() < 0.25
        frac = g.uniform(0.1, 0.4)
        v = null.T @ g.standard_normal(null.shape[0]) if null.shape[0] else np.zeros(nx + self.n_act)
        size = np.max(np.abs(v[:nx]) / self.xb) if v.size else 0.0
        if origin or size < 1e-9:
            self.r_x, r_act = np.zeros(nx), np.zeros(self.n_act)
            self.notes["reference"] = "the origin (drawn with probability 0.25)"
        else:
            v = v * (frac / size)
            self.r_x, r_act = v[:nx], v[nx:]
            self.notes["reference"] = (f"a random steady state of (A, B), max |r^x_i|/x_max_i = {frac:.3g} "
                                       "(drawn in 0.1-0.4); full precision so that A r^x + B r^u = r^x")
        self.r_u = np.concatenate([r_act, np.zeros(int(self.perception))])
        # polytope rows (12) on x: 0.7 of the box's support, so r^x (<= 0.4 of the box) keeps a margin
        self.Hx, self.Kx = np.zeros((0, nx)), np.zeros(0)
        self.poly = g.random() < 0.3
        if self.poly:
            rows = int(g.integers(1, 3))
            H = g.standard_normal((rows, nx))
            H = _r(H / np.linalg.norm(H, axis=1, keepdims=True), 3)
            self.Hx = H
            self.Kx = _r(0.7 * np.abs(H) @ self.xb, 4)

    # ------------------------------------------------------------------ cost (21)-(22)
    def _cost(self):
        g = self.rng
        eq_q = g.random() < 0.35
        self.Q = _spd(g, self.nx, 0.01, 1.0, eq_q)
        R_act = _spd(g, self.n_act, 0.01, 1.0, eq_q)
        self.R = scipy.linalg.block_diag(R_act, *([[[_r(g.uniform(0.05, 0.5), 3)]]] if self.perception else []))
        self.S = _r(g.uniform(0.5, 5.0), 3)
        self.notes["Q"] = "random SPD, eigenvalues U(0.01, 1)" if not eq_q else "q I (equal weights, drawn on purpose)"
        self.notes["R"] = ("block-diagonal: actuating " + ("r I" if eq_q else "random SPD")
                           + (", perception weight U(0.05, 0.5)" if self.perception else ""))
        P = scipy.linalg.solve_discrete_are(self.A, self.B, self.Q, self.R)
        self.K = -np.linalg.solve(self.R + self.B.T @ P @ self.B, self.B.T @ P @ self.A)
        self.P_dare = P

    # ------------------------------------------------------------------ chance constraints (4)
    def _chance_rows(self):
        g, nx, ne = self.rng, self.nx, self.ne
        nc = int(g.integers(NC_RANGE[0], NC_RANGE[1] + 1))
        repeated = g.random() < 0.3
        hs, he, kinds = [], [], []
        for i in range(nc):
            if repeated:
                a, b = np.eye(nx)[i % nx], -np.eye(ne)[i % ne]
                kind = "paper pattern"
            elif g.random() < 0.5:
                a = np.eye(nx)[g.integers(nx)] * g.choice([-1.0, 1.0])
                b = np.eye(ne)[g.integers(ne)] * g.choice([-1.0, 1.0])
                kind = "axis-aligned"
            else:
                a = g.standard_normal(nx)
                a = _r(a / np.linalg.norm(a), 3)
                b = _r(g.standard_normal(ne) * g.uniform(0.5, 1.0), 3)
                if not np.any(b):
                    b = -np.eye(ne)[0]
                kind = "dense"
            hs.append(a)
            he.append(b)
            kinds.append(kind)
        one_eps = repeated or g.random() < 0.3
        eps = np.full(nc, _r(g.uniform(*EPS_RANGE), 3)) if one_eps else _r(g.uniform(*EPS_RANGE, nc), 3)
        self.h_s, self.h_e, self.eps, self.cc_kinds = np.array(hs), np.array(he), eps, kinds
        self.cc_note = ("the paper's repeated pattern x_i - xe_i <= h_b" if repeated else
                        "each row axis-aligned or dense") + ("; one epsilon" if one_eps else "")
        support = np.abs(self.h_s) @ self.xb
        self.cc_margin = _r(g.uniform(0.1, 0.3, nc) * support, 4)

    # ------------------------------------------------------------------ scenario start
    def _initial_state(self):
        """x0 = r^x + t d: the unconstrained LQR closed loop x~_k = A_K^k t d (k = 0..N) must keep
        0.85 of the box and 0.9 of the polytopes, so that (12) does not make step 0 infeasible."""
        g, nx = self.rng, self.nx
        A_K = self.A + self.B @ self.K
        powers = [np.eye(nx)]
        for _ in range(self.N):
            powers.append(A_K @ powers[-1])
        self.A_K_powers = np.array(powers)
        target = g.uniform(0.2, 0.5) * float(np.max(self.xb))
        rows = [(np.eye(nx)[k], 0.85 * self.xb[k]) for k in range(nx)]
        rows += [(-np.eye(nx)[k], 0.85 * self.xb[k]) for k in range(nx)]
        rows = [(a, b - a @ self.r_x) for a, b in rows]
        rows += [(a, 0.9 * b - a @ self.r_x) for a, b in zip(self.Hx, self.Kx)]
        best_t, best_d = 0.0, np.zeros(nx)
        for _ in range(20):
            d = g.standard_normal(nx)
            d /= np.linalg.norm(d)
            path = self.A_K_powers @ d                     # (N+1) x nx: x~_k per unit t
            t = target
            for a, b in rows:
                slope = np.max(path @ a)
                if slope > 1e-12:
                    t = min(t, b / slope)
            if t > best_t:
                best_t, best_d = t, d
        # rounding x0 to 4 digits moves it by 1e-4 at most; shrink t until the rows hold exactly
        for _ in range(20):
            self.x0 = _r(self.r_x + best_t * best_d, 4)
            path = self.A_K_powers @ (self.x0 - self.r_x)
            if all(np.max(path @ a) <= b for a, b in rows):
                break
            best_t *= 0.99
        self.notes["x0"] = (f"r^x + t d, |x0 - r^x| = {np.linalg.norm(self.x0 - self.r_x):.3g} "
                            f"(target {target:.3g}: U(0.2, 0.5) of the largest bound, cut so that the LQR "
                            "closed loop keeps 0.85 of the box and 0.9 of the polytopes)")

    def _input_bounds(self):
        g, na = self.rng, self.n_act
        lqr = np.max(np.abs(self.A_K_powers @ (self.x0 - self.r_x) @ self.K.T), axis=0)[:na]
        factor = g.uniform(1.2, 2.5, na)
        ub = np.maximum.reduce([factor * lqr, np.full(na, 0.5), 1.5 * np.abs(self.r_u[:na]) + 0.1])
        ub = np.ceil(ub * 100.0) / 100.0
        self.u_min = np.concatenate([-ub, np.zeros(int(self.perception))])
        self.u_max = np.concatenate([ub, np.ones(int(self.perception))])
        self.notes["u"] = (f"actuating |u_i| <= U(1.2, 2.5) x the largest LQR input along the closed loop from x0 "
                           f"(factors {_describe(factor)})"
                           + ("; perception input in [0, 1]" if self.perception else ""))
        self.Hu, self.Ku = np.zeros((0, self.nu)), np.zeros(0)
        if self.poly and na >= 2:
            a = _r(np.abs(g.standard_normal(na)) * g.choice([-1.0, 1.0], na), 3)
            a = _r(a / np.linalg.norm(a), 3)
            self.Hu = np.concatenate([a, np.zeros(int(self.perception))])[None, :]
            k = max(0.8 * float(np.abs(a) @ ub), float(a @ self.r_u[:na]) + 0.1 * float(np.abs(a) @ ub))
            self.Ku = _r(np.array([k]), 4)

    # ------------------------------------------------------------------ environment (19)
    def _environment(self):
        g, ne = self.rng, self.ne
        self.kalman = bool(g.random() < 0.3) and self.ne <= self.sizes["kalman_max_ne"]
        if g.random() < 0.5:
            self.Ae, self.notes["Ae"] = np.eye(ne), "identity (static environment, as in the paper)"
        else:
            Ae = np.eye(ne) + 0.05 * g.standard_normal((ne, ne))
            rad = spectral_radius(Ae)
            if rad > 0.999:
                Ae = Ae * (0.999 / rad)
            self.Ae = _r(Ae, 4)
            self.notes["Ae"] = f"I + 0.05 G, spectral radius {spectral_radius(self.Ae):.4g} (<= 0.999)"
        if self.kalman or g.random() < 0.5:
            if g.random() < 0.5:
                self.Be = _r(g.uniform(0.01, 0.1), 3) * np.eye(ne)
                self.notes["Be"] = "small drift b I, b U(0.01, 0.1)"
            else:
                self.Be = np.diag(_r(g.uniform(0.01, 0.1, ne), 3))
                self.notes["Be"] = "small drift diag(b_i), b_i U(0.01, 0.1)"
            if self.kalman:
                self.notes["Be"] += " (the Kalman filter needs process noise)"
        else:
            self.Be, self.notes["Be"] = np.zeros((ne, ne)), "zero (no drift)"
        if g.random() < 0.5:
            self.C, self.notes["C"] = np.eye(ne), "identity"
        else:
            for _ in range(100):
                C = _r(np.eye(ne) + 0.4 * g.standard_normal((ne, ne)), 3)
                if np.linalg.cond(C) <= 5.0:
                    break
            else:
                C = np.eye(ne)
            self.C = C
            self.notes["C"] = f"I + 0.4 G, condition number {np.linalg.cond(C):.3g} (<= 5)"
        self.mu0 = _r(g.uniform(-3.0, 3.0, ne), 3)
        kind = g.random()
        if kind < 0.4:
            self.Sigma0 = _r(g.uniform(0.25, 4.0), 3) * np.eye(ne)
            self.notes["Sigma0"] = "s I, s U(0.25, 4) (equal variances)"
        elif kind < 0.7:
            self.Sigma0 = np.diag(_r(g.uniform(0.25, 4.0, ne), 3))
            self.notes["Sigma0"] = "diagonal, U(0.25, 4)"
        else:
            self.Sigma0 = _spd(g, ne, 0.25, 4.0, False)
            self.notes["Sigma0"] = "full SPD, eigenvalues U(0.25, 4)"
        w, V = np.linalg.eigh(self.Sigma0)
        z = np.clip(g.standard_normal(ne), -1.5, 1.5)
        self.xe = _r(self.mu0 + (V * np.sqrt(np.clip(w, 0, None))) @ z, 4)

    # ------------------------------------------------------------------ estimator (20)
    def _estimator(self):
        g, ne = self.rng, self.ne
        if self.kalman:
            self.L = None
            self.notes["gain"] = "Kalman gain (drawn with probability 0.3)"
        else:
            lam = g.uniform(0.1, 0.75, ne)
            kind = g.random()
            if ne == 1:
                Lam, what = np.diag(lam), "scalar"
            elif kind < 0.35:
                Lam, what = lam[0] * np.eye(ne), "lambda I (repeated eigenvalue)"
            elif kind < 0.7:
                Lam, what = np.diag(lam), "diagonal"
            else:
                Lam = np.diag(lam) + np.triu(0.2 * g.standard_normal((ne, ne)), 1)
                what = "triangular with coupling"
            self.L = _r((Lam - self.Ae) @ np.linalg.inv(self.C), 4)
            self.notes["gain"] = f"Luenberger, L = (Lambda - A^e) C^-1 for a drawn {what} Lambda"
        if g.random() < 0.5:
            self.Sigma_y, self.notes["Sigma_y"] = np.zeros((ne, ne)), "zero"
        else:
            self.Sigma_y = np.diag(_r(g.uniform(0.01, 0.1, ne), 3))
            self.notes["Sigma_y"] = "diagonal, U(0.01, 0.1)"

    @property
    def Lam(self):
        return None if self.L is None else self.Ae + self.L @ self.C

    # ------------------------------------------------------------------ sensing D^e (19b)
    def _sensing_model(self):
        g, ne, nx = self.rng, self.ne, self.nx
        kinds = ["diagonal", "equal variances", "full", "symmetric full"]
        probs = [0.25, 0.25, 0.2, 0.15]
        if not self.kalman and ne >= 2:
            kinds.append("equal rows")
            probs.append(0.15)
        probs = np.array(probs) / sum(probs)
        kind = kinds[int(g.choice(len(kinds), p=probs))] if ne >= 2 else "scalar"
        d = g.uniform(0.1, 0.8, ne)
        if kind in ("diagonal", "scalar"):
            Dbar = np.diag(d)
        elif kind == "equal variances":
            Dbar = d[0] * np.eye(ne)
        elif kind == "full":
            Dbar = np.diag(d) + 0.3 * g.uniform(-1, 1, (ne, ne)) * (1 - np.eye(ne)) * d.min()
        elif kind == "symmetric full":
            Dbar = d[0] * np.eye(ne) + 0.3 * d[0] * (np.ones((ne, ne)) - np.eye(ne))
        else:
            Dbar = np.tile(d, (ne, 1)) / np.sqrt(ne)
        self.Dbar = _r(Dbar, 3)
        self.D_kind = kind
        # the factor f: perception (input), state, both, or none
        self.params = {}
        if self.perception:
            dep = "input" if g.random() < 0.6 else "combined"
        else:
            dep = "state" if g.random() < 0.6 else "constant"
        self.D_dep = dep
        p_idx = self.nu - 1
        input_f = ""
        if dep in ("input", "combined"):
            self.params["beta"] = _r(g.uniform(0.3, 0.9), 3)
            input_f = f"(1 - beta*u[{p_idx}])"
        shared = kind in ("equal variances", "symmetric full", "equal rows", "scalar")
        rows_f = [input_f] * ne
        self.state_spec = None
        if dep in ("state", "combined"):
            relative = g.random() < 0.6
            power = 2 if g.random() < 0.75 else 4
            self.params["d0"] = _r(g.uniform(0.05, 0.3), 3)
            if shared:
                idx = [(int(g.integers(nx)), int(g.integers(ne)))] * ne
            else:
                idx = [(int(g.integers(nx)), i) for i in range(ne)]
            # l_L: U(1, 2) x the largest |x_a - mu0_j| (or |x_a|) over the box, so the state factor
            # stays below d0 + 1 there: a perception trade-off without noise that explodes, which
            # would make the quadratic bound (23a) of the perception cost (and so P_c) huge
            reach = max(self.xb[a] + (abs(self.mu0[j]) if relative else 0.0) for a, j in idx)
            stretch = g.uniform(1.0, 2.0)
            self.params["l_L"] = _r(stretch * reach, 3)
            self.state_spec = (relative, power, idx)
            for i, (a, j) in enumerate(idx):
                arg = f"(x[{a}] - xe[{j}])/l_L" if relative else f"x[{a}]/l_L"
                sf = f"(d0 + ({arg})**{power})"
                rows_f[i] = f"{input_f}*{sf}" if input_f else sf
            self.notes["D_dep"] = (f"{dep}: {'distance to the environment' if relative else 'state magnitude'}, "
                                   f"power {power}; l_L = {stretch:.3g} x its reach over the box")
        else:
            self.notes["D_dep"] = dep + (" (perception input lowers the noise)" if input_f else "")
        D = []
        for i in range(ne):
            row = []
            for j in range(ne):
                v = float(self.Dbar[i, j])
                row.append(0.0 if v == 0.0 else (f"{_f(v)}*{rows_f[i]}" if rows_f[i] else v))
            D.append(row)
        self.D = D

    def _D_at(self, x, u, xe):
        """Numeric D^e (mirrors the expressions written into the spec)."""
        f = np.ones(self.ne)
        if self.D_dep in ("input", "combined"):
            f = f * (1.0 - self.params["beta"] * u[-1])
        if self.state_spec is not None:
            relative, power, idx = self.state_spec
            for i, (a, j) in enumerate(idx):
                arg = (x[a] - xe[j]) if relative else x[a]
                f[i] *= self.params["d0"] + (arg / self.params["l_L"]) ** power
        return self.Dbar * f[:, None]

    # ------------------------------------------------------------------ h_b: reference admissible with margin
    def _predict(self, x, u, mu, S):
        """One step of the covariance predictor (6b)/(8c), mirroring pacgen.model: the gain of (20)
        (constant L, or the Kalman gain of S), then Lambda S Lambda^T + Q^e + L (D D^T + Sigma_y) L^T."""
        C, D = self.C, self._D_at(x, u, mu)
        L = self.L
        if L is None:
            L = -self.Ae @ S @ C.T @ np.linalg.inv(C @ S @ C.T + D @ D.T)
        Lam = self.Ae + L @ C
        S = Lam @ S @ Lam.T + self.Be @ self.Be.T + L @ (D @ D.T + self.Sigma_y) @ L.T
        return 0.5 * (S + S.T)

    def _offsets(self):
        """h_b of each chance row: the larger of the reference level h_s r^x + gamma_ref + margin
        (the reference admissible with that margin) and the path level
        max_k (h_s x_k + max(gamma_(k-1), gamma_k)) - push, where x_k is the LQR closed loop from x0
        and gamma the tightening (9) with the predicted mean and covariance (perception input at
        its reference 0, its noisiest), over steps + N steps; the larger of the two tightenings
        makes the level hold for "predicted" and "causal" alike. push = U(-0.25, 0.5) margin: when positive and the path level dominates,
        the LQR path crosses the row and the MPC has to bend it (an active constraint)."""
        g = self.rng
        nc = len(self.eps)
        z = norm.ppf(1.0 - self.eps)
        A_K = self.A + self.B @ self.K
        xt, mu, S = self.x0 - self.r_x, self.mu0.astype(float), self.Sigma0.astype(float)
        path = np.full(nc, -np.inf)
        mean_max = np.full(nc, -np.inf)
        gam_prev = None
        for k in range(STEPS + self.N + 1):
            var = np.einsum("ij,jk,ik->i", self.h_e, S, self.h_e)
            gam = self.h_e @ mu + z * np.sqrt(np.clip(var, 0.0, None))
            mean_max = np.maximum(mean_max, self.h_e @ mu)
            if k >= 1:  # x_k is tightened with M-hat_k ("predicted") or M-hat_{k-1} ("causal")
                path = np.maximum(path, self.h_s @ (self.r_x + xt) + np.maximum(gam, gam_prev))
            gam_prev = gam
            u = self.r_u + self.K @ xt
            S = self._predict(self.r_x + xt, u, mu, S)
            xt, mu = A_K @ xt, self.Ae @ mu
        ref = self.h_s @ self.r_x + mean_max + z * np.sqrt(np.clip(var, 0.0, None)) + self.cc_margin
        self.cc_push = _r(g.uniform(-0.25, 0.5, nc) * self.cc_margin, 3)
        h_b = np.maximum(ref, path - self.cc_push)
        self.cc_binding = path - self.cc_push > ref
        self.h_b = np.ceil(h_b * 1e4) / 1e4
        self.cc_cross = path - self.h_b           # > 0: the LQR path crosses the row

    # ------------------------------------------------------------------ W_c, P_c
    def _terminal_weights(self):
        g = self.rng
        self.theta = None if self.L is None else float(np.sum(self.Lam ** 2))
        self.auto = self.theta is not None and self.theta < 1.0
        self.tightening = "predicted" if g.random() < 0.5 else "causal"
        if self.auto:
            self.W, self.P = "auto", "auto"
            self.notes["W"] = f"Corollary 3 applies: theta_Lambda = ||Lambda||_F^2 = {self.theta:.4g} < 1"
        else:
            self.W = _r(g.uniform(1.5, 4.0) * self.S, 4)
            self.P = _r(1.05 * self.P_dare, SIG)
            self.P = 0.5 * (self.P + self.P.T)
            why = "Kalman gain (L depends on Sigma)" if self.L is None else \
                f"theta_Lambda = ||Lambda||_F^2 = {self.theta:.4g} >= 1"
            self.notes["W"] = f"Corollary 3 does not apply ({why}): W_c = U(1.5, 4) S_c"

    def _level_note(self, i):
        level = "path level" if self.cc_binding[i] else f"reference level (margin {self.cc_margin[i]:.3g})"
        cross = float(self.cc_cross[i])
        return f"{level}; the LQR path {'crosses it by' if cross > 0 else 'stays inside by'} {abs(cross):.3g}"

    # ------------------------------------------------------------------ text
    def text(self) -> str:
        n = self.notes
        lo, hi = self.sizes["horizon"]
        lam_note = ""
        if self.L is not None:
            lam_note = (f"Lambda = A^e + L C^e: spectral radius {spectral_radius(self.Lam):.3g}, "
                        f"||Lambda||_F^2 = {self.theta:.3g}")
        lines = [
            f"# pacgen problem spec {self.name}: drawn by `pacgen random-spec --seed {self.seed}{scale_flag(self.scale)}` from the",
            "# random family of pacgen.problems (docs/problems.md). Every number below comes from",
            f"# numpy.random.default_rng({self.seed}); the comments say what was drawn and from which range.",
            f"# nx = {self.nx}, nu = {self.nu} ({self.n_act} actuating"
            + (", 1 perception" if self.perception else "") + f"), ne = {self.ne}, "
            f"{len(self.eps)} chance constraint(s), N = {self.N}.",
            f'name = "{self.name}"',
            f"horizon = {self.N}                # N of the OCP (8), drawn in {lo}-{hi}",
            "",
            "[system]                    # x+ = A x + B u (11a), y = E x (11b)",
            f"A = {_mat(self.A)}   # {n['A']}",
            f"B = {_mat(self.B)}   # {n['B']}",
            f"E = {_mat(np.eye(self.nx))}",
            f"x_min = {_vec(-self.xb)}   # {n['x_max']} (12)",
            f"x_max = {_vec(self.xb)}",
            f"u_min = {_vec(self.u_min)}   # {n['u']} (12)",
            f"u_max = {_vec(self.u_max)}",
        ]
        if len(self.Kx):
            lines += [f"Hx = {_mat(self.Hx)}   # polytope rows (12): Kx = 0.7 x the box's support",
                      f"Kx = {_vec(self.Kx)}"]
        if len(self.Ku):
            lines += [f"Hu = {_mat(self.Hu)}   # coupling row (12): Ku = 0.8 x the box's support",
                      f"Ku = {_vec(self.Ku)}"]
        if self.params:
            lines += ["", "[parameters]                # named constants of the D^e expressions"]
            what = {"beta": "perception effectiveness, U(0.3, 0.9)", "d0": "noise floor, U(0.05, 0.3)",
                    "l_L": "length scale of the state factor"}
            lines += [f"{k} = {_f(v)}   # {what[k]}" for k, v in self.params.items()]
        lines += [
            "",
            "[environment]               # xe+ = A^e xe + B^e psi, ye = C^e xe + D^e zeta (19)",
            f"A = {_mat(self.Ae)}   # {n['Ae']}",
            f"B = {_mat(self.Be)}   # {n['Be']}",
            f"C = {_mat(self.C)}   # {n['C']}",
            f"D = {_sensing(self.D)}   # Dbar {self.D_kind}; factor {n['D_dep']}",
            f"mu_psi = {_vec(np.zeros(self.ne))}",
            f"Sigma_psi = {_mat(np.eye(self.ne))}",
            f"mu_zeta = {_vec(np.zeros(self.ne))}",
            f"Sigma_zeta = {_mat(np.eye(self.ne))}   # zeta standard normal",
            "",
            "[estimator]                 # (20): mu+ = Lambda mu + B^e mu_psi - L y, Lambda = A^e + L C^e",
            f'gain = "{"kalman" if self.kalman else "luenberger"}"   # {n["gain"]}',
        ]
        if self.L is not None:
            lines.append(f"L = {_mat(self.L)}   # {lam_note}")
        lines.append(f"Sigma_y = {_mat(self.Sigma_y)}   # {n['Sigma_y']}")
        lines.append("")
        lines += [f"# chance constraints (4): {self.cc_note}.",
                  "# h_b = max(reference level, path level). Reference level: h_s r^x + tightening (9) near the",
                  "# reference + margin (a U(0.1, 0.3) share of the row's support on the state box). Path level:",
                  "# max_k h_s x_k + tightening along the LQR closed loop from x0, minus a push U(-0.25, 0.5) x",
                  "# margin (push > 0: the MPC must bend the path)."]
        for i in range(len(self.eps)):
            lines += [
                "",
                f"[[chance_constraints]]      # {self.cc_kinds[i]}; {self._level_note(i)}",
                f"h_s = {_vec(self.h_s[i])}",
                f"h_e = {_vec(self.h_e[i])}",
                f"h_b = {_f(self.h_b[i])}",
                f"epsilon = {_f(self.eps[i])}   # drawn in 0.01-0.2",
            ]
        lines += [
            "",
            "[cost]                      # (21)-(22)",
            f"Q = {_mat(self.Q)}   # {n['Q']}",
            f"R = {_mat(self.R)}   # {n['R']}",
            f"S = {_f(self.S)}   # S_c of (22), U(0.5, 5)",
        ]
        if self.auto:
            lines += [f'W = "auto"   # {n["W"]}', 'P = "auto"   # (23c)']
        else:
            lines += [f"W = {_f(self.W)}   # {n['W']}",
                      f"P = {_mat(self.P)}   # 1.05 x the DARE solution of (A, B, Q, R): (23c) with M_c = 0"]
        lines += [
            "",
            "[reference]                 # steady state r = (r^x, r^u): A r^x + B r^u = r^x",
            f"x = {_vec(self.r_x)}   # {n['reference']}",
            f"u = {_vec(self.r_u)}" + ("   # perception input's reference 0" if self.perception else ""),
            "",
            "[options]",
            f'tightening = "{self.tightening}"   # drawn: "predicted" or "causal"',
            "",
            "[simulation]                # the scenario starts away from the reference",
            f"x0 = {_vec(self.x0)}   # {n['x0']}",
            f"mu0 = {_vec(self.mu0)}   # U(-3, 3)",
            f"Sigma0 = {_mat(self.Sigma0)}   # {n['Sigma0']}",
            f"xe = {_vec(self.xe)}   # mu0 + Sigma0^(1/2) z, z clipped to +-1.5",
            f"steps = {STEPS}",
            f"seed = {self.seed}",
        ]
        return "\n".join(lines) + "\n"
