"""The stacked covariance's dense steps: the paper's matrices built literally,
:math:`O((nN)^3)` per step (eqs. prior_cov_update and post_cov_update), and their
compiled twins; the common prior and the closed loop's terms."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from ..numerics import mirror_upper
from .blocks import overflow_checked
from .update import padded

__all__ = ["initial_stacked_prior", "control_starts", "closed_loop_terms", "predict_dense",
           "update_dense", "compiled_predict_dense", "compiled_update_dense"]


def initial_stacked_prior(prior_cov: np.ndarray, n_agents: int) -> np.ndarray:
    """:math:`(1_N 1_N^\\top) \\otimes \\Sigma^-_{x,1}`: every agent starts from the same
    common-knowledge prior mean, so all first prior errors are one vector (convention 2)."""
    return np.tile(prior_cov, (n_agents, n_agents))      # np.kron's numbers, a pass faster


def control_starts(control_slices: list[slice]) -> np.ndarray:
    """The players' first control columns and the total, (N+1,): the compiled
    steps' form of ``control_slices``."""
    return np.array([cu.start for cu in control_slices] + [control_slices[-1].stop])


def closed_loop_terms(A: np.ndarray, B: np.ndarray, Gamma: np.ndarray,
                      control_slices: list[slice]) -> tuple[np.ndarray, np.ndarray]:
    """``F = A - BΓ`` and the stacked ``[G^1 … G^N]`` with ``G^j = B E^j Γ`` (n, nN)."""
    F = A - B @ Gamma
    G = np.concatenate([B[:, cu] @ Gamma[cu] for cu in control_slices], axis=1)
    return F, G


def diagonal_known(predict_whole: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """A prediction of the whole matrix at once, with the ``on_diagonal`` of the
    block formulas' (:func:`~sparselqg.covariance.predict_structured`): called with
    the result."""
    @functools.wraps(predict_whole)
    def predict(*args: Any, on_diagonal: Callable[[np.ndarray], None] | None = None
                ) -> np.ndarray:
        result = predict_whole(*args)
        if on_diagonal is not None:
            on_diagonal(result)
        return result
    return predict


@diagonal_known
@overflow_checked
def predict_dense(Sigma: np.ndarray, A: np.ndarray, B: np.ndarray, Gamma: np.ndarray,
                  W: np.ndarray, control_slices: list[slice]) -> np.ndarray:
    """Eq. prior_cov_update with the paper's matrices built literally."""
    N = len(control_slices)
    F, G = closed_loop_terms(A, B, Gamma, control_slices)
    AB = np.kron(np.eye(N), F) + np.kron(np.ones((N, 1)), G)
    return mirror_upper(AB @ Sigma @ AB.T + np.kron(np.ones((N, N)), W))


@overflow_checked
def update_dense(Sigma_prior: np.ndarray, K: Any, C: Any, V: Any) -> np.ndarray:
    """Eq. post_cov_update in Joseph form with the block-diagonal gains built literally."""
    from scipy.linalg import block_diag  # on first use: numerics.lapack says why

    KC = block_diag(*[Ki @ Ci for Ki, Ci in zip(K, C, strict=True)])
    Kbb = block_diag(*K)
    L = np.eye(Sigma_prior.shape[0]) - KC
    return mirror_upper(L @ Sigma_prior @ L.T + Kbb @ block_diag(*V) @ Kbb.T)


@diagonal_known
@overflow_checked
def compiled_predict_dense(Sigma: np.ndarray, A: np.ndarray, B: np.ndarray,
                           Gamma: np.ndarray, W: np.ndarray,
                           control_slices: list[slice]) -> np.ndarray:
    """:func:`predict_dense` by its compiled twin
    (:func:`sparselqg._compiled.covariance.predict_dense`)."""
    from .._compiled import covariance

    arrays = (np.ascontiguousarray(x) for x in (Sigma, A, B, Gamma, W))
    return covariance.predict_dense(*arrays, control_starts(control_slices))


@overflow_checked
def compiled_update_dense(Sigma_prior: np.ndarray, K: Any, C: Any, V: Any) -> np.ndarray:
    """:func:`update_dense` by its compiled twin
    (:func:`sparselqg._compiled.covariance.update_dense`)."""
    from .._compiled import covariance

    return covariance.update_dense(np.ascontiguousarray(Sigma_prior), *padded(K, C, V))
