"""Compiled small dense linear algebra shared by the kernels.

At the sizes of one agent's problem (p ≤ 12) numba's LAPACK wrappers (copies,
workspace queries) cost more than the arithmetic, so the kernels use the
loops below up to ``SMALL`` and hand over to LAPACK above it.
:func:`mirror_upper` is the twin of :func:`sparselqg.numerics.mirror_upper`.
"""

from __future__ import annotations

import llvmlite.binding as llvm
import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import cgutils, types
from numba.extending import get_cython_function_address, intrinsic

from . import OPTIONS as _OPTIONS
from .blas import LAPACK_SYMBOLS

#: Above this size the helpers below hand over to LAPACK.
SMALL = 32

# LAPACK's routines called by name, not through numba's wrappers (workspace
# queries, copies, checks: most of a 12 × 12 eigen-solve's time, a third of a
# Cholesky factorisation's). The compiled code refers to the symbols, not to
# addresses, so numba's disk cache holds; every process binds them here to SciPy's
# LAPACK, the one numba's own np.linalg calls (the eigen-solve's two are numpy's:
# :mod:`sparselqg._compiled.blas`).
_LAPACK = ("dpotrf", "dpotri")
for _name in _LAPACK:
    llvm.add_symbol(f"sparselqg_{_name}",
                    get_cython_function_address("scipy.linalg.cython_lapack", _name))


def _call_lapack(builder, symbol: str, pointers):
    """Call the LAPACK routine bound to ``symbol`` with ``pointers`` (Fortran's
    arguments are all pointers)."""
    pointer = ir.IntType(8).as_pointer()
    callee = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(ir.VoidType(), [pointer] * len(pointers)), symbol)
    builder.call(callee, [builder.bitcast(x, pointer) for x in pointers])


def _numpy_lapack_codegen(name: str):
    """Code that calls numpy's LAPACK ``name`` (:data:`~sparselqg._compiled.blas.
    LAPACK_SYMBOLS`: its integers are 64-bit) with the data pointers of the call's
    array arguments."""

    def codegen(context, builder, sig, args):
        _call_lapack(builder, LAPACK_SYMBOLS[name],
                     [context.make_array(ty)(context, builder, value).data
                      for ty, value in zip(sig.args, args, strict=True)])
        return context.get_dummy_value()

    return codegen


@intrinsic
def _dsytd2(typingctx, uplo, n, a, lda, d, e, tau, info):
    """numpy's LAPACK dsytd2: a symmetric matrix to tridiagonal form (unblocked)."""
    return types.void(uplo, n, a, lda, d, e, tau, info), _numpy_lapack_codegen("dsytd2")


@intrinsic
def _dsterf(typingctx, n, d, e, info):
    """numpy's LAPACK dsterf: the eigenvalues of a symmetric tridiagonal matrix,
    ascending."""
    return types.void(n, d, e, info), _numpy_lapack_codegen("dsterf")


def _upper_square_codegen(name: str):
    """Code that calls LAPACK's ``name`` (uplo, n, a, lda, info) with uplo "U" on the
    square C-order array argument (Fortran's upper triangle is C's lower one), its
    scalar arguments on the stack; the call returns LAPACK's info."""

    def codegen(context, builder, sig, args):
        array = context.make_array(sig.args[0])(context, builder, args[0])
        int32 = ir.IntType(32)
        n = builder.trunc(builder.extract_value(array.shape, 0), int32)
        uplo = cgutils.alloca_once_value(builder, ir.Constant(ir.IntType(8), ord("U")))
        size = cgutils.alloca_once_value(builder, n)
        info = cgutils.alloca_once_value(builder, ir.Constant(int32, 0))
        _call_lapack(builder, f"sparselqg_{name}", [uplo, size, array.data, size, info])
        return builder.load(info)

    return codegen


def _square_c_float(a) -> bool:
    """Whether the numba type ``a`` is what the LAPACK calls below take: a 2-d C-order
    float64 array (squareness is the caller's)."""
    return (isinstance(a, types.Array) and a.ndim == 2 and a.layout == "C"
            and a.dtype == types.float64)


@intrinsic
def _dpotrf_upper(typingctx, a):
    """LAPACK's dpotrf("U") in place on the square C-order float64 ``a``: the call of
    numba's ``np.linalg.cholesky``, whose factor it leaves in ``a``'s lower triangle,
    without the copy and the zeroing of the other triangle. Returns LAPACK's info
    (0: factorised; > 0: not positive definite)."""
    if not _square_c_float(a):
        return None
    return types.int32(a), _upper_square_codegen("dpotrf")


@intrinsic
def _dpotri_upper(typingctx, a):
    """LAPACK's dpotri("U") in place on the factor that :func:`_dpotrf_upper` left in
    ``a``: the lower triangle of the matrix's inverse. Returns LAPACK's info."""
    if not _square_c_float(a):
        return None
    return types.int32(a), _upper_square_codegen("dpotri")


#: Where LAPACK's dsyevd scales the matrix first (its RMIN, RMAX, rounded inwards):
#: inside, its eigenvalues are those of dsytd2 and dsterf alone.
UNSCALED = (1e-140, 1e140)



@njit(**_OPTIONS)
def eigen_work(n):
    """The buffers of :func:`extreme_eigenvalues` for n × n matrices (allocated once
    per design, not per solve)."""
    return (np.empty((n, n)), np.empty(n), np.empty(n), np.empty(n),
            np.array([n, n, 0], np.int64), np.array([ord("L")], np.uint8))


@njit(**_OPTIONS)
def extreme_eigenvalues(A, work):
    """(smallest, largest) eigenvalue of the symmetric A (its lower triangle), the
    numbers of ``np.linalg.eigvalsh(A)`` bit for bit: that is LAPACK's dsyevd, which
    for eigenvalues alone is dsytd2 (tridiagonal form) and dsterf (its eigenvalues)
    after a scaling that does not apply inside ``UNSCALED``, and up to ``SMALL``
    (LAPACK's block size: above it dsytrd reduces by blocks); those two, numpy's
    own (:data:`sparselqg._compiled.blas.LAPACK_AVAILABLE`: only call this where
    it holds), are called here with ``work`` (:func:`eigen_work`), without the
    wrapper's workspace query, copies and allocations (a third of a 12 × 12
    solve's time). Elsewhere, and for a matrix that is not finite (eigvalsh
    raises), numba's eigvalsh."""
    n = A.shape[0]
    a, d, e, tau, ints, uplo = work
    largest, finite = 0.0, True
    for i in range(n):
        for j in range(n):
            finite = finite and np.isfinite(A[i, j])
            if j <= i:
                largest = max(largest, abs(A[i, j]))
    if not (finite and UNSCALED[0] <= largest <= UNSCALED[1] and n <= SMALL):
        ev = np.linalg.eigvalsh(A)
        return ev[0], ev[-1]
    for i in range(n):
        for j in range(n):
            a[j, i] = A[i, j]                        # Fortran order
    _dsytd2(uplo, ints[0:1], a, ints[1:2], d, e, tau, ints[2:3])
    _dsterf(ints[0:1], d, e, ints[2:3])
    if ints[2] != 0:                                 # no convergence: eigvalsh raises
        ev = np.linalg.eigvalsh(A)
        return ev[0], ev[-1]
    return d[0], d[n - 1]


@njit(**_OPTIONS)
def lower_inverse(L, out):
    """L⁻¹ of a lower triangular L (only its lower triangle is read) into ``out``, by
    forward substitution, row by row: a row's entries do not depend on one another,
    so their sums (each in the order of the column-by-column substitution, the same
    bits) overlap."""
    p = L.shape[0]
    for i in range(p):
        for j in range(i):
            acc = 0.0
            for k in range(j, i):
                acc += L[i, k] * out[k, j]
            out[i, j] = -acc / L[i, i]
        out[i, i] = 1.0 / L[i, i]
        for j in range(i + 1, p):
            out[i, j] = 0.0
    return out


@njit(**_OPTIONS)
def spd_inverse(A):
    """(ok, A⁻¹) for a symmetric positive definite A, through its Cholesky factor;
    ok is False (and the second value meaningless) when A is not numerically
    positive definite.

    An explicit inverse where :func:`sparselqg.numerics.right_solve_spd` solves:
    the kernels need M⁻¹ itself (K* = SM⁻¹ and the condition bound
    ‖M‖_F‖M⁻¹‖_F from one factorisation; the Newton coupling Z reads (H + D)⁻¹
    entry by entry). For SPD matrices of the kernels' sizes the inverse through
    the Cholesky factor has a forward error of order ε κ(M), like a solve; the
    reset decisions built on it carry a margin of ``FORWARD_ERROR_FACTOR`` ε κ(M)
    (``uncertain_decision``), and every lasso answer is verified by its KKT
    residual computed from its definition."""
    p = A.shape[0]
    out = np.empty((p, p))
    return spd_inverse_into(A, out, np.empty((p, p)), np.empty((p, p))), out


@njit(**_OPTIONS)
def spd_inverse_into(A, out, factor, factor_inverse, large_from_factor=False):
    """:func:`spd_inverse` into ``out``, with ``factor`` and ``factor_inverse`` (p × p,
    C order) its workspace, for the loops that invert one matrix after another;
    returns ok. The factor is numba's ``np.linalg.cholesky(A)``'s, bit for bit (the
    same LAPACK call, :func:`_dpotrf_upper`), so K* is the same with either.

    Above ``SMALL``, np.linalg.inv(A) (its LU factorisation: the bits of the
    structured designs' K*), or with ``large_from_factor`` the inverse from the
    Cholesky factor already computed (LAPACK's dpotri, exactly symmetric; a
    quarter of the time at p = 48) for the secular Newton iteration, whose
    iterates are not outputs: every answer is checked by its KKT residual, and
    the decisions built on its norms carry the margin of ``uncertain_decision``."""
    factor[:] = A
    if _dpotrf_upper(factor) != 0:
        return False
    if A.shape[0] > SMALL:
        if not large_from_factor:
            out[:] = np.linalg.inv(A)
            return True
        if _dpotri_upper(factor) != 0:
            return False
        for a in range(A.shape[0]):
            for b in range(A.shape[0]):
                out[a, b] = factor[max(a, b), min(a, b)]
        return True
    lower_inverse(factor, factor_inverse)
    np.dot(factor_inverse.T, factor_inverse, out)
    return True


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
def max_abs(X):
    """max |X[a, b]| of a non-empty matrix, NaN where X holds one: the number of
    ``np.max(np.abs(X))`` without its temporary and numba's generic reduction."""
    largest = 0.0
    for a in range(X.shape[0]):
        for b in range(X.shape[1]):
            x = abs(X[a, b])
            if x != x:
                return np.nan
            largest = max(largest, x)
    return largest


@njit(**_OPTIONS)
def frobenius(X):
    """‖X‖_F of a matrix, the sum of squares in C order (``np.sqrt(np.sum(X * X))``'s
    numbers, without its temporary)."""
    total = 0.0
    for a in range(X.shape[0]):
        for b in range(X.shape[1]):
            total += X[a, b] * X[a, b]
    return np.sqrt(total)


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


#: :func:`mirror_upper` copies tiles of this many rows and columns (8 of them fill
#: a cache line each, and a tile and its mirror fit in the first-level cache).
MIRROR_TILE = 64


@njit(**_OPTIONS)
def mirror_upper(out):
    """Copy the upper triangle onto the lower one: exactly symmetric, in place
    (the twin of :func:`sparselqg.numerics.mirror_upper`), tile by tile, so that the
    transposed reads of a large matrix stay in cache."""
    size = out.shape[0]
    for a0 in range(0, size, MIRROR_TILE):
        for b0 in range(a0, size, MIRROR_TILE):
            for a in range(a0, min(a0 + MIRROR_TILE, size)):
                for b in range(max(b0, a + 1), min(b0 + MIRROR_TILE, size)):
                    out[b, a] = out[a, b]
    return out
