"""Propagation of the stacked estimation-error covariance (paper, Section III-A).

Agent i's error :math:`e^i = x - \\hat x^i` obeys (eq. ind_err_prior_update)

.. math::

    e^{i-}_{t+1} = F_t e^i_t + \\sum_j G^j_t e^j_t + w_t,\\qquad
    F_t = A_t - B_t\\Gamma_t,\\quad G^j_t = B_t E^j \\Gamma_t,

so the stacked error :math:`e = (e^1,\\dots,e^N)` has
:math:`\\Sigma^-_{t+1} = (\\mathcal A_t + \\mathcal B_t)\\Sigma_t(\\mathcal A_t + \\mathcal B_t)^\\top
+ (1_N 1_N^\\top) \\otimes W_t` (eq. prior_cov_update with NOTES 1), and the Joseph-form
update :math:`\\Sigma_t = (I - \\mathcal K_t)\\Sigma^-_t(I - \\mathcal K_t)^\\top
+ \\mathbb K_t V_t \\mathbb K_t^\\top` (eq. post_cov_update, NOTES 3).

Two implementations of the same mathematics:

* ``dense`` builds :math:`\\mathcal A, \\mathcal B, \\mathcal K, \\mathbb K` literally,
  :math:`O((nN)^3)` per step;
* ``structured`` uses that every block row of :math:`\\mathcal B` is the same
  :math:`[G^1,\\dots,G^N]`: with :math:`H = \\sum_j G^j \\Sigma_{j\\cdot}` (the
  covariance of the common term with every error),
  :math:`\\Sigma^-_{ik} = F\\Sigma_{ik}F^\\top + F H_i^\\top + H_k F^\\top + H G^\\top + W`,
  and the update acts block by block, :math:`O(n^3 N^2)` per step.

Both store the stacked covariance as an ``(nN, nN)`` array whose ``(i, k)`` block
is :math:`\\mathrm{Cov}(e^i, e^k)`.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import block_diag

__all__ = [
    "initial_stacked_prior",
    "closed_loop_terms",
    "predict_dense",
    "predict_structured",
    "update_dense",
    "update_structured",
    "symmetrize",
    "PROPAGATIONS",
]


def symmetrize(S: np.ndarray) -> np.ndarray:
    """Remove round-off asymmetry in place and return ``S``."""
    S += S.T
    S *= 0.5
    return S


def initial_stacked_prior(prior_cov: np.ndarray, n_agents: int) -> np.ndarray:
    """:math:`(1_N 1_N^\\top) \\otimes \\Sigma^-_{x,1}`: every agent starts from the same
    common-knowledge prior mean, so all first prior errors are one vector (NOTES 2)."""
    return np.kron(np.ones((n_agents, n_agents)), prior_cov)


def closed_loop_terms(A, B, Gamma, control_slices):
    """``F = A - BΓ`` and the stacked ``[G^1 … G^N]`` with ``G^j = B E^j Γ`` (n, nN)."""
    F = A - B @ Gamma
    G = np.concatenate([B[:, cu] @ Gamma[cu] for cu in control_slices], axis=1)
    return F, G


def predict_dense(Sigma, A, B, Gamma, W, control_slices):
    """Eq. prior_cov_update with the paper's matrices built literally."""
    N = len(control_slices)
    F, G = closed_loop_terms(A, B, Gamma, control_slices)
    AB = np.kron(np.eye(N), F) + np.kron(np.ones((N, 1)), G)
    return symmetrize(AB @ Sigma @ AB.T + np.kron(np.ones((N, N)), W))


def predict_structured(Sigma, A, B, Gamma, W, control_slices):
    """Eq. prior_cov_update through the block structure, :math:`O(n^3N^2)`."""
    N = len(control_slices)
    n = A.shape[0]
    F, G = closed_loop_terms(A, B, Gamma, control_slices)
    H = G @ Sigma                                   # (n, nN): block k is Cov(Σ_j G^j e^j, e^k)
    common = H @ G.T + W                            # Cov of the common term, plus process noise
    # F Σ_ik Fᵀ for every block: F on each block row, then Fᵀ on each block column.
    out = (np.matmul(F, Sigma.reshape(N, n, N * n)).reshape(N * n * N, n) @ F.T)
    out = out.reshape(N, n, N, n)
    FHt = np.matmul(F, H.reshape(n, N, n).transpose(1, 2, 0))   # (N, n, n): F H_iᵀ
    out += FHt[:, :, None, :]                                   # depends on the row block i
    out += FHt.transpose(2, 0, 1)[None]                         # H_k Fᵀ, on the column block k
    out += common[None, :, None, :]
    return symmetrize(out.reshape(N * n, N * n))


def update_dense(Sigma_prior, K, C, V):
    """Eq. post_cov_update in Joseph form with the block-diagonal gains built literally."""
    KC = block_diag(*[Ki @ Ci for Ki, Ci in zip(K, C, strict=True)])
    Kbb = block_diag(*K)
    L = np.eye(Sigma_prior.shape[0]) - KC
    return symmetrize(L @ Sigma_prior @ L.T + Kbb @ block_diag(*V) @ Kbb.T)


def update_structured(Sigma_prior, K, C, V):
    """Eq. post_cov_update block by block: :math:`\\Sigma_{ik} = L_i\\Sigma^-_{ik}L_k^\\top
    + \\delta_{ik} K_i V_i K_i^\\top` with :math:`L_i = I - K_iC_i`."""
    N = len(K)
    n = Sigma_prior.shape[0] // N
    L = np.stack([np.eye(n) - Ki @ Ci for Ki, Ci in zip(K, C, strict=True)])
    rows = np.matmul(L, Sigma_prior.reshape(N, n, N * n))           # L_i on block row i
    cols = rows.reshape(N * n, N, n).transpose(1, 0, 2)              # (k, ia, b)
    out = np.matmul(cols, L.transpose(0, 2, 1))                      # L_kᵀ on block column k
    out = out.transpose(1, 0, 2).reshape(N, n, N, n)
    for i in range(N):
        out[i, :, i, :] += K[i] @ V[i] @ K[i].T
    return symmetrize(out.reshape(N * n, N * n))


PROPAGATIONS = {
    "dense": (predict_dense, update_dense),
    "structured": (predict_structured, update_structured),
}
