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
from collections.abc import Sequence
from types import ModuleType
from typing import Literal, overload

from .errors import MissingDependencyError, MissingExtraWarning, SparseLQGError

__all__ = ["EXTRAS", "TWIN_ENGINES", "EngineName", "ResolvedEngine", "require", "use_compiled",
           "resolve_engine_name"]

#: What ``engine=`` may say wherever a compiled twin can be chosen (the design adds
#: ``"reference"``, :data:`sparselqg.design.ENGINES`).
TWIN_ENGINES = ("auto", "compiled", "numpy")
EngineName = Literal["auto", "compiled", "numpy"]

#: The import name of each optional dependency -> the extra of sparselqg that installs it.
EXTRAS = {"cvxpy": "clarabel", "clarabel": "clarabel", "matplotlib": "plots",
          "dask": "cluster", "distributed": "cluster", "jax": "nonlinear", "numba": "fast",
          "xarray": "xarray"}

#: What ``sparselqg run`` and ``reproduce`` say where matplotlib is not installed.
FIGURES_SKIPPED = ("figures skipped: matplotlib is not installed (the numbers are written); "
                   "pip install 'sparselqg[plots]' draws them")

#: What ``engine="auto"`` says, once per process, where numba is not installed.
NO_COMPILED_ENGINE = ("numba is not installed: designs run on the numpy engine (the same "
                      "decisions, slower); pip install 'sparselqg[fast]' for the compiled one")


def require(module: str, feature: str) -> ModuleType:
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


#: What ``engine=`` resolves to where only the twins are accepted.
ResolvedEngine = Literal["compiled", "numpy"]


@overload
def resolve_engine_name(engine: str) -> ResolvedEngine: ...
@overload
def resolve_engine_name(engine: str, accepted: Sequence[str]) -> str: ...


def resolve_engine_name(engine: str, accepted: Sequence[str] = TWIN_ENGINES) -> str:
    """The one reading of ``engine=`` (python-control's ``method=`` resolved in one
    place): the code that runs, ``"compiled"`` or ``"numpy"``, for ``"auto"`` and
    ``"compiled"`` (:func:`use_compiled`), and any other ``accepted`` name as it is
    (``"numpy"``; the design's ``"reference"``). Resolving a resolved name gives it
    back, so a function may resolve what its caller resolved already.

    Raises
    ------
    SparseLQGError
        ``engine`` is not one of ``accepted``.
    MissingDependencyError
        ``"compiled"`` without numba.
    """
    if not isinstance(engine, str) or engine not in accepted:
        raise SparseLQGError(f"engine must be one of {list(accepted)}, got {engine!r}")
    if engine in ("auto", "compiled"):
        return "compiled" if use_compiled(engine) else "numpy"
    return engine
