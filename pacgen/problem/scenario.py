"""The random draws of one closed-loop scenario (true environment, process and measurement noise),
kept apart from the controllers so that every controller can replay the same draws exactly."""

from __future__ import annotations

import dataclasses

import numpy as np

from pacgen.problem.spec import Problem


def sqrt_psd(S: np.ndarray) -> np.ndarray:
    """A square root M with M M^T = S for a PSD S (eigen-based, so singular S is fine)."""
    w, V = np.linalg.eigh(S)
    return V * np.sqrt(np.clip(w, 0.0, None))


@dataclasses.dataclass(frozen=True)
class Noise:
    """Every random draw of one closed-loop run, so a second controller can replay it exactly."""

    xe0: np.ndarray      # true initial environment state
    psi: np.ndarray      # steps x npsi process noise of (19a)
    zeta: np.ndarray     # steps x nzeta measurement noise of (19b)

    @classmethod
    def draw(cls, problem: Problem, steps: int, seed: int, xe0=None, roots: tuple | None = None,
             stepwise: bool = False) -> "Noise":
        """The draws of one run; ``roots`` is ``noise_roots(problem)`` when the caller draws many runs.

        By default all process noise is drawn before all measurement noise, so the draws of step k
        depend on ``steps``. ``stepwise`` draws step by step (psi_k, then zeta_k): a run of K steps
        is then the first K steps of every longer run of the same seed, which a check compared
        across run lengths needs (``pacgen validate --steps``).
        """
        r0, r_psi, r_zeta = roots or noise_roots(problem)
        rng = np.random.default_rng(seed)
        z0 = rng.standard_normal(problem.ne)
        if xe0 is None:
            xe0 = problem.xe if problem.xe is not None else problem.mu0 + r0 @ z0
        if stepwise:
            both = rng.standard_normal((steps, problem.npsi + problem.nzeta))
            n_psi, n_zeta = both[:, :problem.npsi], both[:, problem.npsi:]
        else:
            n_psi = rng.standard_normal((steps, problem.npsi))
            n_zeta = rng.standard_normal((steps, problem.nzeta))
        psi = problem.mu_psi + n_psi @ r_psi.T
        zeta = problem.mu_zeta + n_zeta @ r_zeta.T
        return cls(np.asarray(xe0, float), psi, zeta)


def noise_roots(problem: Problem) -> tuple:
    """The square roots of Sigma0, Sigma_psi and Sigma_zeta that ``Noise.draw`` scales its normals by."""
    return sqrt_psd(problem.Sigma0), sqrt_psd(problem.Sigma_psi), sqrt_psd(problem.Sigma_zeta)
