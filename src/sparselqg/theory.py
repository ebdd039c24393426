"""The reset guarantee of the paper's Theorem (interagent case, C^i = I)."""

from __future__ import annotations

import numpy as np

from ._checks import check_r_th

__all__ = ["reset_guarantee_bound", "reset_guaranteed"]


def reset_guarantee_bound(Sigma_prior_i, V_i, r_th, n_groups) -> float:
    """The Theorem's right-hand side (0 when Σ is singular, NOTES 12)."""
    r_th = check_r_th(r_th)
    s = np.linalg.eigvalsh(0.5 * (Sigma_prior_i + np.asarray(Sigma_prior_i).T))
    v = np.linalg.eigvalsh(0.5 * (V_i + np.asarray(V_i).T))
    if s[0] <= 1e-12 * max(s[-1], 1e-300):
        return 0.0
    return float(2 * (1 - r_th) / np.sqrt(n_groups) * s[0] * (s[0] + v[0]) ** 2
                 / (s[-1] + v[-1]))


def reset_guaranteed(lam_i, bound) -> bool:
    return bool(np.max(lam_i) <= bound)
