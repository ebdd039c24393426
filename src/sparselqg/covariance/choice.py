"""Which propagation a design runs (:func:`propagation`): the dense or the
structured formulas, numpy or compiled."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from .._optional import EngineName, ResolvedEngine, resolve_engine_name
from ..numerics import SINGLE_THREAD_SIZE
from .dense import compiled_predict_dense, compiled_update_dense, predict_dense, update_dense
from .structured import predict_structured
from .update import update_structured

__all__ = ["DENSE_SIZE", "FORMULAS", "Propagation", "propagation"]

#: Up to this stacked size (nN) ``propagation="auto"`` takes the dense formulas:
#: there two dense products of the paper's matrices cost less than the many
#: small ones of the block formulas.
DENSE_SIZE = 128


class Propagation(NamedTuple):
    """The two steps of the stacked covariance a design runs, and what they are.
    Each may write its result over the matrix it is given (the structured ones
    do: at a swarm's sizes a new matrix a step is a gigabyte of fresh pages): a
    caller keeps a copy of what it needs of the posterior and of the prior. The
    structured prediction also takes ``posterior=``
    (:func:`~sparselqg.covariance.predict_structured`): a design folds each update
    into the next prediction there (``folds_update``) and has the agents' posterior
    blocks from :func:`~sparselqg.covariance.posterior_blocks`."""

    predict: Callable[..., np.ndarray]  # (Sigma, A, B, Gamma, W, control_slices) -> Sigma⁻
    update: Callable[..., np.ndarray]   # (Sigma⁻, K, C, V) -> Sigma (per agent, listed or stacked)
    formulas: str                 # "dense" or "structured"
    engine: ResolvedEngine        # "compiled" or "numpy"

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


def propagation(formulas: str, engine: EngineName, stacked_size: int) -> Propagation:
    """The propagation a design runs: ``formulas`` ``"dense"`` (the paper's matrices,
    :math:`O((nN)^3)` per step), ``"structured"`` (the block formulas,
    :math:`O(n^3N^2)`) or ``"auto"`` (dense up to ``DENSE_SIZE``, structured
    above), with the compiled twins (``engine``, read by
    :func:`sparselqg._optional.resolve_engine_name`) or in numpy. The compiled dense
    step is :mod:`sparselqg._compiled.covariance`; the compiled structured prediction is
    the numpy one with a block row's work compiled, and so is the structured update
    (their numbers numpy's). Both structured steps write over their input."""
    engine = resolve_engine_name(engine)
    if formulas == "auto":
        formulas = "dense" if stacked_size <= DENSE_SIZE else "structured"
    if formulas == "dense":
        steps = ((compiled_predict_dense, compiled_update_dense) if engine == "compiled"
                 else (predict_dense, update_dense))
    else:
        steps = (functools.partial(predict_structured, overwrite=True, engine=engine),
                 functools.partial(update_structured, overwrite=True, engine=engine))
    return Propagation(*steps, formulas, engine)
