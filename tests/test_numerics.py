"""Symmetrisation, Cholesky and SPD solves, and the one-BLAS-thread context, against
numpy, scipy and threadpoolctl directly.

Tests sparselqg.numerics.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from threadpoolctl import threadpool_info

from conftest import random_spd
from sparselqg import numerics
from sparselqg.errors import NotPositiveDefiniteError

#: Sizes below, at and above mirror_upper's tile (128), the last with a partial tile.
SIZES = (1, 5, 128, 300)


def indefinite(rng, k):
    """A symmetric matrix with one negative eigenvalue."""
    Q, _ = np.linalg.qr(rng.standard_normal((k, k)))
    w = np.linspace(1.0, 2.0, k)
    w[-1] = -0.5
    return (Q * w) @ Q.T


def blas_threads():
    return {lib["filepath"]: lib["num_threads"] for lib in threadpool_info()
            if lib["user_api"] == "blas"}


def test_symmetric_part_is_the_average_with_the_transpose():
    rng = np.random.default_rng(0)
    stack = rng.standard_normal((4, 6, 6))
    sym = numerics.symmetric_part(stack)
    for M, S in zip(stack, sym, strict=True):
        np.testing.assert_array_equal(S, 0.5 * (M + M.T))     # the same bits
        np.testing.assert_array_equal(S, S.T)
    np.testing.assert_array_equal(numerics.symmetric_part(stack[0]), sym[0])


def test_symmetric_part_does_not_overflow_near_the_largest_float():
    big = np.finfo(float).max
    M = np.array([[big, big], [0.5 * big, big]])
    with np.errstate(over="raise"):
        S = numerics.symmetric_part(M)
    np.testing.assert_array_equal(S, [[big, 0.75 * big], [0.75 * big, big]])


@pytest.mark.parametrize("size", SIZES)
def test_mirror_upper_copies_the_upper_triangle_in_place(size):
    S = np.random.default_rng(size).standard_normal((size, size))
    expected = np.triu(S) + np.triu(S, 1).T
    out = numerics.mirror_upper(S)
    assert out is S
    np.testing.assert_array_equal(S, expected)


@pytest.mark.parametrize("size", SIZES)
def test_cholesky_upper_is_scipys_factor(size):
    M = random_spd(np.random.default_rng(size), size, cond=1e3)
    given = M.copy()
    R = np.triu(numerics.cholesky_upper(M))
    np.testing.assert_array_equal(M, given)                   # M is not overwritten
    np.testing.assert_allclose(R, scipy.linalg.cholesky(M, lower=False), rtol=1e-12,
                               atol=1e-12 * np.abs(R).max())
    np.testing.assert_allclose(R.T @ R, M, rtol=1e-12, atol=1e-12 * np.abs(M).max())


@pytest.mark.parametrize("M", [indefinite(np.random.default_rng(1), 4),
                               np.array([[1.0, 1.0], [1.0, 1.0]]),     # singular PSD
                               -np.eye(3)])
def test_cholesky_upper_is_none_where_lapack_finds_no_factor(M):
    assert numerics.cholesky_upper(M) is None


@pytest.mark.parametrize("size", (1, 3, 12))
def test_right_solve_spd_is_b_times_the_inverse(size):
    rng = np.random.default_rng(size)
    M = random_spd(rng, size, cond=1e4)
    B = rng.standard_normal((7, size))
    X = numerics.right_solve_spd(M, B, "M")
    expected = scipy.linalg.solve(M, B.T, assume_a="pos").T
    np.testing.assert_allclose(X, expected, rtol=1e-10, atol=1e-10 * np.abs(expected).max())
    np.testing.assert_allclose(X @ M, B, rtol=0, atol=1e-10 * np.abs(B).max())


def test_right_solve_spd_refuses_an_indefinite_matrix_by_name():
    M = indefinite(np.random.default_rng(2), 3)
    with pytest.raises(NotPositiveDefiniteError, match=r"^the test matrix is not positive "
                                                       r"definite$"):
        numerics.right_solve_spd(M, np.ones((2, 3)), "the test matrix")


def test_single_blas_thread_limits_every_blas_library_to_one_thread():
    before = blas_threads()
    assert before                                   # numpy's BLAS, seen by threadpoolctl
    with numerics.single_blas_thread():
        assert set(blas_threads().values()) == {1}
    assert blas_threads() == before


def test_single_blas_thread_nests_and_restores():
    """The inner context is free (no second limit) and leaves BLAS on one thread
    until the outer one ends, which restores what was there."""
    from threadpoolctl import threadpool_info

    def blas_threads():
        return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}

    before = blas_threads()
    with numerics.single_blas_thread():
        with numerics.single_blas_thread():
            assert blas_threads() == {1}
        assert blas_threads() == {1}
    assert blas_threads() == before
