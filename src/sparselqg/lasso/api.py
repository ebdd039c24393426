r"""The group lasso's public functions: the gain of one agent at one step from its
model (:func:`group_lasso_gain`, validated, either solver, every answer checked),
how far a gain is from the minimiser (:func:`kkt_residual`), and one step of the
design for a batch of agents (:func:`solve_step`, the numpy twin of
:func:`sparselqg._compiled.lasso.lasso_batch`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_float_array, check_dims, check_shape
from .._optional import resolve_engine_name
from ..errors import DimensionError, SparseLQGError
from ..gains import (
    block_norms,
    group_layout,
    in_solver_units,
    innovation,
    kalman_gain,
    prior_solve,
    validate_model,
    zero_is_optimal,
)
from .certify import certify_objective
from .checks import Groups, check_residual, overflow_error
from .clarabel import clarabel_gain
from .native import Warm, solve_globalised, solve_group_lasso

__all__ = ["group_lasso_gain", "kkt_residual", "StepResult", "solve_step"]


def _validate_lam(lam_i: ArrayLike, n_groups: int) -> NDArray[np.float64]:
    """λ: a scalar for every sensor or one per sensor, each finite and ≥ 0."""
    lam = as_float_array("lam_i", lam_i)
    if lam.ndim == 0:
        lam = np.full(n_groups, float(lam))
    elif lam.shape != (n_groups,):
        raise DimensionError(
            f"lam_i has shape {lam.shape}, expected a scalar or ({n_groups},) (one per sensor)"
        )
    for rho, value in enumerate(lam):
        if not np.isfinite(value) or value < 0:
            raise SparseLQGError(
                f"lam_i[{rho}] (sensor {rho}) must be a finite number >= 0, got {value}"
            )
    return lam


def group_lasso_gain(
    Sigma_prior_i: ArrayLike, C_i: ArrayLike, V_i: ArrayLike, groups_i: Sequence[int],
    lam_i: ArrayLike, solver: Literal["native", "clarabel"] = "native", *,
    warm_start: Warm = None, engine: Literal["auto", "compiled", "numpy"] = "auto",
) -> NDArray[np.float64]:
    r"""The sparse gain of eq. lasso_sparse_estimation (before the reset rule).

    .. math::

        K = \arg\min_K \|K (C\Sigma C^\top + V) - \Sigma C^\top\|_F^2
            + \sum_\rho \lambda_\rho \|K[\rho]\|_F .

    Parameters
    ----------
    Sigma_prior_i : array_like, (n, n)
        :math:`\Sigma^{i-}_t`, symmetric positive semidefinite.
    C_i : array_like, (p, n)
    V_i : array_like, (p, p)
        Symmetric positive definite.
    groups_i : sequence of int
        Sizes of the sensor groups (contiguous column blocks of K), adding up to p.
    lam_i : float or array_like, (P,)
        λ_ρ ≥ 0, one per sensor or one for all.
    solver : {"native", "clarabel"}
        ``"native"``: :func:`solve_group_lasso`. ``"clarabel"``: the paper's SOCP,
        compiled once per shape and cached.
    warm_start : LassoResult or ndarray (P,), optional
        Previous weights for the native solver (ignored by Clarabel).
    engine : {"auto", "compiled", "numpy"}
        For the native solver: the compiled iteration first (``"compiled"``, and
        ``"auto"`` where numba is installed:
        :func:`sparselqg._optional.resolve_engine_name`), or the globalised numpy
        solver alone (``"numpy"``); the same minimiser either way
        (:func:`solve_group_lasso`).

    Returns
    -------
    K : ndarray, (n, p)
        With λ = 0 everywhere this is exactly :func:`sparselqg.optimal_gain`. Every
        answer has passed :func:`check_residual` and an objective test against
        simple points (an ill-conditioned M can meet the KKT conditions to
        round-off far from the minimiser).
    """
    if solver not in ("native", "clarabel"):
        raise SparseLQGError(f"solver must be 'native' or 'clarabel', got {solver!r}")
    native: Literal["compiled", "numpy"] = (                # the one reading of engine=
        "numpy" if resolve_engine_name(engine) == "numpy" else "compiled")
    Sigma, C, V = validate_model(Sigma_prior_i, C_i, V_i)
    sizes = check_dims("groups_i", groups_i, C.shape[0], "the number of rows of C_i")
    lam = _validate_lam(lam_i, len(sizes))
    with np.errstate(over="ignore", invalid="ignore"):     # an overflow is refused below
        M, S = innovation(Sigma, C, V)
    if not (np.isfinite(M).all() and np.isfinite(S).all()):
        raise overflow_error("M = C Sigma C^T + V overflows")
    if not lam.any():
        return kalman_gain(M, S)
    M, S, lam = in_solver_units(M, S, lam)          # the same minimiser
    if solver == "native":
        K = solve_group_lasso(M, S, sizes, lam, warm=warm_start, engine=native).K
        K_star = kalman_gain(M, S)
    else:
        K_star = kalman_gain(M, S)
        K = clarabel_gain(M, S, K_star, sizes, lam)
    with np.errstate(over="ignore", invalid="ignore"):     # overflow: the answer is refused
        certify_objective(K, M, S, K_star, sizes, lam, solver)
    return K


def kkt_residual(K: ArrayLike, Sigma_prior_i: ArrayLike, C_i: ArrayLike, V_i: ArrayLike,
                 groups_i: Sequence[int], lam_i: ArrayLike) -> float:
    r"""How far K is from satisfying the optimality conditions of the group lasso.

    For each group, with :math:`R = 2(KH - G)` the gradient of the smooth part,
    the residual is :math:`\|R[\rho] + \lambda_\rho K[\rho]/\|K[\rho]\|_F\|_F` when
    :math:`K[\rho] \ne 0` and :math:`\max(0, \|R[\rho]\|_F - \lambda_\rho)` when it
    is zero. Returns the largest, group ρ's divided by :math:`\lambda_\rho` or by
    the gradient's round-off scale where that is larger (:func:`check_residual`,
    the check that every gain the solvers return passes at 1e-9).

    Returns
    -------
    float
        Zero exactly at the minimiser (up to round-off).
    """
    Sigma, C, V = validate_model(Sigma_prior_i, C_i, V_i)
    sizes = check_dims("groups_i", groups_i, C.shape[0], "the number of rows of C_i")
    lam = _validate_lam(lam_i, len(sizes))
    K = as_float_array("K", K)
    check_shape("K", K, (C.shape[1], C.shape[0]))
    M, S = innovation(Sigma, C, V)
    return check_residual(K, M, S, sizes, lam)


# --------------------------------------------------------------------------- one design step


class StepResult(NamedTuple):
    """One step of the lasso design for a batch of k agents sharing a layout
    (:func:`solve_step`; the compiled twin fills a
    :class:`~sparselqg._compiled.StepBuffers`)."""

    S: np.ndarray                 # (k, n, p)
    M: np.ndarray                 # (k, p, p)
    K_star: np.ndarray            # (k, n, p)
    star_norms: np.ndarray        # (k, P)
    lasso_norms: np.ndarray       # (k, P); NaN where pending
    pending: np.ndarray           # (k,) bool: not a closed form, left to the caller
    condition: np.ndarray         # (k,)


def solve_step(Sigma_prior: NDArray[np.float64], C: NDArray[np.float64],
               V: NDArray[np.float64], lam: NDArray[np.float64], groups: Groups,
               solve_lasso: bool = True) -> StepResult:
    """K*, the closed forms and (with ``solve_lasso``) the group lasso of every
    agent of a batch at one step: the numpy twin of
    :func:`sparselqg._compiled.lasso.lasso_batch`.

    Per agent: S, M and K* (:func:`sparselqg.gains.prior_solve`); K = 0 where it
    is optimal and K* where no sensor is penalised (the closed forms of
    :mod:`sparselqg.gains`); else the globalised solver, or, without
    ``solve_lasso``, the problem is left ``pending``.
    """
    S, M, K_star, condition = prior_solve(Sigma_prior, C, V)
    starts, _ = group_layout(groups)
    star_norms = block_norms(K_star, starts)
    lasso_norms = np.full(star_norms.shape, np.nan)
    pending = np.zeros(len(lam), dtype=bool)
    for j in range(len(lam)):
        M_j, S_j, lam_j = in_solver_units(M[j], S[j], lam[j])
        if zero_is_optimal(S_j @ M_j, starts, lam_j):
            lasso_norms[j] = 0.0
        elif not lam[j].any():
            lasso_norms[j] = star_norms[j]
        elif solve_lasso:
            lasso_norms[j] = solve_globalised(M_j, S_j, groups, lam_j).eta
        else:
            pending[j] = True
    return StepResult(S, M, K_star, star_norms, lasso_norms, pending, condition)
