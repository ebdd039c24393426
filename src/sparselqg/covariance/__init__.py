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

The package, one job a module (the names below are re-exported here): ``dense``
(the paper's matrices), ``structured`` (the block prediction), ``update`` (the
block update and its factors), ``blocks`` (the work on blocks in cache and in
threads, the overflow checks), ``choice`` (:func:`propagation`).
"""

from __future__ import annotations

from .blocks import add_block_terms, check_overflow, mirror_blocks
from .choice import DENSE_SIZE, FORMULAS, Propagation, propagation
from .dense import (
    closed_loop_terms,
    control_starts,
    initial_stacked_prior,
    predict_dense,
    update_dense,
)
from .structured import predict_structured
from .update import PosteriorFactors, posterior_blocks, posterior_factors, update_structured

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
