"""The checks of a design's inputs, and the one wording of an agent's error.

Every design (:func:`~sparselqg.design_estimator`, the sensor schedules, the
literal :mod:`sparselqg.reference`) checks its inputs here once, and names the
agent and the step of a gain that failed by :func:`naming` (in a batch:
:func:`naming_row`).
"""

from __future__ import annotations

import contextlib
import numbers
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_float_array, check_matrix_covariance, check_shape
from ..errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    SolverError,
    SparseLQGError,
)
from ..game import LQGame
from ..nash import NashStrategy, check_strategy
from ..observation import Observations
from ..problem import Problem, unpack

__all__ = ["check_prior", "check_consistent", "naming", "naming_row", "problem_arguments",
           "short"]


def check_prior(prior_cov: ArrayLike, n: int) -> np.ndarray:
    """:math:`\\Sigma^-_{x,1}` as a float (n, n) covariance (positive semidefinite)."""
    P0 = as_float_array("prior_cov", prior_cov)
    check_shape("prior_cov", P0, (n, n))
    check_matrix_covariance("prior_cov", P0, strict=False)
    return P0


def check_consistent(game: LQGame, observations: Observations, strategy: NashStrategy
                     ) -> None:
    """Refuse a game, observations and strategy that are not of one problem (their
    types, agents, states, horizon, or a strategy solved for another game)."""
    if not isinstance(game, LQGame):
        raise SparseLQGError(f"game must be an LQGame, got {type(game).__name__}")
    if not isinstance(observations, Observations):
        raise SparseLQGError(
            f"observations must be an Observations, got {type(observations).__name__}")
    if not isinstance(getattr(strategy, "Gamma", None), np.ndarray):
        raise SparseLQGError("strategy must be a NashStrategy (from solve_feedback_nash), "
                             f"got {type(strategy).__name__}")
    if observations.n_agents != game.n_players:
        raise DimensionError(
            f"the game has {game.n_players} players but the observations describe "
            f"{observations.n_agents} agents"
        )
    if observations.n_states != game.n_states:
        raise DimensionError(
            f"C[0] has {observations.n_states} columns, but the game's state has {game.n_states}"
        )
    if observations.horizon != game.horizon:
        raise DimensionError(
            f"the observations cover T={observations.horizon} steps, the game T={game.horizon}"
        )
    if strategy.Gamma.shape != (game.horizon, game.n_controls, game.n_states):
        raise DimensionError(
            f"strategy.Gamma has shape {strategy.Gamma.shape}, expected "
            f"{(game.horizon, game.n_controls, game.n_states)}: was it solved for this game?"
        )
    check_strategy(game, strategy)          # the same shapes, but another game's strategy


@contextlib.contextmanager
def naming(agent: int, t: int) -> Iterator[None]:
    """A solver failure (or an overflow in the solver, or an M that is not positive
    definite) names the agent and the step whose gain failed; the design loop's
    and the reference engine's (:mod:`sparselqg.reference`) one wording."""
    try:
        yield
    except (SolverError, NotFiniteError, NotPositiveDefiniteError) as exc:
        raise type(exc)(f"agent {agent} at t={t}: {exc}") from None


@contextlib.contextmanager
def naming_row(agents: np.ndarray, t: int) -> Iterator[None]:
    """An M = CΣCᵀ + V not positive definite in a batch's row
    (:func:`sparselqg.gains.not_definite`) names that row's agent and the step."""
    try:
        yield
    except NotPositiveDefiniteError as exc:
        if getattr(exc, "row", None) is None:
            raise
        raise NotPositiveDefiniteError(f"agent {agents[exc.row]} at t={t}: {exc}") from None


def problem_arguments(game: Any, observations: Any, prior_cov: Any, *, who: str, then: str
                      ) -> tuple[LQGame, Observations, Any]:
    """``(game, observations, prior_cov)`` of a design called with a
    :class:`~sparselqg.problem.Problem` in place of the game or with the loose
    arguments (:func:`sparselqg.problem.unpack`). Positional arguments never
    shift (decision 46): with a Problem, what follows the strategy is still
    ``observations, prior_cov``, so ``then`` (the next argument, e.g. the
    regularization) given third is refused, and so is a ``then`` given where
    ``prior_cov`` belongs (the loose form with ``prior_cov`` forgotten)."""
    if isinstance(game, Problem) and observations is not None \
            and not isinstance(observations, Observations):
        raise SparseLQGError(
            f"{who}: the {type(game).__name__} in place of the game brings the observations "
            f"and prior_cov, so the third argument is not the {then}: got "
            f"{short(observations)}; pass {then}= by name")
    if prior_cov is not None and not _array_like(prior_cov):
        raise SparseLQGError(
            f"{who}: prior_cov (the covariance of the initial state, (n, n)) got "
            f"{short(prior_cov)}: is prior_cov missing? The arguments are (game, strategy, "
            f"observations, prior_cov, {then}, ...), or a Scenario (a Problem) in place of "
            "the game")
    game, observations, prior_cov, _ = unpack(game, observations, prior_cov, who=who)
    return game, observations, prior_cov


def _array_like(value: Any) -> bool:
    """Whether ``value`` could be a matrix (what ``prior_cov`` must be)."""
    return isinstance(value, np.ndarray | list | tuple | numbers.Real) or hasattr(value,
                                                                               "__array__")


def short(value: Any) -> str:
    """A value as an error shows it: its repr, cut at 80 characters."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."
