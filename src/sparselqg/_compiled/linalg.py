"""Compiled small dense linear algebra shared by the kernels.

At the sizes of one agent's problem (p ≤ 12) numba's LAPACK wrappers (copies,
workspace queries) cost more than the arithmetic, so the kernels use the
loops below up to ``SMALL`` and hand over to LAPACK above it.
:func:`mirror_upper` is the twin of :func:`sparselqg.numerics.mirror_upper`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import OPTIONS as _OPTIONS

#: Above this size the helpers below hand over to LAPACK.
SMALL = 32


@njit(**_OPTIONS)
def lower_inverse(L):
    """L⁻¹ of a lower triangular L, by forward substitution."""
    p = L.shape[0]
    out = np.zeros((p, p))
    for j in range(p):
        out[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, p):
            acc = 0.0
            for k in range(j, i):
                acc += L[i, k] * out[k, j]
            out[i, j] = -acc / L[i, i]
    return out


@njit(**_OPTIONS)
def spd_inverse(A):
    """(ok, A⁻¹) for a symmetric positive definite A, through its Cholesky factor;
    ok is False when A is not numerically positive definite.

    An explicit inverse where :func:`sparselqg.numerics.right_solve_spd` solves:
    the kernels need M⁻¹ itself (K* = SM⁻¹ and the condition bound
    ‖M‖_F‖M⁻¹‖_F from one factorisation; the Newton coupling Z reads (H + D)⁻¹
    entry by entry). For SPD matrices of the kernels' sizes the inverse through
    the Cholesky factor has a forward error of order ε κ(M), like a solve; the
    reset decisions built on it carry a margin of ``FORWARD_ERROR_FACTOR`` ε κ(M)
    (``uncertain_decision``), and every lasso answer is verified by its KKT
    residual computed from its definition."""
    try:
        L = np.linalg.cholesky(A)
    except Exception:  # noqa: BLE001 - numba raises a generic error
        return False, A
    if A.shape[0] > SMALL:
        return True, np.ascontiguousarray(np.linalg.inv(A))
    Linv = lower_inverse(L)
    return True, Linv.T @ Linv


@njit(**_OPTIONS)
def solve(Z, rhs):
    """(ok, Z⁻¹ rhs) by Gaussian elimination with partial pivoting (Z small)."""
    q = Z.shape[0]
    A = Z.copy()
    x = rhs.copy()
    for c in range(q):
        pivot = c
        for r in range(c + 1, q):
            if abs(A[r, c]) > abs(A[pivot, c]):
                pivot = r
        if not abs(A[pivot, c]) > 0.0:
            return False, x
        if pivot != c:
            for b in range(q):
                A[c, b], A[pivot, b] = A[pivot, b], A[c, b]
            x[c], x[pivot] = x[pivot], x[c]
        for r in range(c + 1, q):
            f = A[r, c] / A[c, c]
            for b in range(c, q):
                A[r, b] -= f * A[c, b]
            x[r] -= f * x[c]
    for c in range(q - 1, -1, -1):
        acc = x[c]
        for b in range(c + 1, q):
            acc -= A[c, b] * x[b]
        x[c] = acc / A[c, c]
    return True, x


@njit(**_OPTIONS)
def group_sq_norms(X, col_group, n_groups):
    """‖X[ρ]‖_F² per column block ρ."""
    out = np.zeros(n_groups)
    for a in range(X.shape[0]):
        for b in range(X.shape[1]):
            out[col_group[b]] += X[a, b] * X[a, b]
    return out


@njit(**_OPTIONS)
def column_groups(sizes):
    col_group = np.empty(sizes.sum(), np.int64)
    c = 0
    for r in range(sizes.size):
        for _ in range(sizes[r]):
            col_group[c] = r
            c += 1
    return col_group


@njit(**_OPTIONS)
def mirror_upper(out):
    """Copy the upper triangle onto the lower one: exactly symmetric, in place
    (the twin of :func:`sparselqg.numerics.mirror_upper`)."""
    size = out.shape[0]
    for a in range(size):
        for b in range(a + 1, size):
            out[b, a] = out[a, b]
    return out
