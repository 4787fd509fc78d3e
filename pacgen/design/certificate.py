"""The design certificate: Assumptions 2-3, Corollary 2 and the conditions (23a)-(23c) of
Corollary 3 checked numerically on the synthesized terminal ingredients, with their margins."""

from __future__ import annotations

import dataclasses

import numpy as np

from pacgen.design import sets, sound
from pacgen.design.synthesis import (
    CHECK_TOL,
    FRESH_SEED,
    N_ASSUME,
    N_FRESH,
    TAU,
    Design,
    Domain,
    Symbols,
    eval_map,
    mu_box,
    steady_state_residual,
    suggested_gain,
    synthesize,
    verification_points,
    verify_23a,
)
from pacgen.errors import DesignError, SpecError
from pacgen.model import Model, reference_violation, unvech_np, vech_np
from pacgen.problem.spec import Problem


def _random_psd(rng, n, count, scale):
    """count random PSD matrices with eigenvalues uniform in [0, scale]."""
    out = np.empty((count, n, n))
    for k in range(count):
        Qm, _ = np.linalg.qr(rng.standard_normal((n, n)))
        out[k] = (Qm * rng.uniform(0.0, scale, n)) @ Qm.T
    return out


def _assumption_samples(problem: Problem, seed: int):
    p = problem
    rng = np.random.default_rng(seed)
    box = mu_box(p)
    xlo = np.where(np.isfinite(p.x_min), p.x_min, -10.0)
    xhi = np.where(np.isfinite(p.x_max), p.x_max, 10.0)
    ulo = np.where(np.isfinite(p.u_min), p.u_min, -10.0)
    uhi = np.where(np.isfinite(p.u_max), p.u_max, 10.0)
    n = N_ASSUME
    x = rng.uniform(xlo, xhi, (n, p.nx))
    u = rng.uniform(ulo, uhi, (n, p.nu))
    if box is None:
        mu = np.tile(p.mu0, (n, 1)) + rng.standard_normal((n, p.ne)) * np.sqrt(np.diag(p.Sigma0))
    else:
        mu = rng.uniform(box[0], box[1], (n, p.ne))
    scale = 2.0 * max(float(np.max(np.linalg.eigvalsh(p.Sigma0))), 1e-6)
    Sig = _random_psd(rng, p.ne, n, scale)
    return rng, x, u, mu, Sig


def _gamma_rows(m: Model, mu, S):
    """gamma(M) of (9) at n points: S are n x ne x ne."""
    s = np.array([vech_np(Si) for Si in S])
    return np.asarray(eval_map(m.gamma, mu, s)).T


def _step(m: Model, f, x, u, mu, S):

    s = np.array([vech_np(Si) for Si in S])
    out = np.asarray(eval_map(f, x, u, mu, s)).T
    return np.array([unvech_np(o, m.problem.ne) for o in out])


def assumption2_margin(problem: Problem, seed: int = 5) -> float:
    """Assumption 2, covariance part: gamma(g-hat(M, x, u)) - gamma(g(M, y, x, u)) >= 0 over sampled
    (x, u) in X x U, Sigma >= 0 and mu, with both means at the prediction (6a) (Assumption 1: the
    estimator is unbiased; the innovation is what the probability prod(1 - eps_i) covers).
    Returns the smallest difference over samples and constraints."""
    p, m = problem, Model(problem)
    _, x, u, mu, S = _assumption_samples(p, seed)
    S_est = _step(m, m.covariance_step, x, u, mu, S)        # (20b)
    S_hat = _step(m, m.predictor_step, x, u, mu, S)         # (6b) with Sigma^y
    mu_n = mu @ p.Ae.T + p.Be @ p.mu_psi
    return float(np.min(_gamma_rows(m, mu_n, S_hat) - _gamma_rows(m, mu_n, S_est)))


def assumption3_margin(problem: Problem, seed: int = 6) -> float:
    """Assumption 3 (monotonicity), in the form the proof of Theorem 1 uses it: for pairs
    M1 = (mu, Sigma + Delta), M2 = (mu, Sigma) with Delta >= 0 (so gamma(M1) >= gamma(M2)),
    gamma(g-hat(M1, x, u)) - gamma(g-hat(M2, x, u)) >= 0 over sampled (x, u, mu, Sigma, Delta).

    The literal statement (any pair ordered by gamma) fails for every covariance-contracting
    predictor (a pair with the larger mean offset and zero covariance against one with large
    covariance), and the pairs the proof compares, (M_{k+1}, M-hat_{1|k}), have the same predicted
    mean and Loewner-ordered covariances (Sigma_{k+1} <= Sigma-hat_{1|k} since L Sigma^y L^T >= 0).
    Returns the smallest difference."""
    p, m = problem, Model(problem)
    rng, x, u, mu, S = _assumption_samples(p, seed)
    scale = 2.0 * max(float(np.max(np.linalg.eigvalsh(p.Sigma0))), 1e-6)
    Delta = _random_psd(rng, p.ne, len(S), scale)
    g1 = _gamma_rows(m, mu, _step(m, m.predictor_step, x, u, mu, S + Delta))
    g2 = _gamma_rows(m, mu, _step(m, m.predictor_step, x, u, mu, S))
    return float(np.min(g1 - g2))


def corollary2_margins(problem: Problem, d: Design, seed: int = 7):
    """Informational: gamma(M) - gamma(g-hat(M, x, kappa_f(x, r))) on Z_f (Corollary 2's predictor
    condition), (a) for Sigma >= Sigma-hat^r (the predictor's steady state at the reference) and
    (b) for all sampled Sigma. (a) >= 0 means the tightening never grows under kappa_f from above
    its steady state; (b) < 0 means that from below it grows back toward gamma(mu, Sigma-hat^r)."""
    p, m = problem, Model(problem)
    dom = Domain(p, d.o_inf, d.mu_box)
    V = dom.sample(N_ASSUME, seed)
    x, r, mu = dom.split(V)
    u = x @ d.K_f.T + r @ d.F_f.T
    rng = np.random.default_rng(seed)
    scale = 2.0 * max(float(np.max(np.linalg.eigvalsh(p.Sigma0))), 1e-6)
    Shr = _predictor_steady_state(p, m)
    out = []
    for base in (Shr, np.zeros((p.ne, p.ne))):
        S = base + _random_psd(rng, p.ne, len(V), scale)
        g0 = _gamma_rows(m, mu, S)
        g1 = _gamma_rows(m, mu @ p.Ae.T + p.Be @ p.mu_psi, _step(m, m.predictor_step, x, u, mu, S))
        out.append(float(np.min(g0 - g1)))
    return out


def _predictor_steady_state(p: Problem, m: Model):
    """Sigma-hat^r: fixed point of the predictor (6b) at the reference (iterated from Sigma^r)."""
    S = m.sigma_ref(p.r_x, p.r_u, p.mu0)
    for _ in range(2000):
        S_next = np.asarray(m.predictor_step(p.r_x, p.r_u, p.mu0, vech_np(S))).ravel()

        S_next = unvech_np(S_next, p.ne)
        if np.max(np.abs(S_next - S)) < 1e-14:
            break
        S = S_next
    return S


EXACT = "exact"      # an LP or eigenvalue computation over the whole set, or the structure of (20b)/(6b)
BOUND = "bound"      # an interval-arithmetic bound over the whole set (pacgen.design.sound)
SAMPLED = "sampled"  # points of the set (and local maximizations): evidence, not a proof
NOT_APPLICABLE = "n/a"  # the condition does not apply to the spec (no check)


@dataclasses.dataclass
class Condition:
    name: str
    margin: float
    passed: bool
    detail: str = ""
    remedy: str = ""    # for a failing condition: the change to the spec that makes it hold
    check: str = EXACT  # EXACT (LPs, eigenvalues, structure) or BOUND (whole set), SAMPLED (evidence), NOT_APPLICABLE

    def to_dict(self):
        return {"name": self.name, "margin": self.margin, "passed": self.passed, "remedy": self.remedy,
                "check": self.check}


BOX_REMEDY = 4   # the (23a) remedy's box budget, in multiples of the spec's options.design_boxes
SIGMA_REMEDY = 2.0 / 3.0   # the (23a) remedy's box of estimates, as a fraction of options.design_sigmas


def certificate(problem: Problem, boxes: int | None = None, *,
                remedies: bool = True) -> tuple[Design, list[Condition], list[str]]:
    """Every condition of the stabilizing design with its numerical margin (>= 0 passes).

    ``boxes``: the design with this box budget of the interval bound of (23a) instead of the
    spec's ``options.design_boxes`` (a larger one proves more, or finds points where (23a) fails, on
    which the synthesis refits M_c): the certificate of the spec with ``options.design_boxes =
    boxes``, which is what a build of that spec gets. ``remedies``: compute the remedy of each
    failing condition (``remedy``; False where a remedy's own check runs)."""
    if boxes is not None and (isinstance(boxes, bool) or not isinstance(boxes, int) or boxes < 1):
        raise SpecError("boxes", f"must be a positive integer, got {boxes!r}")
    p = problem if boxes is None else problem.with_options(design_boxes=boxes)
    d = synthesize(p)
    o, K = d.o_inf, d.K_f
    A_K = p.A + p.B @ K
    conds = []

    def add(name, margin, detail="", passed=None, check=EXACT):
        margin = float(margin)
        ok = (margin >= -CHECK_TOL) if passed is None else passed
        conds.append(Condition(name, margin, bool(ok and np.isfinite(margin)), detail, check=check))

    radius = max(abs(np.linalg.eigvals(A_K)))
    add("(13) terminal controller: A + B K_f Schur stable (1 - spectral radius)", 1.0 - radius,
        f"K_f {'given' if p.K_f is not None else 'LQR of (A, B, Q_c, R_c)'}")
    res = steady_state_residual(p, K, d.F_f, o.ref)
    add("(13) F_f: every admissible reference is the closed-loop steady state (-residual)", -res,
        passed=res <= 1e-9)
    adm = sets.admissibility_margins(p, K, o)
    add("(14) O_inf admissible: X, U and chance rows (9) hold on O_inf (one LP per row)", adm.min(),
        f"{len(adm)} rows")
    inv = sets.invariance_margins(o)
    add("(14) O_inf positively invariant under (11a), (13) (one LP per row)", inv.min(),
        f"{o.n_rows} rows, determination index {o.index}")
    cheb = sets.chebyshev_center(*d.o_inf.slice(o.eta_lo, np.concatenate([p.r_x, p.r_u])))[1]
    add("(14) O_inf(eta) has an interior at the reference (Chebyshev radius, eta <= eta_lo)", cheb)
    if d.applicable:
        dom = Domain(p, o, d.mu_box)
        sym = Symbols(p, K, d.F_f)
        V = d.fit_points if d.fit_points is not None else verification_points(dom)
        worst = verify_23a(p, sym, dom, d.m_unit, V)
        fresh = dom.sample(N_FRESH, seed=FRESH_SEED)
        worst2 = verify_23a(p, sym, dom, d.m_unit, fresh)
        w = np.linalg.eigvalsh(d.M_c)
        psd = w[0] >= -1e-12 * max(abs(w[-1]), 1e-300)
        bound_a = d.bound_23a
        worst3 = 0.0
        if bound_a is not None and bound_a.counterexamples is not None:   # points the interval search found
            worst3 = verify_23a(p, sym, dom, d.m_unit, bound_a.counterexamples)
        ratio = max(worst, worst2, worst3)
        add(f"(23a) x~' M_c x~ >= W_c (1 + rho) ||R-bar||_F^2 on Z_f, M_c >= 0 (relative margin "
            f"1 / max ratio - 1 on the {len(V)} fit points, {len(fresh)} fresh samples and the interval "
            "bound's search)",
            _rel(ratio) if psd else float(w[0]),
            f"largest ratio W_c (1 + rho) ||R-bar||^2 / x~' M_c x~ = {ratio:.4g} (fit points {worst:.4g}, "
            f"fresh samples {worst2:.4g}); {d.fit_rounds} fit / adversarial search rounds"
            + ("" if d.fit_converged else " (the search still found points below the design margin)")
            + (f"; {bound_a.how}" if bound_a is not None else ""),
            check=BOUND if bound_a is not None and bound_a.proven and psd else SAMPLED)
        t = d.theta_Lambda ** 2
        margin_b = d.W_c * (1.0 - (1.0 + 1.0 / d.rho) * t) - d.S_c
        kind_b, detail_b = EXACT if d.lambda_constant else SAMPLED, d.reason
        if not d.lambda_constant and margin_b >= -CHECK_TOL:
            # the largest theta_Lambda (23b) allows, proven an upper bound over all of Z_f
            limit = float(np.sqrt(max(1.0 - d.S_c / d.W_c, 0.0) / (1.0 + 1.0 / d.rho)))
            bound_b = sound.bound_theta_lambda(p, sym, dom, limit)
            kind_b = BOUND if bound_b.proven else SAMPLED
            detail_b = "; ".join(s for s in (d.reason, bound_b.how) if s)
        add("(23b) S_c <= W_c [1 - (1 + 1/rho) theta_Lambda^2]", margin_b, detail_b, check=kind_b)
    else:
        add("(23a) quadratic bound of the perception-cost increase", float("nan"), d.reason, passed=False,
            check=NOT_APPLICABLE)
        add("(23b) S_c <= W_c [1 - (1 + 1/rho) theta_Lambda^2]", float("nan"), d.reason, passed=False,
            check=NOT_APPLICABLE)
    Z = K.T @ p.R @ K + p.Q + d.M_c + A_K.T @ d.P_c @ A_K
    add("(23c) P_c >= K_f' R_c K_f + Q_c + M_c + A_K' P_c A_K (min eigenvalue of the difference)",
        float(np.min(np.linalg.eigvalsh(0.5 * ((d.P_c - Z) + (d.P_c - Z).T)))))
    add("(23c) P_c > 0 (min eigenvalue)", float(np.min(np.linalg.eigvalsh(d.P_c))) - 0.0,
        passed=bool(np.min(np.linalg.eigvalsh(d.P_c)) > 0))
    for label, what, margin, proof in (
            ("Assumption 2", "gamma(g-hat) >= gamma(g), covariance part", assumption2_margin(p), sound.assumption2(p)),
            ("Assumption 3", "gamma(g-hat) monotone in Sigma (Loewner)", assumption3_margin(p), sound.assumption3(p))):
        kind = EXACT if proof.proven else SAMPLED
        add(f"{label} ({kind}; sampled check on {N_ASSUME} points): {what}", margin, proof.how, check=kind)
    for c in conds:
        if not c.passed and remedies:
            c.remedy = remedy(p, d, c)
    notes = list(d.notes)
    try:
        a, b = corollary2_margins(p, d)
        notes.append(f"Corollary 2 predictor condition gamma(g-hat(M, x, kappa_f)) <= gamma(M) on Z_f (info): "
                     f"margin {a:.3g} for Sigma >= Sigma-hat^r, {b:.3g} over all sampled Sigma"
                     + (" (below its steady state the tightening grows back toward gamma(mu, Sigma-hat^r) "
                        "under kappa_f; Lemma 1 still applies wherever the shifted candidate is feasible)"
                        if b < 0 else ""))
    except (DesignError, SpecError) as exc:  # pragma: no cover - informational only
        notes.append(f"Corollary 2 predictor condition: not evaluated ({exc})")
    return d, conds, notes


def _gain_remedy(problem: Problem) -> str:
    """estimator.L of :func:`synthesis.suggested_gain`, with theta_Lambda over Z_f of the design it gives."""
    L, _ = suggested_gain(problem)
    text = f"estimator.gain = \"luenberger\", estimator.L = {_toml(L)}"
    try:
        theta = synthesize(problem.replace(gain="luenberger", L=L)).theta_Lambda
    except (DesignError, SpecError) as exc:
        return f"{text} (the least-squares direction; its design still fails: {exc})"
    return text + f" (theta_Lambda over Z_f = {theta:.4g} < 1 with it)" if theta < 1 else \
        f"{text} (the best gain of this form still has theta_Lambda = {theta:.4g} >= 1: C^e cannot contract the covariance)"


def _tried(problem: Problem) -> tuple:
    """The certificate's (23a) condition for ``problem`` (no remedies), or the design's error."""
    try:
        _, conds, _ = certificate(problem, remedies=False)
    except (DesignError, SpecError) as exc:
        return None, str(exc)
    return next(c for c in conds if c.name.startswith("(23a)")), ""


def _bound_remedy(problem: Problem, d: Design) -> str:
    """(23a) fails where M_c, fitted and searched on Z_f, is exceeded (at fresh samples or at points
    the interval bound found). Tried in turn, each certified before it is named: the synthesis with
    BOX_REMEDY times the spec's box budget (its search finds such points and refits M_c on them);
    where C^e/D^e involve xe, the certificate over a smaller box of estimates (options.design_sigmas
    at SIGMA_REMEDY of the spec's: a smaller Z_f domain, so a certificate over fewer estimates)."""
    p = problem
    boxes = BOX_REMEDY * int(p.options["design_boxes"])
    tried = [({"design_boxes": boxes}, f"the interval search of (23a) with {BOX_REMEDY} x the boxes, on whose "
                                       "points M_c is refitted")]
    if d.mu_box is not None:
        sigmas = round(SIGMA_REMEDY * float(p.options["design_sigmas"]), 6)
        tried.append(({"design_sigmas": sigmas}, f"Corollary 3 certified for the estimates in mu0 +- {sigmas:g} "
                                                 f"sqrt(diag Sigma0) instead of +- {p.options['design_sigmas']:g}: "
                                                 "the trade is a certificate over fewer estimates"))
    failed = []
    for change, why in tried:
        (key, value), = change.items()
        setting = f"options.{key} = {value if isinstance(value, int) else format(value, 'g')}"
        a, error = _tried(p.with_options(**change))
        if a is not None and a.passed:
            return f"{setting} ({why}): computed, with it (23a) holds ({a.check}, relative margin {a.margin:.3g})"
        failed.append(f"{setting} ({error or f'relative margin {a.margin:.3g}'})")
    return ("tried and not enough: " + "; ".join(failed) + ". No spec entry the remedy searches decides it; "
            "tighter state bounds (a smaller O_inf) or a flatter D^e over X x U change R-bar itself")


def remedy(problem: Problem, d: Design, c: Condition) -> str:
    """The change to the spec that would make the failing condition ``c`` hold, computed where a
    spec entry decides it: the estimator gain for (23b) with theta_Lambda >= 1 and for a Kalman gain
    (Corollary 3 needs a Luenberger one), cost.W for (23b) with a W_c too small, cost.P = "auto" for
    (23c) with a given P_c; otherwise what the condition depends on."""
    p = problem
    name = c.name
    if name.startswith("(23") and not d.applicable:
        return _gain_remedy(p)
    if name.startswith("(23b)"):
        if not d.theta_Lambda < 1:
            return _gain_remedy(p)
        need = d.S_c / (1.0 - d.theta_Lambda ** 2)
        return f"cost.W = \"auto\", or cost.W >= {need * (1.0 + TAU):.6g} (S_c / (1 - theta_Lambda^2) = {need:.6g})"
    if name.startswith("(23c)") and d.sources["P"] == "given":
        return "cost.P = \"auto\" (the Lyapunov solution of (23c) with the synthesized M_c)"
    if name.startswith("(23a)"):
        return _bound_remedy(p, d)
    if name.startswith("Assumption"):
        return (_gain_remedy(p) if p.gain == "kalman" else
                "the sensing model (19b) and estimator.Sigma_y decide it: a D^e that grows less over X x U")
    if name.startswith("(14) O_inf admissible"):
        return "looser state/input bounds or chance rows at the reference (the reference must satisfy them)"
    return "the reference must be a steady state inside the bounds ([reference] and the constraints)"


def _toml(a) -> str:
    a = np.atleast_2d(np.asarray(a, float))
    return "[" + ", ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in a) + "]"


def to_json(d: Design, conds: list[Condition], notes: list[str]) -> dict:
    def arr(a):
        return np.asarray(a, float).tolist()

    Hx, Hr, He, h = d.o_inf.terminal_rows()
    return {
        "conditions": [{**c.to_dict(), "margin": _num(c.margin)} for c in conds],
        "K_f": arr(d.K_f), "F_f": arr(d.F_f), "P_c": arr(d.P_c), "M_c": arr(d.M_c),
        "W_c": _num(d.W_c), "S_c": d.S_c, "rho": _num(d.rho), "theta_Lambda": _num(d.theta_Lambda),
        "o_inf_rows": d.o_inf.n_rows, "o_inf_index": d.o_inf.index,
        "terminal_rows": len(h), "eta_lo": arr(d.o_inf.eta_lo), "eta_hi": arr(d.o_inf.eta_hi),
        "sources": d.sources, "notes": notes, "passed": all(c.passed for c in conds),
    }


def _rel(worst: float) -> float:
    """The relative margin 1 / ratio - 1 of (23a) (capped at 1e6 where R-bar vanishes)."""
    return 1e6 if worst <= 1e-6 else 1.0 / worst - 1.0


def _num(v):
    """JSON-safe float (NaN -> None)."""
    v = float(v)
    return v if np.isfinite(v) else None


def reference_risk(problem) -> list:
    """Per chance constraint, the probability that the reference violates it under the prior
    (``model.reference_violation``), against its eps."""
    prob = reference_violation(problem)
    return [{"constraint": i, "probability": float(prob[i]), "epsilon": float(problem.epsilon[i]),
             "exceeds_epsilon": bool(prob[i] > problem.epsilon[i])} for i in range(problem.nc)]


def reference_risk_lines(risk: list) -> list:
    """The reference's violation probabilities in words, and a warning for each above its eps."""
    lines = ["the reference r^x violates each chance constraint under the prior belief N(mu0, Sigma0) with "
             "probability " + ", ".join(f"{r['probability']:.4f} (constraint {r['constraint']}, eps = "
                                        f"{r['epsilon']:g})" for r in risk)]
    for r in risk:
        if r["exceeds_epsilon"]:
            lines.append(f"WARNING: constraint {r['constraint']}: the reference violates it for "
                         f"{100 * r['probability']:.1f} % of the environments drawn from the prior, more than "
                         f"eps = {r['epsilon']:g}. For those environments the reference is not admissible. "
                         "The closed loop cannot settle at it without violating (4), so what the rate does at "
                         "steady state depends on how the controller holds back (the terminal set (8h) is "
                         "dropped or the solver falls back).")
    return lines


def summary(problem: Problem) -> dict:
    """The certificate's outcome as ``pacgen build`` keeps it with a cached build: how many
    conditions, the names of the failing ones with their remedies, or the error when no
    stabilizing design exists; ``certified`` when every condition passes."""
    try:
        _, conditions, _ = certificate(problem)
    except DesignError as exc:
        return {"error": str(exc), "certified": False}
    failing = [c for c in conditions if not c.passed]
    return {"conditions": len(conditions), "failing": [c.name for c in failing],
            "remedies": [c.remedy for c in failing], "certified": not failing}

