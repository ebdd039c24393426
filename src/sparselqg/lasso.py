r"""Sparse estimation gains: the group lasso of the paper and its reset rule.

For one agent at one time step, with prior covariance :math:`\Sigma` (the
paper's :math:`\Sigma^{i-}_t`), observation matrix :math:`C` and noise
covariance :math:`V`, write

.. math::

    M = C \Sigma C^\top + V \succ 0, \qquad S = \Sigma C^\top, \qquad
    K^\star = S M^{-1} \quad \text{(eq. alternating_kalman)}.

The paper's group lasso (eq. lasso_sparse_estimation, no factor 1/2: NOTES 18) is

.. math::

    \min_K \; f(K) = \|K M - S\|_F^2 + \sum_\rho \lambda_\rho \|K[\rho]\|_F,

where :math:`K[\rho]` are contiguous column blocks, one per sensor. Since
:math:`\|KM - S\|_F^2 = \|(K - K^\star) M\|_F^2` it is strongly convex and has
exactly one minimiser (NOTES 11). With :math:`H = M^2` and :math:`G = S M =
K^\star H` its gradient is :math:`2(KH - G)`, and :math:`K` is optimal iff for
every group

.. math::

    2(KH - G)[\rho] + \lambda_\rho \frac{K[\rho]}{\|K[\rho]\|_F} = 0
    \quad (K[\rho] \ne 0), \qquad
    \|2(KH - G)[\rho]\|_F \le \lambda_\rho \quad (K[\rho] = 0).

Two solvers give that minimiser:

``"native"`` (:func:`solve_group_lasso`)
    Newton's method on the variational weights. Since
    :math:`\lambda\|k\| = \min_{\eta > 0} \tfrac{\lambda}{2}(\|k\|^2/\eta + \eta)`,
    the problem is jointly convex in :math:`(K, \eta)` and

    .. math::

        g(\eta) = \min_K \operatorname{tr}(K (H + D_\eta) K^\top)
                  - 2 \operatorname{tr}(K G^\top)
                  + \sum_\rho \tfrac{\lambda_\rho}{2} \eta_\rho,
        \qquad D_\eta = \operatorname{diag}\bigl(\lambda_\rho / (2\eta_\rho)\bigr),

    is convex on :math:`\eta \ge 0`, with minimiser :math:`K(\eta) = G (H + D_\eta)^{-1}`
    (a group with :math:`\eta_\rho = 0` is removed, i.e. exactly zero). At the
    optimum :math:`\eta_\rho = \|K[\rho]\|_F`. The gradient and Hessian are

    .. math::

        \partial_\rho g = \tfrac{\lambda_\rho}{2}\Bigl(1 - \frac{\|K[\rho]\|_F^2}{\eta_\rho^2}\Bigr),
        \qquad
        \partial_{\rho\sigma} g = \delta_{\rho\sigma} \frac{\lambda_\rho \|K[\rho]\|_F^2}{\eta_\rho^3}
        - \frac{\lambda_\rho \lambda_\sigma}{2 \eta_\rho^2 \eta_\sigma^2} Z_{\rho\sigma},
        \qquad
        Z_{\rho\sigma} = \sum_{a \in \rho,\, b \in \sigma} (K^\top K)_{ab} (H + D_\eta)^{-1}_{ab},

    so a Newton step costs one :math:`p \times p` Cholesky factorisation and a
    :math:`P \times P` solve, never an :math:`np \times np` Hessian. Groups are
    dropped when the projected step takes their weight to zero and re-added
    when their zero-block optimality condition fails; every accepted step
    lowers :math:`g`.

``"clarabel"``
    The paper's second-order cone program through cvxpy and Clarabel, the
    reference against which the tests check the native solver. cvxpy is
    imported only here.

The reset rule (eq. reset_rule) then turns the continuous gain into a binary
sensor decision: each block becomes :math:`K^\star[\rho]` or zero.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.linalg.lapack import dpotrf, dpotri, dpotrs

from ._checks import (
    as_float_array,
    check_covariance,
    check_dims,
    check_finite,
    check_r_th,
    check_shape,
    offsets,
)
from .errors import DimensionError, NotPositiveDefiniteError, SolverError, SparseLQGError

__all__ = [
    "LassoResult",
    "optimal_gain",
    "group_lasso_gain",
    "solve_group_lasso",
    "kkt_residual",
    "reset_rule",
]

#: Stopping tolerance of the native solver: KKT residual relative to ``‖2G‖_F``.
KKT_TOL = 1e-12
#: Newton iterations (steps that change the weights or the support) before giving up.
MAX_ITER = 200
#: Clarabel settings: tight enough that the reference agrees with the native
#: solver to about 1e-8 relative to ‖K*‖ on well-scaled problems.
CLARABEL_SETTINGS = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
    "tol_ktratio": 1e-8,
    "max_iter": 500,
}

_ARMIJO = 1e-4
_MAX_HALVINGS = 60


class LassoResult(NamedTuple):
    """The minimiser of eq. lasso_sparse_estimation and how it was found.

    Attributes
    ----------
    K : ndarray, (n, p)
        The group-lasso gain, before the reset rule.
    eta : ndarray, (P,)
        ``‖K[ρ]‖_F`` per group: the optimal variational weights, to pass back as
        ``warm`` for a nearby problem (the next time step of a design loop).
    active : ndarray of bool, (P,)
        ``K[ρ] ≠ 0``.
    iterations : int
        Newton and support-change steps taken (0 for the closed-form cases).
    kkt_residual : float
        Largest violation of the optimality conditions over the groups, relative
        to ``max(1, ‖2G‖_F)`` (see :func:`kkt_residual`).
    """

    K: np.ndarray
    eta: np.ndarray
    active: np.ndarray
    iterations: int
    kkt_residual: float


# --------------------------------------------------------------------------- validation


def _check_matrix_covariance(name: str, mat: np.ndarray, strict: bool) -> None:
    """The shared covariance check, for one matrix: no time step to name."""
    try:
        check_covariance(name, mat[None], strict=strict)
    except SparseLQGError as exc:
        raise type(exc)(str(exc).replace(" at t=0", "", 1)) from None


def _square(name: str, value, size: int | None = None) -> np.ndarray:
    arr = as_float_array(name, value)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise DimensionError(f"{name} must be a square matrix, got shape {arr.shape}")
    if size is not None:
        check_shape(name, arr, (size, size))
    check_finite(name, arr)
    return arr


def _validate_model(Sigma_prior_i, C_i, V_i) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Σ (n, n) symmetric PSD, C (p, n), V (p, p) symmetric PD."""
    Sigma = _square("Sigma_prior_i", Sigma_prior_i)
    n = Sigma.shape[0]
    C = as_float_array("C_i", C_i)
    if C.ndim != 2 or C.shape[1] != n:
        raise DimensionError(f"C_i has shape {C.shape}, expected (p, {n})")
    check_finite("C_i", C)
    V = _square("V_i", V_i, C.shape[0])
    _check_matrix_covariance("Sigma_prior_i", Sigma, strict=False)
    _check_matrix_covariance("V_i", V, strict=True)
    return Sigma, C, V


def _validate_lam(lam_i, n_groups: int) -> np.ndarray:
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


def _innovation(Sigma: np.ndarray, C: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M = CΣCᵀ + V (symmetrised) and S = ΣCᵀ."""
    S = Sigma @ C.T
    M = C @ S + V
    return 0.5 * (M + M.T), S


def _cholesky(name: str, M: np.ndarray):
    try:
        return cho_factor(M, check_finite=False)
    except np.linalg.LinAlgError:
        raise NotPositiveDefiniteError(
            f"{name} = C_i Sigma_prior_i C_i^T + V_i is not positive definite"
        ) from None


# --------------------------------------------------------------------------- K*


def optimal_gain(Sigma_prior_i, C_i, V_i) -> np.ndarray:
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
    Sigma, C, V = _validate_model(Sigma_prior_i, C_i, V_i)
    M, S = _innovation(Sigma, C, V)
    return cho_solve(_cholesky("M", M), S.T, check_finite=False).T


# --------------------------------------------------------------------------- native solver


def _block_sums(values: np.ndarray, starts: np.ndarray) -> np.ndarray:
    return np.add.reduceat(values, starts)


def _group_layout(sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start column of each group and the group of each column."""
    starts = np.zeros(sizes.size, dtype=np.intp)
    np.cumsum(sizes[:-1], out=starts[1:])
    return starts, np.repeat(np.arange(sizes.size), sizes)


class _Support:
    """The columns of the groups currently allowed to be nonzero.

    Rebuilt only when the set changes (a few times per solve), so that each
    Newton iteration works on contiguous arrays without fancy indexing.
    """

    __slots__ = ("groups", "cols", "H", "G", "starts", "col_local", "pen", "lam", "size")

    def __init__(self, mask, H, G, sizes, group_of_col, lam):
        self.groups = np.flatnonzero(mask)
        in_support = mask[group_of_col]
        self.cols = np.flatnonzero(in_support)
        self.size = self.cols.size
        self.H = np.ascontiguousarray(H[np.ix_(self.cols, self.cols)])
        self.G = np.ascontiguousarray(G[:, self.cols])
        local_sizes = sizes[self.groups]
        self.starts, self.col_local = _group_layout(local_sizes)
        self.lam = lam[self.groups]
        self.pen = self.lam > 0


class _Point:
    """K(η) on a support, and g(η)."""

    __slots__ = ("support", "eta", "chol", "K", "g", "sq_norms")

    def __init__(self, support: _Support, eta_local: np.ndarray):
        self.support = support
        self.eta = eta_local
        lam = support.lam
        weight = np.zeros_like(eta_local)
        pen = support.pen
        weight[pen] = lam[pen] / (2.0 * eta_local[pen])
        if support.size == 0:
            self.chol = None
            self.K = support.G.copy()
            self.sq_norms = np.zeros(0)
            self.g = 0.0
            return
        shifted = support.H.copy()
        shifted.flat[:: support.size + 1] += weight[support.col_local]
        chol, info = dpotrf(shifted, lower=0, clean=1, overwrite_a=1)
        if info != 0:
            raise SolverError(f"group lasso: H + D is not positive definite (dpotrf info {info})")
        Kt, _ = dpotrs(chol, support.G.T, lower=0)
        self.chol = chol
        self.K = Kt.T
        self.sq_norms = _block_sums(np.einsum("ij,ij->j", self.K, self.K), support.starts)
        self.g = float(-np.vdot(self.K, support.G) + 0.5 * np.dot(lam[pen], eta_local[pen]))

    def active_residual(self) -> float:
        """max_ρ λ_ρ |‖K[ρ]‖/η_ρ − 1| over penalised groups: the KKT residual of the
        support groups, because K(η) satisfies 2(KH − G)[ρ] = −λ_ρ K[ρ]/η_ρ exactly."""
        pen = self.support.pen
        if not pen.any():
            return 0.0
        ratio = np.sqrt(self.sq_norms[pen]) / self.eta[pen]
        return float(np.max(self.support.lam[pen] * np.abs(ratio - 1.0)))


def _newton_direction(point: _Point) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and Newton direction of g in the penalised support weights."""
    sup = point.support
    pen = sup.pen
    inv_upper, _ = dpotri(point.chol, lower=0)
    inv = np.triu(inv_upper) + np.triu(inv_upper, 1).T
    gram = point.K.T @ point.K
    Z = np.add.reduceat(np.add.reduceat(gram * inv, sup.starts, axis=0), sup.starts, axis=1)
    lam = sup.lam[pen]
    eta = point.eta[pen]
    sq = point.sq_norms[pen]
    grad = 0.5 * lam * (1.0 - sq / eta**2)
    w = lam / eta**2
    hess = -0.5 * np.outer(w, w) * Z[np.ix_(pen, pen)]
    hess.flat[:: lam.size + 1] += lam * sq / eta**3
    chol, info = dpotrf(hess, lower=0, clean=1)
    if info == 0:
        step, _ = dpotrs(chol, -grad, lower=0)
    else:
        # Round-off can make a nearly singular Hessian indefinite: clip its spectrum.
        vals, vecs = np.linalg.eigh(hess)
        vals = np.maximum(vals, 1e-14 * max(vals.max(), 1e-300))
        step = -vecs @ ((vecs.T @ grad) / vals)
    return grad, step


def _zero_group_violation(point: _Point, H, G, sizes, lam, support_mask, group_of_col):
    """‖2(KH − G)[ρ]‖_F − λ_ρ for the groups outside the support (−inf inside)."""
    outside = np.flatnonzero(~support_mask)
    out_cols = np.flatnonzero(~support_mask[group_of_col])
    sup = point.support
    grad_out = 2.0 * (point.K @ H[np.ix_(sup.cols, out_cols)] - G[:, out_cols])
    sq = np.einsum("ij,ij->j", grad_out, grad_out)
    local_starts, _ = _group_layout(sizes[outside])
    violation = np.full(lam.size, -np.inf)
    violation[outside] = np.sqrt(_block_sums(sq, local_starts)) - lam[outside]
    return violation


def _explicit_kkt(K, H, G, starts, lam) -> float:
    """The KKT residual of K, computed from its definition (not from η)."""
    grad = 2.0 * (K @ H - G)
    residual = 0.0
    for rho, (a, b) in enumerate(zip(starts, [*starts[1:], K.shape[1]], strict=True)):
        block = K[:, a:b]
        norm = np.linalg.norm(block)
        if norm > 0:
            r = np.linalg.norm(grad[:, a:b] + lam[rho] * block / norm)
        else:
            r = max(0.0, np.linalg.norm(grad[:, a:b]) - lam[rho])
        residual = max(residual, r)
    return residual / max(1.0, 2.0 * np.linalg.norm(G))


def solve_group_lasso(H, G, groups, lam, warm=None, *, tol=KKT_TOL, max_iter=MAX_ITER):
    r"""Exact native solver of eq. lasso_sparse_estimation in its (H, G) form.

    Minimises :math:`\operatorname{tr}(K H K^\top) - 2\operatorname{tr}(K G^\top) +
    \sum_\rho \lambda_\rho \|K[\rho]\|_F`, which equals the paper's objective up to the
    constant :math:`\|S\|_F^2` when :math:`H = M^2` and :math:`G = S M`, by Newton's
    method on the variational weights η (see the module docstring).

    The inputs are **not validated**: this is the inner routine that
    :func:`group_lasso_gain` calls after its checks, and that a design loop calls
    directly with precomputed matrices.

    Parameters
    ----------
    H : ndarray, (p, p)
        Symmetric positive definite (:math:`M^2`).
    G : ndarray, (n, p)
        :math:`\Sigma C^\top M`.
    groups : sequence of int, length P
        Column-block sizes, adding up to p.
    lam : ndarray, (P,)
        λ_ρ ≥ 0; a group with λ_ρ = 0 is unpenalised.
    warm : LassoResult or ndarray (P,), optional
        A previous solution (or its ``eta``) for a nearby problem; groups with
        η_ρ > 0 start in the support with that weight.
    tol : float
        Stop when the KKT residual is at most ``tol · ‖2G‖_F``.
    max_iter : int

    Returns
    -------
    LassoResult

    Raises
    ------
    SolverError
        If the iteration does not converge (it does on every tested problem).
    """
    sizes = np.asarray(groups, dtype=np.intp)
    lam = np.asarray(lam, dtype=float)
    n, p = G.shape
    n_groups = sizes.size
    starts, group_of_col = _group_layout(sizes)
    g_block = np.sqrt(_block_sums(np.einsum("ij,ij->j", G, G), starts))
    scale = 2.0 * float(np.sqrt(np.sum(g_block**2)))
    free = lam == 0
    zero_threshold = 2.0 * g_block

    def finish(K, iterations):
        eta = np.sqrt(_block_sums(np.einsum("ij,ij->j", K, K), starts))
        return LassoResult(K, eta, eta > 0, iterations, _explicit_kkt(K, H, G, starts, lam))

    # Closed forms: K = 0 is optimal iff ‖2G[ρ]‖ ≤ λ_ρ for every group; with no
    # penalty at all K = G H⁻¹ = K*.
    if np.all(zero_threshold <= lam):
        return finish(np.zeros((n, p)), 0)
    if free.all():
        return finish(cho_solve(cho_factor(H, check_finite=False), G.T, check_finite=False).T, 0)

    if warm is not None:
        eta = np.array(getattr(warm, "eta", warm), dtype=float)
        if eta.shape != (n_groups,):
            raise DimensionError(f"warm has {eta.size} weights, expected {n_groups} (one per group)")
        eta = np.where(np.isfinite(eta) & (eta > 0), eta, 0.0)
    else:
        # Start from the single-group solution with H ≈ hI: ‖K[ρ]‖ = ‖K*[ρ]‖(1 − λ/‖2G[ρ]‖),
        # for the groups that K = 0 does not already satisfy.
        K_star = cho_solve(cho_factor(H, check_finite=False), G.T, check_finite=False).T
        k_block = np.sqrt(_block_sums(np.einsum("ij,ij->j", K_star, K_star), starts))
        with np.errstate(divide="ignore", invalid="ignore"):
            shrink = np.where(zero_threshold > 0, 1.0 - lam / zero_threshold, 0.0)
        eta = np.where(shrink > 0, k_block * shrink, 0.0)

    support_mask = free | (eta > 0)
    point = _Point(_Support(support_mask, H, G, sizes, group_of_col, lam), eta[support_mask])
    h_trace = _block_sums(np.diag(H).copy(), starts)
    target = tol * scale

    for iteration in range(max_iter + 1):
        active_res = point.active_residual()
        if support_mask.all():
            violation = np.full(n_groups, -np.inf)
        else:
            violation = _zero_group_violation(point, H, G, sizes, lam, support_mask, group_of_col)
        worst_violation = max(float(violation.max()), 0.0)
        if max(active_res, worst_violation) <= target:
            K = np.zeros((n, p))
            K[:, point.support.cols] = point.K
            return finish(K, iteration)
        if iteration == max_iter:
            break
        if worst_violation > active_res:
            point, support_mask = _add_groups(
                point, violation, target, h_trace, H, G, sizes, group_of_col, lam, support_mask
            )
        else:
            point, support_mask = _newton_step(point, H, G, sizes, group_of_col, lam, support_mask)
    raise SolverError(
        f"group lasso did not converge in {max_iter} iterations "
        f"(KKT residual {max(active_res, worst_violation) / max(scale, 1.0):.3g})"
    )


def _add_groups(point, violation, target, h_trace, H, G, sizes, group_of_col, lam, support_mask):
    """Bring the zero groups that violate their optimality condition into the support.

    Their starting weight is the single-group solution with H[ρ, ρ] replaced by
    its trace (an upper bound, so the guess is small); it is halved until g
    decreases, which it must since ∂g/∂η_ρ < 0 at η_ρ = 0 for a violator.
    """
    entering = violation > target
    new_mask = support_mask | entering
    support = _Support(new_mask, H, G, sizes, group_of_col, lam)
    eta_full = np.zeros(lam.size)
    eta_full[point.support.groups] = point.eta
    guess = np.zeros(lam.size)
    guess[entering] = violation[entering] / (2.0 * h_trace[entering])
    for _ in range(_MAX_HALVINGS):
        trial = _Point(support, (eta_full + guess)[new_mask])
        if trial.g < point.g:
            return trial, new_mask
        guess *= 0.5
    # Within round-off of optimal: keep the enlarged support anyway so that the
    # Newton step can settle the new weights.
    return trial, new_mask


def _newton_step(point, H, G, sizes, group_of_col, lam, support_mask):
    """One projected Newton step on the support weights, with Armijo backtracking.

    Weights that the step takes to zero or below leave the support. Near the
    optimum the decrease of g drops below its round-off, so a full step with an
    unchanged support is accepted when its predicted decrease is that small.
    """
    sup = point.support
    pen = sup.pen
    grad, step = _newton_direction(point)
    eta_pen = point.eta[pen]
    pen_groups = sup.groups[pen]
    predicted = float(-grad @ step)
    negligible = predicted <= 1e-11 * (abs(point.g) + float(np.dot(sup.lam[pen], eta_pen)))
    alpha = 1.0
    for _ in range(_MAX_HALVINGS):
        trial_eta = eta_pen + alpha * step
        leaving = trial_eta <= 0.0
        if leaving.any():
            new_mask = support_mask.copy()
            new_mask[pen_groups[leaving]] = False
            support = _Support(new_mask, H, G, sizes, group_of_col, lam)
            eta_full = np.zeros(lam.size)
            eta_full[sup.groups] = point.eta
            eta_full[pen_groups] = np.maximum(trial_eta, 0.0)
            trial = _Point(support, eta_full[new_mask])
        else:
            new_mask = support_mask
            eta_local = point.eta.copy()
            eta_local[pen] = trial_eta
            trial = _Point(sup, eta_local)
        decrease = float(grad @ (np.maximum(trial_eta, 0.0) - eta_pen))
        if trial.g <= point.g + _ARMIJO * decrease or (negligible and not leaving.any()):
            return trial, new_mask
        alpha *= 0.5
    raise SolverError("group lasso: the line search found no decrease of the objective")


# --------------------------------------------------------------------------- Clarabel


class _ClarabelProblem:
    """The SOCP for one shape, compiled once (DPP) and reused under a lock."""

    def __init__(self, n: int, p: int, groups: tuple[int, ...]):
        import cvxpy as cp

        self.K = cp.Variable((n, p))
        self.M = cp.Parameter((p, p))
        self.S = cp.Parameter((n, p))
        self.lam = cp.Parameter(len(groups), nonneg=True)
        norms = cp.hstack([cp.norm(self.K[:, sl], "fro") for sl in offsets(groups)])
        objective = cp.sum_squares(self.K @ self.M - self.S) + self.lam @ norms
        self.problem = cp.Problem(cp.Minimize(objective))
        self.lock = threading.Lock()
        self.solver = cp.CLARABEL

    def solve(self, M, S, lam) -> np.ndarray:
        with self.lock:
            self.M.value = M
            self.S.value = S
            self.lam.value = lam
            try:
                self.problem.solve(solver=self.solver, **CLARABEL_SETTINGS)
            except Exception as exc:  # cvxpy wraps solver failures in its own error type
                raise SolverError(f"Clarabel failed: {exc}") from None
            status = self.problem.status
            if status != "optimal":
                raise SolverError(f"Clarabel returned status {status!r}, not 'optimal'")
            return np.array(self.K.value)


_CLARABEL_CACHE: dict[tuple[int, int, tuple[int, ...]], _ClarabelProblem] = {}
_CACHE_LOCK = threading.Lock()


def _clarabel_gain(M, S, K_star, groups, lam) -> np.ndarray:
    """Solve by Clarabel after scaling the problem to order one.

    With K = κ K̃, M̃ = M/μ, S̃ = S/(κμ) and λ̃ = λ/(κμ²), the objective is
    κ²μ² (‖K̃ M̃ − S̃‖² + Σ λ̃ ‖K̃[ρ]‖): the same minimiser, with K̃ and M̃ of
    unit size, which keeps the interior-point tolerances meaningful.
    """
    n, p = S.shape
    key = (n, p, tuple(groups))
    with _CACHE_LOCK:
        problem = _CLARABEL_CACHE.get(key)
        if problem is None:
            problem = _CLARABEL_CACHE[key] = _ClarabelProblem(n, p, key[2])
    mu = float(np.linalg.norm(M, 2))
    kappa = float(np.linalg.norm(K_star)) or 1.0
    K_scaled = problem.solve(M / mu, S / (kappa * mu), lam / (kappa * mu**2))
    return kappa * K_scaled


# --------------------------------------------------------------------------- public API


def group_lasso_gain(
    Sigma_prior_i, C_i, V_i, groups_i, lam_i, solver: str = "native", *, warm_start=None
) -> np.ndarray:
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

    Returns
    -------
    K : ndarray, (n, p)
        With λ = 0 everywhere this is exactly :func:`optimal_gain`.
    """
    if solver not in ("native", "clarabel"):
        raise SparseLQGError(f"solver must be 'native' or 'clarabel', got {solver!r}")
    Sigma, C, V = _validate_model(Sigma_prior_i, C_i, V_i)
    sizes = check_dims("groups_i", groups_i, C.shape[0], "the number of rows of C_i")
    lam = _validate_lam(lam_i, len(sizes))
    M, S = _innovation(Sigma, C, V)
    factor = _cholesky("M", M)
    K_star = cho_solve(factor, S.T, check_finite=False).T
    if not lam.any():
        return K_star
    if solver == "clarabel":
        return _clarabel_gain(M, S, K_star, sizes, lam)
    return solve_group_lasso(M @ M, S @ M, sizes, lam, warm=warm_start).K


def kkt_residual(K, Sigma_prior_i, C_i, V_i, groups_i, lam_i) -> float:
    r"""How far K is from satisfying the optimality conditions of the group lasso.

    For each group, with :math:`R = 2(KH - G)` the gradient of the smooth part,
    the residual is :math:`\|R[\rho] + \lambda_\rho K[\rho]/\|K[\rho]\|_F\|_F` when
    :math:`K[\rho] \ne 0` and :math:`\max(0, \|R[\rho]\|_F - \lambda_\rho)` when it
    is zero. Returns the largest, divided by :math:`\max(1, \|2G\|_F)`.

    Returns
    -------
    float
        Zero exactly at the minimiser (up to round-off).
    """
    Sigma, C, V = _validate_model(Sigma_prior_i, C_i, V_i)
    sizes = check_dims("groups_i", groups_i, C.shape[0], "the number of rows of C_i")
    lam = _validate_lam(lam_i, len(sizes))
    K = as_float_array("K", K)
    check_shape("K", K, (C.shape[1], C.shape[0]))
    M, S = _innovation(Sigma, C, V)
    starts, _ = _group_layout(np.asarray(sizes, dtype=np.intp))
    return _explicit_kkt(K, M @ M, S @ M, starts, lam)


def reset_rule(K, K_star, groups_i, r_th) -> tuple[np.ndarray, np.ndarray]:
    r"""The reset/zero-out rule of eq. reset_rule.

    .. math::

        K[\rho] \leftarrow
        \begin{cases}
        K^\star[\rho], & \|K[\rho]\|_F \ge r_{th} \|K^\star[\rho]\|_F \quad\text{(reset)}\\
        0, & \text{otherwise (zero-out)}.
        \end{cases}

    The comparison is taken literally, so a group with :math:`K^\star[\rho] = 0`
    is always "reset" (0 ≥ 0), to the zero block: ``used`` is then True although
    the gain block is zero. Sensor usage as the paper reports it (NOTES 13)
    counts nonzero blocks; use the returned gain for that.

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
    K_reset = np.zeros_like(K_star)
    used = np.zeros(len(sizes), dtype=bool)
    for rho, cols in enumerate(offsets(sizes)):
        if np.linalg.norm(K[:, cols]) >= r_th * np.linalg.norm(K_star[:, cols]):
            K_reset[:, cols] = K_star[:, cols]
            used[rho] = True
    return K_reset, used

