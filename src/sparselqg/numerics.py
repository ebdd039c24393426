"""The package's numerics in one place: symmetrisation and solves with a
symmetric positive definite matrix, with LAPACK's status checked where it is
called (as dynamax's ``psd_solve`` and scipy's ``_solve_check`` do).

Every symmetric matrix the package computes (innovation covariances, the
stacked error covariance, Riccati matrices, expected-cost moments) is made
exactly symmetric by one of the two functions below, and every ``B M⁻¹`` with
an SPD ``M`` is :func:`right_solve_spd`. The compiled kernels
(:mod:`sparselqg._compiled`) have their twins of these, tested against them.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from types import ModuleType
from typing import Any, Protocol

import numpy as np

from .errors import NotPositiveDefiniteError

__all__ = ["symmetric_part", "mirror_upper", "cholesky_upper", "right_solve_spd",
           "single_blas_thread", "SINGLE_THREAD_SIZE", "hash_array", "lapack"]

#: Below this size (a design's stacked nN, a game's n) the work runs on one BLAS
#: thread: OpenBLAS threads on tiny matrices cost far more than they give on a
#: few cores (on two busy cores the Nash recursion's 2×2 to 6×6 solves took about
#: 2 ms each with two threads).
SINGLE_THREAD_SIZE = 512

#: Tile size of :func:`mirror_upper` (a whole-matrix ``S + S.T`` walks memory with
#: a stride of one row per element and is several times slower).
MIRROR_TILE = 128


def symmetric_part(mats: np.ndarray) -> np.ndarray:
    """:math:`(M + M^\\top)/2` of a matrix or a stack of them (last two axes).

    Halved first: the same bits as ``0.5 * (M + M.T)`` for normal numbers, but no
    overflow for entries near the largest float.
    """
    return 0.5 * mats + 0.5 * np.swapaxes(mats, -1, -2)


def mirror_upper(S: np.ndarray) -> np.ndarray:
    """Make ``S`` exactly symmetric in place by copying its upper triangle onto the
    lower one, tile by tile, and return it.

    Where both triangles are computed they differ by round-off only; a caller
    that computes only the upper triangle relies on this.
    """
    size = S.shape[0]
    tile = MIRROR_TILE
    for a in range(0, size, tile):
        rows = slice(a, a + tile)
        diag = S[rows, rows]
        lower = np.tril_indices(diag.shape[0], -1)
        diag[lower] = diag.T[lower]
        for b in range(a + tile, size, tile):
            S[b:b + tile, rows] = S[rows, b:b + tile].T
    return S


@functools.cache
def lapack() -> ModuleType:
    """``scipy.linalg.lapack``, imported on first use: importing scipy.linalg
    takes 0.2–0.3 s, which every ``sparselqg`` command paid before reading its
    arguments, and most of the command line's refusals need no LAPACK. Cached, so
    that a call costs tens of nanoseconds (an ``import`` in the caller costs about
    0.6 µs, most of a small ``dpotrf``)."""
    from scipy.linalg import lapack as module

    return module


def cholesky_upper(M: np.ndarray) -> np.ndarray | None:
    """The upper Cholesky factor R (RᵀR = M) of a symmetric matrix, or None where
    LAPACK reports it is not numerically positive definite.

    Raw LAPACK: at the package's sizes (p ≤ 12) the scipy.linalg wrappers cost
    more than the factorisation. Only the upper triangle of the result is R.
    """
    factor, info = lapack().dpotrf(M, lower=0, clean=0)
    return factor if info == 0 else None


def right_solve_spd(M: np.ndarray, B: np.ndarray, what: str) -> np.ndarray:
    """:math:`B M^{-1}` for a symmetric positive definite M, by Cholesky, never
    by an inverse; ``what`` names M in the error raised where it is not
    positive definite."""
    factor = cholesky_upper(M)
    if factor is None:
        raise NotPositiveDefiniteError(f"{what} is not positive definite")
    return lapack().dpotrs(factor, B.T, lower=0)[0].T


@functools.cache
def _blas_controller() -> Any:      # a ThreadpoolController (threadpoolctl has no types)
    from threadpoolctl import ThreadpoolController

    # A controller limits the BLAS libraries loaded when it is made, and scipy's wheel
    # brings its own OpenBLAS: loaded later (scipy.linalg is imported on first use), it
    # would run threaded inside single_blas_thread(), and its sums in another order
    # change designs by round-off (1e-18 on the swarm's).
    lapack()
    return ThreadpoolController()


_single_blas_depth = [0]          # open single_blas_thread() contexts (process-wide, as BLAS's)


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """A context in which BLAS and LAPACK use one thread (for small matrices). Inside
    another it costs nothing (threadpoolctl's limit queries every library, about
    70 µs: a swarm's design steps enter this several times a step)."""
    if _single_blas_depth[0]:
        yield
        return
    with _blas_controller().limit(limits=1, user_api="blas"):
        _single_blas_depth[0] += 1
        try:
            yield
        finally:
            _single_blas_depth[0] -= 1


class Digest(Protocol):
    """What :func:`hash_array` feeds: a hashlib object (``hashlib.blake2b()``, ...)."""

    def update(self, data: bytes, /) -> None: ...


def hash_array(digest: Digest, arr: np.ndarray) -> None:
    """Feed ``arr``'s shape and values to ``digest`` (a hashlib object) one matrix at
    a time, so that a constant broadcast over time is never copied whole; a zero
    array (an omitted S or drift) hashes as its shape alone, like one given as zeros.
    The fingerprints of games and observations are made of these."""
    digest.update(repr(arr.shape).encode())
    if not arr.any():
        return
    for index in np.ndindex(arr.shape[:max(arr.ndim - 2, 0)]):
        digest.update(np.ascontiguousarray(arr[index]).tobytes())
