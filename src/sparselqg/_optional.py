"""The optional dependencies: which extra brings each, and one error that says
how to install it (support layer).

The core (numpy, scipy, threadpoolctl, tqdm) designs, simulates, saves
and runs the online estimator; a robot needs numpy and scipy alone. The extras
bring what only some features need (decision 61); the compiled engine (numba,
``[fast]``) is one of them: without it ``engine="auto"`` runs numpy, with the
same decisions (:func:`use_compiled`).
"""

from __future__ import annotations

import functools
import importlib
import warnings

from .errors import MissingDependencyError, MissingExtraWarning

__all__ = ["EXTRAS", "require", "use_compiled"]

#: The import name of each optional dependency -> the extra of sparselqg that installs it.
EXTRAS = {"cvxpy": "clarabel", "clarabel": "clarabel", "matplotlib": "plots",
          "dask": "cluster", "distributed": "cluster", "jax": "nonlinear", "numba": "fast"}

#: What ``sparselqg run`` and ``reproduce`` say where matplotlib is not installed.
FIGURES_SKIPPED = ("figures skipped: matplotlib is not installed (the numbers are written); "
                   "pip install 'sparselqg[plots]' draws them")

#: What ``engine="auto"`` says, once per process, where numba is not installed.
NO_COMPILED_ENGINE = ("numba is not installed: designs run on the numpy engine (the same "
                      "decisions, slower); pip install 'sparselqg[fast]' for the compiled one")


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


def available(module: str) -> bool:
    """Whether ``module`` imports (an install without a part of it, such as numba
    without llvmlite, counts as absent)."""
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


@functools.cache
def use_compiled(asked: str) -> bool:
    """Whether the compiled engine (numba) runs where ``asked`` (``"auto"`` or
    ``"compiled"``) was asked: ``"auto"`` without numba says once per process that
    the numpy engine runs and how to get the compiled one (an MissingExtraWarning);
    ``"compiled"`` without it raises :class:`~sparselqg.errors.MissingDependencyError`."""
    if asked == "compiled":
        require("numba", "engine='compiled'")
        return True
    if available("numba"):
        return True
    warnings.warn(NO_COMPILED_ENGINE, MissingExtraWarning, stacklevel=2)
    return False
