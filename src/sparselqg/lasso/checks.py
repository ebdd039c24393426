r"""The tolerances of the group lasso's solvers, the data of one problem and the
one check of every answer: the optimality conditions of the module docstring of
:mod:`sparselqg.lasso`, evaluated at a gain.

The lowest module of the package: it imports none of the solvers, so the
compiled twin (:mod:`sparselqg._compiled.lasso`) takes its tolerances from here
(the same objects the Python solvers use) without a circle.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NotFiniteError
from ..gains import EPS, block_norms, group_layout

__all__ = [
    "KKT_TOL",
    "ACCEPT_TOL",
    "MAX_ITER",
    "CHECK_TOL",
    "ROUNDOFF_SHARE",
    "CLARABEL_ZERO",
    "CLARABEL_CHECK_TOL",
    "OBJECTIVE_RTOL",
    "NATIVE_INSTEAD",
    "Groups",
    "LassoProblem",
    "kkt_terms",
    "check_residual",
    "tol_for_check",
    "overflow_error",
]

#: Stopping tolerance of the native solver's iterations: their KKT residual
#: relative to ``max(1, ‖2SM‖_F)``. The answer is then checked on its own
#: (:func:`check_residual`), relative to each group's λ.
KKT_TOL = 2e-11
#: Residual (relative to ``max(1, ‖2SM‖_F)``) still accepted when round-off stops
#: the iteration short of ``KKT_TOL``; beyond it the solver raises.
ACCEPT_TOL = 1e-10
#: Newton iterations (steps that change the weights or the support) before giving up.
MAX_ITER = 200
#: The check of a Clarabel answer: blocks below this share of ‖K*‖_F count as
#: zero, and its KKT residual (:func:`check_residual`) may reach
#: ``CLARABEL_CHECK_TOL`` of λ, the accuracy of an interior-point solution, but
#: only the native check's round-off allowance (30 ε ρ_M) where that is larger.
CLARABEL_ZERO = 1e-6
CLARABEL_CHECK_TOL = 1e-3
#: How much lower, relative to an answer's objective (beyond the round-off of
#: evaluating it), another simple point may reach before the answer is refused
#: (:func:`sparselqg.lasso.group_lasso_gain`): the native answer is exact to
#: round-off, Clarabel's to its interior-point accuracy.
OBJECTIVE_RTOL = {"native": 1e-8, "clarabel": 1e-6}
#: The largest KKT residual (:func:`check_residual`) of an answer the native
#: solver returns.
CHECK_TOL = 1e-9
#: Below this share of the gradient's round-off scale ρ_M (:func:`check_residual`)
#: a group's λ no longer sets the scale of its residual: with CHECK_TOL it allows
#: a violation of 30 ε ρ_M, some ten times the round-off of the gradient.
ROUNDOFF_SHARE = 30.0 * EPS / CHECK_TOL

#: What a user whose Clarabel solve failed can do instead.
NATIVE_INSTEAD = "solver='native' solves the same problem exactly"

#: The sizes of the sensor groups (contiguous column blocks of K), adding up to p.
Groups: TypeAlias = "Sequence[int] | np.ndarray"


class LassoProblem:
    """The data of one solve: M, S, G = SM, the group layout and λ."""

    __slots__ = ("M", "S", "G", "sizes", "starts", "group_of_col", "lam", "scale")

    def __init__(self, M: NDArray[np.float64], S: NDArray[np.float64], groups: Groups,
                 lam: ArrayLike) -> None:
        self.M = M
        self.S = S
        self.G = S @ M
        self.sizes = np.asarray(groups, dtype=np.intp)
        self.starts, self.group_of_col = group_layout(self.sizes)
        self.lam = np.asarray(lam, dtype=float)
        self.scale = 2.0 * float(np.linalg.norm(self.G))

    def block_norms(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """‖X[ρ]‖_F for every group ρ (column block) of X (n, p)."""
        return np.sqrt(np.add.reduceat(np.einsum("ij,ij->j", X, X), self.starts))


def kkt_terms(
    K: NDArray[np.float64], M: NDArray[np.float64], S: NDArray[np.float64],
    starts: NDArray[np.intp], group_of_col: NDArray[np.intp], lam: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The optimality conditions of the group lasso at K, from their definition.

    With grad = 2(KM − S)M the gradient of ‖KM − S‖², returns per group
    ‖K[ρ]‖, ‖grad[ρ] + λ_ρ K[ρ]/‖K[ρ]‖‖ (zero at the minimiser where K[ρ] ≠ 0)
    and ‖grad[ρ]‖ (at most λ_ρ at the minimiser where K[ρ] = 0).
    """
    grad = 2.0 * ((K @ M - S) @ M)
    norms = block_norms(K, starts)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(norms > 0.0, lam / norms, 0.0)
    return norms, block_norms(grad + K * unit[group_of_col], starts), block_norms(grad, starts)


def check_residual(K: ArrayLike, M: ArrayLike, S: ArrayLike, groups: Groups, lam: ArrayLike,
                   floor_share: float | None = None) -> float:
    r"""The one check of every gain either solver returns: the largest violation
    of the optimality conditions (:func:`kkt_terms`) relative to the problem's
    scale. (Compiled twin: :func:`sparselqg._compiled.lasso.check_residual`.)

    Group ρ's violation is divided by :math:`\max(\lambda_\rho, s\rho_M)`, with
    :math:`\rho_M = (\|K\|_F\|M\|_F + \|S\|_F)\|M\|_F` the size of the terms whose
    cancellation gives the gradient 2(KM − S)M and :math:`s` = ``floor_share``,
    by default ``ROUNDOFF_SHARE`` (6.7e-6). λ_ρ is the size of the gradient at the
    minimiser on an active group and of the bound on a zero one, so a residual
    of τ means that K meets the conditions of the problem with its λ_ρ moved by
    about a fraction τ, whatever the scale of Σ, V or λ and however
    ill-conditioned M; the floor is where the round-off of computing the
    gradient (a few ε ρ_M) takes over. A native answer passes at ``CHECK_TOL``
    (1e-9) or below; a NaN anywhere (an overflowed gain) gives inf.
    """
    K, M, S = (np.asarray(x, dtype=float) for x in (K, M, S))
    lam = np.asarray(lam, dtype=float)
    starts, group_of_col = group_layout(groups)
    share = ROUNDOFF_SHARE if floor_share is None else floor_share
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        norms, active, grad = kkt_terms(K, M, S, starts, group_of_col, lam)
        size_M = np.linalg.norm(M)
        floor = share * (np.linalg.norm(K) * size_M + np.linalg.norm(S)) * size_M
        violation = np.where(norms > 0.0, active, grad - lam)
        unit = np.maximum(lam, floor)
        ratio = np.where(unit > 0.0, violation / np.where(unit > 0.0, unit, 1.0), np.inf)
    if np.isnan(violation).any() or np.isnan(ratio[violation > 0.0]).any():
        return np.inf
    return float(ratio[violation > 0.0].max(initial=0.0))


def tol_for_check(S: NDArray[np.float64], M: NDArray[np.float64],
                  lam: NDArray[np.float64]) -> float:
    """The globalised solver's ``tol`` (relative to max(1, ‖2SM‖_F), on its own
    residuals) under which its answer meets the check, with a factor 10 to spare."""
    with np.errstate(over="ignore", invalid="ignore"):    # a huge M: the check says so
        scale = 2.0 * float(np.linalg.norm(S @ M))
        floor = ROUNDOFF_SHARE * float(np.linalg.norm(S) * np.linalg.norm(M))  # ≤ ρ_M
    return 0.1 * CHECK_TOL * float(np.maximum(lam, floor).min()) / max(1.0, scale)


def overflow_error(what: str) -> NotFiniteError:
    """The error of optimality conditions that leave the floats (``what`` overflows)."""
    return NotFiniteError(f"the group lasso's optimality conditions overflow: {what}; the "
                          "prior error covariance is too large for double precision")
