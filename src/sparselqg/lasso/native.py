r"""The native solver of the group lasso (eq. lasso_sparse_estimation): Newton's
method on one weight per group.

Since :math:`\lambda\|k\| = \min_{\eta > 0} \tfrac{\lambda}{2}(\|k\|^2/\eta + \eta)`,
the problem is jointly convex in :math:`(K, \eta)`, and with the ridge weights
:math:`\theta_\rho = \lambda_\rho / (2\eta_\rho)` and :math:`D = \operatorname{diag}(\theta)`,

.. math::

    g(\eta) = \min_K \|KM - S\|_F^2 + \sum_\rho \theta_\rho \|K[\rho]\|_F^2
              + \tfrac{\lambda_\rho}{2} \eta_\rho,
    \qquad K(\eta) = G (H + D)^{-1},

is convex on :math:`\eta \ge 0` (a group with :math:`\eta_\rho = 0` is out of
the support, exactly zero); at its minimum :math:`\eta_\rho = \|K[\rho]\|_F`
and :math:`K(\eta)` is the lasso solution. With
:math:`Z_{\rho\sigma} = \sum_{a \in \rho, b \in \sigma} (K^\top K)_{ab} (H + D)^{-1}_{ab}`
(so :math:`\partial \|K[\rho]\|^2 / \partial \theta_\sigma = -2 Z_{\rho\sigma}`),

.. math::

    \partial_\rho g = \tfrac{\lambda_\rho}{2}
        \Bigl(1 - \frac{\|K[\rho]\|^2}{\eta_\rho^2}\Bigr),
    \qquad
    \partial_{\rho\sigma} g = \delta_{\rho\sigma}
        \frac{\lambda_\rho \|K[\rho]\|^2}{\eta_\rho^3}
        - \frac{\lambda_\rho \lambda_\sigma}{2 \eta_\rho^2 \eta_\sigma^2} Z_{\rho\sigma}.

A compiled active-set Newton iteration on the secular equations
:math:`1/\|K[\rho](\theta)\| = 2\theta_\rho/\lambda_\rho` (exactly linear for
one group with :math:`H = hI`, so it converges in a few steps) solves almost
every problem (:mod:`sparselqg._compiled.lasso`); what it does not, the globalised
solver here does. Each of its iterations first tries the secular Newton
step, and falls back to a projected Newton step on :math:`g` in η with
Armijo backtracking,
which drops groups whose weight reaches zero. Zero groups whose condition
:math:`\|2(KH - G)[\rho]\| \le \lambda_\rho` fails are re-added. Every
accepted step lowers g. A step costs a QR factorisation of
:math:`[M_{:S}; D^{1/2}]` (p × p, conditioned like M, not like
:math:`M^2`) and a P × P solve: never an np × np Hessian.

The call chain: :func:`solve_group_lasso` (the engine: the compiled iteration
first) → :func:`solve_globalised` (the check of the answer, and its refinement)
→ ``_descend`` (one run: the closed forms, else the iteration).
"""

from __future__ import annotations

from types import ModuleType
from typing import Literal, NamedTuple, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_float_array
from .._optional import require
from ..errors import DimensionError, SolverError
from ..gains import group_layout, kalman_gain, zero_is_optimal
from ..numerics import cholesky_upper, lapack
from .checks import (
    ACCEPT_TOL,
    CHECK_TOL,
    KKT_TOL,
    MAX_ITER,
    Groups,
    LassoProblem,
    check_residual,
    overflow_error,
    tol_for_check,
)

__all__ = ["LassoResult", "Warm", "solve_group_lasso", "solve_globalised", "compiled"]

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
        to the problem's scale (:func:`~sparselqg.lasso.check_residual`): at most 1e-9.
    """

    K: np.ndarray
    eta: np.ndarray
    active: np.ndarray
    iterations: int
    kkt_residual: float


#: A warm start: a previous result, or its group norms ``eta`` (P,).
Warm: TypeAlias = "LassoResult | ArrayLike | None"


# --------------------------------------------------------------------------- the iteration's pieces


class _Support:
    """The groups currently allowed to be nonzero, and their columns.

    Rebuilt only when the set changes (a few times per solve at most), so that
    the Newton iterations work on contiguous arrays without fancy indexing.
    """

    __slots__ = (
        "mask", "groups", "size", "starts", "col_local", "lam", "pen", "pen_idx", "all_pen",
        "stacked", "diag_idx", "Gt", "M_rows", "S", "lam_sq_quarter", "upper",
    )  # fmt: skip

    def __init__(self, prob: LassoProblem, mask: np.ndarray) -> None:
        self.mask = mask
        self.groups = np.flatnonzero(mask)
        cols = np.flatnonzero(mask[prob.group_of_col])
        k = self.size = cols.size
        p = prob.M.shape[0]
        self.starts, self.col_local = group_layout(prob.sizes[self.groups])
        self.lam = prob.lam[self.groups]
        self.pen = self.lam > 0
        self.pen_idx = np.flatnonzero(self.pen)
        self.all_pen = bool(self.pen.all())
        self.lam_sq_quarter = 0.25 * self.lam**2
        self.upper = np.triu(np.ones((k, k)))
        # [M[:, S]; diag(√θ)]: its R factor gives (M² + D)_SS = RᵀR.
        self.stacked = np.zeros((p + k, k))
        self.stacked[:p] = prob.M[:, cols]
        self.diag_idx = (p + np.arange(k)) * k + np.arange(k)
        self.Gt = np.ascontiguousarray(prob.G[:, cols].T)
        self.M_rows = np.ascontiguousarray(prob.M[cols])
        self.S = prob.S


class _Point:
    r"""K(θ) on a support, with θ_ρ = λ_ρ/(2η_ρ) the ridge weight of group ρ.

    :math:`(H + D)_{SS} = M_{:S}^\top M_{:S} + D_S = R^\top R`, with R from the QR
    factorisation of :math:`[M_{:S}; D_S^{1/2}]`: the factor is as well
    conditioned as M, where a Cholesky factorisation of :math:`M^2 + D` would
    square its condition number. ``g`` is g(η) + ‖S‖², evaluated as the joint
    objective :math:`\|KM - S\|^2 + \sum_\rho (\theta_\rho \|K[\rho]\|^2 +
    \lambda_\rho^2 / (4\theta_\rho))`, which does not cancel against ‖S‖².
    """

    __slots__ = ("support", "theta", "factor", "Kt", "sq_norms", "g")

    def __init__(self, support: _Support, theta: np.ndarray) -> None:
        self.support = support
        self.theta = theta
        if support.size == 0:
            self.factor = None
            self.Kt = np.zeros((0, support.S.shape[0]))
            self.sq_norms = np.zeros(0)
            self.g = float(np.vdot(support.S, support.S))
            return
        stacked = support.stacked.copy()
        stacked.flat[support.diag_idx] = np.sqrt(theta[support.col_local])
        self.factor = lapack().dgeqrf(stacked, overwrite_a=1)[0][: support.size]
        # dpotrs and dtrtri read only the upper triangle: R itself.
        self.Kt = lapack().dpotrs(self.factor, support.Gt, lower=0)[0]
        self.sq_norms = np.add.reduceat(np.einsum("ij,ij->i", self.Kt, self.Kt), support.starts)
        residual = self.Kt.T @ support.M_rows - support.S
        # λ²/(4θ) vanishes for the unpenalised groups (λ = 0, θ = 0).
        safe_theta = theta if support.all_pen else np.where(support.pen, theta, 1.0)
        penalty = np.dot(theta, self.sq_norms) + np.dot(support.lam_sq_quarter, 1.0 / safe_theta)
        self.g = float(np.vdot(residual, residual) + penalty)
        if not np.isfinite(self.g):
            self.g = np.inf  # a singular factor: a trial point to reject

    def active_residual(self) -> float:
        """max_ρ |2θ_ρ‖K[ρ]‖ − λ_ρ| = max_ρ λ_ρ |‖K[ρ]‖/η_ρ − 1| over penalised groups.

        This is their KKT residual, because K(θ) satisfies
        2(KH − G)[ρ] = −2θ_ρ K[ρ] exactly.
        """
        sup = self.support
        if self.support.size == 0:
            return 0.0
        return float(np.max(np.abs(2.0 * self.theta * np.sqrt(self.sq_norms) - sup.lam)))

    def full_gain(self, prob: LassoProblem) -> np.ndarray:
        K = np.zeros(prob.S.shape)
        K[:, np.flatnonzero(self.support.mask[prob.group_of_col])] = self.Kt.T
        return K

    def theta_full(self, n_groups: int) -> np.ndarray:
        theta = np.full(n_groups, np.inf)
        theta[self.support.groups] = self.theta
        return theta


def _coupling(point: _Point) -> np.ndarray:
    r"""Z_ρσ = Σ_{a∈ρ, b∈σ} (KᵀK)_ab (H + D)⁻¹_ab, so that ∂‖K[ρ]‖²/∂θ_σ = −2 Z_ρσ."""
    sup = point.support
    # (RᵀR)⁻¹ = R⁻¹R⁻ᵀ. Not dpotri: OpenBLAS threads it even for tiny matrices,
    # which costs milliseconds on a busy machine.
    r_inv = lapack().dtrtri(point.factor, lower=0)[0] * sup.upper
    inv = r_inv @ r_inv.T
    gram = point.Kt @ point.Kt.T
    Z = np.add.reduceat(np.add.reduceat(gram * inv, sup.starts, axis=0), sup.starts, axis=1)
    return Z if sup.all_pen else Z[np.ix_(sup.pen_idx, sup.pen_idx)]


def _theta_step(point: _Point, Z: np.ndarray) -> _Point | None:
    r"""Newton's method on the secular equations ψ_ρ(θ) = 1/‖K[ρ]‖ − 2θ_ρ/λ_ρ = 0.

    These are exactly linear for one group with H = hI (then ‖K‖ = ‖G‖/(h + θ)),
    so Newton converges in a step or two; the Jacobian is
    diag(‖K[ρ]‖⁻³) Z − diag(2/λ). The step is kept only if it stays in θ > 0 and
    does not raise g: the globalisation is :func:`_eta_step`'s.
    """
    sup = point.support
    idx = sup.pen_idx
    lam, theta, sq = sup.lam[idx], point.theta[idx], point.sq_norms[idx]
    if not np.all(sq > 0):
        return None
    norm = np.sqrt(sq)
    psi = 1.0 / norm - 2.0 * theta / lam
    jac = Z / (sq * norm)[:, None]
    jac.flat[:: lam.size + 1] -= 2.0 / lam
    _, _, step, info = lapack().dgesv(jac, psi)
    if info != 0:
        return None
    new = theta - step
    if not np.all(new > 0):
        return None
    trial_theta = point.theta.copy()
    trial_theta[idx] = new
    trial = _Point(sup, trial_theta)
    if trial.g <= point.g or (
        trial.g <= point.g + 1e-13 * abs(point.g)
        and trial.active_residual() < 0.5 * point.active_residual()
    ):
        return trial
    return None


def _eta_step(point: _Point, Z: np.ndarray, prob: LassoProblem) -> _Point | None:
    """A projected Newton step in η = λ/(2θ) on the convex g, with Armijo backtracking.

    Weights that the step takes to zero or below leave the support. Near the
    optimum the decrease of g falls below its round-off, so a full step on an
    unchanged support is accepted when its predicted decrease is that small.
    When round-off spoils the Hessian (M very ill conditioned) and the Newton
    direction finds no decrease, the gradient scaled by η/λ (the inverse of the
    Hessian's diagonal at the optimum) is tried instead.
    """
    sup = point.support
    idx = sup.pen_idx
    lam, sq = sup.lam[idx], point.sq_norms[idx]
    eta = 0.5 * lam / point.theta[idx]
    grad = 0.5 * lam * (1.0 - sq / eta**2)
    w = lam / eta**2
    hess = -0.5 * np.outer(w, w) * Z
    hess.flat[:: lam.size + 1] += lam * sq / eta**3
    chol = cholesky_upper(hess)
    if chol is not None:
        newton = lapack().dpotrs(chol, -grad, lower=0)[0]
    else:
        # Round-off can make a nearly singular Hessian indefinite: use |spectrum|.
        vals, vecs = np.linalg.eigh(hess)
        vals = np.maximum(np.abs(vals), 1e-12 * np.abs(vals).max())
        newton = -vecs @ ((vecs.T @ grad) / vals)
    for direction in (newton, -grad * eta / lam):
        predicted = float(-grad @ direction)
        if predicted > 0.0:
            trial = _line_search(point, prob, eta, grad, direction, predicted)
            if trial is not None:
                return trial
    return None


def _line_search(point: _Point, prob: LassoProblem, eta: np.ndarray, grad: np.ndarray,
                 direction: np.ndarray, predicted: float) -> _Point | None:
    """Armijo backtracking from η along ``direction`` (:func:`_eta_step`)."""
    sup = point.support
    pen_groups = sup.groups[sup.pen_idx]
    negligible = predicted <= 1e-11 * abs(point.g)
    alpha = 1.0
    for _ in range(_MAX_HALVINGS):
        trial_eta = np.maximum(eta + alpha * direction, 0.0)
        leaving = trial_eta == 0.0
        theta = point.theta_full(prob.lam.size)
        with np.errstate(divide="ignore"):
            theta[pen_groups] = 0.5 * sup.lam[sup.pen_idx] / trial_eta
        if leaving.any():
            mask = sup.mask.copy()
            mask[pen_groups[leaving]] = False
            trial = _Point(_Support(prob, mask), theta[mask])
        else:
            trial = _Point(sup, theta[sup.mask])
        decrease = float(grad @ (trial_eta - eta))
        if trial.g <= point.g + _ARMIJO * decrease or (negligible and not leaving.any()):
            return trial
        alpha *= 0.5
    return None


def _zero_group_violation(point: _Point, prob: LassoProblem) -> np.ndarray:
    """‖2(KH − G)[ρ]‖_F − λ_ρ for the groups outside the support (−inf inside)."""
    mask = point.support.mask
    outside = np.flatnonzero(~mask)
    out_cols = np.flatnonzero(~mask[prob.group_of_col])
    residual = point.Kt.T @ point.support.M_rows - prob.S
    grad_out = 2.0 * (residual @ prob.M[:, out_cols])
    local_starts, _ = group_layout(prob.sizes[outside])
    violation = np.full(prob.lam.size, -np.inf)
    norms = np.sqrt(np.add.reduceat(np.einsum("ij,ij->j", grad_out, grad_out), local_starts))
    violation[outside] = norms - prob.lam[outside]
    return violation


def _add_groups(point: _Point, prob: LassoProblem, entering: np.ndarray, violation: np.ndarray,
                h_trace: np.ndarray) -> _Point | None:
    """Bring the zero groups that violate their optimality condition into the support.

    Their starting η is the single-group solution with H[ρ, ρ] replaced by its
    trace (an upper bound, so the guess is small); it is halved until g
    decreases, which it must since ∂g/∂η_ρ < 0 at η_ρ = 0 for a violator.
    """
    mask = point.support.mask | entering
    support = _Support(prob, mask)
    theta = point.theta_full(prob.lam.size)
    eta_new = violation[entering] / (2.0 * h_trace[entering])
    for _ in range(_MAX_HALVINGS):
        theta[entering] = 0.5 * prob.lam[entering] / eta_new
        trial = _Point(support, theta[mask])
        if trial.g < point.g:
            return trial
        eta_new *= 0.5
    return None


# --------------------------------------------------------------------------- the solver


def solve_group_lasso(
    M: NDArray[np.float64], S: NDArray[np.float64], groups: Groups, lam: ArrayLike,
    warm: Warm = None, *, tol: float = KKT_TOL, max_iter: int = MAX_ITER,
    engine: Literal["compiled", "numpy"] = "compiled",
) -> LassoResult:
    r"""Exact native solver of eq. lasso_sparse_estimation.

    Minimises :math:`\|K M - S\|_F^2 + \sum_\rho \lambda_\rho \|K[\rho]\|_F` by
    Newton's method on the per-group ridge weights (see the module docstring):
    O(p³) per iteration, typically 2 to 5 iterations, compiled
    (:func:`sparselqg._compiled.lasso.group_lasso`); the globalised solver
    (:func:`solve_globalised`) takes over where that iteration does not reach a
    verified minimiser, and is the whole solver with ``engine="numpy"``.

    The inputs are **not validated**: this is the inner routine that
    :func:`~sparselqg.lasso.group_lasso_gain` calls after its checks, and that a
    design loop may call directly with matrices it has already built and checked.

    Parameters
    ----------
    M : ndarray, (p, p)
        :math:`C \Sigma C^\top + V`, symmetric positive definite.
    S : ndarray, (n, p)
        :math:`\Sigma C^\top`.
    groups : sequence of int, length P
        Column-block (sensor) sizes, adding up to p.
    lam : ndarray, (P,)
        λ_ρ ≥ 0; a group with λ_ρ = 0 is unpenalised.
    warm : LassoResult or ndarray (P,), optional
        A previous solution (or its ``eta``) of a nearby problem, e.g. the
        previous time step; groups with η_ρ > 0 start in the support with that
        weight. A poor warm start costs iterations, never accuracy: if the
        solver fails from it, it starts again from scratch.
    tol : float
        Stop when the KKT residual is at most ``tol · max(1, ‖2SM‖_F)``.
    max_iter : int
    engine : {"compiled", "numpy"}
        The compiled secular Newton iteration first, or the globalised solver alone.

    Returns
    -------
    LassoResult

    Raises
    ------
    SolverError
        If no answer passes :func:`~sparselqg.lasso.check_residual`, e.g. for an M
        so ill conditioned that round-off hides the optimality conditions.
    """
    if engine == "numpy":
        return solve_globalised(M, S, groups, lam, warm, tol=tol, max_iter=max_iter)
    sizes = np.asarray(groups, dtype=np.int64)
    lam = np.asarray(lam, dtype=float)
    start = np.zeros(sizes.size)
    if warm is not None:
        start = as_float_array("warm", getattr(warm, "eta", warm)).copy()
        if start.shape != sizes.shape:
            raise DimensionError(
                f"warm has {start.size} weights, expected {sizes.size} (one per group)"
            )
    ok, K, eta, iterations, residual = compiled().group_lasso(
        np.ascontiguousarray(M, dtype=float), np.ascontiguousarray(S, dtype=float), sizes, lam,
        start, tol, max_iter)
    if ok:
        return LassoResult(K, eta, eta > 0, iterations, residual)
    return solve_globalised(M, S, groups, lam, warm, tol=tol, max_iter=max_iter)


def solve_globalised(
    M: NDArray[np.float64], S: NDArray[np.float64], groups: Groups, lam: ArrayLike,
    warm: Warm = None, *, tol: float = KKT_TOL, max_iter: int = MAX_ITER,
) -> LassoResult:
    """The globalised native solver alone (projected Newton in η with line searches
    and support changes): what :func:`solve_group_lasso` falls back on, for the
    problems the compiled iteration hands back. Same arguments and result.

    Its answer must pass :func:`~sparselqg.lasso.check_residual`. One that stops
    short of it (the tolerance ``tol`` is relative to ‖2SM‖_F, which on an
    ill-conditioned M or with λ far below ‖2SM‖ leaves some group's conditions
    loose) is refined from where it stopped with the tolerance that the check
    needs; what still fails raises :class:`SolverError`.
    """
    lam = np.asarray(lam, dtype=float)
    result = _descend(M, S, groups, lam, warm, tol, max_iter)
    residual = check_residual(result.K, M, S, groups, lam)
    if residual > CHECK_TOL:
        try:
            result = _descend(M, S, groups, lam, result, tol_for_check(S, M, lam), max_iter)
        except SolverError:
            pass                                  # reported below, with the check's residual
        residual = check_residual(result.K, M, S, groups, lam)
    if residual == np.inf and np.isfinite(result.K).all():
        # finite data whose gradient 2(KM − S)M leaves the floats: not a solver's
        # failure but a covariance too large for double precision
        what = ("M = C Sigma C^T + V overflows" if not np.isfinite(M).all() else
                f"the gradient 2(KM - S)M exceeds the largest float (M = C Sigma C^T + V "
                f"has entries up to {np.max(np.abs(M)):.3g})")
        raise overflow_error(what)
    if residual > CHECK_TOL:
        raise SolverError(
            f"the group lasso's answer fails the optimality check: KKT residual "
            f"{residual:.3g} relative to the problem's scale, above {CHECK_TOL:g} "
            f"(M = C Sigma C^T + V has condition number {np.linalg.cond(M):.3g})"
        )
    return result._replace(kkt_residual=residual)


def _descend(M: NDArray[np.float64], S: NDArray[np.float64], groups: Groups,
             lam: NDArray[np.float64], warm: Warm, tol: float, max_iter: int) -> LassoResult:
    """One run of the globalised solver: the closed forms of :mod:`sparselqg.gains`
    where they hold, else the iteration from ``warm``'s weights, and from scratch
    where that fails."""
    # the run's answer is checked (its KKT residual here, then check_residual), so
    # overflow on the way (extreme λ) cannot pass unnoticed
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        prob = LassoProblem(M, S, groups, lam)
        if zero_is_optimal(prob.G, prob.starts, prob.lam):
            return _result(prob, np.zeros(S.shape), 0, 0.0)
        K_star = kalman_gain(M, S)
        if (prob.lam == 0).all():
            return _result(prob, K_star, 0, 0.0)
        h_trace = np.add.reduceat(np.einsum("ij,ij->j", M, M), prob.starts)
        target = tol * max(1.0, prob.scale)
        try:
            point = _start(prob, warm, K_star)
            iteration, residual = 0, np.inf
            for iteration in range(max_iter + 1):
                residual = active_res = point.active_residual()
                violation = None
                if not point.support.mask.all():
                    violation = _zero_group_violation(point, prob)
                    residual = max(active_res, float(violation.max()))
                if residual <= target or iteration == max_iter:
                    break
                if violation is not None and residual > active_res:
                    trial = _add_groups(point, prob, violation > target, violation, h_trace)
                elif point.support.pen_idx.size == 0:  # nothing to move (an overflowed target)
                    trial = None
                else:
                    Z = _coupling(point)
                    trial = _theta_step(point, Z) or _eta_step(point, Z, prob)
                if trial is None:  # no decrease left to find: round-off level
                    break
                point = trial
            if residual > ACCEPT_TOL * max(1.0, prob.scale):
                raise SolverError(
                    f"group lasso did not converge in {iteration} iterations "
                    f"(KKT residual {residual / max(1.0, prob.scale):.3g})"
                )
            return _result(prob, point.full_gain(prob), iteration, max(residual, 0.0))
        except (SolverError, np.linalg.LinAlgError):
            if warm is None:
                raise
            return _descend(M, S, groups, lam, None, tol, max_iter)     # from scratch


def _start(prob: LassoProblem, warm: Warm, K_star: NDArray[np.float64]) -> _Point:
    """The iteration's first point: ``warm``'s weights, or, from scratch, the
    single-group solution with H ≈ hI, ‖K[ρ]‖ = ‖K*[ρ]‖ (1 − λ_ρ/‖2G[ρ]‖), for the
    groups whose condition K[ρ] = 0 fails at K = 0."""
    free = prob.lam == 0
    if warm is not None:
        eta = np.array(getattr(warm, "eta", warm), dtype=float)
        if eta.shape != (prob.sizes.size,):
            raise DimensionError(
                f"warm has {eta.size} weights, expected {prob.sizes.size} (one per group)"
            )
        eta = np.where(np.isfinite(eta) & (eta > 0), eta, 0.0)
    else:
        zero_threshold = prob.block_norms(2.0 * prob.G)
        with np.errstate(divide="ignore", invalid="ignore"):
            shrink = np.where(zero_threshold > 0, 1.0 - prob.lam / zero_threshold, 0.0)
        eta = np.where(shrink > 0, prob.block_norms(K_star) * shrink, 0.0)
    mask = free | (eta > 0)
    with np.errstate(divide="ignore"):
        theta = np.where(free, 0.0, 0.5 * prob.lam / eta)
    return _Point(_Support(prob, mask), theta[mask])


def _result(prob: LassoProblem, K: NDArray[np.float64], iterations: int,
            residual: float) -> LassoResult:
    """K as a :class:`LassoResult`, its residual relative to max(1, ‖2SM‖_F)."""
    eta = prob.block_norms(K)
    return LassoResult(K, eta, eta > 0, iterations, residual / max(1.0, prob.scale))


def compiled() -> ModuleType:
    """The compiled twins of this package (:mod:`sparselqg._compiled.lasso`),
    imported on first use so that ``import sparselqg`` does not load numba; without
    numba (the ``[fast]`` extra), an error that names the extra."""
    require("numba", "the compiled lasso solver (engine='compiled')")
    from .._compiled import lasso

    return lasso
