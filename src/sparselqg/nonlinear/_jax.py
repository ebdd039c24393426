"""JAX, the optional dependency of the nonlinear games, loaded only when one is used.

``import sparselqg`` never imports JAX (tests/test_architecture.py); the first
nonlinear game does, and switches JAX to double precision then (docs/nonlinear.md):
the LQ subproblems are solved in float64 by the package's own Nash solver, and
derivatives in float32 would not meet the solver's tolerances.
"""

from __future__ import annotations

from ..errors import MissingDependencyError

__all__ = ["require_jax", "INSTALL_HINT"]

#: What the error says to run when JAX is missing.
INSTALL_HINT = 'pip install "sparselqg[nonlinear]"'


def require_jax():
    """``(jax, jax.numpy)`` with float64 enabled; a clear error naming the install
    command when JAX is not installed."""
    try:
        import jax
        import jax.numpy as jnp
    except ImportError:
        raise MissingDependencyError(
            "nonlinear games need JAX, an optional dependency of sparselqg: install it "
            f"with {INSTALL_HINT}") from None
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    return jax, jnp
