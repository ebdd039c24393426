r"""Compiled (numba) inner loops of the native group lasso and of the design.

At the paper's sizes (p = 12, three sensors) one group lasso is a few hundred
flops per Newton iteration, so a numpy implementation is all call overhead: a
formation design took ~0.3 s against Clarabel's ~2 s. Here
:func:`lasso_batch` does, for every agent of a batch at one step, the
innovation covariance, K*, the closed forms (K = 0, unpenalised) and the exact
native solve, warm-started from the agent's most similar recent problem;
:func:`lasso_design` runs the whole design loop with it for a small stacked
covariance (:func:`predict_stacked`, :func:`joseph_update`). What these kernels
cannot settle (a support that the active-set Newton iteration below does not
find, an unpenalised group next to penalised ones) they report, and the caller
hands it to the globalised solver in :mod:`sparselqg.lasso`: this module
changes the cost of a result, never the result, since every answer it returns
has passed the KKT test of that solver.

The native solver (see the docstring of :mod:`sparselqg.lasso` for the
mathematics) is Newton's method on the secular equations
:math:`1/\|K[\rho](\theta)\|_F = 2\theta_\rho/\lambda_\rho` of the ridge weights
:math:`\theta` of the groups in a support, :math:`K(\theta) = G(H + D)^{-1}`
with :math:`H = M^2`, :math:`G = SM`. A step that would make some θ_ρ ≤ 0 means
that group has no root, i.e. leaves the support (exactly so for one group with
:math:`H = hI`); at convergence the zero groups whose optimality condition
:math:`\|2(KH - G)[\rho]\|_F \le \lambda_\rho` fails enter the support and the
iteration goes on. An answer is returned only when the KKT residual recomputed
from K by its definition is below the tolerance.

Compiled on first use and cached on disk (``cache=True``): the first design on
a machine pays the compilation (about 50 s on a 2-core machine), later
processes load it in well under a second.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Status of a row after :func:`lasso_batch`.
SOLVED = 0          # lasso_norms holds the exact minimiser's group norms
PENDING = 1         # the caller must solve it (globalised solver or Clarabel)
NOT_PD = 2          # M = CΣCᵀ + V is not positive definite
UNCERTAIN = 3       # a reset decision within round-off (:func:`uncertain_decision`)

#: Relative round-off allowed in the test for K = 0 (far below the solver's tolerance).
ZERO_SLACK = 1e-14
#: Machine epsilon of float64.
EPS = 2.220446049250313e-16
#: A reset decision needs a margin of this many ε κ(M) ‖K*‖_F (the first-order
#: bound on the forward error of the gains, κ by ‖M‖_F‖M⁻¹‖_F): at κ = 1e12 that
#: is 2e-3 of ‖K*‖_F, at 1e15 twice ‖K*‖_F. On random steps with κ from 1e9 to
#: 1e17 every decision that round-off flipped had a margin below 1/80 of the bound.
FORWARD_ERROR_FACTOR = 10.0
#: The largest :func:`kkt_residual` of an answer the native solver returns.
CHECK_TOL = 1e-9
#: Below this share of the gradient's round-off scale ρ_M (:func:`kkt_residual`)
#: a group's λ no longer sets the scale of its residual: with CHECK_TOL it allows
#: a violation of 30 ε ρ_M, some ten times the round-off of the gradient.
ROUNDOFF_SHARE = 30.0 * EPS / CHECK_TOL

_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


#: Above this size the helpers below hand over to LAPACK; at or below it numba's
#: LAPACK wrappers (copies, workspace queries) cost more than the arithmetic.
SMALL = 32


@njit(**_OPTIONS)
def _lower_inverse(L):
    """L⁻¹ of a lower triangular L, by forward substitution."""
    p = L.shape[0]
    out = np.zeros((p, p))
    for j in range(p):
        out[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, p):
            acc = 0.0
            for k in range(j, i):
                acc += L[i, k] * out[k, j]
            out[i, j] = -acc / L[i, i]
    return out


@njit(**_OPTIONS)
def _spd_inverse(A):
    """(ok, A⁻¹) for a symmetric positive definite A, through its Cholesky factor;
    ok is False when A is not numerically positive definite."""
    try:
        L = np.linalg.cholesky(A)
    except Exception:  # noqa: BLE001 - numba raises a generic error
        return False, A
    if A.shape[0] > SMALL:
        return True, np.ascontiguousarray(np.linalg.inv(A))
    Linv = _lower_inverse(L)
    return True, Linv.T @ Linv


@njit(**_OPTIONS)
def _solve(Z, rhs):
    """(ok, Z⁻¹ rhs) by Gaussian elimination with partial pivoting (Z small)."""
    q = Z.shape[0]
    A = Z.copy()
    x = rhs.copy()
    for c in range(q):
        pivot = c
        for r in range(c + 1, q):
            if abs(A[r, c]) > abs(A[pivot, c]):
                pivot = r
        if not abs(A[pivot, c]) > 0.0:
            return False, x
        if pivot != c:
            for b in range(q):
                A[c, b], A[pivot, b] = A[pivot, b], A[c, b]
            x[c], x[pivot] = x[pivot], x[c]
        for r in range(c + 1, q):
            f = A[r, c] / A[c, c]
            for b in range(c, q):
                A[r, b] -= f * A[c, b]
            x[r] -= f * x[c]
    for c in range(q - 1, -1, -1):
        acc = x[c]
        for b in range(c + 1, q):
            acc -= A[c, b] * x[b]
        x[c] = acc / A[c, c]
    return True, x


@njit(**_OPTIONS)
def _group_sq_norms(X, col_group, n_groups):
    """‖X[ρ]‖_F² per column block ρ."""
    out = np.zeros(n_groups)
    for a in range(X.shape[0]):
        for b in range(X.shape[1]):
            out[col_group[b]] += X[a, b] * X[a, b]
    return out


@njit(**_OPTIONS)
def _zero_is_optimal(G, col_group, lam):
    """Whether K = 0 minimises: ‖2G[ρ]‖_F ≤ λ_ρ for every group, up to the round-off
    of computing G (a λ at the threshold itself must give K = 0)."""
    zero_sq = _group_sq_norms(G, col_group, lam.size)
    slack = ZERO_SLACK * 2.0 * np.sqrt(zero_sq.sum())
    return np.all(2.0 * np.sqrt(zero_sq) <= lam + slack)


@njit(**_OPTIONS)
def _column_groups(sizes):
    col_group = np.empty(sizes.sum(), np.int64)
    c = 0
    for r in range(sizes.size):
        for _ in range(sizes[r]):
            col_group[c] = r
            c += 1
    return col_group


@njit(**_OPTIONS)
def kkt_terms(K, M, S, col_group, lam):
    """The optimality conditions of the group lasso at K, from their definition.

    With grad = 2(KM − S)M the gradient of ‖KM − S‖², returns per group
    ‖K[ρ]‖, ‖grad[ρ] + λ_ρ K[ρ]/‖K[ρ]‖‖ (zero at the minimiser where K[ρ] ≠ 0)
    and ‖grad[ρ]‖ (at most λ_ρ at the minimiser where K[ρ] = 0).
    """
    P = lam.size
    grad = 2.0 * ((K @ M - S) @ M)
    norms = np.sqrt(_group_sq_norms(K, col_group, P))
    unit = np.zeros(P)
    for r in range(P):
        if norms[r] > 0.0:
            unit[r] = lam[r] / norms[r]
    U = grad.copy()
    for b in range(K.shape[1]):
        U[:, b] += K[:, b] * unit[col_group[b]]
    return (norms, np.sqrt(_group_sq_norms(U, col_group, P)),
            np.sqrt(_group_sq_norms(grad, col_group, P)))


@njit(**_OPTIONS)
def kkt_residual(K, M, S, col_group, lam, floor_share):
    """The check every returned gain passes: the largest violation of the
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
    return _scaled_violation(K, M, S, lam, floor_share, norms, active, grad)


@njit(**_OPTIONS)
def _scaled_violation(K, M, S, lam, floor_share, norms, active, grad):
    """:func:`kkt_residual` from the terms of :func:`kkt_terms`."""
    size_M = np.sqrt(np.sum(M * M))
    floor = floor_share * (np.sqrt(np.sum(K * K)) * size_M + np.sqrt(np.sum(S * S))) * size_M
    worst = 0.0
    for r in range(lam.size):
        violation = active[r] if norms[r] > 0.0 else grad[r] - lam[r]
        if not violation <= 0.0:                         # positive, or NaN
            unit = max(lam[r], floor)
            ratio = violation / unit if unit > 0.0 else np.inf
            if not ratio <= worst:
                worst = ratio
    return worst if worst == worst else np.inf           # NaN (an overflowed gain): fails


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
    iterations = 0
    while True:
        for a in range(k):
            for b in range(k):
                A[a, b] = H[cols[a], cols[b]]
            A[a, a] += theta[groups[local_group[a]]]
        ok, Ainv = _spd_inverse(A)
        if not ok:
            return 2, Gs, np.zeros(q), iterations
        KS = Gs @ Ainv
        sq = _group_sq_norms(KS, local_group, q)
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
        KtK = KS.T @ KS
        Z = np.zeros((q, q))
        for a in range(k):
            for b in range(k):
                Z[local_group[a], local_group[b]] += KtK[a, b] * Ainv[a, b]
        rhs = np.empty(q)
        for r in range(q):
            g = groups[r]
            cube = sq[r] * np.sqrt(sq[r])
            rhs[r] = sq[r] - 2.0 * theta[g] * cube / lam[g]       # ‖K‖³ ψ_ρ
            Z[r, r] -= 2.0 * cube / lam[g]
        ok, step = _solve(Z, rhs)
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
def group_lasso(M, S, sizes, lam, warm, tol, max_iter):
    """The exact minimiser of ‖KM − S‖² + Σ λ_ρ‖K[ρ]‖ by active-set secular Newton.

    ``warm`` (P,): group norms of a nearby problem's minimiser (zeros: none).
    Returns (ok, K, eta, iterations, residual), the residual relative to
    max(1, ‖2SM‖_F); ok is False where the caller must use the globalised solver.
    """
    n, p = S.shape
    P = sizes.size
    col_group = _column_groups(sizes)
    G = S @ M
    H = M @ M
    scale = max(1.0, 2.0 * np.sqrt(np.sum(G * G)))
    target = tol * scale
    zero_sq = _group_sq_norms(G, col_group, P)
    K = np.zeros((n, p))
    eta = np.zeros(P)
    if _zero_is_optimal(G, col_group, lam):
        return True, K, eta, 0, 0.0
    if not np.all(lam > 0):                             # unpenalised groups: not here
        return False, K, eta, 0, np.inf
    theta = np.zeros(P)
    mask = np.zeros(P, np.bool_)
    has_warm = False
    for r in range(P):
        has_warm = has_warm or (warm[r] > 0 and np.isfinite(warm[r]))
    h_group = _group_sq_norms(M, col_group, P)           # trace of H[ρ, ρ]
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
        local = np.empty(0, np.int64)
        cols = np.empty(0, np.int64)
        for r in range(groups.size):
            g = groups[r]
            cols = np.concatenate((cols, np.flatnonzero(col_group == g)))
            local = np.concatenate((local, np.full(sizes[g], r, np.int64)))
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
        for b in range(cols.size):
            K[:, cols[b]] = KS[:, b]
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
        checked = _scaled_violation(K, M, S, lam, ROUNDOFF_SHARE, block_norms, active_norms,
                                    grad_norms)
        if not checked <= CHECK_TOL:                     # stopped short where λ is small
            return False, K, eta, iterations, checked
        for r in range(groups.size):
            eta[groups[r]] = norms[r]
        return True, K, eta, iterations, checked
    return False, K, eta, iterations, np.inf


@njit(**_OPTIONS)
def _features(M, S, lam):
    """M, S and λ each scaled to unit norm, concatenated: what makes problems alike."""
    out = np.empty(M.size + S.size + lam.size)
    start = 0
    for part in (M.ravel(), S.ravel()):
        norm = max(np.sqrt(np.sum(part * part)), 1e-300)
        out[start:start + part.size] = part / norm
        start += part.size
    norm = max(np.sqrt(np.sum(lam * lam)), 1e-300)
    out[start:] = lam / norm
    return out


@njit(**_OPTIONS)
def _nearest(features, history_features, history_eta, filled, j):
    """Group norms of agent j's stored problem nearest to ``features`` (zeros if none)."""
    best, best_d = -1, np.inf
    for slot in range(min(filled[j], history_features.shape[0])):
        d = np.sum((history_features[slot, j] - features) ** 2)
        if d < best_d:
            best, best_d = slot, d
    if best < 0:
        return np.zeros(history_eta.shape[2])
    return history_eta[best, j].copy()


@njit(**_OPTIONS)
def record(history_features, history_eta, filled, j, M, S, lam, eta):
    """Store agent j's problem (M, S, λ) and its minimiser's group norms in its ring."""
    slot = filled[j] % history_features.shape[0]
    history_features[slot, j] = _features(M, S, lam)
    history_eta[slot, j] = eta
    filled[j] += 1


@njit(**_OPTIONS)
def prior_batch(Sigma, C, V, S_out, M_out, K_star_out, condition_out):
    """S = ΣCᵀ, M = CS + V (symmetrised) and K* = SM⁻¹ (eq. alternating_kalman) for
    each agent of a batch, and ‖M‖_F‖M⁻¹‖_F, a bound on M's condition number.
    Returns per agent whether M is positive definite."""
    definite = np.ones(Sigma.shape[0], np.bool_)
    for j in range(Sigma.shape[0]):
        S = Sigma[j] @ C[j].T
        M = C[j] @ S + V[j]
        M = 0.5 * (M + M.T)
        S_out[j] = S
        M_out[j] = M
        definite[j], Minv = _spd_inverse(M)
        if definite[j]:
            K_star_out[j] = S @ Minv
            # on M / s and s M⁻¹ (s = max|M|): the same product, but the squares of
            # a large M's entries cannot overflow (M = 1e160 I is perfectly conditioned)
            scale = np.max(np.abs(M))
            condition_out[j] = (np.sqrt(np.sum((M / scale) ** 2))
                                * np.sqrt(np.sum((Minv * scale) ** 2)))
    return definite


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
def lasso_batch(Sigma, C, V, lam, sizes, solve, tol, max_iter, history_features,
                history_eta, filled, S_out, M_out, K_star_out, star_norms, lasso_norms,
                status, given, condition):
    """One step of the group-lasso design for a batch of agents sharing ``sizes``.

    Fills S, M, K*, the group norms of K* and of the lasso minimiser, M's
    condition bound (:func:`prior_batch`) and each row's status (SOLVED,
    PENDING, NOT_PD). With ``solve`` False (Clarabel does
    the solves) only the closed forms are settled and the rest is PENDING. Rows
    with ``given`` True already hold their minimiser's norms in ``lasso_norms``.
    """
    k, P = lam.shape
    col_group = _column_groups(sizes)
    definite = prior_batch(Sigma, C, V, S_out, M_out, K_star_out, condition)
    for j in range(k):
        if not definite[j]:
            status[j] = NOT_PD
            continue
        M, S = M_out[j], S_out[j]
        star_norms[j] = np.sqrt(_group_sq_norms(K_star_out[j], col_group, P))
        status[j] = SOLVED
        if given[j]:
            continue
        if _zero_is_optimal(S @ M, col_group, lam[j]):
            lasso_norms[j] = 0.0
        elif np.all(lam[j] == 0.0):                       # no penalty: K*
            lasso_norms[j] = star_norms[j]
        elif not solve:
            status[j] = PENDING
        else:
            warm = _nearest(_features(M, S, lam[j]), history_features, history_eta,
                            filled, j)
            ok, _, eta, _, _ = group_lasso(M, S, sizes, lam[j], warm, tol, max_iter)
            if ok:
                lasso_norms[j] = eta
                record(history_features, history_eta, filled, j, M, S, lam[j], eta)
            else:
                status[j] = PENDING


@njit(**_OPTIONS)
def _mirror_upper(out):
    """Copy the upper triangle onto the lower one: exactly symmetric, in place."""
    size = out.shape[0]
    for a in range(size):
        for b in range(a + 1, size):
            out[b, a] = out[a, b]
    return out


@njit(**_OPTIONS)
def predict_stacked(Sigma, A, B, Gamma, W, control_starts):
    """Eq. prior_cov_update for a small stacked covariance, with the paper's matrices:
    :math:`(\\mathcal A + \\mathcal B)\\Sigma(\\mathcal A + \\mathcal B)^\\top
    + (1_N 1_N^\\top) \\otimes W` (convention 1), :math:`\\mathcal A + \\mathcal B =
    I_N \\otimes F + 1_N \\otimes [G^1 \\dots G^N]`, :math:`F = A - B\\Gamma`,
    :math:`G^j = B E^j \\Gamma`. At these sizes two dense products cost less than the
    many small ones of the block formulas. Exactly symmetric."""
    N = control_starts.size - 1
    n = A.shape[0]
    F = A - B @ Gamma
    AB = np.zeros((N * n, N * n))
    for j in range(N):                                    # the common block row [G^j]
        for a in range(n):
            for b in range(n):
                acc = 0.0
                for u in range(control_starts[j], control_starts[j + 1]):
                    acc += B[a, u] * Gamma[u, b]
                for i in range(N):
                    AB[i * n + a, j * n + b] = acc
    for i in range(N):
        AB[i * n:(i + 1) * n, i * n:(i + 1) * n] += F
    out = (AB @ Sigma) @ np.ascontiguousarray(AB.T)
    for i in range(N):
        for k in range(N):
            out[i * n:(i + 1) * n, k * n:(k + 1) * n] += W
    return _mirror_upper(out)


@njit(**_OPTIONS)
def add_block_terms(out, by_row, by_column):
    """out[i-th block row, k-th block column] += by_row[i] + by_column[k], in place, in
    one pass (the large structured prediction is bound by passes over memory);
    ``out`` may be a band of block rows, ``by_row`` its rows' terms."""
    n = by_row.shape[1]
    for i in range(by_row.shape[0]):
        for a in range(n):
            row = out[i * n + a]
            for k in range(by_column.shape[0]):
                for b in range(n):
                    row[k * n + b] += by_row[i, a, b] + by_column[k, a, b]
    return out


@njit(**_OPTIONS)
def joseph_update(Sigma_prior, K, C, V):
    """Eq. post_cov_update for a small stacked covariance, K, C, V stacked over agents:
    :math:`\\mathcal L \\Sigma^- \\mathcal L^\\top + \\mathrm{blockdiag}(Q)` with
    :math:`\\mathcal L = \\mathrm{blockdiag}(L_i)`, :math:`L_i = I - K_iC_i`,
    :math:`Q_i = K_iV_iK_i^\\top`; exactly symmetric (upper triangle copied down)."""
    N, n = K.shape[0], K.shape[1]
    L = np.empty((N, n, n))
    Q = np.empty((N, n, n))
    for i in range(N):
        L[i] = np.eye(n) - K[i] @ C[i]
        Q[i] = K[i] @ V[i] @ K[i].T
    Y = np.empty_like(Sigma_prior)
    for i in range(N):                                    # 𝓛 Σ⁻, block rows
        rows = slice(i * n, (i + 1) * n)
        Y[rows] = L[i] @ Sigma_prior[rows]
    Yt = np.ascontiguousarray(Y.T)                        # Σ⁻ 𝓛ᵀ, as rows
    out = np.empty_like(Sigma_prior)
    for i in range(N):                                    # 𝓛 (Σ⁻ 𝓛ᵀ)
        rows = slice(i * n, (i + 1) * n)
        out[rows] = L[i] @ Yt[rows]
        out[rows, rows] += Q[i]
    return _mirror_upper(out)


@njit(**_OPTIONS)
def lasso_design(t0, Sigma, given, A, B, Gamma, W, control_starts, C, V, lam, sizes, r_th,
                 tol, max_iter, identity, history_features, history_eta, filled, S_buf, M_buf,
                 K_star_buf, star_norms, lasso_norms, status, K_out, K_star_out, prior_out,
                 post_out, stacked_prior, stacked_post, trace_prior, trace_post, norm_post,
                 used_out, sigma_extremes, condition):
    """Algorithm 1's design loop, compiled, for every agent sharing one layout and a
    small stacked covariance: the steps of :func:`sparselqg.design.run_design` with
    the native lasso chooser, from step ``t0`` whose prior is ``Sigma``.

    Runs to the end and returns T + 1, or stops at the first step t where some
    agent's problem is PENDING, NOT_PD or UNCERTAIN (``status``) and returns t, with
    ``Sigma`` that step's prior and S_buf, M_buf its problems: the caller solves
    them, puts the norms in ``lasso_norms``, sets ``given`` and calls again from t.
    Outputs with a leading dimension of 0 are not stored.
    """
    T = C.shape[0] - 1
    k, n = C.shape[1], A.shape[1]
    col_group = _column_groups(sizes)
    not_given = np.zeros(k, np.bool_)
    own = np.empty((k, n, n))
    K = np.empty(K_star_buf.shape)
    for t in range(t0, T + 1):
        if t > t0:
            Sigma[:] = predict_stacked(Sigma, A[t - 1], B[t - 1], Gamma[t - 1], W[t - 1],
                                       control_starts)
        for j in range(k):
            own[j] = Sigma[j * n:(j + 1) * n, j * n:(j + 1) * n]
        lasso_batch(own, C[t], V[t], lam[t], sizes, True, tol, max_iter, history_features,
                    history_eta, filled, S_buf, M_buf, K_star_buf, star_norms, lasso_norms,
                    status, given if t == t0 else not_given, condition)
        if np.any(status != SOLVED):
            return t
        for j in range(k):
            if uncertain_decision(lasso_norms[j], star_norms[j], r_th, condition[j]) >= 0:
                status[j] = UNCERTAIN
        if np.any(status != SOLVED):
            return t
        for j in range(k):
            trace_prior[j, t] = np.trace(own[j])
            if identity[t, j]:
                ev = np.linalg.eigvalsh(own[j])
                sigma_extremes[t, j, 0], sigma_extremes[t, j, 1] = ev[0], ev[-1]
            for r in range(sizes.size):                   # eq. reset_rule, literally
                used_out[t, j, r] = lasso_norms[j, r] >= r_th * star_norms[j, r]
            for a in range(n):
                for b in range(K.shape[2]):
                    K[j, a, b] = K_star_buf[j, a, b] if used_out[t, j, col_group[b]] else 0.0
        if prior_out.shape[0]:
            prior_out[t] = own
        if stacked_prior.shape[0]:
            stacked_prior[t] = Sigma
        if K_out.shape[0]:
            K_out[t] = K
        if K_star_out.shape[0]:
            K_star_out[t] = K_star_buf
        Sigma[:] = joseph_update(Sigma, K, C[t], V[t])
        if stacked_post.shape[0]:
            stacked_post[t] = Sigma
        for j in range(k):
            block = Sigma[j * n:(j + 1) * n, j * n:(j + 1) * n]
            trace_post[j, t] = np.trace(block)
            norm_post[j, t] = np.sqrt(np.sum(block * block))
            if post_out.shape[0]:
                post_out[t, j] = block
    return T + 1
