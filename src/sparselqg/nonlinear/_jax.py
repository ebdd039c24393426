"""JAX, the optional dependency of the nonlinear games, loaded only when one is used.

``import sparselqg`` never imports JAX (tests/test_architecture.py); the first
nonlinear game does, and switches JAX to double precision then (docs/nonlinear.md):
the LQ subproblems are solved in float64 by the package's own Nash solver, and
derivatives in float32 would not meet the solver's tolerances. The switch is
JAX's, for the whole process, so the package says so once, when it makes it: a
user's other JAX code would otherwise change precision unannounced. The
``sparselqg`` command switches without a word: its process runs no one else's
JAX code.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

from ..errors import MissingDependencyError

__all__ = ["require_jax", "INSTALL_HINT"]

#: What the error says to run when JAX is missing.
INSTALL_HINT = 'pip install "sparselqg[nonlinear]"'

#: What the package says when it turns JAX's float64 on for the process.
X64_NOTICE = (
    "sparselqg turned on JAX's float64 (jax_enable_x64) for this whole process: "
    "nonlinear games need double precision, and your other JAX code now computes in "
    "float64 too; to choose this yourself and silence this notice, run "
    'jax.config.update("jax_enable_x64", True) or set JAX_ENABLE_X64=1 before '
    "using sparselqg.nonlinear")


def require_jax() -> tuple[Any, Any]:
    """``(jax, jax.numpy)`` with float64 enabled; a clear error naming the install
    command when JAX is not installed."""
    try:
        import jax
        import jax.numpy as jnp
    except ImportError:
        raise MissingDependencyError(
            "nonlinear games need JAX, an optional dependency of sparselqg: install it "
            f"with {INSTALL_HINT}") from None
    # JAX's Config makes its options attributes at run time: its stubs do not list them
    if not jax.config.jax_enable_x64:  # type: ignore[attr-defined]
        jax.config.update("jax_enable_x64", True)
        if not _command_line():
            warnings.warn(X64_NOTICE, UserWarning, stacklevel=3)
    return jax, jnp


def _command_line() -> bool:
    """Whether this process is the ``sparselqg`` command: ``python -m sparselqg``
    (its main module) or the installed script (which imports ``_sparselqg_entry``),
    and the worker processes it spawns, which import the same main."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return getattr(spec, "name", None) == "sparselqg.__main__" or \
        "_sparselqg_entry" in sys.modules
