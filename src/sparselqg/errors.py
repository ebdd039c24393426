"""The package's exception family.

Every error a user can cause is a :class:`SparseLQGError`, itself a
:class:`ValueError`, so ``except ValueError`` keeps working for callers who do
not care about the finer kinds. Messages name the field, the player or agent
and the time step, e.g. ``"V[1] at t=0 is not positive definite (smallest
eigenvalue -0.2)"``. Every message is listed in ``docs/errors.md``.

Examples
--------
>>> import numpy as np
>>> import sparselqg as sl
>>> try:
...     sl.Observations(C=[np.eye(2)], V=[np.diag([1.0, -0.2])], groups=[[1, 1]])
... except sl.SparseLQGError as error:
...     print(f"{type(error).__name__}: {error}")
NotPositiveDefiniteError: V[0] at t=0 is not positive definite (smallest eigenvalue -0.2)
>>> issubclass(sl.NotPositiveDefiniteError, ValueError)
True
"""

from __future__ import annotations

__all__ = [
    "SparseLQGError",
    "DimensionError",
    "NotFiniteError",
    "NotSymmetricError",
    "NotPositiveDefiniteError",
    "ScenarioError",
    "SolverError",
    "ScenarioWarning",
    "MissingExtraWarning",
]


class SparseLQGError(ValueError):
    """Base class of every error raised by sparselqg for bad input or failure."""


class DimensionError(SparseLQGError):
    """An array has the wrong number of dimensions or the wrong shape."""


class NotFiniteError(SparseLQGError):
    """An array holds NaN or infinity."""


class NotSymmetricError(SparseLQGError):
    """A matrix that must be symmetric is not."""


class NotPositiveDefiniteError(SparseLQGError):
    """A matrix that must be positive (semi)definite is not."""

    #: The row of a batch of agents that failed, where a batched solve raised it
    #: (:func:`sparselqg.gains.not_definite`), for the caller to name the agent.
    row: int | None = None


class ScenarioError(SparseLQGError):
    """A scenario or sweep file, or a command-line option, is invalid."""


class SolverError(SparseLQGError):
    """A numerical solver failed (singular system, solver status not optimal)."""


class ScenarioWarning(UserWarning):
    """A scenario is valid but suspicious (e.g. inconsistent formation displacements)."""


class MissingExtraWarning(UserWarning):
    """An optional extra is missing, and what it adds is left out: the results are
    the same, computed by slower code (``[fast]``: numba) or written without their
    figures (``[plots]``: matplotlib)."""


class MissingDependencyError(SparseLQGError, ImportError):
    """An optional dependency that a feature needs is not installed; the message
    gives the command that installs it."""
