"""Corollary 3's claim, checked independently of the certificate that makes it.

A certified design says that on the terminal set Z_f = O_inf(eta) of (14) the terminal controller
(13) decreases the terminal cost F = F_c + F_p of (21b), (22) by at least the stage cost
(21a) + (22): F(xi+) - F(xi) + l(xi, kappa_f) <= 0 for xi = (x^s, Sigma^e), Assumption 5 in the
form (18a) + (18b) of Theorem 2. The certificate reaches this through (23a)-(23c), a bound of
||R-bar||_F^2, Young's inequality and theta_Lambda. Here the decrease itself is evaluated on
points the certificate never saw: x, r and mu sampled on Z_f with a fresh seed, Sigma^e drawn
around Sigma^r (from Sigma^r itself, where the bound (23a) is tight, to a hundred times its size;
Sigma^r of (22) at the sampled reference and estimate, as the controllers compute it when the
sensing involves the environment),
the closed loop stepped with the spec's own model (pacgen.model: the estimator covariance (20b)
with the constant Luenberger gain), and nothing of the synthesis used but its output P_c, W_c.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pacgen.design.certificate import certificate
from pacgen.design.synthesis import Domain, synthesize
from pacgen.errors import PacgenError
from pacgen.family.draw import load
from pacgen.model import Model

pytestmark = pytest.mark.slow

SEEDS = range(0, 30)       # family draws ("full"); the Luenberger ones that certify are checked
POINTS = 400               # sampled (x, r, mu) per draw
SCALES = (0.0, 0.01, 0.3, 1.0, 10.0, 100.0)   # size of Sigma^e - Sigma^r against ||Sigma^r||
TOL = 1e-9                 # relative to the stage cost, as the certificate's CHECK_TOL


def certified(p) -> bool:
    """Whether every condition of the certificate holds (margin >= 0 up to rounding)."""
    cert = certificate(p)
    conds = cert.conditions if hasattr(cert, "conditions") else cert[1]
    return all(c.margin >= -1e-9 for c in conds)


def state_dependent_noise(p) -> bool:
    """Whether D^e of (19b) depends on the system state (the case (23a) is about)."""
    x, u, xe = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu), ca.SX.sym("xe", p.ne)
    return bool(ca.depends_on(ca.vec(Model(p).sensing(x, u, xe)[1]), x))


def decrease(p, d, V, sigma_scales, seed: int, W_c: float | None = None):
    """F(xi+) - F(xi) + l(xi, kappa_f) at the points V of Z_f, each with Sigma^e at every scale of
    ``sigma_scales``; returned relative to the stage cost l (one value per point and scale)."""
    m, rng = Model(p), np.random.default_rng(seed)
    T = d.terminal
    W = T.W_c if W_c is None else W_c
    dom = Domain(p, d.o_inf, d.mu_box)
    xs, rs, mus = dom.split(V)
    Qe = p.Be @ p.Sigma_psi @ p.Be.T
    out = []
    for x, r, mu in zip(xs, rs, mus):
        r_x, r_u = r[:p.nx], r[p.nx:]
        Sr = m.sigma_ref(r_x, r_u, mu)                  # Sigma^r of (22) at this reference and estimate
        u = T.control(x, r_x, r_u)                      # kappa_f (13)
        x_next = p.A @ x + p.B @ u                       # (11)
        C, D = m.sensing_np(x, u, mu)
        Lam = p.Ae + p.L @ C                             # (20b) with the constant gain
        e = x - r_x
        for s in sigma_scales:
            G = rng.standard_normal((p.ne, p.ne))
            S = Sr + s * np.linalg.norm(Sr) * (G @ G.T) / p.ne
            S_next = Lam @ S @ Lam.T + Qe + p.L @ D @ p.Sigma_zeta @ D.T @ p.L.T
            Sb, Sb_next = S - Sr, S_next - Sr
            stage = e @ p.Q @ e + (u - r_u) @ p.R @ (u - r_u) + p.S * np.sum(Sb ** 2)        # (21a) + (22)
            e_next = x_next - r_x
            dF = e_next @ T.P_c @ e_next - e @ T.P_c @ e + W * (np.sum(Sb_next ** 2) - np.sum(Sb ** 2))  # (21b), (22)
            out.append((dF + stage) / max(stage, 1e-300))
    return np.array(out)


@pytest.fixture(scope="module")
def draws():
    """The certified Luenberger draws among SEEDS, with their designs and fresh points of Z_f."""
    kept = []
    for seed in SEEDS:
        try:
            p = load(seed, "full")
            if p.gain != "luenberger" or not certified(p):
                continue
        except PacgenError:
            continue
        d = synthesize(p)
        dom = Domain(p, d.o_inf, d.mu_box)
        kept.append((seed, p, d, dom.sample(POINTS, seed=10_000 + seed)))
    return kept


def test_the_terminal_cost_decreases_on_every_certified_draw(draws):
    """On every certified Luenberger draw the Lyapunov decrease of Corollary 3 holds at every sampled
    point and covariance; among them are draws whose noise depends on the state."""
    assert len(draws) >= 8, [s for s, *_ in draws]
    assert sum(state_dependent_noise(p) for _, p, _, _ in draws) >= 2
    worst = {seed: float(np.max(decrease(p, d, V, SCALES, seed))) for seed, p, d, V in draws}
    assert max(worst.values()) <= TOL, {s: w for s, w in worst.items() if w > TOL}


def test_the_check_finds_a_terminal_weight_that_breaks_the_decrease(draws):
    """The same check is not vacuous: with W_c a thousand times the certified one (so (23b) and
    (23a) no longer hold for the P_c given), the perception term outgrows the control cost's
    decrease at some sampled point of some draw whose noise depends on the state."""
    dependent = [(seed, p, d, V) for seed, p, d, V in draws if state_dependent_noise(p)]
    assert dependent
    worst = max(float(np.max(decrease(p, d, V, (0.0,), seed, W_c=1e3 * d.terminal.W_c)))
                for seed, p, d, V in dependent)
    assert worst > 0.0
