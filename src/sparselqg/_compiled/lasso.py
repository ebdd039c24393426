r"""Compiled twins of one agent's step: K*, the closed forms, the KKT check, the
exact group lasso, the decision guard, and all of them for a batch of agents.

At the paper's sizes (p = 12, three sensors) one group lasso is a few hundred
flops per Newton iteration, so a numpy implementation is all call overhead.
:func:`lasso_batch` does, for every agent of a batch at one step, the
innovation covariance, K*, the closed forms (K = 0, unpenalised) and the exact
native solve, warm-started from the agent's most similar recent problem. What
it cannot settle (a support that the active-set Newton iteration below does not
find, an unpenalised group next to penalised ones) it hands back (``PENDING``)
to the globalised solver of :mod:`sparselqg.lasso`.

Python twins: :func:`prior_batch` of :func:`sparselqg.gains.prior_solve`,
:func:`zero_is_optimal` of :func:`sparselqg.gains.zero_is_optimal`,
:func:`uncertain_decision` of :func:`sparselqg.gains.uncertain_decision`,
:func:`kkt_terms` and :func:`check_residual` of the same names in
:mod:`sparselqg.lasso.checks` (whose tolerances this module uses),
:func:`group_lasso` of :func:`sparselqg.lasso.solve_globalised` (another
algorithm for the same unique minimiser), :func:`lasso_batch` of
:func:`sparselqg.lasso.solve_step`.

The native solver (see :mod:`sparselqg.lasso` for the mathematics) is
Newton's method on the secular equations
:math:`1/\|K[\rho](\theta)\|_F = 2\theta_\rho/\lambda_\rho` of the ridge weights
:math:`\theta` of the groups in a support, :math:`K(\theta) = G(H + D)^{-1}`
with :math:`H = M^2`, :math:`G = SM`. It forms :math:`H = MM`, which squares
M's condition number where the globalised solver's QR factorisation does not:
that is safe because an answer is returned only when the KKT residual
recomputed from K by its definition, 2(KM − S)M, passes the package's check
(``CHECK_TOL``), and what does not is handed back. A step that would make some
θ_ρ ≤ 0 means that group has no root, i.e. leaves the support (exactly so for
one group with :math:`H = hI`); at convergence the zero groups whose
optimality condition :math:`\|2(KH - G)[\rho]\|_F \le \lambda_\rho` fails enter
the support and the iteration goes on.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..gains import EPS, FORWARD_ERROR_FACTOR, UNIT_RANGE, ZERO_SLACK
from ..lasso.checks import CHECK_TOL, ROUNDOFF_SHARE
from . import NOT_PD, PENDING, SOLVED
from . import OPTIONS as _OPTIONS
from .linalg import (
    column_groups,
    frobenius,
    group_sq_norms,
    max_abs,
    solve,
    spd_inverse,
    spd_inverse_into,
)


@njit(**_OPTIONS)
def zero_is_optimal(G, col_group, lam):
    """Whether K = 0 minimises: ‖2G[ρ]‖_F ≤ λ_ρ for every group, up to the round-off
    of computing G (a λ at the threshold itself must give K = 0)."""
    scale = 1.0                                          # the test in units of scale
    zero_sq = group_sq_norms(G, col_group, lam.size)
    if not np.all(np.isfinite(zero_sq)):                # G overflows: the solver says so;
        if not np.all(np.isfinite(G)):                   # only its squares: with a scale
            return False
        scale = max_abs(G)
        zero_sq = group_sq_norms(G / scale, col_group, lam.size)
    slack = ZERO_SLACK * 2.0 * np.sqrt(zero_sq.sum())
    for r in range(lam.size):
        if not 2.0 * np.sqrt(zero_sq[r]) <= lam[r] / scale + slack:
            return False
    return True


@njit(**_OPTIONS)
def kkt_terms(K, M, S, col_group, lam):
    """The optimality conditions of the group lasso at K, from their definition.

    With grad = 2(KM − S)M the gradient of ‖KM − S‖², returns per group
    ‖K[ρ]‖, ‖grad[ρ] + λ_ρ K[ρ]/‖K[ρ]‖‖ (zero at the minimiser where K[ρ] ≠ 0)
    and ‖grad[ρ]‖ (at most λ_ρ at the minimiser where K[ρ] = 0).
    """
    P = lam.size
    misfit = K @ M
    misfit -= S
    grad = misfit @ M
    grad *= 2.0                                          # 2((KM − S)M), without temporaries
    norms = np.sqrt(group_sq_norms(K, col_group, P))
    unit = np.zeros(P)
    for r in range(P):
        if norms[r] > 0.0:
            unit[r] = lam[r] / norms[r]
    active_sq = np.zeros(P)
    for a in range(K.shape[0]):
        for b in range(K.shape[1]):
            u = grad[a, b] + K[a, b] * unit[col_group[b]]
            active_sq[col_group[b]] += u * u
    return norms, np.sqrt(active_sq), np.sqrt(group_sq_norms(grad, col_group, P))


@njit(**_OPTIONS)
def check_residual(K, M, S, col_group, lam, floor_share):
    """The check every returned gain passes (the twin of
    :func:`sparselqg.lasso.checks.check_residual`): the largest violation of the
    optimality conditions (:func:`kkt_terms`) relative to the problem's scale.

    Group ρ's violation is divided by max(λ_ρ, floor_share·ρ_M), with
    ``floor_share`` = ROUNDOFF_SHARE for the native solver and
    ρ_M = (‖K‖_F‖M‖_F + ‖S‖_F)‖M‖_F the size of the terms whose cancellation
    gives the gradient 2(KM − S)M. λ_ρ is the size of the gradient at the
    minimiser on an active group and of the bound on a zero one, so a residual
    of τ means that K meets the conditions of the problem with its λ_ρ moved by
    about a fraction τ, whatever the scale of Σ, V or λ and however
    ill-conditioned M; the floor is
    where the round-off of computing the gradient (a few ε ρ_M) takes over.
    """
    norms, active, grad = kkt_terms(K, M, S, col_group, lam)
    return scaled_violation(K, M, S, lam, floor_share, norms, active, grad)


@njit(**_OPTIONS)
def scaled_violation(K, M, S, lam, floor_share, norms, active, grad):
    """:func:`check_residual` from the terms of :func:`kkt_terms`."""
    size_M = frobenius(M)
    floor = floor_share * (frobenius(K) * size_M + frobenius(S)) * size_M
    worst = 0.0
    for r in range(lam.size):
        violation = active[r] if norms[r] > 0.0 else grad[r] - lam[r]
        if not violation <= 0.0:                         # positive, or NaN
            unit = max(lam[r], floor)
            ratio = violation / unit if unit > 0.0 else np.inf
            if ratio != ratio:                           # NaN (an overflowed gain): fails
                return np.inf
            worst = max(worst, ratio)
    return worst


@njit(**_OPTIONS)
def _support_newton(H, G, cols, local_group, groups, lam, theta, target, budget):
    """Secular Newton iteration on one support.

    Returns (status, K_S, norms, iterations) with status 0 converged, 1 some
    group's weight left (0, ∞) (``theta`` then holds the last good weights and
    the leaving groups NaN), 2 failure (iteration budget, singular system)."""
    k, q = cols.size, groups.size
    A = np.empty((k, k))
    Gs = np.empty((G.shape[0], k))
    for a in range(G.shape[0]):
        for b in range(k):
            Gs[a, b] = G[a, cols[b]]
    Z = np.empty((q, q))
    rhs = np.empty(q)
    Ainv, factor, factor_inverse = np.empty((k, k)), np.empty((k, k)), np.empty((k, k))
    KS, KtK = np.empty((G.shape[0], k)), np.empty((k, k))
    iterations = 0
    while True:
        for a in range(k):
            for b in range(k):
                A[a, b] = H[cols[a], cols[b]]
            A[a, a] += theta[groups[local_group[a]]]
        if not spd_inverse_into(A, Ainv, factor, factor_inverse, True):
            return 2, Gs, np.zeros(q), iterations
        np.dot(Gs, Ainv, KS)
        sq = group_sq_norms(KS, local_group, q)
        residual = 0.0
        for r in range(q):
            g = groups[r]
            residual = max(residual, abs(2.0 * theta[g] * np.sqrt(sq[r]) - lam[g]))
        if residual <= target:
            return 0, KS, np.sqrt(sq), iterations
        if iterations >= budget:
            return 2, KS, np.sqrt(sq), iterations
        iterations += 1
        # Z_ρσ = Σ_{a∈ρ, b∈σ} (K_SᵀK_S)_ab (A⁻¹)_ab, the coupling of the groups' norms
        np.dot(KS.T, KS, KtK)
        Z[:] = 0.0
        for a in range(k):
            for b in range(k):
                Z[local_group[a], local_group[b]] += KtK[a, b] * Ainv[a, b]
        for r in range(q):
            g = groups[r]
            cube = sq[r] * np.sqrt(sq[r])
            rhs[r] = sq[r] - 2.0 * theta[g] * cube / lam[g]       # ‖K‖³ ψ_ρ
            Z[r, r] -= 2.0 * cube / lam[g]
        ok, step = solve(Z, rhs)
        if not ok:
            return 2, KS, np.sqrt(sq), iterations
        leaving = False
        for r in range(q):
            new = theta[groups[r]] - step[r]
            if not (new > 0.0 and np.isfinite(new)) or sq[r] <= 0.0:
                leaving = True
        if leaving:
            for r in range(q):
                new = theta[groups[r]] - step[r]
                if not (new > 0.0 and np.isfinite(new)) or sq[r] <= 0.0:
                    theta[groups[r]] = np.nan
            return 1, KS, np.sqrt(sq), iterations
        for r in range(q):
            theta[groups[r]] -= step[r]


@njit(**_OPTIONS)
def _support_columns(groups, col_group, sizes):
    """The columns of the groups in a support, in the groups' order, and the
    position of each one's group in the support."""
    count = 0
    for r in range(groups.size):
        count += sizes[groups[r]]
    cols = np.empty(count, np.int64)
    local = np.empty(count, np.int64)
    c = 0
    for r in range(groups.size):
        for b in range(col_group.size):
            if col_group[b] == groups[r]:
                cols[c], local[c] = b, r
                c += 1
    return cols, local


@njit(**_OPTIONS)
def group_lasso(M, S, sizes, lam, warm, tol, max_iter):
    """The exact minimiser of ‖KM − S‖² + Σ λ_ρ‖K[ρ]‖ by active-set secular Newton.

    ``warm`` (P,): group norms of a nearby problem's minimiser (zeros: none).
    Returns (ok, K, eta, iterations, residual), the residual relative to
    max(1, ‖2SM‖_F); ok is False where the caller must use the globalised solver.
    """
    G = S @ M
    if zero_is_optimal(G, column_groups(sizes), lam):
        return True, np.zeros(S.shape), np.zeros(sizes.size), 0, 0.0
    return _active_set(M, S, G, sizes, lam, warm, tol, max_iter)


@njit(**_OPTIONS)
def _active_set(M, S, G, sizes, lam, warm, tol, max_iter):
    """:func:`group_lasso` where K = 0 is not the minimiser, with G = SM (computed
    once per problem: :func:`lasso_batch` has it from its own zero test)."""
    n, p = S.shape
    P = sizes.size
    col_group = column_groups(sizes)
    H = M @ M
    scale = max(1.0, 2.0 * frobenius(G))
    target = tol * scale
    zero_sq = group_sq_norms(G, col_group, P)
    K = np.zeros((n, p))
    eta = np.zeros(P)
    if not np.all(lam > 0):                             # unpenalised groups: not here
        return False, K, eta, 0, np.inf
    theta = np.zeros(P)
    mask = np.zeros(P, np.bool_)
    has_warm = False
    for r in range(P):
        has_warm = has_warm or (warm[r] > 0 and np.isfinite(warm[r]))
    h_group = group_sq_norms(M, col_group, P)           # trace of H[ρ, ρ]
    h = h_group.sum() / p
    for r in range(P):
        if has_warm:
            mask[r] = warm[r] > 0 and np.isfinite(warm[r])
            guess = warm[r]
        else:  # the single-group solution with H ≈ hI, for the groups failing K = 0
            mask[r] = zero_sq[r] > 0.25 * lam[r] * lam[r]
            guess = np.sqrt(zero_sq[r]) / h - 0.5 * lam[r] / h
        if mask[r]:
            theta[r] = 0.5 * lam[r] / guess
    iterations = 0
    for _ in range(2 * P + 4):                           # support changes
        groups = np.flatnonzero(mask)
        cols, local = _support_columns(groups, col_group, sizes)
        if groups.size:
            status, KS, norms, used = _support_newton(H, G, cols, local, groups, lam, theta,
                                                      target, max_iter - iterations)
            iterations += used
        else:                                            # every group left: K = 0
            status, KS, norms = 0, np.zeros((n, 0)), np.zeros(0)
        if status == 2:
            return False, K, eta, iterations, np.inf
        if status == 1:
            for r in range(P):
                if np.isnan(theta[r]):
                    mask[r] = False
                    theta[r] = 0.0
            iterations += 1
            continue
        K[:] = 0.0
        for a in range(n):
            for b in range(cols.size):
                K[a, cols[b]] = KS[a, b]
        block_norms, active_norms, grad_norms = kkt_terms(K, M, S, col_group, lam)
        residual = 0.0
        entering = False
        for r in range(P):
            if mask[r]:
                residual = max(residual, active_norms[r])
            else:
                violation = grad_norms[r] - lam[r]
                if violation > target:  # enters, from the single-group guess
                    entering = True
                    mask[r] = True
                    theta[r] = 0.5 * lam[r] / (violation / (2.0 * h_group[r]))
                residual = max(residual, violation)
        if entering:
            iterations += 1
            continue
        if residual > target:                            # round-off: not for us
            return False, K, eta, iterations, residual / scale
        checked = scaled_violation(K, M, S, lam, ROUNDOFF_SHARE, block_norms, active_norms,
                                    grad_norms)
        if not checked <= CHECK_TOL:                     # stopped short where λ is small
            return False, K, eta, iterations, checked
        for r in range(groups.size):
            eta[groups[r]] = norms[r]
        return True, K, eta, iterations, checked
    return False, K, eta, iterations, np.inf


@njit(**_OPTIONS)
def _scaled_into(out, start, X):
    """out[start:start + X.size] = X / max(‖X‖_F, 1e-300), X in C order; the end."""
    norm = max(frobenius(X), 1e-300)
    for a in range(X.shape[0]):
        for b in range(X.shape[1]):
            out[start] = X[a, b] / norm
            start += 1
    return start


@njit(**_OPTIONS)
def _features(M, S, lam):
    """M, S and λ each scaled to unit norm, concatenated: what makes problems alike."""
    out = np.empty(M.size + S.size + lam.size)
    start = _scaled_into(out, _scaled_into(out, 0, M), S)
    norm = 0.0
    for r in range(lam.size):
        norm += lam[r] * lam[r]
    norm = max(np.sqrt(norm), 1e-300)
    for r in range(lam.size):
        out[start + r] = lam[r] / norm
    return out


@njit(**_OPTIONS)
def _nearest(features, history_features, history_eta, filled, j):
    """Group norms of agent j's stored problem nearest to ``features`` (zeros if none).

    The squared distances of four slots are summed side by side: each slot's sum
    keeps its order (its bits, so the choice), but four chains of dependent
    additions overlap instead of running one after another (most of the time of
    a slot's terms: 291 in the formation game). Where fewer than four slots are left the last one is
    summed again, and a repeat cannot win (``<``): the first nearest slot wins."""
    slots = min(filled[j], history_features.shape[0])
    best, best_d = -1, np.inf
    for first in range(0, slots, 4):
        s0, s1 = first, min(first + 1, slots - 1)
        s2, s3 = min(first + 2, slots - 1), min(first + 3, slots - 1)
        d0 = d1 = d2 = d3 = 0.0
        for c in range(features.size):
            x = features[c]
            e0, e1 = history_features[s0, j, c] - x, history_features[s1, j, c] - x
            e2, e3 = history_features[s2, j, c] - x, history_features[s3, j, c] - x
            d0 += e0 * e0
            d1 += e1 * e1
            d2 += e2 * e2
            d3 += e3 * e3
        for slot, d in ((s0, d0), (s1, d1), (s2, d2), (s3, d3)):
            if d < best_d:
                best, best_d = slot, d
    if best < 0:
        return np.zeros(history_eta.shape[2])
    return history_eta[best, j].copy()


@njit(**_OPTIONS)
def _store(history_features, history_eta, filled, j, features, eta):
    slot = filled[j] % history_features.shape[0]
    history_features[slot, j] = features
    history_eta[slot, j] = eta
    filled[j] += 1


@njit(**_OPTIONS)
def record(history_features, history_eta, filled, j, M, S, lam, eta):
    """Store agent j's problem (M, S, λ) and its minimiser's group norms in its ring."""
    _store(history_features, history_eta, filled, j, _features(M, S, lam), eta)


@njit(**_OPTIONS)
def prior_batch(Sigma, C, V, S_out, M_out, K_star_out, condition_out):
    """S = ΣCᵀ, M = CS + V (symmetrised) and K* = SM⁻¹ (eq. alternating_kalman) for
    each agent of a batch, and ‖M‖_F‖M⁻¹‖_F, a bound on M's condition number.
    Returns per agent whether M is positive definite."""
    definite = np.ones(Sigma.shape[0], np.bool_)
    p = C.shape[1]
    product = np.empty((p, p))
    for j in range(Sigma.shape[0]):
        S, M = S_out[j], M_out[j]
        if _identity_products(C[j], Sigma[j], S):       # C = I: S and CS are Σ + 0
            CS = S
        else:                                             # the products of numpy's twin
            np.dot(Sigma[j], C[j].T, S)
            np.dot(C[j], S, product)
            CS = product
        for a in range(p):                                # sparselqg.numerics.symmetric_part
            for b in range(p):
                M[a, b] = 0.5 * (CS[a, b] + V[j, a, b]) + 0.5 * (CS[b, a] + V[j, b, a])
        definite[j], Minv = spd_inverse(M)
        if definite[j]:
            np.dot(S, Minv, K_star_out[j])
            condition_out[j] = _condition_bound(M, Minv)
    return definite


@njit(**_OPTIONS)
def _identity_products(C, Sigma, S):
    """Where C = I exactly and Σ is finite, S = Σ + 0 (in place) and True: BLAS's
    ΣCᵀ and C(ΣCᵀ) bit for bit without the products (the observation models of
    both formation games), each entry one term x·1 among exact zeros, which a sum
    from +0 leaves as x + 0 (a −0 becomes +0). Elsewhere False, S untouched: an
    inf in Σ makes NaNs of inf·0 in the products."""
    p, n = C.shape
    if p != n:
        return False
    for a in range(p):
        for b in range(n):
            if C[a, b] != (1.0 if a == b else 0.0) or not np.isfinite(Sigma[a, b]):
                return False
    for a in range(p):
        for b in range(n):
            S[a, b] = Sigma[a, b] + 0.0
    return True


@njit(**_OPTIONS)
def _condition_bound(M, Minv):
    """‖M‖_F‖M⁻¹‖_F on M / s and s M⁻¹ (s = max|M|): the same product, but the
    squares of a large M's entries cannot overflow (M = 1e160 I is perfectly
    conditioned); each sum of squares in C order, ``np.sum``'s."""
    scale = max_abs(M)
    size, inverse_size = 0.0, 0.0
    for a in range(M.shape[0]):
        for b in range(M.shape[1]):
            x, y = M[a, b] / scale, Minv[a, b] * scale
            size += x * x
            inverse_size += y * y
    return np.sqrt(size) * np.sqrt(inverse_size)


@njit(**_OPTIONS)
def uncertain_decision(lasso_norms, star_norms, r_th, condition):
    """The first sensor whose decision of eq. reset_rule, ‖K[ρ]‖ ≥ r_th ‖K*[ρ]‖,
    lies within the round-off of the gains, or −1 where none does.

    K* = SM⁻¹ and the lasso gain carry a forward error of about ε κ(M) ‖K*‖_F;
    ``FORWARD_ERROR_FACTOR`` times that is the margin a decision needs. A block
    that is K*[ρ] itself (λ = 0 or the closed form K = K*; also 0 = 0) needs
    none: ‖K*[ρ]‖ ≥ r_th ‖K*[ρ]‖ holds whatever the round-off in K*.
    """
    error = FORWARD_ERROR_FACTOR * EPS * condition * np.sqrt(np.sum(star_norms**2))
    for r in range(lasso_norms.size):
        if lasso_norms[r] == star_norms[r]:
            continue
        if not abs(lasso_norms[r] - r_th * star_norms[r]) > error * (1.0 + r_th):
            return r
    return -1


@njit(**_OPTIONS)
def in_solver_units(M, S, lam):
    """The twin of :func:`sparselqg.gains.in_solver_units`: (M/μ, S/μ, λ/μ²) with μ
    a power of two where max|M| lies outside ``UNIT_RANGE``, else the inputs."""
    size = max_abs(M)
    if not np.isfinite(size) or size == 0.0 or (UNIT_RANGE[0] <= size <= UNIT_RANGE[1]):
        return M, S, lam
    mu = 2.0 ** np.round(np.log2(size))
    return M / mu, S / mu, lam / mu / mu      # mu * mu alone may overflow


@njit(**_OPTIONS)
def lasso_batch(Sigma, C, V, lam, sizes, solve_lasso, tol, max_iter, history, step, given):
    """One step of the group-lasso design for a batch of agents sharing ``sizes``.

    Fills ``step`` (a :class:`~sparselqg._compiled.StepBuffers`): S, M, K*, the
    group norms of K* and of the lasso minimiser, M's condition bound
    (:func:`prior_batch`) and each row's status (SOLVED, PENDING, NOT_PD). With
    ``solve_lasso`` False (Clarabel does the solves) only the closed forms are
    settled and the rest is PENDING. Rows with ``given`` True already hold their
    minimiser's norms in ``step.lasso_norms``. ``history`` is the batch's
    :class:`~sparselqg._compiled.WarmHistory`.
    """
    k, P = lam.shape
    col_group = column_groups(sizes)
    definite = prior_batch(Sigma, C, V, step.S, step.M, step.K_star, step.condition)
    for j in range(k):
        if not definite[j]:
            step.status[j] = NOT_PD
            continue
        M, S, lam_j = in_solver_units(step.M[j], step.S[j], lam[j])    # the same minimiser
        step.star_norms[j] = np.sqrt(group_sq_norms(step.K_star[j], col_group, P))
        step.status[j] = SOLVED
        if given[j]:
            continue
        G = S @ M
        if zero_is_optimal(G, col_group, lam_j):
            step.lasso_norms[j] = 0.0
        elif not np.any(lam[j]):                          # no penalty: K*
            step.lasso_norms[j] = step.star_norms[j]
        elif not solve_lasso:
            step.status[j] = PENDING
        else:
            features = _features(M, S, lam_j)
            warm = _nearest(features, history.features, history.eta, history.filled, j)
            ok, _, eta, _, _ = _active_set(M, S, G, sizes, lam_j, warm, tol, max_iter)
            if ok:
                step.lasso_norms[j] = eta
                _store(history.features, history.eta, history.filled, j, features, eta)
            else:
                step.status[j] = PENDING
