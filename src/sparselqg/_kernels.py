r"""Compiled (numba) inner loops of the native group lasso and of the design.

At the paper's sizes (p = 12, three sensors) one group lasso is a few hundred
flops per Newton iteration, so a numpy implementation is all call overhead: a
formation design took ~0.3 s against Clarabel's ~2 s. Here one call does, for
every agent of a batch at one step, the innovation covariance, K*, the closed
forms (K = 0, unpenalised) and the exact native solve, warm-started from the
agent's most similar recent problem. What these kernels cannot settle (a
support that the active-set Newton iteration below does not find, an
unpenalised group next to penalised ones) they report, and the caller hands it
to the globalised solver in :mod:`sparselqg.lasso`: this module changes the
cost of a result, never the result, since every answer it returns has passed
the KKT test of that solver.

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
a machine pays a few seconds of compilation, later processes load it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Status of a row after :func:`lasso_batch`.
SOLVED = 0          # lasso_norms holds the exact minimiser's group norms
PENDING = 1         # the caller must solve it (globalised solver or Clarabel)
NOT_PD = 2          # M = CΣCᵀ + V is not positive definite

#: Relative round-off allowed in the test for K = 0 (far below the solver's tolerance).
ZERO_SLACK = 1e-14

_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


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
        try:
            Ainv = np.linalg.inv(A)
        except Exception:  # noqa: BLE001 - numba raises a generic error on singular A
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
        try:
            step = np.linalg.solve(Z, rhs)
        except Exception:  # noqa: BLE001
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
        grad = 2.0 * ((K @ M - S) @ M)
        residual = 0.0
        entering = False
        unit = np.zeros(P)
        for r in range(groups.size):
            unit[groups[r]] = lam[groups[r]] / norms[r]
        U = grad.copy()
        for b in range(p):
            U[:, b] += K[:, b] * unit[col_group[b]]
        active_sq = _group_sq_norms(U, col_group, P)
        grad_sq = _group_sq_norms(grad, col_group, P)
        for r in range(P):
            if mask[r]:
                residual = max(residual, np.sqrt(active_sq[r]))
            else:
                violation = np.sqrt(grad_sq[r]) - lam[r]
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
        for r in range(groups.size):
            eta[groups[r]] = norms[r]
        return True, K, eta, iterations, max(residual, 0.0) / scale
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
def prior_batch(Sigma, C, V, S_out, M_out, K_star_out):
    """S = ΣCᵀ, M = CS + V (symmetrised) and K* = SM⁻¹ (eq. alternating_kalman) for
    each agent of a batch. Returns per agent whether M is positive definite."""
    definite = np.ones(Sigma.shape[0], np.bool_)
    for j in range(Sigma.shape[0]):
        S = Sigma[j] @ C[j].T
        M = C[j] @ S + V[j]
        M = 0.5 * (M + M.T)
        S_out[j] = S
        M_out[j] = M
        try:
            np.linalg.cholesky(M)
        except Exception:  # noqa: BLE001 - numba raises a generic error
            definite[j] = False
            continue
        K_star_out[j] = np.linalg.solve(M, S.T).T
    return definite


@njit(**_OPTIONS)
def lasso_batch(Sigma, C, V, lam, sizes, solve, tol, max_iter, history_features,
                history_eta, filled, S_out, M_out, K_star_out, star_norms, lasso_norms,
                status):
    """One step of the group-lasso design for a batch of agents sharing ``sizes``.

    Fills S, M, K*, the group norms of K* and of the lasso minimiser, and each
    row's status (SOLVED, PENDING, NOT_PD). With ``solve`` False (Clarabel does
    the solves) only the closed forms are settled and the rest is PENDING.
    """
    k, P = lam.shape
    col_group = _column_groups(sizes)
    definite = prior_batch(Sigma, C, V, S_out, M_out, K_star_out)
    for j in range(k):
        if not definite[j]:
            status[j] = NOT_PD
            continue
        M, S = M_out[j], S_out[j]
        star_norms[j] = np.sqrt(_group_sq_norms(K_star_out[j], col_group, P))
        status[j] = SOLVED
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
def predict_stacked(Sigma, A, B, Gamma, W, control_starts):
    """Eq. prior_cov_update for a small stacked covariance, by the block formulas of
    :func:`sparselqg.estimation.predict_structured` (NOTES 1: the noise term is
    :math:`(1_N 1_N^\\top) \\otimes W`)."""
    N = control_starts.size - 1
    n = A.shape[0]
    F = A - B @ Gamma
    G = np.empty((n, N * n))                              # [G^1 … G^N], G^j = B E^j Γ
    for j in range(N):
        cu = slice(control_starts[j], control_starts[j + 1])
        G[:, j * n:(j + 1) * n] = np.ascontiguousarray(B[:, cu]) @ np.ascontiguousarray(
            Gamma[cu])
    H = G @ Sigma                                         # covariance of the common term
    out = np.empty_like(Sigma)
    Ft = np.ascontiguousarray(F.T)
    Gt = np.ascontiguousarray(G.T)
    for i in range(N):
        rows = slice(i * n, (i + 1) * n)
        X = F @ Sigma[rows] + H                           # block row i of (𝒜 + ℬ)Σ
        common = X @ Gt + W                               # X_i· Gᵀ + W
        XF = X.reshape(N * n, n) @ Ft                     # row a of X_ik Fᵀ at a N + k
        for a in range(n):
            for k in range(N):
                out[i * n + a, k * n:(k + 1) * n] = XF[a * N + k] + common[a]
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
    size = out.shape[0]
    for a in range(size):
        for b in range(a + 1, size):
            out[b, a] = out[a, b]
    return out
