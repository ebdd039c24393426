"""The objective test of an answer that passed the KKT check: no simple point may
have a clearly smaller objective f(K) = ‖KM − S‖² + Σ λ_ρ‖K[ρ]‖ (eq.
lasso_sparse_estimation). Where M is so ill conditioned that M² (the smooth
part's Hessian) is numerically singular, a gain can meet the KKT conditions to
round-off and still be far from the minimiser; this refuses it.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..errors import SolverError
from ..gains import EPS
from .checks import NATIVE_INSTEAD, OBJECTIVE_RTOL, Groups, LassoProblem

__all__ = ["certify_objective", "exact_residual_norm", "ILL_CONDITIONED"]

#: From this condition number of M on, M² (the smooth part's Hessian) is
#: numerically singular (κ² ε ≥ 1): a gain can meet the KKT conditions to
#: round-off far from the minimiser. Below it, a failed objective test is the
#: solver's inaccuracy, not the problem's.
ILL_CONDITIONED = 1.0 / np.sqrt(EPS)


def _objective_and_error(K: NDArray[np.float64], M: NDArray[np.float64],
                         S: NDArray[np.float64], prob: LassoProblem) -> tuple[float, float]:
    """f(K) = ‖KM − S‖² + Σ λ_ρ‖K[ρ]‖ in float, and a bound on its round-off
    (the residual's error δ ≤ 10 p ε (‖K‖‖M‖ + ‖S‖), squared into ‖r‖²)."""
    residual = K @ M - S
    r = float(np.linalg.norm(residual))
    penalty = float(prob.lam @ prob.block_norms(K))
    delta = 10 * M.shape[0] * EPS * (float(np.linalg.norm(K) * np.linalg.norm(M))
                                     + float(np.linalg.norm(S)))
    return r * r + penalty, delta * (2 * r + delta) + 10 * EPS * penalty


def _majorised_step(K: NDArray[np.float64], M: NDArray[np.float64],
                    prob: LassoProblem) -> NDArray[np.float64]:
    """One majorise-minimise step from K: the minimiser of ‖KM − S‖² + Σ λ_ρ
    ‖K[ρ]‖²/(2‖K_0[ρ]‖) on K_0's support, which bounds f from above and touches
    it at K_0, so f never increases. Solved as least squares in
    [M_A, diag(√w)] (condition cond(M)), not by the normal equations (cond(M)²)."""
    norms = prob.block_norms(K)
    keep = ((norms > 0) | (prob.lam == 0))[prob.group_of_col]
    with np.errstate(divide="ignore"):
        weight = np.where(norms > 0, prob.lam / (2 * norms), 0.0)[prob.group_of_col][keep]
    X = np.hstack([M[keep], np.diag(np.sqrt(weight))])
    target = np.hstack([prob.S, np.zeros((prob.S.shape[0], int(keep.sum())))])
    step = np.zeros_like(K)
    step[:, keep] = np.linalg.lstsq(X.T, target.T, rcond=None)[0].T
    return step


def exact_residual_norm(K: NDArray[np.float64], M: NDArray[np.float64],
                        S: NDArray[np.float64]) -> float:
    """‖KM − S‖_F with each entry of KM − S rounded once: every product split
    error-free (Dekker: K_ac M_cb = P + E exactly) and each entry's terms summed
    by math.fsum. NaN where the splitting overflows (entries beyond 1e300)."""
    def halves(x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        scaled = 134217729.0 * x                         # 2**27 + 1
        high = scaled - (scaled - x)
        return high, x - high

    (Kh, Kl), (Mh, Ml) = halves(K[:, :, None]), halves(M[None, :, :])
    P = K[:, :, None] * M[None, :, :]
    E = ((Kh * Mh - P) + Kh * Ml + Kl * Mh) + Kl * Ml
    terms = np.concatenate([P, E, -S[:, None, :]], axis=1)       # (n, 2p + 1, p)
    rows = np.moveaxis(terms, 1, 2).reshape(-1, terms.shape[1])
    residual = np.array([math.fsum(row) for row in rows]) if np.isfinite(rows).all() else [np.nan]
    return float(np.linalg.norm(residual))


def certify_objective(K: NDArray[np.float64], M: NDArray[np.float64], S: NDArray[np.float64],
                      K_star: NDArray[np.float64], groups: Groups, lam: NDArray[np.float64],
                      solver: Literal["native", "clarabel"]) -> None:
    """Raise :class:`~sparselqg.errors.SolverError` where a simple point (0, K*,
    three majorise-minimise steps from K) has a clearly smaller objective than K.
    Where round-off in f(K) alone hides the difference, f(K) is evaluated again
    with each residual entry rounded once (:func:`exact_residual_norm`)."""
    prob = LassoProblem(M, S, groups, lam)
    rtol = OBJECTIVE_RTOL[solver]
    f_K, err_K = _objective_and_error(K, M, S, prob)
    exact = False
    candidates = [np.zeros_like(K), K_star]
    step = K
    for _ in range(3):
        step = _majorised_step(step, M, prob)
        candidates.append(step)
    for candidate in candidates:
        f_c, err_c = _objective_and_error(candidate, M, S, prob)
        if not exact and f_c + err_c < (1 - rtol) * f_K <= f_c + err_c + err_K:
            r = exact_residual_norm(K, M, S)
            if np.isfinite(r):
                penalty = float(prob.lam @ prob.block_norms(K))
                f_K, err_K, exact = r * r + penalty, 4 * EPS * r * r + 10 * EPS * penalty, True
        if f_c < f_K - rtol * f_K - err_K - err_c:
            raise _not_the_minimiser(solver, f_K, f_c, float(np.linalg.cond(M)))


def _not_the_minimiser(solver: str, f_K: float, f_c: float, condition: float) -> SolverError:
    """The error of an answer that a simple point beats (:func:`certify_objective`),
    blaming the conditioning only where it is to blame."""
    found = (f"the group-lasso answer is not the minimiser (objective {f_K:.3g}, another "
             f"point reaches {f_c:.3g})")
    if condition >= ILL_CONDITIONED:
        return SolverError(
            f"{found}: M = C Sigma C^T + V has condition number {condition:.1e}, too ill "
            f"conditioned for double precision (a larger V or a smaller Sigma_prior helps)")
    if solver == "clarabel":
        return SolverError(
            f"{found}: Clarabel's interior-point answer is inaccurate here although M = C "
            f"Sigma C^T + V is well conditioned (condition number {condition:.1e}); "
            f"{NATIVE_INSTEAD}")
    return SolverError(
        f"{found} although M = C Sigma C^T + V is well conditioned (condition number "
        f"{condition:.1e}): a failure of the native solver, please report it; "
        "solver='clarabel' solves the same problem independently")
