"""The optional dependencies: which extra brings each, and one error that says
how to install it (support layer).

The core (numpy, scipy, numba, threadpoolctl, tqdm) designs, simulates, saves
and runs the online estimator; a robot needs numpy and scipy alone. The extras
bring what only some features need (decision 61).
"""

from __future__ import annotations

import importlib

from .errors import MissingDependencyError

__all__ = ["EXTRAS", "require"]

#: The import name of each optional dependency -> the extra of sparselqg that installs it.
EXTRAS = {"cvxpy": "clarabel", "clarabel": "clarabel", "matplotlib": "plots",
          "dask": "cluster", "distributed": "cluster", "jax": "nonlinear"}


def require(module: str, feature: str):
    """Import ``module`` for ``feature`` (in words, e.g. ``"solver='clarabel'"``), or
    raise :class:`~sparselqg.errors.MissingDependencyError` with the install command."""
    try:
        return importlib.import_module(module)
    except ImportError:
        extra = EXTRAS[module.split(".")[0]]
        raise MissingDependencyError(
            f"{feature} needs {module.split('.')[0]}, which is not installed: "
            f"pip install 'sparselqg[{extra}]' (or 'sparselqg[all]')") from None
