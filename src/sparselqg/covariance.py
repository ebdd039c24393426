"""Propagation of the stacked estimation-error covariance (paper, Section III-A).

Agent i's error :math:`e^i = x - \\hat x^i` obeys (eq. ind_err_prior_update)

.. math::

    e^{i-}_{t+1} = F_t e^i_t + \\sum_j G^j_t e^j_t + w_t,\\qquad
    F_t = A_t - B_t\\Gamma_t,\\quad G^j_t = B_t E^j \\Gamma_t,

so the stacked error :math:`e = (e^1,\\dots,e^N)` has
:math:`\\Sigma^-_{t+1} = (\\mathcal A_t + \\mathcal B_t)\\Sigma_t
(\\mathcal A_t + \\mathcal B_t)^\\top + (1_N 1_N^\\top) \\otimes W_t`
(eq. prior_cov_update with convention 1), and the Joseph-form update
:math:`\\Sigma_t = (I - \\mathcal K_t)\\Sigma^-_t(I - \\mathcal K_t)^\\top
+ \\mathbb K_t V_t \\mathbb K_t^\\top` (eq. post_cov_update, convention 3).

Two implementations of the same mathematics:

* ``dense`` builds :math:`\\mathcal A, \\mathcal B, \\mathcal K, \\mathbb K` literally,
  :math:`O((nN)^3)` per step;
* ``structured`` uses that every block row of :math:`\\mathcal B` is the same
  :math:`[G^1,\\dots,G^N]`: with :math:`H = \\sum_j G^j \\Sigma_{j\\cdot}` (the
  covariance of the common term with every error),
  :math:`\\Sigma^-_{ik} = F\\Sigma_{ik}F^\\top + F H_i^\\top + H_k F^\\top + H G^\\top + W`,
  and the update acts block by block, :math:`O(n^3 N^2)` per step.

Both store the stacked covariance as an ``(nN, nN)`` array whose ``(i, k)`` block
is :math:`\\mathrm{Cov}(e^i, e^k)`. :func:`propagation` picks the pair of
functions a design uses (the formulas, numpy or compiled); the compiled twins
are in :mod:`sparselqg._compiled.covariance`.
"""

from __future__ import annotations

import functools
import threading
from typing import NamedTuple

import numpy as np
from scipy.linalg import block_diag

from ._checks import first_non_finite
from ._parallel import chunks, run_all, threads
from .errors import NotFiniteError
from .numerics import SINGLE_THREAD_SIZE, mirror_upper, single_blas_thread

__all__ = [
    "initial_stacked_prior",
    "closed_loop_terms",
    "control_starts",
    "predict_dense",
    "predict_structured",
    "update_dense",
    "update_structured",
    "PosteriorFactors",
    "posterior_factors",
    "posterior_blocks",
    "add_block_terms",
    "mirror_blocks",
    "check_overflow",
    "Propagation",
    "propagation",
    "FORMULAS",
    "DENSE_SIZE",
]

#: Up to this stacked size (nN) ``propagation="auto"`` takes the dense formulas:
#: there two dense products of the paper's matrices cost less than the many
#: small ones of the block formulas.
DENSE_SIZE = 128

#: From this block size n on the block formulas' bands of block rows are spread over
#: threads (:func:`sparselqg._parallel.threads`); below it they run in one. Every
#: product runs on one BLAS thread: on two busy cores the threads' hand-offs cost
#: more than small products (a step at N = 12 took 50 times longer), and BLAS's
#: even split of a large one waits for the busier core, where bands handed out
#: one at a time do not.
THREADED_BLOCK = 128

#: The structured steps work on the blocks of a block row a few at a time: as many
#: as fit in this many bytes (about a core's share of the second-level cache), so
#: that large blocks are done one at a time while in cache and small ones in a few
#: stacked products (at N = 12 a step is bound by the calls, not the arithmetic).
CACHED_BLOCKS_BYTES = 2**19


def _blocks_per_chunk(n: int) -> int:
    """How many n × n blocks fit in CACHED_BLOCKS_BYTES (at least one)."""
    return max(1, CACHED_BLOCKS_BYTES // (8 * n * n))


def _chunks_of_blocks(first: int, count: int, n: int):
    """Ranges (k0, k1) of the blocks first..count-1 of a block row, blocks of n, each
    range :func:`_blocks_per_chunk` blocks (the last fewer)."""
    step = _blocks_per_chunk(n)
    return [(k0, min(k0 + step, count)) for k0 in range(first, count, step)]


def _blocks(M, i, k0, k1, n):
    """Blocks (i, k0..k1-1) of M (blocks of n) as a (k1 - k0, n, n) view."""
    return M[i * n:(i + 1) * n, k0 * n:k1 * n].reshape(n, k1 - k0, n).transpose(1, 0, 2)


def _over_bands(count: int, n: int, new_worker) -> None:
    """Run a worker on every band 0..count-1 of block rows (blocks of n states): each
    thread makes one with ``new_worker()`` (its own buffers) and takes the next band
    until none is left, so a busy core takes fewer. The bands' writes must not
    overlap what other bands read."""
    bands, lock = iter(range(count)), threading.Lock()

    def next_band():
        with lock:
            return next(bands, None)

    def run():
        work = new_worker()
        # numpy's error state is per thread: the caller checks the result for overflow
        with np.errstate(over="ignore", invalid="ignore"):
            while (band := next_band()) is not None:
                work(band)

    with single_blas_thread():
        run_all([run] * (threads() if n >= THREADED_BLOCK else 1))


def _over_agents(selected, n: int, work) -> None:
    """``work(agents)`` on the indices of the ``selected`` (N,) agents: all at once
    (stacked products), or from THREADED_BLOCK states on a contiguous share of them
    in each thread; the products on one BLAS thread."""
    def run(agents):
        # numpy's error state is per thread: the caller checks the result for overflow
        with np.errstate(over="ignore", invalid="ignore"):
            work(agents)

    shares = chunks(selected.size, threads() if n >= THREADED_BLOCK else 1)
    with single_blas_thread():
        run_all([functools.partial(run, lo + np.flatnonzero(selected[lo:hi]))
                 for lo, hi in shares if selected[lo:hi].any()])


def _sum_is_finite(Sigma: np.ndarray, n: int) -> bool:
    """Whether the sum of Sigma's entries is finite (so every entry is), its bands of
    n rows summed in threads from THREADED_BLOCK on (a swarm's check is a pass over
    gigabytes)."""
    N = Sigma.shape[0] // n
    with np.errstate(over="ignore", invalid="ignore"):     # a finite sum that overflows
        if n < THREADED_BLOCK or N < 2:
            return bool(np.isfinite(Sigma.sum()))
        sums = np.empty(N)
        _over_bands(N, n, lambda: lambda i: sums.__setitem__(i, Sigma[i * n:(i + 1) * n].sum()))
        return bool(np.isfinite(sums.sum()))


def check_overflow(Sigma: np.ndarray, t: int, stage: str, n: int, row_sums=None) -> None:
    """Raise :class:`NotFiniteError` when the stacked covariance of step t (its
    ``stage``, ``"prior"`` or ``"posterior"``, blocks of n rows per agent) holds NaN
    or inf, naming the first agent whose rows do. ``row_sums``: the sums of each
    block row's blocks on and above the diagonal, as the structured steps give
    them (the blocks below are their mirror images), instead of a pass over Σ."""
    if row_sums is not None:
        with np.errstate(over="ignore", invalid="ignore"):   # a finite sum may overflow
            if np.isfinite(row_sums.sum()):
                return
    elif _sum_is_finite(Sigma, n):         # the common case in one pass, no copy
        return
    first = first_non_finite(Sigma)
    if first is not None:
        agent = first[0] // n
        raise NotFiniteError(
            f"the {stage} error covariance of agent {agent} overflows at t={t}: the "
            "estimation errors grow beyond the largest float (the game is unbounded over "
            "this horizon for the sensors used, or its scales, prior_cov, W or V, are too "
            "large)")


def _overflow_checked(propagate):
    """No overflow warnings from ``propagate``: its caller checks the result
    (:func:`check_overflow`) and raises, naming the step."""
    @functools.wraps(propagate)
    def checked(*args, **kwargs):
        with np.errstate(over="ignore", invalid="ignore"):
            return propagate(*args, **kwargs)
    return checked


def initial_stacked_prior(prior_cov: np.ndarray, n_agents: int) -> np.ndarray:
    """:math:`(1_N 1_N^\\top) \\otimes \\Sigma^-_{x,1}`: every agent starts from the same
    common-knowledge prior mean, so all first prior errors are one vector (convention 2)."""
    return np.tile(prior_cov, (n_agents, n_agents))      # np.kron's numbers, a pass faster


def control_starts(control_slices):
    """The players' first control columns and the total, (N+1,): the compiled
    steps' form of ``control_slices``."""
    return np.array([cu.start for cu in control_slices] + [control_slices[-1].stop])


def closed_loop_terms(A, B, Gamma, control_slices):
    """``F = A - BΓ`` and the stacked ``[G^1 … G^N]`` with ``G^j = B E^j Γ`` (n, nN)."""
    F = A - B @ Gamma
    G = np.concatenate([B[:, cu] @ Gamma[cu] for cu in control_slices], axis=1)
    return F, G


def _diagonal_known(predict_whole):
    """A prediction of the whole matrix at once, with the ``on_diagonal`` of the
    block formulas' (:func:`predict_structured`): called with the result."""
    @functools.wraps(predict_whole)
    def predict(*args, on_diagonal=None):
        result = predict_whole(*args)
        if on_diagonal is not None:
            on_diagonal(result)
        return result
    return predict


@_diagonal_known
@_overflow_checked
def predict_dense(Sigma, A, B, Gamma, W, control_slices):
    """Eq. prior_cov_update with the paper's matrices built literally."""
    N = len(control_slices)
    F, G = closed_loop_terms(A, B, Gamma, control_slices)
    AB = np.kron(np.eye(N), F) + np.kron(np.ones((N, 1)), G)
    return mirror_upper(AB @ Sigma @ AB.T + np.kron(np.ones((N, N)), W))


@_overflow_checked
def predict_structured(Sigma, A, B, Gamma, W, control_slices, overwrite: bool = False,
                       on_diagonal=None, compiled: bool = False, row_sums=None,
                       posterior=None):
    """Eq. prior_cov_update through the block structure, :math:`O(n^3N^2)`.

    With :math:`\\mathcal A + \\mathcal B = I_N\\otimes F + 1_N\\otimes G` and
    :math:`H = G\\Sigma`, :math:`X = (\\mathcal A+\\mathcal B)\\Sigma = (I\\otimes F)\\Sigma
    + 1_N\\otimes H` and :math:`\\Sigma^- = X(I\\otimes F^\\top) + (XG^\\top)\\otimes 1_N^\\top
    + (1 1^\\top)\\otimes W`, where, Σ being symmetric, :math:`XG^\\top = (I\\otimes F)H^\\top
    + 1_N\\otimes(HG^\\top)` costs only n × n products; block (i, k) is
    :math:`F\\Sigma_{ik}F^\\top + H_kF^\\top + (FH_i^\\top + HG^\\top + W)`. The
    products with G use its low rank, :math:`G^j = B_{:,j}\\Gamma_{j,:}` (m_j columns).

    ``posterior`` (:class:`PosteriorFactors` of a step's gains, from
    :func:`posterior_factors`) folds that step's update (eq. post_cov_update) into
    the prediction: ``Sigma`` is then the step's prior Σ⁻ and the result the next
    step's prior, the posterior :math:`\\Sigma_{ik} = L_i\\Sigma^-_{ik}L_k^\\top
    + \\delta_{ik}Q_i` never formed. Its term :math:`F\\Sigma_{ik}F^\\top` is
    :math:`(FL_i)\\Sigma^-_{ik}(FL_k)^\\top + \\delta_{ik}FQ_iF^\\top` (two products a
    block instead of the update's two and the prediction's two) and
    :math:`\\Gamma_j\\Sigma_{jk} = (\\Gamma_jL_j)\\Sigma^-_{jk}L_k^\\top
    + \\delta_{jk}\\Gamma_jQ_j`.

    Only the blocks on and above the diagonal are computed (half the products), a
    few blocks of a block row at a time while they are in cache
    (``CACHED_BLOCKS_BYTES``): the two products, the terms
    (:func:`add_block_terms`), and the blocks' mirror images below the diagonal
    (:func:`mirror_blocks`): one pass over the matrix, the result exactly
    symmetric. With ``compiled`` the terms and a block row's work are done by their
    compiled twins (:func:`sparselqg._compiled.covariance.common_term`,
    :func:`~sparselqg._compiled.covariance.predict_terms`,
    :func:`~sparselqg._compiled.covariance.predict_block_row`, block by block),
    the same numbers. Block (i, k) of the result needs only block (i, k) of Σ (and
    H, computed first), so the block rows are independent (:func:`_over_bands`
    spreads them over threads) and with ``overwrite`` the result is written over
    ``Sigma`` (at a swarm's sizes a new matrix a step is a gigabyte of fresh pages).

    The diagonal blocks come first: ``on_diagonal`` (if given) is called with the
    result once they are final, before the blocks off the diagonal are computed (a
    design chooses the agents' gains, which need only their own blocks, meanwhile).
    ``row_sums`` (N,), if given, receives the sum of each block row's blocks on and
    above the diagonal, summed while they are in cache (:func:`check_overflow`).
    """
    N = len(control_slices)
    n = A.shape[0]
    F = A - B @ Gamma
    rows = Sigma.reshape(N, n, N * n)
    # the left factor of block row i and the right one of block column k: F, or FL_i
    transitions = np.repeat(F[None], N, axis=0)
    Gamma_rows = [Gamma[cu] for cu in control_slices]
    reads = np.zeros(N, dtype=bool) if posterior is None else posterior.reads
    if reads.any():
        predicted_noise = np.empty((N, n, n))

        def fold(agents):                          # F L_j and F Q_j Fᵀ
            transitions[agents] = np.matmul(F, posterior.L[agents])
            predicted_noise[agents] = np.matmul(np.matmul(F, posterior.noise[agents]), F.T)

        _over_agents(reads, n, fold)
        Gamma_rows = [Gamma_rows[j] @ posterior.L[j] if reads[j] else Gamma_rows[j]
                      for j in range(N)]
    # G Σ = Σ_j B_j (Γ_j Σ_{j·}): m_j-row products instead of n × n ones, a pass over
    # Σ (its block rows in threads)
    GammaSigma = np.empty((Gamma.shape[0], N * n))
    _over_bands(N, n, lambda: lambda j: np.matmul(Gamma_rows[j], rows[j],
                                                  out=GammaSigma[control_slices[j]]))
    if reads.any():                     # Γ_j Σ_jk = (Γ_j L_j) Σ⁻_jk L_kᵀ + δ_jk Γ_j Q_j
        by_column_block = GammaSigma.reshape(-1, N, n).transpose(1, 0, 2)     # (N, m, n)

        def right_factors(agents):
            by_column_block[agents] = np.matmul(by_column_block[agents],
                                                posterior.L[agents].transpose(0, 2, 1))

        _over_agents(reads, n, right_factors)
        for j in np.flatnonzero(reads):
            cu = control_slices[j]
            GammaSigma[cu, j * n:(j + 1) * n] += Gamma[cu] @ posterior.noise[j]
    H = B @ GammaSigma
    kernels = _compiled_kernels(n) if compiled else None
    terms_compiled = kernels is not None and not _a_player_of_one_control(control_slices)
    H_blocks = H.reshape(n, N, n).transpose(1, 0, 2)                   # H_j, (N, n, n)
    if terms_compiled:
        common = kernels.common_term(H, Gamma, B, W, control_starts(control_slices))
    else:                                                              # H Gᵀ + W
        common = sum(H_blocks[j] @ Gamma[cu].T @ B[:, cu].T
                     for j, cu in enumerate(control_slices)) + W
    by_row, by_column = np.empty((N, n, n)), np.empty((N, n, n))

    def terms(agents):                  # F H_iᵀ + H Gᵀ + W and H_k Fᵀ, a range of agents
        lo, hi = agents[0], agents[-1] + 1
        if terms_compiled:
            kernels.predict_terms(F, H, common, lo, hi, by_row, by_column)
        else:
            by_row[lo:hi] = np.matmul(F, H_blocks[lo:hi].transpose(0, 2, 1)) + common
            by_column[lo:hi] = np.matmul(H_blocks[lo:hi], F.T)

    _over_agents(np.ones(N, dtype=bool), n, terms)
    on_block_diagonal = by_row
    if reads.any():                     # F Q_i Fᵀ: the update's noise, predicted
        on_block_diagonal = by_row.copy()
        on_block_diagonal[reads] += predicted_noise[reads]
    out = Sigma if overwrite else np.empty_like(Sigma)
    sums = np.zeros(N) if row_sums is None else row_sums
    sums[:] = 0.0

    def new_worker(off_diagonal):
        row_terms = by_row if off_diagonal else on_block_diagonal
        F_blocks = None if kernels is not None else np.empty((min(_blocks_per_chunk(n), N),
                                                              n, n))

        def upper_blocks(i):                     # T_i Σ_ik T_kᵀ + terms for k > i or k = i
            if kernels is not None:              # (W in every block, convention 1)
                first, stop = (i + 1, N) if off_diagonal else (i, i + 1)
                sums[i] += kernels.predict_block_row(Sigma, out, i, first, stop, transitions,
                                                     row_terms[i], by_column)
                return
            chunks = _chunks_of_blocks(i + 1, N, n) if off_diagonal else [(i, i + 1)]
            for k0, k1 in chunks:
                F_Sigma = np.matmul(transitions[i], _blocks(Sigma, i, k0, k1, n),
                                    out=F_blocks[:k1 - k0])
                blocks = _blocks(out, i, k0, k1, n)
                np.matmul(F_Sigma, transitions[k0:k1].transpose(0, 2, 1), out=blocks)
                add_block_terms(blocks, row_terms[i], by_column[k0:k1])
                mirror_blocks(out, i, k0, k1, n)
                if row_sums is not None:
                    sums[i] += blocks.sum()
        return upper_blocks

    _over_bands(N, n, lambda: new_worker(False))
    if on_diagonal is not None:
        on_diagonal(out)
    _over_bands(N, n, lambda: new_worker(True))
    return out


def _compiled_kernels(n):
    """The compiled structured steps' kernels (:mod:`sparselqg._compiled.covariance`),
    or None where their products cannot be numpy's: numpy's own BLAS not reachable,
    or blocks of one state (numpy multiplies by a vector there)."""
    from ._compiled import blas, covariance

    return covariance if blas.AVAILABLE and n >= 2 else None


def _a_player_of_one_control(control_slices) -> bool:
    """Whether a player has one control: numpy multiplies by a vector in the
    prediction's terms there, so they are computed in numpy."""
    return any(cu.stop - cu.start < 2 for cu in control_slices)


def add_block_terms(blocks, by_row, by_column):
    """blocks[k] += by_row + by_column[k], in place (blocks and by_column (K, n, n),
    by_row (n, n); ``blocks`` may be a view of a larger matrix)."""
    blocks += by_row + by_column
    return blocks


@functools.cache
def _strictly_lower(n: int):
    """The indices of an n × n block's strictly lower triangle (made once per n: a
    swarm's design mirrors a diagonal block N times a step)."""
    return np.tril_indices(n, -1)


def mirror_blocks(out, i, k0, k1, n):
    """Blocks (k, i) of ``out`` (blocks of n) from the transposed blocks (i, k), for
    k0 <= k < k1, k >= i; for k = i the block's lower triangle from its upper one:
    exactly symmetric. (numpy's transposed copy of blocks in cache is faster than a
    compiled loop's.)"""
    if k0 == i:
        block = out[i * n:(i + 1) * n, i * n:(i + 1) * n]
        lower = _strictly_lower(n)
        block[lower] = block.T[lower]
        k0 += 1
    if k1 > k0:
        out[k0 * n:k1 * n, i * n:(i + 1) * n].reshape(k1 - k0, n, n)[:] = \
            _blocks(out, i, k0, k1, n).transpose(0, 2, 1)
    return out


@_overflow_checked
def update_dense(Sigma_prior, K, C, V):
    """Eq. post_cov_update in Joseph form with the block-diagonal gains built literally."""
    KC = block_diag(*[Ki @ Ci for Ki, Ci in zip(K, C, strict=True)])
    Kbb = block_diag(*K)
    L = np.eye(Sigma_prior.shape[0]) - KC
    return mirror_upper(L @ Sigma_prior @ L.T + Kbb @ block_diag(*V) @ Kbb.T)


def _used_columns(K):
    """The gain's nonzero columns: an unused sensor's block is exactly zero."""
    return np.flatnonzero(np.any(K != 0, axis=0))


def _selected_components(Cu):
    """The state components Cu reads if it is a selection (one 1 per row), else None.

    Interagent sensors (C^i = I, or rows of it) read components directly, and a
    product with them is a gather."""
    nonzero = Cu != 0
    if not (nonzero.sum(axis=1) == 1).all() or not (Cu[nonzero] == 1).all():
        return None
    return np.argmax(nonzero, axis=1)


def _padded(K, C, V):
    """Every agent's K, C, V stacked, (N, n, p), (N, p, n), (N, p, p), padding with
    zero sensors where the agents' p differ (a zero column of K reads nothing); as
    they are where given stacked."""
    if isinstance(K, np.ndarray):
        return tuple(np.ascontiguousarray(x) for x in (K, C, V))
    if len({Ki.shape for Ki in K}) == 1:
        return np.stack(K), np.stack(C), np.stack(V)
    N, n, p = len(K), K[0].shape[0], max(Ki.shape[1] for Ki in K)
    Kp, Cp, Vp = np.zeros((N, n, p)), np.zeros((N, p, n)), np.zeros((N, p, p))
    for i, (Ki, Ci, Vi) in enumerate(zip(K, C, V, strict=True)):
        q = Ki.shape[1]
        Kp[i, :, :q], Cp[i, :q], Vp[i, :q, :q] = Ki, Ci, Vi
    return Kp, Cp, Vp


@_overflow_checked
def update_structured(Sigma_prior, K, C, V, overwrite: bool = False, compiled: bool = False,
                      row_sums=None):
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
    symmetric, the block rows independent (:func:`_over_bands`). With ``overwrite`` the result is
    written over ``Sigma_prior`` (a design no longer needs the prior: a swarm's
    copy is a pass over gigabytes). ``compiled``: a block row's work by its compiled
    twin (:func:`sparselqg._compiled.covariance.update_block_row`), the same numbers.
    ``row_sums`` (N,), if given, receives the sum of each block row's blocks on and
    above the diagonal, summed while they are in cache (:func:`check_overflow`).
    """
    N = len(K)
    n = Sigma_prior.shape[0] // N
    Y = Sigma_prior if overwrite else Sigma_prior.copy()
    kernels = _compiled_kernels(n) if compiled else None
    packed = None
    if kernels is not None:
        found, packed = kernels.update_factors(*_padded(K, C, V))
        if not found:                   # an agent reads one sensor row: numpy's factors
            packed = None
    if packed is None:
        factors = [_update_factor(Ki, Ci, Vi) for Ki, Ci, Vi in zip(K, C, V, strict=True)]
        packed = _compiled_factors(factors, n) if kernels is not None else None
    sums = np.zeros(N) if row_sums is None else row_sums
    sums[:] = 0.0
    if packed is not None:
        def compiled_row(i):
            sums[i] = kernels.update_block_row(Y, i, _blocks_per_chunk(n), packed)

        _over_bands(N, n, lambda: compiled_row)
        return Y

    def upper_blocks(i):                            # block row i, blocks k >= i
        for k0, k1 in _chunks_of_blocks(i, N, n):
            if factors[i] is not None:
                _apply_rows(Y[i * n:(i + 1) * n, k0 * n:k1 * n], factors[i])
            blocks = _blocks(Y, i, k0, k1, n)
            for k in range(k0, k1):
                if factors[k] is not None:
                    _apply_columns(blocks[k - k0], factors[k])
            if k0 == i and factors[i] is not None:
                blocks[0] += factors[i].noise
            mirror_blocks(Y, i, k0, k1, n)
            if row_sums is not None:
                sums[i] += blocks.sum()

    _over_bands(N, n, lambda: upper_blocks)
    return Y


class _UpdateFactor(NamedTuple):
    """Agent i's part of the update: :math:`K_iC_i = K_u C_u` over its used sensors."""

    Ku: np.ndarray
    Cu: np.ndarray
    read: np.ndarray | None     # the components Cu selects, if it is a selection
    L: np.ndarray | None        # I - K_u C_u itself where it is nearly of full rank
    noise: np.ndarray           # K_u V_uu K_uᵀ


def _update_factor(K, C, V):
    """Agent i's :class:`_UpdateFactor`, None where it uses no sensor."""
    u = _used_columns(K)
    if u.size == 0:
        return None
    Ku, Cu = K[:, u], C[u]
    L = np.eye(K.shape[0]) - Ku @ Cu if 2 * u.size >= K.shape[0] else None
    return _UpdateFactor(Ku, Cu, _selected_components(Cu), L, Ku @ V[np.ix_(u, u)] @ Ku.T)


def _compiled_factors(factors, n):
    """The agents' factors packed for the compiled update
    (:class:`sparselqg._compiled.covariance.UpdateFactors`), or None where its
    products cannot be numpy's: a general factor of one row (numpy multiplies by a
    vector there)."""
    from ._compiled.covariance import GATHER, LOW_RANK, NO_SENSOR, UpdateFactors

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


def _full_factor(factor: _UpdateFactor):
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


def posterior_factors(K, C, V, compiled: bool = False) -> PosteriorFactors:
    """The :class:`PosteriorFactors` of the agents' K, C, V (listed or stacked), from
    their used sensors only (:func:`_update_factor`; compiled, its twin, from
    THREADED_BLOCK states on a share of the agents in each thread)."""
    N, n = len(K), K[0].shape[0]
    kernels = _compiled_kernels(n) if compiled else None
    if kernels is not None:
        stacked = _padded(K, C, V)
        shares = chunks(N, threads() if n >= THREADED_BLOCK else 1)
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


def posterior_blocks(prior_blocks, factors: PosteriorFactors):
    """Eq. post_cov_update on the agents' own blocks, (N, n, n):
    :math:`L_i\\Sigma^-_{ii}L_i^\\top + Q_i`; an agent that reads no sensor keeps its
    prior block. Exactly symmetric, whatever the last bits of the prior's lower
    triangles: every block's upper triangle is mirrored (the products' two triangles
    differ by round-off that depends on the BLAS kernel). From THREADED_BLOCK states
    on, a share of the agents in each thread."""
    out = prior_blocks.copy()
    lower = _strictly_lower(out.shape[1])

    def update(agents):
        L = factors.L[agents]
        out[agents] = np.matmul(np.matmul(L, prior_blocks[agents]), L.transpose(0, 2, 1)) + \
            factors.noise[agents]

    _over_agents(factors.reads, out.shape[1], update)
    out[:, lower[0], lower[1]] = out.transpose(0, 2, 1)[:, lower[0], lower[1]]
    return out


def _apply_rows(rows, factor):
    """rows ← L_i rows, the n rows of agent i (any columns), in place."""
    if factor.L is not None:
        rows[:] = factor.L @ rows
    elif factor.read is not None:                            # low rank, a gather
        rows -= factor.Ku @ rows[factor.read]
    else:                                                    # low rank: I - Ku Cu
        rows -= factor.Ku @ (factor.Cu @ rows)


def _apply_columns(block, factor):
    """block ← block L_kᵀ, the n columns of agent k, in place."""
    if factor.read is not None:
        block -= block[:, factor.read] @ factor.Ku.T
    else:
        block -= (block @ factor.Cu.T) @ factor.Ku.T


# --------------------------------------------------------------------------- the choice


class Propagation(NamedTuple):
    """The two steps of the stacked covariance a design runs, and what they are.
    Each may write its result over the matrix it is given (the structured ones
    do: at a swarm's sizes a new matrix a step is a gigabyte of fresh pages): a
    caller keeps a copy of what it needs of the posterior and of the prior. The
    structured prediction also takes ``posterior=`` (:func:`predict_structured`):
    a design folds each update into the next prediction there (``folds_update``)
    and has the agents' posterior blocks from :func:`posterior_blocks`."""

    predict: object               # (Sigma, A, B, Gamma, W, control_slices) -> Sigma⁻
    update: object                # (Sigma⁻, K, C, V) -> Sigma (per agent, listed or stacked)
    formulas: str                 # "dense" or "structured"
    compiled: bool

    @property
    def folds_update(self) -> bool:
        """Whether a design folds each update into the next prediction."""
        return self.formulas == "structured"

    def one_blas_thread(self, stacked_size: int) -> bool:
        """Whether a design runs these steps on one BLAS thread: the structured ones
        always (their threads are the block rows'), the dense ones up to
        ``SINGLE_THREAD_SIZE`` (nN)."""
        return self.formulas == "structured" or stacked_size <= SINGLE_THREAD_SIZE


#: What ``propagation=`` may say.
FORMULAS = ("auto", "dense", "structured")


@_diagonal_known
@_overflow_checked
def _compiled_predict_dense(Sigma, A, B, Gamma, W, control_slices):
    from ._compiled import covariance

    arrays = (np.ascontiguousarray(x) for x in (Sigma, A, B, Gamma, W))
    return covariance.predict_dense(*arrays, control_starts(control_slices))


@_overflow_checked
def _compiled_update_dense(Sigma_prior, K, C, V):
    from ._compiled import covariance

    return covariance.update_dense(np.ascontiguousarray(Sigma_prior), *_padded(K, C, V))


def propagation(formulas: str, compiled: bool, stacked_size: int) -> Propagation:
    """The propagation a design runs: ``formulas`` ``"dense"`` (the paper's matrices,
    :math:`O((nN)^3)` per step), ``"structured"`` (the block formulas,
    :math:`O(n^3N^2)`) or ``"auto"`` (dense up to ``DENSE_SIZE``, structured
    above), with the compiled twins or in numpy. The compiled dense step is
    :mod:`sparselqg._compiled.covariance`; the compiled structured prediction is
    the numpy one with a block row's work compiled, and so is the structured update
    (their numbers numpy's). Both structured steps write over their input."""
    if formulas == "auto":
        formulas = "dense" if stacked_size <= DENSE_SIZE else "structured"
    if formulas == "dense":
        steps = ((_compiled_predict_dense, _compiled_update_dense) if compiled
                 else (predict_dense, update_dense))
    elif compiled:
        steps = (functools.partial(predict_structured, overwrite=True, compiled=True),
                 functools.partial(update_structured, overwrite=True, compiled=True))
    else:
        steps = (functools.partial(predict_structured, overwrite=True),
                 functools.partial(update_structured, overwrite=True))
    return Propagation(*steps, formulas, compiled)
