"""The checks shared by the nonlinear solver, its certificate and the sensors: numbers,
counts and step indices given as options, and the user's functions called once at a
check point, so that whatever goes wrong in them is said naming the function before
any JAX transformation (scan, grad, vmap) says it in its own words.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .._checks import is_integer
from ..errors import DimensionError, NotFiniteError, SparseLQGError
from ._jax import require_jax

__all__ = ["check_number", "check_count", "check_flag", "check_start", "checked_call",
           "LARGEST_STEP"]

#: The largest step index: JAX traces ``t`` as an int64 (x64 on, ``_jax.require_jax``).
LARGEST_STEP = int(np.iinfo(np.int64).max)

#: Said after a tracing error: the functions are traced, not run on numbers.
TRACING_HINT = ("; the function is traced by JAX: branch with jnp.where or jax.lax.cond, not "
                "if, and use jax.numpy, not numpy, on the state")


def check_number(where: str, name: str, value: object, *, positive: bool = True) -> None:
    """A real, finite number (> 0, or >= 0 with ``positive=False``); a bool is refused
    (``damping=True`` is a slip, not the number 1)."""
    if isinstance(value, bool | np.bool_) or not (
            isinstance(value, int | float | np.integer | np.floating) and np.isfinite(value)
            and (value > 0 if positive else value >= 0)):
        what = "a positive" if positive else "a non-negative"
        raise SparseLQGError(f"{where}: {name} must be {what} number, got {value!r}")


def check_count(where: str, name: str, value: Any) -> int:
    """A positive int (not a bool)."""
    if not is_integer(value) or value < 1:
        raise SparseLQGError(f"{where}: {name} must be a positive integer, got {value!r}")
    return int(value)


def check_flag(where: str, name: str, value: object) -> bool:
    """True or False (``"yes"`` and 1 are refused: both would read as true)."""
    if not isinstance(value, bool | np.bool_):
        raise SparseLQGError(f"{where}: {name} must be True or False, got {value!r}")
    return bool(value)


def check_start(where: str, start: Any, steps: int, name: str = "start") -> int:
    """A non-negative int step index whose ``steps`` later steps are int64 too."""
    if not is_integer(start) or start < 0 or start > LARGEST_STEP - steps:
        limit = "2**63 - 1" + (f" - {steps}" if steps else "")
        raise SparseLQGError(f"{where}: {name} must be a non-negative integer of at most "
                             f"{LARGEST_STEP - steps} ({limit}: the step indices are int64), "
                             f"got {start!r}")
    return int(start)


#: Why a value of another kind of dtype (numpy's ``dtype.kind``) cannot serve.
DTYPE_HINTS = {"i": " (JAX cannot differentiate integers: write 0.0, not 0)",
               "u": " (JAX cannot differentiate integers: write 0.0, not 0)",
               "b": " (JAX cannot differentiate booleans)",
               "c": " (the state, the costs and the measurements are real)"}


def _first_line(exc: BaseException) -> str:
    """``"TypeError: its message's first line"``, without its final full stop."""
    text = str(exc).strip()
    name = type(exc).__name__
    return f"{name}: {text.splitlines()[0].rstrip('.')}" if text else name


def checked_call(role: str, call: Callable[[], object], shape: tuple[int, ...],
                 shape_note: str = "") -> np.ndarray:
    """``call()``, one compiled evaluation of a user function, as a float64 array of
    ``shape``; ``role`` names the function (``"player 1's stage cost
    stage_costs[1](x0, u, 0)"``). A failure (any exception: the function is the
    user's, and tracing it raises JAX's own), a value that is not an array (a list),
    not real float64 (an int, complex or float32), of another shape or not finite is
    refused in one line naming ``role``, with the original error's first line
    (``shape_note`` said after a wrong shape: where the expected one comes from)."""
    jax, _ = require_jax()
    try:
        value = call()
    except Exception as exc:  # noqa: BLE001 - a user function may raise anything
        hint = TRACING_HINT if isinstance(exc, jax.errors.JAXTypeError) else ""
        raise SparseLQGError(f"{role} fails: {_first_line(exc)}{hint}") from None
    if not isinstance(value, jax.Array | np.ndarray):
        raise SparseLQGError(f"{role} returned a {type(value).__name__}, expected an array of "
                             f"shape {shape} (make one with jnp.stack or jnp.array)")
    if value.dtype != np.float64:
        raise SparseLQGError(f"{role} returned {value.dtype} values, expected real float64 "
                             f"ones{DTYPE_HINTS.get(value.dtype.kind, '')}")
    value = np.asarray(value)
    if value.shape != shape:
        raise DimensionError(f"{role} returned shape {value.shape}, expected {shape}"
                             f"{shape_note}")
    if not np.isfinite(value).all():
        raise NotFiniteError(f"{role} is not finite ({value})")
    return value
