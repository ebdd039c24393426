"""numpy's own matrix product and eigenvalue routines, called from compiled code.

The compiled structured covariance steps (:mod:`sparselqg._compiled.covariance`)
do the products of their numpy twins without numpy's per-call cost (at N = 12
a numpy step is mostly calls on 48 × 48 blocks). To give numpy's numbers bit
for bit they call the ``cblas_dgemm`` that numpy's ``matmul`` calls, in numpy's
own BLAS, with the arguments ``matmul`` gives it: numba's ``np.dot`` calls
SciPy's BLAS, another build, whose products differ in their last bits from
numpy's at a swarm's block sizes.

:data:`AVAILABLE` says whether numpy's BLAS has the 64-bit-integer CBLAS that
the PyPI wheels ship (``scipy_cblas_dgemm64_``, or ``cblas_dgemm64_``); where it
does not (a numpy built on another BLAS) the structured steps run in numpy.
The compiled code refers to a symbol, not an address, so numba's disk cache
holds; each process binds the symbol here.

:data:`LAPACK_AVAILABLE` says the same of the two LAPACK routines with which
numpy's ``eigvalsh`` finds a small matrix's eigenvalues (``scipy_dsytd2_64_``,
``scipy_dsterf_64_``): :func:`sparselqg._compiled.linalg.extreme_eigenvalues`
calls them. Being another library than SciPy's, which the rest of the compiled
design calls, they run in a thread beside it at full speed (each OpenBLAS
serialises its own small LAPACK calls across threads: two threads of 12 × 12
eigen-solves in one library took 1.8 times as long as one).
"""

from __future__ import annotations

import ctypes

import llvmlite.binding as llvm
from llvmlite import ir
from numba import njit
from numba.core import cgutils, types
from numba.extending import intrinsic

from . import OPTIONS as _OPTIONS

_SYMBOL = "sparselqg_numpy_dgemm"
_NAMES = ("scipy_cblas_dgemm64_", "cblas_dgemm64_")       # CBLAS with 64-bit integers


def _numpy_address(names):
    """The address of the first of ``names`` in numpy's BLAS, or None."""
    try:
        from numpy._core import _multiarray_umath
    except ImportError:                                  # numpy < 2
        from numpy.core import _multiarray_umath
    library = ctypes.CDLL(_multiarray_umath.__file__)    # its BLAS among its dependencies
    for name in names:
        try:
            return ctypes.cast(getattr(library, name), ctypes.c_void_p).value
        except AttributeError:
            continue
    return None


_address = _numpy_address(_NAMES)
#: Whether the compiled products are numpy's (else the structured steps run in numpy).
AVAILABLE = _address is not None
if AVAILABLE:
    llvm.add_symbol(_SYMBOL, _address)

#: numpy's LAPACK routines of a small eigen-solve (64-bit integers), bound to
#: these symbols where numpy's BLAS has them.
LAPACK_SYMBOLS = {name: f"sparselqg_numpy_{name}" for name in ("dsytd2", "dsterf")}
_lapack = {name: _numpy_address((f"scipy_{name}_64_", f"{name}_64_"))
           for name in LAPACK_SYMBOLS}
#: Whether :func:`sparselqg._compiled.linalg.extreme_eigenvalues` can run (else
#: the design's eigen-solves are numpy's ``eigvalsh`` itself).
LAPACK_AVAILABLE = all(address is not None for address in _lapack.values())
if LAPACK_AVAILABLE:
    for _name, _lapack_address in _lapack.items():
        llvm.add_symbol(LAPACK_SYMBOLS[_name], _lapack_address)

_ROW_MAJOR, _NO_TRANS, _TRANS = 101, 111, 112           # CBLAS's enumerations


@intrinsic
def _dgemm(typingctx, transpose_b, m, n, k, a, lda, b, ldb, c, ldc):
    """cblas_dgemm(RowMajor, NoTrans, NoTrans or Trans, m, n, k, 1, a, lda, b, ldb,
    0, c, ldc) on the data pointers of the arrays a, b, c."""
    if not all(isinstance(x, types.Array) and x.dtype == types.float64 for x in (a, b, c)):
        return None

    def codegen(context, builder, sig, args):
        int32, int64, double = ir.IntType(32), ir.IntType(64), ir.DoubleType()
        pointer = double.as_pointer()
        callee = cgutils.get_or_insert_function(
            builder.module,
            ir.FunctionType(ir.VoidType(), [int32, int32, int32, int64, int64, int64, double,
                                            pointer, int64, pointer, int64, double, pointer,
                                            int64]),
            _SYMBOL)

        def integer(index):
            return context.cast(builder, args[index], sig.args[index], types.int64)

        def data(index):
            array = context.make_array(sig.args[index])(context, builder, args[index])
            return builder.bitcast(array.data, pointer)

        trans_b = builder.select(context.cast(builder, args[0], sig.args[0], types.boolean),
                                 ir.Constant(int32, _TRANS), ir.Constant(int32, _NO_TRANS))
        builder.call(callee, [ir.Constant(int32, _ROW_MAJOR), ir.Constant(int32, _NO_TRANS),
                              trans_b, integer(1), integer(2), integer(3),
                              ir.Constant(double, 1.0), data(4), integer(5), data(6),
                              integer(7), ir.Constant(double, 0.0), data(8), integer(9)])
        return context.get_dummy_value()

    return types.void(transpose_b, m, n, k, a, lda, b, ldb, c, ldc), codegen


@njit(**_OPTIONS)
def matmul(a, b, out, transpose_b=False):
    """out = a @ b (with ``transpose_b``, a @ b.T, b as stored) as numpy's matmul
    computes it, for 2-d float64 arrays (views included) whose rows are contiguous
    and whose other dimensions are at least 2: numpy's cblas_dgemm where the inner
    dimension is at least 2 too, else its loop for a column times a row
    (0 + a·b). Not for a @ a.T of one array (numpy calls syrk there)."""
    m, k = a.shape
    n = b.shape[0] if transpose_b else b.shape[1]
    if m < 2 or n < 2 or a.strides[1] != 8 or b.strides[1] != 8 or out.strides[1] != 8:
        raise ValueError("matmul: a case numpy's matmul does not give to cblas_dgemm")
    if k == 1:
        for x in range(m):
            for y in range(n):
                out[x, y] = 0.0 + a[x, 0] * (b[y, 0] if transpose_b else b[0, y])
        return out
    _dgemm(transpose_b, m, n, k, a, a.strides[0] // 8, b, b.strides[0] // 8, out,
           out.strides[0] // 8)
    return out

