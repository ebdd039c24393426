"""The Joseph-form update (eq. post_cov_update) block by block, from each agent's
used sensors only: the update itself (:func:`update_structured`) and its factors
folded into the next prediction (:func:`posterior_factors`,
:func:`posterior_blocks`)."""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import numpy as np

from .._optional import EngineName
from .._parallel import chunks, run_all
from ..numerics import single_blas_thread
from .blocks import (
    blocks_of,
    blocks_per_chunk,
    chunks_of_blocks,
    compiled_kernels,
    mirror_blocks,
    over_agents,
    over_bands,
    overflow_checked,
    strictly_lower,
    thread_count,
)

__all__ = ["update_structured", "PosteriorFactors", "posterior_factors", "posterior_blocks",
           "padded"]


def _used_columns(K: np.ndarray) -> np.ndarray:
    """The gain's nonzero columns: an unused sensor's block is exactly zero."""
    return np.flatnonzero(np.any(K != 0, axis=0))


def _selected_components(Cu: np.ndarray) -> np.ndarray | None:
    """The state components Cu reads if it is a selection (one 1 per row), else None.

    Interagent sensors (C^i = I, or rows of it) read components directly, and a
    product with them is a gather."""
    nonzero = Cu != 0
    if not (nonzero.sum(axis=1) == 1).all() or not (Cu[nonzero] == 1).all():
        return None
    return np.argmax(nonzero, axis=1)


def padded(K: Any, C: Any, V: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every agent's K, C, V stacked, (N, n, p), (N, p, n), (N, p, p), padding with
    zero sensors where the agents' p differ (a zero column of K reads nothing); as
    they are where given stacked."""
    if isinstance(K, np.ndarray):
        return np.ascontiguousarray(K), np.ascontiguousarray(C), np.ascontiguousarray(V)
    if len({Ki.shape for Ki in K}) == 1:
        return np.stack(K), np.stack(C), np.stack(V)
    N, n, p = len(K), K[0].shape[0], max(Ki.shape[1] for Ki in K)
    Kp, Cp, Vp = np.zeros((N, n, p)), np.zeros((N, p, n)), np.zeros((N, p, p))
    for i, (Ki, Ci, Vi) in enumerate(zip(K, C, V, strict=True)):
        q = Ki.shape[1]
        Kp[i, :, :q], Cp[i, :q], Vp[i, :q, :q] = Ki, Ci, Vi
    return Kp, Cp, Vp


@overflow_checked
def update_structured(Sigma_prior: np.ndarray, K: Any, C: Any, V: Any, overwrite: bool = False,
                      engine: EngineName = "numpy", row_sums: np.ndarray | None = None
                      ) -> np.ndarray:
    """Eq. post_cov_update block by block, exploiting the zeroed sensors.

    :math:`\\Sigma_{ik} = L_i\\Sigma^-_{ik}L_k^\\top + \\delta_{ik}K_iV_iK_i^\\top` with
    :math:`L_i = I - K_iC_i`. Only the used columns of :math:`K_i` matter, so
    :math:`K_iC_i = K_{i,u}C_{i,u}` has rank r_i (the rows its used sensors give):
    an agent that uses no sensor leaves its block row and column untouched, and
    one that uses few costs O(r_i n · nN) instead of O(n² · nN).

    A few blocks of a block row at a time, while they are in cache
    (``CACHED_BLOCKS_BYTES``): :math:`L_i` on the left, :math:`L_k^\\top` on the
    right, the noise on a diagonal block, and the blocks' mirror images below the
    diagonal (:func:`mirror_blocks`): one pass over the matrix, the result exactly
    symmetric, the block rows independent
    (:func:`~sparselqg.covariance.blocks.over_bands`). With ``overwrite`` the result is
    written over ``Sigma_prior`` (a design no longer needs the prior: a swarm's
    copy is a pass over gigabytes). ``engine="compiled"``: a block row's work by its
    compiled twin (:func:`sparselqg._compiled.covariance.update_block_row`), the same numbers.
    ``row_sums`` (N,), if given, receives the sum of each block row's blocks on and
    above the diagonal, summed while they are in cache (:func:`check_overflow`).
    """
    N = len(K)
    n = Sigma_prior.shape[0] // N
    Y = Sigma_prior if overwrite else Sigma_prior.copy()
    kernels = compiled_kernels(n, engine)
    packed = None
    if kernels is not None:
        found, packed = kernels.update_factors(*padded(K, C, V))
        if not found:                   # an agent reads one sensor row: numpy's factors
            packed = None
    if packed is None:
        factors = [_update_factor(Ki, Ci, Vi) for Ki, Ci, Vi in zip(K, C, V, strict=True)]
        packed = _compiled_factors(factors, n) if kernels is not None else None
    sums = np.zeros(N) if row_sums is None else row_sums
    sums[:] = 0.0
    if packed is not None:
        def compiled_row(i: int) -> None:
            sums[i] = kernels.update_block_row(Y, i, blocks_per_chunk(n), packed)

        over_bands(N, n, lambda: compiled_row)
        return Y

    def upper_blocks(i: int) -> None:                            # block row i, blocks k >= i
        own = factors[i]
        for k0, k1 in chunks_of_blocks(i, N, n):
            if own is not None:
                _apply_rows(Y[i * n:(i + 1) * n, k0 * n:k1 * n], own)
            blocks = blocks_of(Y, i, k0, k1, n)
            for k in range(k0, k1):
                other = factors[k]
                if other is not None:
                    _apply_columns(blocks[k - k0], other)
            if k0 == i and own is not None:
                blocks[0] += own.noise
            mirror_blocks(Y, i, k0, k1, n)
            if row_sums is not None:
                sums[i] += blocks.sum()

    over_bands(N, n, lambda: upper_blocks)
    return Y


class _UpdateFactor(NamedTuple):
    """Agent i's part of the update: :math:`K_iC_i = K_u C_u` over its used sensors."""

    Ku: np.ndarray
    Cu: np.ndarray
    read: np.ndarray | None     # the components Cu selects, if it is a selection
    L: np.ndarray | None        # I - K_u C_u itself where it is nearly of full rank
    noise: np.ndarray           # K_u V_uu K_uᵀ


def _update_factor(K: np.ndarray, C: np.ndarray, V: np.ndarray) -> _UpdateFactor | None:
    """Agent i's :class:`_UpdateFactor`, None where it uses no sensor."""
    u = _used_columns(K)
    if u.size == 0:
        return None
    Ku, Cu = K[:, u], C[u]
    L = np.eye(K.shape[0]) - Ku @ Cu if 2 * u.size >= K.shape[0] else None
    return _UpdateFactor(Ku, Cu, _selected_components(Cu), L, Ku @ V[np.ix_(u, u)] @ Ku.T)


def _compiled_factors(factors: list, n: int) -> Any:
    """The agents' factors packed for the compiled update
    (:class:`sparselqg._compiled.covariance.UpdateFactors`), or None where its
    products cannot be numpy's: a general factor of one row (numpy multiplies by a
    vector there)."""
    from .._compiled.covariance import GATHER, LOW_RANK, NO_SENSOR, UpdateFactors

    if any(f is not None and f.read is None and f.Ku.shape[1] == 1 for f in factors):
        return None
    N = len(factors)
    r = max((f.Ku.shape[1] for f in factors if f is not None), default=1)
    packed = UpdateFactors(np.full(N, NO_SENSOR), np.zeros(N, dtype=np.int64),
                           np.zeros(N, dtype=bool), np.zeros((N, n, r)), np.zeros((N, r, n)),
                           np.zeros((N, r), dtype=np.int64), np.tile(np.eye(n), (N, 1, 1)),
                           np.zeros((N, n, n)))
    for j, f in enumerate(factors):
        if f is None:
            continue
        u = f.Ku.shape[1]
        packed.kind[j] = GATHER if f.read is not None else LOW_RANK
        packed.rank[j], packed.full[j] = u, f.L is not None
        packed.Ku[j, :, :u], packed.Cu[j, :u], packed.noise[j] = f.Ku, f.Cu, f.noise
        if f.read is not None:
            packed.read[j, :u] = f.read
        packed.L[j] = _full_factor(f)
    return packed


def _full_factor(factor: _UpdateFactor) -> np.ndarray:
    """:math:`L_i = I - K_uC_u` itself (the factor's, where it has it)."""
    return factor.L if factor.L is not None else np.eye(factor.Ku.shape[0]) - \
        factor.Ku @ factor.Cu


class PosteriorFactors(NamedTuple):
    """What a step's update does to each agent's error (eq. post_cov_update):
    :math:`e_i = L_ie^-_i - K_iv_i`, so :math:`\\Sigma_{ik} = L_i\\Sigma^-_{ik}L_k^\\top
    + \\delta_{ik}Q_i` (:func:`predict_structured` folds it into the prediction,
    :func:`posterior_blocks` gives the agents' own blocks)."""

    L: np.ndarray           # (N, n, n) I - K_i C_i; I where agent i reads no sensor
    noise: np.ndarray       # (N, n, n) Q_i = K_i V_i K_iᵀ; 0 where agent i reads none
    reads: np.ndarray       # (N,) whether agent i reads a sensor


def posterior_factors(K: Any, C: Any, V: Any, engine: EngineName = "numpy"
                      ) -> PosteriorFactors:
    """The :class:`PosteriorFactors` of the agents' K, C, V (listed or stacked), from
    their used sensors only (:func:`_update_factor`; with ``engine="compiled"`` its
    twin, from THREADED_BLOCK states on a share of the agents in each thread)."""
    N, n = len(K), K[0].shape[0]
    kernels = compiled_kernels(n, engine)
    if kernels is not None:
        stacked = padded(K, C, V)
        shares = chunks(N, thread_count(n))
        with single_blas_thread():
            found = run_all([functools.partial(kernels.update_factors,
                                               *(x[lo:hi] for x in stacked))
                             for lo, hi in shares])
        if all(ok for ok, _ in found):
            parts = [packed for _, packed in found]
            joined = (lambda x: x[0]) if len(parts) == 1 else np.concatenate
            return PosteriorFactors(joined([f.L for f in parts]), joined([f.noise for f in parts]),
                                    joined([f.kind != kernels.NO_SENSOR for f in parts]))
    L, noise, reads = np.tile(np.eye(n), (N, 1, 1)), np.zeros((N, n, n)), np.zeros(N, bool)
    for i, f in enumerate(map(_update_factor, K, C, V)):
        if f is not None:
            L[i], noise[i], reads[i] = _full_factor(f), f.noise, True
    return PosteriorFactors(L, noise, reads)


def posterior_blocks(prior_blocks: np.ndarray, factors: PosteriorFactors) -> np.ndarray:
    """Eq. post_cov_update on the agents' own blocks, (N, n, n):
    :math:`L_i\\Sigma^-_{ii}L_i^\\top + Q_i`; an agent that reads no sensor keeps its
    prior block. Exactly symmetric, whatever the last bits of the prior's lower
    triangles: every block's upper triangle is mirrored (the products' two triangles
    differ by round-off that depends on the BLAS kernel). From THREADED_BLOCK states
    on, a share of the agents in each thread."""
    out = prior_blocks.copy()
    lower = strictly_lower(out.shape[1])

    def update(agents: np.ndarray) -> None:
        L = factors.L[agents]
        out[agents] = np.matmul(np.matmul(L, prior_blocks[agents]), L.transpose(0, 2, 1)) + \
            factors.noise[agents]

    over_agents(factors.reads, out.shape[1], update)
    out[:, lower[0], lower[1]] = out.transpose(0, 2, 1)[:, lower[0], lower[1]]
    return out


def _apply_rows(rows: np.ndarray, factor: _UpdateFactor) -> None:
    """rows ← L_i rows, the n rows of agent i (any columns), in place."""
    if factor.L is not None:
        rows[:] = factor.L @ rows
    elif factor.read is not None:                            # low rank, a gather
        rows -= factor.Ku @ rows[factor.read]
    else:                                                    # low rank: I - Ku Cu
        rows -= factor.Ku @ (factor.Cu @ rows)


def _apply_columns(block: np.ndarray, factor: _UpdateFactor) -> None:
    """block ← block L_kᵀ, the n columns of agent k, in place."""
    if factor.read is not None:
        block -= block[:, factor.read] @ factor.Ku.T
    else:
        block -= (block @ factor.Cu.T) @ factor.Ku.T
