"""The random numbers of a Monte Carlo play: seeded streams per block of rollouts,
their standard normals step by step, and the square roots that map them to noise.

:func:`sparselqg.simulate` and the nonlinear closed loop
(:func:`sparselqg.nonlinear.closed_loop.monte_carlo`) both draw through these
functions, in the same calls and order, so that a linear game written in
nonlinear form gives simulate's numbers.
"""

from __future__ import annotations

import concurrent.futures
import numbers
from collections.abc import Iterator
from typing import Any

import numpy as np

from ..errors import SparseLQGError
from ..numerics import symmetric_part

__all__ = ["STREAM_BLOCK", "STEPS_PER_DRAW", "DRAW_BYTES", "RANK_RTOL", "root_entropy",
           "block_streams", "draw_normals", "noise_steps", "psd_root"]

#: Rollouts sharing one random stream. Rollouts ``[b*STREAM_BLOCK, (b+1)*STREAM_BLOCK)``
#: draw from the b-th child of ``SeedSequence(seed)``, so the numbers do not depend
#: on how the rollouts are cut into chunks.
STREAM_BLOCK = 1024

#: Steps whose standard normals are drawn at once, one group ahead of the step
#: being played, and the most bytes a group may take: fewer, longer draws overlap
#: the products better (each draw releases the GIL; the products, small, do not).
STEPS_PER_DRAW, DRAW_BYTES = 8, 2**22

#: Eigenvalues of a PSD matrix below this fraction of the largest count as zero
#: when taking its square root (a singular W draws fewer normals).
RANK_RTOL = 1e-12


def root_entropy(seed: Any) -> int | list[int]:
    """Entropy for ``SeedSequence``: the int itself, or numbers drawn from a Generator."""
    if isinstance(seed, np.random.Generator):
        # Advances the caller's generator, as any draw from it would.
        return [int(v) for v in seed.integers(0, 2**63, size=4)]
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise SparseLQGError(
            f"seed must be a non-negative int or a numpy.random.Generator, got {seed!r}"
        )
    return int(seed)


def block_streams(root: int | list[int], blocks: range) -> list[np.random.Generator]:
    """The random streams of the given blocks of rollouts (see :data:`STREAM_BLOCK`)."""
    return [np.random.Generator(np.random.PCG64(np.random.SeedSequence(root, spawn_key=(b,))))
            for b in blocks]


def draw_normals(generators: list[np.random.Generator], block_rows: list[int],
                 out: np.ndarray) -> np.ndarray:
    """Fill ``out`` (rows, k) with standard normals, each stream its own row block.

    Row slices of a C-ordered array are contiguous, so every stream writes in place.
    """
    start = 0
    for stream, rows in zip(generators, block_rows, strict=True):
        stream.standard_normal(out=out[start:start + rows])
        start += rows
    return out


def noise_steps(generators: list[np.random.Generator], block_rows: list[int],
                shape: tuple[int, int], steps: int) -> Iterator[np.ndarray]:
    """Each step's standard normals, drawn ``STEPS_PER_DRAW`` steps at a time (fewer
    where they would take more than ``DRAW_BYTES``), one group ahead, by a
    background thread.

    Each stream's numbers for consecutive steps are consecutive in it, so a group's
    draw is the numbers of drawing step by step; one thread draws them all, in
    order, so they are also those of drawing inline. Two buffers alternate: the
    next group is drawn while this one's steps are played.
    """
    rows, width = shape
    per_group = max(1, min(STEPS_PER_DRAW, DRAW_BYTES // (8 * rows * max(width, 1))))
    buffers = (np.empty((per_group, rows, width)), np.empty((per_group, rows, width)))
    groups = [(t, min(t + per_group, steps)) for t in range(0, steps, per_group)]
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        pending = pool.submit(_draw_steps, generators, block_rows, buffers[0], groups[0])
        for g, (first, stop) in enumerate(groups):
            current = pending.result()
            if g + 1 < len(groups):
                pending = pool.submit(_draw_steps, generators, block_rows,
                                      buffers[(g + 1) % 2], groups[g + 1])
            yield from current[:stop - first]


def _draw_steps(generators: list[np.random.Generator], block_rows: list[int],
                out: np.ndarray, group: tuple[int, int]) -> np.ndarray:
    """Fill ``out[:stop - first]`` (steps, rows, k) with the group's standard normals:
    each stream's row block, step after step (one draw per stream where it is the
    chunk's only one)."""
    first, stop = group
    if len(generators) == 1:
        generators[0].standard_normal(out=out[:stop - first])
        return out
    for s in range(stop - first):
        draw_normals(generators, block_rows, out[s])
    return out


def psd_root(mats: np.ndarray) -> np.ndarray:
    """Square roots :math:`L_t L_t^\\top = S_t` of PSD matrices, ``(L, k, k) -> (L, k, r)``.

    Eigen-based, so a singular S (a W acting on some states only) is fine; r is
    the largest numerical rank over t, so no normals are drawn for directions
    that carry no noise at any step.
    """
    eigval, eigvec = np.linalg.eigh(symmetric_part(mats))
    eigval, eigvec = eigval[:, ::-1], eigvec[:, :, ::-1]      # descending
    scale = np.maximum(eigval[:, :1], 0.0)
    rank = int(np.max(np.sum(eigval > RANK_RTOL * scale, axis=1), initial=0))
    return eigvec[:, :, :rank] * np.sqrt(np.clip(eigval[:, None, :rank], 0.0, None))
