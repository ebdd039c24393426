"""The work of the block formulas on an (nN, nN) stacked covariance: its blocks a
few at a time while they are in cache, its block rows in threads, and the checks
for overflow (:mod:`sparselqg.covariance.structured`, :mod:`sparselqg.covariance.update`).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from .._checks import first_non_finite
from .._optional import EngineName, resolve_engine_name
from .._parallel import chunks, run_all, threads
from ..errors import NotFiniteError
from ..numerics import single_blas_thread

__all__ = ["THREADED_BLOCK", "CACHED_BLOCKS_BYTES", "thread_count", "compiled_kernels",
           "blocks_per_chunk", "chunks_of_blocks", "blocks_of", "over_bands", "over_agents",
           "check_overflow", "overflow_checked", "add_block_terms", "strictly_lower",
           "mirror_blocks"]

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


def thread_count(n: int) -> int:
    """How many threads share the work on blocks of n states: the process's
    (:func:`sparselqg._parallel.threads`) from THREADED_BLOCK on, else one."""
    return threads() if n >= THREADED_BLOCK else 1


def compiled_kernels(n: int, engine: EngineName) -> Any:
    """The compiled structured steps' kernels (:mod:`sparselqg._compiled.covariance`)
    where ``engine`` is compiled (:func:`sparselqg._optional.resolve_engine_name`),
    or None: the numpy engine, or where their products cannot be numpy's: numpy's
    own BLAS not reachable, or blocks of one state (numpy multiplies by a vector
    there)."""
    if resolve_engine_name(engine) != "compiled":
        return None
    from .._compiled import blas, covariance

    return covariance if blas.AVAILABLE and n >= 2 else None


def blocks_per_chunk(n: int) -> int:
    """How many n × n blocks fit in CACHED_BLOCKS_BYTES (at least one)."""
    return max(1, CACHED_BLOCKS_BYTES // (8 * n * n))


def chunks_of_blocks(first: int, count: int, n: int) -> list[tuple[int, int]]:
    """Ranges (k0, k1) of the blocks first..count-1 of a block row, blocks of n, each
    range :func:`blocks_per_chunk` blocks (the last fewer)."""
    step = blocks_per_chunk(n)
    return [(k0, min(k0 + step, count)) for k0 in range(first, count, step)]


def blocks_of(M: np.ndarray, i: int, k0: int, k1: int, n: int) -> np.ndarray:
    """Blocks (i, k0..k1-1) of M (blocks of n) as a (k1 - k0, n, n) view."""
    return M[i * n:(i + 1) * n, k0 * n:k1 * n].reshape(n, k1 - k0, n).transpose(1, 0, 2)


def over_bands(count: int, n: int, new_worker: Callable[[], Callable[[int], object]]) -> None:
    """Run a worker on every band 0..count-1 of block rows (blocks of n states): each
    thread makes one with ``new_worker()`` (its own buffers) and takes the next band
    until none is left, so a busy core takes fewer. The bands' writes must not
    overlap what other bands read."""
    bands, lock = iter(range(count)), threading.Lock()

    def next_band() -> int | None:
        with lock:
            return next(bands, None)

    def run() -> None:
        work = new_worker()
        # numpy's error state is per thread: the caller checks the result for overflow
        with np.errstate(over="ignore", invalid="ignore"):
            while (band := next_band()) is not None:
                work(band)

    with single_blas_thread():
        run_all([run] * thread_count(n))


def over_agents(selected: np.ndarray, n: int, work: Callable[[np.ndarray], None]) -> None:
    """``work(agents)`` on the indices of the ``selected`` (N,) agents: all at once
    (stacked products), or from THREADED_BLOCK states on a contiguous share of them
    in each thread; the products on one BLAS thread."""
    def run(agents: np.ndarray) -> None:
        # numpy's error state is per thread: the caller checks the result for overflow
        with np.errstate(over="ignore", invalid="ignore"):
            work(agents)

    shares = chunks(selected.size, thread_count(n))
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
        over_bands(N, n, lambda: lambda i: sums.__setitem__(i, Sigma[i * n:(i + 1) * n].sum()))
        return bool(np.isfinite(sums.sum()))


def check_overflow(Sigma: np.ndarray, t: int, stage: str, n: int,
                   row_sums: np.ndarray | None = None) -> None:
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


def overflow_checked(propagate: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """No overflow warnings from ``propagate``: its caller checks the result
    (:func:`check_overflow`) and raises, naming the step."""
    @functools.wraps(propagate)
    def checked(*args: Any, **kwargs: Any) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):
            return propagate(*args, **kwargs)
    return checked


def add_block_terms(blocks: np.ndarray, by_row: np.ndarray, by_column: np.ndarray
                    ) -> np.ndarray:
    """blocks[k] += by_row + by_column[k], in place (blocks and by_column (K, n, n),
    by_row (n, n); ``blocks`` may be a view of a larger matrix)."""
    blocks += by_row + by_column
    return blocks


@functools.cache
def strictly_lower(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The indices of an n × n block's strictly lower triangle (made once per n: a
    swarm's design mirrors a diagonal block N times a step)."""
    return np.tril_indices(n, -1)


def mirror_blocks(out: np.ndarray, i: int, k0: int, k1: int, n: int) -> np.ndarray:
    """Blocks (k, i) of ``out`` (blocks of n) from the transposed blocks (i, k), for
    k0 <= k < k1, k >= i; for k = i the block's lower triangle from its upper one:
    exactly symmetric. (numpy's transposed copy of blocks in cache is faster than a
    compiled loop's.)"""
    if k0 == i:
        block = out[i * n:(i + 1) * n, i * n:(i + 1) * n]
        lower = strictly_lower(n)
        block[lower] = block.T[lower]
        k0 += 1
    if k1 > k0:
        out[k0 * n:k1 * n, i * n:(i + 1) * n].reshape(k1 - k0, n, n)[:] = \
            blocks_of(out, i, k0, k1, n).transpose(0, 2, 1)
    return out
