"""Input validation in one place.

Every check names the field (``"V[1]"``), and where the data vary over time the
first offending time step, so that a user can find the bad number at once.
Players and agents are counted from 0, time steps from t=0 (the paper's t=1).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    NotSymmetricError,
    SparseLQGError,
)
from .numerics import cholesky_upper, symmetric_part

#: Relative tolerance for symmetry and semidefiniteness checks.
SYMMETRY_RTOL = 1e-9


#: numpy's kinds of real numbers: signed and unsigned integers, floats.
REAL_KINDS = "iuf"
#: How a refused dtype kind is named in a message.
_KIND_NAMES = {"b": "true/false values", "c": "complex numbers", "U": "strings",
               "S": "byte strings", "M": "dates", "m": "time spans", "O": "Python objects",
               "V": "structured records"}


def is_real_number(value: object) -> bool:
    """An int or float, Python's or numpy's; never a bool (True is not 1.0 here)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


def is_integer(value: object) -> bool:
    """An int, Python's or numpy's, that is not a bool: no rounding of 1.5, no True."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _scalar_kind(value: object) -> str:
    """What a refused array element is, in words: ``a string '1.0'``."""
    if value is None:
        return "None"
    if isinstance(value, (bool, np.bool_)):
        return f"true/false ({value!r})"
    if isinstance(value, (str, np.str_)):
        return f"a string {str(value)!r}"
    if isinstance(value, (complex, np.complexfloating)):
        return f"a complex number {complex(value)!r}"
    return f"{type(value).__name__} {value!r}"


def _shape_words(shape: tuple[int, ...]) -> str:
    if not shape:
        return "one number"
    if len(shape) == 1:
        return "1 entry" if shape[0] == 1 else f"{shape[0]} entries"
    return f"shape {shape}"


def _nested_shape(name: str, where: str, value: object) -> tuple[int, ...]:
    """The shape of nested lists of numbers, refusing what numpy would misread.

    numpy turns ``[True, 2.0]`` into ``[1.0, 2.0]`` and ``["1.0"]`` into 1.0, and
    reports ragged rows as an "inhomogeneous shape": each element is checked
    here, and the first bad one named by its index (``A[1][0]``).
    """
    if isinstance(value, (list, tuple)):
        shapes = [_nested_shape(name, f"{where}[{k}]", item) for k, item in enumerate(value)]
        for k, shape in enumerate(shapes[1:], start=1):
            if shape != shapes[0]:
                raise DimensionError(f"{name} is ragged: {where}[{k}] has "
                                     f"{_shape_words(shape)} but {where}[0] has "
                                     f"{_shape_words(shapes[0])}")
        return (len(value), *(shapes[0] if shapes else ()))
    if is_real_number(value):
        return ()
    return _real_array(where, value, element=True).shape


def _real_array(where: str, value: object, element: bool = False) -> np.ndarray:
    """``value`` as an array of real numbers (any integer or float dtype), or an error."""
    if isinstance(value, np.ma.MaskedArray):
        raise DimensionError(f"{where} is a masked array: fill or drop its masked entries "
                             "(e.g. with .filled()) before passing it")
    arr = np.asarray(value)
    if arr.dtype.kind not in REAL_KINDS:
        if arr.ndim == 0:
            what = "a real number" if element else "a numeric array"
            raise DimensionError(f"{where} must be {what}, got "
                                 f"{_scalar_kind(value if arr.dtype.kind == 'O' else arr.item())}")
        kind = _KIND_NAMES.get(arr.dtype.kind, arr.dtype.kind)
        raise DimensionError(f"{where} must hold real numbers, got an array of {kind} "
                             f"(dtype {arr.dtype})")
    return arr


def as_float_array(name: str, value: object) -> np.ndarray:
    """``value`` as a new C-ordered float64 array, refusing what is not real numbers.

    Refused, naming ``name`` (and the element): booleans, strings (even ``"1.0"``),
    complex numbers (their imaginary part would be dropped), dates, Python
    objects, masked arrays and ragged nested lists. The memory layout is made C
    order here, once, so that a Fortran-ordered input gives the same bits as a
    C-ordered one.
    """
    if isinstance(value, (list, tuple)):
        _nested_shape(name, name, value)
        try:    # every element checked: converted as floats at once (numpy would
            return np.array(value, dtype=float, order="C")   # hold 10**20 as objects)
        except OverflowError:
            raise DimensionError(f"{name} holds an integer beyond the float range "
                                 "(about 1.8e308)") from None
    return np.array(_real_array(name, value), dtype=float, order="C")


def check_finite(name: str, arr: np.ndarray, time_axis: bool = False) -> None:
    """Raise :class:`NotFiniteError` naming the first step holding NaN or inf."""
    bad = ~np.isfinite(arr)
    if not bad.any():
        return
    if time_axis and arr.ndim >= 1:
        t = int(np.argmax(bad.reshape(arr.shape[0], -1).any(axis=1)))
        raise NotFiniteError(f"{name} at t={t} holds NaN or inf")
    raise NotFiniteError(f"{name} holds NaN or inf")


def first_non_finite(values: np.ndarray, axes: int = 1) -> tuple[int, ...] | None:
    """The index over the leading ``axes`` axes of the first entry holding NaN or
    inf (C order), or None when every entry is finite: where an overflow appears."""
    bad = ~np.isfinite(values)
    if not bad.any():
        return None
    leading = bad.reshape(*bad.shape[:axes], -1).any(axis=-1)
    return tuple(int(k) for k in np.unravel_index(np.argmax(leading), leading.shape))


def time_series(name: str, value: object, length: int | None, inner_ndim: int) -> np.ndarray:
    """Return ``value`` as an array with a leading time axis.

    A value with ``inner_ndim`` dimensions is constant and is broadcast over
    ``length`` steps; one with ``inner_ndim + 1`` dimensions already varies over
    time and must have ``length`` steps. Anything else is refused: a shape is
    never guessed.
    """
    arr = as_float_array(name, value)
    if arr.ndim == inner_ndim:
        if length is None:
            raise DimensionError(f"{name} is constant and no horizon is known: pass horizon=")
        check_fits_in_memory(name, length, arr.nbytes)
        # a read-only view: a constant matrix costs its own memory once, not T+1 times
        arr = np.broadcast_to(arr, (length, *arr.shape))
    elif arr.ndim == inner_ndim + 1:
        if length is not None and arr.shape[0] != length:
            raise DimensionError(
                f"{name} has {arr.shape[0]} time steps, expected {length}"
            )
    else:
        raise DimensionError(
            f"{name} must have {inner_ndim} dimensions (constant) or {inner_ndim + 1} "
            f"(time first), got shape {arr.shape}"
        )
    check_finite(name, arr, time_axis=True)
    return arr


def physical_memory() -> int:
    """This machine's memory in bytes (2**48 where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):      # no sysconf (Windows)
        return 2**48


def check_fits_in_memory(name: str, steps: int, bytes_per_step: int) -> None:
    """Refuse, before anything is allocated, ``steps`` steps of ``bytes_per_step``
    that this machine could not hold: a horizon of 2**63 - 1 is a typing error,
    not a computation to start."""
    n_bytes = steps * bytes_per_step
    if n_bytes > physical_memory():
        raise DimensionError(f"{name} over {steps} steps would need {n_bytes / 2**30:.3g} GiB, "
                             "more than this machine's memory: is the horizon right?")


def check_shape(name: str, arr: np.ndarray, expected: tuple[int, ...]) -> None:
    """Raise :class:`DimensionError` unless ``arr.shape == expected``."""
    if arr.shape != tuple(expected):
        raise DimensionError(f"{name} has shape {arr.shape}, expected {tuple(expected)}")


def _scale(mats: np.ndarray) -> np.ndarray:
    return np.abs(mats).reshape(mats.shape[0], -1).max(axis=1, initial=0.0)


def _distinct(mats: np.ndarray) -> np.ndarray:
    """The steps worth checking: one, for a constant broadcast over time (a view
    with a zero time stride), else all."""
    return mats[:1] if mats.ndim == 3 and mats.strides[0] == 0 else mats


@np.errstate(all="ignore")      # entries near 1.8e308 overflow M - M^T to inf: still refused
def check_symmetric(name: str, mats: np.ndarray) -> None:
    """``mats`` is ``(L, k, k)``; raise naming the first asymmetric step."""
    mats = _distinct(mats)
    asym = np.abs(mats - np.swapaxes(mats, -1, -2)).reshape(mats.shape[0], -1).max(axis=1)
    bad = asym > SYMMETRY_RTOL * _scale(mats)
    if bad.any():
        t = int(np.argmax(bad))
        raise NotSymmetricError(
            f"{name} at t={t} is not symmetric (largest asymmetry {asym[t]:.3g})"
        )


def unit_diagonal(mats: np.ndarray) -> np.ndarray:
    """``mats`` (L, k, k) symmetric scaled to a unit diagonal, :math:`D^{-1/2} M D^{-1/2}`
    with D its diagonal (the correlation matrix of a covariance). A congruence: it
    is positive (semi)definite exactly when ``mats`` is, and it is the same matrix
    in any units (``mats`` replaced by :math:`EME`, E diagonal). A row whose
    diagonal entry is not positive is left unscaled (the callers refuse it)."""
    diag = np.diagonal(mats, axis1=-2, axis2=-1)
    root = np.sqrt(np.where(diag > 0, diag, 1.0))
    with np.errstate(over="ignore", invalid="ignore"):   # not finite: refused by the callers
        return mats / root[..., :, None] / root[..., None, :]


def _not_definite_rows(mats: np.ndarray, strict: bool) -> np.ndarray:
    """(L,) which steps fail on their diagonal alone, in any units: a diagonal entry
    that is not positive (definite), or negative, or zero beside a non-zero entry
    of its row (semidefinite: such a row has a negative eigenvalue however small
    the entry)."""
    diag = np.diagonal(mats, axis1=-2, axis2=-1)
    if strict:
        return np.any(diag <= 0, axis=-1)
    row_nonzero = (mats != 0).any(axis=-1)
    return ((diag < 0) | ((diag == 0) & row_nonzero)).any(axis=-1)


def definite_in_any_units(mat: np.ndarray, strict: bool) -> bool:
    """A fast sufficient test of one symmetric matrix (k, k), for the common valid
    case: a Cholesky factorisation of its unit-diagonal form shifted by the shared
    tolerance (:func:`unit_diagonal`, :data:`SYMMETRY_RTOL`). False only says
    that :func:`check_definite` must decide."""
    if mat.shape[-1] == 0:
        return True
    if _not_definite_rows(mat[None], strict)[0]:
        return False
    scaled = unit_diagonal(mat)
    shift = -SYMMETRY_RTOL if strict else SYMMETRY_RTOL
    if not np.isfinite(scaled).all():
        return False
    return cholesky_upper(scaled + shift * np.eye(mat.shape[0])) is not None


def check_definite(name: str, mats: np.ndarray, strict: bool) -> None:
    """``mats`` is ``(L, k, k)`` symmetric; raise naming the first step that is not
    positive definite (``strict``) or semidefinite.

    The test does not depend on units: a step fails when its unit-diagonal form
    (:func:`unit_diagonal`, the correlation matrix) has its smallest eigenvalue at
    most :data:`SYMMETRY_RTOL` (definite) or below minus that (semidefinite), or
    when its diagonal alone rules it out (:func:`_not_definite_rows`). Variances
    of 6e-6 and 1.4e4 side by side are a change of units, not a loss of precision.
    """
    if mats.shape[-1] == 0:
        return
    mats = symmetric_part(_distinct(mats))
    scaled = unit_diagonal(mats)
    finite = np.isfinite(scaled).reshape(scaled.shape[0], -1).all(axis=1)
    smallest = np.full(mats.shape[0], -np.inf)
    smallest[finite] = np.linalg.eigvalsh(scaled[finite])[:, 0]
    bad = smallest <= SYMMETRY_RTOL if strict else smallest < -SYMMETRY_RTOL
    bad |= _not_definite_rows(mats, strict)
    if not bad.any():
        return
    t = int(np.argmax(bad))
    kind = "positive definite" if strict else "positive semidefinite"
    # the matrix's own eigenvalue (at most its smallest diagonal entry: that bound
    # corrects round-off where a zero diagonal makes the eigenvalue zero exactly)
    own = min(float(np.linalg.eigvalsh(mats[t])[0]), float(np.diagonal(mats[t]).min()))
    if own > 0:
        # positive, but its correlation matrix is singular to double precision:
        # "not positive definite (smallest eigenvalue 0.0625)" alone would puzzle
        raise NotPositiveDefiniteError(
            f"{name} at t={t} is not {kind} in double precision: the smallest eigenvalue "
            f"{smallest[t]:.3g} of its correlation matrix (scaled to a unit diagonal) is "
            f"below {SYMMETRY_RTOL:g}")
    raise NotPositiveDefiniteError(
        f"{name} at t={t} is not {kind} (smallest eigenvalue {own:.3g})"
    )


def check_covariance(name: str, mats: np.ndarray, strict: bool) -> None:
    """Symmetric and positive (semi)definite, checked step by step."""
    check_symmetric(name, mats)
    check_definite(name, mats, strict)


def check_matrix_covariance(name: str, mat: np.ndarray, strict: bool) -> None:
    """One constant matrix (no time axis): finite, symmetric, positive (semi)definite.

    The messages are those of :func:`check_covariance` without a time step; the
    common valid case is settled by a Cholesky factorisation
    (:func:`definite_in_any_units`) in microseconds.
    """
    check_finite(name, mat)
    try:
        check_symmetric(name, mat[None])
        if not definite_in_any_units(symmetric_part(mat), strict):
            check_definite(name, mat[None], strict)
    except SparseLQGError as exc:
        raise type(exc)(str(exc).replace(" at t=0", "", 1)) from None


def check_dims(name: str, dims: object, total: int | None, total_name: str) -> tuple[int, ...]:
    """Positive integer block sizes that add up to ``total`` (if known)."""
    if isinstance(dims, (str, bytes)) or not isinstance(dims, Sequence | np.ndarray):
        raise DimensionError(f"{name} must be a list of positive integers, got {dims!r}")
    out = []
    for k, d in enumerate(dims):
        if not is_positive_integer(d):
            shown = d.item() if isinstance(d, np.generic) else d      # 'one', not np.str_('one')
            raise DimensionError(f"{name}[{k}] must be a positive integer, got {shown!r}")
        out.append(int(d))
    if not out:
        raise DimensionError(f"{name} is empty")
    if total is not None and sum(out) != total:
        raise DimensionError(f"{name} sum to {sum(out)}, but {total_name} is {total}")
    return tuple(out)


def is_positive_integer(value: Any) -> bool:
    """An int (or an integral float / numpy number) of at least 1; never a bool or a string."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        return False
    try:
        number = float(value)
    except (TypeError, ValueError):
        return False
    return np.isfinite(number) and number.is_integer() and number >= 1


def check_horizon(name: str, value: Any) -> int:
    """A horizon T: a positive integer."""
    if not is_positive_integer(value):
        raise DimensionError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def offsets(dims: Sequence[int]) -> list[slice]:
    """Contiguous slices of the given sizes."""
    edges = np.concatenate([[0], np.cumsum(dims)]).astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def check_per_agent(name: str, value: object, n_agents: int | None,
                    per: str = "agent") -> list[Any]:
    """A list with one entry per agent (``per="player"`` for a game's costs)."""
    if isinstance(value, np.ndarray) and value.ndim >= 1:
        items = list(value)
    elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        items = list(value)
    else:
        raise DimensionError(f"{name} must be a list with one entry per player or agent")
    if n_agents is not None and len(items) != n_agents:
        raise DimensionError(
            f"{name} has {len(items)} entries, expected {n_agents} (one per {per})")
    if not items:
        raise DimensionError(f"{name} is empty")
    return items


def check_r_th(r_th: Any) -> float:
    """The reset threshold of the paper's eq. (reset_rule) lies in (0, 1]; a string
    ("0.5") or a bool (True) is not a number here."""
    if not is_real_number(r_th):
        raise SparseLQGError(f"r_th must be a number in (0, 1], got {r_th!r}")
    value = float(r_th)
    if not (0.0 < value <= 1.0):
        raise SparseLQGError(f"r_th must lie in (0, 1], got {value}")
    return value
