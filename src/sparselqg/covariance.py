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

import contextlib
import functools
from typing import NamedTuple

import numpy as np
from scipy.linalg import block_diag

from ._checks import first_non_finite
from .errors import NotFiniteError
from .numerics import mirror_upper, single_blas_thread

__all__ = [
    "initial_stacked_prior",
    "closed_loop_terms",
    "control_starts",
    "predict_dense",
    "predict_structured",
    "update_dense",
    "update_structured",
    "add_block_terms",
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

#: From this block size n on the block formulas' products (n × n by n × nN) share
#: BLAS's threads; below it they run on one: on two busy cores the threads' hand-offs
#: cost more than such products (a step at N = 12 took 50 times longer).
THREADED_BLOCK = 128


def _block_threads(n: int):
    """The BLAS threads of the block formulas for blocks of n states."""
    return contextlib.nullcontext() if n >= THREADED_BLOCK else single_blas_thread()


def check_overflow(Sigma: np.ndarray, t: int, stage: str, n: int) -> None:
    """Raise :class:`NotFiniteError` when the stacked covariance of step t (its
    ``stage``, ``"prior"`` or ``"posterior"``, blocks of n rows per agent) holds NaN
    or inf, naming the first agent whose rows do."""
    with np.errstate(over="ignore", invalid="ignore"):     # a finite sum that overflows
        if np.isfinite(Sigma.sum()):        # the common case in one pass, no copy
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
    return np.kron(np.ones((n_agents, n_agents)), prior_cov)


def control_starts(control_slices):
    """The players' first control columns and the total, (N+1,): the compiled
    steps' form of ``control_slices``."""
    return np.array([cu.start for cu in control_slices] + [control_slices[-1].stop])


def closed_loop_terms(A, B, Gamma, control_slices):
    """``F = A - BΓ`` and the stacked ``[G^1 … G^N]`` with ``G^j = B E^j Γ`` (n, nN)."""
    F = A - B @ Gamma
    G = np.concatenate([B[:, cu] @ Gamma[cu] for cu in control_slices], axis=1)
    return F, G


@_overflow_checked
def predict_dense(Sigma, A, B, Gamma, W, control_slices):
    """Eq. prior_cov_update with the paper's matrices built literally."""
    N = len(control_slices)
    F, G = closed_loop_terms(A, B, Gamma, control_slices)
    AB = np.kron(np.eye(N), F) + np.kron(np.ones((N, 1)), G)
    return mirror_upper(AB @ Sigma @ AB.T + np.kron(np.ones((N, N)), W))


@_overflow_checked
def predict_structured(Sigma, A, B, Gamma, W, control_slices, add_terms=None):
    """Eq. prior_cov_update through the block structure, :math:`O(n^3N^2)`.

    With :math:`\\mathcal A + \\mathcal B = I_N\\otimes F + 1_N\\otimes G` and
    :math:`H = G\\Sigma`, :math:`X = (\\mathcal A+\\mathcal B)\\Sigma = (I\\otimes F)\\Sigma
    + 1_N\\otimes H` and :math:`\\Sigma^- = X(I\\otimes F^\\top) + (XG^\\top)\\otimes 1_N^\\top
    + (1 1^\\top)\\otimes W`, where, Σ being symmetric, :math:`XG^\\top = (I\\otimes F)H^\\top
    + 1_N\\otimes(HG^\\top)` costs only n × n products; block (i, k) is
    :math:`F\\Sigma_{ik}F^\\top + H_kF^\\top + (FH_i^\\top + HG^\\top + W)`. The
    products with G use its low rank, :math:`G^j = B_{:,j}\\Gamma_{j,:}` (m_j columns).
    The result is symmetric to round-off; the update that follows symmetrises.
    ``add_terms`` is :func:`add_block_terms` or its compiled twin.

    The products with F and the corrections are done one block row at a time
    (:math:`F\\Sigma_{i\\cdot}` then its blocks times :math:`F^\\top`, then the terms),
    while that band of n rows is in cache: at a swarm's sizes the step is bound
    by passes over the (nN)² matrix, and this makes one where the products over
    the whole matrix, each into a temporary of its size, made three.
    """
    N = len(control_slices)
    n = A.shape[0]
    F = A - B @ Gamma
    rows = Sigma.reshape(N, n, N * n)
    # G Σ = Σ_j B_j (Γ_j Σ_{j·}): m_j-row products instead of n × n ones.
    H = B @ np.concatenate([Gamma[cu] @ rows[j] for j, cu in enumerate(control_slices)])
    H_blocks = H.reshape(n, N, n).transpose(1, 0, 2)                   # H_j, (N, n, n)
    HGt = sum(H_blocks[j] @ Gamma[cu].T @ B[:, cu].T for j, cu in enumerate(control_slices))
    by_row = np.matmul(F, H_blocks.transpose(0, 2, 1)) + (HGt + W)     # F H_iᵀ + H Gᵀ + W
    by_column = np.matmul(H_blocks, F.T)                               # H_k Fᵀ
    add_terms = add_terms or add_block_terms
    out = np.empty_like(Sigma)
    F_row = np.empty((n, N * n))
    with _block_threads(n):
        for i in range(N):                       # (I⊗F) Σ (I⊗Fᵀ), block row i, then
            band = out[i * n:(i + 1) * n]        # its corrections (W in every block,
            np.matmul(F, rows[i], out=F_row)     # convention 1) while it is in cache
            np.matmul(F_row.reshape(N * n, n), F.T, out=band.reshape(N * n, n))
            add_terms(band, by_row[i:i + 1], by_column)
    return out


def add_block_terms(out, by_row, by_column):
    """out[i-th block row, k-th block column] += by_row[i] + by_column[k], in place,
    one block row at a time (a temporary of one block row, not of the matrix);
    ``out`` may be a band of block rows, ``by_row`` its rows' terms. The compiled
    twin does it in one pass over memory."""
    n = by_row.shape[1]
    blocks = out.reshape(by_row.shape[0], n, by_column.shape[0], n)
    by_column_rows = by_column.transpose(1, 0, 2)                 # (a, k, b)
    for i in range(by_row.shape[0]):
        blocks[i] += by_row[i][:, None, :] + by_column_rows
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
    zero sensors where the agents' p differ (a zero column of K reads nothing)."""
    if len({Ki.shape for Ki in K}) == 1:
        return np.stack(K), np.stack(C), np.stack(V)
    N, n, p = len(K), K[0].shape[0], max(Ki.shape[1] for Ki in K)
    Kp, Cp, Vp = np.zeros((N, n, p)), np.zeros((N, p, n)), np.zeros((N, p, p))
    for i, (Ki, Ci, Vi) in enumerate(zip(K, C, V, strict=True)):
        q = Ki.shape[1]
        Kp[i, :, :q], Cp[i, :q], Vp[i, :q, :q] = Ki, Ci, Vi
    return Kp, Cp, Vp


@_overflow_checked
def update_structured(Sigma_prior, K, C, V, overwrite: bool = False, mirror=None):
    """Eq. post_cov_update block by block, exploiting the zeroed sensors.

    :math:`\\Sigma_{ik} = L_i\\Sigma^-_{ik}L_k^\\top + \\delta_{ik}K_iV_iK_i^\\top` with
    :math:`L_i = I - K_iC_i`. Only the used columns of :math:`K_i` matter, so
    :math:`K_iC_i = K_{i,u}C_{i,u}` has rank r_i (the rows its used sensors give):
    an agent that uses no sensor leaves its block row and column untouched, and
    one that uses few costs O(r_i n · nN) instead of O(n² · nN). With
    ``overwrite`` the result is written over ``Sigma_prior`` (a design no longer
    needs the prior: a swarm's copy is a pass over gigabytes). ``mirror`` is
    :func:`~sparselqg.numerics.mirror_upper` (the default) or its compiled twin.
    """
    N = len(K)
    n = Sigma_prior.shape[0] // N
    with _block_threads(n):
        Y = Sigma_prior if overwrite else Sigma_prior.copy()
        factors = []
        for i in range(N):
            u = _used_columns(K[i])
            if u.size == 0:
                continue
            Ku, Cu = K[i][:, u], C[i][u]
            rows = slice(i * n, (i + 1) * n)
            read = _selected_components(Cu)
            if 2 * u.size >= n:                                    # nearly full: L_i itself
                Y[rows] = (np.eye(n) - Ku @ Cu) @ Y[rows]
            elif read is not None:                                 # low rank, a gather
                Y[rows] -= Ku @ Y[i * n + read]
            else:                                                  # low rank: I - Ku Cu
                Y[rows] -= Ku @ (Cu @ Y[rows])
            factors.append((i, rows, Ku, Cu, read, Ku @ V[i][np.ix_(u, u)] @ Ku.T))
        # L_kᵀ on block column k, on the rows above its diagonal block only: the
        # result is symmetric, and mirror_upper() copies the upper triangle down.
        for i, cols, Ku, Cu, read, noise in factors:
            upper = slice(0, (i + 1) * n)
            if read is not None:
                Y[upper, cols] -= Y[upper, i * n + read] @ Ku.T
            else:
                Y[upper, cols] -= (Y[upper, cols] @ Cu.T) @ Ku.T
            Y[cols, cols] += noise
        return (mirror or mirror_upper)(Y)


# --------------------------------------------------------------------------- the choice


class Propagation(NamedTuple):
    """The two steps of the stacked covariance a design runs, and what they are.
    ``update`` may write its result over the prior it is given (the structured
    one does): a caller keeps a copy of what it needs of the prior."""

    predict: object               # (Sigma, A, B, Gamma, W, control_slices) -> Sigma⁻
    update: object                # (Sigma⁻, K, C, V) -> Sigma (lists of per-agent K, C, V)
    formulas: str                 # "dense" or "structured"
    compiled: bool


#: What ``propagation=`` may say.
FORMULAS = ("auto", "dense", "structured")


@_overflow_checked
def _compiled_predict_dense(Sigma, A, B, Gamma, W, control_slices):
    from ._compiled import covariance

    arrays = (np.ascontiguousarray(x) for x in (Sigma, A, B, Gamma, W))
    return covariance.predict_dense(*arrays, control_starts(control_slices))


@_overflow_checked
def _compiled_update_dense(Sigma_prior, K, C, V):
    from ._compiled import covariance

    return covariance.update_dense(np.ascontiguousarray(Sigma_prior), *_padded(K, C, V))


def _compiled_predict_structured(Sigma, A, B, Gamma, W, control_slices):
    from ._compiled import covariance

    return predict_structured(Sigma, A, B, Gamma, W, control_slices,
                              add_terms=covariance.add_block_terms)


def _compiled_update_structured(Sigma_prior, K, C, V):
    from ._compiled import linalg

    return update_structured(Sigma_prior, K, C, V, overwrite=True,
                             mirror=linalg.mirror_upper)


def propagation(formulas: str, compiled: bool, stacked_size: int) -> Propagation:
    """The propagation a design runs: ``formulas`` ``"dense"`` (the paper's matrices,
    :math:`O((nN)^3)` per step), ``"structured"`` (the block formulas,
    :math:`O(n^3N^2)`) or ``"auto"`` (dense up to ``DENSE_SIZE``, structured
    above), with the compiled twins or in numpy. The compiled dense step is
    :mod:`sparselqg._compiled.covariance`; the compiled structured step is the
    numpy one with its passes over memory (:func:`add_block_terms`, the
    symmetrisation) compiled."""
    if formulas == "auto":
        formulas = "dense" if stacked_size <= DENSE_SIZE else "structured"
    if formulas == "dense":
        steps = ((_compiled_predict_dense, _compiled_update_dense) if compiled
                 else (predict_dense, update_dense))
    elif compiled:
        steps = (_compiled_predict_structured, _compiled_update_structured)
    else:
        steps = (predict_structured, functools.partial(update_structured, overwrite=True))
    return Propagation(*steps, formulas, compiled)
