"""A problem in one object: the game, every agent's observations and the prior.

The functions that need these (``design_estimator``, the schedule designs,
``simulate``, ``expected_cost``) take a :class:`Problem` (every built-in or
file scenario is one, :class:`sparselqg.scenarios.Scenario`) in place of the
game, or the loose arguments as before; :func:`unpack` is the one place that
reads either form and says what is missing or given twice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike

from .errors import SparseLQGError
from .game import LQGame
from .observation import Observations

__all__ = ["Problem", "unpack"]


@dataclass(frozen=True, repr=False)
class Problem:
    """The game, every agent's observation model and the common prior.

    Attributes
    ----------
    game : LQGame
    observations : Observations
    prior_cov : (n, n) ndarray
        :math:`\\Sigma^-_{x,1}`, the covariance of the initial state.
    x0_mean : (n,) ndarray
        :math:`\\bar x_1`, the common-knowledge prior mean.
    """

    game: LQGame
    observations: Observations
    prior_cov: np.ndarray
    x0_mean: np.ndarray

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._sizes()})"

    def _sizes(self) -> str:
        """N, T, n and each agent's number of sensors, in a few words."""
        g, o = self.game, self.observations
        sensors = [o.n_sensors(i) for i in range(o.n_agents)]
        return f"N={g.n_players}, T={g.horizon}, n={g.n_states}, sensors={sensors}"


_MISSING = {"observations": "the agents' observation models",
            "prior_cov": "the covariance of the initial state",
            "x0_mean": "the mean of the initial state"}


def unpack(game: LQGame | Problem, observations: Observations | None = None,
           prior_cov: ArrayLike | None = None, x0_mean: ArrayLike | None = None, *, who: str,
           needs_mean: bool = False
           ) -> tuple[LQGame, Observations, ArrayLike, ArrayLike | None]:
    """``(game, observations, prior_cov, x0_mean)`` from ``game`` being a
    :class:`Problem` (then the others must not be given) or from the loose
    arguments (then none may be missing); ``who`` names the caller in errors."""
    given = {"observations": observations, "prior_cov": prior_cov, "x0_mean": x0_mean}
    if isinstance(game, Problem):
        twice = [name for name, value in given.items() if value is not None]
        if twice:
            raise SparseLQGError(f"{who}: {', '.join(twice)} given twice, by the "
                                 f"{type(game).__name__} in place of the game and by name; "
                                 "give one")
        return (game.game, _over_the_game(game.observations, game.game), game.prior_cov,
                game.x0_mean)
    needed = ["observations", "prior_cov"] + (["x0_mean"] if needs_mean else [])
    for name in needed:
        if given[name] is None:
            raise SparseLQGError(f"{who}: {name} ({_MISSING[name]}) is missing: pass it, "
                                 "or a Scenario (a Problem) in place of the game")
    # both given: checked just above
    return (game, _over_the_game(cast(Observations, observations), game),
            cast(ArrayLike, prior_cov), x0_mean)


def _over_the_game(observations: Observations, game: LQGame) -> Observations:
    """Constant observations (no horizon of their own) over the game's horizon; any
    others as they are (their horizon is checked against the game's by the caller)."""
    horizon = getattr(game, "horizon", None)
    if isinstance(observations, Observations) and observations.horizon is None \
            and horizon is not None:
        return observations.over(horizon)
    return observations
