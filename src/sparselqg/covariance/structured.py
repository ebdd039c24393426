"""The stacked prediction (eq. prior_cov_update) through the block structure,
:math:`O(n^3N^2)` per step, with a step's update folded in where a design asks."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np

from .._optional import EngineName
from .blocks import (
    add_block_terms,
    blocks_of,
    blocks_per_chunk,
    chunks_of_blocks,
    compiled_kernels,
    mirror_blocks,
    over_agents,
    over_bands,
    overflow_checked,
)
from .dense import control_starts

__all__ = ["predict_structured"]


@overflow_checked
def predict_structured(Sigma: np.ndarray, A: np.ndarray, B: np.ndarray, Gamma: np.ndarray,
                       W: np.ndarray, control_slices: list[slice], overwrite: bool = False,
                       on_diagonal: Callable[[np.ndarray], None] | None = None,
                       engine: EngineName = "numpy", row_sums: np.ndarray | None = None,
                       posterior: Any = None) -> np.ndarray:
    """Eq. prior_cov_update through the block structure, :math:`O(n^3N^2)`.

    With :math:`\\mathcal A + \\mathcal B = I_N\\otimes F + 1_N\\otimes G` and
    :math:`H = G\\Sigma`, :math:`X = (\\mathcal A+\\mathcal B)\\Sigma = (I\\otimes F)\\Sigma
    + 1_N\\otimes H` and :math:`\\Sigma^- = X(I\\otimes F^\\top) + (XG^\\top)\\otimes 1_N^\\top
    + (1 1^\\top)\\otimes W`, where, Σ being symmetric, :math:`XG^\\top = (I\\otimes F)H^\\top
    + 1_N\\otimes(HG^\\top)` costs only n × n products; block (i, k) is
    :math:`F\\Sigma_{ik}F^\\top + H_kF^\\top + (FH_i^\\top + HG^\\top + W)`. The
    products with G use its low rank, :math:`G^j = B_{:,j}\\Gamma_{j,:}` (m_j columns).

    ``posterior`` (:class:`~sparselqg.covariance.PosteriorFactors` of a step's
    gains, from :func:`~sparselqg.covariance.posterior_factors`) folds that step's
    update (eq. post_cov_update) into the prediction: ``Sigma`` is then the step's
    prior Σ⁻ and the result the next step's prior, the posterior
    :math:`\\Sigma_{ik} = L_i\\Sigma^-_{ik}L_k^\\top + \\delta_{ik}Q_i` never formed.
    Its term :math:`F\\Sigma_{ik}F^\\top` is
    :math:`(FL_i)\\Sigma^-_{ik}(FL_k)^\\top + \\delta_{ik}FQ_iF^\\top` (two products
    a block instead of the update's two and the prediction's two) and
    :math:`\\Gamma_j\\Sigma_{jk} = (\\Gamma_jL_j)\\Sigma^-_{jk}L_k^\\top
    + \\delta_{jk}\\Gamma_jQ_j`.

    Only the blocks on and above the diagonal are computed (half the products), a
    few blocks of a block row at a time while they are in cache
    (``CACHED_BLOCKS_BYTES``): the two products, the terms
    (:func:`~sparselqg.covariance.add_block_terms`), and the blocks' mirror images
    below the diagonal (:func:`~sparselqg.covariance.mirror_blocks`): one pass over
    the matrix, the result exactly symmetric. With ``engine="compiled"`` (or
    ``"auto"`` where numba is installed:
    :func:`sparselqg._optional.resolve_engine_name`) the terms and a block row's
    work are done by their compiled twins
    (:func:`sparselqg._compiled.covariance.common_term`,
    :func:`~sparselqg._compiled.covariance.predict_terms`,
    :func:`~sparselqg._compiled.covariance.predict_block_row`, block by block),
    the same numbers. Block (i, k) of the result needs only block (i, k) of Σ (and
    H, computed first), so the block rows are independent
    (:func:`~sparselqg.covariance.blocks.over_bands` spreads them over threads) and
    with ``overwrite`` the result is written over ``Sigma`` (at a swarm's sizes a new
    matrix a step is a gigabyte of fresh pages).

    The diagonal blocks come first: ``on_diagonal`` (if given) is called with the
    result once they are final, before the blocks off the diagonal are computed (a
    design chooses the agents' gains, which need only their own blocks, meanwhile).
    ``row_sums`` (N,), if given, receives the sum of each block row's blocks on and
    above the diagonal, summed while they are in cache
    (:func:`~sparselqg.covariance.check_overflow`).
    """
    N = len(control_slices)
    n = A.shape[0]
    F = A - B @ Gamma
    transitions, predicted_noise, H = _common_term(Sigma, F, B, Gamma, control_slices, posterior)
    kernels = compiled_kernels(n, engine)
    by_row, by_column = _terms(F, H, Gamma, B, W, control_slices, kernels)
    on_block_diagonal = by_row
    if predicted_noise is not None:     # F Q_i Fᵀ: the update's noise, predicted
        reads = posterior.reads
        on_block_diagonal = by_row.copy()
        on_block_diagonal[reads] += predicted_noise[reads]
    out = Sigma if overwrite else np.empty_like(Sigma)
    sums = np.zeros(N) if row_sums is None else row_sums
    sums[:] = 0.0

    def new_worker(off_diagonal: bool) -> Callable[[int], None]:
        row_terms = by_row if off_diagonal else on_block_diagonal
        F_blocks = None if kernels is not None else np.empty((min(blocks_per_chunk(n), N),
                                                              n, n))

        def upper_blocks(i: int) -> None:        # T_i Σ_ik T_kᵀ + terms for k > i or k = i
            if kernels is not None:              # (W in every block, convention 1)
                first, stop = (i + 1, N) if off_diagonal else (i, i + 1)
                sums[i] += kernels.predict_block_row(Sigma, out, i, first, stop, transitions,
                                                     row_terms[i], by_column)
                return
            buffer = cast(np.ndarray, F_blocks)       # allocated where kernels is None
            chunks = chunks_of_blocks(i + 1, N, n) if off_diagonal else [(i, i + 1)]
            for k0, k1 in chunks:
                F_Sigma = np.matmul(transitions[i], blocks_of(Sigma, i, k0, k1, n),
                                    out=buffer[:k1 - k0])
                blocks = blocks_of(out, i, k0, k1, n)
                np.matmul(F_Sigma, transitions[k0:k1].transpose(0, 2, 1), out=blocks)
                add_block_terms(blocks, row_terms[i], by_column[k0:k1])
                mirror_blocks(out, i, k0, k1, n)
                if row_sums is not None:
                    sums[i] += blocks.sum()
        return upper_blocks

    over_bands(N, n, lambda: new_worker(False))
    if on_diagonal is not None:
        on_diagonal(out)
    over_bands(N, n, lambda: new_worker(True))
    return out


def _common_term(Sigma: np.ndarray, F: np.ndarray, B: np.ndarray, Gamma: np.ndarray,
                 control_slices: list[slice], posterior: Any
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """The left factor of each block row (and right one of each block column): F, or
    :math:`FL_i` where the update is folded in; the predicted noise :math:`FQ_iF^\\top`
    of the agents that read a sensor (None where none is folded); and
    :math:`H = G\\Sigma` (of the posterior, where folded)."""
    N, n = len(control_slices), F.shape[0]
    rows = Sigma.reshape(N, n, N * n)
    transitions = np.repeat(F[None], N, axis=0)
    Gamma_rows = [Gamma[cu] for cu in control_slices]
    reads = np.zeros(N, dtype=bool) if posterior is None else posterior.reads
    predicted_noise = None
    if reads.any():
        predicted_noise = np.empty((N, n, n))

        def fold(agents: np.ndarray) -> None:      # F L_j and F Q_j Fᵀ
            transitions[agents] = np.matmul(F, posterior.L[agents])
            predicted_noise[agents] = np.matmul(np.matmul(F, posterior.noise[agents]), F.T)

        over_agents(reads, n, fold)
        Gamma_rows = [Gamma_rows[j] @ posterior.L[j] if reads[j] else Gamma_rows[j]
                      for j in range(N)]
    # G Σ = Σ_j B_j (Γ_j Σ_{j·}): m_j-row products instead of n × n ones, a pass over
    # Σ (its block rows in threads)
    GammaSigma = np.empty((Gamma.shape[0], N * n))
    over_bands(N, n, lambda: lambda j: np.matmul(Gamma_rows[j], rows[j],
                                                 out=GammaSigma[control_slices[j]]))
    if reads.any():                     # Γ_j Σ_jk = (Γ_j L_j) Σ⁻_jk L_kᵀ + δ_jk Γ_j Q_j
        by_column_block = GammaSigma.reshape(-1, N, n).transpose(1, 0, 2)     # (N, m, n)

        def right_factors(agents: np.ndarray) -> None:
            by_column_block[agents] = np.matmul(by_column_block[agents],
                                                posterior.L[agents].transpose(0, 2, 1))

        over_agents(reads, n, right_factors)
        for j in np.flatnonzero(reads):
            cu = control_slices[j]
            GammaSigma[cu, j * n:(j + 1) * n] += Gamma[cu] @ posterior.noise[j]
    return transitions, predicted_noise, B @ GammaSigma


def _terms(F: np.ndarray, H: np.ndarray, Gamma: np.ndarray, B: np.ndarray, W: np.ndarray,
           control_slices: list[slice], kernels: Any) -> tuple[np.ndarray, np.ndarray]:
    """Each block row's term :math:`FH_i^\\top + HG^\\top + W` and each block
    column's :math:`H_kF^\\top`, (N, n, n) each; compiled where ``kernels`` are
    given and no player has one control."""
    N, n = len(control_slices), F.shape[0]
    terms_compiled = kernels is not None and not _a_player_of_one_control(control_slices)
    H_blocks = H.reshape(n, N, n).transpose(1, 0, 2)                   # H_j, (N, n, n)
    if terms_compiled:
        common = kernels.common_term(H, Gamma, B, W, control_starts(control_slices))
    else:                                                              # H Gᵀ + W
        common = sum(H_blocks[j] @ Gamma[cu].T @ B[:, cu].T
                     for j, cu in enumerate(control_slices)) + W
    by_row, by_column = np.empty((N, n, n)), np.empty((N, n, n))

    def terms(agents: np.ndarray) -> None:   # F H_iᵀ + H Gᵀ + W and H_k Fᵀ, a range of agents
        lo, hi = agents[0], agents[-1] + 1
        if terms_compiled:
            kernels.predict_terms(F, H, common, lo, hi, by_row, by_column)
        else:
            by_row[lo:hi] = np.matmul(F, H_blocks[lo:hi].transpose(0, 2, 1)) + common
            by_column[lo:hi] = np.matmul(H_blocks[lo:hi], F.T)

    over_agents(np.ones(N, dtype=bool), n, terms)
    return by_row, by_column


def _a_player_of_one_control(control_slices: list[slice]) -> bool:
    """Whether a player has one control: numpy multiplies by a vector in the
    prediction's terms there, so they are computed in numpy."""
    return any(cu.stop - cu.start < 2 for cu in control_slices)
