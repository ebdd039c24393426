r"""The group lasso of the paper (eq. lasso_sparse_estimation) and its solvers.

For one agent at one time step, with prior covariance :math:`\Sigma` (the
paper's :math:`\Sigma^{i-}_t`), observation matrix :math:`C` and noise
covariance :math:`V`, write

.. math::

    M = C \Sigma C^\top + V \succ 0, \qquad S = \Sigma C^\top, \qquad
    K^\star = S M^{-1} \quad \text{(eq. alternating_kalman)}.

The paper's group lasso (eq. lasso_sparse_estimation, no factor 1/2: convention 18) is

.. math::

    \min_K \; f(K) = \|K M - S\|_F^2 + \sum_\rho \lambda_\rho \|K[\rho]\|_F,

where :math:`K[\rho]` are contiguous column blocks, one per sensor. Since
:math:`\|KM - S\|_F^2 = \|(K - K^\star) M\|_F^2` it is strongly convex and has
exactly one minimiser (convention 11). With :math:`H = M^2` and :math:`G = S M =
K^\star H` its gradient is :math:`2(KH - G)`, and :math:`K` is optimal iff for
every group

.. math::

    2(KH - G)[\rho] + \lambda_\rho \frac{K[\rho]}{\|K[\rho]\|_F} = 0
    \quad (K[\rho] \ne 0), \qquad
    \|2(KH - G)[\rho]\|_F \le \lambda_\rho \quad (K[\rho] = 0).

Two solvers give that minimiser:

``"native"`` (:func:`solve_group_lasso`)
    Newton's method on one weight per group. Since
    :math:`\lambda\|k\| = \min_{\eta > 0} \tfrac{\lambda}{2}(\|k\|^2/\eta + \eta)`,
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

``"clarabel"``
    The paper's second-order cone program through cvxpy and Clarabel, the
    reference against which the tests check the native solver. cvxpy is
    imported only here.

Every answer of either solver passes one check, :func:`check_residual`: the
optimality conditions above evaluated at the returned K, each group's violation
relative to :math:`\lambda_\rho` (or to the gradient's round-off where that is
larger), at most 1e-9 (native) or 1e-3 (Clarabel, the accuracy of an
interior-point answer, blocks below 1e-6 ‖K*‖ read as zero). Measured against
λ, not against ‖2G‖, the check sees the gains that an ill-conditioned M or a
λ far below ‖2G‖ leaves loose. An answer that fails is refined by the
globalised solver (from where it stopped, with the tolerance the check needs;
from Clarabel's group norms for a Clarabel answer); one that still fails
raises :class:`~sparselqg.errors.SolverError`.

K*, the closed forms and the reset rule (eq. reset_rule), which turns the
continuous gain into a binary sensor decision, are in :mod:`sparselqg.gains`.
"""

from __future__ import annotations

import math
import threading
import warnings
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dgeqrf, dgesv, dpotrs, dtrtri

from ._checks import as_float_array, check_dims, check_shape, offsets
from ._optional import require
from .errors import DimensionError, NotFiniteError, SolverError, SparseLQGError
from .gains import (  # noqa: F401  TEMPORARY for reference.py (helper)
    EPS,
    block_norms,
    group_layout,
    in_solver_units,
    innovation,
    kalman_gain,
    optimal_gain,
    prior_solve,
    reset_rule,
    validate_model,
    zero_is_optimal,
)
from .numerics import cholesky_upper

__all__ = [
    "LassoResult",
    "StepResult",
    "group_lasso_gain",
    "solve_group_lasso",
    "solve_globalised",
    "solve_step",
    "kkt_residual",
    "check_residual",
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
#: Clarabel tolerances (gap and feasibility), tried in turn while Clarabel stops
#: short of ``optimal`` (at 1e-10 it does on about 1% of random problems). An
#: interior-point method gives K only to about the square root of its duality
#: gap (1e-6 to 1e-5 relative to ‖K*‖ here), so the native solver is the accurate
#: one and Clarabel the independent check.
CLARABEL_TOLERANCES = (1e-10, 1e-9, 1e-8)
CLARABEL_MAX_ITER = 500
#: The check of a Clarabel answer: blocks below this share of ‖K*‖_F count as
#: zero, and its KKT residual (:func:`check_residual`) may reach
#: ``CLARABEL_CHECK_TOL`` of λ, the accuracy of an interior-point solution, but
#: only the native check's round-off allowance (30 ε ρ_M) where that is larger.
CLARABEL_ZERO = 1e-6
CLARABEL_CHECK_TOL = 1e-3
#: How much lower, relative to an answer's objective (beyond the round-off of
#: evaluating it), another simple point may reach before the answer is refused
#: (:func:`group_lasso_gain`): the native answer is exact to round-off,
#: Clarabel's to its interior-point accuracy.
OBJECTIVE_RTOL = {"native": 1e-8, "clarabel": 1e-6}
#: The largest KKT residual (:func:`check_residual`) of an answer the native
#: solver returns.
CHECK_TOL = 1e-9
#: Below this share of the gradient's round-off scale ρ_M (:func:`check_residual`)
#: a group's λ no longer sets the scale of its residual: with CHECK_TOL it allows
#: a violation of 30 ε ρ_M, some ten times the round-off of the gradient.
ROUNDOFF_SHARE = 30.0 * EPS / CHECK_TOL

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
        to the problem's scale (:func:`check_residual`): at most 1e-9.
    """

    K: np.ndarray
    eta: np.ndarray
    active: np.ndarray
    iterations: int
    kkt_residual: float


# --------------------------------------------------------------------------- validation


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


# --------------------------------------------------------------------------- native solver


class _Problem:
    """The data of one solve: M, S, G = SM, the group layout and λ."""

    __slots__ = ("M", "S", "G", "sizes", "starts", "group_of_col", "lam", "scale")

    def __init__(self, M, S, groups, lam):
        self.M = M
        self.S = S
        self.G = S @ M
        self.sizes = np.asarray(groups, dtype=np.intp)
        self.starts, self.group_of_col = group_layout(self.sizes)
        self.lam = np.asarray(lam, dtype=float)
        self.scale = 2.0 * float(np.linalg.norm(self.G))

    def block_norms(self, X: np.ndarray) -> np.ndarray:
        return np.sqrt(np.add.reduceat(np.einsum("ij,ij->j", X, X), self.starts))


class _Support:
    """The groups currently allowed to be nonzero, and their columns.

    Rebuilt only when the set changes (a few times per solve at most), so that
    the Newton iterations work on contiguous arrays without fancy indexing.
    """

    __slots__ = (
        "mask", "groups", "size", "starts", "col_local", "lam", "pen", "pen_idx", "all_pen",
        "stacked", "diag_idx", "Gt", "M_rows", "S", "lam_sq_quarter", "upper",
    )  # fmt: skip

    def __init__(self, prob: _Problem, mask: np.ndarray):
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

    def __init__(self, support: _Support, theta: np.ndarray):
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
        self.factor = dgeqrf(stacked, overwrite_a=1)[0][: support.size]
        # dpotrs and dtrtri read only the upper triangle: R itself.
        self.Kt = dpotrs(self.factor, support.Gt, lower=0)[0]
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

    def full_gain(self, prob: _Problem) -> np.ndarray:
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
    r_inv = dtrtri(point.factor, lower=0)[0] * sup.upper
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
    _, _, step, info = dgesv(jac, psi)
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


def _eta_step(point: _Point, Z: np.ndarray, prob: _Problem) -> _Point | None:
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
        newton = dpotrs(chol, -grad, lower=0)[0]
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


def _line_search(point, prob, eta, grad, direction, predicted):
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


def _zero_group_violation(point: _Point, prob: _Problem) -> np.ndarray:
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


def _add_groups(point: _Point, prob: _Problem, entering, violation, h_trace) -> _Point | None:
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


def kkt_terms(K, M, S, starts, group_of_col, lam):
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


def check_residual(K, M, S, groups, lam, floor_share=None) -> float:
    r"""The one check of every gain either solver returns: the largest violation
    of the optimality conditions (:func:`kkt_terms`) relative to the problem's
    scale. (Compiled twin: :func:`sparselqg._compiled.lasso.kkt_residual`.)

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


def _tol_for_check(S, M, lam) -> float:
    """The globalised solver's ``tol`` (relative to max(1, ‖2SM‖_F), on its own
    residuals) under which its answer meets the check, with a factor 10 to spare."""
    with np.errstate(over="ignore", invalid="ignore"):    # a huge M: the check says so
        scale = 2.0 * float(np.linalg.norm(S @ M))
        floor = ROUNDOFF_SHARE * float(np.linalg.norm(S) * np.linalg.norm(M))  # ≤ ρ_M
    return 0.1 * CHECK_TOL * float(np.maximum(lam, floor).min()) / max(1.0, scale)


def solve_group_lasso(M, S, groups, lam, warm=None, *, tol=KKT_TOL, max_iter=MAX_ITER,
                      engine="compiled"):
    r"""Exact native solver of eq. lasso_sparse_estimation.

    Minimises :math:`\|K M - S\|_F^2 + \sum_\rho \lambda_\rho \|K[\rho]\|_F` by
    Newton's method on the per-group ridge weights (see the module docstring):
    O(p³) per iteration, typically 2 to 5 iterations, compiled
    (:func:`sparselqg._compiled.lasso.group_lasso`); the globalised solver
    (:func:`solve_globalised`) takes over where that iteration does not reach a
    verified minimiser, and is the whole solver with ``engine="numpy"``.

    The inputs are **not validated**: this is the inner routine that
    :func:`group_lasso_gain` calls after its checks, and that a design loop may
    call directly with matrices it has already built and checked.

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
        If no answer passes :func:`check_residual`, e.g. for an M so ill
        conditioned that round-off hides the optimality conditions.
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


def solve_globalised(M, S, groups, lam, warm=None, *, tol=KKT_TOL, max_iter=MAX_ITER):
    """The globalised native solver alone (projected Newton in η with line searches
    and support changes): what :func:`solve_group_lasso` falls back on, for the
    problems the compiled iteration hands back. Same arguments and result.

    Its answer must pass :func:`check_residual`. One that stops short of it (the
    tolerance ``tol`` is relative to ‖2SM‖_F, which on an ill-conditioned M or
    with λ far below ‖2SM‖ leaves some group's conditions loose) is refined from
    where it stopped with the tolerance that the check needs; what still fails
    raises :class:`SolverError`.
    """
    lam = np.asarray(lam, dtype=float)
    result = _globalised(M, S, groups, lam, warm, tol, max_iter)
    residual = check_residual(result.K, M, S, groups, lam)
    if residual > CHECK_TOL:
        try:
            result = _globalised(M, S, groups, lam, result, _tol_for_check(S, M, lam), max_iter)
        except SolverError:
            pass                                  # reported below, with the check's residual
        residual = check_residual(result.K, M, S, groups, lam)
    if residual == np.inf and np.isfinite(result.K).all():
        # finite data whose gradient 2(KM − S)M leaves the floats: not a solver's
        # failure but a covariance too large for double precision
        what = ("M = C Sigma C^T + V overflows" if not np.isfinite(M).all() else
                f"the gradient 2(KM - S)M exceeds the largest float (M = C Sigma C^T + V "
                f"has entries up to {np.max(np.abs(M)):.3g})")
        raise _overflow(what)
    if residual > CHECK_TOL:
        raise SolverError(
            f"the group lasso's answer fails the optimality check: KKT residual "
            f"{residual:.3g} relative to the problem's scale, above {CHECK_TOL:g} "
            f"(M = C Sigma C^T + V has condition number {np.linalg.cond(M):.3g})"
        )
    return result._replace(kkt_residual=residual)


def _overflow(what: str) -> NotFiniteError:
    return NotFiniteError(f"the group lasso's optimality conditions overflow: {what}; the "
                          "prior error covariance is too large for double precision")


def _globalised(M, S, groups, lam, warm, tol, max_iter):
    """One run of the globalised solver, from ``warm`` and then from scratch."""
    # the robust solver checks its answer's KKT residual, so overflow on the way
    # (extreme λ) cannot pass unnoticed
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if warm is None:
            return _solve_robust(M, S, groups, lam, None, tol, max_iter)
        try:
            return _solve_robust(M, S, groups, lam, warm, tol, max_iter)
        except (SolverError, np.linalg.LinAlgError):
            return _solve_robust(M, S, groups, lam, None, tol, max_iter)


def _solve_robust(M, S, groups, lam, warm, tol, max_iter):
    """The globalised solver (projected Newton in η with line searches, support changes)."""
    prob = _Problem(M, S, groups, lam)
    n_groups = prob.sizes.size
    zero_threshold = prob.block_norms(2.0 * prob.G)
    free = prob.lam == 0

    def finish(K, iterations, residual):
        eta = prob.block_norms(K)
        return LassoResult(K, eta, eta > 0, iterations, residual / max(1.0, prob.scale))

    # the closed forms (sparselqg.gains): K = 0, and K* = S M⁻¹ with no penalty at all
    if zero_is_optimal(prob.G, prob.starts, prob.lam):
        return finish(np.zeros(S.shape), 0, 0.0)
    K_star = kalman_gain(M, S)
    if free.all():
        return finish(K_star, 0, 0.0)

    if warm is not None:
        eta = np.array(getattr(warm, "eta", warm), dtype=float)
        if eta.shape != (n_groups,):
            raise DimensionError(
                f"warm has {eta.size} weights, expected {n_groups} (one per group)"
            )
        eta = np.where(np.isfinite(eta) & (eta > 0), eta, 0.0)
    else:
        # Single-group solution with H ≈ hI: ‖K[ρ]‖ = ‖K*[ρ]‖ (1 − λ_ρ/‖2G[ρ]‖), for
        # the groups whose condition K[ρ] = 0 fails at K = 0.
        with np.errstate(divide="ignore", invalid="ignore"):
            shrink = np.where(zero_threshold > 0, 1.0 - prob.lam / zero_threshold, 0.0)
        eta = np.where(shrink > 0, prob.block_norms(K_star) * shrink, 0.0)
    mask = free | (eta > 0)
    with np.errstate(divide="ignore"):
        theta = np.where(free, 0.0, 0.5 * prob.lam / eta)
    point = _Point(_Support(prob, mask), theta[mask])
    h_trace = np.add.reduceat(np.einsum("ij,ij->j", M, M), prob.starts)
    target = tol * max(1.0, prob.scale)
    for iteration in range(max_iter + 1):
        active_res = point.active_residual()
        if point.support.mask.all():
            violation = None
            residual = active_res
        else:
            violation = _zero_group_violation(point, prob)
            residual = max(active_res, float(violation.max()))
        if residual <= target or iteration == max_iter:
            break
        if residual > active_res:
            trial = _add_groups(point, prob, violation > target, violation, h_trace)
        elif point.support.pen_idx.size == 0:   # nothing left to move (an overflowed target)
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
    return finish(point.full_gain(prob), iteration, max(residual, 0.0))


# --------------------------------------------------------------------------- compiled path


def compiled():
    """The compiled twins of this module (:mod:`sparselqg._compiled.lasso`),
    imported on first use so that ``import sparselqg`` does not load numba; without
    numba (the ``[fast]`` extra), an error that names the extra."""
    require("numba", "the compiled lasso solver (engine='compiled')")
    from ._compiled import lasso

    return lasso


# --------------------------------------------------------------------------- Clarabel


class _ClarabelProblem:
    r"""The SOCP for one shape, compiled once (DPP) and reused under a lock.

    The loss enters through its epigraph, :math:`\|KM - S\|_F^2 \le u`, as the
    rotated cone :math:`\|(u - 1, 2\,\mathrm{vec}(KM - S))\| \le u + 1`, and each
    group through :math:`\|K[\rho]\|_F \le s_\rho`: a pure second-order cone
    program, the paper's proposition. Clarabel reaches ``optimal`` on it at the
    tolerances of ``CLARABEL_TOLERANCES`` where the quadratic-objective form of the
    same problem often stops at ``optimal_inaccurate``.
    """

    def __init__(self, n: int, p: int, groups: tuple[int, ...]):
        cp = require("cvxpy", "solver='clarabel'")

        self.K = cp.Variable((n, p))
        self.M = cp.Parameter((p, p))
        self.S = cp.Parameter((n, p))
        self.lam = cp.Parameter(len(groups), nonneg=True)
        loss = cp.Variable()
        residual = cp.vec(self.K @ self.M - self.S, order="F")
        norms = cp.hstack([cp.norm(self.K[:, sl], "fro") for sl in offsets(groups)])
        self.problem = cp.Problem(
            cp.Minimize(loss + self.lam @ norms),
            [cp.SOC(loss + 1, cp.hstack([loss - 1, 2 * residual]))],
        )
        self.lock = threading.Lock()
        self.solver = cp.CLARABEL

    def solve(self, M, S, lam) -> np.ndarray:
        with self.lock:
            self.M.value = M
            self.S.value = S
            self.lam.value = lam
            for tol in CLARABEL_TOLERANCES:
                try:
                    with warnings.catch_warnings():
                        # An inaccurate status is handled here: a looser retry, then an error.
                        warnings.simplefilter("ignore", UserWarning)
                        self.problem.solve(
                            solver=self.solver,
                            # from scratch every time: a warm start from the previous
                            # call's problem makes the answer depend on call history
                            warm_start=False,
                            tol_gap_abs=tol,
                            tol_gap_rel=tol,
                            tol_feas=tol,
                            max_iter=CLARABEL_MAX_ITER,
                        )
                except Exception as exc:  # cvxpy wraps solver failures in its own error type
                    raise SolverError(f"Clarabel failed ({_own_words(exc)}); {NATIVE_INSTEAD}") \
                        from None
                status = self.problem.status
                if status == "optimal":
                    return np.array(self.K.value)
            raise SolverError(
                f"Clarabel returned status {status!r}, not 'optimal', at each of its tolerances "
                f"{', '.join(f'{tol:g}' for tol in CLARABEL_TOLERANCES)}; {NATIVE_INSTEAD}")


#: What a user whose Clarabel solve failed can do instead.
NATIVE_INSTEAD = "solver='native' solves the same problem exactly"


def _own_words(exc: Exception) -> str:
    """cvxpy's error without its advice ("Try another solver, or solve with
    verbose=True"), which names neither the problem nor what this package offers."""
    return str(exc).split(" Try another solver")[0].rstrip(". ") or type(exc).__name__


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
    with np.errstate(over="ignore"):
        lam_scale = kappa * np.float64(mu) ** 2
    # a scale beyond the floats (M near 1e308) divided out step by step instead
    lam_scaled = lam / lam_scale if np.isfinite(lam_scale) else lam / kappa / mu / mu
    K_scaled = problem.solve(M / mu, S / (kappa * mu), lam_scaled)
    return _checked_clarabel(kappa * K_scaled, M, S, K_star, groups, lam)


def _checked_clarabel(K, M, S, K_star, groups, lam) -> np.ndarray:
    """Clarabel's gain if it passes the check, else the minimiser refined from it.

    An interior-point method never returns exact zeros, so the check reads the
    blocks below ``CLARABEL_ZERO`` of ‖K*‖_F as zero, and allows the accuracy an
    interior-point method has (``CLARABEL_CHECK_TOL``). Where Clarabel misses
    that (a badly scaled or ill-conditioned M: its objective can then be off by
    orders of magnitude), the globalised native solver goes on from Clarabel's
    group norms to an answer that passes the native check, or raises.
    """
    sizes = np.asarray(groups, dtype=np.int64)
    starts, group_of_col = group_layout(sizes)
    norms = np.sqrt(np.add.reduceat(np.einsum("ij,ij->j", K, K), starts))
    zero = norms <= CLARABEL_ZERO * np.linalg.norm(K_star)
    snapped = np.where(zero[group_of_col], 0.0, K)
    # the native check's round-off allowance (30 ε ρ_M), with λ's share loosened
    floor_share = ROUNDOFF_SHARE * CHECK_TOL / CLARABEL_CHECK_TOL
    if check_residual(snapped, M, S, sizes, lam, floor_share) <= CLARABEL_CHECK_TOL:
        return K
    return solve_globalised(M, S, sizes, lam, np.where(zero, 0.0, norms)).K


def _objective_and_error(K, M, S, prob: _Problem) -> tuple[float, float]:
    """f(K) = ‖KM − S‖² + Σ λ_ρ‖K[ρ]‖ in float, and a bound on its round-off
    (the residual's error δ ≤ 10 p ε (‖K‖‖M‖ + ‖S‖), squared into ‖r‖²)."""
    residual = K @ M - S
    r = float(np.linalg.norm(residual))
    penalty = float(prob.lam @ prob.block_norms(K))
    delta = 10 * M.shape[0] * EPS * (float(np.linalg.norm(K) * np.linalg.norm(M))
                                     + float(np.linalg.norm(S)))
    return r * r + penalty, delta * (2 * r + delta) + 10 * EPS * penalty


def _majorised_step(K, M, prob: _Problem) -> np.ndarray:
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


def _exact_residual_norm(K, M, S) -> float:
    """‖KM − S‖_F with each entry of KM − S rounded once: every product split
    error-free (Dekker: K_ac M_cb = P + E exactly) and each entry's terms summed
    by math.fsum. NaN where the splitting overflows (entries beyond 1e300)."""
    def halves(x):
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


def _certify_objective(K, M, S, K_star, groups, lam, solver) -> None:
    """An independent test of an answer that passed the KKT check: no simple
    point (0, K*, three majorise-minimise steps from K) may have a clearly
    smaller objective. Where M is so ill conditioned that M² (the smooth part's
    Hessian) is numerically singular, a gain can meet the KKT conditions to
    round-off and still be far from the minimiser; this refuses it. Where
    round-off in f(K) alone hides the difference, f(K) is evaluated again with
    each residual entry rounded once."""
    prob = _Problem(M, S, groups, lam)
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
            r = _exact_residual_norm(K, M, S)
            if np.isfinite(r):
                penalty = float(prob.lam @ prob.block_norms(K))
                f_K, err_K, exact = r * r + penalty, 4 * EPS * r * r + 10 * EPS * penalty, True
        if f_c < f_K - rtol * f_K - err_K - err_c:
            raise _not_the_minimiser(solver, f_K, f_c, np.linalg.cond(M))


#: From this condition number of M on, M² (the smooth part's Hessian) is
#: numerically singular (κ² ε ≥ 1): a gain can meet the KKT conditions to
#: round-off far from the minimiser. Below it, a failed objective test is the
#: solver's inaccuracy, not the problem's.
ILL_CONDITIONED = 1.0 / np.sqrt(EPS)


def _not_the_minimiser(solver: str, f_K: float, f_c: float, condition: float) -> SolverError:
    """The error of an answer that a simple point beats (:func:`_certify_objective`),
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


# --------------------------------------------------------------------------- public API


def group_lasso_gain(
    Sigma_prior_i, C_i, V_i, groups_i, lam_i, solver: str = "native", *, warm_start=None,
    engine: str = "auto",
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
    engine : {"auto", "compiled", "numpy"}
        For the native solver: the compiled iteration first (``"auto"``,
        ``"compiled"``), or the globalised numpy solver alone (``"numpy"``); the
        same minimiser either way (:func:`solve_group_lasso`).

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
    if engine not in ("auto", "compiled", "numpy"):
        raise SparseLQGError(f"engine must be 'auto', 'compiled' or 'numpy', got {engine!r}")
    Sigma, C, V = validate_model(Sigma_prior_i, C_i, V_i)
    sizes = check_dims("groups_i", groups_i, C.shape[0], "the number of rows of C_i")
    lam = _validate_lam(lam_i, len(sizes))
    with np.errstate(over="ignore", invalid="ignore"):     # an overflow is refused below
        M, S = innovation(Sigma, C, V)
    if not (np.isfinite(M).all() and np.isfinite(S).all()):
        raise _overflow("M = C Sigma C^T + V overflows")
    if not lam.any():
        return kalman_gain(M, S)
    M, S, lam = in_solver_units(M, S, lam)          # the same minimiser
    if solver == "native":
        K = solve_group_lasso(M, S, sizes, lam, warm=warm_start,
                              engine="numpy" if engine == "numpy" else "compiled").K
        K_star = kalman_gain(M, S)
    else:
        K_star = kalman_gain(M, S)
        K = _clarabel_gain(M, S, K_star, sizes, lam)
    with np.errstate(over="ignore", invalid="ignore"):     # overflow: the answer is refused
        _certify_objective(K, M, S, K_star, sizes, lam, solver)
    return K


def kkt_residual(K, Sigma_prior_i, C_i, V_i, groups_i, lam_i) -> float:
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


def solve_step(Sigma_prior, C, V, lam, groups, solve_lasso: bool = True) -> StepResult:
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
