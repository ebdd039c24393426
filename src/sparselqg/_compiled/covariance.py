r"""Compiled twins of the stacked covariance propagation of
:mod:`sparselqg.covariance`: :func:`predict_dense` and :func:`update_dense`
(the paper's matrices, eqs. prior_cov_update and post_cov_update), and
:func:`predict_block_row` and :func:`update_block_row`, the block formulas' work
on a block row, and the update's factors (:func:`update_factors`), bit for bit
numpy's (their products are numpy's own, :mod:`sparselqg._compiled.blas`).

At the formation game's sizes (nN ≤ 128) two dense products of the paper's
matrices cost less than the many small ones of the block formulas, and a numpy
step is all call overhead.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from . import OPTIONS as _OPTIONS
from .blas import matmul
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
def common_term(H, Gamma, B, W, control_starts):
    r"""The structured prediction's term of every block (twin of
    :func:`sparselqg.covariance.predict_structured`'s, bit for bit):
    :math:`HG^\top + W` with :math:`HG^\top = \sum_j (H_j\Gamma_j^\top)B_j^\top` summed
    in order from 0; H is (n, Nn), the products numpy's."""
    N, n = control_starts.size - 1, H.shape[0]
    HGt, product = np.empty((n, n)), np.empty((n, n))
    for j in range(N):
        first, stop = control_starts[j], control_starts[j + 1]
        H_Gamma = matmul(H[:, j * n:(j + 1) * n], Gamma[first:stop], np.empty((n, stop - first)),
                         True)
        matmul(H_Gamma, B[:, first:stop], product, True)
        if j == 0:
            HGt[:] = product + 0.0                   # Python's sum starts from 0
        else:
            HGt += product
    HGt += W
    return HGt


@njit(**_OPTIONS)
def predict_terms(F, H, common, first, stop, by_row, by_column):
    r"""The structured prediction's terms of block rows and block columns
    first..stop-1 (twin of :func:`sparselqg.covariance.predict_structured`'s, bit
    for bit): ``by_row[i]`` = :math:`FH_i^\top` + ``common``
    (:func:`common_term`) and ``by_column[k]`` = :math:`H_kF^\top`; H is (n, Nn), the
    products numpy's."""
    n = F.shape[0]
    for i in range(first, stop):
        matmul(F, H[:, i * n:(i + 1) * n], by_row[i], True)
        by_row[i] += common
        matmul(H[:, i * n:(i + 1) * n], F, by_column[i], True)
    return by_row, by_column


#: The mirror images are copied in tiles of this many rows and columns: both the
#: block read and the block written stay in cache (a block's rows are a whole
#: stacked row apart: at a swarm's sizes every row is another page).
MIRROR_TILE = 16


@njit(**_OPTIONS)
def _mirror_block(out, i, k, n):
    """Block (k, i) of ``out`` from the transposed block (i, k); for k = i the block's
    lower triangle from its upper one (:func:`sparselqg.covariance.mirror_blocks`)."""
    for a0 in range(0, n, MIRROR_TILE):
        for b0 in range(a0 if k == i else 0, n, MIRROR_TILE):
            for b in range(b0, min(b0 + MIRROR_TILE, n)):
                for a in range(a0, min(a0 + MIRROR_TILE, n if k != i else b)):
                    out[k * n + b, i * n + a] = out[i * n + a, k * n + b]


@njit(**_OPTIONS)
def predict_block_row(Sigma, out, i, first, stop, transitions, by_row, by_column):
    r"""Blocks (i, k), first <= k < stop, of the structured prediction (the work on a
    block row of :func:`sparselqg.covariance.predict_structured`, its twin bit for
    bit): :math:`T_i\Sigma_{ik}T_k^\top` + ``by_row`` + ``by_column[k]`` and the
    block's mirror image, with ``transitions`` (N, n, n) the T's (F, or :math:`FL_i`
    where the update is folded in), one block at a time while it is in cache, the
    products numpy's (:func:`~sparselqg._compiled.blas.matmul`). ``out`` may be
    ``Sigma``: block (i, k) of the result needs only block (i, k) of Σ. Returns the
    sum of the blocks' entries (the overflow check's, without a pass over the
    matrix)."""
    n = transitions.shape[1]
    left = transitions[i]
    left_block = np.empty((n, n))
    column_sums = np.zeros(n)          # by column: the sums vectorise (only finiteness counts)
    for k in range(first, stop):
        block = out[i * n:(i + 1) * n, k * n:(k + 1) * n]
        matmul(left, Sigma[i * n:(i + 1) * n, k * n:(k + 1) * n], left_block)
        matmul(left_block, transitions[k], block, True)
        for a in range(n):
            for b in range(n):
                block[a, b] += by_row[a, b] + by_column[k, a, b]
                column_sums[b] += block[a, b]
        _mirror_block(out, i, k, n)
    return column_sums.sum()


#: How an agent's update factor acts (:class:`UpdateFactors`).
NO_SENSOR, GATHER, LOW_RANK = 0, 1, 2


class UpdateFactors(NamedTuple):
    """Every agent's factor of the structured update (the compiled form of
    :class:`sparselqg.covariance.update._UpdateFactor`), padded to the most used sensors r."""

    kind: np.ndarray       # (N,) NO_SENSOR, GATHER (C_u a selection) or LOW_RANK
    rank: np.ndarray       # (N,) r_i, the used sensors' rows
    full: np.ndarray       # (N,) whether the rows are multiplied by L_i itself
    Ku: np.ndarray         # (N, n, r)
    Cu: np.ndarray         # (N, r, n)
    read: np.ndarray       # (N, r) the components a selection reads
    L: np.ndarray          # (N, n, n) I - K_u C_u (I where no sensor is used)
    noise: np.ndarray      # (N, n, n) K_u V_uu K_uᵀ


@njit(**_OPTIONS)
def update_factors(K, C, V):
    """(ok, :class:`UpdateFactors`) of the agents' stacked K, C, V, (N, n, p),
    (N, p, n), (N, p, p): the twin of :func:`sparselqg.covariance.update._update_factor`
    and :func:`~sparselqg.covariance.update._compiled_factors`, their products numpy's,
    found here instead of agent by agent in Python. ok is False (the factors then
    meaningless) where an agent uses a single sensor row: numpy multiplies by a
    vector there, and the Python twin finds the factors."""
    N, n, p = K.shape
    used = np.zeros((N, p), np.bool_)
    rank = np.zeros(N, np.int64)
    for j in range(N):
        for b in range(p):
            for a in range(n):
                if K[j, a, b] != 0:                      # an unused sensor's block is zero
                    used[j, b] = True
                    break
            rank[j] += used[j, b]
    r = max(1, rank.max())
    identities = np.zeros((N, n, n))
    for j in range(N):
        for a in range(n):
            identities[j, a, a] = 1.0
    f = UpdateFactors(np.full(N, NO_SENSOR), rank, np.zeros(N, np.bool_), np.zeros((N, n, r)),
                      np.zeros((N, r, n)), np.zeros((N, r), np.int64), identities,
                      np.zeros((N, n, n)))
    for j in range(N):
        u = rank[j]
        if u == 1:
            return False, f
        if u == 0:
            continue
        columns = np.flatnonzero(used[j])
        Ku, Cu, Vuu = np.empty((n, u)), np.empty((u, n)), np.empty((u, u))
        for c in range(u):                               # K[:, u], C[u], V[np.ix_(u, u)]
            Ku[:, c] = K[j, :, columns[c]]
            Cu[c] = C[j, columns[c]]
            for d in range(u):
                Vuu[c, d] = V[j, columns[c], columns[d]]
        selection, read = True, np.empty(u, np.int64)    # one 1 per row: a gather
        for c in range(u):
            ones = 0
            for b in range(n):
                if Cu[c, b] != 0:
                    selection = selection and Cu[c, b] == 1 and ones == 0
                    ones += 1
                    read[c] = b
            selection = selection and ones == 1
        f.kind[j] = GATHER if selection else LOW_RANK
        if selection:
            f.read[j, :u] = read
        f.full[j] = 2 * u >= n                           # rows times I - K_u C_u itself
        product = matmul(Ku, Cu, np.empty((n, n)))
        for a in range(n):
            for b in range(n):
                f.L[j, a, b] = (1.0 if a == b else 0.0) - product[a, b]
        matmul(matmul(Ku, Vuu, np.empty((n, u))), Ku, f.noise[j], True)   # K_u V_uu K_uᵀ
        f.Ku[j, :, :u] = Ku
        f.Cu[j, :u] = Cu
    return True, f


@njit(**_OPTIONS)
def _apply_rows(rows, j, f, read, product):
    """rows ← L_j rows in place, as :func:`sparselqg.covariance.update._apply_rows` computes it
    (``read`` and ``product``: buffers of at least r × width and n × width)."""
    r, width = f.rank[j], rows.shape[1]
    product = product[:, :width]
    if f.full[j]:
        rows[:] = matmul(f.L[j], rows, product)
        return
    read = read[:r, :width]
    if f.kind[j] == GATHER:
        for c in range(r):
            read[c] = rows[f.read[j, c]]
    else:
        matmul(f.Cu[j, :r], rows, read)
    rows -= matmul(f.Ku[j, :, :r], read, product)


@njit(**_OPTIONS)
def _apply_columns(block, j, f, read, product):
    """block ← block L_jᵀ in place, as :func:`sparselqg.covariance.update._apply_columns`
    computes it (``read`` and ``product``: buffers of n × r and n × n)."""
    r = f.rank[j]
    read = read[:, :r]
    if f.kind[j] == GATHER:
        for c in range(r):
            read[:, c] = block[:, f.read[j, c]]
    else:
        matmul(block, f.Cu[j, :r], read, True)
    block -= matmul(read, f.Ku[j, :, :r], product, True)


@njit(**_OPTIONS)
def update_block_row(Y, i, chunk, factors):
    r"""Block row i of the structured update in place (the work on a block row of
    :func:`sparselqg.covariance.update_structured`, its twin bit for bit): blocks
    (i, k), k >= i, ``chunk`` blocks at a time, :math:`L_i` on the left, each
    :math:`L_k^\top` on the right, the noise on the diagonal block and the blocks'
    mirror images, the products numpy's. ``factors``: :class:`UpdateFactors`. Returns
    the sum of the blocks' entries (the overflow check's, without a pass over the
    matrix)."""
    N, r = factors.kind.size, factors.Ku.shape[2]
    n = Y.shape[0] // N
    width = min(chunk, N - i) * n
    row_read, row_product = np.empty((r, width)), np.empty((n, width))
    column_read, column_product = np.empty((n, r)), np.empty((n, n))
    column_sums = np.zeros(width)      # by column: the sums vectorise (only finiteness counts)
    for k0 in range(i, N, chunk):
        k1 = min(k0 + chunk, N)
        if factors.kind[i] != NO_SENSOR:
            _apply_rows(Y[i * n:(i + 1) * n, k0 * n:k1 * n], i, factors, row_read, row_product)
        for k in range(k0, k1):
            if factors.kind[k] != NO_SENSOR:
                _apply_columns(Y[i * n:(i + 1) * n, k * n:(k + 1) * n], k, factors,
                               column_read, column_product)
        if k0 == i and factors.kind[i] != NO_SENSOR:
            Y[i * n:(i + 1) * n, i * n:(i + 1) * n] += factors.noise[i]
        for k in range(k0, k1):
            _mirror_block(Y, i, k, n)
        for a in range(i * n, (i + 1) * n):
            for b in range(k0 * n, k1 * n):
                column_sums[b - k0 * n] += Y[a, b]
    return column_sums.sum()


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
