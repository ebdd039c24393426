r"""One agent's gains at one step: K*, the closed forms of the group lasso, the
reset rule and the guard on its decisions. Each rule is written once here;
:mod:`sparselqg.lasso` solves the group lasso itself, :mod:`sparselqg.design`
applies these at every step, and :mod:`sparselqg._compiled.lasso` holds the
compiled twins.

For agent i at step t, with prior covariance :math:`\Sigma = \Sigma^{i-}_t`,
observation matrix C and noise covariance V,

.. math::

    M = C \Sigma C^\top + V, \qquad S = \Sigma C^\top, \qquad
    K^\star = S M^{-1} \quad \text{(eq. alternating_kalman)}.

The group lasso (eq. lasso_sparse_estimation) has two closed forms: K = 0 is its
minimiser iff :math:`\|2(SM)[\rho]\|_F \le \lambda_\rho` for every sensor ρ, and
with every λ = 0 it is K*. The reset rule (eq. reset_rule) then makes each
block :math:`K^\star[\rho]` (``used``) or zero.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._checks import (
    as_float_array,
    check_dims,
    check_finite,
    check_matrix_covariance,
    check_r_th,
    check_shape,
)
from .errors import DimensionError, NotPositiveDefiniteError
from .numerics import cholesky_upper, right_solve_spd, symmetric_part

__all__ = [
    "innovation",
    "kalman_gain",
    "optimal_gain",
    "prior_solve",
    "group_layout",
    "block_norms",
    "zero_is_optimal",
    "in_solver_units",
    "reset_decisions",
    "restore_blocks",
    "reset_rule",
    "condition_bound",
    "uncertain_decision",
    "whitening_inverse",
    "whiten",
]

#: Machine epsilon of float64.
EPS = float(np.finfo(float).eps)
#: Relative round-off allowed in the test for K = 0 (far below the solver's tolerance).
ZERO_SLACK = 1e-14
#: A reset decision needs a margin of this many ε κ(M) ‖K*‖_F (the first-order
#: bound on the forward error of the gains, κ by ‖M‖_F‖M⁻¹‖_F): at κ = 1e12 that
#: is 2e-3 of ‖K*‖_F, at 1e15 twice ‖K*‖_F. On random steps with κ from 1e9 to
#: 1e17 every decision that round-off flipped had a margin below 1/80 of the bound.
FORWARD_ERROR_FACTOR = 10.0

#: Beyond this range of max|M| a lasso is solved in units of a power of two: its
#: products (SM, and the gradient's (KM − S)M, squared in norms) grow as max|M|⁴.
UNIT_RANGE = (2.0**-200, 2.0**200)

#: What M is called in the error where it is not positive definite.
M_NAME = "M = C_i Sigma_prior_i C_i^T + V_i"


# --------------------------------------------------------------------------- validation


def _square(name: str, value: ArrayLike, size: int | None = None) -> np.ndarray:
    arr = as_float_array(name, value)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise DimensionError(f"{name} must be a square matrix, got shape {arr.shape}")
    if size is not None:
        check_shape(name, arr, (size, size))
    check_finite(name, arr)
    return arr


def validate_model(Sigma_prior_i: ArrayLike, C_i: ArrayLike,
                   V_i: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Σ (n, n) symmetric PSD, C (p, n), V (p, p) symmetric PD."""
    Sigma = _square("Sigma_prior_i", Sigma_prior_i)
    n = Sigma.shape[0]
    C = as_float_array("C_i", C_i)
    if C.ndim != 2 or C.shape[1] != n:
        raise DimensionError(f"C_i has shape {C.shape}, expected (p, {n})")
    check_finite("C_i", C)
    V = _square("V_i", V_i, C.shape[0])
    check_matrix_covariance("Sigma_prior_i", Sigma, strict=False)
    check_matrix_covariance("V_i", V, strict=True)
    return Sigma, C, V


# --------------------------------------------------------------------------- K*


def innovation(Sigma: np.ndarray, C: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M = CΣCᵀ + V (made exactly symmetric) and S = ΣCᵀ."""
    S = Sigma @ C.T
    return symmetric_part(C @ S + V), S


def kalman_gain(M: np.ndarray, S: np.ndarray) -> np.ndarray:
    """K* = SM⁻¹ (eq. alternating_kalman), by Cholesky of M, never inverted."""
    try:
        return right_solve_spd(M, S, M_NAME)
    except NotPositiveDefiniteError:
        # V_i is checked positive definite: M fails only numerically
        raise NotPositiveDefiniteError(
            f"{M_NAME} is not positive definite in double precision (its Cholesky "
            "factorisation fails: V_i is too small beside C_i Sigma_prior_i C_i^T); a larger "
            "V_i or a smaller Sigma_prior_i helps") from None


def optimal_gain(Sigma_prior_i: ArrayLike, C_i: ArrayLike, V_i: ArrayLike) -> NDArray[np.float64]:
    r"""The optimal individual gain :math:`K^\star` of eq. alternating_kalman.

    .. math::

        K^\star = \Sigma C^\top (C \Sigma C^\top + V)^{-1},

    solved by Cholesky of the symmetrised innovation covariance, never inverted.

    Parameters
    ----------
    Sigma_prior_i : array_like, (n, n)
        Agent i's prior error covariance :math:`\Sigma^{i-}_t`, symmetric PSD.
    C_i : array_like, (p, n)
    V_i : array_like, (p, p)
        Symmetric positive definite.

    Returns
    -------
    K_star : ndarray, (n, p)
    """
    Sigma, C, V = validate_model(Sigma_prior_i, C_i, V_i)
    M, S = innovation(Sigma, C, V)
    return kalman_gain(M, S)


def condition_bound(M: np.ndarray, M_inverse: np.ndarray) -> float:
    """‖M‖_F‖M⁻¹‖_F, a bound on M's condition number, computed on M/s and sM⁻¹
    (s = max|M|): the same product, but the squares of a large M's entries cannot
    overflow (M = 1e160 I is perfectly conditioned)."""
    scale = np.max(np.abs(M))
    return float(np.sqrt(np.sum((M / scale) ** 2)) * np.sqrt(np.sum((M_inverse * scale) ** 2)))


def not_definite(row: int) -> NotPositiveDefiniteError:
    """The error where row ``row`` of a batch of agents has an M = CΣCᵀ + V that is
    not positive definite in double precision; ``row`` is kept on it (``.row``)
    for the design loop, which knows the agent and the step, to name them."""
    error = NotPositiveDefiniteError(
        "M = C Sigma C^T + V is not positive definite in double precision (its Cholesky "
        "factorisation fails: V is too small beside C Sigma C^T); a larger V or a smaller "
        "prior_cov helps")
    error.row = row
    return error


def prior_solve(Sigma_prior: np.ndarray, C: np.ndarray, V: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """S, M, K* (eq. alternating_kalman) and M's :func:`condition_bound` for a batch
    of agents: shapes (k, n, n), (k, p, n), (k, p, p) in; (k, n, p), (k, p, p),
    (k, n, p), (k,) out.

    Raises :func:`not_definite` of the first row whose M is not positive definite
    in double precision (a V positive definite but tiny beside CΣCᵀ).
    """
    k, n, p = Sigma_prior.shape[0], Sigma_prior.shape[1], C.shape[1]
    S, M, K_star, condition = np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p)), \
        np.empty(k)
    for j in range(k):
        M[j], S[j] = innovation(Sigma_prior[j], C[j], V[j])
        if cholesky_upper(M[j]) is None:
            raise not_definite(j)
        K_star[j] = kalman_gain(M[j], S[j])
        condition[j] = condition_bound(M[j], kalman_gain(M[j], np.eye(p)))
    return S, M, K_star, condition


# --------------------------------------------------------------------------- groups


def group_layout(sizes: Sequence[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start column of each sensor group and the group of each column."""
    sizes = np.asarray(sizes, dtype=np.intp)
    starts = np.zeros(sizes.size, dtype=np.intp)
    np.cumsum(sizes[:-1], out=starts[1:])
    return starts, np.repeat(np.arange(sizes.size), sizes)


def block_norms(X: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Frobenius norm of every column block of X (..., n, p) -> (..., P);
    ``starts`` are the blocks' first columns."""
    return np.sqrt(np.add.reduceat(np.einsum("...ab,...ab->...b", X, X), starts, axis=-1))


# --------------------------------------------------------------------------- closed forms


def zero_is_optimal(G: np.ndarray, starts: np.ndarray, lam: np.ndarray) -> bool:
    """Whether K = 0 minimises the group lasso: ‖2G[ρ]‖_F ≤ λ_ρ for every group
    (G = SM), up to the round-off of computing G (a λ at the threshold itself
    must give K = 0). Never where G itself overflows: the solver then says so;
    where only the squares of a finite G overflow, the norms are taken with a scale."""
    scale = 1.0                                   # the test in units of scale (exact)
    with np.errstate(over="ignore", invalid="ignore"):
        zero_sq = np.add.reduceat(np.einsum("ab,ab->b", G, G), starts)
    if not np.isfinite(zero_sq).all():
        if not np.isfinite(G).all():
            return False
        scale = np.abs(G).max()
        zero_sq = np.add.reduceat(np.einsum("ab,ab->b", G / scale, G / scale), starts)
    slack = ZERO_SLACK * 2.0 * np.sqrt(zero_sq.sum())
    return bool(np.all(2.0 * np.sqrt(zero_sq) <= lam / scale + slack))


def in_solver_units(M: np.ndarray, S: np.ndarray,
                    lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The group lasso of (M, S, λ) in units where its products stay floats:
    (M/μ, S/μ, λ/μ²) with μ a power of two, so the change of units is exact and
    the minimiser K (so every group norm and decision) is the same; μ = 1 where
    max|M| lies in ``UNIT_RANGE`` (every problem of ordinary scale, unchanged)."""
    size = float(np.max(np.abs(M), initial=0.0))
    if not np.isfinite(size) or size == 0.0 or UNIT_RANGE[0] <= size <= UNIT_RANGE[1]:
        return M, S, lam
    mu = 2.0 ** np.round(np.log2(size))
    return M / mu, S / mu, lam / mu / mu      # mu * mu alone may overflow


# --------------------------------------------------------------------------- reset rule


def reset_decisions(lasso_norms: np.ndarray, star_norms: np.ndarray,
                    r_th: float) -> np.ndarray:
    r"""Eq. reset_rule's test, taken literally: sensor ρ is used iff
    :math:`\|K[\rho]\|_F \ge r_{th} \|K^\star[\rho]\|_F` (so a sensor with
    :math:`K^\star[\rho] = 0` is always "used", to the zero block; convention 13
    counts usage by nonzero blocks)."""
    return np.asarray(lasso_norms) >= r_th * np.asarray(star_norms)


def restore_blocks(K_star: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Eq. reset_rule's two branches: K* on the used sensors' columns, zero
    elsewhere (``columns`` bool (..., p), broadcast against K* (..., n, p))."""
    return np.where(columns[..., None, :], K_star, 0.0)


def reset_rule(K: ArrayLike, K_star: ArrayLike, groups_i: Sequence[int],
               r_th: float) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    r"""The reset/zero-out rule of eq. reset_rule.

    .. math::

        K[\rho] \leftarrow
        \begin{cases}
        K^\star[\rho], & \|K[\rho]\|_F \ge r_{th} \|K^\star[\rho]\|_F \quad\text{(reset)}\\
        0, & \text{otherwise (zero-out)}.
        \end{cases}

    The comparison is taken literally, so a group with :math:`K^\star[\rho] = 0`
    is always "reset" (0 ≥ 0), to the zero block: ``used`` is then True although
    the gain block is zero. Sensor usage as the paper reports it (convention 13)
    counts nonzero blocks; use the returned gain for that. The design applies
    this same rule (:func:`reset_decisions`, :func:`restore_blocks`).

    Parameters
    ----------
    K : array_like, (n, p)
        The group-lasso gain.
    K_star : array_like, (n, p)
        The optimal gain of eq. alternating_kalman.
    groups_i : sequence of int
        Sensor group sizes, adding up to p.
    r_th : float
        Ratio threshold in (0, 1].

    Returns
    -------
    K_reset : ndarray, (n, p)
    used : ndarray of bool, (P,)
        True where the reset branch was taken.
    """
    r_th = check_r_th(r_th)
    K = as_float_array("K", K)
    K_star = as_float_array("K_star", K_star)
    if K.ndim != 2:
        raise DimensionError(f"K must be a matrix (n, p), got shape {K.shape}")
    check_shape("K_star", K_star, K.shape)
    check_finite("K", K)
    check_finite("K_star", K_star)
    sizes = check_dims("groups_i", groups_i, K.shape[1], "the number of columns of K")
    starts, group_of_col = group_layout(sizes)
    used = reset_decisions(block_norms(K, starts), block_norms(K_star, starts), r_th)
    return restore_blocks(K_star, used[group_of_col]), used


def uncertain_decision(lasso_norms: np.ndarray, star_norms: np.ndarray, r_th: float,
                       condition: float) -> int:
    """The first sensor whose decision of eq. reset_rule, ‖K[ρ]‖ ≥ r_th ‖K*[ρ]‖,
    lies within the round-off of the gains, or −1 where none does.

    K* = SM⁻¹ and the lasso gain carry a forward error of about ε κ(M) ‖K*‖_F;
    ``FORWARD_ERROR_FACTOR`` times that is the margin a decision needs. A block
    that is K*[ρ] itself (λ = 0 or the closed form K = K*; also 0 = 0) needs
    none: ‖K*[ρ]‖ ≥ r_th ‖K*[ρ]‖ holds whatever the round-off in K*.
    """
    lasso_norms, star_norms = np.asarray(lasso_norms), np.asarray(star_norms)
    error = FORWARD_ERROR_FACTOR * EPS * condition * np.sqrt(np.sum(star_norms**2))
    close = ~(np.abs(lasso_norms - r_th * star_norms) > error * (1.0 + r_th))
    close &= lasso_norms != star_norms
    return int(np.argmax(close)) if close.any() else -1


# --------------------------------------------------------------------------- whitening


def whitening_inverse(V: np.ndarray, groups: Sequence[int]) -> np.ndarray:
    r""":math:`L^{-1}` with :math:`L = \mathrm{blockdiag}(L_\rho)`, :math:`L_\rho` the lower
    Cholesky factor of sensor ρ's own noise block :math:`V_{\rho\rho}`, for V (..., p, p)
    positive definite and ``groups`` the sensor group sizes.

    :math:`\tilde y = L^{-1} y` is the measurement in units of its own noise: each
    sensor's noise block becomes the identity (the cross-sensor correlations
    stay). A sensor rescaled by an invertible :math:`D_\rho` changes
    :math:`L_\rho` to :math:`D_\rho L_\rho Q_\rho` with :math:`Q_\rho` orthogonal, so
    the whitened model only turns within each group (``penalty="whitened"`` of
    :func:`sparselqg.design_estimator`, docs/penalty.md)."""
    inverse = np.zeros_like(V)
    starts, _ = group_layout(groups)
    for start, size in zip(starts, groups, strict=True):
        block = slice(start, start + size)
        factor = np.linalg.cholesky(V[..., block, block])
        inverse[..., block, block] = np.linalg.solve(factor, np.broadcast_to(
            np.eye(size), factor.shape))
    return inverse


def whiten(C: np.ndarray, V: np.ndarray,
           L_inverse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""The whitened observation model :math:`\tilde C = L^{-1}C`,
    :math:`\tilde V = L^{-1} V L^{-\top}` (made exactly symmetric); a gain
    :math:`\tilde K` on it is :math:`K = \tilde K L^{-1}` on the original measurements
    (:math:`KC = \tilde K\tilde C`, :math:`KVK^\top = \tilde K\tilde V\tilde K^\top`)."""
    return L_inverse @ C, symmetric_part(L_inverse @ V @ np.swapaxes(L_inverse, -1, -2))
