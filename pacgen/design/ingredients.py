"""The terminal ingredients that the design stage hands to the OCP (8) and to every controller."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True, eq=False)
class Terminal:
    """Terminal ingredients: controller (13), costs (21b)/(22) and the set (8h)/(14).

    The terminal set is O_inf(eta) = {(x, r): Hx x + Hr r + Heta eta <= h} with eta = gamma(M-hat_N)
    and r = (r^x, r^u); empty rows mean no terminal constraint.
    """

    K_f: np.ndarray
    F_f: np.ndarray
    P_c: np.ndarray
    W_c: float
    Hx: np.ndarray
    Hr: np.ndarray
    Heta: np.ndarray
    h: np.ndarray

    def control(self, x, r_x, r_u):
        """kappa_f(x, r) = K_f x + F_f r of (13)."""
        return self.K_f @ x + self.F_f @ np.concatenate([r_x, r_u])
