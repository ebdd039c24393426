"""The reset guarantee of the paper's Theorem (interagent case, :math:`C^i = I`).

If :math:`\\max_\\rho \\lambda^{i\\rho}_t` is at most

.. math::

    \\beta = \\frac{2(1-r_{th})}{\\sqrt{P_i}}\\cdot
    \\frac{\\sigma_{\\min}(\\Sigma^{i-}_t)\\,[\\sigma_{\\min}(\\Sigma^{i-}_t)+\\sigma_{\\min}(V^i_t)]^2}
         {\\sigma_{\\max}(\\Sigma^{i-}_t)+\\sigma_{\\max}(V^i_t)},

every group of agent i's gain is reset to :math:`K^{i\\star}_t[\\rho]`. For symmetric
positive semidefinite matrices the singular values are the eigenvalues. The
bound needs :math:`\\sigma_{\\min}(\\Sigma^{i-}_t) > 0` (convention 12): for a singular
:math:`\\Sigma^{i-}_t` it is 0.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._checks import as_float_array, check_finite, check_r_th, is_positive_integer
from .errors import DimensionError, SparseLQGError
from .numerics import symmetric_part

__all__ = ["reset_guarantee_bound", "reset_guaranteed", "bound_from_extremes",
           "SINGULAR_RTOL"]

#: σ_min(Σ) at most this fraction of σ_max(Σ) counts as singular.
SINGULAR_RTOL = 1e-12


def bound_from_extremes(s_min: ArrayLike, s_max: ArrayLike, v_min: ArrayLike, v_max: ArrayLike,
                        r_th: float | np.ndarray,
                        n_groups: int | np.ndarray) -> NDArray[np.float64]:
    """The Theorem's bound from the extreme eigenvalues of Σ^{i-} and V^i (vectorised)."""
    s_min, s_max = np.asarray(s_min, dtype=float), np.asarray(s_max, dtype=float)
    coefficient = 2.0 * (1.0 - r_th) / np.sqrt(n_groups)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        value = coefficient * s_min * (s_min + v_min) ** 2 / (s_max + v_max)
        overflowed = ~np.isfinite(value)
        if overflowed.any():
            # An intermediate product overflowed; the quotient may still be a float.
            # In logarithms nothing overflows, and a β beyond the largest float is +inf,
            # which every finite λ is below, as it is below the exact β.
            log_value = (np.log(coefficient) + np.log(s_min)
                         + 2.0 * np.logaddexp(np.log(s_min), np.log(v_min))
                         - np.logaddexp(np.log(s_max), np.log(v_max)))
            value = np.where(overflowed, np.exp(log_value), value)
    return np.where(s_min <= SINGULAR_RTOL * s_max, 0.0, value)


def _symmetric_eigvals(name: str, value: ArrayLike) -> np.ndarray:
    mat = as_float_array(name, value)
    if mat.ndim != 2 or mat.shape[0] != mat.shape[1]:
        raise DimensionError(f"{name} must be a square matrix, got shape {mat.shape}")
    check_finite(name, mat)
    return np.linalg.eigvalsh(symmetric_part(mat))


def reset_guarantee_bound(Sigma_prior_i: ArrayLike, V_i: ArrayLike, r_th: float,
                          n_groups: int) -> float:
    """The Theorem's bound β for one agent and step (0 when Σ is singular).

    Parameters
    ----------
    Sigma_prior_i : (n, n) array_like
        :math:`\\Sigma^{i-}_t`, symmetric positive semidefinite.
    V_i : (n, n) array_like
        :math:`V^i_t` (the interagent case: one row of y per state).
    r_th : float in (0, 1]
    n_groups : int
        :math:`P_i`, the number of sensors.
    """
    r_th = check_r_th(r_th)
    if not is_positive_integer(n_groups):
        raise SparseLQGError(f"n_groups must be a positive integer, got {n_groups!r}")
    s = _symmetric_eigvals("Sigma_prior_i", Sigma_prior_i)
    v = _symmetric_eigvals("V_i", V_i)
    if s.shape != v.shape:
        raise DimensionError(f"V_i has shape {(v.size, v.size)}, expected {(s.size, s.size)} "
                             "(the theorem is for C^i = I)")
    if s[0] < -SINGULAR_RTOL * max(abs(s[-1]), 1.0):
        raise SparseLQGError(f"Sigma_prior_i is not positive semidefinite (smallest "
                             f"eigenvalue {s[0]:.3g})")
    return float(bound_from_extremes(max(s[0], 0.0), s[-1], v[0], v[-1], r_th, int(n_groups)))


def reset_guaranteed(lam_i: ArrayLike, bound: float) -> bool:
    """Whether the Theorem guarantees a reset: max λ ≤ β."""
    return bool(np.max(np.asarray(lam_i, dtype=float)) <= bound)
