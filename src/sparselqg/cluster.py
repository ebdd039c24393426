"""Dask for work that outgrows one process: one place that opens a client and
drains futures as they complete (used by sweeps and comparisons)."""

from __future__ import annotations

import contextlib
import os

from .errors import SparseLQGError

__all__ = ["dask_client", "drain", "compile_kernels"]


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client``: on the cluster whose scheduler is at ``scheduler``
    (``tcp://HOST:8786``), or on a new ``LocalCluster`` of ``workers`` processes
    with one thread each (default: one per core), closed on exit."""
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if scheduler is None:
            # compiled here once, the kernels are loaded from the on-disk cache by
            # every worker instead of being compiled by each of them at once
            compile_kernels()
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                processes=True, dashboard_address=":0"))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler))
            except OSError as exc:
                raise SparseLQGError(f"--scheduler {scheduler}: cannot reach a Dask "
                                     f"scheduler there ({exc})") from None
        yield client


def compile_kernels() -> None:
    """Compile (or load from the cache) the numba kernels of the designs: a tiny
    group-lasso design through the compiled loop and through the Python loop."""
    from .design import design_estimator
    from .nash import solve_feedback_nash
    from .regularization import ConstantRegularization
    from .scenarios import formation_game

    sc = formation_game(variant="consistent", horizon=2)
    strategy = solve_feedback_nash(sc.game)
    for propagation in ("structured", "dense"):
        design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                         ConstantRegularization(50.0), propagation=propagation)


def drain(client, futures, store) -> None:
    """Call ``store(k, result)`` for each future as it completes (k its position);
    on any failure the futures not done yet are cancelled."""
    from distributed import as_completed

    index = {future.key: k for k, future in enumerate(futures)}
    try:
        for future in as_completed(futures):
            store(index[future.key], future.result())
            future.release()
    finally:
        client.cancel([future for future in futures if not future.done()])
