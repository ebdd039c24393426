"""Which code a design runs: the one place that reads ``engine=`` and
``propagation=`` (:func:`resolve_engine`), and what it decided (:class:`Engine`),
which the design passes on to every step."""

from __future__ import annotations

from typing import NamedTuple

from .. import covariance
from .._optional import resolve_engine_name
from ..errors import SparseLQGError
from ..game import LQGame
from ..observation import Observations

__all__ = ["ENGINES", "Engine", "resolve_engine"]

#: What ``engine=`` may say (see :mod:`sparselqg.design`).
ENGINES = ("auto", "compiled", "numpy", "reference")


class Engine(NamedTuple):
    """What a design runs (:func:`resolve_engine`)."""

    name: str                          # "compiled", "numpy" or "reference"
    propagation: covariance.Propagation
    whole_loop: bool                   # the compiled design loop runs every step


def resolve_engine(engine: str, propagation: str, game: LQGame, observations: Observations,
                   solver: str = "native") -> Engine:
    """The one place that decides which code a design runs, from what the user
    asked (``engine``, ``propagation``) and the problem: ``"auto"`` is
    ``"compiled"`` where numba is installed (the ``[fast]`` extra) and ``"numpy"``
    otherwise, said once (:func:`sparselqg._optional.resolve_engine_name`, the one
    reading of ``engine=`` everywhere); ``propagation="auto"`` is ``"dense"`` up to
    a stacked size nN of ``covariance.DENSE_SIZE`` (128) and ``"structured"``
    above; the whole loop runs compiled where the engine is compiled, the solver
    native, the propagation dense and every agent shares one sensor layout."""
    name = resolve_engine_name(engine, ENGINES)
    if propagation not in covariance.FORMULAS:
        raise SparseLQGError(
            f"propagation must be one of {sorted(covariance.FORMULAS)}, got {propagation!r}")
    if name == "reference" and propagation == "structured":
        raise SparseLQGError("engine='reference' is the literal Algorithm 1, with the "
                             "paper's dense matrices: propagation='structured' is not it")
    # the literal Algorithm 1 propagates by itself: the numpy steps stand for it here
    steps = covariance.propagation(propagation, "compiled" if name == "compiled" else "numpy",
                                   game.n_states * game.n_players)
    whole_loop = (name == "compiled" and solver == "native" and steps.formulas == "dense"
                  and len(set(observations.groups)) == 1)
    return Engine(name, steps, whole_loop)
