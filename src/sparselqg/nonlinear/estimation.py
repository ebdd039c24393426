"""The paper's sparse estimation design about a nonlinear game's nominal trajectory.

The iterative LQ game solver ends with the LQ game of the deviations
:math:`\\delta x = x - \\bar x`, :math:`\\delta u = u - \\bar u` about the converged
nominal (:attr:`ILQResult.lq_game`: time-varying :math:`A_t, B_t`, the process noise
W of the :class:`NonlinearGame`) and its feedback strategy
:math:`\\delta u_t = -\\Gamma_t \\delta x_t - \\alpha_t` (:attr:`ILQResult.lq_strategy`).
Linearising every sensor about the same nominal (:meth:`NonlinearObservations.linearize`)
gives a time-varying LQG game, and :func:`sparselqg.design_estimator` designs it:
the one design of the package, with its engines, penalties and regularisations.

An estimator of δx and one of x differ by the known :math:`\\bar x_t` alone, so they
have the same error, covariances and gains: the design is that of the nonlinear
closed loop to first order about the nominal (its honest check is the closed loop's
consistency test, :mod:`sparselqg.nonlinear.closed_loop`).

Which LQ game the design gets: ``result.lq_game`` itself. The design reads a
game's :math:`A_t, B_t, W_t` (the error covariance's prediction) and the strategy's
Γ (the closed loop of the prediction, and the control-adaptive λ); the optimal gain
:math:`K^\\star = \\Sigma C^\\top (C\\Sigma C^\\top + V)^{-1}` is the Kalman gain and reads
no cost. The Q and R of ``lq_game`` carry the solver's second-order dynamics term and
any damping: they made Γ, and no design number depends on them; the strategy's
fingerprint ties it to exactly this game, so no other game would be accepted with it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..design import EstimatorDesign, design_estimator
from ..errors import DimensionError, ScenarioWarning, SparseLQGError
from ..game import LQGame
from ..observation import Observations
from .game import NonlinearGame
from .ilq import ILQResult
from .sensors import NonlinearObservations

__all__ = ["NonlinearDesign", "design_about_nominal"]


@dataclass(frozen=True, eq=False)
class NonlinearDesign:
    """The sparse estimation design about a nominal trajectory.

    Attributes
    ----------
    design : EstimatorDesign
        The gains K^i_t, the decisions ``used``, the predicted covariances.
    result : ILQResult
        The nominal, its strategy and linearised game.
    sensing : NonlinearObservations
    observations : Observations
        The sensors linearised about the nominal (C^i_t time-varying, T+1 steps).
    game : LQGame
        The linearised game the design used (``result.lq_game``).
    prior_cov : (n, n) ndarray
        The covariance of x_0 about ``x0_mean``.
    x0_mean : (n,) ndarray
        Every agent's common prior mean (convention 2): the nominal's x̄_0.
    nonlinear_game : NonlinearGame or None
        The game whose nominal this is, when given to :func:`design_about_nominal`
        (the closed loop plays its dynamics and costs).
    """

    design: EstimatorDesign
    result: ILQResult
    sensing: NonlinearObservations
    observations: Observations
    game: LQGame
    prior_cov: np.ndarray
    x0_mean: np.ndarray
    nonlinear_game: NonlinearGame | None = None

    @property
    def horizon(self) -> int:
        return self.game.horizon

    @property
    def n_agents(self) -> int:
        return self.sensing.n_agents

    def __repr__(self) -> str:
        return (f"NonlinearDesign(N={self.n_agents}, T={self.horizon}, sensor usage "
                f"{self.design.overall_usage():.3f}, {self.design.method})")


def design_about_nominal(result: ILQResult, sensing: NonlinearObservations, prior_cov, *,
                         regularization=None, game: NonlinearGame | None = None,
                         **design_estimator_kwargs) -> NonlinearDesign:
    """Design every agent's sparse estimator about ``result``'s nominal.

    Parameters
    ----------
    result : ILQResult
        :func:`~sparselqg.nonlinear.solve_ilq_game`'s answer (a warning where it did
        not converge: its nominal is then no equilibrium).
    sensing : NonlinearObservations
        One list of sensors per player.
    prior_cov : (n, n) array_like
        The covariance of x_0 about the nominal's x̄_0.
    game : NonlinearGame, optional
        The game ``result`` solved, kept as ``nonlinear_game`` for the closed loop
        (its sizes and W must be those of ``result.lq_game``).
    regularization, **design_estimator_kwargs
        Passed to :func:`sparselqg.design_estimator` (``r_th``, ``solver``,
        ``engine``, ``penalty``, ``propagation``, ``store``, ``sensor_costs``, ...).
    """
    if not isinstance(result, ILQResult):
        raise SparseLQGError("design_about_nominal needs an ILQResult (from solve_ilq_game), "
                             f"got {type(result).__name__}")
    if not isinstance(sensing, NonlinearObservations):
        raise SparseLQGError("design_about_nominal needs a NonlinearObservations, got "
                             f"{type(sensing).__name__}")
    if sensing.n_agents != result.lq_game.n_players:
        raise DimensionError(f"the game has {result.lq_game.n_players} players but the sensing "
                             f"describes {sensing.n_agents} agents")
    if game is not None:
        _check_same_game(game, result)
    if not result.converged:
        warnings.warn(f"design_about_nominal: the nominal did not converge ({result.reason}); "
                      "the design is about a trajectory that is no equilibrium",
                      ScenarioWarning, stacklevel=2)
    observations = sensing.linearize(result.x, start=result.start)
    design = design_estimator(result.lq_game, result.lq_strategy, observations, prior_cov,
                              regularization=regularization, **design_estimator_kwargs)
    return NonlinearDesign(design, result, sensing, observations, result.lq_game,
                           np.array(prior_cov, dtype=float), np.array(result.x[0]), game)


def _check_same_game(game, result: ILQResult) -> None:
    """Refuse a game that cannot be the one ``result`` solved."""
    if not isinstance(game, NonlinearGame):
        raise SparseLQGError(f"game must be the NonlinearGame that result solved, got "
                             f"{type(game).__name__}")
    lq = result.lq_game
    sizes = (game.horizon, game.state_dims, game.control_dims)
    solved = (lq.horizon, lq.state_dims, lq.control_dims)
    if sizes != solved:
        raise DimensionError(f"game has horizon, state_dims, control_dims {sizes}, but the "
                             f"result was solved for {solved}")
    W = np.zeros((game.n_states,) * 2) if game.W is None else game.W
    if not np.array_equal(np.broadcast_to(W, lq.W.shape), lq.W):
        raise SparseLQGError("game's W is not the W of the game the result was solved for")
