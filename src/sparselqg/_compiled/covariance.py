r"""Compiled twins of the stacked covariance propagation of
:mod:`sparselqg.covariance`: :func:`predict_dense` and :func:`update_dense`
(the paper's matrices, eqs. prior_cov_update and post_cov_update) and
:func:`add_block_terms` (the structured prediction's terms on blocks, while they
are in cache).

At the formation game's sizes (nN ≤ 128) two dense products of the paper's
matrices cost less than the many small ones of the block formulas, and a numpy
step is all call overhead.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import OPTIONS as _OPTIONS
from .linalg import mirror_upper


@njit(**_OPTIONS)
def predict_dense(Sigma, A, B, Gamma, W, control_starts):
    """Eq. prior_cov_update with the paper's matrices (twin of
    :func:`sparselqg.covariance.predict_dense`):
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
    for i in range(N):                                    # W in every block (convention 1)
        for a in range(n):
            row = i * n + a
            for k in range(N):
                for b in range(n):
                    out[row, k * n + b] += W[a, b]
    return mirror_upper(out)


@njit(**_OPTIONS)
def add_block_terms(blocks, by_row, by_column):
    """blocks[k] += by_row + by_column[k], in place, without a temporary (twin of
    :func:`sparselqg.covariance.add_block_terms`)."""
    for k in range(blocks.shape[0]):
        for a in range(blocks.shape[1]):
            for b in range(blocks.shape[2]):
                blocks[k, a, b] += by_row[a, b] + by_column[k, a, b]
    return blocks


@njit(**_OPTIONS)
def identity_times(X, out):
    """Where X is finite, out = X + 0 and True: BLAS's I @ X bit for bit without the
    product (each entry one term x·1 among exact zeros, which a sum from +0 leaves
    as x + 0: a −0 becomes +0); elsewhere False, out untouched (inf·0 makes NaNs
    in the product)."""
    for a in range(X.shape[0]):
        for b in range(X.shape[1]):
            if not np.isfinite(X[a, b]):
                return False
    for a in range(X.shape[0]):
        for b in range(X.shape[1]):
            out[a, b] = X[a, b] + 0.0
    return True


@njit(**_OPTIONS)
def update_dense(Sigma_prior, K, C, V):
    """Eq. post_cov_update in Joseph form (twin of :func:`sparselqg.covariance.update_dense`),
    K, C, V stacked over agents (padded with zero sensors where their p differ):
    :math:`\\mathcal L \\Sigma^- \\mathcal L^\\top + \\mathrm{blockdiag}(Q)` with
    :math:`\\mathcal L = \\mathrm{blockdiag}(L_i)`, :math:`L_i = I - K_iC_i`,
    :math:`Q_i = K_iV_iK_i^\\top`, the block-diagonal 𝓛 applied block row by block row;
    exactly symmetric (upper triangle copied down). An agent that reads no sensor
    (K_i = 0, most of the formation's agent-steps at a large λ) has L_i = I and
    Q_i = 0: its two products are those of :func:`identity_times`."""
    N, n = K.shape[0], K.shape[1]
    L = np.empty((N, n, n))
    Yt = np.empty_like(Sigma_prior)                       # (𝓛 Σ⁻)ᵀ = Σ⁻ 𝓛ᵀ, as rows
    no_gain = np.empty(N, np.bool_)
    for i in range(N):                                    # 𝓛 Σ⁻, block rows
        rows = Sigma_prior[i * n:(i + 1) * n]
        L[i] = np.eye(n) - K[i] @ C[i]
        no_gain[i] = not np.any(K[i])                     # L_i = I, Q_i = 0
        if not (no_gain[i] and identity_times(rows, Yt[:, i * n:(i + 1) * n].T)):
            Y = L[i] @ rows
            for a in range(n):
                for c in range(Y.shape[1]):
                    Yt[c, i * n + a] = Y[a, c]
    out = np.empty_like(Sigma_prior)
    for i in range(N):                                    # 𝓛 (Σ⁻ 𝓛ᵀ) + blockdiag(Q)
        rows = slice(i * n, (i + 1) * n)
        if not (no_gain[i] and identity_times(Yt[rows], out[rows])):
            out[rows] = L[i] @ Yt[rows]
            Q = K[i] @ V[i] @ K[i].T
            for a in range(n):
                for b in range(n):
                    out[i * n + a, i * n + b] += Q[a, b]
    return mirror_upper(out)
